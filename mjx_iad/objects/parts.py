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


def bar_handle(
    b: ObjectBuilder,
    link: str,
    center,
    length: float,
    along: str,
    mat: MaterialSpec,
    outward=FRONT,
    standoff: float = 0.03,
    radius: float = 0.012,
) -> None:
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


def knob(
    b: ObjectBuilder, link: str, center, radius: float, depth: float, mat: MaterialSpec, outward=FRONT
) -> None:
    outward = np.asarray(outward, float)
    b.cylinder(
        link, np.asarray(center, float) + outward * depth / 2, radius, depth, mat, axis=outward, segments=16
    )


def hinge_sign(anchor, axis, panel_center, outward) -> np.ndarray:
    """Unit axis (+-axis) such that a positive rotation moves the panel centre towards ``outward``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    velocity = np.cross(axis, np.asarray(panel_center, float) - np.asarray(anchor, float))
    return axis if velocity @ np.asarray(outward, float) >= 0 else -axis


def drawer(
    b: ObjectBuilder,
    parent: str,
    name: str,
    front_x: float,
    y0: float,
    y1: float,
    z0: float,
    z1: float,
    depth: float,
    t: float,
    front_mat: MaterialSpec,
    box_mat: MaterialSpec,
    handle_mat: MaterialSpec,
    travel: float,
    handle: str = "bar",
    label: str = "drawer",
    damping: float | None = None,
) -> None:
    """A drawer: front panel flush at ``front_x`` (facing -x), an open-top box behind it, a handle."""
    b.link(name, label)
    gap = 0.004
    y0g, y1g, z0g, z1g = y0 + gap, y1 - gap, z0 + gap, z1 - gap
    b.box(name, (front_x + t / 2, (y0g + y1g) / 2, (z0g + z1g) / 2), (t, y1g - y0g, z1g - z0g), front_mat)
    inner = 0.02
    carcass(
        b,
        name,
        (front_x + t, y0g + inner, z0g + inner),
        (front_x + t + depth, y1g - inner, z1g - 2 * inner),
        t * 0.6,
        box_mat,
        open_faces=("+z", "-x"),
    )
    hc = (front_x, (y0 + y1) / 2, z0 + 0.62 * (z1 - z0))
    if handle == "bar":
        bar_handle(b, name, hc, min(0.5 * (y1 - y0), 0.35), "y", handle_mat)
    else:
        knob(b, name, hc, 0.02, 0.03, handle_mat)
    b.joint("prismatic", parent, name, anchor=hc, axis=FRONT, lower=0.0, upper=travel, damping=damping)


def door(
    b: ObjectBuilder,
    parent: str,
    name: str,
    lo,
    hi,
    hinge: str,
    mat: MaterialSpec,
    handle_mat: MaterialSpec,
    max_angle: float,
    outward=FRONT,
    handle: str = "bar",
    label: str = "rotation_door",
    damping: float | None = None,
    joint_type: str = "revolute",
) -> None:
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
    hc[edge[0]] = opposite + (0.08 if opposite < center[edge[0]] else -0.08) * min(
        1.0, (hi - lo)[edge[0]] / 0.3
    )
    if handle == "bar":
        bar_handle(b, name, hc, min(0.4 * (hi - lo)[along], 0.3), "xyz"[along], handle_mat, outward=outward)
    elif handle == "knob":
        knob(b, name, hc, 0.02, 0.03, handle_mat, outward=outward)
    b.joint(joint_type, parent, name, anchor=anchor, axis=axis, lower=0.0, upper=max_angle, damping=damping)


# -- more parts (additions) --------------------------------------------------------------------
GAP = 0.004  # clearance between a moving part and its neighbours at rest


def arc_points(
    center, radius: float, a0: float, a1: float, n: int, u=(1.0, 0.0, 0.0), v=(0.0, 0.0, 1.0)
) -> np.ndarray:
    """(n, 3) points center + radius (cos a u + sin a v) for a from a0 to a1."""
    a = np.linspace(a0, a1, n)
    return np.asarray(center, float) + radius * (
        np.cos(a)[:, None] * np.asarray(u, float) + np.sin(a)[:, None] * np.asarray(v, float)
    )


def panel_frame(b: ObjectBuilder, link: str, lo, hi, normal: int, border: float, mat: MaterialSpec) -> None:
    """A rectangular frame of four bars filling the box ``lo``..``hi`` with its opening along axis ``normal``."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    a, c = [i for i in range(3) if i != normal]
    for axis, other in ((a, c), (c, a)):
        for side in (0, 1):
            plo, phi = lo.copy(), hi.copy()
            if side == 0:
                phi[axis] = lo[axis] + border
            else:
                plo[axis] = hi[axis] - border
            if axis == c:  # the second pair stops at the first pair's bars
                plo[other], phi[other] = lo[other] + border, hi[other] - border
            b.box(link, (plo + phi) / 2, phi - plo, mat)


