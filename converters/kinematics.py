"""URDF forward kinematics and the helper-link merge plan shared by the converter and its users.

Frames: every pose is a (4, 4) transform link-frame -> world (the URDF root link is the world).
Joint values are radians (revolute/continuous) or metres (prismatic).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from converters.urdf import Joint, Robot


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation about unit ``axis`` by ``angle`` radians (Rodrigues)."""
    x, y, z = axis
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """(4,) MuJoCo quaternion (w, x, y, z) of a (3, 3) rotation, float64."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=np.float64).reshape(-1))
    return q


def joint_motion(joint: Joint, q: float) -> np.ndarray:
    """(4, 4) motion of the child frame in the joint frame for joint value ``q``."""
    t = np.eye(4)
    if joint.type in ("revolute", "continuous"):
        t[:3, :3] = axis_angle_matrix(joint.unit_axis, q)
    elif joint.type == "prismatic":
        t[:3, 3] = joint.unit_axis * q
    return t


def link_poses(robot: Robot, q: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """World pose of every link for joint values ``q`` (missing joints at 0)."""
    q = q or {}
    poses = {robot.root: np.eye(4)}
    for name in robot.topological_links()[1:]:
        j = robot.parent_joint(name)
        poses[name] = poses[j.parent] @ j.origin.matrix() @ joint_motion(j, q.get(j.name, 0.0))
    return poses


def rest_value(joint: Joint) -> float:
    """The joint's rest value: 0 clipped into its range (PartNet ranges need not contain 0)."""
    r = joint.range
    return 0.0 if r is None else float(np.clip(0.0, r[0], r[1]))


def is_helper(robot: Robot, link: str) -> bool:
    """An empty link between two movable joints: one part driven by stacked joints (``*_helper``)."""
    lk = robot.link(link)
    pj = robot.parent_joint(link)
    cj = robot.child_joints(link)
    return lk.is_empty and pj is not None and pj.movable and len(cj) == 1 and cj[0].movable


@dataclass(frozen=True)
class BodyPlan:
    """One MuJoCo body: a URDF link plus the joint chain (through helper links) that drives it."""

    link: str
    parent_link: str | None  # the nearest non-helper ancestor; None for the root
    chain: tuple[Joint, ...]  # joints from parent_link to link, root-most first
    merged_helpers: tuple[str, ...]  # helper links folded into this body

    @property
    def offset(self) -> np.ndarray:
        """(4, 4) body frame in the parent body's frame at all-zero joint values."""
        t = np.eye(4)
        for j in self.chain:
            t = t @ j.origin.matrix()
        return t

    def joint_frames(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(position, axis) of each chain joint in this body's frame at zero joint values.

        MuJoCo applies a body's joints in order, each about its anchor in the current frame; with
        the anchors and axes of the earlier joints expressed in the final body frame this equals
        the URDF chain  O1 M1(q1) O2 M2(q2) ... (checked against URDF kinematics in the tests).
        """
        frames = []
        for k, j in enumerate(self.chain):
            rest = np.eye(4)  # transform from joint k's frame to the body frame, inverted below
            for later in self.chain[k + 1 :]:
                rest = rest @ later.origin.matrix()
            inv = np.linalg.inv(rest)
            frames.append((inv[:3, 3].copy(), inv[:3, :3] @ j.unit_axis))
        return frames


def body_plan(robot: Robot) -> list[BodyPlan]:
    """Bodies in parent-before-child order, with helper links merged into their child."""
    plans = []
    for name in robot.topological_links():
        if is_helper(robot, name):
            continue
        chain, helpers = [], []
        j = robot.parent_joint(name)
        while j is not None:
            chain.insert(0, j)
            if is_helper(robot, j.parent):
                helpers.insert(0, j.parent)
                j = robot.parent_joint(j.parent)
            else:
                break
        parent = chain[0].parent if chain else None
        plans.append(BodyPlan(name, parent, tuple(chain), tuple(helpers)))
    return plans
