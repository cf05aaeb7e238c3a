"""SE(3) and SO(3) helpers in pure ``jax.numpy`` (they also accept numpy arrays).

Quaternions are MuJoCo's (w, x, y, z). Rigid transforms are (4, 4) homogeneous matrices mapping
points of the moving frame into the reference frame. Everything broadcasts over leading axes.
"""

from __future__ import annotations

import jax.numpy as jnp


def quat_to_mat(q: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) unit quaternions (w, x, y, z) -> (..., 3, 3) rotation matrices."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(r: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z), w >= 0 where w != 0.

    Shepperd's method, branch-free: the diagonal gives 4w^2, 4x^2, 4y^2, 4z^2; the largest of them
    (>= 1/4 of their sum) has a well-conditioned square root, and the off-diagonal sums and
    differences divided by it give the other components with their relative signs. (Taking every
    magnitude from the diagonal and its sign from an off-diagonal difference fails near pi, where
    those differences are rounding noise.)
    """
    m00, m01, m02 = r[..., 0, 0], r[..., 0, 1], r[..., 0, 2]
    m10, m11, m12 = r[..., 1, 0], r[..., 1, 1], r[..., 1, 2]
    m20, m21, m22 = r[..., 2, 0], r[..., 2, 1], r[..., 2, 2]
    tw, tx = 1 + m00 + m11 + m22, 1 + m00 - m11 - m22  # 4 w^2, 4 x^2
    ty, tz = 1 - m00 + m11 - m22, 1 - m00 - m11 + m22  # 4 y^2, 4 z^2
    wx, wy, wz = m21 - m12, m02 - m20, m10 - m01  # 4 w x, 4 w y, 4 w z
    xy, xz, yz = m10 + m01, m02 + m20, m21 + m12  # 4 x y, 4 x z, 4 y z
    # Row i is 4 q_i q: the quaternion scaled by its i-th component.
    candidates = jnp.stack(
        [
            jnp.stack([tw, wx, wy, wz], -1),
            jnp.stack([wx, tx, xy, xz], -1),
            jnp.stack([wy, xy, ty, yz], -1),
            jnp.stack([wz, xz, yz, tz], -1),
        ],
        -2,
    )  # (..., 4, 4)
    largest = jnp.argmax(jnp.stack([tw, tx, ty, tz], -1), axis=-1)  # (...,)
    q = jnp.take_along_axis(candidates, largest[..., None, None], axis=-2)[..., 0, :]  # (..., 4)
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0, -q, q)


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product a * b of (..., 4) quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: jnp.ndarray) -> jnp.ndarray:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def skew(v: jnp.ndarray, xp=jnp) -> jnp.ndarray:
    """(..., 3) -> (..., 3, 3) the cross-product matrix [v]_x, with [v]_x w = v x w."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = xp.zeros_like(x)
    return xp.stack(
        [xp.stack([zero, -z, y], -1), xp.stack([z, zero, -x], -1), xp.stack([-y, x, zero], -1)], -2
    )


def axis_angle_to_mat(axis: jnp.ndarray, angle: jnp.ndarray, xp=jnp) -> jnp.ndarray:
    """Rodrigues: (..., 3) unit axes and (...,) angles in radians -> (..., 3, 3) (``xp``: jnp or numpy)."""
    k = skew(axis, xp)
    s, c = xp.sin(angle)[..., None, None], xp.cos(angle)[..., None, None]
    return xp.eye(3) + s * k + (1 - c) * (k @ k)


def make_transform(r: jnp.ndarray, t: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) and (..., 3) -> (..., 4, 4)."""
    top = jnp.concatenate([r, t[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0]), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def inverse_transform(t: jnp.ndarray) -> jnp.ndarray:
    r = t[..., :3, :3]
    rt = jnp.swapaxes(r, -1, -2)
    return make_transform(rt, -(rt @ t[..., :3, 3:])[..., 0])


def apply_transform(t: jnp.ndarray, points: jnp.ndarray) -> jnp.ndarray:
    """(4, 4) applied to (..., 3) points."""
    return points @ t[:3, :3].T + t[:3, 3]


def rotation_angle(r: jnp.ndarray) -> jnp.ndarray:
    """Geodesic angle (radians) of (..., 3, 3) rotations."""
    cos = (jnp.trace(r, axis1=-2, axis2=-1) - 1) / 2
    return jnp.arccos(jnp.clip(cos, -1.0, 1.0))


def geodesic_distance(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Angle of a^T b: the geodesic distance on SO(3), radians."""
    return rotation_angle(jnp.swapaxes(a, -1, -2) @ b)


def gripper_quat(normal: jnp.ndarray) -> jnp.ndarray:
    """(..., 4) orientation of a suction gripper whose z axis points INTO the surface (along -normal).

    The in-plane x axis is any perpendicular, chosen continuously from the world axes.
    """
    z = -normal / jnp.linalg.norm(normal, axis=-1, keepdims=True)
    ref = jnp.where(jnp.abs(z[..., :1]) < 0.9, jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0]))
    x = jnp.cross(ref, z)
    x = x / jnp.linalg.norm(x, axis=-1, keepdims=True)
    y = jnp.cross(z, x)
    return mat_to_quat(jnp.stack([x, y, z], axis=-1))
