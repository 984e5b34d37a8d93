"""The fall-onset benchmark: its figures on hand-built trials, and a short run."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from benchmarks import fall_onset
from learning.data.quantities import env_model


def test_the_squat_needs_a_low_torso_and_a_folded_knee():
    model = env_model("walker")
    qpos = np.zeros((3, model.nq))
    knee = model.joint("left_knee").qposadr[0]
    qpos[:2, knee] = np.radians(-140.0)
    qpos[2, knee] = np.radians(-60.0)
    heights = np.array([0.75, 0.95, 0.75])
    assert fall_onset.squat_mask(qpos, heights).tolist() == [True, False, False]


def test_the_steps_before_a_fall_are_summarised():
    steps = 10
    heights = np.ones((2, steps + 1))
    heights[0, 4:8] = 0.78  # squats from state 4, falls at state 8
    heights[0, 8:] = 0.5
    squat = np.zeros_like(heights, bool)
    squat[0, 4:8] = True
    fallen = heights < 0.6
    next_height = heights[:, 1:] + np.array([[0.01], [0.02]])
    end_height = np.full((2, steps), 1.2)
    out = fall_onset.onsets(heights, squat, fallen, next_height, end_height, before=6)
    (fall,) = out["falls"]
    assert fall["trial"] == 0 and fall["fell_at"] == 8
    assert fall["squat"] == pytest.approx(4 / 6, abs=1e-3)  # states 2-7
    assert fall["height_before"] == [1.0, 0.78]  # 6 and 3 steps before
    assert fall["next_gap"] == pytest.approx(0.01)
    # The plans end at 1.2 m while the walker is at 1.0, 0.78 (4x) and 0.5.
    assert fall["end_above"] == pytest.approx(1.2 - 4.62 / 6, abs=1e-3)
    assert out["fell"] == 1 and out["falls_from_squat"] == 1
    # Trial 1, which never falls, follows its plans within 0.02 m.
    assert out["next_gap_upright"] == pytest.approx(0.02)


def test_falls_are_split_by_the_target_asked():
    targets = np.array([[0.1, 0.9], [0.2, 0.5], [0.9, 0.1], [0.5, 0.5]])
    masks = np.array([[1, 1], [1, 0], [1, 1], [0, 1]])
    ended = np.array([True, False, True, False])
    split = fall_onset.by_target(
        ("speed", "stride"), (True, True), targets, masks, ended
    )
    assert split["speed"] == {
        "low": {"trials": 2, "ended_fallen": 1},
        "mid": {"trials": 0, "ended_fallen": 0},
        "high": {"trials": 1, "ended_fallen": 1},
    }
    assert split["stride"]["high"] == {"trials": 1, "ended_fallen": 1}
    assert split["stride"]["mid"] == {"trials": 1, "ended_fallen": 0}
    assert split["stride"]["low"] == {"trials": 1, "ended_fallen": 1}
    unlearnt = fall_onset.by_target(
        ("speed", "stride"), (True, False), targets, masks, ended
    )
    assert set(unlearnt) == {"speed"}


def test_a_short_run_of_the_demo_planner(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["fall_onset.py", "--trials", "1", "--seed", "3"])
    fall_onset.main()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["trials"] == 1 and out["fell"] == len(out["falls"]) <= 1
    assert 0.0 <= out["squat_share"] <= 1.0 and 0.0 < out["data_squat_share"] < 1.0
    assert out["fell"] == 1 or out["next_gap_upright"] >= 0.0
    asked = sum(
        t["trials"] for third in out["by_target"].values() for t in third.values()
    )
    assert asked >= 1  # the one trial asks for at least one attribute


def test_a_reporting_seed_is_refused_without_final(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["fall_onset.py", "--seed", "100"])
    with pytest.raises(SystemExit):
        fall_onset.main()
    assert "100" in capsys.readouterr().err
