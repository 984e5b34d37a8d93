"""Where the planner's falls begin: the posture and the plans before each fall.

Runs the AlignDiff planner on the evaluation's matching trials of one seed
(the same starts and preferences as ``manage.py evaluate``'s, drawn as
`learning.evaluation.trials.matching_trials` draws them) and records, at
every step, the chosen plan: its planned next state and its last one. For
every trial that goes under the fall rule (``FALL_TESTS``) it looks at the
``--before`` steps before the fall:

* ``squat``: the share of those steps in a deep squat, the torso under
  0.8 m with a knee folded past 120 degrees (the knees' stop is 150), a
  posture the walker holds without being fallen by the rule;
* ``height_before``: the torso height that many steps and half as many
  before the fall;
* ``next_gap``: the mean |planned next torso height - reached| over those
  steps but the last 10, beside the same over every step of the trials
  that never fall (``next_gap_upright``): how closely one step follows its
  plan;
* ``end_above``: the mean of the chosen plan's last planned torso height
  minus the reached one over those steps: how far above where the walker
  is its plans mean to be by their end.

Beside them: the share of all trial steps in the squat, and of the dataset's
steps (``squat_share``, ``data_squat_share``), and ``falls_from_squat``, the
falls with at least half their ``--before`` steps in it; ``by_target``: per
learnt attribute, the trials that ask for it with a target under 1/3, from
1/3 to 2/3 and over 2/3, and how many of each ended fallen (as the
results table counts a fall). Ends with one JSON line.

    .venv/bin/python benchmarks/fall_onset.py --run DIR --dataset FILE --seed 2
    .venv/bin/python benchmarks/fall_onset.py --trials 4 --seed 1  # the demo planner

Without ``--run`` it runs the shipped demo planner from its start episodes.
Seeds 100 and up are reporting seeds (`learning.evaluation.seeds`): only
with ``--final``. Walker only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

from learning.common.options import read_assignments  # noqa: E402
from learning.data.attributes import (  # noqa: E402
    FALL_TESTS,
    WALKER_OBS_HEIGHT,
)
from learning.data.quantities import env_model  # noqa: E402
from learning.evaluation.seeds import check_screening_seeds  # noqa: E402
from learning.evaluation.trials import (  # noqa: E402
    DEFAULT_TRIAL_STEPS,
    initial_states,
    rollout,
)

SQUAT_HEIGHT = 0.8  # m: torso under this ...
SQUAT_KNEE = np.radians(-120.0)  # ... with a knee folded past this
TAIL = 10  # steps right before a fall left out of next_gap: the fall itself


class PlanRecorder:
    """Wraps an `AlignDiffPlanner`: after every action, the chosen plans'
    planned torso height for the state the action leads to, and their last."""

    def __init__(self, planner):
        self.planner, self.name = planner, planner.name
        self.next_height: list[np.ndarray] = []
        self.end_height: list[np.ndarray] = []

    def reset(self, n_trials: int) -> None:
        self.planner.reset(n_trials)

    def act(self, observations, target, mask):
        actions = self.planner.act(observations, target, mask)
        plans = self.planner.last_plans()
        heights = plans.observations[..., WALKER_OBS_HEIGHT]  # (B, H)
        # Index 0 is the state the plan started from; after k of its
        # actions the robot should be at index k.
        index = np.minimum(plans.executed, heights.shape[1] - 1)
        self.next_height.append(heights[np.arange(len(heights)), index])
        self.end_height.append(heights[:, -1])
        return actions


def squat_mask(qpos: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(...,) bool: Walker states in the deep squat (see the module docstring)."""
    model = env_model("walker")
    knees = [model.joint(name).qposadr[0] for name in ("right_knee", "left_knee")]
    folded = qpos[..., knees].min(axis=-1) < SQUAT_KNEE
    return (heights < SQUAT_HEIGHT) & folded


