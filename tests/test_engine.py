"""The batched MJX interaction engine on CPU: B states x K actions, labels against C MuJoCo, clouds, sampling."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from converters.urdf2mjcf import convert
from mjx_iad import evaluation, geometry
from mjx_iad.objects.registry import generate as generate_object
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.observe.camera import CameraConfig, backproject, eye_position, look_at, sample_camera
from mjx_iad.observe.pointcloud import PointCloudConfig, observe, systematic_sample
from mjx_iad.observe.render import RgbdRenderer
from mjx_iad.sim.cpu import CpuSim
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.kinematics import chain_pose
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

# Door and Safe have nested parts (a handle on a door), the others several independent ones.
CATEGORIES = ["Microwave", "Laptop", "Door", "Safe", "Oven"]
CFG = EngineConfig(camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=512))
# The other sampler: other parts at random states, and many static-point actions.
OTHER = dataclasses.replace(CFG, static_fraction=0.3, other_parts="random")
STATES, K = 8, 4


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


def rows(lib, objects):
    """A library of the same padded shapes whose objects are ``objects`` (reuses compiled functions)."""
    return jax.tree_util.tree_map(lambda x: x[np.asarray(objects)], lib)


@pytest.fixture(scope="module")
def engine():
    return Engine(CFG)


@pytest.fixture(scope="module")
def batch(engine, library):
    lib, _ = library
    return jax.device_get(engine.generate(jax.random.PRNGKey(0), lib, STATES, K))


@pytest.fixture(scope="module")
def two_link_batch(engine, library):
    """Every state on the two-link cabinet (object 0), default sampler."""
    lib, meta = library
    return jax.device_get(engine.generate(jax.random.PRNGKey(4), rows(lib, [0] * len(meta.names)), STATES, K))


@pytest.fixture(scope="module")
def other_batch(library):
    """The other-parts-random sampler on the two-link cabinet and the objects with nested parts."""
    lib, meta = library
    door, safe = meta.names.index("Door"), meta.names.index("Safe")
    objects = [0, door, safe, 0, door, safe]
    out = jax.device_get(Engine(OTHER).generate(jax.random.PRNGKey(5), rows(lib, objects), 12, K))
    return out, objects


@pytest.fixture(scope="module")
def sims():
    return {}  # object index -> CpuSim, filled lazily by sim_of


def sim_of(sims, meta, o) -> CpuSim:
    if o not in sims:
        sims[o] = CpuSim(Path(meta.paths[o]) / "model.xml", CFG.suction)
    return sims[o]


def part_joints(sim: CpuSim, meta, lib_host, o, part):
    """(body id, C joints of the part, their template slots)."""
    m = sim.model
    body = m.body(meta.part_links[o][part]).id
    joints = list(range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]))
    return body, joints, list(np.flatnonzero(lib_host.parts.active[o, part]))


def full_qpos(sim: CpuSim, meta, lib_host, o, part_states) -> np.ndarray:
    """C qpos of the object with every part at its (M, S) slot values."""
    qpos = sim.rest_qpos.copy()
    for j in range(int(lib_host.num_parts[o])):
        _, joints, slots = part_joints(sim, meta, lib_host, o, j)
        for jnt, s in zip(joints, slots, strict=True):
            qpos[sim.model.jnt_qposadr[jnt]] = part_states[j, s]
    return qpos


def body_poses(m: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    return d.xpos.copy(), d.xmat.reshape(-1, 3, 3).copy()


SIM_ROWS = STATES * K  # every simulate_actions call is padded to this many rows: one compilation


def simulate(engine, lib, obj, part, q0, p, n, u):
    """engine.simulate_actions on host arrays, padded to SIM_ROWS rows (repeating the first), trimmed back."""
    rows_in = len(obj)
    assert rows_in <= SIM_ROWS
    pad = np.r_[np.arange(rows_in), np.zeros(SIM_ROWS - rows_in, int)]
    args = [
        jnp.asarray(np.asarray(x)[pad], dt)
        for x, dt in (
            (obj, jnp.int32),
            (part, jnp.int32),
            (q0, jnp.float32),
            (p, jnp.float32),
            (n, jnp.float32),
            (u, jnp.float32),
        )
    ]
    out = jax.device_get(engine.simulate_actions(lib, *args))
    return jax.tree_util.tree_map(lambda x: x[:rows_in], out)


def c2w(b, i) -> np.ndarray:
    return np.asarray(geometry.make_transform(b.camera_rotation[i], b.camera_position[i]), np.float64)


def to_world(b, i, points_c) -> np.ndarray:
    return points_c @ b.camera_rotation[i].T + b.camera_position[i]


# ---------------------------------------------------------------------------------------------
# Format, compilation, shared states
# ---------------------------------------------------------------------------------------------


def test_heterogeneous_batches_compile_once(engine, library, batch):
    lib, meta = library
    assert len(np.unique(batch.object)) >= 4  # many objects in one batch
    engine.generate(jax.random.PRNGKey(1), lib, STATES, K)
    # Another library of the same padded shapes (objects in another order) reuses the compiled function.
    jax.block_until_ready(engine.generate(jax.random.PRNGKey(2), rows(lib, [3, 1, 0, 5, 2, 4]), STATES, K))
    assert engine.generate._cache_size() == 1


def test_outputs_are_finite_and_shaped(batch, library):
    lib, _ = library
    n, s, m = CFG.cloud.num_points, len(CFG.template.slots), lib.part_valid.shape[1]
    per_state = {
        "object": (STATES,),
        "state_part": (STATES,),
        "q_init": (STATES, s),
        "part_states": (STATES, m, s),
        "camera_rotation": (STATES, 3, 3),
        "camera_position": (STATES, 3),
    }
    per_action = {
        "position": (3,),
        "direction": (3,),
        "normal": (3,),
        "cloud_index": (),
        "motion": (4, 4),
        "local_rotation": (3, 3),
        "local_translation": (3,),
        "mask": (n,),
        "end_state": (),
        "success": (),
        "detached": (),
        "peak_force": (),
        "displacement": (),
        "valid": (),
        "part": (),
        "q_final": (s,),
    }
    for name, shape in per_state.items():
        assert getattr(batch, name).shape == shape, name
    for name, shape in per_action.items():
        assert getattr(batch, name).shape == (STATES, K, *shape), name
    assert batch.cloud.xyz.shape == (STATES, n, 3) and batch.cloud.features.shape == (STATES, n, 6)
    for name in ("object", "state_part", "cloud_index", "part"):
        assert getattr(batch, name).dtype == np.int32, name
    for leaf in jax.tree_util.tree_leaves(batch):
        if np.issubdtype(np.asarray(leaf).dtype, np.floating):
            assert np.isfinite(leaf).all()
    np.testing.assert_allclose(np.linalg.norm(batch.direction, axis=-1), 1, atol=1e-5)
    rot = batch.motion[..., :3, :3]
    np.testing.assert_allclose(
        rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-4
    )
    assert batch.valid.mean() > 0.7
    assert (batch.peak_force <= CFG.suction.max_force * 2).all()  # bounded (one-step spikes at limit impacts)
    moving = batch.part >= 0
    assert (batch.part[moving] == np.broadcast_to(batch.state_part[:, None], batch.part.shape)[moving]).all()


@pytest.mark.parametrize("which", ["default", "other_parts_random"])
def test_the_cloud_shows_the_sampled_state(which, batch, other_batch, library, sims):
    """Every cloud point is its pool point moved by its body's rigid motion to the state's joint values
    (``part_states``, all parts), computed by C MuJoCo's kinematics; the acted part's row is q_init."""
    lib, meta = library
    host = jax.device_get(lib)
    b, objects = (batch, list(range(len(meta.names)))) if which == "default" else other_batch
    away = 0  # non-acted parts away from rest
    for i in range(len(b.object)):
        o = objects[b.object[i]]
        sim = sim_of(sims, meta, o)
        states = b.part_states[i]
        np.testing.assert_array_equal(states[b.state_part[i]], b.q_init[i])
        rest = np.where(host.parts.active[o], host.parts.rest[o], 0.0)
        moved = np.abs(states - rest).max(axis=-1) > 1e-6  # (M,)
        moved[b.state_part[i]] = False
        away += moved.sum()
        sub = host.part_subtree[o]
        if which == "default":
            assert not moved.any()
        else:  # only parts nested neither above nor below the acted part are randomised
            acted = sub[b.state_part[i]]
            assert not (sub[moved] & acted).any()
        x0, r0 = body_poses(sim.model, sim.rest_qpos)
        x1, r1 = body_poses(sim.model, full_qpos(sim, meta, host, o, states))
        body = b.cloud.body[i] + 1
        p_rest = host.points[o][b.cloud.index[i]]
        local = np.einsum("nji,nj->ni", r0[body], p_rest - x0[body])
        expected = x1[body] + np.einsum("nij,nj->ni", r1[body], local)
        np.testing.assert_allclose(to_world(b, i, b.cloud.xyz[i]), expected, atol=2e-4)
    if which == "other_parts_random":
        assert away >= 4, away


def test_other_parts_compose_nested_motions(library, sims):
    """With other parts random, a part inside another randomised part (a handle on a door) is posed by
    the door's motion and its own: every pool point of the state against C MuJoCo's kinematics."""
    lib, meta = library
    host = jax.device_get(lib)
    door = meta.names.index("Door")
    engine = Engine(OTHER)
    num = 96
    states = jax.device_get(
        jax.jit(jax.vmap(lambda key: engine.sample_state(key, rows(lib, [door] * 6), K)))(
            jax.random.split(jax.random.PRNGKey(8), num)
        )
    )
    sim = sim_of(sims, meta, door)
    sub = host.part_subtree[door]
    rest = np.where(host.parts.active[door], host.parts.rest[door], 0.0)
    x0, r0 = body_poses(sim.model, sim.rest_qpos)
    nested = 0
    for i in range(num):
        moved = np.abs(states.part_states[i] - rest).max(axis=-1) > 1e-6
        moved[states.part[i]] = False
        nested += any(
            (sub[a] & sub[c]).any() for a in np.flatnonzero(moved) for c in np.flatnonzero(moved) if a != c
        )
        x1, r1 = body_poses(sim.model, full_qpos(sim, meta, host, door, states.part_states[i]))
        body = host.point_body[door] + 1
        local = np.einsum("nji,nj->ni", r0[body], host.points[door] - x0[body])
        expected = x1[body] + np.einsum("nij,nj->ni", r1[body], local)
        np.testing.assert_allclose(states.points[i], expected, atol=1e-4)
        np.testing.assert_allclose(
            states.normals[i],
            np.einsum("nij,nj->ni", r1[body] @ np.swapaxes(r0[body], 1, 2), host.normals[door]),
            atol=1e-4,
        )
    assert nested >= 3, nested


def test_pairs_of_one_state_share_its_start(two_link_batch, engine, library):
    """Each of a state's K actions starts from the state's q_init: replaying it from q_init reproduces
    q_final, and its point p lies on the state's posed part (its pool at q_init); the K points and
    directions of a state are distinct draws."""
    lib, meta = library
    b = two_link_batch
    host = jax.device_get(lib)
    moving = b.valid & (b.part >= 0)
    i, k = np.nonzero(moving)
    assert len(np.unique(i)) >= 3 and (np.bincount(i) >= 2).any()
    q0 = b.q_init[i]
    p = np.stack([to_world(b, s, b.position[s, a]) for s, a in zip(i, k, strict=True)])
    n = np.einsum("bij,bj->bi", b.camera_rotation[i], b.normal[i, k])
    u = np.einsum("bij,bj->bi", b.camera_rotation[i], b.direction[i, k])
    out = simulate(engine, lib, np.zeros(len(i)), b.part[i, k], q0, p, n, u)  # object 0: the two-link cabinet
    # The replay's p, n, u come back from the camera frame in float32 (~1e-6 m at 5 m) and the bounded
    # suction rollout amplifies that: 2.2e-5 on one of 93 joint values with jax 0.10.2 / numpy 2.4
    # (2026-12-22). A wrong start would be off by the sampled joint value itself (>= 1e-2).
    np.testing.assert_allclose(out.q, b.q_final[i, k], atol=1e-4)
    for state in np.unique(i):
        pts = b.position[state][moving[state]]
        dirs = b.direction[state][moving[state]]
        if len(pts) > 1:
            assert cKDTree(pts).query(pts, k=2)[0][:, 1].min() > 1e-6
            assert cKDTree(dirs).query(dirs, k=2)[0][:, 1].min() > 1e-6
    for j, (s, a) in enumerate(zip(i, k, strict=True)):
        part = b.part[s, a]
        params = jax.tree_util.tree_map(lambda x, part=part: x[0, part], host.parts)
        rest = np.where(params.active, params.rest, 0.0)
        motion = np.asarray(
            chain_pose(
                params.frame_pos, params.frame_quat, params.pos, params.axis, q0[j], engine.kinds
            ).transform()
        ) @ np.linalg.inv(
            np.asarray(
                chain_pose(
                    params.frame_pos, params.frame_quat, params.pos, params.axis, rest, engine.kinds
                ).transform()
            )
        )
        on_part = host.part_subtree[0, part][host.point_body[0]]
        posed = host.points[0][on_part] @ motion[:3, :3].T + motion[:3, 3]
        assert cKDTree(posed).query(p[j])[0] < 1e-4


def test_cloud_index_is_the_nearest_cloud_point(batch):
    for i in range(STATES):
        dist, _ = cKDTree(batch.cloud.xyz[i]).query(batch.position[i])
        ours = np.linalg.norm(batch.cloud.xyz[i][batch.cloud_index[i]] - batch.position[i], axis=-1)
        np.testing.assert_allclose(np.where(batch.valid[i], ours, dist), dist, atol=1e-6)
    assert (batch.cloud_index[~batch.valid] == 0).all()


# ---------------------------------------------------------------------------------------------
# K = 1 is the one-action-per-state sampler; the distribution of the pairs at any K
# ---------------------------------------------------------------------------------------------


def reference_pair(lib, cfg: EngineConfig, kinds, key):
    """The one-action-per-state sampler (release 0.1), written out from the paper's rules with the same key
    layout: key -> (state, observation, action) keys; state key -> object, part, static, q, rest, camera."""
    k = jax.random.split(key, 3)
    ks = jax.random.split(k[0], 6)
    obj = jax.random.randint(ks[0], (), 0, lib.points.shape[0])
    part = jax.random.randint(ks[1], (), 0, lib.num_parts[obj])
    static = jax.random.uniform(ks[2]) < cfg.static_fraction
    pp = jax.tree_util.tree_map(lambda x: x[obj, part], lib.parts)
    lo = jnp.where(pp.limited, pp.range[:, 0], -jnp.pi)
    hi = jnp.where(pp.limited, pp.range[:, 1], jnp.pi)
    random_q = jax.random.uniform(ks[3], lo.shape, minval=lo, maxval=hi)
    rest = jnp.where(pp.active, pp.rest, 0.0)
    q0 = jnp.where(pp.active & ~(jax.random.uniform(ks[4]) < cfg.rest_probability), random_q, rest)

    def pose(q):
        return chain_pose(pp.frame_pos, pp.frame_quat, pp.pos, pp.axis, q, kinds).transform()

    motion0 = pose(q0) @ geometry.inverse_transform(pose(rest))
    body = lib.point_body[obj]
    moving = lib.part_subtree[obj, part][body]
    points = jnp.where(moving[:, None], geometry.apply_transform(motion0, lib.points[obj]), lib.points[obj])
    normals = jnp.where(moving[:, None], lib.normals[obj] @ motion0[:3, :3].T, lib.normals[obj])
    r_wc, eye = sample_camera(ks[5], lib.center[obj], cfg.camera)
    cloud, visible = observe(k[1], points, normals, lib.rgb[obj], body, r_wc, eye, cfg.camera, cfg.cloud)
    ka, kb = jax.random.split(k[2])
    candidates = visible & jnp.where(static, lib.static_body[obj][body], moving)
    idx = systematic_sample(ka, candidates.astype(jnp.float32), 1)[0]
    p, n = points[idx], normals[idx]
    n = n * jnp.where(jnp.dot(eye - p, n) >= 0, 1.0, -1.0)
    u = jax.random.normal(kb, (3,))
    return dict(
        object=obj,
        part=jnp.where(static, -1, part),
        q_init=q0,
        camera_rotation=r_wc,
        camera_position=eye,
        xyz=cloud.xyz,
        position=(p - eye) @ r_wc,
        normal=n @ r_wc,
        direction=u / jnp.linalg.norm(u) @ r_wc,
        valid=candidates.any(),
    )


@pytest.mark.slow
def test_one_action_per_state_reproduces_the_single_action_sampler(engine, library):
    """At K = 1 the same keys give the same pairs as the one-action-per-state sampler (static share 0.3
    so both kinds of action occur)."""
    lib, _ = library
    cfg = dataclasses.replace(CFG, static_fraction=0.3)
    num = 16
    key = jax.random.PRNGKey(11)
    ours = jax.device_get(Engine(cfg).generate(key, lib, num, 1))
    ref = jax.device_get(
        jax.jit(jax.vmap(lambda k: reference_pair(lib, cfg, engine.kinds, k)))(jax.random.split(key, num))
    )
    for name in ("object", "part", "valid"):
        got = getattr(ours, name)
        np.testing.assert_array_equal(got.reshape(num, -1)[:, 0], ref[name], err_msg=name)
    for name in ("q_init", "camera_rotation", "camera_position"):
        np.testing.assert_array_equal(getattr(ours, name), ref[name], err_msg=name)
    np.testing.assert_array_equal(ours.cloud.xyz, ref["xyz"])
    for name in ("position", "normal", "direction"):
        np.testing.assert_allclose(getattr(ours, name)[:, 0], ref[name], atol=1e-6, err_msg=name)
    assert (ours.part == -1).any() and (ours.part >= 0).any()


def test_states_and_actions_keep_the_paper_distribution(engine, library):
    """At K = 16: objects and parts uniform, half the states at rest, the others uniform in range, 5% of
    the pairs static."""
    lib, _ = library
    host = jax.device_get(lib)
    num, k = 4096, 16

    def one(key):
        st = engine.sample_state(key, lib, k)
        return st.obj, st.part, st.static, st.q0

    obj, part, static, q0 = jax.device_get(
        jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(3), num))
    )
    assert static.shape == (num, k)
    assert abs(static.mean() - CFG.static_fraction) < 0.01
    assert stats.chisquare(np.bincount(obj, minlength=len(host.num_parts))).pvalue > 1e-3
    assert (part < host.num_parts[obj]).all()
    for o in np.unique(obj[host.num_parts[obj] > 1]):
        counts = np.bincount(part[obj == o], minlength=int(host.num_parts[o]))
        assert stats.chisquare(counts).pvalue > 1e-3, o
    params = jax.tree_util.tree_map(lambda x: x[obj, part], host.parts)
    primary = params.primary
    qk = q0[np.arange(num), primary]
    lo = params.range[np.arange(num), primary, 0]
    hi = params.range[np.arange(num), primary, 1]
    rest = params.rest[np.arange(num), primary]
    at_rest = np.abs(qk - rest) < 1e-7
    assert abs(at_rest.mean() - CFG.rest_probability) < 0.03
    limited = params.limited[np.arange(num), primary] & ~at_rest
    frac = (qk[limited] - lo[limited]) / (hi[limited] - lo[limited])
    assert stats.kstest(frac, "uniform").pvalue > 1e-3


# ---------------------------------------------------------------------------------------------
# Labels
# ---------------------------------------------------------------------------------------------


def test_local_form_matches_eq3(batch):
    """R_L = R, t_L = t - (I - R) p, and moving p by T equals moving it by the local form about p."""
    rot, t = batch.motion[..., :3, :3], batch.motion[..., :3, 3]
    p = batch.position
    np.testing.assert_allclose(batch.local_rotation, rot, atol=1e-6)
    expected = t - np.einsum("bkij,bkj->bki", np.eye(3) - rot, p)
    np.testing.assert_allclose(batch.local_translation, expected, atol=1e-5)
    moved = np.einsum("bkij,bkj->bki", rot, p) + t
    np.testing.assert_allclose(moved - p, batch.local_translation, atol=1e-5)  # local form: p + t_L


def test_mask_is_the_moving_bodies(batch, library):
    lib, _ = library
    subtree = np.asarray(lib.part_subtree)
    static_body = np.asarray(lib.static_body)
    for i in range(STATES):
        for k in range(K):
            o, part = batch.object[i], batch.part[i, k]
            moving = static_body[o] if part < 0 else subtree[o, part]
            np.testing.assert_array_equal(batch.mask[i, k], moving[batch.cloud.body[i]])


def test_static_points_get_the_identity(other_batch):
    b, _ = other_batch
    static = b.part < 0
    assert static.sum() >= 5
    np.testing.assert_allclose(
        b.motion[static], np.broadcast_to(np.eye(4), b.motion[static].shape), atol=1e-6
    )
    assert not b.success[static].any() and not b.end_state[static].any() and not b.detached[static].any()
    np.testing.assert_array_equal(
        b.q_final[static], np.broadcast_to(b.q_init[:, None], b.q_final.shape)[static]
    )
    np.testing.assert_array_equal(b.displacement[static], 0.0)


def moved_bodies(m: mujoco.MjModel, qpos: np.ndarray, joints) -> np.ndarray:
    """(nbody,) bool: bodies whose pose changes when ``joints`` move (C kinematics), the body-wise truth
    for the label mask."""
    x0, r0 = body_poses(m, qpos)
    q = qpos.copy()
    for j in joints:
        q[m.jnt_qposadr[j]] += 0.05
    x1, r1 = body_poses(m, q)
    return (np.abs(x1 - x0).max(axis=-1) > 1e-9) | (np.abs(r1 - r0).max(axis=(-1, -2)) > 1e-9)


def check_labels_against_c(b, objects, library, sims, cfg: EngineConfig) -> int:
    """Replay every valid action of a batch in C MuJoCo on the full object (every part at the state's
    values) and compare each label: the final joint values, the motion (world and camera frame), its local
    form, the mask, end state, success, detachment. Returns the number of moving actions checked."""
    lib, meta = library
    host = jax.device_get(lib)
    checked = 0
    for i, k in zip(*np.nonzero(b.valid), strict=True):
        o = objects[b.object[i]]
        sim = sim_of(sims, meta, o)
        m = sim.model
        qpos = full_qpos(sim, meta, host, o, b.part_states[i])
        part = b.part[i, k]
        if part < 0:  # static point: nothing moves; the mask is every body no joint moves
            static = ~moved_bodies(m, qpos, range(m.njnt))
            np.testing.assert_array_equal(b.mask[i, k], static[b.cloud.body[i] + 1])
            continue
        sub = host.part_subtree[o]
        if any(j != part and (sub[j] | ~sub[part]).all() for j in range(int(host.num_parts[o]))):
            # A part inside another part (a handle on a door): the engine holds the outer part at rest
            # (docs/engine.md), while C MuJoCo lets it move too, so C is not its reference.
            continue
        body, joints, slots = part_joints(sim, meta, host, o, part)
        p = to_world(b, i, b.position[i, k]).astype(np.float64)
        n = b.camera_rotation[i] @ b.normal[i, k]
        u = b.camera_rotation[i] @ b.direction[i, k]
        ref = sim.act(qpos, body, p, n.astype(np.float64), u.astype(np.float64))
        spans = np.array(
            [m.jnt_range[j, 1] - m.jnt_range[j, 0] if m.jnt_limited[j] else 2 * np.pi for j in joints]
        )
        q_c = ref.qpos[m.jnt_qposadr[joints]]
        err = np.abs(b.q_final[i, k, slots] - q_c)
        assert (err <= 1e-3 + 0.01 * spans).all(), (i, k, err)  # MJX float32 vs C float64 (fidelity report)
        assert bool(b.detached[i, k]) == ref.detached or err.max() > 1e-3, (i, k)
        # Motion of the part in the world, from C's body poses, against the camera-frame label.
        x0, r0 = sim.body_pose(qpos, body)
        x1, r1 = sim.body_pose(ref.qpos, body)
        motion_c = np.eye(4)
        motion_c[:3, :3], motion_c[:3, 3] = r1 @ r0.T, x1 - r1 @ r0.T @ x0
        cam = c2w(b, i)
        label_w = cam @ b.motion[i, k] @ np.linalg.inv(cam)
        lever = 1.0 + np.linalg.norm(x0) + np.linalg.norm(p)
        tol = 1e-4 + 2 * err.max() * lever
        np.testing.assert_allclose(label_w, motion_c, atol=tol)
        # Local form (Eq. 3) of C's motion in the camera frame.
        mc = np.linalg.inv(cam) @ motion_c @ cam
        p_c = b.position[i, k]
        np.testing.assert_allclose(
            b.local_translation[i, k], mc[:3, 3] - (np.eye(3) - mc[:3, :3]) @ p_c, atol=tol
        )
        # Mask: cloud points on the bodies that move with the part, by C kinematics.
        np.testing.assert_array_equal(b.mask[i, k], moved_bodies(m, qpos, joints)[b.cloud.body[i] + 1])
        # End state and success: the shared definition on C's result, unless C and MJX straddle a threshold.
        primary = joints[slots.index(host.parts.primary[o, part])]
        disp, success, end = evaluation.action_outcome(sim, body, primary, qpos, ref.qpos, p, cfg.outcome)
        q_p = ref.qpos[m.jnt_qposadr[primary]]
        lo, hi = m.jnt_range[primary]
        span = hi - lo if m.jnt_limited[primary] else 2 * np.pi
        near_end = min(abs(q_p - lo), abs(hi - q_p)) - cfg.outcome.end_state_tolerance * span
        if abs(near_end) > 2 * err.max() + 1e-6:
            assert bool(b.end_state[i, k]) == end, (i, k)
        moved_q = abs(q_p - qpos[m.jnt_qposadr[primary]]) - cfg.outcome.success_range_fraction * span
        if abs(disp - cfg.outcome.success_displacement) > tol and abs(moved_q) > 2 * err.max() + 1e-6:
            assert bool(b.success[i, k]) == success, (i, k)
        np.testing.assert_allclose(b.displacement[i, k], disp, atol=tol)
        checked += 1
    return checked


def test_labels_of_k_actions_match_c_mujoco_on_the_two_link_cabinet(two_link_batch, library, sims):
    b = two_link_batch
    checked = check_labels_against_c(b, [0] * len(library[1].names), library, sims, CFG)
    assert checked >= 15
    assert b.success.any() and (b.valid & ~b.success & (b.part >= 0)).any()  # both outcomes occur
    assert b.end_state.any()


def test_other_parts_random_keeps_the_acted_part_labels(other_batch, library, sims):
    """With the other parts at random states, every label still matches C MuJoCo run with those parts
    where the observation shows them (the action's physics does not depend on them)."""
    b, objects = other_batch
    assert check_labels_against_c(b, objects, library, sims, OTHER) >= 10


def test_labels_match_the_two_link_cabinet_analytically(engine, two_link_batch, library):
    """World-frame motion from the camera-frame label equals the analytic drawer / door motion."""
    _, meta = library
    b = two_link_batch
    hinge = np.array([-TWO_LINK["depth"] / 2 - TWO_LINK["wall"], -TWO_LINK["width"] / 2, 0.0])
    checked = 0
    for i, k in zip(*np.nonzero(b.part >= 0), strict=True):
        motion_w = c2w(b, i) @ b.motion[i, k] @ np.linalg.inv(c2w(b, i))
        link = meta.part_links[0][b.part[i, k]]
        dq = b.q_final[i, k] - b.q_init[i]
        expected = np.eye(4)
        if link == "link_0":  # drawer: slide along -x (template slot 0)
            expected[:3, 3] = [-dq[0], 0, 0]
        else:  # door: rotation about the hinge line (slot 1)
            r = np.asarray(geometry.axis_angle_to_mat(jnp.array([0.0, 0, 1]), dq[1]))
            expected[:3, :3], expected[:3, 3] = r, hinge - r @ hinge
        np.testing.assert_allclose(motion_w, expected, atol=2e-4)
        checked += 1
    assert checked >= 10


def test_joint_aligned_actions_follow_the_two_link_joints(engine, library):
    """``joint_fraction`` = 1: every part action pulls along the analytic joint velocity at p (the
    drawer's -x slide, the door's tangent about its z hinge), either sign, with ``joint_noise`` of
    spread (none at 0), and such pulls move the part more than the paper's uniform ones from the
    same states and points (C-free: the engine's own rollouts, one compiled shape)."""
    lib, meta = library
    two_link = rows(lib, [0] * len(meta.names))
    hinge = np.array([-TWO_LINK["depth"] / 2 - TWO_LINK["wall"], -TWO_LINK["width"] / 2, 0.0])
    links = meta.part_links[0]

    def sample(eng, num=128):
        def one(key):
            st = eng.sample_state(key, two_link, K)
            cloud, visible = eng.observe(jax.random.fold_in(key, 1), two_link, st)
            a = eng.choose_actions(jax.random.fold_in(key, 2), st, visible)
            return st.part, st.q0, a

        return jax.device_get(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(11), num)))

    def angles(part, a):
        """Angle (deg) of each part action's u to the nearer of +-v, v the analytic joint velocity."""
        sel = ~a.static & a.valid  # (num, K)
        p, u = a.position[sel], a.direction[sel]  # (A, 3) world
        drawer = np.array([links[i] == "link_0" for i in np.broadcast_to(part[:, None], sel.shape)[sel]])
        v = np.where(drawer[:, None], [[-1.0, 0.0, 0.0]], np.cross([0.0, 0.0, 1.0], p - hinge))
        lever = np.linalg.norm(v, axis=1)
        cos = np.sum(u * v, axis=1) / np.maximum(lever, 1e-12)
        angle = np.degrees(np.arccos(np.clip(np.abs(cos), 0, 1)))
        # within 1 mm of the hinge line the joint barely moves p and u stays uniform
        return angle[lever > 2e-3], np.sign(cos)[lever > 2e-3], sel

    exact = dataclasses.replace(CFG, joint_fraction=1.0, joint_noise=0.0)
    part, _, a = sample(Engine(exact))
    angle, sign, _ = angles(part, a)
    assert len(angle) > 300 and angle.max() < 0.1
    assert stats.binomtest(int((sign > 0).sum()), len(sign)).pvalue > 1e-3  # open and close alike
    noisy = dataclasses.replace(CFG, joint_fraction=1.0)
    part, q0, a = sample(Engine(noisy))
    angle, _, sel = angles(part, a)
    # |g_perp| of a 0.3-std Gaussian is Rayleigh: median 0.35, i.e. about 19 deg off the joint
    assert 14 < np.median(angle) < 25
    part_u, _, uniform = sample(engine)  # the module's engine: CFG, the paper's sampler
    np.testing.assert_array_equal(part_u, part)  # same states, points and normals; only u differs
    np.testing.assert_allclose(uniform.position, a.position)
    assert np.median(angles(part_u, uniform)[0]) > 45
    idx = np.argwhere(sel)[:SIM_ROWS]  # (32, 2) part actions
    obj = np.zeros(len(idx), int)
    acted = part[idx[:, 0]]

    def displacement(actions):
        p, n, u = (getattr(actions, f)[idx[:, 0], idx[:, 1]] for f in ("position", "normal", "direction"))
        out = simulate(engine, lib, obj, acted, q0[idx[:, 0]], p, n, u)
        moved, _, _ = engine.outcomes(
            lib, jnp.asarray(obj), jnp.asarray(acted), jnp.asarray(q0[idx[:, 0]]), out.q, jnp.asarray(p)
        )
        return np.asarray(moved)

    along, random = displacement(a), displacement(uniform)
    assert np.median(along) > 2 * np.median(random) and np.median(along) > 0.03
    for bad in ({"joint_fraction": 1.5}, {"joint_fraction": -0.1}, {"joint_noise": -1.0}):
        with pytest.raises(ValueError, match=f"EngineConfig.{next(iter(bad))}"):
            dataclasses.replace(CFG, **bad)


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
    obj, part = jnp.zeros(3, jnp.int32), jnp.full(3, drawer)
    out = simulate(engine, lib, obj, part, q0, p, n, u)
    tol = CFG.outcome.end_state_tolerance * travel
    assert out.q[0, 0] <= tol and out.q[1, 0] >= travel - tol
    assert tol < out.q[2, 0] < travel - tol
    # The labels' definition flags exactly these:
    _, _, end = jax.device_get(engine.outcomes(lib, obj, part, jnp.asarray(q0), out.q, jnp.asarray(p)))
    np.testing.assert_array_equal(end, [True, True, False])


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
            local = (
                np.array([0.0, rng.uniform(0.05, 0.6), rng.uniform(-0.1, 0.1)])
                if link == "link_1"
                else np.array([0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)])
            )
            u = rng.normal(size=3)
            cases.append(
                (
                    part,
                    slot,
                    q,
                    qpos,
                    body,
                    x + r @ local,
                    np.array([-1.0, 0, 0]) @ r.T,
                    u / np.linalg.norm(u),
                )
            )
    s = len(CFG.template.slots)
    q0 = np.zeros((len(cases), s), np.float32)
    for i, c in enumerate(cases):
        q0[i, c[1]] = c[2]
    out = simulate(
        engine,
        lib,
        np.zeros(len(cases)),
        [c[0] for c in cases],
        q0,
        [c[5] for c in cases],
        [c[6] for c in cases],
        [c[7] for c in cases],
    )
    for i, (_, slot, _, qpos, body, p, n, u) in enumerate(cases):
        ref = sim.act(qpos, body, p, n, u)
        q_c = ref.qpos[m.jnt_qposadr[m.body_jntadr[body]]]
        assert abs(out.q[i, slot] - q_c) < 1e-3, (i, out.q[i, slot], q_c)
        assert bool(out.detached[i]) == ref.detached
        others = [j for j in range(s) if j != slot]
        assert np.abs(out.q[i, others]).max() == 0.0  # unused template slots never move


