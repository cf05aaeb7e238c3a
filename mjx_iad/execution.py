"""Execute planned actions on a (possibly anomalous) test object in C MuJoCo and watch it with a camera.

A :class:`Scene` holds one converted object in :class:`mjx_iad.sim.cpu.CpuSim` (the suction action of
training, on the full object), its joint state ``qpos`` (every part keeps its state: each action
starts where the previous one left the object) and one fixed camera: a paper camera (distance 5,
azimuth in [120, 270] deg, altitude in [25, 40] deg, looking at the object's bounding-box centre)
drawn with a per-object seed (:func:`sample_view`). MuJoCo's renderer (headless EGL,
:class:`mjx_iad.observe.render.RgbdRenderer`, double-sided) renders an RGB-D + segmentation frame
before the first action and after every action; the input cloud S_0 of the motion prior comes from
the first frame (:func:`mjx_iad.observe.depth.cloud_from_rgbd`), as a user's depth camera gives it.

An action is planned in the camera frame (p, u). On the object, the contact point is the surface
point on p's camera ray: p is projected into the current depth image and back-projected with that
pixel's depth; if the pixel shows background, the nearest object pixel within ``search_radius``
pixels is used (else the action is void). The normal there is estimated from the depth image alone
(:func:`mjx_iad.observe.depth.estimate_normals`), the suction cup welds to the movable body the
pixel shows (segmentation; a fixed child welds through its movable ancestor); a pixel of a static
body gives a no-op action (nothing moves). Recorded per action: the contact, the body, joint values
before and after, detachment, the outcome (displacement, ASR success, end state;
:func:`mjx_iad.evaluation.action_outcome`), the true motion of every movable part in the camera frame
(labels, the ``true`` check mode) and the frames.

Frames: world (Z up, metres) for the simulator, camera (OpenCV) for plans and observations.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import zlib  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjx_iad.observe.camera import CameraConfig  # noqa: E402
from mjx_iad.observe.render import VISUAL_GROUP, Frame, RgbdRenderer  # noqa: E402
from mjx_iad.sim import tree  # noqa: E402


@dataclass(frozen=True)
class ExecutionConfig:
    height: int = 240  # rendered frames (the camera keeps the training camera's vertical field of view)
    width: int = 320
    search_radius: int = 6  # pixels searched around p's projection when it shows background
    normal_window: int = 3  # pixels: half-size of the depth window the contact normal is fitted in
    # Frames rendered per action (the camera streams while the part moves): 1 renders only the end
    # state; k > 1 also k - 1 intermediate states of the rollout, evenly spaced in time, so the optical
    # flow between consecutive frames stays small (a 0.18 m action moves a part ~15 pixels at once).
    frames_per_action: int = 1


def sample_view(object_id: str, seed: int, camera: CameraConfig) -> tuple[float, float]:
    """(azimuth, altitude) in degrees, uniform in the camera config's band, seeded by (seed, object id)."""
    rng = np.random.default_rng([seed, zlib.crc32(object_id.encode())])
    return float(rng.uniform(*camera.azimuth)), float(rng.uniform(*camera.altitude))


def visual_center(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(3,) centre of the world bounding box of the visual geoms (group 2) at the pose in ``data``."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for g in range(model.ngeom):
        if model.geom_group[g] != VISUAL_GROUP:
            continue
        rot, pos = data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g]
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = model.geom_dataid[g]
            a, n = model.mesh_vertadr[mid], model.mesh_vertnum[mid]
            pts = model.mesh_vert[a : a + n] @ rot.T + pos
        else:  # a primitive: the corners of its local bounding box
            c, h = model.geom_aabb[g, :3], model.geom_aabb[g, 3:]
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
            pts = corners @ rot.T + pos
        lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
    if not np.isfinite(lo).all():
        raise ValueError("the model has no visual geom (group 2)")
    return (lo + hi) / 2


