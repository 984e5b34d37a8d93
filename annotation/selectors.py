"""Selectors: functions that read. Views and templates get their data here."""

from __future__ import annotations

import posixpath

from django.contrib.auth.models import User
from django.db.models import Count, Q

from . import services
from .models import (
    Assignment,
    BehaviourDataset,
    Job,
    ModelArtifact,
    Participation,
    Role,
    Study,
    Video,
)


def user_is_admin(user: User) -> bool:
    return user.is_authenticated and (
        user.is_superuser or user.groups.filter(name=Role.ADMIN.value).exists()
    )


# --- what an admin may manage ------------------------------------------------
#
# A study is managed by its owner and by superusers; everything hanging off a
# study (jobs, exports, invitations, workers, models) follows the study. The
# views look objects up through these querysets, so another study's admin
# gets the same 404 as for an id that does not exist.


def studies_manageable_by(*, user: User):
    if not user_is_admin(user):
        return Study.objects.none()
    if user.is_superuser:
        return Study.objects.all()
    return Study.objects.filter(owner=user)


def jobs_manageable_by(*, user: User):
    """Jobs of the studies the user manages (jobs without a study: superusers)."""
    if user.is_authenticated and user.is_superuser:
        return Job.objects.all()
    return Job.objects.filter(study__in=studies_manageable_by(user=user))


def model_artifacts_usable_by(*, user: User):
    """Trained models of the studies the user manages."""
    if user.is_authenticated and user.is_superuser:
        return ModelArtifact.objects.all()
    return ModelArtifact.objects.filter(study__in=studies_manageable_by(user=user))


def media_visible_to(*, user: User, path: str) -> bool:
    """Whether a logged-in user may read a file under MEDIA_ROOT.

    Pair videos (``videos/``) are for everyone logged in: annotators watch
    them. Job folders (``jobs/<id>-<stamp>/``) and model versions
    (``models/<kind>/<env>/<folder>/``) belong to their study's admins.
    Anything else is for superusers only.
    """
    if not user.is_authenticated:
        return False
    # As the file will be opened: "videos/../models/..." is a model file.
    normalised = posixpath.normpath(path)
    if normalised.startswith(("/", "..")):
        return False
    parts = normalised.split("/")
    if parts[0] == "videos":
        return True
    if user.is_superuser:
        return True
    if parts[0] == "jobs" and len(parts) >= 3:
        job_id = parts[1].split("-", 1)[0]
        return job_id.isdigit() and (
            jobs_manageable_by(user=user).filter(pk=int(job_id)).exists()
        )
    if parts[0] == "models" and len(parts) >= 5:
        folder = "/".join(parts[:4])
        return model_artifacts_usable_by(user=user).filter(path=folder).exists()
    return False


_PAIR_READY = Q(pairs__video__status=Video.Status.READY) & Q(
    pairs__video_swapped__status=Video.Status.READY
)


def studies_for_admin(*, user: User):
    return (
        studies_manageable_by(user=user)
        .select_related("dataset")
        .annotate(
            pairs_total=Count("pairs", distinct=True),
            videos_ready=Count("pairs", filter=_PAIR_READY, distinct=True),
        )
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
