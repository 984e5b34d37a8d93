"""Tuning seeds and reporting seeds: which evaluation trials may choose settings.

An evaluation seed fixes a run's trials (start states, targets, masks).
Seeds below `REPORTING_FROM` are *tuning* seeds: planner and training settings
are screened on them (`benchmarks/plan_diagnosis.py`, ``evaluate
--reuse-models`` with other planner settings). Seeds from `REPORTING_FROM` up
are *reporting* seeds: headline figures come from them, and nothing may be
chosen by looking at them, so the screening tools refuse them unless told the
run is the final one (``--final``). A run stores its seeds and their set
(``results.json``: ``spec.seeds``, ``seed_set``), and the results page says
which it was.

    evaluation_seeds(3)               # [100, 101, 102]: a reporting run
    evaluation_seeds(3, "tuning")     # [0, 1, 2]
    check_screening_seeds([100], final=False)   # ValueError
"""

from __future__ import annotations

from collections.abc import Iterable

REPORTING_FROM = 100
SEED_SETS = ("reporting", "tuning")


def seed_set(seeds: Iterable[int]) -> str:
    """ "reporting", "tuning" or "mixed" (some of each) for ``seeds``."""
    kinds = {"reporting" if seed >= REPORTING_FROM else "tuning" for seed in seeds}
    if len(kinds) != 1:
        return "mixed" if kinds else "tuning"
    return kinds.pop()


def evaluation_seeds(n: int, kind: str = "reporting") -> list[int]:
    """The first ``n`` seeds of the set ``kind`` ("reporting" or "tuning")."""
    if kind not in SEED_SETS:
        raise ValueError(f"unknown seed set {kind!r}; valid: {', '.join(SEED_SETS)}")
    if not 1 <= n <= REPORTING_FROM:
        raise ValueError(f"the number of seeds must be 1-{REPORTING_FROM}, got {n}")
    first = REPORTING_FROM if kind == "reporting" else 0
    return list(range(first, first + n))


def check_screening_seeds(seeds: Iterable[int], *, final: bool) -> None:
    """ValueError when settings would be screened on reporting seeds and the
    run was not declared final."""
    reporting = sorted(seed for seed in seeds if seed >= REPORTING_FROM)
    if reporting and not final:
        raise ValueError(
            f"seed(s) {', '.join(map(str, reporting))} are reporting seeds "
            f"(>= {REPORTING_FROM}): screen settings on tuning seeds "
            f"(0-{REPORTING_FROM - 1}), or say --final for the one run that "
            "reports them"
        )
