"""How fast does the AlignDiff planner decide, and what does speed cost in MAE area?

Takes a finished evaluation run (the work folder of ``manage.py evaluate``:
``models/AlignDiff/checkpoint.pt``, ``asm/asm.pt``, ``strengths.h5``) and its
dataset, and runs the same matching trials (same seed, so the same start
states, targets and masks) under

* the reference setting: replan every step, 256 candidates, the paper's
  sampler (10 DDIM steps), and
* each fast setting given with ``--fast`` (default: the list in ``FAST``),

measuring decisions per second (trial steps decided per second of planner
time, all trials run in lock-step) and the MAE area judged by the attribute
model. The chosen fast setting is the fastest whose area is no more than
``--max-drop`` (5%) below the reference's; if none is, the one with the
smallest drop. Ends with one JSON line:

    {"reference": {"decisions_per_s": ..., "area": ...},
     "fast": {"setting": "...", "decisions_per_s": ..., "area": ...},
     "speedup": ..., "area_drop": ..., "settings": [...every fast setting...]}

``area_drop`` is (reference area - fast area) / reference area. The
reference is expensive on a CPU (256 x 2 sequences through 10 network passes
per trial and step): ``--trials`` and ``--steps`` bound it.

    .venv/bin/python benchmarks/plan.py --run var/jobs/1 \\
        --dataset var/datasets/walker-50k.h5 --trials 16 --steps 96
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning.common.options import read_assignments  # noqa: E402
from learning.evaluation.experiment import load_run_inputs, model_checkpoint  # noqa: E402
from learning.evaluation.seeds import check_screening_seeds  # noqa: E402
from learning.evaluation.trials import ASMJudge, MatchingSettings, matching_trials  # noqa: E402
from learning.models.diffusion import load_diffuser  # noqa: E402
from learning.planning.planner import AlignDiffPlanner, PlannerSettings  # noqa: E402

REFERENCE = "n_candidates=256,sampler=ddim,steps=10,actions_per_plan=1"
FAST = (
    "n_candidates=32,sampler=dpm,steps=3,actions_per_plan=4",
    "n_candidates=32,sampler=dpm,steps=3,spacing=logsnr,actions_per_plan=4",
    "n_candidates=64,sampler=dpm,steps=3,spacing=logsnr,actions_per_plan=2",
    "n_candidates=32,sampler=dpm,steps=3,actions_per_plan=4,warm_start=true",
    "n_candidates=64,sampler=dpm,steps=3,actions_per_plan=4,warm_start=true",
    "n_candidates=64,sampler=dpm,steps=3,actions_per_plan=2",
    "n_candidates=32,sampler=ddim,steps=5,actions_per_plan=4",
)


def parse_setting(text: str) -> dict:
    """``"n_candidates=32,sampler=dpm,warm_start=true"`` -> PlannerSettings fields."""
    try:
        parts = filter(None, (part.strip() for part in text.split(",")))
        fields = read_assignments(parts, "a setting")
    except ValueError as error:
        raise SystemExit(str(error)) from None
    PlannerSettings.from_dict(fields)  # names and values checked before any work
    return fields


def measure(trained, scorer, data, planning, judge, fields, args) -> dict:
    settings = PlannerSettings.from_dict({**fields, "seed": args.seed})
    planner = AlignDiffPlanner(trained, scorer, settings)
    result = matching_trials(
        planner,
        data,
        planning,
        [judge],
        MatchingSettings(n_trials=args.trials, steps=args.steps, batch=args.trials),
        seed=args.seed,
        progress=True,
    )
    return {
        "decisions_per_s": round(result.decisions_per_second, 3),
        "area": round(result.areas[judge.name], 4),
        "sampler_calls": planner.timings.sampler_calls,
        "network_forwards": planner.timings.network_forwards,
        "seconds": round(result.seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, type=Path, help="evaluation folder")
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--steps", type=int, default=96, help="trial length T")
    parser.add_argument(
        "--seed", type=int, default=0, help="matching seed (a tuning seed, 0-99)"
    )
    parser.add_argument(
        "--final",
        action="store_true",
        help="allow a reporting seed (100 and up): it chooses a setting, so "
        "screening belongs on tuning seeds",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--reference", default=REFERENCE)
    parser.add_argument("--fast", nargs="*", default=list(FAST))
    parser.add_argument("--max-drop", type=float, default=0.05)
    args = parser.parse_args()
    try:
        check_screening_seeds([args.seed], final=args.final)
    except ValueError as error:
        parser.error(str(error))
    torch.set_num_threads(args.threads)
    checkpoint = model_checkpoint(args.run, "AlignDiff")
    for path in (checkpoint, args.run / "asm" / "asm.pt", args.run / "strengths.h5"):
        if not path.exists():
            raise SystemExit(f"{path} is missing: --run must be an evaluation folder")
    reference_fields = parse_setting(args.reference)
    fast_fields = [parse_setting(text) for text in args.fast]

    started = time.perf_counter()
    data, planning, scorer = load_run_inputs(args.dataset, args.run)
    trained = load_diffuser(checkpoint)
    judge = ASMJudge(scorer, planning.labelled)
    print(f"reference: {args.reference}", flush=True)
    reference = measure(trained, scorer, data, planning, judge, reference_fields, args)
    print(f"  {reference}", flush=True)
    rows = []
    for text, fields in zip(args.fast, fast_fields, strict=True):
        print(f"fast: {text}", flush=True)
        row = {
            "setting": text,
            **measure(trained, scorer, data, planning, judge, fields, args),
        }
        row["speedup"] = round(row["decisions_per_s"] / reference["decisions_per_s"], 2)
        row["area_drop"] = round(
            (reference["area"] - row["area"]) / max(reference["area"], 1e-9), 4
        )
        print(f"  {row}", flush=True)
        rows.append(row)
    within = [row for row in rows if row["area_drop"] <= args.max_drop]
    if within:
        chosen = max(within, key=lambda row: row["decisions_per_s"])
    else:
        chosen = min(rows, key=lambda row: row["area_drop"])
    print(
        json.dumps(
            {
                "reference": {"setting": args.reference, **reference},
                "fast": chosen,
                "speedup": chosen["speedup"],
                "area_drop": chosen["area_drop"],
                "within_max_drop": bool(within),
                "settings": rows,
                "trials": args.trials,
                "steps": args.steps,
                "seed": args.seed,
                "threads": args.threads,
                "device": str(trained.device),
                "run": str(args.run),
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
    )


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
