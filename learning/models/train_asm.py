"""Training the attribute strength model: each ensemble member's seeded data
order, the Bradley-Terry steps, held-out evaluation and resumable checkpoints
(the model, its loss and its checkpoint format are in `learning.models.asm`).

    asm = train_asm(ASM_PRESETS["cpu-demo"], obs_mean=mean, obs_std=std,
                    pairs=train, held_out=test, seed=0,
                    checkpoint_path="runs/asm.pt")
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from learning.common.checkpoints import pick_device
from learning.common.training import checkpoint_saver, resume_run, run_steps
from learning.labels.pairs import FeedbackPairs
from learning.models.asm import (
    ASMConfig,
    AttributeStrengthEnsemble,
    TrainedASM,
    bradley_terry_loss,
    check_attributes,
    padding_mask_from_lengths,
    pair_accuracy,
    read_asm_checkpoint,
    save_asm,
)


def member_seeds(seed: int, n_members: int) -> list[tuple[int, int]]:
    """(initialisation seed, data-order seed) of each member, from one run seed."""
    states = [
        child.generate_state(2)
        for child in np.random.SeedSequence(seed).spawn(n_members)
    ]
    return [(int(init), int(order)) for init, order in states]


class _MemberOrder:
    """Indices of one member's batches: epochs of a seeded permutation.

    The batch of step s is a pure function of (seed, s), so resuming at any
    step continues the same data order without stored state.
    """

    def __init__(self, seed: int, n_items: int, batch_size: int):
        self.seed, self.n_items, self.batch_size = seed, n_items, batch_size
        self._epoch, self._perm = -1, np.zeros(0, dtype=np.int64)

    def _permutation(self, epoch: int) -> np.ndarray:
        if epoch != self._epoch:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch]))
            self._epoch, self._perm = epoch, rng.permutation(self.n_items)
        return self._perm

    def batch(self, step: int) -> np.ndarray:
        first = step * self.batch_size
        positions = np.arange(first, first + self.batch_size)
        out = np.empty(self.batch_size, dtype=np.int64)
        for epoch in np.unique(positions // self.n_items):
            selected = positions // self.n_items == epoch
            out[selected] = self._permutation(int(epoch))[
                positions[selected] % self.n_items
            ]
        return out


class _DevicePairs(NamedTuple):
    """`FeedbackPairs`' arrays as tensors on the training device."""

    obs1: torch.Tensor
    obs2: torch.Tensor
    labels: torch.Tensor
    mask: torch.Tensor
    lengths1: torch.Tensor | None
    lengths2: torch.Tensor | None


def _to_device(pairs: FeedbackPairs, device: torch.device) -> _DevicePairs:
    def lengths(value):
        return None if value is None else torch.from_numpy(value).to(device)

    return _DevicePairs(
        obs1=torch.from_numpy(pairs.obs1).to(device),
        obs2=torch.from_numpy(pairs.obs2).to(device),
        labels=torch.from_numpy(pairs.labels.astype(np.int64)).to(device),
        mask=torch.from_numpy(pairs.mask).to(device),
        lengths1=lengths(pairs.lengths1),
        lengths2=lengths(pairs.lengths2),
    )


@torch.no_grad()
def _evaluate(asm: TrainedASM, pairs: FeedbackPairs) -> dict[str, Any]:
    """Held-out accuracy (ensemble mean) and mean member loss."""
    members1 = asm.member_outputs(pairs.obs1, lengths=pairs.lengths1)  # (E, N, k)
    members2 = asm.member_outputs(pairs.obs2, lengths=pairs.lengths2)
    loss = bradley_terry_loss(
        torch.from_numpy(members1),
        torch.from_numpy(members2),
        torch.from_numpy(pairs.labels.astype(np.int64)),
        torch.from_numpy(pairs.mask),
    )  # (E,)
    accuracy = pair_accuracy(
        members1.mean(0), members2.mean(0), pairs.labels, pairs.mask, asm.attributes
    )
    return {"loss": float(loss.mean()), "accuracy": accuracy}


