"""Hand-made walker states for rendering tests."""

import numpy as np

WALKER_NQ = WALKER_NV = 9
ROOTX, RIGHT_HIP = 1, 3  # walker qpos indices


def walker_segment(steps: int, *, speed: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """A walker striding forward: rootx moves at `speed` m/s (30 steps per second)
    while the right hip swings."""
    t = np.arange(steps) / 30.0
    qpos = np.zeros((steps, WALKER_NQ))
    qpos[:, ROOTX] = speed * t
    qpos[:, RIGHT_HIP] = 0.6 * np.sin(2 * np.pi * t)
    qvel = np.zeros((steps, WALKER_NV))
    qvel[:, ROOTX] = speed
    qvel[:, RIGHT_HIP] = 0.6 * 2 * np.pi * np.cos(2 * np.pi * t)
    return qpos, qvel
