"""Reading the project's torch checkpoints: one check of file, format and version."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch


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
