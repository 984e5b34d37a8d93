"""The playground benchmark on the shipped demo planner, a few steps."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import pytest

from benchmarks import playground
from learning.planning import playground as live


def _args(monkeypatch, *argv) -> argparse.Namespace:
    monkeypatch.setattr(sys, "argv", ["playground.py", *argv])
    parser = argparse.ArgumentParser()
    playground.add_run_arguments(parser, seconds=1.0, first_start=101)
    return playground.parse_run_arguments(parser)


def test_more_attributes_are_asked_from_the_start(monkeypatch):
    args = _args(monkeypatch, "--value", "0.6", "--also", "torso_height=0.2")
    _, run, asked = playground.start_run(args, {}, 1)
    names = list(run.attributes)
    assert names[asked] == "speed"
    shown = {n for n, m in zip(names, run.mask, strict=True) if m > 0}
    assert shown == {"speed", "stride", "torso_height"}  # the page's two and one
    assert run.target[asked] == pytest.approx(0.6)
    assert run.target[names.index("torso_height")] == pytest.approx(0.2)
    unknown = _args(monkeypatch, "--also", "height=0.5")
    with pytest.raises(ValueError, match="unknown attributes .'height'."):
        playground.start_run(unknown, {}, 1)


def test_a_switch_moves_only_the_first_attribute(monkeypatch, capsys):
    monkeypatch.setattr(
        sys,
        "argv",
        ["playground.py", "--first-start", "1", "--starts", "1", "--seconds", "0.2"]
        + ["--switch-to", "0.9", "--settle", "0.2", "--also", "stride=0.2"],
    )
    switched = []
    steady = live.steady_run

    def recording(run, target, mask, seconds):
        switched.append((np.asarray(target).copy(), np.asarray(mask).copy()))
        return steady(run, target, mask, seconds)

    monkeypatch.setattr(live, "steady_run", recording)
    playground.main()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["also"] == {"stride": 0.2} and len(out["runs"]) == 1
    (before, mask), (after, same_mask) = switched
    assert (mask == same_mask).all()
    changed = np.flatnonzero(before != after)
    assert len(changed) == 1 and after[changed[0]] == pytest.approx(0.9)


@pytest.mark.parametrize(
    "also, says",
    [
        ("torso_height=tall", "not a number"),
        ("torso_height=1.5", "must lie in [0, 1]"),
    ],
)
def test_bad_extra_targets_are_named(monkeypatch, capsys, also, says):
    with pytest.raises(SystemExit):
        _args(monkeypatch, "--also", also)
    assert says in capsys.readouterr().err


def test_the_page_starts_with_walkers_speed_and_stride():
    names = ("speed", "torso_height", "stride", "leg_preference", "humanness")
    target, asked = live.default_preference("walker", names, [True] * 4 + [False])
    assert asked == ["speed", "stride"]
    assert target == {
        "speed": 0.5,
        "torso_height": 0.5,
        "stride": 0.8,
        "leg_preference": 0.5,
        "humanness": 0.5,
    }
    # Without stride's labels speed is asked alone; another robot asks its first.
    assert live.default_preference("walker", names, [True, True, False, True, False])[
        1
    ] == ["speed"]
    assert live.default_preference(
        "hopper", ("speed", "jump_height"), [False, True]
    ) == (
        {"speed": 0.5, "jump_height": 0.5},
        ["jump_height"],
    )


def test_the_benchmark_starts_at_the_pages_defaults(monkeypatch):
    _, run, asked = playground.start_run(_args(monkeypatch), {}, 1)
    names = list(run.attributes)
    on = [n for n, m in zip(names, run.mask, strict=True) if m > 0]
    assert on == ["speed", "stride"] and names[asked] == "speed"
    assert run.target[names.index("stride")] == pytest.approx(0.8)
    _, alone, _ = playground.start_run(_args(monkeypatch, "--alone"), {}, 1)
    assert [n for n, m in zip(names, alone.mask, strict=True) if m > 0] == ["speed"]


def test_the_playground_tries_plans_in_the_simulator_where_it_can():
    """The physics check goes over the evaluated settings only where the
    planner acts by inverse dynamics on a robot the check simulates."""
    from learning.planning.planner import PlannerSettings

    idm = {"action_source": "inverse_dynamics", "elites": 4}
    options = live.playground_planner(idm, "walker")
    assert options == {
        **live.PLAYGROUND_PLANNER,
        "physics_check": live.PLAYGROUND_PHYSICS_CHECK,
    }
    PlannerSettings.from_dict({**idm, **options})  # a valid setting
    assert live.playground_planner({"action_source": "plan"}, "walker") == dict(
        live.PLAYGROUND_PLANNER
    )
    assert "physics_check" not in live.playground_planner(idm, "hopper")
    assert "physics_check" not in live.playground_planner({}, "walker")
    # A planner evaluated with its own check keeps it.
    assert "physics_check" not in live.playground_planner(
        {**idm, "physics_check": 8}, "walker"
    )


def test_the_benchmark_runs_the_playgrounds_settings(monkeypatch, capsys):
    monkeypatch.setattr(
        sys,
        "argv",
        ["playground.py", "--first-start", "1", "--starts", "1", "--seconds", "0.1"],
    )
    playground.main()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["planner"]["physics_check"] == live.PLAYGROUND_PHYSICS_CHECK
    assert out["runs"][0]["decisions_per_second"] > 0
