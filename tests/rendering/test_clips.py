import numpy as np
import pytest

from rendering.clips import render_clip
from rendering.compose import CAPTION_BAND_PX, SEPARATOR_PX, compose_pair
from rendering.scenes import SCENES, get_renderer
from tests.rendering.states import ROOTX, walker_segment


def test_clip_has_one_frame_per_step_and_frames_change_as_the_robot_moves():
    qpos, qvel = walker_segment(8)
    clip = render_clip("walker", qpos, qvel)
    assert clip.shape == (8, 240, 320, 3)
    assert clip.dtype == np.uint8
    changes = np.abs(np.diff(clip.astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
    assert (changes > 0.5).all(), changes


def test_the_same_state_renders_the_same_frame():
    qpos, qvel = walker_segment(6)
    first = render_clip("walker", qpos[[2]], qvel[[2]])
    render_clip("walker", qpos, qvel)  # other states in between
    again = render_clip("walker", qpos[[2]], qvel[[2]])
    assert np.array_equal(first, again)


def test_camera_follows_the_robot_over_a_floor_with_a_1m_grid():
    """Moved by whole metres, the robot looks the same as before, up to float
    rounding (the camera tracks it and the grid repeats every metre); moved by
    half a metre, the grid lines have shifted under it."""
    qpos, qvel = walker_segment(1)
    here = render_clip("walker", qpos, qvel).astype(np.int16)

    def difference(shift_m: float) -> float:
        moved = qpos.copy()
        moved[:, ROOTX] += shift_m
        there = render_clip("walker", moved, qvel).astype(np.int16)
        return float(np.abs(here - there).mean())

    assert difference(1.0) < 0.01 and difference(7.0) < 0.01
    assert difference(0.5) > 1.0


@pytest.mark.parametrize("env_name", sorted(set(SCENES) - {"walker"}))
def test_other_scenes_render_their_robot(env_name):
    renderer = get_renderer(env_name)
    qpos = renderer.model.qpos0[None].copy()
    clip = render_clip(env_name, qpos, np.zeros((1, renderer.nv)))
    assert clip.shape == (1, 240, 320, 3)
    # The robot is orange; sky and floor are blue-grey.
    red, blue = clip[0, ..., 0].astype(int), clip[0, ..., 2].astype(int)
    assert ((red - blue) > 60).sum() > 500


def test_a_model_camera_can_be_used_by_name():
    qpos, qvel = walker_segment(1)
    clip = render_clip("walker", qpos, qvel, camera="side", width=160, height=120)
    assert clip.shape == (1, 120, 160, 3)


def test_wrong_qpos_width_names_the_expected_shape():
    qpos, qvel = walker_segment(4)
    with pytest.raises(ValueError, match=r"qpos for walker must have shape \(T, 9\)"):
        render_clip("walker", qpos[:, :7], qvel)
    with pytest.raises(ValueError, match=r"qpos for walker must have shape \(T, 9\)"):
        render_clip("walker", qpos[0], qvel)


def test_bad_inputs_are_refused_clearly():
    qpos, qvel = walker_segment(4)
    with pytest.raises(ValueError, match=r"qvel for walker must have shape \(T, 9\)"):
        render_clip("walker", qpos, qvel[:, :3])
    with pytest.raises(ValueError, match="same number of steps"):
        render_clip("walker", qpos, qvel[:3])
    with pytest.raises(ValueError, match="finite"):
        render_clip("walker", np.full_like(qpos, np.nan), qvel)
    with pytest.raises(ValueError, match="unknown env 'cheetah'"):
        render_clip("cheetah", qpos, qvel)
    with pytest.raises(ValueError, match="no camera 'top'"):
        render_clip("walker", qpos, qvel, camera="top")


def test_compose_pair_puts_clips_side_by_side_under_captions():
    left = np.zeros((2, 240, 320, 3), np.uint8)
    right = np.full((2, 240, 320, 3), 255, np.uint8)
    frames = compose_pair(left, right)
    assert frames.shape == (2, CAPTION_BAND_PX + 240, 2 * 320 + SEPARATOR_PX, 3)
    body = frames[:, CAPTION_BAND_PX:]
    assert (body[:, :, :320] == 0).all()
    assert (body[:, :, 320 + SEPARATOR_PX :] == 255).all()
    band = frames[0, :CAPTION_BAND_PX]
    # Dark caption text is drawn over each half of the light band.
    assert (band[:, :320] < 100).any() and (band[:, 324:] < 100).any()
