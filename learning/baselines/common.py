"""What the three baselines share: data checks, batches, conditions, the
training loop with its checkpoints, and the stateless policy wrapper.

Conventions, the same for GC, SM and TDL:

- States enter every network standardised with the dataset's ``obs_mean`` and
  ``obs_std``; actions are mapped to the unit box [-1, 1]^act_dim with the
  dataset's action range (``unit = (a - mid) / half``) and mapped back and
  clipped to [action_low, action_high] when a policy acts.
- A preference ``(v, m)`` enters as ``condition = [v * m, m]`` (B, 2k): masked
  values are zeroed and the mask is given as well, so "asked for 0" and "not
  asked for" differ.
- Randomness: the batch of step s is drawn from a numpy generator seeded with
  ``(seed, s)``, so a resumed run draws the batches the uninterrupted run would
  have drawn; torch's generator (initialisation, dropout) is seeded with
  ``seed`` inside `torch.random.fork_rng` and its state is stored in every
  checkpoint.

A checkpoint is one dict ``{format, format_version, baseline, model, ema,
optimizer, config, step, metrics, seed, data, rng}`` (``ema`` is always None:
none of the baselines averages weights; ``optimizer`` maps a name to each
optimizer's state; ``data`` is the `DataSpec`). Beside ``x.pt`` lie
``x.metrics.json`` (baseline, config, seed, step, data summary, metrics) and
``x.curves.png`` (every loss curve), rewritten with each checkpoint.
"""

from __future__ import annotations

import abc
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypedDict, TypeVar

import numpy as np
import torch
from torch import nn

from learning.common.checkpoints import (
    StoredConfig,
    forked_torch_rng,
    pick_device,
    torch_rng_state,
    write_checkpoint,
)
from learning.common.checkpoints import read_checkpoint as _read
from learning.common.plots import Panel, Series, plot_panels
from learning.common.training import OnStep, resume_run, run_steps
from learning.models.policy import PlanningData

CHECKPOINT_FORMAT = "aligndiff-baseline"
CHECKPOINT_VERSION = 1

_HALF_RANGE_FLOOR = 1e-6  # a constant action dimension is divided by this, not 0
_STRENGTH_TOLERANCE = 1e-5  # strengths this far outside [0, 1] are rounding

__all__ = [
    "BaselineConfig",
    "ConditionedPolicy",
    "DataSpec",
    "FitOptions",
    "OnStep",
    "TrainedBaseline",
    "check_planning_data",
    "condition_features",
    "mlp",
    "pick_device",
    "read_checkpoint",
    "resolve_config",
    "step_rng",
]

# ---------------------------------------------------------------- configs

ConfigT = TypeVar("ConfigT", bound="BaselineConfig")


@dataclass(frozen=True)
class BaselineConfig(StoredConfig):
    """The fields and methods the baselines' frozen dataclass configs share.

    Every config carries ``obs_dim``, ``act_dim`` and ``n_attributes`` (None
    until `with_data` fills them in from the training data), so that a model
    can be rebuilt from a stored config alone.
    """

    steps: int = 0  # training steps (TDL: of TD3+BC, after its reward steps)
    mask_keep: float = 0.8  # Bernoulli p of asking for each labelled attribute
    log_every: int = 100  # steps averaged into one point of the loss curves
    # Sizes of the data, filled in when training starts (None: not known yet).
    obs_dim: int | None = None
    act_dim: int | None = None
    n_attributes: int | None = None

    def with_data(self: ConfigT, spec: DataSpec) -> ConfigT:
        """This config with the data's sizes; ValueError if they contradict it."""
        return self.with_sizes(
            obs_dim=spec.obs_dim, act_dim=spec.act_dim, n_attributes=spec.n_attributes
        )

    def require_sizes(self) -> tuple[int, int, int]:
        """(obs_dim, act_dim, n_attributes); ValueError while any is unset."""
        if self.obs_dim is None or self.act_dim is None or self.n_attributes is None:
            raise ValueError(
                f"{type(self).__name__}.obs_dim, act_dim and n_attributes must be "
                "set to build the model (train fills them in from the data)"
            )
        return self.obs_dim, self.act_dim, self.n_attributes

    def _check(
        self,
        *,
        positive: tuple[str, ...] = (),
        non_negative: tuple[str, ...] = (),
        fractions: tuple[str, ...] = (),
    ) -> None:
        name = type(self).__name__
        for field in positive:
            if not getattr(self, field) > 0:
                raise ValueError(
                    f"{name}.{field} must be > 0, got {getattr(self, field)}"
                )
        for field in non_negative:
            if not getattr(self, field) >= 0:
                raise ValueError(
                    f"{name}.{field} must be >= 0, got {getattr(self, field)}"
                )
        for field in fractions:
            if not 0.0 <= getattr(self, field) <= 1.0:
                raise ValueError(
                    f"{name}.{field} must lie in [0, 1], got {getattr(self, field)}"
                )


