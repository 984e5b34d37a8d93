"""The paper's MAE areas (Table 1 of the AlignDiff paper), to put beside ours.

Their units are the authors' (`learning.evaluation.trials.mae_area_authors`),
judged by their attribute model: mean ± std over their seeds. "synthetic": labels
from scripts, as this project's evaluate runs without an attribute model;
"human": labels from their crowd.

    paper_area("walker", "AlignDiff")           # (0.621, 0.023)
    paper_area("hopper", "TDL", labels="human")  # (0.300, 0.024)
"""

from __future__ import annotations

# Table 1 as the paper lays it out: a row per robot, (mean, std) per column.
PAPER_COLUMNS = ("GC", "SM", "TDL", "AlignDiff")
_TABLE = {
    "synthetic": {
        "hopper": ((0.285, 0.009), (0.573, 0.008), (0.408, 0.030), (0.628, 0.026)),
        "walker": ((0.319, 0.005), (0.333, 0.007), (0.445, 0.012), (0.621, 0.023)),
        "humanoid": ((0.252, 0.016), (0.258, 0.030), (0.258, 0.004), (0.327, 0.016)),
    },
    "human": {
        "hopper": ((0.305, 0.013), (0.387, 0.031), (0.300, 0.024), (0.485, 0.013)),
        "walker": ((0.322, 0.011), (0.341, 0.009), (0.435, 0.005), (0.597, 0.018)),
        "humanoid": ((0.262, 0.026), (0.272, 0.029), (0.262, 0.027), (0.313, 0.015)),
    },
}
# labels -> robot -> algorithm -> (mean, std)
PAPER_AREAS: dict[str, dict[str, dict[str, tuple[float, float]]]] = {
    labels: {
        env: dict(zip(PAPER_COLUMNS, cells, strict=True)) for env, cells in rows.items()
    }
    for labels, rows in _TABLE.items()
}


def paper_area(
    env: str, algorithm: str, *, labels: str = "synthetic"
) -> tuple[float, float] | None:
    """The paper's (mean, std) for ``algorithm`` on ``env``; None where the
    paper has no such cell (another robot or algorithm)."""
    if labels not in PAPER_AREAS:
        raise ValueError(
            f"unknown label source {labels!r}; valid: {', '.join(PAPER_AREAS)}"
        )
    return PAPER_AREAS[labels].get(env, {}).get(algorithm)
