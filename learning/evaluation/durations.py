"""How long the long actions take, said before they start.

Every estimate is units of work times seconds per unit. `UNIT_SECONDS` holds
the seconds per unit that ``benchmarks/durations.py`` measured on a 2-core
machine of the kind this project runs on (no GPU, one torch thread per job,
as the workers run); a job shares those cores with whatever else runs, so
the figures are what one job alone takes.
"""

from __future__ import annotations

import math
import os
from typing import Any

# benchmarks/durations.py's "unit_seconds" on a 2-core machine (495.1 s run).
UNIT_SECONDS: dict[str, float] = {
    "asm_step": 0.100967,
    "relabel_step": 8.9e-05,
    "idm_training": 76.2,
    "AlignDiff_train_step": 0.1925,
    "GC_train_step": 0.007,
    "GC_trial_step": 0.000444,
    "SM_train_step": 0.0405,
    "SM_trial_step": 0.000768,
    "TDL_train_step": 0.029,
    "TDL_trial_step": 0.000182,
    "AlignDiff_trial_step_fixed": 0.030441,
    "AlignDiff_trial_step_per_denoise": 0.001145,
    "AlignDiff_physics_check_step": 1e-05,
    "video_set_second": 6.561238,
}
# Seconds per generated step and worker: the "seconds" of
# ``benchmarks/data_quality.py --env E --steps 50000 --workers 2`` (Hopper
# --seed 101, Humanoid --seed 102; Walker: the same 50,000 steps generated alone
# by ``manage.py build_demo_files``, 1,555 s, where data_quality's run shared
# its first minutes with another job, 1,776 s) times the 2 workers over the
# 50,000 steps; the falls rewound and planned again are in them (4.2%, 114% and
# 60% more steps simulated), which a short episode without falls misses.
GENERATION_SECONDS_PER_STEP: dict[str, float] = {
    "walker": 1555 * 2 / 50_000,
    "hopper": 759 * 2 / 50_000,
    "humanoid": 3197 * 2 / 50_000,
}


def _unit(name: str) -> float:
    return float(UNIT_SECONDS[name])


def experiment_seconds(
    spec, env: str, *, dataset_steps: int, trains: bool = True
) -> dict[str, float]:
    """Seconds per stage of `learning.evaluation.experiment.run_experiment` for
    ``spec`` (an `ExperimentSpec`) on a dataset of ``dataset_steps`` steps,
    and their "total"; ``trains=False``: the models come from another run."""
    from learning.evaluation.experiment import training_steps
    from learning.evaluation.trials import DEFAULT_TRIAL_STEPS

    stages: dict[str, float] = {}
    steps = training_steps(spec, env)
    if trains:
        stages["attribute model"] = steps["asm"] * _unit("asm_step")
        stages["relabelling"] = dataset_steps * _unit("relabel_step")
        for name in spec.algorithms:
            stages[f"training {name}"] = steps[name] * _unit(f"{name}_train_step")
        if steps.get("idm"):
            stages["training AlignDiff"] += _unit("idm_training")
    trial_steps = spec.trial_steps or DEFAULT_TRIAL_STEPS.get(env, 192)
    # Matching trials, the switching run and the covering trials, per policy.
    per_policy = len(spec.seeds) * spec.n_trials * trial_steps
    per_policy += spec.switching_steps if spec.switching else 0
    per_policy += len(spec.covering) * spec.covering_trials * trial_steps
    for name in spec.algorithms:
        if name == "AlignDiff":
            planner = spec.planner
            denoise = (
                planner.n_candidates * planner.steps_for(env) / planner.actions_per_plan
            )
            step = _unit("AlignDiff_trial_step_fixed") + denoise * _unit(
                "AlignDiff_trial_step_per_denoise"
            )
            if planner.physics_check:  # N candidates simulated L steps a plan
                checked = planner.n_candidates * planner.physics_check
                step += (checked / planner.actions_per_plan) * _unit(
                    "AlignDiff_physics_check_step"
                )
        else:
            step = _unit(f"{name}_trial_step")
        stages[f"evaluating {name}"] = per_policy * step
    stages["total"] = sum(stages.values())
    return stages


def asm_training_seconds(steps: int, *, dataset_steps: int = 0) -> float:
    """Training the attribute model ``steps`` steps (and relabelling a
    dataset of ``dataset_steps`` steps, 0: no relabelling)."""
    return steps * _unit("asm_step") + dataset_steps * _unit("relabel_step")


def video_sets_seconds(*, sets: int, seconds: float, before_seconds: float = 0.0):
    """Rendering ``sets`` questionnaire video sets (three levels each)."""
    return sets * (seconds + before_seconds) * _unit("video_set_second")


def generation_seconds(*, env: str, steps: int, workers: int = 1) -> float | None:
    """Generating ``steps`` behaviour steps with the env's default generator
    over ``workers`` processes (None: no figure for that env)."""
    if env not in GENERATION_SECONDS_PER_STEP:
        return None
    parallel = max(min(workers, os.cpu_count() or 1), 1)
    return steps * GENERATION_SECONDS_PER_STEP[env] / parallel


def describe(seconds: float) -> str:
    """'about 40 s', 'about 7 min', 'about 1 h 50 min'."""
    if seconds < 60:
        return f"about {max(5, 5 * round(seconds / 5)):.0f} s"
    minutes = math.ceil(seconds / 60)
    if minutes < 60:
        return f"about {minutes} min"
    hours, rest = divmod(5 * round(minutes / 5), 60)
    return f"about {hours} h {rest} min" if rest else f"about {hours} h"


def estimate(seconds: float, **parts: Any) -> dict[str, Any]:
    """The JSON the forms show: seconds, their wording, and the parts."""
    return {
        "seconds": round(seconds),
        "text": describe(seconds),
        "parts": {name: round(value) for name, value in parts.items()},
    }
