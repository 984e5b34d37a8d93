"""Off-screen rendering of robot trajectory segments into annotation videos.

Takes numpy states (qpos, qvel), never imports Django or `learning`. Rendering
is headless: MUJOCO_GL defaults to egl here, which only takes effect if mujoco
has not been imported yet (set it in the environment to be sure).
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
