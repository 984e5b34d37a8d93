"""Behaviour datasets: storage, validation, import and segmentation.

One dataset is one HDF5 file holding flat per-step arrays (the D4RL layout plus
MuJoCo joint positions and velocities so that any step can be re-rendered):

=============  ============  =========  =====================================
key            shape         dtype      meaning
=============  ============  =========  =====================================
observations   (N, obs_dim)  float32    flattened dm_control observation
actions        (N, act_dim)  float32    action taken at that step
rewards        (N,)          float32    the generating task's reward
terminals      (N,)          bool       the episode ended in a terminal state
timeouts       (N,)          bool       the episode was cut by a time limit
qpos           (N, nq)       float64    MuJoCo joint positions
qvel           (N, nv)       float64    MuJoCo joint velocities
episode_ids    (N,)          int32      episode of each step, non-decreasing
=============  ============  =========  =====================================

Root attributes: ``format`` (``"aligndiff-behaviour"``), ``format_version``,
``metadata`` (a JSON object with at least ``"env"``) and ``content_sha256``
(the cached :func:`dataset_hash`).

Datasets imported without joint positions (``import_dataset`` on a D4RL or
Minari file lacking ``infos/qpos``/``infos/qvel``) store ``qpos`` and ``qvel``
filled with NaN and ``metadata["renderable"] = False``: they can train models
but cannot be rendered or scored by the attribute scripts.

The authors' released behaviour files (``{task}.hdf5`` of
ZibinDong/AlignDiff-ICLR2024: ``observations``, ``actions``, optional
``terminals``; Walker adds dm_control physics ``states``, Humanoid ``qpos`` and
``qvel``) import too. Their Walker is this project's dm_control walker; their
Hopper and Humanoid are gym MuJoCo robots with other bodies and observations,
imported as the environments in ``FOREIGN_ROBOTS`` (``gym-hopper``,
``gym-humanoid``): attribute models train on them, but nothing here can
render or simulate them.

Files are only ever written through :func:`save_dataset`, which writes a
temporary file beside the destination and renames it into place, so a reader
never sees a half-written dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from learning.common.atomic import atomic_path
from learning.data.quantities import ENV_TASKS, env_spec

FORMAT_NAME = "aligndiff-behaviour"
FORMAT_VERSION = 1

# Stored dtype and number of dimensions of every array, in storage order.
ARRAY_DTYPES: dict[str, type[np.generic]] = {
    "observations": np.float32,
    "actions": np.float32,
    "rewards": np.float32,
    "terminals": np.bool_,
    "timeouts": np.bool_,
    "qpos": np.float64,
    "qvel": np.float64,
    "episode_ids": np.int32,
}
ARRAY_NDIM = {
    "observations": 2,
    "actions": 2,
    "rewards": 1,
    "terminals": 1,
    "timeouts": 1,
    "qpos": 2,
    "qvel": 2,
    "episode_ids": 1,
}
ARRAY_KEYS = tuple(ARRAY_DTYPES)
_NUMERIC_KINDS = "biuf"  # bool, signed, unsigned, float


@dataclass(frozen=True)
class ForeignRobot:
    """A robot whose data this project stores but cannot simulate or render."""

    env: str  # the environment name datasets of it carry
    obs_dim: int
    act_dim: int
    nq: int  # width of its simulator's qpos (when the file has it)
    nv: int
    source: str  # whose simulator model the arrays belong to
    authors_task: str  # the task name in the authors' files


# The authors' gym robots (environments/hopper.py and humanoid.py there).
FOREIGN_ROBOTS: dict[str, ForeignRobot] = {
    "gym-hopper": ForeignRobot(
        env="gym-hopper",
        obs_dim=11,  # qpos[1:] (5) and clipped qvel (6)
        act_dim=3,
        nq=6,
        nv=6,
        source="the authors' MO-Hopper-v2 (gym MuJoCo, their hopper.xml)",
        authors_task="hopper",
    ),
    "gym-humanoid": ForeignRobot(
        env="gym-humanoid",
        obs_dim=270,  # gym Humanoid-v3's 376 with 106 entries masked out
        act_dim=17,
        nq=24,
        nv=23,
        source="the authors' MO-Humanoid-v4 (gym Humanoid-v3)",
        authors_task="humanoid",
    ),
}
NOT_RENDERABLE_FOREIGN = (
    "a gym robot of the authors; this project renders and simulates only its "
    "own robots"
)


def dataset_envs() -> tuple[str, ...]:
    """Every environment a dataset may be for: this project's robots, then foreign."""
    return (*ENV_TASKS, *FOREIGN_ROBOTS)


