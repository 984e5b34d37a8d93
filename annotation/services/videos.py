"""Pair videos: finding or queueing them, claiming and rendering them."""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Iterable
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np
from django.conf import settings
from django.db import IntegrityError, models, transaction
from django.utils import timezone

from ..media import media_publish
from ..models import BehaviourDataset, Pair, Video
from .segments import _load_segments, _Segments

logger = logging.getLogger(__name__)

# Burned into pair videos; part of each video's cache key.
PAIR_CAPTIONS = ("Left", "Right")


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

    from learning.data.datasets import load_dataset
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
