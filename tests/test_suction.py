"""Suction physics fidelity: parts stay within their limits, the cup's force is bounded, MJX agrees with C."""

from __future__ import annotations

import dataclasses
import shutil

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from converters.urdf2mjcf import convert
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.sim import kinematics, suction
from mjx_iad.sim.cpu import CpuSim
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device
from mjx_iad.sim.suction import SuctionConfig
from mjx_iad.sim.template import TemplateConfig, slot_kinds, template_model
from tests.conftest import TWO_LINK as TWO_LINK_DIR

FRONT = -TWO_LINK["depth"] / 2
HINGE_X, HINGE_Y = FRONT - TWO_LINK["wall"], -TWO_LINK["width"] / 2
WIDTH = TWO_LINK["width"]


def limit_actions(sim: CpuSim, rng: np.random.Generator, per_case: int = 3):
    """Actions that drive the drawer and the door into both limits, at lever arms from 2 cm to the width.

    Returns (body, joint, qpos0, p, n, u) tuples. Directions are the part's own motion direction at the
    contact (towards the limit), perturbed by up to ~35 degrees.
    """
    m = sim.model
    out = []
    for link in ("link_0", "link_1"):
        body = m.body(link).id
        jnt = m.body_jntadr[body]
        lo, hi = m.jnt_range[jnt]
        for lever in np.linspace(0.02, WIDTH - 0.01, 6):
            for start, sign in (
                (lo, -1.0),
                (lo + 0.1 * (hi - lo), -1.0),
                (hi - 0.1 * (hi - lo), 1.0),
                (hi, 1.0),
            ):
                qpos = sim.rest_qpos.copy()
                qpos[m.jnt_qposadr[jnt]] = start
                x, r = sim.body_pose(qpos, body)
                rx, rr = sim.body_pose(sim.rest_qpos, body)
                if link == "link_0":  # a point on the drawer front, `lever` from its left edge
                    local = rr.T @ (np.array([FRONT, -WIDTH / 2 + 0.02 + lever * 0.95, 0.3]) - rx)
                    motion = np.array([-1.0, 0, 0])  # opening direction of the drawer
                else:  # a point on the door face, `lever` from the hinge
                    local = rr.T @ (np.array([HINGE_X, HINGE_Y + lever, -0.2]) - rx)
                    motion = r @ np.array([-1.0, 0, 0])  # the door face's opening direction now
                p = x + r @ local
                n = r @ np.array([-1.0, 0, 0])
                for _ in range(per_case):
                    u = sign * motion + rng.normal(size=3) * 0.35
                    out.append((body, jnt, qpos, p, n, u / np.linalg.norm(u)))
    return out


def overshoot(sim: CpuSim, jnt: int, trace: np.ndarray) -> float:
    lo, hi = sim.model.jnt_range[jnt]
    q = trace[:, sim.model.jnt_qposadr[jnt]]
    return max(0.0, (lo - q).max(), (q - hi).max()) / (hi - lo)


@pytest.fixture(scope="module")
def sim(two_link_model):
    return CpuSim(two_link_model)


@pytest.fixture(scope="module")
def actions(sim):
    return limit_actions(sim, np.random.default_rng(0))


def _check_overshoot(sim, actions):
    over = np.array([overshoot(sim, j, sim.act(q, b, p, n, u).qpos_trace) for b, j, q, p, n, u in actions])
    return np.percentile(over, 99), over.max()


def test_parts_stay_within_their_limits(sim, actions):
    p99, worst = _check_overshoot(sim, actions)
    assert p99 <= 0.02 and worst <= 0.05, (p99, worst)


def test_solver_limits_alone_hold_drawer_and_door(two_link_model, actions):
    """Without the exact stop projection, the tuned soft limits already meet the targets on these parts."""
    soft = CpuSim(two_link_model, dataclasses.replace(SuctionConfig(), project_limits=False))
    p99, worst = _check_overshoot(soft, actions)
    assert p99 <= 0.02 and worst <= 0.05, (p99, worst)


