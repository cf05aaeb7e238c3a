"""MuJoCo's own renderer as an RGB-D(-segmentation) camera (CPU evaluation, tests, contact sheets).

Headless: set ``MUJOCO_GL=egl`` (Mesa llvmpipe on CPU machines, the NVIDIA driver on the GPU
machine) before importing mujoco. Only visual geoms are drawn: group 2 (the surfaces the point
samplers read) and group 1, the reversed-winding copies the converter adds so that the one-sided
shells of PartNet-Mobility meshes are seen from both sides (renderers cull back faces; without the
copies the inside of a cabinet seen through its open door would vanish). A model converted without
them (``--single-sided``, an older conversion or a hand-written MJCF) is drawn with back-face culling
off instead: the same depth and segmentation, but back faces get the ambient light only.

Images follow :mod:`mjx_iad.observe.camera`: row 0 at the top, depth is camera z in metres, and the
frame carries the camera pose ``(R_wc, eye)`` (OpenCV axes, world frame) that produced it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_iad.observe.camera import CameraConfig  # noqa: E402

VISUAL_GROUP = 2  # sampled surfaces (converters.urdf2mjcf.VISUAL_GROUP)
BACKFACE_GROUP = 1  # their reversed copies (converters.urdf2mjcf.BACKFACE_GROUP)
# pybind11 enums compare with numpy arrays element by element in Python (85 ms for 240x320): use ints.
_OBJ_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, camera z; +inf where nothing was hit
    body: np.ndarray  # (H, W) int32 MuJoCo body id per pixel, -1 for background
    r_wc: np.ndarray  # (3, 3) float64 camera axes (OpenCV: x right, y down, z forward) as world columns
    eye: np.ndarray  # (3,) float64 camera position, world frame, metres: p_w = R_wc p_c + eye


class RgbdRenderer:
    """Render a model from a spherical camera pose; reuse one instance (GL contexts are costly).

    ``double_sided`` (default: True) draws back faces too: with the converter's reversed copies
    where the model has them (correct lighting on both sides), else by turning culling off.
    """

    def __init__(self, model: mujoco.MjModel, cfg: CameraConfig = CameraConfig(), double_sided: bool = True):
        self.model, self.cfg = model, cfg
        model.vis.global_.fovy = cfg.fovy
        model.vis.map.znear = 0.01  # relative to the model extent: keep near-plane clipping out of the way
        model.vis.quality.shadowsize = 0
        # No multisampling: an anti-aliased edge pixel mixes two surfaces' colours while its depth and
        # segmentation come from one, so back-projected colours would bleed; it also halves the cost.
        model.vis.quality.offsamples = 0
        # The offscreen buffer (640 x 480 unless the MJCF says otherwise) must hold the frame.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, cfg.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, cfg.height)
        self._renderer = mujoco.Renderer(model, cfg.height, cfg.width)
        has_copies = bool(np.any(model.geom_group == BACKFACE_GROUP))
        self._opt = mujoco.MjvOption()
        self._opt.geomgroup[:] = 0
        self._opt.geomgroup[VISUAL_GROUP] = 1
        self._opt.geomgroup[BACKFACE_GROUP] = int(double_sided and has_copies)
        self._scene_flags = {
            mujoco.mjtRndFlag.mjRND_SHADOW: 0,
            mujoco.mjtRndFlag.mjRND_REFLECTION: 0,
            mujoco.mjtRndFlag.mjRND_SKYBOX: 0,
            mujoco.mjtRndFlag.mjRND_CULL_FACE: int(has_copies or not double_sided),
        }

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

    def render(
        self, data: mujoco.MjData, center, azimuth: float, altitude: float, distance: float | None = None
    ) -> Frame:
        """One RGB-D + segmentation frame of ``data``'s pose (kinematics must be current).

        The camera sits at ``center + distance * (cos alt cos az, cos alt sin az, sin alt)`` (degrees,
        world frame) looking at ``center``, as :func:`mjx_iad.observe.camera.eye_position` / ``look_at``.
        """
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
        is_geom = (seg[..., 1] == _OBJ_GEOM) & (geom >= 0)
        body = np.where(is_geom, self.model.geom_bodyid[np.clip(geom, 0, self.model.ngeom - 1)], -1).astype(
            np.int32
        )
        far = depth >= 0.999 * self.model.vis.map.zfar * self.model.stat.extent
        depth = np.where((body < 0) | far, np.inf, depth).astype(np.float32)
        r_wc, eye = _gl_camera_pose(r.scene)
        return Frame(rgb, depth, body, r_wc, eye)


def _gl_camera_pose(scene: mujoco.MjvScene) -> tuple[np.ndarray, np.ndarray]:
    """(R_wc (3, 3), eye (3,)) of the OpenGL camera MuJoCo rendered the scene with.

    The scene holds two eyes ``ipd`` apart; a mono render uses their average.
    """
    gl = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
    forward = np.asarray(gl.forward, np.float64)
    up = np.asarray(gl.up, np.float64)
    # OpenCV axes: z along the view direction, y down the image (-up), x = y x z to the right.
    z = forward / np.linalg.norm(forward)
    y = -up / np.linalg.norm(up)
    return np.stack([np.cross(y, z), y, z], axis=1), np.asarray(gl.pos, np.float64).copy()
