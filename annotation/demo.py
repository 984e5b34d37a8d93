"""The demo study: generated Walker data, a study, its first pair videos.

Every step reuses what an earlier run built: shards on disk are kept, rows are
looked up by name, videos are found in the content cache.
"""

from __future__ import annotations

from dataclasses import dataclass

from django.contrib.auth.models import User
from django.db import transaction
from tqdm import tqdm

from . import services
from .models import BehaviourDataset, Role, Study, Video

DEMO_DATASET = "walker-demo"
DEMO_STUDY = "Walker demo study"
DEMO_USERS = (
    ("admin", "aligndiff-admin", Role.ADMIN),
    ("annotator", "aligndiff-annotator", Role.ANNOTATOR),
    ("evaluator", "aligndiff-evaluator", Role.EVALUATOR),
)


@dataclass(frozen=True)
class DemoSize:
    steps: int = 50_000
    episode_steps: int = 500
    first_episodes: int = 4
    n_pairs: int = 120
    first_pairs: int = 8
    workers: int = 2


def demo_users_ensure() -> list[tuple[str, str, str]]:
    for username, password, role in DEMO_USERS:
        services.user_create_with_role(username=username, password=password, role=role)
    return [(u, p, r.label) for u, p, r in DEMO_USERS]


def demo_build(*, size: DemoSize = DemoSize(), render_first: bool = True) -> Study:
    """Build (or find) the demo dataset's first part, the study and first videos."""
    with transaction.atomic():
        dataset = BehaviourDataset.objects.filter(name=DEMO_DATASET).first()
        if dataset is None:
            dataset = services.dataset_create_generated(
                name=DEMO_DATASET,
                env="walker",
                steps=size.steps,
                episode_steps=size.episode_steps,
            )
    first = range(min(size.first_episodes, dataset.episodes_total))
    done = set(services.dataset_shards_done(dataset=dataset))
    missing = [i for i in first if i not in done]
    if missing:
        print(f"Generating the first {len(missing)} demo episodes ...", flush=True)
        services.dataset_generate_shards_locally(
            dataset=dataset, indices=missing, workers=size.workers
        )
    if dataset.episodes_merged < len(first):
        services.dataset_merge(dataset=dataset, force=True)
        dataset.refresh_from_db()

    # The demo admin owns the demo study (also one built before ownership).
    owner = User.objects.filter(username=DEMO_USERS[0][0]).first()
    with transaction.atomic():
        study = Study.objects.filter(name=DEMO_STUDY, dataset=dataset).first()
        if study is None:
            study = services.study_create(
                name=DEMO_STUDY,
                dataset=dataset,
                n_pairs=size.n_pairs,
                initial_pairs=size.first_pairs,
                owner=owner,
            )
        elif study.owner_id is None and owner is not None:
            study.owner = owner
            study.save(update_fields=["owner"])
    if render_first:
        first_pairs = study.pairs.filter(is_gold=False).order_by("index")[
            : size.first_pairs
        ]
        gold = study.pairs.filter(is_gold=True).order_by("index")
        waiting = [
            video
            for pair in [*first_pairs, *gold]
            for video in (pair.video, pair.video_swapped)
            if video is not None and video.status != Video.Status.READY
        ]
        for video in tqdm(waiting, desc="first pair videos", unit="video"):
            services.video_render(video=video)
    return study


def demo_queue_rest(*, study: Study) -> int:
    """Queue the remaining episodes and any unrendered video for the worker."""
    from . import tasks

    with transaction.atomic():
        queued = services.dataset_enqueue_missing_shards(dataset=study.dataset)
        for video in (
            Video.objects.filter(pairs__study=study)
            .exclude(status=Video.Status.READY)
            .distinct()
        ):
            transaction.on_commit(lambda pk=video.pk: tasks.render_video.delay(pk))
    return queued
