"""Does the planner's inverse dynamics model reproduce the step it is asked for?

The planner executes f(s_t, planned s_t+1). In a dataset generated with
action noise (DART: the simulator ran the controller's action plus noise, the
row records the controller's), the recorded action is not what moved the
robot from s_t to s_t+1; the executed one is drawn again from the episode's
seed (`learning.data.generate.executed_actions`). This trains the model both ways
on the same steps (``labels`` "recorded" and "executed", the settings of
`InverseDynamicsConfig` otherwise) and, on held-out transitions of the
dataset, puts the simulator in s_t, runs the model's action and compares the
observation it reaches with the dataset's s_t+1:

* ``next_state_error``: mean |reached - s_t+1| in units of each observation
  dimension's standard deviation (0: the model reproduces the step);
* ``held_out_mse``: the model's own held-out error against its labels.

For reference, the same error of running the recorded action (``recorded``)
and the executed one (``executed``, float rounding only). Ends with one JSON
line ``{"dataset": ..., "steps": ..., "reference": {...}, "models": {...}}``.
About 4 minutes on 2 cores at the default 20,000 training steps.

    .venv/bin/python benchmarks/inverse_dynamics.py --dataset var/datasets/walker-dart.h5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from learning.data.datasets import load_dataset  # noqa: E402
from learning.data.envs import make_env  # noqa: E402
from learning.models.inverse_dynamics import InverseDynamicsConfig
from learning.models.policy import PlanningData  # noqa: E402
from learning.models.relabel import StrengthLabels  # noqa: E402
from learning.models.train_inverse_dynamics import (
    split_transitions,
    train_inverse_dynamics,
)

SEED = 0  # of both models' training and held-out split


def _steps_data(data) -> PlanningData:
    """The dataset's steps as the run's `PlanningData` makes them (observation
    statistics, action bounds, executed actions), with one dummy window: the
    model needs no strengths."""
    none = np.zeros((1, 0), np.float32)
    labels = StrengthLabels(
        window_starts=np.zeros(1, np.int64),
        raw=none,
        normalised=none,
        std=none,
        raw_min=np.zeros(0, np.float32),
        raw_max=np.zeros(0, np.float32),
        labelled=np.zeros(0, bool),
        attributes=(),
        horizon=1,
        stride=1,
        model_version="",
        dataset_sha256="",
        env=data.env,
    )
    return PlanningData.from_labels(data, labels)


def measure(data, *, steps: int, checks: int, held_out: float | None = None) -> dict:
    """The figures above for dataset ``data`` (BehaviourData)."""
    planning = _steps_data(data)
    executed = planning.executed_actions
    if executed is None:
        raise ValueError(
            "the dataset's episodes do not match a generator's metadata, so the "
            "executed actions are unknown"
        )
    base = InverseDynamicsConfig(steps=steps)
    if held_out is not None:
        base = dataclasses.replace(base, held_out=held_out)
    # The steps both models hold out (the same seed, so the same split).
    held, _ = split_transitions(planning, base.held_out, np.random.default_rng(SEED))
    held = held[:checks]
    env = make_env(data.env)
    std = planning.obs_std

    def next_state_error(actions: np.ndarray, desc: str) -> float:
        errors = []
        for t, action in zip(tqdm(held, desc=desc), actions, strict=True):
            env.set_state(data.qpos[t], data.qvel[t])
            reached, _, _ = env.step(action)
            errors.append(np.abs((reached - planning.observations[t + 1]) / std).mean())
        return round(float(np.mean(errors)), 5)

    reference = {
        "recorded": next_state_error(planning.actions[held], "recorded actions"),
        "executed": next_state_error(executed[held], "executed actions"),
    }
    models = {}
    for labels in ("recorded", "executed"):
        config = dataclasses.replace(base, labels=labels)
        idm = train_inverse_dynamics(planning, config, seed=SEED, progress=True)
        predicted = idm.predict(
            planning.observations[held], planning.observations[held + 1]
        )
        models[labels] = {
            "next_state_error": next_state_error(predicted, f"model ({labels})"),
            "held_out_mse": round(idm.metrics["held_out_mse"], 5),
            "seconds": idm.metrics["seconds"],
        }
    generator = data.metadata.get("generator", {})
    return {
        "action_noise": generator.get("action_noise"),
        "steps": steps,
        "checks": len(held),
        "reference": reference,
        "models": models,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", required=True, help="a generated HDF5 dataset")
    parser.add_argument(
        "--steps", type=int, default=InverseDynamicsConfig().steps, help="training"
    )
    parser.add_argument("--checks", type=int, default=1000, help="held-out steps")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:
        result = measure(
            load_dataset(args.dataset), steps=args.steps, checks=args.checks
        )
    except ValueError as error:
        raise SystemExit(f"{args.dataset}: {error}") from None
    print(json.dumps({"dataset": str(args.dataset), **result}))


if __name__ == "__main__":
    main()
