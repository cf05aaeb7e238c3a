"""The outcome of one action, defined once for the MJX labels and the C MuJoCo evaluation.

An action moved a part from joint values q0 to q1. Its outcome (paper, section 4: the action success
rate ASR and the end-state token) is read from the part's *primary* joint (the joint of its chain
with the largest span, ``PartParams.primary``) and from the contact point p:

- ``displacement``: metres p, fixed to the part, moved;
- ``success``: p moved more than ``success_displacement`` m, or the primary joint moved more than
  ``success_range_fraction`` of its span (an unlimited hinge's span is 2 pi);
- ``end_state``: the primary joint ends within ``end_state_tolerance`` of its span from a limit
  (never for an unlimited hinge).

The formulas take an array module ``xp`` (numpy or jax.numpy) as :mod:`mjx_iad.sim.suction` does,
and broadcast over leading axes. Frames: world, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class OutcomeConfig:
    success_displacement: float = 0.01  # metres moved by p (paper: 0.01 unit)
    success_range_fraction: float = 0.5  # or this fraction of the primary joint's span
    end_state_tolerance: float = 0.02  # fraction of the span from a limit that counts as an end state


def joint_span(lo, hi, limited, xp=jnp):
    """(...,) span of a joint: hi - lo, or 2 pi for an unlimited hinge."""
    return xp.where(limited, hi - lo, 2 * xp.pi)


def point_displacement(p, pos0, rot0, pos1, rot1, xp=jnp):
    """(...,) metres a point ``p`` (..., 3) fixed to a body moved when the body went from pose 0 to pose 1.

    Poses are world positions (..., 3) and rotations (..., 3, 3) of the body frame.
    """
    local = xp.einsum("...ji,...j->...i", rot0, p - pos0)  # p in the body frame
    moved = pos1 + xp.einsum("...ij,...j->...i", rot1, local)
    return xp.sqrt(xp.sum((moved - p) ** 2, axis=-1))


def end_state(q, lo, hi, limited, cfg: OutcomeConfig, xp=jnp):
    """(...,) bool: joint value ``q`` lies within the tolerance of a limit of [lo, hi]."""
    tol = cfg.end_state_tolerance * joint_span(lo, hi, limited, xp)
    return limited & ((q - lo <= tol) | (hi - q <= tol))


def success(displacement, q0, q1, lo, hi, limited, cfg: OutcomeConfig, xp=jnp):
    """(...,) bool: the action moved p far enough or the primary joint through enough of its span."""
    turned = xp.abs(q1 - q0) > cfg.success_range_fraction * joint_span(lo, hi, limited, xp)
    return (displacement > cfg.success_displacement) | turned


def outcome(p, pos0, rot0, pos1, rot1, q0, q1, lo, hi, limited, cfg: OutcomeConfig, xp=jnp):
    """(displacement, success, end_state) of one action (or a batch: leading axes broadcast).

    ``p`` the contact point (world) at the start, the part body's poses before (0) and after (1),
    ``q0``/``q1`` the primary joint's values before and after, [lo, hi] and ``limited`` its range.
    """
    disp = point_displacement(p, pos0, rot0, pos1, rot1, xp)
    return disp, success(disp, q0, q1, lo, hi, limited, cfg, xp), end_state(q1, lo, hi, limited, cfg, xp)
