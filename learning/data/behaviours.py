"""Diverse, physically simulated locomotion from sampling-based MPC.

The paper collects its Walker and Humanoid datasets from SAC policies trained
with modified rewards towards random target speeds and heights. Training 32
policies is out of reach of a CPU-only demo, so this module produces the same
kind of data with model-predictive control instead: at every control step a
predictive-sampling planner (as in MuJoCo MPC, with an optional MPPI average)
perturbs a warm-started plan of piecewise-linear control knots, rolls every
candidate out in MuJoCo (`mujoco.rollout`: a C++ loop, no Python per physics
step), scores them with an attribute-targeted cost, keeps the best and
executes its first action.

The planner simulates a copy of the model with a coarser timestep (Walker:
0.005 s instead of 0.0025 s; Hopper: 0.01 s with the implicitfast integrator
instead of RK4 at 0.002 s) and the cost's sensors added; the recorded episode
is always stepped by the robot's unmodified environment.

Quality, honestly: Walker walks, runs, crouches, stands and limps. A fall
(torso below 0.6 m or tilted past 60 degrees) is undone by the generator,
which takes the episode back to an upright step and plans again
(`learning.data.generate.run_episode`); in the 50,000-step demo no recorded
step is fallen, for 0.65% more simulated steps (7 rewinds), and the actions
change by 0.084 a step on average; `benchmarks/data_quality.py` measures all
of it, and `benchmarks/controller_falls.py` how often the controller falls
without the rewinds (3 of 32 trials of 500 steps, one in each behaviour
mode). Its price is the fastest gaits: asked for 3-3.5 m/s the walker runs
at 2.2-2.6 m/s. The deepest crouches (torso near 0.8 m) move in a squatting
scoot rather than a clean gait. Hopper
(Gymnasium's model) hops in place and forward at up to about 2 m/s with
apexes of 1.3-1.7 m; 2.3% of 50,000 steps stay fallen after rewinds, nearly
all in its fastest low hops. Humanoid stands and walks at
0-0.8 m/s, faster the faster it is asked (about half the asked speed), with
its head at 1.0-1.27 m, crouched when it walks fast; 0.6% of 50,000 steps
stay fallen after rewinds (see `PLANNER_PRESETS` and
`learning.data.generate.REWIND_ENVS`).

A `BehaviourMode` says what the cost asks for (target speed, torso height,
stride, leg asymmetry, ...); `behaviour_modes` spreads many modes over those
targets so the dataset covers the attribute ranges the annotators compare.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from learning.data.envs import Env, check_env_name
from learning.data.quantities import limited_hinges


@dataclass(frozen=True)
class BehaviourMode:
    """The targets one episode's controller is asked to hold."""

    name: str
    target_speed: float = 1.0  # forward (+x) speed of the centre of mass, m/s
    # walker: torso z; hopper: apex of the torso during a hop; humanoid: head z (m)
    target_height: float = 1.25
    target_stride: float = 0.0  # largest fore-aft foot separation, m (0: free)
    # -1: right foot leads and the left one drags; +1: the mirror image; 0: even
    asymmetry: float = 0.0
    effort: float = 1.0  # multiplies the control-effort cost

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> BehaviourMode:
        return cls(**values)


PLAN_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}


# How `PlannerConfig.with_options` reads a value (int unless named here), and
# the options that "none" unsets.
_OPTION_KINDS: dict[str, type] = {
    "noise_std": float,
    "temperature": float,
    "smoothness": float,
    "plan_integrator": str,
}
_OPTIONAL_OPTIONS = ("plan_substeps", "plan_integrator")


