"""The data-quality benchmark's figures on the tiny generated Walker data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks import data_quality
from learning.data.attributes import walker_fallen_observations
from learning.data.generate import merge_shards


@pytest.fixture(scope="module")
def tiny(tiny_shards, tmp_path_factory):
    return merge_shards(tiny_shards, tmp_path_factory.mktemp("quality") / "tiny.h5")


def test_figures_of_a_generated_dataset(tiny):
    figures = data_quality.quality(tiny)
    fallen = walker_fallen_observations(tiny.observations).mean()
    assert figures["fall_share"] == pytest.approx(fallen, abs=1e-4)
    assert set(figures["coverage"]) == {"speed", "torso_height"}
    assert figures["coverage"]["speed"]["range"] == [0.0, 3.0]
    assert len(figures["coverage"]["speed"]["bins"]) == 6
    # Jerk within episodes only: the jump between two episodes is left out.
    first = tiny.episode_ids == tiny.episode_ids[0]
    within = np.concatenate(
        [np.abs(np.diff(tiny.actions[rows], axis=0)) for rows in (first, ~first)]
    )
    assert figures["jerk"] == pytest.approx(within.mean(), abs=1e-4)
    modes = figures["target_error"]["modes"]
    asked = {e["mode"]["name"] for e in tiny.metadata["episodes"]}
    assert {m["mode"] for m in modes} == asked
    for mode in modes:
        assert {"asked_speed", "speed", "asked_height", "torso_height"} <= set(mode)
    assert figures["rewinds"] >= 0 and figures["rewound_share"] >= 0
    # Steps within 0.05 rad of a stop, by the walker's ranges in degrees.
    for name, column, (low, high) in (
        ("right_hip", 3, (-20, 100)),
        ("right_knee", 4, (-150, 0)),
        ("left_ankle", 8, (-45, 45)),
    ):
        angle = tiny.qpos[:, column]
        stopped = (angle < np.radians(low) + 0.05) | (angle > np.radians(high) - 0.05)
        assert figures["at_limit"][name] == pytest.approx(stopped.mean(), abs=1e-4)
    assert len(figures["at_limit"]) == 6


def test_the_command_measures_a_dataset_file_and_ends_with_json(
    tiny, tmp_path, monkeypatch, capsys
):
    path = tmp_path / "tiny.h5"
    from learning.data.datasets import save_dataset

    save_dataset(path, tiny)
    monkeypatch.setattr(
        "sys.argv",
        ["data_quality.py", "--dataset", str(path), "--reference", str(path)],
    )
    data_quality.main()
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["steps"] == tiny.n_steps
    assert figures["reference_jerk"] == figures["jerk"]
    assert figures["seconds"] is None  # nothing was generated


def test_the_command_generates_with_other_controller_settings(monkeypatch, capsys):
    """``--planner`` changes the controller the data is generated with; Hopper
    has a fall rule, so its fall share is measured."""
    monkeypatch.setattr(
        "sys.argv",
        ["data_quality.py", "--env", "hopper", "--steps", "40", "--episode-steps",
         "20", "--workers", "1", "--no-progress", "--planner", "horizon=8"],
    )  # fmt: skip
    data_quality.main()
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["planner"]["horizon"] == 8 and figures["steps"] == 40
    assert 0.0 <= figures["fall_share"] <= 1.0


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--planner", "horizn=8"], "--planner: unknown planner option 'horizn'"),
        (["--cost", "w_speed"], "--cost takes NAME=VALUE, got 'w_speed'"),
    ],
)
def test_a_wrong_setting_is_named(monkeypatch, capsys, option, message):
    monkeypatch.setattr("sys.argv", ["data_quality.py", "--env", "hopper", *option])
    with pytest.raises(SystemExit):
        data_quality.main()
    assert message in capsys.readouterr().err


def test_cost_options_are_numbers_and_unknown_ones_named():
    from learning.data.behaviours import HumanoidCost, cost_weights

    before = (HumanoidCost.w_speed, HumanoidCost.min_head)
    assert cost_weights("humanoid", {"w_speed": "5"}) == {"w_speed": 5.0}
    assert (HumanoidCost.w_speed, HumanoidCost.min_head) == before
    with pytest.raises(ValueError, match="unknown HumanoidCost option 'w_sped'"):
        cost_weights("humanoid", {"w_sped": "8"})
    with pytest.raises(ValueError, match="min_head='high' is not a number"):
        cost_weights("humanoid", {"w_speed": "3", "min_head": "high"})
    with pytest.raises(ValueError, match="w_speed='nan' is not a finite number"):
        cost_weights("humanoid", {"w_speed": "nan"})


def test_cost_options_need_a_generation(monkeypatch, capsys):
    monkeypatch.setattr(
        "sys.argv",
        ["data_quality.py", "--env", "humanoid", "--dataset", "d.h5"]
        + ["--cost", "w_speed=8"],
    )
    with pytest.raises(SystemExit):
        data_quality.main()
    assert "--dataset generates nothing" in capsys.readouterr().err


def test_the_teachers_falls_count_rewound_and_recorded_ones(tiny, monkeypatch):
    """Two rewinds in the metadata and, by a fall rule that calls steps 3-4 and
    the first step of the second episode fallen, two recorded onsets: four
    falls over the steps simulated."""
    import dataclasses

    first = int((tiny.episode_ids == tiny.episode_ids[0]).sum())
    fallen = np.zeros(tiny.n_steps, bool)
    fallen[[3, 4, first]] = True
    monkeypatch.setitem(data_quality.FALL_TESTS, "walker", lambda obs: fallen)
    episodes = [
        dict(e, rewinds=0, simulated_steps=e["steps"])
        for e in tiny.metadata["episodes"]
    ]
    episodes[0]["rewinds"] = 2
    episodes[0]["simulated_steps"] += 50
    simulated = tiny.n_steps + 50
    data = dataclasses.replace(tiny, metadata={**tiny.metadata, "episodes": episodes})
    figures = data_quality.quality(data)
    assert data_quality.fall_onsets(data, fallen) == 2
    rate = 4 / simulated
    assert figures["teacher_falls_per_1000"] == pytest.approx(1000 * rate, abs=1e-3)
    assert figures["trial_steps"] == 192
    assert figures["imitator_trial_fall_share"] == pytest.approx(
        1 - np.exp(-192 * rate), abs=1e-4
    )
