"""Content-addressed video cache: a video's file name is the hash of everything
that decides its pixels, so asking twice renders once.

A key covers the data set version (`dataset_hash`), which segments in which
order, the env, camera, size, fps, captions and `RENDERER_VERSION`. Bump
`RENDERER_VERSION` whenever a change to `rendering/` changes what videos look
like; old files then simply stop being found.

Two workers rendering the same key at once each write a temporary file and
rename it into place (`Mp4Writer`), so the cached file is always whole.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

from rendering.clips import CLIP_FPS
from rendering.pipeline import States, render_pair_video
from rendering.scenes import TRACKING_CAMERA, check_env_name

RENDERER_VERSION = "1"

Segment = tuple[int, int]  # (start step in the data set, length in steps)


def video_key(
    *,
    dataset_hash: str,
    segments: tuple[Segment, ...],
    env: str,
    camera: str,
    width: int,
    height: int,
    kind: str,
    fps: int = CLIP_FPS,
    captions: tuple[str, ...] = (),
) -> str:
    """sha256 hex digest naming one video."""
    fields = {
        "renderer_version": RENDERER_VERSION,
        "dataset_hash": dataset_hash,
        "segments": [[int(start), int(length)] for start, length in segments],
        "env": env,
        "camera": camera,
        "width": int(width),
        "height": int(height),
        "kind": kind,
        "fps": int(fps),
        "captions": list(captions),
    }
    encoded = json.dumps(fields, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(encoded.encode()).hexdigest()


def video_path(cache_dir: str | os.PathLike[str], key: str) -> Path:
    return Path(cache_dir) / key[:2] / f"{key}.mp4"


def render_pair_cached(
    cache_dir: str | os.PathLike[str],
    *,
    dataset_hash: str,
    env_name: str,
    left_start: int,
    right_start: int,
    left: States,
    right: States,
    width: int = 320,
    height: int = 240,
    fps: int = CLIP_FPS,
    camera: str = TRACKING_CAMERA,
    captions: tuple[str, str] = ("Left", "Right"),
) -> Path:
    """The pair video for these two segments, rendered only if not cached yet.

    `left_start`/`right_start` locate the segments in the data set named by
    `dataset_hash`; `left`/`right` are their (qpos, qvel) states.
    """
    check_env_name(env_name)
    key = video_key(
        dataset_hash=dataset_hash,
        segments=((left_start, len(left[0])), (right_start, len(right[0]))),
        env=env_name,
        camera=camera,
        width=width,
        height=height,
        kind="pair",
        fps=fps,
        captions=captions,
    )
    path = video_path(cache_dir, key)
    if path.is_file():
        return path
    return render_pair_video(
        env_name,
        left,
        right,
        path,
        width=width,
        height=height,
        fps=fps,
        camera=camera,
        captions=captions,
    )
