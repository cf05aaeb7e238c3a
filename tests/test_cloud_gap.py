"""Label transfer of bench/cloud_gap.py: engine actions moved onto a rendered RGB-D cloud of the same state.

References: the two-link cabinet's analytic kinematics (the drawer slides along world -x, the door
turns about a vertical hinge line; tests/test_two_link_cabinet.py), MuJoCo's body tree for which
bodies move with the drawer, and the library's surface pool at rest for the drawer's geometry.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.observe.camera import CameraConfig, eye_position, look_at
from mjx_iad.observe.pointcloud import PointCloud, PointCloudConfig
from mjx_iad.sim.interaction import Interaction
from mjx_iad.sim.kinematics import chain_pose
from mjx_iad.sim.library import LibraryConfig, build_library
from mjx_iad.sim.template import TemplateConfig, slot_kinds

_SPEC = importlib.util.spec_from_file_location(
    "cloud_gap", Path(__file__).resolve().parents[1] / "bench" / "cloud_gap.py"
)
cloud_gap = importlib.util.module_from_spec(_SPEC)
sys.modules["cloud_gap"] = cloud_gap  # dataclasses look their module up while the file executes
_SPEC.loader.exec_module(cloud_gap)

DRAWER_AXIS = np.array([-1.0, 0.0, 0.0])  # world direction the drawer opens along (analytic)
FRONT_X = -TWO_LINK["depth"] / 2  # drawer front / carcass front plane at rest, x = -0.25
DRAWER_OPEN = 0.3  # metres, of its 0.35 travel
VIEW = (195.0, 30.0)  # azimuth, altitude (degrees): in front of the cabinet (it faces -x), slightly left
# 720 px over the 35 degree field of view: a pixel is 4.4 mm wide at 5 m, so with every object pixel in
# the cloud the nearest rendered point to a surface point is a few mm away when labels are aligned.
FINE_CAMERA = CameraConfig(height=720, width=720)


@pytest.fixture(scope="module")
def cabinet(two_link_model):
    """(MjModel, library (host arrays), meta, drawer part index, door part index) of the cabinet."""
    lib, meta = build_library([two_link_model.parent], LibraryConfig(num_points=4096, seed=0))
    links = meta.part_links[0]
    return (
        mujoco.MjModel.from_xml_path(str(two_link_model)),
        lib,
        meta,
        links.index("link_0"),
        links.index("link_1"),
    )


def _part_states(lib, drawer: int, door: int, q_drawer: float, q_door: float) -> np.ndarray:
    """(M, S) slot values: the rest row of every part, the drawer's and door's primary slots set."""
    states = np.where(lib.parts.active[0], lib.parts.rest[0], 0.0).astype(np.float32)
    states[drawer, lib.parts.primary[0, drawer]] = q_drawer
    states[door, lib.parts.primary[0, door]] = q_door
    return states


def _camera(lib) -> tuple[np.ndarray, np.ndarray]:
    """The engine's camera (R_wc, eye) for VIEW around the library's centre (its own JAX functions)."""
    center = jnp.asarray(lib.center[0])
    eye = eye_position(center, FINE_CAMERA.distance, *VIEW)
    return np.asarray(look_at(eye, center), np.float64), np.asarray(eye, np.float64)


def _moving_with(model: mujoco.MjModel, body: int) -> np.ndarray:
    """(nbody - 1,) bool over library body indices (MuJoCo id - 1): ``body`` and its descendants."""
    inside = np.zeros(model.nbody, bool)
    for b in range(1, model.nbody):
        a = b
        while a > 0 and a != body:
            a = model.body_parentid[a]
        inside[b] = a == body
    return inside[1:]


def _to_world(points_c, r_wc, eye):
    return np.asarray(points_c, np.float64) @ r_wc.T + eye


@pytest.fixture(scope="module")
def open_drawer(cabinet):
    """The rendered view and full-pixel cloud of the state with the drawer open, and three actions:
    on the drawer front (seen), on the drawer box's outer side inside the carcass (hidden), on the
    carcass top."""
    model, lib, meta, drawer, door = cabinet
    states = _part_states(lib, drawer, door, DRAWER_OPEN, 0.0)
    r_wc, eye = _camera(lib)
    with cloud_gap.StateRenderer(Path(meta.paths[0]) / "model.xml", FINE_CAMERA) as renderer:
        view = renderer.render(states, lib.center[0], r_wc, eye)
    cloud = cloud_gap.rendered_cloud(view, len(view.points), seed=0)  # every object pixel once
    # Drawer points of the pool at rest, opened analytically; its front panel's outer face is the plane
    # x = FRONT_X at rest (the handle sticks out of it, at 0.62 of the panel's height).
    drawer_body = model.body("link_0").id
    pool = lib.points[0][lib.point_body[0] == drawer_body - 1].astype(np.float64) + DRAWER_OPEN * DRAWER_AXIS
    x_front = FRONT_X - DRAWER_OPEN
    front = pool[np.abs(pool[:, 0] - x_front) < 1e-4]
    low = np.array([x_front, front[:, 1].mean(), front[:, 2].min() + 0.25 * np.ptp(front[:, 2])])
    p_front = front[np.argmin(np.linalg.norm(front - low, axis=1))]  # below the handle
    # The outer face of the drawer box's far (+y) wall near its back bottom corner, still inside the
    # carcass: hidden (the nearest visible drawer surface is the box's inside, about 0.1 m away).
    box = pool[pool[:, 0] > FRONT_X - 0.05]  # the part of the drawer still inside the carcass
    wall = box[np.abs(box[:, 1] - box[:, 1].max()) < 1e-3]
    corner = np.array([wall[:, 0].max(), wall[:, 1].max(), wall[:, 2].min()])
    p_hidden = wall[np.argmin(np.linalg.norm(wall - corner, axis=1))]
    carcass = lib.points[0][lib.point_body[0] == model.body("link_2").id - 1].astype(np.float64)
    p_top = carcass[np.argmax(carcass[:, 2])]
    positions_w = np.stack([p_front, p_hidden, p_top])
    positions = ((positions_w - eye) @ r_wc).astype(np.float32)  # (3, 3) engine camera frame
    parts = np.array([drawer, drawer, -1])
    return dict(
        view=view,
        cloud=cloud,
        r_wc=r_wc,
        eye=eye,
        states=states,
        positions=positions,
        parts=parts,
        x_front=x_front,
        front_face=front,
        handle_z=front[:, 2].min() + 0.62 * np.ptp(front[:, 2]),
        pool=pool,
        transfer=cloud_gap.transfer_actions(
            cloud, view, positions, parts, np.ones(3, bool), lib.part_subtree[0], lib.static_body[0]
        ),
    )


def test_state_qpos_poses_parts_as_the_engine(cabinet):
    """part_states -> qpos gives C MuJoCo body poses equal to the engine's chain kinematics and to the
    analytic drawer slide / door rotation."""
    model, lib, meta, drawer, door = cabinet
    data = mujoco.MjData(model)
    rest = cloud_gap.rest_qpos(model)
    data.qpos[:] = rest
    mujoco.mj_kinematics(model, data)
    rest_pos = {b: data.xpos[b].copy() for b in range(model.nbody)}
    rest_mat = {b: data.xmat[b].reshape(3, 3).copy() for b in range(model.nbody)}
    q_drawer, q_door = 0.27, 0.9
    states = _part_states(lib, drawer, door, q_drawer, q_door)
    data.qpos[:] = cloud_gap.state_qpos(model, states)
    mujoco.mj_kinematics(model, data)
    kinds = tuple(int(k) for k in slot_kinds(TemplateConfig()))
    for part, link in ((drawer, "link_0"), (door, "link_1")):
        body = model.body(link).id
        params = lib.parts[0, part]
        pose = chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, states[part], kinds)
        np.testing.assert_allclose(data.xpos[body], np.asarray(pose.pos), atol=1e-5)
        np.testing.assert_allclose(data.xmat[body].reshape(3, 3), np.asarray(pose.rot), atol=1e-5)
    drawer_body, door_body = model.body("link_0").id, model.body("link_1").id
    np.testing.assert_allclose(
        data.xpos[drawer_body] - rest_pos[drawer_body], q_drawer * DRAWER_AXIS, atol=1e-6
    )
    turn = Rotation.from_matrix(data.xmat[door_body].reshape(3, 3) @ rest_mat[door_body].T).as_rotvec()
    assert abs(np.linalg.norm(turn) - q_door) < 1e-6 and abs(abs(turn[2]) - q_door) < 1e-6  # vertical hinge
    np.testing.assert_allclose(data.xpos[model.body("link_2").id], rest_pos[model.body("link_2").id])


def test_render_uses_the_engine_camera(open_drawer):
    view = open_drawer["view"]
    assert view.rotation_error_deg < 0.01 and view.eye_error_m < 1e-4
    # Rendered pixels land on the posed geometry: the drawer front plane, opened analytically.
    cloud = open_drawer["cloud"]
    world = _to_world(cloud.xyz, open_drawer["r_wc"], open_drawer["eye"])
    # The panel's face away from its edges and below the handle: its top face (2 cm deep) shows from
    # above, and the box's side wall (2 cm inside the panel's edge) from the left.
    panel = open_drawer["front_face"]
    lo, hi = panel.min(axis=0) + 0.04, panel.max(axis=0) - 0.04
    hi[2] = open_drawer["handle_z"] - 0.05
    inside = np.all((world[:, 1:] > lo[1:]) & (world[:, 1:] < hi[1:]), axis=1) & (world[:, 0] < FRONT_X - 0.1)
    assert inside.sum() > 2000
    np.testing.assert_allclose(world[inside, 0], open_drawer["x_front"], atol=2e-3)


def test_mask_is_exactly_the_drawer_points(cabinet, open_drawer):
    model = cabinet[0]
    cloud, transfer = open_drawer["cloud"], open_drawer["transfer"]
    moving = _moving_with(model, model.body("link_0").id)  # MuJoCo's body tree, not the library tables
    np.testing.assert_array_equal(transfer.mask[0], moving[cloud.body])
    np.testing.assert_array_equal(transfer.mask[1], transfer.mask[0])  # the same part, the same mask
    # ... and geometrically: in the drawer's box (pool at rest, slid open) and every point in front of
    # the closed carcass (x < -0.3: only the open drawer sticks out there) is in the mask.
    world = _to_world(cloud.xyz, open_drawer["r_wc"], open_drawer["eye"])
    lo, hi = open_drawer["pool"].min(axis=0) - 0.01, open_drawer["pool"].max(axis=0) + 0.01
    assert np.all((world[transfer.mask[0]] >= lo) & (world[transfer.mask[0]] <= hi))
    outside = world[:, 0] < FRONT_X - 0.1  # the closed door's handle stops at x = -0.31
    assert outside.sum() > 500 and transfer.mask[0][outside].all()
    assert 0.05 < transfer.mask[0].mean() < 0.6
    # A static-point action's mask: the bodies moving with no part (base and carcass).
    static = ~_moving_with(model, model.body("link_0").id) & ~_moving_with(model, model.body("link_1").id)
    np.testing.assert_array_equal(transfer.mask[2], static[cloud.body])


def test_p_maps_to_a_rendered_point_within_a_few_mm(open_drawer):
    transfer, cloud, positions = open_drawer["transfer"], open_drawer["cloud"], open_drawer["positions"]
    assert transfer.seen[0] and transfer.kept[0]
    assert transfer.distance[0] < 0.004, transfer.distance[0]
    i = transfer.cloud_index[0]
    assert transfer.mask[0, i]
    np.testing.assert_allclose(transfer.position[0], cloud.xyz[i])
    np.testing.assert_allclose(np.linalg.norm(cloud.xyz[i] - positions[0]), transfer.distance[0], rtol=1e-5)
    # The carcass top is seen too (static action); the drawer box's hidden side: dropped.
    assert transfer.kept[2] and transfer.distance[2] < 0.006
    assert not transfer.seen[1] and not transfer.kept[1]
    assert transfer.cloud_index[1] == 0 and np.isnan(transfer.distance[1])


def _interaction(lib, states, r_wc, eye, positions, parts, motion, n: int) -> Interaction:
    """A hand-made engine batch (B = 1, K actions) of the cabinet state: placeholder engine cloud."""
    k = len(positions)
    rng = np.random.default_rng(0)
    engine_cloud = PointCloud(
        positions[None, np.arange(n) % k] + rng.normal(0.0, 0.01, (1, n, 3)).astype(np.float32),
        np.full((1, n, 3), 0.5, np.float32),
        np.tile(np.float32([0, 0, -1]), (1, n, 1)),
        np.zeros((1, n), np.int32),
        np.zeros((1, n), np.int32),
        np.array([n], np.int32),
    )
    rot = motion[..., :3, :3]
    return Interaction(
        cloud=engine_cloud,
        object=np.zeros(1, np.int32),
        state_part=np.array([parts[0]], np.int32),
        q_init=states[parts[0]][None],
        part_states=states[None],
        camera_rotation=r_wc[None].astype(np.float32),
        camera_position=eye[None].astype(np.float32),
        position=positions[None],
        direction=np.tile(np.float32([0, 0, -1]), (1, k, 1)),
        normal=np.tile(np.float32([0, 0, -1]), (1, k, 1)),
        cloud_index=np.zeros((1, k), np.int32),
        motion=motion[None],
        local_rotation=rot[None],
        local_translation=(motion[:, :3, 3] - np.einsum("kij,kj->ki", np.eye(3) - rot, positions))[None],
        mask=np.ones((1, k, n), bool),  # not empty: the paired rows drop actions the engine's N lacks
        end_state=np.zeros((1, k), bool),
        success=np.ones((1, k), bool),
        detached=np.zeros((1, k), bool),
        peak_force=np.zeros((1, k), np.float32),
        displacement=np.zeros((1, k), np.float32),
        valid=np.array([[True, True, False]]),
        part=parts[None].astype(np.int32),
        q_final=np.tile(states[parts[0]], (1, k, 1)),
    )


def test_render_batch_keeps_motion_and_moves_p(cabinet, open_drawer):
    """The batch assembly: shapes and N kept, valid = engine valid & kept, T unchanged and the local
    translation recomputed for the moved p (Eq. 3), mesh-feature ablations only swap features."""
    _, lib, meta, drawer, _ = cabinet
    r_wc, eye = open_drawer["r_wc"], open_drawer["eye"]
    # A rotation about a vertical axis (like the door), in the camera frame, so t_L depends on p.
    motion = np.tile(np.eye(4, dtype=np.float32), (3, 1, 1))
    motion[:, :3, :3] = (r_wc.T @ Rotation.from_rotvec([0, 0, 0.3]).as_matrix() @ r_wc).astype(np.float32)
    motion[:, :3, 3] = np.float32([0.05, -0.02, 0.1])
    positions, parts = open_drawer["positions"], open_drawer["parts"]
    n = 256
    batch = _interaction(lib, open_drawer["states"], r_wc, eye, positions, parts, motion, n)
    camera = CameraConfig(height=240, width=320)
    visible = cloud_gap.engine_visibility(CameraConfig(height=64, width=64), PointCloudConfig(num_points=n))
    out, checks = cloud_gap.render_batch(batch, lib, meta.paths, camera, n, ablations=True, visible=visible)
    rendered = out["render"]
    assert rendered.cloud.xyz.shape == (1, n, 3) and rendered.mask.shape == (1, 3, n)
    np.testing.assert_array_equal(
        rendered.valid, [[True, False, False]]
    )  # hidden p dropped, invalid stays so
    np.testing.assert_array_equal(rendered.motion, batch.motion)
    p = rendered.position[0, 0]
    np.testing.assert_allclose(p, rendered.cloud.xyz[0, rendered.cloud_index[0, 0]])
    expected = motion[0, :3, 3] - (np.eye(3) - motion[0, :3, :3]) @ p
    np.testing.assert_allclose(rendered.local_translation[0, 0], expected, atol=1e-6)
    # The mask marks the drawer's points of the rendered cloud: their body is the drawer's.
    drawer_index = cabinet[0].body("link_0").id - 1
    np.testing.assert_array_equal(rendered.mask[0, 0], rendered.cloud.body[0] == drawer_index)
    assert checks["rotation_error_deg"][0] < 0.01 and checks["engine_miss"].shape == (1,)
    for name in ("mesh normals", "mesh normals + colours"):
        ablation = out[name]
        np.testing.assert_array_equal(ablation.cloud.xyz, rendered.cloud.xyz)
        np.testing.assert_array_equal(ablation.mask, rendered.mask)
        normals = ablation.cloud.normal[0]
        np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-5)
        assert np.all(np.sum(normals * ablation.cloud.xyz[0], axis=-1) <= 1e-6)  # facing the camera
    np.testing.assert_array_equal(out["mesh normals"].cloud.rgb, rendered.cloud.rgb)
    # The engine-style cloud of the render's visible mesh samples: on surfaces the (finer) render shows,
    # labelled by the samples' bodies, the hidden action dropped there too.
    mesh = out["mesh samples"]
    assert mesh.cloud.xyz.shape == (1, n, 3)
    np.testing.assert_array_equal(mesh.mask[0, 0], mesh.cloud.body[0] == drawer_index)
    np.testing.assert_array_equal(mesh.valid, [[True, False, False]])
    gap, _ = cKDTree(open_drawer["view"].points).query(mesh.cloud.xyz[0])
    assert np.percentile(gap, 99) < 0.01, np.percentile(gap, 99)
    # ... and restricted to what the engine's z-buffer shows too: a subset of the same pool samples.
    both = out["mesh samples, engine visibility too"]
    gap, _ = cKDTree(open_drawer["view"].points).query(both.cloud.xyz[0])
    assert np.percentile(gap, 99) < 0.01 and both.valid[0, 0]
    assert 0.0 <= checks["render_only_area"][0] < 0.5 and 0.0 <= checks["engine_only_area"][0] < 0.5
    assert not np.array_equal(out["mesh normals + colours"].cloud.rgb, rendered.cloud.rgb)


@pytest.mark.slow
def test_resimulate_at_the_engine_p_gives_the_engine_labels(cabinet):
    """Pulling again at the engine's own p and normal reproduces its labels (the relabelling's
    frames, kinematics and outcome code), and a pull moved onto the drawer's front keeps a slide."""
    import jax

    from mjx_iad.observe.camera import CameraConfig as Camera
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import to_device

    _, lib, _, drawer, _ = cabinet
    engine = Engine(EngineConfig(camera=Camera(height=64, width=64), cloud=PointCloudConfig(num_points=128)))
    device_lib = to_device(lib)
    batch = jax.device_get(engine.generate(jax.random.PRNGKey(3), device_lib, 4, 2))
    relabelled, checks = cloud_gap.resimulate(engine, device_lib, batch, batch)
    moving = checks["moving"]
    assert moving.sum() >= 4
    np.testing.assert_allclose(relabelled.motion[moving], batch.motion[moving], atol=1e-4)
    np.testing.assert_array_equal(relabelled.end_state, batch.end_state)
    np.testing.assert_allclose(
        relabelled.local_translation[moving], batch.local_translation[moving], atol=1e-4
    )
    assert checks["contact_difference_m"][moving].max() < 1e-4 and not checks["end_state_flip"].any()
    # A drawer action: its re-simulated motion is a pure translation (R = I) along the drawer's axis.
    slides = moving & (batch.part == drawer)
    assert slides.any()
    rot = relabelled.motion[slides][:, :3, :3]
    np.testing.assert_allclose(rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-5)
    axis_c = np.einsum("bji,j->bi", batch.camera_rotation, DRAWER_AXIS)[np.nonzero(slides)[0]]  # (A, 3)
    t = relabelled.motion[slides][:, :3, 3]
    np.testing.assert_allclose(np.linalg.norm(np.cross(t, axis_c), axis=-1), 0.0, atol=1e-4)
