"""The attribute-conditioned diffusion model of AlignDiff (section 4.3, appendix F.2).

A plan is a trajectory of H steps, each step the dataset-normalised
observation and the (scaled) action taken there:

    x = [(s_t - mean) / std, a_t / action_scale]_{t=0..H-1}      # (H, obs_dim + act_dim)

The pieces, kept apart as the style guide asks:

* `TrajectoryDiT`, the noise predictor eps_phi(x_t, t, v, m): a DiT over the
  H steps (one token per step, a linear map in and out, learned or sinusoidal
  positions) whose blocks are modulated by adaLN-Zero (Peebles & Xie 2023:
  the modulation and the final layer start at zero, so every block starts as
  the identity and the network outputs 0). The condition vector is the
  diffusion-time embedding plus the output of the attribute-oriented encoder
  (`AttributeEncoder`).
* `NoiseSchedule`, the discrete forward process with T = 200 steps,

      q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I),   t = 0 .. T-1,       (1)

  ``abar`` being the paper's xi. Step index ``t`` here is the paper's t + 1.
* The samplers and classifier-free guidance live in `learning.models.samplers`; the
  planner that scores candidates in `learning.planning.planner`.

Training (`learning.models.train_diffuser`) minimises the paper's
noise-prediction loss (eq. 3),

    L = E || (eps - eps_phi(x_t, t, v, m)) * w ||^2,   x_t from (1),              (2)

with t uniform over the T steps, masks m drawn per attribute from
Bernoulli(0.8) (unlabelled attributes always 0) and w = 0 on the current state
x[0, :obs_dim]: that state is always known at planning time, so it is never
noised (x_t keeps the clean value) and is left out of the loss.

    trained = load_diffuser("runs/diffuser.pt")

Checkpoints are one dict ``{model, ema, optimizer, config, step, metrics, ...}``
written atomically (`save_diffuser` lists the rest: normalisation, attributes,
action scale, seed, RNG state); the network is rebuilt from the stored config.
Beside ``x.pt`` lie ``x.metrics.json`` (config, seed, metrics) and
``x.curves.png`` (training and evaluation loss per step).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from learning.common.checkpoints import (
    StoredConfig,
    pick_device,
    read_checkpoint,
    write_checkpoint,
)
from learning.common.plots import Panel, Series, plot_panels

CHECKPOINT_FORMAT = "aligndiff-diffuser"
CHECKPOINT_VERSION = 1

SCHEDULE_NAMES = ("cosine", "linear")  # see `SCHEDULES`
LR_DECAYS = ("constant", "cosine")  # see `learning_rate`

# ---------------------------------------------------------------- config


PREDICTIONS = ("epsilon", "v")


@dataclass(frozen=True)
class DiffusionConfig(StoredConfig):
    """Network, diffusion and training hyperparameters; defaults are the paper's
    Hopper/Walker table (appendix F.2)."""

    # Network (DiT).
    width: int = 384  # token width of the DiT
    n_heads: int = 6  # attention heads per DiT block
    depth: int = 12  # DiT blocks
    mlp_ratio: float = 4.0  # feed-forward width, in units of width
    dropout: float = 0.1  # attention weights, feed-forward hidden, residual branches
    positions: str = "learned"  # "learned" or "sinusoidal" step positions
    # Attribute-oriented encoder (as the authors' code: 128 wide, 2 heads).
    n_bins: int = 100  # V: tokens per attribute
    bin_slack: float = 1e-6  # delta: v is clipped to [0, 1 - delta] before binning
    attr_width: int = 128  # width of an attribute token
    attr_heads: int = 2  # heads of the self-attention over attribute tokens
    # Diffusion process.
    n_diffusion_steps: int = 200  # T
    schedule: str = "cosine"  # "cosine" (Nichol & Dhariwal) or "linear" (DDPM)
    # What the network's last layer predicts: "epsilon" (the paper's eq. 2) or
    # "v" = sqrt(abar) eps - sqrt(1 - abar) x_0 (Salimans & Ho 2022; the VP
    # form of the EDM preconditioning of the authors' code). Either way the
    # network's forward returns eps, so the samplers are the same; see
    # `TrajectoryDiT.forward` and `diffusion_loss`.
    prediction: str = "epsilon"
    # Training.
    batch_size: int = 32  # windows per step
    lr: float = 2e-4  # Adam learning rate
    weight_decay: float = 1e-4  # Adam (L2) weight decay
    warmup_steps: int = 0  # linear learning-rate warm-up, then `lr_decay`
    # After the warm-up: "constant" (the paper), or "cosine" down to 0 at
    # ``steps`` (Loshchilov & Hutter's SGDR without restarts).
    lr_decay: str = "constant"
    grad_clip: float | None = 1.0  # max gradient norm (None: no clipping)
    steps: int = 500_000  # gradient steps
    ema_decay: float = 0.999  # EMA of the weights, min(decay, (1+s)/(10+s)) at step s
    p_keep: float = 0.8  # Bernoulli probability that an attribute is unmasked
    # Loss weight of the actions of the plan's first ``action_weight_steps``
    # steps, the ones a planner executes (Diffuser's ``action_weight``, 10 in
    # its locomotion configs, on the first action). 1: every element alike,
    # as the paper's eq. 2.
    action_weight: float = 1.0
    action_weight_steps: int = 1
    # Noise on the current state the plan is conditioned on, in units of each
    # observation dimension's standard deviation (0: the data's state as it
    # is, the paper). Training on x[0] + N(0, sigma^2) with the window's own
    # future teaches plans that lead from a state near the data's back to
    # it: executed plans drift off the states the data visits, and the
    # planner is then conditioned on states it never saw. As noise on the
    # observations of Diffusion Policy (Chi et al. 2023) and the state
    # perturbations of DART (Laskey et al. 2017). The loss on x[0] stays 0.
    # On the demo's Walker training it made the planner fall more, not less
    # (0.1: 30 of 96 tuning trials ended fallen, against 23; 0.3: 24 of 64,
    # against 14; README "Demo files").
    condition_noise: float = 0.0
    log_every: int = 10  # steps averaged into one point of the loss curve
    eval_every: int = 1000  # steps between two EMA losses on a fixed batch
    # Sizes of the data, filled in by `train_diffuser` (None: not known yet).
    obs_dim: int | None = None
    act_dim: int | None = None
    n_attributes: int | None = None  # k
    horizon: int | None = None  # H

    def __post_init__(self) -> None:
        positive = (
            "width",
            "n_heads",
            "depth",
            "n_bins",
            "attr_width",
            "attr_heads",
            "n_diffusion_steps",
            "batch_size",
            "steps",
            "log_every",
            "eval_every",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(
                    f"DiffusionConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        for width, heads in (("width", "n_heads"), ("attr_width", "attr_heads")):
            if getattr(self, width) % getattr(self, heads):
                raise ValueError(
                    f"DiffusionConfig.{width} ({getattr(self, width)}) must be a "
                    f"multiple of {heads} ({getattr(self, heads)})"
                )
        if self.positions not in ("learned", "sinusoidal"):
            raise ValueError(
                "DiffusionConfig.positions must be 'learned' or 'sinusoidal', "
                f"got {self.positions!r}"
            )
        if self.prediction not in PREDICTIONS:
            raise ValueError(
                f"DiffusionConfig.prediction must be one of {PREDICTIONS}, "
                f"got {self.prediction!r}"
            )
        if self.lr_decay not in LR_DECAYS:
            raise ValueError(
                f"DiffusionConfig.lr_decay must be one of {LR_DECAYS}, "
                f"got {self.lr_decay!r}"
            )
        if self.schedule not in SCHEDULE_NAMES:
            raise ValueError(
                f"DiffusionConfig.schedule must be one of {SCHEDULE_NAMES}, "
                f"got {self.schedule!r}"
            )
        checks = (
            ("dropout", 0.0 <= self.dropout < 1.0, "in [0, 1)"),
            ("p_keep", 0.0 <= self.p_keep <= 1.0, "in [0, 1]"),
            ("ema_decay", 0.0 <= self.ema_decay < 1.0, "in [0, 1)"),
            ("action_weight", self.action_weight > 0, "> 0"),
            ("action_weight_steps", self.action_weight_steps >= 1, ">= 1"),
            ("condition_noise", self.condition_noise >= 0, ">= 0"),
            ("bin_slack", 0.0 < self.bin_slack < 1.0 / self.n_bins, "in (0, 1/V)"),
            ("lr", self.lr > 0, "> 0"),
            ("weight_decay", self.weight_decay >= 0, ">= 0"),
            ("warmup_steps", self.warmup_steps >= 0, ">= 0"),
            ("mlp_ratio", self.mlp_ratio > 0, "> 0"),
            ("grad_clip", self.grad_clip is None or self.grad_clip > 0, "> 0 or None"),
        )
        for name, ok, rule in checks:
            if not ok:
                raise ValueError(
                    f"DiffusionConfig.{name} must be {rule}, got {getattr(self, name)}"
                )
        for name in ("obs_dim", "act_dim", "n_attributes", "horizon"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"DiffusionConfig.{name} must be >= 1, got {value}")

    @property
    def transition_dim(self) -> int:
        """obs_dim + act_dim, the width of one step of a trajectory."""
        if self.obs_dim is None or self.act_dim is None:
            raise ValueError("DiffusionConfig.obs_dim / act_dim are not filled in yet")
        return self.obs_dim + self.act_dim


DIFFUSION_PRESETS: dict[str, DiffusionConfig] = {
    # Appendix F.2, Hopper and Walker: DiT 384 wide, 6 heads, 12 blocks,
    # dropout 0.1, batch 32, Adam lr 2e-4 / weight decay 1e-4, 5e5 steps.
    "paper": DiffusionConfig(),
    # Appendix F.2, Humanoid: 512 wide, 8 heads, 14 blocks, 1e6 steps.
    "paper-humanoid": DiffusionConfig(width=512, n_heads=8, depth=14, steps=1_000_000),
    # About 8 minutes on 2 shared CPU cores for a 50k-step Walker dataset
    # (H = 32). A 128-wide, 4-block DiT with a larger batch and learning rate
    # (warmed up) and a faster EMA learns speed and torso height well enough
    # for a planner to follow them.
    "cpu-demo": DiffusionConfig(
        width=128,
        n_heads=4,
        depth=4,
        mlp_ratio=4.0,
        dropout=0.0,
        attr_width=64,
        attr_heads=2,
        batch_size=64,
        lr=1e-3,
        weight_decay=0.0,
        warmup_steps=200,
        steps=3000,
        ema_decay=0.995,
        eval_every=250,
    ),
}


def preset_for(name: str, env: str) -> DiffusionConfig:
    """The preset ``name`` for environment ``env`` ("paper" on Humanoid is the
    appendix's larger network, "paper-humanoid")."""
    if name == "paper" and env == "humanoid":
        name = "paper-humanoid"
    if name not in DIFFUSION_PRESETS:
        raise ValueError(
            f"unknown diffusion preset {name!r}; valid names: "
            f"{', '.join(sorted(DIFFUSION_PRESETS))}"
        )
    return DIFFUSION_PRESETS[name]


# ---------------------------------------------------------------- noise schedule


def _cosine_betas(n_steps: int, s: float = 0.008) -> np.ndarray:
    """Nichol & Dhariwal (2021): abar(t) = f(t)/f(0), f(t) = cos^2((t/T + s)/(1 + s) pi/2)."""
    grid = np.linspace(0, n_steps, n_steps + 1, dtype=np.float64) / n_steps
    f = np.cos((grid + s) / (1 + s) * math.pi / 2) ** 2  # (T+1,)
    betas = 1.0 - f[1:] / f[:-1]  # (T,)
    return np.clip(betas, 0.0, 0.999)


def _linear_betas(n_steps: int) -> np.ndarray:
    """Ho et al. (2020): beta from 1e-4 to 0.02 over 1000 steps, rescaled to T."""
    scale = 1000.0 / n_steps
    return np.linspace(scale * 1e-4, scale * 0.02, n_steps, dtype=np.float64)


SCHEDULES: dict[str, Callable[[int], np.ndarray]] = {
    "cosine": _cosine_betas,
    "linear": _linear_betas,
}


class NoiseSchedule:
    """The discrete forward process (1) and the quantities samplers need.

    ``alphas_cumprod[t]`` is abar_t (the paper's xi_t), t = 0 .. T-1, kept in
    float64 on the CPU; `at` gathers any of them onto a device.
    ``sigmas = sqrt((1 - abar) / abar)`` is the noise level of the equivalent
    variance-exploding process x / sqrt(abar) = x_0 + sigma eps, the
    parametrisation ODE solvers step in (as k-diffusion wraps discrete eps
    models).
    """

    def __init__(self, n_steps: int = 200, kind: str = "cosine"):
        if kind not in SCHEDULES:
            raise ValueError(f"unknown schedule {kind!r}; valid: {sorted(SCHEDULES)}")
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self.kind = kind
        self.n_steps = n_steps
        betas = SCHEDULES[kind](n_steps)  # (T,)
        self.betas = torch.from_numpy(betas)  # (T,) float64
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)  # (T,) abar_t
        self.sigmas = ((1 - self.alphas_cumprod) / self.alphas_cumprod).sqrt()  # (T,)

    @classmethod
    def from_config(cls, config: DiffusionConfig) -> NoiseSchedule:
        return cls(config.n_diffusion_steps, config.schedule)

    def at(
        self, t: torch.Tensor, device: torch.device, dtype: torch.dtype
    ) -> torch.Tensor:
        """abar_t for integer steps ``t`` (any shape), on ``device``."""
        return self.alphas_cumprod.to(device)[t.to(device)].to(dtype)

    def add_noise(
        self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor
    ) -> torch.Tensor:
        """x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps, eq. (1); t is (B,)."""
        abar = self.at(t, x0.device, x0.dtype).view(-1, *([1] * (x0.dim() - 1)))
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise  # (B, H, D)

    def timesteps(
        self, n: int, *, start: int | None = None, spacing: str = "uniform"
    ) -> list[int]:
        """A decreasing subsequence kappa of the steps ``start`` .. 0 with ``n`` entries.

        ``"uniform"``: evenly spaced in t (DDIM's choice; n = T gives every
        step); ``"quadratic"``: t = start (1 - i/(n-1))^2, denser near the
        data (DDIM's CIFAR-10 choice); ``"logsnr"``: evenly spaced in
        log(abar / (1 - abar)), then rounded (DPM-Solver's choice). Both include ``start`` and 0; ``n`` is
        capped at ``start + 1`` (rounding may merge entries: they are unique).
        """
        start = self.n_steps - 1 if start is None else int(start)
        if not 0 <= start < self.n_steps:
            raise ValueError(f"start must be in [0, {self.n_steps - 1}], got {start}")
        if n < 1:
            raise ValueError(f"the number of sampling steps must be >= 1, got {n}")
        n = min(n, start + 1)
        if n == 1:
            return [start]
        if spacing == "uniform":
            grid = np.linspace(start, 0, n)
        elif spacing == "quadratic":
            grid = start * np.linspace(1, 0, n) ** 2
        elif spacing == "logsnr":
            log_snr = (-2 * self.sigmas.log()).numpy()  # (T,) decreasing in t
            targets = np.linspace(log_snr[start], log_snr[0], n)
            # log_snr is decreasing: search the reversed array.
            grid = np.interp(targets, log_snr[::-1], np.arange(self.n_steps)[::-1])
        else:
            raise ValueError(
                f"unknown spacing {spacing!r}; valid: 'uniform', 'quadratic', 'logsnr'"
            )
        steps = sorted({int(round(v)) for v in grid}, reverse=True)
        return steps


