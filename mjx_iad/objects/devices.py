"""Small devices, at PartNet-Mobility's normalised scale (about 2 units across): Laptop, Phone, Switch, Stapler.

World frame as everywhere: Z up, the object's front facing -x. Bodies are named ``body``, moving
parts ``link_<i>``; at q = 0 everything is closed and positive joint values open / press.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder, rot_x, rot_y, rounded_rect
from mjx_iad.objects.parts import GAP, push_button, revolute

UP = np.array([0.0, 0.0, 1.0])


def _keys(
    b: ObjectBuilder,
    link: str,
    x0: float,
    x1: float,
    y0: float,
    y1: float,
    z: float,
    rows: int,
    cols: int,
    height: float,
    mat,
    fill: float = 0.82,
) -> None:
    """A grid of key caps standing on the plane z (x rows from x0 to x1, y columns from y0 to y1)."""
    px, py = (x1 - x0) / rows, (y1 - y0) / cols
    for i in range(rows):
        for j in range(cols):
            b.box(
                link,
                (x0 + (i + 0.5) * px, y0 + (j + 0.5) * py, z + height / 2),
                (px * fill, py * fill, height),
                mat,
            )


# ---------------------------------------------------------------------------------------------
# Laptop
# ---------------------------------------------------------------------------------------------


def laptop(seed: int) -> ObjectBuilder:
    """Base (keyboard, touchpad) + screen lid hinged at the back edge, closed at q = 0."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Laptop")
    if rng.random() < 0.6:
        shell = palette.metal(b, rng, "shell")
    else:
        shell = b.material(
            "shell",
            palette.color(
                rng, [(0.12, 0.12, 0.13), (0.25, 0.25, 0.28), (0.85, 0.85, 0.86), (0.20, 0.25, 0.40)]
            ),
            "noise",
            int(rng.integers(1 << 30)),
        )
    keys = b.material(
        "keys",
        palette.color(rng, [(0.08, 0.08, 0.09), (0.20, 0.20, 0.22), (0.85, 0.85, 0.85)]),
        "speckle",
        int(rng.integers(1 << 30)),
        tile=0.2,
    )
    screen = palette.glass(b, rng, "screen")
    pad = palette.paint(b, rng, "touchpad", options=[(0.30, 0.30, 0.32), (0.70, 0.70, 0.72)])
    w = rng.uniform(1.3, 1.7)  # y
    d = w * rng.uniform(0.62, 0.72)  # x
    tb, ts = rng.uniform(0.035, 0.06), rng.uniform(0.018, 0.032)
    corner = rng.uniform(0.01, 0.05)
    key_h = 0.005
    z0 = -(tb + ts + key_h + GAP) / 2
    ztop = z0 + tb
    b.link("body", "laptop_base")
    outline = rounded_rect(d, w, corner)
    b.prism("body", (0, 0, z0 + tb / 2), outline, tb, shell)
    # Keyboard well near the hinge, keys on it, touchpad in the palm rest.
    kx1 = d / 2 - rng.uniform(0.05, 0.09) * d
    kx0 = kx1 - rng.uniform(0.38, 0.45) * d
    ky = rng.uniform(0.40, 0.45) * w
    b.box("body", ((kx0 + kx1) / 2, 0, ztop + 0.0005), (kx1 - kx0 + 0.02, 2 * ky + 0.02, 0.001), keys)
    _keys(
        b,
        "body",
        kx0,
        kx1,
        -ky,
        ky,
        ztop + 0.001,
        int(rng.integers(5, 7)),
        int(rng.integers(12, 16)),
        key_h - 0.001,
        keys,
    )
    pw, pd = rng.uniform(0.25, 0.35) * w, rng.uniform(0.5, 0.7) * (kx0 + d / 2)
    b.box("body", ((kx0 - d / 2) / 2, 0, ztop + 0.001), (pd, pw, 0.002), pad)
    for s in (-1, 1):  # ports on the sides, feet underneath
        b.box("body", (rng.uniform(-0.2, 0.2) * d, s * w / 2, z0 + tb * 0.45), (0.05, 0.004, tb * 0.35), keys)
    # Screen lid, lying on the keys when closed.
    zl = ztop + key_h + GAP
    b.link("link_0", "screen")
    b.prism("link_0", (0, 0, zl + ts / 2), outline, ts, shell)
    bezel = rng.uniform(0.03, 0.06)
    b.box("link_0", (-bezel * 0.3, 0, zl - 0.0005), (d - 2 * bezel - 0.02, w - 2 * bezel, 0.002), screen)
    logo = palette.accent(b, rng, "logo")
    b.cylinder("link_0", (0.05 * d, 0, zl + ts + 0.0005), 0.06 * w, 0.002, logo, segments=16)
    b.cylinder(
        "link_0", (d / 2 - 0.01, 0, zl + 0.003), 0.008, 0.6 * w, shell, axis="y", segments=10
    )  # hinge barrel
    revolute(
        b,
        "body",
        "link_0",
        (d / 2, 0, zl),
        (0, 1, 0),
        (0, 0, zl),
        UP,
        rng.uniform(1.8, 2.2),
        damping=float(rng.uniform(0.5, 1.5)),
    )
    return b


