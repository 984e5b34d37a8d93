"""Selectors: functions that read. Views and templates get their data here."""

from __future__ import annotations

from django.contrib.auth.models import User
from django.db.models import Count, Q

from . import services
from .models import Assignment, BehaviourDataset, Participation, Role, Study, Video


def user_is_admin(user: User) -> bool:
    return user.is_authenticated and (
        user.is_superuser or user.groups.filter(name=Role.ADMIN.value).exists()
    )


_PAIR_READY = Q(pairs__video__status=Video.Status.READY) & Q(
    pairs__video_swapped__status=Video.Status.READY
)


def studies_for_admin(*, user: User):
    return Study.objects.select_related("dataset").annotate(
        pairs_total=Count("pairs", distinct=True),
        videos_ready=Count("pairs", filter=_PAIR_READY, distinct=True),
    )


def dataset_progress(*, dataset: BehaviourDataset) -> dict:
    done = len(services.dataset_shards_done(dataset=dataset))
    total = dataset.episodes_total
    return {
        "name": dataset.name,
        "env": dataset.env,
        "status": dataset.status,
        "episodes_done": done,
        "episodes_total": total,
        "episodes_merged": dataset.episodes_merged,
        "steps_merged": dataset.steps_merged,
        "steps_target": dataset.steps_target,
        "fraction": done / total if total else 1.0,
        "error": dataset.error,
    }


def study_progress(*, study: Study) -> dict:
    pairs = study.pairs.all()
    total = pairs.count()
    ready = pairs.filter(
        video__status=Video.Status.READY, video_swapped__status=Video.Status.READY
    ).count()
    failed = pairs.filter(
        Q(video__status=Video.Status.FAILED)
        | Q(video_swapped__status=Video.Status.FAILED)
    ).count()
    return {
        "study": study.pk,
        "dataset": dataset_progress(dataset=study.dataset),
        # Pairs whose two videos (both side orders) are rendered.
        "videos": {
            "ready": ready,
            "failed": failed,
            "total": total,
            "target": study.n_pairs,
            "fraction": ready / total if total else 0.0,
        },
    }


def study_pairs_with_videos(*, study: Study, limit: int = 12):
    return (
        study.pairs.select_related("video")
        .filter(video__status=Video.Status.READY)
        .order_by("index")[:limit]
    )


def participations_of(*, user: User):
    """The studies a worker has joined, with how far they got (their own only)."""
    return (
        Participation.objects.filter(user=user)
        .select_related("study")
        .annotate(
            done=Count(
                "assignments", filter=Q(assignments__status=Assignment.Status.SUBMITTED)
            )
        )
        .order_by("-created_at")
    )


def participation_done_count(*, participation: Participation) -> int:
    """Label sets the worker has stored (the server's count, not the page's)."""
    return participation.assignments.filter(status=Assignment.Status.SUBMITTED).count()


def job_status(*, job) -> dict:
    from django.conf import settings

    from .services.jobs import job_is_stale

    curves = next(iter(sorted(job.work_dir.glob("*.curves.png"))), job.work_dir / "-")
    return {
        "id": job.pk,
        "kind": job.kind,
        "status": job.status,
        "progress": job.progress,
        "progress_text": job.progress_text,
        "metrics": job.metrics,
        "error": job.error,
        "log": job.log[-5000:],
        "finished": job.finished,
        "stale": job_is_stale(job=job),
        "cancel_requested": job.cancel_requested,
        "curves_url": (
            settings.MEDIA_URL
            + str(curves.relative_to(settings.MEDIA_ROOT))
            + f"?v={int(curves.stat().st_mtime)}"
            if curves.is_file()
            else ""
        ),
        "artifact": str(job.artifact) if job.artifact_id else "",
    }


def study_jobs(*, study):
    return study.jobs.select_related("artifact").order_by("-created_at")[:20]