@dataclass(frozen=True)
class PlannerConfig:
    """Predictive sampling over piecewise-linear control knots."""

    n_samples: int = 32  # candidate plans per control step (one is the nominal)
    horizon: int = 16  # control steps looked ahead
    n_knots: int = 4  # spline knots spread evenly over the horizon
    noise_std: float = 0.3  # Gaussian knot perturbation, in control units
    # 0: keep the best candidate (predictive sampling); > 0: MPPI average with
    # this temperature relative to the spread of the costs
    temperature: float = 0.0
    # physics steps per control step inside the planner: a coarser planning
    # model than the simulation (same dynamics, larger timestep) halves the cost
    # of a rollout; None keeps the environment's own substeps
    plan_substeps: int | None = None
    # weight of the mean squared change of the controls from one control step
    # to the next, the first one from the action executed last: smoother
    # actions (the jerk the data-quality benchmark reports) for a little less
    # freedom to follow the targets
    smoothness: float = 0.0
    # MuJoCo integrator of the planning model ("euler", "implicitfast",
    # "rk4"); None keeps the robot's own
    plan_integrator: str | None = None

    def __post_init__(self) -> None:
        problems = []
        if self.n_samples < 2:
            problems.append(f"n_samples must be at least 2, got {self.n_samples}")
        if self.horizon < 2:
            problems.append(f"horizon must be at least 2, got {self.horizon}")
        if not 2 <= self.n_knots <= self.horizon:
            problems.append(
                f"n_knots must lie in [2, horizon={self.horizon}], got {self.n_knots}"
            )
        if not (self.noise_std > 0 and math.isfinite(self.noise_std)):
            problems.append(f"noise_std must be positive, got {self.noise_std}")
        if not (self.temperature >= 0 and math.isfinite(self.temperature)):
            problems.append(f"temperature must be >= 0, got {self.temperature}")
        if not (self.smoothness >= 0 and math.isfinite(self.smoothness)):
            problems.append(f"smoothness must be >= 0, got {self.smoothness}")
        if self.plan_substeps is not None and self.plan_substeps < 1:
            problems.append(
                f"plan_substeps must be at least 1, got {self.plan_substeps}"
            )
        if self.plan_integrator not in (None, *PLAN_INTEGRATORS):
            problems.append(
                f"plan_integrator must be one of {', '.join(PLAN_INTEGRATORS)}, "
                f"got {self.plan_integrator!r}"
            )
        if problems:
            raise ValueError("; ".join(problems))

    def to_dict(self) -> dict:
        values = dataclasses.asdict(self)
        # Unset, it is left out: the settings stored with data generated
        # before it existed stay equal to today's.
        if values["plan_integrator"] is None:
            del values["plan_integrator"]
        return values

    @classmethod
    def from_dict(cls, values: dict) -> PlannerConfig:
        return cls(**values)

    def with_options(self, options: dict[str, str]) -> PlannerConfig:
        """A copy with ``name=value`` strings (from a command line) applied.

        An unknown name or a value of the wrong type is a ValueError naming it.
        """
        fields = [field.name for field in dataclasses.fields(self)]
        changes: dict[str, Any] = {}
        for name, text in options.items():
            if name not in fields:
                raise ValueError(
                    f"unknown planner option {name!r}; known: {', '.join(fields)}"
                )
            kind = _OPTION_KINDS.get(name, int)
            try:
                changes[name] = (
                    None if name in _OPTIONAL_OPTIONS and text == "none" else kind(text)
                )
            except ValueError:
                raise ValueError(
                    f"planner option {name}: {text!r} is not a {kind.__name__}"
                ) from None
        return dataclasses.replace(self, **changes)


