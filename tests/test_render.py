"""MuJoCo rendering as the AD loop's camera: double-sided visuals, camera pose, clouds from RGB-D.

References: C MuJoCo's ray caster (``mj_ray``) for the rendered depth and camera pose, the engine's
z-buffered surface cloud (:mod:`mjx_iad.observe.pointcloud`) for what the renderer must see, and the
two-link cabinet's analytic face normals (every face is axis-aligned at rest).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from converters.urdf2mjcf import BACKFACE_GROUP, VISUAL_GROUP, ConvertOptions, convert, visual_bounds
from mjx_iad.observe.camera import CameraConfig, eye_position, look_at
from mjx_iad.observe.depth import backproject, cloud_from_rgbd, cloud_to_world
from mjx_iad.observe.pointcloud import PointCloudConfig, observe
from mjx_iad.observe.render import RgbdRenderer
from mjx_iad.observe.surface import sample_surface
from tests.conftest import PARTNET, PARTNET_FOLDERS, TWO_LINK

CLOUD_CAMERA = CameraConfig(height=128, width=128)  # the engine's default camera
# The reference depth is rendered 3x finer than the cloud's camera: at grazing angles neighbouring pixels
# of a 128-px image back-project centimetres apart, which would count as holes that are not there.
REFERENCE_CAMERA = CameraConfig(height=384, width=384)
VIEWS = ((200.0, 30.0), (150.0, 25.0), (250.0, 40.0))
MISS_PIXELS = 3.0  # a cloud point farther than 3 pixel footprints from every rendered point is a miss
MAX_MISS = (
    0.02  # measured worst case 0.7% over 13 real objects x 4 states x 3 views (single-sided: up to 79%)
)


def _model(folder):
    return mujoco.MjModel.from_xml_path(str(folder / "model.xml"))


def _pose(m: mujoco.MjModel, d: mujoco.MjData, state: str, rng: np.random.Generator) -> np.ndarray:
    """Set ``d`` to a state (rest, random in range, upper limits) and return the visual bounding-box centre."""
    mujoco.mj_resetDataKeyframe(m, d, 0)
    for j in range(m.njnt):
        lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi)
        if state == "random":
            d.qpos[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
        elif state == "upper":
            d.qpos[m.jnt_qposadr[j]] = hi if m.jnt_limited[j] else np.pi / 2
    mujoco.mj_forward(m, d)
    lo, hi = visual_bounds(m, d)
    return (lo + hi) / 2


@pytest.fixture(scope="module")
def engine_cloud():
    """The engine's cloud of a surface pool (world frame) for a camera: jitted once for all tests."""
    fn = jax.jit(observe, static_argnames=("cam", "cfg"))

    def cloud(surf, r_wc, eye, cam=CLOUD_CAMERA, num_points=2048):
        out, _ = fn(
            jax.random.PRNGKey(0),
            jnp.asarray(surf.points),
            jnp.asarray(surf.normals),
            jnp.asarray(surf.rgb),
            jnp.asarray(surf.body - 1),
            jnp.asarray(r_wc, jnp.float32),
            jnp.asarray(eye, jnp.float32),
            cam,
            PointCloudConfig(num_points=num_points),
        )
        return jax.device_get(out)

    return cloud


def _miss_fraction(engine_cloud, renderer, m, d, center, az, alt) -> float:
    """Fraction of the engine cloud's points farther than MISS_PIXELS footprints from the rendered surface."""
    eye = np.asarray(eye_position(jnp.asarray(center), CLOUD_CAMERA.distance, az, alt), np.float64)
    r_wc = np.asarray(look_at(jnp.asarray(eye), jnp.asarray(center)), np.float64)
    cloud = engine_cloud(sample_surface(m, d, 16384), r_wc, eye)
    frame = renderer.render(d, center, az, alt)
    ref = backproject(frame.depth, REFERENCE_CAMERA).reshape(-1, 3)
    ref = ref[np.isfinite(ref).all(axis=1)]
    dist, _ = cKDTree(ref).query(cloud.xyz)
    return float(np.mean(dist > MISS_PIXELS * cloud.xyz[:, 2] / CLOUD_CAMERA.focal))


