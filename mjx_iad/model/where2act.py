"""A Where2Act-style actionability and joint network: the agent of baselines C, D and E (paper, section 4.3).

Where2Act (Mo et al., ICCV 2021) scores an action a = (p, u) by the probability that it moves a part
(its *actionability*); baselines C, D and E use it to choose actions, and D also predicts each moving
part's joint (type and axis) to compare with the observed motion. Both run on one PTv3-style backbone
(:class:`~mjx_iad.model.backbone.PointTransformer`, the motion prior's), trained from the same engine
batches as the motion prior, with our suction gripper (the label is the engine's ``success``):

- actionability head: ``concat(F_p, u) -> MLP -> logit``, split like the motion prior's mask head:
  ``concat(F_p, u) W = F_p W_f + u W_u``, so :meth:`Where2Act.actionability_map` scores every point x
  every direction with ``F W_f`` once per state and ``u W_u`` once per direction;
- joint head, per point: ``F_i -> MLP -> (movable logit, 2 type logits (hinge, slide), axis, pivot)``;
  the axis is unit and sign-free, the pivot is the offset from the point to the closest point of its
  hinge line (the paper's D pools these over a segmented part: :func:`pool_joint`).

Use the methods through ``model.apply``::

    model = Where2Act(Where2ActConfig.small())
    params = model.init(key, xyz, features, cloud_index, direction)
    prediction = model.apply(params, xyz, features, cloud_index, direction)             # training
    F = model.apply(params, xyz, features, method=Where2Act.encode)                      # once per state
    logits = model.apply(params, F, cloud_index, direction, method=Where2Act.actionability)  # (B, K)
    grid = model.apply(params, F, directions, method=Where2Act.actionability_map)        # (B, N, D)
    joints = model.apply(params, F, method=Where2Act.joints)                             # per point

With ``train=True`` and ``shuffle_orders`` pass ``rngs={"shuffle": key}``. Labels come from an engine
batch with :func:`where2act_labels`, the loss and metrics from :func:`where2act_loss`.

Frames and units: camera frame (OpenCV: x right, y down, z forward), metres, radians; the world frame
is Z up; a camera is (R_wc, eye) with p_w = R_wc p_c + eye. Joint types use the template's codes
(:data:`mjx_iad.sim.template.KINDS`): 0 hinge, 1 slide.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mjx_iad import geometry
from mjx_iad.model.backbone import PointTransformer, compute_dtype, gather_points
from mjx_iad.model.config import BackboneConfig, MotionPriorConfig, _fail, _fields
from mjx_iad.model.motion_prior import count_parameters
from mjx_iad.observe.camera import world_to_camera
from mjx_iad.sim.kinematics import chain_pose
from mjx_iad.sim.library import ObjectLibrary
from mjx_iad.sim.template import KINDS, TemplateConfig, slot_kinds

__all__ = [
    "HINGE",
    "SLIDE",
    "JointPrediction",
    "PartJoint",
    "Where2Act",
    "Where2ActConfig",
    "Where2ActHeadConfig",
    "Where2ActLabels",
    "Where2ActLossConfig",
    "Where2ActPrediction",
    "count_parameters",
    "line_offset",
    "pool_joint",
    "where2act_labels",
    "where2act_loss",
]

HINGE, SLIDE = KINDS["hinge"], KINDS["slide"]  # 0, 1: the class indices of ``type_logits``
JOINT_TYPES = 2


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Where2ActHeadConfig:
    """Hidden layer sizes of the actionability head and the per-point joint head."""

    action_hidden: tuple[int, ...] = (128, 128)  # concat(F_p, u) -> ... -> 1 logit; the first layer is split
    joint_hidden: tuple[int, ...] = (128, 128)  # F_i -> ... -> 1 + 2 + 3 + 3 outputs

    def __post_init__(self):
        for name in ("action_hidden", "joint_hidden"):
            sizes = getattr(self, name)
            if not sizes or any(h < 1 for h in sizes):
                _fail(
                    f"Where2ActHeadConfig.{name}",
                    f"{sizes!r} needs at least one positive layer size",
                    "give e.g. (128, 128)",
                )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Where2ActHeadConfig:
        return cls(**_fields(cls, d))


@dataclass(frozen=True)
class Where2ActConfig:
    """The network: the motion prior's backbone configuration and the two heads.

    A checkpoint stores ``to_dict()`` as JSON beside the parameters; ``from_dict`` rebuilds it.
    """

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    heads: Where2ActHeadConfig = field(default_factory=Where2ActHeadConfig)

    def to_dict(self) -> dict[str, Any]:
        return {"backbone": self.backbone.to_dict(), "heads": self.heads.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Where2ActConfig:
        d = _fields(cls, d)
        return cls(
            backbone=BackboneConfig.from_dict(d.get("backbone", {})),
            heads=Where2ActHeadConfig.from_dict(d.get("heads", {})),
        )

    @classmethod
    def small(cls) -> Where2ActConfig:
        """CPU / test preset: the motion prior's small backbone (N % 16 == 0), heads of 64 units."""
        return cls(
            backbone=MotionPriorConfig.small().backbone,
            heads=Where2ActHeadConfig(action_hidden=(64, 64), joint_hidden=(64, 64)),
        )

    @classmethod
    def base(cls) -> Where2ActConfig:
        """GPU preset for N = 4096 (N % 64 == 0): the motion prior's base backbone (bf16 compute),
        3.28M parameters (12.5 MiB in float32, under the 16 MiB checkpoint budget)."""
        return cls(backbone=MotionPriorConfig.base().backbone, heads=Where2ActHeadConfig())


