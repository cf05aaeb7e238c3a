"""Containers with lids, flaps and handles: TrashCan, Kettle, KitchenPot, Box, Bucket, Toilet.

Round bodies are lathe (revolved-profile) meshes. World frame: Z up, front facing -x; the body
link is ``body`` and moving parts are ``link_<i>``, closed at q = 0 and opened by positive q.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder, rot_y, rot_z, rounded_rect
from mjx_iad.objects.parts import GAP, arc_points, carcass, push_button, revolute, vessel_profile

UP = np.array([0.0, 0.0, 1.0])
DOWN = -UP


def _plastic_or_metal(b: ObjectBuilder, rng, name: str):
    """A shell material for a whole body: metal or a plastic / paint that is not near-black."""
    if rng.random() < 0.5:
        return palette.metal(b, rng, name, options=palette.METALS[:3])
    options = [c for c in palette.PLASTICS + palette.PAINTS if sum(c) > 0.6]
    return b.material(name, palette.color(rng, options), "noise", int(rng.integers(1 << 30)))


def _ring(
    b: ObjectBuilder,
    link: str,
    center,
    r_in: float,
    r_out: float,
    h: float,
    mat,
    scale=(1.0, 1.0),
    segments: int = 32,
) -> None:
    """A flat annulus (washer) of height ``h`` standing on ``center``."""
    b.lathe(link, center, [(r_in, 0), (r_out, 0), (r_out, h), (r_in, h), (r_in, 0)], mat, segments, scale)


def _bead(b: ObjectBuilder, link: str, z: float, r: float, size: float, mat, segments: int = 32) -> None:
    """A rounded rim bead: a ring with a half-round outer edge, centred on radius ``r`` at height ``z``."""
    prof = [(r - size, z - size)]
    prof += [
        (r + size * math.cos(a), z + size * math.sin(a)) for a in np.linspace(-math.pi / 2, math.pi / 2, 5)
    ]
    prof += [(r - size, z + size), (r - size, z - size)]
    b.lathe(link, (0, 0, 0), prof, mat, segments)


# ---------------------------------------------------------------------------------------------
# TrashCan
# ---------------------------------------------------------------------------------------------


def trash_can(seed: int) -> ObjectBuilder:
    """A bin (round or square) with a lid hinged at the back, a pedal-operated lid, or a swing flap."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "TrashCan")
    shape = rng.choice(["round", "square"])
    style = rng.choice(["hinged", "pedal", "swing"], p=[0.4, 0.35, 0.25])
    shell = _plastic_or_metal(b, rng, "shell")
    lid_mat = _plastic_or_metal(b, rng, "lid") if rng.random() < 0.5 else shell
    inner = b.material(
        "inner",
        palette.color(rng, [(0.15, 0.15, 0.16), (0.35, 0.35, 0.38)]),
        "speckle",
        int(rng.integers(1 << 30)),
    )
    trim = palette.rubber(b, rng, "trim")
    h = rng.uniform(1.1, 1.6)
    wall = rng.uniform(0.012, 0.02)
    z0 = -h / 2
    zt = z0 + h  # rim top
    b.link("body", "trashcan_body")
    if shape == "round":
        rt = rng.uniform(0.38, 0.55)
        rb = rt * rng.uniform(0.82, 1.0)
        b.lathe("body", (0, 0, z0), vessel_profile([rb, rt], [0.0, h], wall), shell, 32)
        _ring(b, "body", (0, 0, z0 - 0.0), rb - 0.01, rb + 0.01, 0.04, trim)  # foot ring
        half_x = half_y = rt
        front_bottom = -rb
    else:
        half_x = rng.uniform(0.3, 0.45)
        half_y = half_x * rng.uniform(1.0, 1.4)
        carcass(b, "body", (-half_x, -half_y, z0), (half_x, half_y, zt), wall, shell, open_faces=("+z",))
        b.box("body", (0, 0, z0 + 0.02), (2 * half_x + 0.01, 2 * half_y + 0.01, 0.04), trim)  # base band
        front_bottom = -half_x
    b.box("body", (0, 0, z0 + wall + 0.002), (1.2 * half_x, 1.2 * half_y, 0.004), inner)  # floor liner
    lid_t = rng.uniform(0.03, 0.06)
    over = 0.015  # lid overhang
    zl = zt + GAP
    if style in ("hinged", "pedal"):
        b.link("link_0", "lid")
        if shape == "round":
            dome = rng.uniform(0.0, 0.12)
            r = rt + over
            prof = [(0, 0), (r, 0), (r, lid_t * 0.6)] + [
                (r * math.cos(a), lid_t * 0.6 + dome * math.sin(a)) for a in np.linspace(0.3, math.pi / 2, 5)
            ]
            prof[-1] = (0.0, lid_t * 0.6 + dome)
            b.lathe("link_0", (0, 0, zl), prof, lid_mat, 32)
            back_x = r
        else:
            outline = rounded_rect(2 * (half_x + over), 2 * (half_y + over), 0.04)
            b.prism("link_0", (0, 0, zl + lid_t / 2), outline, lid_t, lid_mat)
            back_x = half_x + over
        # Hinge: a bracket on the body, a knuckle on the lid.
        b.box("body", (back_x + 0.01, 0, zt - 0.05), (0.04, 0.3, 0.08), trim)
        b.cylinder("link_0", (back_x + 0.012, 0, zl + 0.012), 0.012, 0.2, trim, axis="y", segments=10)
        anchor = (back_x + 0.012, 0, zl + 0.012)
        if style == "hinged":  # a tab at the front to lift it by
            b.box("link_0", (-back_x - 0.02, 0, zl + lid_t * 0.3), (0.06, 0.18, lid_t * 0.6), trim)
        revolute(
            b,
            "body",
            "link_0",
            anchor,
            (0, 1, 0),
            (0, 0, zl),
            UP,
            rng.uniform(1.3, 1.9),
            damping=float(rng.uniform(0.5, 1.5)),
        )
        if style == "pedal":
            pl, pw = rng.uniform(0.12, 0.2), rng.uniform(0.2, 0.35)
            zp = z0 + rng.uniform(0.06, 0.1)
            pivot = np.array([front_bottom + 0.03, 0.0, zp])
            b.box("body", (front_bottom + 0.005, 0, zp), (0.05, pw * 0.6, 0.06), trim)  # pivot bracket
            b.link("link_1", "pedal")
            b.box("link_1", (front_bottom - 0.02 - pl / 2 - GAP, 0, zp), (pl, pw, 0.03), lid_mat)
            for s in (-1, 1):  # side arms back to the pivot
                b.box(
                    "link_1",
                    (front_bottom - 0.02 - GAP, s * (pw * 0.3 + 0.02), zp),
                    (0.04, 0.03, 0.03),
                    lid_mat,
                )
            travel = min(rng.uniform(0.25, 0.45), 0.9 * math.asin(min(1.0, (zp - z0 + 0.02) / (pl + 0.05))))
            revolute(
                b,
                "body",
                "link_1",
                pivot,
                (0, 1, 0),
                (front_bottom - pl, 0, zp),
                DOWN,
                travel,
                damping=float(rng.uniform(0.3, 1.0)),
            )
    else:  # swing: a fixed top cover with a flap turning about a horizontal axis through its middle
        ct = rng.uniform(0.04, 0.07)
        if shape == "round":
            rf = rt * rng.uniform(0.55, 0.7)
            _ring(b, "body", (0, 0, zl), rf + GAP, rt + over, ct, lid_mat)
            b.link("link_0", "lid")
            b.cylinder("link_0", (0, 0, zl + ct / 2), rf, ct * 0.6, lid_mat, segments=32)
            b.box("link_0", (-rf * 0.6, 0, zl + ct * 0.8 + 0.004), (0.04, rf * 0.6, 0.008), trim)
        else:
            fx, fy = half_x * rng.uniform(0.5, 0.65), half_y * rng.uniform(0.55, 0.7)
            x0, x1, y0, y1 = -half_x - over, half_x + over, -half_y - over, half_y + over
            for lo, hi in (
                ((x0, y0), (x1, -fy - GAP)),
                ((x0, fy + GAP), (x1, y1)),
                ((x0, -fy - GAP), (-fx - GAP, fy + GAP)),
                ((fx + GAP, -fy - GAP), (x1, fy + GAP)),
            ):
                b.box(
                    "body",
                    ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, zl + ct / 2),
                    (hi[0] - lo[0], hi[1] - lo[1], ct),
                    lid_mat,
                )
            b.link("link_0", "lid")
            b.box("link_0", (0, 0, zl + ct / 2), (2 * fx, 2 * fy, ct * 0.6), lid_mat)
            b.box("link_0", (-fx * 0.6, 0, zl + ct * 0.8 + 0.004), (0.04, fy, 0.008), trim)
        b.cylinder("body", (0, 0, zl - 0.01), 0.03, 0.02, trim)  # (hidden stop under the flap)
        revolute(
            b,
            "body",
            "link_0",
            (0, 0, zl + ct / 2),
            (0, 1, 0),
            (-0.1, 0, zl),
            DOWN,
            rng.uniform(0.8, 1.2),
            damping=float(rng.uniform(0.2, 0.8)),
        )
    return b