# ---------------------------------------------------------------------------------------------
# Phone
# ---------------------------------------------------------------------------------------------


def _side_buttons(
    b: ObjectBuilder, rng, parent: str, n0: int, x_lo: float, x_hi: float, w: float, z: float, t: float, mat
) -> int:
    """Volume / power buttons on the +-y sides: small prismatic parts pressed into the body."""
    n = n0
    for side in (-1, 1):
        if rng.random() < 0.6:
            count = int(rng.integers(1, 3))
            for k in range(count):
                x = x_lo + (x_hi - x_lo) * (0.55 + 0.2 * k)
                push_button(
                    b,
                    parent,
                    f"link_{n}",
                    (x, side * w / 2, z),
                    (0.12, 0.02, t * 0.45),
                    mat,
                    travel=rng.uniform(0.008, 0.015),
                    outward=(0, side, 0),
                    damping=0.2,
                )
                n += 1
    return n


def phone(seed: int) -> ObjectBuilder:
    """A phone lying screen-up, top end towards +x: flip (revolute lid), slider (prismatic) or bar (buttons)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Phone")
    style = rng.choice(["flip", "slider", "bar", "keypad"], p=[0.3, 0.2, 0.3, 0.2])
    case = b.material(
        "case",
        palette.color(rng, palette.PLASTICS + palette.METALS),
        rng.choice(["noise", "metal"]),
        int(rng.integers(1 << 30)),
    )
    keys = b.material(
        "keys",
        palette.color(rng, [(0.15, 0.15, 0.16), (0.80, 0.80, 0.82), (0.55, 0.56, 0.60)]),
        "speckle",
        int(rng.integers(1 << 30)),
        tile=0.2,
    )
    screen = palette.glass(b, rng, "screen")
    trim = palette.rubber(b, rng, "trim")
    length = rng.uniform(1.5, 1.9)  # x
    w = length * rng.uniform(0.45, 0.55)
    corner = rng.uniform(0.05, 0.2) * w
    outline = rounded_rect(length, w, corner, 5)
    b.link("body", "phone_body")
    n = 0
    if style == "flip":
        t1, t2 = rng.uniform(0.12, 0.17), rng.uniform(0.09, 0.14)
        z0 = -(t1 + t2 + GAP) / 2
        zt = z0 + t1
        b.prism("body", (0, 0, z0 + t1 / 2), outline, t1, case)
        b.cylinder(
            "body", (length / 2 - t1 / 2, 0, z0 + t1 / 2), t1 / 2, w * 0.98, case, axis="y"
        )  # round hinge end
        _keys(
            b,
            "body",
            -length / 2 + 0.08 * length,
            -length / 2 + 0.55 * length,
            -0.3 * w,
            0.3 * w,
            zt,
            4,
            3,
            0.01,
            keys,
        )
        b.box("body", (0.2 * length, 0, zt + 0.005), (0.16 * length, 0.35 * w, 0.01), keys)  # navigation pad
        b.link("link_0", "screen")
        zl = zt + GAP
        b.prism("link_0", (0, 0, zl + t2 / 2), outline, t2, case)
        b.box(
            "link_0", (0.02 * length, 0, zl - 0.001), (0.62 * length, 0.78 * w, 0.003), screen
        )  # inner screen
        b.box(
            "link_0", (-0.1 * length, 0, zl + t2 + 0.001), (0.3 * length, 0.45 * w, 0.003), screen
        )  # outer screen
        b.cylinder(
            "link_0", (0.25 * length, 0.25 * w, zl + t2 + 0.003), 0.04, 0.006, trim, segments=12
        )  # camera
        revolute(
            b,
            "body",
            "link_0",
            (length / 2, 0, zl),
            (0, 1, 0),
            (0, 0, zl),
            UP,
            rng.uniform(2.5, 2.9),
            damping=float(rng.uniform(0.3, 1.0)),
        )
        n = 1
        n = _side_buttons(b, rng, "body", n, -length / 2, length / 2, w, z0 + t1 / 2, t1, trim)
    elif style == "slider":
        t1, t2 = rng.uniform(0.08, 0.12), rng.uniform(0.07, 0.1)
        z0 = -(t1 + t2 + GAP) / 2
        zt = z0 + t1
        b.prism("body", (0, 0, z0 + t1 / 2), outline, t1, case)
        kx1 = -length / 2 + rng.uniform(0.35, 0.45) * length
        b.box(
            "body",
            ((kx1 - length / 2) / 2 + 0.005, 0, zt + 0.0005),
            (kx1 + length / 2 - 0.05, 0.85 * w, 0.001),
            trim,
        )
        _keys(b, "body", -length / 2 + 0.04, kx1 - 0.03, -0.38 * w, 0.38 * w, zt + 0.001, 4, 4, 0.004, keys)
        b.link("link_0", "screen")
        zl = zt + 0.005 + GAP
        b.prism("link_0", (0, 0, zl + t2 / 2), outline, t2, case)
        b.box("link_0", (0.03 * length, 0, zl + t2 + 0.001), (0.75 * length, 0.86 * w, 0.003), screen)
        for s in (-1, 0, 1):
            b.box(
                "link_0",
                (-0.42 * length, s * 0.25 * w, zl + t2 + 0.003),
                (0.06 * length, 0.15 * w, 0.006),
                keys,
            )
        b.joint(
            "prismatic",
            "body",
            "link_0",
            anchor=(0, 0, zl),
            axis=(1, 0, 0),
            lower=0.0,
            upper=rng.uniform(0.35, 0.5) * length,
            damping=float(rng.uniform(0.3, 1.0)),
        )
        n = 1
        n = _side_buttons(b, rng, "body", n, -length / 2, length / 2, w, z0 + t1 / 2, t1, trim)
    else:
        t = rng.uniform(0.09, 0.14) if style == "bar" else rng.uniform(0.15, 0.22)
        z0 = -t / 2
        zt = z0 + t
        b.prism("body", (0, 0, 0), outline, t, case)
        if style == "bar":  # touch-screen phone: screen, home button, side buttons
            b.box("body", (0.02 * length, 0, zt + 0.001), (0.86 * length, 0.9 * w, 0.003), screen)
            b.cylinder(
                "body", (0.45 * length, 0.2 * w, zt + 0.003), 0.025, 0.004, trim, segments=12
            )  # camera
            if rng.random() < 0.6:
                push_button(
                    b,
                    "body",
                    "link_0",
                    (-0.45 * length, 0, zt),
                    (0.08, 0.12, 0.01),
                    keys,
                    travel=rng.uniform(0.006, 0.012),
                    outward=UP,
                    damping=0.2,
                    round=True,
                )
                n = 1
            n = _side_buttons(b, rng, "body", n, -length / 2, length / 2, w, 0.0, t, trim)
            if n == 0:
                push_button(
                    b,
                    "body",
                    "link_0",
                    (0.2 * length, w / 2, 0.0),
                    (0.15, 0.02, t * 0.45),
                    trim,
                    travel=rng.uniform(0.008, 0.015),
                    outward=(0, 1, 0),
                    damping=0.2,
                )
                n = 1
        else:  # keypad phone: screen at the top, every key a button
            b.box("body", (0.22 * length, 0, zt + 0.001), (0.4 * length, 0.75 * w, 0.003), screen)
            rows, cols = 4, 3
            x0, x1 = -0.45 * length, -0.05 * length
            px, py = (x1 - x0) / rows, 0.7 * w / cols
            for i in range(rows):
                for j in range(cols):
                    c = (x0 + (i + 0.5) * px, -0.35 * w + (j + 0.5) * py, zt)
                    push_button(
                        b,
                        "body",
                        f"link_{n}",
                        c,
                        (px * 0.75, py * 0.8, 0.012),
                        keys,
                        travel=rng.uniform(0.005, 0.01),
                        outward=UP,
                        damping=0.1,
                    )
                    n += 1
    return b


# ---------------------------------------------------------------------------------------------
# Switch
# ---------------------------------------------------------------------------------------------


def switch(seed: int) -> ObjectBuilder:
    """A wall plate (front face -x) with 1-3 rockers, toggles or push buttons."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Switch")
    style = rng.choice(["rocker", "toggle", "push"], p=[0.5, 0.3, 0.2])
    count = int(rng.integers(1, 4)) if style != "push" else int(rng.integers(1, 3))
    plate = b.material(
        "plate",
        palette.color(rng, palette.CERAMICS + [(0.15, 0.15, 0.16), (0.75, 0.68, 0.55)]),
        "speckle",
        int(rng.integers(1 << 30)),
        tile=0.4,
    )
    ctrl = b.material(
        "control",
        palette.color(rng, palette.CERAMICS + palette.PLASTICS[:2] + palette.METALS[:2]),
        "noise",
        int(rng.integers(1 << 30)),
        tile=0.3,
    )
    dark = palette.rubber(b, rng, "housing")
    mark = palette.accent(b, rng, "mark")
    h = rng.uniform(1.2, 1.6)  # z
    w = h * rng.uniform(0.62, 0.8) if count == 1 else h * rng.uniform(0.9, 1.25)  # y
    tp = rng.uniform(0.06, 0.12)  # plate thickness (x); the wall is x = 0
    xf = -tp  # plate front
    cell = (w * 0.8) / count
    ow = min(cell * rng.uniform(0.55, 0.75), 0.5)  # opening width (y)
    if style == "toggle":
        ow = min(ow, 0.2)
    elif style == "push":
        ow = min(ow, (cell - 0.12) / 1.42, 0.4)
    oh = {"rocker": h * rng.uniform(0.38, 0.5), "toggle": 0.2, "push": ow}[style]
    centers = [-(count - 1) * cell / 2 + k * cell for k in range(count)]
    b.link("body", "switch_frame")
    # Plate: bars around one opening per control; a dark housing behind each opening.
    ys = [-w / 2] + [c for y in centers for c in (y - ow / 2, y + ow / 2)] + [w / 2]
    for k in range(0, len(ys), 2):
        b.box("body", (xf + tp / 2, (ys[k] + ys[k + 1]) / 2, 0), (tp, ys[k + 1] - ys[k], h), plate)
    for y in centers:
        for s in (-1, 1):
            b.box("body", (xf + tp / 2, y, s * (h + oh) / 4), (tp, ow, (h - oh) / 2), plate)
    screw = palette.metal(b, rng, "screw")
    for s in (-1, 1):  # two screws above and below the controls
        b.cylinder(
            "body", (xf - 0.004, 0, s * (oh / 2 + (h - oh) / 4)), 0.035, 0.008, screw, axis="x", segments=12
        )
        b.box("body", (xf - 0.0085, 0, s * (oh / 2 + (h - oh) / 4)), (0.002, 0.05, 0.008), dark)
    for k, y in enumerate(centers):
        name = f"link_{k}"
        if style == "rocker":
            travel = rng.uniform(0.25, 0.35)
            t = travel / 2
            dr = rng.uniform(0.05, 0.08)
            protrude = rng.uniform(0.015, 0.03)
            hh = oh - 2 * (GAP + dr / 2 * math.sin(t) + 0.004)
            hw = ow - 2 * GAP
            a = np.array([xf - protrude + dr / 2, y, 0.0])  # axis through the rocker's centre
            r = rot_y(-t)  # tilted at rest: top out; positive angles push the top in
            b.link(name, "toggle_button")
            b.box(name, a, (dr, hw, hh), ctrl, rot=r)
            b.box(
                name,
                a + r @ np.array([-dr / 2 - 0.001, 0, hh * 0.3]),
                (0.004, hw * 0.4, hh * 0.1),
                mark,
                rot=r,
            )
            back = a[0] + dr / 2 * math.cos(t) + hh / 2 * math.sin(t) + GAP
            b.box("body", (back + 0.015, y, 0), (0.03, ow, oh), dark)  # housing behind the opening
            revolute(
                b, "body", name, a, (0, 1, 0), a + np.array([0, 0, hh / 2]), (1, 0, 0), travel, damping=0.2
            )
        elif style == "toggle":
            beta = rng.uniform(0.15, 0.25)
            lever_len, lr = rng.uniform(0.18, 0.3), rng.uniform(0.025, 0.04)
            boss_h = 0.05
            hole = lr * 1.1 + boss_h / 2 * math.tan(beta) + GAP
            boss_r = max(hole + 0.05, 0.15)
            pivot = np.array([xf - boss_h / 2, y, 0.0])
            b.lathe(
                "body",
                pivot,
                [
                    (hole, -boss_h / 2),
                    (boss_r, -boss_h / 2),
                    (boss_r * 0.9, boss_h / 2),
                    (hole, boss_h / 2),
                    (hole, -boss_h / 2),
                ],
                ctrl,
                rot=rot_y(-math.pi / 2),
            )
            b.box("body", (xf / 2, y, 0), (-xf, ow, oh), dark)
            b.link(name, "toggle_button")
            r = rot_y(-(math.pi / 2 + beta))  # local z -> out and down
            b.lathe(
                name,
                pivot,
                [
                    (0, 0),
                    (lr, 0),
                    (lr * 0.7, lever_len),
                    (lr * 0.9, lever_len + 0.015),
                    (0, lever_len + 0.03),
                ],
                ctrl,
                rot=r,
                segments=16,
            )
            tip = pivot + r @ np.array([0, 0, lever_len])
            revolute(b, "body", name, pivot, (0, 1, 0), tip, (0, 0, 1), 2 * beta, damping=0.2)
        else:
            ring = ow / 2
            b.lathe(
                "body",
                (xf, y, 0),
                [(ring, 0), (ring * 1.42 + 0.03, 0), (ring * 1.42 + 0.02, 0.03), (ring, 0.03), (ring, 0)],
                ctrl,
                rot=rot_y(-math.pi / 2),
            )
            travel = rng.uniform(0.02, 0.035)
            x_in = xf + 0.01 + travel + GAP
            b.box("body", (x_in / 2, y, 0), (-x_in, ow, oh), dark)
            b.link(name, "button")
            bh = rng.uniform(0.05, 0.08)
            bc = np.array([xf, y, 0.0])
            b.cylinder(
                name, bc + np.array([-bh / 2 + 0.01, 0, 0]), ring - GAP, bh, ctrl, axis="x", segments=24
            )
            b.box(name, bc + np.array([-bh + 0.01 - 0.001, 0, 0]), (0.003, ring * 0.7, ring * 0.15), mark)
            b.joint(
                "prismatic", "body", name, anchor=bc, axis=(1, 0, 0), lower=0.0, upper=travel, damping=0.2
            )
    return b