# ---------------------------------------------------------------------------------------------
# Network
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class JointPrediction:
    """Per-point joint predictions (camera frame, metres)."""

    movable_logit: jax.Array  # (B, N) the point lies on a movable part
    type_logits: jax.Array  # (B, N, 2) logits of (hinge, slide)
    axis: jax.Array  # (B, N, 3) unit joint axis direction, sign-free
    pivot: jax.Array  # (B, N, 3) hinges: closest point on the hinge line minus the point, metres


@struct.dataclass
class Where2ActPrediction(JointPrediction):
    """Joint predictions per point plus the actionability of K actions per state."""

    actionability_logit: jax.Array = None  # (B, K) logit of P(the action moves a part)


def _unit(v: jax.Array) -> jax.Array:
    """(..., 3) -> unit vectors; the 1e-12 floor keeps value and gradient finite at 0."""
    return v / jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True) + 1e-12)


class ActionabilityHead(nn.Module):
    """``(F_p, u) -> logit`` with a split first layer (``F W_f + u W_u + b``), so the per-point half runs
    once per state and the per-direction half once per direction."""

    hidden: tuple[int, ...] = (128, 128)
    dtype: str = "float32"

    def setup(self):
        dtype = compute_dtype(self.dtype)
        self.feature_proj = nn.Dense(self.hidden[0], dtype=dtype)  # W_f and the layer's bias
        self.direction_proj = nn.Dense(self.hidden[0], use_bias=False, dtype=dtype)  # W_u
        self.layers = [nn.Dense(width, dtype=dtype) for width in self.hidden[1:]]
        self.out = nn.Dense(1, dtype=dtype)

    def feature_half(self, features: jax.Array) -> jax.Array:
        """(..., d) F -> (..., h) F W_f + b."""
        return self.feature_proj(features.astype(compute_dtype(self.dtype)))

    def direction_half(self, direction: jax.Array) -> jax.Array:
        """(..., 3) u -> (..., h) u W_u."""
        return self.direction_proj(direction.astype(compute_dtype(self.dtype)))

    def combine(self, summed: jax.Array) -> jax.Array:
        """(..., h) first-layer pre-activations -> (...,) float32 logits."""
        h = nn.gelu(summed)
        for layer in self.layers:
            h = nn.gelu(layer(h))
        return self.out(h)[..., 0].astype(jnp.float32)

    def __call__(self, action_features: jax.Array, direction: jax.Array) -> jax.Array:
        """(B, K, d) F_p and (B, K, 3) u -> (B, K) logits."""
        return self.combine(self.feature_half(action_features) + self.direction_half(direction))


class JointHead(nn.Module):
    """``F_i -> MLP -> (movable logit, type logits, unit axis, pivot offset)`` for every point."""

    hidden: tuple[int, ...] = (128, 128)
    dtype: str = "float32"

    @nn.compact
    def __call__(self, features: jax.Array) -> JointPrediction:
        dtype = compute_dtype(self.dtype)
        h = features.astype(dtype)
        for i, width in enumerate(self.hidden):
            h = nn.gelu(nn.Dense(width, dtype=dtype, name=f"dense{i}")(h))
        out = nn.Dense(1 + JOINT_TYPES + 3 + 3, dtype=dtype, name="out")(h).astype(jnp.float32)
        return JointPrediction(
            movable_logit=out[..., 0],
            type_logits=out[..., 1 : 1 + JOINT_TYPES],
            axis=_unit(out[..., 1 + JOINT_TYPES : 4 + JOINT_TYPES]),
            pivot=out[..., 4 + JOINT_TYPES :],
        )


