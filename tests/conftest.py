import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _fresh_rate_limits():
    """Each test starts with no entry or login counted (the rate limits'
    counters live in the cache, shared by the whole session otherwise)."""
    from django.core.cache import cache

    cache.clear()


# A two-episode Walker dataset plan, small enough to generate in seconds.
TINY_STEPS = 600
TINY_EPISODE = 300


@pytest.fixture(scope="session")
def tiny_shards(tmp_path_factory):
    """Shards of a two-episode Walker dataset, made by the real generator."""
    from learning.data.generate import generate_shard, plan_episodes

    shard_dir = tmp_path_factory.mktemp("tiny-walker") / "tiny.h5.parts"
    shard_dir.mkdir()
    for spec in plan_episodes(
        "walker", total_steps=TINY_STEPS, episode_steps=TINY_EPISODE
    ):
        generate_shard("walker", spec, shard_dir)
    return shard_dir


def make_tiny_dataset(shards, name: str = "tiny-walker"):
    """A dataset row whose shards are already generated (copied in), merged."""
    import shutil

    from django.conf import settings

    from annotation import services
    from annotation.models import BehaviourDataset

    dataset = services.dataset_create_generated(
        name=name, env="walker", steps=TINY_STEPS, episode_steps=TINY_EPISODE
    )
    dataset.shard_dir.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(shards, dataset.shard_dir, dirs_exist_ok=True)
    assert str(dataset.file_path).startswith(str(settings.DATASETS_ROOT))
    services.dataset_merge(dataset=dataset, force=True)
    dataset.refresh_from_db()
    assert dataset.status == BehaviourDataset.Status.READY
    return dataset


def remove_tiny_dataset_files(dataset) -> None:
    import shutil

    shutil.rmtree(dataset.shard_dir, ignore_errors=True)
    dataset.file_path.unlink(missing_ok=True)


@pytest.fixture
def tiny_dataset(db, tiny_shards):
    """A dataset row whose shards are already generated (copied in)."""
    dataset = make_tiny_dataset(tiny_shards)
    yield dataset
    remove_tiny_dataset_files(dataset)
