"""The feedback dataset of a study: one row per (pair, worker), every worker kept.

Rows are read-only selections of stored label sets; the writers turn them into
JSON lines, CSV or the HDF5 layout of ``learning.labels.feedback`` (which the
official AlignDiff code reads). Each attribute's judgement is given relative
to the pair's segments, never to the screen sides:

* ``label_<attr>``: ``"first"`` (the pair's first segment is stronger),
  ``"equal"`` or ``"second"``;
* ``y_<attr>``: the paper's label, ``[1, 0]``, ``[0, 1]`` or ``[0.5, 0.5]``;
* ``clicked_<attr>``: what the worker clicked (``left``/``equal``/``right``),
  with ``first_shown_on`` saying on which side the first segment was.

Excluded workers' rows are left out unless ``include_excluded`` is set; the
``excluded`` column says which rows belong to them. Writes go to a temporary
file beside the destination and are renamed into place.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from learning.common.atomic import atomic_path
from learning.labels import feedback

from .models import Assignment, Study

FORMATS = ("jsonl", "csv", "h5")
CONTENT_TYPES = {
    "jsonl": "application/x-ndjson",
    "csv": "text/csv",
    "h5": "application/x-hdf5",
}
WORD_OF_PREFERENCE = {1: "first", 0: "equal", -1: "second"}
Y_OF_PREFERENCE = {1: [1, 0], 0: [0.5, 0.5], -1: [0, 1]}


class ExportError(ValueError):
    """The export cannot be written; the message says why."""


def _iso(value) -> str | None:
    return value.isoformat() if value is not None else None


def feedback_rows(*, study: Study, include_excluded: bool = False) -> list[dict]:
    """One dict per submitted label set, ordered by pair and submission."""
    names = [a["name"] for a in study.attributes]
    assignments = (
        Assignment.objects.filter(
            participation__study=study, status=Assignment.Status.SUBMITTED
        )
        .select_related("pair", "participation__user")
        .prefetch_related("labels")
        .order_by("pair__index", "submitted_at", "pk")
    )
    if not include_excluded:
        assignments = assignments.filter(participation__excluded=False)
    rows = []
    for a in assignments:
        labels = {label.attribute: label for label in a.labels.all()}
        p = a.participation
        row = {
            "study": study.code,
            "pair_index": a.pair.index,
            "pair_id": a.pair_id,
            "assignment_id": a.pk,
            "participation_id": p.pk,
            "worker_username": p.user.username,
            "worker_prolific_pid": p.prolific_pid,
            "is_gold": a.is_gold,
            "excluded": p.excluded,
            "start1": a.pair.first_start,
            "start2": a.pair.second_start,
            "segment_length": study.segment_length,
            "first_shown_on": "right" if a.swapped else "left",
            "served_at": _iso(a.created_at),
            "submitted_at": _iso(a.submitted_at),
            "time_on_task_ms": a.time_on_task_ms,
            "server_time_ms": a.server_time_ms,
            "flagged_fast": a.flagged_fast,
        }
        for name in names:
            label = labels.get(name)
            row[f"label_{name}"] = (
                WORD_OF_PREFERENCE[label.preference] if label else None
            )
        for name in names:
            label = labels.get(name)
            row[f"y_{name}"] = Y_OF_PREFERENCE[label.preference] if label else None
        for name in names:
            label = labels.get(name)
            row[f"clicked_{name}"] = label.choice if label else None
        rows.append(row)
    return rows


def feedback_arrays(
    *,
    study: Study,
    rows: list[dict],
    include_excluded: bool = False,
    with_segments: bool = True,
) -> feedback.FeedbackData:
    """The rows as ``learning.labels.feedback`` arrays, observations cut from the
    study's behaviour dataset file."""
    names = tuple(a["name"] for a in study.attributes)
    missing = [
        (r["assignment_id"], n) for r in rows for n in names if r[f"label_{n}"] is None
    ]
    if missing:
        assignment, name = missing[0]
        raise ExportError(
            f"label set {assignment} has no {name!r} label; the HDF5 layout needs "
            "every attribute"
        )
    labels = np.array(
        [[feedback.LABEL_OF_WORD[r[f"label_{n}"]] for n in names] for r in rows],
        dtype=np.int8,
    ).reshape(len(rows), len(names))
    start1 = np.array([r["start1"] for r in rows], dtype=np.int64)
    start2 = np.array([r["start2"] for r in rows], dtype=np.int64)
    dataset = study.dataset
    data = feedback.FeedbackData(
        attributes=names,
        labels=labels,
        start1=start1,
        start2=start2,
        segment_length=study.segment_length,
        participation_id=np.array([r["participation_id"] for r in rows], np.int64),
        assignment_id=np.array([r["assignment_id"] for r in rows], np.int64),
        is_gold=np.array([r["is_gold"] for r in rows], bool),
        excluded=np.array([r["excluded"] for r in rows], bool),
        metadata={
            "study": study.code,
            "study_name": study.name,
            "env": study.env,
            "dataset": dataset.name,
            "dataset_content_hash": dataset.metadata.get("content_hash", ""),
            "include_excluded": include_excluded,
        },
    )
    if with_segments:
        data.obs1, data.obs2, data.act1, data.act2 = feedback.segments_from_file(
            dataset.file_path, start1, start2, study.segment_length
        )
    return data


@contextmanager
def _atomic_text(path: Path) -> Iterator:
    with (
        atomic_path(path) as tmp,
        open(tmp, "w", encoding="utf-8", newline="") as handle,
    ):
        yield handle


def _csv_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return json.dumps(value)
    return "" if value is None else value


def feedback_export(
    *,
    study: Study,
    path: str | os.PathLike,
    fmt: str,
    include_excluded: bool = False,
) -> int:
    """Write the study's feedback dataset to ``path``; returns the row count."""
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; use one of {FORMATS}")
    path = Path(path)
    rows = feedback_rows(study=study, include_excluded=include_excluded)
    if fmt == "h5":
        data = feedback_arrays(
            study=study, rows=rows, include_excluded=include_excluded
        )
        feedback.save_feedback_h5(path, data)
    elif fmt == "jsonl":
        with _atomic_text(path) as handle:
            for row in rows:
                handle.write(json.dumps(row) + "\n")
    else:
        columns = feedback_columns(study=study)
        with _atomic_text(path) as handle:
            writer = csv.writer(handle)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([_csv_value(row[c]) for c in columns])
    return len(rows)


def feedback_columns(*, study: Study) -> list[str]:
    """The keys of every :func:`feedback_rows` row, in order (CSV header)."""
    names = [a["name"] for a in study.attributes]
    fixed = [
        "study",
        "pair_index",
        "pair_id",
        "assignment_id",
        "participation_id",
        "worker_username",
        "worker_prolific_pid",
        "is_gold",
        "excluded",
        "start1",
        "start2",
        "segment_length",
        "first_shown_on",
        "served_at",
        "submitted_at",
        "time_on_task_ms",
        "server_time_ms",
        "flagged_fast",
    ]
    return (
        fixed
        + [f"label_{n}" for n in names]
        + [f"y_{n}" for n in names]
        + [f"clicked_{n}" for n in names]
    )


def export_filename(*, study: Study, fmt: str, include_excluded: bool) -> str:
    suffix = "-with-excluded" if include_excluded else ""
    return f"feedback-{study.code.lower()}{suffix}.{fmt}"
