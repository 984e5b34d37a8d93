"""Generate behaviour datasets: a plan of MPC episodes, run as resumable shards.

A dataset is planned as a list of `EpisodeSpec`s cycling through the
environment's behaviour modes. Each episode is one shard file
(`<out>.parts/episode_00042.h5`, written atomically), so a killed run resumes
where it stopped and a large run can be spread over Celery workers (one
`generate_shard` per task, then `merge_shards`).

    data = generate_dataset("walker", total_steps=50_000, out_path="walker.h5",
                            workers=2)

`workers` > 1 uses a pool of *spawned* processes: a script calling it needs
the usual `if __name__ == "__main__":` guard, and it cannot run inside a
daemonic process (a Celery prefork worker); there, call `generate_shard`
once per task instead.
"""

from __future__ import annotations

import contextlib
import json
import math
import multiprocessing
import os
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from tqdm import tqdm

from learning.data.attributes import FALL_TESTS
from learning.data.behaviours import (
    COSTS,
    PLANNER_PRESETS,
    BehaviourMode,
    MPCController,
    PlannerConfig,
    behaviour_modes,
    cost_weights,
)
from learning.data.datasets import (
    BehaviourData,
    DatasetError,
    concatenate,
    episode_bounds,
    load_dataset,
    save_dataset,
)
from learning.data.envs import Env, check_env_name, make_env

GENERATOR_NAME = "mpc-predictive-sampling"

# Modes a plan cycles through, as many as the paper trained policies for
# (32 SAC policies for Walker, 40 for Humanoid); Hopper's PPO agents are
# matched by the Walker count.
DEFAULT_MODE_COUNTS = {"walker": 32, "hopper": 32, "humanoid": 40}

# Root joint and component whose qpos entry is the robot's height.
_ROOT_HEIGHT = {"walker": ("rootz", 0), "hopper": ("rootz", 0), "humanoid": ("root", 2)}
# Joint angles of dm_control's random reset are scaled by this so that the
# robot starts upright with a seed-dependent posture instead of lying down
# (the one-legged hopper only keeps its balance from a nearly straight leg).
_START_POSTURE_SCALE = {"walker": 0.25, "hopper": 0.05, "humanoid": 0.1}
_PROGRESS_EVERY = 25  # steps between progress reports
# A fall (by the robot's FALL_TESTS rule) rewinds the episode by REWIND_STEPS
# control steps times the number of retries since it last got further, at most
# REWIND_BUDGETS times an episode; later falls are recorded as they happen.
REWIND_STEPS = 40  # 1 s of Walker control, 0.8 s of Hopper's
# Rewinds an episode may use, per robot. Hopper runs fast with low hops by
# falling forward again and again: on 50,000 steps (seed 100) 11 of its 100
# episodes, all asking for 1.3-2.3 m/s with apexes of 1.28-1.41 m, used up 20
# rewinds and kept 3.4% of the steps fallen.
REWIND_BUDGETS = {"walker": 20, "hopper": 40, "humanoid": 20}
# Robots whose falls are rewound (benchmarks/data_quality.py --env E). Hopper:
# no step of 2,000 (seed 0) or 10,000 (seed 1) fallen, for 39-49% more
# simulation.
# Humanoid: no step of 2,000 (seed 0) or 4,000 (seed 1) fallen against 12%
# without (seed 0), for 23-34% more simulation; its earlier controller (0.4 s
# horizon, no floor under the head) fell again from where it was taken back
# (50% of 2,000 steps fallen against 42% without).
REWIND_ENVS = frozenset({"walker", "hopper", "humanoid"})

ProgressCallback = Callable[[int], None]  # called with the number of new steps


