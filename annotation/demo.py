"""The demo study: generated Walker data, a study, its first pair videos, and
the shipped planner (`annotation.demo_files`) with its evaluation and a
questionnaire for the demo evaluator.

Every step reuses what an earlier run built: shards on disk are kept, rows are
looked up by name, videos are found in the content cache, the shipped files
are installed once per manifest.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from django.contrib.auth.models import User
from django.db import transaction
from tqdm import tqdm

from . import services
from .models import (
    BehaviourDataset,
    Job,
    ModelArtifact,
    Questionnaire,
    Role,
    Study,
    Video,
)

DEMO_DATASET = "walker-demo"
DEMO_STUDY = "Walker demo study"
DEMO_QUESTIONNAIRE = "Walker demo questionnaire"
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
    # Std of the DART pushes on the executed actions (0: none; see
    # `learning.data.generate.run_episode`).
    action_noise: float = 0.0
    n_pairs: int = 120
    first_pairs: int = 8
    workers: int = 2
    # The demo questionnaire: a set per (algorithm, attribute).
    questionnaire_algorithms: tuple[str, ...] = ("AlignDiff", "GC")
    questionnaire_attributes: tuple[str, ...] = ("speed", "torso_height")
    # Seconds of motion per video, and before the change: the paper's 5 and
    # 3 s would take about 4 minutes to render here instead of 1.5.
    questionnaire_seconds: float = 2.0
    questionnaire_before_seconds: float = 1.0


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
                action_noise=size.action_noise,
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


def _demo_user(index: int):
    return User.objects.filter(username=DEMO_USERS[index][0]).first()


def demo_planner_install(*, study: Study, folder: Path | None = None) -> ModelArtifact:
    """The shipped evaluation run as a finished job of ``study``, and its
    planner published as a model version; once per manifest.

    Raises `annotation.demo_files.DemoFilesError` when the shipped files do
    not match their manifest.
    """
    from django.utils import timezone

    from .demo_files import DEMO_FILES, check_demo_files
    from .services.evaluation import planner_config
    from .services.training import _publish_artifact

    folder = folder or DEMO_FILES
    manifest = check_demo_files(folder)
    marker = manifest["files"]["planner/diffusion.pt"]["sha256"]
    installed = (
        Job.objects.filter(
            study=study,
            kind=Job.Kind.EVALUATE,
            status=Job.Status.DONE,
            config__demo_files=marker,
            artifact__isnull=False,
        )
        .select_related("artifact")
        .first()
    )
    if installed is not None:
        return installed.artifact
    results = json.loads((folder / "run" / "results.json").read_text())
    now = timezone.now()
    with transaction.atomic():
        job = Job.objects.create(
            kind=Job.Kind.EVALUATE,
            study=study,
            status=Job.Status.QUEUED,
            config={"spec": manifest["spec"], "model": None, "demo_files": marker},
            created_by=_demo_user(0),
        )
        shutil.rmtree(job.work_dir, ignore_errors=True)
        shutil.copytree(folder / "run", job.work_dir)
        summary = {"table": results["table"], "seconds": manifest["seconds"]}
        artifact = _publish_artifact(
            job=job,
            work=folder / "planner",
            kind=ModelArtifact.Kind.PLANNER,
            env=results["env"],
            metrics=summary,
            config={
                **planner_config(job=job, spec=manifest["spec"], results=results),
                "demo_files": marker,
            },
            data_hash=manifest["dataset"]["sha256"],
        )
        Job.objects.filter(pk=job.pk).update(
            status=Job.Status.DONE,
            progress=1.0,
            progress_text="finished",
            metrics={**summary, "artifact": str(artifact)},
            artifact=artifact,
            started_at=now,
            finished_at=now,
            log=(
                f"installed from the demo's shipped files (built by "
                f"{manifest['command']} in {manifest['seconds']:.0f} s)\n"
            ),
        )
    return artifact


def demo_questionnaire_ensure(
    *, study: Study, planner: ModelArtifact, size: DemoSize = DemoSize()
) -> Questionnaire:
    """A small questionnaire of the demo planner, rendered here, open, with
    the demo evaluator entered (so it is on their home page)."""
    from .services.questionnaires import respondent_enter

    questionnaire = Questionnaire.objects.filter(
        study=study, name=DEMO_QUESTIONNAIRE, config__planners=[planner.pk]
    ).first()
    if questionnaire is None:
        algorithms = [
            name
            for name in size.questionnaire_algorithms
            if name in services.planner_algorithms(planner=planner)
        ]
        attributes = [
            name
            for name in size.questionnaire_attributes
            if name in services.planner_attributes(planner=planner)
        ]
        with transaction.atomic():
            questionnaire = services.questionnaire_create(
                study=study,
                name=DEMO_QUESTIONNAIRE,
                planners=[planner],
                algorithms=algorithms,
                attributes=attributes,
                sets_per_cell=1,
                sets_per_evaluator=len(algorithms) * len(attributes),
                seconds=size.questionnaire_seconds,
                before_seconds=size.questionnaire_before_seconds,
                created_by=_demo_user(0),
            )
    if questionnaire.status != Questionnaire.Status.OPEN:
        job = questionnaire.build_job
        if job is not None and job.status == Job.Status.FAILED:
            services.job_resume(job=job)
        print("Rendering the demo questionnaire's video sets ...", flush=True)
        services.job_run_with_bar(job=job, desc="demo questionnaire")
        questionnaire.refresh_from_db()
    evaluator = _demo_user(2)
    if (
        evaluator is not None
        and questionnaire.status == Questionnaire.Status.OPEN
        and not questionnaire.respondents.filter(user=evaluator).exists()
    ):
        respondent_enter(questionnaire=questionnaire, user=evaluator, params={})
    return questionnaire
