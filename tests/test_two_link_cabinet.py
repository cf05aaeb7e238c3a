"""The unit-test cabinet: analytic kinematics of the drawer and the door, and C-MuJoCo suction pulls."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjx_iad.objects.storage import TWO_LINK, two_link_cabinet
from mjx_iad.sim.cpu import CpuSim
from tests.conftest import TWO_LINK as TWO_LINK_DIR

# Analytic description of assets/two_link_cabinet (see mjx_iad.objects.storage.two_link_cabinet).
FRONT_X = -TWO_LINK["depth"] / 2  # drawer front / carcass front plane, x = -0.25
DOOR_HINGE = np.array(
    [FRONT_X - TWO_LINK["wall"], -TWO_LINK["width"] / 2]
)  # (x, y) of the vertical hinge line
DRAWER_AXIS = np.array([-1.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def model(two_link_model):
    return mujoco.MjModel.from_xml_path(str(two_link_model))


def _geom_rest_positions(m, body):
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
    return geoms, d.geom_xpos[geoms].copy(), d.geom_xmat[geoms].reshape(-1, 3, 3).copy()


def test_asset_is_what_the_generator_writes(tmp_path):
    two_link_cabinet().write(tmp_path / "c")
    for f in sorted(TWO_LINK_DIR.rglob("*")):
        if f.is_file():
            assert (tmp_path / "c" / f.relative_to(TWO_LINK_DIR)).read_bytes() == f.read_bytes(), f


def test_joints_and_ranges(model):
    drawer, door = model.joint("joint_0"), model.joint("joint_1")
    assert drawer.type[0] == mujoco.mjtJoint.mjJNT_SLIDE and door.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(drawer.range, [0, TWO_LINK["drawer_travel"]])
    np.testing.assert_allclose(door.range, [0, TWO_LINK["door_max_angle"]])


@pytest.mark.parametrize("q_drawer, q_door", [(0.0, 0.0), (0.1, 0.4), (0.35, 1.5707963), (0.2, 1.0)])
def test_kinematics_match_analytic(model, q_drawer, q_door):
    m = model
    drawer_body, door_body = m.body("link_0").id, m.body("link_1").id
    dg, dpos, dmat = _geom_rest_positions(m, drawer_body)
    hg, hpos, hmat = _geom_rest_positions(m, door_body)
    d = mujoco.MjData(m)
    d.qpos[m.jnt_qposadr[m.joint("joint_0").id]] = q_drawer
    d.qpos[m.jnt_qposadr[m.joint("joint_1").id]] = q_door
    mujoco.mj_kinematics(m, d)
    # Drawer: a pure translation along -x by q.
    np.testing.assert_allclose(d.geom_xpos[dg], dpos + q_drawer * DRAWER_AXIS, atol=1e-9)
    np.testing.assert_allclose(d.geom_xmat[dg].reshape(-1, 3, 3), dmat, atol=1e-9)
    # Door: a rotation by q about the vertical line through the hinge, opening outwards (-x).
    rz = Rotation.from_rotvec([0, 0, q_door]).as_matrix()
    anchor = np.array([DOOR_HINGE[0], DOOR_HINGE[1], 0.0])
    np.testing.assert_allclose(d.geom_xpos[hg], (hpos - anchor) @ rz.T + anchor, atol=1e-9)
    np.testing.assert_allclose(d.geom_xmat[hg].reshape(-1, 3, 3), rz @ hmat, atol=1e-9)
    if q_door > 0:  # outward: the door's free edge moves towards -x
        assert (d.geom_xpos[hg][:, 0] <= hpos[:, 0] + 1e-12).all()


@pytest.fixture(scope="module")
def sim(two_link_model):
    return CpuSim(two_link_model)


def _qpos(sim, **joints):
    q = sim.rest_qpos.copy()
    for name, value in joints.items():
        q[sim.model.jnt_qposadr[sim.model.joint(name).id]] = value
    return q


def _joint(sim, qpos, name):
    return qpos[sim.model.jnt_qposadr[sim.model.joint(name).id]]


@pytest.mark.parametrize("angle_deg", [0.0, 30.0])
def test_suction_pull_opens_drawer_by_projected_distance(sim, angle_deg):
    """Pull the drawer front 0.18 m along the opening axis (or 30 deg off it): it opens 0.18 cos(angle)."""
    m = sim.model
    body = m.body("link_0").id
    p = np.array([FRONT_X, 0.1, 0.25])  # on the drawer's front panel
    a = math.radians(angle_deg)
    u = np.array([-math.cos(a), math.sin(a), 0.0])
    out = sim.act(_qpos(sim), body, p, np.array([-1.0, 0, 0]), u)
    expected = 0.18 * math.cos(a)
    opened = _joint(sim, out.qpos, "joint_0")
    # The cup stops a moving drawer with a bounded force, so it may coast a little past the projection.
    assert opened == pytest.approx(expected, rel=0.03), opened
    assert not out.detached
    assert out.peak_force <= sim.cfg.max_force * 1.05


def test_suction_pull_opens_door_by_expected_angle(sim):
    """Pull a point 0.6 m from the hinge 0.18 m along the door's opening tangent: the cup ends at the
    point of the door's arc nearest the gripper, angle atan(0.18 / 0.6)."""
    m = sim.model
    body = m.body("link_1").id
    r = 0.6
    p = np.array([DOOR_HINGE[0], DOOR_HINGE[1] + r, -0.2])  # on the door's outer face
    out = sim.act(_qpos(sim), body, p, np.array([-1.0, 0, 0]), np.array([-1.0, 0, 0]))
    angle = _joint(sim, out.qpos, "joint_1")
    assert angle == pytest.approx(math.atan(0.18 / r), abs=0.02), angle
    # The drawer is not pulled; it only settles into its limit's margin (1e-4 of the range, plus speed).
    assert abs(_joint(sim, out.qpos, "joint_0")) < 2e-3 * TWO_LINK["drawer_travel"]


