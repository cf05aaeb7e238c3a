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
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def mat_to_quat(r: jnp.ndarray) -> jnp.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) quaternions with w >= 0 (branch-free, stable)."""
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    w = jnp.sqrt(jnp.maximum(0.0, 1 + m00 + m11 + m22)) / 2
    x = jnp.sqrt(jnp.maximum(0.0, 1 + m00 - m11 - m22)) / 2
    y = jnp.sqrt(jnp.maximum(0.0, 1 - m00 + m11 - m22)) / 2
    z = jnp.sqrt(jnp.maximum(0.0, 1 - m00 - m11 + m22)) / 2
    x = jnp.copysign(x, r[..., 2, 1] - r[..., 1, 2])
    y = jnp.copysign(y, r[..., 0, 2] - r[..., 2, 0])
    z = jnp.copysign(z, r[..., 1, 0] - r[..., 0, 1])
    q = jnp.stack([w, x, y, z], -1)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_mul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """Hamilton product a * b of (..., 4) quaternions."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_conj(q: jnp.ndarray) -> jnp.ndarray:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def axis_angle_to_mat(axis: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Rodrigues: (..., 3) unit axes and (...,) angles in radians -> (..., 3, 3)."""
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = jnp.zeros_like(x)
    k = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1), jnp.stack([-y, x, zero], -1)], -2)
    s, c = jnp.sin(angle)[..., None, None], jnp.cos(angle)[..., None, None]
    return jnp.eye(3) + s * k + (1 - c) * (k @ k)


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