def resolve_config(
    config: ConfigT | str, presets: Mapping[str, ConfigT], config_class: type[ConfigT]
) -> ConfigT:
    """A config given as itself or as the name of one of ``presets``."""
    if isinstance(config, str):
        if config not in presets:
            raise ValueError(
                f"unknown {config_class.__name__} preset {config!r}; "
                f"choose one of {sorted(presets)}"
            )
        return presets[config]
    if not isinstance(config, config_class):
        raise TypeError(
            f"config must be a {config_class.__name__} or a preset name, "
            f"got {type(config).__name__}"
        )
    return config


# ---------------------------------------------------------------- data


def check_planning_data(data: PlanningData) -> None:
    """Raise ValueError naming the field of ``data`` that is inconsistent."""
    if not isinstance(data, PlanningData):
        raise TypeError(f"data must be a PlanningData, got {type(data).__name__}")
    obs, actions = data.observations, data.actions
    if obs.ndim != 2 or actions.ndim != 2 or len(obs) != len(actions):
        raise ValueError(
            f"PlanningData.observations {obs.shape} and actions {actions.shape} "
            "must be (N, obs_dim) and (N, act_dim)"
        )
    n, k, h = len(obs), data.n_attributes, data.horizon
    if data.episode_ids.shape != (n,):
        raise ValueError(
            f"PlanningData.episode_ids must have shape ({n},), got {data.episode_ids.shape}"
        )
    if data.n_windows == 0:
        raise ValueError("PlanningData holds no window")
    if h < 1:
        raise ValueError(f"PlanningData.horizon must be >= 1, got {h}")
    if data.strengths.shape != (data.n_windows, k):
        raise ValueError(
            f"PlanningData.strengths must have shape ({data.n_windows}, {k}), "
            f"got {data.strengths.shape}"
        )
    if data.labelled.shape != (k,):
        raise ValueError(
            f"PlanningData.labelled must have shape ({k},), got {data.labelled.shape}"
        )
    strengths = data.strengths
    if not np.isfinite(strengths).all() or (
        strengths.min() < -_STRENGTH_TOLERANCE
        or strengths.max() > 1 + _STRENGTH_TOLERANCE
    ):
        raise ValueError("PlanningData.strengths must be finite and lie in [0, 1]")
    if data.starts.min() < 0 or data.starts.max() + h > n:
        raise ValueError(
            f"PlanningData.starts must lie in [0, {n - h}] for {n} steps and H={h}"
        )
    first = data.episode_ids[data.starts]
    last = data.episode_ids[data.starts + h - 1]
    if (first != last).any():
        raise ValueError(
            f"{int((first != last).sum())} PlanningData windows cross an episode end"
        )
    for name, width in (
        ("obs_mean", data.obs_dim),
        ("obs_std", data.obs_dim),
        ("action_low", data.act_dim),
        ("action_high", data.act_dim),
    ):
        value = np.asarray(getattr(data, name))
        if value.shape != (width,) or not np.isfinite(value).all():
            raise ValueError(
                f"PlanningData.{name} must be finite with shape ({width},), "
                f"got {value.shape}"
            )
    if not (data.obs_std > 0).all():
        raise ValueError("PlanningData.obs_std must be positive")
    if (data.action_low > data.action_high).any():
        raise ValueError("PlanningData.action_low exceeds action_high")
    if not (np.isfinite(obs).all() and np.isfinite(actions).all()):
        raise ValueError("PlanningData observations or actions contain NaN or inf")


