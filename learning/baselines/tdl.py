"""TDL: TD3+BC on a reward model distilled from the attribute strengths
(appendix C.3).

Phase 1, the reward model r(s, a, v, m) (an MLP, tanh output). Two windows
tau_1, tau_2 of the relabelled data, a target v ~ U[0, 1]^k and a mask
m ~ Bernoulli(0.8) per labelled attribute give

    P[tau_1 > tau_2 | v, m] = exp R_1 / (exp R_1 + exp R_2),
        R_i = sum_t r(s^i_t, a^i_t, v, m)                                  (tdl1)
    y = (1, 0) if ||(zeta(tau_1) - v) o m|| < ||(zeta(tau_2) - v) o m||,
        (0, 1) if greater                                                  (tdl2)
    L_r = -E[ y_1 log P[tau_1 > tau_2] + y_2 log P[tau_2 > tau_1] ]        (tdl3)

where zeta(tau) is the attribute strength model's (normalised) strength of
the window: `PlanningData.strengths`, which the relabelling computed with it,
or a `StrengthScorer` applied to the windows once before training. A tie
(equal distances, e.g. an empty mask) gets y = (1/2, 1/2) instead of the
paper's (1, 0): the order of a pair is random, so (1, 0) would only add noise.

Phase 2, TD3+BC (Fujimoto & Gu 2021) with Q(s, a, v, m) and pi(s, v, m), in
unit-box action coordinates, on transitions (s_t, a_t, s_{t+1}) inside one
window, with the frozen reward r(s_t, a_t, v, m):

    a' = clip(pi_targ(s', v, m) + clip(eps, -c, c), -1, 1),  eps ~ N(0, sigma^2)
    y  = r + gamma min_j Q_targ,j(s', a', v, m)
    L_Q = sum_j (Q_j(s, a, v, m) - y)^2
    every `policy_freq` steps:
    L_pi = -lambda Q_1(s, pi(s, v, m), v, m) + (pi(s, v, m) - a)^2,
        lambda = alpha / mean |Q_1|;  soft target updates with tau.

Each transition is conditioned on a relabelled preference: with probability
``hindsight_fraction`` the strengths of the window it was drawn from (the
paper's sum over (tau^H, v) in D_G), otherwise a uniform target, and a
Bernoulli mask either way, so the policy learns to reach any target. No
transition is terminal: s_{t+1} is always in the same episode, and the last
step of an episode, which has no successor in the data, is never s_t.

    trained = train_tdl(data, "cpu-demo", seed=0, checkpoint_path="runs/tdl.pt")
    policy = TDLPolicy(load_tdl("runs/tdl.pt"))
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from typing import ClassVar, Unpack

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from learning.baselines.common import (
    BaselineConfig,
    ConditionedPolicy,
    DataSpec,
    FitOptions,
    TrainedBaseline,
    TrainingTensors,
    check_act_inputs,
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
from learning.models.policy import PlanningData, StrengthScorer


@dataclass(frozen=True)
class TDLConfig(BaselineConfig):
    """Hyperparameters; defaults are the paper's tables C.3 (reward model) and
    C.4 (TD3+BC)."""

    # Reward model (table "Hyperparameters of distilled reward model").
    reward_width: int = 512  # units per hidden layer
    reward_hidden: int = 2  # hidden layers
    reward_batch_size: int = 256  # window pairs per step
    reward_lr: float = 1e-4  # Adam learning rate
    reward_steps: int = 5000  # gradient steps, before TD3+BC starts
    # TD3+BC (table "Hyperparameters of TDL").
    width: int = 512  # units per hidden layer of actor and both critics
    n_hidden: int = 2  # hidden layers
    discount: float = 0.99  # gamma
    tau: float = 0.005  # soft target update rate
    policy_noise: float = 0.2  # sigma of the target policy smoothing noise
    noise_clip: float = 0.5  # c, its clip
    policy_freq: int = 2  # critic steps per actor step
    alpha: float = 2.5  # BC weight: lambda = alpha / mean |Q|
    batch_size: int = 32  # transitions per step
    lr: float = 3e-4  # Adam learning rate, actor and critics
    steps: int = 500_000  # TD3+BC gradient steps (1e6 for Humanoid)
    # Conditions (beside BaselineConfig.mask_keep).
    hindsight_fraction: float = 0.5  # TD3+BC targets from the window, not U[0,1]

    def __post_init__(self) -> None:
        self._check(
            positive=(
                "reward_width",
                "reward_batch_size",
                "reward_lr",
                "reward_steps",
                "width",
                "tau",
                "policy_freq",
                "batch_size",
                "lr",
                "log_every",
            ),
            non_negative=(
                "reward_hidden",
                "n_hidden",
                "policy_noise",
                "noise_clip",
                "alpha",
                "steps",
            ),
            fractions=("discount", "mask_keep", "hindsight_fraction"),
        )
        if self.tau > 1:
            raise ValueError(f"TDLConfig.tau must be <= 1, got {self.tau}")

    @property
    def total_steps(self) -> int:
        """Reward-model steps, then TD3+BC steps: the step count of a run."""
        return self.reward_steps + self.steps


TDL_PRESETS: dict[str, TDLConfig] = {
    # Appendix C.3, tables of the distilled reward model and of TDL.
    "paper": TDLConfig(),
    "paper-humanoid": TDLConfig(steps=1_000_000),
    # About 3 minutes on 2 shared CPU cores: reward model ~35 steps/s for
    # 1000 steps, then TD3+BC ~100 steps/s for 15k steps; half the width and
    # an 8x batch for TD3+BC.
    "cpu-demo": TDLConfig(
        reward_width=256,
        reward_batch_size=64,
        reward_lr=1e-3,
        reward_steps=1000,
        width=256,
        batch_size=256,
        steps=15_000,
    ),
}
PRESETS = TDL_PRESETS


class RewardModel(nn.Module):
    """r(s, a, v, m) in (-1, 1): (B, ...) states, unit actions, conditions -> (B, ...)."""

    def __init__(self, config: TDLConfig):
        super().__init__()
        obs_dim, act_dim, k = config.require_sizes()
        self.body = mlp(
            obs_dim + act_dim + 2 * k, config.reward_width, config.reward_hidden, 1
        )

    def forward(
        self, obs: torch.Tensor, actions: torch.Tensor, condition: torch.Tensor
    ) -> torch.Tensor:
        return torch.tanh(self.body(torch.cat([obs, actions, condition], -1)))[..., 0]


class Actor(nn.Module):
    """pi(s, v, m) in (-1, 1)^act_dim."""

    def __init__(self, config: TDLConfig):
        super().__init__()
        obs_dim, act_dim, k = config.require_sizes()
        self.body = mlp(obs_dim + 2 * k, config.width, config.n_hidden, act_dim)

    def forward(self, obs: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.body(torch.cat([obs, condition], -1)))  # (B, act_dim)


class TwinCritic(nn.Module):
    """Q_1, Q_2 (s, a, v, m): two separate MLPs."""

    def __init__(self, config: TDLConfig):
        super().__init__()
        obs_dim, act_dim, k = config.require_sizes()
        width, depth = config.width, config.n_hidden
        self.q1 = mlp(obs_dim + act_dim + 2 * k, width, depth, 1)
        self.q2 = mlp(obs_dim + act_dim + 2 * k, width, depth, 1)

    def forward(
        self, obs: torch.Tensor, actions: torch.Tensor, condition: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, actions, condition], -1)  # (B, obs_dim + act_dim + 2k)
        return self.q1(x)[:, 0], self.q2(x)[:, 0]  # (B,) each

    def first(
        self, obs: torch.Tensor, actions: torch.Tensor, condition: torch.Tensor
    ) -> torch.Tensor:
        return self.q1(torch.cat([obs, actions, condition], -1))[:, 0]  # (B,)


class TDLNetworks(nn.Module):
    """Everything a TDL run trains, in one state dict."""

    def __init__(self, config: TDLConfig):
        super().__init__()
        self.config = config
        self.reward = RewardModel(config)
        self.actor = Actor(config)
        self.critic = TwinCritic(config)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)


@dataclass
class TrainedTDL(TrainedBaseline):
    name: ClassVar[str] = "TDL"
    config_class: ClassVar[type] = TDLConfig
    network_class: ClassVar[type[nn.Module]] = TDLNetworks
    model: TDLNetworks
    config: TDLConfig

    @torch.no_grad()
    def rewards(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
    ) -> np.ndarray:
        """r (N, L) of raw windows (N, L, obs_dim), (N, L, act_dim) under (N, k)."""
        observations = np.asarray(observations, dtype=np.float32)
        actions = np.asarray(actions, dtype=np.float32)
        if observations.ndim != 3 or actions.shape[:2] != observations.shape[:2]:
            raise ValueError(
                f"observations (N, L, obs_dim) and actions (N, L, act_dim) must "
                f"agree, got {observations.shape} and {actions.shape}"
            )
        if actions.shape[2] != self.spec.act_dim:
            raise ValueError(
                f"actions must have {self.spec.act_dim} columns, got {actions.shape[2]}"
            )
        n, length, obs_dim = observations.shape
        _, target, mask = check_act_inputs(observations[:, 0], target, mask, self.spec)
        device = self.device
        obs = torch.from_numpy(self.spec.normalise(observations)).to(device)
        unit = torch.from_numpy(self.spec.to_unit(actions)).to(device)
        condition = condition_features(
            torch.from_numpy(target).to(device), torch.from_numpy(mask).to(device)
        )  # (N, 2k)
        condition = condition[:, None].expand(n, length, condition.shape[-1])
        self.model.eval()
        return self.model.reward(obs, unit, condition).cpu().numpy()  # (N, L)

    def returns(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        target: np.ndarray,
        mask: np.ndarray,
    ) -> np.ndarray:
        """R (N,) of eq. (tdl1): the summed reward of each window."""
        return self.rewards(observations, actions, target, mask).sum(axis=1)


def _build(config: TDLConfig):
    def build():
        model = TDLNetworks(config)
        optimizers = {
            "reward": torch.optim.Adam(model.reward.parameters(), lr=config.reward_lr),
            "actor": torch.optim.Adam(model.actor.parameters(), lr=config.lr),
            "critic": torch.optim.Adam(model.critic.parameters(), lr=config.lr),
        }
        return model, optimizers

    return build


def window_strengths(
    data: PlanningData, scorer: StrengthScorer | None, *, batch_size: int = 1024
) -> np.ndarray:
    """zeta of every window (M, k): ``data.strengths``, or ``scorer``'s of them."""
    if scorer is None:
        return np.clip(data.strengths, 0.0, 1.0).astype(np.float32)
    if tuple(scorer.attributes) != tuple(data.attributes):
        raise ValueError(
            f"the scorer has attributes {tuple(scorer.attributes)}, the data "
            f"{tuple(data.attributes)}"
        )
    chunks = []
    for start in tqdm(
        range(0, data.n_windows, batch_size), desc="TDL scoring windows", unit="batch"
    ):
        observations, _ = data.windows(
            np.arange(start, min(start + batch_size, data.n_windows))
        )
        chunks.append(np.asarray(scorer(observations), dtype=np.float32))
    strengths = np.concatenate(chunks)
    if strengths.shape != data.strengths.shape or not np.isfinite(strengths).all():
        raise ValueError(
            f"the scorer gave strengths of shape {strengths.shape} (finite "
            f"expected), the data has {data.strengths.shape}"
        )
    return np.clip(strengths, 0.0, 1.0)


