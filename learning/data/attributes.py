"""The behaviour attributes of each environment and their synthetic scripts.

An attribute is what annotators compare between the two clips of a pair
(Left side / Equal / Right side). For most attributes a script computes the
same comparison from the physics of the two segments; these are the paper's
synthetic ("S") labels. Humanness has no script: only people can judge it.

Script values and thresholds (a difference at or below the threshold is
labelled Equal, because a person watching two 100-step clips side by side
could not tell the two apart):

=============== ===================================================== =========
attribute       script value                                          threshold
=============== ===================================================== =========
speed           forward (+x) distance moved by the torso / duration   0.1 m/s
torso_height    mean torso height                                     0.03 m
stride          largest front-back gap between the feet while upright, 0.1 m
                times the fraction of the segment spent upright
leg_preference  mean of (left foot x - right foot x): > 0 when the    0.1 m
                left leg leads and drags the right one behind it
jump_height     highest torso height reached                          0.05 m
head_height     mean head height                                      0.03 m
=============== ===================================================== =========

Stride and falls: the definition asks that falling or unstable behaviour count
as a weaker stride. A step counts as upright when the torso centre is at least
``WALKER_FALL_HEIGHT`` above the floor and leans less than 60 degrees from
vertical (``WALKER_UPRIGHT_MIN``); only upright steps can set the maximum gap
(a walker lying with its legs apart has no stride), and the result is scaled by
the upright fraction, so a walker that falls half way scores half. Shaking
while standing is not detected by the script.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from learning.data.quantities import env_model, forward_velocity, segment_quantities

PairLabel = Literal["left", "equal", "right"]

# Walker torso centre stands at about 1.3 m; below 0.6 m the hips are at knee
# height or lower, i.e. sitting, kneeling or lying.
WALKER_FALL_HEIGHT = 0.6  # m
WALKER_UPRIGHT_MIN = 0.5  # cos(60 degrees) of the torso's tilt from vertical
# Where dm_control's Walker observation (orientations 14, height 1, velocity 9)
# holds the torso's tilt cosine and its height.
WALKER_OBS_DIM = 24
WALKER_OBS_UPRIGHT = 0
WALKER_OBS_HEIGHT = 14
# Hopper (Gymnasium's) stands at 1.25 m on a straight leg (its observation's
# first entry, the rootz slide, is the torso's height) and hops to about
# 1.6 m; below 0.7 m (where Gymnasium's Hopper stops being healthy) it is down
# on its foot or lying. The second entry, rooty, is the torso's pitch.
HOPPER_FALL_HEIGHT = 0.7  # m, torso
HOPPER_MAX_TILT = math.radians(60)
HOPPER_OBS_DIM = 11  # position 5 (qpos[1:]: torso height, pitch, joints), velocity 6
# Humanoid's head is at 1.4-1.6 m standing and walks at 1.0-1.6 m; below 0.8 m
# it is on its knees or lying. Its observation holds joint_angles (21), then
# head_height, extremities (12), torso_vertical (3; the last the cosine of the
# torso's tilt), com_velocity (3) and velocity (27).
HUMANOID_FALL_HEAD_HEIGHT = 0.8  # m
HUMANOID_OBS_DIM = 67
HUMANOID_OBS_HEAD = 21
HUMANOID_OBS_UPRIGHT = 36


@dataclass(frozen=True)
class Attribute:
    name: str  # identifier used in labels and model outputs
    label: str  # short title shown to annotators
    definition: str  # what annotators are asked to judge
    unit: str  # unit of the script value ("" when there is no script)
    threshold: float | None  # |left - right| above this is Left/Right, else Equal
    has_script: bool  # False: only human labels exist


_SPEED = Attribute(
    name="speed",
    label="Speed",
    definition=(
        "How fast the agent travels towards the right of the screen. Compare "
        "how much ground each side covers to the right during the clip: the "
        "side that gets further to the right is faster."
    ),
    unit="m/s",
    threshold=0.1,
    has_script=True,
)
_HUMANNESS = Attribute(
    name="humanness",
    label="Humanness",
    definition=(
        "How much the movement looks like the way a person moves. The side "
        "that moves more like a human is stronger. Falling over, trembling or "
        "wobbling while trying to stand count as weaker."
    ),
    unit="",
    threshold=None,
    has_script=False,
)

ATTRIBUTES: dict[str, tuple[Attribute, ...]] = {
    "walker": (
        _SPEED,
        Attribute(
            name="torso_height",
            label="Torso height",
            definition=(
                "How high the agent carries its torso (the upper body) while it "
                "moves, on average over the clip. The side whose torso is "
                "higher most of the time is stronger. If you cannot see a "
                "difference, choose Equal."
            ),
            unit="m",
            threshold=0.03,
            has_script=True,
        ),
        Attribute(
            name="stride",
            label="Stride",
            definition=(
                "How far apart the agent's two feet get at their widest during "
                "the clip. The side with the wider step is stronger. An agent "
                "that falls, shakes or cannot stand steadily counts as weaker."
            ),
            unit="m",
            threshold=0.1,
            has_script=True,
        ),
        Attribute(
            name="leg_preference",
            label="Leg preference",
            definition=(
                "How much the agent favours its left leg: the left leg leads "
                "the walk and the right leg is dragged along after it. The "
                "side that relies more on the left leg is stronger. If both "
                "sides walk normally, using both legs evenly, choose Equal."
            ),
            unit="m",
            threshold=0.1,
            has_script=True,
        ),
        _HUMANNESS,
    ),
    "hopper": (
        _SPEED,
        Attribute(
            name="jump_height",
            label="Jump height",
            definition=(
                "How high the agent gets at the top of its jumps. The side "
                "that reaches the greater height is stronger. If you cannot "
                "see which one gets higher, choose Equal."
            ),
            unit="m",
            threshold=0.05,
            has_script=True,
        ),
    ),
    "humanoid": (
        _SPEED,
        Attribute(
            name="head_height",
            label="Head height",
            definition=(
                "How high the agent holds its head while it moves, on average "
                "over the clip. The side whose head is higher most of the time "
                "is stronger. If you cannot see a difference, choose Equal."
            ),
            unit="m",
            threshold=0.03,
            has_script=True,
        ),
        _HUMANNESS,
    ),
}


def _env_attributes(env: str) -> tuple[Attribute, ...]:
    try:
        return ATTRIBUTES[env]
    except KeyError:
        known = ", ".join(sorted(ATTRIBUTES))
        raise ValueError(f"unknown environment {env!r}; known: {known}") from None


def attribute_names(env: str) -> list[str]:
    """Names of ``env``'s attributes, in display order (scripted or not)."""
    return [attribute.name for attribute in _env_attributes(env)]


