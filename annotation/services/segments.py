"""The segments of a dataset's episodes that pairs are drawn from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models import BehaviourDataset

# Segments for pairs start on this grid inside an episode.
SEGMENT_STRIDE = 50


@dataclass(frozen=True)
class _Segments:
    observations: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    starts: np.ndarray
    dt: float


def _load_segments(dataset: BehaviourDataset, length: int) -> _Segments:
    from learning.data.datasets import load_dataset, segment_starts

    data = load_dataset(dataset.file_path, env=dataset.env)
    return _Segments(
        observations=data.observations,
        qpos=data.qpos,
        qvel=data.qvel,
        starts=segment_starts(data, length, stride=SEGMENT_STRIDE),
        dt=_control_dt(data.metadata, dataset.env),
    )


def _control_dt(metadata: dict, env: str) -> float:
    from learning.data.quantities import env_spec

    return float(metadata.get("control_timestep", env_spec(env).control_dt))
