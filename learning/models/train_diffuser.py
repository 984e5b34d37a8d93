"""Training the diffuser: the dataset in network units, seeded batches of
windows, masks, times and noise, the masked loss (eq. 2 of
`learning.models.diffusion`), the learning-rate schedule, the EMA and
resumable checkpoints.

    trained = train_diffuser(planning_data, DIFFUSION_PRESETS["cpu-demo"],
                             seed=0, checkpoint_path="runs/diffuser.pt")
"""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from learning.common.checkpoints import forked_torch_rng, pick_device
from learning.common.training import (
    checkpoint_saver,
    ema_update,
    resume_run,
    run_steps,
)
from learning.models.diffusion import (
    DiffusionConfig,
    NoiseSchedule,
    TrainedDiffuser,
    TrajectoryDiT,
    read_diffuser_checkpoint,
    save_diffuser,
)
from learning.models.policy import PlanningData

_X0_MARGIN = 0.1  # sampler bounds: the data's range widened by this fraction per side
_EVAL_WINDOWS = 256  # windows of the fixed evaluation batch

# What training reads from PlanningData, to tell whether a checkpoint saw this data.
FINGERPRINT_FIELDS = (
    "observations",
    "actions",
    "starts",
    "strengths",
    "labelled",
    "obs_mean",
    "obs_std",
    "action_low",
    "action_high",
)


def _check_data(data: PlanningData) -> None:
    if not isinstance(data, PlanningData):
        raise TypeError(f"data must be a PlanningData, got {type(data).__name__}")
    if data.n_windows == 0:
        raise ValueError("the planning data holds no window")
    if data.strengths.shape != (data.n_windows, data.n_attributes):
        raise ValueError(
            f"PlanningData.strengths must be ({data.n_windows}, {data.n_attributes}), "
            f"got {data.strengths.shape}"
        )
    if data.starts.max() + data.horizon > len(data.observations):
        raise ValueError("PlanningData windows run past the end of the dataset")
    for name in ("observations", "actions", "strengths"):
        if not np.isfinite(getattr(data, name)).all():
            raise ValueError(f"PlanningData.{name} contains NaN or inf")


class _Trajectories:
    """The dataset in network units on the training device, and batch drawing.

    A step's batch is a pure function of (seed, step), so resuming at any step
    continues exactly the same sequence of windows, masks, times and noise.
    """

    def __init__(
        self,
        data: PlanningData,
        action_scale: np.ndarray,
        config: DiffusionConfig,
        seed: int,
        device: torch.device,
    ):
        self.data, self.config, self.seed, self.device = data, config, seed, device
        steps = np.concatenate(
            [
                data.normalise(data.observations),
                (data.actions / action_scale).astype(np.float32),
            ],
            axis=1,
        )  # (N, D)
        self.steps = torch.from_numpy(steps).to(device)  # (N, D)
        self.starts = torch.from_numpy(data.starts).to(device)  # (M,)
        self.strengths = torch.from_numpy(data.strengths).to(device)  # (M, k)
        self.offsets = torch.arange(data.horizon, device=device)  # (H,)
        # Loss weights (H, D): 0 on the current state, which is never noised;
        # config.action_weight on the actions of the first steps.
        if config.action_weight_steps > data.horizon:
            raise ValueError(
                f"DiffusionConfig.action_weight_steps ({config.action_weight_steps}) "
                f"is more than the horizon ({data.horizon})"
            )
        self.weights = torch.ones(data.horizon, steps.shape[1], device=device)
        self.weights[: config.action_weight_steps, data.obs_dim :] = (
            config.action_weight
        )
        self.weights[0, : data.obs_dim] = 0.0
        low, high = steps.min(axis=0), steps.max(axis=0)  # (D,)
        margin = _X0_MARGIN * np.maximum(high - low, 1e-3)
        self.x_low = (low - margin).astype(np.float32)
        self.x_high = (high + margin).astype(np.float32)

    def gather(self, window_ids: torch.Tensor) -> torch.Tensor:
        steps = self.starts[window_ids][:, None] + self.offsets  # (B, H)
        return self.steps[steps]  # (B, H, D)

    def batch(
        self, seed_words: list[int], batch_size: int, *, full_mask: bool = False
    ) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng(np.random.SeedSequence(seed_words))
        window_ids = self.data.sample_windows(rng, batch_size)  # (B,)
        if full_mask:
            masks = np.repeat(
                self.data.labelled[None].astype(np.float32), batch_size, 0
            )
        else:
            masks = self.data.sample_masks(rng, batch_size, p_keep=self.config.p_keep)
        generator = torch.Generator(device=self.device)
        generator.manual_seed(int(rng.integers(2**62)))
        ids = torch.from_numpy(window_ids).to(self.device)
        x0 = self.gather(ids)  # (B, H, D)
        t = torch.randint(
            0,
            self.config.n_diffusion_steps,
            (batch_size,),
            generator=generator,
            device=self.device,
        )  # (B,)
        noise = torch.randn(
            x0.shape, generator=generator, device=self.device
        )  # (B, H, D)
        batch = {
            "x0": x0,
            "t": t,
            "noise": noise,
            "strengths": self.strengths[ids],  # (B, k)
            "mask": torch.from_numpy(masks).to(self.device),  # (B, k)
        }
        sigma = self.config.condition_noise
        if sigma > 0 and not full_mask:
            # Drawn after the rest, so a run without it draws the same batches.
            batch["condition"] = x0[:, 0, : self.data.obs_dim] + sigma * torch.randn(
                (batch_size, self.data.obs_dim), generator=generator, device=self.device
            )  # (B, obs)
        return batch