def test_pull_against_the_closed_end_does_not_move_the_drawer(sim):
    body = sim.model.body("link_0").id
    out = sim.act(
        _qpos(sim), body, np.array([FRONT_X, 0.1, 0.25]), np.array([-1.0, 0, 0]), np.array([1.0, 0, 0])
    )
    assert abs(_joint(sim, out.qpos, "joint_0")) < 0.02 * TWO_LINK["drawer_travel"]
    assert out.peak_force <= sim.cfg.max_force * 1.05


# ---------------------------------------------------------------------------------------------
# One success / end-state definition for the MJX labels and the C evaluation
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def outcome_setup(two_link_model, tmp_path_factory):
    """The normal cabinet and a twin whose door has a little play along its hinge (a 2-joint chain:
    hinge + slide of span 2 x 0.005 x size), their library, and an engine for the label path."""
    import jax

    from converters.urdf2mjcf import convert
    from mjx_iad import anomalies
    from mjx_iad.sim.interaction import Engine
    from mjx_iad.sim.library import build_library, to_device

    root = tmp_path_factory.mktemp("outcome")
    record = anomalies.inject(TWO_LINK_DIR, root / "loose_urdf", "loose", "link_1", 0.1)
    convert(root / "loose_urdf", root / "loose")
    folders = [str(two_link_model.parent), str(root / "loose")]
    lib, meta = build_library(folders)
    return (
        Engine(),
        jax.device_get(to_device(lib)),
        to_device(lib),
        meta,
        [CpuSim(Path(f) / "model.xml") for f in folders],
        record,
    )


