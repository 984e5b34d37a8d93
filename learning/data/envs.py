"""One small adapter over the robots' dm_control environments (`rendering.robots`:
dm_control's walker and humanoid, Gymnasium's hopper as a dm_control task).

`Env` is the only simulator interface the rest of `learning/` uses: a reset, a
step, the flat observation, and an exact way back to a stored physics state (so
a stored segment can be re-rendered or re-simulated).
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control.rl.control import PhysicsError

from rendering.robots import (
    ROBOTS,
    check_env_name,
    load_environment,
    model_xml_and_assets,
)

# name -> (source, task); the one table lives in `rendering.robots`.
ENV_SPECS: dict[str, tuple[str, str]] = ROBOTS


class Env:
    """A robot's dm_control task stepped by hand, one control step at a time.

    The dm_control `Environment` wrapper is used only to build the physics and
    the task; stepping bypasses its time limit so an episode may be any length
    (locomotion never terminates).
    """

    def __init__(self, name: str, *, seed: int | None = None) -> None:
        check_env_name(name)
        self.name = name
        self._dm_env = load_environment(name, seed=seed)
        self.physics = self._dm_env.physics
        self.task = self._dm_env.task
        self.control_timestep = float(self._dm_env.control_timestep())
        self.n_substeps = int(round(self.control_timestep / self.physics.timestep()))
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        self.nq = int(self.model.nq)
        self.nv = int(self.model.nv)
        self.act_dim = int(self.model.nu)
        self.action_low = self.model.actuator_ctrlrange[:, 0].copy()
        self.action_high = self.model.actuator_ctrlrange[:, 1].copy()
        self.reset(seed)
        self.obs_dim = int(self.observation().shape[0])

    def __repr__(self) -> str:
        return f"Env({self.name!r}, obs_dim={self.obs_dim}, act_dim={self.act_dim})"

    def reset(self, seed: int | None = None) -> np.ndarray:
        """dm_control's episode initialisation, re-seeded when `seed` is given."""
        if seed is not None:
            # dm_control tasks draw their initial state from `task.random`.
            self.task._random = np.random.RandomState(seed)
        with self.physics.reset_context():
            self.task.initialize_episode(self.physics)
        return self.observation()

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Reset the simulation to exactly `(qpos, qvel)` and recompute the rest.

        Everything else (time, controls, solver warm start) is zeroed, so two
        calls with the same state followed by the same actions give identical
        trajectories.
        """
        qpos = np.asarray(qpos, dtype=np.float64)
        qvel = np.asarray(qvel, dtype=np.float64)
        if qpos.shape != (self.nq,) or qvel.shape != (self.nv,):
            raise ValueError(
                f"{self.name}: expected qpos ({self.nq},) and qvel ({self.nv},), "
                f"got {qpos.shape} and {qvel.shape}"
            )
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)
        return self.observation()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """Apply `action` for one control step; returns (obs, reward, done)."""
        action = np.clip(
            np.asarray(action, dtype=np.float64), self.action_low, self.action_high
        )
        self.task.before_step(action, self.physics)
        try:
            self.physics.step(self.n_substeps)
        except PhysicsError:
            # A locomotion episode only ends on its time limit; a diverged
            # simulation is reported as done.
            return self.observation(), 0.0, True
        self.task.after_step(self.physics)
        reward = float(self.task.get_reward(self.physics))
        done = not bool(np.all(np.isfinite(self.data.qpos)))
        return self.observation(), reward, done

    def observation(self) -> np.ndarray:
        """The task's observation dict flattened in its (ordered) key order."""
        obs = self.task.get_observation(self.physics)
        return np.concatenate(
            [np.asarray(value, dtype=np.float32).ravel() for value in obs.values()]
        )

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the current (qpos, qvel)."""
        return self.data.qpos.copy(), self.data.qvel.copy()

    def model_xml_and_assets(self) -> tuple[str, dict[str, bytes]]:
        """The task's MJCF text and its include files (for building planners)."""
        return model_xml_and_assets(self.name)


def make_env(name: str, *, seed: int | None = None) -> Env:
    """Build the named environment (`ENV_SPECS` lists the names)."""
    return Env(name, seed=seed)