def revolute(
    b: ObjectBuilder,
    parent: str,
    child: str,
    anchor,
    axis,
    panel_center,
    outward,
    upper: float,
    lower: float = 0.0,
    damping: float | None = None,
    type: str = "revolute",
):
    """A hinge whose positive angles move ``panel_center`` towards ``outward`` (see :func:`hinge_sign`)."""
    return b.joint(
        type,
        parent,
        child,
        anchor=anchor,
        axis=hinge_sign(anchor, axis, panel_center, outward),
        lower=lower,
        upper=upper,
        damping=damping,
    )


def pointer_knob(
    b: ObjectBuilder,
    link: str,
    center,
    radius: float,
    depth: float,
    mat: MaterialSpec,
    mark: MaterialSpec,
    outward=FRONT,
    up=(0.0, 0.0, 1.0),
    segments: int = 20,
) -> None:
    """A round knob standing on ``center`` (a surface point) with a raised pointer bar, so turning shows."""
    center, outward, up = np.asarray(center, float), np.asarray(outward, float), np.asarray(up, float)
    b.cylinder(
        link,
        center + outward * depth * 0.15,
        radius * 1.12,
        depth * 0.3,
        mat,
        axis=outward,
        segments=segments,
    )  # skirt
    b.cylinder(link, center + outward * depth / 2, radius, depth, mat, axis=outward, segments=segments)
    n = int(np.argmax(np.abs(outward)))
    size = np.full(3, radius * 0.3)
    size[n] = depth * 0.35
    u = int(np.argmax(np.abs(up)))
    size[u] = radius * 1.1
    b.box(link, center + outward * (depth + size[n] / 2 - 0.002) + up * radius * 0.4, size, mark)


def knob_part(
    b: ObjectBuilder,
    parent: str,
    name: str,
    center,
    radius: float,
    depth: float,
    mat: MaterialSpec,
    mark: MaterialSpec,
    outward=FRONT,
    label: str = "knob",
    damping: float | None = None,
    joint_type: str = "continuous",
    upper: float = 0.0,
    up=(0.0, 0.0, 1.0),
) -> None:
    """A turning knob as its own link: continuous (or revolute up to ``upper``) about ``outward``."""
    b.link(name, label)
    pointer_knob(
        b,
        name,
        np.asarray(center, float) + np.asarray(outward, float) * 0.002,
        radius,
        depth,
        mat,
        mark,
        outward,
        up,
    )
    axis = -np.asarray(outward, float)  # positive = clockwise as seen from the front, like a dial
    b.joint(joint_type, parent, name, anchor=center, axis=axis, lower=0.0, upper=upper, damping=damping)


def push_button(
    b: ObjectBuilder,
    parent: str,
    name: str,
    center,
    size,
    mat: MaterialSpec,
    travel: float,
    outward=FRONT,
    label: str = "button",
    damping: float | None = None,
    round: bool = False,
) -> None:
    """A button on a surface point ``center``: its own link, pressed by positive prismatic travel (inward)."""
    center, outward = np.asarray(center, float), np.asarray(outward, float)
    n = int(np.argmax(np.abs(outward)))
    size = np.asarray(size, float)
    b.link(name, label)
    c = center + outward * (size[n] / 2 + 0.001)
    if round:
        b.cylinder(
            name,
            c,
            0.5 * min(s for i, s in enumerate(size) if i != n),
            size[n],
            mat,
            axis=outward,
            segments=14,
        )
    else:
        b.box(name, c, size, mat)
    b.joint("prismatic", parent, name, anchor=center, axis=-outward, lower=0.0, upper=travel, damping=damping)


def lever_handle(
    b: ObjectBuilder,
    link: str,
    center,
    length: float,
    mat: MaterialSpec,
    outward=FRONT,
    along=(0.0, 1.0, 0.0),
    radius: float = 0.012,
    standoff: float = 0.05,
) -> None:
    """A door lever: a round rose on the surface, a neck, and a bar pointing ``along``."""
    center, outward, along = np.asarray(center, float), np.asarray(outward, float), np.asarray(along, float)
    b.cylinder(link, center + outward * 0.006, radius * 2.8, 0.012, mat, axis=outward, segments=16)
    b.cylinder(link, center + outward * standoff / 2, radius * 1.2, standoff, mat, axis=outward, segments=12)
    b.tube(
        link,
        [
            center + outward * standoff,
            center + outward * standoff + along * length * 0.85,
            center + outward * standoff * 0.7 + along * length,
        ],
        radius,
        mat,
        segments=10,
    )


