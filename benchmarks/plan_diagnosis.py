"""Does the planner's conditioning survive execution in the simulator?

Two measurements on a finished evaluation run (``--run``, the job folder of
``manage.py evaluate``) and its dataset:

1. generation: from 8 dataset states, the attribute model's strengths of the
   N = 32 candidate plans for target 0.1 and 0.9 of speed and torso height
   (mask on that attribute only), unguided (w = 0) and guided (the env's w);
2. execution: 6 start states run for 96 steps with speed targets 0.1 and 0.9;
   the forward speed (m/s, qvel of the root's x slide) after the first 32
   steps, for AlignDiff with the plan's actions, AlignDiff with the inverse
   dynamics model (trained into the run folder when missing) and GC;
3. actions: from 64 dataset windows, conditioned on their own strengths, the
   mean squared error (in units of the action range) between the executed
   action and the dataset's: GC, AlignDiff with the base settings (by
   default the chosen plan's action, elites = 1) and with the mean over all
   N candidates (elites = N), the
   inverse dynamics model given the dataset's own next state, and the
   dataset's mean action as the floor any state-aware policy should beat;
4. upright: the share of 16 trials (random dataset starts and preferences)
   still upright (torso above 0.6 m, tilt under 60 degrees) every 16 steps of
   96, for GC and AlignDiff;
5. smoothness: from 32 dataset windows, unguided plans (2 candidates) of
   DDIM with 10 and 50 steps and DPM-Solver with 3: the mean squared step
   between consecutive planned states and between the current and the first
   planned state (in units of the observation std), beside the dataset's
   own, and the first action's mean squared error. A sampler that cannot
   denoise in so few steps plans jumps the robot cannot make;
6. matching (not run unless named): the MAE area of ``manage.py evaluate``'s
   matching trials (``--trials`` trials of seed ``--seed``, the same starts
   and preferences for every policy; a reporting seed, 100 and up, only
   with ``--final``: `learning.evaluation.seeds`) under both judges, for GC, the base
   setting and each variant: planner settings screened on the run's models
   without training again (about 7 minutes per AlignDiff setting for 32
   trials), with each policy's share of trials ended fallen (the results
   table's) and each AlignDiff setting's shares of plans chosen with a
   fallen planned state and of plans where every candidate had one. The
   trials are split too by whether they start in one of the data's low,
   fast gaits (torso under 0.867 m, the top of the lowest torso-height bin,
   at over 1 m/s): trials, those ever fallen and those ended fallen in each
   part, and the step at which each trial first went under the fall rule;
   beside them the data's own rewound falls per 1,000 steps, its episodes
   split by their mean torso height and speed the same way.

AlignDiff runs with 32 candidates, 5 DDIM steps and 4 actions a plan
(``--base`` changes that); each ``--variant`` (planner settings over the
base, e.g. ``noise_scale=0.5,elites=8``) is added to sections 3, 4 and 6,
and ``--sections`` picks which sections run.

Prints one JSON line at the end. About 7 minutes on 2 CPU cores.

    .venv/bin/python benchmarks/plan_diagnosis.py --run var/media/jobs/<job> \\
        --dataset var/datasets/<file>.h5
    .venv/bin/python benchmarks/plan_diagnosis.py --run ... --dataset ... \\
        --sections actions upright --variant noise_scale=0.5
    .venv/bin/python benchmarks/plan_diagnosis.py --run ... --dataset ... \
        --sections matching --variant action_source=inverse_dynamics,elites=4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning.baselines import baseline_policy, load_baseline  # noqa: E402
from learning.common.options import read_assignments  # noqa: E402
from learning.data.attributes import walker_upright  # noqa: E402
from learning.data.datasets import episode_bounds  # noqa: E402
from learning.data.quantities import (  # noqa: E402
    forward_velocity,
    segment_quantities,
)
from learning.evaluation.experiment import (  # noqa: E402
    inverse_dynamics_for,
    load_run_inputs,
    model_checkpoint,
)
from learning.evaluation.seeds import check_screening_seeds  # noqa: E402
from learning.evaluation.trials import (  # noqa: E402
    ASMJudge,
    MatchingSettings,
    ScriptJudge,
    initial_states,
    matching_trials,
    rollout,
)
from learning.models.diffusion import load_diffuser  # noqa: E402
from learning.models.samplers import default_guidance  # noqa: E402
from learning.planning.planner import AlignDiffPlanner, PlannerSettings  # noqa: E402


class Recording:
    """The run's scorer, keeping the strengths of the last candidates scored."""

    def __init__(self, scorer):
        self.scorer, self.attributes, self.last = scorer, scorer.attributes, None

    def __call__(self, observations):
        self.last = np.asarray(self.scorer(observations))
        return self.last


