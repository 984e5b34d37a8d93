"""Behaviour datasets: generating their shards, merging them into the file."""

from __future__ import annotations

import fcntl
import logging
from collections.abc import Iterable
from contextlib import contextmanager
from pathlib import Path

from django.conf import settings
from django.db import transaction

from ..models import BehaviourDataset
from .errors import ServiceError
from .studies import study_extend_pairs

logger = logging.getLogger(__name__)

# Merge the generated shards into the dataset file whenever this many more
# episodes are ready, so studies can use a growing dataset early.
MERGE_EVERY_EPISODES = 10


def dataset_create_generated(
    *,
    name: str,
    env: str,
    steps: int,
    seed: int = 0,
    episode_steps: int = 500,
    action_noise: float = 0.0,
) -> BehaviourDataset:
    """A dataset row whose file the generator will write, shard by shard.
    ``action_noise`` > 0 pushes the executed actions as DART does
    (`learning.data.generate.run_episode`)."""
    from learning.data.generate import plan_episodes

    if steps < episode_steps:
        raise ServiceError(
            f"steps must be at least one episode ({episode_steps}), got {steps}"
        )
    try:  # plan_episodes checks the settings (action_noise's range among them)
        plan = plan_episodes(
            env,
            total_steps=steps,
            episode_steps=episode_steps,
            seed=seed,
            action_noise=action_noise,
        )
    except ValueError as error:
        raise ServiceError(str(error)) from None
    return BehaviourDataset.objects.create(
        name=name,
        env=env,
        path=f"{name}.h5",
        steps_target=sum(spec.steps for spec in plan),
        episodes_total=len(plan),
        seed=seed,
        metadata={
            "episode_steps": episode_steps,
            "generator": "mpc",
            **({"action_noise": float(action_noise)} if action_noise else {}),
        },
    )


def dataset_register_file(
    *, name: str, env: str, path: str, data, seed: int = 0
) -> BehaviourDataset:
    """A ready dataset row for a written file; ``data`` is its loaded
    `BehaviourData`. ``path`` is relative to DATASETS_ROOT, or absolute."""
    from learning.data.datasets import dataset_hash

    episodes = len(set(data.episode_ids.tolist()))
    return BehaviourDataset.objects.create(
        name=name,
        env=env,
        path=path,
        status=BehaviourDataset.Status.READY,
        steps_target=data.n_steps,
        episodes_total=episodes,
        episodes_merged=episodes,
        steps_merged=data.n_steps,
        seed=seed,
        metadata={
            **data.metadata,
            "content_hash": dataset_hash(Path(settings.DATASETS_ROOT) / path),
        },
    )


def _plan(dataset: BehaviourDataset):
    from learning.data.generate import plan_episodes

    return plan_episodes(
        dataset.env,
        total_steps=dataset.steps_target,
        episode_steps=dataset.metadata.get("episode_steps", 500),
        seed=dataset.seed,
        action_noise=float(dataset.metadata.get("action_noise", 0.0)),
    )


def dataset_shards_done(*, dataset: BehaviourDataset) -> list[int]:
    """Indices of the episodes whose shard file is complete on disk."""
    if not dataset.shard_dir.is_dir():
        return []
    done = []
    for path in dataset.shard_dir.glob("episode_*.h5"):
        try:
            done.append(int(path.stem.split("_")[1]))
        except (IndexError, ValueError):
            continue
    return sorted(done)


def dataset_enqueue_missing_shards(*, dataset: BehaviourDataset) -> int:
    """Queue one generation task per missing episode. Safe to call again."""
    from .. import tasks

    done = set(dataset_shards_done(dataset=dataset))
    missing = [i for i in range(dataset.episodes_total) if i not in done]
    for index in missing:
        transaction.on_commit(
            lambda index=index: tasks.generate_dataset_shard.delay(dataset.pk, index)
        )
    if not missing:
        transaction.on_commit(lambda: tasks.merge_dataset.delay(dataset.pk))
    return len(missing)