@dataclass(frozen=True)
class EpisodeSpec:
    """One planned episode: which mode, which seed, how many steps."""

    index: int
    mode: BehaviourMode
    seed: int
    steps: int
    # the MPC's settings (None: the environment's preset)
    planner: PlannerConfig | None = None
    # std of Gaussian noise added to every executed action (see run_episode)
    action_noise: float = 0.0
    # the episode switches to later_modes[j] at step (j + 1) * mode_steps
    mode_steps: int = 0
    later_modes: tuple[BehaviourMode, ...] = ()
    # cost weights over the env's (`learning.data.behaviours.cost_weights`)
    cost: dict[str, float] = field(default_factory=dict)

    def mode_at(self, step: int) -> BehaviourMode:
        """The mode the controller is asked to hold at ``step``."""
        if not self.mode_steps or step < self.mode_steps:
            return self.mode
        later = min(step // self.mode_steps, len(self.later_modes)) - 1
        return self.later_modes[later] if later >= 0 else self.mode

    def mode_schedule(self) -> list[dict]:
        """``[{"start": step, "mode": name}, ...]`` over the episode."""
        schedule = [{"start": 0, "mode": self.mode.name}]
        for j, mode in enumerate(self.later_modes):
            start = (j + 1) * self.mode_steps
            if start < self.steps:
                schedule.append({"start": start, "mode": mode.name})
        return schedule

    def to_dict(self) -> dict:
        values = {
            "index": self.index,
            "mode": self.mode.to_dict(),
            "seed": self.seed,
            "steps": self.steps,
        }
        # Specs of the default collection keep their old form (queued tasks
        # and plans written before these settings existed read the same).
        if self.planner is not None:
            values["planner"] = self.planner.to_dict()
        if self.action_noise:
            values["action_noise"] = self.action_noise
        if self.mode_steps:
            values["mode_steps"] = self.mode_steps
            values["later_modes"] = [mode.to_dict() for mode in self.later_modes]
        if self.cost:
            values["cost"] = dict(self.cost)
        return values

    @classmethod
    def from_dict(cls, values: dict) -> EpisodeSpec:
        planner = values.get("planner")
        return cls(
            index=int(values["index"]),
            mode=BehaviourMode.from_dict(values["mode"]),
            seed=int(values["seed"]),
            steps=int(values["steps"]),
            planner=None if planner is None else PlannerConfig.from_dict(planner),
            action_noise=float(values.get("action_noise", 0.0)),
            mode_steps=int(values.get("mode_steps", 0)),
            later_modes=tuple(
                BehaviourMode.from_dict(mode) for mode in values.get("later_modes", ())
            ),
            cost={name: float(value) for name, value in values.get("cost", {}).items()},
        )


def episode_seed(plan_seed: int, index: int) -> int:
    """Independent 32-bit seed of episode `index` of the plan seeded `plan_seed`."""
    return int(np.random.SeedSequence([plan_seed, index]).generate_state(1)[0])


def plan_episodes(
    env_name: str,
    *,
    total_steps: int,
    episode_steps: int = 500,
    seed: int = 0,
    n_modes: int | None = None,
    planner: PlannerConfig | None = None,
    action_noise: float = 0.0,
    mode_steps: int = 0,
    cost: dict[str, float] | None = None,
) -> list[EpisodeSpec]:
    """Episodes of `episode_steps` steps (the last may be shorter) that add up
    to `total_steps`, cycling through `n_modes` behaviour modes, each
    controlled with `planner` and the env's cost with the weights in `cost`
    changed.

    With `mode_steps` > 0 an episode starts in its cycled mode and switches
    every `mode_steps` steps to another mode drawn (from the episode's seed)
    among the rest, so the data shows the robot changing from one behaviour
    to another, as a user's new preference asks of the planner.
    """
    check_env_name(env_name)
    if total_steps < 1 or episode_steps < 1:
        raise ValueError(
            f"total_steps and episode_steps must be positive, "
            f"got {total_steps} and {episode_steps}"
        )
    if not (0.0 <= action_noise <= 1.0):
        raise ValueError(f"action_noise must lie in [0, 1], got {action_noise}")
    if mode_steps < 0:
        raise ValueError(f"mode_steps must be >= 0, got {mode_steps}")
    weights = cost_weights(env_name, cost or {})
    modes = behaviour_modes(env_name, n_modes or DEFAULT_MODE_COUNTS[env_name])
    n_episodes = math.ceil(total_steps / episode_steps)
    specs = []
    for index in range(n_episodes):
        steps = min(episode_steps, total_steps - index * episode_steps)
        episode = episode_seed(seed, index)
        mode = modes[index % len(modes)]
        later = []
        if mode_steps and len(modes) > 1:
            rng = np.random.default_rng([episode, 2])
            current = index % len(modes)
            for _ in range(math.ceil(steps / mode_steps) - 1):
                current = (current + int(rng.integers(1, len(modes)))) % len(modes)
                later.append(modes[current])
        specs.append(
            EpisodeSpec(
                index=index,
                mode=mode,
                seed=episode,
                steps=steps,
                planner=planner,
                action_noise=float(action_noise),
                mode_steps=mode_steps if later else 0,
                later_modes=tuple(later),
                cost=weights,
            )
        )
    return specs


def generator_settings(env_name: str, cost: dict[str, float] | None = None) -> dict:
    """What produced the data, for the dataset's metadata: the cost's weights
    are the class's with ``cost``'s changes."""
    weights = {
        name: value
        for name, value in vars(COSTS[env_name]).items()
        if not name.startswith("_") and isinstance(value, int | float)
    } | (cost or {})
    return {
        "name": GENERATOR_NAME,
        "planner": PLANNER_PRESETS[env_name].to_dict(),
        "cost": COSTS[env_name].__name__,
        "cost_weights": weights,
        "start": (
            f"upright, joint angles {_START_POSTURE_SCALE[env_name]} x those of "
            "a dm_control reset"
        ),
        "mujoco": mujoco.__version__,
    }


def initial_state(env: Env, seed: int) -> np.ndarray:
    """Put `env` in the episode's start state and return the observation.

    dm_control's reset draws random joint angles (and a random facing for the
    planar robots, which would start most episodes lying on the floor). The
    start here keeps the robot upright in its default pose, bends its joints
    by a fraction of that random draw, and lowers it until a foot touches.
    """
    env.reset(seed)
    random_qpos, _ = env.state()
    model = env.model
    qpos = model.qpos0.copy()
    scale = _START_POSTURE_SCALE[env.name]
    for joint in range(model.njnt):
        limited = bool(model.jnt_limited[joint])
        if model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_HINGE and limited:
            address = model.jnt_qposadr[joint]
            low, high = model.jnt_range[joint]
            qpos[address] = np.clip(scale * random_qpos[address], low, high)
    joint_name, component = _ROOT_HEIGHT[env.name]
    height_address = model.joint(joint_name).qposadr[0] + component
    qvel = np.zeros(env.nv)
    # Lower in 5 mm steps to the first floor contact (at most 0.5 m).
    for _ in range(100):
        env.set_state(qpos, qvel)
        if env.data.ncon > 0:
            break
        qpos[height_address] -= 0.005
    # Raise by the deepest penetration so that the start is contact-clean.
    if env.data.ncon > 0:
        depth = -min(float(env.data.contact.dist.min()), 0.0)
        qpos[height_address] += depth
    return env.set_state(qpos, qvel)


def run_episode(
    env_name: str,
    spec: EpisodeSpec,
    *,
    progress: ProgressCallback | None = None,
    config: PlannerConfig | None = None,
) -> BehaviourData:
    """Simulate one episode under MPC towards `spec.mode`.

    Row t holds the state before action t (`qpos[t]`, `qvel[t]`, and
    `observations[t]` computed from them), the action, and the task's reward
    after it. Locomotion never terminates: `terminals` is all False and the
    last row is a timeout. A simulation that diverges ends the episode early
    at the last finite state (recorded in metadata as `diverged_at`).

    With `spec.action_noise` = sigma > 0 the environment executes the
    controller's action plus N(0, sigma^2) noise (clipped to the action
    range) while the row records the controller's own action, as in DART
    (Laskey et al., 2017): the states then show the robot pushed off its
    course and the controller bringing it back, and the actions stay the
    expert's answers to them. Such rows do not replay exactly (the executed
    noise is not stored, only its seed: the episode's seed). The noise of
    step t is drawn once for the episode, so a rewound step is pushed the
    same way again and `executed_actions` recovers every step's.

    A fall of a robot in `REWIND_ENVS` (the env's
    `FALL_TESTS` rule: Walker's torso below 0.6 m or tilted past 60 degrees)
    is undone: the episode goes back
    `REWIND_STEPS` control steps per retry to an upright recorded state and
    the controller plans again from there (its samples differ), as the
    paper's policies stay up. Up to `REWIND_BUDGETS` rewinds an episode; falls
    past that are recorded. The metadata counts the rewinds and the steps
    simulated in all.
    """
    env = make_env(env_name, seed=spec.seed)
    config = config or spec.planner or PLANNER_PRESETS[env_name]
    # One action-sized normal per recorded step, drawn in order up front
    # (the prefix of a longer draw is the same stream: `executed_actions`).
    noise = (
        np.random.default_rng([spec.seed, 1]).normal(
            0.0, spec.action_noise, (spec.steps, env.act_dim)
        )
        if spec.action_noise > 0
        else None
    )
    observation = initial_state(env, spec.seed)
    controller = MPCController(
        env, spec.mode, config=config, seed=spec.seed, cost=spec.cost
    )
    rows: dict[str, np.ndarray] = {
        "observations": np.zeros((spec.steps, env.obs_dim), np.float32),
        "actions": np.zeros((spec.steps, env.act_dim), np.float32),
        "rewards": np.zeros(spec.steps, np.float32),
        "qpos": np.zeros((spec.steps, env.nq)),
        "qvel": np.zeros((spec.steps, env.nv)),
    }
    started = time.perf_counter()
    started_cpu = time.process_time()
    recorded = spec.steps
    diverged_at = None
    reported = 0
    fallen = FALL_TESTS.get(env_name) if env_name in REWIND_ENVS else None
    rewinds = simulated = 0
    retries = 0  # rewinds since the episode last got past its furthest step
    furthest = 0
    try:
        t = 0
        while t < spec.steps:
            qpos, qvel = env.state()
            if spec.mode_steps:
                controller.mode = spec.mode_at(t)
            action = controller.act()
            rows["observations"][t] = observation
            rows["actions"][t] = action
            rows["qpos"][t] = qpos
            rows["qvel"][t] = qvel
            if noise is not None:
                action = np.clip(action + noise[t], env.action_low, env.action_high)
            observation, reward, done = env.step(action)
            simulated += 1
            rows["rewards"][t] = reward
            if done:
                recorded, diverged_at = t, t
                break
            if (
                fallen is not None
                and rewinds < REWIND_BUDGETS[env_name]
                and fallen(observation[None])[0]
            ):
                # Back to an upright state further before the fall with every
                # retry; the controller's next samples differ, so the episode
                # goes on another way from there.
                retries = retries + 1 if t < furthest else 1
                back = min(t, REWIND_STEPS * retries)
                t -= back
                rewinds += 1
                observation = env.set_state(rows["qpos"][t], rows["qvel"][t])
                controller.reset()
                continue
            t += 1
            if t > furthest:
                furthest = t
                if progress is not None and furthest % _PROGRESS_EVERY == 0:
                    progress(furthest - reported)
                    reported = furthest
    finally:
        controller.close()
    if recorded == 0:
        raise RuntimeError(f"{env_name} episode {spec.index}: diverged at step 0")
    if progress is not None and recorded > reported:
        progress(recorded - reported)
    seconds = time.perf_counter() - started
    cpu_seconds = time.process_time() - started_cpu

    rows = {key: value[:recorded] for key, value in rows.items()}
    timeouts = np.zeros(recorded, bool)
    timeouts[-1] = True
    metadata = {
        "env": env_name,
        "episode_index": spec.index,
        "seed": spec.seed,
        "steps": spec.steps,
        "mode": spec.mode.to_dict(),
        **(
            {
                "mode_schedule": spec.mode_schedule(),
                "later_modes": [mode.to_dict() for mode in spec.later_modes],
            }
            if spec.mode_steps
            else {}
        ),
        "generator": generator_settings(env_name, spec.cost)
        | {"planner": config.to_dict(), "action_noise": spec.action_noise},
        "control_timestep": env.control_timestep,
        "seconds": round(seconds, 3),  # wall clock
        "cpu_seconds": round(cpu_seconds, 3),  # this process only
        "diverged_at": diverged_at,
        # falls undone by going back (REWIND_STEPS per retry) and the physics
        # steps simulated for the recorded ones
        "rewinds": rewinds,
        "simulated_steps": simulated,
    }
    return BehaviourData(
        **rows,
        terminals=np.zeros(recorded, bool),
        timeouts=timeouts,
        episode_ids=np.full(recorded, spec.index, np.int32),
        metadata=metadata,
    )


def executed_actions(data: BehaviourData) -> np.ndarray | None:
    """The actions the simulator executed at each step of a generated dataset.

    With action noise (`run_episode`, DART) a row records the controller's
    action, while the state after it came from that action plus noise. The
    noise is not stored, but it is drawn from the episode's seed, so it can be
    drawn again: executed = clip(recorded + noise). A model of the dynamics
    (the planner's inverse dynamics) must learn from these, not the recorded
    ones. Without noise they are the recorded actions. Episodes that the
    generator did not make (the random episodes of a robustness mix, from
    ``metadata["random_episodes_from"]`` on) keep theirs: they executed what
    they record. Returns None for a dataset whose episodes cannot be matched
    to the generator's metadata (an imported one, or one whose episode
    lengths differ from what the metadata lists).
    """
    actions = np.asarray(data.actions, np.float32)
    bounds = episode_bounds(data)
    metadata, generated = data.metadata, len(bounds)
    if "random_episodes_from" in metadata:  # the generated part's comes first
        generated = metadata["random_episodes_from"]
        metadata = (metadata.get("concatenated_from") or [metadata])[0]
    generator = metadata.get("generator")
    if not isinstance(generator, dict):
        return None
    sigma = float(generator.get("action_noise", 0.0) or 0.0)
    if sigma == 0.0:
        return actions
    episodes = metadata.get("episodes") or []
    if generated > len(episodes) or any(
        end - start != episodes[k].get("steps")
        for k, (start, end) in enumerate(bounds[:generated])
    ):
        return None
    env = make_env(data.env)
    executed = actions.copy()
    for k, (start, end) in enumerate(bounds[:generated]):
        # run_episode draws one action-sized normal per step from this stream
        rng = np.random.default_rng([episodes[k]["seed"], 1])
        noise = rng.normal(0.0, sigma, (end - start, actions.shape[1]))
        executed[start:end] = np.clip(
            actions[start:end] + noise, env.action_low, env.action_high
        )
    return executed


def shard_path(shard_dir: str | os.PathLike, index: int) -> Path:
    return Path(shard_dir) / f"episode_{index:05d}.h5"


def shard_is_complete(path: Path, spec: EpisodeSpec) -> bool:
    """Whether `path` holds this spec's finished episode.

    A file from a different plan (other seed or mode) is an error rather
    than something to overwrite silently.
    """
    if not path.is_file():
        return False
    try:
        data = load_dataset(path)
    except DatasetError:
        return False  # unreadable leftovers are regenerated
    meta = data.metadata
    generator = meta.get("generator", {})
    planner = (spec.planner or PLANNER_PRESETS[meta.get("env", "walker")]).to_dict()
    if generator.get("planner", planner) != planner or generator.get(
        "action_noise", 0.0
    ) != float(spec.action_noise):
        raise ValueError(
            f"{path} was generated with other settings (planner "
            f"{generator.get('planner')}, action noise "
            f"{generator.get('action_noise', 0.0)}), not episode {spec.index}'s "
            f"(planner {planner}, action noise {spec.action_noise}); use a fresh "
            "shard_dir"
        )
    weights = generator_settings(meta.get("env", "walker"), spec.cost)["cost_weights"]
    if generator.get("cost_weights", weights) != weights:
        changed = sorted(
            name
            for name in weights
            if generator["cost_weights"].get(name) != weights[name]
        )
        raise ValueError(
            f"{path} was generated with other cost weights ({', '.join(changed)}"
            f" differ from episode {spec.index}'s); use a fresh shard_dir"
        )
    later = [mode.to_dict() for mode in spec.later_modes]
    if meta.get("later_modes", []) != later:
        raise ValueError(
            f"{path} belongs to another plan (its modes change as "
            f"{meta.get('mode_schedule')}), not episode {spec.index} "
            f"({spec.mode_schedule()}); use a fresh shard_dir"
        )
    if meta.get("seed") != spec.seed or meta.get("mode") != spec.mode.to_dict():
        raise ValueError(
            f"{path} belongs to another plan (seed {meta.get('seed')}, mode "
            f"{meta.get('mode', {}).get('name')}), not episode {spec.index} "
            f"(seed {spec.seed}, mode {spec.mode.name}); use a fresh shard_dir"
        )
    return meta.get("diverged_at") is not None or data.n_steps == spec.steps


def generate_shard(
    env_name: str,
    spec: EpisodeSpec,
    shard_dir: str | os.PathLike,
    *,
    progress: ProgressCallback | None = None,
) -> Path:
    """Run episode `spec` into `shard_dir/episode_{index:05d}.h5`.

    A complete shard already there is kept (the call returns at once), so a
    plan can be re-run after an interruption.
    """
    shard_dir = Path(shard_dir)
    shard_dir.mkdir(parents=True, exist_ok=True)
    path = shard_path(shard_dir, spec.index)
    if shard_is_complete(path, spec):
        return path
    save_dataset(path, run_episode(env_name, spec, progress=progress))
    return path


def merge_shards(
    shard_dir: str | os.PathLike,
    out_path: str | os.PathLike,
    *,
    expected: int | None = None,
) -> BehaviourData:
    """Concatenate the shards of `shard_dir` in index order into `out_path`.

    `expected` (the plan's episode count) makes a missing shard an error
    naming the missing indices. Episode ids of the result are the episodes'
    positions in index order (equal to the plan indices when none is missing).
    """
    shard_dir = Path(shard_dir)
    paths = sorted(shard_dir.glob("episode_*.h5"))
    if not paths:
        raise ValueError(f"no episode shards in {shard_dir}")
    indices = [int(path.stem.removeprefix("episode_")) for path in paths]
    if expected is not None:
        missing = sorted(set(range(expected)) - set(indices))
        if missing:
            shown = ", ".join(map(str, missing[:10]))
            more = f" and {len(missing) - 10} more" if len(missing) > 10 else ""
            raise ValueError(
                f"{shard_dir}: {len(missing)} of {expected} shards missing: "
                f"{shown}{more}"
            )
        paths = [
            path for path, index in zip(paths, indices, strict=True) if index < expected
        ]
    parts = [load_dataset(path) for path in paths]
    merged = concatenate(parts)
    first = parts[0].metadata
    merged.metadata = {
        "env": first["env"],
        "renderable": True,
        "generator": first["generator"],
        "control_timestep": first["control_timestep"],
        "n_episodes": len(parts),
        "episodes": [
            {
                "index": part.metadata["episode_index"],
                "seed": part.metadata["seed"],
                "steps": part.n_steps,
                "mode": part.metadata["mode"],
                **(
                    {"mode_schedule": part.metadata["mode_schedule"]}
                    if "mode_schedule" in part.metadata
                    else {}
                ),
                "diverged_at": part.metadata.get("diverged_at"),
                **{
                    key: part.metadata[key]
                    for key in ("rewinds", "simulated_steps")
                    if key in part.metadata
                },
            }
            for part in parts
        ],
    }
    plan_file = shard_dir / "plan.json"
    if plan_file.is_file():
        merged.metadata["plan"] = json.loads(plan_file.read_text())
    save_dataset(out_path, merged)
    return merged


# -- the local multi-process runner -------------------------------------------

_worker_queue = None


def _init_worker(progress_queue) -> None:
    global _worker_queue
    _worker_queue = progress_queue
    # Each worker is one planner thread; keep numpy from adding its own.
    for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(variable, "1")


def _worker_run(args: tuple[str, dict, str]) -> str:
    env_name, spec_dict, shard_dir = args
    spec = EpisodeSpec.from_dict(spec_dict)
    if _worker_queue is None:
        raise RuntimeError("_worker_run runs in a pool started by _run_pool")
    return str(generate_shard(env_name, spec, shard_dir, progress=_worker_queue.put))


def _write_plan(shard_dir: Path, plan: dict) -> None:
    """Record the plan beside the shards; refuse to mix two plans."""
    plan_file = shard_dir / "plan.json"
    if plan_file.is_file():
        existing = json.loads(plan_file.read_text())
        if existing != plan:
            raise ValueError(
                f"{shard_dir} holds shards of another plan ({existing}), not "
                f"{plan}; delete it or choose another out_path"
            )
        return
    tmp = plan_file.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(plan, sort_keys=True, indent=1))
    os.replace(tmp, plan_file)


