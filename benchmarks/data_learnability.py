"""Can a policy learn the dataset's actions? Measures of a behaviour dataset.

The planner and the baselines learn from the behaviour data alone; when the
actions are noisy given the state, every learnt policy inherits that noise.
For each dataset (an HDF5 file with ``--dataset``, or small fresh Walker
datasets made by the sampling MPC with ``--generate
TEMPERATURE[:SAMPLES[:NOISE_STD]]``, e.g. ``0:32`` for the demo's predictive
sampling and ``0.1:32`` for an MPPI average; unnamed settings keep the
Walker preset's, 32 samples and noise 0.3):

* ``fallen``: share of steps with the torso below 0.6 m;
* ``action_change``: mean |a_t+1 - a_t| (actions in [-1, 1]);
* ``bc_unexplained`` / ``idm_unexplained``: held-out mean squared error over
  the action variance of an MLP a = f(s) (behaviour cloning) of the recorded
  actions and of an MLP a = f(s, s') (inverse dynamics) of the executed ones
  (they differ in a dataset made with action noise:
  `learning.data.generate.executed_actions`); every 8th 50-step chunk is held
  out. 1 is no better than the mean action;
* ``replay_error``: largest |qpos| difference after replaying 50 executed
  actions from each of 50 recorded states (millimetres at most when the data
  is consistent with the simulator: float rounding grows along a contact-rich
  run; a misaligned action column gives errors of the size of the motion);
* ``action_singular_values``: median singular values of the Jacobian of the
  next observation with respect to the action (finite differences, 50
  states): small ones mean directions of the action that one step barely
  shows, which no inverse dynamics model can recover;
* ``bc_trial_fall_share`` / ``bc_speed_error``: the same behaviour cloning
  in closed loop, the measure a planner that imitates the data is held to.
  An MLP a = f(s, the targets the generator asked for at s) fitted on the
  recorded actions runs the robot for the evaluation's 192 steps (4.8 s)
  from ``--trials`` upright recorded states (drawn among those with 192
  steps of their episode ahead), asked at every step what the data asked
  there, without rewinds: the share of those trials with a fallen step (the
  data's fall rule) and the mean |achieved - asked| forward speed (the ask
  capped at 3 m/s, the coverage range). Datasets whose metadata names no
  modes (imported ones) print null;
* ``teacher_trial_fall_share`` / ``teacher_speed_error``: the same trials
  run by the controller that generated the data (its planner settings and
  cost weights as the metadata records them), cold-started as after one of
  the generator's rewinds and never rewound: what the data's teacher
  achieves without its rewinds, the bound on what imitating it can achieve
  (null without recorded modes or settings). A trial takes 5 s on one core
  with the Walker preset, 10 s with 64 MPPI samples over 1 s.

Ends with one JSON line: ``{"datasets": [{"name": ..., ...}, ...]}``. About
3 minutes per generated 8,000-step dataset and 1 per measured one on 2 cores,
plus about half a minute for the closed-loop clone and 2-4 minutes for 48
teacher trials with ``--workers 2``.

    .venv/bin/python benchmarks/data_learnability.py \\
        --dataset var/datasets/walker-50k.h5 --generate 0:32 0.1:32
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.data_quality import jerk  # noqa: E402
from learning.data.attributes import (  # noqa: E402
    FALL_TESTS,
    WALKER_FALL_HEIGHT,
    segment_attributes,
)
from learning.data.behaviours import (  # noqa: E402
    MODE_RANGES,
    PLANNER_PRESETS,
    BehaviourMode,
    MPCController,
    PlannerConfig,
    behaviour_modes,
)
from learning.data.datasets import concatenate, load_dataset  # noqa: E402
from learning.data.envs import make_env  # noqa: E402
from learning.data.generate import (  # noqa: E402
    DEFAULT_MODE_COUNTS,
    executed_actions,
    plan_episodes,
    run_episode,
)
from learning.data.quantities import segment_quantities  # noqa: E402
from learning.evaluation.trials import DEFAULT_TRIAL_STEPS  # noqa: E402

CHUNK = 50  # steps per held-out chunk
TRIAL_STEPS = DEFAULT_TRIAL_STEPS["walker"]  # control steps of an evaluation trial
SPEED_RANGE = 3.0  # m/s, the top of the coverage report's speed range
MODE_FIELDS = ("target_speed", "target_height", "target_stride", "asymmetry")


def _episode(args):
    changes, spec = args
    config = dataclasses.replace(PLANNER_PRESETS["walker"], **changes)
    return run_episode("walker", spec, config=config)


def mpc_setting(setting: str) -> dict:
    """``"T:N[:SIGMA]"`` -> PlannerConfig changes (temperature, samples, noise)."""
    parts = setting.split(":")
    try:
        if not 1 <= len(parts) <= 3:
            raise ValueError
        changes = {"temperature": float(parts[0])}
        if len(parts) > 1:
            changes["n_samples"] = int(parts[1])
        if len(parts) > 2:
            changes["noise_std"] = float(parts[2])
    except ValueError:
        raise SystemExit(
            "--generate takes TEMPERATURE[:SAMPLES[:NOISE_STD]], e.g. 0.1:32 or "
            f"0.1:64:0.2; got {setting!r}"
        ) from None
    return changes


def generated(setting: str, steps: int, workers: int):
    changes = mpc_setting(setting)
    specs = plan_episodes("walker", total_steps=steps, episode_steps=500, seed=0)
    jobs = [(changes, spec) for spec in specs]
    with Pool(workers) as pool:
        parts = list(
            tqdm(pool.imap(_episode, jobs), total=len(jobs), desc=f"MPC {setting}")
        )
    data = concatenate(parts)
    data.metadata["generator"] = parts[0].metadata["generator"]
    # The modes asked for, as a merged dataset records them (`step_modes`).
    data.metadata["episodes"] = [
        {"mode": part.metadata["mode"], "steps": part.n_steps} for part in parts
    ]
    return data


class _Fit:
    """An MLP from standardised inputs to targets, fitted by Adam on ``rows``."""

    def __init__(self, inputs: np.ndarray, targets: np.ndarray, rows, steps: int):
        torch.manual_seed(0)
        rng = np.random.default_rng(0)
        self.mean, self.std = inputs.mean(axis=0), inputs.std(axis=0) + 1e-6
        x = torch.as_tensor((inputs - self.mean) / self.std, dtype=torch.float32)
        y = torch.as_tensor(targets, dtype=torch.float32)
        self.network = torch.nn.Sequential(
            torch.nn.Linear(x.shape[1], 256),
            torch.nn.Mish(),
            torch.nn.Linear(256, 256),
            torch.nn.Mish(),
            torch.nn.Linear(256, y.shape[1]),
        )
        optimizer = torch.optim.Adam(self.network.parameters(), lr=1e-3)
        for _ in range(steps):
            batch = torch.as_tensor(rng.choice(rows, 256))
            loss = ((self.network(x[batch]) - y[batch]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

    @torch.no_grad()
    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor((inputs - self.mean) / self.std, dtype=torch.float32)
        return self.network(x).numpy()


def unexplained(inputs: np.ndarray, targets: np.ndarray, steps: int = 3000) -> float:
    """Held-out MSE / variance of an MLP fitted on the other chunks."""
    held = (np.arange(len(inputs)) // CHUNK) % 8 == 0
    fit = _Fit(inputs, targets, np.flatnonzero(~held), steps)
    error = ((fit(inputs[held]) - targets[held]) ** 2).mean()
    return round(float(error / targets[held].var(axis=0).mean()), 3)


def step_modes(data) -> list[dict] | None:
    """The mode the generator asked for at each step (None: not recorded)."""
    episodes = data.metadata.get("episodes")
    if not episodes:
        return None
    named = {
        m.name: m.to_dict()
        for m in behaviour_modes("walker", DEFAULT_MODE_COUNTS["walker"])
    }
    named.update({e["mode"]["name"]: e["mode"] for e in episodes})
    modes: list[dict] = []
    for episode in episodes:
        schedule = episode.get("mode_schedule") or [
            {"start": 0, "mode": episode["mode"]["name"]}
        ]
        ends = [part["start"] for part in schedule[1:]] + [episode["steps"]]
        for part, end in zip(schedule, ends, strict=True):
            if part["mode"] not in named:
                raise SystemExit(
                    f"mode {part['mode']!r} of the data is not a Walker mode"
                )
            modes += [named[part["mode"]]] * (end - part["start"])
    if len(modes) != data.n_steps:
        return None  # the metadata does not describe these rows
    return modes


def _targets(mode: dict) -> np.ndarray:
    """A mode's targets scaled to about [0, 1] by the generator's ranges."""
    values = []
    for name in MODE_FIELDS:
        low, high = MODE_RANGES["walker"][name]
        values.append((mode[name] - low) / (high - low))
    return np.asarray(values, np.float32)


def _trial_starts(data, trials: int) -> np.ndarray:
    """Starts as the evaluation's: upright recorded states with a trial's length
    of their episode ahead (the same ``trials`` for every measure)."""
    ids = data.episode_ids
    ahead = np.flatnonzero(ids[:-TRIAL_STEPS] == ids[TRIAL_STEPS:])
    ahead = ahead[~FALL_TESTS["walker"](data.observations[ahead])]
    if not len(ahead):
        raise SystemExit(f"no episode of the data runs {TRIAL_STEPS} steps")
    return np.sort(
        np.random.default_rng(0).choice(ahead, min(trials, len(ahead)), replace=False)
    )


def _trial(env, qpos, qvel, modes: list[dict], act) -> tuple[bool, float]:
    """Run ``act(observation, t)`` from the state (qpos, qvel) for a trial
    without rewinds, ``modes[t]`` asked at step t: (fell, |achieved - asked|
    forward speed)."""
    fallen = FALL_TESTS["walker"]
    observation = env.set_state(qpos, qvel)
    states, falls = [env.state()], False
    for t in range(TRIAL_STEPS):
        observation, _, done = env.step(act(observation, t))
        states.append(env.state())
        falls = falls or done or bool(fallen(observation[None])[0])
        if done:
            break
    qpos, qvel = (np.asarray(column) for column in zip(*states, strict=True))
    speed = segment_attributes("walker", qpos, qvel, env.control_timestep)["speed"]
    asked = [min(m["target_speed"], SPEED_RANGE) for m in modes[: t + 1]]
    return falls, abs(speed - float(np.mean(asked)))


def _summary(prefix: str, results: list[tuple[bool, float]]) -> dict:
    fell, errors = zip(*results, strict=True)
    return {
        f"{prefix}_trial_fall_share": round(float(np.mean(fell)), 3),
        f"{prefix}_speed_error": round(float(np.mean(errors)), 3),
    }


def closed_loop(data, *, fit_steps: int = 6000, trials: int = 16) -> dict:
    """Behaviour cloning of the recorded actions, run on the robot (docstring)."""
    modes = step_modes(data)
    if modes is None:
        return {"bc_trial_fall_share": None, "bc_speed_error": None}
    targets = np.stack([_targets(mode) for mode in modes])
    inputs = np.concatenate([data.observations, targets], axis=1)
    fit = _Fit(inputs, data.actions, np.arange(data.n_steps), fit_steps)
    env = make_env("walker")

    results = []
    for start in _trial_starts(data, trials):

        def act(observation, t, start=start):
            return fit(np.concatenate([observation, targets[start + t]])[None])[0]

        window = modes[start : start + TRIAL_STEPS]
        results.append(_trial(env, data.qpos[start], data.qvel[start], window, act))
    return _summary("bc", results)


def _teacher_trial(args) -> tuple[bool, float]:
    qpos, qvel, modes, generator, seed = args
    env = make_env("walker")
    config = PlannerConfig.from_dict(generator["planner"])
    controller = MPCController(
        env,
        BehaviourMode.from_dict(modes[0]),
        config=config,
        seed=seed,
        cost=generator.get("cost_weights"),
    )

    def act(observation, t):
        controller.mode = BehaviourMode.from_dict(modes[t])
        return controller.act()

    try:
        return _trial(env, qpos, qvel, modes, act)
    finally:
        controller.close()


def teacher_closed_loop(data, *, trials: int = 16, workers: int = 2) -> dict:
    """The generator's own controller (its stored planner settings and cost
    weights) from the clone's starts, cold-started as after a rewind and never
    rewound: how much of the data's standing is the controller's own."""
    modes = step_modes(data)
    generator = data.metadata.get("generator") or {}
    if modes is None or "planner" not in generator:
        return {"teacher_trial_fall_share": None, "teacher_speed_error": None}
    jobs = [
        (
            data.qpos[start],
            data.qvel[start],
            modes[start : start + TRIAL_STEPS],
            generator,
            int(start),
        )
        for start in _trial_starts(data, trials)
    ]
    with Pool(workers) as pool:
        results = list(
            tqdm(pool.imap(_teacher_trial, jobs), total=len(jobs), desc="teacher")
        )
    return _summary("teacher", results)


def measure(
    name: str,
    data,
    *,
    fit_steps: int = 3000,
    states: int = 50,
    trials: int = 16,
    workers: int = 2,
) -> dict:
    ids = data.episode_ids
    # What the simulator ran: with action noise (DART) not the recorded action.
    executed = executed_actions(data)
    ran = data.actions if executed is None else executed
    same = ids[:-1] == ids[1:]  # (N-1,) step t+1 follows t
    torso = segment_quantities("walker", data.qpos)["torso_z"]
    env = make_env("walker")
    rng = np.random.default_rng(0)
    replay, singular = [], []
    for start in rng.integers(0, data.n_steps - CHUNK - 1, size=states):
        if ids[start] != ids[start + CHUNK]:
            continue
        env.set_state(data.qpos[start], data.qvel[start])
        for t in range(CHUNK):
            env.step(ran[start + t])
        replay.append(np.abs(env.state()[0] - data.qpos[start + CHUNK]).max())
        action = ran[start].astype(np.float64)

        def next_observation(a, start=start):
            env.set_state(data.qpos[start], data.qvel[start])
            return env.step(a)[0].astype(np.float64)

        base = next_observation(action)
        columns = [
            (next_observation(action + 1e-3 * e) - base) / 1e-3
            for e in np.eye(len(action))
        ]
        singular.append(np.linalg.svd(np.stack(columns, 1), compute_uv=False))
    if not replay:
        raise SystemExit(
            f"{name}: no episode of the {states} sampled starts runs {CHUNK} steps "
            "on; the replay needs longer episodes"
        )
    pairs = np.concatenate([data.observations[:-1], data.observations[1:]], axis=1)
    result = {
        "name": name,
        "steps": int(data.n_steps),
        "fallen": round(float((torso < WALKER_FALL_HEIGHT).mean()), 3),
        "action_change": round(jerk(data), 3),
        "bc_unexplained": unexplained(data.observations, data.actions, fit_steps),
        "idm_unexplained": unexplained(pairs[same], ran[:-1][same], fit_steps),
        "replay_error": float(np.max(replay)),
        "action_singular_values": np.round(np.median(singular, axis=0), 3).tolist(),
        **closed_loop(data, fit_steps=2 * fit_steps, trials=trials),
        **teacher_closed_loop(data, trials=trials, workers=workers),
    }
    print(result, flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, nargs="*", default=[])
    parser.add_argument("--generate", nargs="*", default=[], metavar="T:N")
    parser.add_argument("--steps", type=int, default=8000, help="per generated set")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--trials", type=int, default=16, help="closed-loop trials from data states"
    )
    args = parser.parse_args()
    if args.trials < 1:
        parser.error(f"--trials must be >= 1, got {args.trials}")
    if not args.dataset and not args.generate:
        raise SystemExit("give --dataset FILE and/or --generate TEMPERATURE:SAMPLES")
    torch.set_num_threads(args.threads)
    results = []
    for path in args.dataset:
        data = load_dataset(path)
        if data.env != "walker":
            raise SystemExit(f"{path}: a {data.env} dataset; this measures Walker")
        results.append(
            measure(str(path), data, trials=args.trials, workers=args.workers)
        )
    for setting in args.generate:
        data = generated(setting, args.steps, args.workers)
        results.append(
            measure(f"mpc {setting}", data, trials=args.trials, workers=args.workers)
        )
    print(json.dumps({"datasets": results}))


if __name__ == "__main__":
    main()
