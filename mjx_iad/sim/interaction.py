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
from mjx_iad.observe.pointcloud import PointCloud, PointCloudConfig, observe, systematic_sample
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


@struct.dataclass
class Setup:
    """A sampled initial condition: which object and part, in which state, seen from where (world frame)."""

    obj: jax.Array  # () int32
    part: jax.Array  # () int32
    static: jax.Array  # () bool: act on a non-movable point
    params: PartParams
    q0: jax.Array  # (S,) initial slot values
    motion0: jax.Array  # (4, 4) the part's rigid motion from rest to q0
    moving: jax.Array  # (P,) bool: pool points moving with the part
    points: jax.Array  # (P, 3) the pool in the initial state
    normals: jax.Array  # (P, 3)
    camera_rotation: jax.Array  # (3, 3) R_wc
    camera_position: jax.Array  # (3,)


class Engine:
    """Holds the compiled template and the jitted generator; the library is an argument (no recompiles).

    The stages are methods on one environment (vmap them); :meth:`generate` composes them.
    """

    def __init__(self, cfg: EngineConfig = EngineConfig()):
        self.cfg = cfg
        self.mj_model = template_model(cfg.suction, cfg.template)
        self.model = mjx.put_model(self.mj_model)
        self.kinds = tuple(int(k) for k in slot_kinds(cfg.template))
        self.generate = jax.jit(self._generate, static_argnums=(2, 3))
        self.simulate_actions = jax.jit(self._simulate_actions)

    def _pose(self, pp: PartParams, q):
        return chain_pose(pp.frame_pos, pp.frame_quat, pp.pos, pp.axis, q, self.kinds)

    # -- stages (one environment) -----------------------------------------------------------------
    def sample_setup(self, key: jax.Array, lib: ObjectLibrary) -> Setup:
        """Object, part, state (rest with probability rest_probability, else uniform in range), camera."""
        cfg = self.cfg
        k = jax.random.split(key, 6)
        obj = jax.random.randint(k[0], (), 0, lib.num_objects)
        part = jax.random.randint(k[1], (), 0, lib.num_parts[obj])
        static = jax.random.uniform(k[2]) < cfg.static_fraction
        pp = part_params(lib, obj, part)
        lo = jnp.where(pp.limited, pp.range[:, 0], -jnp.pi)  # unlimited hinges: any angle
        hi = jnp.where(pp.limited, pp.range[:, 1], jnp.pi)
        random_q = jax.random.uniform(k[3], lo.shape, minval=lo, maxval=hi)
        rest = jnp.where(pp.active, pp.rest, 0.0)
        at_rest = jax.random.uniform(k[4]) < cfg.rest_probability
        q0 = jnp.where(pp.active & ~at_rest, random_q, rest)
        motion0 = self._pose(pp, q0).transform() @ G.inverse_transform(self._pose(pp, rest).transform())
        moving = lib.part_subtree[obj, part][lib.point_body[obj]]  # (P,)
        points = jnp.where(moving[:, None], G.apply_transform(motion0, lib.points[obj]), lib.points[obj])
        normals = jnp.where(moving[:, None], lib.normals[obj] @ motion0[:3, :3].T, lib.normals[obj])
        r_wc, eye = sample_camera(k[5], lib.center[obj], cfg.camera)
        return Setup(obj, part, static, pp, q0, motion0, moving, points, normals, r_wc, eye)

    def observe(self, key: jax.Array, lib: ObjectLibrary, st: Setup) -> tuple[PointCloud, jax.Array]:
        return observe(key, st.points, st.normals, lib.rgb[st.obj], lib.point_body[st.obj], st.camera_rotation,
                       st.camera_position, self.cfg.camera, self.cfg.cloud)

    def choose_action(self, key: jax.Array, lib: ObjectLibrary, st: Setup, visible: jax.Array):
        """A visible point of the part (or of the static body), its camera-facing normal, u on the sphere."""
        ka, kb = jax.random.split(key)
        static_pt = lib.static_body[st.obj][lib.point_body[st.obj]]
        candidates = visible & jnp.where(st.static, static_pt, st.moving)
        idx = systematic_sample(ka, candidates.astype(jnp.float32), 1)[0]  # uniform among the candidates
        p = st.points[idx]
        n = st.normals[idx]
        n = n * jnp.where(jnp.dot(st.camera_position - p, n) >= 0, 1.0, -1.0)
        u = jax.random.normal(kb, (3,))
        return p, n, u / jnp.linalg.norm(u), candidates.any()

    def simulate(self, st: Setup, p, n, u, active) -> S.Rollout:
        pp = st.params
        return S.rollout(env_model(self.model, pp), pp, st.q0, p, n, u, active, self.cfg.suction, self.kinds)

    def label(self, lib: ObjectLibrary, st: Setup, cloud: PointCloud, p, n, u, valid, result: S.Rollout) -> Interaction:
        """Rigid motion (camera frame), its local form at p (paper, Eq. 3), mask, end state, success."""
        cfg, pp = self.cfg, st.params
        # Static points: the weld is off and nothing is pulled; report the state exactly as it was.
        q1 = jnp.where(st.static, st.q0, result.q)
        motion_w = self._pose(pp, q1).transform() @ G.inverse_transform(self._pose(pp, st.q0).transform())
        c2w = G.make_transform(st.camera_rotation, st.camera_position)
        motion_c = G.inverse_transform(c2w) @ motion_w @ c2w
        p_c = world_to_camera(p, st.camera_rotation, st.camera_position)
        rot = motion_c[:3, :3]
        subtree = jnp.where(st.static, lib.static_body[st.obj], lib.part_subtree[st.obj, st.part])
        disp = jnp.linalg.norm(G.apply_transform(motion_w, p) - p)
        k = pp.primary
        span = jnp.where(pp.limited[k], pp.range[k, 1] - pp.range[k, 0], 2 * jnp.pi)
        qk = q1[k]
        tol = cfg.end_state_tolerance * span
        end = pp.limited[k] & ((qk - pp.range[k, 0] <= tol) | (pp.range[k, 1] - qk <= tol)) & ~st.static
        moved = (disp > cfg.success_displacement) | (jnp.abs(qk - st.q0[k]) > cfg.success_range_fraction * span)
        return Interaction(
            cloud=cloud, position=p_c, direction=u @ st.camera_rotation, normal=n @ st.camera_rotation,
            motion=motion_c, local_rotation=rot, local_translation=motion_c[:3, 3] - (jnp.eye(3) - rot) @ p_c,
            mask=subtree[cloud.body], end_state=end, success=moved & ~st.static, detached=result.detached,
            peak_force=result.peak_force, displacement=disp, valid=valid, object=st.obj.astype(jnp.int32),
            part=jnp.where(st.static, -1, st.part).astype(jnp.int32), q_init=st.q0, q_final=q1,
            camera_rotation=st.camera_rotation, camera_position=st.camera_position)

    def interact(self, key: jax.Array, lib: ObjectLibrary) -> Interaction:
        """All stages for one environment."""
        k = jax.random.split(key, 3)
        st = self.sample_setup(k[0], lib)
        cloud, visible = self.observe(k[1], lib, st)
        p, n, u, valid = self.choose_action(k[2], lib, st, visible)
        result = self.simulate(st, p, n, u, ~st.static & valid)  # the weld stays off for static points
        return self.label(lib, st, cloud, p, n, u, valid, result)

    def _simulate_actions(self, lib: ObjectLibrary, obj, part, q0, p, n, u) -> S.Rollout:
        """Given actions on given parts -> :class:`Rollout` with a leading batch axis (world frame).

        ``obj``, ``part`` (B,) index the library; q0 (B, S) slot values; p (B, 3) contact points on
        the part in its q0 state, n (B, 3) surface normals, u (B, 3) directions. Jitted as
        ``simulate_actions``; used by evaluation and the MJX-vs-C tests.
        """

        def one(o, k, q, p_, n_, u_):
            st = Setup(o, k, jnp.array(False), part_params(lib, o, k), q, jnp.eye(4), jnp.zeros(0, bool),
                       jnp.zeros((0, 3)), jnp.zeros((0, 3)), jnp.eye(3), jnp.zeros(3))
            return self.simulate(st, p_, n_, u_ / jnp.linalg.norm(u_), jnp.array(True))

        return jax.vmap(one)(obj, part, q0, p, n, u)

    def _generate(self, key: jax.Array, lib: ObjectLibrary, batch: int, chunk: int | None = None) -> Interaction:
        """``batch`` pairs; with ``chunk``, vmapped ``chunk`` at a time (bounds device memory)."""
        keys = jax.random.split(key, batch)
        if chunk is None or chunk >= batch:
            return jax.vmap(self.interact, in_axes=(0, None))(keys, lib)
        if batch % chunk:
            raise ValueError(f"batch {batch} must be a multiple of chunk {chunk}")
        out = jax.lax.map(lambda k: jax.vmap(self.interact, in_axes=(0, None))(k, lib),
                          keys.reshape(batch // chunk, chunk, *keys.shape[1:]))
        return jax.tree_util.tree_map(lambda x: x.reshape(batch, *x.shape[2:]), out)
