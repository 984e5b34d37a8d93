"""Selectors for label quality: agreement with the scripts and between people.

The measures follow the paper's appendix table "Agreement of the annotators":

* **Agreement (gt)**: the share of human labels equal to the synthetic label
  (the attribute script's comparison), over pairs whose ``synthetic.labels``
  has the attribute. **Masked agreement (gt)** is the same after leaving out
  every label where the worker or the script said Equal.
* **Agreement (inter)**: on overlap pairs (non-gold pairs with at least three
  submitted label sets), the share of pairs where every worker gave the same
  label. **Masked agreement (inter)** leaves out the pairs where anyone said
  Equal. Gold pairs are left out: they are chosen to be obvious and every
  worker sees them, which would flatter the figure.
* **Krippendorff's alpha** (nominal, labels -1/0/+1) on the same overlap
  pairs, from the ``krippendorff`` package: chance-corrected, so a study where
  everyone answers Equal does not look reliable.

Only non-excluded workers count unless ``include_excluded`` is set. Every
share comes with its count (:class:`Share`); a measure with nothing to count
is ``None`` and the dashboard shows "–".
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from dataclasses import dataclass

import krippendorff
import numpy as np

from .models import Assignment, Label, Participation, Study

# A synthetic label word and the Label.preference it stands for.
SCRIPT_PREFERENCE = {"left": 1, "equal": 0, "right": -1}
# Label sets a pair needs to count for inter-annotator agreement.
MIN_OVERLAP_LABEL_SETS = 3


@dataclass(frozen=True)
class Share:
    """``agree`` of ``n`` counted items; ``value`` is None when ``n`` is 0."""

    agree: int
    n: int

    @property
    def value(self) -> float | None:
        return self.agree / self.n if self.n else None

    @property
    def percent(self) -> float | None:
        return None if self.n == 0 else 100.0 * self.agree / self.n

    def as_dict(self) -> dict:
        return {"agree": self.agree, "n": self.n, "value": self.value}


@dataclass(frozen=True)
class AttributeQuality:
    name: str
    label: str
    gt: Share | None  # None: no pair has a synthetic label for it
    gt_masked: Share | None
    inter: Share | None  # None: no overlap pair yet
    inter_masked: Share | None
    alpha: float | None  # None: no overlap pair, or only one value ever given
    overlap_pairs: int

    def as_dict(self) -> dict:
        def share(s: Share | None):
            return None if s is None else s.as_dict()

        return {
            "name": self.name,
            "label": self.label,
            "gt": share(self.gt),
            "gt_masked": share(self.gt_masked),
            "inter": share(self.inter),
            "inter_masked": share(self.inter_masked),
            "alpha": self.alpha,
            "overlap_pairs": self.overlap_pairs,
        }


@dataclass(frozen=True)
class WorkerQuality:
    participation_id: int
    username: str
    prolific_pid: str
    label_sets: int  # submitted label sets (pairs), gold included
    gold: Share  # judgements on gold pairs equal to the script, all scripted attrs
    median_time_ms: float | None  # time_on_task_ms, else server_time_ms
    flagged_fast: int
    excluded: bool
    excluded_reason: str
    # Dawid-Skene's estimate of the chance that the worker gives the true
    # class (learning.labels.aggregation), from every label set; None without labels.
    skill: float | None = None

    @property
    def median_time_s(self) -> float | None:
        return None if self.median_time_ms is None else self.median_time_ms / 1000

    def as_dict(self) -> dict:
        return {
            "participation_id": self.participation_id,
            "username": self.username,
            "prolific_pid": self.prolific_pid,
            "label_sets": self.label_sets,
            "gold": self.gold.as_dict(),
            "median_time_ms": self.median_time_ms,
            "flagged_fast": self.flagged_fast,
            "excluded": self.excluded,
            "excluded_reason": self.excluded_reason,
            "skill": self.skill,
        }


@dataclass(frozen=True)
class StudyQuality:
    study_id: int
    include_excluded: bool
    attributes: list[AttributeQuality]
    workers: list[WorkerQuality]
    label_sets: int  # counted label sets (of the workers counted)
    label_sets_excluded: int  # label sets of excluded workers, always stored
    overlap_pairs: int

    def table_rows(self) -> list[tuple[str, str, list]]:
        """The paper's table: (title, kind, one cell per attribute), where a
        cell is a :class:`Share`, an alpha (float) or None ("–")."""
        a = self.attributes
        return [
            ("Agreement (gt)", "share", [x.gt for x in a]),
            ("Masked agreement (gt)", "share", [x.gt_masked for x in a]),
            ("Agreement (inter)", "share", [x.inter for x in a]),
            ("Masked agreement (inter)", "share", [x.inter_masked for x in a]),
            ("Krippendorff's alpha (inter)", "alpha", [x.alpha for x in a]),
        ]

    def as_dict(self) -> dict:
        return {
            "study_id": self.study_id,
            "include_excluded": self.include_excluded,
            "attributes": [a.as_dict() for a in self.attributes],
            "workers": [w.as_dict() for w in self.workers],
            "label_sets": self.label_sets,
            "label_sets_excluded": self.label_sets_excluded,
            "overlap_pairs": self.overlap_pairs,
        }


@dataclass
class _LabelSet:
    assignment_id: int
    pair_id: int
    participation_id: int
    is_gold: bool
    synthetic: dict  # attribute -> "left" | "equal" | "right"
    preferences: dict  # attribute -> -1 | 0 | 1 (first segment stronger: +1)


def _label_sets(study: Study) -> list[_LabelSet]:
    """Every submitted label set of the study, excluded workers included."""
    assignments = (
        Assignment.objects.filter(
            participation__study=study, status=Assignment.Status.SUBMITTED
        )
        .select_related("pair")
        .order_by("submitted_at", "pk")
    )
    sets = {
        a.pk: _LabelSet(
            assignment_id=a.pk,
            pair_id=a.pair_id,
            participation_id=a.participation_id,
            is_gold=a.is_gold,
            synthetic=(a.pair.synthetic or {}).get("labels", {}) or {},
            preferences={},
        )
        for a in assignments
    }
    labels = Label.objects.filter(assignment_id__in=list(sets)).values_list(
        "assignment_id", "attribute", "preference"
    )
    for assignment_id, attribute, preference in labels:
        sets[assignment_id].preferences[attribute] = preference
    return list(sets.values())


def nominal_alpha(reliability: np.ndarray) -> float | None:
    """Krippendorff's alpha (nominal) of a (raters, units) matrix, NaN = missing.

    None when it is undefined: no unit with two values, or one value only
    (no disagreement is possible, so no expected disagreement to correct by).
    """
    values = reliability[~np.isnan(reliability)]
    pairable = (np.sum(~np.isnan(reliability), axis=0) >= 2).any()
    if not pairable or len(np.unique(values)) < 2:
        return None
    return float(
        krippendorff.alpha(reliability_data=reliability, level_of_measurement="nominal")
    )


def _attribute_quality(
    name: str, label: str, counted: list[_LabelSet]
) -> AttributeQuality:
    # Agreement with the script.
    scripted = [
        (s.preferences[name], SCRIPT_PREFERENCE[s.synthetic[name]])
        for s in counted
        if name in s.synthetic
        and s.synthetic[name] in SCRIPT_PREFERENCE
        and name in s.preferences
    ]
    if scripted:
        gt = Share(sum(h == g for h, g in scripted), len(scripted))
        masked = [(h, g) for h, g in scripted if h != 0 and g != 0]
        gt_masked = Share(sum(h == g for h, g in masked), len(masked))
    else:
        gt = gt_masked = None

    # Agreement between people on overlap pairs.
    by_pair: dict[int, list[int]] = defaultdict(list)
    for s in counted:
        if not s.is_gold and name in s.preferences:
            by_pair[s.pair_id].append(s.preferences[name])
    units = [v for v in by_pair.values() if len(v) >= MIN_OVERLAP_LABEL_SETS]
    if units:
        inter = Share(sum(len(set(v)) == 1 for v in units), len(units))
        no_equal = [v for v in units if 0 not in v]
        inter_masked = Share(sum(len(set(v)) == 1 for v in no_equal), len(no_equal))
        # Rows are rater slots, not workers: nominal alpha depends only on
        # the values within each unit, and slots keep the matrix small.
        width = max(len(v) for v in units)
        matrix = np.full((width, len(units)), np.nan)
        for j, values in enumerate(units):
            matrix[: len(values), j] = values
        alpha = nominal_alpha(matrix)
    else:
        inter = inter_masked = None
        alpha = None
    return AttributeQuality(
        name=name,
        label=label,
        gt=gt,
        gt_masked=gt_masked,
        inter=inter,
        inter_masked=inter_masked,
        alpha=alpha,
        overlap_pairs=len(units),
    )


def _gold_share(sets: list[_LabelSet], attributes: list[str]) -> Share:
    judged = [
        (s.preferences[a], SCRIPT_PREFERENCE[s.synthetic[a]])
        for s in sets
        if s.is_gold
        for a in attributes
        if a in s.synthetic
        and a in s.preferences
        and s.synthetic[a] in SCRIPT_PREFERENCE
    ]
    return Share(sum(h == g for h, g in judged), len(judged))


def worker_skills(sets: list[_LabelSet], names: list[str]) -> dict[int, float]:
    """Each worker's Dawid-Skene skill over the label sets that judge every
    attribute, gold pairs' script labels fixed (see learning.labels.aggregation)."""
    from learning.labels.aggregation import dawid_skene

    whole = [s for s in sets if all(n in s.preferences for n in names)]
    if not whole or not names:
        return {}
    gold = {
        s.pair_id: np.array([SCRIPT_PREFERENCE[s.synthetic[n]] for n in names])
        for s in whole
        if s.is_gold and all(s.synthetic.get(n) in SCRIPT_PREFERENCE for n in names)
    }
    fitted = dawid_skene(
        np.array([s.pair_id for s in whole]),
        np.array([s.participation_id for s in whole]),
        np.array([[s.preferences[n] for n in names] for s in whole], dtype=np.int8),
        gold=gold,
    )
    return fitted.worker_skill


