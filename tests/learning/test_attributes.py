import numpy as np
import pytest

from learning.data.attributes import (
    ATTRIBUTES,
    WALKER_FALL_HEIGHT,
    attribute_names,
    get_attribute,
    pair_label,
    pair_labels,
    segment_attributes,
)
from learning.data.quantities import ENV_TASKS, env_model, env_spec, segment_quantities

T = 100

# Walker qpos layout: rootz, rootx, rooty, right hip/knee/ankle, left hip/knee/ankle.
W_ROOTZ, W_ROOTX, W_ROOTY, W_RIGHT_HIP, W_LEFT_HIP = 0, 1, 2, 3, 6
# Hip to foot-body origin in the walker model: 0.3 + 0.7 + 0.25 m down the leg.
WALKER_LEG = 0.95
# Hopper qpos layout: rootx, rootz (the torso height), rooty, thigh, leg, foot.
H_ROOTX, H_ROOTZ = 0, 1


def still(env: str, steps: int = T) -> tuple[np.ndarray, np.ndarray]:
    """qpos at the model's reference pose and zero qvel, for ``steps`` steps."""
    model = env_model(env)
    return np.tile(model.qpos0, (steps, 1)), np.zeros((steps, model.nv))


def dt(env: str) -> float:
    return env_spec(env).control_dt


def walker_gait(left_hip: np.ndarray, right_hip: np.ndarray) -> np.ndarray:
    qpos, _ = still("walker", len(left_hip))
    qpos[:, W_LEFT_HIP] = left_hip
    qpos[:, W_RIGHT_HIP] = right_hip
    return qpos


def test_attribute_tables_match_the_paper():
    assert set(ATTRIBUTES) == set(ENV_TASKS)
    assert attribute_names("walker") == [
        "speed",
        "torso_height",
        "stride",
        "leg_preference",
        "humanness",
    ]
    assert attribute_names("hopper") == ["speed", "jump_height"]
    assert attribute_names("humanoid") == ["speed", "head_height", "humanness"]
    for attributes in ATTRIBUTES.values():
        for attribute in attributes:
            assert attribute.definition and attribute.label
            assert (attribute.threshold is not None) == attribute.has_script
    assert not get_attribute("walker", "humanness").has_script


@pytest.mark.parametrize("env", sorted(ENV_TASKS))
def test_scripts_cover_exactly_the_scripted_attributes(env):
    qpos, qvel = still(env, 5)
    scripted = {a.name for a in ATTRIBUTES[env] if a.has_script}
    assert set(segment_attributes(env, qpos, qvel, dt(env))) == scripted


# ---------------------------------------------------------------- walker


def test_walker_speed_from_forward_motion():
    qpos, qvel = still("walker")
    qpos[:, W_ROOTX] = 3.0 + 2.0 * dt("walker") * np.arange(T)
    qpos[:, W_ROOTY] = 0.05 * np.sin(np.arange(T))  # pitching does not move the torso
    values = segment_attributes("walker", qpos, qvel, dt("walker"))
    assert values["speed"] == pytest.approx(2.0, abs=1e-6)

    qpos[:, W_ROOTX] = -qpos[:, W_ROOTX]  # walking left is negative speed
    values = segment_attributes("walker", qpos, qvel, dt("walker"))
    assert values["speed"] == pytest.approx(-2.0, abs=1e-6)


def test_single_step_speed_uses_qvel():
    qpos, qvel = still("walker", 1)
    qvel[0, W_ROOTX] = 1.5
    assert segment_attributes("walker", qpos, qvel, 0.025)["speed"] == 1.5


def test_walker_torso_height_follows_rootz():
    qpos, qvel = still("walker")
    base = segment_attributes("walker", qpos, qvel, dt("walker"))["torso_height"]
    qpos[:, W_ROOTZ] = -0.2
    lowered = segment_attributes("walker", qpos, qvel, dt("walker"))["torso_height"]
    assert base == pytest.approx(1.3)
    assert lowered - base == pytest.approx(-0.2, abs=1e-12)


