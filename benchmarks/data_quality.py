"""How good is a generated behaviour dataset? Falls, coverage, jerk, targets.

    .venv/bin/python benchmarks/data_quality.py --env walker --steps 50000
    .venv/bin/python benchmarks/data_quality.py --dataset var/datasets/walker.h5
    .venv/bin/python benchmarks/data_quality.py --env hopper --planner horizon=40
    .venv/bin/python benchmarks/data_quality.py --env humanoid --steps 2000 \
        --cost w_speed=8 min_head=1.0

Generates a dataset (into a temporary directory unless --out is given; an
--out that holds finished shards resumes them) or measures an existing one,
and ends with one JSON line:

* ``fall_share``: share of steps fallen by the robot's rule
  (``learning.data.attributes.FALL_TESTS``; Walker and Hopper: torso below
  0.6 m or tilted past 60 degrees; Humanoid: head below 0.8 m or torso tilted
  past 60 degrees); null for a robot without one.
* ``coverage``: per attribute of ``learning.data.coverage.COVERAGE_TARGETS``, the
  share of 100-step segments in each of 6 equal bins over its range (Walker:
  speed 0-3 m/s, torso height 0.8-1.2 m), and whether every bin holds 2%.
* ``jerk``: mean |a_t - a_{t-1}| over consecutive steps of an episode. Run the
  same command with ``--dataset`` on a dataset of another generator to
  compare (``reference_jerk`` with ``--reference PATH``).
* ``at_limit``: per limited hinge, the share of steps it spends within 0.05
  rad of one of its stops (`learning.data.quantities.at_joint_limit`): a
  walker wedged in a split holds both hips and ankles there.
* ``target_error``: per behaviour mode, the speed and height it was asked for
  and the mean of what its episodes did after their first second.
* ``rewound_share``: physics steps simulated for falls that were undone, per
  recorded step; ``steps_per_s`` and ``seconds`` of the generation.
* ``teacher_falls_per_1000``: the controller's own falls (rewound ones and
  recorded fall onsets) per 1,000 control steps simulated. Rewinds keep the
  data upright, not the controller: a policy that acts as the controller does
  falls as often. ``imitator_trial_fall_share`` is what that rate means for
  an evaluation trial (`learning.evaluation.trials.DEFAULT_TRIAL_STEPS`
  steps, no rewinds): 1 - exp(-steps * rate), the share of trials with a
  fall if falls come at that rate, independently. The planner's "Ended
  fallen" share cannot be expected much below it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from learning.common.options import split_assignments  # noqa: E402
from learning.data.attributes import FALL_TESTS, segment_attributes  # noqa: E402
from learning.data.behaviours import PLANNER_PRESETS, cost_weights  # noqa: E402
from learning.data.coverage import COVERAGE_TARGETS, coverage_report  # noqa: E402
from learning.data.datasets import BehaviourData, episode_bounds, load_dataset  # noqa: E402
from learning.data.generate import generate_dataset  # noqa: E402
from learning.data.quantities import at_joint_limit  # noqa: E402
from learning.evaluation.trials import DEFAULT_TRIAL_STEPS  # noqa: E402

# The attribute script that measures each robot's height target
# (BehaviourMode.target_height).
HEIGHT_ATTRIBUTE = {
    "walker": "torso_height",
    "hopper": "jump_height",
    "humanoid": "head_height",
}
SETTLE_S = 1.0  # seconds from an episode's start left out of its target error


def jerk(data: BehaviourData) -> float:
    """Mean |a_t - a_{t-1}| over consecutive steps within episodes."""
    changes = [
        np.abs(np.diff(data.actions[start:end], axis=0))
        for start, end in episode_bounds(data)
        if end - start > 1
    ]
    return float(np.concatenate(changes).mean())


def target_errors(data: BehaviourData) -> dict:
    """Asked and achieved speed and height per mode (episodes that hold one)."""
    dt = float(data.metadata["control_timestep"])
    settle = int(round(SETTLE_S / dt))
    height_name = HEIGHT_ATTRIBUTE[data.env]
    achieved: dict[str, list[tuple[float, float]]] = defaultdict(list)
    asked: dict[str, tuple[float, float]] = {}
    episodes = data.metadata.get("episodes") or []
    for (start, end), episode in zip(episode_bounds(data), episodes, strict=False):
        mode = episode.get("mode")
        switches = episode.get("mode_schedule") or episode.get("later_modes")
        if not mode or switches or end - start <= settle + 1:
            continue
        window = slice(start + settle, end)
        scores = segment_attributes(data.env, data.qpos[window], data.qvel[window], dt)
        achieved[mode["name"]].append((scores["speed"], scores[height_name]))
        asked[mode["name"]] = (mode["target_speed"], mode["target_height"])
    modes = []
    for name, values in achieved.items():
        speed, height = np.mean(values, axis=0)
        modes.append(
            {
                "mode": name,
                "asked_speed": asked[name][0],
                "speed": round(float(speed), 3),
                "asked_height": asked[name][1],
                height_name: round(float(height), 3),
            }
        )
    speed_errors = [abs(m["speed"] - m["asked_speed"]) for m in modes]
    height_errors = [abs(m[height_name] - m["asked_height"]) for m in modes]
    return {
        "mean_abs_speed_error": round(float(np.mean(speed_errors)), 3)
        if modes
        else None,
        "mean_abs_height_error": round(float(np.mean(height_errors)), 3)
        if modes
        else None,
        "modes": modes,
    }


def fall_onsets(data: BehaviourData, fallen: np.ndarray) -> int:
    """Recorded steps where an episode goes from upright to fallen (or
    starts fallen)."""
    onsets = 0
    for start, end in episode_bounds(data):
        rows = fallen[start:end].astype(np.int8)
        onsets += int(rows[0]) + int((np.diff(rows) == 1).sum())
    return onsets


def quality(data: BehaviourData) -> dict:
    test = FALL_TESTS.get(data.env)
    fallen_steps = None if test is None else test(data.observations)
    fallen = None if fallen_steps is None else float(fallen_steps.mean())
    report = coverage_report(data)
    coverage = {
        name: {
            "range": list(COVERAGE_TARGETS[data.env][name]),
            "bins": histogram.fractions.round(4).tolist(),
            "below": histogram.below,
            "above": histogram.above,
        }
        for name, histogram in report.histograms.items()
    }
    episodes = data.metadata.get("episodes") or []
    simulated = sum(e.get("simulated_steps", e.get("steps", 0)) for e in episodes)
    rewinds = sum(e.get("rewinds", 0) for e in episodes)
    rate = None  # the controller's falls per simulated step
    if fallen_steps is not None:
        falls = rewinds + fall_onsets(data, fallen_steps)
        rate = falls / (simulated or data.n_steps)
    trial_steps = DEFAULT_TRIAL_STEPS.get(data.env)
    return {
        "env": data.env,
        "steps": data.n_steps,
        "fall_share": None if fallen is None else round(fallen, 4),
        "coverage": coverage,
        "coverage_passed": report.passed,
        "jerk": round(jerk(data), 4),
        "at_limit": {
            name: round(float(flags.mean()), 4)
            for name, flags in at_joint_limit(data.env, data.qpos).items()
        },
        "target_error": target_errors(data),
        "rewinds": rewinds,
        "rewound_share": round(simulated / data.n_steps - 1.0, 4)
        if simulated
        else None,
        "teacher_falls_per_1000": None if rate is None else round(1000 * rate, 3),
        "imitator_trial_fall_share": None
        if rate is None or trial_steps is None
        else round(1.0 - float(np.exp(-trial_steps * rate)), 4),
        "trial_steps": trial_steps,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="walker")
    parser.add_argument("--steps", type=int, default=5_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episode-steps", type=int, default=500)
    parser.add_argument("--out", help="keep the generated dataset here")
    parser.add_argument("--dataset", help="measure this dataset; generate nothing")
    parser.add_argument("--reference", help="a dataset whose jerk to report beside")
    parser.add_argument("--no-progress", action="store_true")
    parser.add_argument(
        "--planner",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="controller settings over the env's preset, e.g. horizon=40",
    )
    parser.add_argument(
        "--cost",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="cost weights over the env's, e.g. w_speed=8",
    )
    args = parser.parse_args()

    figures: dict = {"cpus": os.cpu_count()}
    try:
        options = split_assignments(args.planner, "--planner")
        costs = split_assignments(args.cost, "--cost")
    except ValueError as error:
        parser.error(str(error))
    try:
        planner = PLANNER_PRESETS[args.env].with_options(options) if options else None
    except ValueError as error:
        parser.error(f"--planner: {error}")
    if planner is not None:
        figures["planner"] = dataclasses.asdict(planner)
    if args.cost:
        if args.dataset:
            parser.error("--cost changes the generation; --dataset generates nothing")
        try:
            figures["cost"] = cost_weights(args.env, costs)
        except ValueError as error:
            parser.error(f"--cost: {error}")
    if args.dataset:
        data = load_dataset(args.dataset)
        figures |= {"dataset": args.dataset, "seconds": None, "steps_per_s": None}
    else:
        directory = None
        if args.out:
            out_path = Path(args.out)
        else:
            directory = Path(tempfile.mkdtemp(prefix="aligndiff-quality-"))
            out_path = directory / f"{args.env}.h5"
        try:
            started = time.perf_counter()
            data = generate_dataset(
                args.env,
                total_steps=args.steps,
                out_path=out_path,
                workers=args.workers,
                seed=args.seed,
                episode_steps=args.episode_steps,
                progress=not args.no_progress,
                planner=planner,
                cost=figures.get("cost"),
            )
            seconds = time.perf_counter() - started
        finally:
            if directory is not None:
                shutil.rmtree(directory, ignore_errors=True)
        figures |= {
            "workers": args.workers,
            "seconds": round(seconds, 1),
            "steps_per_s": round(data.n_steps / seconds, 1),
            "out": args.out,
        }
    figures |= quality(data)
    if args.reference:
        figures["reference"] = args.reference
        figures["reference_jerk"] = round(jerk(load_dataset(args.reference)), 4)
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
