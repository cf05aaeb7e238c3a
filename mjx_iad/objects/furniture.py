"""Furniture: Table (legs or pedestals, drawers and doors) and FoldingChair (hinged seat, folding legs)."""

from __future__ import annotations

import math

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder, rounded_rect
from mjx_iad.objects.parts import GAP, carcass, door, drawer, revolute

UP = np.array([0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# Table
# ---------------------------------------------------------------------------------------------


def _leg(
    b: ObjectBuilder, link: str, x: float, y: float, z0: float, z1: float, size: float, mat, kind: str
) -> None:
    if kind == "round":
        b.cylinder(link, (x, y, (z0 + z1) / 2), size / 2, z1 - z0, mat, segments=14)
    elif kind == "tapered":
        b.lathe(link, (x, y, z0), [(0, 0), (size * 0.32, 0), (size * 0.5, z1 - z0), (0, z1 - z0)], mat, 12)
    else:
        b.box(link, (x, y, (z0 + z1) / 2), (size, size, z1 - z0), mat)


def table(seed: int) -> ObjectBuilder:
    """A table with 1-3 apron drawers on four legs, or a desk with a drawer / door pedestal (or two)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Table")
    body_mat, front_mat, inner_mat, handle_mat = palette.furniture(b, rng)
    top_mat = body_mat if rng.random() < 0.6 else palette.wood(b, rng, "top")
    w = rng.uniform(1.1, 1.8)  # y
    d = rng.uniform(0.55, 0.9)  # x
    h = rng.uniform(0.7, 0.85)
    tt = rng.uniform(0.025, 0.05)
    over = rng.uniform(0.0, 0.05)
    z0, z1 = -h / 2, h / 2
    zt = z1 - tt  # underside of the top
    x0, x1, y0, y1 = -d / 2 + over, d / 2 - over, -w / 2 + over, w / 2 - over  # frame under the top
    b.link("body", "table_body")
    b.prism("body", (0, 0, z1 - tt / 2), rounded_rect(d, w, rng.uniform(0.0, 0.06)), tt, top_mat)
    handle = rng.choice(["bar", "knob"])
    style = rng.choice(["legs", "desk1", "desk2"], p=[0.45, 0.4, 0.15])
    n = 0
    ft = rng.uniform(0.018, 0.025)  # drawer front / panel thickness
    if style == "legs":
        leg = rng.uniform(0.045, 0.08)
        kind = rng.choice(["square", "round", "tapered"])
        for xx in (x0 + leg / 2, x1 - leg / 2):
            for yy in (y0 + leg / 2, y1 - leg / 2):
                _leg(b, "body", xx, yy, z0, zt, leg, body_mat, kind)
        ah = rng.uniform(0.1, 0.16)  # apron height
        za = zt - ah
        at = ft
        # Back and side aprons.
        b.box("body", (x1 - leg / 2, 0, zt - ah / 2), (at, y1 - y0 - 2 * leg, ah), body_mat)
        for yy in (y0 + leg / 2, y1 - leg / 2):
            b.box("body", (0, yy, zt - ah / 2), (x1 - x0 - 2 * leg, at, ah), body_mat)
        # Front apron with 1-3 drawer openings.
        nd = int(rng.integers(1, 4)) if w > 1.3 else int(rng.integers(1, 3))
        ya, yb = y0 + leg, y1 - leg
        span = (yb - ya) / nd
        dwid = span * rng.uniform(0.6, 0.85)
        xfa = x0 + leg / 2 - at / 2  # front apron face
        edges = [ya]
        for k in range(nd):
            c = ya + (k + 0.5) * span
            edges += [c - dwid / 2, c + dwid / 2]
        edges.append(yb)
        for k in range(0, len(edges), 2):
            b.box(
                "body",
                (xfa + at / 2, (edges[k] + edges[k + 1]) / 2, zt - ah / 2),
                (at, edges[k + 1] - edges[k], ah),
                body_mat,
            )
        depth = (x1 - leg) - (xfa + at) - 0.03
        for k in range(nd):
            da, db = edges[2 * k + 1], edges[2 * k + 2]
            # Housing (runners and floor) under the top, then the drawer.
            carcass(
                b, "body", (xfa + at, da, za), (x1 - leg, db, zt), 0.01, inner_mat, open_faces=("-x", "+z")
            )
            drawer(
                b,
                "body",
                f"link_{n}",
                xfa,
                da + 0.01,
                db - 0.01,
                za + 0.01,
                zt,
                depth - 0.02,
                at,
                front_mat,
                inner_mat,
                handle_mat,
                travel=rng.uniform(0.6, 0.85) * depth,
                handle=handle,
                damping=float(rng.uniform(0.5, 1.5)),
            )
            n += 1
        if rng.random() < 0.4:  # lower shelf / stretchers
            b.box(
                "body",
                (0, 0, z0 + 0.12),
                (x1 - x0 - 2 * leg + 0.01, y1 - y0 - 2 * leg + 0.01, 0.02),
                body_mat,
            )
        return b
    # Desk: pedestal cabinet(s) of drawers and a door, legs or a side panel at the other end.
    pw = rng.uniform(0.35, 0.5)
    sides = [1] if style == "desk1" else [-1, 1]
    if style == "desk1" and rng.random() < 0.5:
        sides = [-1]
    pt = 0.02
    for s in sides:
        ya, yb = (y1 - pw, y1) if s > 0 else (y0, y0 + pw)
        carcass(b, "body", (x0, ya, z0), (x1, yb, zt), pt, body_mat, open_faces=("-x",))
        kinds = rng.choice(["drawers", "door_drawer", "door"], p=[0.5, 0.35, 0.15])
        if kinds == "door":
            door(
                b,
                "body",
                f"link_{n}",
                (x0 - ft, ya, z0),
                (x0, yb, zt),
                "right" if s < 0 else "left",
                front_mat,
                handle_mat,
                max_angle=rng.uniform(1.4, 2.0),
                handle=handle,
                damping=float(rng.uniform(0.5, 1.5)),
            )
            n += 1
            continue
        nd = int(rng.integers(2, 4)) if kinds == "drawers" else 1
        z_split = z0 + pt + (zt - z0 - 2 * pt) * (0.0 if kinds == "drawers" else rng.uniform(0.55, 0.7))
        rows = np.linspace(z_split, zt - pt, nd + 1)
        for r in rows[1:-1]:
            b.box(
                "body",
                ((x0 + x1) / 2 + pt / 2, (ya + yb) / 2, r),
                (x1 - x0 - pt, yb - ya - 2 * pt, pt),
                body_mat,
            )
        if kinds == "door_drawer":
            b.box(
                "body",
                ((x0 + x1) / 2 + pt / 2, (ya + yb) / 2, z_split),
                (x1 - x0 - pt, yb - ya - 2 * pt, pt),
                body_mat,
            )
            door(
                b,
                "body",
                f"link_{n}",
                (x0 - ft, ya, z0),
                (x0, yb, z_split - pt / 2),
                "right" if s < 0 else "left",
                front_mat,
                handle_mat,
                max_angle=rng.uniform(1.4, 2.0),
                handle=handle,
                damping=float(rng.uniform(0.5, 1.5)),
            )
            n += 1
        for k in range(nd):
            za = rows[k] + (pt / 2 if k > 0 or kinds == "door_drawer" else 0.0)
            zb = rows[k + 1] - (pt / 2 if k < nd - 1 else 0.0)
            drawer(
                b,
                "body",
                f"link_{n}",
                x0,
                ya + pt,
                yb - pt,
                za,
                zb,
                (x1 - x0) - 2 * pt - 0.03,
                ft,
                front_mat,
                inner_mat,
                handle_mat,
                travel=rng.uniform(0.6, 0.85) * (x1 - x0 - 2 * pt),
                handle=handle,
                damping=float(rng.uniform(0.5, 1.5)),
            )
            n += 1
    if style == "desk1":  # the other end: two legs or a panel
        yo = y0 if sides[0] > 0 else y1
        s = 1 if sides[0] > 0 else -1
        if rng.random() < 0.5:
            b.box("body", (0, yo + s * pt, (z0 + zt) / 2), (x1 - x0, 2 * pt, zt - z0), body_mat)
        else:
            leg = 0.06
            for xx in (x0 + leg / 2, x1 - leg / 2):
                b.box("body", (xx, yo + s * leg / 2, (z0 + zt) / 2), (leg, leg, zt - z0), body_mat)
    # Modesty panel at the back between the pedestals / legs.
    ya = y0 + (pw if -1 in sides else 0.05)
    yb = y1 - (pw if 1 in sides else 0.05)
    b.box("body", (x1 - 0.03, (ya + yb) / 2, zt - 0.15), (0.02, yb - ya, 0.3), body_mat)
    return b


# ---------------------------------------------------------------------------------------------
# FoldingChair
# ---------------------------------------------------------------------------------------------


def folding_chair(seed: int) -> ObjectBuilder:
    """Rear posts and backrest (body), a seat that folds up (revolute) and a front leg frame that folds
    back (revolute), both pivoting on the rear posts."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "FoldingChair")
    frame = palette.metal(b, rng, "frame") if rng.random() < 0.7 else palette.wood(b, rng, "frame")
    r = rng.random()
    if r < 0.4:
        seat_mat = b.material(
            "seat", palette.color(rng, palette.PLASTICS + palette.PAINTS), "noise", int(rng.integers(1 << 30))
        )
    elif r < 0.7:
        seat_mat = palette.wood(b, rng, "seat")
    else:
        seat_mat = palette.fabric(b, rng, "seat")
    feet = palette.rubber(b, rng, "feet")
    sw = rng.uniform(0.7, 0.85)  # seat width (y)
    sd = rng.uniform(0.65, 0.8)  # seat depth (x)
    hs = rng.uniform(0.75, 0.9)  # seat height
    hb = rng.uniform(0.65, 0.85)  # back height above the seat
    tube = rng.uniform(0.018, 0.028)
    h = hs + hb
    z0 = -h / 2
    zs = z0 + hs  # seat top
    lean = rng.uniform(0.08, 0.16)  # backward lean of the rear posts (rad)
    yp = sw / 2 + tube + GAP  # rear posts (y), outside the seat
    xb0 = sd / 2 - rng.uniform(0.0, 0.08)  # rear post foot (x)
    b.link("body", "chair_frame")

    def post_x(z: float) -> float:
        return xb0 + (z - z0) * math.tan(lean)

    for s in (-1, 1):
        b.tube("body", [(post_x(z0), s * yp, z0), (post_x(z0 + h), s * yp, z0 + h)], tube, frame, segments=10)
        b.cylinder("body", (post_x(z0), s * yp, z0 + 0.02), tube * 1.3, 0.04, feet, segments=10)
    # Backrest panel between the posts (tilted like them), a rear crossbar low down.
    bh = hb * rng.uniform(0.35, 0.5)
    zb = z0 + h - bh / 2 - 0.03
    bt = 0.025
    c = np.array([post_x(zb) - tube - bt / 2 - 0.002, 0, zb])
    rot = np.array([[math.cos(lean), 0, math.sin(lean)], [0, 1, 0], [-math.sin(lean), 0, math.cos(lean)]])
    b.box("body", c, (bt, 2 * yp - tube, bh), seat_mat, rot=rot)
    zc = z0 + rng.uniform(0.12, 0.2)
    b.tube("body", [(post_x(zc), -yp, zc), (post_x(zc), yp, zc)], tube * 0.8, frame, segments=8)
    # Seat: a panel on a tube frame, hinged near the posts at its back edge, folding up.
    st = rng.uniform(0.03, 0.05)
    x_back = post_x(zs) - tube - GAP - 0.01
    x_front = x_back - sd
    b.link("link_0", "seat")
    b.prism(
        "link_0",
        ((x_front + x_back) / 2, 0, zs - st / 2),
        rounded_rect(sd, sw, rng.uniform(0.03, 0.12)),
        st,
        seat_mat,
    )
    for s in (-1, 1):  # side rails under the seat, reaching back to the pivots
        b.box(
            "link_0",
            ((x_front + x_back) / 2 + 0.02, s * (sw / 2 - tube), zs - st - tube),
            (sd - 0.04, tube * 1.5, tube * 1.5),
            frame,
        )
    pivot_seat = np.array([x_back, 0.0, zs - st - tube])
    for s in (-1, 1):
        b.cylinder(
            "link_0",
            (x_back, s * (sw / 2 - tube), pivot_seat[2]),
            tube * 1.2,
            tube * 2,
            frame,
            axis="y",
            segments=10,
        )
    revolute(
        b,
        "body",
        "link_0",
        pivot_seat,
        (0, 1, 0),
        ((x_front + x_back) / 2, 0, zs),
        UP,
        rng.uniform(1.2, 1.4),
        damping=float(rng.uniform(0.3, 1.0)),
    )
    # Front legs: a U frame pivoting on the rear posts just under the seat, feet at the front.
    zp = zs - st - rng.uniform(0.1, 0.18)
    xp = post_x(zp)
    yl = yp - 2 * tube - GAP  # inside the rear posts
    xf = x_front - rng.uniform(0.0, 0.06)
    b.link("link_1", "leg")
    for s in (-1, 1):
        b.tube("link_1", [(xp - tube - GAP, s * yl, zp), (xf, s * yl, z0 + 0.02)], tube, frame, segments=10)
        b.cylinder("link_1", (xf, s * yl, z0 + 0.02), tube * 1.3, 0.04, feet, segments=10)
        b.cylinder(
            "link_1", (xp, s * (yl + 0.75 * tube), zp), tube * 1.1, tube * 0.5, frame, axis="y", segments=10
        )
    # Crossbar under the front of the seat (the seat rests on it), on two struts from the leg tubes.
    xp0 = xp - tube - GAP
    zr = zs - st - 2.75 * tube - GAP
    xcb = x_front + 0.08
    z_leg = zp + (xcb - xp0) / (xf - xp0) * (z0 + 0.02 - zp)
    b.tube("link_1", [(xcb, -yl, zr), (xcb, yl, zr)], tube, frame, segments=8)
    for s in (-1, 1):
        b.tube("link_1", [(xcb, s * yl, z_leg), (xcb, s * yl, zr)], tube * 0.8, frame, segments=8)
    b.tube("link_1", [(xf + 0.02, -yl, z0 + 0.15), (xf + 0.02, yl, z0 + 0.15)], tube * 0.8, frame, segments=8)
    revolute(
        b,
        "body",
        "link_1",
        (xp, 0, zp),
        (0, 1, 0),
        (xf, 0, z0),
        (1, 0, 0),
        rng.uniform(0.3, 0.5),
        damping=float(rng.uniform(0.3, 1.0)),
    )
    return b
