"""Storage furniture: the two-link unit-test cabinet and seeded StorageFurniture cabinets."""

from __future__ import annotations

import numpy as np

from mjx_iad.objects import palette
from mjx_iad.objects.builder import ObjectBuilder
from mjx_iad.objects.parts import carcass, door, drawer

# The unit-test cabinet (metres). Its analytic kinematics are used throughout the tests.
TWO_LINK = {
    "width": 0.8,  # y
    "depth": 0.5,  # x
    "height": 1.0,  # z
    "wall": 0.02,
    "drawer_travel": 0.35,  # m
    "door_max_angle": 1.5707963267948966,  # rad
}


def two_link_cabinet() -> ObjectBuilder:
    """Carcass + one drawer (top, prismatic along -x) + one door (bottom, hinged on its left, -y, edge).

    The carcass spans x in [-0.25, 0.25], y in [-0.4, 0.4], z in [-0.5, 0.5]; the front is x = -0.25.
    The divider sits at z = 0.1: the drawer fills z in [0.1, 0.5], the door z in [-0.5, 0.1].
    """
    p = TWO_LINK
    b = ObjectBuilder("two_link_cabinet", "StorageFurniture")
    wood = b.material("wood", (0.62, 0.45, 0.28), "wood", seed=1)
    front = b.material("front", (0.80, 0.76, 0.68), "noise", seed=2)
    inner = b.material("inner", (0.55, 0.52, 0.48), "speckle", seed=3)
    metal = b.material("metal", (0.75, 0.75, 0.78), "metal", seed=4)
    w, d, h, t = p["width"], p["depth"], p["height"], p["wall"]
    x0, x1, y0, y1, z0, z1 = -d / 2, d / 2, -w / 2, w / 2, -h / 2, h / 2
    zdiv = 0.1
    b.link("link_2", "furniture_body")
    carcass(b, "link_2", (x0, y0, z0), (x1, y1, z1), t, wood)
    b.box("link_2", ((x0 + x1) / 2 + t / 2, 0, zdiv), (d - t, w - 2 * t, t), wood)  # divider
    drawer(
        b,
        "link_2",
        "link_0",
        x0,
        y0 + t,
        y1 - t,
        zdiv + t / 2,
        z1 - t,
        d - 2 * t - 0.03,
        t,
        front,
        inner,
        metal,
        travel=p["drawer_travel"],
    )
    door(
        b,
        "link_2",
        "link_1",
        (x0 - t, y0, z0),
        (x0, y1, zdiv - t / 2),
        "left",
        front,
        metal,
        max_angle=p["door_max_angle"],
    )
    return b


def storage_furniture(seed: int) -> ObjectBuilder:
    """A cabinet with 1-6 drawers and doors in a grid of compartments (some may be open shelves)."""
    rng = np.random.default_rng(seed)
    b = ObjectBuilder(f"{seed:05d}", "StorageFurniture")
    body_mat, front_mat, inner_mat, handle_mat = palette.furniture(b, rng)
    w = rng.uniform(0.6, 1.6)
    h = rng.uniform(0.5, 1.7)
    d = rng.uniform(0.35, 0.65)
    t = rng.uniform(0.015, 0.03)
    x0, x1, y0, y1, z0, z1 = -d / 2, d / 2, -w / 2, w / 2, -h / 2, h / 2
    b.link("body", "furniture_body")
    carcass(b, "body", (x0, y0, z0), (x1, y1, z1), t, body_mat)
    if rng.random() < 0.4:  # plinth
        b.box("body", (x0 + 0.04, 0, z0 - 0.04), (d - 0.06, w - 0.04, 0.08), body_mat)
    ncols = int(rng.integers(1, 3 if w < 1.0 else 4))
    nrows = int(rng.integers(1, 4 if h > 0.8 else 3))
    col_edges = np.linspace(y0 + t, y1 - t, ncols + 1)
    row_edges = np.linspace(z0 + t, z1 - t, nrows + 1)
    for c in col_edges[1:-1]:
        b.box("body", ((x0 + x1) / 2 + t / 2, c, 0), (d - t, t, h - 2 * t), body_mat)
    for r in row_edges[1:-1]:
        b.box("body", ((x0 + x1) / 2 + t / 2, 0, r), (d - t, w - 2 * t, t), body_mat)
    cells = [(i, j) for j in range(nrows) for i in range(ncols)]
    kinds = rng.choice(["drawer", "door", "shelf"], size=len(cells), p=[0.45, 0.45, 0.10])
    if all(k == "shelf" for k in kinds):
        kinds[0] = "drawer"
    movable = [k for k in kinds if k != "shelf"]
    while len(movable) > 6:  # at most 6 movable parts
        idx = [i for i, k in enumerate(kinds) if k != "shelf"][-1]
        kinds[idx] = "shelf"
        movable = [k for k in kinds if k != "shelf"]
    handle = rng.choice(["bar", "knob"])
    n = 0
    for (i, j), kind in zip(cells, kinds, strict=True):
        ya, yb = col_edges[i] + t / 2 * (i > 0), col_edges[i + 1] - t / 2 * (i < ncols - 1)
        za, zb = row_edges[j] + t / 2 * (j > 0), row_edges[j + 1] - t / 2 * (j < nrows - 1)
        name = f"link_{n}"
        if kind == "drawer":
            drawer(
                b,
                "body",
                name,
                x0,
                ya,
                yb,
                za,
                zb,
                d - 2 * t - 0.03,
                t,
                front_mat,
                inner_mat,
                handle_mat,
                travel=rng.uniform(0.6, 0.85) * (d - 2 * t),
                handle=handle,
            )
        elif kind == "door":
            hinge = (
                "left" if (ncols == 1 and rng.random() < 0.5) or (ncols > 1 and i < ncols / 2) else "right"
            )
            door(
                b,
                "body",
                name,
                (x0 - t, ya - t / 2, za - t / 2),
                (x0, yb + t / 2, zb + t / 2),
                hinge,
                front_mat,
                handle_mat,
                max_angle=rng.uniform(1.4, 2.2),
                handle=handle,
            )
        else:
            continue
        n += 1
    return b
