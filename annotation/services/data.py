"""Services: the functions that change state. Views and tasks call these."""

from __future__ import annotations

import fcntl
import hashlib
import logging
from collections.abc import Iterable
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
from django.conf import settings
from django.contrib.auth.models import Group, User
from django.core.exceptions import ValidationError
from django.core.validators import URLValidator
from django.db import IntegrityError, models, transaction
from django.utils import timezone

from ..media import media_publish
from ..models import BehaviourDataset, Pair, Role, Study, Video

logger = logging.getLogger(__name__)

# Merge the generated shards into the dataset file whenever this many more
# episodes are ready, so studies can use a growing dataset early.
MERGE_EVERY_EPISODES = 10
# Burned into pair videos; part of each video's cache key.
PAIR_CAPTIONS = ("Left", "Right")
# Segments for pairs start on this grid inside an episode.
SEGMENT_STRIDE = 50


class ServiceError(ValueError):
    """A request the service refuses; the message says what was wrong."""


# --- roles -----------------------------------------------------------------


def roles_ensure() -> None:
    for role in Role:
        Group.objects.get_or_create(name=role.value)


def user_create_with_role(
    *, username: str, password: str, role: Role, superuser: bool = False
) -> User:
    """A user in the role's group. Admins manage the studies they own; only a
    ``superuser`` (also staff, for the Django admin) manages every study."""
    roles_ensure()
    user, created = User.objects.get_or_create(username=username)
    if created:
        user.set_password(password)
    if superuser:
        user.is_staff = True
        user.is_superuser = True
    user.save()
    user.groups.add(Group.objects.get(name=role.value))
    return user


# --- datasets --------------------------------------------------------------


def dataset_create_generated(
    *, name: str, env: str, steps: int, seed: int = 0, episode_steps: int = 500
) -> BehaviourDataset:
    """A dataset row whose file the generator will write, shard by shard."""
    from learning.generate import plan_episodes

    if steps < episode_steps:
        raise ServiceError(
            f"steps must be at least one episode ({episode_steps}), got {steps}"
        )
    plan = plan_episodes(env, total_steps=steps, episode_steps=episode_steps, seed=seed)
    return BehaviourDataset.objects.create(
        name=name,
        env=env,
        path=f"{name}.h5",
        steps_target=sum(spec.steps for spec in plan),
        episodes_total=len(plan),
        seed=seed,
        metadata={"episode_steps": episode_steps, "generator": "mpc"},
    )


