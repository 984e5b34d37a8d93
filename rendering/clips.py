"""One clip = one trajectory segment rendered frame by frame from its states."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from rendering.scenes import TRACKING_CAMERA, SceneRenderer, get_renderer

CLIP_FPS = 30  # the paper plays 100-step segments at 30 fps, ~3.3 s


def check_states(
    renderer: SceneRenderer, qpos: np.ndarray, qvel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Returns qpos, qvel as float64 arrays of shape (T, nq) and (T, nv), or
    raises ValueError saying which shape was expected."""
    env, nq, nv = renderer.env_name, renderer.nq, renderer.nv
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.asarray(qvel, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != nq:
        raise ValueError(
            f"qpos for {env} must have shape (T, {nq}) (nq={nq}), got {qpos.shape}"
        )
    if qvel.ndim != 2 or qvel.shape[1] != nv:
        raise ValueError(
            f"qvel for {env} must have shape (T, {nv}) (nv={nv}), got {qvel.shape}"
        )
    if qpos.shape[0] != qvel.shape[0]:
        raise ValueError(
            f"qpos and qvel must have the same number of steps, got "
            f"{qpos.shape[0]} and {qvel.shape[0]}"
        )
    if qpos.shape[0] == 0:
        raise ValueError("a clip needs at least one step, got T=0")
    if not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
        raise ValueError(f"qpos and qvel for {env} must be finite (no NaN or inf)")
    return qpos, qvel


def iter_clip_frames(
    env_name: str,
    qpos: np.ndarray,
    qvel: np.ndarray,
    *,
    width: int = 320,
    height: int = 240,
    camera: str = TRACKING_CAMERA,
) -> Iterator[np.ndarray]:
    """Yields one (height, width, 3) uint8 frame per step, each rendered from
    exactly that step's state. Frames are fresh arrays the caller may keep.
    Bad states raise ValueError here, before the first frame is asked for."""
    renderer = get_renderer(env_name, width=width, height=height, camera=camera)
    qpos, qvel = check_states(renderer, qpos, qvel)
    return _frames(renderer, qpos, qvel)


def _frames(
    renderer: SceneRenderer, qpos: np.ndarray, qvel: np.ndarray
) -> Iterator[np.ndarray]:
    for qpos_t, qvel_t in zip(qpos, qvel, strict=True):
        renderer.set_state(qpos_t, qvel_t)
        yield renderer.render()


def render_clip(
    env_name: str,
    qpos: np.ndarray,
    qvel: np.ndarray,
    *,
    width: int = 320,
    height: int = 240,
    camera: str = TRACKING_CAMERA,
) -> np.ndarray:
    """Renders a segment: qpos (T, nq), qvel (T, nv) -> frames (T, H, W, 3) uint8."""
    frames = iter_clip_frames(
        env_name, qpos, qvel, width=width, height=height, camera=camera
    )
    return np.stack(list(frames))
