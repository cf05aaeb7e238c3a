"""Reusable furniture parts for the generators: carcasses, drawers, doors, lids and handles.

All positions are world frame at rest (metres), Z up, the object's front facing -x. A door or lid
is given by its panel box and a hinge edge; the joint axis sign is chosen so that positive joint
values swing the panel outward (towards ``outward``), as in PartNet-Mobility.
"""

from __future__ import annotations

import numpy as np

from mjx_iad.objects.builder import MaterialSpec, ObjectBuilder

FRONT = np.array([-1.0, 0.0, 0.0])


def carcass(b: ObjectBuilder, link: str, lo, hi, t: float, mat: MaterialSpec, open_faces=("-x",)) -> None:
    """A hollow box from ``lo`` to ``hi`` with wall thickness ``t``; faces in ``open_faces`` left out."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    for axis in range(3):
        for sign, name in ((-1, f"-{'xyz'[axis]}"), (1, f"+{'xyz'[axis]}")):
            if name in open_faces:
                continue
            plo, phi = lo.copy(), hi.copy()
            if sign < 0:
                phi[axis] = lo[axis] + t
            else:
                plo[axis] = hi[axis] - t
            b.box(link, (plo + phi) / 2, phi - plo, mat)


def shelf(b: ObjectBuilder, link: str, lo, hi, mat: MaterialSpec) -> None:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b.box(link, (lo + hi) / 2, hi - lo, mat)


def bar_handle(b: ObjectBuilder, link: str, center, length: float, along: str, mat: MaterialSpec,
               outward=FRONT, standoff: float = 0.03, radius: float = 0.012) -> None:
    """A bar handle on two posts, ``standoff`` metres proud of the surface at ``center``."""
    center, outward = np.asarray(center, float), np.asarray(outward, float)
    axis = np.eye(3)["xyz".index(along)]
    bar_c = center + outward * standoff
    b.cylinder(link, bar_c, radius, length, mat, axis=axis, segments=12)
    for s in (-0.4, 0.4):
        post = center + axis * s * length + outward * standoff / 2
        size = np.full(3, radius * 1.6)
        size[int(np.argmax(np.abs(outward)))] = standoff
        b.box(link, post, size, mat)


def knob(b: ObjectBuilder, link: str, center, radius: float, depth: float, mat: MaterialSpec, outward=FRONT) -> None:
    outward = np.asarray(outward, float)
    b.cylinder(link, np.asarray(center, float) + outward * depth / 2, radius, depth, mat, axis=outward, segments=16)


def hinge_sign(anchor, axis, panel_center, outward) -> np.ndarray:
    """Unit axis (+-axis) such that a positive rotation moves the panel centre towards ``outward``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    velocity = np.cross(axis, np.asarray(panel_center, float) - np.asarray(anchor, float))
    return axis if velocity @ np.asarray(outward, float) >= 0 else -axis


def drawer(b: ObjectBuilder, parent: str, name: str, front_x: float, y0: float, y1: float, z0: float, z1: float,
           depth: float, t: float, front_mat: MaterialSpec, box_mat: MaterialSpec, handle_mat: MaterialSpec,
           travel: float, handle: str = "bar", label: str = "drawer", damping: float | None = None) -> None:
    """A drawer: front panel flush at ``front_x`` (facing -x), an open-top box behind it, a handle."""
    b.link(name, label)
    gap = 0.004
    y0g, y1g, z0g, z1g = y0 + gap, y1 - gap, z0 + gap, z1 - gap
    b.box(name, (front_x + t / 2, (y0g + y1g) / 2, (z0g + z1g) / 2), (t, y1g - y0g, z1g - z0g), front_mat)
    inner = 0.02
    carcass(b, name, (front_x + t, y0g + inner, z0g + inner), (front_x + t + depth, y1g - inner, z1g - 2 * inner),
            t * 0.6, box_mat, open_faces=("+z", "-x"))
    hc = (front_x, (y0 + y1) / 2, z0 + 0.62 * (z1 - z0))
    if handle == "bar":
        bar_handle(b, name, hc, min(0.5 * (y1 - y0), 0.35), "y", handle_mat)
    else:
        knob(b, name, hc, 0.02, 0.03, handle_mat)
    b.joint("prismatic", parent, name, anchor=hc, axis=FRONT, lower=0.0, upper=travel, damping=damping)


def door(b: ObjectBuilder, parent: str, name: str, lo, hi, hinge: str, mat: MaterialSpec, handle_mat: MaterialSpec,
         max_angle: float, outward=FRONT, handle: str = "bar", label: str = "rotation_door",
         damping: float | None = None, joint_type: str = "revolute") -> None:
    """A door panel box ``lo``..``hi`` hinged on one edge: 'left' (-y), 'right' (+y), 'bottom' (-z), 'top' (+z)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    outward = np.asarray(outward, float)
    b.link(name, label)
    b.box(name, (lo + hi) / 2, hi - lo, mat)
    center = (lo + hi) / 2
    front = np.where(outward < 0, lo, hi)  # outer face coordinates
    n_axis = int(np.argmax(np.abs(outward)))
    edge = {"left": (1, lo[1]), "right": (1, hi[1]), "bottom": (2, lo[2]), "top": (2, hi[2])}[hinge]
    anchor = center.copy()
    anchor[edge[0]] = edge[1]
    anchor[n_axis] = front[n_axis]
    along = 2 if edge[0] == 1 else 1  # hinge line direction: vertical for side hinges
    if n_axis == along:
        along = 0
    axis = hinge_sign(anchor, np.eye(3)[along], center, outward)
    # Handle on the edge opposite the hinge.
    hc = center.copy()
    hc[n_axis] = front[n_axis]
    opposite = lo[edge[0]] + hi[edge[0]] - edge[1]
    hc[edge[0]] = opposite + (0.08 if opposite < center[edge[0]] else -0.08) * min(1.0, (hi - lo)[edge[0]] / 0.3)
    if handle == "bar":
        bar_handle(b, name, hc, min(0.4 * (hi - lo)[along], 0.3), "xyz"[along], handle_mat, outward=outward)
    elif handle == "knob":
        knob(b, name, hc, 0.02, 0.03, handle_mat, outward=outward)
    b.joint(joint_type, parent, name, anchor=anchor, axis=axis, lower=0.0, upper=max_angle, damping=damping)
