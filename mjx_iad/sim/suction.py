"""The suction gripper: a mocap body welded to the part at the contact point, with a bounded force.

One set of parameters (:class:`SuctionConfig`) and one set of formulas drive both the MJX engine
(:func:`rollout`) and the C MuJoCo reference (:mod:`mjx_iad.sim.cpu`). The formulas take an array
module ``xp`` (numpy or jax.numpy) so both paths run the same arithmetic. Frames: world, metres,
radians, newtons, seconds. Measurements behind every default: ``bench/RESULTS.md`` and
``docs/engine.md`` (physics fidelity study).

The action (paper, section 4.2): the gripper starts at the contact point p with its z axis along
the inward surface normal; the weld is activated; the commanded gripper position g moves
``distance`` along u over ``move_steps`` steps, then holds for ``settle_steps``.

Bounded force ("leash with velocity feed-forward"). The weld is made very soft (solimp 0.01), so
it acts as a near-explicit spring-damper between the mocap and the part with model-known gains Gs
(N/m) and B (N s/m), scaled by the part's inverse weight at the contact point
(:func:`point_invweight`, set as the part's ``body_invweight0[., 0]`` for the action). Each step we
compute the force of an ideal cup spring-damper between the commanded gripper g and the contact
point c (laterally softer than axially, like a bellows cup), clip it to ``max_force``, and place
the mocap where the weld applies exactly that force; that force is what both engines report. The
cup detaches (for good) when g is more than ``stretch`` from c. MuJoCo's weld damping acts on the
part's absolute velocity (mocaps have no velocity), hence the feed-forward term B v_c.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from mjx_iad import geometry
from mjx_iad.sim import kinematics

MIN_INVWEIGHT = 1e-10  # 1/kg: a point on a hinge axis cannot be moved; keeps the gains finite


@dataclass(frozen=True)
class SuctionConfig:
    distance: float = 0.18  # metres along u (paper)
    move_steps: int = 40  # 0.4 s ramp
    settle_steps: int = 10  # 0.1 s hold: short and fixed (a saturated cup keeps pulling while held)
    timestep: float = 0.01  # seconds, Euler
    iterations: int = 2  # Newton; one dof and a few rows converge in one step
    ls_iterations: int = 4  # >= 4: 1-2 diverged to NaN in the study
    # The weld (the cup): soft impedance makes its force model-predictable; timeconst >= 10 dt.
    weld_solref: tuple[float, float] = (0.1, 1.0)
    weld_solimp: tuple[float, float, float, float, float] = (0.01, 0.01, 0.01, 0.5, 2.0)
    torquescale: float = 0.05  # a cup transmits little torque
    # Joint limits: 0.95/0.99 (0.99/0.999 is too stiff for float32 MJX to match float64 C).
    limit_solimp: tuple[float, float, float, float, float] = (0.95, 0.99, 0.001, 0.5, 2.0)
    limit_timeconst: float = 0.02  # direct-mode limit solref, see limit_solref()
    project_limits: bool = True  # after each step, clamp joints into range and stop them (an inelastic stop)
    max_force: float = 50.0  # newtons: the cup's force bound
    lateral_stiffness: float = 0.1  # cup stiffness across its axis / along it (oblique pulls, bellows cups)
    stretch: float = 0.15  # metres between commanded gripper and contact point before the cup lets go
    gravity: bool = False

    @property
    def num_steps(self) -> int:
        return self.move_steps + self.settle_steps


# ---------------------------------------------------------------------------------------------
# Formulas shared by MJX and C (xp = numpy or jax.numpy)
# ---------------------------------------------------------------------------------------------


def point_invweight(jac, mass_matrix, xp=jnp):
    """Inverse weight (1/kg) of the part at the contact point: trace(J_p M^-1 J_p^T) / 3.

    ``jac`` (3, n) translational Jacobian of the point over the part's n dofs, ``mass_matrix`` (n, n)
    their joint-space inertia. This is MuJoCo's own body_invweight0 (the mean translational diagonal
    of J M^-1 J^T) taken at the point the cup holds instead of at the COM: the same for a drawer
    (every point of a translating part moves like its COM), so drawers keep their behaviour, and
    r^2 / (3 I) for a hinge pulled at lever r whatever the COM. The COM's value is ~0 for wheels,
    knobs and rockers whose COM lies on their axis, which made the leash command almost no stretch.
    A per-action constant cannot follow the pull's direction; the mean over directions is MuJoCo's
    convention. For a one-dof part (A = J M^-1 J^T of rank one) the weld, with R = (1 - d)/d w,
    realises the commanded force exactly across the motion and to 1 / (1 + 3 d / (1 - d)) = 97% along it.
    """
    a = jac @ xp.linalg.solve(mass_matrix, jac.T)  # (3, 3)
    return xp.maximum(xp.trace(a) / 3, MIN_INVWEIGHT)


def weld_gains(cfg: SuctionConfig, invweight):
    """Spring gain Gs (N/m) and damping gain B (N s/m) of the weld's translational rows.

    With impedance d (solimp dmin = dmax) and MuJoCo's R = (1 - d)/d * w, w the part's translational
    body_invweight0 (:func:`point_invweight`; the mocap's is 0), the weld force on the part is
    Gs (mocap - c) - B v_c (for small d). refsafe clamps the timeconst to >= 2 dt.
    """
    tc = max(cfg.weld_solref[0], 2 * cfg.timestep)
    dr = cfg.weld_solref[1]
    d = cfg.weld_solimp[1]
    big_d = d / ((1 - d) * invweight)
    return big_d * d / (d * d * tc * tc * dr * dr), big_d * 2 / (d * tc)


def limit_solref(cfg: SuctionConfig, damping, invweight, xp=jnp):
    """(..., 2) direct-mode limit solref compensating Euler's implicit damping.

    MuJoCo's Euler step solves (M + dt D) qacc = f with constraint forces computed for M alone, so
    a light, damped part's limit is (1 + dt d / m) times too weak; scaling the stiffness and damping
    by rho = 1 + dt damping invweight0 restores it.
    """
    tc = max(cfg.limit_timeconst, 2 * cfg.timestep)
    rho = 1 + cfg.timestep * damping * invweight
    return xp.stack([-rho / tc**2, -2 * rho / tc], axis=-1)


def project_limits(q, qvel, lo, hi, xp=jnp):
    """Clamp joint values into [lo, hi] and remove velocity pointing out of the range.

    MuJoCo's limits are soft: at dt = 0.01 a light part arriving at 0.2 m/s penetrates ~v * timeconst
    = 4 mm, 30% of a button's travel. Projecting after each step makes the stop exact and inelastic;
    the solver's limit force still acts during the step, so forces stay physical.
    """
    q_new = xp.clip(q, lo, hi)
    outward = ((q <= lo) & (qvel < 0)) | ((q >= hi) & (qvel > 0))
    return q_new, xp.where(outward, 0.0, qvel)


def cup_command(cfg: SuctionConfig, c, vc, g, vg, axis, gains, active, mocap_prev, xp=jnp):
    """Mocap position realising the bounded cup force, the updated attachment flag and that force.

    c, vc: contact point and its velocity; g, vg: commanded gripper position and velocity; axis: the
    cup's unit axis (the surface normal at the contact, moving with the part); all world frame.
    The cup is a spring-damper between gripper and contact point, ``lateral_stiffness`` times softer
    across its axis than along it (a bellows cup), with its force clipped to ``max_force``.
    Returns (mocap (3,), active (), force (3,) N): the force the weld applies to the part during the
    next step (0 once detached). It is the weld's own spring-damper law Gs (mocap - c) - B v_c, which
    the soft weld realises to within ~3% (:func:`point_invweight`); MJX and C both report it.
    """
    gs, b = gains
    f = gs * (g - c) + b * (vg - vc)  # ideal spring-damper between gripper and cup
    along = xp.sum(f * axis, axis=-1, keepdims=True) * axis
    f = along + cfg.lateral_stiffness * (f - along)
    norm = xp.sqrt(xp.sum(f * f, axis=-1, keepdims=True))
    # Aim slightly under the bound: the weld realises the commanded force to ~2e-4 (measured, jammed part).
    f = f * xp.minimum(1.0, (1 - 1e-3) * cfg.max_force / xp.maximum(norm, 1e-9))
    mocap = c + (f + b * vc) / gs
    stretch = xp.sqrt(xp.sum((g - c) ** 2, axis=-1))
    active = active & (stretch <= cfg.stretch)
    return xp.where(active[..., None], mocap, mocap_prev), active, xp.where(active[..., None], f, 0.0)


def gripper_path(p, u, cfg: SuctionConfig, xp=jnp):
    """(T, 3) commanded gripper position for every step: p to p + distance * u, then hold.

    A cosine velocity profile (zero velocity at both ends, peak pi/2 times the mean): a
    force-bounded cup cannot stop a heavy part that a linear ramp leaves moving at full speed.
    Step k commands the path at time k dt, the start of the step: the cup force of step k is computed
    from the state at that instant (MuJoCo's semi-implicit Euler holds positions at k dt and
    velocities half a step earlier, as the finite difference of this path is). Commanding the end of
    the step instead leads the part by one step, a first-order error: against a 4x finer step it
    doubled the p99 difference of final joint values (bench/physics_fidelity.py, timestep convergence).
    """
    tau = xp.minimum(xp.arange(cfg.num_steps) / cfg.move_steps, 1.0)  # (T,)
    s = 0.5 * (1.0 - xp.cos(xp.pi * tau))
    u = u / xp.sqrt(xp.sum(u * u))
    return p + s[:, None] * cfg.distance * u


def weld_eq_data(p, normal, body_pos, body_quat, torquescale: float):
    """Weld ``eq_data[:11]`` and the gripper quaternion for a contact at world point ``p``.

    Gripper = body1 (mocap at p), part = body2 at world pose (``body_pos``, ``body_quat``): [0:3]
    anchor in body2's frame, [3:6] the same point in body1's frame (0), [6:10] relative quaternion
    with q_gripper * rel = q_part, [10] torquescale. Slot [11] is the compiler's and is kept.
    """
    q_grip = geometry.gripper_quat(normal)
    anchor = geometry.quat_to_mat(body_quat).T @ (p - body_pos)
    rel = geometry.quat_mul(geometry.quat_conj(q_grip), body_quat)
    return jnp.concatenate([anchor, jnp.zeros(3), rel, jnp.array([torquescale])]), q_grip


# ---------------------------------------------------------------------------------------------
# MJX rollout of one environment (vmap it)
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class Rollout:
    q: jax.Array  # (S,) final slot values
    detached: jax.Array  # () bool: the cup let go before the end
    peak_force: jax.Array  # () N, largest force the cup applied to the part
    q_trace: jax.Array  # (T, S) slot values after every step
    force_trace: jax.Array  # (T,) N, magnitude of the cup force during every step (cup_command's)
    invweight: jax.Array  # () 1/kg, the part's inverse weight at the contact point (point_invweight)


def template_invweight(model: mjx.Model, p_params, q, point, kinds: tuple[int, ...]):
    """:func:`point_invweight` of the specialised template's part at world ``point`` for slot values ``q``.

    J and M come from the model's own joint frames and inertia, exactly what MJX simulates (unused
    slots have a zero axis there, so they add nothing).
    """
    part = int(model.eq_obj2id[0])  # the weld's body2 (static in MJX)
    pose = kinematics.chain_pose(
        p_params.frame_pos, p_params.frame_quat, model.jnt_pos, model.jnt_axis, q, kinds
    )
    mass = kinematics.mass_matrix(
        pose,
        model.body_mass[part],
        model.body_ipos[part],
        model.body_iquat[part],
        model.body_inertia[part],
        model.dof_armature,
        kinds,
    )  # (S, S)
    return point_invweight(kinematics.point_jacobian(pose, point, kinds), mass)


def rollout(
    model: mjx.Model, p_params, q0, p, normal, u, active, cfg: SuctionConfig, kinds: tuple[int, ...]
) -> Rollout:
    """Simulate one suction action on the template specialised by ``env_model``.

    ``p_params`` holds the part's frame0 and slot frames (see interaction.PartParams); ``active``
    False runs with the weld off (static points, invalid samples): nothing moves. The part's inertia
    is read from ``model`` (the specialised template), whose weld scaling is set to the inverse
    weight at p (:func:`point_invweight`).
    """
    part = int(model.eq_obj2id[0])  # the weld's body2 (static in MJX)
    pose0 = kinematics.chain_pose(
        p_params.frame_pos, p_params.frame_quat, p_params.pos, p_params.axis, q0, kinds
    )
    eq, q_grip = weld_eq_data(p, normal, pose0.pos, geometry.mat_to_quat(pose0.rot), cfg.torquescale)
    anchor = eq[:3]
    axis_body = pose0.rot.T @ normal  # the cup axis, fixed to the part
    invweight = template_invweight(model, p_params, q0, p, kinds)
    gains = weld_gains(cfg, invweight)
    lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
    model = model.replace(
        body_invweight0=model.body_invweight0.at[part, 0].set(invweight),
        eq_data=model.eq_data.at[0, :11].set(eq),
        jnt_solref=jnp.where(
            p_params.active[:, None],
            limit_solref(cfg, p_params.damping, p_params.slot_invweight),
            model.jnt_solref,
        ),
    )
    data = mjx.make_data(model).replace(
        qpos=q0, mocap_pos=p[None], mocap_quat=q_grip[None], eq_active=jnp.array([active])
    )
    path = gripper_path(p, u, cfg)  # (T, 3)
    dt = cfg.timestep

    def step(carry, g):
        data, mocap_prev, g_prev, attached = carry
        pose = kinematics.chain_pose(
            p_params.frame_pos, p_params.frame_quat, p_params.pos, p_params.axis, data.qpos, kinds
        )
        c = pose.pos + pose.rot @ anchor
        vc = kinematics.point_velocity(pose, c, data.qvel, kinds)
        mocap, attached, force = cup_command(
            cfg, c, vc, g, (g - g_prev) / dt, pose.rot @ axis_body, gains, attached, mocap_prev
        )
        data = mjx.step(model, data.replace(mocap_pos=mocap[None], eq_active=attached[None]))
        if cfg.project_limits:
            q, v = project_limits(data.qpos, data.qvel, lo, hi)
            data = data.replace(qpos=q, qvel=v)
        return (data, mocap, g, attached), (data.qpos, jnp.linalg.norm(force))

    init = (data, p, p, jnp.asarray(active))
    (data, _, _, attached), (q_trace, f_trace) = jax.lax.scan(step, init, path)
    return Rollout(data.qpos, jnp.asarray(active) & ~attached, jnp.max(f_trace), q_trace, f_trace, invweight)
