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
from dataclasses import dataclass

import cv2
import numpy as np

from learning.attributes import segment_attributes
from learning.envs import make_env
from learning.policy import Policy

JPEG_QUALITY = 80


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
            decisions_per_second=self._decisions / max(self._policy_seconds, 1e-9),
        )