# The arrays of PlanningData a baseline learns from (resume refuses other data).
FINGERPRINT_FIELDS = (
    "observations",
    "actions",
    "episode_ids",
    "starts",
    "strengths",
    "labelled",
    "action_low",
    "action_high",
)


@dataclass
class DataSpec:
    """What a trained baseline keeps of its data: names, sizes, scales."""

    env: str
    attributes: tuple[str, ...]
    labelled: np.ndarray  # (k,) bool
    horizon: int
    obs_mean: np.ndarray  # (obs_dim,) float32
    obs_std: np.ndarray  # (obs_dim,) float32
    action_low: np.ndarray  # (act_dim,) float32
    action_high: np.ndarray  # (act_dim,) float32
    fingerprint: str  # `PlanningData.fingerprint` of the training data

    @classmethod
    def from_planning(cls, data: PlanningData) -> DataSpec:
        return cls(
            env=data.env,
            attributes=tuple(data.attributes),
            labelled=np.asarray(data.labelled, dtype=bool).copy(),
            horizon=int(data.horizon),
            obs_mean=np.asarray(data.obs_mean, dtype=np.float32).copy(),
            obs_std=np.asarray(data.obs_std, dtype=np.float32).copy(),
            action_low=np.asarray(data.action_low, dtype=np.float32).copy(),
            action_high=np.asarray(data.action_high, dtype=np.float32).copy(),
            fingerprint=data.fingerprint(FINGERPRINT_FIELDS),
        )

    @property
    def obs_dim(self) -> int:
        return int(self.obs_mean.shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.action_low.shape[0])

    @property
    def n_attributes(self) -> int:
        return len(self.attributes)

    @property
    def action_mid(self) -> np.ndarray:
        return (self.action_low + self.action_high) / 2  # (act_dim,)

    @property
    def action_half(self) -> np.ndarray:
        half = (self.action_high - self.action_low) / 2  # (act_dim,)
        return np.maximum(half, _HALF_RANGE_FLOOR).astype(np.float32)

    def normalise(self, observations: np.ndarray) -> np.ndarray:
        """Standardised states, any leading shape (..., obs_dim) float32."""
        return ((observations - self.obs_mean) / self.obs_std).astype(np.float32)

    def to_unit(self, actions: np.ndarray) -> np.ndarray:
        """Actions (..., act_dim) mapped to [-1, 1] with the dataset's range."""
        unit = (actions - self.action_mid) / self.action_half
        return np.clip(unit, -1.0, 1.0).astype(np.float32)

    def from_unit(self, unit: np.ndarray) -> np.ndarray:
        """Unit-box actions (..., act_dim) back to the dataset's range, clipped."""
        actions = self.action_mid + self.action_half * unit
        return np.clip(actions, self.action_low, self.action_high).astype(np.float32)

    def to_checkpoint(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "attributes": list(self.attributes),
            "labelled": torch.as_tensor(self.labelled),
            "horizon": self.horizon,
            "obs_mean": torch.as_tensor(self.obs_mean),
            "obs_std": torch.as_tensor(self.obs_std),
            "action_low": torch.as_tensor(self.action_low),
            "action_high": torch.as_tensor(self.action_high),
            "fingerprint": self.fingerprint,
        }

    @classmethod
    def from_checkpoint(cls, values: Mapping[str, Any]) -> DataSpec:
        def array(name: str, dtype: type) -> np.ndarray:
            return values[name].numpy().astype(dtype)

        return cls(
            env=str(values["env"]),
            attributes=tuple(values["attributes"]),
            labelled=array("labelled", bool),
            horizon=int(values["horizon"]),
            obs_mean=array("obs_mean", np.float32),
            obs_std=array("obs_std", np.float32),
            action_low=array("action_low", np.float32),
            action_high=array("action_high", np.float32),
            fingerprint=str(values["fingerprint"]),
        )

    def summary(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "attributes": list(self.attributes),
            "labelled": self.labelled.tolist(),
            "horizon": self.horizon,
            "fingerprint": self.fingerprint,
        }


