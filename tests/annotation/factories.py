"""Test data: studies whose pairs have rendered videos, without rendering.

The assignment and labelling code only needs pair and video rows; making
them directly keeps those tests fast. Rendering has its own tests.
"""

from __future__ import annotations

import itertools

from annotation import services
from annotation.models import BehaviourDataset, Pair, Participation, Role, Study, Video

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


def labels_for(study: Study, choice: str = "left") -> dict[str, str]:
    return {a["name"]: choice for a in study.attributes}