def proximity_labels(
    strengths1: torch.Tensor,
    strengths2: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
) -> torch.Tensor:
    """y_1 of eq. (tdl2) (B,): 1 when tau_1 is closer to the target, 0 when
    farther, 1/2 on a tie; every argument is (B, k)."""
    d1 = ((strengths1 - target) * mask).norm(dim=-1)  # (B,)
    d2 = ((strengths2 - target) * mask).norm(dim=-1)  # (B,)
    return 0.5 * (1.0 + torch.sign(d2 - d1))


def train_tdl(
    data: PlanningData,
    config: TDLConfig | str = "paper",
    *,
    seed: int,
    scorer: StrengthScorer | None = None,
    device: str | torch.device | None = None,
    **options: Unpack[FitOptions],
) -> TrainedTDL:
    """Distil the reward model, then run TD3+BC; see the module docstring.

    ``config`` is a `TDLConfig` or a preset name of `TDL_PRESETS`. Steps
    1..``reward_steps`` train the reward model, the ``steps`` after them
    TD3+BC; one step counter, one checkpoint, so a run resumes in either
    phase. ``scorer`` (optional) re-scores the windows instead of using
    ``data.strengths``. Figures per step: reward phase ``loss`` (tdl3) and
    ``reward_accuracy`` (share of untied pairs ranked like the pseudo-labels);
    TD3+BC ``loss`` (critic), and on actor steps ``actor_loss``, ``bc_loss``
    and ``q``. The ``phase`` ("reward" / "td3") is in the ``on_step`` report.
    """
    config = resolve_config(config, TDL_PRESETS, TDLConfig)
    check_planning_data(data)
    if data.horizon < 2:
        raise ValueError("TDL needs windows of at least 2 steps (s_t and s_{t+1})")
    spec = DataSpec.from_planning(data)
    config = config.with_data(spec)
    device = pick_device(device)
    tensors = TrainingTensors.build(data, spec, device)
    zeta = torch.from_numpy(window_strengths(data, scorer)).to(device)  # (M, k)
    window_span = torch.arange(data.horizon, device=device)  # (H,)
    window_starts = torch.from_numpy(data.starts).to(device)  # (M,)

    def make_step(model: nn.Module, optimizers: dict[str, torch.optim.Optimizer]):
        assert isinstance(model, TDLNetworks)

        def reward_step(index: int) -> dict[str, float]:
            rng = step_rng(seed, index)
            b = config.reward_batch_size
            pair = torch.from_numpy(data.sample_windows(rng, 2 * b)).to(device)
            target = torch.from_numpy(
                rng.random((b, data.n_attributes), dtype=np.float32)
            ).to(device)  # (B, k)
            mask = torch.from_numpy(
                data.sample_masks(rng, b, p_keep=config.mask_keep)
            ).to(device)  # (B, k)
            steps = window_starts[pair][:, None] + window_span[None, :]  # (2B, H)
            condition = condition_features(target, mask).repeat(2, 1)  # (2B, 2k)
            condition = condition[:, None].expand(-1, data.horizon, -1)
            returns = model.reward(
                tensors.observations[steps], tensors.actions[steps], condition
            ).sum(1)  # (2B,) eq. (tdl1)'s R
            y1 = proximity_labels(zeta[pair[:b]], zeta[pair[b:]], target, mask)
            logit = returns[:b] - returns[b:]  # (B,) log P1 - log P2
            loss = F.binary_cross_entropy_with_logits(logit, y1)  # eq. (tdl3)
            optimizer = optimizers["reward"]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            decided = y1 != 0.5
            agree = ((logit.detach() > 0) == (y1 > 0.5))[decided]
            accuracy = agree.float().mean().item() if len(agree) else float("nan")
            return {"loss": loss.item(), "reward_accuracy": accuracy}

        def td3_step(index: int) -> dict[str, float]:
            rng = step_rng(seed, index)
            b, k = config.batch_size, data.n_attributes
            window_ids, steps = sample_steps(data, rng, b, span=2)
            mask = data.sample_masks(rng, b, p_keep=config.mask_keep)
            uniform = rng.random((b, k), dtype=np.float32)
            hindsight = rng.random(b) < config.hindsight_fraction
            noise = rng.standard_normal((b, spec.act_dim), dtype=np.float32)
            steps_t = torch.from_numpy(steps).to(device)
            target = torch.where(
                torch.from_numpy(hindsight[:, None]).to(device),
                tensors.strengths[torch.from_numpy(window_ids).to(device)],
                torch.from_numpy(uniform).to(device),
            )  # (B, k)
            condition = condition_features(
                target, torch.from_numpy(mask).to(device)
            )  # (B, 2k)
            obs = tensors.observations[steps_t]  # (B, obs_dim)
            actions = tensors.actions[steps_t]  # (B, act_dim)
            next_obs = tensors.observations[steps_t + 1]  # (B, obs_dim)
            with torch.no_grad():
                reward = model.reward(obs, actions, condition)  # (B,)
                smoothing = (
                    torch.from_numpy(noise).to(device) * config.policy_noise
                ).clamp(-config.noise_clip, config.noise_clip)
                next_actions = (
                    model.actor_target(next_obs, condition) + smoothing
                ).clamp(-1.0, 1.0)  # (B, act_dim)
                q1_next, q2_next = model.critic_target(
                    next_obs, next_actions, condition
                )
                td_target = reward + config.discount * torch.minimum(q1_next, q2_next)
            q1, q2 = model.critic(obs, actions, condition)  # (B,) each
            critic_loss = F.mse_loss(q1, td_target) + F.mse_loss(q2, td_target)
            critic_opt = optimizers["critic"]
            critic_opt.zero_grad(set_to_none=True)
            critic_loss.backward()
            critic_opt.step()
            figures = {"loss": critic_loss.item(), "reward": reward.mean().item()}

            if (index - config.reward_steps + 1) % config.policy_freq == 0:
                policy_actions = model.actor(obs, condition)  # (B, act_dim)
                q = model.critic.first(obs, policy_actions, condition)  # (B,)
                lmbda = config.alpha / q.abs().mean().detach().clamp(min=1e-6)
                bc_loss = F.mse_loss(policy_actions, actions)
                actor_loss = -lmbda * q.mean() + bc_loss
                actor_opt = optimizers["actor"]
                actor_opt.zero_grad(set_to_none=True)
                actor_loss.backward()
                actor_opt.step()
                with torch.no_grad():
                    for net, target_net in (
                        (model.critic, model.critic_target),
                        (model.actor, model.actor_target),
                    ):
                        for param, target_param in zip(
                            net.parameters(), target_net.parameters(), strict=True
                        ):
                            target_param.lerp_(param, config.tau)
                figures.update(
                    actor_loss=actor_loss.item(),
                    bc_loss=bc_loss.item(),
                    q=q.mean().item(),
                )
            return figures

        def train_step(index: int) -> dict[str, float]:
            if index < config.reward_steps:
                return reward_step(index)
            model.reward.eval()  # frozen from here on
            return td3_step(index)

        return train_step

    on_step = options.pop("on_step", None)

    def with_phase(step: int, report: dict) -> bool | None:
        phase = "reward" if step <= config.reward_steps else "td3"
        return None if on_step is None else on_step(step, {"phase": phase, **report})

    return fit(
        TrainedTDL,
        config,
        spec,
        _build(config),
        make_step,
        seed,
        device,
        total_steps=config.total_steps,
        **(options | {"on_step": with_phase}),
    )


def load_tdl(
    path: str | os.PathLike, *, device: str | torch.device | None = None
) -> TrainedTDL:
    """Rebuild a trained TDL from its checkpoint's stored config and weights."""
    return load_trained(path, TrainedTDL, device=device)


class TDLPolicy(ConditionedPolicy):
    """TDL as a `learning.models.policy.Policy`: the deterministic actor pi(s, v, m)."""

    name = "TDL"
    trained: TrainedTDL

    def unit_actions(self, obs: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        return self.trained.model.actor(obs, condition)  # (B, act_dim)
