"""``NAME=VALUE`` settings from a command line."""

import pytest

from learning.common.options import read_assignments, read_value, split_assignments


def test_assignments_split_at_the_first_equals_sign():
    assert split_assignments(["w_speed=8", " sampler=dpm ", "a=b=c"], "--cost") == {
        "w_speed": "8",
        "sampler": "dpm",
        "a": "b=c",
    }
    # A later item of the same name wins, as on a command line.
    assert split_assignments(["n=1", "n=2"], "--planner") == {"n": "2"}


@pytest.mark.parametrize("item", ["w_speed", "=8", "w_speed=", ""])
def test_an_item_without_name_or_value_is_refused_naming_the_option(item):
    with pytest.raises(ValueError, match=rf"--cost takes NAME=VALUE, got '{item}'"):
        split_assignments(["horizon=8", item], "--cost")


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("3", 3),
        ("-2", -2),
        ("0.5", 0.5),
        ("1e-3", 1e-3),
        ("true", True),
        ("False", False),
        ("dpm", "dpm"),
        ("none", "none"),
    ],
)
def test_values_are_read_as_numbers_and_booleans_before_text(text, value):
    read = read_value(text)
    assert read == value and type(read) is type(value)


def test_assignments_are_read_with_their_values():
    assert read_assignments(["steps=3", "warm_start=false", "sampler=dpm"], "x") == {
        "steps": 3,
        "warm_start": False,
        "sampler": "dpm",
    }
