"""Online pseudo-anomalies for the frame-wise anomaly classifier of baselines A, B, C (paper, section 4.3).

The classifier is trained on normal frames plus "augmented pseudo-anomaly frames, generated online via
random deformations or transformations". :func:`perturb` turns a batch of normal observations into
that mixture inside a jitted function (the training step or the generator), with no host round trip:

- ``tilt`` (pose off the joint): the points of one movable part turn by 3-15 degrees about a random
  axis through its pivot. For a hinged part the axis is drawn perpendicular to the hinge axis and the
  pivot is the foot of the part's centroid on the hinge line, so no joint motion gives the pose (a
  turn about the hinge axis would be a normal opening); for a sliding part the pivot is the centroid;
- ``offset`` (pose off the joint): the part's points shift by 1-5 cm in a random direction
  perpendicular to every slide axis of the part (a shift along a slide would be a normal motion);
- ``geometry`` (geometry edit): the part's points are scaled along a random orthonormal frame
  (every factor 1 +- 0.1..0.3) or sheared (x' = x + k (e2 . x) e1 with e1 perpendicular to e2,
  |k| 0.1..0.4), both about the centroid of its observed points;
- ``over_travel``: the part moved along its own joint to beyond its opening limit (the end of the
  primary joint's range farther from rest, as in :mod:`mjx_iad.anomalies`), by 0.15..0.5 of the
  span (a revolute joint's total travel capped at 2 pi). Only parts whose primary joint is limited;
  elsewhere the kind is not drawn.

"The part" is the part's subtree (the part and the bodies attached below it), which moves rigidly with
it as it would under a broken joint; the point label marks exactly the points that were transformed.
A part is drawn uniformly among the object's parts with at least ``min_points`` cloud points, a kind
among the kinds that apply to it (weights ``kind_weights``); frames without such a part stay normal.

Over-travel needs the part's current joint values and the camera: it reads them from the frame
(``part_states``, ``camera_rotation``, ``camera_position`` of the engine's
:class:`~mjx_iad.sim.interaction.Interaction`, or of :class:`Frames` from :func:`observe_frames`)
and poses the part with the library's joint tables (:func:`mjx_iad.sim.kinematics.chain_pose`), its
ancestors' motions composed outermost first as the engine does. Nothing else of the engine is needed.

Approximation: points move but occlusion is not recomputed. A tilted or displaced part keeps the
points that were visible before the edit: surfaces it uncovers (the carcass behind a shifted door) or
that turn towards the camera stay missing, points it moves behind other surfaces stay in the cloud,
and the sampling density is not redrawn. A real anomalous frame (rendered) differs in those places;
RGB is unchanged, normals are transformed with the points (inverse transpose, re-faced to the camera).

Frames: camera (OpenCV: x right, y down, z forward) unless noted; world Z up; metres, radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from converters.errors import InputError
from mjx_iad import geometry
from mjx_iad.observe.pointcloud import PointCloud
from mjx_iad.sim.kinematics import chain_pose
from mjx_iad.sim.library import ObjectLibrary
from mjx_iad.sim.template import PartParams, TemplateConfig, slot_kinds

KINDS = ("tilt", "offset", "geometry", "over_travel")  # PseudoAnomalies.kind indexes this; -1: normal
TILT, OFFSET, GEOMETRY, OVER_TRAVEL = range(len(KINDS))
HINGE = 0  # mjx_iad.sim.template.KINDS
DEFAULT_KINDS = tuple(int(k) for k in slot_kinds(TemplateConfig()))  # (slide, hinge, slide) -> (1, 0, 1)


@dataclass(frozen=True)
class PseudoAnomalyConfig:
    """Probabilities and magnitude ranges (hashable: pass it as a static argument)."""

    anomaly_probability: float = 0.5  # share of frames perturbed; the others stay exactly as observed
    kind_weights: tuple[float, ...] = (0.3, 0.2, 0.2, 0.3)  # tilt, offset, geometry, over_travel
    tilt_degrees: tuple[float, float] = (3.0, 15.0)  # |angle| of the tilt
    offset_metres: tuple[float, float] = (0.01, 0.05)  # |offset|
    scale_range: tuple[float, float] = (0.1, 0.3)  # |s - 1| of every scale factor
    shear_range: tuple[float, float] = (0.1, 0.4)  # |k| of the shear
    shear_probability: float = 0.5  # a geometry edit is a shear with this probability, else a scaling
    over_travel_range: tuple[float, float] = (0.15, 0.5)  # past the opening limit, as a fraction of the span
    min_points: int = 8  # cloud points a part needs to be perturbed (fewer would hardly show)

    def __post_init__(self):
        def fail(name, message, hint):
            raise InputError(None, f"PseudoAnomalyConfig.{name}", message, hint)

        if not 0.0 <= self.anomaly_probability <= 1.0:
            fail("anomaly_probability", f"{self.anomaly_probability} is outside [0, 1]", "give a probability")
        if not 0.0 <= self.shear_probability <= 1.0:
            fail("shear_probability", f"{self.shear_probability} is outside [0, 1]", "give a probability")
        if len(self.kind_weights) != len(KINDS) or any(w < 0 for w in self.kind_weights):
            fail(
                "kind_weights",
                f"{self.kind_weights!r} is not {len(KINDS)} non-negative weights",
                "one weight per kind: " + ", ".join(KINDS),
            )
        if sum(self.kind_weights) <= 0:
            fail("kind_weights", "all weights are 0", "give at least one kind a positive weight")
        for name in ("tilt_degrees", "offset_metres", "scale_range", "shear_range", "over_travel_range"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                fail(name, f"({lo}, {hi}) is not a range 0 < lo <= hi", "give (lo, hi) with 0 < lo <= hi")
        if self.scale_range[1] >= 1.0:
            fail("scale_range", "|s - 1| >= 1 can flip or collapse the part", "keep it below 1")
        if self.min_points < 1:
            fail("min_points", f"{self.min_points} < 1", "a part needs at least one point")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PseudoAnomalyConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(
                None, cls.__name__, f"unknown keys {unknown}", "use keys from " + ", ".join(known)
            )
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@struct.dataclass
class Frames:
    """Observed states without actions: what :func:`perturb` reads (an ``Interaction`` has the same fields)."""

    cloud: PointCloud  # (B, N, ...) camera frame
    object: jax.Array  # (B,) int32 library index
    part_states: jax.Array  # (B, M, S) slot values of every part in the observation
    camera_rotation: jax.Array  # (B, 3, 3) R_wc
    camera_position: jax.Array  # (B, 3) eye, world


@struct.dataclass
class PseudoAnomalies:
    """A batch after :func:`perturb`; normal frames (``frame_label`` False) are returned unchanged.

    ``transform`` is the affine map applied to the perturbed points (camera frame), so that
    ``xyz[b, i] = transform[b, :3, :3] @ cloud.xyz[b, i] + transform[b, :3, 3]`` where
    ``point_label[b, i]``; the identity for normal frames.
    """

    xyz: jax.Array  # (B, N, 3) camera frame, metres
    normal: jax.Array  # (B, N, 3) unit, facing the camera
    frame_label: jax.Array  # (B,) bool: the frame holds a pseudo-anomaly
    point_label: jax.Array  # (B, N) bool: the point was transformed
    part: jax.Array  # (B,) int32 library part index of the perturbed part, -1 for normal frames
    kind: jax.Array  # (B,) int32 index into KINDS, -1 for normal frames
    transform: jax.Array  # (B, 4, 4) the affine map of the perturbed points
    pivot: jax.Array  # (B, 3) tilt: the point on the rotation axis; geometry: the centroid; else centroid
    rotation_axis: jax.Array  # (B, 3) tilt: unit rotation axis (right-hand rule); else 0
    angle: jax.Array  # (B,) tilt: radians (signed, about rotation_axis); else 0
    joint_value: jax.Array  # (B,) over_travel: the new primary slot value; else the current one

    def features(self, rgb: jax.Array) -> jax.Array:
        """(B, N, 6) network input features: the cloud's unchanged RGB (B, N, 3) + the new normals."""
        return jnp.concatenate([rgb, self.normal], axis=-1)


