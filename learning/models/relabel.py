"""Relabel a behaviour dataset with the attribute strength model (section 4.2).

Every ``H``-step window inside an episode (H = 32 for Walker, 100 for Hopper
and Humanoid, the planning horizons of the diffusion model; stride 1 unless
asked otherwise) gets the ensemble-mean strength vector. The raw outputs are
mapped to [0, 1] per attribute with the minimum and maximum over all windows
of the dataset (appendix F.1):

    v_i = (z_i - min_w z_i(w)) / (max_w z_i(w) - min_w z_i(w))

The result is stored beside the dataset as ``<dataset>.strengths.h5``:

==============  ======  =======  ==========================================
key             shape   dtype    meaning
==============  ======  =======  ==========================================
window_starts   (M,)    int64    first step of each window
raw             (M, k)  float32  ensemble-mean model output
normalised      (M, k)  float32  raw mapped to [0, 1] with raw_min, raw_max
std             (M, k)  float32  ensemble std, in normalised units
raw_min         (k,)    float32  minimum of raw over the windows
raw_max         (k,)    float32  maximum of raw over the windows
labelled        (k,)    bool     the model saw labels for the attribute
==============  ======  =======  ==========================================

An attribute the model never saw a label for (humanness under synthetic
labels) carries no information: its ``normalised`` column is 0.5 throughout
and ``labelled`` is False, so a planner can mask it out.

Root attributes: ``format``, ``format_version``, ``attributes`` (JSON list),
``horizon``, ``stride``, ``model_version`` (`TrainedASM.version`),
``dataset_sha256`` (the dataset's content hash, "" when unknown), ``env``.

The authors' relabelled strengths (``datasets/attr_label/{task}_{label}.hdf5``
of ZibinDong/AlignDiff-ICLR2024: ``attr_strength`` (M, k) raw outputs and
``attr_indices`` (M, k) their 100-bin grid indices) load through
:func:`load_authors_strengths`, given the behaviour dataset they label: the
file does not say which windows its rows are, so they are enumerated the way
the authors' ``train_attr_func.py`` does (:func:`authors_window_starts`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from learning.common.atomic import atomic_path
from learning.data.datasets import (
    BehaviourData,
    DatasetError,
    _open_hdf5,
    _read_array,
    dataset_hash,
    episode_bounds,
    load_dataset,
    segment_starts,
)
from learning.models.asm import TrainedASM

FORMAT_NAME = "aligndiff-strengths"
FORMAT_VERSION = 1

_EMPTY_RANGE = 1e-6  # a max - min this small is treated as no range at all

# Window length H per environment (the diffusion planner's horizon; the
# authors' traj_len: 32 for Walker, 100 for the others).
DEFAULT_HORIZONS = {
    "walker": 32,
    "hopper": 100,
    "humanoid": 100,
    "gym-hopper": 100,
    "gym-humanoid": 100,
}
AUTHORS_GRID_BINS = 100  # attr_indices lie in 0..99


@dataclass
class StrengthLabels:
    """Strength vectors of a dataset's windows; see the module docstring."""

    window_starts: np.ndarray  # (M,) int64
    raw: np.ndarray  # (M, k) float32
    normalised: np.ndarray  # (M, k) float32 in [0, 1]
    std: np.ndarray  # (M, k) float32, normalised units
    raw_min: np.ndarray  # (k,) float32
    raw_max: np.ndarray  # (k,) float32
    labelled: np.ndarray  # (k,) bool, the model saw labels for the attribute
    attributes: tuple[str, ...]
    horizon: int
    stride: int
    model_version: str
    dataset_sha256: str  # "" when relabelled from memory without a file
    env: str

    def __len__(self) -> int:
        return len(self.window_starts)


def normalise_strengths(
    raw: np.ndarray, raw_min: np.ndarray, raw_max: np.ndarray, *, clip: bool = True
) -> np.ndarray:
    """Map raw outputs (..., k) to [0, 1] per attribute: min -> 0, max -> 1.

    An attribute whose range is empty (max - min <= 1e-6: outputs are
    bounded by 20, so this is no signal) maps to 0.5, the middle, since the
    model tells its windows apart in no way. With ``clip`` values
    outside [min, max] (new trajectories) are clipped to [0, 1].
    """
    raw = np.asarray(raw, dtype=np.float64)
    low = np.asarray(raw_min, dtype=np.float64)
    span = np.asarray(raw_max, dtype=np.float64) - low  # (k,)
    flat = span <= _EMPTY_RANGE
    value = (raw - low) / np.where(flat, 1.0, span)
    value = np.where(flat, 0.5, value)
    if clip:
        value = np.clip(value, 0.0, 1.0)
    return value.astype(np.float32)