def _mesh_triangles(m: mujoco.MjModel, mesh: int) -> np.ndarray:
    """(F, 3, 3) corner positions of a compiled mesh's triangles (mesh frame)."""
    faces = m.mesh_face[m.mesh_faceadr[mesh] : m.mesh_faceadr[mesh] + m.mesh_facenum[mesh]]
    return m.mesh_vert[m.mesh_vertadr[mesh] + faces]


def _triangle_set(tri: np.ndarray) -> np.ndarray:
    """(F, 9) triangles (F, 3, 3) with their corners sorted, rows sorted: equal for equal sets of triangles."""
    tri = np.round(tri, 6)
    corners = np.array([t[np.lexsort(t.T[::-1])] for t in tri]).reshape(-1, 9)
    return corners[np.lexsort(corners.T[::-1])]


def test_converter_adds_reversed_copies_that_are_never_sampled(tmp_path, two_link_model):
    two = convert(TWO_LINK, tmp_path / "double")
    one = convert(TWO_LINK, tmp_path / "single", ConvertOptions(double_sided=False))
    m2, m1 = _model(tmp_path / "double"), _model(tmp_path / "single")
    assert not (m1.geom_group == BACKFACE_GROUP).any()
    assert two["counts"]["meshes"] > one["counts"]["meshes"]
    front = [
        g
        for g in range(m2.ngeom)
        if m2.geom_group[g] == VISUAL_GROUP and m2.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
    ]
    back = {m2.geom(g).name: g for g in range(m2.ngeom) if m2.geom_group[g] == BACKFACE_GROUP}
    assert len(back) == len(front) > 0
    d2 = mujoco.MjData(m2)
    mujoco.mj_forward(m2, d2)
    for g in front:
        b = back[m2.geom(g).name + "/back"]
        assert m2.geom_bodyid[b] == m2.geom_bodyid[g] and m2.geom_matid[b] == m2.geom_matid[g]
        assert m2.geom_contype[b] == 0 and m2.geom_conaffinity[b] == 0
        np.testing.assert_allclose(d2.geom_xpos[b], d2.geom_xpos[g], atol=1e-9)
        np.testing.assert_allclose(d2.geom_xmat[b], d2.geom_xmat[g], atol=1e-9)
        # Same triangles, opposite winding: the face normals flip.
        fm, bm = m2.geom_dataid[g], m2.geom_dataid[b]
        tf, tb = _mesh_triangles(m2, fm), _mesh_triangles(m2, bm)
        nf = np.cross(tf[:, 1] - tf[:, 0], tf[:, 2] - tf[:, 0])
        nb = np.cross(tb[:, 1] - tb[:, 0], tb[:, 2] - tb[:, 0])
        np.testing.assert_allclose(_triangle_set(tf), _triangle_set(tb), atol=1e-6)
        np.testing.assert_allclose(nb, -nf, atol=1e-6)  # face by face (MuJoCo keeps the file's order)
    # The surface is still sampled once: the same samples with or without the copies; physics unchanged.
    d1 = mujoco.MjData(m1)
    mujoco.mj_forward(m1, d1)
    s1, s2 = sample_surface(m1, d1, 2048, seed=3), sample_surface(m2, d2, 2048, seed=3)
    np.testing.assert_array_equal(s1.points, s2.points)
    np.testing.assert_array_equal(s1.rgb, s2.rgb)
    np.testing.assert_allclose(m1.body_mass, m2.body_mass)
    np.testing.assert_allclose(m1.body_inertia, m2.body_inertia)


def test_frame_pose_and_depth_match_mj_ray(two_link_model):
    """The frame's (R_wc, eye) is look_at / eye_position's, and its depth is C MuJoCo's ray distance."""
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    d = mujoco.MjData(m)
    cam = CameraConfig(height=60, width=80)
    center = _pose(m, d, "rest", np.random.default_rng(0))
    with RgbdRenderer(m, cam) as renderer:
        for az, alt in VIEWS:
            frame = renderer.render(d, center, az, alt)
            eye = np.asarray(eye_position(jnp.asarray(center), cam.distance, az, alt))
            np.testing.assert_allclose(frame.eye, eye, atol=1e-5)
            np.testing.assert_allclose(
                frame.r_wc, np.asarray(look_at(jnp.asarray(eye), jnp.asarray(center))), atol=1e-6
            )
            _assert_depth_is_ray_distance(m, d, frame, cam, 40, seed=1)