class Where2Act(nn.Module):
    config: Where2ActConfig = Where2ActConfig()

    def setup(self):
        cfg = self.config
        self.backbone = PointTransformer(cfg.backbone)
        self.action_head = ActionabilityHead(cfg.heads.action_hidden, cfg.backbone.dtype)
        self.joint_head = JointHead(cfg.heads.joint_hidden, cfg.backbone.dtype)

    def encode(self, xyz: jax.Array, features: jax.Array, train: bool = False) -> jax.Array:
        """(B, N, 3) camera-frame points, (B, N, 6) RGB + normal -> F (B, N, d) float32."""
        return self.backbone(xyz, features, train)

    def actionability(self, features: jax.Array, cloud_index: jax.Array, direction: jax.Array) -> jax.Array:
        """F (B, N, d), cloud_index (B, K) int32 (the cloud point at p), u (B, K, 3) unit, camera frame
        -> (B, K) logits of P(a suction pull / push at p along u moves a part)."""
        return self.action_head(gather_points(features, cloud_index), direction)

    def actionability_map(self, features: jax.Array, direction: jax.Array) -> jax.Array:
        """F (B, N, d), D directions (B, D, 3) -> (B, N, D) logits of every point with every direction.

        The same function as :meth:`actionability` at (i, u_j); the per-point actionability map of
        Where2Act is ``sigmoid(logits).mean(-1)`` over directions sampled on the sphere.
        """
        head = self.action_head
        summed = head.feature_half(features)[:, :, None, :] + head.direction_half(direction)[:, None, :, :]
        return head.combine(summed)

    def joints(self, features: jax.Array) -> JointPrediction:
        """F (B, N, d) -> per-point :class:`JointPrediction`."""
        return self.joint_head(features)

    def __call__(
        self,
        xyz: jax.Array,
        features: jax.Array,
        cloud_index: jax.Array,
        direction: jax.Array,
        train: bool = False,
    ) -> Where2ActPrediction:
        """One backbone pass per state; K actions per state and the per-point joints: the training pass."""
        features_ = self.encode(xyz, features, train)
        joints = self.joints(features_)
        return Where2ActPrediction(
            **{k: getattr(joints, k) for k in JointPrediction.__dataclass_fields__},
            actionability_logit=self.actionability(features_, cloud_index, direction),
        )


# ---------------------------------------------------------------------------------------------
# Labels from an engine batch
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class Where2ActLabels:
    """Targets of one engine batch (B states, K actions, N cloud points, M part slots), camera frame.

    Per point, the fields describe the innermost part whose subtree holds the point's body (its
    joint: the part's first used template slot) in the observed state; static points carry zeros.
    """

    # per action
    success: jax.Array  # (B, K) bool: the engine's label (the action moved a part)
    valid: jax.Array  # (B, K) bool
    # per point
    movable: jax.Array  # (B, N) bool: on a movable part
    part: jax.Array  # (B, N) int32 library part index within the object, -1 on static bodies
    joint_type: jax.Array  # (B, N) int32 0 hinge, 1 slide (0 on static points: mask with movable)
    axis: jax.Array  # (B, N, 3) unit joint axis (the joint's own sign), zeros on static points
    anchor: jax.Array  # (B, N, 3) a point of the joint line (for hinges the hinge line), metres
    pivot: jax.Array  # (B, N, 3) hinges: closest point of the hinge line minus the point; else zeros
    # per part of the observed object (rows of padding: zeros; joint_type 0)
    part_valid: jax.Array  # (B, M) bool
    part_type: jax.Array  # (B, M) int32
    part_axis: jax.Array  # (B, M, 3)
    part_anchor: jax.Array  # (B, M, 3)

    @property
    def hinge(self) -> jax.Array:
        """(B, N) bool: points on a hinged part (where the pivot counts)."""
        return self.movable & (self.joint_type == HINGE)

    def gather(self, index: jax.Array, xyz: jax.Array | None = None) -> Where2ActLabels:
        """The labels of a re-indexed cloud: ``index`` (B, N) as returned by the training augmentation
        (new point i is old point index[:, i]); with ``xyz`` (B, N, 3), the new (noisy) points, the
        pivot is recomputed for them, so it stays the exact offset to the hinge line."""

        def take(x):
            return jnp.take_along_axis(x, index.reshape(index.shape + (1,) * (x.ndim - 2)), axis=1)

        out = self.replace(
            movable=take(self.movable),
            part=take(self.part),
            joint_type=take(self.joint_type),
            axis=take(self.axis),
            anchor=take(self.anchor),
            pivot=take(self.pivot),
        )
        if xyz is not None:
            out = out.replace(
                pivot=jnp.where(out.hinge[..., None], line_offset(xyz, out.anchor, out.axis), 0.0)
            )
        return out