def test_force_is_bounded(sim, actions):
    peaks = np.array([sim.act(q, b, p, n, u).peak_force for b, _, q, p, n, u in actions])
    assert peaks.max() <= sim.cfg.max_force * 1.002, peaks.max()
    assert peaks.max() >= 0.9 * sim.cfg.max_force  # limit pulls do saturate the cup


@pytest.fixture(scope="module")
def jammed_model(tmp_path_factory):
    """The two-link cabinet with both joints locked at 0 (lower == upper in the URDF)."""
    src = tmp_path_factory.mktemp("jammed") / "cabinet"
    shutil.copytree(TWO_LINK_DIR, src)
    urdf = src / "mobility.urdf"
    urdf.write_text(
        urdf.read_text()
        .replace('upper="0.35"', 'upper="0"')
        .replace('upper="1.5707963267948966"', 'upper="0"')
    )
    out = src.parent / "mjcf"
    convert(src, out)
    return out / "model.xml"


def test_jammed_part_does_not_move_and_force_stays_under_the_bound(jammed_model):
    sim = CpuSim(jammed_model)
    rng = np.random.default_rng(1)
    m = sim.model
    for link in ("link_0", "link_1"):
        body = m.body(link).id
        x, r = sim.body_pose(sim.rest_qpos, body)
        for _ in range(12):
            p = x + r @ np.array([0.0, rng.uniform(0.02, 0.6), rng.uniform(-0.1, 0.1)])
            u = rng.normal(size=3)
            out = sim.act(sim.rest_qpos.copy(), body, p, np.array([-1.0, 0, 0]), u / np.linalg.norm(u))
            assert np.abs(out.qpos_trace - sim.rest_qpos).max() < 1e-5
            assert out.peak_force <= sim.cfg.max_force


def test_cup_detaches_when_the_part_cannot_follow(sim):
    """A pull straight sideways on the closed drawer stretches the cup past its limit: it lets go."""
    body = sim.model.body("link_0").id
    out = sim.act(
        sim.rest_qpos.copy(),
        body,
        np.array([FRONT, 0.1, 0.3]),
        np.array([-1.0, 0, 0]),
        np.array([0.0, 1.0, 0.0]),
    )
    assert out.detached
    assert (out.force_trace[-5:] == 0).all()  # after detaching the cup applies nothing
    assert out.peak_force <= sim.cfg.max_force


# ---------------------------------------------------------------------------------------------
# MJX against C: one library (the cabinet and the spinners) and one batch size, so one compile
# ---------------------------------------------------------------------------------------------

MJX_BATCH = 36


@pytest.fixture(scope="module")
def engine():
    return Engine(EngineConfig())


@pytest.fixture(scope="module")
def mjx_library(two_link_model, spinners):
    lib, meta = build_library(
        [str(two_link_model.parent), str(spinners.parent)], LibraryConfig(num_points=1024)
    )
    return to_device(lib), meta


def simulate_mjx(engine, mjx_library, obj: int, sim: CpuSim, cases):
    """MJX rollouts of C-style actions (body, joint, qpos, p, n, u) on object ``obj`` of the library,
    padded to MJX_BATCH. Returns the Rollout (leading axis: the cases) and each case's template slot."""
    lib, meta = mjx_library
    m = sim.model
    s = len(engine.cfg.template.slots)
    kinds = ["hinge" if k == 0 else "slide" for k in engine.kinds]
    part, slot = [], []
    q0 = np.zeros((MJX_BATCH, s), np.float32)
    for i, (b, j, q, *_) in enumerate(cases):
        part.append(meta.part_links[obj].index(m.body(b).name))
        slot.append(kinds.index("slide" if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_SLIDE else "hinge"))
        q0[i, slot[i]] = q[m.jnt_qposadr[j]]
    pad = MJX_BATCH - len(cases)
    assert pad >= 0

    def column(k):
        x = np.array([c[k] for c in cases], np.float32)
        return jnp.asarray(np.concatenate([x, np.repeat(x[:1], pad, axis=0)]))

    out = engine.simulate_actions(
        lib,
        jnp.full(MJX_BATCH, obj, jnp.int32),
        jnp.array(part + part[:1] * pad),
        jnp.asarray(q0),
        column(3),
        column(4),
        column(5),
    )
    return jax.device_get(out), slot


