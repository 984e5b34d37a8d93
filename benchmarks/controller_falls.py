"""Does the data generator's controller stay up without its rewinds?

The generator undoes every fall by going back and planning again
(`learning.data.generate.run_episode`), so its data shows no falls even when
its controller falls often; and a planner that imitates the data can at best
be as steady as that controller. This runs the controller (the env's preset
with ``--planner`` and ``--cost`` changes) without rewinds for ``--trials``
runs of ``--steps`` control steps from the generator's start (upright, the
robot at rest), trial i in behaviour mode i of the env's modes (with
``--modes``, the i-th of those listed, in turn), start seed ``--seed`` + i
and controller seed i. Falls by the robot's rule
(`learning.data.attributes.FALL_TESTS`) in the first ``--settle`` steps are
the start's (the robot bends its joints from rest and some starts go down at
once) and are counted apart. Ends with one JSON line:

    {"env": ..., "planner": {...}, "cost": {...}, "trials": N,
     "fall_share": <share of the trials up at step settle that fall later>,
     "start_fall_share": <share that fall before step settle>,
     "modes": [the behaviour mode's name per trial],
     "fell_at": [step or null per trial],
     "speed_error": <mean |achieved - asked| forward speed of the trials that
                     stay up, the start's acceleration included>,
     "jerk": <mean |a_t - a_t-1| of the actions>,
     "at_limit": <per limited hinge, the share of states it is within
                  0.05 rad of a stop, the mean over trials>, "seconds": ...}

    .venv/bin/python benchmarks/controller_falls.py --env walker --trials 32
    .venv/bin/python benchmarks/controller_falls.py --env walker --trials 32 \\
        --planner n_samples=64 temperature=0.05 horizon=40 --cost w_upright=10
    # a whole 500-step episode in each of four modes, four times over
    .venv/bin/python benchmarks/controller_falls.py --env walker --trials 16 \\
        --steps 500 --modes 2 10 20 26

A screen of settings: each trial starts the way every generated episode
does, so it says how often an episode would need a rewind.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from learning.common.options import split_assignments  # noqa: E402
from learning.data.attributes import FALL_TESTS, segment_attributes  # noqa: E402
from learning.data.behaviours import (  # noqa: E402
    PLANNER_PRESETS,
    MPCController,
    PlannerConfig,
    behaviour_modes,
    cost_weights,
)
from learning.data.envs import make_env  # noqa: E402
from learning.data.generate import DEFAULT_MODE_COUNTS, initial_state  # noqa: E402
from learning.data.quantities import at_joint_limit  # noqa: E402


def trial(args) -> dict:
    """One run without rewinds: when it fell, its speed error and jerk."""
    env_name, index, mode_index, config, cost, steps, seed = args
    env = make_env(env_name)
    mode = env_modes(env_name)[mode_index]
    fallen = FALL_TESTS[env_name]
    initial_state(env, seed + index)
    controller = MPCController(env, mode, config=config, seed=index, cost=cost)
    states, actions, fell_at = [env.state()], [], None
    try:
        for t in range(steps):
            action = controller.act()
            observation, _, done = env.step(action)
            actions.append(action)
            states.append(env.state())
            if done or fallen(observation[None])[0]:
                fell_at = t
                break
    finally:
        controller.close()
    qpos, qvel = (np.asarray(column) for column in zip(*states, strict=True))
    speed = segment_attributes(env_name, qpos, qvel, env.control_timestep)["speed"]
    changes = np.abs(np.diff(np.asarray(actions), axis=0))
    return {
        "mode": mode.name,
        "fell_at": fell_at,
        "at_limit": {
            name: float(flags.mean())
            for name, flags in at_joint_limit(env_name, qpos).items()
        },
        "speed_error": abs(speed - mode.target_speed),
        "jerk": float(changes.mean()) if len(changes) else 0.0,
    }


def env_modes(env_name: str) -> list:
    """The behaviour modes the generator cycles through for ``env_name``."""
    return behaviour_modes(env_name, DEFAULT_MODE_COUNTS[env_name])


def screen(
    env_name: str,
    config: PlannerConfig,
    cost: dict[str, float],
    *,
    trials: int,
    steps: int,
    settle: int,
    seed: int,
    workers: int,
    modes: list[int] | None = None,
) -> dict:
    """``trials`` runs; trial i in mode i (or ``modes[i % len(modes)]``)."""
    started = time.perf_counter()
    chosen = modes or list(range(len(env_modes(env_name))))
    jobs = [
        (env_name, i, chosen[i % len(chosen)], config, cost, steps, seed)
        for i in range(trials)
    ]
    with Pool(workers) as pool:
        results = list(tqdm(pool.imap(trial, jobs), total=trials, desc="trials"))
    fell = [r["fell_at"] for r in results]
    settled = [f for f in fell if f is None or f >= settle]
    up = [r["speed_error"] for r in results if r["fell_at"] is None]
    return {
        "env": env_name,
        "planner": config.to_dict(),
        "cost": cost,
        "trials": trials,
        "steps": steps,
        "fall_share": round(sum(f is not None for f in settled) / len(settled), 3)
        if settled
        else None,
        "start_fall_share": round(1 - len(settled) / trials, 3),
        "modes": [r["mode"] for r in results],
        "fell_at": fell,
        "speed_error": round(float(np.mean(up)), 3) if up else None,
        "jerk": round(float(np.mean([r["jerk"] for r in results])), 3),
        "at_limit": {
            name: round(float(np.mean([r["at_limit"][name] for r in results])), 3)
            for name in results[0]["at_limit"]
        },
        "seconds": round(time.perf_counter() - started, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="walker", choices=sorted(FALL_TESTS))
    parser.add_argument("--trials", type=int, default=32)
    parser.add_argument("--steps", type=int, default=240, help="control steps a trial")
    parser.add_argument(
        "--settle", type=int, default=30, help="first steps whose falls are the start's"
    )
    parser.add_argument("--seed", type=int, default=1000, help="first start seed")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--planner", nargs="*", default=[], metavar="NAME=VALUE")
    parser.add_argument("--cost", nargs="*", default=[], metavar="NAME=VALUE")
    parser.add_argument(
        "--modes",
        nargs="*",
        type=int,
        default=None,
        metavar="INDEX",
        help="behaviour modes to run, by index into the env's modes, in turn",
    )
    args = parser.parse_args()
    for name in ("trials", "steps", "workers"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if not 0 <= args.settle < args.steps:
        parser.error(f"--settle must lie in [0, --steps), got {args.settle}")
    if args.modes is not None:
        count = len(env_modes(args.env))
        outside = [m for m in args.modes if not 0 <= m < count]
        if not args.modes or outside:
            parser.error(
                f"--modes must name modes 0-{count - 1} of {args.env}, got {args.modes}"
            )
    try:
        options = split_assignments(args.planner, "--planner")
        costs = split_assignments(args.cost, "--cost")
        config = PLANNER_PRESETS[args.env].with_options(options)
        cost = cost_weights(args.env, costs)
    except ValueError as error:
        parser.error(str(error))
    figures = screen(
        args.env,
        config,
        cost,
        trials=args.trials,
        steps=args.steps,
        settle=args.settle,
        seed=args.seed,
        workers=args.workers,
        modes=args.modes,
    )
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