# ---------------------------------------------------------------------------------------------
# Kettle
# ---------------------------------------------------------------------------------------------


def _side_handle(
    b: ObjectBuilder,
    link: str,
    x_attach_top: float,
    x_attach_bot: float,
    z_top: float,
    z_bot: float,
    reach: float,
    radius: float,
    mat,
) -> None:
    """A D-shaped handle on the +x side: out from the body at z_top, down, and back in at z_bot."""
    xo = max(x_attach_top, x_attach_bot) + reach
    rc = min(reach * 0.6, (z_top - z_bot) * 0.3)
    pts = [(x_attach_top - 0.02, 0, z_top), (xo - rc, 0, z_top)]
    pts += [tuple(p) for p in arc_points((xo - rc, 0, z_top - rc), rc, math.pi / 2, 0, 5)[1:]]
    pts += [(xo, 0, z_bot + rc)]
    pts += [tuple(p) for p in arc_points((xo - rc, 0, z_bot + rc), rc, 0, -math.pi / 2, 5)[1:]]
    pts += [(x_attach_bot - 0.02, 0, z_bot)]
    b.tube(link, pts, radius, mat, segments=12)


def kettle(seed: int) -> ObjectBuilder:
    """An electric kettle (flip lid hinged at the handle, release button) or a stovetop kettle (lift-off lid)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Kettle")
    style = rng.choice(["electric", "stovetop"])
    body_mat = _plastic_or_metal(b, rng, "shell")
    trim = b.material(
        "trim",
        palette.color(rng, [(0.10, 0.10, 0.11), (0.25, 0.25, 0.27), (0.92, 0.92, 0.92)]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    inner = palette.metal(b, rng, "inner")
    if style == "electric":
        h = rng.uniform(1.0, 1.45)
        rb = rng.uniform(0.42, 0.58)
    else:
        rb = rng.uniform(0.5, 0.65)
        h = 2 * rb * rng.uniform(0.75, 1.0)
    z0 = -h / 2
    b.link("body", "kettle_body")
    base_h = 0.0
    if style == "electric":
        base_h = rng.uniform(0.05, 0.09)
        b.lathe("body", (0, 0, z0), [(0, 0), (rb * 1.08, 0), (rb * 1.05, base_h), (0, base_h)], trim, 32)
        rt = rb * rng.uniform(0.68, 0.9)
        radii = [rb, rb * 1.0, (rb + rt) / 2 * 1.02, rt]
    else:
        rt = rb * rng.uniform(0.4, 0.55)
        belly = rng.uniform(1.0, 1.1)
        radii = [rb * 0.95, rb * belly, rb * belly * 0.97, (rb + rt) / 2 * 1.05, rt * 1.05, rt]
    hb = h - base_h - rng.uniform(0.04, 0.1)  # body height (the lid knob sits above)
    if style == "stovetop":
        hb = h * rng.uniform(0.72, 0.8)
    zb = z0 + base_h + GAP * (style == "electric")
    heights = list(np.linspace(0, hb, len(radii)))
    if style == "stovetop":
        heights = [0.0, 0.25 * hb, 0.5 * hb, 0.78 * hb, 0.94 * hb, hb]
    b.lathe("body", (0, 0, zb), vessel_profile(radii, heights, 0.02), body_mat, 32)
    b.lathe(
        "body", (0, 0, zb + 0.03), [(0, 0), (radii[0] - 0.025, 0), (radii[0] - 0.025, 0.01), (0, 0.01)], inner
    )
    zt = zb + hb
    arch_clear = math.inf  # free height above the rim (under an arched handle)
    hr = rng.uniform(0.035, 0.055)
    x_top = float(np.interp(0.9 * hb, heights, radii))
    x_bot = float(np.interp(0.2 * hb, heights, radii))
    if style == "stovetop":
        # Spout: a tapering tube from low on the front, rising to about the rim.
        z_s0 = zb + 0.3 * hb
        r_s0 = float(np.interp(0.3 * hb, heights, radii))
        reach = rng.uniform(0.25, 0.4)
        rise = zt - z_s0 + rng.uniform(0.0, 0.1)
        pts = [
            (-r_s0 + 0.06, 0, z_s0),
            (-r_s0 - 0.25 * reach, 0, z_s0 + 0.3 * rise),
            (-r_s0 - 0.6 * reach, 0, z_s0 + 0.7 * rise),
            (-r_s0 - reach, 0, z_s0 + rise),
        ]
        b.tube(
            "body", pts, rng.uniform(0.07, 0.09), body_mat, segments=14, end_radius=rng.uniform(0.03, 0.045)
        )
        if rng.random() < 0.6:  # arched handle over the lid, front to back, on two posts
            half = rt + 0.08
            r_mid = radii[3]
            f = float(np.clip((r_mid - half) / (r_mid - radii[4]), 0.0, 1.0))
            z_feet = zb + heights[3] + f * (heights[4] - heights[3])
            arch_h = rng.uniform(0.35, 0.5)
            pts = (
                [(-half, 0, z_feet - 0.02)]
                + [
                    tuple(p)
                    for p in arc_points(
                        (0, 0, z_feet + 0.1), half, math.pi, 0, 13, u=(1, 0, 0), v=(0, 0, arch_h / half)
                    )
                ]
                + [(half, 0, z_feet - 0.02)]
            )
            b.tube("body", pts, hr, trim, segments=12)
            arch_clear = z_feet + 0.1 + arch_h - hr - zt
        else:
            _side_handle(
                b, "body", x_top, x_bot, zb + 0.9 * hb, zb + 0.2 * hb, rng.uniform(0.22, 0.32), hr, trim
            )
    else:
        b.box("body", (-rt - 0.03, 0, zt - 0.04), (0.1, 0.16, 0.05), body_mat, rot=rot_y(0.35))  # pouring lip
        if rng.random() < 0.6:  # water level window on the side
            win = palette.glass(b, rng, "window")
            zc = zb + 0.5 * hb
            rc = float(np.interp(0.5 * hb, heights, radii))
            b.box(
                "body", (0, rc + 0.002, zc), (0.12, 0.01, 0.6 * hb), win
            )  # (+y here: the front after turning)
        _side_handle(b, "body", x_top, x_bot, zb + 0.9 * hb, zb + 0.2 * hb, rng.uniform(0.22, 0.32), hr, trim)
    # Lid.
    b.link("link_0", "lid")
    zl = zt + GAP
    r_lid = rt + 0.01
    lid_t = rng.uniform(0.03, 0.05)
    dome = rng.uniform(0.02, 0.08)
    prof = [(0, 0), (r_lid, 0), (r_lid, lid_t * 0.5)]
    prof += [(r_lid * math.cos(a), lid_t * 0.5 + dome * math.sin(a)) for a in np.linspace(0.4, 1.2, 3)]
    prof += [(0, lid_t * 0.5 + dome)]
    b.lathe("link_0", (0, 0, zl), prof, body_mat if rng.random() < 0.5 else trim, 32)
    b.lathe(
        "link_0", (0, 0, zl - 0.03), [(0, 0), (rt - 0.02 - GAP, 0), (rt - 0.02 - GAP, 0.03), (0, 0.03)], inner
    )
    if style == "electric":
        b.box("link_0", (x_top + 0.02, 0, zl + 0.015), (0.08, 0.12, 0.03), trim)  # hinge tongue
        anchor = (x_top + 0.05, 0, zl + 0.03)
        revolute(
            b,
            "body",
            "link_0",
            anchor,
            (0, 1, 0),
            (0, 0, zl),
            UP,
            rng.uniform(1.0, 1.4),
            damping=float(rng.uniform(0.2, 0.6)),
        )
        if rng.random() < 0.6:  # lid release button on top of the handle
            push_button(
                b,
                "body",
                "link_1",
                (x_top + 0.2, 0, zb + 0.9 * hb + hr),
                (0.08, 0.06, 0.025),
                trim,
                travel=rng.uniform(0.01, 0.015),
                outward=UP,
                damping=0.2,
            )
    else:
        b.lathe(
            "link_0",
            (0, 0, zl + lid_t * 0.5 + dome - 0.005),
            [(0, 0), (0.05, 0), (0.04, 0.05), (0.07, 0.07), (0.06, 0.09), (0, 0.09)],
            trim,
            16,
        )  # knob
        lid_top = lid_t * 0.5 + dome + 0.085
        travel = min(rng.uniform(0.1, 0.2), arch_clear - lid_top - 0.03)
        b.joint(
            "prismatic",
            "body",
            "link_0",
            anchor=(0, 0, zl),
            axis=UP,
            lower=0.0,
            upper=travel,
            damping=float(rng.uniform(0.2, 0.6)),
        )
    b.transform(rot_z(math.pi / 2))  # spout to -y, handle to +y: the usual camera sees the profile
    return b


# ---------------------------------------------------------------------------------------------
# KitchenPot
# ---------------------------------------------------------------------------------------------


def kitchen_pot(seed: int) -> ObjectBuilder:
    """A pot (two side handles, or one long saucepan handle) with a lid that lifts off (prismatic, as in PartNet)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "KitchenPot")
    pot = _plastic_or_metal(b, rng, "pot") if rng.random() < 0.4 else palette.metal(b, rng, "pot")
    inner = b.material(
        "inner",
        palette.color(rng, [(0.15, 0.15, 0.16), (0.7, 0.7, 0.72), (0.9, 0.9, 0.9)]),
        "speckle",
        int(rng.integers(1 << 30)),
    )
    grip = b.material(
        "grip",
        palette.color(rng, [(0.08, 0.08, 0.09), (0.30, 0.20, 0.15), (0.6, 0.6, 0.62)]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    lid_mat = palette.glass(b, rng, "lid") if rng.random() < 0.4 else pot
    r = rng.uniform(0.55, 0.75)
    h = r * rng.uniform(0.6, 1.1)
    wall = 0.02
    z0 = -0.5 * h
    b.link("body", "pot_body")
    bottom_round = rng.uniform(0.03, 0.1)
    radii = [r - bottom_round, r - bottom_round * 0.3, r, r, r + 0.015]
    heights = [0.0, bottom_round * 0.5, bottom_round, h - 0.01, h]
    b.lathe("body", (0, 0, z0), vessel_profile(radii, heights, wall), pot, 36)
    b.lathe(
        "body", (0, 0, z0 + wall), [(0, 0), (r - wall - 0.01, 0), (r - wall - 0.01, 0.002), (0, 0.002)], inner
    )
    zt = z0 + h
    style = rng.choice(["two", "long"], p=[0.65, 0.35])
    hz = zt - rng.uniform(0.08, 0.2)
    if style == "two":
        hr = rng.uniform(0.025, 0.04)
        reach = rng.uniform(0.12, 0.22)
        span = rng.uniform(0.18, 0.3)
        for s in (-1, 1):
            pts = [
                (-span / 2, s * (r - 0.01), hz),
                (-span / 2, s * (r + reach * 0.8), hz),
                (-span / 4, s * (r + reach), hz),
                (span / 4, s * (r + reach), hz),
                (span / 2, s * (r + reach * 0.8), hz),
                (span / 2, s * (r - 0.01), hz),
            ]
            b.tube("body", pts, hr, grip, segments=10)
    else:
        length = rng.uniform(0.5, 0.7)
        pts = [(0, r - 0.01, hz), (0, r + 0.1, hz + 0.02), (0, r + length, hz + 0.1)]
        b.tube("body", pts, rng.uniform(0.035, 0.05), grip, segments=12)
        b.box("body", (0, r + 0.02, hz), (0.12, 0.06, 0.08), pot)  # rivet plate
    # Lid: a shallow dome resting on the rim, a lip inside, a knob or loop on top.
    b.link("link_0", "lid")
    zl = zt + GAP
    rl = r + 0.02
    dome = rng.uniform(0.04, 0.15)
    prof = (
        [(0, 0), (rl, 0), (rl, 0.012)]
        + [(rl * math.cos(a), 0.012 + dome * math.sin(a)) for a in np.linspace(0.25, math.pi / 2 - 0.15, 5)]
        + [(0, 0.012 + dome)]
    )
    b.lathe("link_0", (0, 0, zl), prof, lid_mat, 36)
    _ring(b, "link_0", (0, 0, zl - 0.025), r - wall - GAP - 0.012, r - wall - GAP, 0.026, pot)  # lip
    _ring(b, "link_0", (0, 0, zl + 0.004), rl - 0.015, rl + 0.004, 0.012, pot)  # rim band
    ztop = zl + 0.012 + dome
    if rng.random() < 0.6:
        b.lathe(
            "link_0",
            (0, 0, ztop - 0.01),
            [(0, 0), (0.05, 0), (0.04, 0.05), (0.09, 0.07), (0.085, 0.1), (0, 0.11)],
            grip,
            20,
        )
    else:
        pts = arc_points(
            (0, 0, ztop - 0.01), rng.uniform(0.08, 0.12), 0, math.pi, 9, u=(0, 1, 0), v=(0, 0, 1)
        )
        b.tube("link_0", pts, 0.02, grip, segments=8)
    b.joint(
        "prismatic",
        "body",
        "link_0",
        anchor=(0, 0, zl),
        axis=UP,
        lower=0.0,
        upper=rng.uniform(0.1, 0.3),
        damping=float(rng.uniform(0.2, 0.8)),
    )
    return b


# ---------------------------------------------------------------------------------------------
# Box
# ---------------------------------------------------------------------------------------------


def box(seed: int) -> ObjectBuilder:
    """A cardboard box with 4 (or 2) top flaps, or a wooden / plastic box with a hinged lid."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Box")
    style = rng.choice(["flaps4", "flaps2", "lid"], p=[0.5, 0.2, 0.3])
    w = rng.uniform(1.1, 1.6)  # y
    d = w * rng.uniform(0.6, 0.85)  # x
    h = rng.uniform(0.55, 1.0)
    z0 = -h / 2
    zt = z0 + h
    b.link("body", "box_body")
    damping = float(rng.uniform(0.1, 0.5))
    if style == "lid":
        mat = palette.wood(b, rng, "wood") if rng.random() < 0.6 else palette.paint(b, rng, "shell")
        trim = palette.metal(b, rng, "trim")
        t = rng.uniform(0.025, 0.05)
        carcass(b, "body", (-d / 2, -w / 2, z0), (d / 2, w / 2, zt), t, mat, open_faces=("+z",))
        inner = palette.fabric(b, rng, "lining")
        b.box("body", (0, 0, z0 + t + 0.003), (d - 2 * t, w - 2 * t, 0.006), inner)
        lt = rng.uniform(0.05, 0.12)
        b.link("link_0", "lid")
        zl = zt + GAP
        b.box("link_0", (0, 0, zl + lt / 2), (d + 0.01, w + 0.01, lt), mat)
        b.box("link_0", (0, 0, zl - 0.004), (d - 2 * t - 2 * GAP, w - 2 * t - 2 * GAP, 0.008), inner)
        b.box("link_0", (-d / 2 - 0.01, 0, zl + lt * 0.2), (0.02, 0.12, 0.08), trim)  # clasp
        b.box("body", (-d / 2 - 0.006, 0, zt - 0.04), (0.012, 0.08, 0.06), trim)
        for s in (-1, 1):
            b.box("body", (d / 2 + 0.004, s * w * 0.3, zt - 0.03), (0.008, 0.1, 0.06), trim)  # hinge leaves
        revolute(
            b,
            "body",
            "link_0",
            (d / 2 + 0.005, 0, zl),
            (0, 1, 0),
            (0, 0, zl),
            UP,
            rng.uniform(1.4, 2.0),
            damping=damping,
        )
        return b
    mat = palette.cardboard(b, rng, "cardboard")
    inner = b.material("inner", np.clip(np.asarray(mat.rgb) * 0.8, 0, 1), "cardboard", mat.seed + 1)
    t = rng.uniform(0.01, 0.018)
    four = style == "flaps4"
    hx = zt + t if four else zt  # front/back walls are taller by a flap thickness under the major flaps
    for s in (-1, 1):
        b.box("body", (s * (d / 2 - t / 2), 0, (z0 + hx) / 2), (t, w, hx - z0), mat)  # front / back
        b.box("body", (0, s * (w / 2 - t / 2), (z0 + zt) / 2), (d - 2 * t, t, h), mat)  # sides
    b.box("body", (0, 0, z0 + t / 2), (d - 2 * t, w - 2 * t, t), inner)
    tape = b.material(
        "tape",
        palette.color(rng, [(0.80, 0.65, 0.40), (0.85, 0.85, 0.80), (0.60, 0.45, 0.30)]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    b.box(
        "body",
        (-d / 2 - 0.001, rng.uniform(-0.2, 0.2) * w, z0 + rng.uniform(0.3, 0.6) * h),
        (0.002, rng.uniform(0.2, 0.35) * w, rng.uniform(0.1, 0.2) * h),
        tape,
    )  # a label
    n = 0
    if four:  # minor flaps on the sides (y), under the major ones
        depth = d / 2 * rng.uniform(0.8, 1.0)
        for s in (-1, 1):
            name = f"link_{n}"
            b.link(name, "rotation_lid")
            y_out = s * w / 2
            b.box(name, (0, y_out - s * depth / 2, zt + t / 2), (d - 2 * t - 2 * GAP, depth, t), mat)
            revolute(
                b,
                "body",
                name,
                (0, y_out, zt),
                (1, 0, 0),
                (0, y_out - s * depth / 2, zt),
                UP,
                rng.uniform(3.0, 4.2),
                damping=damping,
            )
            n += 1
    zm = hx + GAP
    for s in (-1, 1):  # major flaps on the front / back (x), meeting in the middle
        name = f"link_{n}"
        b.link(name, "rotation_lid")
        x_out = s * d / 2
        depth = d / 2 - GAP
        b.box(name, (x_out - s * depth / 2, 0, zm + t / 2), (depth, w, t), mat)
        revolute(
            b,
            "body",
            name,
            (x_out, 0, zm),
            (0, 1, 0),
            (x_out - s * depth / 2, 0, zm),
            UP,
            rng.uniform(3.0, 4.2),
            damping=damping,
        )
        n += 1
    return b


# ---------------------------------------------------------------------------------------------
# Bucket
# ---------------------------------------------------------------------------------------------


def bucket(seed: int) -> ObjectBuilder:
    """A tapered bucket with a rim bead, two ears and a swinging wire handle (lowered to the front at q = 0)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Bucket")
    shell = _plastic_or_metal(b, rng, "shell")
    wire = palette.metal(b, rng, "wire")
    grip = b.material(
        "grip", palette.color(rng, palette.PLASTICS + [(0.3, 0.2, 0.12)]), "noise", int(rng.integers(1 << 30))
    )
    rt = rng.uniform(0.55, 0.72)
    rb = rt * rng.uniform(0.7, 0.88)
    h = rng.uniform(0.85, 1.3)
    z0 = -h / 2
    zt = z0 + h
    b.link("body", "bucket_body")
    wall = rng.uniform(0.015, 0.025)
    b.lathe("body", (0, 0, z0), vessel_profile([rb, rb + 0.01, rt], [0.0, 0.02, h], wall), shell, 36)
    bead = rng.uniform(0.015, 0.025)
    _bead(b, "body", zt - bead, rt, bead, shell)
    for _ in range(int(rng.integers(0, 3))):  # stiffening ribs
        f = rng.uniform(0.3, 0.8)
        _bead(b, "body", z0 + f * h, rb + f * (rt - rb), 0.008, shell)
    # Ears just under the rim, handle pivots on their outer faces.
    drop = rng.uniform(0.06, 0.14)
    ze = zt - drop
    re = rb + (rt - rb) * (ze - z0) / h
    ear_out = rt + bead + 0.035
    for s in (-1, 1):
        b.box("body", (0, s * (re + ear_out) / 2, ze), (0.08, ear_out - re + 0.01, 0.1), shell)
    hr = rng.uniform(0.01, 0.016)
    a = ear_out + GAP + hr  # handle half width (pivot y)
    c = a * rng.uniform(1.0, 1.25)  # handle height above the pivots
    # Upright handle: short stubs into the ears, then a semi-ellipse.
    phis = np.linspace(0, math.pi, 21)
    upright = [np.array([0, a * math.cos(p), ze + c * math.sin(p)]) for p in phis]
    pts = [np.array([0, a - hr - 0.002, ze])] + upright + [np.array([0, -a + hr + 0.002, ze])]
    lower = math.pi / 2 + rng.uniform(0.0, 0.3)  # rest: lowered towards the front by this angle
    pivot = np.array([0, 0, ze])
    r = rot_y(-lower)  # rot_y(-t) turns +z towards -x
    pts = [pivot + r @ (p - pivot) for p in pts]
    b.link("link_0", "handle")
    b.tube("link_0", pts, hr, wire, segments=8)
    if rng.random() < 0.7:  # plastic grip sleeve at the top of the handle
        top = pivot + r @ np.array([0, 0, c])
        b.cylinder("link_0", top, hr * 2.6, a * 0.5, grip, axis="y", segments=12)
    apex = pivot + r @ np.array([0, 0, c])
    revolute(
        b,
        "body",
        "link_0",
        pivot,
        (0, 1, 0),
        apex,
        UP,
        lower + rng.uniform(0.8, 1.0) * lower,
        damping=float(rng.uniform(0.05, 0.3)),
    )
    return b


# ---------------------------------------------------------------------------------------------
# Toilet
# ---------------------------------------------------------------------------------------------


def toilet(seed: int) -> ObjectBuilder:
    """Bowl on a pedestal, tank at the back, seat and lid hinged at the back, flush button or lever."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Toilet")
    ceramic = palette.ceramic(b, rng, "ceramic")
    seat_mat = (
        ceramic
        if rng.random() < 0.4
        else b.material(
            "seat",
            palette.color(rng, palette.CERAMICS + [(0.15, 0.15, 0.16), (0.62, 0.45, 0.28)]),
            rng.choice(["noise", "wood"]),
            int(rng.integers(1 << 30)),
        )
    )
    water = palette.glass(b, rng, "water")
    chrome = palette.metal(b, rng, "chrome")
    s = rng.uniform(1.6, 1.9)  # metres per real metre: PartNet's normalised size
    h_rim = 0.40 * s * rng.uniform(0.95, 1.05)
    ax, ay = 0.27 * s * rng.uniform(0.9, 1.05), 0.19 * s * rng.uniform(0.9, 1.05)  # rim ellipse semi-axes
    tank_w, tank_d = ay * 2 * rng.uniform(1.0, 1.2), 0.18 * s * rng.uniform(0.9, 1.2)
    tank_h = 0.38 * s * rng.uniform(0.85, 1.1)
    ts, tl = rng.uniform(0.03, 0.045), rng.uniform(0.03, 0.045)
    total_h = h_rim + tank_h
    z0 = -total_h / 2
    xb = -0.15 * s  # bowl centre (x)
    b.link("body", "toilet_body")
    zr = z0 + h_rim
    if rng.random() < 0.65:  # pedestal: a narrow foot under the bowl
        pw = rng.uniform(0.45, 0.6)
        outside = [
            (pw + 0.12, 0),
            (pw + 0.1, 0.04 * s),
            (pw, 0.12 * s),
            (pw + 0.05, 0.55 * h_rim),
            (0.85, 0.85 * h_rim),
        ]
    else:  # skirted: the bowl's sides run down to the floor
        pw = rng.uniform(0.8, 0.9)
        outside = [(pw, 0), (pw + 0.02, 0.5 * h_rim), (0.95, 0.85 * h_rim)]
    prof = (
        [(0, 0)]
        + outside
        + [(1.0, h_rim), (0.8, h_rim), (0.6, 0.7 * h_rim), (0.35, 0.5 * h_rim), (0, 0.5 * h_rim)]
    )
    b.lathe("body", (xb, 0, z0), prof, ceramic, 32, scale=(ax, ay))
    b.lathe(
        "body",
        (xb + 0.05 * ax, 0, z0 + 0.58 * h_rim),
        [(0, 0), (0.45, 0), (0.45, 0.004), (0, 0.004)],
        water,
        24,
        scale=(ax, ay),
    )
    # Deck from the back of the bowl to the tank, which carries the hinges.
    sx, sy = ax * 1.02, ay * 1.04  # seat / lid ellipse
    x_h = xb + sx + rng.uniform(0.02, 0.05)  # seat hinge line, just behind the seat ring
    x_t0 = x_h + ts + GAP + tl + rng.uniform(0.05, 0.09)
    b.box(
        "body",
        ((xb + ax * 0.5 + x_t0 + 0.01) / 2, 0, z0 + 0.5 * h_rim + 0.25 * h_rim),
        (x_t0 + 0.01 - xb - ax * 0.5, ay * 1.1, 0.5 * h_rim),
        ceramic,
    )
    b.box(
        "body", ((xb + ax * 0.75 + x_t0) / 2, 0, zr - 0.03), (x_t0 - xb - ax * 0.75, ay * 0.9, 0.06), ceramic
    )
    tank_z0 = zr - 0.12 * s
    corner = rng.uniform(0.0, 0.5) * tank_d
    b.prism(
        "body",
        (x_t0 + tank_d / 2, 0, (tank_z0 + z0 + total_h - 0.03) / 2),
        rounded_rect(tank_d, tank_w, corner),
        z0 + total_h - 0.03 - tank_z0,
        ceramic,
    )
    b.prism(
        "body",
        (x_t0 + tank_d / 2, 0, z0 + total_h - 0.015),
        rounded_rect(tank_d + 0.03, tank_w + 0.03, corner),
        0.03,
        ceramic,
    )
    for yy in (-(0.3 * sy + 0.05), 0.3 * sy + 0.05):  # hinge posts beside the seat and lid tabs
        b.cylinder("body", (x_h + ts / 2, yy, zr + 0.01), 0.02, 0.08, chrome, axis="y", segments=12)
    # Seat (elliptical ring) and lid (elliptical plate), hinged behind the bowl.
    zs = zr + GAP
    b.link("link_0", "seat")
    _ring(b, "link_0", (xb, 0, zs), 0.62, 1.0, ts, seat_mat, scale=(sx, sy))
    b.box(
        "link_0",
        ((xb + sx * 0.9 + x_h) / 2, 0, zs + ts / 2),
        (x_h - xb - sx * 0.9 + 0.01, sy * 0.5, ts),
        seat_mat,
    )
    zlid = zs + ts + GAP
    b.link("link_1", "lid")
    b.lathe(
        "link_1",
        (xb, 0, zlid),
        [(0, 0), (1.0, 0), (1.0, tl * 0.7), (0.9, tl), (0, tl)],
        seat_mat,
        32,
        scale=(sx, sy),
    )
    x_hl = x_h + ts + GAP
    b.box(
        "link_1",
        ((xb + sx * 0.9 + x_hl) / 2, 0, zlid + tl / 2),
        (x_hl - xb - sx * 0.9, sy * 0.6, tl),
        seat_mat,
    )
    room = x_t0 - (x_hl + tl)
    lid_up = math.pi / 2 + 0.8 * math.asin(min(1.0, room / (2 * sx)))
    revolute(
        b,
        "body",
        "link_0",
        (x_h, 0, zs),
        (0, 1, 0),
        (xb, 0, zs),
        UP,
        lid_up - 0.03,
        damping=float(rng.uniform(0.3, 1.0)),
    )
    revolute(
        b,
        "body",
        "link_1",
        (x_hl, 0, zlid),
        (0, 1, 0),
        (xb, 0, zlid),
        UP,
        lid_up,
        damping=float(rng.uniform(0.3, 1.0)),
    )
    ztank = z0 + total_h
    if rng.random() < 0.6:  # push button on the tank lid
        push_button(
            b,
            "body",
            "link_2",
            (x_t0 + tank_d / 2, 0, ztank),
            (0.09, 0.16, 0.03),
            chrome,
            travel=rng.uniform(0.01, 0.02),
            outward=UP,
            damping=0.2,
            round=rng.random() < 0.5,
        )
    else:  # lever on the tank front, turning down
        b.link("link_2", "lever")
        yl = tank_w / 2 - 0.1
        b.cylinder("link_2", (x_t0 - 0.012, yl, ztank - 0.1), 0.035, 0.02, chrome, axis="x", segments=12)
        b.box("link_2", (x_t0 - 0.03, yl - 0.08, ztank - 0.1), (0.02, 0.16, 0.025), chrome)
        revolute(
            b,
            "body",
            "link_2",
            (x_t0, yl, ztank - 0.1),
            (1, 0, 0),
            (x_t0, yl - 0.1, ztank - 0.1),
            DOWN,
            rng.uniform(0.4, 0.7),
            damping=0.2,
        )
    return b
