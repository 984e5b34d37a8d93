"""SM: sequence modelling in the manner of Decision Transformer (appendix C.2).

A causal transformer reads

    [ c, s_0, a_0, s_1, a_1, ..., s_{T-1} ]        c = embed([v * m, m])

(the RTG tokens of DT replaced by one preference token first) and predicts
a_t from the output at the s_t token, which sees c, s_{<=t} and a_{<t} only:

    min sum_(tau^H, v) sum_t E_m || f(s_{<=t}, a_{<t}, v, m) - a_t ||^2     (1)

in unit-box action coordinates (`learning.baselines.common`), with the output
squashed by tanh as in DT. Training sequences are ``context_length``
consecutive steps of one relabelled window, conditioned on that window's
strengths and a mask ~ Bernoulli(0.8) per labelled attribute; position
embeddings count tokens from the start of the context (no absolute timestep:
trials start mid-episode). At test time `SMPolicy` keeps each trial's last
``context_length`` states and its own actions (reset clears them) and acts
with the prediction at the newest state, batched over trials.

    trained = train_sm(data, "cpu-demo", seed=0, checkpoint_path="runs/sm.pt")
    policy = SMPolicy(load_sm("runs/sm.pt"))
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import ClassVar, Unpack

import numpy as np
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
    pick_device,
    resolve_config,
    sample_steps,
    step_rng,
)
from learning.models.policy import PlanningData


@dataclass(frozen=True)
class SMConfig(BaselineConfig):
    """Network and training hyperparameters; defaults are the paper's table C.2
    (Walker); warm-up and gradient clipping are Decision Transformer's."""

    # Network.
    n_layers: int = 3  # transformer blocks
    n_heads: int = 1  # attention heads
    embed_dim: int = 128  # width of every token
    ff_mult: int = 4  # feed-forward width, in units of embed_dim (ReLU)
    dropout: float = 0.1  # on embeddings, attention weights, residual branches
    context_length: int = 32  # K steps per sequence (32 Walker, 100 Hopper/Humanoid)
    # Training.
    batch_size: int = 32  # sequences per step
    lr: float = 1e-4  # AdamW learning rate
    weight_decay: float = 1e-4  # AdamW (decoupled) weight decay
    warmup_steps: int = 10_000  # linear learning-rate warm-up (DT)
    grad_clip: float = 0.25  # max gradient norm (DT)
    steps: int = 500_000  # gradient steps (1e6 for Humanoid)

    def __post_init__(self) -> None:
        self._check(
            positive=(
                "n_layers",
                "n_heads",
                "embed_dim",
                "ff_mult",
                "context_length",
                "batch_size",
                "lr",
                "steps",
                "log_every",
                "grad_clip",
            ),
            non_negative=("weight_decay", "warmup_steps"),
            fractions=("mask_keep",),
        )
        if self.embed_dim % self.n_heads:
            raise ValueError(
                f"SMConfig.embed_dim ({self.embed_dim}) must be a multiple of "
                f"n_heads ({self.n_heads})"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"SMConfig.dropout must be in [0, 1), got {self.dropout}")

    @property
    def max_tokens(self) -> int:
        """Tokens of a full context: c, then K states and K - 1 actions."""
        return 2 * self.context_length


SM_PRESETS: dict[str, SMConfig] = {
    # Appendix C.2, table "Hyperparameters of SM".
    "paper": SMConfig(),  # Walker
    "paper-hopper": SMConfig(context_length=100),
    "paper-humanoid": SMConfig(context_length=100, steps=1_000_000),
    # About 2 minutes on 2 shared CPU cores (~25 steps/s): half the width,
    # a 16-step context (two per 32-step window), a short warm-up and a
    # larger learning rate.
    "cpu-demo": SMConfig(
        n_layers=3,
        n_heads=1,
        embed_dim=64,
        context_length=16,
        batch_size=32,
        lr=1e-3,
        warmup_steps=200,
        steps=3_000,
    ),
}
PRESETS = SM_PRESETS


