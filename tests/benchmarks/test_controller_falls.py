"""The controller screen: runs without rewinds, with the settings it is given."""

from __future__ import annotations

import json

import pytest

from benchmarks import controller_falls
from learning.data.behaviours import PLANNER_PRESETS, WalkerCost, cost_weights


def test_the_cost_weights_given_reach_the_controller():
    config = PLANNER_PRESETS["walker"].with_options({"n_samples": "8", "horizon": "8"})
    # A cost that pays for tilting: the walker throws itself over at once.
    over = {name: "0" for name in vars(WalkerCost) if name.startswith("w_")}
    over["w_upright"] = "-1000"
    figures = controller_falls.screen(
        "walker",
        config,
        cost_weights("walker", over),
        trials=2,
        steps=20,
        settle=0,
        seed=0,
        workers=1,
    )
    assert figures["fall_share"] == 1.0 and figures["start_fall_share"] == 0.0
    assert all(step < 10 for step in figures["fell_at"])
    assert figures["speed_error"] is None  # no trial stayed up
    assert figures["cost"]["w_upright"] == -1000.0
    # The same starts with the env's own weights stay up for those steps.
    kept = controller_falls.screen(
        "walker", config, {}, trials=2, steps=10, settle=0, seed=0, workers=1
    )
    assert kept["fell_at"] == [None, None] and kept["speed_error"] is not None


def test_bad_settings_are_named(monkeypatch, capsys):
    for arguments, message in (
        (["--cost", "w_up=3"], "unknown WalkerCost option 'w_up'"),
        (["--planner", "samples=3"], "unknown planner option 'samples'"),
        (["--settle", "300"], "--settle must lie in [0, --steps)"),
        (["--modes", "2", "99"], "--modes must name modes 0-"),
        (["--modes"], "--modes must name modes 0-"),
    ):
        monkeypatch.setattr("sys.argv", ["controller_falls.py", *arguments])
        with pytest.raises(SystemExit):
            controller_falls.main()
        assert message in capsys.readouterr().err


def test_it_prints_one_json_line(monkeypatch, capsys):
    monkeypatch.setattr(
        "sys.argv",
        ["controller_falls.py", "--trials", "1", "--steps", "6", "--settle", "2"]
        + ["--workers", "1", "--planner", "n_samples=4", "horizon=4"],
    )
    controller_falls.main()
    figures = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert figures["trials"] == 1 and figures["planner"]["n_samples"] == 4
    assert len(figures["fell_at"]) == 1
    assert len(figures["at_limit"]) == 6  # the walker's hips, knees and ankles
    assert all(0.0 <= share <= 1.0 for share in figures["at_limit"].values())


def test_trials_run_the_modes_asked_for_in_turn():
    config = PLANNER_PRESETS["walker"].with_options({"n_samples": "4", "horizon": "4"})
    names = [mode.name for mode in controller_falls.env_modes("walker")]
    figures = controller_falls.screen(
        "walker",
        config,
        {},
        trials=3,
        steps=2,
        settle=0,
        seed=0,
        workers=1,
        modes=[26, 2],
    )
    assert figures["modes"] == [names[26], names[2], names[26]]
    default = controller_falls.screen(
        "walker", config, {}, trials=2, steps=2, settle=0, seed=0, workers=1
    )
    assert default["modes"] == names[:2]
