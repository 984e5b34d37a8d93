"""Training the inverse dynamics model: mean squared error on a dataset's
consecutive steps, a held-out share scored at the end.

    idm = train_inverse_dynamics(planning, seed=0, checkpoint_path="idm.pt")
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch

from learning.common.checkpoints import forked_torch_rng
from learning.common.training import OnStep, run_steps
from learning.models.inverse_dynamics import (
    InverseDynamicsConfig,
    InverseDynamicsNetwork,
    TrainedInverseDynamics,
)
from learning.models.policy import PlanningData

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
    scale = data.action_scale()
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
