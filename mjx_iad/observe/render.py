"""MuJoCo's own renderer as an RGB-D(-segmentation) camera (CPU evaluation, tests, contact sheets).

Headless: set ``MUJOCO_GL=egl`` (Mesa llvmpipe on CPU machines, the NVIDIA driver on the GPU
machine) before importing mujoco. Only visual geoms (group 2, see the converter) are drawn.
Images follow :mod:`mjx_iad.observe.camera`: row 0 at the top, depth is camera z in metres.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_iad.observe.camera import CameraConfig  # noqa: E402

VISUAL_GROUP = 2


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, camera z; +inf where nothing was hit
    body: np.ndarray  # (H, W) int32 MuJoCo body id per pixel, -1 for background


class RgbdRenderer:
    """Render a model from a spherical camera pose; reuse one instance (GL contexts are costly)."""

    def __init__(self, model: mujoco.MjModel, cfg: CameraConfig = CameraConfig()):
        self.model, self.cfg = model, cfg
        model.vis.global_.fovy = cfg.fovy
        model.vis.map.znear = 0.01  # relative to the model extent: keep near-plane clipping out of the way
        model.vis.quality.shadowsize = 0
        self._renderer = mujoco.Renderer(model, cfg.height, cfg.width)
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        self._opt.geomgroup[VISUAL_GROUP] = 1
        self._scene_flags = {mujoco.mjtRndFlag.mjRND_SHADOW: 0, mujoco.mjtRndFlag.mjRND_REFLECTION: 0,
                             mujoco.mjtRndFlag.mjRND_SKYBOX: 0}

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _camera(self, center, azimuth: float, altitude: float, distance: float | None) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = center
        cam.distance = self.cfg.distance if distance is None else distance
        cam.azimuth = azimuth + 180.0  # MuJoCo's azimuth points from the camera to the target
        cam.elevation = -altitude
        return cam

    def render(self, data: mujoco.MjData, center, azimuth: float, altitude: float,
               distance: float | None = None) -> Frame:
        cam = self._camera(center, azimuth, altitude, distance)
        r = self._renderer
        r.update_scene(data, cam, self._opt)
        for flag, value in self._scene_flags.items():
            r.scene.flags[flag] = value
        r.disable_depth_rendering()
        r.disable_segmentation_rendering()
        rgb = r.render().copy()
        r.enable_depth_rendering()
        depth = r.render().astype(np.float32)
        r.disable_depth_rendering()
        r.enable_segmentation_rendering()
        seg = r.render()
        r.disable_segmentation_rendering()
        geom = seg[..., 0].astype(np.int64)
        is_geom = (seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM) & (geom >= 0)
        body = np.where(is_geom, self.model.geom_bodyid[np.clip(geom, 0, self.model.ngeom - 1)], -1).astype(np.int32)
        far = depth >= 0.999 * self.model.vis.map.zfar * self.model.stat.extent
        depth = np.where((body < 0) | far, np.inf, depth).astype(np.float32)
        return Frame(rgb, depth, body)
