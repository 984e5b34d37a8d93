"""Candidate plans tried in the simulator before one is chosen (Walker).

The planner's candidates are sequences of states the diffusion model drew;
whether the robot can follow one is a question for the physics. A plan that
holds the data's deep squat can look steady while the walker sinks out of it
under the actions that track it (`benchmarks/fall_onset.py`). `PhysicsCheck`
answers it before the choice: from the state the robot is in, every
candidate is tracked for ``steps`` control steps in a copy of the simulation,
each step's action the inverse dynamics model's for the simulated state and
the candidate's next planned one (as the planner itself acts), and the
simulated states come back for the planner to count the fallen ones.

The physics state comes from the observation: dm_control's planar walker
observes every body's orientation (cosine and sine of its angle in the
plane), the torso's height and the whole ``qvel``; the hinge angles are the
differences of neighbouring bodies' angles, and the horizontal position,
which the dynamics do not depend on, is set to 0. `walker_observations` is
the way back, the same numbers as the task's observation
(`tests/learning/test_physics_check.py` checks both against the env).

All candidates of all planned trials step together through MuJoCo's
multi-threaded `rollout`, one call per control step: 1,024 walker states for
one control step (10 physics steps) take about 30 ms on one core, so
checking 32 candidates of 32 trials 32 steps ahead adds about 1 s to a
decision.
"""

from __future__ import annotations

import weakref

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from learning.data.envs import make_env

# The walker's bodies in the order of its ``orientations`` observation, each
# with the index of its parent in the same list (-1: the torso, on the root)
# and the qpos index of the hinge between them; every leg hinge turns about
# -y, so a body's angle is its parent's minus its hinge's.
_WALKER_CHAIN = (
    (-1, 2),  # torso: rooty
    (0, 3),  # right_thigh: right_hip
    (1, 4),  # right_leg: right_knee
    (2, 5),  # right_foot: right_ankle
    (0, 6),  # left_thigh: left_hip
    (4, 7),  # left_leg: left_knee
    (5, 8),  # left_foot: left_ankle
)
_WALKER_TORSO_Z = 1.3  # the torso body's z in the model, where rootz is 0
CHECKED_ENVS = ("walker",)


def walker_state(observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(qpos (..., 9), qvel (..., 9)) of Walker observations (..., 24); the
    horizontal position is 0."""
    observations = np.asarray(observations, dtype=np.float64)
    cos, sin = observations[..., 0:14:2], observations[..., 1:14:2]
    angles = np.arctan2(sin, cos)  # (..., 7) each body's angle in the plane
    qpos = np.zeros(observations.shape[:-1] + (9,))
    qpos[..., 0] = observations[..., 14] - _WALKER_TORSO_Z
    for body, (parent, joint) in enumerate(_WALKER_CHAIN):
        if parent < 0:
            qpos[..., joint] = angles[..., body]
        else:
            hinge = angles[..., parent] - angles[..., body]
            qpos[..., joint] = np.arctan2(np.sin(hinge), np.cos(hinge))
    return qpos, observations[..., 15:24].copy()


def walker_observations(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """Walker observations (..., 24) of states (..., 9) and (..., 9)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    angles = np.zeros(qpos.shape[:-1] + (7,))
    for body, (parent, joint) in enumerate(_WALKER_CHAIN):
        base = 0.0 if parent < 0 else angles[..., parent]
        sign = 1.0 if parent < 0 else -1.0
        angles[..., body] = base + sign * qpos[..., joint]
    orientations = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    orientations = orientations.reshape(qpos.shape[:-1] + (14,))
    height = qpos[..., :1] + _WALKER_TORSO_Z
    return np.concatenate([orientations, height, qvel], axis=-1).astype(np.float32)


class PhysicsCheck:
    """Tracks candidate plans in the simulator (module docstring)."""

    def __init__(self, env: str, inverse_dynamics, steps: int, threads: int = 1):
        if env not in CHECKED_ENVS:
            raise ValueError(
                f"the physics check reads the state off {', '.join(CHECKED_ENVS)}'s "
                f"observations; {env!r} has no such reading"
            )
        if steps < 1:
            raise ValueError(f"the physics check needs >= 1 step, got {steps}")
        robot = make_env(env)
        self.model = robot.model
        self.n_substeps = robot.n_substeps
        self.low, self.high = robot.action_low, robot.action_high
        self.nq, self.nv = robot.nq, robot.nv
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state_size = mujoco.mj_stateSize(self.model, self.spec)
        self.datas = [mujoco.MjData(self.model) for _ in range(max(threads, 1))]
        self.pool = mj_rollout.Rollout(nthread=threads if threads > 1 else 0)
        # The pool's threads end with the check, closed or not.
        self._finalizer = weakref.finalize(self, self.pool.close)
        self.inverse_dynamics = inverse_dynamics
        self.steps = steps

    def close(self) -> None:
        self._finalizer()

    def track(self, observations: np.ndarray, plans: np.ndarray) -> np.ndarray:
        """Simulated observations (b, N, steps + 1, obs_dim) of tracking plans
        (b, N, H, obs_dim), raw units, each from its trial's observation (b,
        obs_dim); index 0 is the start. Plans shorter than ``steps`` + 1 are
        tracked to their last state, which is then held."""
        b, n, h, obs_dim = plans.shape
        qpos, qvel = walker_state(observations)  # (b, 9)
        state = np.zeros((b * n, self.state_size))
        state[:, 1 : 1 + self.nq] = np.repeat(qpos, n, axis=0)
        state[:, 1 + self.nq : 1 + self.nq + self.nv] = np.repeat(qvel, n, axis=0)
        flat_plans = plans.reshape(b * n, h, obs_dim)
        current = np.repeat(np.asarray(observations, np.float32), n, axis=0)
        reached = np.zeros((b * n, self.steps + 1, obs_dim), np.float32)
        reached[:, 0] = current
        models = [self.model] * (b * n)
        for t in range(self.steps):
            goal = flat_plans[:, min(t + 1, h - 1)]
            action = self.inverse_dynamics.predict(current, goal)  # (bN, nu)
            action = np.clip(action, self.low, self.high).astype(np.float64)
            controls = np.repeat(action[:, None], self.n_substeps, axis=1)
            states, _ = self.pool.rollout(
                models,
                self.datas,
                state,
                np.ascontiguousarray(controls),
                nstep=self.n_substeps,
            )
            state = states[:, -1]
            current = walker_observations(
                state[:, 1 : 1 + self.nq], state[:, 1 + self.nq : 1 + self.nq + self.nv]
            )
            current = np.nan_to_num(current, nan=0.0, posinf=0.0, neginf=0.0)
            reached[:, t + 1] = current
        return reached.reshape(b, n, self.steps + 1, obs_dim)
