"""Human feedback datasets: the pairs people compared and what they said.

The annotation app exports a study's labels in two forms this module reads
back into numpy arrays for the attribute strength model:

* **HDF5**, in the layout the official AlignDiff code reads
  (``train_attr_func.py`` of ZibinDong/AlignDiff-ICLR2024 loads ``pref``,
  ``obs1`` and ``obs2`` and trains on ``(pref + 1) / 2``):

  ===================  ===================  =======  ==============================
  key                  shape                dtype    meaning
  ===================  ===================  =======  ==============================
  pref                 (N, n_attr)          int8     -1 obs1 stronger, +1 obs2
                                                     stronger, 0 equal (see below)
  y                    (N, n_attr, 2)       float32  the paper's label: (1, 0) obs1
                                                     stronger, (0, 1) obs2, (.5, .5)
  obs1, obs2           (N, length, obs_dim)  float32  observations of the segments
  act1, act2           (N, length, act_dim)  float32  actions of the segments
  start1, start2       (N,)                 int64    dataset step index of each
                                                     segment's first step (absent
                                                     when only observations are
                                                     known)
  attributes           (n_attr,)            str      attribute names, column order
  participation_id     (N,)                 int64    the worker (one row per worker
                                                     and pair: nothing is merged)
  assignment_id        (N,)                 int64    the label set
  is_gold              (N,)                 bool     a gold (control) pair
  excluded             (N,)                 bool     the worker was excluded
  ===================  ===================  =======  ==============================

  Root attributes: ``format`` (``"aligndiff-feedback"``), ``format_version``,
  ``segment_length``, ``pref_convention`` and ``metadata`` (JSON: study,
  environment, behaviour dataset and its content hash).

  **The sign of ``pref`` is the authors'**, not this project's
  ``Label.preference``: their loader maps ``pref`` to ``(pref + 1) / 2`` and
  their ``AttrFunc.update`` reads 0 as "traj0 (obs1) is preferred" and 1 as
  "traj1 (obs2) is preferred". So ``pref = -1`` means the first segment
  (``obs1``) shows the attribute more strongly. ``y`` carries the same
  judgement without any sign to remember. In memory, `FeedbackData.labels`
  is in this project's sign (+1: obs1 stronger, as `Label.preference` and
  `FeedbackPairs`); the files' ``pref`` is its negative, turned around only
  where a file is written or read.

* **JSON lines**, one object per (pair, worker) with ``start1``, ``start2``,
  ``segment_length`` and ``label_<attribute>`` in ``{"first", "equal",
  "second"}`` (plus who, when and how long, which this loader keeps in
  ``rows``). It holds no observations; give :func:`load_feedback_jsonl` the
  behaviour dataset to cut them out of.

* **The authors' HDF5** (``{task}_{syn|hum}_{train|eval}.hdf5`` of
  ZibinDong/AlignDiff-ICLR2024): only ``pref``, ``obs1`` and ``obs2`` (older
  files also ``act1``, ``act2``), no attribute names and no dataset indices.
  :func:`load_feedback_h5` reads these too; the caller names the attributes
  (column order of ``pref``), and ``start1``/``start2`` stay None: the
  segments are given as observations.

Files are written through :func:`save_feedback_h5`: a temporary file beside
the destination, renamed into place, so no reader sees half a file.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from learning.common.atomic import atomic_path
from learning.data.datasets import BehaviourData, DatasetError
from learning.labels.pairs import FeedbackPairs

FORMAT_NAME = "aligndiff-feedback"
FORMAT_VERSION = 1
PREF_CONVENTION = (
    "-1: obs1 stronger, 1: obs2 stronger, 0: equal "
    "(AlignDiff train_attr_func.py trains on (pref + 1) / 2)"
)
# Label words relative to the pair's segments, and their labels in this
# project's sign (+1: the first segment stronger; a file's pref is the negative).
LABEL_WORDS = ("first", "equal", "second")
LABEL_OF_WORD = {"first": 1, "equal": 0, "second": -1}
# The paper's y = (P[first stronger], P[second stronger]) for each word.
Y_OF_WORD = {"first": (1.0, 0.0), "equal": (0.5, 0.5), "second": (0.0, 1.0)}


class FeedbackFileError(DatasetError):
    """A feedback file is missing, unreadable or wrong; names file and key."""


@dataclass
class FeedbackData:
    """Feedback as arrays; ``obs1`` etc. are None when no observations exist."""

    attributes: tuple[str, ...]  # column order of labels and y
    # (N, n_attr) int8, this project's sign: +1 obs1 stronger, -1 obs2, 0
    # equal (the files' pref is its negative: `pref`).
    labels: np.ndarray
    # (N,) int64 dataset step index of each segment's first step; None when
    # the segments came as observations only (the authors' files).
    start1: np.ndarray | None
    start2: np.ndarray | None
    segment_length: int
    obs1: np.ndarray | None = None  # (N, length, obs_dim) float32
    obs2: np.ndarray | None = None  # (N, length, obs_dim) float32
    act1: np.ndarray | None = None  # (N, length, act_dim) float32
    act2: np.ndarray | None = None  # (N, length, act_dim) float32
    participation_id: np.ndarray | None = None  # (N,) int64
    assignment_id: np.ndarray | None = None  # (N,) int64
    is_gold: np.ndarray | None = None  # (N,) bool
    excluded: np.ndarray | None = None  # (N,) bool
    metadata: dict[str, Any] = field(default_factory=dict)
    # The JSON lines' own objects, when read from JSON lines.
    rows: list[dict] | None = None

    def __len__(self) -> int:
        return int(len(self.labels))

    @property
    def pref(self) -> np.ndarray:
        """The labels in the authors' sign, as the files store them: -1 when
        obs1 is stronger (their loader trains on (pref + 1) / 2)."""
        return (-self.labels).astype(np.int8)

    @property
    def y(self) -> np.ndarray:
        """The paper's labels, (N, n_attr, 2): (1, 0) when obs1 is stronger."""
        first = (1.0 + self.labels.astype(np.float32)) / 2.0  # (N, n_attr)
        return np.stack([first, 1.0 - first], axis=-1)

    def pairs(self) -> FeedbackPairs:
        """The attribute strength model's training pairs: every label counts
        (mask all True) and the segments are the observations, so feedback
        without dataset indices trains exactly like a study's."""
        if self.obs1 is None or self.obs2 is None:
            raise FeedbackFileError(
                None,
                "obs1",
                "no observations; cut them out of the behaviour dataset first "
                "(load_feedback_jsonl(..., behaviour=...))",
            )
        return FeedbackPairs(
            obs1=self.obs1,
            obs2=self.obs2,
            labels=self.labels,
            mask=np.ones_like(self.labels, dtype=bool),
            attributes=tuple(self.attributes),
        )

    def validate(self, source: str | os.PathLike | None = None) -> None:
        """FeedbackFileError naming the first field of the wrong shape or
        values (the labels by the files' name, pref)."""
        n, n_attr = len(self.labels), len(self.attributes)
        if self.labels.ndim != 2 or self.labels.shape[1] != n_attr:
            raise FeedbackFileError(
                source,
                "pref",
                f"needs shape (N, {n_attr}) for attributes {list(self.attributes)}, "
                f"got {self.labels.shape}",
            )
        bad = ~np.isin(self.labels, (-1, 0, 1))
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise FeedbackFileError(
                source, "pref", f"values must be -1, 0 or 1 (row {row} is not)"
            )
        if (self.start1 is None) != (self.start2 is None):
            raise FeedbackFileError(
                source, "start2", "start1 and start2 go together (one is missing)"
            )
        for key in ("start1", "start2", "participation_id", "assignment_id"):
            self._check_rows(source, key, n, ndim=1)
        for key in ("is_gold", "excluded"):
            self._check_rows(source, key, n, ndim=1)
        for key in ("obs1", "obs2", "act1", "act2"):
            array = self._check_rows(source, key, n, ndim=3)
            if array is not None and array.shape[1] != self.segment_length:
                raise FeedbackFileError(
                    source,
                    key,
                    f"segments have {array.shape[1]} steps but segment_length "
                    f"is {self.segment_length}",
                )
        for a, b in (("obs1", "obs2"), ("act1", "act2")):
            x, z = getattr(self, a), getattr(self, b)
            if (x is None) != (z is None) or (
                x is not None and x.shape[2] != z.shape[2]
            ):
                raise FeedbackFileError(
                    source,
                    b,
                    f"must match {a} (shapes {getattr(x, 'shape', None)} and "
                    f"{getattr(z, 'shape', None)})",
                )

    def _check_rows(self, source, key: str, n: int, *, ndim: int):
        array = getattr(self, key)
        if array is None:
            return None
        if array.ndim != ndim or len(array) != n:
            raise FeedbackFileError(
                source,
                key,
                f"needs {ndim} dimension(s) and {n} rows like pref, got shape "
                f"{array.shape}",
            )
        return array


