"""Seeded colour and texture choices, so objects of a category look varied but plausible."""

from __future__ import annotations

import numpy as np

from mjx_iad.objects.builder import MaterialSpec, ObjectBuilder

WOODS = [(0.62, 0.45, 0.28), (0.45, 0.30, 0.18), (0.78, 0.62, 0.42), (0.35, 0.22, 0.14), (0.70, 0.55, 0.38)]
PAINTS = [
    (0.92, 0.92, 0.90),
    (0.80, 0.82, 0.85),
    (0.30, 0.33, 0.38),
    (0.55, 0.65, 0.72),
    (0.72, 0.30, 0.25),
    (0.35, 0.50, 0.38),
    (0.85, 0.78, 0.60),
    (0.15, 0.15, 0.17),
]
METALS = [(0.75, 0.75, 0.78), (0.55, 0.56, 0.58), (0.82, 0.72, 0.45), (0.25, 0.25, 0.27)]
PLASTICS = [
    (0.95, 0.95, 0.95),
    (0.12, 0.12, 0.13),
    (0.85, 0.20, 0.20),
    (0.20, 0.40, 0.80),
    (0.30, 0.70, 0.45),
    (0.95, 0.75, 0.20),
]


def _pick(rng: np.random.Generator, options) -> tuple[float, float, float]:
    c = np.asarray(options[int(rng.integers(len(options)))], float)
    return tuple(np.clip(c * rng.uniform(0.9, 1.1), 0, 1))


def furniture(b: ObjectBuilder, rng: np.random.Generator) -> tuple[MaterialSpec, ...]:
    """(body, front, inner, handle) materials: wood or painted carcass, contrasting fronts."""
    seed = int(rng.integers(1 << 30))
    if rng.random() < 0.6:
        body = b.material("body", _pick(rng, WOODS), "wood", seed)
    else:
        body = b.material("body", _pick(rng, PAINTS), "noise", seed)
    front = b.material(
        "front", _pick(rng, WOODS + PAINTS), rng.choice(["wood", "noise", "speckle"]), seed + 1
    )
    inner = b.material("inner", _pick(rng, PAINTS), "speckle", seed + 2)
    handle = b.material("handle", _pick(rng, METALS), "metal", seed + 3)
    return body, front, inner, handle


def appliance(b: ObjectBuilder, rng: np.random.Generator) -> tuple[MaterialSpec, ...]:
    """(shell, front, inner, trim) materials: metal or enamel shells, dark glass/plastic trims."""
    seed = int(rng.integers(1 << 30))
    shell = b.material("shell", _pick(rng, METALS + PAINTS[:3]), rng.choice(["metal", "noise"]), seed)
    front = b.material(
        "front", _pick(rng, METALS + PAINTS), rng.choice(["metal", "noise", "speckle"]), seed + 1
    )
    inner = b.material("inner", _pick(rng, PAINTS), "speckle", seed + 2)
    trim = b.material("trim", _pick(rng, PLASTICS[:2] + METALS[3:]), "noise", seed + 3)
    return shell, front, inner, trim


def plastic(b: ObjectBuilder, rng: np.random.Generator, name: str = "plastic") -> MaterialSpec:
    return b.material(
        name, _pick(rng, PLASTICS), rng.choice(["noise", "speckle"]), int(rng.integers(1 << 30))
    )


def metal(b: ObjectBuilder, rng: np.random.Generator, name: str = "metal", options=None) -> MaterialSpec:
    return b.material(
        name, _pick(rng, METALS if options is None else options), "metal", int(rng.integers(1 << 30))
    )


# -- more families (additions) -----------------------------------------------------------------
CERAMICS = [(0.96, 0.96, 0.94), (0.92, 0.90, 0.85), (0.88, 0.90, 0.92), (0.80, 0.84, 0.80)]
FABRICS = [(0.20, 0.25, 0.45), (0.55, 0.15, 0.15), (0.25, 0.25, 0.27), (0.40, 0.45, 0.30), (0.60, 0.50, 0.35)]
GLASSES = [(0.20, 0.26, 0.30), (0.12, 0.14, 0.16), (0.30, 0.40, 0.45), (0.22, 0.30, 0.26)]
CARDBOARDS = [(0.72, 0.56, 0.38), (0.66, 0.50, 0.33), (0.80, 0.68, 0.50), (0.90, 0.88, 0.84)]


def color(rng: np.random.Generator, options) -> tuple[float, float, float]:
    """A colour from ``options`` with a small random brightness change."""
    return _pick(rng, options)


def _seed(rng: np.random.Generator) -> int:
    return int(rng.integers(1 << 30))


def wood(b: ObjectBuilder, rng: np.random.Generator, name: str = "wood") -> MaterialSpec:
    return b.material(name, _pick(rng, WOODS), "wood", _seed(rng))


def paint(b: ObjectBuilder, rng: np.random.Generator, name: str = "paint", options=None) -> MaterialSpec:
    return b.material(
        name, _pick(rng, PAINTS if options is None else options), rng.choice(["noise", "speckle"]), _seed(rng)
    )


def glass(b: ObjectBuilder, rng: np.random.Generator, name: str = "glass") -> MaterialSpec:
    """Dark tinted glass (windows, oven and microwave doors, screens) with reflections for optical flow."""
    return b.material(name, _pick(rng, GLASSES), "glass", _seed(rng))


def ceramic(b: ObjectBuilder, rng: np.random.Generator, name: str = "ceramic") -> MaterialSpec:
    return b.material(name, _pick(rng, CERAMICS), "speckle", _seed(rng))


def fabric(b: ObjectBuilder, rng: np.random.Generator, name: str = "fabric") -> MaterialSpec:
    return b.material(name, _pick(rng, FABRICS), "fabric", _seed(rng), tile=0.3)


def cardboard(b: ObjectBuilder, rng: np.random.Generator, name: str = "cardboard") -> MaterialSpec:
    return b.material(name, _pick(rng, CARDBOARDS), "cardboard", _seed(rng))


def rubber(b: ObjectBuilder, rng: np.random.Generator, name: str = "rubber") -> MaterialSpec:
    return b.material(name, _pick(rng, [(0.10, 0.10, 0.11), (0.22, 0.22, 0.24)]), "noise", _seed(rng))


def accent(b: ObjectBuilder, rng: np.random.Generator, name: str = "accent") -> MaterialSpec:
    """A bright plastic for buttons, knobs and pointers that should stand out."""
    return b.material(name, _pick(rng, PLASTICS), "noise", _seed(rng))