@pytest.mark.slow  # compiles the engine (~40 s on 2 cores), shared with the spinner test
def test_mjx_agrees_with_c_on_limit_actions(two_link_model, sim, actions, engine, mjx_library):
    sel = actions[::4]
    out, slot = simulate_mjx(engine, mjx_library, 0, sim, sel)
    bound = sim.cfg.max_force
    for i, (b, j, q, p, n, u) in enumerate(sel):
        ref = sim.act(q, b, p, n, u)
        qc = ref.qpos_trace[:, sim.model.jnt_qposadr[j]]
        np.testing.assert_allclose(out.q_trace[i, :, slot[i]], qc, atol=1e-3)
        assert bool(out.detached[i]) == ref.detached
        # The cup force: the same formula in both (suction.cup_command), within the bound, and what
        # C's solver realised in the weld's own constraint rows (selected by type and id).
        np.testing.assert_allclose(out.force_trace[i], ref.force_trace, atol=0.01 * bound)
        assert out.force_trace[i].max() <= 1.05 * bound
        assert np.abs(ref.force_trace - ref.weld_force_trace).max() <= 0.04 * bound
        assert ref.weld_force_trace.max() <= 1.05 * bound
        assert out.invweight[i] == pytest.approx(ref.invweight, rel=1e-4)


# ---------------------------------------------------------------------------------------------
# Parts that spin about their own centre of mass (wheels, knobs, rockers)
# ---------------------------------------------------------------------------------------------

# A base with a wheel (2 kg, radius 0.1 m, continuous), a knob (0.1 kg, radius 3 cm, continuous,
# axis out of the front face) and a rocker switch (limited to +-0.3 rad), each hinged through its
# own centre of mass: MuJoCo's body_invweight0[., 0] of all three is 0. Inertias are the solids'
# (cylinder: m r^2 / 2 about its axis; box: m (a^2 + c^2) / 12), above the converter's floors.
SPINNERS_URDF = """<?xml version="1.0" ?>
<robot name="spinners">
  <link name="base">
    <visual><geometry><box size="0.3 1.2 0.3"/></geometry></visual>
    <inertial><mass value="10"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>
  </link>
  <link name="wheel">
    <visual><geometry><cylinder radius="0.1" length="0.04"/></geometry></visual>
    <inertial><mass value="2"/>
      <inertia ixx="0.005266667" ixy="0" ixz="0" iyy="0.005266667" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="knob">
    <visual><origin rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.03" length="0.02"/></geometry>
    </visual>
    <inertial><mass value="0.1"/>
      <inertia ixx="0.000045" ixy="0" ixz="0" iyy="0.0000258" iyz="0" izz="0.0000258"/></inertial>
  </link>
  <link name="rocker">
    <visual><geometry><box size="0.03 0.05 0.08"/></geometry></visual>
    <inertial><mass value="0.05"/><inertia ixx="0.0000370833" ixy="0" ixz="0" iyy="0.0000304167" iyz="0"
      izz="0.0000141667"/></inertial>
  </link>
  <joint name="wheel_joint" type="continuous">
    <origin xyz="0 -0.8 0"/><axis xyz="0 0 1"/><parent link="base"/><child link="wheel"/>
    <dynamics damping="0.01"/>
  </joint>
  <joint name="knob_joint" type="continuous">
    <origin xyz="-0.16 0.3 0"/><axis xyz="-1 0 0"/><parent link="base"/><child link="knob"/>
    <dynamics damping="0.0001"/>
  </joint>
  <joint name="rocker_joint" type="revolute">
    <origin xyz="-0.16 -0.3 0"/><axis xyz="0 1 0"/><parent link="base"/><child link="rocker"/>
    <limit lower="-0.3" upper="0.3" effort="1" velocity="1"/>
    <dynamics damping="0.0001"/>
  </joint>
</robot>
"""

