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
    result = data_learnability.measure("tiny", tiny, fit_steps=50, states=4)
    assert result["steps"] == tiny.n_steps
    assert result["replay_error"] < 0.01  # metres / radians after 50 steps
    assert 0.0 <= result["fallen"] <= 1.0
    assert result["action_change"] > 0
    values = result["action_singular_values"]
    assert len(values) == tiny.actions.shape[1] and values == sorted(values)[::-1]
    shifted = dataclasses.replace(tiny, actions=np.roll(tiny.actions, 1, axis=0))
    broken = data_learnability.measure("shifted", shifted, fit_steps=50, states=4)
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