PLANNER_PRESETS: dict[str, PlannerConfig] = {
    # dm_control walker: 0.0025 s physics, 10 substeps per 0.025 s control step.
    # An MPPI average of 64 plans 1 s ahead, simulated at 0.0125 s with
    # implicitfast, with WalkerCost's upright weight 10 (and knot noise 0.3,
    # as these first figures were measured): the controller run
    # without rewinds falls in 1 of 32 trials of 240 steps, against 15 for the
    # best of 32 plans 0.6 s ahead at 0.005 s with upright weight 2
    # (benchmarks/controller_falls.py --env walker --trials 32); on 50,000
    # steps (benchmarks/data_quality.py) 41 falls rewound against 237, jerk
    # 0.068 against 0.158, 32 steps/s against 37 with 2 workers; the demo
    # planner trained on it ends 1 of 16 evaluation trials fallen, against 6.
    # Knots perturbed by 0.4 (against 0.3): in the 4 modes that held 23 of
    # those 41 rewinds, 0 of 16 trials of 500 steps fall against 3 (0.2:
    # 16), speed error 0.10 against 0.22 m/s (controller_falls.py --env
    # walker --trials 16 --steps 500 --modes 2 10 20 26); over all 32 modes
    # 3 of 32 against 4 (--trials 32 --steps 500 --seed 2000); on 50,000
    # steps 7 rewinds against 41, jerk 0.084 against 0.068, the top speed
    # bin holds 8.2% of the steps against 2.4%; the demo planner trained on
    # it ends 17 of 128 tuning trials fallen against 26 (plan_diagnosis.py
    # --sections matching, seeds 0-3).
    "walker": PlannerConfig(
        n_samples=64,
        horizon=40,
        noise_std=0.4,
        temperature=0.05,
        plan_substeps=2,
        plan_integrator="implicitfast",
        smoothness=20.0,
    ),
    # hopper (Gymnasium's): 0.002 s RK4 physics, 10 substeps per 0.02 s
    # control step; planned 0.5 s ahead at 0.01 s with the implicitfast
    # integrator: 74-79 steps/s with 2 workers against 12 for RK4 at 0.005 s,
    # no step fallen on 2,000 (seed 0) or 4,000 (seed 1) and a mean speed
    # error of 0.07-0.23 m/s (benchmarks/data_quality.py --env hopper
    # --planner ...); a 0.8 s horizon rewound fewer falls (4 and 12 against
    # 19 and 27) but followed the speed less well (0.22-0.34 m/s).
    "hopper": PlannerConfig(
        horizon=25, plan_substeps=2, plan_integrator="implicitfast"
    ),
    # humanoid: 0.005 s Euler physics, 5 substeps per 0.025 s. A 0.8 s
    # horizon (against 0.4 s) and HumanoidCost's floor under the head took
    # the fallen share of 2,000 steps from 0.42 to 0.14 on seed 0 and
    # from 0.48 to 0.05 on seed 1 (benchmarks/data_quality.py --env humanoid
    # --steps 2000 --seed S --workers 2), at 11-13 steps/s against 21; the
    # head heights spread over 4 of 6 bins instead of 2, the mean speed error
    # grew from 0.38 to 0.58 m/s on seed 1. The horizon alone gave 0.24, the
    # floor alone 0.44.
    # Planning at 0.0125 s with implicitfast (against Euler at 0.005 s) took
    # 2,000 steps from 11-13 to 20-24 steps/s with 2 workers, and with its
    # falls rewound no step of 2,000 (seed 0, 11 rewinds) or 4,000 (seed 1,
    # 26 rewinds) stays fallen, against 12% unrewound on seed 0.
    "humanoid": PlannerConfig(
        horizon=32,
        n_knots=3,
        noise_std=0.2,
        plan_substeps=2,
        plan_integrator="implicitfast",
    ),
}


# -- attribute-targeted costs -------------------------------------------------
#
# Each cost names the sensors it needs (added to a private copy of the model,
# so the simulated environment is untouched) and maps the rolled-out values at
# the end of each planned control step -- sensors (N, H, S), joint velocities
# (N, H, nv) -- and the controls (N, H, nu) to one cost per candidate, (N,).

_SENSOR_TYPES = {
    "pos": mujoco.mjtSensor.mjSENS_FRAMEPOS,
    "zaxis": mujoco.mjtSensor.mjSENS_FRAMEZAXIS,
    "com_vel": mujoco.mjtSensor.mjSENS_SUBTREELINVEL,
}