def observe_frames(engine, key: jax.Array, lib: ObjectLibrary, num_frames: int) -> Frames:
    """``num_frames`` engine states observed without acting (no physics): the classifier's normal frames.

    The engine's own stages (:meth:`~mjx_iad.sim.interaction.Engine.sample_state`, ``observe``), so
    objects, part states, cameras and clouds follow its configuration exactly. Jit it with ``engine``
    and ``num_frames`` static: ``jax.jit(observe_frames, static_argnums=(0, 3))``.
    """

    def one(k: jax.Array) -> Frames:
        k_state, k_view = jax.random.split(k)
        st = engine.sample_state(k_state, lib)
        cloud, _ = engine.observe(k_view, lib, st)
        return Frames(cloud, st.obj.astype(jnp.int32), st.part_states, st.camera_rotation, st.camera_position)

    return jax.vmap(one)(jax.random.split(key, num_frames))


def _unit(v: jax.Array, fallback: jax.Array) -> jax.Array:
    """(3,) v / |v|, or the unit ``fallback`` where v is (nearly) zero."""
    norm = jnp.linalg.norm(v)
    return jnp.where(norm > 1e-6, v / jnp.maximum(norm, 1e-6), fallback)


def _remove_directions(v: jax.Array, directions: jax.Array, use: jax.Array) -> jax.Array:
    """(3,) v without its components along the span of the used rows of ``directions`` (S, 3).

    Gram-Schmidt over the rows in order, so two used directions remove a plane.
    """
    basis = []
    for s in range(directions.shape[0]):
        d = directions[s]
        for b in basis:
            d = d - jnp.dot(d, b) * b
        norm = jnp.linalg.norm(d)
        d = jnp.where(use[s] & (norm > 1e-6), d / jnp.maximum(norm, 1e-6), 0.0)
        basis.append(d)
        v = v - jnp.dot(v, d) * d
    return v


