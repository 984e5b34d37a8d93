"""Seconds per unit of work of the long actions, for `learning.evaluation.durations`.

The forms estimate how long a job will take before it starts (training the
attribute model, train and evaluate, building a questionnaire) as units of
work times seconds per unit; generating data is estimated from
benchmarks/data_quality.py's 50,000-step runs instead
(`learning.evaluation.durations.GENERATION_SECONDS_PER_STEP`). This measures
those seconds on this machine, with one torch thread as the workers run:

1. a scaled-down `run_experiment` (every algorithm 200 training steps, the
   attribute model 100, one seed of 16 trials under the "idm" planner) on the
   first ``--steps`` steps of a Walker dataset; the stage times it reports
   give the attribute model's, relabelling's, each learner's and each
   algorithm's trial-step seconds;
2. the same run's models evaluated again under a second planner setting
   (64 candidates, 4 trials), which separates AlignDiff's per-step
   cost into a fixed part and a part per candidate and sampler step;
3. and once more with the physics check (``physics_check=32``, 4 trials):
   the seconds per candidate and simulated step it adds;
4. one questionnaire video set rendered (3 levels of ``--clip-seconds``).

Ends with one JSON line: {"unit_seconds": {...}, "seconds": ...}, the
values `learning.evaluation.durations.UNIT_SECONDS` holds.

    .venv/bin/python benchmarks/durations.py --dataset /tmp/asm-bench/walker.h5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.asm import dataset as load_or_generate  # noqa: E402

TRAIN_STEPS = 200
ASM_STEPS = 100
TRIALS = 16
OTHER_TRIALS = 4


class StageClock:
    """First and last time each stage's progress text was seen."""

    PREFIXES = {
        "attribute model": "asm",
        "relabelling": "relabel",
        "training AlignDiff's inverse": "idm",
    }

    def __init__(self):
        self.marks: list[tuple[float, str]] = []

    def __call__(self, share: float, text: str) -> bool:
        self.marks.append((time.perf_counter(), self.stage(text)))
        return True

    def stage(self, text: str) -> str:
        for prefix, name in self.PREFIXES.items():
            if text.startswith(prefix):
                return name
        if text.startswith("training "):
            return "train " + text.split()[1].rstrip(":")
        if " trials" in text:
            return "trials " + text.split()[0]
        return text.split(",")[0]

    def durations(self) -> dict[str, float]:
        """Seconds from a stage's first mark to the next stage's first mark."""
        starts: list[tuple[float, str]] = []
        for at, name in self.marks:
            if not starts or starts[-1][1] != name:
                starts.append((at, name))
        out: dict[str, float] = {}
        for (at, name), (after, _) in zip(starts, starts[1:], strict=False):
            out[name] = out.get(name, 0.0) + after - at
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", help="Walker behaviour dataset (default: cache)")
    parser.add_argument("--cache", default="/tmp/asm-bench/walker.h5")
    parser.add_argument("--steps", type=int, default=10_000, help="dataset steps used")
    parser.add_argument("--clip-seconds", type=float, default=3.0)
    args = parser.parse_args()
    args.steps_to_generate = 50_000

    import torch

    from learning.data.datasets import first_steps, save_dataset
    from learning.evaluation.algorithms import ALGORITHM_NAMES
    from learning.evaluation.experiment import ExperimentSpec, run_experiment
    from learning.planning.planner import PlannerSettings

    torch.set_num_threads(1)
    started = time.perf_counter()
    args_for_cache = argparse.Namespace(
        dataset=args.dataset, cache=args.cache, steps=args.steps_to_generate
    )
    data, _ = load_or_generate(args_for_cache)
    part = first_steps(data, args.steps)
    units: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="durations-") as tmp:
        tmp = Path(tmp)
        dataset = tmp / "part.h5"
        save_dataset(dataset, part)
        idm_planner = {
            "n_candidates": 32,
            "sampler": "dpm",
            "steps": 3,
            "spacing": "logsnr",
            "actions_per_plan": 4,
            "warm_start": False,
            "action_source": "inverse_dynamics",
            "elites": 4,
        }
        spec = ExperimentSpec(
            train_steps={name: TRAIN_STEPS for name in ALGORITHM_NAMES},
            train_options={
                "AlignDiff": {"prediction": "v"},
                "TDL": {"reward_steps": TRAIN_STEPS},
            },
            asm_steps=ASM_STEPS,
            seeds=(0,),
            n_trials=TRIALS,
            planner=PlannerSettings.from_dict(idm_planner),
            switching=False,
            covering=(),
        )
        clock = StageClock()
        first = run_experiment(
            dataset, tmp / "run", spec, progress=False, on_progress=clock
        )
        stages = clock.durations()
        steps = first["trial_steps"]
        table = {row["algorithm"]: row for row in first["table"]}
        units["asm_step"] = stages.get("asm", 0.0) / ASM_STEPS
        units["relabel_step"] = stages.get("relabel", 0.0) / args.steps
        idm_seconds = (
            table["AlignDiff"]["train_seconds"]
            - json.loads(
                (tmp / "run" / "models" / "AlignDiff" / "train.json").read_text()
            )["seconds"]
        )
        units["idm_training"] = idm_seconds
        for name in ALGORITHM_NAMES:
            seconds = json.loads(
                (tmp / "run" / "models" / name / "train.json").read_text()
            )["seconds"]
            per = TRAIN_STEPS * (2 if name == "TDL" else 1)  # reward + policy steps
            units[f"{name}_train_step"] = seconds / per
            if name != "AlignDiff":
                units[f"{name}_trial_step"] = stages[f"trials {name}"] / (
                    TRIALS * steps
                )
        idm_step = stages["trials AlignDiff"] / (TRIALS * steps)

        def trial_step(planner: dict, name: str) -> float:
            """AlignDiff's seconds per trial step of the first run's models
            under ``planner``, OTHER_TRIALS trials."""
            clock = StageClock()
            run_experiment(
                dataset,
                tmp / name,
                dataclasses.replace(
                    spec,
                    algorithms=("AlignDiff",),
                    planner=PlannerSettings.from_dict(planner),
                    n_trials=OTHER_TRIALS,
                ),
                models_from=tmp / "run",
                progress=False,
                on_progress=clock,
            )
            return clock.durations()["trials AlignDiff"] / (OTHER_TRIALS * steps)

        # The same models under a second planner setting.
        other = {**idm_planner, "n_candidates": 64}
        other_step = trial_step(other, "again")
        # step seconds = fixed + per_unit * candidates * sampler steps / actions a plan
        work_a = idm_planner["n_candidates"] * idm_planner["steps"] / 4
        work_b = other["n_candidates"] * other["steps"] / 4
        per_unit = max((other_step - idm_step) / (work_b - work_a), 0.0)
        units["AlignDiff_trial_step_fixed"] = max(idm_step - per_unit * work_a, 0.0)
        units["AlignDiff_trial_step_per_denoise"] = per_unit

        # Once more with the physics check: what each simulated step adds.
        checked = {**idm_planner, "physics_check": 32}
        checked_step = trial_step(checked, "checked")
        # The same trials at the first run's planner cost.
        plain_step = units["AlignDiff_trial_step_fixed"] + per_unit * work_a
        simulated = checked["n_candidates"] * checked["physics_check"] / 4
        units["AlignDiff_physics_check_step"] = max(
            (checked_step - plain_step) / simulated, 0.0
        )

        # One video set of the questionnaire.
        from learning.evaluation.experiment import load_planner_bundle  # noqa: F401
        from learning.evaluation.video_sets import (
            VideoSetSettings,
            render_video_set,
            rollout_levels,
        )
        from learning.models.asm import load_asm
        from learning.models.diffusion import load_diffuser
        from learning.models.inverse_dynamics import load_inverse_dynamics
        from learning.models.policy import ASMScorer
        from learning.models.relabel import load_strengths
        from learning.planning.planner import AlignDiffPlanner

        labels = load_strengths(tmp / "run" / "strengths.h5")
        policy = AlignDiffPlanner(
            load_diffuser(tmp / "run" / "models" / "AlignDiff" / "checkpoint.pt"),
            ASMScorer(load_asm(tmp / "run" / "asm" / "asm.pt"), labels),
            PlannerSettings.from_dict(idm_planner),
            inverse_dynamics=load_inverse_dynamics(
                tmp / "run" / "models" / "AlignDiff" / "idm.pt"
            ),
        )
        video = VideoSetSettings(seconds=args.clip_seconds, before_seconds=0)
        tick = time.perf_counter()
        rollouts = rollout_levels(policy, part, 200, "speed", video)
        render_video_set(
            rollouts,
            [tmp / f"level{i}.mp4" for i in range(len(video.levels))],
            None,
        )
        units["video_set_second"] = (time.perf_counter() - tick) / args.clip_seconds

    print(
        json.dumps(
            {
                # 4 significant figures: the physics check's unit is ~1e-05
                "unit_seconds": {k: float(f"{v:.4g}") for k, v in units.items()},
                "stages": {k: round(v, 2) for k, v in stages.items()},
                "seconds": round(time.perf_counter() - started, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
