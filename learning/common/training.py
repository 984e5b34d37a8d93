"""The training loop every model here runs: steps under a forked torch
generator, a tqdm bar, timing, periodic checkpoints, a progress callback that
can stop the run, and resuming a checkpoint to the same weights.

A model brings what differs: the gradient step (``train_step(i)`` returns
that step's figures, ``"loss"`` first), what it logs or evaluates after a step
(``after_step``), and how it writes its checkpoint (``save``). The attribute
model, the diffuser, the inverse dynamics model and the baselines all train
through `run_steps` and resume a checkpoint through `resume_run`.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import torch
from torch import nn
from tqdm import tqdm

from learning.common.checkpoints import (
    forked_torch_rng,
    set_torch_rng_state,
    torch_rng_state,
)

# on_step(steps done, report): returning False stops the run after that step.
OnStep = Callable[[int, dict[str, Any]], bool | None]
# save(steps done, torch rng state): writes the run's checkpoint.
Save = Callable[[int, dict[str, Any]], None]


class Outcome(NamedTuple):
    step: int  # steps done
    stopped: bool  # on_step asked to stop before the last step


@torch.no_grad()
def ema_update(ema: nn.Module, model: nn.Module, decay: float) -> None:
    """ema <- decay * ema + (1 - decay) * model, parameter by parameter (also
    a Polyak-averaged target network's update)."""
    for ema_p, p in zip(ema.parameters(), model.parameters(), strict=True):
        ema_p.lerp_(p.detach(), 1.0 - decay)


def resume_run(
    path: Path,
    checkpoint: Mapping[str, Any],
    *,
    config: Any,
    seed: int,
    fingerprint: str | None,
    stored_fingerprint: str | None,
    modules: Mapping[str, nn.Module],
    optimizer: torch.optim.Optimizer | Mapping[str, torch.optim.Optimizer],
    data: str = "data",
) -> tuple[int, dict[str, Any], dict[str, Any] | None]:
    """Continue the run stored in ``checkpoint``: load its weights
    (``modules``: checkpoint key -> module) and optimizer state into the fresh
    run, and return its (step, metrics, rng state).

    ValueError unless the checkpoint continues this run: the same config
    (``steps`` aside: a run may be extended), seed and training ``data``.
    """
    stored = type(config).from_dict(checkpoint["config"])
    if dataclasses.replace(stored, steps=config.steps) != config:
        raise ValueError(
            f"{path}: stored config {stored} differs from {config}; "
            "pass resume=False to start again"
        )
    if int(checkpoint["seed"]) != seed:
        raise ValueError(
            f"{path}: trained with seed {checkpoint['seed']}, not {seed}; "
            "pass resume=False to start again"
        )
    if stored_fingerprint != fingerprint:
        raise ValueError(
            f"{path}: trained on different {data}; pass resume=False to start again"
        )
    for key, module in modules.items():
        module.load_state_dict(checkpoint[key])
    state = checkpoint["optimizer"]
    if state is not None:
        if isinstance(optimizer, torch.optim.Optimizer):
            optimizer.load_state_dict(state)
        else:
            for name, named_state in state.items():
                optimizer[name].load_state_dict(named_state)
    metrics = checkpoint["metrics"]
    metrics.pop("stopped", None)
    return int(checkpoint["step"]), metrics, checkpoint.get("rng")


def checkpoint_saver(
    trained: Any,
    write: Callable[..., Any],
    path: Path | None,
    **options: Any,
) -> Save | None:
    """`run_steps`' ``save`` for a model whose checkpoint ``write(trained,
    path, rng=..., **options)`` writes (`save_asm`, `save_diffuser`), with
    ``trained.step`` set to the steps done first; None without a ``path``."""
    if path is None:
        return None

    def save(done: int, rng: dict[str, Any]) -> None:
        trained.step = done
        write(trained, path, rng=rng, **options)

    return save


def run_steps(
    train_step: Callable[[int], dict[str, float]],
    *,
    step: int,
    total_steps: int,
    metrics: dict[str, Any],
    device: torch.device,
    seed: int,
    rng_state: Mapping[str, Any] | None = None,
    desc: str,
    after_step: Callable[[int, dict[str, float], bool], dict[str, Any]] | None = None,
    finish: Callable[[int], None] | None = None,
    postfix: Callable[[dict[str, Any]], dict[str, str]] | None = None,
    save: Save | None = None,
    checkpoint_every: int = 500,
    on_step: OnStep | None = None,
    progress: bool = True,
) -> Outcome:
    """Run steps ``step`` .. ``total_steps - 1``.

    Torch's global generator is forked and seeded with ``seed``, or set to
    ``rng_state`` (from `torch_rng_state`: a resumed run's, or where building
    the model left it), so dropout draws are a function of the run, not of
    the caller. After step ``i`` (``i + 1`` steps done, ``last`` when it is
    the final one) ``after_step(i + 1, figures, last)`` may log and evaluate;
    what it returns joins the figures in the report that ``on_step(i + 1,
    {**figures, "steps": total_steps, ...})`` gets. The bar shows the latest
    value of each entry ``postfix(report)`` has given (default: the figures). On the last step, or when ``on_step`` returns
    False, ``finish(steps)`` flushes partial logs. ``save(steps, rng_state)``
    writes a checkpoint every ``checkpoint_every`` steps, at the end and when
    stopped; writing is not counted as training time.

    ``metrics["train_seconds"]`` accumulates over sessions;
    ``metrics["steps_per_second"]`` is the latest session's; a stopped run
    gets ``metrics["stopped"] = True``.
    """
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    first_step, session_seconds = step, 0.0
    stopped = False
    shown: dict[str, str] = {}
    metrics.setdefault("train_seconds", 0.0)
    bar = tqdm(
        total=total_steps, initial=step, desc=desc, unit="step", disable=not progress
    )
    with forked_torch_rng(device), bar:
        if rng_state is not None:
            set_torch_rng_state(rng_state, device)
        else:
            torch.manual_seed(seed)
        clock = time.perf_counter()
        while step < total_steps:
            figures = train_step(step)
            step += 1
            last = step == total_steps
            report: dict[str, Any] = {**figures, "steps": total_steps}
            if after_step is not None:
                report.update(after_step(step, figures, last))
            shown.update(
                postfix(report)
                if postfix is not None
                else {name: f"{value:.4g}" for name, value in figures.items()}
            )
            bar.set_postfix(shown, refresh=False)
            bar.update(1)
            if on_step is not None and on_step(step, report) is False:
                stopped = True
            now = time.perf_counter()
            session_seconds += now - clock
            metrics["train_seconds"] += now - clock
            clock = now
            if (last or stopped) and finish is not None:
                finish(step)
            metrics["steps_per_second"] = (step - first_step) / max(
                session_seconds, 1e-9
            )
            if save is not None and (step % checkpoint_every == 0 or last or stopped):
                save(step, torch_rng_state(device))
                clock = time.perf_counter()  # writing is not training time
            if stopped:
                break
    if stopped:
        metrics["stopped"] = True
    return Outcome(step, stopped)