def generation(trained, scorer, data, planning) -> dict:
    names = list(planning.attributes)
    k, n, b = len(names), 32, 8
    rng = np.random.default_rng(0)
    observations = data.observations[rng.integers(0, data.n_steps, size=b)]
    figures = {}
    for guidance in (0.0, default_guidance(planning.env)):
        for attribute in ("speed", "torso_height"):
            if attribute not in names:
                continue
            column = names.index(attribute)
            for value in (0.1, 0.9):
                settings = PlannerSettings(
                    n_candidates=n, sampler="ddim", steps=10, guidance=guidance
                )
                planner = AlignDiffPlanner(trained, scorer, settings)
                target = np.full((b, k), 0.5, np.float32)
                target[:, column] = value
                mask = np.zeros((b, k), np.float32)
                mask[:, column] = 1
                planner.reset(b)
                planner.act(observations, target, mask)
                strengths = scorer.last.reshape(b, n, k)[:, :, column]
                key = f"w={guidance:g} {attribute}={value}"
                figures[key] = {
                    "candidates_mean": round(float(strengths.mean()), 3),
                    "candidates_std": round(float(strengths.std()), 3),
                    "chosen_mean": round(
                        float(planner.last_plans().strengths[:, column].mean()), 3
                    ),
                }
                print(key, figures[key], flush=True)
    return figures


def held_rollout(policy, planning, qpos, qvel, target, mask, steps: int):
    """``policy`` run for ``steps`` steps under one fixed target and mask (B, k)."""
    return rollout(
        policy,
        planning.env,
        qpos,
        qvel,
        np.repeat(target[:, None], steps, 1),
        np.repeat(mask[:, None], steps, 1),
    )


def execution(policy, data, planning, steps: int = 96, n: int = 6) -> dict:
    names = list(planning.attributes)
    k, column = len(names), names.index("speed")
    qpos, qvel = initial_states(data, np.random.default_rng(1), n)
    qpos, qvel = np.concatenate([qpos, qpos]), np.concatenate([qvel, qvel])
    target = np.full((2 * n, k), 0.5, np.float32)
    target[:n, column], target[n:, column] = 0.1, 0.9
    mask = np.zeros((2 * n, k), np.float32)
    mask[:, column] = 1
    runs = held_rollout(policy, planning, qpos, qvel, target, mask, steps)
    speed = runs.qvel[:, 32:, 1].mean(axis=1)  # root x velocity, m/s
    return {
        "speed_at_0.1": round(float(speed[:n].mean()), 3),
        "speed_at_0.9": round(float(speed[n:].mean()), 3),
    }


def dataset_windows(data, planning, n: int):
    """``n`` dataset windows (the same for a given n), each conditioned on its
    own strengths: steps (n, H), first observations, first actions, targets
    and masks."""
    ids = np.random.default_rng(2).choice(planning.n_windows, n, replace=False)
    steps = planning.window_steps(ids)  # (n, H)
    target = planning.strengths[ids].astype(np.float32)  # (n, k)
    mask = np.tile(planning.labelled.astype(np.float32), (n, 1))  # (n, k)
    first = steps[:, 0]
    return steps, data.observations[first], data.actions[first], target, mask