def look_at_pose(
    center: np.ndarray, distance: float, azimuth: float, altitude: float
) -> tuple[np.ndarray, np.ndarray]:
    """(R_wc, eye) of :mod:`mjx_iad.observe.camera` (``eye_position`` / ``look_at``) in numpy, degrees."""
    az, alt = np.deg2rad(azimuth), np.deg2rad(altitude)
    eye = center + distance * np.array([np.cos(alt) * np.cos(az), np.cos(alt) * np.sin(az), np.sin(alt)])
    z = (center - eye) / np.linalg.norm(center - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), eye


@dataclass
class Contact:
    """Where a planned camera-frame point lands on the object in the current frame."""

    pixel: tuple[int, int] | None  # (row, col), None: no object pixel near p's projection
    position: np.ndarray  # (3,) world contact point (the surface on p's camera ray)
    normal: np.ndarray  # (3,) world unit normal facing the camera, from the depth image
    body: int  # MuJoCo body the suction welds to (a movable one), -1: static or void
    shown_body: int  # the body the pixel shows (-1: background)


@dataclass
class ExecutedAction:
    """One action as executed (world frame unless noted) and what it did."""

    planned_position: np.ndarray  # (3,) camera-frame p of the plan
    direction: np.ndarray  # (3,) world unit u
    contact: Contact
    link: str | None  # the movable part the cup welded to (body name), None: nothing moved
    qpos_before: np.ndarray  # (nq,)
    qpos_after: np.ndarray  # (nq,)
    detached: bool
    peak_force: float
    displacement: float  # metres the contact point moved
    success: bool  # the ASR criterion (evaluation.action_outcome)
    end_state: bool
    true_motion: dict[str, np.ndarray] = field(default_factory=dict)  # part link -> (4, 4) camera frame
    frame_before: Frame | None = None
    frame_after: Frame | None = None
    frames: list[Frame] = field(default_factory=list)  # frame_before, the intermediate frames, frame_after
    frame_qpos: list[np.ndarray] = field(default_factory=list)  # the joint values of ``frames``
    # Set by the AD loop's observer (evaluation._Observer): False when the frames could not measure the
    # part's motion (too few flow correspondences and too small a region for the depth refinement);
    # None: not observed from frames.
    measured: bool | None = None