def _assert_depth_is_ray_distance(m, d, frame, cam: CameraConfig, count: int, seed: int) -> None:
    """``count`` random object pixels of ``frame``: depth back-projected = C MuJoCo's ray distance
    (within 2 mm) along the pixel's ray, and the ray hits the body the segmentation names."""
    groups = np.zeros(6, np.uint8)
    groups[VISUAL_GROUP] = 1
    rows, cols = np.nonzero(np.isfinite(frame.depth))
    pick = np.random.default_rng(seed).choice(len(rows), count, replace=False)
    points_c = backproject(frame.depth, cam)[rows[pick], cols[pick]]
    points_w = cloud_to_world(points_c, frame)
    geomid = np.zeros(1, np.int32)
    for p_c, p_w, body in zip(points_c, points_w, frame.body[rows[pick], cols[pick]], strict=True):
        ray = (p_w - frame.eye) / np.linalg.norm(p_w - frame.eye)
        dist = mujoco.mj_ray(m, d, frame.eye, ray, groups, 1, -1, geomid)
        assert abs(dist - np.linalg.norm(p_c)) < 2e-3, (dist, np.linalg.norm(p_c))
        assert m.geom_bodyid[geomid[0]] == body


def test_frames_larger_than_the_default_offscreen_buffer(two_link_model):
    """A frame wider than MuJoCo's default 640 x 480 offscreen buffer (evaluate.py --resolution) renders
    at its size, and its depth still is C MuJoCo's ray distance."""
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    d = mujoco.MjData(m)
    cam = CameraConfig(height=500, width=720)
    assert m.vis.global_.offwidth < cam.width and m.vis.global_.offheight < cam.height
    center = _pose(m, d, "rest", np.random.default_rng(0))
    with RgbdRenderer(m, cam) as renderer:
        frame = renderer.render(d, center, *VIEWS[0])
    assert frame.depth.shape == frame.rgb.shape[:2] == (500, 720)
    _assert_depth_is_ray_distance(m, d, frame, cam, 20, seed=2)


OBJECTS = ["two_link_cabinet"] + [f.name for f in PARTNET_FOLDERS]


@pytest.mark.parametrize("name", OBJECTS)
def test_renderer_sees_every_cloud_point_in_open_states(name, two_link_model, partnet_models, engine_cloud):
    """Cloud vs render at rest, random and upper joint values: at most MAX_MISS of the cloud is a hole."""
    m = (
        mujoco.MjModel.from_xml_path(str(two_link_model))
        if name == "two_link_cabinet"
        else _model(partnet_models[name])
    )
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    with RgbdRenderer(m, REFERENCE_CAMERA) as renderer:
        for state in ("rest", "random", "upper"):
            center = _pose(m, d, state, rng)
            for az, alt in VIEWS[:2]:
                miss = _miss_fraction(engine_cloud, renderer, m, d, center, az, alt)
                assert miss <= MAX_MISS, (name, state, az, miss)


def test_single_sided_rendering_has_the_holes(partnet_models, engine_cloud, tmp_path):
    """Without back faces the shells' insides vanish: the check above would fail (70% measured here)."""
    m = _model(partnet_models["Microwave_7167"])
    d = mujoco.MjData(m)
    center = _pose(m, d, "upper", np.random.default_rng(0))
    with RgbdRenderer(m, REFERENCE_CAMERA, double_sided=False) as renderer:
        assert _miss_fraction(engine_cloud, renderer, m, d, center, *VIEWS[0]) > 0.3
    # A model converted without the copies is still drawn double-sided, by turning back-face culling off.
    convert(PARTNET / "Microwave_7167", tmp_path / "single", ConvertOptions(double_sided=False))
    m1 = _model(tmp_path / "single")
    d1 = mujoco.MjData(m1)
    center = _pose(m1, d1, "upper", np.random.default_rng(0))
    with RgbdRenderer(m1, REFERENCE_CAMERA) as renderer:
        assert _miss_fraction(engine_cloud, renderer, m1, d1, center, *VIEWS[0]) <= MAX_MISS