def line_offset(points: jax.Array, anchor: jax.Array, axis: jax.Array) -> jax.Array:
    """(..., 3) points, (..., 3) a point of each line, (..., 3) unit directions -> (..., 3) the offset
    from each point to the closest point of its line (perpendicular to the line)."""
    rel = points - anchor
    return jnp.sum(rel * axis, axis=-1, keepdims=True) * axis - rel


def _observed_joints(lib: ObjectLibrary, obj, part_states, kinds: tuple[int, ...]):
    """World-frame joint line of every part of one object in the observed state.

    ``part_states`` (M, S) slot values. Returns (type (M,), axis (M, 3), anchor (M, 3), subtree
    (M, Bn) of the valid parts). A part's :class:`~mjx_iad.sim.template.PartParams` pose it with its
    parent at rest; its joint line moves with every part above it, so it is carried by the rigid
    motions (from rest) of its ancestors, outermost first (the engine poses bodies the same way).
    """
    table = lib.parts[obj]  # (M, ...)
    valid = lib.part_valid[obj]  # (M,)
    subtree = lib.part_subtree[obj] & valid[:, None]  # (M, Bn)
    num = subtree.shape[0]
    rest = jnp.where(table.active, table.rest, 0.0)  # (M, S)

    def pose(params, q):
        return chain_pose(params.frame_pos, params.frame_quat, params.pos, params.axis, q, kinds)

    observed = jax.vmap(pose)(table, part_states)  # anchors / axes (M, S, 3): after the earlier slots
    motion = jax.vmap(lambda a, b: a.transform() @ geometry.inverse_transform(b.transform()))(
        observed, jax.vmap(pose)(table, rest)
    )  # (M, 4, 4) each part's motion from rest, parent at rest
    # Subtrees of a tree are nested or disjoint; of two nested parts the ancestor has the lower index
    # (library parts follow MuJoCo's body order, parents first).
    order = jnp.arange(num)
    ancestor = (subtree[:, None, :] & subtree[None, :, :]).any(-1) & (
        order[:, None] < order[None, :]
    )  # [j, m]

    def compose(acc, x):
        is_ancestor, m = x  # (M,), (4, 4)
        return jnp.where(is_ancestor[:, None, None], acc @ m, acc), None

    carry, _ = jax.lax.scan(compose, jnp.broadcast_to(jnp.eye(4), (num, 4, 4)), (ancestor, motion))
    slot = jnp.argmax(table.active, axis=-1)  # (M,) the first used slot (a chain's original joint)
    axis = jnp.take_along_axis(observed.axes, slot[:, None, None], axis=1)[:, 0]  # (M, 3)
    anchor = jnp.take_along_axis(observed.anchors, slot[:, None, None], axis=1)[:, 0]
    axis = jnp.einsum("mij,mj->mi", carry[:, :3, :3], axis)
    anchor = jnp.einsum("mij,mj->mi", carry[:, :3, :3], anchor) + carry[:, :3, 3]
    kind = jnp.asarray(kinds, jnp.int32)[slot]
    return jnp.where(valid, kind, 0), _unit(axis), anchor, subtree


