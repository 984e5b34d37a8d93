"""Selectors: functions that read. Views and templates get their data here."""

from __future__ import annotations

from django.contrib.auth.models import User
from django.db.models import Count, Q

from . import services
from .models import BehaviourDataset, Role, Study, Video


def user_is_admin(user: User) -> bool:
    return user.is_authenticated and (
        user.is_superuser or user.groups.filter(name=Role.ADMIN.value).exists()
    )


def studies_for_admin(*, user: User):
    return Study.objects.select_related("dataset").annotate(
        pairs_total=Count("pairs"),
        videos_ready=Count("pairs", filter=Q(pairs__video__status=Video.Status.READY)),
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
    counts = dict(
        study.pairs.values_list("video__status").annotate(n=Count("id")).order_by()
    )
    ready = counts.get(Video.Status.READY, 0)
    total = sum(counts.values())
    return {
        "study": study.pk,
        "dataset": dataset_progress(dataset=study.dataset),
        "videos": {
            "ready": ready,
            "failed": counts.get(Video.Status.FAILED, 0),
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