@dataclass
class TrainingTensors:
    """The dataset on the training device, in network units."""

    observations: torch.Tensor  # (N, obs_dim) standardised
    actions: torch.Tensor  # (N, act_dim) in [-1, 1]
    strengths: torch.Tensor  # (M, k) in [0, 1]

    @classmethod
    def build(
        cls, data: PlanningData, spec: DataSpec, device: torch.device
    ) -> TrainingTensors:
        return cls(
            observations=torch.from_numpy(spec.normalise(data.observations)).to(device),
            actions=torch.from_numpy(spec.to_unit(data.actions)).to(device),
            strengths=torch.from_numpy(
                np.clip(data.strengths, 0.0, 1.0).astype(np.float32)
            ).to(device),
        )


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The generator of training step ``step`` (0-based) of a run with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([seed, step]))


def sample_steps(
    data: PlanningData, rng: np.random.Generator, batch_size: int, *, span: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Window ids (B,) and the first step (B,) of a ``span``-step piece inside each.

    The piece starts uniformly among the ``H - span + 1`` places it fits in
    its window, so ``span=1`` gives a uniform step of a uniform window and
    ``span=2`` a step whose successor lies in the same window (and episode).
    """
    if not 1 <= span <= data.horizon:
        raise ValueError(f"span must lie in [1, H={data.horizon}], got {span}")
    window_ids = data.sample_windows(rng, batch_size)  # (B,)
    offsets = rng.integers(0, data.horizon - span + 1, size=batch_size)  # (B,)
    return window_ids, data.starts[window_ids] + offsets


def condition_features(target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The network input of a preference: ``[v * m, m]`` (B, 2k) for (B, k) each."""
    return torch.cat([target * mask, mask], dim=-1)


# ---------------------------------------------------------------- networks


def mlp(
    in_features: int,
    width: int,
    n_hidden: int,
    out_features: int,
    *,
    activation: type[nn.Module] = nn.ReLU,
) -> nn.Sequential:
    """``n_hidden`` hidden layers of ``width`` units, then a linear output.

    Weights keep PyTorch's default initialisation (Kaiming-uniform with
    a = sqrt(5), biases uniform in +-1/sqrt(fan_in)), as in RvS and TD3+BC.
    """
    layers: list[nn.Module] = []
    features = in_features
    for _ in range(n_hidden):
        layers += [nn.Linear(features, width), activation()]
        features = width
    layers.append(nn.Linear(features, out_features))
    return nn.Sequential(*layers)


# ---------------------------------------------------------------- checkpoints


@dataclass
class TrainedBaseline:
    """A trained baseline with what is needed to use and reproduce it."""

    name: ClassVar[str] = ""
    # What a checkpoint of this baseline rebuilds: its config and network classes.
    config_class: ClassVar[type[BaselineConfig]]
    network_class: ClassVar[type[nn.Module]]

    model: nn.Module
    config: Any  # the baseline's config, sizes filled in
    spec: DataSpec
    seed: int
    step: int
    metrics: dict[str, Any]
    checkpoint_path: Path | None = None

    @property
    def device(self) -> torch.device:
        return next(self.model.parameters()).device

    @property
    def env(self) -> str:
        return self.spec.env

    @property
    def attributes(self) -> tuple[str, ...]:
        return self.spec.attributes


def save_checkpoint(
    path: str | os.PathLike,
    *,
    baseline: str,
    model: nn.Module,
    optimizers: Mapping[str, torch.optim.Optimizer] | None,
    config: BaselineConfig,
    step: int,
    metrics: dict[str, Any],
    seed: int,
    spec: DataSpec,
    rng: dict[str, Any] | None,
) -> Path:
    """Write one checkpoint dict (tmp + rename), its metrics JSON and curves PNG."""
    path = Path(path)
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "baseline": baseline,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "ema": None,
        "optimizer": None
        if optimizers is None
        else {name: opt.state_dict() for name, opt in optimizers.items()},
        "config": config.to_dict(),
        "step": step,
        "metrics": metrics,
        "seed": seed,
        "data": spec.to_checkpoint(),
        "rng": rng,
    }
    return write_checkpoint(
        path,
        checkpoint,
        ("baseline", "config", "seed", "step", "metrics"),
        also={"data": spec.summary()},
        plot=lambda png: plot_loss_curves(
            metrics.get("curves", {}),
            png,
            title=f"{baseline} {path.name} step {step} seed {seed}",
        ),
    )