# name -> (link, contact point and outward normal in the link frame, start angle, inertia about the
# axis kg m^2, damping N m s/rad, range): tangential pulls (along the contact point's circle)
SPIN_CASES = {
    "wheel_tread": ("wheel", (-0.1, 0.0, 0.0), (-1.0, 0.0, 0.0), 0.0, 0.01, 0.01, (-np.inf, np.inf)),
    "wheel_face": ("wheel", (-0.05, 0.03, 0.02), (0.0, 0.0, 1.0), 0.0, 0.01, 0.01, (-np.inf, np.inf)),
    "knob_face": ("knob", (-0.01, 0.0, 0.02), (-1.0, 0.0, 0.0), 0.0, 4.5e-5, 1e-4, (-np.inf, np.inf)),
    "rocker_face": ("rocker", (-0.015, 0.0, 0.03), (-1.0, 0.0, 0.0), -0.3, 3.04167e-5, 1e-4, (-0.3, 0.3)),
}


@pytest.fixture(scope="module")
def spinners(tmp_path_factory):
    src = tmp_path_factory.mktemp("spinners") / "urdf"
    src.mkdir()
    (src / "mobility.urdf").write_text(SPINNERS_URDF)
    out = src.parent / "mjcf"
    convert(src, out)
    return out / "model.xml"


@pytest.fixture(scope="module")
def spin_sim(spinners):
    return CpuSim(spinners)


def spin_action(sim: CpuSim, name: str):
    """(body, joint, qpos, p, n, u, anchor, axis) of a case: u is the contact point's direction of motion."""
    link, local_p, local_n, theta0, *_ = SPIN_CASES[name]
    m = sim.model
    body = m.body(link).id
    jnt = m.body_jntadr[body]
    qpos = sim.rest_qpos.copy()
    qpos[m.jnt_qposadr[jnt]] = theta0
    x, r = sim.body_pose(qpos, body)
    p, n = x + r @ np.array(local_p), r @ np.array(local_n)
    anchor, axis = x + r @ m.jnt_pos[jnt], r @ m.jnt_axis[jnt]
    u = np.cross(axis, p - anchor)
    return body, jnt, qpos, p, n, u / np.linalg.norm(u), anchor, axis