# (sensor name, kind, body): the torso's position and up axis and the whole
# body's centre-of-mass velocity, which every cost reads, and two feet.
_TORSO_SENSORS = (
    ("torso", "pos", "torso"),
    ("torso_z", "zaxis", "torso"),
    ("com_vel", "com_vel", "torso"),
)
_FEET_SENSORS = (("left_foot", "pos", "left_foot"), ("right_foot", "pos", "right_foot"))


class _Cost(abc.ABC):
    sensors: tuple[tuple[str, str, str], ...] = ()  # (sensor name, kind, body)
    # Weight of the joint-limit term (`limit_cost`); 0 leaves it out. A float
    # here is an option (``--cost w_limit=5``) for every robot's cost.
    w_limit = 0.0
    limit_margin = 0.15  # rad from a joint's limit where its cost begins

    def bind(self, model: mujoco.MjModel) -> None:
        self.slices = {}
        for name, _, _ in self.sensors:
            sensor = model.sensor(f"plan_{name}")
            self.slices[name] = slice(sensor.adr[0], sensor.adr[0] + sensor.dim[0])
        _, self.limit_qpos, self.limit_range = limited_hinges(model)

    def limit_cost(self, qpos: np.ndarray) -> np.ndarray:
        """Per candidate, (N,): the mean over the plan of the squared depth,
        in margins, of every limited hinge inside ``limit_margin`` of a limit.

        A walker with both hips and ankles at their stops stands wedged in a
        split. Off by default: for Walker, weight 5 takes the hips' share of
        steps at a stop from about 70% to 45%, but the fast modes slow down
        (the top speed bin thins from 2.4% to 0.6%) and a clone of its data
        falls more often (README, "Behaviour data").
        """
        angles = qpos[..., self.limit_qpos]  # (N, H, J)
        low = self.limit_range[:, 0] + self.limit_margin - angles
        high = angles - (self.limit_range[:, 1] - self.limit_margin)
        depth = np.maximum(np.maximum(low, high), 0.0) / self.limit_margin
        return (depth**2).sum(axis=-1).mean(axis=-1)

    @abc.abstractmethod
    def __call__(
        self,
        sensordata: np.ndarray,
        qvel: np.ndarray,
        controls: np.ndarray,
        mode: BehaviourMode,
    ) -> np.ndarray:
        """One cost per candidate, (N,); each environment's cost defines it."""

    def get(self, sensordata: np.ndarray, name: str) -> np.ndarray:
        return sensordata[..., self.slices[name]]


class WalkerCost(_Cost):
    """Planar walker: speed, torso height, stride, leading/dragging leg."""

    sensors = (
        *_TORSO_SENSORS,
        *_FEET_SENSORS,
        ("left_shin", "pos", "left_leg"),
        ("right_shin", "pos", "right_leg"),
    )
    # Speed 6 and upright 10 (2 and 2 before): with the preset's 1 s
    # horizon, a tilt now costs more than a missed speed or height, which
    # took the controller's falls from 18% to 3% of its trials.
    w_speed = 6.0
    w_height = 40.0
    w_upright = 10.0
    w_stride = 8.0
    w_lead = 5.0
    w_drag = 15.0
    w_effort = 0.05
    w_foot_lift = 20.0
    w_kneel = 400.0
    min_shin_z = 0.18  # shin centre below this: kneeling or lying on the floor
    max_lift = 0.25  # foot centre height above which a swing is a kick, m
    w_joint_vel = 0.002
    foot_rest_z = 0.05  # foot capsule centre on flat ground

    def __call__(self, sensordata, qvel, controls, mode):
        torso = self.get(sensordata, "torso")  # (N, H, 3)
        upright = self.get(sensordata, "torso_z")[..., 2]  # (N, H)
        vx = self.get(sensordata, "com_vel")[..., 0]  # (N, H)
        left = self.get(sensordata, "left_foot")  # (N, H, 3)
        right = self.get(sensordata, "right_foot")

        cost = self.w_speed * (vx - mode.target_speed) ** 2
        cost += self.w_height * (torso[..., 2] - mode.target_height) ** 2
        cost += self.w_upright * (1.0 - upright)
        cost += self.w_effort * mode.effort * np.mean(controls**2, axis=-1)
        # Natural gait: no leg kicked high up, no thrashing joints.
        for foot in (left, right):
            cost += self.w_foot_lift * np.maximum(foot[..., 2] - self.max_lift, 0) ** 2
        cost += self.w_joint_vel * np.mean(qvel[..., 3:] ** 2, axis=-1)
        for shin in ("left_shin", "right_shin"):
            shin_z = self.get(sensordata, shin)[..., 2]
            cost += self.w_kneel * np.maximum(self.min_shin_z - shin_z, 0.0) ** 2
        cost = cost.mean(axis=1)  # (N,)

        separation = left[..., 0] - right[..., 0]  # (N, H) left ahead > 0
        if mode.target_stride > 0:
            widest = np.abs(separation).max(axis=1)
            cost += self.w_stride * (widest - mode.target_stride) ** 2
        if mode.asymmetry != 0:
            # The leading foot stays ahead of the other one, which is dragged
            # behind it along the ground instead of swinging through.
            lead = 0.3 * mode.asymmetry
            cost += self.w_lead * np.mean((separation - lead) ** 2, axis=1)
            trailing = right if mode.asymmetry > 0 else left
            lift = np.maximum(trailing[..., 2] - self.foot_rest_z, 0.0)
            cost += self.w_drag * abs(mode.asymmetry) * np.mean(lift**2, axis=1)
        return cost


