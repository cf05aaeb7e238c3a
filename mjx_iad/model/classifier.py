"""The frame-wise anomaly classifier of baselines A, B and C (paper, section 4.3).

"For A-C, we implement a frame-by-frame anomaly classifier using a Point Transformer-based model. They
take a single point cloud frame as input and predict an anomaly label. The classifier is trained
using normal frames and augmented pseudo-anomaly frames, generated online" (:mod:`mjx_iad.pseudo_anomalies`).

Network: the motion prior's PTv3-style backbone (:class:`mjx_iad.model.backbone.PointTransformer`)
gives per-point features F (B, N, d); a point head (MLP on F_i) gives a per-point anomaly logit, and
a frame head (MLP on the concatenated mean and max of F over the points) a frame logit::

    model = FrameClassifier(ClassifierConfig.small())
    params = model.init(key, xyz, features)                     # xyz (B, N, 3), features (B, N, 6)
    prediction = model.apply(params, xyz, features)             # ClassifierPrediction
    prediction = model.apply(params, xyz, features, train=True, rngs={"shuffle": key})   # training
    loss, metrics = classifier_loss(prediction, frame_label, point_label, config)

The per-point logits let the AD evaluation score every ground-truth part (:func:`part_scores`: the
mean anomaly probability of the points each part shows), as it maps predicted masks to parts by body
ids; the frame logit is the paper's frame label. Both pooling and the per-point MLP are symmetric in
the points, so the outputs are permutation equivariant (invariant for the frame logit) up to the
backbone's serialization ties (points in one finest grid cell keep their input order).

Camera frame (OpenCV: x right, y down, z forward), metres; features are RGB in [0, 1] + unit normals.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from converters.errors import InputError
from mjx_iad.model.backbone import PointTransformer, compute_dtype
from mjx_iad.model.config import BackboneConfig, MotionPriorConfig, _fields

REDUCTIONS = ("mean", "max")


@dataclass(frozen=True)
class ClassifierConfig:
    """The network (backbone and head sizes) and the loss weights of :func:`classifier_loss`.

    Loss: ``frame_weight * BCE(frame) + point_weight * weighted-mean BCE(points)``, positives (the
    perturbed points, a small share of a cloud) weighted ``point_positive_weight`` against 1.
    """

    backbone: BackboneConfig = field(default_factory=BackboneConfig)
    point_hidden: tuple[int, ...] = (64, 64)  # F_i -> ... -> 1 logit
    frame_hidden: tuple[int, ...] = (128, 64)  # concat(mean F, max F) -> ... -> 1 logit
    frame_weight: float = 1.0
    point_weight: float = 1.0
    point_positive_weight: float = 4.0

    def __post_init__(self):
        for name in ("point_hidden", "frame_hidden"):
            if any(h < 1 for h in getattr(self, name)):
                raise InputError(
                    None, f"ClassifierConfig.{name}", "layer sizes must be >= 1", "give e.g. (64, 64)"
                )
        for name in ("frame_weight", "point_weight", "point_positive_weight"):
            if getattr(self, name) < 0:
                raise InputError(
                    None, f"ClassifierConfig.{name}", "must be >= 0", "give a non-negative weight"
                )

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["backbone"] = self.backbone.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClassifierConfig:
        d = _fields(cls, d)
        return cls(**{**d, "backbone": BackboneConfig.from_dict(d.get("backbone", {}))})

    @classmethod
    def small(cls) -> ClassifierConfig:
        """CPU / test preset: the motion prior's small backbone (N % 16 == 0)."""
        return cls(backbone=MotionPriorConfig.small().backbone, point_hidden=(32, 32), frame_hidden=(64, 32))

    @classmethod
    def base(cls) -> ClassifierConfig:
        """GPU preset for N = 4096 (N % 64 == 0): the motion prior's base backbone (bf16 compute)."""
        return cls(backbone=MotionPriorConfig.base().backbone)


@struct.dataclass
class ClassifierPrediction:
    point_logits: jax.Array  # (B, N) float32: the point is part of an anomaly (sigmoid -> probability)
    frame_logit: jax.Array  # (B,) float32: the frame shows an anomaly


class Mlp(nn.Module):
    """GELU MLP ending in one float32 logit per row: (..., C) -> (...,)."""

    hidden: tuple[int, ...]
    dtype: str = "float32"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        h = x.astype(dtype)
        for i, width in enumerate(self.hidden):
            h = nn.gelu(nn.Dense(width, dtype=dtype, name=f"dense{i}")(h))
        return nn.Dense(1, dtype=dtype, name="out")(h)[..., 0].astype(jnp.float32)


class FrameClassifier(nn.Module):
    """``(xyz (B, N, 3) camera frame, features (B, N, 6) RGB + normal) -> ClassifierPrediction``."""

    config: ClassifierConfig = ClassifierConfig()

    def setup(self):
        cfg = self.config
        self.backbone = PointTransformer(cfg.backbone)
        self.point_head = Mlp(cfg.point_hidden, cfg.backbone.dtype)
        self.frame_head = Mlp(cfg.frame_hidden, cfg.backbone.dtype)

    def encode(self, xyz: jax.Array, features: jax.Array, train: bool = False) -> jax.Array:
        """(B, N, 3), (B, N, 6) -> F (B, N, d) float32."""
        return self.backbone(xyz, features, train)

    def heads(self, features: jax.Array) -> ClassifierPrediction:
        """F (B, N, d) -> per-point logits and the frame logit of the pooled (mean, max) features."""
        pooled = jnp.concatenate([jnp.mean(features, axis=1), jnp.max(features, axis=1)], axis=-1)  # (B, 2d)
        return ClassifierPrediction(
            point_logits=self.point_head(features), frame_logit=self.frame_head(pooled)
        )

    def __call__(self, xyz: jax.Array, features: jax.Array, train: bool = False) -> ClassifierPrediction:
        return self.heads(self.encode(xyz, features, train))