# ---------------------------------------------------------------- network


def attribute_tokens(
    strengths: torch.Tensor, n_bins: int, slack: float = 1e-6
) -> torch.Tensor:
    """Token ids (B, k) of strengths (B, k), the paper's eq. (4) with 0-based i:

        token_i = floor(clip(v_i, 0, 1 - delta) * V) + i * V,   i = 0 .. k-1

    so each of the V bins of each attribute has its own token (v = 1 is the
    last bin). Computed in float64 so the bins match the formula exactly.
    """
    values = strengths.to(torch.float64).clamp(0.0, 1.0 - slack)  # (B, k)
    bins = torch.floor(values * n_bins).long()  # (B, k) in 0 .. V-1
    offsets = torch.arange(strengths.shape[-1], device=strengths.device) * n_bins
    return bins + offsets  # (B, k)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """adaLN: x (B, H, d) normalised, then scaled by 1 + scale and shifted (B, d)."""
    return x * (1 + scale[:, None, :]) + shift[:, None, :]


def sinusoid(positions: torch.Tensor, dim: int, max_period: float = 10_000.0):
    """Transformer sinusoids (..., dim) of (possibly fractional) positions (...)."""
    half = dim // 2
    frequencies = torch.exp(
        -math.log(max_period)
        * torch.arange(half, dtype=torch.float32, device=positions.device)
        / half
    )  # (dim/2,)
    angles = positions.float()[..., None] * frequencies  # (..., dim/2)
    embedding = torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1)
    if dim % 2:
        embedding = F.pad(embedding, (0, 1))
    return embedding  # (..., dim)


