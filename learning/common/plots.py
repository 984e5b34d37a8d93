"""Training curves as PNG files: every model's ``x.curves.png`` beside its checkpoint.

A figure is a row of `Panel`s, each holding `Series` of ``[[step, value], ...]``
points. A ``"train"`` series is drawn thin with its running mean (over a
50th of its points) on top, a ``"points"`` series with markers (held-out or
fixed-batch evaluations), a ``"line"`` series as a plain line.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from learning.common.atomic import atomic_path

STYLES = ("train", "points", "line")


@dataclass
class Series:
    label: str
    points: np.ndarray | list  # (n, 2): step, value
    style: str = "line"  # one of STYLES

    def array(self) -> np.ndarray:
        return np.asarray(self.points, dtype=float).reshape(-1, 2)


@dataclass
class Panel:
    title: str
    series: list[Series] = field(default_factory=list)
    ylabel: str = ""
    ylim: tuple[float, float] | None = None
    log_y: bool = False  # when every value is positive


def plot_panels(
    panels: Sequence[Panel], path: str | os.PathLike, *, title: str = ""
) -> bool:
    """Draw ``panels`` (at most 3 a row) into the PNG at ``path`` (written
    atomically). False, with a warning, without matplotlib; False without any
    point to draw."""
    panels = [p for p in panels if any(len(s.array()) for s in p.series)]
    if not panels:
        return False
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        warnings.warn(
            "matplotlib is not installed: no training curves written", stacklevel=2
        )
        return False
    columns = min(len(panels), 3)
    rows = math.ceil(len(panels) / columns)
    fig, axes = plt.subplots(
        rows, columns, figsize=(5.0 * columns, 3.8 * rows), squeeze=False
    )
    for ax, panel in zip(axes.flat, panels, strict=False):
        values = []
        for series in panel.series:
            _draw(ax, series)
            values.append(series.array()[:, 1])
        ax.set(xlabel="step", ylabel=panel.ylabel, title=panel.title)
        if panel.ylim is not None:
            ax.set_ylim(*panel.ylim)
        every = np.concatenate(values)
        if panel.log_y and len(every) and (every > 0).all():
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if len(panel.series) > 1 or panel.series[0].style == "train":
            ax.legend(fontsize=8)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    try:
        with atomic_path(Path(path), suffix=".png") as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)
    return True


def _draw(ax, series: Series) -> None:
    points = series.array()
    if not len(points):
        return
    steps, values = points[:, 0], points[:, 1]
    if series.style == "train":
        ax.plot(steps, values, lw=0.6, alpha=0.4, label=series.label)
        window = max(1, len(points) // 50)
        smooth = np.convolve(values, np.ones(window) / window, mode="valid")
        ax.plot(
            steps[window - 1 :],
            smooth,
            lw=1.5,
            label=f"{series.label} ({window}-point mean)",
        )
    elif series.style == "points":
        ax.plot(steps, values, "o-", ms=3, label=series.label)
    elif series.style == "line":
        ax.plot(steps, values, lw=1.0, label=series.label)
    else:
        raise ValueError(f"unknown series style {series.style!r}; valid: {STYLES}")
