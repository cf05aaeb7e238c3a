"""Heads of the motion prior (paper, section 3.2) and the rigid-motion formulas they rely on.

- Motion head: ``concat(F_p, u) -> MLP -> 11 values``: a 6D rotation (Zhou et al., CVPR 2019: the first
  two columns of R, made orthonormal by Gram-Schmidt), the local translation t_L (the displacement of
  p), a confidence logit and an end-state logit. The local form is turned into the camera-frame
  motion by the paper's Eq. 3: ``R = R_L``, ``t = (I - R_L) p + t_L``.
- Segmentation head: ``concat(F_i, F_p) -> MLP -> logit_i``: the points moving with p. Its first Dense
  layer is split, ``concat(F_i, F_p) W = F_i W_a + F_p W_b``, so ``F W_a`` runs once per state and
  ``F_p W_b`` once per action; only the layers after the first run per (action, point).

Camera frame (OpenCV: x right, y down, z forward), metres.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_iad.model.backbone import compute_dtype

MOTION_OUTPUTS = 11  # 6D rotation, 3D local translation, confidence logit, end-state logit


def rotation_from_6d(x: jax.Array, xp=jnp) -> jax.Array:
    """(..., 6) -> (..., 3, 3) rotations whose first two columns are Gram-Schmidt of x[:3], x[3:].

    Norms carry a 1e-12 floor inside the square root so the gradient stays finite for any input.
    """
    a1, a2 = x[..., 0:3], x[..., 3:6]
    b1 = a1 / xp.sqrt(xp.sum(a1 * a1, axis=-1, keepdims=True) + 1e-12)
    a2 = a2 - xp.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / xp.sqrt(xp.sum(a2 * a2, axis=-1, keepdims=True) + 1e-12)
    b3 = xp.cross(b1, b2)
    return xp.stack([b1, b2, b3], axis=-1)


def global_motion(
    rotation: jax.Array, local_translation: jax.Array, position: jax.Array, xp=jnp
) -> jax.Array:
    """Eq. 3: (..., 3, 3) R_L, (..., 3) t_L, (..., 3) p -> (..., 4, 4) T with R = R_L, t = (I - R_L) p + t_L."""
    t = position - xp.einsum("...ij,...j->...i", rotation, position) + local_translation
    top = xp.concatenate([rotation, t[..., :, None]], axis=-1)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], axis=-2)


def local_motion(transform: jax.Array, position: jax.Array, xp=jnp) -> tuple[jax.Array, jax.Array]:
    """Inverse of Eq. 3: (..., 4, 4) T and (..., 3) p -> (R_L (..., 3, 3), t_L = t - (I - R) p (..., 3))."""
    rotation = transform[..., :3, :3]
    t = transform[..., :3, 3]
    return rotation, t - position + xp.einsum("...ij,...j->...i", rotation, position)


class MotionHead(nn.Module):
    """``(F_p (B, K, d), u (B, K, 3)) -> (B, K, 11)`` raw outputs; the last layer starts near R = I."""

    hidden: tuple[int, ...] = (128, 128)
    confidence_init: float = 2.0
    dtype: str = "float32"

    @nn.compact
    def __call__(self, feature: jax.Array, direction: jax.Array) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        h = jnp.concatenate([feature, direction.astype(feature.dtype)], axis=-1).astype(dtype)
        for i, width in enumerate(self.hidden):
            h = nn.gelu(nn.Dense(width, dtype=dtype, name=f"dense{i}")(h))
        # Identity rotation, no translation and a confident, not-at-the-end prediction before training.
        bias = jnp.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, self.confidence_init, 0.0])
        out = nn.Dense(
            MOTION_OUTPUTS,
            dtype=dtype,
            kernel_init=nn.initializers.normal(1e-2),
            bias_init=lambda *_: bias,
            name="out",
        )(h)
        return out.astype(jnp.float32)


class MaskHead(nn.Module):
    """Split segmentation head: ``point_half(F)`` once per state, ``action_half(F_p)`` once per action."""

    hidden: tuple[int, ...] = (64, 64)
    dtype: str = "float32"

    def setup(self):
        dtype = compute_dtype(self.dtype)
        self.point_proj = nn.Dense(self.hidden[0], dtype=dtype)  # W_a and the layer's bias
        self.action_proj = nn.Dense(self.hidden[0], use_bias=False, dtype=dtype)  # W_b
        self.layers = [nn.Dense(width, dtype=dtype) for width in self.hidden[1:]]
        self.out = nn.Dense(1, dtype=dtype)

    def point_half(self, features: jax.Array) -> jax.Array:
        """(B, N, d) F -> (B, N, h) F W_a + b."""
        return self.point_proj(features)

    def action_half(self, action_features: jax.Array) -> jax.Array:
        """(B, K, d) F_p -> (B, K, h) F_p W_b."""
        return self.action_proj(action_features)

    def combine(self, point_half: jax.Array, action_half: jax.Array) -> jax.Array:
        """(B, N, h) and (B, K, h) -> (B, K, N) float32 logits."""
        h = nn.gelu(point_half[:, None, :, :] + action_half[:, :, None, :])  # (B, K, N, h)
        for layer in self.layers:
            h = nn.gelu(layer(h))
        return self.out(h)[..., 0].astype(jnp.float32)

    def __call__(self, features: jax.Array, action_features: jax.Array) -> jax.Array:
        return self.combine(self.point_half(features), self.action_half(action_features))
