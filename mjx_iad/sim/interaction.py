"""Batched interaction data on device: sample -> observe -> simulate the suction pull -> label.

One call of :meth:`Engine.generate` (jitted, compiled once per configuration) produces B
action-motion pairs from a batch that mixes any objects of an :class:`ObjectLibrary`:

1. sampling (paper, section 4.2): an object, one of its movable parts, its state (rest with
   probability 0.5, else uniform in range), a camera on the upper hemisphere band; 5% of samples
   act on a non-movable point instead (labelled with the identity motion);
2. observation: the partial point cloud of the object in that state (:mod:`mjx_iad.observe.pointcloud`);
3. the action: a visible point p of the part, its surface normal, a direction u uniform on the sphere;
4. the MJX rollout of the template with the bounded suction weld (:mod:`mjx_iad.sim.suction`);
5. labels: the part's rigid motion in the camera frame, its local form at p (paper, Eq. 3), the
   mask of cloud points moving with p, end state, success, detachment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from mjx_iad import geometry as G
from mjx_iad.observe.camera import CameraConfig, sample_camera, world_to_camera
from mjx_iad.observe.pointcloud import PointCloud, PointCloudConfig, observe
from mjx_iad.sim import suction as S
from mjx_iad.sim.kinematics import chain_pose
from mjx_iad.sim.library import ObjectLibrary
from mjx_iad.sim.template import TemplateConfig, slot_kinds, template_model

PART_BODY, GRIPPER_BODY = 2, 1  # template body ids (0 is the world)


@dataclass(frozen=True)
class EngineConfig:
    suction: S.SuctionConfig = field(default_factory=S.SuctionConfig)
    template: TemplateConfig = field(default_factory=TemplateConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    cloud: PointCloudConfig = field(default_factory=PointCloudConfig)
    rest_probability: float = 0.5  # part starts at rest (else uniform in range)
    static_fraction: float = 0.05  # actions on non-movable points (identity motion)
    end_state_tolerance: float = 0.02  # fraction of the range from a limit that counts as an end state
    success_displacement: float = 0.01  # metres moved by p
    success_range_fraction: float = 0.5  # or this fraction of the range


@struct.dataclass
class Interaction:
    """One action-motion pair (add a leading batch axis for a batch). Camera frame unless noted."""

    cloud: PointCloud  # the observation before the action
    position: jax.Array  # (3,) p, the contact point
    direction: jax.Array  # (3,) u, unit
    normal: jax.Array  # (3,) surface normal at p, facing the camera
    motion: jax.Array  # (4, 4) T: the part's rigid motion (identity for static points)
    local_rotation: jax.Array  # (3, 3) R_L = R
    local_translation: jax.Array  # (3,) t_L = t - (I - R) p
    mask: jax.Array  # (N,) bool: cloud points moving rigidly with p
    end_state: jax.Array  # () bool: the part ends within tolerance of a joint limit
    success: jax.Array  # () bool: p moved > success_displacement or the joint > range fraction
    detached: jax.Array  # () bool: the cup let go (force bound / stretch) during the action
    peak_force: jax.Array  # () newtons the cup applied at most
    displacement: jax.Array  # () metres p moved
    valid: jax.Array  # () bool: a visible point existed for the action (mask out if False)
    # bookkeeping (world frame / indices)
    object: jax.Array  # () int32
    part: jax.Array  # () int32, -1 for a static point
    q_init: jax.Array  # (S,) slot values before
    q_final: jax.Array  # (S,) slot values after
    camera_rotation: jax.Array  # (3, 3) R_wc
    camera_position: jax.Array  # (3,) eye, world


@struct.dataclass
class PartParams:
    """Per-env template parameters of the selected part (gathered from the library)."""

    frame_pos: jax.Array
    frame_quat: jax.Array
    mass: jax.Array
    ipos: jax.Array
    iquat: jax.Array
    inertia: jax.Array
    invweight: jax.Array
    active: jax.Array  # (S,)
    pos: jax.Array  # (S, 3)
    axis: jax.Array  # (S, 3)
    range: jax.Array  # (S, 2)
    limited: jax.Array  # (S,)
    rest: jax.Array  # (S,)
    damping: jax.Array
    frictionloss: jax.Array
    armature: jax.Array
    slot_invweight: jax.Array
    primary: jax.Array  # ()


def part_params(lib: ObjectLibrary, obj, part) -> PartParams:
    return PartParams(
        lib.frame0_pos[obj, part], lib.frame0_quat[obj, part], lib.mass[obj, part], lib.ipos[obj, part],
        lib.iquat[obj, part], lib.inertia[obj, part], lib.invweight[obj, part], lib.slot_active[obj, part],
        lib.slot_pos[obj, part], lib.slot_axis[obj, part], lib.slot_range[obj, part], lib.slot_limited[obj, part],
        lib.slot_rest[obj, part], lib.slot_damping[obj, part], lib.slot_frictionloss[obj, part],
        lib.slot_armature[obj, part], lib.slot_invweight[obj, part], lib.primary_slot[obj, part])


def env_model(base: mjx.Model, p: PartParams) -> mjx.Model:
    """The template specialised to one part.

    Unused slots get a zero axis: their Jacobian columns vanish, so they feel no force and stay at
    exactly 0 (a huge armature instead ruins float32 Newton steps). Armature 1 keeps M invertible.
    """
    act = p.active
    return base.replace(
        body_pos=base.body_pos.at[PART_BODY].set(p.frame_pos),
        body_quat=base.body_quat.at[PART_BODY].set(p.frame_quat),
        body_mass=base.body_mass.at[PART_BODY].set(p.mass),
        body_ipos=base.body_ipos.at[PART_BODY].set(p.ipos),
        body_iquat=base.body_iquat.at[PART_BODY].set(p.iquat),
        body_inertia=base.body_inertia.at[PART_BODY].set(p.inertia),
        body_invweight0=base.body_invweight0.at[PART_BODY].set(p.invweight),
        jnt_pos=jnp.where(act[:, None], p.pos, 0.0),
        jnt_axis=jnp.where(act[:, None], p.axis, 0.0),
        jnt_range=jnp.where(act[:, None], p.range, jnp.array([-1.0, 1.0])),
        dof_damping=jnp.where(act, p.damping, 0.0),
        dof_frictionloss=jnp.where(act, jnp.maximum(p.frictionloss, 1e-6), 1e-6),
        dof_armature=jnp.where(act, p.armature, 1.0),
        dof_invweight0=jnp.where(act, p.slot_invweight, 1.0),
    )


class Engine:
    """Holds the compiled template and the jitted generator; the library is an argument (no recompiles)."""

    def __init__(self, cfg: EngineConfig = EngineConfig()):
        self.cfg = cfg
        self.mj_model = template_model(cfg.suction, cfg.template)
        self.model = mjx.put_model(self.mj_model)
        self.kinds = tuple(int(k) for k in slot_kinds(cfg.template))
        self.generate = jax.jit(self._generate, static_argnums=(2,))

    # -- one environment ----------------------------------------------------------------------
    def _one(self, key: jax.Array, lib: ObjectLibrary) -> Interaction:
        cfg = self.cfg
        keys = jax.random.split(key, 9)
        obj = jax.random.randint(keys[0], (), 0, lib.num_objects)
        part = jax.random.randint(keys[1], (), 0, lib.num_parts[obj])
        static = jax.random.uniform(keys[2]) < cfg.static_fraction
        pp = part_params(lib, obj, part)
        # Initial state: rest, or uniform in range (unlimited hinges: uniform angle).
        lo = jnp.where(pp.limited, pp.range[:, 0], -jnp.pi)
        hi = jnp.where(pp.limited, pp.range[:, 1], jnp.pi)
        random_q = jax.random.uniform(keys[3], lo.shape, minval=lo, maxval=hi)
        at_rest = jax.random.uniform(keys[4]) < cfg.rest_probability
        q0 = jnp.where(pp.active & ~at_rest, random_q, jnp.where(pp.active, pp.rest, 0.0))
        pose_rest = chain_pose(pp.frame_pos, pp.frame_quat, pp.pos, pp.axis, jnp.where(pp.active, pp.rest, 0.0),
                               self.kinds)
        pose0 = chain_pose(pp.frame_pos, pp.frame_quat, pp.pos, pp.axis, q0, self.kinds)
        m0 = pose0.transform() @ G.inverse_transform(pose_rest.transform())  # rest -> initial state
        # Observe the object with the part in its initial state.
        moving = lib.part_subtree[obj, part][lib.point_body[obj]]  # (P,)
        pts = jnp.where(moving[:, None], lib.points[obj] @ m0[:3, :3].T + m0[:3, 3], lib.points[obj])
        nrm = jnp.where(moving[:, None], lib.normals[obj] @ m0[:3, :3].T, lib.normals[obj])
        r_wc, eye = sample_camera(keys[5], lib.center[obj], cfg.camera)
        cloud, visible = observe(keys[6], pts, nrm, lib.rgb[obj], lib.point_body[obj], r_wc, eye, cfg.camera, cfg.cloud)
        # The action point: a visible point of the part (or of the static body).
        static_pt = lib.static_body[obj][lib.point_body[obj]]
        candidates = visible & jnp.where(static, static_pt, moving)
        idx = jnp.argmax(jnp.where(candidates, jax.random.gumbel(keys[7], candidates.shape), -jnp.inf))
        valid = candidates.any()
        p_w = pts[idx]
        n_w = nrm[idx] * jnp.sign(jnp.dot(eye - p_w, nrm[idx]) + 1e-12)  # facing the camera
        u_w = jax.random.normal(keys[8], (3,))
        u_w = u_w / jnp.linalg.norm(u_w)
        # Simulate (the weld is off for static points: nothing moves).
        result = S.rollout(env_model(self.model, pp), pp, q0, p_w, n_w, u_w, ~static & valid,
                           cfg.suction, self.kinds)
        pose1 = chain_pose(pp.frame_pos, pp.frame_quat, pp.pos, pp.axis, result.q, self.kinds)
        motion_w = pose1.transform() @ G.inverse_transform(pose0.transform())
        motion_w = jnp.where(static, jnp.eye(4), motion_w)
        # Labels, camera frame.
        c2w = G.make_transform(r_wc, eye)
        motion_c = G.inverse_transform(c2w) @ motion_w @ c2w
        p_c = world_to_camera(p_w, r_wc, eye)
        rot = motion_c[:3, :3]
        t_local = motion_c[:3, 3] - (jnp.eye(3) - rot) @ p_c
        mask = jnp.where(static, lib.static_body[obj][cloud.body], lib.part_subtree[obj, part][cloud.body])
        disp = jnp.linalg.norm(G.apply_transform(motion_w, p_w) - p_w)
        k = pp.primary
        span = jnp.where(pp.limited[k], pp.range[k, 1] - pp.range[k, 0], 2 * jnp.pi)
        tol = cfg.end_state_tolerance * span
        qk = result.q[k]
        end = pp.limited[k] & ((qk - pp.range[k, 0] <= tol) | (pp.range[k, 1] - qk <= tol)) & ~static
        success = ((disp > cfg.success_displacement) | (jnp.abs(qk - q0[k]) > cfg.success_range_fraction * span))
        return Interaction(
            cloud=cloud, position=p_c, direction=u_w @ r_wc, normal=n_w @ r_wc, motion=motion_c,
            local_rotation=rot, local_translation=t_local, mask=mask, end_state=end, success=success & ~static,
            detached=result.detached, peak_force=result.peak_force, displacement=disp, valid=valid,
            object=obj.astype(jnp.int32), part=jnp.where(static, -1, part).astype(jnp.int32), q_init=q0,
            q_final=result.q, camera_rotation=r_wc, camera_position=eye)

    def _generate(self, key: jax.Array, lib: ObjectLibrary, batch: int) -> Interaction:
        return jax.vmap(self._one, in_axes=(0, None))(jax.random.split(key, batch), lib)
