"""The motion prior's validation metrics on engine clouds vs rendered RGB-D clouds of the same states (CPU).

    python bench/cloud_gap.py                                  # the shipped prior on its validation batch
    python bench/cloud_gap.py --checkpoint runs/gpu/motion_prior --resolution 240x320
    python bench/cloud_gap.py --objects 10 --states 32 --actions 4 --json gap.json

Training and validation clouds come from the MJX engine (surface samples seen through a z-buffer,
material colours, the meshes' face normals); the AD loop feeds the prior a cloud back-projected from
MuJoCo's rendered depth, with lit RGB and normals estimated from the depth (:mod:`mjx_iad.observe.depth`).
This measures what that costs on the validation metrics (issue 10, item 2; issue 9, Deliver 2).

1. The validation batch exactly as ``train.py`` makes it from the prior's own configuration (card):
   normal procedural objects of the 10 test categories, the prior's engine (camera, N), the same
   seeds, so the first ``engine`` row reproduces the card's validation.
2. For every state, a second cloud of the same object in the same joint state from the same camera
   pose: the object's converted MJCF in C MuJoCo, the engine's ``part_states`` (M, S) written into
   ``qpos`` (library part j is the j-th body with joints in MuJoCo body order; its joints fill the
   template slots in chain order: :func:`part_qpos_addresses`), rendered double-sided (headless EGL)
   with the prior's camera intrinsics (vertical field of view) at each ``--resolution`` (default: the
   AD loop's 240x320 frames, :class:`mjx_iad.execution.ExecutionConfig`, and the engine's own z-buffer
   size), the engine's camera pose (R_wc, eye) and look-at centre; N = the prior's points.
3. Labels transfer. The motion T (camera frame) and the end state are the same rigid motion of the
   same part: unchanged. Each action's p moves to the nearest rendered cloud point p' of its label
   class (bodies of the acted part's subtree; the static bodies for a static-point action), which
   becomes ``cloud_index``; the loss recomputes the local translation for the moved p (Eq. 3). The mask
   is true on rendered points whose body (segmentation) moves with the acted part (the library's
   ``part_subtree`` / ``static_body`` tables, as the engine labels its own clouds). An action is dropped
   where p is not seen in the render (no rendered pixel of its class within ``visible_pixels`` pixel
   footprints z / focal plus ``visible_tolerance`` of p), where its class has no point among the N
   rendered points, or where it has none among the engine's N (an empty engine mask: validation scores
   it IoU 1 when nothing is predicted), so that the paired rows score the same actions.
4. Labels at p': p' lies a few cm from p (the N rendered points are sparser around p than the engine's
   pool points, of which p is one), and a pull at p' is not always the pull at p. So every kept part
   action is also pulled again by the engine at p' (rendered normal, same u, same state;
   :func:`resimulate`); the rendered rows use those labels, one row keeps the transferred ones, and a
   table says how much they differ (a self-check pulls again at the engine's own p and normal).
5. The same jitted metric code as validation (:func:`mjx_iad.training.make_eval_step`) on: the engine
   batch (all valid actions: the card's validation; then the paired actions), the rendered batch, and
   ablations that split the gap: the render's points with the mesh's features (the normal of the
   nearest surface sample of the posed mesh, then also its material colour); an engine-style cloud
   (the library's surface pool posed in the state, drawn by projected area with the engine's features)
   among the samples the render shows; the same among the samples that the render AND the engine's
   z-buffer show. A table compares the two visibility tests on the posed pool (shares of projected
   area that only one of them shows).

Frames: world Z up, metres; camera OpenCV (x right, y down, z forward) of the ENGINE's camera of each
state (the rendered frame's own pose is checked against it and its points are mapped into it).
Prints the metrics table and the label-transfer checks (markdown); ``--append`` adds them to
bench/RESULTS.md, ``--json`` writes every number.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mjx_iad.observe.camera import CameraConfig  # noqa: E402
from mjx_iad.observe.depth import backproject, cloud_from_rgbd  # noqa: E402
from mjx_iad.observe.pointcloud import PointCloud  # noqa: E402
from mjx_iad.observe.render import Frame, RgbdRenderer  # noqa: E402
from mjx_iad.observe.surface import sample_surface  # noqa: E402
from mjx_iad.sim.template import JOINT_KIND, TemplateConfig, map_chain  # noqa: E402

DEFAULT_CHECKPOINT = ROOT / "assets" / "checkpoints" / "motion_prior"
MISS_PIXELS = 3.0  # an engine cloud point farther than this many footprints from every rendered pixel: a miss


@dataclass(frozen=True)
class TransferConfig:
    """When an action's p counts as seen in the render, and the ablations' mesh sampling."""

    visible_pixels: float = (
        1.5  # pixel footprints (z / focal, metres) around p searched for a pixel of p's class
    )
    visible_tolerance: float = 0.01  # metres added: the engine's own visibility tolerance (PointCloudConfig)
    mesh_points: int = 16384  # surface samples of the posed mesh for the feature ablations

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TransferConfig:
        return cls(**d)


# ---------------------------------------------------------------------------------------------
# A library state in C MuJoCo, rendered from the engine's camera
# ---------------------------------------------------------------------------------------------


def part_qpos_addresses(
    model: mujoco.MjModel, tcfg: TemplateConfig = TemplateConfig()
) -> list[list[tuple[int, int]]]:
    """For every library part (in library order), its joints as (qpos address, template slot) pairs.

    :func:`mjx_iad.sim.library.build_library` makes part j of an object from the j-th body with joints
    in MuJoCo body order and maps that body's joint chain onto the template slots in order
    (:func:`mjx_iad.sim.template.map_chain`), so ``part_states[j, slot]`` is that joint's value
    (radians for hinges, metres for slides).
    """
    out = []
    for body in range(1, model.nbody):
        count = int(model.body_jntnum[body])
        if count == 0:
            continue
        first = int(model.body_jntadr[body])
        joints = list(range(first, first + count))
        slots = map_chain([JOINT_KIND[int(model.jnt_type[j])] for j in joints], tcfg.slots)
        out.append([(int(model.jnt_qposadr[j]), int(s)) for j, s in zip(joints, slots, strict=True)])
    return out


def rest_qpos(model: mujoco.MjModel) -> np.ndarray:
    """(nq,) the ``rest`` keyframe the library is built at (MuJoCo's qpos0 without one)."""
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "rest")
    return model.key_qpos[key].copy() if key >= 0 else model.qpos0.copy()


