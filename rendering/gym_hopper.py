"""Gymnasium's Hopper-v5 as a dm_control task (loaded by `rendering.robots`)."""

from __future__ import annotations

import collections

import numpy as np
from dm_control import mujoco
from dm_control.suite import base

RESET_NOISE = 5e-3  # Hopper-v5's reset_noise_scale
VELOCITY_CLIP = 10.0  # Hopper-v5 clips the observed velocities to this
HEALTHY_HEIGHT = 0.7  # Hopper-v5's healthy_z_range starts here (m)
HEALTHY_PITCH = 0.2  # and its healthy_angle_range is +-this (rad)


class GymHopperTask(base.Task):
    """Gymnasium's Hopper-v5 as a dm_control task.

    The episode starts at the model's rest pose plus uniform noise of
    +-0.005 on every position and velocity; the observation is Hopper-v5's,
    the positions without the forward one (torso height, torso pitch and
    the three joint angles) then the six velocities clipped to +-10; the
    reward is Hopper-v5's: 1 while healthy (torso above 0.7 m and pitched
    less than 0.2 rad), plus the forward speed, minus 0.001 times the squared
    controls.
    """

    def initialize_episode(self, physics: mujoco.Physics) -> None:
        model = physics.model
        noise = RESET_NOISE
        physics.data.qpos[:] = model.qpos0 + self.random.uniform(
            -noise, noise, model.nq
        )
        physics.data.qvel[:] = self.random.uniform(-noise, noise, model.nv)
        super().initialize_episode(physics)

    def get_observation(self, physics: mujoco.Physics) -> collections.OrderedDict:
        return collections.OrderedDict(
            position=physics.data.qpos[1:].copy(),
            velocity=np.clip(physics.data.qvel, -VELOCITY_CLIP, VELOCITY_CLIP),
        )

    def get_reward(self, physics: mujoco.Physics) -> float:
        height, pitch = physics.data.qpos[1], physics.data.qpos[2]
        healthy = float(height > HEALTHY_HEIGHT and abs(pitch) < HEALTHY_PITCH)
        speed = float(physics.data.qvel[0])
        effort = float(np.sum(np.square(physics.data.ctrl)))
        return healthy + speed - 1e-3 * effort
