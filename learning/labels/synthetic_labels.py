"""Synthetic feedback: segment pairs labelled by the attribute scripts.

The paper's "-S" settings replace the crowd with scripts that read physical
quantities off MuJoCo (appendix A). Here a pair of 100-step segments (the
length of the annotators' 3-second clips) is drawn uniformly from the
windows of a behaviour dataset and every scripted attribute is labelled with
`learning.data.attributes.pair_label`: first stronger (1), equal within the
attribute's threshold (0), second stronger (-1). Attributes without a script
(humanness) keep ``mask = False``.

    pairs = sample_segment_pairs(data, 4_200, seed=0)
    feedback = label_segment_pairs(data, pairs)           # FeedbackPairs
    train, held_out = split_feedback(feedback, 1_000, seed=0)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from learning.data.attributes import ATTRIBUTES, pair_label, segment_attributes
from learning.data.datasets import BehaviourData, DatasetError, segment_starts
from learning.data.quantities import env_spec
from learning.labels.pairs import FeedbackPairs

SEGMENT_LENGTH = 100  # steps per clip, as the paper's 100-step videos

_LABEL_VALUE = {"left": 1, "equal": 0, "right": -1}


@dataclass(frozen=True)
class SegmentPairs:
    """Start steps of the two segments of each pair, all ``length`` long."""

    starts1: np.ndarray  # (N,) int64
    starts2: np.ndarray  # (N,) int64
    length: int

    def __len__(self) -> int:
        return len(self.starts1)

    def subset(self, indices: np.ndarray) -> SegmentPairs:
        indices = np.asarray(indices, dtype=np.int64)
        return SegmentPairs(self.starts1[indices], self.starts2[indices], self.length)


def sample_segment_pairs(
    data: BehaviourData,
    n_pairs: int,
    *,
    length: int = SEGMENT_LENGTH,
    seed: int,
) -> SegmentPairs:
    """``n_pairs`` pairs of distinct windows, each drawn uniformly.

    A window is any ``length``-step stretch inside one episode (stride 1);
    the two windows of a pair may come from the same episode. The same
    ``seed`` gives the same pairs.
    """
    if n_pairs < 0:
        raise ValueError(f"n_pairs must be >= 0, got {n_pairs}")
    windows = segment_starts(data, length, stride=1)  # (W,)
    if len(windows) < 2:
        raise DatasetError(
            None,
            "episode_ids",
            f"needs at least two {length}-step windows inside episodes, has {len(windows)}",
        )
    rng = np.random.default_rng(seed)
    first = rng.integers(0, len(windows), size=n_pairs)  # (N,)
    # Uniform over the other windows: shift by 1..W-1 places.
    second = (first + rng.integers(1, len(windows), size=n_pairs)) % len(windows)
    return SegmentPairs(windows[first], windows[second], length)


def segment_observations(
    data: BehaviourData, starts: np.ndarray, length: int
) -> np.ndarray:
    """Observations of the windows starting at ``starts``, (N, length, obs_dim)."""
    steps = np.asarray(starts, dtype=np.int64)[:, None] + np.arange(
        length
    )  # (N, length)
    return data.observations[steps]  # (N, length, obs_dim)


def script_values(
    data: BehaviourData, starts: np.ndarray, length: int, *, progress: bool = False
) -> dict[str, np.ndarray]:
    """Script value of every scripted attribute per window, each (N,) float64."""
    if not data.renderable:
        raise DatasetError(
            None,
            "qpos",
            "dataset has no joint positions (renderable: false); scripts cannot label it",
        )
    dt = env_spec(data.env).control_dt
    starts = np.asarray(starts, dtype=np.int64)
    unique, inverse = np.unique(starts, return_inverse=True)
    rows: list[dict[str, float]] = []
    for start in tqdm(
        unique, desc="attribute scripts", unit="segment", disable=not progress
    ):
        end = int(start) + length
        rows.append(
            segment_attributes(data.env, data.qpos[start:end], data.qvel[start:end], dt)
        )
    names = list(rows[0]) if rows else []
    return {
        name: np.array([row[name] for row in rows], dtype=np.float64)[
            inverse.reshape(-1)
        ]
        for name in names
    }


def label_segment_pairs(
    data: BehaviourData, pairs: SegmentPairs, *, progress: bool = True
) -> FeedbackPairs:
    """Script labels of ``pairs`` for every attribute of the dataset's env.

    Attributes without a script get label 0 and ``mask = False``.
    """
    attributes = ATTRIBUTES[data.env]
    both = np.concatenate([pairs.starts1, pairs.starts2])
    values = script_values(data, both, pairs.length, progress=progress)
    n = len(pairs)
    labels = np.zeros((n, len(attributes)), dtype=np.int8)
    mask = np.zeros((n, len(attributes)), dtype=bool)
    for i, attribute in enumerate(attributes):
        if not attribute.has_script:
            continue
        first, second = values[attribute.name][:n], values[attribute.name][n:]
        labels[:, i] = [
            _LABEL_VALUE[pair_label(data.env, attribute.name, a, b)]
            for a, b in zip(first, second, strict=True)
        ]
        mask[:, i] = True
    return FeedbackPairs(
        obs1=segment_observations(data, pairs.starts1, pairs.length),
        obs2=segment_observations(data, pairs.starts2, pairs.length),
        labels=labels,
        mask=mask,
        attributes=tuple(attribute.name for attribute in attributes),
    )


def synthetic_feedback(
    data: BehaviourData,
    n_pairs: int,
    *,
    length: int = SEGMENT_LENGTH,
    seed: int,
    progress: bool = True,
) -> FeedbackPairs:
    """`sample_segment_pairs` then `label_segment_pairs`."""
    pairs = sample_segment_pairs(data, n_pairs, length=length, seed=seed)
    return label_segment_pairs(data, pairs, progress=progress)


def split_feedback(
    pairs: FeedbackPairs, n_held_out: int, *, seed: int
) -> tuple[FeedbackPairs, FeedbackPairs]:
    """(train, held_out): a seeded random ``n_held_out`` pairs are held out."""
    if not 0 <= n_held_out <= len(pairs):
        raise ValueError(f"n_held_out must be in [0, {len(pairs)}], got {n_held_out}")
    order = np.random.default_rng(seed).permutation(len(pairs))
    return pairs.subset(np.sort(order[n_held_out:])), pairs.subset(
        np.sort(order[:n_held_out])
    )