def actions(policies: dict, data, planning, idm, n: int = 64) -> dict:
    """Mean squared error of the first action against the dataset's, per policy."""
    steps, observations, truth, target, mask = dataset_windows(data, planning, n)
    scale = np.maximum(np.abs(planning.action_low), np.abs(planning.action_high))

    def error(predicted) -> float:
        return round(float((((predicted - truth) / scale) ** 2).mean()), 4)

    figures = {}
    for name, policy in policies.items():
        policy.reset(n)
        figures[name] = error(policy.act(observations, target, mask))
    figures["inverse dynamics (dataset next state)"] = error(
        idm.predict(observations, data.observations[steps[:, 1]])
    )
    figures["dataset mean action"] = error(data.actions.mean(axis=0))
    return figures


def upright(policies: dict, data, planning, steps: int = 96, n: int = 16) -> dict:
    """Share of trials upright every 16 steps, per policy (same starts)."""
    rng = np.random.default_rng(3)
    qpos, qvel = initial_states(data, rng, n)
    target, mask = planning.random_preferences(rng, n)
    figures = {}
    for name, policy in policies.items():
        runs = held_rollout(policy, planning, qpos, qvel, target, mask, steps)
        shares = []
        for t in range(0, steps + 1, 16):
            standing = walker_upright(segment_quantities(planning.env, runs.qpos[:, t]))
            shares.append(round(float(standing.mean()), 3))
        figures[name] = dict(zip(range(0, steps + 1, 16), shares, strict=True))
        print("upright", name, figures[name], flush=True)
    return figures


# A start in one of Walker's low, fast gaits: torso under the top of the lowest
# of the README's 6 torso-height bins (0.8-1.2 m) at over a third of its speed
# range (0-3 m/s).
LOW_TORSO = 0.8 + 0.4 / 6  # m
FAST = 1.0  # m/s


def low_fast(height, speed):
    """Whether torso heights (m) and forward speeds (m/s) are a low, fast gait."""
    return (np.asarray(height) < LOW_TORSO) & (np.asarray(speed) > FAST)


def by_start_gait(
    height: np.ndarray, speed: np.ndarray, fell: np.ndarray, ended: np.ndarray
) -> dict:
    """Trials (n,) split by whether they start low and fast: counts of each
    part's trials, those that were ever fallen and those that ended fallen."""
    starts_low_fast = low_fast(height, speed)
    fell, ended = np.asarray(fell, bool), np.asarray(ended, bool)
    return {
        part: {
            "trials": int(rows.sum()),
            "fell": int(fell[rows].sum()),
            "ended_fallen": int(ended[rows].sum()),
        }
        for part, rows in (("low_fast", starts_low_fast), ("rest", ~starts_low_fast))
    }


def teacher_falls_by_gait(data, env: str) -> dict:
    """The data's rewound falls per 1,000 steps, its episodes split by their
    mean torso height and forward speed as `by_start_gait` splits starts."""
    rewinds_of = {
        e["index"]: int(e.get("rewinds", 0)) for e in data.metadata.get("episodes", [])
    }
    parts = {"low_fast": [0, 0, 0], "rest": [0, 0, 0]}  # episodes, steps, rewinds
    for start, end in episode_bounds(data):
        height = segment_quantities(env, data.qpos[start:end])["torso_z"].mean()
        speed = forward_velocity(env, data.qvel[start:end]).mean()
        part = parts["low_fast" if low_fast(height, speed) else "rest"]
        part[0] += 1
        part[1] += end - start
        part[2] += rewinds_of.get(int(data.episode_ids[start]), 0)
    return {
        name: {
            "episodes": episodes,
            "steps": steps,
            "rewinds": rewinds,
            "per_1000": round(1000 * rewinds / max(steps, 1), 2),
        }
        for name, (episodes, steps, rewinds) in parts.items()
    }


SECTIONS = ("generation", "execution", "actions", "upright", "smoothness")
OPTIONAL_SECTIONS = ("matching",)


