"""The batched MJX interaction engine on CPU: heterogeneous batches, MJX vs C, labels, masks, clouds."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree

from converters.urdf2mjcf import convert
from mjx_iad import geometry as G
from mjx_iad.objects.registry import generate as generate_object
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.observe.camera import CameraConfig, backproject, eye_position, look_at
from mjx_iad.observe.pointcloud import PointCloudConfig, observe
from mjx_iad.observe.render import RgbdRenderer
from mjx_iad.sim.cpu import CpuSim
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

CATEGORIES = ["Microwave", "Laptop", "Refrigerator", "Box", "Oven"]
CFG = EngineConfig(camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=512))
BATCH = 32


@pytest.fixture(scope="module")
def folders(two_link_model, tmp_path_factory):
    root = tmp_path_factory.mktemp("engine_objects")
    out = [str(two_link_model.parent)]
    for c in CATEGORIES:
        src = generate_object(c, 7).write(root / f"{c}_urdf")
        convert(src, root / c)
        out.append(str(root / c))
    return out


@pytest.fixture(scope="module")
def library(folders):
    lib, meta = build_library(folders, LibraryConfig(num_points=4096))
    return to_device(lib), meta


@pytest.fixture(scope="module")
def engine():
    return Engine(CFG)


@pytest.fixture(scope="module")
def batch(engine, library):
    lib, _ = library
    return jax.device_get(engine.generate(jax.random.PRNGKey(0), lib, BATCH, None))


def test_heterogeneous_batches_compile_once(engine, library, batch):
    lib, meta = library
    assert len(np.unique(batch.object)) >= 4  # many objects in one batch
    engine.generate(jax.random.PRNGKey(1), lib, BATCH, None)
    # Another library of the same padded shapes (objects in another order) reuses the compiled function.
    perm = np.array([3, 1, 0, 5, 2, 4])
    other = jax.tree_util.tree_map(lambda x: x[perm], lib)
    jax.block_until_ready(engine.generate(jax.random.PRNGKey(2), other, BATCH, None))
    assert engine.generate._cache_size() == 1


def test_outputs_are_finite_and_shaped(batch):
    n = CFG.cloud.num_points
    assert batch.cloud.xyz.shape == (BATCH, n, 3) and batch.mask.shape == (BATCH, n)
    assert batch.motion.shape == (BATCH, 4, 4)
    for leaf in jax.tree_util.tree_leaves(batch):
        if np.issubdtype(np.asarray(leaf).dtype, np.floating):
            assert np.isfinite(leaf).all()
    np.testing.assert_allclose(np.linalg.norm(batch.direction, axis=-1), 1, atol=1e-5)
    rot = batch.motion[:, :3, :3]
    np.testing.assert_allclose(rot @ np.swapaxes(rot, 1, 2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-4)
    assert batch.valid.mean() > 0.7
    assert (batch.peak_force <= CFG.suction.max_force * 2).all()  # bounded (one-step spikes at limit impacts)


def test_local_form_matches_eq3(batch):
    """R_L = R, t_L = t - (I - R) p, and moving p by T equals moving it by the local form about p."""
    rot, t = batch.motion[:, :3, :3], batch.motion[:, :3, 3]
    p = batch.position
    np.testing.assert_allclose(batch.local_rotation, rot, atol=1e-6)
    expected = t - np.einsum("bij,bj->bi", np.eye(3) - rot, p)
    np.testing.assert_allclose(batch.local_translation, expected, atol=1e-5)
    moved = np.einsum("bij,bj->bi", rot, p) + t
    np.testing.assert_allclose(moved - p, batch.local_translation, atol=1e-5)  # local form: p + t_L


def test_mask_is_the_moving_bodies(batch, library):
    lib, _ = library
    subtree = np.asarray(lib.part_subtree)
    static_body = np.asarray(lib.static_body)
    for i in range(BATCH):
        o, k = batch.object[i], batch.part[i]
        moving = static_body[o] if k < 0 else subtree[o, k]
        np.testing.assert_array_equal(batch.mask[i], moving[batch.cloud.body[i]])


def test_static_points_get_the_identity(engine, library):
    lib, _ = library
    cfg = dataclasses.replace(CFG, static_fraction=1.0)
    out = jax.device_get(Engine(cfg).generate(jax.random.PRNGKey(3), lib, 8, None))
    np.testing.assert_allclose(out.motion, np.broadcast_to(np.eye(4), out.motion.shape), atol=1e-6)
    assert (out.part == -1).all() and not out.success.any() and not out.end_state.any()
    np.testing.assert_allclose(out.q_final, out.q_init, atol=1e-6)


def test_labels_match_the_two_link_cabinet_analytically(engine, library, batch):
    """World-frame motion from the camera-frame label equals the analytic drawer / door motion."""
    lib, meta = library
    hinge = np.array([-TWO_LINK["depth"] / 2 - TWO_LINK["wall"], -TWO_LINK["width"] / 2, 0.0])
    checked = 0
    for i in np.flatnonzero((batch.object == 0) & (batch.part >= 0)):
        c2w = np.asarray(G.make_transform(batch.camera_rotation[i], batch.camera_position[i]))
        motion_w = c2w @ batch.motion[i] @ np.linalg.inv(c2w)
        link = meta.part_links[0][batch.part[i]]
        dq = batch.q_final[i] - batch.q_init[i]
        expected = np.eye(4)
        if link == "link_0":  # drawer: slide along -x (template slot 0)
            expected[:3, 3] = [-dq[0], 0, 0]
        else:  # door: rotation about the hinge line (slot 1)
            r = np.asarray(G.axis_angle_to_mat(jnp.array([0.0, 0, 1]), dq[1]))
            expected[:3, :3], expected[:3, 3] = r, hinge - r @ hinge
        np.testing.assert_allclose(motion_w, expected, atol=2e-4)
        checked += 1
    assert checked >= 1


def test_end_state_flags_parts_at_their_limits(engine, library):
    """Drawers pushed shut or pulled out past their travel end at a limit; a short pull from mid-range does not."""
    lib, meta = library
    s = len(CFG.template.slots)
    drawer = meta.part_links[0].index("link_0")
    travel = TWO_LINK["drawer_travel"]
    q0 = np.zeros((3, s), np.float32)
    q0[:, 0] = [0.1, travel - 0.05, 0.1]
    p = np.array([[-0.25 - q, 0.1, 0.25] for q in q0[:, 0]], np.float32)
    u = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0.0, 0.0, 1.0]], np.float32)  # shut, out, sideways
    n = np.tile(np.float32([-1, 0, 0]), (3, 1))
    out = jax.device_get(engine.simulate_actions(lib, jnp.zeros(3, jnp.int32), jnp.full(3, drawer), jnp.asarray(q0),
                                                 jnp.asarray(p), jnp.asarray(n), jnp.asarray(u)))
    tol = CFG.end_state_tolerance * travel
    assert out.q[0, 0] <= tol and out.q[1, 0] >= travel - tol
    assert tol < out.q[2, 0] < travel - tol
    # The same flags the engine computes in its labels:
    for q, expected in ((out.q[0, 0], True), (out.q[1, 0], True), (out.q[2, 0], False)):
        assert ((q <= tol) | (q >= travel - tol)) == expected


def test_mjx_agrees_with_c_mujoco_on_the_two_link_cabinet(engine, library, two_link_model):
    lib, meta = library
    sim = CpuSim(two_link_model, CFG.suction)
    m = sim.model
    rng = np.random.default_rng(0)
    cases = []
    for link, slot in (("link_0", 0), ("link_1", 1)):
        part = meta.part_links[0].index(link)
        body = m.body(link).id
        jnt = m.body_jntadr[body]
        for _ in range(4):
            q = float(rng.uniform(*m.jnt_range[jnt]))
            qpos = sim.rest_qpos.copy()
            qpos[m.jnt_qposadr[jnt]] = q
            x, r = sim.body_pose(qpos, body)
            local = np.array([0.0, rng.uniform(0.05, 0.6), rng.uniform(-0.1, 0.1)]) if link == "link_1" else \
                np.array([0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)])
            u = rng.normal(size=3)
            cases.append((part, slot, q, qpos, body, x + r @ local, np.array([-1.0, 0, 0]) @ r.T, u / np.linalg.norm(u)))
    s = len(CFG.template.slots)
    q0 = np.zeros((len(cases), s), np.float32)
    for i, c in enumerate(cases):
        q0[i, c[1]] = c[2]
    out = jax.device_get(engine.simulate_actions(
        lib, jnp.zeros(len(cases), jnp.int32), jnp.array([c[0] for c in cases]), jnp.asarray(q0),
        jnp.asarray(np.array([c[5] for c in cases]), jnp.float32), jnp.asarray(np.array([c[6] for c in cases]), jnp.float32),
        jnp.asarray(np.array([c[7] for c in cases]), jnp.float32)))
    for i, (_, slot, _, qpos, body, p, n, u) in enumerate(cases):
        ref = sim.act(qpos, body, p, n, u)
        q_c = ref.qpos[m.jnt_qposadr[m.body_jntadr[body]]]
        assert abs(out.q[i, slot] - q_c) < 1e-3, (i, out.q[i, slot], q_c)
        assert bool(out.detached[i]) == ref.detached
        others = [j for j in range(s) if j != slot]
        assert np.abs(out.q[i, others]).max() == 0.0  # unused template slots never move


@pytest.mark.parametrize("which", ["two_link", "partnet"])
def test_point_cloud_matches_mujoco_renderer_depth(which, library, partnet_models):
    """Chamfer distance between our z-buffered cloud and MuJoCo's rendered depth, same camera."""
    if which == "two_link":
        lib, meta = library
        lib, folder = jax.tree_util.tree_map(lambda x: x[:1], lib), meta.paths[0]
    else:
        folder = partnet_models["StorageFurniture_41083"]
        lib, _ = build_library([folder], LibraryConfig(num_points=16384))
        lib = to_device(lib)
    cam = CameraConfig(height=96, width=96)
    m = mujoco.MjModel.from_xml_path(str(f"{folder}/model.xml"))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    center = lib.center[0]
    with RgbdRenderer(m, cam) as renderer:
        for az, alt in ((200.0, 30.0), (150.0, 25.0), (250.0, 40.0)):
            eye = eye_position(center, cam.distance, az, alt)
            r_wc = look_at(eye, center)
            cloud, _ = observe(jax.random.PRNGKey(0), lib.points[0], lib.normals[0], lib.rgb[0], lib.point_body[0],
                               r_wc, eye, cam, PointCloudConfig(num_points=2048))
            frame = renderer.render(d, np.asarray(center), az, alt)
            ref = np.asarray(backproject(jnp.asarray(frame.depth), cam)).reshape(-1, 3)
            ref = ref[np.isfinite(ref).all(axis=1)]
            ours = np.asarray(cloud.xyz)
            d_ours, _ = cKDTree(ref).query(ours)
            d_ref, _ = cKDTree(ours).query(ref)
            pixel = cam.distance / cam.focal  # ~ one pixel's footprint at the object, metres
            assert d_ours.mean() < 1.0 * pixel and np.percentile(d_ours, 95) < 3 * pixel, (az, d_ours.mean())
            assert d_ref.mean() < 1.5 * pixel and np.percentile(d_ref, 95) < 4 * pixel, (az, d_ref.mean())
