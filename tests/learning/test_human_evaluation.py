"""Scoring the sorting evaluation, against values worked out by hand."""

from __future__ import annotations

import math

import pytest
from scipy import stats

from learning.evaluation.human import (
    accuracy_counts,
    check_ranks,
    is_correct,
    sorting_table,
    table_block,
    welch_t_test,
)


def test_answers_follow_the_once_each_rule():
    assert check_ranks([2, None, 0]) == [2, None, 0]
    assert check_ranks([None, None, None]) == [None, None, None]
    with pytest.raises(ValueError, match="1 is given to more than one video"):
        check_ranks([1, 1, 0])
    with pytest.raises(ValueError, match="3 is not an answer"):
        check_ranks([0, 1, 3])
    with pytest.raises(ValueError, match="'2' is not an answer"):
        check_ranks([0, 1, "2"])
    with pytest.raises(ValueError, match="True is not an answer"):
        check_ranks([True, 0, 2])
    with pytest.raises(ValueError, match="exactly 3 answers"):
        check_ranks([0, 1])
    with pytest.raises(ValueError, match="exactly 3 answers"):
        check_ranks({"a": 0})


def test_a_question_is_correct_only_when_every_video_is_placed_right():
    assert is_correct([0, 1, 2])
    assert not is_correct([0, 2, 1])
    assert not is_correct([0, 1, None])  # None counts as wrong
    assert not is_correct([None, None, None])


def test_accuracy_counts_and_the_table_layout_by_hand():
    answers = [
        # block, env, attribute, algorithm, correct
        ("synthetic", "walker", "speed", "AlignDiff", True),
        ("synthetic", "walker", "speed", "AlignDiff", True),
        ("synthetic", "walker", "speed", "AlignDiff", False),
        ("synthetic", "walker", "stride", "AlignDiff", True),
        ("synthetic", "walker", "speed", "GC", False),
        ("synthetic", "hopper", "speed", "AlignDiff", False),
        ("synthetic", "hopper", "jump_height", "GC", True),
        ("humanness", "walker", "humanness", "AlignDiff", True),
    ]
    counts = accuracy_counts(((a[2], a[3]), a[4]) for a in answers)
    assert (
        counts["speed", "AlignDiff"].correct,
        counts["speed", "AlignDiff"].total,
    ) == (
        2,
        4,
    )
    assert counts["speed", "GC"].accuracy == 0.0

    table = sorting_table(answers)
    assert table["algorithms"] == ["GC", "AlignDiff"]  # the paper's column order
    assert [b["name"] for b in table["blocks"]] == ["synthetic", "humanness"]
    synthetic = table["blocks"][0]
    rows = [(r["env"], r["attribute"]) for r in synthetic["rows"]]
    assert rows == [
        ("hopper", None),
        ("hopper", "jump_height"),
        ("hopper", "speed"),
        ("walker", None),
        ("walker", "speed"),
        ("walker", "stride"),
    ]
    walker = synthetic["rows"][3]["cells"]
    assert (walker[0].correct, walker[0].total) == (0, 1)  # GC
    assert (walker[1].correct, walker[1].total) == (3, 4)  # AlignDiff: 3 of 4
    hopper_speed = synthetic["rows"][2]["cells"]
    assert hopper_speed[0] is None  # GC made no Hopper speed set
    # Average: the mean of the environments' accuracies, as the paper's table.
    # AlignDiff: Walker 3/4, Hopper 0/1 -> (0.75 + 0) / 2; GC: Walker 0, Hopper 1.
    assert synthetic["average"] == [pytest.approx(0.5), pytest.approx(0.375)]
    humanness = table["blocks"][1]
    assert humanness["average"] == [None, 1.0]
    assert table_block("human", "humanness") == "humanness"
    assert table_block("human", "speed") == "human"


def test_welch_t_test_against_hand_computation():
    # a: mean 2, s^2 = 1; b: mean 5, s^2 = 20/3.
    # se^2 = 1/3 + (20/3)/4 = 2, t = (2 - 5) / sqrt(2);
    # df = se^4 / ((1/3)^2 / 2 + (5/3)^2 / 3) = 4 / (1/18 + 25/27) = 216/53.
    result = welch_t_test([1, 2, 3], [2, 4, 6, 8])
    assert result.t == pytest.approx(-3 / math.sqrt(2), rel=1e-12)
    assert result.df == pytest.approx(216 / 53, rel=1e-12)
    expected_p = 2 * stats.t.sf(3 / math.sqrt(2), 216 / 53)
    assert result.p == pytest.approx(expected_p, rel=1e-9)
    assert (result.n_a, result.n_b, result.mean_a, result.mean_b) == (3, 4, 2.0, 5.0)


def test_welch_t_test_matches_scipy_and_a_textbook_example():
    # Wikipedia, "Welch's t-test", example 1: t = -2.46, df = 25.0, p = 0.021.
    a1 = [27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1]
    a1 += [21.9, 22.6, 23.1, 19.6, 19.0, 21.7, 21.4]
    a2 = [27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0]
    a2 += [24.8, 20.2, 21.9, 22.1, 22.9, 20.5, 24.4]
    result = welch_t_test(a1, a2)
    assert result.t == pytest.approx(-2.46, abs=0.005)
    assert result.df == pytest.approx(25.0, abs=0.05)
    assert result.p == pytest.approx(0.021, abs=0.0005)
    reference = stats.ttest_ind(a1, a2, equal_var=False)
    assert result.t == pytest.approx(float(reference.statistic), rel=1e-12)
    assert result.p == pytest.approx(float(reference.pvalue), rel=1e-12)
    # Welch's is not Student's test: with unequal sizes and variances they differ.
    student = stats.ttest_ind([1, 2, 3], [2, 4, 6, 8], equal_var=True)
    assert welch_t_test([1, 2, 3], [2, 4, 6, 8]).p != pytest.approx(
        float(student.pvalue), rel=1e-3
    )


def test_an_undefined_t_test_says_why():
    small = welch_t_test([0.5], [0.2, 0.4])
    assert small.t is None and small.p is None and "at least two" in small.note
    flat = welch_t_test([1.0, 1.0], [0.5, 0.5])
    assert flat.t is None and "same accuracy" in flat.note