def generate_dataset(
    env_name: str,
    *,
    total_steps: int,
    out_path: str | os.PathLike,
    workers: int = 1,
    seed: int = 0,
    episode_steps: int = 500,
    progress: bool = True,
    planner: PlannerConfig | None = None,
    action_noise: float = 0.0,
    mode_steps: int = 0,
    cost: dict[str, float] | None = None,
) -> BehaviourData:
    """Generate (or finish generating) a dataset and merge it into `out_path`.

    Shards go to `<out_path>.parts/`; the ones already complete are kept, so
    running again after a kill resumes. `workers` > 1 runs episodes in a pool
    of spawned processes (one planner thread each).
    """
    out_path = Path(out_path)
    specs = plan_episodes(
        env_name,
        total_steps=total_steps,
        episode_steps=episode_steps,
        seed=seed,
        planner=planner,
        action_noise=action_noise,
        mode_steps=mode_steps,
        cost=cost,
    )
    shard_dir = out_path.with_name(out_path.name + ".parts")
    shard_dir.mkdir(parents=True, exist_ok=True)
    plan = {
        "env": env_name,
        "total_steps": total_steps,
        "episode_steps": episode_steps,
        "seed": seed,
        "n_episodes": len(specs),
    }
    # Only non-default settings are written, so older plans still match.
    if planner is not None:
        plan["planner"] = planner.to_dict()
    if action_noise:
        plan["action_noise"] = float(action_noise)
    if mode_steps:
        plan["mode_steps"] = mode_steps
    if specs[0].cost:
        plan["cost"] = specs[0].cost
    _write_plan(shard_dir, plan)
    # Temporary files of writes killed half way.
    for stale in shard_dir.glob(".episode_*.tmp"):
        with contextlib.suppress(FileNotFoundError):
            stale.unlink()

    todo = [
        spec
        for spec in specs
        if not shard_is_complete(shard_path(shard_dir, spec.index), spec)
    ]
    done_steps = total_steps - sum(spec.steps for spec in todo)
    bar = tqdm(
        total=total_steps,
        initial=done_steps,
        unit="step",
        desc=f"{env_name} episodes",
        disable=not progress,
        smoothing=0.05,
    )
    with bar:
        generate_shards(env_name, todo, shard_dir, workers=workers, bar=bar)
    return merge_shards(shard_dir, out_path, expected=len(specs))


