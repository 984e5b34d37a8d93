"""An inverse dynamics model a = f(s_t, s_t+1) for the planner (optional).

The authors' AlignDiff code diffuses states and actions together and executes
the chosen plan's first action (the planner's default, ``action_source =
"plan"``). With a short training run (the cpu-demo preset) the action part of
a plan lags behind its states: the plan shows the asked-for gait, but its
actions do not reproduce it in the simulator. Decision Diffuser (Ajay et al.
2023) plans states only and reads the action off an inverse dynamics model;
``PlannerSettings(action_source="inverse_dynamics")`` does the same here: the
action is f(current observation, the plan's next state). The model is a
supervised MLP on the dataset's consecutive steps (about 2 minutes on 2 CPU
cores). It learns the actions the simulator executed between them: in a
dataset generated with action noise (DART) those are not the recorded ones,
and a model of the recorded ones reproduces the planned step less well: it
learns the controller's answer to s_t, not what moved the robot to s_t+1
(`InverseDynamicsConfig.labels`; `benchmarks/inverse_dynamics.py`).

    idm = train_inverse_dynamics(planning, seed=0, checkpoint_path="idm.pt")
    idm = load_inverse_dynamics("idm.pt")
    actions = idm.predict(observations, next_observations)   # (B, act_dim)
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from learning.common.checkpoints import forked_torch_rng, write_checkpoint
from learning.common.plots import Panel, Series, plot_panels
from learning.common.training import OnStep, run_steps
from learning.models.policy import PlanningData

CHECKPOINT_FORMAT = "aligndiff-inverse-dynamics"


@dataclass(frozen=True)
class InverseDynamicsConfig:
    width: int = 256  # units per hidden layer
    n_hidden: int = 2  # hidden layers
    lr: float = 1e-3  # Adam
    batch_size: int = 256  # transitions per step
    steps: int = 20000  # gradient steps
    held_out: float = 0.05  # share of transitions kept for the held-out error
    # What a_t is learnt as: "executed", the action the simulator ran between
    # s_t and s_t+1 (`PlanningData.executed_actions`, where known), or
    # "recorded", the dataset's action column. They differ where the dataset
    # was generated with action noise: the recorded one is the controller's
    # answer, not what moved the robot (`benchmarks/inverse_dynamics.py`
    # measures both).
    labels: str = "executed"

    def __post_init__(self) -> None:
        for name in ("width", "n_hidden", "batch_size", "steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.held_out < 0.5:
            raise ValueError(f"held_out must be in [0, 0.5), got {self.held_out}")
        if self.labels not in ("executed", "recorded"):
            raise ValueError(
                f"labels must be 'executed' or 'recorded', got {self.labels!r}"
            )


class InverseDynamicsNetwork(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, config: InverseDynamicsConfig):
        super().__init__()
        layers: list[nn.Module] = []
        width = 2 * obs_dim
        for _ in range(config.n_hidden):
            layers += [nn.Linear(width, config.width), nn.Mish()]
            width = config.width
        layers += [nn.Linear(width, act_dim), nn.Tanh()]  # actions / scale in [-1, 1]
        self.body = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        return self.body(torch.cat([obs, next_obs], dim=-1))


@dataclass
class TrainedInverseDynamics:
    network: InverseDynamicsNetwork
    config: InverseDynamicsConfig
    obs_mean: np.ndarray  # (obs_dim,)
    obs_std: np.ndarray  # (obs_dim,)
    action_scale: np.ndarray  # (act_dim,) max(|low|, |high|)
    action_low: np.ndarray
    action_high: np.ndarray
    env: str
    metrics: dict[str, Any]

    @torch.inference_mode()
    def predict(
        self, observations: np.ndarray, next_observations: np.ndarray
    ) -> np.ndarray:
        """Raw observations (B, obs_dim) and next ones -> raw actions (B, act_dim)."""
        device = next(self.network.parameters()).device
        obs = torch.as_tensor(
            (observations - self.obs_mean) / self.obs_std,
            dtype=torch.float32,
            device=device,
        )
        nxt = torch.as_tensor(
            (next_observations - self.obs_mean) / self.obs_std,
            dtype=torch.float32,
            device=device,
        )
        actions = self.network(obs, nxt).cpu().numpy() * self.action_scale
        return np.clip(actions, self.action_low, self.action_high).astype(np.float32)

    def save(self, path: str | os.PathLike) -> Path:
        """The weights and scales at ``path``, the config and metrics as JSON
        beside it (`metrics_path`), the loss curve as a PNG (`curves_path`)."""
        checkpoint = {
            "format": CHECKPOINT_FORMAT,
            "config": dataclasses.asdict(self.config),
            "state": {k: v.cpu() for k, v in self.network.state_dict().items()},
            "obs_mean": self.obs_mean.tolist(),
            "obs_std": self.obs_std.tolist(),
            "action_scale": self.action_scale.tolist(),
            "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(),
            "env": self.env,
            "metrics": self.metrics,
        }
        loss = Panel(
            "inverse dynamics",
            [Series("train", self.metrics.get("loss", []), "train")],
            ylabel="action MSE (scaled)",
            log_y=True,
        )
        return write_checkpoint(
            path,
            checkpoint,
            ("config", "env", "metrics"),
            plot=lambda png: plot_panels([loss], png),
        )


_LOG_EVERY = 100  # steps per point of the loss curve


def _transitions(data: PlanningData) -> np.ndarray:
    """Steps t whose successor t+1 lies in the same episode."""
    ids = np.asarray(data.episode_ids)
    return np.flatnonzero(ids[:-1] == ids[1:])


def split_transitions(
    data: PlanningData, held_out: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(held-out, training) steps t of ``data``'s transitions t -> t+1."""
    steps = _transitions(data)
    if len(steps) < 2:
        raise ValueError("the dataset has no consecutive steps to learn from")
    rng.shuffle(steps)
    n_held = int(len(steps) * held_out)
    return steps[:n_held], steps[n_held:]