# --------------------------------------------------------------------- HDF5

# What the authors' train_attr_func.py reads; everything else is optional.
_REQUIRED_H5 = ("pref", "obs1", "obs2")
_DTYPES = {
    "pref": np.int8,
    "obs1": np.float32,
    "obs2": np.float32,
    "act1": np.float32,
    "act2": np.float32,
    "start1": np.int64,
    "start2": np.int64,
    "participation_id": np.int64,
    "assignment_id": np.int64,
    "is_gold": np.bool_,
    "excluded": np.bool_,
}


def save_feedback_h5(path: str | os.PathLike, data: FeedbackData) -> None:
    """Validate ``data`` and write it to ``path`` atomically (see module doc)."""
    path = Path(path)
    data.validate(source=path)
    if data.obs1 is None:
        raise FeedbackFileError(path, "obs1", "the HDF5 layout needs observations")
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        h5.attrs["format"] = FORMAT_NAME
        h5.attrs["format_version"] = FORMAT_VERSION
        h5.attrs["segment_length"] = int(data.segment_length)
        h5.attrs["pref_convention"] = PREF_CONVENTION
        h5.attrs["metadata"] = json.dumps(data.metadata, sort_keys=True)
        h5.create_dataset(
            "attributes",
            data=np.array(data.attributes, dtype=object),
            dtype=h5py.string_dtype(),
        )
        h5.create_dataset("y", data=data.y.astype(np.float32))
        for key, dtype in _DTYPES.items():
            array = getattr(data, key)  # pref: the labels in the authors' sign
            if array is not None:
                h5.create_dataset(key, data=np.asarray(array, dtype=dtype))