class Scene:
    """A test object in C MuJoCo with a fixed RGB-D camera; close() it (the GL context) when done."""

    def __init__(
        self,
        model_xml: str | Path,
        view: tuple[float, float],
        camera: CameraConfig = CameraConfig(),
        cfg: ExecutionConfig = ExecutionConfig(),
        suction_cfg=None,
        outcome_cfg=None,
        center: np.ndarray | None = None,
    ):
        """``view`` (azimuth, altitude) in degrees about ``center`` (3,), the world point the camera
        looks at (metres; default: the visual centre of the object at rest). A twin of the object (its
        normal version) must be given the object's centre: an anomaly that changes the rest pose (a
        range-limited part that cannot close rests open) moves the visual centre, and with it the
        camera, by up to 0.3 m on the benchmark, so that one camera-frame action would be two places."""
        import dataclasses

        from mjx_iad.sim import suction
        from mjx_iad.sim.cpu import CpuSim

        self.cfg, self.outcome_cfg = cfg, outcome_cfg
        self.camera = dataclasses.replace(camera, height=cfg.height, width=cfg.width)
        self.sim = CpuSim(model_xml, suction_cfg or suction.SuctionConfig())
        m = self.model = self.sim.model
        self.data = mujoco.MjData(m)
        self.qpos = self.sim.rest_qpos.copy()
        self._kinematics(self.qpos)
        self.center = visual_center(m, self.data) if center is None else np.asarray(center, np.float64).copy()
        self.azimuth, self.altitude = view
        self.renderer = RgbdRenderer(m, self.camera)
        # The movable part each body moves with (itself or its nearest ancestor with joints), -1: static.
        self.part_of_body = np.full(m.nbody, -1, np.int64)
        for b in range(1, m.nbody):
            a = next((a for a in tree.ancestors(m, b) if m.body_jntnum[a] > 0), 0)
            self.part_of_body[b] = a if a > 0 and a in self.sim.eq_of_body else -1
        self.parts = sorted(self.sim.eq_of_body)  # movable bodies
        self.frame = self.render()
        self.qpos_history = [self.qpos.copy()]  # before the first action and after each one
        self.rgb_history = [self.frame.rgb]
        # The renderer's own camera pose (the same as look_at_pose of the view, up to float rounding).
        self.r_wc, self.eye = self.frame.r_wc, self.frame.eye

    # -- state and observation --------------------------------------------------------------------------
    def _kinematics(self, qpos: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)

    def render(self) -> Frame:
        self._kinematics(self.qpos)
        return self.renderer.render(self.data, self.center, self.azimuth, self.altitude, self.camera.distance)

    def cloud(self, num_points: int, seed: int = 0):
        """S_0: the :class:`PointCloud` of the current frame (camera frame; ``body`` = MuJoCo id - 1)."""
        from mjx_iad.observe.depth import cloud_from_rgbd

        return cloud_from_rgbd(self.frame, self.camera, num_points, seed)

    def body_pose(self, qpos: np.ndarray, body: int) -> np.ndarray:
        """(4, 4) world pose of ``body`` at joint values ``qpos``."""
        self._kinematics(qpos)
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = self.data.xmat[body].reshape(3, 3), self.data.xpos[body]
        return pose

    def to_camera(self, motion_w: np.ndarray) -> np.ndarray:
        """(4, 4) world-frame motion -> camera frame of this scene's camera."""
        c = np.eye(4)
        c[:3, :3], c[:3, 3] = self.r_wc, self.eye
        return np.linalg.inv(c) @ motion_w @ c

    def part_motions(self, qpos0: np.ndarray, qpos1: np.ndarray) -> dict[str, np.ndarray]:
        """Every movable part's rigid motion from qpos0 to qpos1, camera frame: link -> (4, 4)."""
        before = {b: self.body_pose(qpos0, b) for b in self.parts}
        return {
            self.model.body(b).name: self.to_camera(self.body_pose(qpos1, b) @ np.linalg.inv(before[b]))
            for b in self.parts
        }

    # -- actions ------------------------------------------------------------------------------------------
    def contact(self, position_c: np.ndarray, frame: Frame | None = None) -> Contact:
        """The surface point on the camera ray of ``position_c`` (camera frame) in ``frame`` (default: current)."""
        from mjx_iad.observe.depth import backproject, estimate_normals

        frame = self.frame if frame is None else frame
        cam, h, w = self.camera, self.cfg.height, self.cfg.width
        z = max(float(position_c[2]), 1e-6)
        col = int(np.floor(cam.focal * position_c[0] / z + w / 2))
        row = int(np.floor(cam.focal * position_c[1] / z + h / 2))
        valid = np.isfinite(frame.depth) & (frame.body >= 0)
        r = self.cfg.search_radius
        r0, r1, c0, c1 = max(row - r, 0), min(row + r + 1, h), max(col - r, 0), min(col + r + 1, w)
        void = Contact(None, np.full(3, np.nan), np.full(3, np.nan), -1, -1)
        if r0 >= r1 or c0 >= c1:
            return void
        rows, cols = np.nonzero(valid[r0:r1, c0:c1])
        if len(rows) == 0:
            return void
        k = np.argmin((rows + r0 - row) ** 2 + (cols + c0 - col) ** 2)
        row, col = int(rows[k] + r0), int(cols[k] + c0)
        points = backproject(frame.depth, cam)  # (H, W, 3)
        p_c = points[row, col]
        nw = self.cfg.normal_window
        win = (slice(max(row - nw, 0), row + nw + 1), slice(max(col - nw, 0), col + nw + 1))
        near = points[win][valid[win]]
        n_c = estimate_normals(near, p_c[None], cam)[0]
        shown = int(frame.body[row, col])
        return Contact(
            (row, col), p_c @ self.r_wc.T + self.eye, n_c @ self.r_wc.T, int(self.part_of_body[shown]), shown
        )

    def act(
        self, position_c: np.ndarray, direction_c: np.ndarray, keep_frames: bool = True
    ) -> ExecutedAction:
        """Execute the camera-frame action (p, u) from the current state; advance the state and the frame."""
        from mjx_iad.evaluation import action_outcome

        u_w = direction_c @ self.r_wc.T
        u_w = u_w / np.linalg.norm(u_w)
        contact = self.contact(position_c)
        q0 = self.qpos.copy()
        before = self.frame
        detached, peak, disp, success, end, link = False, 0.0, 0.0, False, False, None
        q1, trace = q0, None
        if contact.body >= 0:
            out = self.sim.act(q0, contact.body, contact.position, contact.normal, u_w)
            q1, trace = out.qpos.copy(), out.qpos_trace
            detached, peak = bool(out.detached), float(out.peak_force)
            link = self.model.body(contact.body).name
            disp, success, end = action_outcome(
                self.sim,
                contact.body,
                self.primary_joint(contact.body),
                q0,
                q1,
                contact.position,
                self.outcome_cfg,
            )
        frames, frame_qpos = [before], [q0]
        k = self.cfg.frames_per_action
        if keep_frames and k > 1 and trace is not None:
            for i in np.round(np.linspace(0, len(trace) - 1, k + 1)[1:-1]).astype(int):
                self.qpos = trace[i].copy()
                frames.append(self.render())
                frame_qpos.append(self.qpos)
        self.qpos = q1
        self.frame = self.render()
        frames.append(self.frame)
        frame_qpos.append(q1.copy())
        self.qpos_history.append(q1.copy())
        self.rgb_history.append(self.frame.rgb)
        return ExecutedAction(
            np.asarray(position_c, np.float64).copy(),
            u_w,
            contact,
            link,
            q0,
            q1,
            detached,
            peak,
            disp,
            success,
            end,
            self.part_motions(q0, q1),
            before if keep_frames else None,
            self.frame if keep_frames else None,
            frames if keep_frames else [],
            frame_qpos if keep_frames else [],
        )

    def primary_joint(self, body: int) -> int:
        """The joint of ``body`` with the largest span (an unlimited hinge spans 2 pi), as the engine's."""
        m = self.model
        joints = range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
        return max(
            joints, key=lambda j: (m.jnt_range[j, 1] - m.jnt_range[j, 0]) if m.jnt_limited[j] else 2 * np.pi
        )

    def joint_value(self, body: int, qpos: np.ndarray | None = None) -> float:
        j = self.primary_joint(body)
        return float((self.qpos if qpos is None else qpos)[self.model.jnt_qposadr[j]])

    def match_joints(self, other: Scene) -> list[str]:
        """Move to ``other``'s joint values (the same object up to an anomaly, e.g. its normal twin).

        Joints are matched by name. A joint of another type here (an anomaly swapped a hinge for a
        slide) keeps its value, since the other's value means something else; a limited joint is
        clamped to this model's range (an over-travelled part stops at the normal limit). The frame is
        re-rendered; velocities are zero, as between any two actions. Returns the names of the joints
        kept or clamped.
        """
        m, o = self.model, other.model
        qpos, off = self.qpos.copy(), []
        for j in range(m.njnt):
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)):
                continue
            name = m.jnt(j).name
            k = mujoco.mj_name2id(o, mujoco.mjtObj.mjOBJ_JOINT, name)
            if k < 0 or int(o.jnt_type[k]) != int(m.jnt_type[j]):
                off.append(name)
                continue
            value = float(other.qpos[o.jnt_qposadr[k]])
            if m.jnt_limited[j]:
                lo, hi = m.jnt_range[j]
                if not lo <= value <= hi:
                    off.append(name)
                value = min(max(value, lo), hi)
            qpos[m.jnt_qposadr[j]] = value
        self.qpos = qpos
        self.frame = self.render()
        return off

    def joint_range(self, body: int) -> tuple[np.ndarray, bool]:
        j = self.primary_joint(body)
        return self.model.jnt_range[j].copy(), bool(self.model.jnt_limited[j])

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def project_points(points_c: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) continuous pixel coordinates (u right, v down)."""
    z = np.maximum(points_c[..., 2], 1e-6)
    return np.stack(
        [
            camera.focal * points_c[..., 0] / z + camera.width / 2,
            camera.focal * points_c[..., 1] / z + camera.height / 2,
        ],
        axis=-1,
    )


def shown_at(points_c: np.ndarray, frame: Frame, camera: CameraConfig, tolerance: float) -> np.ndarray:
    """(N,) bool: the frame shows each camera-frame point (N, 3) where it is.

    True where the point projects inside the image onto an object pixel (``frame.body >= 0``) whose
    depth (camera z, metres) is within ``tolerance`` of the point's z. A point hidden behind another
    surface, or where the object no longer is, is not shown. One visibility test for the tracked
    region's border (:func:`region_mask`) and the mask correction (``evaluation.left_behind``).
    """
    h, w = frame.depth.shape
    cell = np.floor(project_points(points_c, camera)).astype(np.int64)  # (N, 2)
    inside = (cell[:, 0] >= 0) & (cell[:, 0] < w) & (cell[:, 1] >= 0) & (cell[:, 1] < h)
    r, c = np.clip(cell[:, 1], 0, h - 1), np.clip(cell[:, 0], 0, w - 1)
    return inside & (frame.body[r, c] >= 0) & (np.abs(frame.depth[r, c] - points_c[:, 2]) < tolerance)


def _splat(uv: np.ndarray, cell: np.ndarray, h: int, w: int, dilate: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels within ``dilate`` of the points at ``uv`` (N, 2; ``cell`` their floored pixels): (H, W)
    bool, and (H, W) the squared distance from each pixel centre to its nearest such point (inf)."""
    covered, nearest = np.zeros((h, w), bool), np.full((h, w), np.inf)
    for dy in range(-dilate, dilate + 1):
        for dx in range(-dilate, dilate + 1):
            r, c = cell[:, 1] + dy, cell[:, 0] + dx
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            r, c = r[ok], c[ok]
            covered[r, c] = True
            np.minimum.at(nearest, (r, c), (c + 0.5 - uv[ok, 0]) ** 2 + (r + 0.5 - uv[ok, 1]) ** 2)
    return covered, nearest