def state_qpos(
    model: mujoco.MjModel, part_states: np.ndarray, tcfg: TemplateConfig = TemplateConfig()
) -> np.ndarray:
    """(nq,) joint values of a library state given by ``part_states`` (M, S) slot values (padding ignored)."""
    qpos = rest_qpos(model)
    for j, joints in enumerate(part_qpos_addresses(model, tcfg)):
        for adr, slot in joints:
            qpos[adr] = part_states[j, slot]
    return qpos


def view_angles(center: np.ndarray, eye: np.ndarray) -> tuple[float, float, float]:
    """(azimuth deg, altitude deg, distance m) of ``eye`` around ``center`` (world frame): the inverse
    of :func:`mjx_iad.observe.camera.eye_position`."""
    offset = np.asarray(eye, np.float64) - np.asarray(center, np.float64)
    distance = float(np.linalg.norm(offset))
    azimuth = float(np.degrees(np.arctan2(offset[1], offset[0])))
    return azimuth, float(np.degrees(np.arcsin(offset[2] / distance))), distance


@dataclass
class RenderedView:
    """One rendered RGB-D frame of a state, its pixels mapped into the engine's camera frame."""

    frame: Frame
    camera: CameraConfig  # the intrinsics it was rendered with
    rotation: np.ndarray  # (3, 3) rendered camera frame -> engine camera frame (p_e = rotation p_f + shift)
    shift: np.ndarray  # (3,) metres
    xyz_image: np.ndarray  # (H, W, 3) back-projected pixels, engine camera frame (inf: background)
    valid: np.ndarray  # (H, W) bool: object pixels (finite depth, a body in the segmentation)
    points: np.ndarray  # (Q, 3) the object pixels' points, engine camera frame
    body: np.ndarray  # (Q,) int32 their body index within the object (MuJoCo id - 1)

    @property
    def rotation_error_deg(self) -> float:
        """Angle between the rendered camera's axes and the engine's R_wc (float rounding only)."""
        return float(np.degrees(np.arccos(np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0))))

    @property
    def eye_error_m(self) -> float:
        return float(np.linalg.norm(self.shift))


class StateRenderer:
    """One converted object in C MuJoCo with MuJoCo's renderer: RGB-D of library states.

    ``camera`` gives the intrinsics (vertical field of view, image size); each call gives the pose, the
    engine's (R_wc, eye) and look-at centre. Reuse one per object and resolution (GL contexts are
    costly); close() it.
    """

    def __init__(self, model_xml: str | Path, camera: CameraConfig, tcfg: TemplateConfig = TemplateConfig()):
        self.model = mujoco.MjModel.from_xml_path(str(model_xml))
        # The offscreen buffer must hold the image (MuJoCo's default is 640 x 480).
        vis = self.model.vis.global_
        vis.offwidth, vis.offheight = (
            max(int(vis.offwidth), camera.width),
            max(int(vis.offheight), camera.height),
        )
        self.data = mujoco.MjData(self.model)
        self.camera, self.tcfg = camera, tcfg
        self.renderer = RgbdRenderer(self.model, camera)

    def pose(self, part_states: np.ndarray) -> np.ndarray:
        """Set the model to the library state ``part_states`` (M, S); returns its qpos (nq,)."""
        self.data.qpos[:] = state_qpos(self.model, part_states, self.tcfg)
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.qpos.copy()

    def render(
        self, part_states: np.ndarray, center: np.ndarray, r_wc: np.ndarray, eye: np.ndarray
    ) -> RenderedView:
        """The frame of the state from the engine camera (R_wc (3, 3), eye (3,)) looking at ``center``."""
        self.pose(part_states)
        azimuth, altitude, distance = view_angles(center, eye)
        frame = self.renderer.render(self.data, np.asarray(center, np.float64), azimuth, altitude, distance)
        r_wc = np.asarray(r_wc, np.float64)
        rotation = r_wc.T @ frame.r_wc
        shift = r_wc.T @ (frame.eye - np.asarray(eye, np.float64))
        with np.errstate(invalid="ignore"):  # inf depth * 0 at the image centre column
            xyz_image = backproject(frame.depth, self.camera) @ rotation.T + shift  # (H, W, 3)
        valid = np.isfinite(frame.depth) & (frame.body >= 0)
        return RenderedView(
            frame,
            self.camera,
            rotation,
            shift,
            xyz_image,
            valid,
            xyz_image[valid],
            (frame.body[valid] - 1).astype(np.int32),
        )

    def surface(self, part_states: np.ndarray, r_wc: np.ndarray, eye: np.ndarray, count: int, seed: int = 0):
        """Mesh surface samples of the state, the engine's kind of features, engine camera frame:
        points (P, 3) metres, unit normals facing the camera (P, 3), material colours in [0, 1] (P, 3),
        body index within the object (P,) (MuJoCo id - 1)."""
        self.pose(part_states)
        surf = sample_surface(self.model, self.data, count, seed=seed)
        r_wc = np.asarray(r_wc, np.float64)
        points = (surf.points - np.asarray(eye, np.float64)) @ r_wc
        normals = surf.normals @ r_wc
        normals = np.where((np.sum(normals * points, axis=-1) > 0)[:, None], -normals, normals)
        return points, normals, surf.rgb, (surf.body - 1).astype(np.int32)

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def rendered_cloud(view: RenderedView, num_points: int, seed: int = 0) -> PointCloud:
    """The AD loop's input cloud of a view (:func:`mjx_iad.observe.depth.cloud_from_rgbd`: N object
    pixels, lit RGB, normals from the depth), in the engine's camera frame (numpy arrays)."""
    cloud = cloud_from_rgbd(view.frame, view.camera, num_points, seed)
    return PointCloud(
        view.xyz_image.reshape(-1, 3)[cloud.index].astype(np.float32),  # (N, 3) the same pixels
        cloud.rgb,
        (cloud.normal @ view.rotation.T).astype(np.float32),
        cloud.body,
        cloud.index,
        cloud.num_visible,
    )


# ---------------------------------------------------------------------------------------------
# Label transfer
# ---------------------------------------------------------------------------------------------


@dataclass
class Transfer:
    """K actions of a state moved onto its rendered cloud (engine camera frame, metres)."""

    position: np.ndarray  # (K, 3) the rendered point p moved to (the engine's p where dropped)
    normal: np.ndarray  # (K, 3) that point's normal (the engine's where dropped)
    cloud_index: np.ndarray  # (K,) int32 index of that point in the rendered cloud, 0 where dropped
    mask: np.ndarray  # (K, N) bool: rendered points whose body moves with the acted part
    seen: np.ndarray  # (K,) bool: a rendered pixel of p's class lies within the visibility radius
    kept: np.ndarray  # (K,) bool: valid in the engine, seen, and its class among the N points
    distance: np.ndarray  # (K,) metres from the engine's p to its rendered point (nan where dropped)
    nearest_other: np.ndarray  # (K,) bool: the nearest rendered point of any class is of another class