def relabel_dataset(
    asm: TrainedASM,
    data: BehaviourData,
    *,
    horizon: int | None = None,
    stride: int = 1,
    batch_size: int = 1024,
    progress: bool = True,
    dataset_sha256: str = "",
    raw_range: tuple[np.ndarray, np.ndarray] | None = None,
) -> StrengthLabels:
    """Strength vectors of every ``horizon``-step window of ``data``.

    ``horizon`` defaults to `DEFAULT_HORIZONS` of the dataset's env; windows
    start every ``stride`` steps inside each episode (`segment_starts`).
    ``raw_range`` (raw_min, raw_max) normalises with another labelling's
    range (a larger dataset's, these windows among them) instead of these
    windows' own.
    """
    if horizon is None:
        if data.env not in DEFAULT_HORIZONS:
            raise ValueError(f"no default horizon for env {data.env!r}; pass horizon=")
        horizon = DEFAULT_HORIZONS[data.env]
    if horizon > asm.config.max_length:
        raise ValueError(
            f"horizon {horizon} exceeds the model's max_length {asm.config.max_length}"
        )
    obs_dim = data.observations.shape[1]
    if obs_dim != asm.config.obs_dim:
        raise DatasetError(
            None,
            "observations",
            f"has width {obs_dim}, the attribute strength model reads {asm.config.obs_dim}",
        )
    starts = segment_starts(data, horizon, stride)  # (M,)
    if len(starts) == 0:
        raise DatasetError(
            None, "episode_ids", f"no episode holds a {horizon}-step window"
        )

    offsets = np.arange(horizon)
    means, stds = [], []
    batches = range(0, len(starts), batch_size)
    for first in tqdm(
        batches, desc="relabel windows", unit="batch", disable=not progress
    ):
        steps = starts[first : first + batch_size, None] + offsets  # (b, H)
        mean, std = asm.predict(
            data.observations[steps], batch_size=batch_size
        )  # (b, k)
        means.append(mean)
        stds.append(std)
    raw = np.concatenate(means).astype(np.float32)  # (M, k)
    raw_std = np.concatenate(stds)  # (M, k)
    label_counts = asm.metrics.get("label_counts") or {}
    labelled = np.array([label_counts.get(name, 1) > 0 for name in asm.attributes])
    raw_min, raw_max = raw_range or (raw.min(axis=0), raw.max(axis=0))  # (k,)
    # Untrained outputs are noise around 0: no range to normalise over.
    raw_min = np.where(labelled, raw_min, 0.0)
    raw_max = np.where(labelled, raw_max, 0.0)
    span = np.where(raw_max - raw_min > _EMPTY_RANGE, raw_max - raw_min, 1.0)
    return StrengthLabels(
        window_starts=starts.astype(np.int64),
        raw=raw,
        normalised=normalise_strengths(raw, raw_min, raw_max),
        std=(raw_std / span).astype(np.float32),
        raw_min=raw_min.astype(np.float32),
        raw_max=raw_max.astype(np.float32),
        labelled=labelled,
        attributes=tuple(asm.attributes),
        horizon=int(horizon),
        stride=int(stride),
        model_version=asm.version,
        dataset_sha256=dataset_sha256,
        env=data.env,
    )


def strengths_path(dataset_path: str | os.PathLike) -> Path:
    """``walker.h5`` -> ``walker.strengths.h5`` in the same folder."""
    return Path(dataset_path).with_suffix(".strengths.h5")


_ARRAYS = (
    "window_starts",
    "raw",
    "normalised",
    "std",
    "raw_min",
    "raw_max",
    "labelled",
)


def save_strengths(path: str | os.PathLike, labels: StrengthLabels) -> Path:
    """Write ``labels`` to ``path`` through a temporary file and a rename."""
    path = Path(path)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        h5.attrs["format"] = FORMAT_NAME
        h5.attrs["format_version"] = FORMAT_VERSION
        h5.attrs["attributes"] = json.dumps(list(labels.attributes))
        h5.attrs["horizon"] = labels.horizon
        h5.attrs["stride"] = labels.stride
        h5.attrs["model_version"] = labels.model_version
        h5.attrs["dataset_sha256"] = labels.dataset_sha256
        h5.attrs["env"] = labels.env
        for key in _ARRAYS:
            h5.create_dataset(key, data=getattr(labels, key))
    return path