def dataset_generate_shard(*, dataset: BehaviourDataset, index: int) -> Path:
    from learning.data.generate import generate_shard

    plan = _plan(dataset)
    if not 0 <= index < len(plan):
        raise ServiceError(
            f"episode {index} is outside dataset {dataset.name}'s plan "
            f"of {len(plan)} episodes"
        )
    dataset.shard_dir.mkdir(parents=True, exist_ok=True)
    return Path(generate_shard(dataset.env, plan[index], dataset.shard_dir))


def dataset_shard_claim(*, dataset: BehaviourDataset, index: int) -> bool:
    """Count one more attempt at generating an episode's shard, before the
    attempt: a shard whose worker died ALIGNDIFF_JOB_MAX_ATTEMPTS times (a
    delivery found the count used up) fails its dataset with the reason
    instead of being tried for ever. False when the attempt must not run.

    The count is a file beside the shards (every worker mounts that folder),
    written under a lock; a finished shard is never counted again.
    """
    if index in dataset_shards_done(dataset=dataset):
        return True
    dataset.shard_dir.mkdir(parents=True, exist_ok=True)
    counter = dataset.shard_dir / f".attempts-{index:05d}"
    with _shards_lock(dataset):
        try:
            attempts = int(counter.read_text() or 0)
        except (FileNotFoundError, ValueError):
            attempts = 0
        if attempts >= settings.ALIGNDIFF_JOB_MAX_ATTEMPTS:
            BehaviourDataset.objects.filter(pk=dataset.pk).update(
                status=BehaviourDataset.Status.FAILED,
                error=(
                    f"episode {index}'s generation stopped its worker "
                    f"{attempts} times; it is not tried again"
                ),
            )
            logger.error("dataset %s: episode %d used up its attempts", dataset, index)
            return False
        counter.write_text(str(attempts + 1))
    return True


def dataset_generate_shards_locally(
    *, dataset: BehaviourDataset, indices: Iterable[int], workers: int = 2
) -> None:
    """Generate some shards in this process tree (used by the demo start-up)."""
    from learning.data.generate import generate_shards

    plan = _plan(dataset)
    generate_shards(
        dataset.env, [plan[i] for i in indices], dataset.shard_dir, workers=workers
    )


def _shards_lock(dataset: BehaviourDataset):
    """The lock beside a dataset's shards: merges and attempt counts."""
    return _file_lock(dataset.shard_dir.with_name(dataset.shard_dir.name + ".lock"))


@contextmanager
def _file_lock(path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def dataset_merge(*, dataset: BehaviourDataset, force: bool = False) -> bool:
    """Merge the contiguous prefix of finished shards into the dataset file.

    Returns whether the file grew. Only a prefix is merged so step indices
    already in use by pairs never move. Two workers merging at once serialise
    on a lock file beside the shards.
    """
    from learning.data.datasets import dataset_hash
    from learning.data.generate import merge_shards

    with _shards_lock(dataset):
        dataset.refresh_from_db()
        done = set(dataset_shards_done(dataset=dataset))
        prefix = 0
        while prefix in done:
            prefix += 1
        complete = prefix == dataset.episodes_total
        grew_enough = prefix - dataset.episodes_merged >= MERGE_EVERY_EPISODES
        if prefix <= dataset.episodes_merged or not (complete or grew_enough or force):
            return False
        # `expected=prefix`: shards 0..prefix-1, each required to be there.
        merged = merge_shards(dataset.shard_dir, dataset.file_path, expected=prefix)
        dataset.episodes_merged = prefix
        dataset.steps_merged = int(merged.n_steps)
        dataset.metadata = {
            **dataset.metadata,
            "content_hash": dataset_hash(dataset.file_path),
        }
        if complete:
            dataset.status = BehaviourDataset.Status.READY
        dataset.save(
            update_fields=[
                "episodes_merged",
                "steps_merged",
                "metadata",
                "status",
                "updated_at",
            ]
        )
    logger.info(
        "merged %s: %d episodes, %d steps", dataset.name, prefix, merged.n_steps
    )
    return True


def dataset_after_growth(*, dataset: BehaviourDataset) -> None:
    """Let the studies on a grown dataset take pairs from the new part."""
    for study in dataset.studies.all():
        share = dataset.episodes_merged / max(dataset.episodes_total, 1)
        study_extend_pairs(study=study, upto=int(round(study.n_pairs * share)))