def test_walker_stride_is_the_widest_foot_gap():
    angle = np.linspace(0.0, 0.4, T)  # legs open steadily to +-0.4 rad
    qpos = walker_gait(left_hip=angle, right_hip=-angle)
    values = segment_attributes("walker", qpos, np.zeros((T, 9)), dt("walker"))
    assert values["stride"] == pytest.approx(2 * WALKER_LEG * np.sin(0.4), abs=1e-9)

    closed = walker_gait(np.zeros(T), np.zeros(T))
    values = segment_attributes("walker", closed, np.zeros((T, 9)), dt("walker"))
    assert values["stride"] == pytest.approx(0.0, abs=1e-12)


def test_walker_stride_counts_falling_as_weaker():
    qpos = walker_gait(np.full(T, 0.3), np.full(T, -0.3))
    qvel = np.zeros((T, 9))
    upright = segment_attributes("walker", qpos, qvel, dt("walker"))["stride"]

    half_fallen = qpos.copy()
    half_fallen[T // 2 :, W_ROOTZ] = WALKER_FALL_HEIGHT - 1.3 - 0.1  # torso low
    assert segment_attributes("walker", half_fallen, qvel, dt("walker"))[
        "stride"
    ] == pytest.approx(upright / 2)

    lying = qpos.copy()
    lying[:, W_ROOTY] = np.pi / 2  # torso horizontal at full height
    assert segment_attributes("walker", lying, qvel, dt("walker"))["stride"] == 0.0


def test_walker_leg_preference_sign_flips_with_a_mirrored_gait():
    phase = 2 * np.pi * np.arange(T) / 50  # two full gait cycles
    # Left leg swings well forward while the right one trails behind.
    left_hip = 0.35 + 0.15 * np.sin(phase)
    right_hip = -0.15 + 0.15 * np.sin(phase + np.pi)
    qvel = np.zeros((T, 9))
    left_led = segment_attributes(
        "walker", walker_gait(left_hip, right_hip), qvel, dt("walker")
    )["leg_preference"]
    right_led = segment_attributes(
        "walker", walker_gait(right_hip, left_hip), qvel, dt("walker")
    )["leg_preference"]
    assert left_led > 0.3
    assert right_led == pytest.approx(-left_led, abs=1e-9)

    # A symmetric gait over full cycles has no preference.
    even = walker_gait(0.3 * np.sin(phase), 0.3 * np.sin(phase + np.pi))
    even_value = segment_attributes("walker", even, qvel, dt("walker"))
    assert even_value["leg_preference"] == pytest.approx(0.0, abs=1e-9)
    assert pair_label("walker", "leg_preference", left_led, 0.0) == "left"


# ---------------------------------------------------------------- hopper


def test_hopper_hop_reaches_the_set_height():
    qpos, qvel = still("hopper")
    time = np.arange(T) * dt("hopper")
    # Parabolic hops of 20 steps, repeated, peaking 0.4 m up at their 10th step.
    phase = (np.arange(T) % 20) / 20
    qpos[:, H_ROOTZ] += 0.4 * 4 * phase * (1 - phase)
    qpos[:, H_ROOTX] = 1.2 * time
    values = segment_attributes("hopper", qpos, qvel, dt("hopper"))
    standing_torso_z = segment_quantities("hopper", still("hopper", 1)[0])["torso_z"][0]
    assert standing_torso_z == pytest.approx(1.25)
    assert values["jump_height"] == pytest.approx(standing_torso_z + 0.4, abs=1e-9)
    assert values["speed"] == pytest.approx(1.2, abs=1e-6)


# ---------------------------------------------------------------- humanoid


def test_humanoid_head_height_and_speed():
    qpos, qvel = still("humanoid")
    reference = segment_quantities("humanoid", qpos[:1])
    head_above_root = reference["head_z"][0] - qpos[0, 2]
    qpos[:, 2] = 1.1  # root (torso) lowered to a crouch
    qpos[:, 0] = 1.5 * dt("humanoid") * np.arange(T)
    qpos[:, 1] = 0.3 * dt("humanoid") * np.arange(T)  # sideways drift is not speed
    values = segment_attributes("humanoid", qpos, qvel, dt("humanoid"))
    assert values["head_height"] == pytest.approx(1.1 + head_above_root, abs=1e-9)
    assert values["speed"] == pytest.approx(1.5, abs=1e-6)


def test_quantities_have_the_documented_keys():
    assert {"x", "torso_z", "torso_upright", "left_foot", "right_foot"} <= set(
        segment_quantities("walker", still("walker", 2)[0])
    )
    assert "foot" in segment_quantities("hopper", still("hopper", 2)[0])
    humanoid = segment_quantities("humanoid", still("humanoid", 2)[0])
    assert humanoid["left_foot"].shape == (2, 3) and "head_z" in humanoid


def test_not_renderable_segments_are_refused():
    qpos, qvel = still("walker", 3)
    qpos[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        segment_attributes("walker", qpos, qvel, 0.025)


def test_wrong_widths_are_refused():
    qpos, qvel = still("walker", 3)
    with pytest.raises(ValueError, match=r"qpos must have shape \(T, 6\)"):
        segment_attributes("hopper", qpos, np.zeros((3, 6)), 0.02)
    with pytest.raises(ValueError, match="qvel"):
        segment_attributes("walker", qpos, qvel[:, :4], 0.025)


# ---------------------------------------------------------------- labels


@pytest.mark.parametrize(
    "env, name",
    [(env, a.name) for env, attrs in ATTRIBUTES.items() for a in attrs if a.has_script],
)
def test_pair_label_around_the_threshold(env, name):
    threshold = get_attribute(env, name).threshold
    assert pair_label(env, name, 1.0 + 1.01 * threshold, 1.0) == "left"
    assert pair_label(env, name, 1.0, 1.0 + 1.01 * threshold) == "right"
    assert pair_label(env, name, 1.0 + 0.99 * threshold, 1.0) == "equal"
    assert pair_label(env, name, 1.0, 1.0 + 0.99 * threshold) == "equal"
    assert pair_label(env, name, 1.0, 1.0) == "equal"


def test_pair_label_refuses_unscripted_and_unknown_attributes():
    with pytest.raises(ValueError, match="no script"):
        pair_label("walker", "humanness", 1.0, 0.0)
    with pytest.raises(ValueError, match="no attribute 'stride'"):
        pair_label("hopper", "stride", 1.0, 0.0)
    with pytest.raises(ValueError, match="unknown environment"):
        attribute_names("cheetah")


def test_pair_labels_compare_two_segments():
    fast, qvel = still("walker")
    fast[:, W_ROOTX] = 2.0 * dt("walker") * np.arange(T)
    slow = fast.copy()
    slow[:, W_ROOTX] *= 0.5
    slow[:, W_ROOTZ] = -0.3
    labels = pair_labels("walker", fast, qvel, slow, qvel, dt("walker"))
    assert labels == {
        "speed": "left",
        "torso_height": "left",
        "stride": "equal",
        "leg_preference": "equal",
    }


def test_walker_fallen_observations_agree_with_the_physics_test():
    """The observation test gives what `walker_upright` gives from qpos, for
    standing, tilted, low and lying Walker states."""
    from learning.data.attributes import walker_fallen_observations, walker_upright
    from learning.data.envs import make_env
    from learning.data.quantities import segment_quantities

    env = make_env("walker", seed=0)
    env.reset(seed=0)
    qpos, qvel = env.state()
    states = []
    # (rootz offset, torso pitch): upright, tilted 50 and 70 degrees, low, lying.
    for dz, pitch in ((0.0, 0.0), (0.0, 0.87), (0.0, 1.22), (-0.8, 0.0), (-1.1, 1.5)):
        q = qpos.copy()
        q[0], q[2] = dz, pitch
        states.append((q, env.set_state(q, qvel)))
    qpos_rows = np.stack([q for q, _ in states])
    observations = np.stack([obs for _, obs in states])
    expected = ~walker_upright(segment_quantities("walker", qpos_rows))
    np.testing.assert_array_equal(walker_fallen_observations(observations), expected)
    assert expected.tolist() == [False, False, True, True, True]
    # Any leading shape; a wrong width is refused.
    assert walker_fallen_observations(observations[None]).shape == (1, 5)
    with pytest.raises(ValueError, match="24 entries"):
        walker_fallen_observations(observations[:, :15])


def test_fall_margin_moves_the_thresholds_towards_upright():
    from learning.data.attributes import (
        WALKER_OBS_HEIGHT,
        WALKER_OBS_UPRIGHT,
        walker_fallen_observations,
    )

    observations = np.zeros((5, 24), np.float32)
    # (torso height m, cosine of its tilt): upright, two near a fall, fallen.
    rows = ((1.0, 1.0), (0.7, 1.0), (1.0, 0.55), (0.5, 1.0), (1.0, 0.4))
    for row, (height, cosine) in enumerate(rows):
        observations[row, WALKER_OBS_HEIGHT] = height
        observations[row, WALKER_OBS_UPRIGHT] = cosine
    plain = walker_fallen_observations(observations)
    assert plain.tolist() == [False, False, False, True, True]
    np.testing.assert_array_equal(
        walker_fallen_observations(observations, margin=0.0), plain
    )
    # 0.2: under 0.72 m or a cosine under 0.6 (tilted past 53 degrees).
    near = walker_fallen_observations(observations, margin=0.2)
    assert near.tolist() == [False, True, True, True, True]
    for margin in (-0.1, 1.0):
        with pytest.raises(ValueError, match="fall margin must lie in"):
            walker_fallen_observations(observations, margin=margin)


def _set_poses(env_name, poses):
    """(observations, physics values) of ``env_name`` set to each qpos of
    ``poses(qpos)``; the physics values are the torso's height and tilt
    cosine and, for the humanoid, the head's height."""
    from learning.data.envs import make_env

    env = make_env(env_name, seed=0)
    env.reset(seed=0)
    qpos, qvel = env.state()
    observations, physics = [], []
    for q in poses(qpos.copy()):
        observations.append(env.set_state(q, np.zeros_like(qvel)))
        data = env.physics.named.data
        physics.append(
            (
                data.xpos["torso", "z"],
                data.xmat["torso", "zz"],
                data.xpos["head", "z"] if env_name == "humanoid" else np.nan,
            )
        )
    return np.stack(observations), np.array(physics)


def test_hopper_fallen_observations_follow_its_torso():
    """Hopper is fallen below 0.7 m of torso height or past 60 degrees of
    pitch: standing, hopping up, leaning 50 degrees, leaning 70 degrees either
    way, crouched to 0.65 m."""
    from learning.data.attributes import hopper_fallen_observations

    def poses(qpos):
        # qpos: rootx, rootz (torso height), rooty, thigh, leg, foot
        for z, pitch in (
            (1.25, 0),
            (1.65, 0),
            (1.25, 0.87),
            (1.25, 1.22),
            (1.25, -1.22),
            (0.65, 0),
        ):
            q = qpos.copy()
            q[3:] = 0.0
            q[1], q[2] = z, pitch
            yield q

    observations, physics = _set_poses("hopper", poses)
    height, upright = physics[:, 0], physics[:, 1]
    expected = (height < 0.7) | (upright < 0.5)
    np.testing.assert_array_equal(hopper_fallen_observations(observations), expected)
    assert expected.tolist() == [False, False, False, True, True, True]
    with pytest.raises(ValueError, match="11 entries"):
        hopper_fallen_observations(observations[:, :6])


def test_humanoid_fallen_observations_follow_its_head_and_torso():
    """Humanoid is fallen with its head below 0.8 m or its torso tilted past
    60 degrees: standing, leaning 40 degrees, leaning 75 degrees, sunk to the
    floor."""
    from learning.data.attributes import humanoid_fallen_observations

    def poses(qpos):
        # qpos: root position (3), root quaternion (4), 21 joint angles
        for z, pitch in ((1.4, 0.0), (1.3, 0.70), (1.0, 1.31), (0.45, 0.0)):
            q = qpos.copy()
            q[7:] = 0.0
            q[2] = z
            q[3:7] = (np.cos(pitch / 2), 0.0, np.sin(pitch / 2), 0.0)
            yield q

    observations, physics = _set_poses("humanoid", poses)
    upright, head = physics[:, 1], physics[:, 2]
    expected = (head < 0.8) | (upright < 0.5)
    np.testing.assert_array_equal(humanoid_fallen_observations(observations), expected)
    assert expected.tolist() == [False, False, True, True]
    with pytest.raises(ValueError, match="67 entries"):
        humanoid_fallen_observations(observations[:, :21])