def matching(policies: dict, data, planning, scorer, *, trials: int, seed: int):
    """Each policy's area under both judges, on the same matching trials."""
    judges = [
        ASMJudge(scorer, planning.labelled),
        ScriptJudge(data, planning, seed=0),
    ]
    # matching_trials draws its starts first from a generator of this seed.
    qpos0, qvel0 = initial_states(data, np.random.default_rng(seed), trials)
    height = segment_quantities(planning.env, qpos0)["torso_z"]
    speed = forward_velocity(planning.env, qvel0)
    figures = {}
    for name, policy in policies.items():
        if isinstance(policy, AlignDiffPlanner):
            policy.reset_timings()
        run = matching_trials(
            policy, data, planning, judges, MatchingSettings(n_trials=trials),
            seed=seed, progress=True,
        )  # fmt: skip
        figures[name] = {
            **{judge: round(area, 4) for judge, area in run.areas.items()},
            "decisions_per_second": round(run.decisions_per_second, 1),
            # Trials whose last state is fallen, as the results table counts.
            "ended_fallen": run.fallen_share,
            # The same trials by the gait they start in, and the step at
            # which each that went under the fall rule first did.
            "by_start_gait": by_start_gait(
                height, speed, run.fell_at >= 0, run.ended_fallen
            ),
            "first_fallen_steps": sorted(int(t) for t in run.fell_at if t >= 0),
        }
        if isinstance(policy, AlignDiffPlanner):
            # Shares of the plans made: chosen with a fallen planned state,
            # and made where every candidate had one.
            timings = policy.timings
            for key in ("fallen_plans", "all_fallen"):
                share = getattr(timings, key) / max(timings.plans, 1)
                figures[name][key] = round(share, 4)
            if timings.simulated:
                # With the physics check: candidates that fell in the simulator.
                share = timings.simulated_falls / timings.simulated
                figures[name]["simulated_falls"] = round(share, 4)
                # ... and the plans ranked on near falls (``physics_alarm``).
                figures[name]["alarms"] = round(timings.alarms / timings.plans, 4)
                # ... and those that drew more candidates (``physics_retries``).
                figures[name]["retries"] = round(timings.retries / timings.plans, 4)
        print(name, figures[name], flush=True)
    return figures


def smoothness(trained, scorer, data, planning, n: int = 32) -> dict:
    """Step sizes of sampled plans against the dataset's (see section 5)."""
    steps, observations, truth, target, mask = dataset_windows(data, planning, n)
    std = trained.obs_std

    def jumps(states) -> tuple[float, float]:
        step = ((np.diff(states, axis=1) / std) ** 2).mean()
        first = (((states[:, 1] - states[:, 0]) / std) ** 2).mean()
        return round(float(step), 3), round(float(first), 3)

    step, first = jumps(data.observations[steps])
    figures = {"dataset": {"step": step, "first_step": first}}
    samplers = {
        "ddim 10": dict(sampler="ddim", steps=10),
        "ddim 50": dict(sampler="ddim", steps=50),
        "dpm 3": dict(sampler="dpm", steps=3),
    }
    for name, values in samplers.items():
        settings = PlannerSettings(n_candidates=2, guidance=0.0, seed=0, **values)
        planner = AlignDiffPlanner(trained, scorer, settings)
        planner.reset(n)
        actions = planner.act(observations, target, mask)
        step, first = jumps(planner.last_plans().observations)
        error = round(float(((actions - truth) ** 2).mean()), 4)
        figures[name] = {"step": step, "first_step": first, "action_error": error}
        print("smoothness", name, figures[name], flush=True)
    return figures