def _outcome_actions(sim: CpuSim, record: dict | None):
    """(body, qpos0, p, n, u) actions: drawer and door pulls of several sizes and directions, pulls into the
    limits, and on the loose door a pull along the hinge from one end of the play to the other."""
    m = sim.model
    out = []
    for link, local_p, n_local in (
        ("link_0", np.array([FRONT_X, 0.1, 0.25]), [-1.0, 0, 0]),
        ("link_1", np.array([DOOR_HINGE[0], DOOR_HINGE[1] + 0.6, -0.2]), [-1.0, 0, 0]),
    ):
        body = m.body(link).id
        jnt = m.body_jntadr[body]
        xr, rr = sim.body_pose(sim.rest_qpos, body)
        local = rr.T @ (local_p - xr)
        lo, hi = m.jnt_range[jnt]
        for frac, u in (
            (0.0, [-1.0, 0, 0]),
            (0.0, [1.0, 0, 0]),
            (0.5, [-0.3, 0.2, 0.9]),
            (0.9, [-1.0, 0, 0]),
            (0.01, [0.0, 0.0, 1.0]),
            (0.5, [0.7, -0.7, 0.0]),
        ):
            qpos = sim.rest_qpos.copy()
            qpos[m.jnt_qposadr[jnt]] = lo + frac * (hi - lo)
            if record is not None and link == "link_1":  # start the play at the end opposite to u
                extra = m.joint(record["params"]["extra_joint"]).id
                d = mujoco.MjData(m)
                d.qpos[:] = qpos
                mujoco.mj_kinematics(m, d)
                up = float(np.dot(d.xaxis[extra], u)) > 0
                qpos[m.jnt_qposadr[extra]] = m.jnt_range[extra, 0 if up else 1]
            x, r = sim.body_pose(qpos, body)
            u = np.asarray(u) / np.linalg.norm(u)
            out.append((body, qpos, x + r @ local, r @ np.array(n_local), u))
    return out


def test_success_is_defined_once_for_mjx_labels_and_c_evaluation(outcome_setup):
    """The same C rollouts scored by the evaluation (C body poses) and by the engine's labels (template
    kinematics on the rolled-out slot values) agree; success reads the primary joint of a chain, not
    whichever joint moved most of its own span (the play of the loose door moves its whole span)."""
    import jax.numpy as jnp

    from mjx_iad import evaluation

    engine, host, lib, meta, sims, record = outcome_setup
    cfg = engine.cfg.outcome
    rows = []  # (object, part, q0 slots, q1 slots, p, C outcome)
    for o, sim in enumerate(sims):
        m = sim.model
        for body, qpos, p, n, u in _outcome_actions(sim, record if o == 1 else None):
            ref = sim.act(qpos, body, p, n, u)
            part = meta.part_links[o].index(m.body(body).name)
            joints = list(range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]))
            slots = list(np.flatnonzero(host.parts.active[o, part]))
            primary = joints[slots.index(host.parts.primary[o, part])]
            q0, q1 = np.zeros(len(engine.kinds)), np.zeros(len(engine.kinds))
            q0[slots], q1[slots] = qpos[m.jnt_qposadr[joints]], ref.qpos[m.jnt_qposadr[joints]]
            c = evaluation.action_outcome(sim, body, primary, qpos, ref.qpos, p, cfg)
            # The largest share of its own span that a NON-primary joint of the chain moved.
            secondary = max(
                (
                    abs(ref.qpos[m.jnt_qposadr[j]] - qpos[m.jnt_qposadr[j]])
                    / (m.jnt_range[j, 1] - m.jnt_range[j, 0])
                    for j in joints
                    if j != primary
                ),
                default=0.0,
            )
            rows.append((o, part, q0, q1, p, c, secondary))
    disp, success, end = (
        np.asarray(x)
        for x in engine.outcomes(
            lib,
            jnp.array([r[0] for r in rows]),
            jnp.array([r[1] for r in rows]),
            jnp.asarray(np.array([r[2] for r in rows]), jnp.float32),
            jnp.asarray(np.array([r[3] for r in rows]), jnp.float32),
            jnp.asarray(np.array([r[4] for r in rows]), jnp.float32),
        )
    )
    c_disp, c_success, c_end = (np.array(x) for x in zip(*[r[5] for r in rows], strict=True))
    np.testing.assert_allclose(disp, c_disp, atol=1e-5)
    np.testing.assert_array_equal(success, c_success)
    np.testing.assert_array_equal(end, c_end)
    # Both outcomes and end states occur, and the chain case that a per-joint definition would call a success.
    assert c_success.any() and not c_success.all() and c_end.any() and not c_end.all()
    chain = [
        i
        for i, r in enumerate(rows)
        if r[6] > cfg.success_range_fraction and c_disp[i] < cfg.success_displacement
    ]
    assert chain and not c_success[chain].any()
