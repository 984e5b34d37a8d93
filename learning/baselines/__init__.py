"""The paper's baselines (section 5, appendix C), on the same relabelled data
(`learning.models.policy.PlanningData`) and the same attribute model as AlignDiff:

- GC (`learning.baselines.gc`): goal-conditioned behaviour cloning, RvS-style.
- SM (`learning.baselines.sm`): a Decision-Transformer-style causal transformer.
- TDL (`learning.baselines.tdl`): TD3+BC on a reward model distilled from
  the attribute strengths.

The evaluation loops over names:

    for name in BASELINES:
        trained = train_baseline(name, data, "cpu-demo", seed=0,
                                 checkpoint_path=f"runs/{name}.pt")
        policy = baseline_policy(load_baseline(f"runs/{name}.pt"))
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import torch

from learning.baselines.common import (
    ConditionedPolicy,
    TrainedBaseline,
    read_checkpoint,
)
from learning.baselines.gc import (
    GC_PRESETS,
    GCConfig,
    GCPolicy,
    TrainedGC,
    load_gc,
    train_gc,
)
from learning.baselines.sm import (
    SM_PRESETS,
    SMConfig,
    SMPolicy,
    TrainedSM,
    load_sm,
    train_sm,
)
from learning.baselines.tdl import (
    TDL_PRESETS,
    TDLConfig,
    TDLPolicy,
    TrainedTDL,
    load_tdl,
    train_tdl,
)
from learning.models.policy import PlanningData


class Baseline(NamedTuple):
    """A baseline's entry points: ``train(data, config, *, seed, ...)``,
    ``load(path, *, device=None)``, ``policy(trained)`` and its presets."""

    train: Callable[..., TrainedBaseline]
    load: Callable[..., TrainedBaseline]
    policy: type[ConditionedPolicy]
    presets: Mapping[str, Any]


BASELINES: dict[str, Baseline] = {
    "GC": Baseline(train_gc, load_gc, GCPolicy, GC_PRESETS),
    "SM": Baseline(train_sm, load_sm, SMPolicy, SM_PRESETS),
    "TDL": Baseline(train_tdl, load_tdl, TDLPolicy, TDL_PRESETS),
}


def _entry(name: str) -> Baseline:
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose one of {list(BASELINES)}")
    return BASELINES[name]


def preset_for(name: str, preset: str, env: str) -> Any:
    """``preset`` of baseline ``name``, or its ``"<preset>-<env>"`` variant when
    there is one (SM's "paper" context is 32 for Walker, 100 for Hopper)."""
    presets = _entry(name).presets
    specific = f"{preset}-{env}"
    if specific in presets:
        return presets[specific]
    if preset not in presets:
        raise ValueError(
            f"unknown {name} preset {preset!r}; choose one of {sorted(presets)}"
        )
    return presets[preset]


def train_baseline(
    name: str,
    data: PlanningData,
    config: Any = "cpu-demo",
    *,
    seed: int,
    **kwargs: Any,
) -> TrainedBaseline:
    """Train baseline ``name`` on ``data``.

    ``config`` is the baseline's config or a preset name, resolved per env
    with `preset_for`; ``kwargs`` go to its ``train_*`` (device, progress,
    on_step, checkpoint_path, checkpoint_every, resume; ``scorer`` for TDL).
    """
    entry = _entry(name)
    if isinstance(config, str):
        config = preset_for(name, config, data.env)
    return entry.train(data, config, seed=seed, **kwargs)


def load_baseline(
    path: str | os.PathLike,
    name: str | None = None,
    *,
    device: str | torch.device | None = None,
) -> TrainedBaseline:
    """The trained baseline at ``path``, whichever it is (checked when ``name``)."""
    stored = read_checkpoint(path).get("baseline")
    if name is not None and stored != name:
        raise ValueError(f"{path}: a {stored} checkpoint, not {name}")
    return _entry(str(stored)).load(path, device=device)


def baseline_policy(
    trained: TrainedBaseline, *, device: str | None = None
) -> ConditionedPolicy:
    """The `learning.models.policy.Policy` acting with ``trained``."""
    if not isinstance(trained, TrainedBaseline):
        raise TypeError(f"expected a trained baseline, got {type(trained).__name__}")
    return _entry(trained.name).policy(trained, device=device)


__all__ = [
    "BASELINES",
    "Baseline",
    "GCConfig",
    "GCPolicy",
    "GC_PRESETS",
    "SMConfig",
    "SMPolicy",
    "SM_PRESETS",
    "TDLConfig",
    "TDLPolicy",
    "TDL_PRESETS",
    "TrainedBaseline",
    "TrainedGC",
    "TrainedSM",
    "TrainedTDL",
    "baseline_policy",
    "load_baseline",
    "load_gc",
    "load_sm",
    "load_tdl",
    "preset_for",
    "train_baseline",
    "train_gc",
    "train_sm",
    "train_tdl",
]