def get_attribute(env: str, name: str) -> Attribute:
    """The attribute called ``name`` of ``env``; ``ValueError`` if none."""
    for attribute in _env_attributes(env):
        if attribute.name == name:
            return attribute
    raise ValueError(
        f"{env!r} has no attribute {name!r}; it has {attribute_names(env)}"
    )


# ---------------------------------------------------------------- scripts


@dataclass(frozen=True)
class _Segment:
    env: str
    quantities: dict[str, np.ndarray]  # from segment_quantities
    qvel: np.ndarray  # (T, nv)
    dt: float  # seconds between rows


def _speed(segment: _Segment) -> float:
    x = segment.quantities["x"]  # (T,)
    if len(x) >= 2:
        return float((x[-1] - x[0]) / ((len(x) - 1) * segment.dt))
    # One step has no displacement; its forward velocity is the best estimate.
    return float(forward_velocity(segment.env, segment.qvel).mean())


def _torso_height(segment: _Segment) -> float:
    return float(segment.quantities["torso_z"].mean())


def walker_upright(quantities: dict[str, np.ndarray]) -> np.ndarray:
    """(T,) bool: Walker steps not fallen, from `segment_quantities` rows."""
    return (quantities["torso_z"] >= WALKER_FALL_HEIGHT) & (
        quantities["torso_upright"] >= WALKER_UPRIGHT_MIN
    )


def _observations(observations: np.ndarray, env: str, width: int) -> np.ndarray:
    observations = np.asarray(observations)
    if observations.shape[-1] != width:
        raise ValueError(
            f"{env} observations have {width} entries, got {observations.shape[-1]}"
        )
    return observations


def _stricter(height: float, cosine: float, margin: float) -> tuple[float, float]:
    """A fall rule's height and tilt-cosine thresholds moved ``margin`` of the
    way towards upright: the height up by that share of itself, the cosine by
    that share of what lies between it and 1 (standing straight)."""
    if not 0.0 <= margin < 1.0:
        raise ValueError(f"the fall margin must lie in [0, 1), got {margin}")
    return height * (1.0 + margin), cosine + margin * (1.0 - cosine)