def robot_widths(env: str) -> dict[str, int]:
    """Widths of ``observations``, ``actions``, ``qpos`` and ``qvel`` for ``env``."""
    if env in FOREIGN_ROBOTS:
        robot = FOREIGN_ROBOTS[env]
        return {
            "observations": robot.obs_dim,
            "actions": robot.act_dim,
            "qpos": robot.nq,
            "qvel": robot.nv,
        }
    if env not in ENV_TASKS:
        raise ValueError(
            f"unknown environment {env!r}; known: {', '.join(dataset_envs())}"
        )
    spec = env_spec(env)
    return {
        "observations": spec.obs_dim,
        "actions": spec.act_dim,
        "qpos": spec.nq,
        "qvel": spec.nv,
    }


class DatasetError(ValueError):
    """A dataset file (or in-memory dataset) is missing, unreadable or wrong.

    ``path`` is the file at fault, ``key`` the array or attribute at fault
    (``None`` when the whole file is unusable); both are in the message.
    """

    def __init__(self, path: str | os.PathLike | None, key: str | None, problem: str):
        self.path = None if path is None else str(path)
        self.key = key
        self.problem = problem
        where = self.path or "<in-memory dataset>"
        if key is not None:
            where = f"{where} [{key}]"
        super().__init__(f"{where}: {problem}")

    def __reduce__(self):  # keeps the exception picklable (Celery results)
        return (type(self), (self.path, self.key, self.problem))