def hinge_barrels(
    b: ObjectBuilder, link: str, anchor, axis, length: float, radius: float, mat: MaterialSpec, count: int = 2
) -> None:
    """Visible hinge knuckles spread along a hinge line (decoration on the fixed side)."""
    anchor, axis = np.asarray(anchor, float), np.asarray(axis, float) / np.linalg.norm(axis)
    for k in range(count):
        s = (k + 0.5) / count - 0.5 if count > 1 else 0.0
        b.cylinder(
            link, anchor + axis * s * length * 0.8, radius, length / (3 * count), mat, axis=axis, segments=10
        )


def vessel_profile(radii, heights, wall: float, floor: float | None = None) -> list[tuple[float, float]]:
    """A lathe profile for an open-topped vessel with walls ``wall`` thick.

    ``radii`` / ``heights`` trace the outside from the bottom edge (heights[0], usually 0) to the rim;
    the inside follows ``wall`` inwards and the floor is ``floor`` (default ``wall``) thick.
    """
    floor = wall if floor is None else floor
    out = [(0.0, heights[0])] + [(float(r), float(h)) for r, h in zip(radii, heights, strict=True)]
    inner = []
    for r, h in zip(radii[::-1], heights[::-1], strict=True):
        inner.append((max(float(r) - wall, 1e-3), max(float(h), heights[0] + floor)))
    inner[-1] = (inner[-1][0], heights[0] + floor)
    # Drop inner points that fell below the floor (keeps the profile simple).
    cleaned = [inner[0]] + [p for p in inner[1:-1] if p[1] > heights[0] + floor + 1e-6] + [inner[-1]]
    return out + cleaned + [(0.0, heights[0] + floor)]


def cavity(
    b: ObjectBuilder,
    link: str,
    lo,
    hi,
    t: float,
    shell: MaterialSpec,
    inner: MaterialSpec,
    open_face: str = "-x",
    liner: float = 0.003,
) -> None:
    """A carcass (walls ``t`` thick, ``open_face`` left out) lined inside with ``inner`` (``liner`` thick)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    carcass(b, link, lo, hi, t, shell, open_faces=(open_face,))
    axis = "xyz".index(open_face[1])
    ilo, ihi = lo + t, hi - t
    if open_face[0] == "-":
        ilo[axis] = lo[axis] + 0.002
    else:
        ihi[axis] = hi[axis] - 0.002
    carcass(b, link, ilo, ihi, liner, inner, open_faces=(open_face,))


def overlay_drawer(
    b: ObjectBuilder,
    parent: str,
    name: str,
    front_lo,
    front_hi,
    box_lo,
    box_hi,
    front_mat: MaterialSpec,
    box_mat: MaterialSpec,
    handle_mat: MaterialSpec,
    travel: float,
    handle: str = "bar",
    label: str = "drawer",
    damping: float | None = None,
    wall: float = 0.012,
) -> None:
    """A drawer whose front panel (``front_lo``..``front_hi`` less a gap all round) overlays the body front
    (facing -x) and whose open-top box ``box_lo``..``box_hi`` slides inside the body."""
    front_lo, front_hi = np.asarray(front_lo, float), np.asarray(front_hi, float)
    g = np.array([0.0, GAP, GAP])
    flo, fhi = front_lo + g, front_hi - g
    b.link(name, label)
    b.box(name, (flo + fhi) / 2, fhi - flo, front_mat)
    carcass(b, name, box_lo, box_hi, wall, box_mat, open_faces=("+z", "-x"))
    hc = np.array([flo[0], (flo[1] + fhi[1]) / 2, flo[2] + 0.6 * (fhi[2] - flo[2])])
    if handle == "bar":
        bar_handle(b, name, hc, min(0.5 * (fhi[1] - flo[1]), 0.35), "y", handle_mat)
    elif handle == "knob":
        knob(b, name, hc, 0.02, 0.03, handle_mat)
    elif handle == "lip":  # a pull lip along the top edge
        b.box(
            name, (flo[0] - 0.012, hc[1], fhi[2] - 0.01), (0.024, 0.6 * (fhi[1] - flo[1]), 0.02), handle_mat
        )
    b.joint("prismatic", parent, name, anchor=hc, axis=FRONT, lower=0.0, upper=travel, damping=damping)