def _random_perpendicular(key: jax.Array, directions: jax.Array, use: jax.Array) -> jax.Array:
    """A unit (3,) direction, uniform among those perpendicular to the used ``directions`` (S, 3)."""
    k_draw, k_spare = jax.random.split(key)
    v = _remove_directions(jax.random.normal(k_draw, (3,)), directions, use)
    spare = _remove_directions(jax.random.normal(k_spare, (3,)), directions, use)  # a degenerate first draw
    return _unit(v, _unit(spare, jnp.array([1.0, 0.0, 0.0])))


def _rotation(key: jax.Array) -> jax.Array:
    """A (3, 3) rotation uniform on SO(3) (a uniform unit quaternion)."""
    q = jax.random.normal(key, (4,))
    return geometry.quat_to_mat(q / jnp.linalg.norm(q))


def _affine(linear: jax.Array, centre: jax.Array) -> jax.Array:
    """(4, 4) x -> centre + linear (x - centre)."""
    return geometry.make_transform(linear, centre - linear @ centre)


def _part_motion(params: PartParams, q: jax.Array, kinds: tuple[int, ...]) -> jax.Array:
    """(4, 4) world rigid motion of a part from rest to slot values q (parent at rest)."""
    rest = jnp.where(params.active, params.rest, 0.0)
    pose = chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q, kinds)
    pose_rest = chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, rest, kinds)
    return pose.transform() @ geometry.inverse_transform(pose_rest.transform())


def _ancestor_motion(
    table: PartParams, subtrees: jax.Array, valid: jax.Array, states: jax.Array, part, kinds
) -> jax.Array:
    """(4, 4) world motion of the part's parent chain: the motions of the parts whose subtree holds the
    part's subtree, composed outermost first (library order: parents before children), as the engine
    poses bodies (``Engine._other_parts``)."""
    num = subtrees.shape[0]
    mine = subtrees[part]  # (Bn,)
    ancestor = valid & (jnp.arange(num) != part) & jnp.all(~mine | subtrees, axis=-1) & jnp.any(mine)
    motions = jax.vmap(lambda p, q: _part_motion(p, q, kinds))(table, states)  # (M, 4, 4)

    def compose(acc, x):
        inside, m = x
        return jnp.where(inside, acc @ m, acc), None

    motion, _ = jax.lax.scan(compose, jnp.eye(4), (ancestor, motions))
    return motion


