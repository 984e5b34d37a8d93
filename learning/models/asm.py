"""The attribute strength model (AlignDiff, section 4.2 and appendix F.1).

A transformer encoder without causal mask reads the states of a segment
together with one extra learnable token; the token's output goes through a
linear layer to one strength value per attribute. Three ensemble members are
trained on pairwise feedback with a modified Bradley-Terry objective: for
attribute i,

    P_i[tau1 > tau2] = exp z_i(tau1) / (exp z_i(tau1) + exp z_i(tau2))    (1)
    L = - sum_pairs sum_i m_i (y_i(1) log P_i[tau1 > tau2]
                               + y_i(2) log P_i[tau2 > tau1])             (2)

with targets y = (1, 0) for "first stronger", (0, 1) for "second stronger",
(0.5, 0.5) for "equal", and m_i = 0 for attributes the pair has no label for.
The prediction is the ensemble mean; the spread of the members is kept as an
uncertainty (used by `learning.labels.active`).

The members are one module whose weights carry a leading ensemble dimension
(E, ...), so that the three networks run as one batched matrix product; each
member still has its own initialisation seed and its own data order.

    config = ASM_PRESETS["cpu-demo"]
    asm = train_asm(config, obs_mean=mean, obs_std=std, pairs=train,
                    held_out=test, seed=0, checkpoint_path="runs/asm.pt")
    strength, spread = asm.predict(segments)   # (N, k) each
    asm = load_asm("runs/asm.pt")

Checkpoints are one dict ``{model, optimizer, config, step, metrics, obs_mean,
obs_std, attributes, seed, rng, data_sha256}`` written atomically; a model is
rebuilt from the stored config. Beside a checkpoint ``x.pt`` lie
``x.metrics.json`` (config, seed, metrics) and ``x.curves.png`` (training loss
and held-out accuracy per step).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from learning.common.checkpoints import (
    StoredConfig,
    pick_device,
    read_checkpoint,
    write_checkpoint,
)
from learning.common.plots import Panel, Series, plot_panels
from learning.common.training import check_resumable, restore, run_steps
from learning.labels.pairs import FeedbackPairs

CHECKPOINT_FORMAT = "aligndiff-asm"
CHECKPOINT_VERSION = 1

# ---------------------------------------------------------------- config


@dataclass(frozen=True)
class ASMConfig(StoredConfig):
    """Network and training hyperparameters; defaults are the paper's table."""

    # Network.
    embed_dim: int = 128  # width of every token
    n_heads: int = 4  # attention heads per layer
    n_layers: int = 2  # transformer encoder layers
    ff_mult: int = 4  # feed-forward width, in units of embed_dim
    dropout: float = 0.1  # on attention weights and both residual branches
    patch: int = 1  # consecutive states per token; 1 = one token per state
    max_length: int = 256  # longest segment (states) accepted; sizes positions
    output_bound: float = 20.0  # outputs are bound * tanh(x / bound)
    n_ensemble: int = 3  # ensemble members
    # Training.
    batch_size: int = 256  # pairs per member per step
    lr: float = 1e-4  # Adam learning rate
    weight_decay: float = 1e-4  # Adam (L2) weight decay
    steps: int = 3000  # gradient steps
    eval_every: int = 100  # steps between two held-out evaluations
    # Sizes of the data, filled in by `train_asm` (None: not known yet).
    obs_dim: int | None = None  # width of one state
    n_attributes: int | None = None  # outputs, one per attribute

    def __post_init__(self) -> None:
        positive = (
            "embed_dim",
            "n_heads",
            "n_layers",
            "ff_mult",
            "patch",
            "max_length",
            "n_ensemble",
            "batch_size",
            "steps",
            "eval_every",
        )
        for name in positive:
            if getattr(self, name) < 1:
                raise ValueError(
                    f"ASMConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        if self.embed_dim % self.n_heads:
            raise ValueError(
                f"ASMConfig.embed_dim ({self.embed_dim}) must be a multiple of "
                f"n_heads ({self.n_heads})"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ASMConfig.dropout must be in [0, 1), got {self.dropout}")
        if not self.output_bound > 0:
            raise ValueError(
                f"ASMConfig.output_bound must be > 0, got {self.output_bound}"
            )

    @property
    def max_tokens(self) -> int:
        """Segment tokens for the longest segment (the extra token not counted)."""
        return math.ceil(self.max_length / self.patch)


ASM_PRESETS: dict[str, ASMConfig] = {
    # Appendix F.1, table "Hyperparameters of the attribute strength model".
    "paper": ASMConfig(),
    # About a minute on 2 CPU cores (synthetic Walker labels: >= 0.95 held-out
    # accuracy on speed and torso height from 800 labels). Four states per
    # token (32- and 100-step windows split evenly) cut the attention cost
    # 16-fold; a narrower network, a larger learning rate and fewer steps do
    # the rest.
    "cpu-demo": ASMConfig(
        embed_dim=32,
        n_heads=4,
        n_layers=2,
        ff_mult=4,
        dropout=0.1,
        patch=4,
        batch_size=64,
        lr=1e-3,
        weight_decay=1e-4,
        steps=600,
        eval_every=100,
    ),
}


# ---------------------------------------------------------------- feedback


def observation_stats(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std of a behaviour dataset's observations.

    ``observations`` is (N, obs_dim); the std is floored at 1e-3 so that a
    constant dimension does not blow up when normalised.
    """
    observations = np.asarray(observations, dtype=np.float64)
    if observations.ndim != 2 or len(observations) == 0:
        raise ValueError(f"observations must be (N, obs_dim), got {observations.shape}")
    mean = observations.mean(axis=0)  # (obs_dim,)
    std = np.maximum(observations.std(axis=0), 1e-3)  # (obs_dim,)
    return mean.astype(np.float32), std.astype(np.float32)


# ---------------------------------------------------------------- network


class EnsembleLinear(nn.Module):
    """E independent affine maps, applied to an input with leading dim E."""

    def __init__(self, n_members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n_members, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(n_members, out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape  # (E, ..., in)
        flat = x.reshape(shape[0], -1, shape[-1])  # (E, M, in)
        out = torch.baddbmm(self.bias[:, None, :], flat, self.weight)  # (E, M, out)
        return out.reshape(*shape[:-1], self.weight.shape[-1])  # (E, ..., out)


class EnsembleLayerNorm(nn.Module):
    """LayerNorm over the last dim with a separate scale and shift per member."""

    def __init__(self, n_members: int, width: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(n_members, width))
        self.bias = nn.Parameter(torch.zeros(n_members, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        extra = (1,) * (x.dim() - 2)  # broadcast over the middle dims
        normed = F.layer_norm(x, x.shape[-1:])  # (E, ..., D)
        weight = self.weight.view(self.weight.shape[0], *extra, -1)
        bias = self.bias.view(self.bias.shape[0], *extra, -1)
        return normed * weight + bias


class EnsembleEncoderLayer(nn.Module):
    """Pre-norm transformer encoder layer (self-attention + MLP), no causal mask."""

    def __init__(self, config: ASMConfig):
        super().__init__()
        e, d = config.n_ensemble, config.embed_dim
        self.n_heads = config.n_heads
        self.dropout = config.dropout
        self.norm1 = EnsembleLayerNorm(e, d)
        self.qkv = EnsembleLinear(e, d, 3 * d)
        self.attn_out = EnsembleLinear(e, d, d)
        self.norm2 = EnsembleLayerNorm(e, d)
        self.ff_in = EnsembleLinear(e, d, config.ff_mult * d)
        self.ff_out = EnsembleLinear(e, config.ff_mult * d, d)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        # x (E, B, T, D); valid (E, B, T) bool, True for tokens that exist
        e, b, t, d = x.shape
        h = self.n_heads
        q, k, v = self.qkv(self.norm1(x)).split(d, dim=-1)  # 3 x (E, B, T, D)

        def heads(z: torch.Tensor) -> torch.Tensor:
            return z.reshape(e * b, t, h, d // h).transpose(1, 2)  # (E*B, h, T, D/h)

        # softmax(q k^T / sqrt(D/h) + mask) v, keys restricted to real tokens
        attended = F.scaled_dot_product_attention(
            heads(q),
            heads(k),
            heads(v),
            attn_mask=valid.reshape(e * b, 1, 1, t),
            dropout_p=self.dropout if self.training else 0.0,
        )  # (E*B, h, T, D/h)
        attended = attended.transpose(1, 2).reshape(e, b, t, d)  # (E, B, T, D)
        x = x + F.dropout(self.attn_out(attended), self.dropout, self.training)
        hidden = F.gelu(self.ff_in(self.norm2(x)))  # (E, B, T, ff_mult * D)
        return x + F.dropout(self.ff_out(hidden), self.dropout, self.training)


class AttributeStrengthEnsemble(nn.Module):
    """E members mapping a segment of states (L, obs_dim) to k strengths.

    Tokens: one learnable strength token, then one token per ``patch``
    consecutive states (their normalised states concatenated and embedded
    linearly), each plus a learned position embedding. Padded states are
    zeroed and padded tokens are masked out of attention, so the output does
    not depend on how much padding follows a segment.
    """

    obs_mean: torch.Tensor  # buffers (obs_dim,), the training data's
    obs_std: torch.Tensor

    def __init__(self, config: ASMConfig):
        super().__init__()
        if config.obs_dim is None or config.n_attributes is None:
            raise ValueError(
                "ASMConfig.obs_dim and n_attributes must be set to build the model"
            )
        self.config = config
        e, d = config.n_ensemble, config.embed_dim
        self.register_buffer("obs_mean", torch.zeros(config.obs_dim))
        self.register_buffer("obs_std", torch.ones(config.obs_dim))
        self.embed = EnsembleLinear(e, config.patch * config.obs_dim, d)
        self.strength_token = nn.Parameter(torch.zeros(e, 1, 1, d))
        self.position = nn.Parameter(torch.zeros(e, 1, config.max_tokens + 1, d))
        self.layers = nn.ModuleList(
            EnsembleEncoderLayer(config) for _ in range(config.n_layers)
        )
        self.norm = EnsembleLayerNorm(e, d)
        self.head = EnsembleLinear(e, d, config.n_attributes)

    @torch.no_grad()
    def initialise(self, member_seeds: Sequence[int]) -> None:
        """GPT-2 style initialisation, each member from its own seed.

        Linear weights ~ N(0, 0.02^2), residual output projections ~
        N(0, (0.02 / sqrt(2 n_layers))^2), token and position embeddings ~
        N(0, 0.02^2); biases 0, LayerNorm scales 1.
        """
        if len(member_seeds) != self.config.n_ensemble:
            raise ValueError(
                f"need {self.config.n_ensemble} member seeds, got {len(member_seeds)}"
            )
        residual_std = 0.02 / math.sqrt(2 * self.config.n_layers)
        for member, seed in enumerate(member_seeds):
            generator = torch.Generator().manual_seed(int(seed))
            for name, param in self.named_parameters():
                if name.endswith("bias"):
                    param[member].zero_()
                elif name.startswith("norm") or ".norm" in name:
                    param[member].fill_(1.0)
                else:
                    std = (
                        residual_std
                        if name.endswith(("attn_out.weight", "ff_out.weight"))
                        else 0.02
                    )
                    values = torch.randn(param[member].shape, generator=generator) * std
                    param[member].copy_(values)

    def set_observation_stats(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.obs_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.obs_std.copy_(torch.as_tensor(std, dtype=torch.float32))

    def forward(
        self, obs: torch.Tensor, padding_mask: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Bounded strengths (E, B, k) of segments ``obs``.

        ``obs`` is (B, L, obs_dim), the same segments for every member, or
        (E, B, L, obs_dim), one batch per member. ``padding_mask`` has the
        shape of ``obs`` without the last dim and is True at padded states.
        """
        config = self.config
        e, p = config.n_ensemble, config.patch
        if obs.dim() == 3:
            obs = obs.unsqueeze(0).expand(e, *obs.shape)  # (E, B, L, obs_dim)
            if padding_mask is not None:
                padding_mask = padding_mask.unsqueeze(0).expand(e, *padding_mask.shape)
        if obs.dim() != 4 or obs.shape[0] != e or obs.shape[-1] != config.obs_dim:
            raise ValueError(
                f"obs must be (B, L, {config.obs_dim}) or ({e}, B, L, {config.obs_dim}), "
                f"got {tuple(obs.shape)}"
            )
        _, b, length, d = obs.shape
        if length > config.max_length:
            raise ValueError(
                f"segments of {length} states exceed max_length={config.max_length}"
            )
        if padding_mask is None:
            padding_mask = torch.zeros(
                obs.shape[:-1], dtype=torch.bool, device=obs.device
            )
        if padding_mask.shape != obs.shape[:-1]:
            raise ValueError(
                f"padding_mask must have shape {tuple(obs.shape[:-1])}, "
                f"got {tuple(padding_mask.shape)}"
            )

        state_valid = ~padding_mask  # (E, B, L)
        x = (obs - self.obs_mean) / self.obs_std  # (E, B, L, obs_dim)
        x = x * state_valid.unsqueeze(-1)  # padded states are exactly 0
        n_tokens = math.ceil(length / p)
        extra = n_tokens * p - length
        if extra:
            x = F.pad(x, (0, 0, 0, extra))  # (E, B, T*p, obs_dim)
            state_valid = F.pad(state_valid, (0, extra))  # (E, B, T*p)
        x = x.reshape(e, b, n_tokens, p * d)  # (E, B, T, p*obs_dim)
        token_valid = state_valid.reshape(e, b, n_tokens, p).any(-1)  # (E, B, T)

        tokens = self.embed(x)  # (E, B, T, D)
        first = self.strength_token.expand(e, b, 1, -1)  # (E, B, 1, D)
        tokens = torch.cat([first, tokens], dim=2)  # (E, B, T+1, D)
        tokens = tokens + self.position[:, :, : n_tokens + 1]
        tokens = F.dropout(tokens, config.dropout, self.training)
        valid = F.pad(token_valid, (1, 0), value=True)  # (E, B, T+1)
        for layer in self.layers:
            tokens = layer(tokens, valid)
        raw = self.head(self.norm(tokens[:, :, 0]))  # (E, B, k)
        bound = config.output_bound
        return bound * torch.tanh(raw / bound)  # (E, B, k) in (-bound, bound)


def padding_mask_from_lengths(
    lengths: torch.Tensor | None, length: int, batch: int, device
) -> torch.Tensor:
    """(B, L) bool, True at the states past each segment's length."""
    if lengths is None:
        return torch.zeros(batch, length, dtype=torch.bool, device=device)
    steps = torch.arange(length, device=device)
    return steps[None, :] >= lengths.to(device)[..., None]


# ---------------------------------------------------------------- loss, accuracy


def bradley_terry_loss(
    out1: torch.Tensor, out2: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor
) -> torch.Tensor:
    """Modified Bradley-Terry loss, eq. (2), averaged over labelled attributes.

    ``out1``, ``out2`` are strengths (..., N, k); ``labels`` (N, k) or
    (..., N, k) in {1, 0, -1}; ``mask`` likewise, bool. Returns the mean
    cross-entropy over the entries where ``mask`` is True, one value per
    leading index (a scalar when there is none). With d = z(tau1) - z(tau2),
    P[tau1 > tau2] = sigmoid(d) is eq. (1), and the target of tau1 is 1, 0.5
    or 0, so dL/dd = sigmoid(d) - target: zero for an Equal label at d = 0,
    and exactly zero for a masked entry.
    """
    target1 = (labels.to(out1.dtype) + 1.0) / 2.0  # y(1): 1, 0.5, 0
    difference = out1 - out2  # (..., N, k)
    # -(y1 log sigmoid(d) + y2 log sigmoid(-d)) = softplus(d) - y1 d
    per_entry = F.softplus(difference) - target1 * difference  # (..., N, k)
    weights = mask.to(out1.dtype)
    weights = weights.expand_as(per_entry)
    total = (per_entry * weights).sum(dim=(-2, -1))
    count = weights.sum(dim=(-2, -1)).clamp(min=1.0)
    return total / count


def pair_accuracy(
    out1: np.ndarray,
    out2: np.ndarray,
    labels: np.ndarray,
    mask: np.ndarray,
    attributes: Sequence[str],
) -> dict[str, float | None]:
    """Fraction of Left/Right labels whose side the model ranks higher.

    ``out1``, ``out2``, ``labels``, ``mask`` are (N, k). Equal labels are
    left out (an Equal label is a win for neither side), as are masked
    entries; a pair is right when sign(out1 - out2) equals its label (a tie
    counts as wrong). ``None`` for an attribute without any such label.
    """
    decided = np.asarray(mask, dtype=bool) & (np.asarray(labels) != 0)  # (N, k)
    correct = np.sign(np.asarray(out1) - np.asarray(out2)) == np.asarray(labels)
    result: dict[str, float | None] = {}
    for i, name in enumerate(attributes):
        n = int(decided[:, i].sum())
        result[name] = float(correct[decided[:, i], i].mean()) if n else None
    return result


# ---------------------------------------------------------------- trained model


@dataclass
class TrainedASM:
    """A trained ensemble with what is needed to use and reproduce it."""

    model: AttributeStrengthEnsemble
    config: ASMConfig
    attributes: tuple[str, ...]
    obs_mean: np.ndarray  # (obs_dim,) float32
    obs_std: np.ndarray  # (obs_dim,) float32
    seed: int
    step: int
    metrics: dict[str, Any]
    checkpoint_path: Path | None = None

    @property
    def device(self) -> torch.device:
        return self.model.obs_mean.device

    @property
    def version(self) -> str:
        """16 hex digits of sha256 over config, attributes and weights."""
        digest = hashlib.sha256()
        digest.update(json.dumps(self.config.to_dict(), sort_keys=True).encode())
        digest.update(json.dumps(list(self.attributes)).encode())
        for name, tensor in sorted(self.model.state_dict().items()):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
        return digest.hexdigest()[:16]

    @torch.no_grad()
    def member_outputs(
        self,
        obs: np.ndarray,
        *,
        lengths: np.ndarray | None = None,
        batch_size: int = 512,
        progress: bool = False,
    ) -> np.ndarray:
        """Bounded strengths of every member, (E, N, k), for segments (N, L, d)."""
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 3:
            raise ValueError(f"obs must be (N, L, obs_dim), got {obs.shape}")
        self.model.eval()
        device = self.device
        outputs = []
        starts = range(0, len(obs), batch_size)
        for start in tqdm(
            starts, desc="ASM inference", unit="batch", disable=not progress
        ):
            chunk = torch.from_numpy(obs[start : start + batch_size]).to(
                device
            )  # (b, L, d)
            chunk_lengths = (
                None
                if lengths is None
                else torch.as_tensor(lengths[start : start + batch_size])
            )
            pad = padding_mask_from_lengths(
                chunk_lengths, chunk.shape[1], len(chunk), device
            )
            outputs.append(self.model(chunk, pad).cpu().numpy())  # (E, b, k)
        if not outputs:
            return np.zeros(
                (self.config.n_ensemble, 0, len(self.attributes)), np.float32
            )
        return np.concatenate(outputs, axis=1)  # (E, N, k)

    def predict(
        self,
        obs: np.ndarray,
        *,
        lengths: np.ndarray | None = None,
        batch_size: int = 512,
        progress: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble mean and std of the raw strengths, each (N, k)."""
        members = self.member_outputs(
            obs, lengths=lengths, batch_size=batch_size, progress=progress
        )  # (E, N, k)
        return members.mean(axis=0), members.std(axis=0)

    def pair_probabilities(
        self,
        obs1: np.ndarray,
        obs2: np.ndarray,
        *,
        lengths1: np.ndarray | None = None,
        lengths2: np.ndarray | None = None,
        batch_size: int = 512,
        progress: bool = False,
    ) -> np.ndarray:
        """Each member's P_i[tau1 > tau2] of eq. (1), (E, N, k)."""
        z1 = self.member_outputs(
            obs1, lengths=lengths1, batch_size=batch_size, progress=progress
        )
        z2 = self.member_outputs(
            obs2, lengths=lengths2, batch_size=batch_size, progress=progress
        )
        return 1.0 / (1.0 + np.exp(-(z1 - z2)))  # (E, N, k)

    def accuracy(
        self, pairs: FeedbackPairs, *, batch_size: int = 512
    ) -> dict[str, float | None]:
        """`pair_accuracy` of the ensemble mean on ``pairs``."""
        _check_attributes(pairs, self.attributes)
        z1, _ = self.predict(pairs.obs1, lengths=pairs.lengths1, batch_size=batch_size)
        z2, _ = self.predict(pairs.obs2, lengths=pairs.lengths2, batch_size=batch_size)
        return pair_accuracy(z1, z2, pairs.labels, pairs.mask, self.attributes)


def _check_attributes(pairs: FeedbackPairs, attributes: Sequence[str]) -> None:
    if tuple(pairs.attributes) != tuple(attributes):
        raise ValueError(
            f"pairs are labelled for attributes {pairs.attributes}, "
            f"the model has {tuple(attributes)}"
        )


# ---------------------------------------------------------------- checkpoints


def plot_curves(
    metrics: dict[str, Any], path: str | os.PathLike, *, title: str = ""
) -> bool:
    """Training loss and held-out accuracy per step as a PNG; False without matplotlib."""
    held = metrics.get("held_out", [])
    loss = Panel(
        "loss",
        [
            Series("train", metrics.get("loss", []), "train"),
            Series("held-out", [[h["step"], h["loss"]] for h in held], "points"),
        ],
        ylabel="Bradley-Terry loss",
    )
    accuracy = Panel(
        "held-out accuracy",
        [
            Series(
                name,
                [
                    [h["step"], h["accuracy"][name]]
                    for h in held
                    if h["accuracy"][name] is not None
                ],
                "points",
            )
            for name in (held[0]["accuracy"] if held else ())
        ],
        ylabel="accuracy (Left/Right labels)",
        ylim=(0.4, 1.0),
    )
    return plot_panels([loss, accuracy], path, title=title)


def save_asm(
    asm: TrainedASM,
    path: str | os.PathLike,
    *,
    optimizer: torch.optim.Optimizer | None = None,
    rng: dict[str, Any] | None = None,
    data_sha256: str | None = None,
) -> Path:
    """Write ``asm`` as one checkpoint dict (tmp + rename), plus metrics JSON and curves."""
    path = Path(path)
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model": {k: v.detach().cpu() for k, v in asm.model.state_dict().items()},
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "config": asm.config.to_dict(),
        "step": asm.step,
        "metrics": asm.metrics,
        "obs_mean": torch.as_tensor(asm.obs_mean),
        "obs_std": torch.as_tensor(asm.obs_std),
        "attributes": list(asm.attributes),
        "seed": asm.seed,
        "rng": rng,
        "data_sha256": data_sha256,
    }
    return write_checkpoint(
        path,
        checkpoint,
        ("config", "seed", "step", "attributes", "metrics"),
        also={"version": asm.version},
        plot=lambda png: plot_curves(
            asm.metrics, png, title=f"ASM {path.name} step {asm.step}"
        ),
    )


def _read_checkpoint(path: Path) -> dict[str, Any]:
    return read_checkpoint(
        path, what="ASM", format_name=CHECKPOINT_FORMAT, version=CHECKPOINT_VERSION
    )


def _asm_from_checkpoint(
    checkpoint: dict[str, Any], device: torch.device, path: Path
) -> TrainedASM:
    config = ASMConfig.from_dict(checkpoint["config"])
    model = AttributeStrengthEnsemble(config)
    model.load_state_dict(checkpoint["model"])
    model.to(device).eval()
    return TrainedASM(
        model=model,
        config=config,
        attributes=tuple(checkpoint["attributes"]),
        obs_mean=checkpoint["obs_mean"].numpy().astype(np.float32),
        obs_std=checkpoint["obs_std"].numpy().astype(np.float32),
        seed=int(checkpoint["seed"]),
        step=int(checkpoint["step"]),
        metrics=checkpoint["metrics"],
        checkpoint_path=path,
    )


def load_asm(
    path: str | os.PathLike, *, device: str | torch.device | None = None
) -> TrainedASM:
    """Rebuild a trained ensemble from its checkpoint's stored config and weights."""
    path = Path(path)
    return _asm_from_checkpoint(_read_checkpoint(path), pick_device(device), path)


# ---------------------------------------------------------------- training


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


def _complete_config(config: ASMConfig, obs_dim: int, n_attributes: int) -> ASMConfig:
    for name, value in (("obs_dim", obs_dim), ("n_attributes", n_attributes)):
        stored = getattr(config, name)
        if stored is not None and stored != value:
            raise ValueError(f"ASMConfig.{name} is {stored} but the data has {value}")
    return dataclasses.replace(config, obs_dim=obs_dim, n_attributes=n_attributes)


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
        _check_attributes(held_out, pairs.attributes)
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
    config = _complete_config(config, pairs.obs_dim, len(pairs.attributes))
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
        checkpoint = _read_checkpoint(checkpoint_path)
        if tuple(checkpoint["attributes"]) != attributes:
            raise ValueError(
                f"{checkpoint_path}: trained on {checkpoint['attributes']}, not "
                f"{list(attributes)}; pass resume=False to start again"
            )
        check_resumable(
            checkpoint_path,
            checkpoint,
            config=config,
            seed=seed,
            fingerprint=data_sha256,
            stored_fingerprint=checkpoint.get("data_sha256"),
            data="pairs",
        )
        step, metrics, rng_state = restore(checkpoint, {"model": model}, optimizer)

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

    def save(done: int, rng: dict[str, Any]) -> None:
        if checkpoint_path is not None:
            asm.step = done
            save_asm(
                asm,
                checkpoint_path,
                optimizer=optimizer,
                rng=rng,
                data_sha256=data_sha256,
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
