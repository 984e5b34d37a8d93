"""Does the planner's conditioning survive execution in the simulator?

Two measurements on a finished evaluation run (``--run``, the job folder of
``manage.py evaluate``) and its dataset:

1. generation: from 8 dataset states, the attribute model's strengths of the
   N = 32 candidate plans for target 0.1 and 0.9 of speed and torso height
   (mask on that attribute only), unguided (w = 0) and guided (the env's w);
2. execution: 6 start states run for 96 steps with speed targets 0.1 and 0.9;
   the forward speed (m/s, qvel of the root's x slide) after the first 32
   steps, for AlignDiff with the plan's actions, AlignDiff with the inverse
   dynamics model (trained into the run folder when missing) and GC.

Prints one JSON line at the end. About 10 minutes on 2 CPU cores.

    .venv/bin/python benchmarks/plan_diagnosis.py --run var/media/jobs/<job> \\
        --dataset var/datasets/<file>.h5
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
from learning.diffusion import load_diffuser  # noqa: E402
from learning.evaluation import initial_states, rollout  # noqa: E402
from learning.experiment import (  # noqa: E402
    inverse_dynamics_for,
    load_run_inputs,
    model_checkpoint,
)
from learning.planner import AlignDiffPlanner, PlannerSettings  # noqa: E402
from learning.samplers import default_guidance  # noqa: E402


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


def execution(policy, data, planning, steps: int = 96, n: int = 6) -> dict:
    names = list(planning.attributes)
    k, column = len(names), names.index("speed")
    qpos, qvel = initial_states(data, np.random.default_rng(1), n)
    qpos, qvel = np.concatenate([qpos, qpos]), np.concatenate([qvel, qvel])
    target = np.full((2 * n, k), 0.5, np.float32)
    target[:n, column], target[n:, column] = 0.1, 0.9
    mask = np.zeros((2 * n, k), np.float32)
    mask[:, column] = 1
    runs = rollout(
        policy,
        planning.env,
        qpos,
        qvel,
        np.repeat(target[:, None], steps, 1),
        np.repeat(mask[:, None], steps, 1),
    )
    speed = runs.qvel[:, 32:, 1].mean(axis=1)  # root x velocity, m/s
    return {
        "speed_at_0.1": round(float(speed[:n].mean()), 3),
        "speed_at_0.9": round(float(speed[n:].mean()), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, type=Path)
    parser.add_argument("--dataset", required=True, type=Path)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data, planning, run_scorer = load_run_inputs(args.dataset, args.run)
    if planning.env != "walker":
        raise SystemExit("the execution check reads Walker's root x velocity")
    scorer = Recording(run_scorer)
    trained = load_diffuser(model_checkpoint(args.run, "AlignDiff"))
    idm = inverse_dynamics_for(planning, args.run, seed=0, progress=True)
    fast = dict(n_candidates=32, sampler="ddim", steps=5, actions_per_plan=4, seed=0)
    policies = {
        "AlignDiff (plan actions)": AlignDiffPlanner(
            trained, scorer, PlannerSettings(**fast)
        ),
        "AlignDiff (inverse dynamics)": AlignDiffPlanner(
            trained,
            scorer,
            PlannerSettings(**fast, action_source="inverse_dynamics"),
            inverse_dynamics=idm,
        ),
        "GC": baseline_policy(load_baseline(model_checkpoint(args.run, "GC"))),
    }
    result = {"generation": generation(trained, scorer, data, planning)}
    result["execution"] = {}
    for name, policy in policies.items():
        result["execution"][name] = execution(policy, data, planning)
        print(name, result["execution"][name], flush=True)
    result["inverse_dynamics"] = idm.metrics
    print(json.dumps(result))


if __name__ == "__main__":
    main()
