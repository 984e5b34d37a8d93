"""Can the robot do what the planner plans? Planned steps against reachable ones.

Runs a published planner (the shipped demo planner by default, with the
playground's settings) in the playground from ``--starts`` start states at the
page's default targets, and at every decision asks how far the planned next
state is from what one control step can reach:

* ``idm_gap``: the state the inverse dynamics model's action for a planned
  state reaches, against that state (with ``elites`` > 1, each elite's);
* ``oracle_gap``: the nearest the simulator can get to the planned state with
  any action (least squares over the action, from the simulator's own state);

both as the mean |reached - planned| over observation dimensions, in units of
each dimension's standard deviation in the data (the data's own step is about
0.2). When ``oracle_gap`` is about as large as ``idm_gap``, no inverse
dynamics model can follow the plans: the plans are not reachable. With
``--oracle`` the oracle's action is executed instead of the model's, which
tells whether a perfect inverse dynamics model would keep the robot up. Ends
with one JSON line:

    {"runs": [{"start": ..., "first_fall_s": ..., "idm_gap": ...,
               "oracle_gap": ..., "planned_steps": ...}, ...],
     "idm_gap": ..., "oracle_gap": ..., "fell": ..., "seconds": ...}

    .venv/bin/python benchmarks/plan_feasibility.py --first-start 1 --starts 4 --seconds 8

Start seeds 101 and up are the reporting ones, as in ``benchmarks/playground.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")  # the playground renders off-screen

from benchmarks.playground import (  # noqa: E402
    add_run_arguments,
    parse_run_arguments,
    start_run,
)


class OracleDynamics:
    """Wraps the planner's inverse dynamics model: records, per call, how far
    its actions and the best actions the simulator finds land from the
    planned states, and returns one or the other."""

    def __init__(self, model, env_name: str, *, execute_oracle: bool):
        from learning.data.envs import make_env

        self.model = model
        self.sim = make_env(env_name)
        self.execute_oracle = execute_oracle
        self.state = None  # (qpos, qvel) of the robot, set before each act
        self.idm_gaps: list[float] = []
        self.oracle_gaps: list[float] = []

    def __getattr__(self, name):  # the model's other attributes
        return getattr(self.model, name)

    def _reached(self, action):
        self.sim.set_state(*self.state)
        observation, _, _ = self.sim.step(action)
        return observation

    def predict(self, observations, next_observations):
        import numpy as np
        from scipy.optimize import least_squares

        learnt = self.model.predict(observations, next_observations)
        std = self.model.obs_std
        chosen = []
        for planned, action in zip(next_observations, learnt, strict=True):

            def gap(a, planned=planned):
                return (self._reached(a) - planned) / std

            best = least_squares(
                gap,
                action.astype(np.float64),
                bounds=(self.model.action_low, self.model.action_high),
                diff_step=1e-3,
                max_nfev=30,
            )
            self.idm_gaps.append(float(np.abs(gap(action)).mean()))
            self.oracle_gaps.append(float(np.abs(best.fun).mean()))
            chosen.append(best.x if self.execute_oracle else action)
        return np.asarray(chosen, np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(parser, seconds=8.0, first_start=1)
    parser.add_argument(
        "--oracle",
        action="store_true",
        help="execute the simulator's best action instead of the model's",
    )
    args = parse_run_arguments(parser)

    import numpy as np
    import torch
    from tqdm import tqdm

    from learning.planning.playground import PLAYGROUND_PLANNER

    torch.set_num_threads(1)
    started = time.perf_counter()
    options = {
        **PLAYGROUND_PLANNER,
        "action_source": "inverse_dynamics",
        **args.planner,
    }
    runs = []
    first = args.first_start
    for start in tqdm(range(first, first + args.starts), desc="runs"):
        policy, run, _ = start_run(args, options, start)
        oracle = OracleDynamics(
            policy.inverse_dynamics, run.env.name, execute_oracle=args.oracle
        )
        policy.inverse_dynamics = oracle
        fall_test = _fall_test(run.env.name)
        n_steps = int(round(args.seconds / run.env.control_timestep))
        first_fall = None
        for t in range(n_steps):
            oracle.state = run.env.state()
            run.advance(1)
            if run.diverged:
                break
            if first_fall is None and fall_test(run.observation[None])[0]:
                first_fall = round((t + 1) * run.env.control_timestep, 2)
        runs.append(
            {
                "start": start,
                "first_fall_s": first_fall,
                "idm_gap": round(float(np.mean(oracle.idm_gaps)), 3),
                "oracle_gap": round(float(np.mean(oracle.oracle_gaps)), 3),
                "planned_steps": len(oracle.idm_gaps),
            }
        )
    print(
        json.dumps(
            {
                "planner": options,
                "oracle_executed": args.oracle,
                "runs": runs,
                "idm_gap": round(float(np.mean([r["idm_gap"] for r in runs])), 3),
                "oracle_gap": round(float(np.mean([r["oracle_gap"] for r in runs])), 3),
                "fell": sum(r["first_fall_s"] is not None for r in runs),
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
    )


def _fall_test(env: str):
    from learning.data.attributes import FALL_TESTS

    if env not in FALL_TESTS:
        raise SystemExit(f"no fall rule for {env!r}")
    return FALL_TESTS[env]


if __name__ == "__main__":
    main()