def label_bodies(part: int, subtree: np.ndarray, static_body: np.ndarray) -> np.ndarray:
    """(Bn,) bool bodies moving with an action's p: the acted part's subtree (``subtree`` (M, Bn)),
    or the static bodies for a static-point action (``part`` -1), as the engine's mask."""
    return np.asarray(static_body if part < 0 else subtree[part], bool)


def _of_class(bodies: np.ndarray, body: np.ndarray) -> np.ndarray:
    """(Q,) bool: points whose body index (-1: the world) is among ``bodies`` (Bn,) bool."""
    ok = (body >= 0) & (body < len(bodies))
    return ok & bodies[np.clip(body, 0, len(bodies) - 1)]


def transfer_actions(
    cloud: PointCloud,
    view: RenderedView,
    position: np.ndarray,
    part: np.ndarray,
    valid: np.ndarray,
    subtree: np.ndarray,
    static_body: np.ndarray,
    cfg: TransferConfig = TransferConfig(),
) -> Transfer:
    """Move K engine actions (p (K, 3) engine camera frame, ``part`` (K,) -1 static, ``valid`` (K,))
    of one state onto its rendered ``cloud`` (N points, engine camera frame); ``subtree`` (M, Bn) and
    ``static_body`` (Bn,) are the object's library rows."""
    k, n = len(position), len(cloud.xyz)
    out = Transfer(
        np.asarray(position, np.float32).copy(),
        np.zeros((k, 3), np.float32),
        np.zeros(k, np.int32),
        np.zeros((k, n), bool),
        np.zeros(k, bool),
        np.zeros(k, bool),
        np.full(k, np.nan),
        np.zeros(k, bool),
    )
    xyz = np.asarray(cloud.xyz, np.float64)
    for a in range(k):
        if not valid[a]:
            continue
        p = np.asarray(position[a], np.float64)
        bodies = label_bodies(int(part[a]), subtree, static_body)
        mask = _of_class(bodies, np.asarray(cloud.body))
        out.mask[a] = mask
        radius = cfg.visible_pixels * p[2] / view.camera.focal + cfg.visible_tolerance
        pixels = view.points[_of_class(bodies, view.body)]
        out.seen[a] = len(pixels) > 0 and np.min(np.linalg.norm(pixels - p, axis=-1)) <= radius
        dist = np.linalg.norm(xyz - p, axis=-1)  # (N,)
        out.nearest_other[a] = not mask[int(np.argmin(dist))]
        if not (out.seen[a] and mask.any()):
            continue
        i = int(np.argmin(np.where(mask, dist, np.inf)))
        out.cloud_index[a], out.position[a], out.normal[a] = i, cloud.xyz[i], cloud.normal[i]
        out.distance[a], out.kept[a] = dist[i], True
    return out


# ---------------------------------------------------------------------------------------------
# Batches
# ---------------------------------------------------------------------------------------------


def _stack_clouds(clouds: list[PointCloud]) -> PointCloud:
    return PointCloud(
        *(np.stack([getattr(c, f.name) for c in clouds]) for f in dataclasses.fields(PointCloud))
    )


def render_visible(view: RenderedView, points: np.ndarray, tolerance: float = 0.01) -> np.ndarray:
    """(P,) bool: surface samples (engine camera frame, metres) that the rendered depth shows, i.e. no
    deeper than ``tolerance`` behind it at their pixel (a z-buffer test against the render)."""
    cam = view.camera
    local = (np.asarray(points, np.float64) - view.shift) @ view.rotation  # rendered camera frame
    z = local[:, 2]
    safe = np.where(z > 1e-6, z, 1.0)
    col = np.floor(cam.focal * local[:, 0] / safe + cam.width / 2).astype(np.int64)
    row = np.floor(cam.focal * local[:, 1] / safe + cam.height / 2).astype(np.int64)
    inside = (z > 1e-6) & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
    depth = view.frame.depth[np.clip(row, 0, cam.height - 1), np.clip(col, 0, cam.width - 1)]
    return inside & (z <= np.where(inside, depth, 0.0) + tolerance)