def worker_quality(*, study: Study, with_skill: bool = True) -> list[WorkerQuality]:
    """One row per worker in the study, excluded or not, in joining order;
    ``with_skill=False`` leaves out the Dawid-Skene fit (skill None)."""
    return _workers(study, _label_sets(study), with_skill=with_skill)


def _workers(
    study: Study, sets: list[_LabelSet], *, with_skill: bool = True
) -> list[WorkerQuality]:
    names = [a["name"] for a in study.attributes]
    by_worker: dict[int, list[_LabelSet]] = defaultdict(list)
    for s in sets:
        by_worker[s.participation_id].append(s)
    times: dict[int, list[int]] = defaultdict(list)
    fast: dict[int, int] = defaultdict(int)
    rows = Assignment.objects.filter(
        participation__study=study, status=Assignment.Status.SUBMITTED
    ).values_list(
        "participation_id", "time_on_task_ms", "server_time_ms", "flagged_fast"
    )
    for pid, on_task, server, flagged in rows:
        measured = on_task if on_task is not None else server
        if measured is not None:
            times[pid].append(measured)
        fast[pid] += bool(flagged)
    workers = []
    participations = (
        Participation.objects.filter(study=study)
        .select_related("user")
        .order_by("created_at", "pk")
    )
    skills = worker_skills(sets, names) if with_skill else {}
    for p in participations:
        mine = by_worker.get(p.pk, [])
        workers.append(
            WorkerQuality(
                participation_id=p.pk,
                username=p.user.username,
                prolific_pid=p.prolific_pid,
                label_sets=len(mine),
                gold=_gold_share(mine, names),
                median_time_ms=(
                    float(statistics.median(times[p.pk])) if times[p.pk] else None
                ),
                flagged_fast=fast[p.pk],
                excluded=p.excluded,
                excluded_reason=p.excluded_reason,
                skill=skills.get(p.pk),
            )
        )
    return workers


def study_quality(*, study: Study, include_excluded: bool = False) -> StudyQuality:
    """The agreement table, per attribute, and the per-worker table."""
    sets = _label_sets(study)
    excluded_ids = set(
        Participation.objects.filter(study=study, excluded=True).values_list(
            "pk", flat=True
        )
    )
    counted = [
        s for s in sets if include_excluded or s.participation_id not in excluded_ids
    ]
    attributes = [
        _attribute_quality(a["name"], a.get("label", a["name"]), counted)
        for a in study.attributes
    ]
    return StudyQuality(
        study_id=study.pk,
        include_excluded=include_excluded,
        attributes=attributes,
        workers=_workers(study, sets),
        label_sets=len(counted),
        label_sets_excluded=sum(s.participation_id in excluded_ids for s in sets),
        overlap_pairs=max((a.overlap_pairs for a in attributes), default=0),
    )