def walker_fallen_observations(
    observations: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """(...,) bool: Walker observations (..., 24) that are fallen, by the same
    test as `walker_upright` read off dm_control's observation instead of the
    physics: ``orientations`` comes first and its first entry is the torso's
    xx rotation entry, which for a planar walker equals zz, the cosine of the
    tilt; ``height`` (the torso's z) follows the 14 orientation entries.
    ``margin`` > 0 tightens both thresholds (`_stricter`): near a fall."""
    observations = _observations(observations, "Walker", WALKER_OBS_DIM)
    height, cosine = _stricter(WALKER_FALL_HEIGHT, WALKER_UPRIGHT_MIN, margin)
    return (observations[..., WALKER_OBS_HEIGHT] < height) | (
        observations[..., WALKER_OBS_UPRIGHT] < cosine
    )


def hopper_fallen_observations(
    observations: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """(...,) bool: Hopper observations (..., 11) whose torso is below 0.7 m or
    pitched past 60 degrees either way (``margin``: as Walker's, on the
    cosine of the pitch)."""
    observations = _observations(observations, "Hopper", HOPPER_OBS_DIM)
    height, cosine = _stricter(HOPPER_FALL_HEIGHT, math.cos(HOPPER_MAX_TILT), margin)
    tilt = math.acos(cosine) if margin else HOPPER_MAX_TILT
    return (observations[..., 0] < height) | (np.abs(observations[..., 1]) > tilt)


def humanoid_fallen_observations(
    observations: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """(...,) bool: Humanoid observations (..., 67) whose head is below 0.8 m
    or whose torso is tilted past 60 degrees (``margin``: as Walker's)."""
    observations = _observations(observations, "Humanoid", HUMANOID_OBS_DIM)
    height, cosine = _stricter(HUMANOID_FALL_HEAD_HEIGHT, WALKER_UPRIGHT_MIN, margin)
    return (observations[..., HUMANOID_OBS_HEAD] < height) | (
        observations[..., HUMANOID_OBS_UPRIGHT] < cosine
    )


# Per robot: observations (..., obs_dim) -> (...,) bool, fallen or not. The
# generator undoes falls by this rule, the planner's fall guard avoids them and
# the evaluation counts the trials that end fallen. ``margin=m`` (keyword)
# tightens the rule towards upright: states near a fall (`_stricter`).
FALL_TESTS: dict[str, Callable[..., np.ndarray]] = {
    "walker": walker_fallen_observations,
    "hopper": hopper_fallen_observations,
    "humanoid": humanoid_fallen_observations,
}


def _walker_upright(segment: _Segment) -> np.ndarray:
    return walker_upright(segment.quantities)


def _stride(segment: _Segment) -> float:
    gap = np.abs(
        segment.quantities["left_foot"][:, 0] - segment.quantities["right_foot"][:, 0]
    )  # (T,)
    upright = _walker_upright(segment)
    if not upright.any():
        return 0.0
    return float(gap[upright].max() * upright.mean())


def _leg_preference(segment: _Segment) -> float:
    lead = (
        segment.quantities["left_foot"][:, 0] - segment.quantities["right_foot"][:, 0]
    )
    return float(lead.mean())


def _jump_height(segment: _Segment) -> float:
    return float(segment.quantities["torso_z"].max())


def _head_height(segment: _Segment) -> float:
    return float(segment.quantities["head_z"].mean())


_SCRIPTS: dict[str, dict[str, Callable[[_Segment], float]]] = {
    "walker": {
        "speed": _speed,
        "torso_height": _torso_height,
        "stride": _stride,
        "leg_preference": _leg_preference,
    },
    "hopper": {"speed": _speed, "jump_height": _jump_height},
    "humanoid": {"speed": _speed, "head_height": _head_height},
}


def segment_attributes(
    env_name: str, qpos: np.ndarray, qvel: np.ndarray, dt: float
) -> dict[str, float]:
    """Script values of every scripted attribute for one segment.

    ``qpos`` is (T, nq), ``qvel`` (T, nv), ``dt`` the seconds between rows
    (the environment's control step for a recorded dataset).
    """
    _env_attributes(env_name)
    model = env_model(env_name)
    qvel = np.asarray(qvel, dtype=np.float64)
    if qvel.ndim != 2 or qvel.shape[1] != model.nv:
        raise ValueError(
            f"{env_name}: qvel must have shape (T, {model.nv}), got {qvel.shape}"
        )
    if len(qvel) != len(qpos) or len(qpos) == 0:
        raise ValueError(
            f"qpos and qvel must have the same non-zero number of rows, "
            f"got {len(qpos)} and {len(qvel)}"
        )
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    segment = _Segment(
        env=env_name,
        quantities=segment_quantities(env_name, qpos),
        qvel=qvel,
        dt=float(dt),
    )
    return {name: script(segment) for name, script in _SCRIPTS[env_name].items()}


def pair_label(
    env_name: str, attribute: str, left_value: float, right_value: float
) -> PairLabel:
    """Which side shows the attribute more strongly, or "equal" within threshold."""
    spec = get_attribute(env_name, attribute)
    if not spec.has_script or spec.threshold is None:
        raise ValueError(
            f"{env_name} {attribute!r} has no script; only humans label it"
        )
    if not (np.isfinite(left_value) and np.isfinite(right_value)):
        raise ValueError(
            f"{attribute}: values must be finite, got {left_value}, {right_value}"
        )
    difference = left_value - right_value
    if abs(difference) <= spec.threshold:
        return "equal"
    return "left" if difference > 0 else "right"


def pair_labels(
    env_name: str,
    left_qpos: np.ndarray,
    left_qvel: np.ndarray,
    right_qpos: np.ndarray,
    right_qvel: np.ndarray,
    dt: float,
) -> dict[str, str]:
    """Synthetic label of every scripted attribute for a pair of segments."""
    left = segment_attributes(env_name, left_qpos, left_qvel, dt)
    right = segment_attributes(env_name, right_qpos, right_qvel, dt)
    return {name: pair_label(env_name, name, left[name], right[name]) for name in left}
