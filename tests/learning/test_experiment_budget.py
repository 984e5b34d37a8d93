"""Baselines trained with AlignDiff's budget (``ExperimentSpec.budget``)."""

import math

import pytest

from learning.evaluation.durations import UNIT_SECONDS, experiment_seconds
from learning.evaluation.experiment import (
    ExperimentSpec,
    learner_config,
    training_differences,
    training_steps,
)
from learning.planning.planner import PlannerSettings

IDM = {"action_source": "inverse_dynamics", "elites": 4}


def test_equal_budget_gives_each_baseline_aligndiffs_training_time():
    spec = ExperimentSpec(
        budget="equal",
        train_steps={"AlignDiff": 12000},
        planner=PlannerSettings(**IDM),
    )
    budget = 12000 * UNIT_SECONDS["AlignDiff_train_step"] + UNIT_SECONDS["idm_training"]
    steps = training_steps(spec, "walker")
    for name in ("GC", "SM", "TDL"):
        # TDL's steps count its reward model's too.
        assert steps[name] == math.ceil(budget / UNIT_SECONDS[f"{name}_train_step"])
        assert steps[name] * UNIT_SECONDS[f"{name}_train_step"] >= budget
    assert learner_config("TDL", spec, "walker").steps == steps["TDL"] - (
        learner_config("TDL", spec, "walker").reward_steps
    )
    # The estimate of the run's duration follows: each baseline about as long.
    stages = experiment_seconds(spec, "walker", dataset_steps=50_000)
    for name in ("GC", "SM", "TDL"):
        assert stages[f"training {name}"] == pytest.approx(budget, rel=0.01)


def test_own_steps_win_and_a_preset_is_never_cut():
    few = ExperimentSpec(budget="equal", train_steps={"AlignDiff": 10, "SM": 7})
    steps = training_steps(few, "walker")
    assert steps["SM"] == 7  # the run's own steps for SM
    preset = training_steps(ExperimentSpec(), "walker")
    # AlignDiff trains 10 steps: less than any preset, which is kept.
    assert steps["GC"] == preset["GC"] and steps["TDL"] == preset["TDL"]
    assert training_steps(ExperimentSpec(budget="steps"), "walker") == preset


def test_the_budget_is_checked_and_decides_what_a_run_trains():
    with pytest.raises(ValueError, match="unknown budget 'time'; valid: steps, equal"):
        ExperimentSpec(budget="time")
    assert training_differences(ExperimentSpec(), ExperimentSpec(budget="equal")) == [
        "budget: 'steps' there, 'equal' here"
    ]
    assert ExperimentSpec.from_dict({"seeds": [0]}).budget == "steps"  # older runs
