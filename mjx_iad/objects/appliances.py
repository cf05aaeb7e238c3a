"""Appliances: Refrigerator, Microwave, Dishwasher, Oven, WashingMachine, Safe.

Bodies are lined cavities open at the front (-x); doors overlay the front and swing outwards
(positive angles), drawers / trays / racks slide out along -x, knobs are continuous joints.
"""

from __future__ import annotations

import math

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder, rot_y
from mjx_iad.objects.parts import (
    FRONT,
    GAP,
    bar_handle,
    carcass,
    cavity,
    door,
    hinge_barrels,
    knob_part,
    overlay_drawer,
    panel_frame,
    push_button,
    revolute,
)

UP = np.array([0.0, 0.0, 1.0])


def _shell(b: ObjectBuilder, rng, name: str = "shell"):
    """Appliance enamel or steel, never near-black (it would hide the parts on dark backgrounds)."""
    if rng.random() < 0.5:
        return palette.metal(b, rng, name, options=palette.METALS[:2])
    return b.material(
        name,
        palette.color(
            rng,
            [
                (0.95, 0.95, 0.94),
                (0.88, 0.88, 0.86),
                (0.80, 0.82, 0.85),
                (0.60, 0.62, 0.66),
                (0.85, 0.78, 0.62),
                (0.62, 0.72, 0.78),
            ],
        ),
        "speckle",
        int(rng.integers(1 << 30)),
    )


def _handle_mat(b: ObjectBuilder, rng, name: str = "handle"):
    return b.material(
        name, palette.color(rng, palette.METALS + [(0.15, 0.15, 0.16)]), "metal", int(rng.integers(1 << 30))
    )


def _vertical_handle(
    b: ObjectBuilder,
    link: str,
    x_front: float,
    y: float,
    z0: float,
    z1: float,
    mat,
    radius: float = 0.015,
    standoff: float = 0.045,
) -> None:
    """A long bar handle along z on a door front at x = x_front."""
    zc, length = (z0 + z1) / 2, z1 - z0
    b.cylinder(link, (x_front - standoff, y, zc), radius, length, mat, axis="z", segments=12)
    for z in (z0 + 0.03, z1 - 0.03):
        b.box(link, (x_front - standoff / 2, y, z), (standoff, radius * 1.6, radius * 1.6), mat)


def _shelves(
    b: ObjectBuilder, link: str, x0: float, x1: float, y0: float, y1: float, zs, mat, t: float = 0.01
):
    for z in zs:
        b.box(link, ((x0 + x1) / 2, (y0 + y1) / 2, z), (x1 - x0, y1 - y0, t), mat)


# ---------------------------------------------------------------------------------------------
# Refrigerator
# ---------------------------------------------------------------------------------------------


