"""Imported feedback: pair labels made elsewhere (the authors' released human
feedback) stored beside a behaviour dataset, for training attribute models.

An imported file is checked whole by `learning.labels.feedback.load_feedback_h5` and
written again in this project's feedback layout to
``<dataset file stem>.feedback/<name>.h5`` beside the dataset file (through a
temporary file and a rename), so nothing half-written is ever listed. The
folder is the list: no database row is needed, and a train-asm job names the
file (``source: "imported"``, ``feedback: <name>``).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from django.conf import settings
from django.utils import timezone
from django.utils.text import slugify

from ..models import BehaviourDataset
from .errors import ServiceError

FEEDBACK_SUFFIX = ".feedback"


@dataclass(frozen=True)
class ImportedFeedback:
    """One stored imported feedback file."""

    name: str
    path: Path
    pairs: int
    attributes: tuple[str, ...]
    segment_length: int
    source_file: str


def imported_feedback_dir(dataset: BehaviourDataset) -> Path:
    path = dataset.file_path
    return path.with_name(path.stem + FEEDBACK_SUFFIX)


def imported_feedback_path(*, dataset: BehaviourDataset, name: str) -> Path:
    """The stored file called ``name``; `ServiceError` when there is none."""
    path = imported_feedback_dir(dataset) / f"{name}.h5"
    if slugify(name) != name or not path.is_file():
        from ..selectors import imported_feedback_list

        known = [item.name for item in imported_feedback_list(dataset=dataset)]
        raise ServiceError(
            f"dataset {dataset.name} has no imported feedback {name!r}; it has "
            f"{', '.join(known) or 'none'}"
        )
    return path


def _attribute_list(attributes) -> list[str] | None:
    if attributes is None:
        return None
    if isinstance(attributes, str):
        attributes = attributes.split(",")
    names = [name.strip() for name in attributes]
    return [name for name in names if name] or None


def feedback_import(
    *,
    dataset: BehaviourDataset,
    src,
    name: str,
    attributes: str | list[str] | None = None,
) -> ImportedFeedback:
    """Check a feedback HDF5 file (``src``: a path, or an uploaded file) and
    store it as the dataset's imported feedback ``name``.

    ``attributes`` (a list, or "a,b,c") names the columns of ``pref`` in order;
    it is needed when the file names none, as the authors' files do. The
    observation width must be the dataset's and the names must be attributes
    of its environment. A refused file leaves nothing behind.
    """
    from learning.data.attributes import ATTRIBUTES
    from learning.data.datasets import robot_widths
    from learning.labels.feedback import (
        FeedbackFileError,
        load_feedback_h5,
        save_feedback_h5,
    )

    if slugify(name) != name or not name:
        raise ServiceError(f"name must be a slug (letters, digits, -, _), got {name!r}")
    if dataset.status != BehaviourDataset.Status.READY:
        raise ServiceError(f"dataset {dataset.name} is not ready")
    folder = imported_feedback_dir(dataset)
    dst = folder / f"{name}.h5"
    if dst.exists():
        raise ServiceError(f"dataset {dataset.name} has imported feedback {name!r}")
    names = _attribute_list(attributes)
    known = [a.name for a in ATTRIBUTES.get(dataset.env, ())]
    unknown = [a for a in names or () if known and a not in known]
    if unknown:
        raise ServiceError(
            f"{', '.join(unknown)}: not attributes of {dataset.env} (its attributes: "
            f"{', '.join(known)})"
        )
    folder.mkdir(parents=True, exist_ok=True)
    with _local_copy(src) as path:
        limit = settings.ALIGNDIFF_MAX_UPLOAD_BYTES
        size = path.stat().st_size
        if size > limit:
            raise ServiceError(
                f"{size} bytes is more than the limit of {limit} bytes "
                "(setting ALIGNDIFF_MAX_UPLOAD_BYTES)"
            )
        try:
            data = load_feedback_h5(
                path,
                attributes=names,
                obs_dim=robot_widths(dataset.env)["observations"],
            )
        except FeedbackFileError as exc:
            shown = getattr(src, "name", None) or str(src)
            raise ServiceError(
                str(exc).replace(str(path), os.path.basename(shown))
            ) from exc
    unknown = [a for a in data.attributes if known and a not in known]
    if unknown:
        raise ServiceError(
            f"the file's attributes {', '.join(unknown)} are not attributes of "
            f"{dataset.env} (its attributes: {', '.join(known)})"
        )
    data.metadata = {
        **data.metadata,
        "source_file": os.path.basename(getattr(src, "name", None) or str(src)),
        "imported_at": timezone.now().isoformat(),
        "dataset": dataset.name,
        "env": dataset.env,
    }
    save_feedback_h5(dst, data)
    return ImportedFeedback(
        name=name,
        path=dst,
        pairs=len(data),
        attributes=tuple(data.attributes),
        segment_length=data.segment_length,
        source_file=data.metadata["source_file"],
    )


@contextmanager
def _local_copy(src) -> Iterator[Path]:
    """A path to read ``src`` from: itself, an upload's temporary file, or a
    copy of an in-memory upload (removed afterwards)."""
    if isinstance(src, str | os.PathLike):
        path = Path(src)
        if not path.is_file():
            raise ServiceError(f"{path}: no such file")
        yield path
        return
    temporary = getattr(src, "temporary_file_path", None)
    if temporary is not None:
        yield Path(temporary())
        return
    fd, name = tempfile.mkstemp(suffix=".h5", prefix=".upload-")
    try:
        with os.fdopen(fd, "wb") as handle:
            for chunk in src.chunks():
                handle.write(chunk)
        yield Path(name)
    finally:
        Path(name).unlink(missing_ok=True)


def feedback_training_pairs(*, dataset: BehaviourDataset, name: str):
    """The imported feedback ``name`` as the attribute model's training pairs."""
    from learning.labels.feedback import FeedbackFileError, load_feedback_h5

    path = imported_feedback_path(dataset=dataset, name=name)
    try:
        return load_feedback_h5(path).pairs()
    except FeedbackFileError as exc:
        raise ServiceError(str(exc)) from exc


__all__ = [
    "FEEDBACK_SUFFIX",
    "ImportedFeedback",
    "feedback_import",
    "feedback_training_pairs",
    "imported_feedback_dir",
    "imported_feedback_path",
]