def test_cloud_from_rgbd_matches_the_engine_cloud(two_link_model, partnet_models, engine_cloud):
    """Same object, pose and camera: small chamfer distance, agreeing normals and body labels."""
    cam = CameraConfig(height=240, width=320)
    pixel = cam.distance / cam.focal
    for folder in (two_link_model.parent, partnet_models["StorageFurniture_41083"]):
        m = _model(folder)
        d = mujoco.MjData(m)
        center = _pose(m, d, "random", np.random.default_rng(2))
        surf = sample_surface(m, d, 65536)
        with RgbdRenderer(m, cam) as renderer:
            for az, alt in VIEWS[:2]:
                frame = renderer.render(d, center, az, alt)
                ours = cloud_from_rgbd(frame, cam, 4096, seed=0)
                ref = engine_cloud(surf, frame.r_wc, frame.eye, cam, 4096)
                assert ours.xyz.shape == (4096, 3) and ours.num_visible > 4096
                np.testing.assert_allclose(np.linalg.norm(ours.normal, axis=-1), 1, atol=1e-5)
                assert (
                    np.sum(ours.normal * ours.xyz, axis=-1) <= 1e-5
                ).all()  # facing the camera (edge-on: ~0)
                assert ours.rgb.min() >= 0 and ours.rgb.max() <= 1
                d_ours, nearest = cKDTree(ref.xyz).query(ours.xyz)
                d_ref, _ = cKDTree(ours.xyz).query(ref.xyz)
                assert d_ours.mean() < 1.5 * pixel and d_ref.mean() < 1.5 * pixel, (folder.name, az)
                assert np.percentile(d_ours, 95) < 4 * pixel and np.percentile(d_ref, 95) < 4 * pixel
                angle = np.degrees(np.arccos(np.clip(np.sum(ours.normal * ref.normal[nearest], -1), -1, 1)))
                assert np.median(angle) < 10 and np.mean(angle < 20) > 0.7, (
                    folder.name,
                    az,
                    np.mean(angle < 20),
                )
                assert (
                    np.mean(ours.body == ref.body[nearest]) > 0.95
                )  # nearest-point matches cross part seams
                # index is the flat pixel: it reproduces the points.
                np.testing.assert_allclose(
                    ours.xyz, backproject(frame.depth, cam).reshape(-1, 3)[ours.index], atol=1e-6
                )


def test_depth_normals_match_the_cabinet_faces(two_link_model):
    """At rest every face of the two-link cabinet is axis-aligned in the world: normals land on an axis."""
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    d = mujoco.MjData(m)
    cam = CameraConfig(height=240, width=320)
    center = _pose(m, d, "rest", np.random.default_rng(0))
    with RgbdRenderer(m, cam) as renderer:
        for az, alt in VIEWS:
            frame = renderer.render(d, center, az, alt)
            cloud = cloud_from_rgbd(frame, cam, 4096)
            normal_w = cloud.normal @ frame.r_wc.T
            angle = np.degrees(np.arccos(np.clip(np.abs(normal_w).max(axis=-1), 0, 1)))  # to the nearest axis
            assert np.median(angle) < 1 and np.mean(angle < 20) > 0.9, (az, np.mean(angle < 20))


def test_small_frames_repeat_points():
    """Fewer valid pixels than N: every pixel once, then repeats; no pixel at all is an error."""
    cam = CameraConfig(height=8, width=8)
    depth = np.full((8, 8), np.inf, np.float32)
    depth[2:5, 3:6] = 5.0
    body = np.where(np.isfinite(depth), 1, -1).astype(np.int32)
    from mjx_iad.observe.render import Frame

    frame = Frame(np.zeros((8, 8, 3), np.uint8), depth, body, np.eye(3), np.zeros(3))
    cloud = cloud_from_rgbd(frame, cam, 20)
    assert cloud.xyz.shape == (20, 3) and int(cloud.num_visible) == 9
    assert set(cloud.index.tolist()) == set(np.flatnonzero(np.isfinite(depth)).tolist())
    np.testing.assert_allclose(
        cloud.normal, np.tile([0, 0, -1.0], (20, 1)), atol=1e-6
    )  # a fronto-parallel plane
    assert (cloud.body == 0).all()
    with pytest.raises(ValueError, match="no object pixel"):
        cloud_from_rgbd(
            Frame(
                frame.rgb,
                np.full((8, 8), np.inf, np.float32),
                -np.ones((8, 8), np.int32),
                np.eye(3),
                np.zeros(3),
            ),
            cam,
            20,
        )
