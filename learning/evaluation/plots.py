"""PNG figures of an evaluation run: MAE curves, switching, covering, robustness."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from learning.common.atomic import atomic_path  # noqa: E402

COLOURS = {
    "AlignDiff": "#c0392b",
    "GC": "#2980b9",
    "SM": "#27ae60",
    "TDL": "#8e44ad",
    "dataset": "#555555",
}


def _colour(name: str, index: int) -> str:
    return COLOURS.get(name, f"C{index}")


def _save(figure, path: str | os.PathLike) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(figure)
    return path


def plot_mae_curves(
    thresholds: np.ndarray,
    curves: Mapping[str, Mapping[str, np.ndarray]],
    areas: Mapping[str, Mapping[str, tuple[float, float]]],
    path: str | os.PathLike,
    *,
    title: str = "",
) -> Path:
    """One panel per judge; curves[judge][algorithm] is the share per threshold.

    As the paper draws it: the threshold on a log vertical axis, the share of
    trials below it on the horizontal one; the legend gives area mean ± std.
    """
    judges = list(curves)
    figure, axes = plt.subplots(
        1, len(judges), figsize=(4.6 * len(judges), 3.8), squeeze=False
    )
    for ax, judge in zip(axes[0], judges, strict=True):
        for index, (name, curve) in enumerate(curves[judge].items()):
            mean, std = areas[judge][name]
            ax.plot(
                curve,
                thresholds,
                color=_colour(name, index),
                label=f"{name} ({mean:.3f} ± {std:.3f})",
                linewidth=2,
            )
        ax.set_yscale("log")
        ax.set_ylim(thresholds.min(), thresholds.max())
        ax.set_xlim(0, 1)
        ax.set_xlabel("share of trials below the threshold")
        ax.set_ylabel("MAE threshold")
        ax.set_title(
            f"judged by {'the attribute model' if judge == 'asm' else 'the physics scripts'}"
        )
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if title:
        figure.suptitle(title)
    return _save(figure, path)


def plot_switching(
    runs: Mapping[str, dict],
    path: str | os.PathLike,
    *,
    control_dt: float,
) -> Path:
    """Target and actual strength over one long run per algorithm.

    ``runs[name]`` holds ``attributes``, ``targets`` (T, a), ``actual`` (T, a).
    """
    first = next(iter(runs.values()))
    attributes = first["attributes"]
    figure, axes = plt.subplots(
        len(attributes), 1, figsize=(9, 2.6 * len(attributes)), squeeze=False
    )
    for row, attribute in enumerate(attributes):
        ax = axes[row][0]
        targets = np.asarray(first["targets"])[:, row]
        seconds = np.arange(len(targets)) * control_dt
        ax.plot(seconds, targets, "k--", linewidth=2, label="target")
        for index, (name, run) in enumerate(runs.items()):
            ax.plot(
                seconds,
                np.asarray(run["actual"])[:, row],
                color=_colour(name, index),
                label=name,
                linewidth=1.4,
            )
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"{attribute} strength")
        ax.grid(True, alpha=0.3)
        if row == 0:
            ax.legend(fontsize=8, ncol=len(runs) + 1, loc="upper left")
    axes[-1][0].set_xlabel("seconds")
    figure.suptitle("Switching: targets changed every 200 steps (script judge)")
    return _save(figure, path)


def plot_covering(
    histograms: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    path: str | os.PathLike,
    *,
    attribute: str,
    unit: str,
) -> Path:
    """p(u, v) heat maps side by side, one per algorithm and the dataset."""
    names = list(histograms)
    # Constrained layout keeps the figure's title above the panels' titles.
    figure, axes = plt.subplots(
        1,
        len(names),
        figsize=(3.2 * len(names), 3.4),
        squeeze=False,
        layout="constrained",
    )
    for ax, name in zip(axes[0], names, strict=True):
        p, u_edges, v_edges = histograms[name]
        ax.imshow(
            p,
            origin="lower",
            aspect="auto",
            extent=(v_edges[0], v_edges[-1], u_edges[0], u_edges[-1]),
            cmap="magma",
        )
        ax.set_title(name)
        ax.set_xlabel("target strength v")
    axes[0][0].set_ylabel(f"actual {attribute} u ({unit})")
    figure.suptitle(f"Covering: p(u, v) for {attribute}")
    return _save(figure, path)


def plot_robustness(
    rows: Sequence[dict],
    path: str | os.PathLike,
) -> Path:
    """Area per robustness setting; each row has ``setting``, judge areas."""
    figure, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(rows)), 3.4))
    judges = [key for key in ("asm", "script") if any(key in r for r in rows)]
    width = 0.8 / max(len(judges), 1)
    x = np.arange(len(rows))
    for j, judge in enumerate(judges):
        ax.bar(
            x + j * width,
            [r.get(judge, np.nan) for r in rows],
            width,
            label=f"judged by {judge}",
        )
    ax.set_xticks(x + width * (len(judges) - 1) / 2)
    ax.set_xticklabels([r["setting"] for r in rows], rotation=20, ha="right")
    ax.set_ylabel("MAE area")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8)
    ax.set_title("AlignDiff robustness")
    return _save(figure, path)
