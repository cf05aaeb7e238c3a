"""Heads of the motion prior (paper, section 3.2) and the rigid-motion formulas they rely on.

- Motion head: ``concat(F_p, u) -> MLP -> 11 values``: a 6D rotation (Zhou et al., CVPR 2019: the first
  two columns of R, made orthonormal by Gram-Schmidt), the local translation t_L (the displacement of
  p), a confidence logit and an end-state logit. The local form is turned into the camera-frame
  motion by the paper's Eq. 3: ``R = R_L``, ``t = (I - R_L) p + t_L``.
- Joint motion head (``HeadConfig.motion = "joint"``): the same MLP predicts the joint of the part at
  p instead of the motion: an axis a, the lever r (from the hinge line to p, camera frame, metres),
  the odds that the joint turns rather than slides, and the fraction s of the action realised. The
  motion follows from the action by :func:`joint_motion` (the closest point the joint lets p reach
  to where the cup pulls it, scaled by s), so every prediction is a motion a one-DoF part can make
  and moves with u as such a part would; what the network must learn is the joint, which is
  geometry shared across categories (hinges at panel edges, slides along their face normals).
- Projected motion head (``HeadConfig.motion = "projected"``): the direct head's outputs, with the
  action entering multiplicatively. From F_p it predicts k unit directions V (k, 3) (camera frame);
  the MLP reads concat(F_p, u, V u), and the motion is built on V: t_L = V^T a_t + b_t and the
  rotation vector omega = V^T a_r + b_r (R = exp([omega]_x)), the coefficients a, b from the MLP.
  A part on a joint moves p by a function of u's components along a few directions of that joint
  (a slide: t_L = d (u . a) a), which a concat MLP can only approximate through its nonlinearities;
  here a direction of V that aligns with the joint gives the projection as an input and the
  displacement along it as an output. Nothing constrains the motion to one degree of freedom
  (unlike the joint head, whose turn hypothesis collapsed in training; docs/evaluation.md, fifth
  session).
- Success head (``HeadConfig.success``, off in the paper's prior): ``concat(F_p, u) -> MLP -> 1 logit``
  that the action moves p more than 1 cm (the engine's success; Where2Act's actionability).
- Segmentation head: ``concat(F_i, F_p) -> MLP -> logit_i``: the points moving with p. Its first Dense
  layer is split, ``concat(F_i, F_p) W = F_i W_a + F_p W_b``, so ``F W_a`` runs once per state and
  ``F_p W_b`` once per action; only the layers after the first run per (action, point).
  ``HeadConfig.mask = "relational"`` adds two terms to that first layer, both per (action, point):
  ``((F_i Q) * (F_p K)) W_r``, a learned similarity of the two features (a sum followed by GELU can
  only approximate one), and ``[x_i - p, |x_i - p|] / 0.3 m W_g``, where the point lies from p. A
  part is the set of points that look alike and hang together around p; the split head sees
  neither the likeness nor the offset directly. ``W_r`` and ``W_g`` start at zero, so a relational
  head initialised from a split one's parameters (``train.py --init-partial``) predicts what it did.

Camera frame (OpenCV: x right, y down, z forward), metres.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_iad import geometry
from mjx_iad.model.backbone import compute_dtype

MOTION_OUTPUTS = 11  # 6D rotation, 3D local translation, confidence logit, end-state logit
JOINT_OUTPUTS = 10  # axis (3), lever (3), revolute logit, fraction logit, confidence logit, end-state logit
PROJECTED_DIRECTIONS = 8  # k: the directions V the projected head predicts at p
MIN_LEVER = 0.01  # metres: a hinge closer to p than this is taken to lie at this distance
MAX_FRACTION = 1.5  # the joint head's s = MAX_FRACTION sigmoid(logit): a cup can drag p a little past its path's closest point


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


def rotation_from_vector(omega: jax.Array, xp=jnp) -> jax.Array:
    """(..., 3) rotation vectors (axis times angle, radians) -> (..., 3, 3) rotations (Rodrigues).

    Below 1e-4 rad the coefficients sin(t)/t and (1 - cos t)/t^2 take their series, so the value and
    the gradient stay finite and exact to float32 at the identity.
    """
    theta2 = xp.sum(omega * omega, axis=-1)
    small = theta2 < 1e-8
    theta = xp.sqrt(xp.where(small, 1.0, theta2))
    a = xp.where(small, 1.0 - theta2 / 6.0, xp.sin(theta) / theta)[..., None, None]
    b = xp.where(small, 0.5 - theta2 / 24.0, (1.0 - xp.cos(theta)) / xp.where(small, 1.0, theta2))[
        ..., None, None
    ]
    k = geometry.skew(omega, xp)
    return xp.eye(3) + a * k + b * (k @ k)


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


def _action_mlp(feature: jax.Array, direction: jax.Array, hidden: tuple[int, ...], dtype) -> jax.Array:
    """concat(F_p, u) through GELU layers ``dense0``, ``dense1``, ... of the calling head (called inside
    its ``nn.compact`` method, so the layers are its own): (B, K, d), (B, K, 3) -> (B, K, hidden[-1])."""
    h = jnp.concatenate([feature, direction.astype(feature.dtype)], axis=-1).astype(dtype)
    for i, width in enumerate(hidden):
        h = nn.gelu(nn.Dense(width, dtype=dtype, name=f"dense{i}")(h))
    return h


class MotionHead(nn.Module):
    """``(F_p (B, K, d), u (B, K, 3)) -> (B, K, 11)`` raw outputs, or with ``joint`` ``(B, K, 10)`` raw
    joint outputs (:func:`joint_motion` reads them).

    Before training the direct head predicts R = I, no translation; the joint head a turn and a slide
    equally likely, s = 0.5 (a third of ``MAX_FRACTION``) and a lever of 0.2 m; both a confident,
    not-at-the-end prediction.
    """

    hidden: tuple[int, ...] = (128, 128)
    confidence_init: float = 2.0
    dtype: str = "float32"
    joint: bool = False

    @nn.compact
    def __call__(self, feature: jax.Array, direction: jax.Array) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        h = _action_mlp(feature, direction, self.hidden, dtype)
        if self.joint:  # axis, lever, turn logit, fraction logit (sigmoid 1/3), confidence, end state
            bias = jnp.array([0.0, 1.0, 0.0, 0.2, 0.0, 0.0, 0.0, -0.69, self.confidence_init, 0.0])
        else:  # 6D rotation of I, t_L, confidence, end state
            bias = jnp.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 0, self.confidence_init, 0.0])
        out = nn.Dense(
            JOINT_OUTPUTS if self.joint else MOTION_OUTPUTS,
            dtype=dtype,
            kernel_init=nn.initializers.normal(1e-2),
            bias_init=lambda *_: bias,
            name="out",
        )(h)
        return out.astype(jnp.float32)


class ProjectedMotionHead(nn.Module):
    """``(F_p (B, K, d), u (B, K, 3)) -> (R (B, K, 3, 3), t_L (B, K, 3), confidence logit (B, K),
    end-state logit (B, K))``, the motion built on k directions predicted at p (module docstring).

    Before training it predicts little motion (the output layer starts at a tenth of the direct
    head's scale: a few degrees and centimetres), with the direct head's confident, not-at-the-end
    logits.
    """

    hidden: tuple[int, ...] = (128, 128)
    confidence_init: float = 2.0
    dtype: str = "float32"
    directions: int = PROJECTED_DIRECTIONS

    @nn.compact
    def __call__(self, feature: jax.Array, direction: jax.Array):
        dtype = compute_dtype(self.dtype)
        k = self.directions
        feature = feature.astype(dtype)
        u = direction.astype(dtype)
        basis = nn.Dense(3 * k, dtype=dtype, name="basis")(feature)
        basis = basis.reshape(basis.shape[:-1] + (k, 3)).astype(jnp.float32)
        # (B, K, k, 3) V, unit rows: V u are cosines, and the coefficients metres and radians
        basis = basis / jnp.sqrt(jnp.sum(basis * basis, axis=-1, keepdims=True) + 1e-12)
        along = jnp.einsum("...kj,...j->...k", basis, direction)  # (B, K, k) V u
        h = jnp.concatenate([feature, u, along.astype(dtype)], axis=-1)
        for i, width in enumerate(self.hidden):
            h = nn.gelu(nn.Dense(width, dtype=dtype, name=f"dense{i}")(h))
        bias = jnp.zeros(2 * k + 8).at[2 * k + 6].set(self.confidence_init)
        out = nn.Dense(
            2 * k + 8,
            dtype=dtype,
            kernel_init=nn.initializers.normal(1e-3),  # 2k coefficients on unit rows: start nearer I
            bias_init=lambda *_: bias,
            name="out",
        )(h).astype(jnp.float32)  # a_t (k), a_r (k), b_t (3), b_r (3), confidence, end state
        translation = jnp.einsum("...k,...kj->...j", out[..., :k], basis) + out[..., 2 * k : 2 * k + 3]
        omega = jnp.einsum("...k,...kj->...j", out[..., k : 2 * k], basis) + out[..., 2 * k + 3 : 2 * k + 6]
        return rotation_from_vector(omega), translation, out[..., 2 * k + 6], out[..., 2 * k + 7]


def joint_motion(
    axis: jax.Array,
    lever: jax.Array,
    fraction: jax.Array,
    direction: jax.Array,
    distance: float,
    xp=jnp,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The motion of p's part under the action (p, u) if it turns about / slides along a joint.

    ``axis`` (..., 3) the joint axis (any length, any sign), ``lever`` (..., 3) the vector from the
    hinge line to p (its component along the axis is ignored), ``fraction`` (...,) the share s of the
    motion realised, ``direction`` (..., 3) the unit u, ``distance`` the action's length d (metres);
    all in one frame (camera), metres and radians. The cup pulls p towards p + d u; a part on a joint
    goes to the point of its path closest to that target, and s scales the motion there (limits, a
    cup that lets go, the cup's compliance):

    - slide: ``t_L = s d (u . a) a``, R = I;
    - turn: with r the lever's part across a (at least ``MIN_LEVER`` long), w = r + d u and
      theta = atan2(w . (a x r^), w . r^), R = rot(a, s theta) and t_L = R r - r.

    Returns (R of the turn (..., 3, 3), t_L of the turn (..., 3), t_L of the slide (..., 3)). Both
    are independent of the axis' sign; s = 0 gives the identity.
    """
    a = axis / xp.sqrt(xp.sum(axis * axis, axis=-1, keepdims=True) + 1e-12)
    along = xp.sum(direction * a, axis=-1, keepdims=True)
    slide = (fraction[..., None] * distance) * along * a
    r = lever - xp.sum(lever * a, axis=-1, keepdims=True) * a
    length = xp.sqrt(xp.sum(r * r, axis=-1, keepdims=True) + 1e-12)
    radial = xp.where(
        length < MIN_LEVER, _any_perpendicular(a, xp), r / xp.maximum(length, 1e-12)
    )  # (..., 3) r^
    r = radial * xp.maximum(length, MIN_LEVER)
    tangent = xp.cross(a, radial)
    w = r + distance * direction
    x = xp.sum(w * radial, axis=-1)
    y = xp.sum(w * tangent, axis=-1)
    degenerate = x * x + y * y < 1e-12  # the cup pulls p onto the axis: no preferred turn
    theta = xp.arctan2(xp.where(degenerate, 0.0, y), xp.where(degenerate, 1.0, x))
    rotation = geometry.axis_angle_to_mat(a, fraction * theta, xp)
    turn = xp.einsum("...ij,...j->...i", rotation, r) - r
    return rotation, turn, slide


def _any_perpendicular(a: jax.Array, xp) -> jax.Array:
    """(..., 3) unit vectors -> (..., 3) unit vectors perpendicular to them."""
    helper = xp.where(xp.abs(a[..., :1]) < 0.9, xp.asarray([1.0, 0.0, 0.0]), xp.asarray([0.0, 1.0, 0.0]))
    v = xp.cross(a, helper)
    return v / xp.sqrt(xp.sum(v * v, axis=-1, keepdims=True) + 1e-12)


class SuccessHead(nn.Module):
    """``(F_p (B, K, d), u (B, K, 3)) -> (B, K)`` float32 logit that the action moves p (the engine's
    success: p moved more than 1 cm). Before training it says 0.5 everywhere."""

    hidden: tuple[int, ...] = (64,)
    dtype: str = "float32"

    @nn.compact
    def __call__(self, feature: jax.Array, direction: jax.Array) -> jax.Array:
        dtype = compute_dtype(self.dtype)
        h = _action_mlp(feature, direction, self.hidden, dtype)
        out = nn.Dense(1, dtype=dtype, kernel_init=nn.initializers.normal(1e-2), name="out")(h)
        return out[..., 0].astype(jnp.float32)


GEOMETRY_SCALE = 0.3  # metres: the relational mask head reads offsets from p in units of a large part


class MaskHead(nn.Module):
    """Split segmentation head: ``point_half(F)`` once per state, ``action_half(F_p)`` once per action;
    with ``relational`` the per-(action, point) terms of the module docstring are added to the first
    layer (:meth:`relation`)."""

    hidden: tuple[int, ...] = (64, 64)
    dtype: str = "float32"
    relational: bool = False

    def setup(self):
        dtype = compute_dtype(self.dtype)
        width = self.hidden[0]
        self.point_proj = nn.Dense(width, dtype=dtype)  # W_a and the layer's bias
        self.action_proj = nn.Dense(width, use_bias=False, dtype=dtype)  # W_b
        self.layers = [nn.Dense(w, dtype=dtype) for w in self.hidden[1:]]
        self.out = nn.Dense(1, dtype=dtype)
        if self.relational:
            self.point_key = nn.Dense(width, use_bias=False, dtype=dtype)  # Q
            self.action_key = nn.Dense(width, use_bias=False, dtype=dtype)  # K
            zeros = nn.initializers.zeros
            self.relation_proj = nn.Dense(width, use_bias=False, kernel_init=zeros, dtype=dtype)  # W_r
            self.geometry_proj = nn.Dense(width, use_bias=False, kernel_init=zeros, dtype=dtype)  # W_g

    def point_half(self, features: jax.Array) -> jax.Array:
        """(B, N, d) F -> (B, N, h) F W_a + b."""
        return self.point_proj(features)

    def action_half(self, action_features: jax.Array) -> jax.Array:
        """(B, K, d) F_p -> (B, K, h) F_p W_b."""
        return self.action_proj(action_features)

    def relation(
        self, features: jax.Array, action_features: jax.Array, xyz: jax.Array, position: jax.Array
    ) -> jax.Array:
        """(B, N, d) F, (B, K, d) F_p, (B, N, 3) points and (B, K, 3) p (one frame, metres) -> (B, K, N, h)
        the relational head's similarity and offset terms of the first layer."""
        dtype = compute_dtype(self.dtype)
        similarity = self.point_key(features)[:, None, :, :] * self.action_key(action_features)[:, :, None, :]
        offset = (xyz[:, None, :, :] - position[:, :, None, :]) / GEOMETRY_SCALE  # (B, K, N, 3)
        distance = jnp.sqrt(jnp.sum(offset * offset, axis=-1, keepdims=True) + 1e-12)
        geometry = jnp.concatenate([offset, distance], axis=-1).astype(dtype)  # (B, K, N, 4)
        return self.relation_proj(similarity) + self.geometry_proj(geometry)

    def combine(
        self, point_half: jax.Array, action_half: jax.Array, relation: jax.Array | None = None
    ) -> jax.Array:
        """(B, N, h) and (B, K, h) [and (B, K, N, h)] -> (B, K, N) float32 logits."""
        h = point_half[:, None, :, :] + action_half[:, :, None, :]  # (B, K, N, h)
        if relation is not None:
            h = h + relation
        h = nn.gelu(h)
        for layer in self.layers:
            h = nn.gelu(layer(h))
        return self.out(h)[..., 0].astype(jnp.float32)

    def transposed(
        self, features: jax.Array, action_features: jax.Array, xyz=None, position=None
    ) -> jax.Array:
        """The same arguments as ``__call__`` -> (B, K, N) logits that p_k moves with point i when i is
        the action point: the head's output with the roles of the points and the actions swapped."""
        logits = self(action_features, features, position, xyz)  # (B, N as actions, K as points)
        return jnp.swapaxes(logits, -1, -2)

    def __call__(
        self,
        features: jax.Array,
        action_features: jax.Array,
        xyz: jax.Array | None = None,
        position: jax.Array | None = None,
    ) -> jax.Array:
        """(B, N, d) F and (B, K, d) F_p [and, for the relational head, (B, N, 3) points and (B, K, 3) p]
        -> (B, K, N) logits."""
        relation = None
        if self.relational:
            if xyz is None or position is None:
                raise ValueError("the relational mask head needs the points and p (MotionPrior.mask's xyz)")
            relation = self.relation(features, action_features, xyz, position)
        return self.combine(self.point_half(features), self.action_half(action_features), relation)