class HopperCost(_Cost):
    """One-legged hopper: forward speed and the apex height of its hops."""

    sensors = (*_TORSO_SENSORS, ("foot", "pos", "foot"))
    w_speed = 2.0
    w_apex = 20.0
    w_floor = 100.0
    w_upright = 10.0
    w_balance = 2.0
    w_effort = 0.02
    # The torso stands at 1.25 m; it crouches a little to take off and land,
    # a plan that lets it sink further folds the leg and falls.
    min_height = 1.15

    def __call__(self, sensordata, qvel, controls, mode):
        torso = self.get(sensordata, "torso")
        upright = self.get(sensordata, "torso_z")[..., 2]
        vx = self.get(sensordata, "com_vel")[..., 0]
        foot = self.get(sensordata, "foot")
        height = torso[..., 2]
        cost = self.w_speed * (vx - mode.target_speed) ** 2
        cost += self.w_upright * (1.0 - upright)
        cost += self.w_floor * np.maximum(self.min_height - height, 0.0) ** 2
        # A pogo stick stays up by landing with the foot under the torso.
        cost += self.w_balance * (torso[..., 0] - foot[..., 0]) ** 2
        cost += self.w_effort * mode.effort * np.mean(controls**2, axis=-1)
        cost = cost.mean(axis=1)
        # Jump height: the highest point reached within the horizon.
        cost += self.w_apex * (height.max(axis=1) - mode.target_height) ** 2
        return cost


class HumanoidCost(_Cost):
    """3D humanoid: forward speed, head height, upright torso, stay on course."""

    sensors = (("head", "pos", "head"), *_TORSO_SENSORS, *_FEET_SENSORS)
    # Speed weighs 8 rather than 2 and the head floor sits at 1.0 m rather
    # than 1.2 m: with the higher floor the plans bought their safety by not
    # striding, and achieved speed stayed at 0-0.42 m/s whatever was asked;
    # now it rises with the asked speed to 0.81 m/s over 50,000 steps, 0.6%
    # of them fallen (README "Behaviour data" has the screens and figures).
    w_speed = 8.0
    w_lateral = 1.0
    w_height = 20.0
    w_upright = 3.0
    w_balance = 4.0
    w_lead = 4.0
    w_effort = 0.02
    w_floor = 500.0
    # A plan whose head sinks below this is on its way down.
    min_head = 1.0

    def __call__(self, sensordata, qvel, controls, mode):
        head = self.get(sensordata, "head")
        torso = self.get(sensordata, "torso")
        upright = self.get(sensordata, "torso_z")[..., 2]
        vel = self.get(sensordata, "com_vel")
        left = self.get(sensordata, "left_foot")
        right = self.get(sensordata, "right_foot")
        feet_centre = 0.5 * (left[..., :2] + right[..., :2])

        cost = self.w_speed * (vel[..., 0] - mode.target_speed) ** 2
        cost += self.w_lateral * vel[..., 1] ** 2
        cost += self.w_height * (head[..., 2] - mode.target_height) ** 2
        cost += self.w_upright * (1.0 - upright)
        cost += self.w_floor * np.maximum(self.min_head - head[..., 2], 0.0) ** 2
        # Keep the torso over the feet so that the plan does not buy speed by
        # falling forward.
        cost += self.w_balance * np.sum((torso[..., :2] - feet_centre) ** 2, axis=-1)
        if mode.asymmetry != 0:
            lead = 0.2 * mode.asymmetry
            cost += self.w_lead * (left[..., 0] - right[..., 0] - lead) ** 2
        cost += self.w_effort * mode.effort * np.mean(controls**2, axis=-1)
        return cost.mean(axis=1)