class CausalBlock(nn.Module):
    """Pre-norm transformer block: causal self-attention, then a ReLU MLP."""

    def __init__(self, config: SMConfig):
        super().__init__()
        d = config.embed_dim
        self.n_heads, self.dropout = config.n_heads, config.dropout
        self.norm1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.attn_out = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d)
        self.ff_in = nn.Linear(d, config.ff_mult * d)
        self.ff_out = nn.Linear(config.ff_mult * d, d)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, d = x.shape  # (B, T, D)
        h = self.n_heads
        q, k, v = self.qkv(self.norm1(x)).split(d, dim=-1)  # 3 x (B, T, D)

        def heads(z: torch.Tensor) -> torch.Tensor:
            return z.reshape(b, t, h, d // h).transpose(1, 2)  # (B, h, T, D/h)

        attended = F.scaled_dot_product_attention(
            heads(q),
            heads(k),
            heads(v),
            is_causal=True,
            dropout_p=self.dropout if self.training else 0.0,
        )  # (B, h, T, D/h)
        attended = attended.transpose(1, 2).reshape(b, t, d)  # (B, T, D)
        x = x + F.dropout(self.attn_out(attended), self.dropout, self.training)
        hidden = F.relu(self.ff_in(self.norm2(x)))  # (B, T, ff_mult * D)
        return x + F.dropout(self.ff_out(hidden), self.dropout, self.training)


class SMTransformer(nn.Module):
    """(condition, states, actions) -> a unit-box action for every state token."""

    def __init__(self, config: SMConfig):
        super().__init__()
        obs_dim, act_dim, k = config.require_sizes()
        self.config = config
        d = config.embed_dim
        self.embed_condition = nn.Linear(2 * k, d)
        self.embed_state = nn.Linear(obs_dim, d)
        self.embed_action = nn.Linear(act_dim, d)
        self.position = nn.Parameter(torch.zeros(config.max_tokens, d))
        self.embed_norm = nn.LayerNorm(d)
        self.blocks = nn.ModuleList(CausalBlock(config) for _ in range(config.n_layers))
        self.norm = nn.LayerNorm(d)
        self.head = nn.Linear(d, act_dim)
        self._initialise()

    @torch.no_grad()
    def _initialise(self) -> None:
        """GPT-2's initialisation, as in DT: linear weights and positions
        ~ N(0, 0.02^2), residual output projections ~ N(0, (0.02 / sqrt(2
        n_layers))^2), biases 0, LayerNorm scales 1."""
        residual_std = 0.02 / math.sqrt(2 * self.config.n_layers)
        for name, param in self.named_parameters():
            if name.endswith("bias"):
                param.zero_()
            elif "norm" in name:
                param.fill_(1.0)
            elif name.endswith(("attn_out.weight", "ff_out.weight")):
                param.normal_(0.0, residual_std)
            else:
                param.normal_(0.0, 0.02)

    def forward(
        self, condition: torch.Tensor, states: torch.Tensor, actions: torch.Tensor
    ) -> torch.Tensor:
        """Predicted a_t (B, T, act_dim) in (-1, 1).

        ``condition`` (B, 2k); ``states`` (B, T, obs_dim) standardised;
        ``actions`` (B, T - 1, act_dim) or (B, T, act_dim) in unit-box
        coordinates (a last action is ignored: nothing comes after it).
        """
        b, t, _ = states.shape
        if not 1 <= t <= self.config.context_length:
            raise ValueError(
                f"sequences of {t} states; the context holds 1 to "
                f"{self.config.context_length}"
            )
        if actions.shape[1] < t - 1:
            raise ValueError(
                f"{t} states need at least {t - 1} actions, got {actions.shape[1]}"
            )
        d = self.config.embed_dim
        tokens = states.new_empty(b, 2 * t, d)  # (B, 2T, D): c, s0, a0, ..., s_{T-1}
        tokens[:, 0] = self.embed_condition(condition)
        tokens[:, 1::2] = self.embed_state(states)
        tokens[:, 2::2] = self.embed_action(actions[:, : t - 1])
        tokens = self.embed_norm(tokens + self.position[: 2 * t])
        tokens = F.dropout(tokens, self.config.dropout, self.training)
        for block in self.blocks:
            tokens = block(tokens)
        return torch.tanh(self.head(self.norm(tokens[:, 1::2])))  # (B, T, act_dim)


@dataclass
class TrainedSM(TrainedBaseline):
    name: ClassVar[str] = "SM"
    config_class: ClassVar[type] = SMConfig
    network_class: ClassVar[type[nn.Module]] = SMTransformer
    model: SMTransformer
    config: SMConfig


def _build(config: SMConfig):
    def build():
        model = SMTransformer(config)
        optimizer = torch.optim.AdamW(
            model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        return model, {"policy": optimizer}

    return build


def learning_rate(config: SMConfig, index: int) -> float:
    """DT's schedule: linear warm-up over ``warmup_steps``, then constant."""
    if config.warmup_steps == 0:
        return config.lr
    return config.lr * min((index + 1) / config.warmup_steps, 1.0)


def train_sm(
    data: PlanningData,
    config: SMConfig | str = "paper",
    *,
    seed: int,
    device: str | torch.device | None = None,
    **options: Unpack[FitOptions],
) -> TrainedSM:
    """Train SM on ``data`` for ``config.steps`` steps; see the module docstring.

    ``config`` is an `SMConfig` or a preset name of `SM_PRESETS`; its
    ``context_length`` may not exceed the windows' horizon. Figure per step:
    ``loss`` (the mean squared error (1)). Checkpointing, resuming and
    stopping (``options``: `FitOptions`) as in `learning.baselines.common.fit`.
    """
    config = resolve_config(config, SM_PRESETS, SMConfig)
    check_planning_data(data)
    if config.context_length > data.horizon:
        raise ValueError(
            f"SMConfig.context_length ({config.context_length}) exceeds the "
            f"windows' horizon H={data.horizon}: a training sequence must lie "
            "inside one labelled window"
        )
    spec = DataSpec.from_planning(data)
    config = config.with_data(spec)
    device = pick_device(device)
    tensors = TrainingTensors.build(data, spec, device)
    span = np.arange(config.context_length)  # (K,)

    def make_step(model: nn.Module, optimizers: dict[str, torch.optim.Optimizer]):
        optimizer = optimizers["policy"]

        def train_step(index: int) -> dict[str, float]:
            rng = step_rng(seed, index)
            window_ids, first = sample_steps(
                data, rng, config.batch_size, span=config.context_length
            )
            masks = data.sample_masks(rng, config.batch_size, p_keep=config.mask_keep)
            steps = torch.from_numpy(first[:, None] + span[None, :]).to(device)
            states = tensors.observations[steps]  # (B, K, obs_dim)
            actions = tensors.actions[steps]  # (B, K, act_dim)
            condition = condition_features(
                tensors.strengths[torch.from_numpy(window_ids).to(device)],
                torch.from_numpy(masks).to(device),
            )  # (B, 2k)
            predicted = model(condition, states, actions)  # (B, K, act_dim)
            loss = F.mse_loss(predicted, actions)
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(config, index)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            optimizer.step()
            return {"loss": loss.item()}

        return train_step

    return fit(
        TrainedSM, config, spec, _build(config), make_step, seed, device, **options
    )


def load_sm(
    path: str | os.PathLike, *, device: str | torch.device | None = None
) -> TrainedSM:
    """Rebuild a trained SM from its checkpoint's stored config and weights."""
    return load_trained(path, TrainedSM, device=device)


class SMPolicy(ConditionedPolicy):
    """SM as a `learning.models.policy.Policy`, with one history per trial.

    The trials of one `reset` step in lock-step: every `act` call must pass
    one row per trial. The preference may change between calls (the
    switching experiment); the history is kept across such a change.
    """

    name = "SM"
    trained: TrainedSM

    def __init__(self, trained: TrainedSM, *, device: str | None = None):
        super().__init__(trained, device=device)
        self._states: torch.Tensor | None = None  # (B, K, obs_dim) standardised
        self._actions: torch.Tensor | None = None  # (B, K, act_dim) unit box
        self._filled = 0  # steps held, the current one included

    @property
    def history_length(self) -> int:
        """Steps of each trial's history (at most ``context_length``)."""
        return self._filled

    def reset(self, n_trials: int) -> None:
        super().reset(n_trials)
        config = self.trained.config
        k = config.context_length
        self._states = torch.zeros(n_trials, k, self.spec.obs_dim, device=self.device)
        self._actions = torch.zeros(n_trials, k, self.spec.act_dim, device=self.device)
        self._filled = 0

    def unit_actions(self, obs: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        b = obs.shape[0]
        if self._states is None or self._actions is None:
            self.reset(b)
        assert self._states is not None and self._actions is not None
        if b != self.n_trials:
            raise ValueError(
                f"reset({self.n_trials}) started {self.n_trials} trials; act got "
                f"{b} observations"
            )
        k = self.trained.config.context_length
        if self._filled == k:  # the oldest step leaves the context
            self._states = self._states.roll(-1, dims=1)
            self._actions = self._actions.roll(-1, dims=1)
            self._filled = k - 1
        t = self._filled
        self._states[:, t] = obs
        predicted = self.trained.model(
            condition, self._states[:, : t + 1], self._actions[:, :t]
        )  # (B, t + 1, act_dim)
        action = predicted[:, -1]  # (B, act_dim)
        self._actions[:, t] = action
        self._filled = t + 1
        return action
