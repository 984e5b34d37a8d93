"""Physics quantities of a behaviour segment, read off MuJoCo forward kinematics.

Everything here needs only joint positions: each row of ``qpos`` is put into a
fresh ``MjData`` and ``mujoco.mj_kinematics`` places the bodies. No dynamics are
stepped, so a segment of a few hundred steps takes milliseconds.

The robots are dm_control environments (`rendering.robots`: the suite's walker
and humanoid, Gymnasium's hopper); ``ENV_TASKS`` names each one's source and
task.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from rendering.robots import ROBOTS, check_env_name

# Project environment name -> (source, task).
ENV_TASKS: dict[str, tuple[str, str]] = ROBOTS

# Body names in the dm_control models (checked against the loaded models).
_TORSO_BODY = "torso"
_HEAD_BODY = {"humanoid": "head"}
_FEET_BODIES: dict[str, dict[str, str]] = {
    "walker": {"left_foot": "left_foot", "right_foot": "right_foot"},
    "hopper": {"foot": "foot"},
    "humanoid": {"left_foot": "left_foot", "right_foot": "right_foot"},
}
# Joint whose first velocity component is the torso's forward (+x) velocity:
# a slide joint along x for the planar robots, the free joint for the humanoid
# (a free joint's linear velocity is expressed in the world frame).
_FORWARD_JOINT = {"walker": "rootx", "hopper": "rootx", "humanoid": "root"}


@dataclass(frozen=True)
class EnvSpec:
    """Sizes of one environment, read from its dm_control model."""

    name: str
    domain: str
    task: str
    nq: int  # width of qpos
    nv: int  # width of qvel
    obs_dim: int  # width of the flattened observation (dm_control spec order)
    act_dim: int
    control_dt: float  # seconds between two recorded steps


@functools.cache
def _suite_env(env: str):
    check_env_name(env)
    # Imported here so that importing `learning` does not pull in dm_control.
    from rendering.robots import load_environment

    return load_environment(env)


@functools.cache
def env_spec(env: str) -> EnvSpec:
    """nq, nv, observation and action widths and control step of ``env``."""
    suite_env = _suite_env(env)
    model = suite_env.physics.model
    obs_dim = sum(
        int(np.prod(spec.shape)) for spec in suite_env.observation_spec().values()
    )
    domain, task = ENV_TASKS[env]
    return EnvSpec(
        name=env,
        domain=domain,
        task=task,
        nq=int(model.nq),
        nv=int(model.nv),
        obs_dim=obs_dim,
        act_dim=int(np.prod(suite_env.action_spec().shape)),
        control_dt=float(suite_env.control_timestep()),
    )


def env_model(env: str) -> mujoco.MjModel:
    """The cached raw MuJoCo model of ``env`` (read-only: do not modify it)."""
    return _suite_env(env).physics.model.ptr


def forward_velocity(env: str, qvel: np.ndarray) -> np.ndarray:
    """Forward (+x) velocity of the torso per step, from ``qvel`` (T, nv)."""
    model = env_model(env)
    dof = int(model.joint(_FORWARD_JOINT[env]).dofadr[0])
    return np.asarray(qvel, dtype=np.float64)[:, dof]  # (T,)


def segment_quantities(env_name: str, qpos: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step world quantities of a segment of joint positions.

    Returns, for ``qpos`` of shape (T, nq):

    - ``"x"`` (T,): forward (+x, "to the right" on the side camera) position of
      the torso body;
    - ``"torso_z"`` (T,): height of the torso body origin;
    - ``"torso_upright"`` (T,): cosine of the torso's tilt from vertical (the
      z-z entry of its rotation matrix, as dm_control's ``torso_upright``);
    - ``"left_foot"``, ``"right_foot"`` (T, 3) for walker and humanoid,
      ``"foot"`` (T, 3) for hopper: world positions of the foot bodies;
    - ``"head_z"`` (T,) for humanoid: height of the head body.

    Raises ``ValueError`` for an unknown env, a wrong shape, or non-finite
    values (an imported dataset without qpos is stored as NaN and cannot be
    scripted).
    """
    check_env_name(env_name)
    model = env_model(env_name)
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(
            f"{env_name}: qpos must have shape (T, {model.nq}), got {qpos.shape}"
        )
    if not np.all(np.isfinite(qpos)):
        raise ValueError(
            f"{env_name}: qpos contains NaN or inf (a dataset imported without "
            "qpos is not renderable and has no physics quantities)"
        )

    torso = model.body(_TORSO_BODY).id
    head = model.body(_HEAD_BODY[env_name]).id if env_name in _HEAD_BODY else None
    feet = {key: model.body(name).id for key, name in _FEET_BODIES[env_name].items()}

    n_steps = qpos.shape[0]
    torso_pos = np.empty((n_steps, 3))
    torso_upright = np.empty(n_steps)
    head_z = np.empty(n_steps)
    foot_pos = {key: np.empty((n_steps, 3)) for key in feet}

    # A fresh MjData per call keeps this safe to call from several threads.
    data = mujoco.MjData(model)
    for t in range(n_steps):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        torso_pos[t] = data.xpos[torso]
        torso_upright[t] = data.xmat[torso][8]  # row-major 3x3: [8] is zz
        if head is not None:
            head_z[t] = data.xpos[head][2]
        for key, body in feet.items():
            foot_pos[key][t] = data.xpos[body]

    quantities = {
        "x": torso_pos[:, 0],
        "torso_z": torso_pos[:, 2],
        "torso_upright": torso_upright,
        **foot_pos,
    }
    if head is not None:
        quantities["head_z"] = head_z
    return quantities


AT_LIMIT = 0.05  # rad: a hinge this close to one of its stops is at its limit


def limited_hinges(model: mujoco.MjModel) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The names, qpos addresses (J,) and ranges (J, 2) of the model's limited
    hinges."""
    hinges = np.flatnonzero(
        (model.jnt_limited == 1) & (model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    )
    names = [model.joint(int(joint)).name for joint in hinges]
    return names, model.jnt_qposadr[hinges], model.jnt_range[hinges]


def at_joint_limit(
    env: str, qpos: np.ndarray, tolerance: float = AT_LIMIT
) -> dict[str, np.ndarray]:
    """Per limited hinge of ``env``'s robot (by name), per row of ``qpos``,
    (T,): whether it is within ``tolerance`` rad of one of its stops (a hip
    in a split, a knee folded shut, a locked ankle)."""
    names, addresses, ranges = limited_hinges(env_model(env))
    angles = np.asarray(qpos)[:, addresses]  # (T, J)
    stopped = (angles < ranges[:, 0] + tolerance) | (angles > ranges[:, 1] - tolerance)
    return {name: stopped[:, j] for j, name in enumerate(names)}