# ---------------------------------------------------------------------------------------------
# Stapler
# ---------------------------------------------------------------------------------------------


def stapler(seed: int) -> ObjectBuilder:
    """A base with anvil and rear post + a top arm (magazine and cover) hinged at the back."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Stapler")
    cover = b.material(
        "cover",
        palette.color(rng, palette.PLASTICS + palette.METALS[:2]),
        rng.choice(["noise", "metal"]),
        int(rng.integers(1 << 30)),
    )
    base_mat = b.material(
        "base",
        palette.color(rng, [(0.25, 0.25, 0.27), (0.55, 0.56, 0.58), (0.35, 0.36, 0.42), (0.70, 0.70, 0.72)]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    steel = palette.metal(b, rng, "steel")
    length = rng.uniform(1.6, 2.1)  # x
    w = length * rng.uniform(0.17, 0.24)  # y
    tb = length * rng.uniform(0.03, 0.045)
    total_h = length * rng.uniform(0.2, 0.27)
    z0 = -total_h / 2
    zb = z0 + tb
    post_l = rng.uniform(0.12, 0.18) * length
    x_back = length / 2
    x_post0 = x_back - post_l
    b.link("body", "stapler_body")
    b.prism("body", (0, 0, z0 + tb / 2), rounded_rect(length, w, w * rng.uniform(0.2, 0.5), 5), tb, base_mat)
    anvil_l = 0.22 * length
    b.box("body", (-length / 2 + 0.06 + anvil_l / 2, 0, zb + 0.006), (anvil_l, w * 0.55, 0.012), steel)
    b.box("body", (-length / 2 + 0.06 + anvil_l * 0.35, 0, zb + 0.0125), (0.12, w * 0.12, 0.002), base_mat)
    post_w = w * 0.5
    ztop = z0 + total_h
    za = zb + 0.012 + GAP  # bottom of the magazine over the anvil
    mag_h = (ztop - za) * rng.uniform(0.35, 0.5)
    zc0 = za + mag_h * 0.6  # underside of the cover
    z_hinge = max(zc0 - rng.uniform(0.03, 0.05), zb + 0.03)
    b.box("body", (x_post0 + post_l / 2, 0, (zb + zc0 - GAP) / 2), (post_l, post_w, zc0 - GAP - zb), base_mat)
    # Arm: magazine (steel channel) under a plastic cover, ears around the post at the back.
    b.link("link_0", "lid")
    x_front = -length / 2 + 0.03
    x_arm1 = x_post0 - GAP
    b.box(
        "link_0",
        ((x_front + 0.04 + x_arm1) / 2, 0, za + mag_h / 2),
        (x_arm1 - x_front - 0.04, w * 0.5, mag_h),
        steel,
    )
    # Cover: a side profile (x, z) that rises from the nose to the back, extruded across y.
    xs = np.linspace(x_front, x_back, 12)
    h_nose = (ztop - zc0) * rng.uniform(0.45, 0.7)
    tops = (
        zc0 + h_nose + (ztop - zc0 - h_nose) * ((xs - x_front) / (x_back - x_front)) ** rng.uniform(0.3, 0.6)
    )
    prof = [(x_back, zc0 + 0.03), (x_back - 0.03, zc0), (x_front + 0.03, zc0), (x_front, zc0 + 0.03)]
    prof += [(x, z) for x, z in zip(xs, tops, strict=True)]
    b.prism("link_0", (0, 0, 0), prof, w * 0.88, cover, rot=rot_x(math.pi / 2))
    cov_c = np.array([(x_front + x_back) / 2, 0, zc0 + (ztop - zc0) / 2])
    ear_t = (w * 0.88 - post_w) / 2 - GAP
    for s in (-1, 1):
        y = s * (post_w / 2 + GAP + ear_t / 2)
        ear_z0 = max(z_hinge - 0.05, zb + GAP)
        b.box(
            "link_0",
            (x_post0 + post_l / 2, y, (ear_z0 + cov_c[2]) / 2),
            (post_l * 0.8, ear_t, cov_c[2] - ear_z0),
            cover,
        )
        b.cylinder(
            "link_0",
            (x_post0 + post_l / 2, s * (w * 0.44 + 0.004), z_hinge),
            0.025,
            0.008,
            steel,
            axis="y",
            segments=12,
        )
    b.box("link_0", (x_front + 0.02, 0, za + mag_h / 2), (0.04, w * 0.6, mag_h), cover)  # nose
    anchor = (x_post0 + post_l / 2, 0, z_hinge)
    revolute(
        b,
        "body",
        "link_0",
        anchor,
        (0, 1, 0),
        cov_c,
        UP,
        rng.uniform(0.7, 1.4),
        damping=float(rng.uniform(0.3, 1.0)),
    )
    return b
