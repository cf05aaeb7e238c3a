"""The same suction interaction in C MuJoCo, on the full converted model (CPU reference and evaluation).

Unlike the MJX template this simulates the whole object (every body, every joint, real meshes
for rendering), with a mocap gripper and one weld per movable body added through ``MjSpec``. It
uses the formulas of :mod:`mjx_iad.sim.suction` verbatim, so MJX and C agree (tests). As in the
engine (docs/engine.md), an action moves one part: every other joint of the object (its parent's,
nested parts') is held at its start value during the action (``freeze_other_parts``).
Frames: world, metres, radians, newtons.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from converters.kinematics import quat_from_matrix
from mjx_iad.sim import suction


@dataclass
class CpuRollout:
    qpos: np.ndarray  # (nq,) final joint values
    qpos_trace: np.ndarray  # (T, nq)
    force_trace: np.ndarray  # (T,) newtons applied by the cup (suction.cup_command's, as in MJX)
    detached: bool
    peak_force: float
    weld_force_trace: np.ndarray  # (T,) newtons: the weld's translational constraint force as C solved it
    invweight: float  # 1/kg, the part's inverse weight at the contact point (suction.point_invweight)


def gripper_quat(normal: np.ndarray) -> np.ndarray:
    """Numpy twin of geometry.gripper_quat: z axis along -normal."""
    z = -normal / np.linalg.norm(normal)
    ref = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return quat_from_matrix(np.stack([x, np.cross(z, x), z], axis=1))


FROZEN_ARMATURE = 1e6  # kg m^2 or kg added to held joints: they take no part in the step's dynamics


class CpuSim:
    """A converted object with a suction gripper, stepped by C MuJoCo.

    ``freeze_other_parts`` (default, the engine's semantics): during an action only the acted body's
    joints move; the others get a huge armature (so the weld's force does not reach them through the
    coupled mass matrix) and are reset to their start values after every step. Without it, pulling a
    knob on a door also swings the door.
    """

    def __init__(
        self,
        model_xml: str | Path,
        cfg: suction.SuctionConfig = suction.SuctionConfig(),
        freeze_other_parts: bool = True,
    ):
        self.cfg = cfg
        self.freeze_other_parts = freeze_other_parts
        spec = mujoco.MjSpec.from_file(str(model_xml))
        opt = spec.option
        opt.timestep = cfg.timestep
        opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
        opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
        opt.iterations, opt.ls_iterations = cfg.iterations, cfg.ls_iterations
        opt.gravity = [0, 0, -9.81] if cfg.gravity else [0, 0, 0]
        opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        spec.worldbody.add_body(name="gripper", mocap=True)
        self.movable = [b.name for b in spec.bodies if b.name and len(b.joints) > 0]
        for name in self.movable:
            spec.add_equality(
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1="gripper",
                name2=name,
                name=f"suction/{name}",
                active=False,
                solref=list(cfg.weld_solref),
                solimp=list(cfg.weld_solimp),
            )
        for j in spec.joints:
            j.solimp_limit = list(cfg.limit_solimp)
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        self.gripper = m.body("gripper").id
        self.eq_of_body = {m.body(n).id: m.equality(f"suction/{n}").id for n in self.movable}
        dof = m.jnt_dofadr
        m.jnt_solref[:] = suction.limit_solref(cfg, m.dof_damping[dof], m.dof_invweight0[dof], xp=np)
        limited = m.jnt_limited.astype(bool)
        self._limited = np.flatnonzero(limited)
        self._lo = np.where(limited, m.jnt_range[:, 0], -np.inf)
        self._hi = np.where(limited, m.jnt_range[:, 1], np.inf)
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "rest")
        self.rest_qpos = m.key_qpos[key].copy() if key >= 0 else m.qpos0.copy()

    def body_pose(self, qpos: np.ndarray, body: int) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, d)
        return d.xpos[body].copy(), d.xmat[body].reshape(3, 3).copy()

    def point_invweight(self, body: int, p: np.ndarray) -> float:
        """The part's inverse weight at world point ``p`` (state in ``self.data``, after mj_forward).

        Over the part body's own dofs only, with the block of the full mass matrix that belongs to them
        (the composite inertia of its subtree): the MJX template freezes nested parts the same way.
        """
        m, d = self.model, self.data
        dofs = np.arange(m.body_dofadr[body], m.body_dofadr[body] + m.body_dofnum[body])
        jac = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jac, None, p, body)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        return float(suction.point_invweight(jac[:, dofs], full[np.ix_(dofs, dofs)], xp=np))

    def act(
        self, qpos: np.ndarray, body: int, p: np.ndarray, normal: np.ndarray, u: np.ndarray
    ) -> CpuRollout:
        """One suction action on ``body`` at world point ``p`` starting from joint values ``qpos``."""
        m, d, cfg = self.model, self.data, self.cfg
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        eq = self.eq_of_body[body]
        q_grip = gripper_quat(normal)
        xb, rb = d.xpos[body].copy(), d.xmat[body].reshape(3, 3).copy()
        anchor = rb.T @ (p - xb)
        axis_body = rb.T @ (normal / np.linalg.norm(normal))
        rel = np.zeros(4)
        neg = np.zeros(4)
        mujoco.mju_negQuat(neg, q_grip)
        mujoco.mju_mulQuat(rel, neg, d.xquat[body])
        m.eq_data[eq, :11] = np.concatenate([anchor, np.zeros(3), rel, [cfg.torquescale]])
        d.eq_active[:] = 0
        d.eq_active[eq] = 1
        d.mocap_pos[0], d.mocap_quat[0] = p, q_grip
        invweight = self.point_invweight(body, p)
        gains = suction.weld_gains(cfg, invweight)
        path = suction.gripper_path(p, u, cfg, xp=np)
        jac = np.zeros((3, m.nv))
        qadr, dadr = m.jnt_qposadr, m.jnt_dofadr
        mocap_prev, g_prev, attached = p.copy(), p.copy(), True
        q_trace, f_trace, w_trace = [], [], []
        saved = m.body_invweight0[body, 0], m.dof_armature.copy()
        m.body_invweight0[body, 0] = invweight  # the weld's R follows (restored below)
        own = np.arange(m.body_dofadr[body], m.body_dofadr[body] + m.body_dofnum[body])
        held = np.setdiff1d(np.arange(m.njnt), m.dof_jntid[own]) if self.freeze_other_parts else np.arange(0)
        held_q, held_dof = m.jnt_qposadr[held], m.jnt_dofadr[held]  # hinge and slide joints: one value each
        held_values = d.qpos[held_q].copy()
        m.dof_armature[held_dof] += FROZEN_ARMATURE
        try:
            for g in path:
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                c = d.xpos[body] + d.xmat[body].reshape(3, 3) @ anchor
                mujoco.mj_jac(m, d, jac, None, c, body)
                vc = jac @ d.qvel
                axis = d.xmat[body].reshape(3, 3) @ axis_body
                mocap, attached, force = suction.cup_command(
                    cfg,
                    c,
                    vc,
                    g,
                    (g - g_prev) / cfg.timestep,
                    axis,
                    gains,
                    np.bool_(attached),
                    mocap_prev,
                    xp=np,
                )
                attached = bool(attached)
                d.mocap_pos[0] = mocap
                d.eq_active[eq] = attached
                mujoco.mj_step(m, d)
                if cfg.project_limits:
                    lim = self._limited
                    q, v = suction.project_limits(
                        d.qpos[qadr[lim]], d.qvel[dadr[lim]], self._lo[lim], self._hi[lim], xp=np
                    )
                    d.qpos[qadr[lim]], d.qvel[dadr[lim]] = q, v
                d.qpos[held_q], d.qvel[held_dof] = held_values, 0.0
                weld = 0.0
                if attached:  # the weld's rows, selected by type and id (translational rows first)
                    rows = np.flatnonzero(
                        (d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id == eq)
                    )
                    weld = float(np.linalg.norm(d.efc_force[rows[:3]]))
                q_trace.append(d.qpos.copy())
                f_trace.append(float(np.linalg.norm(force)))
                w_trace.append(weld)
                mocap_prev, g_prev = mocap, g
        finally:
            m.body_invweight0[body, 0], m.dof_armature[:] = saved
        f_trace = np.array(f_trace)
        return CpuRollout(
            d.qpos.copy(),
            np.array(q_trace),
            f_trace,
            not attached,
            float(f_trace.max()),
            np.array(w_trace),
            invweight,
        )
