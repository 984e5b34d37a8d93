"""Studies and their pairs: sampling, gold pairs, active selection."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
from django.conf import settings
from django.contrib.auth.models import User
from django.core.exceptions import ValidationError
from django.core.validators import URLValidator
from django.db import models, transaction

from ..models import BehaviourDataset, Pair, Study
from .errors import ServiceError
from .segments import _load_segments, _Segments
from .videos import pair_videos_ensure

logger = logging.getLogger(__name__)


def default_attributes(env: str) -> list[dict]:
    from learning.data.attributes import ATTRIBUTES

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


# A pair is gold when speed and torso height differ by this many thresholds:
# a careful worker cannot get it wrong.
GOLD_MARGIN = 4.0
GOLD_ATTRIBUTES = ("speed", "torso_height", "jump_height", "head_height")


def _is_gold_candidate(env: str, first: dict, second: dict) -> bool:
    from learning.data.attributes import get_attribute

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
    from learning.data.attributes import pair_labels, segment_attributes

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
    from learning.labels.active import select_active_pairs
    from learning.models.asm import load_asm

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