def projected_area(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(P,) the engine's sampling weight of surface samples: projected area max(|cos|, 0.05) / z^2."""
    cos = np.abs(np.sum(normals * points, axis=-1)) / np.linalg.norm(points, axis=-1)
    return np.maximum(cos, 0.05) / np.maximum(points[:, 2], 1e-3) ** 2


def sample_cloud(
    points, normals, rgb, body, allowed: np.ndarray, num_points: int, seed: int = 0
) -> PointCloud:
    """An engine-style cloud: N of the ``allowed`` (P,) surface samples (engine camera frame, normals
    facing the camera, material colours, body index), drawn with probability proportional to their
    projected area by systematic resampling, as :func:`mjx_iad.observe.pointcloud.observe` draws
    (no sample allowed: N copies of sample 0, whose actions the transfer then drops)."""
    weight = np.where(allowed, projected_area(points, normals), 0.0)
    cumulative = np.cumsum(weight)
    draw = (np.random.default_rng(seed).uniform() + np.arange(num_points)) * (cumulative[-1] / num_points)
    idx = np.minimum(np.searchsorted(cumulative, draw, side="right"), len(weight) - 1)
    return PointCloud(
        np.asarray(points[idx], np.float32),
        np.asarray(rgb[idx], np.float32),
        np.asarray(normals[idx], np.float32),
        np.asarray(body[idx], np.int32),
        idx.astype(np.int32),
        np.asarray(allowed.sum(), np.int32),
    )


def engine_visibility(camera: CameraConfig, cloud_cfg):
    """``visible(points (P, 3), normals (P, 3)) -> (P,) bool``: the engine's z-buffer visibility test
    (:func:`mjx_iad.observe.pointcloud.visibility`, its camera and cloud configuration; engine camera
    frame, normals facing the camera), jitted once per pool size."""
    import jax
    import jax.numpy as jnp

    from mjx_iad.observe.pointcloud import visibility

    test = jax.jit(lambda p, n: visibility(p, n, camera, cloud_cfg))
    return lambda p, n: np.asarray(test(jnp.asarray(p, jnp.float32), jnp.asarray(n, jnp.float32)))


def _transfer_state(batch, b: int, lib, obj: int, cloud: PointCloud, view: RenderedView, cfg) -> Transfer:
    """:func:`transfer_actions` of state ``b`` (object ``obj``) of a host engine batch onto ``cloud``."""
    return transfer_actions(
        cloud,
        view,
        batch.position[b],
        batch.part[b],
        batch.valid[b],
        lib.part_subtree[obj],
        lib.static_body[obj],
        cfg,
    )


def _with_cloud(batch, clouds: list[PointCloud], transfers: list[Transfer]):
    """``batch`` on other clouds: p moved as ``transfers`` say, the engine's motion labels kept (the
    local translation recomputed for the moved p, Eq. 3), valid = engine valid & kept & the engine's
    mask not empty."""
    position = np.stack([t.position for t in transfers])  # (B, K, 3)
    rotation = np.asarray(batch.motion)[..., :3, :3]
    t_local = np.asarray(batch.motion)[..., :3, 3] - np.einsum(
        "bkij,bkj->bki", np.eye(3) - rotation, position
    )
    return batch.replace(
        cloud=_stack_clouds(clouds),
        position=position,
        normal=np.stack([t.normal for t in transfers]),
        cloud_index=np.stack([t.cloud_index for t in transfers]),
        mask=np.stack([t.mask for t in transfers]),
        local_translation=t_local.astype(np.float32),
        # Paired actions only: also drop those whose part has no point among the engine's own N (an
        # empty engine mask, which validation scores IoU 1 when nothing is predicted either).
        valid=np.stack([t.kept for t in transfers])
        & np.asarray(batch.valid)
        & np.asarray(batch.mask).any(axis=-1),
    )


def render_batch(
    batch,
    lib,
    paths: list[str],
    camera: CameraConfig,
    num_points: int,
    cfg: TransferConfig = TransferConfig(),
    seed: int = 0,
    ablations: bool = True,
    log=None,
    pool_points: int = 4096,
    pool_seed: int = 0,
    visible=None,
) -> tuple[dict, dict]:
    """Rendered versions of an engine batch and the label-transfer checks.

    ``batch``: a host (numpy) :class:`mjx_iad.sim.interaction.Interaction` (B states x K actions) of
    library ``lib`` (host arrays, built with ``pool_points`` surface samples and ``pool_seed``) whose
    objects' converted folders are ``paths``. Returns ``({"render": Interaction, ...}, checks)``.
    With ``ablations`` also: ``"mesh normals"``, ``"mesh normals + colours"`` (the render's points with
    the nearest mesh sample's features); ``"mesh samples"`` (:func:`sample_cloud` of the library's pool
    posed in the state, among the samples the render shows: the engine's kind of cloud with the
    render's visibility); with ``visible`` (:func:`engine_visibility`) ``"mesh samples, engine
    visibility too"`` (among those the engine's z-buffer shows as well) and the checks of which
    surface only one of the two shows. Each cloud has its own label transfer. All share shapes with
    ``batch`` (same N) and keep its motion, end-state and direction labels; ``valid`` is the engine's
    valid & kept. ``checks`` holds per-state (B,) and per-action (B, K) arrays of the render's transfer.
    """
    b_count = batch.position.shape[0]
    objects = np.asarray(batch.object)
    clouds, transfers = [None] * b_count, [None] * b_count
    names = ("mesh samples",) + (("mesh samples, engine visibility too",) if visible is not None else ())
    ablation_clouds = {name: [None] * b_count for name in names}
    ablation_transfers = {name: [None] * b_count for name in names}
    mesh_normal, mesh_rgb = [None] * b_count, [None] * b_count
    checks = {
        key: np.zeros(b_count)
        for key in (
            "rotation_error_deg",
            "eye_error_m",
            "object_pixels",
            "engine_miss",
            "engine_to_render_m",
            "render_only_area",
            "engine_only_area",
            "engine_to_pool_m",
        )
    }
    for obj in np.unique(objects):
        states = np.flatnonzero(objects == obj)
        with StateRenderer(Path(paths[obj]) / "model.xml", camera) as renderer:
            for b in states:
                r_wc, eye = batch.camera_rotation[b], batch.camera_position[b]
                view = renderer.render(batch.part_states[b], lib.center[obj], r_wc, eye)

                clouds[b] = rendered_cloud(view, num_points, seed=seed * 100003 + int(b))
                transfers[b] = _transfer_state(batch, b, lib, obj, clouds[b], view, cfg)
                # Does the render show what the engine's cloud shows? (pose, joint state and holes)
                engine_xyz = np.asarray(batch.cloud.xyz[b], np.float64)
                dist, _ = cKDTree(view.points).query(engine_xyz)
                checks["rotation_error_deg"][b] = view.rotation_error_deg
                checks["eye_error_m"][b] = view.eye_error_m
                checks["object_pixels"][b] = len(view.points)
                checks["engine_miss"][b] = np.mean(dist > MISS_PIXELS * engine_xyz[:, 2] / camera.focal)
                checks["engine_to_render_m"][b] = np.median(dist)
                if ablations:
                    seed_b = seed * 100003 + int(b)
                    pts, nrm, rgb, _ = renderer.surface(
                        batch.part_states[b], r_wc, eye, cfg.mesh_points, seed
                    )
                    _, near = cKDTree(pts).query(np.asarray(clouds[b].xyz, np.float64))
                    mesh_normal[b], mesh_rgb[b] = nrm[near].astype(np.float32), rgb[near].astype(np.float32)
                    # The library's surface pool posed in the state (same count and seed: the same
                    # samples), seen through the render's depth and through the engine's z-buffer.
                    pool = renderer.surface(batch.part_states[b], r_wc, eye, pool_points, pool_seed)
                    seen = render_visible(view, pool[0], cfg.visible_tolerance)
                    ablation_clouds["mesh samples"][b] = sample_cloud(*pool, seen, num_points, seed_b)
                    if visible is not None:
                        engine_seen = visible(pool[0], pool[1])
                        area = projected_area(pool[0], pool[1])
                        checks["render_only_area"][b] = area[seen & ~engine_seen].sum() / max(
                            area[seen].sum(), 1e-12
                        )
                        checks["engine_only_area"][b] = area[engine_seen & ~seen].sum() / max(
                            area[engine_seen].sum(), 1e-12
                        )
                        dist, _ = (
                            cKDTree(pool[0][engine_seen]).query(engine_xyz)
                            if engine_seen.any()
                            else (np.inf, 0)
                        )
                        checks["engine_to_pool_m"][b] = np.max(dist)
                        ablation_clouds["mesh samples, engine visibility too"][b] = sample_cloud(
                            *pool, seen & engine_seen, num_points, seed_b
                        )
                    for name, cloud in ablation_clouds.items():
                        if cloud[b] is not None:
                            ablation_transfers[name][b] = _transfer_state(
                                batch, b, lib, obj, cloud[b], view, cfg
                            )
        if log is not None:
            log(f"  rendered {len(states)} states of object {obj} ({Path(paths[obj]).name})")
    rendered = _with_cloud(batch, clouds, transfers)
    out = {"render": rendered}
    if ablations:
        normals = np.stack(mesh_normal)
        out["mesh normals"] = rendered.replace(cloud=rendered.cloud.replace(normal=normals))
        out["mesh normals + colours"] = rendered.replace(
            cloud=rendered.cloud.replace(normal=normals, rgb=np.stack(mesh_rgb))
        )
        for name in names:
            out[name] = _with_cloud(batch, ablation_clouds[name], ablation_transfers[name])
    for key in ("seen", "distance", "nearest_other"):
        checks[key] = np.stack([getattr(t, key) for t in transfers])
    checks["kept"] = np.asarray(rendered.valid)
    checks["mask_fraction"] = np.asarray(rendered.mask).mean(axis=-1)  # (B, K)
    return out, checks


@functools.cache
def _world_motion(kinds: tuple[int, ...]):
    """Jitted ``(lib, obj (A,), part (A,), q0 (A, S), q1 (A, S)) -> (A, 4, 4)`` world-frame rigid motions
    of library parts from slot values q0 to q1 (:func:`mjx_iad.sim.kinematics.chain_pose`), one
    compile per template."""
    import jax

    from mjx_iad import geometry
    from mjx_iad.sim.kinematics import chain_pose

    def one(lib, o, j, qa, qb):
        params = lib.parts[o, j]

        def pose(q):
            return chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q, kinds)

        return pose(qb).transform() @ geometry.inverse_transform(pose(qa).transform())

    return jax.jit(jax.vmap(one, in_axes=(None, 0, 0, 0, 0)))