def reference_spin(cfg: SuctionConfig, name: str, anchor, axis, p, n, u, substeps: int = 100):
    """The angle trace (T,) of a rigid hinge pulled by the ideal bounded cup, integrated 100x finer.

    Analytic rigid-body dynamics, I theta'' = axis . ((c - anchor) x F) - damping theta', with F the
    cup law of docs/engine.md evaluated on this state: a spring-damper between the gripper path and
    the contact point, 10x softer across the cup axis, clipped to the bound, with gains from the
    effective inverse weight r^2 / (3 I) at lever r; it lets go for good beyond ``stretch``; the
    range is an inelastic stop. No MuJoCo. Returns (theta trace at the engine's steps, detached, peak |F|).
    """
    _, _, _, theta0, inertia, damping, (lo, hi) = SPIN_CASES[name]
    lever = np.linalg.norm(np.cross(axis, p - anchor))
    w = lever**2 / (3 * inertia)
    tc, dr, d = cfg.weld_solref[0], cfg.weld_solref[1], cfg.weld_solimp[1]
    stiffness, damper = 1 / ((1 - d) * w * tc**2 * dr**2), 2 / ((1 - d) * w * tc)
    h = cfg.timestep / substeps
    # The commanded gripper path is the engine's input: g_k held during step k, its velocity the difference.
    path = suction.gripper_path(p, u, cfg, xp=np)  # (T, 3)
    theta, omega, attached, peak, trace = theta0, 0.0, True, 0.0, []
    for k in range(cfg.num_steps * substeps):
        step = k // substeps
        g = path[step]
        vg = (g - (path[step - 1] if step > 0 else p)) / cfg.timestep
        rot = Rotation.from_rotvec(axis * (theta - theta0)).as_matrix()
        c, cup_axis = anchor + rot @ (p - anchor), rot @ n
        vc = omega * np.cross(axis, c - anchor)
        attached = attached and np.linalg.norm(g - c) <= cfg.stretch
        torque = 0.0
        if attached:
            f = stiffness * (g - c) + damper * (vg - vc)
            along = (f @ cup_axis) * cup_axis
            f = along + cfg.lateral_stiffness * (f - along)
            f *= min(1.0, cfg.max_force / np.linalg.norm(f)) if np.linalg.norm(f) > 0 else 1.0
            peak = max(peak, np.linalg.norm(f))
            torque = axis @ np.cross(c - anchor, f)
        omega = (omega + h * torque / inertia) / (1 + h * damping / inertia)  # implicit damping, as Euler
        theta += h * omega
        if not lo <= theta <= hi:
            theta, omega = np.clip(theta, lo, hi), 0.0
        if (k + 1) % substeps == 0:
            trace.append(theta)
    return np.array(trace), not attached, peak


def _check_spin(
    name: str, theta, detached: bool, peak: float, ref, ref_detached: bool, ref_peak: float, bound
):
    theta0 = SPIN_CASES[name][3]
    turned, predicted = theta[-1] - theta0, ref[-1] - theta0
    assert abs(predicted) > 0.25  # every case turns a lot
    assert turned == pytest.approx(predicted, rel=0.05), (name, turned, predicted)
    # The whole trace follows the prediction up to the engine's time discretisation: the cup force is
    # held over each 10 ms step (a light rocker swings ~12% of its travel ahead mid-way; 2.4% at dt / 4).
    assert np.abs(theta - ref).max() <= 0.15 * abs(predicted) + 0.01, (name, np.abs(theta - ref).max())
    assert detached == ref_detached
    assert peak == pytest.approx(ref_peak, rel=0.05) and peak <= 1.05 * bound


@pytest.mark.parametrize("name", sorted(SPIN_CASES))
def test_part_spinning_about_its_com_turns_as_the_torque_predicts_in_c(spin_sim, name):
    body, jnt, qpos, p, n, u, anchor, axis = spin_action(spin_sim, name)
    out = spin_sim.act(qpos, body, p, n, u)
    ref, ref_detached, ref_peak = reference_spin(spin_sim.cfg, name, anchor, axis, p, n, u)
    inertia = SPIN_CASES[name][4]
    assert spin_sim.model.body_invweight0[body, 0] < 1e-9  # MuJoCo's COM-based weight: nothing to pull on
    lever = np.linalg.norm(np.cross(axis, p - anchor))
    assert out.invweight == pytest.approx(lever**2 / (3 * inertia), rel=1e-3)
    theta = out.qpos_trace[:, spin_sim.model.jnt_qposadr[jnt]]
    bound = spin_sim.cfg.max_force
    _check_spin(name, theta, out.detached, out.peak_force, ref, ref_detached, ref_peak, bound)
    # The solver's own weld force (C's constraint rows) is the force the engine reports.
    assert np.abs(out.weld_force_trace - out.force_trace).max() <= 0.04 * bound
    assert out.weld_force_trace.max() <= 1.05 * bound


