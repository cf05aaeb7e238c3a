"""Openings in a wall: Window (casement / awning / hopper / sliding / double-hung sashes) and Door
(a frame with one or two hinged leaves). The wall plane is x = 0; the front (-x) is the room side.
"""

from __future__ import annotations

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder
from mjx_iad.objects.parts import FRONT, GAP, hinge_barrels, lever_handle, panel_frame, revolute

BACK = -FRONT


def _sash(
    b: ObjectBuilder, link: str, lo, hi, border: float, frame_mat, glass, rng, muntins: tuple[int, int]
) -> None:
    """A window sash: a frame of four bars, a glass pane in the middle of its depth, optional glazing bars."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    panel_frame(b, link, lo, hi, 0, border, frame_mat)
    xc = (lo[0] + hi[0]) / 2
    ilo, ihi = lo + border, hi - border
    b.box(
        link,
        (xc, (ilo[1] + ihi[1]) / 2, (ilo[2] + ihi[2]) / 2),
        (0.008, ihi[1] - ilo[1], ihi[2] - ilo[2]),
        glass,
    )
    ny, nz = muntins
    bar = border * 0.35
    for k in range(1, ny + 1):
        y = ilo[1] + k * (ihi[1] - ilo[1]) / (ny + 1)
        b.box(link, (xc, y, (ilo[2] + ihi[2]) / 2), ((hi[0] - lo[0]) * 0.6, bar, ihi[2] - ilo[2]), frame_mat)
    for k in range(1, nz + 1):
        z = ilo[2] + k * (ihi[2] - ilo[2]) / (nz + 1)
        b.box(link, (xc, (ilo[1] + ihi[1]) / 2, z), ((hi[0] - lo[0]) * 0.6, ihi[1] - ilo[1], bar), frame_mat)


def _window_handle(b: ObjectBuilder, link: str, at, mat, along=(0.0, 0.0, -1.0)) -> None:
    at = np.asarray(at, float)
    b.box(link, at + np.array([-0.006, 0, 0]), (0.012, 0.035, 0.07), mat)
    b.box(
        link,
        at + np.array([-0.025, 0, 0]) + np.asarray(along) * 0.05,
        (0.018, 0.02, 0.1) if along[2] else (0.018, 0.1, 0.02),
        mat,
    )


def window(seed: int) -> ObjectBuilder:
    """A window frame with sashes: casement (1-2, side hinged), awning (top hinged, opens out), hopper
    (bottom hinged, tilts in), sliding (one sash slides sideways) or double-hung (the lower sash slides up)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Window")
    if rng.random() < 0.5:
        frame_mat = palette.wood(b, rng, "frame")
    else:
        frame_mat = b.material(
            "frame",
            palette.color(
                rng,
                [
                    (0.95, 0.95, 0.94),
                    (0.85, 0.85, 0.82),
                    (0.30, 0.30, 0.32),
                    (0.55, 0.56, 0.58),
                    (0.35, 0.45, 0.40),
                ],
            ),
            rng.choice(["noise", "metal"]),
            int(rng.integers(1 << 30)),
        )
    sash_mat = frame_mat if rng.random() < 0.7 else palette.paint(b, rng, "sash")
    glass = palette.glass(b, rng, "glass")
    handle = palette.metal(b, rng, "handle")
    style = rng.choice(
        ["casement", "awning", "hopper", "sliding", "double_hung"], p=[0.3, 0.15, 0.1, 0.25, 0.2]
    )
    w = rng.uniform(1.0, 1.8)
    h = rng.uniform(1.0, 1.8)
    if style == "double_hung":
        h = max(h, w * 1.1)
        w, h = min(w, 1.5), min(h, 1.85)
    fd = rng.uniform(0.08, 0.14)  # frame depth (x)
    fb = rng.uniform(0.05, 0.09)  # frame border
    xf = -fd / 2
    b.link("body", "window_frame")
    panel_frame(b, "body", (xf, -w / 2, -h / 2), (fd / 2, w / 2, h / 2), 0, fb, frame_mat)
    b.box("body", (xf - 0.02, 0, -h / 2 + 0.015), (0.04 + fd * 0.3, w + 0.06, 0.03), frame_mat)  # sill
    oy0, oy1, oz0, oz1 = -w / 2 + fb, w / 2 - fb, -h / 2 + fb, h / 2 - fb  # the opening
    sb = rng.uniform(0.04, 0.07)  # sash border
    sd = rng.uniform(0.035, 0.05)  # sash depth
    grid = (int(rng.integers(0, 3)), int(rng.integers(0, 3))) if rng.random() < 0.4 else (0, 0)
    damping = float(rng.uniform(0.2, 1.0))
    if style == "casement":
        two = w > 1.2 and rng.random() < 0.7
        spans = (
            [(oy0, 0.0, "left"), (0.0, oy1, "right")] if two else [(oy0, oy1, rng.choice(["left", "right"]))]
        )
        for k, (ya, yb, hinge) in enumerate(spans):
            name = f"link_{k}"
            b.link(name, "rotation_window")
            lo = np.array([xf, ya + GAP, oz0 + GAP])
            hi = np.array([xf + sd, yb - GAP, oz1 - GAP])
            _sash(b, name, lo, hi, sb, sash_mat, glass, rng, (grid[0] // 2, grid[1]))
            y_hinge = lo[1] if hinge == "left" else hi[1]
            y_free = hi[1] - sb / 2 if hinge == "left" else lo[1] + sb / 2
            _window_handle(b, name, (xf, y_free, (oz0 + oz1) / 2), handle)
            hinge_barrels(b, "body", (xf - 0.012, y_hinge, 0), (0, 0, 1), oz1 - oz0, 0.012, handle, count=2)
            anchor = (xf, y_hinge, 0.0)
            revolute(
                b,
                "body",
                name,
                anchor,
                (0, 0, 1),
                (lo + hi) / 2,
                FRONT,
                rng.uniform(1.2, 1.7),
                damping=damping,
            )
    elif style in ("awning", "hopper"):
        b.link("link_0", "rotation_window")
        if style == "awning":  # top hinge, bottom swings out (-x)
            lo = np.array([xf, oy0 + GAP, oz0 + GAP])
            hi = np.array([xf + sd, oy1 - GAP, oz1 - GAP])
            anchor, outward, upper = (xf, 0.0, hi[2]), FRONT, rng.uniform(0.5, 0.9)
            grip = (xf, 0.0, lo[2] + sb / 2)
        else:  # hopper: bottom hinge at the back face, top tilts in (+x)
            lo = np.array([fd / 2 - sd, oy0 + GAP, oz0 + GAP])
            hi = np.array([fd / 2, oy1 - GAP, oz1 - GAP])
            anchor, outward, upper = (fd / 2, 0.0, lo[2]), BACK, rng.uniform(0.3, 0.6)
            grip = (lo[0], 0.0, hi[2] - sb / 2)
        _sash(b, "link_0", lo, hi, sb, sash_mat, glass, rng, grid)
        _window_handle(b, "link_0", grip, handle, along=(0, 1, 0))
        revolute(b, "body", "link_0", anchor, (0, 1, 0), (lo + hi) / 2, outward, upper, damping=damping)
    elif style == "sliding":
        # Two tracks: the fixed sash at the back, the sliding one in front; they overlap in the middle.
        mid_over = sb
        sw = (oy1 - oy0) / 2 + mid_over / 2
        fixed_left = rng.random() < 0.5
        xb = fd / 2 - sd - 0.005
        fa, fb_ = (oy0, oy0 + sw) if fixed_left else (oy1 - sw, oy1)
        _sash(
            b,
            "body",
            (xb, fa + GAP, oz0 + GAP),
            (xb + sd, fb_ - GAP, oz1 - GAP),
            sb,
            sash_mat,
            glass,
            rng,
            (0, grid[1]),
        )
        ma, mb = (oy1 - sw, oy1) if fixed_left else (oy0, oy0 + sw)
        b.link("link_0", "translation_window")
        xs = xb - sd - 0.006
        _sash(
            b,
            "link_0",
            (xs, ma + GAP, oz0 + GAP),
            (xs + sd, mb - GAP, oz1 - GAP),
            sb,
            sash_mat,
            glass,
            rng,
            (0, grid[1]),
        )
        for z in (oz0 + 0.004, oz1 - 0.004):  # tracks
            b.box("body", ((xf + fd / 2) / 2, 0, z), (fd * 0.8, oy1 - oy0, 0.008), handle)
        y_grip = ma + sb / 2 if fixed_left else mb - sb / 2
        b.box("link_0", (xs - 0.01, y_grip, (oz0 + oz1) / 2), (0.02, 0.025, 0.15), handle)
        direction = (0, -1, 0) if fixed_left else (0, 1, 0)
        travel = rng.uniform(0.75, 0.95) * (oy1 - oy0 - sw)
        b.joint(
            "prismatic",
            "body",
            "link_0",
            anchor=(xs, y_grip, (oz0 + oz1) / 2),
            axis=direction,
            lower=0.0,
            upper=travel,
            damping=damping,
        )
    else:  # double-hung: upper sash at the back (fixed or sliding down), lower sash in front slides up
        sh = (oz1 - oz0) / 2 + sb / 2
        xb = fd / 2 - sd - 0.005
        upper_moves = rng.random() < 0.4
        upper_link = "link_1" if upper_moves else "body"
        if upper_moves:
            b.link("link_1", "translation_window")
        _sash(
            b,
            upper_link,
            (xb, oy0 + GAP, oz1 - sh + GAP),
            (xb + sd, oy1 - GAP, oz1 - GAP),
            sb,
            sash_mat,
            glass,
            rng,
            (grid[0], 0),
        )
        b.link("link_0", "translation_window")
        xs = xb - sd - 0.006
        _sash(
            b,
            "link_0",
            (xs, oy0 + GAP, oz0 + GAP),
            (xs + sd, oy1 - GAP, oz0 + sh - GAP),
            sb,
            sash_mat,
            glass,
            rng,
            (grid[0], 0),
        )
        for y in (oy0 + 0.2 * (oy1 - oy0), oy1 - 0.2 * (oy1 - oy0)):  # lift handles
            b.box("link_0", (xs - 0.012, y, oz0 + sb / 2), (0.024, 0.08, 0.02), handle)
        travel = rng.uniform(0.75, 0.95) * (oz1 - oz0 - sh)
        b.joint(
            "prismatic",
            "body",
            "link_0",
            anchor=(xs, 0, oz0 + sh / 2),
            axis=(0, 0, 1),
            lower=0.0,
            upper=travel,
            damping=damping,
        )
        if upper_moves:
            b.joint(
                "prismatic",
                "body",
                "link_1",
                anchor=(xb, 0, oz1 - sh / 2),
                axis=(0, 0, -1),
                lower=0.0,
                upper=rng.uniform(0.75, 0.95) * (oz1 - oz0 - sh),
                damping=damping,
            )
    return b


# ---------------------------------------------------------------------------------------------
# Door
# ---------------------------------------------------------------------------------------------


def _leaf(b: ObjectBuilder, link: str, lo, hi, mat, trim, glass, rng, style: str) -> None:
    """A door leaf: slab plus raised panels (both faces) or a glass lite."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b.box(link, (lo + hi) / 2, hi - lo, mat)
    wl, hl = hi[1] - lo[1], hi[2] - lo[2]
    m = 0.1 * wl + 0.03
    if style == "flush":
        return
    if style == "glass":
        b.box(
            link,
            ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] + 0.62 * hl),
            (hi[0] - lo[0] + 0.004, wl - 2 * m, 0.55 * hl),
            glass,
        )
        return
    cols = 1 if wl < 0.7 or rng.random() < 0.4 else 2
    rows = int(rng.integers(2, 4))
    pw = (wl - (cols + 1) * m) / cols
    ph = (hl - (rows + 1) * m) / rows
    for i in range(cols):
        for j in range(rows):
            y = lo[1] + m + i * (pw + m) + pw / 2
            z = lo[2] + m + j * (ph + m) + ph / 2
            for x in (lo[0] - 0.004, hi[0] + 0.004):
                b.box(link, (x, y, z), (0.008, pw, ph), trim)


def door_object(seed: int) -> ObjectBuilder:
    """A door frame (jambs, head, casing) with one or two leaves hinged at the sides, opening towards -x;
    lever or knob handles, sometimes a lever that turns (revolute, on the leaf)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Door")
    leaf_mat = palette.wood(b, rng, "leaf") if rng.random() < 0.6 else palette.paint(b, rng, "leaf")
    frame_mat = (
        palette.wood(b, rng, "frame")
        if rng.random() < 0.5
        else palette.paint(b, rng, "frame", options=palette.PAINTS[:4])
    )
    trim = b.material(
        "trim",
        np.clip(np.asarray(leaf_mat.rgb) * rng.uniform(0.8, 1.15), 0, 1),
        leaf_mat.texture,
        leaf_mat.seed + 7,
    )
    glass = palette.glass(b, rng, "glass")
    metal = palette.metal(b, rng, "hardware")
    double = rng.random() < 0.3
    h = rng.uniform(1.9, 2.2)
    lw = rng.uniform(0.55, 0.7) if double else rng.uniform(0.8, 1.0)  # leaf width
    fb = rng.uniform(0.06, 0.1)  # jamb width (y / z)
    fd = rng.uniform(0.12, 0.2)  # jamb depth (x)
    lt = rng.uniform(0.04, 0.06)  # leaf thickness
    ow = lw * (2 if double else 1) + 2 * GAP * (2 if double else 1)  # opening width
    z0 = -(h + fb) / 2
    oy0, oy1, oz0, oz1 = -ow / 2, ow / 2, z0, z0 + h
    b.link("body", "door_frame")
    for s in (-1, 1):  # jambs
        b.box("body", (0, s * (ow / 2 + fb / 2), z0 + (h + fb) / 2), (fd, fb, h + fb), frame_mat)
    b.box("body", (0, 0, oz1 + fb / 2), (fd, ow + 2 * fb, fb), frame_mat)  # head
    cw = rng.uniform(0.05, 0.09)  # casing (architrave) on both faces
    for x in (-fd / 2 - 0.01, fd / 2 + 0.01):
        for s in (-1, 1):
            b.box("body", (x, s * (ow / 2 + cw / 2), z0 + (h + cw) / 2), (0.02, cw, h + cw), frame_mat)
        b.box("body", (x, 0, oz1 + cw / 2), (0.02, ow + 2 * cw, cw), frame_mat)
    if rng.random() < 0.5:
        b.box("body", (0, 0, z0 + 0.005), (fd, ow, 0.01), metal)  # threshold
        oz0 = z0 + 0.01
    style = rng.choice(["panel", "flush", "glass"], p=[0.55, 0.25, 0.2])
    xl = -fd / 2 + rng.uniform(0.0, fd - lt)  # front face of the leaf
    knob = rng.random() < 0.3
    turning = rng.random() < 0.3  # a lever handle that turns on the leaf
    leaves = [(oy0 + GAP, oy0 + GAP + lw, "left")]
    if double:
        leaves.append((oy1 - GAP - lw, oy1 - GAP, "right"))
    elif rng.random() < 0.5:
        leaves = [(oy1 - GAP - lw, oy1 - GAP, "right")]
    n = 0
    for ya, yb, hinge in leaves:
        name = f"link_{n}"
        b.link(name, "rotation_door")
        lo = np.array([xl, ya, oz0 + GAP])
        hi = np.array([xl + lt, yb, oz1 - GAP])
        _leaf(b, name, lo, hi, leaf_mat, trim, glass, rng, style)
        y_hinge = ya if hinge == "left" else yb
        sgn = 1 if hinge == "left" else -1  # from the hinge towards the free edge
        hinge_barrels(
            b,
            "body",
            (xl - 0.01, y_hinge - sgn * GAP / 2, (oz0 + oz1) / 2),
            (0, 0, 1),
            h,
            0.012,
            metal,
            count=3,
        )
        y_free = (yb - 0.07) if hinge == "left" else (ya + 0.07)
        zh = oz0 + rng.uniform(0.45, 0.5) * h
        lever_dir = (0.0, -sgn, 0.0)  # levers point back towards the hinge
        revolute(
            b,
            "body",
            name,
            (xl, y_hinge, zh),
            (0, 0, 1),
            (lo + hi) / 2,
            FRONT,
            rng.uniform(1.4, 1.9),
            damping=float(rng.uniform(1.0, 3.0)),
        )
        n += 1
        if turning and not knob and (not double or hinge == "left"):
            hname = f"link_{n}"
            b.link(hname, "handle")
            lever_handle(b, hname, (xl, y_free, zh), 0.13, metal, outward=FRONT, along=lever_dir)
            lever_handle(b, hname, (xl + lt, y_free, zh), 0.13, metal, outward=BACK, along=lever_dir)
            revolute(
                b,
                name,
                hname,
                (xl, y_free, zh),
                (1, 0, 0),
                (xl, y_free - sgn * 0.1, zh),
                (0, 0, -1),
                rng.uniform(0.5, 0.8),
                damping=0.1,
            )
            n += 1
        elif knob:
            for x, out in ((xl, FRONT), (xl + lt, BACK)):
                o = np.asarray(out)
                b.cylinder(
                    name, np.array([x, y_free, zh]) + o * 0.006, 0.035, 0.012, metal, axis=out, segments=16
                )
                b.lathe(
                    name,
                    np.array([x, y_free, zh]),
                    [(0, 0), (0.015, 0), (0.012, 0.04), (0.03, 0.055), (0.03, 0.07), (0, 0.075)],
                    metal,
                    16,
                    rot=np.array([[0, 0, o[0]], [0, 1, 0], [-o[0], 0, 0]]),
                )
        else:
            lever_handle(b, name, (xl, y_free, zh), 0.13, metal, outward=FRONT, along=lever_dir)
            lever_handle(b, name, (xl + lt, y_free, zh), 0.13, metal, outward=BACK, along=lever_dir)
        b.box(name, (xl - 0.002, y_free, zh - 0.08), (0.004, 0.03, 0.05), metal)  # keyhole plate
    return b