class TimestepEmbedder(nn.Module):
    """DiT's diffusion-time embedding: 256 sinusoids of t, then an MLP."""

    def __init__(self, width: int, frequencies: int = 256):
        super().__init__()
        self.frequencies = frequencies
        self.mlp = nn.Sequential(
            nn.Linear(frequencies, width), nn.SiLU(), nn.Linear(width, width)
        )

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        return self.mlp(sinusoid(t, self.frequencies))  # (B, width)


class AttributeEncoder(nn.Module):
    """The paper's attribute-oriented encoder: strengths and mask -> (B, width).

    Each strength becomes one of V tokens of its attribute (`attribute_tokens`);
    the embeddings are multiplied by the mask, so a masked attribute is the
    zero vector whatever its value; self-attention mixes the k tokens; the
    k outputs are flattened and mapped linearly to the condition width (the
    authors' pooling: a learnt weighted sum over attributes). An all-zero
    mask therefore gives one fixed vector: the unconditional model.
    """

    def __init__(self, config: DiffusionConfig):
        super().__init__()
        k = _required(config.n_attributes, "n_attributes")
        self.n_bins, self.slack = config.n_bins, config.bin_slack
        self.embedding = nn.Embedding(k * config.n_bins, config.attr_width)
        self.attention = nn.MultiheadAttention(
            config.attr_width,
            config.attr_heads,
            dropout=config.dropout,
            batch_first=True,
        )
        self.out = nn.Linear(k * config.attr_width, config.width)

    def forward(self, strengths: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        tokens = attribute_tokens(strengths, self.n_bins, self.slack)  # (B, k)
        embedded = self.embedding(tokens) * mask[..., None].to(
            self.embedding.weight.dtype
        )  # (B, k, a)
        mixed, _ = self.attention(
            embedded, embedded, embedded, need_weights=False
        )  # (B, k, a)
        return self.out(mixed.flatten(1))  # (B, width)


class DiTBlock(nn.Module):
    """Pre-norm transformer block with adaLN-Zero modulation by the condition c:

    (shift1, scale1, gate1, shift2, scale2, gate2) = Linear(SiLU(c))
    x = x + gate1 * Attention(modulate(LN(x), shift1, scale1))
    x = x + gate2 * MLP(modulate(LN(x), shift2, scale2))
    """

    def __init__(self, width: int, n_heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.n_heads, self.dropout = n_heads, dropout
        hidden = int(round(width * mlp_ratio))
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.mlp = nn.Sequential(
            nn.Linear(width, hidden),
            nn.GELU(approximate="tanh"),
            nn.Dropout(dropout),
            nn.Linear(hidden, width),
        )
        self.residual_dropout = nn.Dropout(dropout)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def attention(self, x: torch.Tensor) -> torch.Tensor:
        b, h, d = x.shape
        q, k, v = self.qkv(x).split(d, dim=-1)  # 3 x (B, H, d)

        def heads(z: torch.Tensor) -> torch.Tensor:
            return z.view(b, h, self.n_heads, d // self.n_heads).transpose(1, 2)

        out = F.scaled_dot_product_attention(
            heads(q), heads(k), heads(v), dropout_p=self.dropout if self.training else 0
        )  # (B, heads, H, d/heads)
        return self.proj(out.transpose(1, 2).reshape(b, h, d))  # (B, H, d)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift1, scale1, gate1, shift2, scale2, gate2 = self.modulation(c).chunk(
            6, dim=-1
        )  # 6 x (B, d)
        branch = self.attention(modulate(self.norm1(x), shift1, scale1))  # (B, H, d)
        x = x + gate1[:, None, :] * self.residual_dropout(branch)
        branch = self.mlp(modulate(self.norm2(x), shift2, scale2))  # (B, H, d)
        return x + gate2[:, None, :] * self.residual_dropout(branch)  # (B, H, d)


class FinalLayer(nn.Module):
    """adaLN-modulated LayerNorm, then a linear map back to the step width."""

    def __init__(self, width: int, out_dim: int):
        super().__init__()
        self.norm = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(width, 2 * width))
        self.linear = nn.Linear(width, out_dim)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        shift, scale = self.modulation(c).chunk(2, dim=-1)  # 2 x (B, d)
        return self.linear(modulate(self.norm(x), shift, scale))  # (B, H, out)


class TrajectoryDiT(nn.Module):
    """The noise predictor eps_phi(x_t, t, v, m) over trajectories (B, H, D)."""

    positions: torch.Tensor  # (1, H, d): a parameter or a fixed buffer
    alphas_cumprod: torch.Tensor  # (T,) buffer, v-prediction only

    def __init__(self, config: DiffusionConfig):
        super().__init__()
        self.config = config
        horizon = _required(config.horizon, "horizon")
        transition = config.transition_dim
        width = config.width
        self.input = nn.Linear(transition, width)
        if config.positions == "learned":
            self.positions = nn.Parameter(torch.zeros(1, horizon, width))
        else:
            self.register_buffer(
                "positions",
                sinusoid(torch.arange(horizon), width)[None],
                persistent=False,
            )  # (1, H, d)
        self.time = TimestepEmbedder(width)
        self.attributes = AttributeEncoder(config)
        self.blocks = nn.ModuleList(
            DiTBlock(width, config.n_heads, config.mlp_ratio, config.dropout)
            for _ in range(config.depth)
        )
        self.final = FinalLayer(width, transition)
        if config.prediction == "v":
            # abar_t, rebuilt from the config (not saved with the weights).
            self.register_buffer(
                "alphas_cumprod",
                NoiseSchedule.from_config(config).alphas_cumprod.float(),
                persistent=False,
            )  # (T,)
        self.initialise()

    def initialise(self) -> None:
        """DiT's initialisation (draws from torch's global generator).

        Linear layers: Xavier-uniform weights, zero biases. Learned positions,
        the time MLP and the attribute embeddings: N(0, 0.02^2). Every adaLN
        modulation and the final linear layer: zero (adaLN-Zero), so each
        block starts as the identity and the network's first output is 0.
        """

        def basic(module: nn.Module) -> None:
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

        self.apply(basic)
        if isinstance(self.positions, nn.Parameter):
            nn.init.normal_(self.positions, std=0.02)
        for layer in (self.time.mlp[0], self.time.mlp[2]):
            nn.init.normal_(cast(nn.Linear, layer).weight, std=0.02)
        nn.init.normal_(self.attributes.embedding.weight, std=0.02)
        # nn.MultiheadAttention keeps its own Xavier init of the packed projection.
        # adaLN-Zero: every modulation starts at zero (each block the identity).
        for modulated in (*self.blocks, self.final):
            last = cast(
                nn.Linear, cast(DiTBlock | FinalLayer, modulated).modulation[-1]
            )
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
        nn.init.zeros_(self.final.linear.weight)
        nn.init.zeros_(self.final.linear.bias)

    def condition(
        self, t: torch.Tensor, strengths: torch.Tensor, mask: torch.Tensor
    ) -> torch.Tensor:
        """c = time embedding + attribute encoding, (B, width)."""
        return self.time(t) + self.attributes(strengths, mask)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        strengths: torch.Tensor,
        mask: torch.Tensor,
    ) -> torch.Tensor:
        """Predicted noise (B, H, D) of x_t (B, H, D) at steps t (B,) given v, m (B, k).

        With ``prediction == "v"`` the last layer's output is v and the noise
        is eps = sqrt(1 - abar_t) x_t + sqrt(abar_t) v: near t = T it is
        x_t itself rather than a 1/sqrt(abar_t)-amplified guess at x_0, so a
        sampler of few steps starts from the posterior mean of the plans.
        """
        raw = self.predict(x, t, strengths, mask)  # (B, H, D)
        if self.config.prediction == "epsilon":
            return raw
        abar = self.alphas_cumprod[t][:, None, None]  # (B, 1, 1)
        return (1.0 - abar).sqrt() * x + abar.sqrt() * raw

    def predict(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        strengths: torch.Tensor,
        mask: torch.Tensor,
    ) -> torch.Tensor:
        """The last layer's output (B, H, D): eps or v (``config.prediction``)."""
        h = self.input(x) + self.positions  # (B, H, d)
        c = self.condition(t, strengths, mask)  # (B, d)
        for block in self.blocks:
            h = block(h, c)  # (B, H, d)
        return self.final(h, c)  # (B, H, D)


