"""Writing and reading the project's torch checkpoints (one check of file,
format and version), the configs they store and the torch generator state
they carry."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import torch

from learning.common.atomic import atomic_path


def pick_device(device: str | torch.device | None = None) -> torch.device:
    """``device`` as a torch.device; None chooses CUDA when available."""
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def curves_path(checkpoint_path: str | os.PathLike) -> Path:
    """Where the loss / accuracy PNG of a checkpoint goes (``x.pt`` -> ``x.curves.png``)."""
    return Path(checkpoint_path).with_suffix(".curves.png")


def metrics_path(checkpoint_path: str | os.PathLike) -> Path:
    """Where config, seed and metrics of a checkpoint go as JSON."""
    return Path(checkpoint_path).with_suffix(".metrics.json")


class StoredConfig:
    """A frozen dataclass config as a checkpoint stores it: a plain dict."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Self:
        """The config of ``values``; ValueError naming the fields it does not
        have and the valid ones."""
        known = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise ValueError(
                f"unknown {cls.__name__} fields {unknown}; valid: {', '.join(known)}"
            )
        return cls(**values)

    def with_sizes(self, **sizes: int) -> Self:
        """This config with the data's sizes filled in (fields that are None
        until training starts); ValueError where a stored size differs."""
        for name, value in sizes.items():
            stored = getattr(self, name)
            if stored is not None and stored != value:
                raise ValueError(
                    f"{type(self).__name__}.{name} is {stored} but the data has {value}"
                )
        return dataclasses.replace(self, **sizes)  # type: ignore[type-var]


def write_checkpoint(
    path: str | os.PathLike,
    checkpoint: Mapping[str, Any],
    summary: Sequence[str],
    *,
    also: Mapping[str, Any] | None = None,
    plot: Callable[[Path], object] | None = None,
) -> Path:
    """Write ``checkpoint`` at ``path`` (whole or not at all), its ``summary``
    entries and ``also`` as JSON at `metrics_path` and, with ``plot``,
    ``plot(curves_path)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.save(dict(checkpoint), tmp)
    values = {**{key: checkpoint[key] for key in summary}, **(also or {})}
    with atomic_path(metrics_path(path)) as tmp:
        tmp.write_text(json.dumps(values, indent=1) + "\n")
    if plot is not None:
        plot(curves_path(path))
    return path


def read_checkpoint(
    path: str | os.PathLike, *, what: str, format_name: str, version: int
) -> dict[str, Any]:
    """The checkpoint dict at ``path`` (tensors only, nothing unpickled).

    FileNotFoundError when there is no file; ValueError when it is not a
    readable ``format_name`` checkpoint or one newer than ``version``.
    ``what`` names the model in the messages ("ASM", "diffuser", ...).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what} checkpoint")
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a bad file
        raise ValueError(f"{path}: not a readable {what} checkpoint: {exc}") from exc
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != format_name:
        raise ValueError(f"{path}: not an {format_name} checkpoint")
    if int(checkpoint.get("format_version", 0)) > version:
        raise ValueError(
            f"{path}: checkpoint format {checkpoint['format_version']} is newer than "
            f"this code ({version})"
        )
    return checkpoint


@contextlib.contextmanager
def forked_torch_rng(device: torch.device) -> Iterator[None]:
    """Torch's global generators forked: what a training run draws (dropout,
    initialisation) leaves the caller's generators be."""
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        yield


def torch_rng_state(device: torch.device) -> dict[str, Any]:
    """Torch's global generator state (and ``device``'s, on CUDA), for a checkpoint."""
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def set_torch_rng_state(state: Mapping[str, Any], device: torch.device) -> None:
    """Restore what `torch_rng_state` stored (a resumed run draws on)."""
    torch.set_rng_state(state["torch"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)
