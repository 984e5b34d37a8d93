import os

# Before anything imports mujoco: render headless.
os.environ.setdefault("MUJOCO_GL", "egl")