def load_feedback_h5(
    path: str | os.PathLike,
    *,
    attributes: tuple[str, ...] | list[str] | None = None,
    obs_dim: int | None = None,
) -> FeedbackData:
    """Read a feedback HDF5 file: ours, or the authors' (module docstring).

    Only ``pref``, ``obs1`` and ``obs2`` are needed. ``attributes`` names the
    columns of ``pref`` in order; it is required when the file names none
    (the authors' files) and must equal the file's names when it has them.
    ``obs_dim``, when given, is the observation width the segments must have
    (the behaviour dataset's). Without ``start1``/``start2`` in the file the
    segments are known only as observations. Every problem raises
    :class:`FeedbackFileError` naming the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise FeedbackFileError(path, None, "file not found")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise FeedbackFileError(
            path, None, f"not a readable HDF5 file (corrupt or truncated?): {exc}"
        ) from exc
    with h5:
        try:
            keys = sorted(h5.keys())
        except (OSError, RuntimeError) as exc:
            raise FeedbackFileError(
                path, None, f"cannot be read (corrupt file?): {exc}"
            ) from exc
        missing = [key for key in _REQUIRED_H5 if key not in keys]
        if missing:
            raise FeedbackFileError(path, missing[0], f"missing (the file has {keys})")
        arrays: dict[str, np.ndarray | None] = {}
        for key in _DTYPES:
            if key not in keys:
                arrays[key] = None
                continue
            raw = _read_h5_array(h5, key, path)
            _check_values(raw, key, path)
            arrays[key] = raw.astype(_DTYPES[key], copy=False)
        named = None
        if "attributes" in keys:
            named = tuple(
                a.decode() if isinstance(a, bytes) else str(a)
                for a in _read_h5_array(h5, "attributes", path, numeric=False)
            )
        length = h5.attrs.get("segment_length")
        metadata = _json_attr(h5, "metadata", path)
    pref = arrays["pref"]
    assert pref is not None  # required above
    attributes = _attribute_names(path, named, attributes, pref)
    for key in ("obs1", "obs2"):
        array = arrays[key]
        assert array is not None  # required above
        if array.ndim != 3:
            raise FeedbackFileError(
                path, key, f"needs shape (N, length, obs_dim), got {array.shape}"
            )
        if obs_dim is not None and array.shape[2] != obs_dim:
            raise FeedbackFileError(
                path,
                key,
                f"observations are {array.shape[2]} wide, the behaviour dataset's "
                f"are {obs_dim} wide (a file of another robot?)",
            )
    obs1 = arrays["obs1"]
    assert obs1 is not None
    data = FeedbackData(
        attributes=attributes,
        labels=(-pref).astype(np.int8),  # the authors' sign -> this project's
        start1=arrays["start1"],
        start2=arrays["start2"],
        segment_length=int(length) if length is not None else int(obs1.shape[1]),
        obs1=obs1,
        obs2=arrays["obs2"],
        act1=arrays["act1"],
        act2=arrays["act2"],
        participation_id=arrays["participation_id"],
        assignment_id=arrays["assignment_id"],
        is_gold=arrays["is_gold"],
        excluded=arrays["excluded"],
        metadata=metadata,
    )
    data.validate(source=path)
    return data


def feedback_h5_summary(path: str | os.PathLike) -> dict[str, Any]:
    """Pairs, attributes, segment length and metadata of a file written by
    :func:`save_feedback_h5`, read from its header without the observations."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as h5:
            names = h5["attributes"][()] if "attributes" in h5 else []
            return {
                "pairs": int(h5["pref"].shape[0]),
                "attributes": [
                    a.decode() if isinstance(a, bytes) else str(a) for a in names
                ],
                "segment_length": int(
                    h5.attrs.get("segment_length", h5["obs1"].shape[1])
                ),
                "metadata": _json_attr(h5, "metadata", path),
            }
    except (OSError, KeyError) as exc:
        raise FeedbackFileError(path, None, f"cannot be read: {exc}") from exc


