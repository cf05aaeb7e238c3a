"""Forward kinematics and joint-space inertia of one part's joint chain in pure JAX, with MuJoCo's semantics.

MuJoCo applies a body's joints in order, each in the frame already moved by the previous ones:
a hinge rotates the body about ``axis`` through ``anchor`` (both given in the body frame), a slide
translates it along ``axis``. ``frame0`` is the body frame at zero joint values. This matches
``mj_kinematics`` on the template (tests compare them), and lets the engine compute contact points,
their velocities, Jacobians, the part's mass matrix and its rigid motion without another MJX call.
Frames: world; metres, radians, kilograms.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from mjx_iad import geometry


@struct.dataclass
class ChainPose:
    pos: jnp.ndarray  # (3,) world position of the body frame
    rot: jnp.ndarray  # (3, 3) world orientation
    anchors: jnp.ndarray  # (S, 3) world anchor of each slot (after the earlier slots moved)
    axes: jnp.ndarray  # (S, 3) world axis of each slot

    def transform(self) -> jnp.ndarray:
        return geometry.make_transform(self.rot, self.pos)


def chain_pose(frame_pos, frame_quat, slot_pos, slot_axis, q, kinds: tuple[int, ...]) -> ChainPose:
    """Pose of a part body for slot values ``q`` (S,); ``kinds`` is static (0 hinge, 1 slide)."""
    pos = frame_pos
    rot = geometry.quat_to_mat(frame_quat)
    anchors, axes = [], []
    for s, kind in enumerate(kinds):
        axis_w = rot @ slot_axis[s]
        anchor_w = pos + rot @ slot_pos[s]
        anchors.append(anchor_w)
        axes.append(axis_w)
        if kind == 0:
            r = geometry.axis_angle_to_mat(axis_w, q[s])
            pos = anchor_w + r @ (pos - anchor_w)
            rot = r @ rot
        else:
            pos = pos + axis_w * q[s]
    return ChainPose(pos, rot, jnp.stack(anchors), jnp.stack(axes))


def point_jacobian(pose: ChainPose, point: jnp.ndarray, kinds: tuple[int, ...]) -> jnp.ndarray:
    """(3, S) translational Jacobian of a world point fixed to the part (MuJoCo's ``mj_jac`` columns)."""
    cols = [
        jnp.cross(pose.axes[s], point - pose.anchors[s]) if kind == 0 else pose.axes[s]
        for s, kind in enumerate(kinds)
    ]
    return jnp.stack(cols, axis=-1)


def rotation_jacobian(pose: ChainPose, kinds: tuple[int, ...]) -> jnp.ndarray:
    """(3, S) rotational Jacobian (world angular velocity per slot velocity): hinge axes, slides 0."""
    cols = [pose.axes[s] if kind == 0 else jnp.zeros(3) for s, kind in enumerate(kinds)]
    return jnp.stack(cols, axis=-1)


def point_velocity(
    pose: ChainPose, point: jnp.ndarray, qvel: jnp.ndarray, kinds: tuple[int, ...]
) -> jnp.ndarray:
    """(3,) world velocity of a point fixed to the part, for slot velocities ``qvel`` (S,)."""
    return point_jacobian(pose, point, kinds) @ qvel


def mass_matrix(
    pose: ChainPose, mass, com, inertia_quat, inertia, armature, kinds: tuple[int, ...]
) -> jnp.ndarray:
    """(S, S) joint-space inertia of the rigid part, MuJoCo's ``qM`` of the template.

    ``mass`` kg; ``com`` (3,) and ``inertia_quat`` (4,) the inertial frame in the body frame;
    ``inertia`` (3,) principal moments about the COM, kg m^2; ``armature`` (S,) added on the
    diagonal. M = m Jc^T Jc + Jr^T I_world Jr + diag(armature), Jc the Jacobian of the COM.
    """
    com_w = pose.pos + pose.rot @ com
    axes_i = pose.rot @ geometry.quat_to_mat(inertia_quat)  # (3, 3) principal axes, world
    inertia_w = (axes_i * inertia) @ axes_i.T  # (3, 3)
    jac_c = point_jacobian(pose, com_w, kinds)  # (3, S)
    jac_r = rotation_jacobian(pose, kinds)  # (3, S)
    return mass * jac_c.T @ jac_c + jac_r.T @ inertia_w @ jac_r + jnp.diag(armature)