def resimulate(engine, lib, batch, rendered) -> tuple:
    """The rendered batch relabelled by simulating every kept part action again at its moved p.

    The transferred labels assume that pulling at the rendered point p' gives the motion the engine
    simulated at p (the same part, a few cm away). Here the engine (the same MJX rollout, suction and
    outcome thresholds) pulls the part again from the same state at p' with the rendered normal there
    and the same u; the motion (camera frame), its local form at p', success and end state are
    recomputed as :meth:`Engine.label` does. Static-point and dropped actions keep their labels.
    ``lib`` is the device library of ``batch``. Returns (relabelled batch, checks: per-action (B, K)
    arrays ``transform_se`` (squared error of the 16 entries, old vs new motion, averaged),
    ``contact_difference_m`` (where the two motions take p'), ``end_state_flip``, ``success_flip``;
    they matter over the re-simulated actions ``moving``).
    """
    import jax.numpy as jnp

    b_count, k = np.asarray(batch.part).shape
    moving = np.asarray(rendered.valid) & (np.asarray(batch.part) >= 0)  # (B, K)
    r_wc = np.asarray(batch.camera_rotation, np.float32)  # (B, 3, 3)
    eye = np.asarray(batch.camera_position, np.float32)
    p_w = np.einsum("bij,bkj->bki", r_wc, np.asarray(rendered.position)) + eye[:, None]
    n_w = np.einsum("bij,bkj->bki", r_wc, np.asarray(rendered.normal))
    u_w = np.einsum("bij,bkj->bki", r_wc, np.asarray(batch.direction))
    obj = np.repeat(np.asarray(batch.object), k)
    part = np.maximum(np.asarray(batch.part), 0).reshape(-1)
    q0 = np.repeat(
        np.asarray(batch.q_init), k, axis=0
    )  # (B K, S): every part action acts on the state's part
    flat = lambda x: jnp.asarray(x.reshape(b_count * k, *x.shape[2:]))  # noqa: E731
    roll = engine.simulate_actions(lib, obj, part, q0, flat(p_w), flat(n_w), flat(u_w))
    _, success, end = engine.outcomes(lib, obj, part, q0, roll.q, flat(p_w))

    motion_w = np.asarray(_world_motion(engine.kinds)(lib, obj, part, q0, roll.q)).reshape(b_count, k, 4, 4)
    c2w = np.tile(np.eye(4, dtype=np.float32), (b_count, 1, 1))
    c2w[:, :3, :3], c2w[:, :3, 3] = r_wc, eye
    motion_c = np.einsum("bij,bkjl,blm->bkim", np.linalg.inv(c2w), motion_w, c2w)  # (B, K, 4, 4)
    old = np.asarray(rendered.motion)
    motion = np.where(moving[..., None, None], motion_c, old).astype(np.float32)
    rotation = motion[..., :3, :3]
    position = np.asarray(rendered.position)
    t_local = motion[..., :3, 3] - np.einsum("bkij,bkj->bki", np.eye(3) - rotation, position)
    end = np.where(moving, np.asarray(end).reshape(b_count, k), np.asarray(rendered.end_state))
    success = np.where(moving, np.asarray(success).reshape(b_count, k), np.asarray(rendered.success))
    relabelled = rendered.replace(
        motion=motion,
        local_rotation=rotation,
        local_translation=t_local.astype(np.float32),
        end_state=end,
        success=success,
    )

    def moved(t):  # (B, K, 3) p' under the motions t (B, K, 4, 4)
        return np.einsum("bkij,bkj->bki", t[..., :3, :3], position) + t[..., :3, 3]

    checks = {
        "moving": moving,
        "transform_se": np.mean((motion - old) ** 2, axis=(-2, -1)),
        "contact_difference_m": np.linalg.norm(moved(motion) - moved(old), axis=-1),
        "end_state_flip": end != np.asarray(rendered.end_state),
        "success_flip": success != np.asarray(rendered.success),
    }
    return relabelled, checks


def engine_checks(batch) -> dict:
    """The engine batch's own numbers for the same checks: p to its cloud point, mask fraction."""
    xyz = np.asarray(batch.cloud.xyz)
    point = np.take_along_axis(xyz, np.asarray(batch.cloud_index)[..., None], axis=1)  # (B, K, 3)
    return {
        "distance": np.linalg.norm(point - np.asarray(batch.position), axis=-1),
        "mask_fraction": np.asarray(batch.mask).mean(axis=-1),
        "nonempty": np.asarray(batch.mask).any(axis=-1),
    }