def _check_values(raw: np.ndarray, key: str, path: Path) -> None:
    """Refuse what a cast to the stored dtype would hide: a pref of 0.5 (the
    authors' files may hold floats), NaN observations."""
    if key == "pref":
        bad = ~np.isin(raw, (-1, 0, 1))
        if bad.any():
            row = int(np.argwhere(bad)[0][0])
            raise FeedbackFileError(
                path, key, f"values must be -1, 0 or 1 (row {row} is not)"
            )
    elif raw.dtype.kind == "f" and not np.all(np.isfinite(raw)):
        row = int(np.argwhere(~np.isfinite(raw))[0][0])
        raise FeedbackFileError(path, key, f"contains NaN or inf (row {row})")


def _read_h5_array(
    h5: h5py.File, key: str, path: Path, *, numeric: bool = True
) -> np.ndarray:
    """Dataset ``key`` of an open file, naming the key on any failure."""
    try:
        node = h5[key]
    except (KeyError, OSError, RuntimeError, ValueError) as exc:
        raise FeedbackFileError(path, key, f"cannot be read (corrupt?): {exc}") from exc
    if not isinstance(node, h5py.Dataset):
        raise FeedbackFileError(path, key, "is a group, not an array")
    if numeric and node.dtype.kind not in "biuf":
        raise FeedbackFileError(path, key, f"dtype {node.dtype} is not numeric")
    try:
        return node[()]
    except (OSError, RuntimeError, ValueError) as exc:
        raise FeedbackFileError(
            path, key, f"cannot be read (file truncated or corrupt?): {exc}"
        ) from exc