def where2act_labels(
    batch, lib: ObjectLibrary, template: TemplateConfig = TemplateConfig()
) -> Where2ActLabels:
    """Targets of :func:`where2act_loss` from an engine batch (:class:`mjx_iad.sim.interaction.Interaction`,
    B states x K actions) and the library that made it. Pure and jittable (``template`` is static: the
    engine's ``EngineConfig.template``, whose slot kinds the library's tables follow).

    A cloud point's part is the innermost part whose subtree holds its body (``cloud.body``); its joint
    is that part's first used slot (for a stacked chain, the original joint: an anomaly's extra DoF
    comes after it). The joint line is taken at the observed state ``batch.part_states`` (moved by
    the part's own earlier slots and by every ancestor part) and mapped to the camera frame with
    ``camera_rotation`` / ``camera_position``.
    """
    kinds = tuple(int(k) for k in slot_kinds(template))
    if lib.parts.active.shape[-1] != len(kinds):
        raise ValueError(f"library has {lib.parts.active.shape[-1]} slots, template {template.slots}")

    def one(xyz, body, obj, part_states, r_wc, eye):
        kind, axis_w, anchor_w, subtree = _observed_joints(lib, obj, part_states, kinds)
        axis_c = axis_w @ r_wc  # directions: p_c = R_wc^T (p_w - eye)
        anchor_c = world_to_camera(anchor_w, r_wc, eye)
        num = subtree.shape[0]
        body_part = jnp.max(jnp.where(subtree, jnp.arange(num)[:, None], -1), axis=0)  # (Bn,) innermost
        part = body_part[body]  # (N,)
        movable = part >= 0
        index = jnp.maximum(part, 0)
        joint_type = jnp.where(movable, kind[index], 0)
        axis = jnp.where(movable[:, None], axis_c[index], 0.0)
        anchor = jnp.where(movable[:, None], anchor_c[index], 0.0)
        hinge = movable & (joint_type == HINGE)
        pivot = jnp.where(hinge[:, None], line_offset(xyz, anchor, axis), 0.0)
        valid = lib.part_valid[obj]
        return (
            movable,
            part.astype(jnp.int32),
            joint_type,
            axis,
            anchor,
            pivot,
            valid,
            kind,
            jnp.where(valid[:, None], axis_c, 0.0),
            jnp.where(valid[:, None], anchor_c, 0.0),
        )

    out = jax.vmap(one)(
        batch.cloud.xyz,
        batch.cloud.body,
        batch.object,
        batch.part_states,
        batch.camera_rotation,
        batch.camera_position,
    )
    movable, part, joint_type, axis, anchor, pivot, part_valid, part_type, part_axis, part_anchor = out
    return Where2ActLabels(
        success=batch.success.astype(bool),
        valid=batch.valid.astype(bool),
        movable=movable,
        part=part,
        joint_type=joint_type,
        axis=axis,
        anchor=anchor,
        pivot=pivot,
        part_valid=part_valid,
        part_type=part_type,
        part_axis=part_axis,
        part_anchor=part_anchor,
    )


# ---------------------------------------------------------------------------------------------
# Loss and metrics
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Where2ActLossConfig:
    """Weights of the terms (BCEs and the CE in nats, 0.69 at chance; the axis term in [0, 1]).

    ``pivot`` is per metre of pivot error, as the motion prior's ``lambda_L2``: a hinge line off by
    0.2 m costs as much as a type error. ``actionability_positive_weight`` multiplies the BCE of
    successful actions (Where2Act balances positives and negatives; > 1 does that when random
    actions rarely succeed).
    """

    actionability: float = 1.0
    movable: float = 1.0
    joint_type: float = 1.0
    axis: float = 1.0
    pivot: float = 5.0
    actionability_positive_weight: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Where2ActLossConfig:
        return cls(**_fields(cls, d))


def _weighted_bce(logits: jax.Array, targets: jax.Array, positive_weight: float = 1.0) -> jax.Array:
    """Elementwise binary cross-entropy of logits, the positive term scaled by ``positive_weight``."""
    return -(
        positive_weight * targets * jax.nn.log_sigmoid(logits) + (1 - targets) * jax.nn.log_sigmoid(-logits)
    )