COSTS: dict[str, type[_Cost]] = {
    "walker": WalkerCost,
    "hopper": HopperCost,
    "humanoid": HumanoidCost,
}


def cost_weights(env_name: str, changes: dict[str, Any]) -> dict[str, float]:
    """``changes`` (name -> number or its text) to the weights and thresholds
    of ``env_name``'s cost (the float attributes of its `COSTS` class and of
    `_Cost`, such as the joint-limit weight ``w_limit``), as
    floats; a ValueError names an unknown name or a value that is no finite
    number."""
    check_env_name(env_name)
    cost = COSTS[env_name]
    valid = sorted(
        {
            name
            for klass in cost.__mro__
            for name, value in vars(klass).items()
            if isinstance(value, float) and not name.startswith("_")
        }
    )
    values = {}
    for name, value in changes.items():
        if name not in valid:
            raise ValueError(
                f"unknown {cost.__name__} option {name!r}; valid: {', '.join(valid)}"
            )
        try:
            values[name] = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}={value!r} is not a number") from None
        if not math.isfinite(values[name]):
            raise ValueError(f"{name}={value!r} is not a finite number")
        if name == "limit_margin" and values[name] <= 0:
            raise ValueError(f"limit_margin={value!r} must be > 0 (rad)")
    return values


# -- the planner --------------------------------------------------------------


def _planning_model(
    env: Env, cost: _Cost, plan_substeps: int, integrator: str | None = None
) -> mujoco.MjModel:
    """The environment's model plus the cost's sensors, stepped more coarsely."""
    xml, assets = env.model_xml_and_assets()
    includes = {name.removeprefix("./"): content for name, content in assets.items()}
    spec = mujoco.MjSpec.from_string(xml, include=includes)
    for name, kind, body in cost.sensors:
        spec.add_sensor(
            name=f"plan_{name}",
            type=_SENSOR_TYPES[kind],
            # frame sensors read the body frame (xpos), subtree ones a body
            objtype=mujoco.mjtObj.mjOBJ_BODY
            if kind == "com_vel"
            else mujoco.mjtObj.mjOBJ_XBODY,
            objname=body,
        )
    spec.option.timestep = env.control_timestep / plan_substeps
    if integrator is not None:
        spec.option.integrator = PLAN_INTEGRATORS[integrator]
    model = spec.compile()
    if model.nq != env.nq or model.nv != env.nv or model.nu != env.act_dim:
        raise RuntimeError(f"{env.name}: planning model does not match the env")
    return model


def _interpolation_matrix(query_times: np.ndarray, knot_times: np.ndarray):
    """(len(query), len(knots)) weights of piecewise-linear interpolation.

    Queries past the last knot hold its value.
    """
    query = np.clip(query_times, knot_times[0], knot_times[-1])
    weights = np.zeros((len(query), len(knot_times)))
    upper = np.clip(np.searchsorted(knot_times, query, side="right"), 1, None)
    upper = np.minimum(upper, len(knot_times) - 1)
    lower = upper - 1
    span = knot_times[upper] - knot_times[lower]
    frac = (query - knot_times[lower]) / span
    rows = np.arange(len(query))
    weights[rows, lower] = 1.0 - frac
    weights[rows, upper] += frac
    return weights


