"""Video sets for the human sorting evaluation (paper, "Evaluation by humans").

A video set shows one attribute at three strengths. From one start state the
policy runs three times in lock-step, with that attribute's target at 0.1, 0.5
and 0.9 and every other attribute masked out, for ``seconds`` of motion each;
evaluators then sort the three shuffled videos. For Walker the set also shows
the motion that led to the start state (``before_seconds`` of the dataset's
own recording) together with the attribute's strength over it, as the paper's
evaluators were told ("its current strength value").

Videos play in real time: one frame per control step at ``1 / dt`` frames per
second, so 5 seconds of motion make a 5-second video. A trial whose simulation
fails is frozen at its last good state (`learning.evaluation.trials.rollout`), so the
three videos of a set are always equally long.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from learning.data.datasets import BehaviourData
from learning.models.policy import Policy, StrengthScorer

LEVELS = (0.1, 0.5, 0.9)  # the paper's levels 0, 1 and 2
UNMASKED_TARGET = 0.5  # the value of masked-out attributes (ignored by the policy)
# The paper shows the past motion for Walker only.
BEFORE_SECONDS = {"walker": 3.0}


@dataclass(frozen=True)
class VideoSetSettings:
    """How long and how large the videos are; the defaults are the paper's."""

    levels: tuple[float, ...] = LEVELS
    seconds: float = 5.0  # motion per level after the change
    # Motion before the change; None: BEFORE_SECONDS for the env (else none).
    before_seconds: float | None = None
    width: int = 320
    height: int = 240

    def __post_init__(self) -> None:
        if len(self.levels) < 2 or any(not 0.0 <= x <= 1.0 for x in self.levels):
            raise ValueError(
                f"levels must be at least two strengths in [0, 1], got {self.levels}"
            )
        if list(self.levels) != sorted(set(self.levels)):
            raise ValueError(f"levels must increase, got {self.levels}")
        if not self.seconds > 0:
            raise ValueError(f"seconds must be positive, got {self.seconds}")
        if self.before_seconds is not None and self.before_seconds < 0:
            raise ValueError(
                f"before_seconds must not be negative, got {self.before_seconds}"
            )
        if self.width % 2 or self.height % 2 or self.width < 16 or self.height < 16:
            raise ValueError(
                f"videos need an even width and height of at least 16 px, got "
                f"{self.width}x{self.height}"
            )

    def before_for(self, env: str) -> float:
        if self.before_seconds is None:
            return BEFORE_SECONDS.get(env, 0.0)
        return self.before_seconds


def steps_for(seconds: float, dt: float) -> int:
    """Control steps in ``seconds`` of motion (at least one when seconds > 0)."""
    return max(int(round(seconds / dt)), 1) if seconds > 0 else 0


def start_steps(
    data: BehaviourData, n: int, *, history: int, rng: np.random.Generator
) -> np.ndarray:
    """``n`` distinct dataset steps with ``history`` earlier steps in their episode.

    A set starts from a recorded state, so the motion that led to it is the
    dataset's own; the start itself is state ``history`` of that stretch.
    """
    if not data.renderable:
        raise ValueError("the dataset stores no joint states; no set can start")
    episodes = np.asarray(data.episode_ids)
    steps = np.arange(data.n_steps)
    first_of_episode = np.searchsorted(episodes, episodes, side="left")
    valid = steps[steps - first_of_episode >= history]
    if len(valid) < n:
        raise ValueError(
            f"the dataset has {len(valid)} steps with {history} earlier steps in "
            f"their episode; {n} start states are needed"
        )
    return np.sort(rng.choice(valid, size=n, replace=False))


def current_strength(
    scorer: StrengthScorer,
    data: BehaviourData,
    start: int,
    *,
    horizon: int,
    attribute: str,
) -> float:
    """The attribute's strength in [0, 1] over the ``horizon`` steps up to ``start``.

    The planner's own scorer (the attribute strength model, normalised like its
    training labels) judges the motion the evaluator sees before the change.
    """
    first = start - horizon + 1
    if first < 0 or data.episode_ids[first] != data.episode_ids[start]:
        raise ValueError(
            f"step {start} has fewer than {horizon - 1} earlier steps in its episode"
        )
    window = np.asarray(data.observations[first : start + 1], np.float32)[None]
    strengths = scorer(window)  # (1, k)
    return float(strengths[0, list(scorer.attributes).index(attribute)])


