"""The inverse dynamics benchmark on a tiny Walker dataset made with action noise."""

from __future__ import annotations

import pytest

from benchmarks import inverse_dynamics
from learning.data.generate import generate_dataset


def test_the_executed_actions_replay_the_step_and_both_models_are_measured(tmp_path):
    data = generate_dataset(
        "walker", total_steps=60, episode_steps=20, out_path=tmp_path / "n.h5",
        action_noise=0.3, progress=False,
    )  # fmt: skip
    result = inverse_dynamics.measure(data, steps=50, checks=100, held_out=0.3)
    assert result["action_noise"] == 0.3 and result["checks"] == 17
    reference = result["reference"]
    assert reference["executed"] < 1e-4 < reference["recorded"]
    assert set(result["models"]) == {"recorded", "executed"}
    for model in result["models"].values():
        assert model["next_state_error"] > reference["executed"]
        assert model["held_out_mse"] > 0

    imported = type(data)(**{**vars(data), "metadata": {"env": "walker"}})
    with pytest.raises(ValueError, match="executed actions are unknown"):
        inverse_dynamics.measure(imported, steps=50, checks=10)