def region_mask(
    points_c: np.ndarray,
    frame: Frame,
    camera: CameraConfig,
    dilate: int = 1,
    others_c: np.ndarray | None = None,
    tolerance: float = 0.03,
) -> np.ndarray:
    """(H, W) bool: object pixels of ``frame`` within ``dilate`` pixels of the projected points (N, 3).

    ``others_c`` (M, 3): points of the same cloud that are NOT the region's (camera frame, where the
    frame shows them). A pixel of the dilated border then stays only if no visible other point projects
    nearer to its centre than the region's nearest: the border is split between the region and its
    neighbours instead of spilling onto them (a drawer front a few pixels tall, flush with its frame,
    was 40% frame and neighbour drawer after a 1-pixel dilation). An other point is visible where the
    frame shows it (:func:`shown_at`, within ``tolerance`` metres); a hidden one (the static
    points behind a drawer pulled out over them) claims nothing. The pixels the region's own points
    fall on are always kept.
    """
    h, w = camera.height, camera.width
    uv = project_points(points_c, camera)  # (N, 2) continuous pixel coordinates
    cell = np.floor(uv).astype(np.int64)
    mask, best = _splat(uv, cell, h, w, dilate)  # best: squared distance to the nearest region point
    if others_c is not None and len(others_c):
        own = np.zeros((h, w), bool)
        inside = (cell[:, 0] >= 0) & (cell[:, 0] < w) & (cell[:, 1] >= 0) & (cell[:, 1] < h)
        own[cell[inside, 1], cell[inside, 0]] = True
        ouv = project_points(others_c, camera)  # (M, 2)
        visible = shown_at(others_c, frame, camera, tolerance)  # (M,)
        _, other = _splat(ouv[visible], np.floor(ouv[visible]).astype(np.int64), h, w, dilate)
        mask &= own | (best <= other)
    return mask & np.isfinite(frame.depth) & (frame.body >= 0)
