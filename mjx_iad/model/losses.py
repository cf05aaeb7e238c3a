"""The motion prior's training loss, the paper's Eq. 6, and its metrics.

Per action a = (p, u) on a state:

    l(a) = BCE(m_p) + c_a (lambda_M (geo(R_L, R_L_bar) + lambda_L2 ||t_L - t_L_bar||) + lambda_e BCE(e_a))
           - lambda_c log c_a

(with the joint head's two hypotheses, turn and slide, the motion term is that of the hypothesis the
true motion shows, plus the BCE of the head's turn-or-slide logit, or their probability-weighted mean
where the motion shows neither: :func:`hypothesis_loss`)

averaged over the valid actions. Rotations in radians, translations in metres (camera frame).

Default weights (the paper does not give its values), chosen from the scales of the terms:

- ``lambda_L2 = 5``: t_L is the displacement of p (at most the 0.18 m action); a rotation error of
  theta moves a point at the typical lever arm of 0.2 m by 0.2 theta, so 5 m^-1 puts one metre of
  translation error on par with the rotation error that causes it there;
- ``lambda_M = lambda_e = 1``: the geodesic (rad) and the two BCEs (nats, 0.69 at chance) are of one
  order, and the mask BCE enters unweighted in Eq. 6;
- ``lambda_c = 0.5``: minimising c L - lambda_c log c over c gives c* = min(1, lambda_c / L): full
  confidence while the weighted motion loss L is below 0.5 (e.g. 0.2 rad and 6 cm off), and below the
  AD loop's 0.1 cut only once L > 5, i.e. for motions that are plainly unpredictable.

``moving_weight`` w (default 1, Eq. 6 as written) multiplies the motion term of the actions whose
contact point moved (the engine's ``success``). Why: the motion term is a norm, not a square, so
where the same (cloud, p, u) sometimes moves the part and more often does not (the cup detaches,
the part is at a limit), the loss is minimised by the geometric median of the outcomes, which is the
still one once more than half of them are still. The prior then anticipates little motion for an
action on a normal part that moves it fully, and the trajectory score ranks that part above a jammed
one (measured: `evaluate.py --method oracle-actions --observed true`, the shipped prior anticipated
a median 1.3 cm centroid step where normal parts moved 7.9 cm). With w > 1 the prediction takes the
moving outcome wherever its probability exceeds 1 / (1 + w), and stays still where the input shows
the part will not move (static points, a part at its limit).

``confidence`` = ``"detached"`` (default ``"weighted"``, Eq. 6 as written). Why: at its optimum
c* = min(1, lambda_c / L), the weighted term c L - lambda_c log c equals lambda_c (1 + log(L / lambda_c))
wherever L > lambda_c. That is a logarithm of the motion error. Its gradient is lambda_c / L times that
of L, so it shrinks as the error grows, and the actions the prior gets most wrong (the moving ones)
teach the motion head least. The trained priors sit there: their training confidence is 0.45-0.50
at a weighted motion loss of ~1.4 (``gpu_k128``). Under the log, w only adds log w and stops
mattering. "detached" adds the motion term at full weight and fits c to it through a stopped
gradient, c sg(L) - lambda_c log c: the same c* and the same confidence filter for the AD loop, without
down-weighting the hard actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import optax

from converters.errors import require_choice

CONFIDENCE_KINDS = ("weighted", "detached")


@dataclass(frozen=True)
class LossConfig:
    lambda_M: float = 1.0  # motion loss (geodesic + lambda_L2 L2)
    lambda_L2: float = 5.0  # per metre of local-translation error
    lambda_e: float = 1.0  # end-state BCE
    lambda_c: float = 0.5  # confidence regulariser -lambda_c log c
    moving_weight: float = 1.0  # w: weight of the motion term of actions that moved p (module doc)
    lambda_s: float = 1.0  # the success head's BCE (nats), where the prior has one (HeadConfig.success)
    # "weighted": Eq. 6 as written, c_a multiplies the motion term; "detached": the motion term
    # enters at full weight and c_a is fitted to it through a stopped gradient (module doc)
    confidence: str = "weighted"

    def __post_init__(self):
        require_choice(self.confidence, CONFIDENCE_KINDS, "LossConfig.confidence", "kind")


TURN_ANGLE = 0.02  # radians (1.1 deg): a motion that turned p's part more is a hinge's
SLIDE_ANGLE = 0.003  # radians: one that turned it less, and
SLIDE_DISTANCE = 0.01  # metres: moved p more (the ASR's threshold), a slide's


def _safe_norm(v: jax.Array) -> jax.Array:
    """(..., 3) -> (...,) Euclidean norm with a finite gradient at 0 (1e-12 inside the root)."""
    return jnp.sqrt(jnp.sum(v * v, axis=-1) + 1e-12)


def geodesic_distance(ra: jax.Array, rb: jax.Array) -> jax.Array:
    """(..., 3, 3) rotations -> (...,) angle of ra^T rb in radians, in [0, pi].

    atan2 of the sine (from the skew part) and cosine (from the trace): accurate near 0 and pi, unlike
    arccos of the trace, and with a finite gradient at the identity (the sine's norm has a floor).
    """
    rel = jnp.swapaxes(ra, -1, -2) @ rb
    cos = (jnp.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = (
        jnp.stack(
            [
                rel[..., 2, 1] - rel[..., 1, 2],
                rel[..., 0, 2] - rel[..., 2, 0],
                rel[..., 1, 0] - rel[..., 0, 1],
            ],
            axis=-1,
        )
        / 2.0
    )  # sin(theta) * axis
    return jnp.arctan2(_safe_norm(skew), cos)


def joint_type_labels(targets) -> tuple[jax.Array, jax.Array]:
    """(B, K) bool pairs (turns, slides): the true motion turned p's part by more than
    ``TURN_ANGLE`` (a hinge), or moved p by more than ``SLIDE_DISTANCE`` without turning it by
    ``SLIDE_ANGLE`` (a slide). Motions in between (a hinge barely moved, a still part) are neither."""
    angle = geodesic_distance(targets.local_rotation, jnp.eye(3))
    moved = _safe_norm(targets.local_translation)
    return angle > TURN_ANGLE, (angle < SLIDE_ANGLE) & (moved > SLIDE_DISTANCE)


def hypothesis_loss(
    prediction, targets, cfg: LossConfig = LossConfig()
) -> tuple[jax.Array, jax.Array | None]:
    """Per action (B, K): the motion term geo(R_L, R_L_bar) + lambda_L2 ||t_L - t_L_bar|| of the
    head's hypotheses, and the BCE of the joint head's turn-or-slide logit.

    The direct head (no hypotheses): its motion's term, and None for the BCE. The joint head (turn,
    slide): where the true motion shows the joint's kind (:func:`joint_type_labels`), the term of that
    hypothesis and the BCE of the logit against it; elsewhere (still or barely moving parts, where
    both fit alike) the mean of the two terms weighted by their probabilities, BCE 0. The labels keep
    both hypotheses learning: weighted by probability alone, the slide (exact for a still part from
    the first step) takes every action and the turn never learns (measured: an H200 run of 6,880
    steps chose the turn for none of 466 test-category actions).
    """
    rotation = getattr(prediction, "hypothesis_rotation", None)
    if rotation is None:
        geodesic = geodesic_distance(prediction.rotation, targets.local_rotation)
        error = _safe_norm(prediction.local_translation - targets.local_translation)
        return geodesic + cfg.lambda_L2 * error, None
    geodesic = geodesic_distance(rotation, targets.local_rotation[..., None, :, :])  # (B, K, 2)
    error = _safe_norm(
        prediction.hypothesis_translation - targets.local_translation[..., None, :]
    )  # (B, K, 2)
    logits = prediction.hypothesis_logit  # (B, K, 2)
    turns, slides = joint_type_labels(targets)
    labelled = turns | slides
    one_hot = jnp.stack([turns, slides], axis=-1).astype(jnp.float32)
    weights = jnp.where(labelled[..., None], one_hot, jax.nn.softmax(logits, axis=-1))
    type_bce = jnp.where(labelled, -jnp.sum(one_hot * jax.nn.log_softmax(logits, axis=-1), axis=-1), 0.0)
    return jnp.sum(weights * (geodesic + cfg.lambda_L2 * error), axis=-1), type_bce


def motion_prior_loss(prediction, targets, valid: jax.Array, cfg: LossConfig = LossConfig()):
    """Eq. 6 averaged over valid actions -> (scalar loss, dict of scalar metrics).

    ``prediction``: a :class:`mjx_iad.model.motion_prior.Prediction` (B, K actions). ``targets``: any
    object with the engine's ``Interaction`` label fields ``local_rotation`` (B, K, 3, 3),
    ``local_translation`` (B, K, 3), ``motion`` (B, K, 4, 4), ``mask`` (B, K, N) bool,
    ``end_state`` (B, K) bool and, where ``cfg.moving_weight`` != 1 or the prior has a success head,
    ``success`` (B, K) bool (p moved).
    ``valid`` (B, K) bool: actions that count.
    """
    weight = valid.astype(jnp.float32)
    count = jnp.maximum(jnp.sum(weight), 1.0)

    def mean(x):  # (B, K) -> () over valid actions
        return jnp.sum(x * weight) / count

    mask_target = targets.mask.astype(jnp.float32)
    mask_bce = optax.sigmoid_binary_cross_entropy(prediction.mask_logits, mask_target).mean(axis=-1)  # (B, K)
    geodesic = geodesic_distance(prediction.rotation, targets.local_rotation)
    translation = _safe_norm(prediction.local_translation - targets.local_translation)
    end_target = targets.end_state.astype(jnp.float32)
    end_bce = optax.sigmoid_binary_cross_entropy(prediction.end_state_logit, end_target)
    confidence = jax.nn.sigmoid(prediction.confidence_logit)
    log_confidence = jax.nn.log_sigmoid(prediction.confidence_logit)
    hypothesis_term, type_bce = hypothesis_loss(prediction, targets, cfg)
    if cfg.moving_weight != 1.0:
        hypothesis_term = jnp.where(targets.success, cfg.moving_weight, 1.0) * hypothesis_term
    motion_loss = cfg.lambda_M * hypothesis_term + cfg.lambda_e * end_bce
    if cfg.confidence == "detached":  # the same c* = min(1, lambda_c / L); the motion term unweighted
        confidence_fit = confidence * jax.lax.stop_gradient(motion_loss) - cfg.lambda_c * log_confidence
        per_action = mask_bce + motion_loss + confidence_fit
    else:
        per_action = mask_bce + confidence * motion_loss - cfg.lambda_c * log_confidence
    if type_bce is not None:
        per_action = per_action + type_bce
    success_logit = getattr(prediction, "success_logit", None)
    if success_logit is not None:  # the success head: BCE against the engine's success (p moved > 1 cm)
        success_bce = optax.sigmoid_binary_cross_entropy(success_logit, targets.success.astype(jnp.float32))
        per_action = per_action + cfg.lambda_s * success_bce
    loss = mean(per_action)

    predicted = prediction.mask_logits > 0
    truth = targets.mask.astype(bool)
    intersection = jnp.sum(predicted & truth, axis=-1)
    union = jnp.sum(predicted | truth, axis=-1)
    iou = jnp.where(union > 0, intersection / jnp.maximum(union, 1), 1.0)
    transform_se = jnp.mean((prediction.transform - targets.motion) ** 2, axis=(-2, -1))
    end_correct = (prediction.end_state_logit > 0) == targets.end_state.astype(bool)
    metrics = {
        "loss": loss,
        "mask_bce": mean(mask_bce),
        "geodesic": mean(geodesic),  # radians
        "translation_l2": mean(translation),  # metres: also the error of the moved contact point p + t_L
        "end_state_bce": mean(end_bce),
        "motion_loss": mean(motion_loss),
        "confidence": mean(confidence),
        "confidence_term": mean(-cfg.lambda_c * log_confidence),
        "transform_mse": mean(transform_se),  # paper Table 2: mean squared error of the 4x4 entries
        "mask_iou": mean(iou),
        "end_state_accuracy": mean(end_correct.astype(jnp.float32)),
        "valid_actions": jnp.sum(weight),
    }
    if type_bce is not None:
        metrics["joint_type_bce"] = mean(type_bce)  # the joint head's turn-or-slide BCE (nats)
    if success_logit is not None:
        metrics["success_bce"] = mean(success_bce)
        correct = (success_logit > 0) == targets.success.astype(bool)
        metrics["success_accuracy"] = mean(correct.astype(jnp.float32))
        metrics["success_rate"] = mean(targets.success.astype(jnp.float32))  # the always-moves guess's
    return loss, metrics
