"""MuJoCo scenes for annotation videos: the robots (`rendering.robots`) seen from the side.

Annotators judge speed and torso height from short clips, so every scene gets

* a camera that follows the robot along x only, at a fixed height and distance,
  so the robot stays centred, the floor stays put on screen and a torso's height
  in the picture is comparable between two clips;
* a floor with bright grid lines one metre apart (dm_control's checker edges
  vanish at 320x240), which move past as the robot walks and so show its speed;
* a plain light background instead of the star skybox, and no floor reflection,
  shadows or haze: in software rendering (llvmpipe) each costs an extra pass or a
  large texture (shadows alone cut the frame rate 4-6x), and judging height needs
  none of them, as the fixed camera height already shows it.

The physics loaded here is a private copy whose model is restyled in place; it is
only ever used to set states and render, never to simulate.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control.mujoco import Physics

from rendering.robots import ROBOTS, render_physics

# env name -> (source, task) of the robots this renders
SCENES: dict[str, tuple[str, str]] = ROBOTS

TRACKING_CAMERA = "track"  # our x-following free camera; other names are model cameras

GRID_SPACING_M = 1.0
SKY_RGB = (0.80, 0.85, 0.90)
_FLOOR_RGB = (105, 120, 135)
_LINE_RGB = (235, 238, 240)
_FLOOR_EMISSION = 0.4
_LINE_TEXELS = 3  # on each side of a tile edge: 6 of 300 texels, ~2 px up close
# The floor is drawn as a finite plane that jumps along with the camera in whole
# grid cells, so it is cheap (an infinite plane costs llvmpipe 4x more) and its
# lines stay on whole metres wherever the robot has walked to.
_FLOOR_HALF_SIZE = (20.0, 10.0)
_FLOOR_CENTRE_Y = 8.0  # from behind the camera to past the fog end
_FOG_START_M = 5.0
_FOG_END_M = 16.0
_BACKDROP_Y = 30.0

# Scene effects switched off for speed (see the module docstring); fog is kept, it
# is nearly free and fades the far floor into the background.
RENDER_FLAGS: dict[int, bool] = {
    mujoco.mjtRndFlag.mjRND_SHADOW: False,
    mujoco.mjtRndFlag.mjRND_REFLECTION: False,
    mujoco.mjtRndFlag.mjRND_SKYBOX: False,
    mujoco.mjtRndFlag.mjRND_HAZE: False,
    mujoco.mjtRndFlag.mjRND_FOG: True,
}
# Without multisampling the robot's edges and the far grid lines shimmer as they
# move; 4 samples roughly halve llvmpipe's frame rate, which the budget allows.
MSAA_SAMPLES = 4


@dataclass(frozen=True)
class TrackingView:
    """Where the tracking camera sits relative to the robot."""

    distance: float  # metres from the look-at point
    lookat_height: float  # metres above the floor, fixed whatever the robot does
    elevation: float = -8.0  # degrees; slightly from above so the floor shows
    azimuth: float = 90.0  # degrees; 90 looks along +y, i.e. at the robot's side


VIEWS: dict[str, TrackingView] = {
    "walker": TrackingView(distance=3.0, lookat_height=0.85),
    "hopper": TrackingView(distance=3.2, lookat_height=0.9),
    "humanoid": TrackingView(distance=3.8, lookat_height=0.95),
}


def check_env_name(env_name: str) -> None:
    if env_name not in SCENES:
        raise ValueError(f"unknown env {env_name!r}; expected one of {sorted(SCENES)}")


@functools.cache
def load_physics(env_name: str) -> Physics:
    """The restyled dm_control physics for `env_name`, loaded once per process."""
    check_env_name(env_name)
    physics = render_physics(env_name)
    style_model(physics.model.ptr)
    return physics


def style_model(model: mujoco.MjModel) -> None:
    """Restyles a suite model in place; must run before a render context exists
    (textures and multisampling are fixed when the context is made)."""
    _paint_grid_texture(model)
    grid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "grid")
    # With texuniform a plane's texture spans 2 m per repeat.
    model.mat_texrepeat[grid] = (2.0 / GRID_SPACING_M, 2.0 / GRID_SPACING_M)
    # Evenly lit floor: beyond the robot's spotlight it would turn murky.
    model.mat_emission[grid] = _FLOOR_EMISSION
    model.mat_reflectance[:] = 0.0
    floor = floor_geom_id(model)
    model.geom_size[floor] = (*_FLOOR_HALF_SIZE, GRID_SPACING_M)
    extent = model.stat.extent
    model.vis.map.fogstart = _FOG_START_M / extent
    model.vis.map.fogend = _FOG_END_M / extent
    model.vis.rgba.fog = (*SKY_RGB, 1.0)
    model.vis.quality.offsamples = MSAA_SAMPLES


def _paint_grid_texture(model: mujoco.MjModel) -> None:
    tex = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, "grid")
    height, width = int(model.tex_height[tex]), int(model.tex_width[tex])
    channels = int(model.tex_nchannel[tex])
    image = np.empty((height, width, channels), np.uint8)
    image[...] = _FLOOR_RGB[:channels]
    n = _LINE_TEXELS
    for edge in (image[:n], image[-n:], image[:, :n], image[:, -n:]):
        edge[...] = _LINE_RGB[:channels]
    start = int(model.tex_adr[tex])
    model.tex_data[start : start + image.size] = image.ravel()


def floor_geom_id(model: mujoco.MjModel) -> int:
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")


def decorate_scene(model: mujoco.MjModel, scene: mujoco.MjvScene) -> None:
    """Moves the floor under the camera and adds the backdrop; call after
    `mjv_updateScene` and before `mjr_render`."""
    camera_x = float(scene.camera[0].pos[0])
    floor_x = round(camera_x / GRID_SPACING_M) * GRID_SPACING_M
    floor_id = floor_geom_id(model)
    for i in range(scene.ngeom):
        geom = scene.geoms[i]
        if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and geom.objid == floor_id:
            geom.pos[:2] = (floor_x, _FLOOR_CENTRE_Y)
            break
    if scene.ngeom < scene.maxgeom:
        # Grow ngeom first: dm_control's MjvScene only exposes geoms[:ngeom].
        scene.ngeom += 1
        # Far behind the fog end it shows as exactly the fog colour: a plain sky.
        mujoco.mjv_initGeom(
            scene.geoms[scene.ngeom - 1],
            mujoco.mjtGeom.mjGEOM_BOX,
            np.array([100.0, 0.1, 50.0]),
            np.array([camera_x, _BACKDROP_Y, 0.0]),
            np.eye(3).ravel(),
            np.array([*SKY_RGB, 1.0], np.float32),
        )
    for flag, value in RENDER_FLAGS.items():
        scene.flags[flag] = value


class SceneRenderer:
    """Renders one env's scene at one size from one camera, reusing its GL
    context, scene and MjData for every frame.

    A GL context can be current in one thread at a time, so use a renderer from
    the thread that made it (`get_renderer` keeps one per thread).
    """

    def __init__(
        self,
        env_name: str,
        *,
        width: int = 320,
        height: int = 240,
        camera: str = TRACKING_CAMERA,
    ) -> None:
        if width < 1 or height < 1:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        physics = load_physics(env_name)
        self.env_name, self.camera = env_name, camera
        self.width, self.height = width, height
        self.model: mujoco.MjModel = physics.model.ptr
        self.data = mujoco.MjData(self.model)
        self._view = VIEWS[env_name]
        self._camera: mujoco.MjvCamera | int
        if camera == TRACKING_CAMERA:
            self._camera = self._tracking_camera()
        else:
            camera_id = mujoco.mj_name2id(
                self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera
            )
            if camera_id < 0:
                names = [self.model.camera(i).name for i in range(self.model.ncam)]
                raise ValueError(
                    f"{env_name} has no camera {camera!r}; expected "
                    f"{TRACKING_CAMERA!r} or one of {names}"
                )
            self._camera = camera_id
        # The offscreen buffer is sized when a context is made: grow it to fit.
        visual = self.model.vis.global_
        visual.offwidth = max(int(visual.offwidth), width)
        visual.offheight = max(int(visual.offheight), height)
        try:
            self._renderer = mujoco.Renderer(self.model, height=height, width=width)
        except Exception as error:
            raise RuntimeError(
                f"could not make an off-screen GL context ({error}); set "
                "MUJOCO_GL=egl (or osmesa) before mujoco is first imported"
            ) from error

    def _tracking_camera(self) -> mujoco.MjvCamera:
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.distance = self._view.distance
        camera.azimuth = self._view.azimuth
        camera.elevation = self._view.elevation
        return camera

    @property
    def nq(self) -> int:
        return int(self.model.nq)

    @property
    def nv(self) -> int:
        return int(self.model.nv)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Sets the state exactly and recomputes positions (no simulation)."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        mujoco.mj_forward(self.model, self.data)

    def render(self, out: np.ndarray | None = None) -> np.ndarray:
        """The current state as a (height, width, 3) uint8 image."""
        if isinstance(self._camera, mujoco.MjvCamera):
            # Body 1 is the robot's root (torso); its subtree is the whole robot.
            centre_x = self.data.subtree_com[1, 0]
            self._camera.lookat[:] = (centre_x, 0.0, self._view.lookat_height)
        self._renderer.update_scene(self.data, camera=self._camera)
        decorate_scene(self.model, self._renderer.scene)
        return self._renderer.render(out=out)

    def close(self) -> None:
        self._renderer.close()


_thread_renderers = threading.local()


def get_renderer(
    env_name: str,
    *,
    width: int = 320,
    height: int = 240,
    camera: str = TRACKING_CAMERA,
) -> SceneRenderer:
    """A cached `SceneRenderer`, one per thread and (env, size, camera)."""
    check_env_name(env_name)
    cache: dict[tuple[str, int, int, str], SceneRenderer] | None = getattr(
        _thread_renderers, "cache", None
    )
    if cache is None:
        cache = _thread_renderers.cache = {}
    key = (env_name, width, height, camera)
    if key not in cache:
        cache[key] = SceneRenderer(env_name, width=width, height=height, camera=camera)
    return cache[key]
