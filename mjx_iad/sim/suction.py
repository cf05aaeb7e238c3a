"""The suction gripper: a mocap body welded to the part at the contact point, with a bounded force.

One set of parameters (:class:`SuctionConfig`) drives both the MJX engine and the C MuJoCo
reference, so the two simulate the same thing. Frames: world, metres, radians, newtons.

The action (paper, section 4.2): the gripper starts at the contact point p, its z axis along the
inward surface normal; the weld is activated; the gripper moves ``distance`` metres along u in
``move_steps`` steps, then holds for ``settle_steps``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

from mjx_iad import geometry as G


@dataclass(frozen=True)
class SuctionConfig:
    distance: float = 0.18  # metres along u (paper)
    move_steps: int = 30
    settle_steps: int = 10
    timestep: float = 0.01  # seconds
    # Weld (the cup): soft enough to be a compliant cup, stiff enough to drag the part along.
    weld_solref: tuple[float, float] = (0.05, 1.0)
    weld_solimp: tuple[float, float, float, float, float] = (0.5, 0.7, 0.01, 0.5, 2.0)
    torquescale: float = 0.05  # small: a cup transmits little torque
    # Joint limits: near-hard, so that normal parts stay inside their range.
    limit_solref: tuple[float, float] = (0.02, 1.0)
    limit_solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.001, 0.5, 2.0)
    max_force: float = 60.0  # newtons: the cup's holding force
    gravity: bool = False
    iterations: int = 4  # solver iterations (Newton)
    ls_iterations: int = 8

    @property
    def num_steps(self) -> int:
        return self.move_steps + self.settle_steps


def gripper_path(p: jnp.ndarray, u: jnp.ndarray, cfg: SuctionConfig) -> jnp.ndarray:
    """(T, 3) commanded gripper positions, world frame: a linear ramp from p to p + distance * u, then hold."""
    s = jnp.minimum(jnp.arange(1, cfg.num_steps + 1) / cfg.move_steps, 1.0)  # (T,)
    u = u / jnp.linalg.norm(u)
    return p + s[:, None] * cfg.distance * u


def weld_eq_data(p: jnp.ndarray, normal: jnp.ndarray, body_pos: jnp.ndarray, body_quat: jnp.ndarray,
                 torquescale: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Weld ``eq_data`` (11,) and the gripper quaternion for a contact at world point ``p``.

    Gripper = body1 (mocap, placed at p), part = body2 (world pose ``body_pos``, ``body_quat``).
    Slots: [0:3] anchor in body2's frame, [3:6] the same point in body1's frame (0: the gripper is
    at p), [6:10] relative quaternion with q_gripper * rel = q_part, [10] torquescale.
    """
    q_grip = G.gripper_quat(normal)
    r_b = G.quat_to_mat(body_quat)
    anchor = r_b.T @ (p - body_pos)
    rel = G.quat_mul(G.quat_conj(q_grip), body_quat)
    return jnp.concatenate([anchor, jnp.zeros(3), rel, jnp.array([torquescale])]), q_grip
