"""GC: goal-conditioned behaviour cloning in the manner of RvS (appendix C.1).

The policy pi(a | s, v, m) is a 3-layer MLP (2 hidden layers of 1024 ReLU
units) whose output parameterises a Gaussian truncated to the action box. In
unit-box coordinates u in [-1, 1]^act_dim (see `learning.baselines.common`),
per action dimension,

    mu = tanh(f_mu),   log sigma = lo + (hi - lo) * sigmoid(f_sigma)
    log pi(u) = log phi((u - mu) / sigma) - log sigma
                - log(Phi((1 - mu) / sigma) - Phi((-1 - mu) / sigma))        (1)

and training maximises, over windows (tau^H, v) of the relabelled data, steps
t inside them and masks m ~ Bernoulli(0.8) per labelled attribute,

    sum_(tau^H, v) sum_t E_m [ log pi(a_t | s_t, v, m) ]                     (2)

A batch is: uniform window ids, a uniform step inside each, that step's state
and action, the window's strength vector and a sampled mask. At test time the
policy acts with mu, the mode of (1) (mu lies inside the box).

    trained = train_gc(data, "cpu-demo", seed=0, checkpoint_path="runs/gc.pt")
    policy = GCPolicy(load_gc("runs/gc.pt"))
    policy.reset(8); actions = policy.act(observations, target, mask)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import ClassVar, Unpack

import torch
import torch.nn.functional as F
from torch import nn

from learning.baselines.common import (
    BaselineConfig,
    ConditionedPolicy,
    DataSpec,
    FitOptions,
    TrainedBaseline,
    TrainingTensors,
    check_planning_data,
    condition_features,
    fit,
    load_trained,
    mlp,
    pick_device,
    resolve_config,
    sample_steps,
    step_rng,
)
from learning.models.policy import PlanningData

_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


@dataclass(frozen=True)
class GCConfig(BaselineConfig):
    """Network and training hyperparameters; defaults are the paper's table C.1."""

    # Network.
    width: int = 1024  # units per hidden layer
    n_hidden: int = 2  # hidden layers (3 linear layers in all)
    log_std_min: float = -5.0  # bounds of log sigma, in unit-box coordinates
    log_std_max: float = 1.0
    # Training.
    batch_size: int = 32  # (state, action, condition) samples per step
    lr: float = 1e-3  # Adam learning rate
    steps: int = 500_000  # gradient steps (1e6 for Humanoid)

    def __post_init__(self) -> None:
        self._check(
            positive=("width", "batch_size", "lr", "steps", "log_every"),
            non_negative=("n_hidden",),
            fractions=("mask_keep",),
        )
        if not self.log_std_min < self.log_std_max:
            raise ValueError(
                f"GCConfig.log_std_min ({self.log_std_min}) must be below "
                f"log_std_max ({self.log_std_max})"
            )


GC_PRESETS: dict[str, GCConfig] = {
    # Appendix C.1, table "Hyperparameters of GC" (Hopper and Walker).
    "paper": GCConfig(),
    "paper-humanoid": GCConfig(steps=1_000_000),
    # About 2 minutes on 2 shared CPU cores (~130 steps/s): a quarter of the
    # width (1/16 of the compute per sample) and 8x the batch.
    "cpu-demo": GCConfig(width=256, batch_size=256, lr=1e-3, steps=30_000),
}
PRESETS = GC_PRESETS


