"""Scoring the human sorting evaluation: accuracy per condition, and t-tests.

An evaluator sorts one video set: each of its three videos gets a rank 0, 1 or
2 (each rank at most once) or None ("cannot tell", any number of times). A
question is correct when every video gets the rank of its true level, None
counting as wrong, as in the paper's sorting-accuracy table.

The table has the paper's layout: blocks by label type (synthetic, human, and
humanness in a block of its own), an environment per row, one column per
algorithm, and an average row per block that is the mean of the environments'
accuracies (the paper's "Average"). Here each environment row is followed by
one row per attribute, and every cell keeps its counts.

The t-tests compare evaluator groups on each evaluator's own accuracy (the share
of their answered questions sorted right), with Welch's test (unequal
variances), as the paper checked its questionnaire for bias.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

RANKS = (0, 1, 2)
ALGORITHM_ORDER = ("GC", "SM", "TDL", "AlignDiff")  # the paper's columns
ENV_ORDER = ("hopper", "walker", "humanoid")  # the paper's rows
BLOCKS = (
    ("synthetic", "Synthetic labels"),
    ("human", "Human labels"),
    ("humanness", "Humanness (human labels)"),
)


def check_ranks(ranks: object, n: int = len(RANKS)) -> list[int | None]:
    """``ranks`` as a list of n values from 0..n-1 or None; ValueError otherwise.

    The message says what is wrong in the evaluator's words.
    """
    if not isinstance(ranks, list | tuple) or len(ranks) != n:
        raise ValueError(f"give exactly {n} answers, one per video")
    allowed = ", ".join(str(r) for r in range(n))
    for value in ranks:
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < n
        ):
            shown = repr(value)[:20]
            raise ValueError(f"{shown} is not an answer; choose {allowed} or None")
    used = [value for value in ranks if value is not None]
    twice = sorted({value for value in used if used.count(value) > 1})
    if twice:
        ranks_text = " and ".join(str(v) for v in twice)
        raise ValueError(
            f"{ranks_text} is given to more than one video; each of {allowed} can "
            "be used once (None as often as you like)"
        )
    return list(ranks)


def is_correct(ranks_by_level: Sequence[int | None]) -> bool:
    """Whether the video of level i got rank i for every i (None is wrong)."""
    return list(ranks_by_level) == list(range(len(ranks_by_level)))


@dataclass
class Count:
    correct: int = 0
    total: int = 0

    @property
    def accuracy(self) -> float | None:
        return self.correct / self.total if self.total else None


def accuracy_counts(items: Iterable[tuple[Hashable, bool]]) -> dict[Hashable, Count]:
    """Correct and total answers per key, from (key, correct) pairs."""
    counts: dict[Hashable, Count] = {}
    for key, correct in items:
        count = counts.setdefault(key, Count())
        count.total += 1
        count.correct += int(bool(correct))
    return counts


def table_block(label_type: str, attribute: str) -> str:
    """The block of the table a question belongs to (humanness has its own)."""
    return "humanness" if attribute == "humanness" else label_type


def _ordered(values: Iterable[str], order: Sequence[str]) -> list[str]:
    values = set(values)
    known = [v for v in order if v in values]
    return known + sorted(values - set(order))


def sorting_table(answers: Iterable[tuple[str, str, str, str, bool]]) -> dict:
    """The sorting-accuracy table from (block, env, attribute, algorithm, correct).

    Returns ``{"algorithms": [...], "blocks": [{"name", "title", "rows",
    "average"}]}``; a row is ``{"env", "attribute"}`` (attribute None for the
    environment's pooled row) with ``cells``, one `Count` or None per
    algorithm; ``average`` holds, per algorithm, the mean of its environments'
    pooled accuracies (None where it has none).
    """
    answers = list(answers)
    algorithms = _ordered({a[3] for a in answers}, ALGORITHM_ORDER)
    detailed = accuracy_counts(((b, e, attr, alg), c) for b, e, attr, alg, c in answers)
    pooled = accuracy_counts(((b, e, alg), c) for b, e, _, alg, c in answers)
    titles = dict(BLOCKS)
    blocks = []
    for block in _ordered({a[0] for a in answers}, [name for name, _ in BLOCKS]):
        envs = _ordered({a[1] for a in answers if a[0] == block}, ENV_ORDER)
        rows = []
        for env in envs:
            rows.append(
                {
                    "env": env,
                    "attribute": None,
                    "cells": [pooled.get((block, env, alg)) for alg in algorithms],
                }
            )
            attributes = sorted({a[2] for a in answers if a[:2] == (block, env)})
            for attribute in attributes:
                rows.append(
                    {
                        "env": env,
                        "attribute": attribute,
                        "cells": [
                            detailed.get((block, env, attribute, alg))
                            for alg in algorithms
                        ],
                    }
                )
        average = []
        for alg in algorithms:
            shares = [
                accuracy
                for env in envs
                if (block, env, alg) in pooled
                and (accuracy := pooled[(block, env, alg)].accuracy) is not None
            ]
            average.append(float(np.mean(shares)) if shares else None)
        blocks.append(
            {
                "name": block,
                "title": titles.get(block, block),
                "rows": rows,
                "average": average,
                "n_envs": len(envs),
            }
        )
    return {"algorithms": algorithms, "blocks": blocks}


@dataclass(frozen=True)
class TTest:
    """Welch's two-sample t-test of group A against group B."""

    t: float | None
    p: float | None
    df: float | None
    n_a: int
    n_b: int
    mean_a: float | None
    mean_b: float | None
    note: str = ""  # why t and p are missing, when they are


def welch_t_test(group_a: Sequence[float], group_b: Sequence[float]) -> TTest:
    """Welch's t-test (scipy's ``ttest_ind(equal_var=False)``), two-sided.

    t and p are None, with a note, when a group has fewer than two values or
    neither group varies (the statistic is then undefined).
    """
    from scipy import stats

    a = np.asarray(group_a, dtype=np.float64)
    b = np.asarray(group_b, dtype=np.float64)
    mean_a = float(a.mean()) if len(a) else None
    mean_b = float(b.mean()) if len(b) else None
    if len(a) < 2 or len(b) < 2:
        return TTest(
            None,
            None,
            None,
            len(a),
            len(b),
            mean_a,
            mean_b,
            "needs at least two evaluators in each group",
        )
    if a.var() == 0 and b.var() == 0:
        return TTest(
            None,
            None,
            None,
            len(a),
            len(b),
            mean_a,
            mean_b,
            "undefined: every evaluator in each group has the same accuracy",
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = stats.ttest_ind(a, b, equal_var=False)
    t, p = float(result.statistic), float(result.pvalue)
    df = float(getattr(result, "df", math.nan))
    return TTest(t, p, df, len(a), len(b), mean_a, mean_b)