@dataclass
class BehaviourData:
    """Per-step arrays of a behaviour dataset; see the module docstring."""

    observations: np.ndarray  # (N, obs_dim) float32
    actions: np.ndarray  # (N, act_dim) float32
    rewards: np.ndarray  # (N,) float32
    terminals: np.ndarray  # (N,) bool
    timeouts: np.ndarray  # (N,) bool
    qpos: np.ndarray  # (N, nq) float64, NaN when not renderable
    qvel: np.ndarray  # (N, nv) float64, NaN when not renderable
    episode_ids: np.ndarray  # (N,) int32, non-decreasing
    metadata: dict[str, Any] = field(default_factory=dict)  # "env", settings, seed

    @property
    def n_steps(self) -> int:
        return int(len(self.observations))

    @property
    def env(self) -> str:
        return self.metadata["env"]

    @property
    def renderable(self) -> bool:
        return bool(self.metadata.get("renderable", True))

    def validate(self, source: str | os.PathLike | None = None) -> None:
        """Raise :class:`DatasetError` unless the arrays agree with each other.

        Checks numeric dtypes, dimensions, one length for every array,
        non-decreasing episode ids, a string ``metadata["env"]``, and, for an
        environment in ``ENV_TASKS``, the qpos/qvel/observation/action widths
        of its model. ``source`` names the file in messages.
        """
        if not isinstance(self.metadata, dict):
            raise DatasetError(source, "metadata", "must be a dict")
        if not isinstance(self.metadata.get("env"), str):
            raise DatasetError(source, "metadata", 'must name the environment ("env")')

        arrays = {key: getattr(self, key) for key in ARRAY_KEYS}
        for key, array in arrays.items():
            if not isinstance(array, np.ndarray):
                raise DatasetError(
                    source, key, f"must be a numpy array, got {type(array)}"
                )
            if array.dtype.kind not in _NUMERIC_KINDS:
                raise DatasetError(source, key, f"dtype {array.dtype} is not numeric")
            if array.ndim != ARRAY_NDIM[key]:
                raise DatasetError(
                    source,
                    key,
                    f"needs {ARRAY_NDIM[key]} dimension(s), got shape {array.shape}",
                )
        if arrays["episode_ids"].dtype.kind not in "iu":
            raise DatasetError(
                source,
                "episode_ids",
                f"dtype {arrays['episode_ids'].dtype} is not integer",
            )

        # The most common length is taken as right, so the odd one out is named.
        lengths = {key: len(array) for key, array in arrays.items()}
        expected = Counter(lengths.values()).most_common(1)[0][0]
        for key, length in lengths.items():
            if length != expected:
                raise DatasetError(
                    source,
                    key,
                    f"has {length} rows but the other arrays have {expected}",
                )

        if np.any(np.diff(arrays["episode_ids"].astype(np.int64)) < 0):
            raise DatasetError(source, "episode_ids", "must be non-decreasing")
        if self.renderable and not (
            np.all(np.isfinite(self.qpos)) and np.all(np.isfinite(self.qvel))
        ):
            raise DatasetError(
                source,
                "qpos" if not np.all(np.isfinite(self.qpos)) else "qvel",
                'contains NaN or inf but metadata does not say "renderable": false',
            )

        if self.env in FOREIGN_ROBOTS and self.renderable:
            raise DatasetError(
                source,
                "metadata",
                f'{self.env!r} is {NOT_RENDERABLE_FOREIGN}: "renderable" must be false',
            )
        if self.env in ENV_TASKS or self.env in FOREIGN_ROBOTS:
            widths = robot_widths(self.env)
            for key, width in widths.items():
                if arrays[key].shape[1] != width:
                    raise DatasetError(
                        source,
                        key,
                        f"has width {arrays[key].shape[1]}, but the {self.env!r} "
                        f"model needs {width}",
                    )


def _canonical(data: BehaviourData) -> BehaviourData:
    """Copy of ``data`` with every array in its stored dtype, C-contiguous."""
    arrays = {}
    for key, dtype in ARRAY_DTYPES.items():
        array = getattr(data, key)
        if dtype is np.bool_ and array.dtype != np.bool_:
            array = array != 0
        arrays[key] = np.ascontiguousarray(array, dtype=dtype)
    return BehaviourData(**arrays, metadata=dict(data.metadata))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _content_hash(data: BehaviourData) -> str:
    """sha256 over env name and every array's dtype, shape and bytes."""
    digest = hashlib.sha256()
    digest.update(f"env={data.env}\n".encode())
    for key in ARRAY_KEYS:
        array = getattr(data, key)
        digest.update(f"{key}:{array.dtype.str}:{array.shape}\n".encode())
        digest.update(np.ascontiguousarray(array).data)
    return digest.hexdigest()