class GCNetwork(nn.Module):
    """(standardised state, condition) -> truncated-Gaussian parameters."""

    def __init__(self, config: GCConfig):
        super().__init__()
        obs_dim, act_dim, k = config.require_sizes()
        self.config = config
        self.body = mlp(obs_dim + 2 * k, config.width, config.n_hidden, 2 * act_dim)

    def forward(
        self, obs: torch.Tensor, condition: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """mu in (-1, 1) and log sigma (B, act_dim) each, for (B, obs_dim), (B, 2k)."""
        raw_mu, raw_sigma = self.body(torch.cat([obs, condition], -1)).chunk(2, -1)
        lo, hi = self.config.log_std_min, self.config.log_std_max
        return torch.tanh(raw_mu), lo + (hi - lo) * torch.sigmoid(raw_sigma)


def _log1mexp(x: torch.Tensor) -> torch.Tensor:
    """log(1 - exp(x)) for x <= 0, accurate on both sides of -log 2."""
    return torch.where(
        x > -math.log(2.0), torch.log(-torch.expm1(x)), torch.log1p(-torch.exp(x))
    )


def truncated_normal_log_prob(
    u: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor
) -> torch.Tensor:
    """Eq. (1), elementwise: log density on [-1, 1] of N(mu, sigma) truncated."""
    sigma = log_sigma.exp()
    alpha, beta = (-1.0 - mu) / sigma, (1.0 - mu) / sigma
    # Phi(beta) - Phi(alpha) = Phi(-alpha) - Phi(-beta): take the side whose
    # CDF values are small, where log_ndtr keeps its precision.
    flip = alpha > 0
    low = torch.where(flip, -beta, alpha)
    high = torch.where(flip, -alpha, beta)
    log_high = torch.special.log_ndtr(high)
    log_mass = log_high + _log1mexp(
        (torch.special.log_ndtr(low) - log_high).clamp(max=-1e-7)
    )
    z = (u - mu) / sigma
    return -0.5 * z.square() - log_sigma - _LOG_SQRT_2PI - log_mass


@dataclass
class TrainedGC(TrainedBaseline):
    name: ClassVar[str] = "GC"
    config_class: ClassVar[type] = GCConfig
    network_class: ClassVar[type[nn.Module]] = GCNetwork
    model: GCNetwork
    config: GCConfig


def _build(config: GCConfig):
    def build():
        model = GCNetwork(config)
        return model, {"policy": torch.optim.Adam(model.parameters(), lr=config.lr)}

    return build


def train_gc(
    data: PlanningData,
    config: GCConfig | str = "paper",
    *,
    seed: int,
    device: str | torch.device | None = None,
    **options: Unpack[FitOptions],
) -> TrainedGC:
    """Train GC on ``data`` for ``config.steps`` steps; see the module docstring.

    ``config`` is a `GCConfig` or a preset name of `GC_PRESETS`. Figures per
    step (passed to ``on_step`` and averaged into ``metrics["curves"]``):
    ``loss`` (negative log-likelihood (2), summed over action dimensions) and
    ``mse`` (of mu, in unit-box coordinates). Checkpointing, resuming and
    stopping (``options``: `FitOptions`) as in `learning.baselines.common.fit`.
    """
    config = resolve_config(config, GC_PRESETS, GCConfig)
    check_planning_data(data)
    spec = DataSpec.from_planning(data)
    config = config.with_data(spec)
    device = pick_device(device)
    tensors = TrainingTensors.build(data, spec, device)

    def make_step(model: nn.Module, optimizers: dict[str, torch.optim.Optimizer]):
        optimizer = optimizers["policy"]

        def train_step(index: int) -> dict[str, float]:
            rng = step_rng(seed, index)
            window_ids, steps = sample_steps(data, rng, config.batch_size)
            masks = data.sample_masks(rng, config.batch_size, p_keep=config.mask_keep)
            steps_t = torch.from_numpy(steps).to(device)
            obs = tensors.observations[steps_t]  # (B, obs_dim)
            actions = tensors.actions[steps_t]  # (B, act_dim)
            target = tensors.strengths[torch.from_numpy(window_ids).to(device)]
            condition = condition_features(
                target, torch.from_numpy(masks).to(device)
            )  # (B, 2k)
            mu, log_sigma = model(obs, condition)  # (B, act_dim) each
            nll = -truncated_normal_log_prob(actions, mu, log_sigma).sum(-1).mean()
            optimizer.zero_grad(set_to_none=True)
            nll.backward()
            optimizer.step()
            return {"loss": nll.item(), "mse": F.mse_loss(mu.detach(), actions).item()}

        return train_step

    return fit(
        TrainedGC, config, spec, _build(config), make_step, seed, device, **options
    )


def load_gc(
    path: str | os.PathLike, *, device: str | torch.device | None = None
) -> TrainedGC:
    """Rebuild a trained GC from its checkpoint's stored config and weights."""
    return load_trained(path, TrainedGC, device=device)


class GCPolicy(ConditionedPolicy):
    """GC as a `learning.models.policy.Policy`: the mode mu of (1), deterministic."""

    name = "GC"
    trained: TrainedGC

    def unit_actions(self, obs: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        mu, _ = self.trained.model(obs, condition)  # (B, act_dim)
        return mu
