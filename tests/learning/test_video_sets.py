"""Video sets for the sorting evaluation: preferences, start states, rollouts
from recorded states, and the rendered videos (tiny and short here; the
paper's 5 s and 3 s are the defaults)."""

from __future__ import annotations

import imageio_ffmpeg
import numpy as np
import pytest
import torch

from learning.evaluation.video_sets import (
    LEVELS,
    VideoSetSettings,
    current_strength,
    level_preferences,
    render_video_set,
    rollout_levels,
    start_steps,
    steps_for,
)

torch.set_num_threads(1)
ATTRIBUTES = ("speed", "torso_height", "stride", "leg_preference", "humanness")


class LevelSeekingPolicy:
    """A real (if simple) Walker controller: its torque grows with the target of
    the one attribute asked for, so the three levels move differently. It
    keeps what it was asked, so the test can check the preferences."""

    name = "level-seeking"
    env = "walker"
    attributes = ATTRIBUTES

    def __init__(self):
        self.seen: list[tuple[np.ndarray, np.ndarray]] = []

    def reset(self, n_trials: int) -> None:
        self.seen.clear()

    def act(self, observations, target, mask):
        self.seen.append((target.copy(), mask.copy()))
        asked = (target * mask).sum(axis=1, keepdims=True)  # (B, 1)
        pattern = np.sin(np.arange(6))[None, :]  # (1, act_dim)
        return np.clip(2.0 * (asked - 0.5) * pattern, -1.0, 1.0)


class MeanHeightScorer:
    """Strength of a window: its mean first observation value, squashed."""

    attributes = ATTRIBUTES

    def __init__(self):
        self.windows = []

    def __call__(self, observations):
        self.windows.append(observations.copy())
        value = 1 / (1 + np.exp(-observations[:, :, 0].mean(axis=1)))  # (N,)
        return np.repeat(value[:, None], len(self.attributes), axis=1)


def test_only_the_asked_attribute_is_unmasked_at_each_level():
    targets, masks = level_preferences(ATTRIBUTES, "stride", LEVELS, steps=4)
    assert targets.shape == masks.shape == (3, 4, len(ATTRIBUTES))
    stride = ATTRIBUTES.index("stride")
    np.testing.assert_allclose(targets[:, 0, stride], [0.1, 0.5, 0.9])
    assert (masks[:, :, stride] == 1).all()
    assert masks.sum() == 3 * 4  # every other attribute is masked out
    with pytest.raises(ValueError, match="no attribute 'flight'"):
        level_preferences(ATTRIBUTES, "flight", LEVELS, steps=4)


def test_settings_refuse_what_cannot_be_rendered():
    with pytest.raises(ValueError, match="even width"):
        VideoSetSettings(width=33)
    with pytest.raises(ValueError, match="increase"):
        VideoSetSettings(levels=(0.9, 0.1, 0.5))
    with pytest.raises(ValueError, match="seconds must be positive"):
        VideoSetSettings(seconds=0)
    assert VideoSetSettings().before_for("walker") == 3.0  # the paper's Walker
    assert VideoSetSettings().before_for("hopper") == 0.0
    assert VideoSetSettings(before_seconds=1.0).before_for("hopper") == 1.0
    assert steps_for(5.0, 0.025) == 200 and steps_for(0.0, 0.025) == 0


def test_start_steps_have_their_history_in_the_same_episode(tiny_behaviour):
    rng = np.random.default_rng(0)
    starts = start_steps(tiny_behaviour, 20, history=50, rng=rng)
    episodes = tiny_behaviour.episode_ids
    assert len(set(starts.tolist())) == 20
    for start in starts:
        assert episodes[start - 50] == episodes[start]
        assert start - 50 >= 0
    with pytest.raises(ValueError, match="start states are needed"):
        start_steps(tiny_behaviour, 10, history=299, rng=rng)


def test_current_strength_judges_the_window_before_the_start(tiny_behaviour):
    scorer = MeanHeightScorer()
    value = current_strength(
        scorer, tiny_behaviour, 120, horizon=32, attribute="torso_height"
    )
    window = scorer.windows[0]
    assert window.shape == (1, 32, tiny_behaviour.observations.shape[1])
    np.testing.assert_array_equal(window[0], tiny_behaviour.observations[89:121])
    expected = 1 / (1 + np.exp(-tiny_behaviour.observations[89:121, 0].mean()))
    assert value == pytest.approx(float(expected), rel=1e-5)
    with pytest.raises(ValueError, match="fewer than 31 earlier steps"):
        current_strength(scorer, tiny_behaviour, 310, horizon=32, attribute="speed")


def test_a_video_set_is_three_levels_from_one_recorded_state(tiny_behaviour, tmp_path):
    policy = LevelSeekingPolicy()
    settings = VideoSetSettings(seconds=0.25, before_seconds=0.1, width=64, height=48)
    start = 100
    rollouts = rollout_levels(policy, tiny_behaviour, start, "speed", settings)

    steps = steps_for(0.25, 0.025)  # 10 control steps
    assert rollouts.qpos.shape[:2] == (3, steps + 1)
    assert rollouts.fps == 40  # real time: one frame per 25 ms step
    for level in range(3):  # every level starts from the recorded state
        np.testing.assert_allclose(rollouts.qpos[level, 0], tiny_behaviour.qpos[start])
    assert not np.allclose(rollouts.qpos[0, -1], rollouts.qpos[2, -1])
    target, mask = policy.seen[0]
    speed = ATTRIBUTES.index("speed")
    np.testing.assert_allclose(target[:, speed], LEVELS)
    np.testing.assert_array_equal(mask.sum(axis=1), [1, 1, 1])
    # The motion before the change is the dataset's own, up to the start.
    np.testing.assert_array_equal(
        rollouts.before_qpos, tiny_behaviour.qpos[start - 4 : start + 1]
    )

    paths = [tmp_path / f"level-{i}.mp4" for i in range(3)]
    written = render_video_set(
        rollouts,
        paths,
        tmp_path / "before.mp4",
        width=64,
        height=48,
        rng=np.random.default_rng(3),
    )
    assert written == [*paths, tmp_path / "before.mp4"]  # in level order
    # Rendered in the order the generator drew (0.9 first here), not by level:
    # the files' times tell nothing about the levels.
    assert list(np.random.default_rng(3).permutation(3)) == [2, 1, 0]
    by_time = sorted(range(3), key=lambda i: paths[i].stat().st_mtime_ns)
    assert by_time == [2, 1, 0]
    # Nor do their lengths: the files are padded to one size.
    assert len({path.stat().st_size for path in paths}) == 1
    for path in paths:
        assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == steps + 1
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "before.mp4"))[0] == 5
    with pytest.raises(ValueError, match="give its path"):
        render_video_set(rollouts, paths, None, width=64, height=48)


def test_a_start_without_enough_history_is_refused(tiny_behaviour):
    settings = VideoSetSettings(seconds=0.1, before_seconds=1.0, width=64, height=48)
    with pytest.raises(ValueError, match="fewer than 40 earlier steps"):
        rollout_levels(LevelSeekingPolicy(), tiny_behaviour, 10, "speed", settings)