def perturb_frame(
    key: jax.Array,
    cloud: PointCloud,
    obj: jax.Array,
    part_states: jax.Array,
    camera_rotation: jax.Array,
    camera_position: jax.Array,
    lib: ObjectLibrary,
    cfg: PseudoAnomalyConfig = PseudoAnomalyConfig(),
    kinds: tuple[int, ...] = DEFAULT_KINDS,
) -> PseudoAnomalies:
    """One frame (no leading B: cloud (N, ...), part_states (M, S)) -> its PseudoAnomalies (no leading B)."""
    k = jax.random.split(key, 14)
    table = lib.parts[obj]  # (M, ...)
    subtrees = lib.part_subtree[obj]  # (M, Bn)
    valid = lib.part_valid[obj]  # (M,)
    num_bodies = subtrees.shape[1]
    body = cloud.body  # (N,)
    known = (body >= 0) & (body < num_bodies)
    in_part = subtrees[:, jnp.clip(body, 0, num_bodies - 1)] & known  # (M, N)
    eligible = valid & (jnp.sum(in_part, axis=-1) >= cfg.min_points)  # (M,)

    # The part, uniformly among the eligible ones, and its joint tables at the frame's state.
    part = jax.random.categorical(k[0], jnp.where(eligible, 0.0, -jnp.inf)).astype(jnp.int32)
    part = jnp.where(jnp.any(eligible), part, 0)
    params = table[part]
    q = part_states[part]  # (S,)
    mask = in_part[part]  # (N,)
    count = jnp.maximum(jnp.sum(mask), 1)
    centroid = jnp.sum(jnp.where(mask[:, None], cloud.xyz, 0.0), axis=0) / count  # (3,) camera frame

    # World -> camera: x_c = R_wc^T (x_w - eye); directions d_c = R_wc^T d_w.
    camera_to_world = geometry.make_transform(camera_rotation, camera_position)
    world_to_camera = geometry.inverse_transform(camera_to_world)
    parent = _ancestor_motion(table, subtrees, valid, part_states, part, kinds)  # (4, 4) world
    pose = chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q, kinds)
    to_camera = world_to_camera @ parent
    anchors = pose.anchors @ to_camera[:3, :3].T + to_camera[:3, 3]  # (S, 3) camera frame
    axes = pose.axes @ to_camera[:3, :3].T  # (S, 3) camera frame, unit
    is_hinge = jnp.asarray(kinds) == HINGE
    hinge = params.active & is_hinge  # (S,)
    slide = params.active & ~is_hinge

    # (a) tilt: axis perpendicular to the hinge axis; pivot on the hinge line (the centroid for slides).
    rotation_axis = _random_perpendicular(k[1], axes, hinge)
    lo, hi = cfg.tilt_degrees
    angle = jnp.deg2rad(jax.random.uniform(k[2], minval=lo, maxval=hi))
    angle = angle * jnp.where(jax.random.bernoulli(k[3]), 1.0, -1.0)
    h = jnp.argmax(hinge)  # the (first) hinge slot
    foot = anchors[h] + jnp.dot(centroid - anchors[h], axes[h]) * axes[h]
    pivot = jnp.where(jnp.any(hinge), foot, centroid)
    tilt = _affine(geometry.axis_angle_to_mat(rotation_axis, angle), pivot)

    # (a) offset: perpendicular to every slide axis of the part.
    lo, hi = cfg.offset_metres
    offset = _random_perpendicular(k[4], axes, slide) * jax.random.uniform(k[5], minval=lo, maxval=hi)
    shift = geometry.make_transform(jnp.eye(3), offset)

    # (b) geometry: scaling along a random frame, or a shear, about the centroid.
    frame = _rotation(k[6])
    lo, hi = cfg.scale_range
    factors = 1.0 + jax.random.uniform(k[7], (3,), minval=lo, maxval=hi) * jnp.where(
        jax.random.bernoulli(k[12], shape=(3,)), 1.0, -1.0
    )
    scaling = (frame * factors) @ frame.T
    lo, hi = cfg.shear_range
    amount = jax.random.uniform(k[8], minval=lo, maxval=hi) * jnp.where(
        jax.random.bernoulli(k[13]), 1.0, -1.0
    )
    shear = jnp.eye(3) + amount * jnp.outer(frame[:, 0], frame[:, 1])
    linear = jnp.where(jax.random.uniform(k[9]) < cfg.shear_probability, shear, scaling)
    edit = _affine(linear, centroid)

    # (c) over-travel along the primary joint, past its opening end (the end farther from rest).
    primary = params.primary
    low, high = params.range[primary, 0], params.range[primary, 1]
    rest = jnp.where(params.active[primary], params.rest[primary], 0.0)
    opens_up = jnp.abs(high - rest) >= jnp.abs(low - rest)
    span = high - low
    revolute = jnp.asarray(kinds)[primary] == HINGE
    lo, hi = cfg.over_travel_range
    extra = jax.random.uniform(k[10], minval=lo, maxval=hi) * span
    extra = jnp.where(revolute, jnp.minimum(extra, 2 * math.pi - span), extra)
    can_travel = params.limited[primary] & params.active[primary] & (span > 0) & (extra >= lo * span)
    joint_value = jnp.where(opens_up, high + extra, low - extra)
    q_over = q.at[primary].set(joint_value)
    pose_over = chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q_over, kinds)
    # World motion of the subtree: G P(q') P(q)^-1 G^-1 (G the parent chain's motion), seen from the camera.
    joint_step = pose_over.transform() @ geometry.inverse_transform(pose.transform())
    travel_world = parent @ joint_step @ geometry.inverse_transform(parent)
    travel = world_to_camera @ travel_world @ camera_to_world

    # The kind, among those that apply to the part; the frame stays normal if none does.
    applies = jnp.array([True, True, True, True]).at[OVER_TRAVEL].set(can_travel)
    weights = jnp.where(applies, jnp.asarray(cfg.kind_weights, jnp.float32), 0.0)
    logits = jnp.where(weights > 0, jnp.log(jnp.maximum(weights, 1e-30)), -jnp.inf)
    kind = jax.random.categorical(k[11], logits).astype(jnp.int32)
    anomalous = (
        (jax.random.uniform(jax.random.fold_in(key, 1)) < cfg.anomaly_probability)
        & jnp.any(eligible)
        & (jnp.sum(weights) > 0)
    )
    transform = jnp.stack([tilt, shift, edit, travel])[kind]
    transform = jnp.where(anomalous, transform, jnp.eye(4))
    point_label = mask & anomalous

    moved = geometry.apply_transform(transform, cloud.xyz)  # (N, 3)
    # Normals of an affine map: n' ~ L^-T n (row vectors: n L^-1), then re-faced to the camera.
    normal = cloud.normal @ jnp.linalg.inv(transform[:3, :3])
    normal = normal / jnp.maximum(jnp.linalg.norm(normal, axis=-1, keepdims=True), 1e-9)
    normal = jnp.where(jnp.sum(normal * moved, axis=-1, keepdims=True) > 0, -normal, normal)
    is_tilt = anomalous & (kind == TILT)
    return PseudoAnomalies(
        xyz=jnp.where(point_label[:, None], moved, cloud.xyz),
        normal=jnp.where(point_label[:, None], normal, cloud.normal),
        frame_label=anomalous,
        point_label=point_label,
        part=jnp.where(anomalous, part, -1).astype(jnp.int32),
        kind=jnp.where(anomalous, kind, -1).astype(jnp.int32),
        transform=transform,
        pivot=jnp.where(kind == TILT, pivot, centroid),
        rotation_axis=jnp.where(is_tilt, rotation_axis, 0.0),
        angle=jnp.where(is_tilt, angle, 0.0),
        joint_value=jnp.where(anomalous & (kind == OVER_TRAVEL), joint_value, q[primary]),
    )


def perturb(
    key: jax.Array,
    frames,
    lib: ObjectLibrary,
    cfg: PseudoAnomalyConfig = PseudoAnomalyConfig(),
    kinds: tuple[int, ...] = DEFAULT_KINDS,
) -> PseudoAnomalies:
    """A batch of normal frames -> pseudo-anomalous ones (about ``anomaly_probability`` of them).

    ``frames``: :class:`Frames` or the engine's :class:`~mjx_iad.sim.interaction.Interaction` (its
    fields ``cloud`` (B, N, ...), ``object`` (B,), ``part_states`` (B, M, S), ``camera_rotation``
    (B, 3, 3), ``camera_position`` (B, 3)); ``lib`` the library the frames were observed from;
    ``kinds`` the engine's slot kinds (``engine.kinds``; the default template's by default). Pure and
    jittable with ``cfg`` and ``kinds`` static. One key per call; frame b uses ``fold_in(key, b)``.
    """
    num = frames.object.shape[0]
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(num))
    return jax.vmap(lambda k, c, o, s, r, e: perturb_frame(k, c, o, s, r, e, lib, cfg, kinds))(
        keys, frames.cloud, frames.object, frames.part_states, frames.camera_rotation, frames.camera_position
    )
