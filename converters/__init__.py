"""File-format converters: URDF / PartNet-Mobility folders -> MuJoCo MJCF."""

import os

# mujoco picks its GL backend at first import; later rendering (mjx_iad.observe.render) needs EGL
# when headless. Override with MUJOCO_GL=osmesa or glfw.
os.environ.setdefault("MUJOCO_GL", "egl")
