"""A live run of one policy, steered while it runs (the playground page).

`PlaygroundRun` owns one simulator and one policy: `advance` executes control
steps with whatever target is in force, and `set_preference` changes the target
between two steps, so a change takes effect at the next decision. Frames are
rendered off-screen with `rendering` and handed out as JPEG bytes; the running
strengths (script judge over the last H steps) go with each frame, so the page
can draw target against actual.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from learning.data.attributes import segment_attributes
from learning.data.envs import make_env
from learning.models.policy import Policy
from learning.planning.planner import PLANNER_PRESETS

JPEG_QUALITY = 80
# Planner settings over the evaluated ones (bundle.json) that keep a live run
# fast on a CPU, so a planner evaluated with the paper's 256 plans still plays
# in real time: the "fast" setting. The rest (warm start, where the actions
# come from) stay as evaluated.
PLAYGROUND_PLANNER = PLANNER_PRESETS["fast"]
# Candidates tried this many steps in the simulator before the choice
# (`PlannerSettings.physics_check`), where the planner acts by inverse
# dynamics on a robot the check simulates: at the page's default targets the
# demo planner then walked the minute from every tuning start 1-7 (without:
# a dip under the fall rule from start 2), and from 20 of the 21 reporting
# starts 101-121 (README "Demo files"), at 18-23 decisions a second against
# 37-38 without, where real time is 40 (benchmarks/playground.py
# --first-start 1 --starts 7 --seconds 60; --planner physics_check=0).
PLAYGROUND_PHYSICS_CHECK = 32


def playground_planner(evaluated: dict, env: str) -> dict:
    """The settings a live run puts over the evaluated ones (``evaluated``,
    a planner's stored settings): `PLAYGROUND_PLANNER`, with the physics check
    where it can run (the actions read off an inverse dynamics model, a robot
    in `learning.planning.physics_check.CHECKED_ENVS`) and was not set."""
    from learning.planning.physics_check import CHECKED_ENVS

    options = dict(PLAYGROUND_PLANNER)
    if (
        evaluated.get("action_source") == "inverse_dynamics"
        and env in CHECKED_ENVS
        and not evaluated.get("physics_check")
    ):
        options["physics_check"] = PLAYGROUND_PHYSICS_CHECK
    return options


# The targets the page starts with, per robot (strengths in [0, 1]); the
# other attributes start at DEFAULT_VALUE, not asked. Walker walks at a
# middling speed with a long stride: asked for its speed alone the demo
# planner walks in the data's deep squat (torso under 0.8 m, knees folded
# past 120 degrees) and fell from 4 of the 7 tuning starts within the
# minute; with the stride asked at 0.8 too, from none but a dip in the first
# second of one (0.6: 3, 1.0: 2; benchmarks/playground.py --first-start 1
# --starts 7 --seconds 60 --also stride=V), and from 1 of the 7 reporting
# starts against 3 (README "Demo files"). A robot without an entry starts
# with its first learnt attribute at DEFAULT_VALUE.
DEFAULT_TARGETS: dict[str, dict[str, float]] = {
    "walker": {"speed": 0.5, "stride": 0.8},
}
DEFAULT_VALUE = 0.5


def default_preference(
    env: str, attributes: Sequence[str], labelled: Sequence[bool]
) -> tuple[dict[str, float], list[str]]:
    """(target per attribute, the attributes asked) the page starts with:
    `DEFAULT_TARGETS` for ``env`` among the learnt attributes, or the first
    learnt one at `DEFAULT_VALUE`; every other attribute at `DEFAULT_VALUE`."""
    learnt = [name for name, known in zip(attributes, labelled, strict=True) if known]
    asked = {n: v for n, v in DEFAULT_TARGETS.get(env, {}).items() if n in learnt}
    if not asked and learnt:
        asked = {learnt[0]: DEFAULT_VALUE}
    target = {name: asked.get(name, DEFAULT_VALUE) for name in attributes}
    return target, [name for name in attributes if name in asked]


# Walker starts where the data itself stayed upright for this many more steps
# (2 s), so a run never begins in the middle of one of the data's falls.
UPRIGHT_AHEAD = 80


def start_step(data, rng: np.random.Generator) -> int:
    """A dataset step to start a live run from: any step of a renderable
    dataset; for Walker, whose data holds falls, one the data continued
    upright from for `UPRIGHT_AHEAD` steps in its episode."""
    steps = np.arange(data.n_steps)
    if data.env == "walker":
        from learning.data.attributes import walker_fallen_observations

        fallen = walker_fallen_observations(data.observations).astype(np.int64)
        # fallen steps in [t, t + UPRIGHT_AHEAD), by a running sum
        ahead = np.concatenate([[0], np.cumsum(fallen)])
        end = np.minimum(steps + UPRIGHT_AHEAD, data.n_steps)
        episodes = np.asarray(data.episode_ids)
        same_episode = episodes[end - 1] == episodes
        good = (ahead[end] - ahead[steps] == 0) & same_episode
        good &= steps + UPRIGHT_AHEAD <= data.n_steps
        if good.any():
            steps = steps[good]
    return int(rng.choice(steps))


@dataclass
class PlaygroundFrame:
    step: int
    jpeg: bytes
    physical: dict[str, float]  # script values over the last H steps
    decisions_per_second: float


class PlaygroundRun:
    """One trial of ``policy`` from ``(qpos0, qvel0)``; see the module docstring."""

    def __init__(
        self,
        policy: Policy,
        env: str,
        qpos0: np.ndarray,
        qvel0: np.ndarray,
        *,
        horizon: int,
        width: int = 320,
        height: int = 240,
    ):
        from rendering.scenes import get_renderer

        self.policy = policy
        self.env = make_env(env)
        self.attributes = tuple(policy.attributes)
        self.horizon = horizon
        self.observation = self.env.set_state(qpos0, qvel0)
        self.target = np.full(len(self.attributes), 0.5, np.float32)
        self.mask = np.zeros(len(self.attributes), np.float32)
        self.step = 0
        self.diverged = False
        self._qpos = [self.env.state()[0]]
        self._qvel = [self.env.state()[1]]
        self._policy_seconds = 0.0
        self._decisions = 0
        self._renderer = get_renderer(env, width=width, height=height)
        policy.reset(1)

    def set_preference(self, target: np.ndarray, mask: np.ndarray) -> None:
        """The target and mask (k,) from the next step on."""
        target = np.asarray(target, dtype=np.float32)
        mask = np.asarray(mask, dtype=np.float32)
        k = len(self.attributes)
        if target.shape != (k,) or mask.shape != (k,):
            raise ValueError(f"target and mask must be ({k},)")
        if np.any(target < 0) or np.any(target > 1):
            raise ValueError("target strengths must lie in [0, 1]")
        self.target, self.mask = target, (mask > 0).astype(np.float32)

    def advance(self, n_steps: int = 1) -> None:
        """Execute ``n_steps`` control steps (nothing once the simulation failed)."""
        for _ in range(n_steps):
            if self.diverged:
                return
            started = time.perf_counter()
            action = self.policy.act(
                self.observation[None], self.target[None], self.mask[None]
            )[0]
            self._policy_seconds += time.perf_counter() - started
            self._decisions += 1
            observation, _, done = self.env.step(action)
            if done:
                self.diverged = True
                return
            self.observation = observation
            qpos, qvel = self.env.state()
            self._qpos.append(qpos)
            self._qvel.append(qvel)
            self._qpos = self._qpos[-self.horizon - 1 :]
            self._qvel = self._qvel[-self.horizon - 1 :]
            self.step += 1

    @property
    def decisions_per_second(self) -> float:
        """Policy calls per second of the policy's own time so far (the page
        plays in real time at 1 / control timestep: 40 on Walker)."""
        return self._decisions / max(self._policy_seconds, 1e-9)

    def physical(self) -> dict[str, float]:
        """Script values of the last H steps (fewer at the start)."""
        if len(self._qpos) < 2:
            return {}
        return segment_attributes(
            self.env.name,
            np.asarray(self._qpos),
            np.asarray(self._qvel),
            self.env.control_timestep,
        )

    def frame(self) -> PlaygroundFrame:
        qpos, qvel = self.env.state()
        self._renderer.set_state(qpos, qvel)
        image = self._renderer.render()
        ok, encoded = cv2.imencode(
            ".jpg",
            cv2.cvtColor(image, cv2.COLOR_RGB2BGR),
            [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY],
        )
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return PlaygroundFrame(
            step=self.step,
            jpeg=encoded.tobytes(),
            physical={k: float(v) for k, v in self.physical().items()},
            decisions_per_second=self.decisions_per_second,
        )


@dataclass
class SteadyRun:
    """A playground run held at one target: what the robot did, step by step."""

    torso_height: np.ndarray  # (T,) m, the torso centre above the floor
    fallen: np.ndarray  # (T,) bool, by the env's fall rule
    speed: float  # m/s over the whole run
    diverged: bool  # the simulation failed before the end


def steady_run(
    run: PlaygroundRun, target: np.ndarray, mask: np.ndarray, seconds: float
) -> SteadyRun:
    """Hold ``run`` at (``target``, ``mask``) for ``seconds`` of simulated time
    (as the page does when nobody moves a slider); Walker only, whose torso
    height and fall rule `learning.data.attributes` defines."""
    from learning.data.attributes import (
        WALKER_OBS_HEIGHT,
        segment_attributes,
        walker_fallen_observations,
    )

    if run.env.name != "walker":
        raise ValueError(f"the steady run is defined for Walker, not {run.env.name}")
    run.set_preference(target, mask)
    n_steps = round(seconds / run.env.control_timestep)
    heights, fallen = [], []
    qpos, qvel = [run.env.state()[0]], [run.env.state()[1]]
    for _ in range(n_steps):
        run.advance(1)
        if run.diverged:
            break
        heights.append(float(run.observation[WALKER_OBS_HEIGHT]))
        fallen.append(bool(walker_fallen_observations(run.observation)))
        state = run.env.state()
        qpos.append(state[0])
        qvel.append(state[1])
    speed = segment_attributes(
        "walker", np.asarray(qpos), np.asarray(qvel), run.env.control_timestep
    )["speed"]
    return SteadyRun(
        torso_height=np.asarray(heights),
        fallen=np.asarray(fallen, dtype=bool),
        speed=float(speed),
        diverged=run.diverged,
    )