def evaluate(prior, train_cfg, batches: dict) -> dict[str, dict]:
    """The validation metrics (:func:`mjx_iad.training.make_eval_step`, one compile) of each batch."""
    import jax

    from mjx_iad.training import make_eval_step

    eval_step = jax.jit(make_eval_step(prior.model, train_cfg))
    out = {}
    for name, batch in batches.items():
        metrics = jax.device_get(eval_step(prior.params, jax.tree_util.tree_map(np.asarray, batch)))
        out[name] = {key: float(v) for key, v in metrics.items()}
        out[name]["actions"] = int(np.sum(batch.valid))
    return out


METRICS = ("transform_mse", "mask_iou", "end_state_accuracy", "contact_error_m")


def per_state_metrics(prior, train_cfg, batch) -> tuple[dict, np.ndarray]:
    """Each state's validation metrics (the same metric code, on one-state slices: one compile):
    ({metric: (B,) mean over the state's valid actions}, (B,) valid action counts)."""
    import jax

    from mjx_iad.training import make_eval_step

    eval_step = jax.jit(make_eval_step(prior.model, train_cfg))
    host = jax.tree_util.tree_map(np.asarray, batch)
    counts = np.asarray(batch.valid).sum(axis=1)
    out = {key: np.zeros(len(counts)) for key in METRICS}
    for b in np.flatnonzero(counts):
        metrics = jax.device_get(
            eval_step(prior.params, jax.tree_util.tree_map(lambda x, b=b: x[b : b + 1], host))
        )
        for key in METRICS:
            out[key][b] = float(metrics[key])
    return out, counts


def paired_difference(
    first: tuple[dict, np.ndarray], second: tuple[dict, np.ndarray], resamples: int = 2000, seed: int = 0
) -> dict[str, tuple[float, float, float]]:
    """second - first for each metric (means over actions, as validation), with a 95% bootstrap
    interval over states (states resampled with replacement, both batches together: the pairing)."""
    (m1, c1), (m2, c2) = first, second
    picks = np.random.default_rng(seed).integers(0, len(c1), (resamples, len(c1)))  # (R, B)

    def mean(values, counts, rows):  # action-weighted mean over the states ``rows`` (..., B')
        return np.sum(values[rows] * counts[rows], axis=-1) / np.maximum(counts[rows].sum(axis=-1), 1)

    everything = np.arange(len(c1))
    out = {}
    for key in METRICS:
        diff = mean(m2[key], c2, everything) - mean(m1[key], c1, everything)
        boot = mean(m2[key], c2, picks) - mean(m1[key], c1, picks)
        out[key] = (float(diff), float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5)))
    return out


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def _resolution(text: str) -> tuple[int, int]:
    try:
        h, w = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give HEIGHTxWIDTH, e.g. 240x320") from None
    return h, w


def _mm(x) -> str:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return f"{np.mean(x) * 1e3:.1f} / {np.percentile(x, 90) * 1e3:.1f}" if len(x) else "-"


def train_config_of(prior):
    """The :class:`mjx_iad.training.TrainConfig` the prior's card records (its validation set-up and
    loss weights), with the bundle's own network config."""
    from mjx_iad.model import LossConfig
    from mjx_iad.training import TrainConfig

    recorded = dict(prior.card.get("train_config") or {})
    known = {f.name for f in dataclasses.fields(TrainConfig)} - {"model", "loss", "augment"}
    loss_fields = {f.name for f in dataclasses.fields(LossConfig)}
    loss = LossConfig(**{k: v for k, v in (recorded.get("loss") or {}).items() if k in loss_fields})
    kwargs = {k: v for k, v in recorded.items() if k in known}
    kwargs.update(task=prior.task, model=prior.config, loss=loss, points=prior.engine_config.cloud.num_points)
    return TrainConfig(**kwargs)


def _row_name(kind: str, resolution: str) -> str:
    return {
        "render": f"rendered {resolution}",
        "mesh normals": f"rendered {resolution}, mesh normals",
        "mesh normals + colours": f"rendered {resolution}, mesh normals + material colours",
        "mesh samples": f"engine-style cloud of the pool samples the {resolution} render shows",
        "mesh samples, engine visibility too": f"... that the {resolution} render and the engine's z-buffer both show",
    }[kind]