def read_checkpoint(
    path: str | os.PathLike, baseline: str | None = None
) -> dict[str, Any]:
    """The checkpoint dict at ``path``; ValueError unless it is ``baseline``'s."""
    checkpoint = _read(
        path, what="baseline", format_name=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION
    )
    if baseline is not None and checkpoint.get("baseline") != baseline:
        raise ValueError(
            f"{path}: a {checkpoint.get('baseline')} checkpoint, not {baseline}"
        )
    return checkpoint


def plot_loss_curves(
    curves: Mapping[str, list[list[float]]], path: str | os.PathLike, *, title: str = ""
) -> bool:
    """One panel per curve ``name -> [[step, value], ...]`` as a PNG.

    False (and a warning) without matplotlib or without any point to draw.
    """
    panels = [Panel(name, [Series(name, points)]) for name, points in curves.items()]
    return plot_panels(panels, path, title=title)


# ---------------------------------------------------------------- training loop


class CurveLog:
    """Means of each training figure over blocks of ``every`` steps.

    A figure absent on some steps (TD3's delayed actor loss) is averaged over
    the steps that report it.
    """

    def __init__(self, curves: dict[str, list[list[float]]], every: int):
        self.curves, self.every = curves, every
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    def add(self, step: int, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            self._sums[name] = self._sums.get(name, 0.0) + float(value)
            self._counts[name] = self._counts.get(name, 0) + 1
        if step % self.every == 0:
            self.flush(step)

    def flush(self, step: int) -> None:
        for name, total in self._sums.items():
            self.curves.setdefault(name, []).append([step, total / self._counts[name]])
        self._sums.clear()
        self._counts.clear()


TrainedT = TypeVar("TrainedT", bound=TrainedBaseline)


class FitOptions(TypedDict, total=False):
    """How a baseline's training run goes, as each ``train_*`` passes it to `fit`.

    ``progress`` (default True): a tqdm bar; ``on_step``: see `fit`;
    ``checkpoint_path`` (default None: none written), written every
    ``checkpoint_every`` steps (default 5000) and at the end; ``resume``
    (default True): continue the checkpoint found there.
    """

    progress: bool
    on_step: OnStep | None
    checkpoint_path: str | os.PathLike | None
    checkpoint_every: int
    resume: bool


def fit(
    trained_class: type[TrainedT],
    config: BaselineConfig,
    spec: DataSpec,
    build: Callable[[], tuple[nn.Module, dict[str, torch.optim.Optimizer]]],
    make_step: Callable[
        [nn.Module, dict[str, torch.optim.Optimizer]],
        Callable[[int], dict[str, float]],
    ],
    seed: int,
    device: torch.device,
    *,
    total_steps: int | None = None,
    progress: bool = True,
    on_step: OnStep | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    checkpoint_every: int = 5000,
    resume: bool = True,
) -> TrainedT:
    """The training loop of every baseline; returns the trained ``trained_class``.

    It trains ``total_steps`` steps (default ``config.steps``), averaging the
    figures over ``config.log_every`` steps into ``metrics["curves"]``.
    ``build()`` makes the model and its optimizers (under ``torch.manual_seed
    (seed)``); ``make_step(model, optimizers)`` gives the function that does
    step ``i`` (0-based) and returns its figures (``"loss"`` first). With
    ``checkpoint_path`` and ``resume`` an existing checkpoint is continued:
    it must have the same config (``steps`` aside), seed and data, else
    ValueError. ``on_step(step, report)`` gets the steps done and ``{"steps":
    total, **figures}``; returning False stops after that step (a checkpoint
    is written when ``checkpoint_path`` is set) and sets
    ``metrics["stopped"]``.
    """
    baseline = trained_class.name
    if total_steps is None:
        total_steps = config.steps
    path = None if checkpoint_path is None else Path(checkpoint_path)
    metrics: dict[str, Any] = {
        "curves": {},  # figure -> [[step, mean over the last log_every steps]]
        "train_seconds": 0.0,
        "steps_per_second": None,  # of the latest session
        "device": str(device),
    }
    step = 0
    with forked_torch_rng(device):
        torch.manual_seed(seed)
        model, optimizers = build()
        model.to(device)
        # Training draws on from where building left the generator.
        rng: dict[str, Any] = torch_rng_state(device)
        if path is not None and resume and path.exists():
            checkpoint = read_checkpoint(path, baseline)
            step, metrics, stored_rng = resume_run(
                path,
                checkpoint,
                config=config,
                seed=seed,
                fingerprint=spec.fingerprint,
                stored_fingerprint=checkpoint["data"]["fingerprint"],
                modules={"model": model},
                optimizer=optimizers,
            )
            rng = stored_rng or rng
    if step >= total_steps:
        return _trained(trained_class, model, config, spec, seed, step, metrics, path)

    def save(done: int, rng_state: dict[str, Any]) -> None:
        if path is not None:
            save_checkpoint(
                path,
                baseline=baseline,
                model=model,
                optimizers=optimizers,
                config=config,
                step=done,
                metrics=metrics,
                seed=seed,
                spec=spec,
                rng=rng_state,
            )

    step_figures = make_step(model, optimizers)

    def train_step(i: int) -> dict[str, float]:
        model.train()
        return step_figures(i)

    log = CurveLog(metrics["curves"], config.log_every)

    def after_step(done: int, figures: dict[str, float], last: bool) -> dict[str, Any]:
        log.add(done, figures)
        return {}

    step, _ = run_steps(
        train_step,
        step=step,
        total_steps=total_steps,
        metrics=metrics,
        device=device,
        seed=seed,
        rng_state=rng,
        desc=baseline,
        after_step=after_step,
        finish=log.flush,
        save=save,
        checkpoint_every=checkpoint_every,
        on_step=on_step,
        progress=progress,
    )
    return _trained(trained_class, model, config, spec, seed, step, metrics, path)


def _trained(
    trained_class: type[TrainedT],
    model: nn.Module,
    config: Any,
    spec: DataSpec,
    seed: int,
    step: int,
    metrics: dict[str, Any],
    path: Path | None,
) -> TrainedT:
    if not isinstance(model, trained_class.network_class):
        raise TypeError(f"{trained_class.name}: built a {type(model).__name__}")
    model.eval()
    return trained_class(
        model=model,
        config=config,
        spec=spec,
        seed=seed,
        step=step,
        metrics=metrics,
        checkpoint_path=path,
    )


# ---------------------------------------------------------------- policies


def check_act_inputs(
    observations: np.ndarray, target: np.ndarray, mask: np.ndarray, spec: DataSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated (observations (B, obs_dim), target (B, k), mask (B, k)) float32.

    Target values are checked (finite, in [0, 1]) only where the mask is 1;
    elsewhere they are set to 0, since they are not asked for. Asking for an
    attribute the training data had no label for is an error.
    """
    observations = np.asarray(observations, dtype=np.float32)
    if observations.ndim != 2 or observations.shape[1] != spec.obs_dim:
        raise ValueError(
            f"observations must be (B, {spec.obs_dim}), got {observations.shape}"
        )
    b, k = observations.shape[0], spec.n_attributes
    target = np.asarray(target, dtype=np.float32)
    mask = np.asarray(mask, dtype=np.float32)
    for name, value in (("target", target), ("mask", mask)):
        if value.shape != (b, k):
            raise ValueError(
                f"{name} must be (B={b}, k={k}) for attributes {spec.attributes}, "
                f"got {value.shape}"
            )
    if not np.isfinite(observations).all():
        raise ValueError("observations contain NaN or inf")
    if not np.isin(mask, (0.0, 1.0)).all():
        raise ValueError("mask must hold only 0 and 1")
    asked = mask > 0
    wanted = target[asked]
    if not np.isfinite(wanted).all() or (wanted < 0).any() or (wanted > 1).any():
        raise ValueError(
            "target must lie in [0, 1] wherever the mask is 1, got values from "
            f"{np.nanmin(wanted):.3g} to {np.nanmax(wanted):.3g}"
        )
    unlabelled = asked & ~spec.labelled[None, :]
    if unlabelled.any():
        names = sorted({spec.attributes[i] for i in np.flatnonzero(unlabelled.any(0))})
        raise ValueError(
            f"the mask asks for {names}, which had no labels in the training data"
        )
    return observations, np.where(asked, target, 0.0).astype(np.float32), mask


class ConditionedPolicy(abc.ABC):
    """A `learning.models.policy.Policy` over a trained baseline's network.

    Subclasses give ``unit_actions(obs, condition)``: standardised states (B,
    obs_dim) and conditions (B, 2k) to actions in [-1, 1] (B, act_dim). The
    baseline is stateless unless the subclass keeps history, so any batch
    size is accepted.
    """

    name = ""

    def __init__(self, trained: TrainedBaseline, *, device: str | None = None):
        if not isinstance(trained, TrainedBaseline) or trained.name != self.name:
            raise TypeError(
                f"{type(self).__name__} needs a trained {self.name}, "
                f"got {type(trained).__name__}"
            )
        self.trained = trained
        if device is not None:
            trained.model.to(pick_device(device))
        trained.model.eval()
        self.spec = trained.spec
        self.env = trained.spec.env
        self.attributes = trained.spec.attributes
        self.n_trials: int | None = None

    @property
    def device(self) -> torch.device:
        return self.trained.device

    def reset(self, n_trials: int) -> None:
        if int(n_trials) < 1:
            raise ValueError(f"n_trials must be >= 1, got {n_trials}")
        self.n_trials = int(n_trials)

    @abc.abstractmethod
    def unit_actions(self, obs: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """Actions in [-1, 1] units; each baseline's policy (GC, SM, TDL) defines it."""

    @torch.no_grad()
    def act(
        self, observations: np.ndarray, target: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """Actions (B, act_dim) in the dataset's action range."""
        observations, target, mask = check_act_inputs(
            observations, target, mask, self.spec
        )
        device = self.device
        obs = torch.from_numpy(self.spec.normalise(observations)).to(device)
        condition = condition_features(
            torch.from_numpy(target).to(device), torch.from_numpy(mask).to(device)
        )  # (B, 2k)
        unit = self.unit_actions(obs, condition)  # (B, act_dim)
        return self.spec.from_unit(unit.cpu().numpy())


def load_trained(
    path: str | os.PathLike,
    trained_class: type[TrainedT],
    *,
    device: str | torch.device | None = None,
) -> TrainedT:
    """Rebuild a trained baseline from its checkpoint's stored config and weights."""
    path = Path(path)
    checkpoint = read_checkpoint(path, trained_class.name)
    config = trained_class.config_class.from_dict(checkpoint["config"])
    model = trained_class.network_class(config)
    model.load_state_dict(checkpoint["model"])
    model.to(pick_device(device))
    return _trained(
        trained_class,
        model,
        config,
        DataSpec.from_checkpoint(checkpoint["data"]),
        int(checkpoint["seed"]),
        int(checkpoint["step"]),
        checkpoint["metrics"],
        path,
    )
