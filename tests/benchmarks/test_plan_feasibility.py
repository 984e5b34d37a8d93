"""The plan-feasibility benchmark on the shipped demo planner, a few steps."""

from __future__ import annotations

import json
import sys

from benchmarks import plan_feasibility


def test_gaps_to_the_planned_states_are_measured(monkeypatch, capsys):
    monkeypatch.setattr(
        sys, "argv", ["plan_feasibility.py", "--starts", "1", "--seconds", "0.25"]
    )
    plan_feasibility.main()
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    (run,) = out["runs"]
    # 10 control steps, an action for each of the 4 elites' next states.
    assert run["planned_steps"] == 10 * 4
    # The search starts from the model's action: it gets at least as near.
    assert 0.0 < run["oracle_gap"] <= run["idm_gap"] * 1.05
    assert out["oracle_executed"] is False and out["fell"] in (0, 1)
