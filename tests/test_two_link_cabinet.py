"""The unit-test cabinet: analytic kinematics of the drawer and the door, and C-MuJoCo suction pulls."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjx_iad.objects.storage import TWO_LINK, two_link_cabinet
from mjx_iad.sim.cpu import CpuSim
from tests.conftest import TWO_LINK as TWO_LINK_DIR

# Analytic description of assets/two_link_cabinet (see mjx_iad.objects.storage.two_link_cabinet).
FRONT_X = -TWO_LINK["depth"] / 2  # drawer front / carcass front plane, x = -0.25
DOOR_HINGE = np.array([FRONT_X - TWO_LINK["wall"], -TWO_LINK["width"] / 2])  # (x, y) of the vertical hinge line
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
    out = sim.act(_qpos(sim), body, np.array([FRONT_X, 0.1, 0.25]), np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]))
    assert abs(_joint(sim, out.qpos, "joint_0")) < 0.02 * TWO_LINK["drawer_travel"]
    assert out.peak_force <= sim.cfg.max_force * 1.05