# ---------------------------------------------------------------------------------------------
# Import noise
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("warp", ["absent", "broken"])
def test_importing_the_engine_prints_no_absent_warp_noise(warp, tmp_path):
    """MJX's optional Warp backend is absent by design: importing the engine prints nothing about it. A
    broken warp install is a real problem and its message still shows."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if warp == "broken":
        (tmp_path / "warp").mkdir()
        (tmp_path / "warp" / "__init__.py").write_text("raise ImportError('warp needs libcuda.so')\n")
        env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), env.get("PYTHONPATH", "")])
    out = subprocess.run(
        [sys.executable, "-c", "import mjx_iad.sim.interaction"],
        env=env,
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    if warp == "absent":
        assert "Failed to import" not in out.stdout + out.stderr
    else:
        assert "Failed to import warp: warp needs libcuda.so" in out.stdout


# ---------------------------------------------------------------------------------------------
# Observation
# ---------------------------------------------------------------------------------------------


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
            cloud, _ = observe(
                jax.random.PRNGKey(0),
                lib.points[0],
                lib.normals[0],
                lib.rgb[0],
                lib.point_body[0],
                r_wc,
                eye,
                cam,
                PointCloudConfig(num_points=2048),
            )
            frame = renderer.render(d, np.asarray(center), az, alt)
            ref = np.asarray(backproject(jnp.asarray(frame.depth), cam)).reshape(-1, 3)
            ref = ref[np.isfinite(ref).all(axis=1)]
            ours = np.asarray(cloud.xyz)
            d_ours, _ = cKDTree(ref).query(ours)
            d_ref, _ = cKDTree(ours).query(ref)
            pixel = cam.distance / cam.focal  # ~ one pixel's footprint at the object, metres
            assert d_ours.mean() < 1.0 * pixel and np.percentile(d_ours, 95) < 3 * pixel, (az, d_ours.mean())
            assert d_ref.mean() < 1.5 * pixel and np.percentile(d_ref, 95) < 4 * pixel, (az, d_ref.mean())