class MPCController:
    """Receding-horizon predictive sampling towards one `BehaviourMode`.

    `act()` plans from the environment's current physics state and returns
    the action for this control step; the plan is kept and shifted in time to
    warm-start the next call.
    """

    def __init__(
        self,
        env: Env,
        mode: BehaviourMode,
        *,
        config: PlannerConfig | None = None,
        seed: int = 0,
        cost: dict[str, float] | None = None,
    ) -> None:
        check_env_name(env.name)
        self.env = env
        self.mode = mode
        self.config = config or PLANNER_PRESETS[env.name]
        self.rng = np.random.default_rng(seed)
        self.cost = COSTS[env.name]()
        # Weights other than the class's (`cost_weights`), on this instance only.
        for name, value in cost_weights(env.name, cost or {}).items():
            setattr(self.cost, name, value)
        cfg = self.config
        self.plan_substeps = cfg.plan_substeps or env.n_substeps
        self.model = _planning_model(
            env, self.cost, self.plan_substeps, cfg.plan_integrator
        )
        self.cost.bind(self.model)
        self.plan_data = mujoco.MjData(self.model)
        self.state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state_size = mujoco.mj_stateSize(self.model, self.state_spec)
        self.initial_state = np.zeros(self.state_size)
        self.rollout = mj_rollout.Rollout(nthread=0)

        dt = env.control_timestep
        step_times = np.arange(cfg.horizon) * dt
        self.knot_times = np.linspace(0.0, step_times[-1], cfg.n_knots)
        self.step_weights = _interpolation_matrix(step_times, self.knot_times)
        self.shift_weights = _interpolation_matrix(
            self.knot_times + dt, self.knot_times
        )
        self.low = env.action_low
        self.high = env.action_high
        self.nominal = np.zeros((cfg.n_knots, env.act_dim))  # (K, nu)
        self.previous_action = np.zeros(env.act_dim)
        nstep = cfg.horizon * self.plan_substeps
        # Preallocated rollout buffers (`skip_checks` wants exact shapes).
        self._nstep = nstep
        self._models = [self.model] * cfg.n_samples
        self._initial_states = np.zeros((cfg.n_samples, self.state_size))
        self._states = np.zeros((cfg.n_samples, nstep, self.state_size))
        self._sensors = np.zeros((cfg.n_samples, nstep, self.model.nsensordata))

    def close(self) -> None:
        self.rollout.close()

    def reset(self) -> None:
        self.nominal[:] = 0.0
        self.previous_action[:] = 0.0

    def act(self) -> np.ndarray:
        cfg = self.config
        # 1. Candidate knots: the warm-started nominal plus Gaussian noise.
        noise = self.rng.normal(
            0.0, cfg.noise_std, (cfg.n_samples, cfg.n_knots, self.env.act_dim)
        )
        noise[0] = 0.0
        knots = np.clip(self.nominal[None] + noise, self.low, self.high)  # (N, K, nu)
        # 2. Controls held over each planned control step.
        controls = np.einsum("hk,nku->nhu", self.step_weights, knots)  # (N, H, nu)
        physics_controls = np.repeat(controls, self.plan_substeps, axis=1)

        # 3. Roll every candidate out from the current state.
        mujoco.mj_getState(
            self.env.model, self.env.data, self.initial_state, self.state_spec
        )
        self._initial_states[:] = self.initial_state
        self.rollout.rollout(
            self._models,
            [self.plan_data],
            self._initial_states,
            np.ascontiguousarray(physics_controls),
            nstep=self._nstep,
            state=self._states,
            sensordata=self._sensors,
            skip_checks=True,
        )
        step_ends = self._sensors[:, self.plan_substeps - 1 :: self.plan_substeps]
        state_ends = self._states[:, self.plan_substeps - 1 :: self.plan_substeps]
        qvel = state_ends[..., 1 + self.env.nq : 1 + self.env.nq + self.env.nv]
        costs = self.cost(step_ends, qvel, controls, self.mode)  # (N,)
        if self.cost.w_limit > 0:
            qpos = state_ends[..., 1 : 1 + self.env.nq]
            costs = costs + self.cost.w_limit * self.cost.limit_cost(qpos)
        if cfg.smoothness > 0:
            previous = np.broadcast_to(
                self.previous_action, (cfg.n_samples, 1, self.env.act_dim)
            )
            changes = np.diff(np.concatenate([previous, controls], axis=1), axis=1)
            costs = costs + cfg.smoothness * np.mean(changes**2, axis=(1, 2))
        costs = np.where(np.isfinite(costs), costs, np.inf)

        # 4. Update the nominal plan: best candidate, or the MPPI average.
        if cfg.temperature > 0:
            spread = max(np.ptp(costs[np.isfinite(costs)]), 1e-9)
            weights = np.exp(-(costs - costs.min()) / (cfg.temperature * spread))
            best = np.einsum("n,nku->ku", weights / weights.sum(), knots)
        else:
            best = knots[int(np.argmin(costs))]
        action = self.step_weights[0] @ best  # (nu,)
        # 5. Warm start: the plan seen one control step later.
        self.nominal = self.shift_weights @ best
        self.last_cost = float(costs.min())
        self.previous_action = action
        return action.astype(np.float64)