def refrigerator(seed: int) -> ObjectBuilder:
    """1-3 doors and possibly a freezer drawer, in single / top-freezer / bottom-freezer / side-by-side /
    french-door layouts; shelves inside, bins on the doors, long bar handles."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Refrigerator")
    shell = _shell(b, rng)
    front = shell if rng.random() < 0.6 else _shell(b, rng, "front")
    inner = b.material("inner", palette.color(rng, palette.CERAMICS), "speckle", int(rng.integers(1 << 30)))
    glass = palette.glass(b, rng, "shelf")
    handle = _handle_mat(b, rng)
    w = rng.uniform(0.65, 1.0)
    d = rng.uniform(0.6, 0.8)
    h = rng.uniform(1.45, 1.95)
    t = rng.uniform(0.04, 0.06)
    td = rng.uniform(0.05, 0.08)  # door thickness
    x0, x1, y0, y1, z0, z1 = -d / 2 + td / 2, d / 2 + td / 2, -w / 2, w / 2, -h / 2, h / 2
    layouts = ["single", "top_freezer", "bottom_freezer"] + (["side_by_side", "french"] if w > 0.82 else [])
    layout = rng.choice(layouts)
    b.link("body", "refrigerator_body")
    plinth = rng.uniform(0.05, 0.1)
    zb = z0 + plinth
    cavity(b, "body", (x0, y0, zb), (x1, y1, z1), t, shell, inner)
    dark = palette.rubber(b, rng, "grille")
    b.box("body", (x0 + 0.05, 0, z0 + plinth / 2), (0.1, w - 0.02, plinth), dark)  # toe grille
    b.box("body", ((x0 + 0.1 + x1) / 2, 0, z0 + plinth / 2), (x1 - x0 - 0.1, w - 0.02, plinth), shell)
    bin_d = 0.08
    sx0 = x0 + bin_d + 0.03  # interior shelves start behind the door bins
    ix1 = x1 - t - 0.003  # inside, x
    iy0, iy1 = y0 + t + 0.003, y1 - t - 0.003
    # Compartments: (y range, z range, kind) with kind door-left / door-right / drawer.
    z_split = zb + (h - plinth) * rng.uniform(0.3, 0.4)
    if layout == "single":
        comps = [((y0, y1), (zb, z1), "door")]
    elif layout == "top_freezer":
        zs = z1 - (h - plinth) * rng.uniform(0.25, 0.33)
        comps = [((y0, y1), (zs, z1), "door"), ((y0, y1), (zb, zs), "door")]
    elif layout == "bottom_freezer":
        comps = [((y0, y1), (z_split, z1), "door"), ((y0, y1), (zb, z_split), "drawer")]
    elif layout == "side_by_side":
        ys = w * rng.uniform(-0.1, 0.0)
        comps = [((y0, ys), (zb, z1), "door_l"), ((ys, y1), (zb, z1), "door_r")]
    else:
        comps = [
            ((y0, 0.0), (z_split, z1), "door_l"),
            ((0.0, y1), (z_split, z1), "door_r"),
            ((y0, y1), (zb, z_split), "drawer"),
        ]
    hinge_side = rng.choice(["left", "right"])
    n = 0
    for (ya, yb), (za, zc), kind in comps:
        # Dividers between compartments (part of the body).
        if za > zb + 1e-6:
            b.box("body", ((x0 + x1) / 2, 0, za), (x1 - x0, w - 2 * t, 0.04), shell)
        if kind == "door_r" and ya > y0 + 1e-6:
            b.box("body", ((x0 + x1) / 2, ya, (za + zc) / 2), (x1 - x0, 0.04, zc - za - 0.04), shell)
        name = f"link_{n}"
        cy0 = iy0 if ya <= y0 + 1e-6 else ya + 0.024  # inside of this compartment (clear of dividers)
        cy1 = iy1 if yb >= y1 - 1e-6 else yb - 0.024
        cz0 = zb + t + 0.003 if za <= zb + 1e-6 else za + 0.024
        if kind == "drawer":
            depth = (x1 - t - 0.03) - (x0 + 0.01)
            overlay_drawer(
                b,
                "body",
                name,
                (x0 - td, ya, za),
                (x0, yb, zc),
                (x0 + 0.01, cy0 + 0.02, cz0 + 0.01),
                (x1 - t - 0.03, cy1 - 0.02, zc - 0.04),
                front,
                inner,
                handle,
                travel=rng.uniform(0.6, 0.85) * depth,
                handle="bar",
                damping=float(rng.uniform(1.0, 3.0)),
            )
            n += 1
            continue
        hinge = {"door_l": "left", "door_r": "right"}.get(kind, hinge_side)
        door(
            b,
            "body",
            name,
            (x0 - td, ya + GAP, za + GAP),
            (x0, yb - GAP, zc - GAP),
            hinge,
            front,
            handle,
            max_angle=rng.uniform(1.6, 2.1),
            handle="none",
            damping=float(rng.uniform(1.0, 3.0)),
        )
        y_h = (yb - 0.06) if hinge == "left" else (ya + 0.06)
        hl = min(0.7 * (zc - za), 0.9)
        if zc - za > 1.0:
            zh = (za + zc) / 2
        elif za > zb + 1e-6:  # a short door at the top: handle low
            zh = za + 0.35 * (zc - za)
        else:  # a short door at the bottom: handle high
            zh = za + 0.65 * (zc - za)
        zh = float(np.clip(zh, za + hl / 2 + 0.03, zc - hl / 2 - 0.03))
        _vertical_handle(b, name, x0 - td, y_h, zh - hl / 2, zh + hl / 2, handle)
        # Door bins on the inside face.
        nb = int(rng.integers(1, 4)) if zc - za > 0.6 else 1
        for k in range(nb):
            zk = za + (k + 0.6) * (zc - za) / (nb + 0.5)
            b.box(
                name, (x0 + GAP + bin_d / 2, (ya + yb) / 2, zk), (bin_d - 0.01, yb - ya - 0.16, 0.01), inner
            )
            b.box(name, (x0 + bin_d, (ya + yb) / 2, zk + 0.04), (0.008, yb - ya - 0.16, 0.08), inner)
        # Interior shelves of this compartment.
        ns = int(rng.integers(1, 4)) if zc - za > 0.7 else 1
        zsh = [za + (k + 1) * (zc - za) / (ns + 1) for k in range(ns)]
        _shelves(b, "body", sx0, ix1, cy0 + 0.004, cy1 - 0.004, zsh, glass)
        n += 1
    return b


# ---------------------------------------------------------------------------------------------
# Microwave
# ---------------------------------------------------------------------------------------------


def microwave(seed: int) -> ObjectBuilder:
    """Cavity with a turntable, a left-hinged door with a window, a control panel with knobs or buttons."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Microwave")
    shell = _shell(b, rng)
    front = (
        shell
        if rng.random() < 0.5
        else b.material(
            "front",
            palette.color(rng, [(0.12, 0.12, 0.13), (0.3, 0.3, 0.32)]),
            "noise",
            int(rng.integers(1 << 30)),
        )
    )
    inner = b.material(
        "inner",
        palette.color(rng, palette.CERAMICS + [(0.6, 0.6, 0.62)]),
        "speckle",
        int(rng.integers(1 << 30)),
    )
    glass = palette.glass(b, rng, "glass")
    knob_mat = b.material(
        "knob",
        palette.color(rng, palette.PLASTICS[:2] + palette.METALS[:2]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    mark = palette.accent(b, rng, "mark")
    w = rng.uniform(1.3, 1.7)
    h = w * rng.uniform(0.55, 0.65)
    d = w * rng.uniform(0.65, 0.8)
    t = rng.uniform(0.03, 0.05)
    td = rng.uniform(0.04, 0.06)
    x0, x1, y0, y1, z0, z1 = -d / 2 + td / 2, d / 2 + td / 2, -w / 2, w / 2, -h / 2, h / 2
    panel_w = w * rng.uniform(0.22, 0.3)
    yp = y1 - panel_w
    b.link("body", "microwave_body")
    cavity(b, "body", (x0, y0, z0), (x1, yp + t, z1), t, shell, inner)
    carcass(b, "body", (x0, yp, z0), (x1, y1, z1), t, shell, open_faces=("-x",))
    b.box(
        "body", (x0 - td / 2, (yp + y1) / 2, 0), (td, panel_w, h), front
    )  # control panel, flush with the door
    b.cylinder(
        "body", (0.05, (y0 + yp) / 2, z0 + t + 0.012), 0.38 * min(d, yp - y0), 0.012, glass, segments=32
    )
    for s in (-1, 1):  # feet
        for yy in (y0 + 0.08, y1 - 0.08):
            b.box("body", (s * d * 0.35, yy, z0 - 0.015), (0.06, 0.06, 0.03), front)
    xf = x0 - td
    # Display and controls.
    b.box("body", (xf - 0.002, (yp + y1) / 2, z1 - 0.12 * h), (0.004, panel_w * 0.7, 0.1 * h), glass)
    n = 1
    style = rng.choice(["knobs", "buttons", "mixed"])
    yc = (yp + y1) / 2
    if style in ("knobs", "mixed"):
        nk = int(rng.integers(1, 3)) if style == "knobs" else 1
        for k in range(nk):
            zk = z1 - h * (0.45 + 0.3 * k) if nk == 2 else z0 + h * 0.38
            knob_part(
                b,
                "body",
                f"link_{n}",
                (xf, yc, zk),
                min(0.07, panel_w * 0.3),
                0.05,
                knob_mat,
                mark,
                damping=0.05,
            )
            n += 1
    if style in ("buttons", "mixed"):
        rows, cols = (3, 2) if style == "buttons" else (2, 2)
        bw, bh = panel_w * 0.3, 0.05
        ztop = z1 - 0.22 * h
        for i in range(rows):
            for j in range(cols):
                c = (xf, yc + (j - (cols - 1) / 2) * panel_w * 0.38, ztop - i * 0.09)
                push_button(b, "body", f"link_{n}", c, (0.015, bw, bh), knob_mat, travel=0.008, damping=0.1)
                n += 1
    if rng.random() < 0.5:  # door release button at the bottom of the panel
        push_button(
            b,
            "body",
            f"link_{n}",
            (xf, yc, z0 + 0.1 * h),
            (0.02, panel_w * 0.6, 0.07),
            knob_mat,
            travel=0.012,
            damping=0.1,
        )
        n += 1
        door_handle = "none"
    else:
        door_handle = "bar"
    # Door with a window, hinged on the left.
    door(
        b,
        "body",
        "link_0",
        (xf, y0 + GAP, z0 + GAP),
        (x0, yp - GAP, z1 - GAP),
        "left",
        front,
        knob_mat,
        max_angle=rng.uniform(1.5, 1.9),
        handle="none",
        damping=float(rng.uniform(0.3, 1.0)),
    )
    m = rng.uniform(0.08, 0.14)
    b.box("link_0", (xf - 0.002, (y0 + yp) / 2 - 0.03, 0), (0.004, yp - y0 - 2 * m - 0.06, h - 2 * m), glass)
    if door_handle == "bar":
        _vertical_handle(b, "link_0", xf, yp - 0.06, -0.3 * h, 0.3 * h, knob_mat, radius=0.013, standoff=0.04)
    else:
        b.box("link_0", (xf - 0.012, yp - 0.03, 0), (0.024, 0.03, 0.5 * h), knob_mat)  # grip edge
    b.transform(np.diag([1.0, -1.0, 1.0]))  # controls on the viewer's right (-y), door hinged on the left
    return b


# ---------------------------------------------------------------------------------------------
# Dishwasher
# ---------------------------------------------------------------------------------------------


def _wire_rack(b: ObjectBuilder, link: str, lo, hi, mat, rng, tines: bool = True) -> None:
    """A wire basket: a bottom grid, a top rim, corner posts and rows of tines."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    r = 0.006
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    for x in np.linspace(x0, x1, 7):
        b.box(link, (x, (y0 + y1) / 2, z0), (r, y1 - y0, r), mat)
    for y in np.linspace(y0, y1, 9):
        b.box(link, ((x0 + x1) / 2, y, z0 + r), (x1 - x0, r, r), mat)
    for z in (z0, z1):  # rims
        for y in (y0, y1):
            b.box(link, ((x0 + x1) / 2, y, z), (x1 - x0, r * 1.5, r * 1.5), mat)
        for x in (x0, x1):
            b.box(link, (x, (y0 + y1) / 2, z), (r * 1.5, y1 - y0, r * 1.5), mat)
    for x in (x0, x1):
        for y in (y0, y1):
            b.box(link, (x, y, (z0 + z1) / 2), (r * 1.5, r * 1.5, z1 - z0), mat)
    for x in np.linspace(x0, x1, 5)[1:-1]:  # side wires
        for y in (y0, y1):
            b.box(link, (x, y, (z0 + z1) / 2), (r, r, z1 - z0), mat)
    if tines:
        th = (z1 - z0) * rng.uniform(0.5, 0.8)
        for x in np.linspace(x0 + 0.05, x1 - 0.05, 2):
            for y in np.linspace(y0 + 0.04, y1 - 0.04, 12):
                b.box(link, (x, y, z0 + th / 2), (r, r, th), mat)


def dishwasher(seed: int) -> ObjectBuilder:
    """A bottom-hinged door with a control strip, 1-2 wire racks and maybe a cutlery tray on runners."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Dishwasher")
    shell = _shell(b, rng)
    front = shell if rng.random() < 0.5 else _shell(b, rng, "front")
    inner = palette.metal(b, rng, "tub", options=palette.METALS[:2])
    rack_mat = b.material(
        "rack",
        palette.color(rng, [(0.85, 0.85, 0.87), (0.30, 0.32, 0.36), (0.55, 0.60, 0.75)]),
        "noise",
        int(rng.integers(1 << 30)),
        tile=0.2,
    )
    handle = _handle_mat(b, rng)
    strip = palette.rubber(b, rng, "strip")
    w = rng.uniform(0.8, 1.0)
    d = rng.uniform(0.8, 0.95)
    h = rng.uniform(1.1, 1.35)
    t = rng.uniform(0.025, 0.04)
    td = rng.uniform(0.05, 0.07)
    x0, x1, y0, y1, z0, z1 = -d / 2 + td / 2, d / 2 + td / 2, -w / 2, w / 2, -h / 2, h / 2
    kick = rng.uniform(0.08, 0.13)
    zb = z0 + kick
    b.link("body", "dishwasher_body")
    cavity(b, "body", (x0, y0, zb), (x1, y1, z1), t, shell, inner)
    b.box("body", (x0 + 0.06, 0, z0 + kick / 2), (0.04, w - 0.04, kick), strip)  # recessed toe kick
    b.box("body", ((x0 + 0.08 + x1) / 2, 0, z0 + kick / 2), (x1 - x0 - 0.08, w - 0.04, kick), shell)
    xf = x0 - td
    iy0, iy1 = y0 + t + 0.003, y1 - t - 0.003
    iz0, iz1 = zb + t + 0.003, z1 - t - 0.003
    # Door: bottom hinge, control strip and handle at the top, a steel inner panel.
    door(
        b,
        "body",
        "link_0",
        (xf, y0 + GAP, zb + GAP),
        (x0, y1 - GAP, z1 - GAP),
        "bottom",
        front,
        handle,
        max_angle=rng.uniform(1.45, 1.6),
        handle="none",
        damping=float(rng.uniform(1.0, 3.0)),
    )
    sh = rng.uniform(0.08, 0.12)
    b.box("link_0", (xf - 0.003, 0, z1 - GAP - sh / 2 - 0.01), (0.006, w - 0.04, sh), strip)
    for k in range(int(rng.integers(2, 6))):
        b.box(
            "link_0",
            (xf - 0.008, -w / 2 + 0.1 + k * 0.07, z1 - GAP - sh / 2 - 0.01),
            (0.006, 0.04, 0.025),
            handle,
        )
    if rng.random() < 0.7:
        bar_handle(
            b, "link_0", (xf, 0.12 * w, z1 - sh - 0.06), min(0.45 * w, 0.35), "y", handle, standoff=0.035
        )
    else:
        b.box("link_0", (xf - 0.015, 0, z1 - sh - 0.05), (0.03, 0.4 * w, 0.03), handle)
    b.box("link_0", (x0 + 0.006, 0, (zb + z1) / 2), (0.012, iy1 - iy0 - 0.02, iz1 - iz0 - 0.04), inner)
    # Racks on runners.
    rx0, rx1 = x0 + 0.04, x1 - t - 0.03
    ry0, ry1 = iy0 + 0.03, iy1 - 0.03
    inner_h = iz1 - iz0
    levels = [("lower", iz0 + 0.06, 0.35)] + (
        [("upper", iz0 + 0.52 * inner_h, 0.3)] if rng.random() < 0.8 else []
    )
    if rng.random() < 0.4:
        levels.append(("cutlery", iz1 - 0.09, 0.0))
    n = 1
    for kind, zr, frac in levels:
        name = f"link_{n}"
        b.link(name, "tray")
        top = zr + (frac * inner_h if frac else 0.05)
        _wire_rack(b, name, (rx0, ry0, zr), (rx1, ry1, top), rack_mat, rng, tines=kind != "cutlery")
        for x in (rx0 + 0.06, rx1 - 0.06):  # wheels and body runners
            for y, s in ((ry0, -1), (ry1, 1)):
                b.cylinder(name, (x, y + s * 0.012, zr), 0.02, 0.016, rack_mat, axis="y", segments=10)
        for y, s in ((ry0, -1), (ry1, 1)):
            b.box(
                "body",
                ((rx0 + rx1) / 2, y + s * 0.012, zr - 0.02 - GAP - 0.006),
                (rx1 - rx0, 0.03, 0.012),
                rack_mat,
            )
        b.joint(
            "prismatic",
            "body",
            name,
            anchor=(rx0, 0, zr),
            axis=FRONT,
            lower=0.0,
            upper=rng.uniform(0.6, 0.85) * (rx1 - rx0),
            damping=float(rng.uniform(0.5, 2.0)),
        )
        n += 1
    # Spray arm (static) on the tub floor.
    b.box("body", ((rx0 + rx1) / 2, 0, iz0 + 0.015), (0.05, 0.5 * w, 0.02), rack_mat)
    return b


# ---------------------------------------------------------------------------------------------
# Oven
# ---------------------------------------------------------------------------------------------


def _tray(b: ObjectBuilder, link: str, lo, hi, mat, wire: bool) -> None:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    x0, y0, z = lo
    x1, y1, _ = hi
    if wire:
        r = 0.007
        for x in (x0, x1):
            b.box(link, (x, (y0 + y1) / 2, z), (r * 1.5, y1 - y0, r * 1.5), mat)
        for y in (y0, y1):
            b.box(link, ((x0 + x1) / 2, y, z), (x1 - x0, r * 1.5, r * 1.5), mat)
        for y in np.linspace(y0, y1, 11)[1:-1]:
            b.box(link, ((x0 + x1) / 2, y, z), (x1 - x0, r, r), mat)
    else:
        b.box(link, ((x0 + x1) / 2, (y0 + y1) / 2, z), (x1 - x0, y1 - y0, 0.008), mat)
        carcass(b, link, (x0, y0, z), (x1, y1, z + 0.035), 0.008, mat, open_faces=("+z", "-z"))


def oven(seed: int) -> ObjectBuilder:
    """A range (cooktop, knobs, oven door, trays, maybe a drawer) or a wall oven with 1-2 cavities."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Oven")
    shell = _shell(b, rng)
    front = shell if rng.random() < 0.5 else _shell(b, rng, "front")
    enamel = b.material(
        "enamel",
        palette.color(rng, [(0.12, 0.12, 0.14), (0.2, 0.2, 0.25), (0.3, 0.22, 0.2)]),
        "speckle",
        int(rng.integers(1 << 30)),
    )
    glass = palette.glass(b, rng, "glass")
    steel = palette.metal(b, rng, "steel", options=palette.METALS[:2])
    knob_mat = b.material(
        "knob",
        palette.color(rng, palette.PLASTICS[:2] + palette.METALS[:2]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    mark = palette.accent(b, rng, "mark")
    handle = _handle_mat(b, rng)
    style = rng.choice(["range", "wall"])
    w = rng.uniform(0.9, 1.25)
    d = rng.uniform(0.75, 0.95)
    h = rng.uniform(1.1, 1.4)
    t = rng.uniform(0.03, 0.05)
    td = rng.uniform(0.05, 0.07)
    x0, x1, y0, y1, z0, z1 = -d / 2 + td / 2, d / 2 + td / 2, -w / 2, w / 2, -h / 2, h / 2
    xf = x0 - td
    b.link("body", "oven_body")
    carcass(b, "body", (x0, y0, z0), (x1, y1, z1), t, shell, open_faces=("-x",))
    panel_h = rng.uniform(0.12, 0.18)
    n_knobs = int(rng.integers(2, 7))
    knob_z = None
    if style == "range":
        guard = rng.random() < 0.5  # knobs on a back guard, else on a front strip
        z_top = z1
        top_mat = enamel if rng.random() < 0.5 else glass
        z_top = z1 + 0.02
        b.box("body", ((xf + x1) / 2, 0, z1 + 0.01), (x1 - xf, w, 0.02), top_mat)  # cook top
        gas = rng.random() < 0.5
        for i, (bx, by) in enumerate(((-0.2, -0.23), (-0.2, 0.23), (0.2, -0.23), (0.2, 0.23))):
            c = np.array([(xf + x1) / 2 + bx * d, by * w * 1.1, z_top])
            rr = (0.09 if i % 2 else 0.12) * min(w, d) / 0.8
            if gas:
                b.lathe(
                    "body",
                    c,
                    [(rr * 0.5, 0), (rr * 0.7, 0), (rr * 0.65, 0.03), (rr * 0.5, 0.03), (rr * 0.5, 0)],
                    steel,
                    20,
                )
                for a in (0.0, math.pi / 2):  # grate bars
                    b.box(
                        "body",
                        c + np.array([0, 0, 0.04]),
                        (2.4 * rr, 0.015, 0.015),
                        steel,
                        rot=np.array(
                            [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
                        ),
                    )
            else:
                for k, f in enumerate((1.0, 0.7, 0.4)):
                    b.lathe(
                        "body",
                        c,
                        [
                            (rr * f - 0.02, 0),
                            (rr * f, 0),
                            (rr * f, 0.012),
                            (rr * f - 0.02, 0.012),
                            (rr * f - 0.02, 0),
                        ],
                        knob_mat if k == 0 else steel,
                        24,
                    )
        if guard:
            gh = rng.uniform(0.12, 0.2)
            b.box("body", (x1 - 0.04, 0, z_top + gh / 2), (0.08, w, gh), front)
            knob_x, knob_z, knob_out = x1 - 0.08, z_top + gh / 2, FRONT
        cav_top = z1 - (0.0 if guard else panel_h)
        drawer_h = rng.uniform(0.12, 0.2) if rng.random() < 0.5 else 0.0
        cavities = [(z0 + drawer_h + 0.02, cav_top - 0.03)]
        if not guard:
            knob_x, knob_z, knob_out = xf, z1 - panel_h / 2, FRONT
            b.box("body", (x0 - td / 2, 0, z1 - panel_h / 2), (td, w, panel_h), front)
    else:
        drawer_h = 0.0
        b.box("body", (x0 - td / 2, 0, z1 - panel_h / 2), (td, w, panel_h), front)
        knob_x, knob_z, knob_out = xf, z1 - panel_h / 2, FRONT
        b.box("body", (xf - 0.002, 0, z1 - panel_h / 2), (0.004, 0.25 * w, 0.5 * panel_h), glass)  # display
        if rng.random() < 0.5:
            zm = z0 + (z1 - panel_h - z0) / 2
            cavities = [(zm + 0.02, z1 - panel_h - 0.02), (z0 + 0.02, zm - 0.02)]
        else:
            cavities = [(z0 + 0.02, z1 - panel_h - 0.02)]
    # Knobs.
    n = 0
    ys = np.linspace(y0 + 0.1 * w, y1 - 0.1 * w, n_knobs) if n_knobs > 1 else [0.0]
    kr = min(0.045, 0.35 * (ys[1] - ys[0]) if n_knobs > 1 else 0.045)
    for y in ys:
        if style == "wall" and abs(y) < 0.16 * w:
            continue
        knob_part(
            b,
            "body",
            f"link_{n}",
            (knob_x, float(y), knob_z),
            kr,
            0.045,
            knob_mat,
            mark,
            outward=knob_out,
            damping=0.05,
        )
        n += 1
    # Cavities: lined, rails, trays, a bottom-hinged door with a window.
    iy0, iy1 = y0 + t + 0.003, y1 - t - 0.003
    for ca, cb in cavities:
        b.box("body", ((x0 + x1) / 2, 0, ca - 0.01), (x1 - x0, w - 2 * t, 0.02), shell)
        b.box("body", ((x0 + x1) / 2, 0, cb + 0.01), (x1 - x0, w - 2 * t, 0.02), shell)
        carcass(b, "body", (x0 + 0.002, y0 + t, ca), (x1 - t, y1 - t, cb), 0.004, enamel, open_faces=("-x",))
        b.box("body", (x0 - td / 2, 0, ca - 0.01), (td, w, 0.02), front)  # strips between doors
        ntray = int(rng.integers(1, 4))
        for k in range(ntray):
            zt = ca + (k + 1) * (cb - ca) / (ntray + 1)
            for y in (iy0 + 0.012, iy1 - 0.012):  # side rails
                b.box("body", ((x0 + x1) / 2, y, zt - 0.018), (x1 - x0 - t - 0.04, 0.02, 0.012), steel)
            name = f"link_{n}"
            b.link(name, "tray")
            _tray(
                b,
                name,
                (x0 + 0.03, iy0 + 0.012, zt - 0.012 + GAP / 2 + 0.0035),
                (x1 - t - 0.04, iy1 - 0.012, zt),
                steel,
                wire=rng.random() < 0.5,
            )
            b.joint(
                "prismatic",
                "body",
                name,
                anchor=(x0, 0, zt),
                axis=FRONT,
                lower=0.0,
                upper=rng.uniform(0.6, 0.9) * (x1 - x0 - t - 0.07),
                damping=float(rng.uniform(0.5, 1.5)),
            )
            n += 1
        name = f"link_{n}"
        door(
            b,
            "body",
            name,
            (xf, y0 + GAP, ca + GAP),
            (x0, y1 - GAP, cb + 0.02 - GAP),
            "bottom",
            front,
            handle,
            max_angle=rng.uniform(1.4, 1.6),
            handle="none",
            damping=float(rng.uniform(1.0, 3.0)),
        )
        m = rng.uniform(0.1, 0.16)
        b.box(name, (xf - 0.002, 0, (ca + cb) / 2 - 0.02), (0.004, w - 2 * m, (cb - ca) - 2 * m), glass)
        bar_handle(b, name, (xf, 0, cb - 0.05), min(0.7 * w, 0.8), "y", handle, standoff=0.045, radius=0.015)
        n += 1
    if drawer_h > 0:
        overlay_drawer(
            b,
            "body",
            f"link_{n}",
            (xf, y0, z0),
            (x0, y1, z0 + drawer_h),
            (x0 + 0.01, iy0 + 0.02, z0 + t + 0.005),
            (x1 - t - 0.03, iy1 - 0.02, z0 + drawer_h - 0.02),
            front,
            enamel,
            handle,
            travel=rng.uniform(0.6, 0.8) * (d - t - 0.05),
            handle="bar",
            damping=float(rng.uniform(1.0, 2.0)),
        )
        b.box("body", (x0 + 0.01, 0, z0 + drawer_h + 0.01), (0.02, w - 2 * t, 0.02), shell)
    return b


# ---------------------------------------------------------------------------------------------
# WashingMachine
# ---------------------------------------------------------------------------------------------


def washing_machine(seed: int) -> ObjectBuilder:
    """Front loader (round door hinged on the left, detergent drawer, dial, buttons) or top loader (lid)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "WashingMachine")
    shell = _shell(b, rng)
    trim = b.material(
        "trim",
        palette.color(rng, [(0.85, 0.85, 0.87), (0.25, 0.25, 0.27), (0.6, 0.62, 0.66)]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    drum = palette.metal(b, rng, "drum", options=palette.METALS[:2])
    glass = palette.glass(b, rng, "glass")
    knob_mat = b.material(
        "knob",
        palette.color(rng, palette.PLASTICS[:2] + palette.METALS[:2]),
        "noise",
        int(rng.integers(1 << 30)),
    )
    mark = palette.accent(b, rng, "mark")
    w = rng.uniform(0.9, 1.05)
    d = rng.uniform(0.85, 1.0)
    h = rng.uniform(1.15, 1.35)
    t = 0.03
    x0, x1, y0, y1, z0, z1 = -d / 2, d / 2, -w / 2, w / 2, -h / 2, h / 2
    b.link("body", "washing_machine_body")
    top_loader = rng.random() < 0.25
    panel_h = rng.uniform(0.14, 0.2)
    n = 0
    if not top_loader:
        carcass(b, "body", (x0, y0, z0), (x1, y1, z1), t, shell, open_faces=("-x",))
        zp = z1 - panel_h  # control panel strip: z in [zp, z1]
        r_door = min(w * rng.uniform(0.3, 0.36), (zp - z0) * 0.38)
        zc = z0 + (zp - z0) * rng.uniform(0.45, 0.52)
        ho = r_door * 0.78  # half size of the square opening behind the bellows ring
        # Front panel with a square opening (the round bellows ring hides its corners) and a drawer slot.
        dw, dh = w * rng.uniform(0.3, 0.4), panel_h * 0.6
        dy0, dz0 = y0 + 0.04, zp + (panel_h - dh) / 2
        pieces = [
            ((y0, z0), (y1, zc - ho)),
            ((y0, zc + ho), (y1, zp)),
            ((y0, zc - ho), (-ho, zc + ho)),
            ((ho, zc - ho), (y1, zc + ho)),
            ((y0, zp), (dy0, z1)),
            ((dy0 + dw, zp), (y1, z1)),
            ((dy0, zp), (dy0 + dw, dz0)),
            ((dy0, dz0 + dh), (dy0 + dw, z1)),
        ]
        for (ya, za), (yb, zb) in pieces:
            b.box("body", (x0 + t / 2, (ya + yb) / 2, (za + zb) / 2), (t, yb - ya, zb - za), shell)
        b.box("body", (x0 - 0.003, 0, zp), (0.006, w, 0.01), trim)  # panel seam
        # Drum behind the opening, bellows ring on the front.
        rd = ho * 1.05
        b.lathe(
            "body",
            (x0 + t, 0, zc),
            [
                (rd, 0),
                (rd + 0.01, 0),
                (rd + 0.01, 0.6 * d),
                (0, 0.6 * d),
                (0, 0.6 * d - 0.01),
                (rd, 0.6 * d - 0.01),
                (rd, 0),
            ],
            drum,
            32,
            rot=rot_y(math.pi / 2),
        )
        ring_out = ho * math.sqrt(2) + 0.03
        b.lathe(
            "body",
            (x0, 0, zc),
            [(ho * 0.92, 0), (ring_out, 0), (ring_out - 0.01, 0.015), (ho * 0.92, 0.015), (ho * 0.92, 0)],
            trim,
            32,
            rot=rot_y(-math.pi / 2),
        )
        # Door: a thick ring with a glass bowl, hinged on its left edge.
        b.link("link_0", "rotation_door")
        xd = x0 - 0.015 - GAP  # back face of the door
        dt = rng.uniform(0.06, 0.09)
        b.lathe(
            "link_0",
            (xd, 0, zc),
            [
                (r_door * 0.7, 0),
                (r_door, 0),
                (r_door, dt * 0.6),
                (r_door * 0.9, dt),
                (r_door * 0.72, dt),
                (r_door * 0.7, 0),
            ],
            trim,
            36,
            rot=rot_y(-math.pi / 2),
        )
        bowl_r = r_door * 0.72
        bowl_in = min(0.08, ho * 0.5)
        b.lathe(
            "link_0",
            (xd + bowl_in, 0, zc),
            [(0, 0), (bowl_r * 0.6, 0.02), (bowl_r, bowl_in + dt * 0.8), (0, bowl_in + dt * 0.8)],
            glass,
            36,
            rot=rot_y(-math.pi / 2),
        )
        b.box("link_0", (xd - dt * 0.8, r_door * 0.72, zc), (0.03, 0.06, 0.16), knob_mat)  # handle grip
        hinge_y = -r_door - 0.02
        b.box("link_0", (xd - dt / 2, hinge_y + 0.04, zc), (dt * 0.8, 0.1, 0.2), trim)  # hinge arm
        b.box("body", (x0 - 0.0125, hinge_y, zc), (0.025, 0.05, 0.22), trim)  # hinge block
        revolute(
            b,
            "body",
            "link_0",
            (xd - dt / 2, hinge_y, zc),
            (0, 0, 1),
            (xd, 0, zc),
            FRONT,
            rng.uniform(1.5, 2.0),
            damping=float(rng.uniform(0.5, 1.5)),
        )
        n = 1
        # Detergent drawer in the panel slot, a housing behind it.
        carcass(
            b,
            "body",
            (x0 + t, dy0 - 0.01, dz0 - 0.01),
            (x0 + 0.45 * d, dy0 + dw + 0.01, dz0 + dh + 0.01),
            0.01,
            trim,
            open_faces=("-x",),
        )
        overlay_drawer(
            b,
            "body",
            f"link_{n}",
            (x0 - 0.02, dy0 - 0.01, dz0 - 0.01),
            (x0, dy0 + dw + 0.01, dz0 + dh + 0.01),
            (x0 + GAP, dy0 + GAP + 0.002, dz0 + GAP + 0.002),
            (x0 + 0.4 * d, dy0 + dw - GAP - 0.002, dz0 + dh - 0.02),
            trim,
            knob_mat,
            knob_mat,
            travel=rng.uniform(0.6, 0.85) * 0.4 * d,
            handle="lip",
            wall=0.006,
            damping=0.5,
        )
        n += 1
        panel_x = x0
        panel_zc = zp + panel_h / 2
    else:
        carcass(b, "body", (x0, y0, z0), (x1, y1, z1), t, shell, open_faces=("+z",))
        # Top deck with a square opening, the tub below, a back console with the controls.
        console_d = rng.uniform(0.12, 0.18)
        xc = x1 - console_d
        ho = min(w, xc - x0) * 0.36
        xo = (x0 + xc) / 2
        for lo, hi in (
            ((x0, y0), (xc, -ho)),
            ((x0, ho), (xc, y1)),
            ((x0, -ho), (xo - ho, ho)),
            ((xo + ho, -ho), (xc, ho)),
        ):
            b.box(
                "body",
                ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, z1 - t / 2),
                (hi[0] - lo[0], hi[1] - lo[1], t),
                shell,
            )
        rr = ho * 1.05
        b.lathe(
            "body",
            (xo, 0, z1 - 0.6 * h),
            [(0, 0), (rr + 0.01, 0), (rr + 0.01, 0.6 * h - t), (rr, 0.6 * h - t), (rr, 0.01), (0, 0.01)],
            drum,
            32,
        )
        ch = rng.uniform(0.15, 0.25)
        b.box("body", (xc + console_d / 2, 0, z1 + ch / 2), (console_d, w, ch), trim)
        b.link("link_0", "lid")
        lt = 0.03
        lid_lo = np.array([x0 + 0.01, y0 + 0.02, z1 + GAP])
        lid_hi = np.array([xc - 0.02, y1 - 0.02, z1 + GAP + lt])
        b.box("link_0", (lid_lo + lid_hi) / 2, lid_hi - lid_lo, shell)
        if rng.random() < 0.5:
            b.box(
                "link_0",
                ((lid_lo + lid_hi) / 2) + np.array([0, 0, lt / 2 + 0.002]),
                (xc - x0 - 0.2, w - 0.2, 0.004),
                glass,
            )
        b.box("link_0", (x0 + 0.03, 0, z1 + GAP + lt + 0.01), (0.04, 0.3 * w, 0.02), knob_mat)  # grip
        revolute(
            b,
            "body",
            "link_0",
            (xc - 0.02, 0, z1 + GAP + lt),
            (0, 1, 0),
            (lid_lo + lid_hi) / 2,
            UP,
            rng.uniform(1.3, 1.55),
            damping=float(rng.uniform(0.5, 1.5)),
        )
        n = 1
        panel_x = xc
        panel_zc = z1 + ch / 2
        b.box("body", (xc - 0.002, -0.3 * w, panel_zc), (0.004, 0.25 * w, 0.5 * ch), glass)
    # Program dial and buttons on the panel.
    y_dial = w * rng.uniform(0.15, 0.3)
    knob_part(
        b,
        "body",
        f"link_{n}",
        (panel_x, y_dial, panel_zc),
        min(0.06, panel_h * 0.38),
        0.05,
        knob_mat,
        mark,
        damping=0.05,
    )
    n += 1
    nbut = min(int(rng.integers(0, 4)), int((y1 - 0.05 - y_dial - 0.1) / 0.06) + 1)
    for k in range(max(nbut, 0)):
        push_button(
            b,
            "body",
            f"link_{n}",
            (panel_x, y_dial + 0.1 + k * 0.06, panel_zc),
            (0.012, 0.04, 0.03),
            knob_mat,
            travel=0.006,
            damping=0.1,
        )
        n += 1
    b.transform(
        np.diag([1.0, -1.0, 1.0])
    )  # door hinge and drawer on the viewer's left (+y), dial on the right
    return b


# ---------------------------------------------------------------------------------------------
# Safe
# ---------------------------------------------------------------------------------------------


def safe(seed: int) -> ObjectBuilder:
    """Thick walls and a thick door with hinges; a combination dial (continuous, on the door) and a
    handle wheel or lever (revolute, on the door); shelves inside."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "Safe")
    shell = b.material(
        "shell",
        palette.color(
            rng,
            [
                (0.25, 0.27, 0.30),
                (0.45, 0.47, 0.50),
                (0.55, 0.52, 0.45),
                (0.30, 0.35, 0.30),
                (0.70, 0.70, 0.72),
            ],
        ),
        rng.choice(["metal", "speckle"]),
        int(rng.integers(1 << 30)),
    )
    inner = palette.fabric(b, rng, "lining")
    steel = palette.metal(b, rng, "steel")
    mark = palette.accent(b, rng, "mark")
    w = rng.uniform(0.8, 1.2)
    h = rng.uniform(0.9, 1.5)
    d = rng.uniform(0.7, 1.0)
    t = rng.uniform(0.06, 0.1)
    td = rng.uniform(0.09, 0.15)
    x0, x1, y0, y1, z0, z1 = -d / 2 + td / 2, d / 2 + td / 2, -w / 2, w / 2, -h / 2, h / 2
    b.link("body", "safe_body")
    cavity(b, "body", (x0, y0, z0), (x1, y1, z1), t, shell, inner, liner=0.01)
    ns = int(rng.integers(0, 3))
    for k in range(ns):
        z = z0 + (k + 1) * h / (ns + 1)
        b.box("body", ((x0 + x1 - t) / 2 + 0.02, 0, z), (x1 - x0 - t - 0.04, w - 2 * t - 0.02, 0.02), shell)
    for s in (-1, 1):  # feet
        for yy in (y0 + 0.08, y1 - 0.08):
            b.box("body", (s * d * 0.35, yy, z0 - 0.02), (0.08, 0.08, 0.04), steel)
    hinge = rng.choice(["left", "right"])
    xf = x0 - td
    door(
        b,
        "body",
        "link_0",
        (xf, y0 + GAP, z0 + GAP),
        (x0, y1 - GAP, z1 - GAP),
        hinge,
        shell,
        steel,
        max_angle=rng.uniform(1.5, 1.9),
        handle="none",
        damping=float(rng.uniform(2.0, 4.0)),
    )
    hy = y0 - 0.015 if hinge == "left" else y1 + 0.015
    hinge_barrels(b, "body", (x0 - td / 2, hy, 0), (0, 0, 1), h, 0.025, steel, count=2)
    # Plug that fits into the opening (stays clear of the walls as the door swings out).
    b.box("link_0", (x0 + 0.02, 0, 0), (0.04, w - 2 * t - 0.03, h - 2 * t - 0.03), shell)
    panel_frame(b, "link_0", (xf - 0.006, y0 + 0.06, z0 + 0.06), (xf, y1 - 0.06, z1 - 0.06), 0, 0.025, steel)
    side = 1 if hinge == "left" else -1  # controls towards the free edge
    dial_c = (xf, side * w * 0.12, 0.2)
    b.cylinder(
        "link_0", (xf - 0.005, dial_c[1], dial_c[2]), 0.12, 0.01, steel, axis="x", segments=24
    )  # dial ring
    for k in range(12):  # ticks
        a = 2 * math.pi * k / 12
        b.box(
            "link_0",
            (xf - 0.011, dial_c[1] + 0.105 * math.cos(a), dial_c[2] + 0.105 * math.sin(a)),
            (0.002, 0.012, 0.012),
            mark,
        )
    knob_part(b, "link_0", "link_1", (xf - 0.01, dial_c[1], dial_c[2]), 0.08, 0.05, steel, mark, damping=0.05)
    hc = np.array([xf, side * w * 0.12, -0.18])
    b.link("link_2", "handle")
    if rng.random() < 0.5:  # spoke wheel
        b.cylinder("link_2", hc + np.array([-0.03, 0, 0]), 0.04, 0.06, steel, axis="x", segments=16)
        ns = int(rng.integers(3, 6))
        for k in range(ns):
            a = 2 * math.pi * k / ns + 0.3
            tip = hc + np.array([-0.05, 0.17 * math.cos(a), 0.17 * math.sin(a)])
            b.tube("link_2", [hc + np.array([-0.05, 0, 0]), tip], 0.014, steel, segments=8)
            b.cylinder("link_2", tip + np.array([-0.01, 0, 0]), 0.025, 0.05, steel, axis="x", segments=10)
    else:  # lever
        b.cylinder("link_2", hc + np.array([-0.02, 0, 0]), 0.045, 0.04, steel, axis="x", segments=16)
        b.box("link_2", hc + np.array([-0.05, -side * 0.1, 0]), (0.035, 0.22, 0.04), steel)
    revolute(
        b,
        "link_0",
        "link_2",
        hc,
        (1, 0, 0),
        hc + np.array([0, 0, 0.1]),
        (0, side, 0),
        rng.uniform(1.2, 1.6),
        damping=0.3,
    )  # the handle turns on the door
    if rng.random() < 0.4:  # keypad (decoration) and a little logo plate
        for i in range(4):
            for j in range(3):
                b.box(
                    "link_0",
                    (xf - 0.008, -side * w * 0.15 + (j - 1) * 0.05, 0.28 - i * 0.05),
                    (0.016, 0.035, 0.035),
                    steel,
                )
    return b
