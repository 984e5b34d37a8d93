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

    idm = load_inverse_dynamics("idm.pt")   # trained by learning.models.train_inverse_dynamics
    actions = idm.predict(observations, next_observations)   # (B, act_dim)
"""

from __future__ import annotations

import dataclasses
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from learning.common.checkpoints import write_checkpoint
from learning.common.plots import Panel, Series, plot_panels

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