def _attribute_names(
    path: Path,
    named: tuple[str, ...] | None,
    given: tuple[str, ...] | list[str] | None,
    pref: np.ndarray,
) -> tuple[str, ...]:
    """The attribute names of ``pref``'s columns: the file's or the caller's."""
    columns = pref.shape[1] if pref.ndim == 2 else None
    if given is not None:
        given = tuple(given)
        if not given or len(set(given)) != len(given) or not all(given):
            raise FeedbackFileError(
                path, "attributes", f"need distinct non-empty names, got {list(given)}"
            )
        if named is not None and named != given:
            raise FeedbackFileError(
                path,
                "attributes",
                f"the file names {list(named)}, but {list(given)} were asked for",
            )
    names = given if given is not None else named
    if names is None:
        raise FeedbackFileError(
            path,
            "attributes",
            f"the file names no attributes; give the names of pref's "
            f"{columns} column(s) in order (--attributes a,b,...)",
        )
    if pref.ndim != 2 or pref.shape[1] != len(names):
        raise FeedbackFileError(
            path,
            "pref",
            f"has shape {pref.shape}: {columns} attribute column(s), but "
            f"{len(names)} attribute names were given ({', '.join(names)})",
        )
    return names


def _json_attr(h5: h5py.File, key: str, path: Path) -> dict:
    raw = h5.attrs.get(key)
    if raw is None:
        return {}
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        value = json.loads(raw)
    except (TypeError, ValueError) as exc:
        raise FeedbackFileError(path, key, f"is not JSON: {exc}") from exc
    if not isinstance(value, dict):
        raise FeedbackFileError(path, key, "must be a JSON object")
    return value


# --------------------------------------------------------------- JSON lines


def load_feedback_jsonl(
    path: str | os.PathLike,
    *,
    attributes: tuple[str, ...] | list[str] | None = None,
    behaviour: BehaviourData | str | os.PathLike | None = None,
) -> FeedbackData:
    """Read a JSON-lines feedback export into arrays.

    ``attributes`` fixes the column order; by default it is the order of the
    ``label_<name>`` keys in the first row. With ``behaviour`` (the study's
    behaviour dataset), ``obs1``/``obs2``/``act1``/``act2`` are cut out of it
    by the segment indices, so the result matches the HDF5 export; a path to
    the behaviour dataset file does the same, reading only those steps.
    """
    path = Path(path)
    if not path.is_file():
        raise FeedbackFileError(path, None, "file not found")
    rows: list[dict] = []
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except ValueError as exc:
                raise FeedbackFileError(
                    path, f"line {number}", f"is not JSON: {exc}"
                ) from exc
            if not isinstance(row, dict):
                raise FeedbackFileError(path, f"line {number}", "is not an object")
            rows.append(row)
    if attributes is None:
        first = rows[0] if rows else {}
        attributes = tuple(k[len("label_") :] for k in first if k.startswith("label_"))
    attributes = tuple(attributes)

    n = len(rows)
    labels = np.zeros((n, len(attributes)), dtype=np.int8)
    start1 = np.zeros(n, dtype=np.int64)
    start2 = np.zeros(n, dtype=np.int64)
    participation = np.zeros(n, dtype=np.int64)
    assignment = np.zeros(n, dtype=np.int64)
    is_gold = np.zeros(n, dtype=bool)
    excluded = np.zeros(n, dtype=bool)
    lengths = set()
    for i, row in enumerate(rows):
        where = f"line {i + 1}"
        for j, name in enumerate(attributes):
            word = _field(row, f"label_{name}", path, where)
            if word not in LABEL_OF_WORD:
                raise FeedbackFileError(
                    path,
                    f"{where} label_{name}",
                    f"must be one of {', '.join(LABEL_WORDS)}, got {word!r}",
                )
            labels[i, j] = LABEL_OF_WORD[word]
        start1[i] = _int_field(row, "start1", path, where)
        start2[i] = _int_field(row, "start2", path, where)
        lengths.add(_int_field(row, "segment_length", path, where))
        participation[i] = _int_field(row, "participation_id", path, where)
        assignment[i] = _int_field(row, "assignment_id", path, where)
        is_gold[i] = bool(row.get("is_gold", False))
        excluded[i] = bool(row.get("excluded", False))
    if len(lengths) > 1:
        raise FeedbackFileError(
            path, "segment_length", f"rows disagree: {sorted(lengths)}"
        )
    length = lengths.pop() if lengths else 0

    data = FeedbackData(
        attributes=attributes,
        labels=labels,
        start1=start1,
        start2=start2,
        segment_length=length,
        participation_id=participation,
        assignment_id=assignment,
        is_gold=is_gold,
        excluded=excluded,
        rows=rows,
    )
    if isinstance(behaviour, BehaviourData):
        data.obs1, data.obs2, data.act1, data.act2 = segments_from_behaviour(
            behaviour, start1, start2, length, source=path
        )
    elif behaviour is not None:
        data.obs1, data.obs2, data.act1, data.act2 = segments_from_file(
            behaviour, start1, start2, length
        )
    data.validate(source=path)
    return data