def _best(
    held_out: list[dict[str, Any]], attributes: Sequence[str]
) -> dict[str, float | None]:
    best: dict[str, float | None] = {}
    for name in attributes:
        values = [
            h["accuracy"][name] for h in held_out if h["accuracy"][name] is not None
        ]
        best[name] = max(values) if values else None
    return best


def train_asm(
    config: ASMConfig,
    *,
    obs_mean: np.ndarray,
    obs_std: np.ndarray,
    pairs: FeedbackPairs,
    held_out: FeedbackPairs | None = None,
    seed: int,
    device: str | torch.device | None = None,
    progress: bool = True,
    on_step: Callable[[int, dict[str, Any]], bool | None] | None = None,
    checkpoint_path: str | os.PathLike | None = None,
    checkpoint_every: int = 500,
    resume: bool = True,
) -> TrainedASM:
    """Train an ensemble on ``pairs`` for ``config.steps`` gradient steps.

    ``obs_mean``/``obs_std`` (obs_dim,) normalise the states (use
    `observation_stats` of the behaviour dataset). Each member draws its own
    batches of ``config.batch_size`` pairs (its own permutation per epoch).
    Every ``config.eval_every`` steps and at the end the ensemble mean is
    scored on ``held_out`` (`pair_accuracy`).

    ``on_step(step, metrics)`` is called after every step with the step count
    done so far and ``{"loss", "steps", "held_out"?}`` (held-out figures on
    evaluation steps); returning False stops training after that step (a
    checkpoint is written when ``checkpoint_path`` is set, so a later call
    resumes) and the result has ``metrics["stopped"] = True``.

    With ``checkpoint_path`` a checkpoint is written (atomically) every
    ``checkpoint_every`` steps and at the end; with ``resume`` an existing one
    is continued from its step (same config but ``steps``, same seed, same
    pairs, else ``ValueError``). A finished checkpoint with as many steps as
    asked for is returned as it is.
    """
    if not isinstance(config, ASMConfig):
        raise TypeError(f"config must be an ASMConfig, got {type(config).__name__}")
    if len(pairs) == 0:
        raise ValueError("train_asm needs at least one training pair")
    if held_out is not None:
        check_attributes(held_out, pairs.attributes)
        if held_out.obs_dim != pairs.obs_dim:
            raise ValueError(
                f"held-out states have width {held_out.obs_dim}, training {pairs.obs_dim}"
            )
    obs_mean = np.asarray(obs_mean, dtype=np.float32)
    obs_std = np.asarray(obs_std, dtype=np.float32)
    if obs_mean.shape != (pairs.obs_dim,) or obs_std.shape != (pairs.obs_dim,):
        raise ValueError(
            f"obs_mean and obs_std must have shape ({pairs.obs_dim},), "
            f"got {obs_mean.shape} and {obs_std.shape}"
        )
    if not (obs_std > 0).all():
        raise ValueError("obs_std must be positive")
    if pairs.segment_length > config.max_length:
        raise ValueError(
            f"segments of {pairs.segment_length} states exceed max_length={config.max_length}"
        )
    if checkpoint_every < 1:
        raise ValueError(f"checkpoint_every must be >= 1, got {checkpoint_every}")
    config = config.with_sizes(
        obs_dim=pairs.obs_dim, n_attributes=len(pairs.attributes)
    )
    device = pick_device(device)
    data_sha256 = pairs.fingerprint()
    attributes = pairs.attributes
    seeds = member_seeds(seed, config.n_ensemble)

    model = AttributeStrengthEnsemble(config)
    model.initialise([init_seed for init_seed, _ in seeds])
    model.set_observation_stats(obs_mean, obs_std)
    model.to(device)
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.lr, weight_decay=config.weight_decay
    )
    metrics: dict[str, Any] = {
        "loss": [],  # [step, mean member training loss]
        "held_out": [],  # {"step", "loss", "accuracy": {attribute: fraction | None}}
        "held_out_accuracy": None,  # accuracy at the last evaluation
        "best_held_out_accuracy": None,  # highest accuracy per attribute so far
        "train_pairs": len(pairs),
        "held_out_pairs": 0 if held_out is None else len(held_out),
        "label_counts": {
            name: int(pairs.mask[:, i].sum()) for i, name in enumerate(attributes)
        },  # labelled training pairs per attribute (Equal included)
        "train_seconds": 0.0,
        "device": str(device),
    }
    step = 0
    rng_state: dict[str, Any] | None = None

    checkpoint_path = None if checkpoint_path is None else Path(checkpoint_path)
    if checkpoint_path is not None and resume and checkpoint_path.exists():
        checkpoint = read_asm_checkpoint(checkpoint_path)
        if tuple(checkpoint["attributes"]) != attributes:
            raise ValueError(
                f"{checkpoint_path}: trained on {checkpoint['attributes']}, not "
                f"{list(attributes)}; pass resume=False to start again"
            )
        step, metrics, rng_state = resume_run(
            checkpoint_path,
            checkpoint,
            config=config,
            seed=seed,
            fingerprint=data_sha256,
            stored_fingerprint=checkpoint.get("data_sha256"),
            modules={"model": model},
            optimizer=optimizer,
            data="pairs",
        )

    asm = TrainedASM(
        model=model,
        config=config,
        attributes=attributes,
        obs_mean=obs_mean,
        obs_std=obs_std,
        seed=seed,
        step=step,
        metrics=metrics,
        checkpoint_path=checkpoint_path,
    )
    if step >= config.steps:
        model.eval()
        return asm

    train = _to_device(pairs, device)
    orders = [
        _MemberOrder(order_seed, len(pairs), config.batch_size)
        for _, order_seed in seeds
    ]
    length = pairs.segment_length

    save = checkpoint_saver(
        asm, save_asm, checkpoint_path, optimizer=optimizer, data_sha256=data_sha256
    )

    def train_step(i: int) -> dict[str, float]:
        model.train()
        batches = np.stack([order.batch(i) for order in orders])  # (E, B)
        index = torch.from_numpy(batches).to(device)  # (E, B)
        e, b = index.shape
        obs1, obs2 = train.obs1[index], train.obs2[index]  # (E, B, L, d)
        pad1, pad2 = (
            padding_mask_from_lengths(
                None if lengths is None else lengths[index], length, b, device
            ).expand(e, b, length)  # (E, B, L)
            for lengths in (train.lengths1, train.lengths2)
        )
        out = model(
            torch.cat([obs1, obs2], dim=1), torch.cat([pad1, pad2], dim=1)
        )  # (E, 2B, k)
        out1, out2 = out[:, :b], out[:, b:]  # (E, B, k) each
        member_loss = bradley_terry_loss(
            out1, out2, train.labels[index], train.mask[index]
        )  # (E,)
        optimizer.zero_grad(set_to_none=True)
        # Members share no weights: the sum gives each its own loss's gradient.
        member_loss.sum().backward()
        optimizer.step()
        return {"loss": float(member_loss.detach().mean())}

    def after_step(done: int, figures: dict[str, float], last: bool) -> dict[str, Any]:
        metrics["loss"].append([done, figures["loss"]])
        if held_out is None or not (done % config.eval_every == 0 or last):
            return {}
        evaluation = {"step": done, **_evaluate(asm, held_out)}
        metrics["held_out"].append(evaluation)
        metrics["held_out_accuracy"] = evaluation["accuracy"]
        metrics["best_held_out_accuracy"] = _best(metrics["held_out"], attributes)
        return {"held_out": evaluation}

    def postfix(report: dict[str, Any]) -> dict[str, str]:
        accuracy = report.get("held_out", {}).get("accuracy", {})
        shown = {name[:6]: f"{v:.3f}" for name, v in accuracy.items() if v is not None}
        return {**shown, "loss": f"{report['loss']:.4f}"}

    asm.step, _ = run_steps(
        train_step,
        step=step,
        total_steps=config.steps,
        metrics=metrics,
        device=device,
        seed=seed,
        rng_state=rng_state,
        desc=f"ASM x{config.n_ensemble}",
        after_step=after_step,
        postfix=postfix,
        save=save,
        checkpoint_every=checkpoint_every,
        on_step=on_step,
        progress=progress,
    )
    model.eval()
    return asm