def load_strengths(path: str | os.PathLike) -> StrengthLabels:
    """Read a file written by `save_strengths`; `DatasetError` naming the key if wrong."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(path, None, "no such file")
    try:
        h5 = h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(path, None, f"not a readable HDF5 file: {exc}") from exc
    with h5:
        if h5.attrs.get("format") != FORMAT_NAME:
            raise DatasetError(path, "format", f"not an {FORMAT_NAME} file")
        if int(h5.attrs.get("format_version", 0)) > FORMAT_VERSION:
            raise DatasetError(path, "format_version", "newer than this code")
        arrays = {}
        for key in _ARRAYS:
            if key not in h5:
                raise DatasetError(path, key, "missing")
            arrays[key] = h5[key][()]
        attrs = {key: h5.attrs[key] for key in h5.attrs}

    def text(value) -> str:
        return value.decode() if isinstance(value, bytes) else str(value)

    return StrengthLabels(
        **arrays,
        attributes=tuple(json.loads(text(attrs["attributes"]))),
        horizon=int(attrs["horizon"]),
        stride=int(attrs["stride"]),
        model_version=text(attrs["model_version"]),
        dataset_sha256=text(attrs["dataset_sha256"]),
        env=text(attrs["env"]),
    )


def relabel_file(
    asm: TrainedASM,
    dataset_path: str | os.PathLike,
    *,
    out_path: str | os.PathLike | None = None,
    horizon: int | None = None,
    stride: int = 1,
    batch_size: int = 1024,
    progress: bool = True,
) -> Path:
    """Relabel the dataset file and store ``<dataset>.strengths.h5`` beside it."""
    dataset_path = Path(dataset_path)
    data = load_dataset(dataset_path)
    labels = relabel_dataset(
        asm,
        data,
        horizon=horizon,
        stride=stride,
        batch_size=batch_size,
        progress=progress,
        dataset_sha256=dataset_hash(dataset_path),
    )
    return save_strengths(out_path or strengths_path(dataset_path), labels)


# ------------------------------------------------------ the authors' files


def authors_window_starts(data: BehaviourData, horizon: int) -> np.ndarray:
    """First steps of the windows the authors' ``train_attr_func.py`` labels.

    With terminals: every ``i <= N - H`` whose window holds no terminal, or
    only one at its last step. Without: in each (fixed-length) episode, steps
    0 to ``length - H - 1`` (their ``range(episode_len - traj_len)``).
    """
    n = data.n_steps
    if data.terminals.any():
        ends = np.concatenate([[0], np.cumsum(data.terminals, dtype=np.int64)])
        starts = np.arange(max(n - horizon + 1, 0), dtype=np.int64)  # (M0,)
        inside = ends[starts + horizon] - ends[starts]  # terminals per window
        last = data.terminals[starts + horizon - 1]
        return starts[(inside == 0) | last]
    parts = [
        np.arange(start, end - horizon, dtype=np.int64)
        for start, end in episode_bounds(data)
    ]
    return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)


def load_authors_strengths(
    path: str | os.PathLike,
    data: BehaviourData,
    *,
    attributes: tuple[str, ...] | list[str],
    horizon: int | None = None,
    dataset_sha256: str = "",
) -> StrengthLabels:
    """Read the authors' ``attr_strength``/``attr_indices`` file for ``data``.

    ``attributes`` names the columns in order (the file names none);
    ``horizon`` defaults to the authors' window length for ``data.env``. The
    rows must be as many as :func:`authors_window_starts` finds. ``std`` is
    NaN (the file holds no ensemble spread); every attribute is labelled.
    """
    path = Path(path)
    attributes = tuple(attributes)
    if horizon is None:
        if data.env not in DEFAULT_HORIZONS:
            raise ValueError(f"no default horizon for env {data.env!r}; pass horizon=")
        horizon = DEFAULT_HORIZONS[data.env]
    with _open_hdf5(path) as h5:
        arrays = {key: _read_array(h5, key, path) for key in _AUTHORS_KEYS}
    raw, indices = arrays["attr_strength"], arrays["attr_indices"]
    if raw.ndim != 2 or raw.shape[1] != len(attributes):
        raise DatasetError(
            path,
            "attr_strength",
            f"has shape {raw.shape}, expected (windows, {len(attributes)}) for "
            f"the attributes {list(attributes)}",
        )
    if indices.shape != raw.shape:
        raise DatasetError(
            path,
            "attr_indices",
            f"has shape {indices.shape}, attr_strength {raw.shape}",
        )
    if indices.dtype.kind not in "iu" and not np.all(indices == np.round(indices)):
        raise DatasetError(path, "attr_indices", "must hold whole numbers")
    if len(indices) and (indices.min() < 0 or indices.max() >= AUTHORS_GRID_BINS):
        raise DatasetError(
            path, "attr_indices", f"must lie in 0..{AUTHORS_GRID_BINS - 1}"
        )
    if not np.all(np.isfinite(raw)):
        raise DatasetError(path, "attr_strength", "contains NaN or inf")
    starts = authors_window_starts(data, horizon)
    if len(starts) != len(raw):
        raise DatasetError(
            path,
            "attr_strength",
            f"has {len(raw)} rows, but the behaviour dataset has {len(starts)} "
            f"windows of {horizon} steps (another dataset, or another horizon?)",
        )
    raw = raw.astype(np.float32)
    raw_min, raw_max = raw.min(axis=0), raw.max(axis=0)  # (k,)
    return StrengthLabels(
        window_starts=starts,
        raw=raw,
        normalised=normalise_strengths(raw, raw_min, raw_max),
        std=np.full(raw.shape, np.nan, dtype=np.float32),
        raw_min=raw_min,
        raw_max=raw_max,
        labelled=np.ones(len(attributes), dtype=bool),
        attributes=attributes,
        horizon=int(horizon),
        stride=1,
        model_version=f"authors:{path.name}",
        dataset_sha256=dataset_sha256,
        env=data.env,
    )


_AUTHORS_KEYS = ("attr_strength", "attr_indices")
