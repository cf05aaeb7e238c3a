"""The body tree of a MuJoCo model: a body's ancestors and its subtree.

A body moves rigidly with every body above it (``model.body_parentid``, the world body 0 at the root),
so the bodies an interaction with a part moves are that part's subtree, and the parts that move a body
are those among its ancestors. The engine's library (``part_subtree``), the true-motion check
(:func:`mjx_iad.observe.flow.true_motion`) and the evaluation's true masks read the tree through
these two functions.

Body ids are MuJoCo's (0 the world). Both functions only read ``body_parentid`` and ``nbody``, so they
take an ``mujoco.MjModel`` or anything with those two fields.
"""

from __future__ import annotations


def subtree(model, body: int) -> list[int]:
    """``body`` and every body below it, in depth-first preorder, children in increasing id (the world
    body 0 gives every body)."""
    parent = model.body_parentid
    children: dict[int, list[int]] = {}
    for b in range(1, model.nbody):  # ids increase, so each child list is sorted
        children.setdefault(int(parent[b]), []).append(b)
    out, stack = [], [int(body)]
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(reversed(children.get(b, [])))
    return out


def ancestors(model, body: int) -> list[int]:
    """``body`` and the bodies above it, innermost first, up to but without the world body 0 (empty
    for the world body)."""
    out, b = [], int(body)
    while b > 0:
        out.append(b)
        b = int(model.body_parentid[b])
    return out
