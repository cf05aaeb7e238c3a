"""mjx-iad: interactive anomaly detection of articulated objects on MuJoCo/MJX.

Pipeline (one subpackage or module per stage): objects -> convert (``converters``) -> simulate
(``sim``) -> observe (``observe``) -> learn -> anticipate -> compare -> score.
"""

import os

# Headless rendering by default (EGL: Mesa on CPU machines, the NVIDIA driver on GPUs). It must be
# set before mujoco is first imported; export MUJOCO_GL=osmesa (or glfw with a display) to override.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