def where2act_loss(
    prediction: Where2ActPrediction, labels: Where2ActLabels, cfg: Where2ActLossConfig = Where2ActLossConfig()
):
    """-> (scalar loss, dict of scalar metrics).

    BCE of the actionability over valid actions; BCE of movable over all points; over movable points
    the CE of the joint type and ``1 - |cos|`` of the axis (sign-free); over hinge points the L2
    distance of the pivot (metres). Each term is a mean over its own set (0 where the set is empty).
    Metrics: ``actionability_accuracy`` (logit > 0 vs success), ``movable_iou`` (per state, mean over
    states; 1 where both are empty), ``joint_type_accuracy``, ``axis_error_deg`` (the angle between the
    lines, in [0, 90]), ``pivot_error_m``, the terms and the counts.
    """

    def mean(x, weight):
        return jnp.sum(x * weight) / jnp.maximum(jnp.sum(weight), 1.0)

    valid = labels.valid.astype(jnp.float32)  # (B, K)
    success = labels.success.astype(jnp.float32)
    movable = labels.movable.astype(jnp.float32)  # (B, N)
    hinge = labels.hinge.astype(jnp.float32)

    action_bce = mean(
        _weighted_bce(prediction.actionability_logit, success, cfg.actionability_positive_weight), valid
    )
    movable_bce = jnp.mean(_weighted_bce(prediction.movable_logit, movable))
    log_probs = jax.nn.log_softmax(prediction.type_logits, axis=-1)  # (B, N, 2)
    type_ce = mean(-jnp.take_along_axis(log_probs, labels.joint_type[..., None], axis=-1)[..., 0], movable)
    cosine = jnp.abs(jnp.sum(prediction.axis * labels.axis, axis=-1))  # (B, N)
    axis_loss = mean(1.0 - cosine, movable)
    pivot_distance = jnp.sqrt(jnp.sum((prediction.pivot - labels.pivot) ** 2, axis=-1) + 1e-12)
    pivot_loss = mean(pivot_distance, hinge)
    loss = (
        cfg.actionability * action_bce
        + cfg.movable * movable_bce
        + cfg.joint_type * type_ce
        + cfg.axis * axis_loss
        + cfg.pivot * pivot_loss
    )

    sg = jax.lax.stop_gradient
    action_correct = ((prediction.actionability_logit > 0) == labels.success).astype(jnp.float32)
    predicted_movable = prediction.movable_logit > 0
    intersection = jnp.sum(predicted_movable & labels.movable, axis=-1)
    union = jnp.sum(predicted_movable | labels.movable, axis=-1)
    iou = jnp.where(union > 0, intersection / jnp.maximum(union, 1), 1.0)  # (B,)
    type_correct = (jnp.argmax(prediction.type_logits, axis=-1) == labels.joint_type).astype(jnp.float32)
    angle = jnp.degrees(jnp.arccos(jnp.clip(sg(cosine), 0.0, 1.0)))
    metrics = {
        "loss": loss,
        "actionability_bce": action_bce,
        "movable_bce": movable_bce,
        "joint_type_ce": type_ce,
        "axis_loss": axis_loss,
        "pivot_loss": pivot_loss,
        "actionability_accuracy": mean(action_correct, valid),
        "success_rate": mean(success, valid),  # the labels' positive share (chance level of the accuracy)
        "movable_iou": jnp.mean(iou),
        "joint_type_accuracy": mean(type_correct, movable),
        "axis_error_deg": mean(angle, movable),
        "pivot_error_m": mean(sg(pivot_distance), hinge),
        "valid_actions": jnp.sum(valid),
        "movable_points": jnp.sum(movable),
        "hinge_points": jnp.sum(hinge),
    }
    return loss, metrics


# ---------------------------------------------------------------------------------------------
# Pooling over a part (baseline D)
# ---------------------------------------------------------------------------------------------


@struct.dataclass
class PartJoint:
    """One joint per state pooled from per-point predictions (camera frame, metres)."""

    type_probability: jax.Array  # (B, 2) mean softmax of (hinge, slide) over the segment
    axis: jax.Array  # (B, 3) unit, sign-free: the principal direction of the points' axis lines
    origin: jax.Array  # (B, 3) a point of the hinge line: the weighted mean of x_i + pivot_i
    weight: jax.Array  # (B,) total weight of the segment


def pool_joint(xyz: jax.Array, joints: JointPrediction, weight: jax.Array) -> PartJoint:
    """Pool per-point joints over a segment (paper, D: segmentation, then pooling over each part).

    ``xyz`` (B, N, 3), ``weight`` (B, N) >= 0 (e.g. a predicted part mask times sigmoid(movable)).
    The axis is the top eigenvector of sum_i w_i a_i a_i^T, so opposite signs agree instead of
    cancelling; the origin averages the points' predicted feet on the hinge line.
    """
    w = weight.astype(jnp.float32)
    total = jnp.sum(w, axis=-1)  # (B,)
    norm = jnp.maximum(total, 1e-12)[:, None]
    probability = jnp.sum(w[..., None] * jax.nn.softmax(joints.type_logits, axis=-1), axis=1) / norm
    scatter = jnp.einsum("bn,bni,bnj->bij", w, joints.axis, joints.axis)  # (B, 3, 3)
    _, vectors = jnp.linalg.eigh(scatter)  # ascending eigenvalues
    origin = jnp.sum(w[..., None] * (xyz + joints.pivot), axis=1) / norm
    return PartJoint(type_probability=probability, axis=vectors[..., :, -1], origin=origin, weight=total)