def onsets(
    heights: np.ndarray,
    squat: np.ndarray,
    fallen: np.ndarray,
    next_height: np.ndarray,
    end_height: np.ndarray,
    before: int,
) -> dict:
    """The figures of the module docstring from (B, T+1) reached heights,
    squat and fallen flags and (B, T) planned next and last heights (step t's
    plan, for the state at t + 1)."""
    fell = fallen.any(axis=1)
    gap = np.abs(next_height - heights[:, 1:])  # (B, T)
    falls = []
    for trial in np.flatnonzero(fell):
        at = int(fallen[trial].argmax())
        first = max(at - before, 0)
        if at == 0:
            falls.append({"trial": int(trial), "fell_at": 0})
            continue
        window = slice(first, at)  # states first .. at-1
        steps = slice(first, max(at - TAIL, first + 1))  # plans leading to them
        falls.append(
            {
                "trial": int(trial),
                "fell_at": at,
                "squat": round(float(squat[trial, window].mean()), 3),
                "height_before": [
                    round(float(heights[trial, max(at - k, 0)]), 3)
                    for k in (before, before // 2)
                ],
                "next_gap": round(float(gap[trial, steps].mean()), 4),
                "end_above": round(
                    float(
                        (
                            end_height[trial, first:at]
                            - heights[trial, first + 1 : at + 1]
                        ).mean()
                    ),
                    3,
                ),
            }
        )
    upright = gap[~fell]
    return {
        "falls": falls,
        "fell": int(fell.sum()),
        "falls_from_squat": sum(f.get("squat", 0.0) >= 0.5 for f in falls),
        "next_gap_upright": round(float(upright.mean()), 4) if upright.size else None,
    }


def by_target(
    names, labelled, targets: np.ndarray, masks: np.ndarray, ended: np.ndarray
) -> dict:
    """Per learnt attribute and target third: {"trials": n, "ended_fallen": m}
    over the trials that ask for it (``targets``, ``masks`` (B, k), ``ended``
    (B,) bool)."""
    thirds = {"low": (0.0, 1 / 3), "mid": (1 / 3, 2 / 3), "high": (2 / 3, 1.01)}
    split = {}
    for column, (name, known) in enumerate(zip(names, labelled, strict=True)):
        if not known:
            continue
        asked = masks[:, column] > 0
        split[name] = {}
        for third, (low, high) in thirds.items():
            rows = asked & (targets[:, column] >= low) & (targets[:, column] < high)
            split[name][third] = {
                "trials": int(rows.sum()),
                "ended_fallen": int(ended[rows].sum()),
            }
    return split


def load(args):
    """(planner, dataset, planning data) of ``--run`` or the shipped bundle."""
    from learning.models.policy import PlanningData

    if args.run is None:
        from learning.evaluation.experiment import load_planner_bundle

        planner, data, labels = load_planner_bundle(args.bundle, args.planner)
        return planner, data, PlanningData.from_labels(data, labels)
    from learning.evaluation.experiment import (
        inverse_dynamics_for,
        load_run_inputs,
        model_checkpoint,
    )
    from learning.models.diffusion import load_diffuser
    from learning.planning.planner import (
        PLANNER_PRESETS,
        AlignDiffPlanner,
        PlannerSettings,
    )

    data, planning, scorer = load_run_inputs(args.dataset, args.run)
    settings = PlannerSettings(**{**PLANNER_PRESETS["idm"], **args.planner})
    idm = None
    if settings.action_source == "inverse_dynamics":
        idm = inverse_dynamics_for(planning, args.run, seed=0, progress=True)
    trained = load_diffuser(model_checkpoint(args.run, "AlignDiff"))
    return (
        AlignDiffPlanner(trained, scorer, settings, inverse_dynamics=idm),
        data,
        planning,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", help="an evaluation run folder (with --dataset)")
    parser.add_argument("--dataset", help="the run's dataset")
    parser.add_argument("--bundle", default=str(ROOT / "annotation/demo_files/planner"))
    parser.add_argument("--seed", type=int, default=0, help="a tuning seed, 0-99")
    parser.add_argument("--final", action="store_true", help="allow a reporting seed")
    parser.add_argument("--trials", type=int, default=32)
    parser.add_argument("--before", type=int, default=40, help="steps looked at")
    parser.add_argument(
        "--planner",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="planner settings over the README's (the run) or the bundle's",
    )
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if (args.run is None) != (args.dataset is None):
        parser.error("--run and --dataset go together")
    if args.trials < 1 or args.before < 2:
        parser.error("--trials must be >= 1 and --before >= 2")
    try:
        check_screening_seeds([args.seed], final=args.final)
        args.planner = read_assignments(args.planner, "--planner")
    except ValueError as error:
        parser.error(str(error))
    torch.set_num_threads(args.threads)
    started = time.perf_counter()
    planner, data, planning = load(args)
    if planning.env != "walker":
        raise SystemExit(f"the squat and the knees are Walker's, not {planning.env}'s")
    rng = np.random.default_rng(args.seed)  # as matching_trials draws them
    qpos0, qvel0 = initial_states(data, rng, args.trials)
    targets, masks = planning.random_preferences(rng, args.trials)
    steps = DEFAULT_TRIAL_STEPS["walker"]
    recorder = PlanRecorder(planner)
    runs = rollout(
        recorder,
        "walker",
        qpos0,
        qvel0,
        np.repeat(targets[:, None], steps, axis=1),
        np.repeat(masks[:, None], steps, axis=1),
        progress=True,
        desc="AlignDiff trials",
    )
    heights = runs.observations[..., WALKER_OBS_HEIGHT]  # (B, T+1)
    squat = squat_mask(runs.qpos, heights)
    fallen = FALL_TESTS["walker"](runs.observations)  # (B, T+1)
    result = onsets(
        heights,
        squat,
        fallen,
        np.stack(recorder.next_height, axis=1),
        np.stack(recorder.end_height, axis=1),
        args.before,
    )
    data_heights = data.observations[:, WALKER_OBS_HEIGHT]
    result["by_target"] = by_target(
        planning.attributes, planning.labelled, targets, masks, fallen[:, -1]
    )
    result.update(
        seed=args.seed,
        trials=args.trials,
        squat_share=round(float(squat.mean()), 4),
        data_squat_share=round(float(squat_mask(data.qpos, data_heights).mean()), 4),
        seconds=round(time.perf_counter() - started, 1),
    )
    for fall in result["falls"]:
        print(fall, flush=True)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