def settings_text(text: str) -> dict:
    """``"noise_scale=0.5,elites=8"`` -> PlannerSettings overrides."""
    try:
        values = read_assignments(filter(None, text.split(",")), "a setting")
        PlannerSettings(**values)
    except (TypeError, ValueError) as error:
        raise argparse.ArgumentTypeError(f"{text!r}: {error}") from None
    return values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, type=Path)
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--diffuser",
        type=Path,
        help="another diffusion checkpoint for the same run (default: the run's)",
    )
    parser.add_argument(
        "--base",
        type=settings_text,
        default="n_candidates=32,sampler=ddim,steps=5,actions_per_plan=4",
        help="AlignDiff's planner settings, NAME=VALUE,...",
    )
    parser.add_argument(
        "--variant",
        type=settings_text,
        action="append",
        default=[],
        help="more AlignDiff settings over --base for sections 3, 4 and 6",
    )
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=SECTIONS + OPTIONAL_SECTIONS,
        default=SECTIONS,
    )
    parser.add_argument("--trials", type=int, default=32, help="matching trials")
    parser.add_argument(
        "--seed", type=int, default=0, help="matching seed (a tuning seed, 0-99)"
    )
    parser.add_argument(
        "--final",
        action="store_true",
        help="allow a reporting seed (100 and up): the one final check, not screening",
    )
    args = parser.parse_args()
    try:
        check_screening_seeds([args.seed], final=args.final)
    except ValueError as error:
        parser.error(str(error))
    torch.set_num_threads(args.threads)
    data, planning, run_scorer = load_run_inputs(args.dataset, args.run)
    if planning.env != "walker":
        raise SystemExit("the execution check reads Walker's root x velocity")
    scorer = Recording(run_scorer)
    trained = load_diffuser(args.diffuser or model_checkpoint(args.run, "AlignDiff"))
    idm = inverse_dynamics_for(planning, args.run, seed=0, progress=True)
    fast = {"seed": 0, **args.base}
    policies = {
        # The base as given (plan actions unless --base names another source).
        "AlignDiff (base)": AlignDiffPlanner(
            trained, scorer, PlannerSettings(**fast), inverse_dynamics=idm
        ),
        "AlignDiff (inverse dynamics)": AlignDiffPlanner(
            trained,
            scorer,
            PlannerSettings(**{**fast, "action_source": "inverse_dynamics"}),
            inverse_dynamics=idm,
        ),
        "GC": baseline_policy(load_baseline(model_checkpoint(args.run, "GC"))),
    }
    result = {"settings": fast, "variants": args.variant}
    if "generation" in args.sections:
        result["generation"] = generation(trained, scorer, data, planning)
    if "execution" in args.sections:
        result["execution"] = {}
        for name, policy in policies.items():
            result["execution"][name] = execution(policy, data, planning)
            print(name, result["execution"][name], flush=True)
    n = fast["n_candidates"]
    chosen = {
        "GC": policies["GC"],
        "AlignDiff (base)": policies["AlignDiff (base)"],
        f"AlignDiff (elites {n})": AlignDiffPlanner(
            trained,
            run_scorer,
            PlannerSettings(**{**fast, "elites": n}),
            inverse_dynamics=idm,
        ),
    }
    for variant in args.variant:
        name = ",".join(f"{key}={value}" for key, value in variant.items())
        chosen[f"AlignDiff ({name})"] = AlignDiffPlanner(
            trained,
            run_scorer,
            PlannerSettings(**{**fast, **variant}),
            inverse_dynamics=idm,
        )
    if "actions" in args.sections:
        result["actions"] = actions(chosen, data, planning, idm)
        print("actions", result["actions"], flush=True)
    if "upright" in args.sections:
        result["upright"] = upright(chosen, data, planning)
    if "smoothness" in args.sections:
        result["smoothness"] = smoothness(trained, run_scorer, data, planning)
    if "matching" in args.sections:
        screened = {k: v for k, v in chosen.items() if k != f"AlignDiff (elites {n})"}
        result["matching"] = matching(
            screened, data, planning, run_scorer, trials=args.trials, seed=args.seed
        )
        result["teacher_falls_by_gait"] = teacher_falls_by_gait(data, planning.env)
    result["inverse_dynamics"] = idm.metrics
    print(json.dumps(result))


if __name__ == "__main__":
    main()