def diffusion_loss(
    network: TrajectoryDiT,
    schedule: NoiseSchedule,
    batch: dict[str, torch.Tensor],
    weights: torch.Tensor,
    obs_dim: int,
) -> torch.Tensor:
    """Eq. (2): masked noise-prediction MSE, the current state kept clean
    (with ``prediction == "v"`` the MSE of the v-prediction instead). A
    batch's ``"condition"`` (B, obs_dim), where given, stands in for that
    state (`DiffusionConfig.condition_noise`).

    ``weights`` (H, D) is 0 on x[0, :obs_dim], ``action_weight`` on the first
    steps' actions and 1 elsewhere; the mean is the weighted one.
    """
    x0, t, noise = batch["x0"], batch["t"], batch["noise"]  # (B, H, D), (B,), (B, H, D)
    x_t = schedule.add_noise(x0, t, noise)  # (B, H, D)
    # The known state is never noised by the diffusion.
    x_t[:, 0, :obs_dim] = batch.get("condition", x0[:, 0, :obs_dim])
    predicted = network.predict(x_t, t, batch["strengths"], batch["mask"])
    target = noise  # (B, H, D)
    if network.config.prediction == "v":
        abar = schedule.alphas_cumprod.to(x0)[t][:, None, None]  # (B, 1, 1)
        target = abar.sqrt() * noise - (1.0 - abar).sqrt() * x0
    squared = (predicted - target) ** 2 * weights  # (B, H, D)
    return squared.sum() / (weights.sum() * len(x0))


