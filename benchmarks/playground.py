"""Does the demo planner stay up in the playground at the page's default targets?

Runs the playground's planner (the shipped demo planner by default, with the
playground's own planner settings) from ``--starts`` start states, each for
``--seconds`` of simulated time at the targets the page starts with
(`learning.planning.playground.default_preference`: Walker's speed at 0.5
and stride at 0.8, the others not asked), and reports the torso height over
each run. Ends with one JSON line:

    {"runs": [{"start": ..., "torso_min": ..., "torso_mean": ...,
               "fallen_share": ..., "speed": ..., "diverged": ...,
               "decisions_per_second": ...}, ...],
     "fell": <runs with any fallen step>, "seconds": ...}

    .venv/bin/python benchmarks/playground.py --seconds 60 --starts 5

With ``--switch-to V`` each run is held at the default target for
``--seconds``, then the asked attribute is moved to V (as the page's slider
does) and held for ``--settle`` seconds more; each run then also reports the
script speed over the last horizon before the move (``speed_before``) and
after it (``speed_after``), as the page shows them, and the JSON line the
number of runs whose speed rose by more than 0.1 m/s (``faster``) and of
those that stood still at the end, under 0.1 m/s (``stalled``; a walker
wedged with its hips at their limits stays above the fall rule's 0.6 m):

    .venv/bin/python benchmarks/playground.py --first-start 1 --starts 8 \
        --seconds 2 --switch-to 1.0 --settle 2

``--also torso_height=0.5 ...`` asks for more attributes from the start (or
sets a default one's target), as ticking their sliders on the page does
(``--switch-to`` still moves only the first learnt attribute, speed);
``--alone`` asks for the first learnt attribute alone, at ``--value``:

    .venv/bin/python benchmarks/playground.py --seconds 60 --starts 7 --alone

The playground's settings include the physics check
(`learning.planning.playground.playground_planner`); ``--planner
physics_check=0`` runs the planner without it.

Start seeds 101 and up are the reported ones; settings are screened on
others (``--first-start 1``).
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
from learning.common.options import read_assignments, split_assignments  # noqa: E402

VISIBLE_SPEED = 0.1  # m/s: a change or a speed the page's reading shows

# The playground renders its frames off-screen, as manage.py sets it up.
os.environ.setdefault("MUJOCO_GL", "egl")


def add_run_arguments(
    parser: argparse.ArgumentParser, *, seconds: float, first_start: int
) -> None:
    """The options of a playground run: which planner, from where, how long."""
    parser.add_argument("--bundle", default=str(ROOT / "annotation/demo_files/planner"))
    parser.add_argument("--seconds", type=float, default=seconds)
    parser.add_argument("--starts", type=int, default=5)
    parser.add_argument(
        "--first-start",
        type=int,
        default=first_start,
        help="start seeds first-start, first-start+1, ... (101 and up: reporting)",
    )
    parser.add_argument(
        "--value",
        type=float,
        default=0.5,
        help="the first learnt attribute's target strength (the page starts at 0.5)",
    )
    parser.add_argument(
        "--alone",
        action="store_true",
        help="ask for the first learnt attribute alone, not the page's other defaults",
    )
    parser.add_argument(
        "--planner",
        nargs="*",
        default=[],
        metavar="FIELD=VALUE",
        help="planner settings over the playground's, e.g. fall_guard=true",
    )
    parser.add_argument(
        "--also",
        nargs="*",
        default=[],
        metavar="ATTRIBUTE=VALUE",
        help="more attributes asked for from the start (their sliders ticked), "
        "e.g. torso_height=0.5; --switch-to moves only the first",
    )


def parse_run_arguments(parser: argparse.ArgumentParser) -> argparse.Namespace:
    """``parser.parse_args()`` with ``--planner``'s items read into a dict, a
    malformed one refused as a usage error."""
    args = parser.parse_args()
    try:
        args.planner = read_assignments(args.planner, "--planner")
        also = split_assignments(args.also, "--also")
    except ValueError as error:
        parser.error(str(error))
    args.also = {}
    for name, text in also.items():
        try:
            args.also[name] = float(text)
        except ValueError:
            parser.error(f"--also {name}={text!r}: not a number")
        if not 0.0 <= args.also[name] <= 1.0:
            parser.error(f"--also {name}={text}: a target must lie in [0, 1]")
    return args


def start_run(args, options: dict, start: int):
    """(policy, run, asked) from start seed ``start``: the bundle's planner
    with ``options`` at the page's default targets (only its first learnt
    attribute with ``args.alone``), that attribute (index ``asked``) at
    ``args.value`` and the attributes of ``args.also`` at theirs."""
    import numpy as np

    from learning.evaluation.experiment import load_planner_bundle
    from learning.planning.playground import (
        PlaygroundRun,
        default_preference,
        start_step,
    )

    policy, data, labels = load_planner_bundle(args.bundle, options)
    names = list(labels.attributes)
    asked = [n for n, known in zip(names, labels.labelled, strict=True) if known][0]
    # The worker seeds the start with the session's id.
    step = start_step(data, np.random.default_rng(start))
    run = PlaygroundRun(
        policy, labels.env, data.qpos[step], data.qvel[step], horizon=labels.horizon
    )
    unknown = sorted(set(args.also) - set(names))
    if unknown:
        raise ValueError(f"--also: unknown attributes {unknown}; known: {names}")
    defaults, on = default_preference(labels.env, names, labels.labelled)
    if args.alone:
        on = [asked]
    values = {**defaults, asked: args.value, **args.also}
    target = np.array([values[n] for n in names], np.float32)
    mask = np.array(
        [n == asked or n in on or n in args.also for n in names], np.float32
    )
    run.set_preference(target, mask)
    return policy, run, names.index(asked)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(parser, seconds=60.0, first_start=101)
    parser.add_argument(
        "--switch-to",
        type=float,
        default=None,
        metavar="V",
        help="after --seconds, move the asked attribute's target to V",
    )
    parser.add_argument(
        "--settle",
        type=float,
        default=2.0,
        help="simulated seconds held at --switch-to before reading the speed",
    )
    args = parse_run_arguments(parser)
    if args.switch_to is not None and not 0.0 <= args.switch_to <= 1.0:
        parser.error(f"--switch-to must lie in [0, 1], not {args.switch_to}")

    import numpy as np
    import torch
    from tqdm import tqdm

    from learning.planning.playground import (
        SteadyRun,
        playground_planner,
        steady_run,
    )

    torch.set_num_threads(1)  # as the worker runs it
    started = time.perf_counter()
    runs, asked_names = [], []
    bundle = json.loads((Path(args.bundle) / "bundle.json").read_text())
    options = {**playground_planner(bundle["planner"], bundle["env"]), **args.planner}
    first = args.first_start
    for start in tqdm(range(first, first + args.starts), desc="playground runs"):
        _, run, asked = start_run(args, options, start)
        asked_names = [n for n, m in zip(run.attributes, run.mask, strict=True) if m]
        result = steady_run(run, run.target, run.mask, args.seconds)
        switched = {}
        if args.switch_to is not None:
            switched["speed_before"] = round(run.physical().get("speed", np.nan), 3)
            target = run.target.copy()
            target[asked] = args.switch_to
            after = steady_run(run, target, run.mask, args.settle)
            switched["speed_after"] = round(run.physical().get("speed", np.nan), 3)
            result = SteadyRun(
                torso_height=np.concatenate([result.torso_height, after.torso_height]),
                fallen=np.concatenate([result.fallen, after.fallen]),
                speed=result.speed,
                diverged=result.diverged or after.diverged,
            )
        runs.append(
            {
                "start": start,
                "torso_min": round(float(result.torso_height.min()), 3),
                "torso_mean": round(float(result.torso_height.mean()), 3),
                "fallen_share": round(float(result.fallen.mean()), 4),
                # simulated seconds to the first fallen step (None: it stayed up)
                "first_fall_s": (
                    round(float(np.argmax(result.fallen)) * run.env.control_timestep, 2)
                    if result.fallen.any()
                    else None
                ),
                "speed": round(result.speed, 3),
                "diverged": result.diverged,
                "decisions_per_second": round(run.decisions_per_second, 1),
                **switched,
            }
        )
    print(
        json.dumps(
            {
                "planner": options,
                "value": args.value,
                "also": args.also,
                "asked": asked_names,
                "runs": runs,
                "fell": sum(r["fallen_share"] > 0 or r["diverged"] for r in runs),
                **(
                    {
                        "switch_to": args.switch_to,
                        "settle": args.settle,
                        "faster": sum(
                            r["speed_after"] > r["speed_before"] + VISIBLE_SPEED
                            for r in runs
                        ),
                        "stalled": sum(r["speed_after"] < VISIBLE_SPEED for r in runs),
                    }
                    if args.switch_to is not None
                    else {}
                ),
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
