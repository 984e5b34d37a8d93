"""The learnability benchmark's measures on the tiny generated Walker data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from benchmarks import data_learnability
from learning.data.generate import merge_shards


@pytest.fixture(scope="module")
def tiny(tiny_shards, tmp_path_factory):
    return merge_shards(tiny_shards, tmp_path_factory.mktemp("learn") / "tiny.h5")


def test_generated_data_replays_and_a_shifted_action_column_does_not(tiny):
    result = data_learnability.measure("tiny", tiny, fit_steps=50, states=4, trials=1)
    assert result["steps"] == tiny.n_steps
    assert result["replay_error"] < 0.01  # metres / radians after 50 steps
    assert 0.0 <= result["fallen"] <= 1.0
    assert result["action_change"] > 0
    values = result["action_singular_values"]
    assert len(values) == tiny.actions.shape[1] and values == sorted(values)[::-1]
    shifted = dataclasses.replace(tiny, actions=np.roll(tiny.actions, 1, axis=0))
    broken = data_learnability.measure(
        "shifted", shifted, fit_steps=50, states=4, trials=1
    )
    assert broken["replay_error"] > 10 * max(result["replay_error"], 1e-3)


def test_actions_that_are_a_function_of_the_state_are_learnable(tiny):
    weights = np.random.default_rng(0).normal(size=(tiny.observations.shape[1], 6))
    actions = np.tanh(tiny.observations @ weights / 4).astype(np.float32)
    noise = np.random.default_rng(1).uniform(-1, 1, actions.shape).astype(np.float32)
    learnable = data_learnability.unexplained(tiny.observations, actions, 800)
    random = data_learnability.unexplained(tiny.observations, noise, 800)
    assert learnable < 0.5 < random


def test_mpc_settings_parse_and_refuse_garbage():
    assert data_learnability.mpc_setting("0.1") == {"temperature": 0.1}
    assert data_learnability.mpc_setting("0:64:0.2") == {
        "temperature": 0.0,
        "n_samples": 64,
        "noise_std": 0.2,
    }
    for bad in ("fast", "0.1:many", "0:32:0.2:9"):
        with pytest.raises(SystemExit, match="TEMPERATURE"):
            data_learnability.mpc_setting(bad)


def test_each_step_gets_the_mode_its_episode_asked_for(tiny):
    modes = data_learnability.step_modes(tiny)
    assert len(modes) == tiny.n_steps
    for episode, first in zip(
        tiny.metadata["episodes"],
        np.flatnonzero(np.r_[True, np.diff(tiny.episode_ids) != 0]),
        strict=True,
    ):
        assert modes[first] == episode["mode"]
    imported = dataclasses.replace(tiny, metadata={"env": "walker"})
    assert data_learnability.step_modes(imported) is None
    assert data_learnability.closed_loop(imported, fit_steps=10) == {
        "bc_trial_fall_share": None,
        "bc_speed_error": None,
    }


def test_a_clone_of_limp_actions_falls_in_closed_loop(tiny):
    limp = dataclasses.replace(tiny, actions=np.zeros_like(tiny.actions))
    result = data_learnability.closed_loop(limp, fit_steps=200, trials=2)
    assert result["bc_trial_fall_share"] == 1.0  # no torque: the walker folds up
    assert result["bc_speed_error"] >= 0.0


def test_the_teacher_runs_with_the_data_s_stored_settings(tiny):
    generator = tiny.metadata["generator"]
    # Only the effort counts: the controller's cheapest plan is no torque at
    # all, and the walker folds up; with the weights ignored it would walk.
    weights = {name: 0.0 for name in generator["cost_weights"] if name.startswith("w_")}
    limp = {
        **generator,
        "planner": {**generator["planner"], "n_samples": 4, "horizon": 4},
        "cost_weights": {**weights, "w_effort": 1e6},
    }
    data = dataclasses.replace(tiny, metadata={**tiny.metadata, "generator": limp})
    result = data_learnability.teacher_closed_loop(data, trials=2, workers=1)
    assert result["teacher_trial_fall_share"] == 1.0
    assert result["teacher_speed_error"] >= 0.0
    unnamed = dataclasses.replace(
        tiny, metadata={k: v for k, v in tiny.metadata.items() if k != "generator"}
    )
    assert data_learnability.teacher_closed_loop(unnamed, trials=2) == {
        "teacher_trial_fall_share": None,
        "teacher_speed_error": None,
    }
