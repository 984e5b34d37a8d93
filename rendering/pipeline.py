"""States in, mp4 out: the videos annotators watch.

A pair video shows two segments side by side ("Left" | "Right"); a single video
shows one segment, for questionnaires. Each frame is rendered, composed and
handed to ffmpeg before the next is rendered, so encoding runs alongside
rendering and no clip is held in memory.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from rendering.clips import CLIP_FPS, iter_clip_frames
from rendering.compose import PairComposer, SingleComposer
from rendering.scenes import TRACKING_CAMERA
from rendering.video import Mp4Writer

States = tuple[np.ndarray, np.ndarray]  # (qpos (T, nq), qvel (T, nv))


def render_pair_video(
    env_name: str,
    left: States,
    right: States,
    out_path: str | os.PathLike[str],
    *,
    width: int = 320,
    height: int = 240,
    fps: int = CLIP_FPS,
    camera: str = TRACKING_CAMERA,
    captions: tuple[str, str] = ("Left", "Right"),
) -> Path:
    """Renders two equally long segments side by side into an mp4 at `out_path`."""
    left_frames = iter_clip_frames(
        env_name, *left, width=width, height=height, camera=camera
    )
    right_frames = iter_clip_frames(
        env_name, *right, width=width, height=height, camera=camera
    )
    left_steps, right_steps = len(left[0]), len(right[0])
    if left_steps != right_steps:
        raise ValueError(
            f"left and right segments must be equally long, got {left_steps} "
            f"and {right_steps} steps"
        )
    composer = PairComposer(width, height, captions=captions)
    frame_height, frame_width, _ = composer.frame_shape
    with Mp4Writer(out_path, width=frame_width, height=frame_height, fps=fps) as mp4:
        for left_frame, right_frame in zip(left_frames, right_frames, strict=True):
            mp4.write(composer.compose(left_frame, right_frame))
    return Path(out_path)


def render_single_video(
    env_name: str,
    clip: States,
    out_path: str | os.PathLike[str],
    *,
    width: int = 320,
    height: int = 240,
    fps: int = CLIP_FPS,
    camera: str = TRACKING_CAMERA,
    caption: str | None = None,
) -> Path:
    """Renders one segment into an mp4, under `caption` if one is given."""
    frames = iter_clip_frames(
        env_name, *clip, width=width, height=height, camera=camera
    )
    composer = SingleComposer(width, height, caption=caption)
    frame_height, frame_width, _ = composer.frame_shape
    with Mp4Writer(out_path, width=frame_width, height=frame_height, fps=fps) as mp4:
        for frame in frames:
            mp4.write(composer.compose(frame))
    return Path(out_path)
