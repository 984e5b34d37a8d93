import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

# A two-episode Walker dataset plan, small enough to generate in seconds.
TINY_STEPS = 600
TINY_EPISODE = 300


@pytest.fixture(scope="session")
def tiny_shards(tmp_path_factory):
    """Shards of a two-episode Walker dataset, made by the real generator."""
    from learning.generate import generate_shard, plan_episodes

    shard_dir = tmp_path_factory.mktemp("tiny-walker") / "tiny.h5.parts"
    shard_dir.mkdir()
    for spec in plan_episodes(
        "walker", total_steps=TINY_STEPS, episode_steps=TINY_EPISODE
    ):
        generate_shard("walker", spec, shard_dir)
    return shard_dir