def generate_shards(
    env_name: str,
    specs: list[EpisodeSpec],
    shard_dir: str | os.PathLike,
    *,
    workers: int = 1,
    bar: tqdm | None = None,
) -> None:
    """Generate the shards of ``specs`` that are not complete yet.

    ``workers`` > 1 runs them in a pool of spawned processes (call it under
    an ``if __name__ == "__main__":`` guard, and not inside a daemonic
    process such as a Celery prefork worker).
    """
    shard_dir = Path(shard_dir)
    shard_dir.mkdir(parents=True, exist_ok=True)
    todo = [
        s for s in specs if not shard_is_complete(shard_path(shard_dir, s.index), s)
    ]
    shown = (
        bar
        if bar is not None
        else tqdm(
            total=sum(s.steps for s in todo), unit="step", desc=f"{env_name} episodes"
        )
    )
    try:
        if workers <= 1:
            for spec in todo:
                generate_shard(env_name, spec, shard_dir, progress=shown.update)
        elif todo:
            _run_pool(env_name, todo, shard_dir, workers, shown)
    finally:
        if bar is None:
            shown.close()


def _run_pool(
    env_name: str,
    todo: list[EpisodeSpec],
    shard_dir: Path,
    workers: int,
    bar: tqdm,
) -> None:
    context = multiprocessing.get_context("spawn")
    progress_queue = context.Queue()
    jobs = [(env_name, spec.to_dict(), str(shard_dir)) for spec in todo]
    with context.Pool(
        processes=min(workers, len(todo)),
        initializer=_init_worker,
        initargs=(progress_queue,),
    ) as pool:
        results = pool.map_async(_worker_run, jobs, chunksize=1)
        while not results.ready():
            with contextlib.suppress(queue.Empty):
                bar.update(progress_queue.get(timeout=0.5))
        while True:
            try:
                bar.update(progress_queue.get_nowait())
            except queue.Empty:
                break
        results.get()  # re-raises a worker's exception