def learning_rate(config: DiffusionConfig, step: int) -> float:
    """The learning rate of gradient step ``step`` (0-based): a linear warm-up
    over ``warmup_steps``, then constant or a cosine down to 0 at ``steps``."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    if config.lr_decay == "constant":
        return config.lr
    span = max(config.steps - config.warmup_steps, 1)
    done = min((step - config.warmup_steps) / span, 1.0)
    return config.lr * 0.5 * (1.0 + math.cos(math.pi * done))


def train_diffuser(
    data: PlanningData,
    config: DiffusionConfig,
    *,
    seed: int,
    device: str | torch.device | None = None,
    progress: bool = True,
    on_step: Callable[[int, dict[str, Any]], bool | None] | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    checkpoint_every: int = 500,
    resume: bool = True,
) -> TrainedDiffuser:
    """Train the noise predictor on ``data`` for ``config.steps`` gradient steps.

    Each step draws ``config.batch_size`` windows uniformly, masks per
    attribute from Bernoulli(``config.p_keep``) (`PlanningData.sample_masks`),
    t uniform over the T steps and Gaussian noise, and takes one Adam step on
    loss (2); the EMA of the weights follows. ``metrics["loss"]`` holds
    ``[step, mean loss]`` every ``config.log_every`` steps;
    ``metrics["eval_loss"]`` the EMA network's loss on one fixed batch
    (fixed windows, times and noise, every labelled attribute unmasked)
    every ``config.eval_every`` steps and at the end.

    ``on_step(step, metrics)`` is called after every step with the step count
    done so far and ``{"loss", "steps", "eval_loss"?}``; returning False stops
    training after that step (a checkpoint is written when ``checkpoint_path``
    is set, so a later call resumes) and the result has
    ``metrics["stopped"] = True``.

    With ``checkpoint_path`` a checkpoint is written (atomically) every
    ``checkpoint_every`` steps and at the end; with ``resume`` an existing one
    is continued from its step (same config but ``steps``, same seed, same
    data, else ``ValueError``) and gives the same weights as an uninterrupted
    run. A finished checkpoint with as many steps as asked for is returned as
    it is.
    """
    if not isinstance(config, DiffusionConfig):
        raise TypeError(
            f"config must be a DiffusionConfig, got {type(config).__name__}"
        )
    _check_data(data)
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    config = config.with_sizes(
        obs_dim=data.obs_dim,
        act_dim=data.act_dim,
        n_attributes=data.n_attributes,
        horizon=data.horizon,
    )
    device = pick_device(device)
    data_sha256 = data.fingerprint(FINGERPRINT_FIELDS)
    action_scale = data.action_scale()
    schedule = NoiseSchedule.from_config(config)
    trajectories = _Trajectories(data, action_scale, config, seed, device)

    with forked_torch_rng(device):
        torch.manual_seed(seed)
        model = TrajectoryDiT(config)
    model.to(device)
    ema = copy.deepcopy(model).requires_grad_(False).eval()
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    metrics: dict[str, Any] = {
        "loss": [],  # [step, mean training loss over the last log_every steps]
        "eval_loss": [],  # [step, EMA loss on the fixed batch]
        "train_seconds": 0.0,
        "steps_per_second": None,
        "windows": data.n_windows,
        "device": str(device),
    }
    step = 0
    rng_state: dict[str, Any] | None = None

    checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
    if checkpoint_path is not None and resume and checkpoint_path.exists():
        checkpoint = read_diffuser_checkpoint(checkpoint_path)
        step, metrics, rng_state = resume_run(
            checkpoint_path,
            checkpoint,
            config=config,
            seed=seed,
            fingerprint=data_sha256,
            stored_fingerprint=checkpoint.get("data_sha256"),
            modules={"model": model, "ema": ema},
            optimizer=optimizer,
            data="planning data",
        )

    trained = TrainedDiffuser(
        network=ema,
        config=config,
        env=data.env,
        attributes=tuple(data.attributes),
        labelled=np.asarray(data.labelled, dtype=bool).copy(),
        obs_mean=np.asarray(data.obs_mean, dtype=np.float32).copy(),
        obs_std=np.asarray(data.obs_std, dtype=np.float32).copy(),
        action_scale=action_scale,
        action_low=np.asarray(data.action_low, dtype=np.float32).copy(),
        action_high=np.asarray(data.action_high, dtype=np.float32).copy(),
        x_low=trajectories.x_low,
        x_high=trajectories.x_high,
        seed=seed,
        step=step,
        metrics=metrics,
        checkpoint_path=checkpoint_path,
        model_state=model.state_dict(),
    )
    if step >= config.steps:
        return trained

    eval_batch = trajectories.batch(
        [seed, 1], min(_EVAL_WINDOWS, max(data.n_windows, 1)), full_mask=True
    )
    # Evaluation times spread evenly over the T steps, not drawn.
    n_eval = len(eval_batch["t"])
    eval_batch["t"] = torch.linspace(
        0, config.n_diffusion_steps - 1, n_eval, device=device
    ).long()

    save = checkpoint_saver(
        trained,
        save_diffuser,
        checkpoint_path,
        optimizer=optimizer,
        data_sha256=data_sha256,
    )

    def train_step(i: int) -> dict[str, float]:
        model.train()
        batch = trajectories.batch([seed, 0, i], config.batch_size)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(config, i)
        loss = diffusion_loss(
            model, schedule, batch, trajectories.weights, data.obs_dim
        )
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip is not None:
            nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        ema_update(ema, model, min(config.ema_decay, (1 + i) / (10 + i)))
        return {"loss": float(loss.detach())}

    interval: list[float] = []

    @torch.no_grad()
    def after_step(done: int, figures: dict[str, float], last: bool) -> dict[str, Any]:
        interval.append(figures["loss"])
        if done % config.log_every == 0 or last:
            metrics["loss"].append([done, float(np.mean(interval))])
            interval.clear()
        if done % config.eval_every == 0 or last:
            value = float(
                diffusion_loss(
                    ema, schedule, eval_batch, trajectories.weights, data.obs_dim
                )
            )
            metrics["eval_loss"].append([done, value])
            return {"eval_loss": value}
        return {}

    def postfix(report: dict[str, Any]) -> dict[str, str]:
        return {"eval": f"{report['eval_loss']:.4f}"} if "eval_loss" in report else {}

    trained.step, _ = run_steps(
        train_step,
        step=step,
        total_steps=config.steps,
        metrics=metrics,
        device=device,
        seed=seed,
        rng_state=rng_state,
        desc="AlignDiff diffuser",
        after_step=after_step,
        postfix=postfix,
        save=save,
        checkpoint_every=checkpoint_every,
        on_step=on_step,
        progress=progress,
    )
    return trained