def classifier_loss(
    prediction: ClassifierPrediction, frame_label: jax.Array, point_label: jax.Array, cfg: ClassifierConfig
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """BCE of the frame logit + weighted BCE of the point logits -> (scalar loss, dict of scalar metrics).

    ``frame_label`` (B,) bool, ``point_label`` (B, N) bool (:class:`mjx_iad.pseudo_anomalies.PseudoAnomalies`).
    The point term is the weighted mean over all B N points, positives weighted ``point_positive_weight``.
    Metrics: ``frame_accuracy`` (logit > 0), ``point_accuracy``, ``point_iou`` (per frame, 1 where
    neither prediction nor label has a point, averaged over frames), ``anomalous_point_iou`` (over the
    anomalous frames only; 0 if there are none), and the two BCE terms.
    """
    frame_target = frame_label.astype(jnp.float32)
    point_target = point_label.astype(jnp.float32)
    frame_bce = jnp.mean(optax.sigmoid_binary_cross_entropy(prediction.frame_logit, frame_target))
    weight = jnp.where(point_label, cfg.point_positive_weight, 1.0)  # (B, N)
    point_bce_all = optax.sigmoid_binary_cross_entropy(prediction.point_logits, point_target)
    point_bce = jnp.sum(weight * point_bce_all) / jnp.maximum(jnp.sum(weight), 1e-9)
    loss = cfg.frame_weight * frame_bce + cfg.point_weight * point_bce

    predicted = prediction.point_logits > 0
    truth = point_label.astype(bool)
    intersection = jnp.sum(predicted & truth, axis=-1)
    union = jnp.sum(predicted | truth, axis=-1)
    iou = jnp.where(union > 0, intersection / jnp.maximum(union, 1), 1.0)  # (B,)
    anomalous = frame_label.astype(bool)
    count = jnp.sum(anomalous)
    metrics = {
        "loss": loss,
        "frame_bce": frame_bce,
        "point_bce": point_bce,
        "frame_accuracy": jnp.mean(((prediction.frame_logit > 0) == anomalous).astype(jnp.float32)),
        "point_accuracy": jnp.mean((predicted == truth).astype(jnp.float32)),
        "point_iou": jnp.mean(iou),
        "anomalous_point_iou": jnp.sum(jnp.where(anomalous, iou, 0.0)) / jnp.maximum(count, 1),
        "anomalous_fraction": jnp.mean(anomalous.astype(jnp.float32)),
    }
    return loss, metrics


def body_part_table(part_subtree: jax.Array, part_valid: jax.Array) -> jax.Array:
    """(M, Bn) subtrees, (M,) valid parts of one object -> (Bn,) int32 part owning each body, -1 if static.

    A body belongs to the innermost part whose subtree holds it (a fixed child counts for its movable
    ancestor, a nested movable part for itself), as the AD evaluation assigns cloud points to parts.
    For a library object: ``body_part_table(lib.part_subtree[o], lib.part_valid[o])``.
    """
    holds = part_subtree & part_valid[:, None]  # (M, Bn)
    size = jnp.sum(part_subtree, axis=-1)  # (M,)
    key = jnp.where(holds, size[:, None], jnp.iinfo(jnp.int32).max)  # smaller subtree = more inner
    return jnp.where(jnp.any(holds, axis=0), jnp.argmin(key, axis=0), -1).astype(jnp.int32)


def part_scores(
    point_logits: jax.Array,
    point_body: jax.Array,
    body_part: jax.Array,
    num_parts: int,
    reduce: str = "mean",
    empty: float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """Per-part anomaly scores of one frame: ``(scores (num_parts,), counts (num_parts,) int32)``.

    ``point_logits`` (N,) the classifier's; ``point_body`` (N,) int the cloud's body index per point
    (``PointCloud.body``; values outside [0, Bn), e.g. -1 for background, are ignored);
    ``body_part`` (Bn,) int the part owning each body, -1 for static bodies (:func:`body_part_table`,
    or ``scene.part_of_body`` mapped to ground-truth part indices). A part's score is the ``reduce``
    ("mean" or "max") of its points' sigmoid probabilities; a part with no point in the frame gets
    ``empty`` (nothing anomalous seen) and count 0. Jittable with ``num_parts`` and ``reduce`` static.
    """
    if reduce not in REDUCTIONS:
        raise InputError(None, "part_scores.reduce", f"unknown reduction {reduce!r}", "use 'mean' or 'max'")
    probability = jax.nn.sigmoid(jnp.asarray(point_logits, jnp.float32))  # (N,)
    point_body = jnp.asarray(point_body)
    body_part = jnp.asarray(body_part)
    num_bodies = body_part.shape[0]
    known = (point_body >= 0) & (point_body < num_bodies)
    part = jnp.where(known, body_part[jnp.clip(point_body, 0, num_bodies - 1)], -1)  # (N,)
    member = part[:, None] == jnp.arange(num_parts)  # (N, num_parts)
    counts = jnp.sum(member, axis=0).astype(jnp.int32)
    if reduce == "mean":
        score = jnp.sum(jnp.where(member, probability[:, None], 0.0), axis=0) / jnp.maximum(counts, 1)
    else:
        score = jnp.max(jnp.where(member, probability[:, None], -jnp.inf), axis=0)
    return jnp.where(counts > 0, score, empty), counts
