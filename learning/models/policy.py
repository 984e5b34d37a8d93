"""What every attribute-conditioned controller shares: the policy interface and
the relabelled training windows.

A *policy* is anything that turns observations and a preference
``(target, mask)`` into actions: the AlignDiff planner and the baselines GC,
SM and TDL all implement `Policy`, so the evaluation (`learning.evaluation.trials`)
runs any of them the same way. Calls are batched over independent trials: row
``b`` of every argument belongs to trial ``b``, and ``reset`` starts fresh
trials (a policy with memory, SM's history or the planner's warm start, forgets
it there).

`PlanningData` pairs a behaviour dataset with its strength labels
(`learning.models.relabel`): window ``j`` covers steps ``starts[j] .. starts[j]+H-1``
of one episode and carries the strength vector ``strengths[j]`` in [0, 1]^k.
Every learner samples its batches from here, so all of them see the same data
and the same labels.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from learning.data.datasets import BehaviourData
from learning.models.relabel import StrengthLabels

_STD_FLOOR = 1e-3  # a constant observation dimension is divided by this, not 0
ACTION_SCALE_FLOOR = 1e-3  # see `PlanningData.action_scale`


@runtime_checkable
class Policy(Protocol):
    """A controller conditioned on attribute strengths; see the module docstring."""

    name: str  # "AlignDiff", "GC", "SM", "TDL"
    env: str
    attributes: tuple[str, ...]  # order of the k columns of target and mask

    def reset(self, n_trials: int) -> None:
        """Start ``n_trials`` new trials; forget any history or earlier plan."""

    def act(
        self, observations: np.ndarray, target: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """Actions (B, act_dim) for observations (B, obs_dim), target and mask (B, k).

        ``target`` holds strengths in [0, 1]; ``mask`` is 0/1 (float or bool);
        a 0 means the attribute is not asked for.
        """


@dataclass
class PlanningData:
    """Relabelled windows of a behaviour dataset; see the module docstring."""

    observations: np.ndarray  # (N, obs_dim) float32, the dataset's steps
    actions: np.ndarray  # (N, act_dim) float32
    episode_ids: np.ndarray  # (N,) int
    starts: np.ndarray  # (M,) int64, first step of each window
    strengths: np.ndarray  # (M, k) float32 in [0, 1]
    labelled: np.ndarray  # (k,) bool: False = no label ever seen (always masked)
    attributes: tuple[str, ...]
    horizon: int  # H
    env: str
    obs_mean: np.ndarray  # (obs_dim,) float32
    obs_std: np.ndarray  # (obs_dim,) float32, floored at 1e-3
    action_low: np.ndarray  # (act_dim,) float32
    action_high: np.ndarray  # (act_dim,) float32
    # (N, act_dim) float32: what the simulator executed at each step, where it
    # differs from `actions` (a generated dataset's DART noise; see
    # learning.data.generate.executed_actions); None when unknown.
    executed_actions: np.ndarray | None = None

    @classmethod
    def from_labels(
        cls,
        data: BehaviourData,
        labels: StrengthLabels,
        *,
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
    ) -> PlanningData:
        """Join ``data`` and the strength labels relabelled from it."""
        from learning.data.generate import executed_actions  # loads the simulator

        if labels.env != data.env:
            raise ValueError(
                f"strength labels are for env {labels.env!r}, "
                f"the dataset is {data.env!r}"
            )
        if len(labels) == 0:
            raise ValueError("the strength labels hold no window")
        last = int(labels.window_starts.max()) + labels.horizon
        if last > data.n_steps:
            raise ValueError(
                f"strength windows reach step {last}, the dataset has "
                f"{data.n_steps} steps: the labels belong to another dataset"
            )
        observations = np.asarray(data.observations, dtype=np.float32)
        mean = observations.mean(axis=0)
        std = np.maximum(observations.std(axis=0), _STD_FLOOR)
        actions = np.asarray(data.actions, dtype=np.float32)
        low = actions.min(axis=0) if action_low is None else action_low
        high = actions.max(axis=0) if action_high is None else action_high
        return cls(
            observations=observations,
            actions=actions,
            episode_ids=np.asarray(data.episode_ids),
            starts=np.asarray(labels.window_starts, dtype=np.int64),
            strengths=np.asarray(labels.normalised, dtype=np.float32),
            labelled=np.asarray(labels.labelled, dtype=bool),
            attributes=tuple(labels.attributes),
            horizon=int(labels.horizon),
            env=data.env,
            obs_mean=mean.astype(np.float32),
            obs_std=std.astype(np.float32),
            action_low=np.asarray(low, dtype=np.float32),
            action_high=np.asarray(high, dtype=np.float32),
            executed_actions=executed_actions(data),
        )

    def fingerprint(self, fields: tuple[str, ...]) -> str:
        """sha256 over the env, attributes, horizon and the named array fields:
        what a model learns from, so a resumed training run can refuse other data."""
        digest = hashlib.sha256()
        digest.update(
            json.dumps([self.env, list(self.attributes), self.horizon]).encode()
        )
        for name in fields:
            array = np.ascontiguousarray(getattr(self, name))
            digest.update(f"{array.dtype.str}:{array.shape}".encode())
            digest.update(array.data)
        return digest.hexdigest()

    @property
    def n_windows(self) -> int:
        return int(len(self.starts))

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def n_attributes(self) -> int:
        return len(self.attributes)

    def action_scale(self) -> np.ndarray:
        """(act_dim,) float32 max(|low|, |high|) per action dimension, the unit
        the models learn actions in ([-1, 1] stays as it is); at least
        ``ACTION_SCALE_FLOOR``, which an action that never moves is divided by."""
        scale = np.maximum(np.abs(self.action_low), np.abs(self.action_high))
        return np.maximum(scale, ACTION_SCALE_FLOOR).astype(np.float32)

    def normalise(self, observations: np.ndarray) -> np.ndarray:
        """Observations standardised with the dataset's mean and std."""
        return ((observations - self.obs_mean) / self.obs_std).astype(np.float32)

    def window_steps(self, window_ids: np.ndarray) -> np.ndarray:
        """Step indices (B, H) of the given windows."""
        return self.starts[window_ids][:, None] + np.arange(self.horizon)[None, :]

    def windows(self, window_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw observations (B, H, obs_dim) and actions (B, H, act_dim)."""
        steps = self.window_steps(np.asarray(window_ids))
        return self.observations[steps], self.actions[steps]

    def sample_windows(self, rng: np.random.Generator, batch_size: int) -> np.ndarray:
        """Uniformly drawn window ids (batch_size,)."""
        return rng.integers(0, self.n_windows, size=batch_size)

    def sample_masks(
        self, rng: np.random.Generator, batch_size: int, *, p_keep: float = 0.8
    ) -> np.ndarray:
        """Attribute masks (B, k) float32: Bernoulli(p_keep) per attribute.

        Attributes without labels are always 0, so no learner conditions on
        them.
        """
        masks = rng.random((batch_size, self.n_attributes)) < p_keep
        return (masks & self.labelled[None, :]).astype(np.float32)

    def random_preferences(
        self, rng: np.random.Generator, n: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Targets uniform in [0, 1] and masks with at least one labelled 1.

        The evaluation's trial conditions: each labelled attribute is asked for
        with probability 1/2, and a trial that drew none asks for one at random.
        """
        labelled = np.flatnonzero(self.labelled)
        if len(labelled) == 0:
            raise ValueError("no attribute has labels: nothing can be asked for")
        target = rng.random((n, self.n_attributes)).astype(np.float32)
        mask = np.zeros((n, self.n_attributes), np.float32)
        mask[:, labelled] = rng.random((n, len(labelled))) < 0.5
        empty = mask.sum(axis=1) == 0
        mask[np.flatnonzero(empty), rng.choice(labelled, size=int(empty.sum()))] = 1.0
        return target, mask


class StrengthScorer(Protocol):
    """Relative strengths in [0, 1] of state windows, as the relabelling gave them."""

    attributes: tuple[str, ...]

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Strengths (N, k) float32 of raw observation windows (N, L, obs_dim)."""


class ASMScorer:
    """The attribute strength model, normalised like the dataset's labels.

    Raw ensemble means are mapped to [0, 1] with the relabelling's per-attribute
    minimum and maximum (`normalise_strengths`), so a planner's candidates and
    the dataset windows it learnt from are on one scale.
    """

    def __init__(self, asm, labels: StrengthLabels, *, batch_size: int = 1024):
        if tuple(asm.attributes) != tuple(labels.attributes):
            raise ValueError(
                f"the attribute model has attributes {tuple(asm.attributes)}, "
                f"the strength labels {tuple(labels.attributes)}"
            )
        self.asm = asm
        self.attributes = tuple(labels.attributes)
        self.raw_min = np.asarray(labels.raw_min, dtype=np.float32)
        self.raw_max = np.asarray(labels.raw_max, dtype=np.float32)
        self.batch_size = batch_size

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        from learning.models.relabel import normalise_strengths

        raw, _ = self.asm.predict(
            np.asarray(observations, dtype=np.float32), batch_size=self.batch_size
        )
        return normalise_strengths(raw, self.raw_min, self.raw_max)