def main(argv: list[str] | None = None) -> int:
    from mjx_iad.execution import ExecutionConfig

    execution = ExecutionConfig()
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, default=DEFAULT_CHECKPOINT, help="motion-prior bundle")
    ap.add_argument(
        "--objects", type=int, default=None, help="test-category objects (default: the card's val_objects)"
    )
    ap.add_argument(
        "--states", type=int, default=None, help="observed states B (default: the card's val_states)"
    )
    ap.add_argument(
        "--actions", type=int, default=None, help="actions per state K (default: the card's val_actions)"
    )
    ap.add_argument(
        "--seed", type=int, default=None, help="training seed of the validation set-up (default: the card's)"
    )
    ap.add_argument(
        "--resolution",
        type=_resolution,
        nargs="+",
        default=None,
        help=f"rendered image sizes HxW (default: the AD loop's {execution.height}x{execution.width} and the "
        "prior's z-buffer size); the vertical field of view is the prior's camera's",
    )
    ap.add_argument(
        "--visible-pixels",
        type=float,
        default=TransferConfig.visible_pixels,
        help="seen-in-render radius, footprints",
    )
    ap.add_argument(
        "--visible-tolerance",
        type=float,
        default=TransferConfig.visible_tolerance,
        help="... plus this, metres",
    )
    ap.add_argument("--no-ablations", action="store_true", help="skip the mesh-feature ablation rows")
    ap.add_argument(
        "--no-resimulate",
        action="store_true",
        help="skip re-simulating the actions at their moved p (the label-transfer check and its row)",
    )
    ap.add_argument("--workdir", type=Path, default=None, help="objects cache (default: a temporary folder)")
    ap.add_argument("--json", type=Path, default=None, help="write every number here")
    ap.add_argument("--append", action="store_true", help="append the tables to bench/RESULTS.md")
    args = ap.parse_args(argv)

    import jax

    from mjx_iad.datagen import procedural_objects
    from mjx_iad.model import checkpoint
    from mjx_iad.objects.registry import TEST_CATEGORIES
    from mjx_iad.sim.interaction import Engine
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    def log(msg):
        print(f"[{time.perf_counter() - t0:6.0f} s] {msg}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    prior = checkpoint.load(args.checkpoint)
    cfg = train_config_of(prior)
    cfg = dataclasses.replace(
        cfg,
        **{
            k: v
            for k, v in dict(
                val_objects=args.objects, val_states=args.states, val_actions=args.actions, seed=args.seed
            ).items()
            if v is not None
        },
    )
    engine_camera = prior.engine_config.camera
    num_points = prior.engine_config.cloud.num_points
    resolutions = args.resolution or [
        (execution.height, execution.width),
        (engine_camera.height, engine_camera.width),
    ]
    transfer_cfg = TransferConfig(args.visible_pixels, args.visible_tolerance)
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="mjx_iad_cloud_gap_"))

    # The validation set-up of mjx_iad.training.train, from the prior's recorded configuration.
    folders = procedural_objects(workdir / "val_objects", cfg.val_objects, TEST_CATEGORIES, cfg.seed + 1000)
    lib, meta = build_library(folders, LibraryConfig(num_points=cfg.surface_points, seed=cfg.seed))
    engine = Engine(prior.engine_config)
    log(
        f"{len(folders)} objects of {len(meta.categories)} test categories; generating {cfg.val_states} x {cfg.val_actions}"
    )
    device_lib = to_device(lib)
    batch = jax.device_get(
        engine.generate(jax.random.PRNGKey(cfg.seed + 12345), device_lib, cfg.val_states, cfg.val_actions)
    )
    log("engine batch ready")

    visible = None if args.no_ablations else engine_visibility(engine_camera, prior.engine_config.cloud)
    batches = {"engine": batch}
    checks = {}
    if not args.no_resimulate:  # self-check: pulling again at the engine's own p and normal gives its labels
        _, resim = resimulate(engine, device_lib, batch, batch)
        checks["engine"] = {f"resim_{key}": v for key, v in resim.items()}
    for h, w in resolutions:
        camera = dataclasses.replace(engine_camera, height=h, width=w)
        rendered, chk = render_batch(
            batch,
            lib,
            meta.paths,
            camera,
            num_points,
            transfer_cfg,
            cfg.seed,
            not args.no_ablations,
            log,
            pool_points=cfg.surface_points,
            pool_seed=cfg.seed,
            visible=visible,
        )
        checks[f"{h}x{w}"] = chk
        batches[f"engine, actions kept at {h}x{w}"] = batch.replace(
            valid=np.asarray(batch.valid) & chk["kept"]
        )
        if args.no_resimulate:  # the engine's motion labels, transferred to the moved p
            for name, b in rendered.items():
                batches[_row_name(name, f"{h}x{w}")] = b
            continue
        # Exact labels: every moved action pulled again at its rendered point; the feature ablations
        # share the render's points (and so the re-simulated labels), the mesh-sample cloud has its own.
        relabelled, resim = resimulate(engine, device_lib, batch, rendered["render"])
        chk.update({f"resim_{key}": v for key, v in resim.items()})
        log(f"  re-simulated {int(resim['moving'].sum())} part actions at their rendered points")
        batches[_row_name("render", f"{h}x{w}")] = relabelled
        batches[f"rendered {h}x{w}, the engine's labels transferred (T of p, not p')"] = rendered["render"]
        for name in ("mesh normals", "mesh normals + colours"):
            if name in rendered:
                batches[_row_name(name, f"{h}x{w}")] = relabelled.replace(cloud=rendered[name].cloud)
        for name in ("mesh samples", "mesh samples, engine visibility too"):
            if name in rendered:
                batches[_row_name(name, f"{h}x{w}")] = resimulate(engine, device_lib, batch, rendered[name])[
                    0
                ]
    log("evaluating")
    metrics = evaluate(prior, cfg, batches)
    differences = {}
    for h, w in resolutions:  # the paired gap with a bootstrap interval over states
        res = f"{h}x{w}"
        pair = (batches[f"engine, actions kept at {res}"], batches[_row_name("render", res)])
        differences[res] = paired_difference(*(per_state_metrics(prior, cfg, b) for b in pair), seed=cfg.seed)
    log("done")

    own = engine_checks(batch)
    valid = np.asarray(batch.valid)
    date = datetime.date.today().isoformat()
    cmd = "python bench/cloud_gap.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        f"\n### Motion prior on engine vs rendered RGB-D clouds (`bench/cloud_gap.py`), CPU, {date}\n",
        f"`{cmd}` — prior `{args.checkpoint}` (card: {prior.card.get('steps', '?')} steps, "
        f"{prior.card.get('card', '?')}), its validation batch: {cfg.val_states} states x {cfg.val_actions} "
        f"actions on {len(folders)} normal procedural objects of the test categories (seed {cfg.seed}), "
        f"N = {num_points}, engine z-buffer {engine_camera.height}x{engine_camera.width}, fovy "
        f"{engine_camera.fovy} deg, distance {engine_camera.distance} m. Rendered: the same object, joint "
        "state and camera pose in C MuJoCo (double-sided, EGL), cloud from depth (lit RGB, PCA normals); "
        "rendered rows are labelled by pulling again at the rendered point p' (last table; 'labels "
        "transferred' keeps the engine's motion of the pull at p); mesh-feature rows swap in the nearest "
        "mesh sample's normal (and material colour); engine-style rows draw the library's pool, posed, "
        "among the samples the render (and the engine's z-buffer) shows. "
        f"{time.perf_counter() - t0:.0f} s.\n",
        "| cloud | transform MSE | mask IoU | end-state acc | contact error (m) | actions |",
        "|---|---|---|---|---|---|",
    ]
    recorded = prior.card.get("train_config") or {}
    same = all(
        recorded.get(k) == getattr(cfg, k) for k in ("val_objects", "val_states", "val_actions", "seed")
    )
    names = {
        "engine": "engine (MJX z-buffer), all valid actions" + (" (the card's validation)" if same else "")
    }
    for name, m in metrics.items():
        lines.append(
            f"| {names.get(name, name)} | {m['transform_mse']:.4f} | {m['mask_iou']:.3f} | "
            f"{m['end_state_accuracy']:.3f} | {m['contact_error_m']:.4f} | {m['actions']} |"
        )
    lines += [
        "\nPaired gap: rendered minus engine on the same actions (the rows 'rendered RES' and 'engine, actions "
        "kept at RES'), with a 95% bootstrap interval over states.\n",
        "| rendered - engine | transform MSE | mask IoU | end-state acc | contact error (m) |",
        "|---|---|---|---|---|",
    ]
    for res, diff in differences.items():
        cells = [f"{d:+.4f} [{lo:+.4f}, {hi:+.4f}]" for d, lo, hi in (diff[key] for key in METRICS)]
        lines.append(f"| {res} | " + " | ".join(cells) + " |")
    lines += [
        "\nLabel transfer checks. p -> point: distance from the engine's p to the cloud point it is labelled "
        "at (engine: the nearest engine cloud point, as the engine labels it; rendered: the nearest rendered "
        "point of p's class, which p moves to). Seen: a rendered pixel of p's class within "
        f"{transfer_cfg.visible_pixels} footprints + {transfer_cfg.visible_tolerance * 100:.0f} cm of p. Other "
        "class: the nearest rendered point of any class is not of p's class. Missed: engine cloud points "
        f"farther than {MISS_PIXELS:.0f} pixel footprints from every rendered pixel (holes, pose or joint-state "
        "errors). Part in the engine's N: valid actions whose part has a point in the engine's cloud (the others "
        "have an empty engine mask, scored IoU 1 when nothing is predicted; the paired rows drop them). Mask "
        "fraction: share of cloud points labelled as moving with p, over kept actions.\n",
        "| cloud | camera pose error max (deg / mm) | object pixels per state, median (min) | engine points "
        "missed, mean | engine point -> render, median (mm) | valid actions | seen | part in the engine's N | "
        "kept (dropped) | p -> point mean / p90 (mm) | other class | mask fraction |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        f"| engine | - | - | - | - | {int(valid.sum())} | - | {int((valid & own['nonempty']).sum())} | - | "
        f"{_mm(own['distance'][valid])} | - | {own['mask_fraction'][valid].mean():.3f} |",
    ]
    for res, chk in checks.items():
        if res == "engine":
            continue
        kept = chk["kept"]
        lines.append(
            f"| rendered {res} | {chk['rotation_error_deg'].max():.2g} / {chk['eye_error_m'].max() * 1e3:.2g} | "
            f"{np.median(chk['object_pixels']):.0f} ({chk['object_pixels'].min():.0f}) | "
            f"{chk['engine_miss'].mean():.3f} | {np.median(chk['engine_to_render_m']) * 1e3:.1f} | "
            f"{int(valid.sum())} | {int((chk['seen'] & valid).sum())} | {int((valid & own['nonempty']).sum())} | "
            f"{int(kept.sum())} "
            f"({int(valid.sum() - kept.sum())}, {(valid.sum() - kept.sum()) / max(valid.sum(), 1):.1%}) | "
            f"{_mm(chk['distance'][kept])} | {chk['nearest_other'][kept].mean():.3f} | "
            f"{chk['mask_fraction'][kept].mean():.3f} (engine {own['mask_fraction'][kept].mean():.3f}) |"
        )
    surfaces = {res: chk for res, chk in checks.items() if res != "engine" and chk["engine_to_pool_m"].any()}
    if surfaces:
        lines += [
            "\nVisible surface: the library's pool posed in each state (the same samples the engine observes; "
            "engine point -> pool: the largest distance from an engine cloud point to the pool points the "
            "engine's z-buffer test passes, 0 if the pool is reproduced), seen through the render's depth "
            f"(within {transfer_cfg.visible_tolerance * 100:.0f} cm) and through the engine's "
            f"{engine_camera.height}x{engine_camera.width} z-buffer; shares of projected area.\n",
            "| render | engine point -> pool, max (mm) | render-visible area the engine hides, mean (max) | "
            "engine-visible area the render hides, mean (max) |",
            "|---|---|---|---|",
        ]
        for res, chk in surfaces.items():
            lines.append(
                f"| {res} | {chk['engine_to_pool_m'].max() * 1e3:.2g} | {chk['render_only_area'].mean():.3f} "
                f"({chk['render_only_area'].max():.3f}) | {chk['engine_only_area'].mean():.3f} "
                f"({chk['engine_only_area'].max():.3f}) |"
            )
    resimulated = {res: chk for res, chk in checks.items() if "resim_moving" in chk}
    if resimulated:
        lines += [
            "\nLabels at the moved p: every kept part action pulled again by the engine at the rendered point "
            "p' it moved to (rendered normal, same u, same state), against the engine's motion of the pull at p "
            "that the transfer assumes. Transform: squared difference of the 16 entries (the table's "
            "transform-MSE units; heavy-tailed: a cup that lets go at one point and not at the other); "
            "contact: distance between where the two motions take p'; flips: end-state / success labels "
            "that change. The self-check pulls again at the engine's own p and normal.\n",
            "| cloud | re-simulated actions | transform difference mean / median / share > 0.01 | "
            "contact difference mean / median (mm) | end-state flips | success flips |",
            "|---|---|---|---|---|---|",
        ]
        for res, chk in resimulated.items():
            moving = chk["resim_moving"]
            se = chk["resim_transform_se"][moving]
            contact = chk["resim_contact_difference_m"][moving] * 1e3
            name = "engine, p and normal unmoved (self-check)" if res == "engine" else f"rendered {res}"
            lines.append(
                f"| {name} | {int(moving.sum())} | {se.mean():.4f} / {np.median(se):.4f} / {np.mean(se > 0.01):.2f} | "
                f"{contact.mean():.1f} / {np.median(contact):.1f} | {chk['resim_end_state_flip'][moving].mean():.3f} | "
                f"{chk['resim_success_flip'][moving].mean():.3f} |"
            )
    card_val = prior.card.get("validation") or {}
    if card_val:
        lines.append(
            f"\nThe card's validation (engine clouds): transform MSE {card_val.get('transform_mse', float('nan')):.4f}, "
            f"mask IoU {card_val.get('mask_iou', float('nan')):.3f}, end-state acc "
            f"{card_val.get('end_state_accuracy', float('nan')):.3f}, contact error "
            f"{card_val.get('contact_error_m', float('nan')):.4f} m."
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.json is not None:
        doc = {
            "command": cmd,
            "checkpoint": str(args.checkpoint),
            "metrics": metrics,
            "paired_difference": differences,
            "transfer": transfer_cfg.to_dict(),
            "checks": {
                res: {k: np.asarray(v).tolist() for k, v in chk.items()} for res, chk in checks.items()
            },
            "engine_checks": {k: np.asarray(v).tolist() for k, v in own.items()},
            "objects": meta.names,
        }
        args.json.write_text(json.dumps(doc, indent=1, default=float) + "\n")
    if args.append:
        with open(ROOT / "bench" / "RESULTS.md", "a") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
