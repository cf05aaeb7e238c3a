"""Forward kinematics of one part's joint chain in pure JAX, with MuJoCo's semantics.

MuJoCo applies a body's joints in order, each in the frame already moved by the previous ones:
a hinge rotates the body about ``axis`` through ``anchor`` (both given in the body frame), a slide
translates it along ``axis``. ``frame0`` is the body frame at zero joint values. This matches
``mj_kinematics`` on the template (tests compare them), and lets the engine compute contact points,
their velocities and the rigid motion of a part without another MJX call.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from mjx_iad import geometry as G


@struct.dataclass
class ChainPose:
    pos: jnp.ndarray  # (3,) world position of the body frame
    rot: jnp.ndarray  # (3, 3) world orientation
    anchors: jnp.ndarray  # (S, 3) world anchor of each slot (after the earlier slots moved)
    axes: jnp.ndarray  # (S, 3) world axis of each slot

    def transform(self) -> jnp.ndarray:
        return G.make_transform(self.rot, self.pos)


def chain_pose(frame_pos, frame_quat, slot_pos, slot_axis, q, kinds: tuple[int, ...]) -> ChainPose:
    """Pose of a part body for slot values ``q`` (S,); ``kinds`` is static (0 hinge, 1 slide)."""
    pos = frame_pos
    rot = G.quat_to_mat(frame_quat)
    anchors, axes = [], []
    for s, kind in enumerate(kinds):
        axis_w = rot @ slot_axis[s]
        anchor_w = pos + rot @ slot_pos[s]
        anchors.append(anchor_w)
        axes.append(axis_w)
        if kind == 0:
            r = G.axis_angle_to_mat(axis_w, q[s])
            pos = anchor_w + r @ (pos - anchor_w)
            rot = r @ rot
        else:
            pos = pos + axis_w * q[s]
    return ChainPose(pos, rot, jnp.stack(anchors), jnp.stack(axes))


def point_velocity(pose: ChainPose, point: jnp.ndarray, qvel: jnp.ndarray, kinds: tuple[int, ...]) -> jnp.ndarray:
    """(3,) world velocity of a point fixed to the part, for slot velocities ``qvel`` (S,)."""
    v = jnp.zeros(3)
    for s, kind in enumerate(kinds):
        if kind == 0:
            v = v + jnp.cross(pose.axes[s], point - pose.anchors[s]) * qvel[s]
        else:
            v = v + pose.axes[s] * qvel[s]
    return v
