"""Test data: studies whose pairs have rendered videos, without rendering.

The assignment and labelling code only needs pair and video rows; making
them directly keeps those tests fast. Rendering has its own tests.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from django.conf import settings

from annotation import services
from annotation.models import (
    BehaviourDataset,
    Job,
    ModelArtifact,
    Pair,
    Participation,
    PlaygroundSession,
    Role,
    Study,
    Video,
)

_ids = itertools.count()


def make_study(
    *,
    n_pairs: int = 10,
    overlap_pairs: int = 0,
    gold_pairs: int = 0,
    labels_per_worker: int = 5,
    gold_rate: float = 0.0,
    expiry_minutes: int = 30,
    attributes: tuple[str, ...] = ("speed", "torso_height"),
    owner=None,
) -> Study:
    n = next(_ids)
    dataset = BehaviourDataset.objects.create(
        name=f"factory-{n}",
        env="walker",
        path=f"factory-{n}.h5",
        status=BehaviourDataset.Status.READY,
        steps_target=100_000,
        episodes_total=1,
        episodes_merged=1,
        steps_merged=100_000,
    )
    labels = {"speed": "Speed", "torso_height": "Torso height", "stride": "Stride"}
    study = Study.objects.create(
        name=f"Study {n}",
        env="walker",
        dataset=dataset,
        attributes=[
            {"name": a, "label": labels.get(a, a), "definition": f"how much {a}"}
            for a in attributes
        ],
        n_pairs=n_pairs,
        labels_per_worker=labels_per_worker,
        gold_rate=gold_rate,
        assignment_expiry_minutes=expiry_minutes,
        owner=owner,
    )
    for i in range(n_pairs + gold_pairs):
        first, second = 200 * i, 200 * i + 100
        videos = [
            Video.objects.create(
                key=f"{n:04d}-{i:05d}-{side}",
                kind=Video.Kind.PAIR,
                dataset=dataset,
                source_hash="x",
                segments=[[first, 100], [second, 100]][:: 1 if side == "a" else -1],
                width=320,
                height=240,
                status=Video.Status.READY,
                file=f"videos/{n}-{i}-{side}.mp4",
            )
            for side in "ab"
        ]
        gold = i >= n_pairs
        Pair.objects.create(
            study=study,
            index=i,
            first_start=first,
            second_start=second,
            video=videos[0],
            video_swapped=videos[1],
            quota=3 if i < overlap_pairs else 1,
            is_gold=gold,
            synthetic={"labels": {"speed": "left", "torso_height": "right"}}
            if gold
            else {},
        )
    return study


def make_worker(
    study: Study, name: str | None = None, *, consented: bool = True
) -> Participation:
    user = services.user_create_with_role(
        username=name or f"worker-{next(_ids)}",
        password="pw-12345678",
        role=Role.ANNOTATOR,
    )
    participation = services.participation_enter(
        study=study, user=user, params={}, via="code"
    )
    if consented:
        services.participation_consent(participation=participation)
        services.participation_instructions_seen(participation=participation)
    return participation


def make_admin(name: str, *, superuser: bool = False, owns=()):
    """A study admin (owning ``owns``), or a superuser who manages every study."""
    user = services.user_create_with_role(
        username=name, password="pw-12345678", role=Role.ADMIN, superuser=superuser
    )
    Study.objects.filter(pk__in=[study.pk for study in owns]).update(owner=user)
    return user


def labels_for(study: Study, choice: str = "left") -> dict[str, str]:
    return {a["name"]: choice for a in study.attributes}


def _media_file(relative: str) -> str:
    path = Path(settings.MEDIA_ROOT) / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"\x89PNG test")
    return relative


def _artifact(study: Study, kind: str, name: str, **fields) -> ModelArtifact:
    version = ModelArtifact.objects.filter(kind=kind, env=study.env).count() + 1
    return ModelArtifact.objects.create(
        kind=kind,
        env=study.env,
        version=version,
        study=study,
        path=f"models/{kind}/{study.env}/v{version}-{name}",
        data_hash="x",
        **fields,
    )


def make_world() -> dict:
    """One of everything, for the access and bad-input tests.

    A study owned by ``owner`` with a worker (``participation``, an account
    with a password) who has an active assignment, a platform worker, an
    invitation, an attribute model, a planner, a queued and a finished job, a
    playground run and media files; and another study owned by
    ``other_admin`` with its own worker, assignment, model and job. ``users``
    maps each role of the access matrix to its user.
    """
    study = make_study(n_pairs=3, labels_per_worker=3)
    other_study = make_study(n_pairs=2)
    owner = make_admin("owner", owns=[study])
    other_admin = make_admin("other-admin", owns=[other_study])
    participation = make_worker(study, "annie")
    other_worker = make_worker(other_study, "olga")
    artifact = _artifact(study, ModelArtifact.Kind.ASM, "world")
    planner = _artifact(
        study,
        ModelArtifact.Kind.PLANNER,
        "world",
        metrics={"attributes": ["speed", "torso_height"]},
    )
    job = Job.objects.create(
        kind=Job.Kind.TRAIN_ASM, study=study, config={}, created_by=owner
    )
    finished_job = Job.objects.create(
        kind=Job.Kind.TRAIN_ASM, study=study, status=Job.Status.DONE, config={}
    )
    playground = PlaygroundSession.objects.create(
        study=study,
        artifact=planner,
        created_by=owner,
        status=PlaygroundSession.Status.RUNNING,
    )
    playground.media_dir.mkdir(parents=True, exist_ok=True)
    (playground.media_dir / "frame.jpg").write_bytes(b"\xff\xd8 test")
    job_dir = job.work_dir.relative_to(settings.MEDIA_ROOT)
    return {
        "study": study,
        "other_study": other_study,
        "users": {
            "annotator": participation.user,
            "evaluator": services.user_create_with_role(
                username="eve", password="pw-12345678", role=Role.EVALUATOR
            ),
            "owner": owner,
            "other_admin": other_admin,
            "superuser": make_admin("root", superuser=True),
        },
        "participation": participation,
        "other_worker": other_worker,
        "platform_worker": services.participation_enter(
            study=study, user=None, params={}, via="code"
        ),
        "assignment": services.assignment_next(participation=participation).assignment,
        "other_assignment": services.assignment_next(
            participation=other_worker
        ).assignment,
        "invitation": services.invitation_create(study=study, max_uses=100),
        "artifact": artifact,
        "other_artifact": _artifact(other_study, ModelArtifact.Kind.ASM, "other"),
        "planner": planner,
        "job": job,
        "finished_job": finished_job,
        "other_job": Job.objects.create(
            kind=Job.Kind.TRAIN_ASM, study=other_study, config={}
        ),
        "playground": playground,
        "video_file": _media_file("videos/world.mp4"),
        "model_file": _media_file(f"{artifact.path}/asm.curves.png"),
        "job_file": _media_file(f"{job_dir}/asm.curves.png"),
    }