def level_preferences(
    attributes: Sequence[str], attribute: str, levels: Sequence[float], steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Targets and masks (len(levels), steps, k): only ``attribute`` is asked for."""
    if attribute not in attributes:
        raise ValueError(
            f"the policy has no attribute {attribute!r}; it has {list(attributes)}"
        )
    index = list(attributes).index(attribute)
    k = len(attributes)
    target = np.full((len(levels), k), UNMASKED_TARGET, np.float32)
    target[:, index] = levels
    mask = np.zeros((len(levels), k), np.float32)
    mask[:, index] = 1.0
    return (
        np.repeat(target[:, None], steps, axis=1),  # (L, T, k)
        np.repeat(mask[:, None], steps, axis=1),  # (L, T, k)
    )


@dataclass
class LevelRollouts:
    """The states one video set shows."""

    env: str
    attribute: str
    levels: tuple[float, ...]
    start: int  # dataset step the levels start from
    dt: float  # control timestep: the videos play 1 / dt frames per second
    qpos: np.ndarray  # (L, T+1, nq), step 0 is the start state
    qvel: np.ndarray  # (L, T+1, nv)
    diverged: np.ndarray  # (L,) bool
    before_qpos: np.ndarray | None  # (B+1, nq) the recorded motion up to the start
    before_qvel: np.ndarray | None  # (B+1, nv)

    @property
    def fps(self) -> int:
        return max(int(round(1.0 / self.dt)), 1)


def rollout_levels(
    policy: Policy,
    data: BehaviourData,
    start: int,
    attribute: str,
    settings: VideoSetSettings = VideoSetSettings(),
) -> LevelRollouts:
    """Run ``policy`` from dataset step ``start`` once per level (see the module)."""
    from learning.data.envs import make_env
    from learning.evaluation.trials import rollout

    env = policy.env
    dt = make_env(env).control_timestep
    steps = steps_for(settings.seconds, dt)
    before = steps_for(settings.before_for(env), dt)
    if (
        start - before < 0
        or data.episode_ids[start - before] != data.episode_ids[start]
    ):
        raise ValueError(
            f"step {start} has fewer than {before} earlier steps in its episode"
        )
    targets, masks = level_preferences(
        policy.attributes, attribute, settings.levels, steps
    )
    n = len(settings.levels)
    qpos0 = np.repeat(np.asarray(data.qpos[start], np.float64)[None], n, axis=0)
    qvel0 = np.repeat(np.asarray(data.qvel[start], np.float64)[None], n, axis=0)
    runs = rollout(policy, env, qpos0, qvel0, targets, masks)
    return LevelRollouts(
        env=env,
        attribute=attribute,
        levels=tuple(settings.levels),
        start=int(start),
        dt=dt,
        qpos=runs.qpos,
        qvel=runs.qvel,
        diverged=runs.diverged,
        before_qpos=(
            np.asarray(data.qpos[start - before : start + 1]) if before else None
        ),
        before_qvel=(
            np.asarray(data.qvel[start - before : start + 1]) if before else None
        ),
    )


def render_video_set(
    rollouts: LevelRollouts,
    level_paths: Sequence[str | os.PathLike],
    before_path: str | os.PathLike | None,
    *,
    width: int = 320,
    height: int = 240,
    rng: np.random.Generator | None = None,
) -> list[Path]:
    """Write one mp4 per level, and the before-video if any; return their paths
    in level order (the before-video last).

    The videos carry no caption, the levels are rendered in a random order
    (``rng``; by default one seeded from the OS), and their files are padded
    to one size (`rendering.video.pad_mp4`), so neither a video, the time its
    file was written nor its length tells the level.
    """
    from rendering.pipeline import render_single_video
    from rendering.video import pad_mp4

    if len(level_paths) != len(rollouts.levels):
        raise ValueError(
            f"{len(rollouts.levels)} levels need as many paths, got {len(level_paths)}"
        )
    if rollouts.before_qpos is not None and before_path is None:
        raise ValueError("this set has motion before the change: give its path")
    rng = np.random.default_rng() if rng is None else rng
    order = [int(i) for i in rng.permutation(len(level_paths))]
    written: dict[int, Path] = {}
    for i in order:
        written[i] = render_single_video(
            rollouts.env,
            (rollouts.qpos[i], rollouts.qvel[i]),
            level_paths[i],
            width=width,
            height=height,
            fps=rollouts.fps,
        )
    # A faster or livelier motion encodes to a larger file: pad them all.
    size = max(path.stat().st_size for path in written.values()) + 8
    for i in order:
        pad_mp4(written[i], size)
    paths = [written[i] for i in range(len(level_paths))]
    before = rollouts.before_qpos, rollouts.before_qvel
    if before[0] is not None and before[1] is not None and before_path is not None:
        paths.append(
            render_single_video(
                rollouts.env,
                (before[0], before[1]),
                before_path,
                width=width,
                height=height,
                fps=rollouts.fps,
            )
        )
    return paths