def dataset_register_file(
    *, name: str, env: str, path: str, data, seed: int = 0
) -> BehaviourDataset:
    """A ready dataset row for a written file; ``data`` is its loaded
    `BehaviourData`. ``path`` is relative to DATASETS_ROOT, or absolute."""
    from learning.datasets import dataset_hash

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
    from learning.generate import plan_episodes

    return plan_episodes(
        dataset.env,
        total_steps=dataset.steps_target,
        episode_steps=dataset.metadata.get("episode_steps", 500),
        seed=dataset.seed,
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
    from learning.generate import generate_shard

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
    from learning.generate import generate_shards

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
    from learning.datasets import dataset_hash
    from learning.generate import merge_shards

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


# --- studies and pairs -----------------------------------------------------


def default_attributes(env: str) -> list[dict]:
    from learning.attributes import ATTRIBUTES

    return [
        {"name": a.name, "label": a.label, "definition": a.definition}
        for a in ATTRIBUTES[env]
    ]


def study_create(
    *,
    name: str,
    dataset: BehaviourDataset,
    n_pairs: int,
    attributes: list[dict] | None = None,
    initial_pairs: int | None = None,
    segment_length: int = 100,
    labels_per_worker: int = 120,
    overlap: float = 0.1,
    gold_rate: float = 0.05,
    assignment_expiry_minutes: int = 30,
    seed: int = 0,
    pair_selection: str = Study.PairSelection.UNIFORM,
    completion_redirect_url: str = "",
    created_by: User | None = None,
    owner: User | None = None,
) -> Study:
    """Create a study, sample its first pairs and queue their videos.

    ``owner`` (by default ``created_by``) is the admin who manages it.
    """
    name_max = Study._meta.get_field("name").max_length
    if not name.strip() or len(name) > name_max or not name.isprintable():
        raise ServiceError(f"study name must be 1 to {name_max} printable characters")
    completion_redirect_url = (completion_redirect_url or "").strip()
    if completion_redirect_url:
        try:
            URLValidator(schemes=["http", "https"])(completion_redirect_url)
        except ValidationError as exc:
            raise ServiceError(
                f"completion redirect URL is not valid: {completion_redirect_url!r}"
            ) from exc
    if dataset.steps_merged == 0:
        raise ServiceError(f"dataset {dataset.name} has no steps merged yet")
    if pair_selection not in Study.PairSelection.values:
        raise ServiceError(
            f"pair selection must be one of {', '.join(Study.PairSelection.values)}"
        )
    with transaction.atomic():  # a refused study leaves no row behind
        study = Study.objects.create(
            name=name,
            env=dataset.env,
            dataset=dataset,
            attributes=attributes or default_attributes(dataset.env),
            segment_length=segment_length,
            n_pairs=n_pairs,
            labels_per_worker=labels_per_worker,
            overlap=overlap,
            gold_rate=gold_rate,
            assignment_expiry_minutes=assignment_expiry_minutes,
            seed=seed,
            pair_selection=pair_selection,
            completion_redirect_url=completion_redirect_url,
            created_by=created_by,
            owner=owner or created_by,
        )
        study_extend_pairs(study=study, upto=initial_pairs or n_pairs)
    return study


@dataclass(frozen=True)
class _Segments:
    observations: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    starts: np.ndarray
    dt: float


def _load_segments(dataset: BehaviourDataset, length: int) -> _Segments:
    from learning.datasets import load_dataset, segment_starts

    data = load_dataset(dataset.file_path, env=dataset.env)
    return _Segments(
        observations=data.observations,
        qpos=data.qpos,
        qvel=data.qvel,
        starts=segment_starts(data, length, stride=SEGMENT_STRIDE),
        dt=_control_dt(data.metadata, dataset.env),
    )


def _control_dt(metadata: dict, env: str) -> float:
    from learning.quantities import env_spec

    return float(metadata.get("control_timestep", env_spec(env).control_dt))


# A pair is gold when speed and torso height differ by this many thresholds:
# a careful worker cannot get it wrong.
GOLD_MARGIN = 4.0
GOLD_ATTRIBUTES = ("speed", "torso_height", "jump_height", "head_height")


def _is_gold_candidate(env: str, first: dict, second: dict) -> bool:
    from learning.attributes import get_attribute

    names = [n for n in GOLD_ATTRIBUTES if n in first and n in second]
    if len(names) < 2:
        return False
    return all(
        abs(first[n] - second[n]) >= GOLD_MARGIN * get_attribute(env, n).threshold
        for n in names
    )


def _distinct_pair_count(starts: np.ndarray, length: int) -> int:
    """Unordered pairs of segment starts at least ``length`` apart."""
    ordered = np.sort(starts)
    # For each start, how many later starts begin at least `length` after it.
    later = len(ordered) - np.searchsorted(ordered, ordered + length, side="left")
    return int(later.sum())


def study_extend_pairs(*, study: Study, upto: int) -> int:
    """Sample pairs until the study has ``upto`` (at most n_pairs). Returns added.

    A share ``overlap`` of the pairs gets a quota of 3 workers (for
    inter-annotator agreement). Besides these, pairs whose synthetic ground
    truth is clear become gold pairs, up to ``gold_rate`` of the study's size
    (at least 3 when gold is on), which the assignment mixes in at that rate.
    """
    from learning.attributes import pair_labels, segment_attributes

    upto = min(upto, study.n_pairs)
    have = study.pairs.filter(is_gold=False).count()
    if have >= upto:
        return 0
    dataset = study.dataset
    segs = _load_segments(dataset, study.segment_length)
    possible = _distinct_pair_count(segs.starts, study.segment_length)
    if upto > possible:
        raise ServiceError(
            f"dataset {dataset.name} has room for {possible} distinct pairs of "
            f"non-overlapping {study.segment_length}-step segments so far; "
            f"{upto} were asked for"
        )
    rng = np.random.default_rng([study.seed, have])
    taken = set(study.pairs.values_list("first_start", "second_start"))
    next_index = study.pairs.count()
    gold_wanted = (
        max(3, int(round(study.gold_rate * study.n_pairs))) if study.gold_rate else 0
    )
    gold_have = study.pairs.filter(is_gold=True).count()
    values: dict[int, dict] = {}
    L = study.segment_length

    def attrs(start: int) -> dict:
        if start not in values:
            values[start] = segment_attributes(
                study.env,
                segs.qpos[start : start + L],
                segs.qvel[start : start + L],
                segs.dt,
            )
        return values[start]

    need = upto - have
    proposals = _propose_pairs(
        rng,
        segs.starts,
        L,
        taken,
        count=need
        * (
            ACTIVE_POOL_FACTOR
            if study.pair_selection == Study.PairSelection.ACTIVE
            else 1
        )
        + (gold_wanted - gold_have) * 4,
    )
    if study.pair_selection == Study.PairSelection.ACTIVE:
        proposals = _rank_by_disagreement(study, segs, proposals)

    created: list[Pair] = []
    added = 0
    for a, b in proposals:
        if have + added >= upto:
            break
        first, second = attrs(a), attrs(b)
        gold = gold_have < gold_wanted and _is_gold_candidate(study.env, first, second)
        labels = pair_labels(
            study.env,
            segs.qpos[a : a + L],
            segs.qvel[a : a + L],
            segs.qpos[b : b + L],
            segs.qvel[b : b + L],
            segs.dt,
        )
        created.append(
            Pair(
                study=study,
                index=next_index + len(created),
                first_start=a,
                second_start=b,
                quota=3 if (not gold and rng.random() < study.overlap) else 1,
                is_gold=gold,
                synthetic={"first": first, "second": second, "labels": labels},
            )
        )
        if gold:
            gold_have += 1
        else:
            added += 1
    with transaction.atomic():
        Pair.objects.bulk_create(created)
        waiting = Pair.objects.filter(study=study).filter(
            models.Q(video__isnull=True) | models.Q(video_swapped__isnull=True)
        )
        for pair in waiting.order_by("index"):
            pair_videos_ensure(pair=pair, segments=segs)
    return added


# With active selection, candidates are drawn this many times over and the
# ones the attribute model's ensemble disputes most are kept.
ACTIVE_POOL_FACTOR = 10


def _propose_pairs(rng, starts: np.ndarray, length: int, taken: set, *, count: int):
    """Up to ``count`` new pairs of non-overlapping segments, uniformly drawn."""
    proposals: list[tuple[int, int]] = []
    attempts = 0
    while len(proposals) < count and attempts < 50 * count:
        attempts += 1
        a, b = (int(s) for s in rng.choice(starts, size=2, replace=False))
        if (a, b) in taken or (b, a) in taken or abs(a - b) < length:
            continue  # the same pair again, or two overlapping segments
        taken.add((a, b))
        proposals.append((a, b))
    return proposals


def _latest_asm(env: str):
    from .. import models as m

    return m.ModelArtifact.objects.filter(
        kind=m.ModelArtifact.Kind.ASM, env=env
    ).first()


def _rank_by_disagreement(study: Study, segs: _Segments, proposals):
    """Most disputed first, by the newest attribute model; uniform order without one."""
    from learning.active import select_active_pairs
    from learning.asm import load_asm

    artifact = _latest_asm(study.env)
    if artifact is None or not proposals:
        return proposals
    asm = load_asm(Path(settings.MEDIA_ROOT) / artifact.path / "asm.pt")
    L = study.segment_length
    obs1 = np.stack([segs.observations[a : a + L] for a, _ in proposals])  # (N, L, d)
    obs2 = np.stack([segs.observations[b : b + L] for _, b in proposals])  # (N, L, d)
    names = [a["name"] for a in study.attributes if a["name"] in asm.attributes]
    chosen = select_active_pairs(
        asm, obs1, obs2, len(proposals), attributes=names or None
    )
    logger.info("active selection for %s with %s", study, artifact)
    return [proposals[i] for i in chosen.indices]


def _segment_digest(segs: _Segments, starts: Iterable[int], length: int) -> str:
    h = hashlib.sha256()
    for s in starts:
        h.update(np.ascontiguousarray(segs.qpos[s : s + length]).tobytes())
        h.update(np.ascontiguousarray(segs.qvel[s : s + length]).tobytes())
    return h.hexdigest()


def pair_videos_ensure(*, pair: Pair, segments: _Segments | None = None) -> None:
    """Find or create the pair's two videos (both side orders) and queue them."""
    from rendering.cache import video_key
    from rendering.scenes import TRACKING_CAMERA

    study = pair.study
    segs = segments or _load_segments(study.dataset, study.segment_length)
    L = study.segment_length
    for field, starts in (
        ("video", (pair.first_start, pair.second_start)),
        ("video_swapped", (pair.second_start, pair.first_start)),
    ):
        source_hash = _segment_digest(segs, starts, L)
        key = video_key(
            dataset_hash=source_hash,
            segments=tuple((s, L) for s in starts),
            env=study.env,
            camera=TRACKING_CAMERA,
            width=study.video_width,
            height=study.video_height,
            kind="pair",
            captions=PAIR_CAPTIONS,
        )
        video = video_get_or_queue(
            key=key,
            kind=Video.Kind.PAIR,
            dataset=study.dataset,
            source_hash=source_hash,
            segments=[[s, L] for s in starts],
            width=study.video_width,
            height=study.video_height,
        )
        setattr(pair, field, video)
    pair.save(update_fields=["video", "video_swapped"])


def video_get_or_queue(
    *,
    key: str,
    kind: str,
    dataset: BehaviourDataset,
    source_hash: str,
    segments: list[list[int]],
    width: int,
    height: int,
) -> Video:
    from .. import tasks

    try:
        with transaction.atomic():
            video, created = Video.objects.get_or_create(
                key=key,
                defaults={
                    "kind": kind,
                    "dataset": dataset,
                    "source_hash": source_hash,
                    "segments": segments,
                    "width": width,
                    "height": height,
                },
            )
    except IntegrityError:  # a concurrent request created it first
        video, created = Video.objects.get(key=key), False
    if created or (
        video.status == Video.Status.FAILED
        and video.render_attempts < settings.ALIGNDIFF_JOB_MAX_ATTEMPTS
    ):
        # Robust: with the broker away the video stays queued and the sweep
        # (services/jobs.py, lost_work_requeue) sends it once it is back.
        transaction.on_commit(lambda: tasks.render_video.delay(video.pk), robust=True)
    return video


def time_limit_reason(*, queue: str) -> str:
    """Why a task stopped at its queue's time limit (a SoftTimeLimitExceeded)."""
    limit = settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S[queue]
    return f"it ran past the {queue} queue's time limit of {limit:g} s"


def _render_claim_lost_before() -> datetime:
    """A render claimed before this has lost its worker: no render outlives
    the render queue's hard time limit."""
    limit = settings.ALIGNDIFF_QUEUE_TIME_LIMITS_S["render"]
    return timezone.now() - timedelta(seconds=limit)


def _rendering_lost() -> models.Q:
    return models.Q(status=Video.Status.RENDERING) & (
        models.Q(claimed_at__lt=_render_claim_lost_before())
        | models.Q(claimed_at__isnull=True)
    )


def _video_claim(video: Video) -> bool:
    """Take the video for this render: queued, failed, rendering by a worker
    that is gone, or ready without a file, with attempts left. One conditional
    UPDATE, so of two deliveries (or a delivery and the sweep's) at most one
    renders it."""
    return bool(
        Video.objects.filter(
            models.Q(status__in=[Video.Status.QUEUED, Video.Status.FAILED])
            | models.Q(status=Video.Status.READY, file="")
            | _rendering_lost(),
            pk=video.pk,
            render_attempts__lt=settings.ALIGNDIFF_JOB_MAX_ATTEMPTS,
        ).update(
            status=Video.Status.RENDERING,
            claimed_at=timezone.now(),
            render_attempts=models.F("render_attempts") + 1,
            error="",
        )
    )


def _video_fail_if_used_up(*, video: Video) -> bool:
    """Fail a video whose render workers all died and whose attempts are used
    up (it would otherwise be rendered again for ever). True if it failed."""
    attempts = settings.ALIGNDIFF_JOB_MAX_ATTEMPTS
    return bool(
        Video.objects.filter(
            _rendering_lost(),
            pk=video.pk,
            render_attempts__gte=attempts,
        ).update(
            status=Video.Status.FAILED,
            error=f"its render worker died {attempts} times",
        )
    )


def video_requeue_lost() -> list[int]:
    """Videos whose render lost its worker, back to queued (their attempts
    were counted when claimed), or failed once their attempts are used up.
    Returns the ids queued again; the caller sends them."""
    requeued = []
    for video in Video.objects.filter(_rendering_lost()):
        if _video_fail_if_used_up(video=video):
            logger.warning("video %s failed: its render workers died", video.pk)
        elif (
            Video.objects.filter(_rendering_lost(), pk=video.pk)
            .filter(render_attempts__lt=settings.ALIGNDIFF_JOB_MAX_ATTEMPTS)
            .update(status=Video.Status.QUEUED)
        ):
            requeued.append(video.pk)
    return requeued


def video_render(*, video: Video) -> Video:
    """Render a queued video into MEDIA_ROOT (or find it in the cache).

    Does nothing when the video is ready, being rendered by another worker,
    or failed with its attempts used up."""
    from celery.exceptions import SoftTimeLimitExceeded

    from learning.datasets import load_dataset
    from rendering.cache import render_pair_cached

    if video.status == Video.Status.READY and video.file:
        return video
    if not _video_claim(video):
        _video_fail_if_used_up(video=video)
        video.refresh_from_db()
        logger.info("video %s is %s; not rendering it here", video.pk, video.status)
        return video
    try:
        data = load_dataset(video.dataset.file_path, env=video.dataset.env)
        (a, la), (b, lb) = video.segments
        path = render_pair_cached(
            Path(settings.MEDIA_ROOT) / "videos",
            dataset_hash=video.source_hash,
            env_name=video.dataset.env,
            left_start=a,
            right_start=b,
            left=(data.qpos[a : a + la], data.qvel[a : a + la]),
            right=(data.qpos[b : b + lb], data.qvel[b : b + lb]),
            width=video.width,
            height=video.height,
            captions=PAIR_CAPTIONS,
        )
        if Path(path).stem != video.key:
            raise RuntimeError(
                f"the render cache named video {video.pk} {Path(path).stem}, "
                f"not its key {video.key}"
            )
        # To the bucket, when the media storage is one (annotation/media.py).
        media_publish(relative_path=str(Path(path).relative_to(settings.MEDIA_ROOT)))
    except Exception as exc:
        error = (
            time_limit_reason(queue="render")
            if isinstance(exc, SoftTimeLimitExceeded)
            else f"{type(exc).__name__}: {exc}"
        )
        Video.objects.filter(pk=video.pk).update(
            status=Video.Status.FAILED, error=error
        )
        raise
    video.file = str(Path(path).relative_to(settings.MEDIA_ROOT))
    video.status = Video.Status.READY
    video.error = ""
    video.duration_s = max(la, lb) / 30.0
    video.rendered_at = timezone.now()
    video.save(update_fields=["file", "status", "error", "duration_s", "rendered_at"])
    return video