# -- behaviour modes ----------------------------------------------------------

# Target ranges per environment: name -> (low, high). The ranges reach a bit
# past the ones the coverage report asks for, since the achieved values fall
# short of extreme targets.
MODE_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "walker": {
        "target_speed": (0.0, 3.6),
        "target_height": (0.78, 1.32),
        "target_stride": (0.3, 1.0),
        "asymmetry": (-1.0, 1.0),
    },
    "hopper": {
        "target_speed": (0.0, 2.5),
        "target_height": (1.25, 1.7),  # torso apex; it stands at 1.25
    },
    "humanoid": {
        "target_speed": (0.0, 2.0),
        "target_height": (1.0, 1.6),  # head; it stands at about 1.55
        "asymmetry": (-1.0, 1.0),
    },
}


def _van_der_corput(index: int, base: int) -> float:
    value, scale = 0.0, 1.0 / base
    while index:
        index, digit = divmod(index, base)
        value += digit * scale
        scale /= base
    return value


def behaviour_modes(env_name: str, n: int = 32) -> list[BehaviourMode]:
    """`n` distinct modes spread over the environment's targets.

    The targets follow a Halton sequence (bases 2, 3, 5, 7 for speed,
    height, stride and asymmetry): the `n` speeds are exactly evenly spaced
    when `n` is a power of two, and every prefix of the list is spread over
    all targets, so a small dataset that cycles through the first few modes
    still covers fast and slow, tall and crouched. Mode 0 stands still (speed
    0), every fourth mode walks symmetrically.
    """
    check_env_name(env_name)
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    ranges = MODE_RANGES[env_name]
    modes = []
    for i in range(n):
        unit = {
            "target_speed": _van_der_corput(i, 2),
            "target_height": _van_der_corput(i + 1, 3),
            "target_stride": _van_der_corput(i + 1, 5),
            "asymmetry": _van_der_corput(i + 1, 7),
        }
        values = {}
        for key, (low, high) in ranges.items():
            values[key] = round(low + unit[key] * (high - low), 3)
        if "asymmetry" in values and i % 4 == 0:
            values["asymmetry"] = 0.0
        label = "-".join(
            f"{key.removeprefix('target_')}{value:g}" for key, value in values.items()
        )
        modes.append(BehaviourMode(name=f"{env_name}-{i:03d}-{label}", **values))
    return modes
