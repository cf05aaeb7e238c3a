"""Batched interaction data on device: sample a state -> observe it -> K actions -> simulate -> label.

One call of :meth:`Engine.generate` (jitted, compiled once per configuration and shape) produces B
observed states with K action-motion pairs each, from a batch that mixes any objects of an
:class:`ObjectLibrary`:

1. per state (paper, section 4.2): an object, one of its movable parts, its state (rest with
   probability 0.5, else uniform in range; the other parts at rest, or optionally at random states
   too), a camera on the upper hemisphere band;
2. per state: the partial point cloud of the object in that state (:mod:`mjx_iad.observe.pointcloud`);
3. per action (K per state, independent): with probability ``static_fraction`` a visible point of the
   static body (labelled with the identity motion), else a visible point p of the part; its surface
   normal; a direction u uniform on the sphere (or, with probability ``joint_fraction``, along the
   velocity of p under the part's primary joint, either sign, perturbed: :meth:`Engine.choose_actions`);
4. per action: the MJX rollout of the template with the bounded suction weld (:mod:`mjx_iad.sim.suction`);
5. per action: labels: the part's rigid motion in the camera frame, its local form at p (paper,
   Eq. 3), the mask of cloud points moving with p, end state, success (:mod:`mjx_iad.sim.outcome`).

Stages 1-2 (the z-buffer and the resampling dominate them) run once per state, 3-5 K times (a vmap
over K inside the vmap over states). Every pair keeps the single-action distribution: at K = 1 the
same key gives the same pair as the one-action-per-state sampler did.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import jax
import jax.numpy as jnp
from flax import struct
from mujoco import mjx

from mjx_iad import geometry
from mjx_iad.observe.camera import CameraConfig, sample_camera, world_to_camera
from mjx_iad.observe.pointcloud import PointCloud, PointCloudConfig, observe
from mjx_iad.sim import outcome
from mjx_iad.sim.kinematics import ChainPose, chain_pose, point_jacobian
from mjx_iad.sim.library import ObjectLibrary
from mjx_iad.sim.outcome import OutcomeConfig
from mjx_iad.sim.suction import Rollout, SuctionConfig, rollout
from mjx_iad.sim.template import PartParams, TemplateConfig, env_model, slot_kinds, template_model

OTHER_PARTS = ("rest", "random")


@dataclass(frozen=True)
class EngineConfig:
    suction: SuctionConfig = field(default_factory=SuctionConfig)
    template: TemplateConfig = field(default_factory=TemplateConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    cloud: PointCloudConfig = field(default_factory=PointCloudConfig)
    outcome: OutcomeConfig = field(default_factory=OutcomeConfig)  # success and end-state thresholds
    rest_probability: float = 0.5  # a part starts at rest (else uniform in range)
    static_fraction: float = 0.05  # share of actions on non-movable points (identity motion)
    # The parts that are neither ancestors nor descendants of the acted part, in the observation:
    # "rest" (the paper's sampler) or "random" (each at rest with rest_probability, else uniform in
    # range, as the AD loop leaves examined parts). The action's physics does not depend on them.
    other_parts: str = "rest"
    # Share of the part actions whose u follows the joint: the unit velocity of p under the part's
    # primary joint, sign drawn at random, plus an isotropic Gaussian of std ``joint_noise`` before
    # renormalising (0.3: a median 19 deg off the joint). 0 is the paper's sampler (u uniform on the
    # sphere). Why: under uniform u few pulls follow a joint, so the outcomes that the AD loop's
    # informed actions produce (a part pulled along its joint moves the whole 0.18 m action, up to
    # its stop) are rare in the data and the prior anticipates a fraction of them
    # (docs/evaluation.md, "joint-aligned training actions", ninth session).
    joint_fraction: float = 0.0
    joint_noise: float = 0.3

    def __post_init__(self):
        if self.other_parts not in OTHER_PARTS:
            raise ValueError(
                f"EngineConfig.other_parts must be one of {OTHER_PARTS}, got {self.other_parts!r}"
            )
        if not 0.0 <= self.joint_fraction <= 1.0:
            raise ValueError(f"EngineConfig.joint_fraction must be in [0, 1], got {self.joint_fraction}")
        if self.joint_noise < 0.0:
            raise ValueError(f"EngineConfig.joint_noise must be >= 0, got {self.joint_noise}")


@struct.dataclass
class Interaction:
    """B observed states with K actions each: per-state fields (B, ...), per-action fields (B, K, ...).

    Drop the leading B for one state (:meth:`Engine.interact`). Camera frame unless noted; N cloud
    points, S template slots, M part slots of the library. A pair (b, k) reads its cloud at ``b``.
    """

    # per state
    cloud: PointCloud  # (B, N, ...) the observation before the actions
    object: jax.Array  # (B,) int32 library index
    state_part: jax.Array  # (B,) int32 the part whose state was sampled (every action's part unless static)
    q_init: jax.Array  # (B, S) the acted part's slot values before
    part_states: jax.Array  # (B, M, S) slot values of every part in the observation (rows of padding: 0)
    camera_rotation: jax.Array  # (B, 3, 3) R_wc
    camera_position: jax.Array  # (B, 3) eye, world
    # per action
    position: jax.Array  # (B, K, 3) p, the contact point
    direction: jax.Array  # (B, K, 3) u, unit
    normal: jax.Array  # (B, K, 3) surface normal at p, facing the camera
    cloud_index: jax.Array  # (B, K) int32 the cloud point nearest to p (its features F_p); 0 where invalid
    motion: jax.Array  # (B, K, 4, 4) T: the part's rigid motion (identity for static points)
    local_rotation: jax.Array  # (B, K, 3, 3) R_L = R
    local_translation: jax.Array  # (B, K, 3) t_L = t - (I - R) p
    mask: jax.Array  # (B, K, N) bool: cloud points moving rigidly with p
    end_state: jax.Array  # (B, K) bool: the part ends within tolerance of a joint limit
    success: jax.Array  # (B, K) bool: p moved > success_displacement or the joint > range fraction
    detached: jax.Array  # (B, K) bool: the cup let go (force bound / stretch) during the action
    peak_force: jax.Array  # (B, K) newtons the cup applied at most
    displacement: jax.Array  # (B, K) metres p moved
    valid: jax.Array  # (B, K) bool: a visible point existed for the action (mask out if False)
    part: jax.Array  # (B, K) int32 the acted part, -1 for a static-point action
    q_final: jax.Array  # (B, K, S) the acted part's slot values after


@struct.dataclass
class ActionLabels:
    """The per-action fields of :class:`Interaction` for one action (shapes without B, K)."""

    position: jax.Array
    direction: jax.Array
    normal: jax.Array
    cloud_index: jax.Array
    motion: jax.Array
    local_rotation: jax.Array
    local_translation: jax.Array
    mask: jax.Array
    end_state: jax.Array
    success: jax.Array
    detached: jax.Array
    peak_force: jax.Array
    displacement: jax.Array
    valid: jax.Array
    part: jax.Array
    q_final: jax.Array


@struct.dataclass
class State:
    """A sampled initial condition and the object's surface pool posed in it (world frame).

    P pool points, Bn bodies, M part slots, S template slots; K actions (``static`` has shape () for
    a single-action state).
    """

    obj: jax.Array  # () int32
    part: jax.Array  # () int32
    static: jax.Array  # (K,) or () bool: the action acts on a non-movable point
    params: PartParams  # the acted part's template fields
    q0: jax.Array  # (S,) the acted part's initial slot values
    pose0: ChainPose  # the acted part's body at q0
    motion0: jax.Array  # (4, 4) the acted part's rigid motion from rest to q0
    part_states: jax.Array  # (M, S) slot values of every part in the observation
    points: jax.Array  # (P, 3) the pool in the initial state
    normals: jax.Array  # (P, 3)
    point_body: jax.Array  # (P,) int32 body index within the object
    moving: jax.Array  # (P,) bool: pool points moving with the acted part
    static_points: jax.Array  # (P,) bool: pool points on static bodies
    subtree: jax.Array  # (Bn,) bool: bodies moving with the acted part
    static_body: jax.Array  # (Bn,) bool
    camera_rotation: jax.Array  # (3, 3) R_wc
    camera_position: jax.Array  # (3,)


@struct.dataclass
class Actions:
    """Actions on one state (leading (K,) or none), world frame."""

    position: jax.Array  # (K, 3) p on the surface
    normal: jax.Array  # (K, 3) surface normal at p, facing the camera
    direction: jax.Array  # (K, 3) u, unit
    static: jax.Array  # (K,) bool: p is on a static body (the weld stays off, identity label)
    valid: jax.Array  # (K,) bool: a candidate point existed


class Engine:
    """Holds the compiled template and the jitted generator; the library is an argument (no recompiles).

    The stages are methods on one state (vmap them); :meth:`generate` composes them.
    """

    def __init__(self, cfg: EngineConfig = EngineConfig()):
        self.cfg = cfg
        self.mj_model = template_model(cfg.suction, cfg.template)
        # On a process-local device: MJX's default is jax.devices()[0], which after
        # jax.distributed.initialize belongs to process 0 and cannot be closed over elsewhere.
        self.model = mjx.put_model(self.mj_model, device=jax.local_devices()[0])
        self.kinds = tuple(int(k) for k in slot_kinds(cfg.template))
        names = ("num_states", "actions_per_state", "chunk")
        self.generate = jax.jit(self._generate, static_argnums=(2, 3, 4), static_argnames=names)
        self.simulate_actions = jax.jit(self._simulate_actions)
        self.outcomes = jax.jit(self._outcomes)

    def _pose(self, params: PartParams, q) -> ChainPose:
        return chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q, self.kinds)

    def _sample_joints(self, key_q: jax.Array, key_rest: jax.Array, params: PartParams) -> jax.Array:
        """(S,) slot values: rest with probability rest_probability, else uniform in range (unlimited: any angle)."""
        lo = jnp.where(params.limited, params.range[:, 0], -jnp.pi)
        hi = jnp.where(params.limited, params.range[:, 1], jnp.pi)
        random_q = jax.random.uniform(key_q, lo.shape, minval=lo, maxval=hi)
        rest = jnp.where(params.active, params.rest, 0.0)
        at_rest = jax.random.uniform(key_rest) < self.cfg.rest_probability
        return jnp.where(params.active & ~at_rest, random_q, rest)

    # -- stages (one state) -----------------------------------------------------------------------
    def sample_state(self, key: jax.Array, lib: ObjectLibrary, num_actions: int | None = None) -> State:
        """Object, part, its state, the other parts' states, camera, and which actions are static.

        ``num_actions`` None gives a single-action state (``static`` of shape ()). Gathers the
        object's rows of the library once; everything per action reads the returned state.
        """
        cfg = self.cfg
        k = jax.random.split(key, 6)
        obj = jax.random.randint(k[0], (), 0, lib.num_objects)
        part = jax.random.randint(k[1], (), 0, lib.num_parts[obj])
        static = jax.random.uniform(k[2], () if num_actions is None else (num_actions,)) < cfg.static_fraction
        params = lib.parts[obj, part]
        q0 = self._sample_joints(k[3], k[4], params)
        rest = jnp.where(params.active, params.rest, 0.0)
        pose0 = self._pose(params, q0)
        motion0 = pose0.transform() @ geometry.inverse_transform(self._pose(params, rest).transform())
        subtree = lib.part_subtree[obj, part]  # (Bn,)
        point_body = lib.point_body[obj]  # (P,)
        moving = subtree[point_body]
        points, normals = lib.points[obj], lib.normals[obj]  # (P, 3) at rest
        rest_all = jnp.where(lib.parts.active[obj], lib.parts.rest[obj], 0.0)  # (M, S)
        if cfg.other_parts == "random":
            part_states, body_motion = self._other_parts(k[3], lib, obj, part, q0, motion0, rest_all)
            point_motion = body_motion[point_body]  # (P, 4, 4)
            points = jnp.einsum("pij,pj->pi", point_motion[:, :3, :3], points) + point_motion[:, :3, 3]
            normals = jnp.einsum("pij,pj->pi", point_motion[:, :3, :3], normals)
        else:
            part_states = rest_all.at[part].set(q0)
            points = jnp.where(moving[:, None], geometry.apply_transform(motion0, points), points)
            normals = jnp.where(moving[:, None], normals @ motion0[:3, :3].T, normals)
        static_body = lib.static_body[obj]
        r_wc, eye = sample_camera(k[5], lib.center[obj], cfg.camera)
        return State(
            obj=obj,
            part=part,
            static=static,
            params=params,
            q0=q0,
            pose0=pose0,
            motion0=motion0,
            part_states=part_states,
            points=points,
            normals=normals,
            point_body=point_body,
            moving=moving,
            static_points=static_body[point_body],
            subtree=subtree,
            static_body=static_body,
            camera_rotation=r_wc,
            camera_position=eye,
        )

    def _other_parts(self, key, lib: ObjectLibrary, obj, part, q0, motion0, rest_all):
        """Random states of the parts nested neither above nor below the acted one.

        Returns their (M, S) slot values (the acted part's row is q0) and each body's (Bn, 4, 4) rigid
        motion from rest: the product of the motions of the parts whose subtree holds it, outermost
        first (library parts come in MuJoCo body order, parents before children; each part's motion
        is taken with its parent at rest, so composing outer @ inner poses the inner part correctly).
        """
        table = lib.parts[obj]  # (M, ...)
        subtrees = lib.part_subtree[obj]  # (M, Bn)
        num = subtrees.shape[0]
        # Subtrees of a tree are nested or disjoint: disjoint ones are the non-nested parts.
        others = lib.part_valid[obj] & ~(subtrees & subtrees[part]).any(axis=-1)
        key_q, key_rest = jax.random.split(jax.random.fold_in(key, 1))
        q_random = jax.vmap(self._sample_joints)(
            jax.random.split(key_q, num), jax.random.split(key_rest, num), table
        )
        states = jnp.where(others[:, None], q_random, rest_all).at[part].set(q0)

        def motion(params, q, q_rest):
            return self._pose(params, q).transform() @ geometry.inverse_transform(
                self._pose(params, q_rest).transform()
            )

        motions = jax.vmap(motion)(table, states, rest_all).at[part].set(motion0)  # (M, 4, 4)
        moved = subtrees & (others.at[part].set(True))[:, None]  # (M, Bn)

        def compose(acc, x):
            inside, m = x
            return jnp.where(inside[:, None, None], acc @ m, acc), None

        start = jnp.broadcast_to(jnp.eye(4), (subtrees.shape[1], 4, 4))
        body_motion, _ = jax.lax.scan(compose, start, (moved, motions))
        return states, body_motion

    def sample_setup(self, key: jax.Array, lib: ObjectLibrary) -> State:
        """A single-action state (:meth:`sample_state` with ``num_actions=None``)."""
        return self.sample_state(key, lib)

    def observe(self, key: jax.Array, lib: ObjectLibrary, st: State) -> tuple[PointCloud, jax.Array]:
        """The partial point cloud of the posed pool and the (P,) visibility of the pool."""
        return observe(
            key,
            st.points,
            st.normals,
            lib.rgb[st.obj],
            st.point_body,
            st.camera_rotation,
            st.camera_position,
            self.cfg.camera,
            self.cfg.cloud,
        )

    def choose_actions(self, key: jax.Array, st: State, visible: jax.Array) -> Actions:
        """One action per entry of ``st.static``: a visible point of the part (or of the static body,
        uniformly among the candidates), its camera-facing normal, u uniform on the sphere; with
        ``joint_fraction`` > 0 that share of the part actions pulls along the joint instead
        (:meth:`joint_directions`). World frame.

        The two candidate sets are per state: their cumulative counts are computed once and each
        action draws by binary search (a (K, P) candidate mask per state is never formed).
        """
        ka, kb = jax.random.split(key)
        shape = st.static.shape
        last = st.points.shape[0] - 1
        draw = jax.random.uniform(ka, shape)

        def pick(candidates):  # inverse-CDF draw, uniform among the candidates (index `last` if none)
            count = jnp.cumsum(candidates.astype(jnp.float32))
            idx = jnp.minimum(jnp.searchsorted(count, draw * count[-1], side="right"), last).astype(jnp.int32)
            return idx, count[-1] > 0

        idx_part, ok_part = pick(visible & st.moving)
        idx_static, ok_static = pick(visible & st.static_points)
        idx = jnp.where(st.static, idx_static, idx_part)
        p = st.points[idx]
        n = st.normals[idx]
        n = n * jnp.where(jnp.sum((st.camera_position - p) * n, axis=-1) >= 0, 1.0, -1.0)[..., None]
        u = jax.random.normal(kb, (*shape, 3))
        u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
        if self.cfg.joint_fraction > 0.0:  # static: the paper's stream is unchanged at 0
            kc, kd = jax.random.split(jax.random.fold_in(key, 1))
            along, ok = self.joint_directions(kc, st, p)
            use = (jax.random.uniform(kd, shape) < self.cfg.joint_fraction) & ok & ~st.static
            u = jnp.where(use[..., None], along, u)
        return Actions(p, n, u, st.static, jnp.where(st.static, ok_static, ok_part))

    def joint_directions(self, key: jax.Array, st: State, p: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(..., 3) unit pulls along the part's primary joint at points ``p`` (..., 3) of the part in
        its q0 pose, and (...) bool where that joint moves p at all (lever > 1 mm per unit joint
        value). World frame.

        u = normalise(s v / |v| + joint_noise g): v the primary slot's column of the point Jacobian at
        p (a hinge's tangent, a slide's axis), s = +-1 at random (open or close), g ~ N(0, I).
        """
        ks, kg = jax.random.split(key)
        jac = jax.vmap(lambda x: point_jacobian(st.pose0, x, self.kinds))(p.reshape(-1, 3))  # (K, 3, S)
        v = jnp.take(jac, st.params.primary, axis=-1).reshape(p.shape)  # (..., 3)
        lever = jnp.linalg.norm(v, axis=-1)
        sign = jnp.where(jax.random.bernoulli(ks, 0.5, lever.shape), 1.0, -1.0)
        u = sign[..., None] * v / jnp.maximum(lever, 1e-9)[..., None]
        u = u + self.cfg.joint_noise * jax.random.normal(kg, p.shape)
        return u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), 1e-9), lever > 1e-3

    def choose_action(self, key: jax.Array, lib: ObjectLibrary, st: State, visible: jax.Array):
        """(p, n, u, valid) of the action of a single-action state (:meth:`choose_actions`)."""
        a = self.choose_actions(key, st, visible)
        return a.position, a.normal, a.direction, a.valid

    def simulate(self, st: State, p, n, u, active) -> Rollout:
        """One MJX rollout of the acted part from q0 (``active`` False: the weld stays off)."""
        return rollout(
            env_model(self.model, st.params), st.params, st.q0, p, n, u, active, self.cfg.suction, self.kinds
        )

    def _outcome(self, params: PartParams, pose0: ChainPose, q0, q1, p):
        """The part's pose after, and (displacement, success, end_state) by the primary slot."""
        pose1 = self._pose(params, q1)
        k = params.primary
        result = outcome.outcome(
            p,
            pose0.pos,
            pose0.rot,
            pose1.pos,
            pose1.rot,
            q0[k],
            q1[k],
            params.range[k, 0],
            params.range[k, 1],
            params.limited[k],
            self.cfg.outcome,
        )
        return pose1, result

    def label(
        self, lib: ObjectLibrary, st: State, cloud: PointCloud, p, n, u, valid, result: Rollout, static=None
    ) -> ActionLabels:
        """Rigid motion (camera frame), its local form at p (paper, Eq. 3), mask, end state, success.

        ``static`` () is this action's flag (default ``st.static``, a single-action state). ``lib``
        is unused (the state holds the object's rows) and kept for the callers of the stage API.
        """
        del lib
        static = st.static if static is None else static
        # Static points: the weld is off and nothing is pulled; report the state exactly as it was.
        q1 = jnp.where(static, st.q0, result.q)
        pose1, (disp, moved, end) = self._outcome(st.params, st.pose0, st.q0, q1, p)
        motion_w = pose1.transform() @ geometry.inverse_transform(st.pose0.transform())
        c2w = geometry.make_transform(st.camera_rotation, st.camera_position)
        motion_c = jnp.where(static, jnp.eye(4), geometry.inverse_transform(c2w) @ motion_w @ c2w)
        p_c = world_to_camera(p, st.camera_rotation, st.camera_position)
        rot = motion_c[:3, :3]
        mask = jnp.where(static, st.static_body[cloud.body], st.subtree[cloud.body])  # (N,)
        nearest = jnp.argmin(jnp.sum((cloud.xyz - p_c) ** 2, axis=-1)).astype(jnp.int32)
        return ActionLabels(
            position=p_c,
            direction=u @ st.camera_rotation,
            normal=n @ st.camera_rotation,
            cloud_index=jnp.where(valid, nearest, 0),
            motion=motion_c,
            local_rotation=rot,
            local_translation=motion_c[:3, 3] - (jnp.eye(3) - rot) @ p_c,
            mask=mask,
            end_state=end & ~static,
            success=moved & ~static,
            detached=result.detached,
            peak_force=result.peak_force,
            displacement=jnp.where(static, 0.0, disp),
            valid=valid,
            part=jnp.where(static, -1, st.part).astype(jnp.int32),
            q_final=q1,
        )

    def act(self, lib: ObjectLibrary, st: State, cloud: PointCloud, actions: Actions) -> Interaction:
        """Simulate and label K actions on one observed state (the template is specialised once)."""
        model = env_model(self.model, st.params)

        def one(a: Actions) -> ActionLabels:
            result = rollout(
                model,
                st.params,
                st.q0,
                a.position,
                a.normal,
                a.direction,
                a.valid & ~a.static,
                self.cfg.suction,
                self.kinds,
            )
            return self.label(lib, st, cloud, a.position, a.normal, a.direction, a.valid, result, a.static)

        labels = jax.vmap(one)(actions)
        return Interaction(
            cloud=cloud,
            object=st.obj.astype(jnp.int32),
            state_part=st.part.astype(jnp.int32),
            q_init=st.q0,
            part_states=st.part_states,
            camera_rotation=st.camera_rotation,
            camera_position=st.camera_position,
            **{f.name: getattr(labels, f.name) for f in fields(ActionLabels)},
        )

    def interact(self, key: jax.Array, lib: ObjectLibrary, num_actions: int = 1) -> Interaction:
        """All stages for one state and ``num_actions`` actions on it (per-action fields (K, ...))."""
        k = jax.random.split(key, 3)
        st = self.sample_state(k[0], lib, num_actions)
        cloud, visible = self.observe(k[1], lib, st)
        return self.act(lib, st, cloud, self.choose_actions(k[2], st, visible))

    # -- batched entry points ---------------------------------------------------------------------
    def _simulate_actions(self, lib: ObjectLibrary, obj, part, q0, p, n, u) -> Rollout:
        """Given actions on given parts -> :class:`Rollout` with a leading batch axis (world frame).

        ``obj``, ``part`` (B,) index the library; q0 (B, S) slot values; p (B, 3) contact points on
        the part in its q0 state, n (B, 3) surface normals, u (B, 3) directions. Jitted as
        ``simulate_actions``; used by evaluation and the MJX-vs-C tests.
        """

        def one(o, k, q, p_, n_, u_):
            params = lib.parts[o, k]
            u_ = u_ / jnp.linalg.norm(u_)
            return rollout(
                env_model(self.model, params),
                params,
                q,
                p_,
                n_,
                u_,
                jnp.array(True),
                self.cfg.suction,
                self.kinds,
            )

        return jax.vmap(one)(obj, part, q0, p, n, u)

    def _outcomes(self, lib: ObjectLibrary, obj, part, q0, q1, p):
        """(displacement, success, end_state), each (B,), of parts moved from q0 to q1 (B, S) with
        contact points p (B, 3, world, in the q0 state): the labels' definition. Jitted as ``outcomes``."""

        def one(o, k, q_before, q_after, p_):
            params = lib.parts[o, k]
            return self._outcome(params, self._pose(params, q_before), q_before, q_after, p_)[1]

        return jax.vmap(one)(obj, part, q0, q1, p)

    def _generate(
        self,
        key: jax.Array,
        lib: ObjectLibrary,
        num_states: int,
        actions_per_state: int = 1,
        chunk: int | None = None,
    ) -> Interaction:
        """``num_states`` states x ``actions_per_state`` actions; with ``chunk``, ``chunk`` states are
        vmapped at a time (bounds device memory; a multiple of it must make ``num_states``)."""
        if num_states < 1 or actions_per_state < 1:
            raise ValueError(
                f"num_states ({num_states}) and actions_per_state ({actions_per_state}) must be >= 1"
            )
        keys = jax.random.split(key, num_states)

        def states(k):
            return jax.vmap(lambda kk: self.interact(kk, lib, actions_per_state))(k)

        if chunk is None or chunk >= num_states:
            return states(keys)
        if num_states % chunk:
            raise ValueError(f"num_states {num_states} must be a multiple of chunk {chunk}")
        out = jax.lax.map(states, keys.reshape(num_states // chunk, chunk, *keys.shape[1:]))
        return jax.tree_util.tree_map(lambda x: x.reshape(num_states, *x.shape[2:]), out)