def _field(row: dict, key: str, path: Path, where: str):
    if key not in row:
        raise FeedbackFileError(path, f"{where} {key}", "missing")
    return row[key]


def _int_field(row: dict, key: str, path: Path, where: str) -> int:
    value = _field(row, key, path, where)
    if not isinstance(value, int) or isinstance(value, bool):
        raise FeedbackFileError(
            path, f"{where} {key}", f"must be an integer, got {value!r}"
        )
    return value


def _check_windows(
    n_steps: int, start1: np.ndarray, start2: np.ndarray, length: int, source
) -> None:
    for key, starts in (("start1", start1), ("start2", start2)):
        if len(starts) and (starts.min() < 0 or starts.max() + length > n_steps):
            raise FeedbackFileError(
                source,
                key,
                f"a {length}-step segment runs outside the behaviour dataset's "
                f"{n_steps} steps (starts from {int(starts.min())} to "
                f"{int(starts.max())})",
            )


def segments_from_behaviour(
    behaviour: BehaviourData,
    start1: np.ndarray,
    start2: np.ndarray,
    length: int,
    *,
    source: str | os.PathLike | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Observations and actions of each pair's two segments.

    Returns ``obs1, obs2`` (N, length, obs_dim) and ``act1, act2``
    (N, length, act_dim), all float32. A segment running past the dataset's
    end is an error naming ``start1`` or ``start2``.
    """
    _check_windows(behaviour.n_steps, start1, start2, length, source)
    starts = np.concatenate([start1, start2]).astype(np.int64)  # (2N,)
    window = starts[:, None] + np.arange(length)[None, :]  # (2N, length)
    obs = behaviour.observations[window].astype(np.float32)  # (2N, length, obs_dim)
    act = behaviour.actions[window].astype(np.float32)  # (2N, length, act_dim)
    n = len(start1)
    return obs[:n], obs[n:], act[:n], act[n:]


def segments_from_file(
    path: str | os.PathLike,
    start1: np.ndarray,
    start2: np.ndarray,
    length: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`segments_from_behaviour`, reading only the segments' steps
    from a behaviour dataset file (its ``observations`` and ``actions``)."""
    path = Path(path)
    if not path.is_file():
        raise FeedbackFileError(path, None, "behaviour dataset file not found")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise FeedbackFileError(path, None, f"not a readable HDF5 file: {exc}") from exc
    with h5:
        arrays = {}
        for key in ("observations", "actions"):
            if key not in h5 or not isinstance(h5[key], h5py.Dataset):
                raise FeedbackFileError(path, key, "missing from the behaviour dataset")
            if h5[key].ndim != 2:
                raise FeedbackFileError(
                    path, key, f"needs shape (steps, width), got {h5[key].shape}"
                )
            arrays[key] = h5[key]
        n_steps = len(arrays["observations"])
        widths = {key: int(array.shape[1]) for key, array in arrays.items()}
        _check_windows(n_steps, start1, start2, length, path)
        starts = np.concatenate([start1, start2]).astype(np.int64)  # (2N,)
        # One contiguous read per distinct segment, not per row.
        cut = {
            key: {
                int(s): array[int(s) : int(s) + length].astype(np.float32)
                for s in np.unique(starts)
            }
            for key, array in arrays.items()
        }
    n = len(start1)

    def stack(key: str, chosen: np.ndarray) -> np.ndarray:
        if not len(chosen):
            return np.zeros((0, length, widths[key]), dtype=np.float32)
        return np.stack([cut[key][int(s)] for s in chosen])  # (N, length, width)

    return (
        stack("observations", starts[:n]),
        stack("observations", starts[n:]),
        stack("actions", starts[:n]),
        stack("actions", starts[n:]),
    )