def train_inverse_dynamics(
    data: PlanningData,
    config: InverseDynamicsConfig = InverseDynamicsConfig(),
    *,
    seed: int = 0,
    progress: bool = True,
    on_step: OnStep | None = None,
    checkpoint_path: str | os.PathLike | None = None,
) -> TrainedInverseDynamics:
    """Fit f(s_t, s_t+1) -> a_t by mean squared error on ``data``'s steps.

    a_t is the executed action where ``data`` knows it and ``config.labels``
    asks for it, else the recorded one; ``metrics["labels"]`` says which.
    ``on_step`` as in `learning.common.training.run_steps`; trained on the
    CPU.
    """
    started = time.perf_counter()
    device = torch.device("cpu")
    rng = np.random.default_rng(seed)
    held, train = split_transitions(data, config.held_out, rng)
    n_held = len(held)
    obs_mean = np.asarray(data.obs_mean, np.float32)
    obs_std = np.asarray(data.obs_std, np.float32)
    low = np.asarray(data.action_low, np.float32)
    high = np.asarray(data.action_high, np.float32)
    scale = np.maximum(np.maximum(np.abs(low), np.abs(high)), 1e-3).astype(np.float32)
    observations = torch.as_tensor((data.observations - obs_mean) / obs_std)
    executed = data.executed_actions if config.labels == "executed" else None
    labels = "recorded" if executed is None else "executed"
    targets = data.actions if executed is None else executed
    actions = torch.as_tensor(np.clip(targets / scale, -1.0, 1.0))
    with forked_torch_rng(device):
        torch.manual_seed(seed)
        network = InverseDynamicsNetwork(
            data.observations.shape[1], actions.shape[1], config
        )
    optimizer = torch.optim.Adam(network.parameters(), lr=config.lr)
    losses: list[float] = []
    metrics: dict[str, Any] = {"loss": []}  # [step, mean over the last 100 steps]

    def train_step(_: int) -> dict[str, float]:
        batch = torch.as_tensor(rng.choice(train, size=config.batch_size))
        predicted = network(observations[batch], observations[batch + 1])
        loss = ((predicted - actions[batch]) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return {"loss": loss.item()}

    def after_step(done: int, figures: dict[str, float], last: bool) -> dict[str, Any]:
        losses.append(figures["loss"])
        if done % _LOG_EVERY == 0 or last:
            metrics["loss"].append([done, float(np.mean(losses[-_LOG_EVERY:]))])
        return {}

    run_steps(
        train_step,
        step=0,
        total_steps=config.steps,
        metrics=metrics,
        device=device,
        seed=seed,
        desc="inverse dynamics",
        after_step=after_step,
        on_step=on_step,
        progress=progress,
    )
    network.eval()
    held_mse = None
    if n_held:
        with torch.inference_mode():
            index = torch.as_tensor(held)
            predicted = network(observations[index], observations[index + 1])
            held_mse = float(((predicted - actions[index]) ** 2).mean())
    metrics.update(
        train_mse_last_100=float(np.mean(losses[-_LOG_EVERY:])),
        held_out_mse=held_mse,
        labels=labels,
        transitions=int(len(held) + len(train)),
        seconds=round(time.perf_counter() - started, 1),
    )
    trained = TrainedInverseDynamics(
        network=network,
        config=config,
        obs_mean=obs_mean,
        obs_std=obs_std,
        action_scale=scale,
        action_low=low,
        action_high=high,
        env=data.env,
        metrics=metrics,
    )
    if checkpoint_path is not None:
        trained.save(checkpoint_path)
    return trained


def load_inverse_dynamics(path: str | os.PathLike) -> TrainedInverseDynamics:
    path = Path(path)
    try:
        stored = torch.load(path, map_location="cpu", weights_only=True)
    except (
        OSError,
        RuntimeError,
        ValueError,
        EOFError,
        pickle.UnpicklingError,
    ) as error:
        raise ValueError(
            f"{path}: not a readable inverse dynamics checkpoint ({error})"
        ) from error
    if not isinstance(stored, dict) or stored.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an inverse dynamics checkpoint")
    # checkpoints from before `labels` existed learnt the recorded actions
    config = InverseDynamicsConfig(**{"labels": "recorded", **stored["config"]})
    obs_mean = np.asarray(stored["obs_mean"], np.float32)
    act_dim = len(stored["action_scale"])
    network = InverseDynamicsNetwork(len(obs_mean), act_dim, config)
    network.load_state_dict(stored["state"])
    network.eval()
    return TrainedInverseDynamics(
        network=network,
        config=config,
        obs_mean=obs_mean,
        obs_std=np.asarray(stored["obs_std"], np.float32),
        action_scale=np.asarray(stored["action_scale"], np.float32),
        action_low=np.asarray(stored["action_low"], np.float32),
        action_high=np.asarray(stored["action_high"], np.float32),
        env=stored["env"],
        metrics=stored["metrics"],
    )
