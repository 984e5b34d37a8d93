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

    asm = load_asm("runs/asm.pt")               # trained by learning.models.train_asm
    strength, spread = asm.predict(segments)   # (N, k) each

Checkpoints are one dict ``{model, optimizer, config, step, metrics, obs_mean,
obs_std, attributes, seed, rng, data_sha256}`` written atomically; a model is
rebuilt from the stored config. Beside a checkpoint ``x.pt`` lie
``x.metrics.json`` (config, seed, metrics) and ``x.curves.png`` (training loss
and held-out accuracy per step).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
        check_attributes(pairs, self.attributes)
        z1, _ = self.predict(pairs.obs1, lengths=pairs.lengths1, batch_size=batch_size)
        z2, _ = self.predict(pairs.obs2, lengths=pairs.lengths2, batch_size=batch_size)
        return pair_accuracy(z1, z2, pairs.labels, pairs.mask, self.attributes)


def check_attributes(pairs: FeedbackPairs, attributes: Sequence[str]) -> None:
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


def read_asm_checkpoint(path: Path) -> dict[str, Any]:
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
    return _asm_from_checkpoint(read_asm_checkpoint(path), pick_device(device), path)
