"""mjx-iad: interactive anomaly detection of articulated objects on MuJoCo/MJX.

Pipeline (one subpackage or module per stage): objects -> convert (``converters``) -> simulate
(``sim``) -> observe (``observe``) -> learn -> anticipate -> compare -> score.
"""

import contextlib
import importlib.machinery
import io
import os
import re
import sys

# Headless rendering by default (EGL: Mesa on CPU machines, the NVIDIA driver on GPUs). It must be
# set before mujoco is first imported; export MUJOCO_GL=osmesa (or glfw with a display) to override.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

# MJX imports its optional Warp backend eagerly and prints "Failed to import warp: No module named
# 'warp'" and the same for mujoco_warp when warp-lang is absent, which it is by design (FACTS.md: MJX's
# JAX implementation is used). Those two lines are dropped; anything else the import prints (a
# broken warp install, for instance) still reaches stdout.
_WARP_ABSENT = re.compile(r"^Failed to import (warp|mujoco_warp): No module named 'warp'\n?$")


class _QuietAbsentWarp:
    """A meta-path finder that loads ``mujoco.mjx.warp`` normally, minus the absent-backend lines."""

    name = "mujoco.mjx.warp"

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def quiet_exec(module):
            printed = io.StringIO()
            try:
                with contextlib.redirect_stdout(printed):
                    exec_module(module)
            finally:
                lines = printed.getvalue().splitlines(keepends=True)
                sys.stdout.write("".join(line for line in lines if not _WARP_ABSENT.match(line)))

        spec.loader.exec_module = quiet_exec  # this spec's own loader instance
        return spec


if "mujoco.mjx.warp" not in sys.modules and not any(isinstance(f, _QuietAbsentWarp) for f in sys.meta_path):
    sys.meta_path.insert(0, _QuietAbsentWarp())
