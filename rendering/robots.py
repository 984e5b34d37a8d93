"""The robots' MuJoCo models and tasks, as dm_control environments.

Walker and Humanoid are dm_control suite tasks. Hopper is Gymnasium's
Hopper-v5 model (``assets/gym_hopper.xml``), the robot of the paper's Hopper
benchmark, wrapped as a dm_control task (`GymHopperTask`): dm_control's own
hopper cannot jump, its motors (30-40 N m against Gymnasium's 200) never lift
its torso more than 2 cm above its standing height, so it has no jump height
to study.

Everything that simulates or renders a robot loads it through
`load_environment`, so the simulator, the physics quantities, the planner's
model and the renderer see the same robot.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # dm_control reads MUJOCO_GL when imported: only on use
    from dm_control.mujoco import Physics
    from dm_control.rl import control

ASSETS = Path(__file__).resolve().parent / "assets"
GYM_HOPPER_XML = ASSETS / "gym_hopper.xml"

# env name -> (source, task); "dm_control" tasks load from the suite.
ROBOTS: dict[str, tuple[str, str]] = {
    "walker": ("dm_control", "walker/walk"),
    "hopper": ("gymnasium", "Hopper-v5"),
    "humanoid": ("dm_control", "humanoid/walk"),
}

# Gymnasium's Hopper-v5 steps 0.002 s of RK4 physics 4 times per action
# (0.008 s); here 10 times (0.02 s), dm_control's hopper's control step, so
# that a 3-second clip is 150 steps on every planar robot.
GYM_HOPPER_SUBSTEPS = 10


def check_env_name(name: str) -> None:
    """Raise a ValueError naming `name` and the valid ones when it is unknown."""
    if name not in ROBOTS:
        valid = ", ".join(sorted(ROBOTS))
        raise ValueError(f"unknown environment {name!r}; valid names: {valid}")


def model_xml_and_assets(name: str) -> tuple[str, dict[str, bytes]]:
    """The robot's MJCF text and its include files (for building planners)."""
    check_env_name(name)
    source, task = ROBOTS[name]
    if source == "gymnasium":
        return GYM_HOPPER_XML.read_text(), {}
    from dm_control import suite

    domain = task.split("/")[0]
    return getattr(suite, domain).get_model_and_assets()


def load_environment(name: str, *, seed: int | None = None) -> control.Environment:
    """The robot's dm_control environment, its task's random draws seeded."""
    check_env_name(name)
    from dm_control import mujoco, suite
    from dm_control.rl import control

    source, task = ROBOTS[name]
    if source == "gymnasium":
        from rendering.gym_hopper import GymHopperTask

        physics = mujoco.Physics.from_xml_string(GYM_HOPPER_XML.read_text())
        return control.Environment(
            physics,
            GymHopperTask(random=seed),
            n_sub_steps=GYM_HOPPER_SUBSTEPS,
        )
    domain, task_name = task.split("/")
    return suite.load(domain, task_name, task_kwargs={"random": seed})


# dm_control's look for Gymnasium's hopper: its floor texture and material
# under the names dm_control's models give theirs ("grid", 300 texels, which
# `rendering.scenes` paints) and its body in dm_control's plain orange.
_DM_CONTROL_LOOK = """<asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".1 .2 .3"
        rgb2=".2 .3 .4" width="300" height="300" mark="edge" markrgb=".2 .3 .4"/>
    <material name="grid" texture="grid" texrepeat="1 1" texuniform="true"
        reflectance=".2"/>
    <material name="geom" rgba=".7 .5 .3 1"/>
  </asset>"""


_DM_CONTROL_HEADLIGHT = (
    '<visual><headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular=".1 .1 .1"/>'
)


def _restyled(xml: str) -> str:
    """Gymnasium's hopper with dm_control's floor and colours; nothing the
    physics reads changes (textures, materials)."""
    start, end = xml.index("<asset>"), xml.index("</asset>") + len("</asset>")
    floor = 'material="MatPlane"'
    if floor not in xml:
        raise RuntimeError("the hopper model's floor has no MatPlane to restyle")
    xml = xml[:start] + _DM_CONTROL_LOOK + xml[end:]
    # dm_control's headlight (common/visual.xml): the sides lit, not only the top.
    xml = xml.replace("<visual>", _DM_CONTROL_HEADLIGHT, 1)
    return xml.replace(floor, 'material="grid"')


def render_physics(name: str) -> Physics:
    """The robot's physics for rendering: its floor as `rendering.scenes`
    expects it (dm_control's "grid" material and texture)."""
    check_env_name(name)
    if ROBOTS[name][0] == "gymnasium":
        from dm_control.mujoco import Physics

        return Physics.from_xml_string(_restyled(GYM_HOPPER_XML.read_text()))
    return load_environment(name).physics
