"""How fast do pair videos render, and how close is that to bare rendering?

Makes real walker states by stepping dm_control's walker with smooth sinusoidal
actions, then for each pair, interleaved so that load from other processes hits
both alike:

* pipeline: `render_pair_video` end to end (set state, render, compose, encode,
  write) for the two 100-step segments, i.e. 200 clip frames;
* raw: the same 200 states through bare `physics.render` of a dm_control physics
  with the same restyled scene (model, flags, floor and backdrop) at the same
  size, from the model's own side camera, with only the render calls timed.

Ends with one JSON line: pipeline_fps (clip frames per second through the whole
pipeline), raw_fps, ratio = pipeline_fps / raw_fps, seconds_per_pair.

    MUJOCO_GL=egl .venv/bin/python benchmarks/render.py [--pairs 6]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rendering.pipeline import render_pair_video
from rendering.robots import load_environment, render_physics
from rendering.scenes import SCENES, decorate_scene, style_model

SEGMENT_STEPS = 100
RAW_CAMERA = {"walker": "side", "hopper": "track", "humanoid": "side"}  # side views


def make_segments(
    env_name: str, count: int, *, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`count` segments of (qpos (100, nq), qvel (100, nv)) from rollouts with
    smooth random sinusoidal actions, one episode per segment."""
    env = load_environment(env_name, seed=seed)
    rng = np.random.default_rng(seed)
    action_dim = env.action_spec().shape[0]
    segments = []
    for _ in range(count):
        env.reset()
        frequency = rng.uniform(0.5, 2.0, action_dim)  # Hz
        phase = rng.uniform(0, 2 * np.pi, action_dim)
        amplitude = rng.uniform(0.3, 1.0, action_dim)
        dt = env.control_timestep()
        qpos, qvel = [], []
        for step in range(SEGMENT_STEPS):
            action = amplitude * np.sin(2 * np.pi * frequency * step * dt + phase)
            env.step(action)
            qpos.append(env.physics.data.qpos.copy())
            qvel.append(env.physics.data.qvel.copy())
        segments.append((np.array(qpos), np.array(qvel)))
    return segments


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="walker", choices=sorted(SCENES))
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    args = parser.parse_args()

    segments = make_segments(args.env, 2 * args.pairs + 2)
    pairs = [(segments[2 * i], segments[2 * i + 1]) for i in range(args.pairs + 1)]
    warmup, pairs = pairs[0], pairs[1:]

    raw_physics = render_physics(args.env)
    style_model(raw_physics.model.ptr)
    camera = RAW_CAMERA[args.env]

    def decorate(physics, scene) -> None:
        decorate_scene(physics.model.ptr, scene)

    def render_raw(states: tuple[np.ndarray, np.ndarray]) -> float:
        seconds = 0.0
        for qpos, qvel in zip(*states, strict=True):
            raw_physics.data.qpos[:] = qpos
            raw_physics.data.qvel[:] = qvel
            raw_physics.forward()
            start = time.perf_counter()
            raw_physics.render(
                args.height, args.width, camera_id=camera, scene_callback=decorate
            )
            seconds += time.perf_counter() - start
        return seconds

    pipeline_seconds = raw_seconds = 0.0
    clip_frames = 0
    video_bytes = 0
    with tempfile.TemporaryDirectory() as tmp:
        size = {"width": args.width, "height": args.height}
        render_pair_video(args.env, *warmup, Path(tmp) / "warmup.mp4", **size)
        render_raw(warmup[0])
        for i, (left, right) in enumerate(tqdm(pairs, desc="pairs", file=sys.stderr)):
            raw_seconds += render_raw(left) + render_raw(right)
            out = Path(tmp) / f"pair{i}.mp4"
            start = time.perf_counter()
            render_pair_video(args.env, left, right, out, **size)
            pipeline_seconds += time.perf_counter() - start
            clip_frames += len(left[0]) + len(right[0])
            video_bytes += out.stat().st_size
    raw_physics.free()  # before interpreter exit tears EGL down under it

    pipeline_fps = clip_frames / pipeline_seconds
    raw_fps = clip_frames / raw_seconds
    print(
        json.dumps(
            {
                "pipeline_fps": round(pipeline_fps, 1),
                "raw_fps": round(raw_fps, 1),
                "ratio": round(pipeline_fps / raw_fps, 3),
                "seconds_per_pair": round(pipeline_seconds / len(pairs), 3),
                "width": args.width,
                "height": args.height,
                "pairs": len(pairs),
                "env": args.env,
                "kb_per_pair": round(video_bytes / len(pairs) / 1024, 1),
                "load_avg_1m": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