def save_dataset(path: str | os.PathLike, data: BehaviourData) -> None:
    """Validate ``data`` and write it to ``path`` atomically.

    The file is written to a temporary file in the same directory, flushed to
    disk and renamed over ``path``: on any failure ``path`` keeps its previous
    content (or stays absent) and no temporary file is left behind.
    """
    path = Path(path)
    data.validate(source=path)
    data = _canonical(data)
    try:
        metadata_json = json.dumps(data.metadata, sort_keys=True, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise DatasetError(
            path, "metadata", f"is not JSON-serialisable: {exc}"
        ) from exc
    content_hash = _content_hash(data)

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h5:
        h5.attrs["format"] = FORMAT_NAME
        h5.attrs["format_version"] = FORMAT_VERSION
        h5.attrs["metadata"] = metadata_json
        h5.attrs["content_sha256"] = content_hash
        for key in ARRAY_KEYS:
            h5.create_dataset(key, data=getattr(data, key))


def _open_hdf5(path: Path) -> h5py.File:
    if not path.is_file():
        raise DatasetError(path, None, "no such file")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise DatasetError(
            path, None, f"not a readable HDF5 file (corrupt or truncated?): {exc}"
        ) from exc


def _read_array(h5: h5py.File, key: str, path: Path) -> np.ndarray:
    """Read dataset ``key`` of an open file, naming the key on any failure."""
    try:
        node = h5[key]
    except KeyError as exc:
        raise DatasetError(path, key, "missing") from exc
    except (OSError, RuntimeError, ValueError) as exc:
        raise DatasetError(path, key, f"cannot be read (corrupt file?): {exc}") from exc
    if not isinstance(node, h5py.Dataset):
        raise DatasetError(path, key, "is a group, expected an array")
    if node.dtype.kind not in _NUMERIC_KINDS:
        raise DatasetError(path, key, f"dtype {node.dtype} is not numeric")
    try:
        return node[()]
    except (OSError, RuntimeError, ValueError) as exc:
        raise DatasetError(
            path, key, f"cannot be read (file truncated or corrupt?): {exc}"
        ) from exc


def _read_metadata(h5: h5py.File, path: Path) -> dict[str, Any]:
    if h5.attrs.get("format") != FORMAT_NAME or "format_version" not in h5.attrs:
        raise DatasetError(
            path,
            "format_version",
            f"not an {FORMAT_NAME} file (use import_dataset for D4RL or Minari files)",
        )
    version = int(h5.attrs["format_version"])
    if version > FORMAT_VERSION:
        raise DatasetError(
            path,
            "format_version",
            f"format version {version} is newer than this code ({FORMAT_VERSION})",
        )
    raw = h5.attrs.get("metadata")
    if isinstance(raw, bytes):
        raw = raw.decode()
    try:
        metadata = json.loads(raw) if isinstance(raw, str) else None
    except json.JSONDecodeError as exc:
        raise DatasetError(path, "metadata", f"is not valid JSON: {exc}") from exc
    if not isinstance(metadata, dict):
        raise DatasetError(path, "metadata", "missing or not a JSON object")
    return metadata


def load_dataset(path: str | os.PathLike, *, env: str | None = None) -> BehaviourData:
    """Read and validate a dataset written by :func:`save_dataset`.

    ``env``, when given, must equal the file's ``metadata["env"]``. Every
    problem raises :class:`DatasetError` naming the file and the key.
    """
    path = Path(path)
    with _open_hdf5(path) as h5:
        metadata = _read_metadata(h5, path)
        arrays = {key: _read_array(h5, key, path) for key in ARRAY_KEYS}
    data = BehaviourData(**arrays, metadata=metadata)
    data.validate(source=path)
    if env is not None and data.env != env:
        raise DatasetError(
            path, "metadata.env", f"dataset is for {data.env!r}, expected {env!r}"
        )
    return _canonical(data)


def dataset_hash(path: str | os.PathLike) -> str:
    """Content hash of a dataset file (hex sha256 of env name and arrays).

    Rewriting the same data gives the same hash; any change to an array gives
    a new one. The value is cached in the file by :func:`save_dataset`.
    """
    path = Path(path)
    with _open_hdf5(path) as h5:
        cached = h5.attrs.get("content_sha256")
    if isinstance(cached, bytes):
        cached = cached.decode()
    if isinstance(cached, str) and cached:
        return cached
    return _content_hash(load_dataset(path))


def concatenate(parts: list[BehaviourData]) -> BehaviourData:
    """Join datasets of one environment; episodes are renumbered 0..k-1.

    The result's metadata is ``{"env", "renderable", "concatenated_from":
    [metadata of each part]}``.
    """
    if not parts:
        raise ValueError("concatenate needs at least one dataset")
    envs = {part.env for part in parts}
    if len(envs) != 1:
        raise ValueError(
            f"cannot concatenate datasets of different envs: {sorted(envs)}"
        )
    for index, part in enumerate(parts):
        part.validate(source=f"<part {index}>")

    episode_ids = []
    offset = 0
    for part in parts:
        # ids are non-decreasing, so the inverse of unique is 0..k_i-1 in order
        _, local = np.unique(part.episode_ids, return_inverse=True)
        episode_ids.append(local.reshape(-1) + offset)
        offset += int(local.max()) + 1 if len(local) else 0

    arrays = {
        key: np.concatenate([getattr(part, key) for part in parts])
        for key in ARRAY_KEYS
        if key != "episode_ids"
    }
    metadata = {
        "env": envs.pop(),
        "renderable": all(part.renderable for part in parts),
        "concatenated_from": [part.metadata for part in parts],
    }
    return _canonical(
        BehaviourData(
            **arrays, episode_ids=np.concatenate(episode_ids), metadata=metadata
        )
    )


def first_steps(
    data: BehaviourData, n: int, *, metadata: dict[str, Any] | None = None
) -> BehaviourData:
    """The dataset's first ``n`` steps (every array), with ``metadata`` (by
    default the dataset's own)."""
    return BehaviourData(
        **{key: np.asarray(getattr(data, key))[:n] for key in ARRAY_KEYS},
        metadata=dict(data.metadata if metadata is None else metadata),
    )


def episode_bounds(data: BehaviourData) -> list[tuple[int, int]]:
    """``(start, end)`` step ranges (end exclusive) of each episode, in order."""
    if data.n_steps == 0:
        return []
    changes = np.flatnonzero(np.diff(data.episode_ids)) + 1
    starts = [0, *changes.tolist()]
    ends = [*changes.tolist(), data.n_steps]
    return list(zip(starts, ends, strict=True))


def segment_starts(
    data: BehaviourData, length: int, stride: int | None = None
) -> np.ndarray:
    """Start indices of every ``length``-step window lying inside one episode.

    Windows start at each episode's first step and every ``stride`` steps
    after (``stride`` defaults to ``length``: non-overlapping windows); an
    episode shorter than ``length`` contributes none.
    """
    stride = length if stride is None else stride
    if length < 1 or stride < 1:
        raise ValueError(f"length and stride must be >= 1, got {length}, {stride}")
    starts = [
        np.arange(start, end - length + 1, stride, dtype=np.int64)
        for start, end in episode_bounds(data)
    ]
    return np.concatenate(starts) if starts else np.zeros(0, dtype=np.int64)


# ---------------------------------------------------------------- importers


def _expect_width(array: np.ndarray, width: int, path: Path, key: str) -> None:
    if array.ndim != 2 or array.shape[1] != width:
        raise DatasetError(
            path, key, f"expected shape (rows, {width}), got {array.shape}"
        )


def _expect_rows(array: np.ndarray, rows: int, path: Path, key: str) -> None:
    if len(array) != rows:
        raise DatasetError(path, key, f"has {len(array)} rows, expected {rows}")


def _as_bool(array: np.ndarray) -> np.ndarray:
    return np.asarray(array).reshape(-1) != 0


def _read_joint_states(
    h5: h5py.Group, prefix: str, path: Path, rows: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """``infos/qpos`` and ``infos/qvel`` (both or neither), cut to ``rows``."""
    qpos_key, qvel_key = f"{prefix}infos/qpos", f"{prefix}infos/qvel"
    has_qpos, has_qvel = qpos_key in h5, qvel_key in h5
    if not has_qpos and not has_qvel:
        return None
    if has_qpos != has_qvel:
        missing = qvel_key if has_qpos else qpos_key
        raise DatasetError(
            path, missing, "missing (infos/qpos and infos/qvel go together)"
        )
    qpos = _read_array(h5, qpos_key, path)
    qvel = _read_array(h5, qvel_key, path)
    # Minari records infos at reset too, giving one row more than actions.
    for key, array in ((qpos_key, qpos), (qvel_key, qvel)):
        if len(array) not in (rows, rows + 1):
            raise DatasetError(path, key, f"has {len(array)} rows, expected {rows}")
    return qpos[:rows], qvel[:rows]


def _read_d4rl(h5: h5py.File, path: Path) -> dict[str, np.ndarray]:
    observations = _read_array(h5, "observations", path)
    rows = len(observations)
    arrays = {
        "observations": observations,
        "actions": _read_array(h5, "actions", path),
        "rewards": _read_array(h5, "rewards", path).reshape(-1),
        "terminals": _as_bool(_read_array(h5, "terminals", path)),
        # Old D4RL files have no timeouts; then only terminals end episodes.
        "timeouts": (
            _as_bool(_read_array(h5, "timeouts", path))
            if "timeouts" in h5
            else np.zeros(rows, dtype=bool)
        ),
    }
    for key, array in arrays.items():
        _expect_rows(array, rows, path, key)
    episode_end = arrays["terminals"] | arrays["timeouts"]
    # A step after an episode end starts the next episode.
    arrays["episode_ids"] = np.concatenate(
        [[0], np.cumsum(episode_end[:-1], dtype=np.int64)]
    )[:rows]
    joints = _read_joint_states(h5, "", path, rows)
    if joints is not None:
        arrays["qpos"], arrays["qvel"] = joints
    return arrays


def _read_minari(
    h5: h5py.File, path: Path, episode_names: list[str]
) -> dict[str, np.ndarray]:
    columns: dict[str, list[np.ndarray]] = {
        key: [] for key in ("observations", "actions", "rewards", "terminals")
    }
    columns.update(timeouts=[], episode_ids=[], qpos=[], qvel=[])
    renderable = True
    episode_id = 0
    for name in episode_names:
        group = h5[name]
        if isinstance(group.get("observations"), h5py.Group):
            raise DatasetError(
                path,
                f"{name}/observations",
                "dictionary observations are not supported; flatten them first",
            )
        actions = _read_array(h5, f"{name}/actions", path)
        steps = len(actions)
        observations = _read_array(h5, f"{name}/observations", path)
        _expect_rows(observations, steps + 1, path, f"{name}/observations")
        episode = {
            "observations": observations[:steps],  # drop the final observation
            "actions": actions,
            "rewards": _read_array(h5, f"{name}/rewards", path).reshape(-1),
            "terminals": _as_bool(_read_array(h5, f"{name}/terminations", path)),
            "timeouts": _as_bool(_read_array(h5, f"{name}/truncations", path)),
        }
        for key, source_key in (("rewards", "rewards"), ("terminals", "terminations")):
            _expect_rows(episode[key], steps, path, f"{name}/{source_key}")
        _expect_rows(episode["timeouts"], steps, path, f"{name}/truncations")
        joints = _read_joint_states(h5, f"{name}/", path, steps)
        if steps == 0:
            continue
        renderable = renderable and joints is not None
        for key, array in episode.items():
            columns[key].append(array)
        columns["episode_ids"].append(np.full(steps, episode_id, dtype=np.int64))
        if joints is not None:
            columns["qpos"].append(joints[0])
            columns["qvel"].append(joints[1])
        episode_id += 1
    if episode_id == 0:
        raise DatasetError(path, episode_names[0], "no episode has any steps")
    arrays = {key: np.concatenate(parts) for key, parts in columns.items() if parts}
    if not renderable:  # some episodes lack joint states: treat all as lacking
        arrays.pop("qpos", None)
        arrays.pop("qvel", None)
    return arrays


# Episode length of the authors' files that have no terminals (their
# train_attr_func.py: 500 steps for Hopper, 1000 for the others).
AUTHORS_EPISODE_STEPS = {"walker": 1000, "gym-hopper": 500, "gym-humanoid": 1000}


def _read_authors(
    h5: h5py.File, path: Path, *, env: str, episode_steps: int | None
) -> tuple[dict[str, np.ndarray], str | None]:
    """The authors' behaviour layout; returns the arrays and, when the steps
    cannot be rendered, why not."""
    observations = _read_array(h5, "observations", path)
    if env not in AUTHORS_EPISODE_STEPS:
        # Their hopper is MO-Hopper-v2 at 0.008 s a step, this project's
        # steps 0.02 s: the same widths, not the same data.
        raise DatasetError(
            path,
            "observations",
            f"is in the authors' layout, which holds {', '.join(AUTHORS_EPISODE_STEPS)}"
            f" data, not {env!r}{_foreign_hint(env, {'observations': observations})}",
        )
    rows = len(observations)
    actions = _read_array(h5, "actions", path)
    _expect_rows(actions, rows, path, "actions")
    if "terminals" in h5:
        terminals = _as_bool(_read_array(h5, "terminals", path))
        _expect_rows(terminals, rows, path, "terminals")
        timeouts = np.zeros(rows, dtype=bool)
    else:
        # Fixed-length episodes, each ended by its time limit.
        steps = episode_steps or AUTHORS_EPISODE_STEPS.get(env, 1000)
        if steps < 1 or rows % steps:
            raise DatasetError(
                path,
                "observations",
                f"has {rows} rows and no terminals, so episodes must be "
                f"{steps} steps each, but {rows} is not a multiple of {steps} "
                "(give the episode length)",
            )
        terminals = np.zeros(rows, dtype=bool)
        timeouts = (np.arange(rows) % steps) == steps - 1
    episode_end = terminals | timeouts
    arrays = {
        "observations": observations,
        "actions": actions,
        "rewards": np.zeros(rows, dtype=np.float32),  # not in the authors' files
        "terminals": terminals,
        "timeouts": timeouts,
        "episode_ids": np.concatenate(
            [[0], np.cumsum(episode_end[:-1], dtype=np.int64)]
        )[:rows],
    }
    widths = robot_widths(env)
    nq, nv = widths["qpos"], widths["qvel"]
    has_qpos, has_qvel = "qpos" in h5, "qvel" in h5
    if "states" in h5:
        # dm_control's physics.get_state(): qpos, qvel, then actuator
        # activations (none for the walker).
        states = _read_array(h5, "states", path)
        _expect_rows(states, rows, path, "states")
        if states.ndim != 2 or states.shape[1] != nq + nv:
            raise DatasetError(
                path,
                "states",
                f"expected shape (rows, {nq + nv}): the {env} model's qpos ({nq}) "
                f"and qvel ({nv}), got {states.shape}",
            )
        arrays["qpos"], arrays["qvel"] = states[:, :nq], states[:, nq:]
    elif has_qpos or has_qvel:
        if has_qpos != has_qvel:
            missing = "qvel" if has_qpos else "qpos"
            raise DatasetError(path, missing, "missing (qpos and qvel go together)")
        for key in ("qpos", "qvel"):
            arrays[key] = _read_array(h5, key, path)
            _expect_rows(arrays[key], rows, path, key)
            _expect_width(arrays[key], widths[key], path, key)
    if env in FOREIGN_ROBOTS:
        return arrays, NOT_RENDERABLE_FOREIGN
    if "qpos" not in arrays:
        return arrays, "the file has no physics state (states, or qpos and qvel)"
    return arrays, None


def _foreign_hint(env: str, arrays: dict[str, np.ndarray]) -> str:
    """A pointer to the foreign robot whose widths the arrays have, if any."""
    width = arrays["observations"].shape[1] if arrays["observations"].ndim == 2 else 0
    for robot in FOREIGN_ROBOTS.values():
        if robot.env != env and robot.obs_dim == width:
            return (
                f"; {width}-wide observations are {robot.source}: import it "
                f"with env {robot.env!r}"
            )
    return ""


def import_dataset(
    src: str | os.PathLike,
    dst: str | os.PathLike,
    *,
    env: str,
    episode_steps: int | None = None,
) -> BehaviourData:
    """Convert a D4RL-style or Minari-style HDF5 file into a dataset at ``dst``.

    D4RL-style: top-level ``observations``, ``actions``, ``rewards``,
    ``terminals``, ``timeouts`` (optional) and optionally ``infos/qpos`` and
    ``infos/qvel``; a new episode starts after each terminal or timeout.

    Minari-style: groups ``episode_0``, ``episode_1``, ... each with
    ``observations`` (T+1, d), ``actions`` (T, a), ``rewards``,
    ``terminations``, ``truncations`` (T,) and optionally ``infos/qpos`` and
    ``infos/qvel`` (T or T+1 rows); each group is one episode, and its final
    observation is dropped so that row t is (s_t, a_t, r_t).

    The authors' layout (top-level ``observations`` and ``actions`` and no
    ``rewards``): optional ``terminals``, else episodes of ``episode_steps``
    (by default `AUTHORS_EPISODE_STEPS`); Walker's ``states`` (dm_control
    ``physics.get_state()``) become ``qpos``/``qvel``; Humanoid's ``qpos`` and
    ``qvel`` are kept. Rewards are zero: those files have none.

    Without joint states the import still succeeds: ``qpos``/``qvel`` are NaN
    and ``metadata["renderable"]`` is ``False``, with the reason in
    ``metadata["not_renderable"]``. The arrays must fit ``env``'s model
    (observation, action, qpos and qvel widths); a file in the authors' layout
    must be of one of their robots (walker, or a foreign robot of
    `FOREIGN_ROBOTS`: their Hopper steps 0.008 s, this project's 0.02 s), else
    it is refused, naming the foreign robot it fits.
    """
    src, dst = Path(src), Path(dst)
    widths = robot_widths(env)
    not_renderable: str | None = None
    with _open_hdf5(src) as h5:
        episode_names = sorted(
            (key for key in h5 if re.fullmatch(r"episode_\d+", key)),
            key=lambda key: int(key.split("_")[1]),
        )
        if isinstance(h5.get("observations"), h5py.Dataset) and "rewards" not in h5:
            source_format = "aligndiff-authors"
            arrays, not_renderable = _read_authors(
                h5, src, env=env, episode_steps=episode_steps
            )
        elif isinstance(h5.get("observations"), h5py.Dataset):
            source_format = "d4rl"
            arrays = _read_d4rl(h5, src)
        elif episode_names:
            source_format = "minari"
            arrays = _read_minari(h5, src, episode_names)
        else:
            raise DatasetError(
                src,
                "observations",
                "neither D4RL-style (top-level observations) nor Minari-style "
                "(episode_N groups)",
            )

    if source_format != "aligndiff-authors" and "qpos" not in arrays:
        not_renderable = "the file has no joint states (infos/qpos, infos/qvel)"
    renderable = not_renderable is None
    rows = len(arrays["observations"])
    if "qpos" in arrays:
        prefix = "" if source_format == "aligndiff-authors" else "infos/"
        _expect_width(arrays["qpos"], widths["qpos"], src, f"{prefix}qpos")
        _expect_width(arrays["qvel"], widths["qvel"], src, f"{prefix}qvel")
    else:
        arrays["qpos"] = np.full((rows, widths["qpos"]), np.nan)
        arrays["qvel"] = np.full((rows, widths["qvel"]), np.nan)
    for key in ("observations", "actions"):
        array = arrays[key]
        if array.ndim != 2 or array.shape[1] != widths[key]:
            raise DatasetError(
                src,
                key,
                f"expected shape (rows, {widths[key]}) for {env!r}, got "
                f"{array.shape}{_foreign_hint(env, arrays)}",
            )

    metadata: dict[str, Any] = {
        "env": env,
        "generator": "import",
        "source_format": source_format,
        "source_file": str(src),
        "renderable": renderable,
    }
    if not_renderable is not None:
        metadata["not_renderable"] = not_renderable
    if source_format == "aligndiff-authors":
        metadata["rewards_recorded"] = False
    data = BehaviourData(**arrays, metadata=metadata)
    data.validate(source=src)
    data = _canonical(data)
    save_dataset(dst, data)
    return data