def test_parts_spinning_about_their_com_turn_as_the_torque_predicts_in_mjx(spin_sim, engine, mjx_library):
    names = sorted(SPIN_CASES)
    cases = [spin_action(spin_sim, name)[:6] for name in names]
    out, slot = simulate_mjx(engine, mjx_library, 1, spin_sim, cases)
    for i, name in enumerate(names):
        _, _, _, p, n, u, anchor, axis = spin_action(spin_sim, name)
        ref, ref_detached, ref_peak = reference_spin(spin_sim.cfg, name, anchor, axis, p, n, u)
        _check_spin(
            name,
            out.q_trace[i, :, slot[i]],
            bool(out.detached[i]),
            float(out.peak_force[i]),
            ref,
            ref_detached,
            ref_peak,
            spin_sim.cfg.max_force,
        )
        # and MJX (float32 template) agrees with C (float64, full object) step by step
        b, j, q, *_ = cases[i]
        c = spin_sim.act(q, b, p, n, u)
        np.testing.assert_allclose(
            out.q_trace[i, :, slot[i]], c.qpos_trace[:, spin_sim.model.jnt_qposadr[j]], atol=2e-3
        )
        np.testing.assert_allclose(out.force_trace[i], c.force_trace, atol=0.01 * spin_sim.cfg.max_force)


# ---------------------------------------------------------------------------------------------
# The template's Jacobian and mass matrix against MuJoCo
# ---------------------------------------------------------------------------------------------


def test_template_jacobian_and_mass_matrix_match_mujoco():
    """kinematics.point_jacobian / mass_matrix of a random three-slot chain equal mj_jac / mj_fullM."""
    tcfg = TemplateConfig()
    kinds = tuple(int(k) for k in slot_kinds(tcfg))
    rng = np.random.default_rng(0)
    for trial in range(5):
        m = template_model(SuctionConfig(), tcfg)
        part = m.body("part").id
        axes = rng.normal(size=(m.njnt, 3))
        m.jnt_axis[:] = axes / np.linalg.norm(axes, axis=1, keepdims=True)
        m.jnt_pos[:] = rng.normal(size=(m.njnt, 3)) * 0.3
        m.body_mass[part] = rng.uniform(0.1, 5)
        m.body_ipos[part] = rng.normal(size=3) * 0.2
        m.body_iquat[part] = Rotation.random(random_state=trial).as_quat()[[3, 0, 1, 2]]
        m.body_inertia[part] = np.sort(rng.uniform(0.01, 0.2, 3))[::-1] * [1.0, 0.8, 0.7]
        m.dof_armature[:] = rng.uniform(0, 0.1, m.nv)
        d = mujoco.MjData(m)
        d.qpos[:] = rng.uniform(-1, 1, m.nq)
        mujoco.mj_forward(m, d)
        point = d.xpos[part] + rng.normal(size=3) * 0.3
        jac = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jac, None, point, part)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        pose = kinematics.chain_pose(
            f32(m.body_pos[part]), f32(m.body_quat[part]), f32(m.jnt_pos), f32(m.jnt_axis), f32(d.qpos), kinds
        )
        np.testing.assert_allclose(np.asarray(pose.pos), d.xpos[part], atol=1e-5)
        np.testing.assert_allclose(
            np.asarray(kinematics.point_jacobian(pose, f32(point), kinds)), jac, atol=1e-5
        )
        mass = kinematics.mass_matrix(
            pose,
            m.body_mass[part],
            f32(m.body_ipos[part]),
            f32(m.body_iquat[part]),
            f32(m.body_inertia[part]),
            f32(m.dof_armature),
            kinds,
        )
        np.testing.assert_allclose(np.asarray(mass), full, rtol=1e-4, atol=1e-5)
        # and the shared formula gives the same weight from either
        np.testing.assert_allclose(
            float(suction.point_invweight(jnp.asarray(jac), jnp.asarray(full))),
            suction.point_invweight(jac, full, xp=np),
            rtol=1e-4,
        )
