"""A small real Walker dataset, generated once per test session."""

from __future__ import annotations

import pytest
from django.conf import settings

from annotation import services
from annotation.models import BehaviourDataset
from tests.conftest import TINY_EPISODE, TINY_STEPS


@pytest.fixture
def tiny_dataset(db, tiny_shards):
    """A dataset row whose shards are already generated (copied in)."""
    import shutil

    dataset = services.dataset_create_generated(
        name="tiny-walker", env="walker", steps=TINY_STEPS, episode_steps=TINY_EPISODE
    )
    dataset.shard_dir.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(tiny_shards, dataset.shard_dir, dirs_exist_ok=True)
    assert str(dataset.file_path).startswith(str(settings.DATASETS_ROOT))
    services.dataset_merge(dataset=dataset, force=True)
    dataset.refresh_from_db()
    assert dataset.status == BehaviourDataset.Status.READY
    yield dataset
    shutil.rmtree(dataset.shard_dir, ignore_errors=True)
    dataset.file_path.unlink(missing_ok=True)
