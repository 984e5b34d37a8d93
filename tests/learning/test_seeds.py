import pytest

from learning.evaluation.paper import paper_area
from learning.evaluation.seeds import (
    check_screening_seeds,
    evaluation_seeds,
    seed_set,
)


def test_reporting_and_tuning_seeds_are_apart():
    assert evaluation_seeds(3) == [100, 101, 102]
    assert evaluation_seeds(2, "tuning") == [0, 1]
    assert seed_set([100, 101]) == "reporting"
    assert seed_set([0, 99]) == "tuning"
    assert seed_set([0, 100]) == "mixed"
    with pytest.raises(ValueError, match="unknown seed set 'held'"):
        evaluation_seeds(1, "held")
    with pytest.raises(ValueError, match="1-100"):
        evaluation_seeds(0)


def test_screening_refuses_reporting_seeds_unless_final():
    check_screening_seeds([0, 5], final=False)
    check_screening_seeds([100], final=True)
    with pytest.raises(ValueError, match=r"seed\(s\) 100, 104 are reporting seeds"):
        check_screening_seeds([3, 104, 100], final=False)


def test_the_papers_table():
    assert paper_area("walker", "AlignDiff") == (0.621, 0.023)
    assert paper_area("hopper", "TDL", labels="human") == (0.300, 0.024)
    assert paper_area("humanoid", "GC") == (0.252, 0.016)
    assert paper_area("walker", "RBA") is None
    with pytest.raises(ValueError, match="unknown label source"):
        paper_area("walker", "GC", labels="crowd")
