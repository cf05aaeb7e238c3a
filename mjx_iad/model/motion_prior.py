"""The atomic action-conditioned motion prior Psi(S, a) -> (M_a, c_a, e_a, m_p) (paper, section 3.2).

One backbone pass per state gives F (B, N, d); the K actions on a state read F at their contact point
(``cloud_index``) and share it. Use the methods through ``model.apply``::

    model = MotionPrior(MotionPriorConfig.small())
    params = model.init(key, xyz, features, cloud_index, position, direction)
    prediction = model.apply(params, xyz, features, cloud_index, position, direction)      # training
    F = model.apply(params, xyz, features, method=MotionPrior.encode)                       # once per state
    motion = model.apply(params, F, cloud_index, position, direction, method=MotionPrior.motion)
    logits = model.apply(params, F, cloud_index, xyz, method=MotionPrior.mask)              # per point p

With ``train=True`` and ``shuffle_orders`` the serialization orders are shuffled: pass
``rngs={"shuffle": key}``. Camera frame (OpenCV), metres; ``position`` is p, ``direction`` the unit u.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mjx_iad.model import heads
from mjx_iad.model.backbone import PointTransformer, gather_points
from mjx_iad.model.config import MotionPriorConfig


@struct.dataclass
class Motion:
    """Predicted motion of K actions per state."""

    rotation: jax.Array  # (B, K, 3, 3) R_L = R
    local_translation: jax.Array  # (B, K, 3) t_L: the displacement of p, metres
    transform: jax.Array  # (B, K, 4, 4) T in the camera frame (Eq. 3)
    confidence: jax.Array  # (B, K) c_a in (0, 1)
    confidence_logit: jax.Array  # (B, K)
    end_state_logit: jax.Array  # (B, K) e_a = sigmoid(logit)
    # The joint head's two motions (turn, slide) and their logits; the fields above are those of the
    # likelier one and the loss weighs both (losses.hypothesis_loss). None for the direct head.
    hypothesis_rotation: jax.Array = None  # (B, K, 2, 3, 3)
    hypothesis_translation: jax.Array = None  # (B, K, 2, 3)
    hypothesis_logit: jax.Array = None  # (B, K, 2)
    success_logit: jax.Array = None  # (B, K) that the action moves p (HeadConfig.success; else None)


@struct.dataclass
class Prediction(Motion):
    """Motion plus the mask of the points moving with p."""

    mask_logits: jax.Array = None  # (B, K, N)


class MotionPrior(nn.Module):
    config: MotionPriorConfig = MotionPriorConfig()

    def setup(self):
        cfg = self.config
        self.backbone = PointTransformer(cfg.backbone)
        if cfg.heads.motion == "projected":
            self.motion_head = heads.ProjectedMotionHead(
                cfg.heads.motion_hidden, cfg.heads.confidence_init, cfg.backbone.dtype
            )
        else:
            self.motion_head = heads.MotionHead(
                cfg.heads.motion_hidden,
                cfg.heads.confidence_init,
                cfg.backbone.dtype,
                cfg.heads.motion == "joint",
            )
        self.mask_head = heads.MaskHead(
            cfg.heads.mask_hidden, cfg.backbone.dtype, cfg.heads.mask == "relational"
        )
        if cfg.heads.success:
            self.success_head = heads.SuccessHead(cfg.heads.success_hidden, cfg.backbone.dtype)

    def encode(self, xyz: jax.Array, features: jax.Array, train: bool = False) -> jax.Array:
        """(B, N, 3) camera-frame points, (B, N, 6) RGB + normal -> F (B, N, d) float32."""
        return self.backbone(xyz, features, train)

    def motion(
        self, features: jax.Array, cloud_index: jax.Array, position: jax.Array, direction: jax.Array
    ) -> Motion:
        """F (B, N, d), cloud_index (B, K) int32 (the cloud point at p), p (B, K, 3), u (B, K, 3) -> Motion."""
        held = gather_points(features, cloud_index)  # (B, K, d) F_p
        # (B, K, 11 | 10) raw outputs, or the projected head's (R, t_L, confidence logit, end-state logit)
        out = self.motion_head(held, direction)
        success_logit = self.success_head(held, direction) if self.config.heads.success else None
        hypothesis_rotation = hypothesis_translation = hypothesis_logit = None  # the motion itself
        if self.config.heads.motion == "projected":
            rotation, translation, confidence_logit, end_state_logit = out
        elif self.config.heads.motion == "joint":
            turn_rotation, turn, slide = heads.joint_motion(
                out[..., 0:3],
                out[..., 3:6],
                heads.MAX_FRACTION * jax.nn.sigmoid(out[..., 7]),
                direction,
                self.config.heads.action_distance,
            )
            eye = jnp.broadcast_to(jnp.eye(3), turn_rotation.shape)
            hypothesis_rotation = jnp.stack([turn_rotation, eye], axis=-3)  # (B, K, 2, 3, 3)
            hypothesis_translation = jnp.stack([turn, slide], axis=-2)  # (B, K, 2, 3)
            hypothesis_logit = jnp.stack([out[..., 6], -out[..., 6]], axis=-1)  # (B, K, 2)
            turns = (out[..., 6] > 0)[..., None]
            rotation = jnp.where(turns[..., None], turn_rotation, eye)
            translation = jnp.where(turns, turn, slide)
            confidence_logit, end_state_logit = out[..., 8], out[..., 9]
        else:
            rotation = heads.rotation_from_6d(out[..., 0:6])
            translation = out[..., 6:9]
            confidence_logit, end_state_logit = out[..., 9], out[..., 10]
        return Motion(
            rotation=rotation,
            local_translation=translation,
            transform=heads.global_motion(rotation, translation, position),
            confidence=jax.nn.sigmoid(confidence_logit),
            confidence_logit=confidence_logit,
            end_state_logit=end_state_logit,
            hypothesis_rotation=hypothesis_rotation,
            hypothesis_translation=hypothesis_translation,
            hypothesis_logit=hypothesis_logit,
            success_logit=success_logit,
        )

    def mask(self, features: jax.Array, cloud_index: jax.Array, xyz: jax.Array | None = None) -> jax.Array:
        """F (B, N, d), cloud_index (B, K) -> (B, K, N) logits of the points moving with p (not u-dependent).

        ``xyz`` (B, N, 3), the state's camera-frame points (metres): the relational head reads them
        (``HeadConfig.mask``), the split head ignores them.
        """
        held, position = self._held(features, cloud_index, xyz)
        return self.mask_head(features, held, xyz, position)

    def reverse_mask(
        self, features: jax.Array, cloud_index: jax.Array, xyz: jax.Array | None = None
    ) -> jax.Array:
        """F (B, N, d), cloud_index (B, K) -> (B, K, N) logits that p moves with point i when the cup
        holds i: entry [k, i] is ``mask(features, i)[p_k]``, computed for every i at once. Where the
        two agree, i and p lie on one rigid part as seen from both (``AnticipationConfig.mask_rule``)."""
        held, position = self._held(features, cloud_index, xyz)
        return self.mask_head.transposed(features, held, xyz, position)

    @staticmethod
    def _held(features: jax.Array, cloud_index: jax.Array, xyz: jax.Array | None):
        """F_p (B, K, d) and p (B, K, 3) (None without xyz) of the actions' cloud points."""
        return gather_points(features, cloud_index), None if xyz is None else gather_points(xyz, cloud_index)

    def __call__(
        self,
        xyz: jax.Array,
        features: jax.Array,
        cloud_index: jax.Array,
        position: jax.Array,
        direction: jax.Array,
        train: bool = False,
    ) -> Prediction:
        """One backbone pass per state, K actions per state: the training forward pass."""
        features_ = self.encode(xyz, features, train)
        motion = self.motion(features_, cloud_index, position, direction)
        return Prediction(
            **{k: getattr(motion, k) for k in Motion.__dataclass_fields__},
            mask_logits=self.mask(features_, cloud_index, xyz),
        )


def count_parameters(params) -> int:
    return sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(params))