def _required(value: int | None, name: str) -> int:
    if value is None:
        raise ValueError(
            f"DiffusionConfig.{name} is not filled in (train_diffuser does)"
        )
    return value


# ---------------------------------------------------------------- trained model


@dataclass
class TrainedDiffuser:
    """An EMA noise predictor with everything a planner needs to use it.

    ``network`` holds the EMA weights in eval mode (what samplers use);
    ``model_state`` the raw training weights when known (saved as ``model``).
    ``x_low``/``x_high`` bound plausible clean trajectories per step dimension
    in network units (the data's range widened by 10% per side); samplers clip
    their x_0 predictions to them.
    """

    network: TrajectoryDiT
    config: DiffusionConfig
    env: str
    attributes: tuple[str, ...]
    labelled: np.ndarray  # (k,) bool: attributes the data had labels for
    obs_mean: np.ndarray  # (obs_dim,) float32
    obs_std: np.ndarray  # (obs_dim,) float32
    action_scale: np.ndarray  # (act_dim,) float32: network action = action / scale
    action_low: np.ndarray  # (act_dim,) float32, the environment's bounds
    action_high: np.ndarray  # (act_dim,) float32
    x_low: np.ndarray  # (obs_dim + act_dim,) float32
    x_high: np.ndarray  # (obs_dim + act_dim,) float32
    seed: int
    step: int
    metrics: dict[str, Any]
    checkpoint_path: Path | None = None
    model_state: dict[str, torch.Tensor] | None = None

    def __post_init__(self) -> None:
        self.schedule = NoiseSchedule.from_config(self.config)

    @property
    def horizon(self) -> int:
        return _required(self.config.horizon, "horizon")

    @property
    def obs_dim(self) -> int:
        return _required(self.config.obs_dim, "obs_dim")

    @property
    def act_dim(self) -> int:
        return _required(self.config.act_dim, "act_dim")

    @property
    def n_attributes(self) -> int:
        return len(self.attributes)

    @property
    def device(self) -> torch.device:
        return next(self.network.parameters()).device

    @property
    def version(self) -> str:
        """16 hex digits of sha256 over config, attributes and EMA weights."""
        digest = hashlib.sha256()
        digest.update(json.dumps(self.config.to_dict(), sort_keys=True).encode())
        digest.update(json.dumps(list(self.attributes)).encode())
        for name, tensor in sorted(self.network.state_dict().items()):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()[:16]

    def from_network(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x (..., D) -> raw observations (..., obs_dim) and actions (..., act_dim)."""
        obs_dim = self.obs_dim
        actions = x[..., obs_dim:] * self.action_scale
        return self.denormalise(x[..., :obs_dim]), actions.astype(np.float32)

    def denormalise(self, observations: np.ndarray) -> np.ndarray:
        """Normalised observations (..., obs_dim) back to raw units."""
        return (observations * self.obs_std + self.obs_mean).astype(np.float32)

    def x0_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_low, x_high)`` as (D,) tensors on the network's device."""
        device = self.device
        return (
            torch.as_tensor(self.x_low, device=device),
            torch.as_tensor(self.x_high, device=device),
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write this model as a checkpoint (`save_diffuser`)."""
        return save_diffuser(self, path)


# ---------------------------------------------------------------- checkpoints


def plot_loss_curves(
    metrics: dict[str, Any],
    path: str | os.PathLike,
    *,
    title: str = "",
    prediction: str = "epsilon",
) -> bool:
    """Training loss (and the EMA loss on the fixed batch) per step as a PNG;
    ``prediction`` (the config's, "epsilon" or "v") names the loss's target.

    False without matplotlib.
    """
    panel = Panel(
        title or "loss",
        [
            Series("train", metrics.get("loss", []), "train"),
            Series("EMA, fixed batch", metrics.get("eval_loss", []), "points"),
        ],
        ylabel="v-prediction MSE" if prediction == "v" else "noise-prediction MSE",
        log_y=True,
    )
    return plot_panels([panel], path)


def _state_to_cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in state.items()}


def save_diffuser(
    trained: TrainedDiffuser,
    path: str | os.PathLike,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    rng: dict[str, Any] | None = None,
    data_sha256: str | None = None,
) -> Path:
    """Write one checkpoint dict (tmp + rename), plus its metrics JSON and curves.

    Keys: ``model`` (raw weights, or the EMA ones when no raw weights are
    known), ``ema``, ``optimizer`` (None outside training), ``config``,
    ``step``, ``metrics``, ``env``, ``attributes``, ``labelled``,
    ``horizon``, ``obs_mean``, ``obs_std``, ``action_scale``, ``action_low``,
    ``action_high``, ``x_low``, ``x_high``, ``seed``, ``rng``, ``data_sha256``.
    """
    path = Path(path)
    ema = _state_to_cpu(trained.network.state_dict())
    model = ema if trained.model_state is None else _state_to_cpu(trained.model_state)
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model": model,
        "ema": ema,
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "config": trained.config.to_dict(),
        "step": trained.step,
        "metrics": trained.metrics,
        "env": trained.env,
        "attributes": list(trained.attributes),
        "labelled": torch.as_tensor(np.asarray(trained.labelled, dtype=bool)),
        "horizon": trained.horizon,
        "obs_mean": torch.as_tensor(trained.obs_mean),
        "obs_std": torch.as_tensor(trained.obs_std),
        "action_scale": torch.as_tensor(trained.action_scale),
        "action_low": torch.as_tensor(trained.action_low),
        "action_high": torch.as_tensor(trained.action_high),
        "x_low": torch.as_tensor(trained.x_low),
        "x_high": torch.as_tensor(trained.x_high),
        "seed": trained.seed,
        "rng": rng,
        "data_sha256": data_sha256,
    }
    return write_checkpoint(
        path,
        checkpoint,
        ("config", "seed", "step", "env", "attributes", "metrics"),
        also={"version": trained.version},
        plot=lambda png: plot_loss_curves(
            trained.metrics,
            png,
            title=f"diffuser {path.name} step {trained.step}",
            prediction=trained.config.prediction,
        ),
    )


def read_diffuser_checkpoint(path: Path) -> dict[str, Any]:
    return read_checkpoint(
        path, what="diffuser", format_name=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION
    )


def _numpy(tensor: torch.Tensor, dtype: type[np.generic]) -> np.ndarray:
    return tensor.numpy().astype(dtype)


def load_diffuser(
    path: str | os.PathLike,
    *,
    device: str | torch.device | None = None,
    weights: str = "ema",
) -> TrainedDiffuser:
    """Rebuild a trained diffuser from its checkpoint's stored config.

    ``weights="ema"`` (default) loads the EMA weights into ``network``,
    ``"model"`` the raw training weights.
    """
    if weights not in ("ema", "model"):
        raise ValueError(f"weights must be 'ema' or 'model', got {weights!r}")
    path = Path(path)
    checkpoint = read_diffuser_checkpoint(path)
    config = DiffusionConfig.from_dict(checkpoint["config"])
    network = TrajectoryDiT(config)
    network.load_state_dict(checkpoint[weights])
    network.to(pick_device(device)).eval().requires_grad_(False)
    return TrainedDiffuser(
        network=network,
        config=config,
        env=str(checkpoint["env"]),
        attributes=tuple(checkpoint["attributes"]),
        labelled=_numpy(checkpoint["labelled"], np.bool_),
        obs_mean=_numpy(checkpoint["obs_mean"], np.float32),
        obs_std=_numpy(checkpoint["obs_std"], np.float32),
        action_scale=_numpy(checkpoint["action_scale"], np.float32),
        action_low=_numpy(checkpoint["action_low"], np.float32),
        action_high=_numpy(checkpoint["action_high"], np.float32),
        x_low=_numpy(checkpoint["x_low"], np.float32),
        x_high=_numpy(checkpoint["x_high"], np.float32),
        seed=int(checkpoint["seed"]),
        step=int(checkpoint["step"]),
        metrics=checkpoint["metrics"],
        checkpoint_path=path,
        model_state=checkpoint["model"],
    )
