"""URDF as plain frozen dataclasses: parse, validate, edit (``dataclasses.replace``) and write.

The one URDF model of the project: the converter reads it, the procedural generators and the
anomaly injector write it. Units are the URDF's: metres, radians, kilograms. Origins are the
URDF convention ``T = Trans(xyz) * Rz(yaw) * Ry(pitch) * Rx(roll)``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from converters.errors import InputError

MOVABLE_TYPES = ("revolute", "prismatic", "continuous")
SUPPORTED_TYPES = MOVABLE_TYPES + ("fixed",)
KNOWN_UNSUPPORTED = ("planar", "floating")

Vec3 = tuple[float, float, float]


def rpy_to_matrix(rpy: Vec3) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw -> (3, 3) rotation, R = Rz(y) Ry(p) Rx(r)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class Origin:
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform child-frame -> parent-frame."""
        t = np.eye(4)
        t[:3, :3] = rpy_to_matrix(self.rpy)
        t[:3, 3] = self.xyz
        return t


@dataclass(frozen=True)
class Geometry:
    """One URDF geometry. ``kind`` is mesh, box, cylinder or sphere."""

    kind: str
    filename: str | None = None  # mesh path as written in the URDF
    scale: Vec3 = (1.0, 1.0, 1.0)
    size: Vec3 | None = None  # box full extents (m)
    radius: float | None = None
    length: float | None = None


@dataclass(frozen=True)
class Material:
    name: str
    rgba: tuple[float, float, float, float] | None = None
    texture: str | None = None


@dataclass(frozen=True)
class Visual:
    geometry: Geometry
    origin: Origin = Origin()
    name: str | None = None
    material: str | None = None  # name of a robot-level or inline material


@dataclass(frozen=True)
class Collision:
    geometry: Geometry
    origin: Origin = Origin()
    name: str | None = None


@dataclass(frozen=True)
class Inertial:
    mass: float
    inertia: tuple[float, float, float, float, float, float]  # ixx ixy ixz iyy iyz izz
    origin: Origin = Origin()


@dataclass(frozen=True)
class Link:
    name: str
    visuals: tuple[Visual, ...] = ()
    collisions: tuple[Collision, ...] = ()
    inertial: Inertial | None = None

    @property
    def is_empty(self) -> bool:
        return not self.visuals and not self.collisions and self.inertial is None


@dataclass(frozen=True)
class Limit:
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None


@dataclass(frozen=True)
class Dynamics:
    damping: float = 0.0
    friction: float = 0.0


@dataclass(frozen=True)
class Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: Origin = Origin()
    axis: Vec3 = (1.0, 0.0, 0.0)
    limit: Limit | None = None
    dynamics: Dynamics | None = None

    @property
    def movable(self) -> bool:
        return self.type in MOVABLE_TYPES

    @property
    def unit_axis(self) -> np.ndarray:
        a = np.asarray(self.axis, dtype=float)
        return a / np.linalg.norm(a)

    @property
    def range(self) -> tuple[float, float] | None:
        """(lower, upper) in radians or metres; None for continuous (unlimited) joints."""
        if self.type == "continuous" or self.limit is None:
            return None
        return (self.limit.lower or 0.0, self.limit.upper or 0.0)


@dataclass(frozen=True)
class Robot:
    name: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    materials: tuple[Material, ...] = ()
    source: str | None = field(default=None, compare=False)  # file it was read from (for messages)

    # --- tree queries -------------------------------------------------------------------------
    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(name)

    def joint(self, name: str) -> Joint:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(name)

    @property
    def root(self) -> str:
        children = {j.child for j in self.joints}
        roots = [link.name for link in self.links if link.name not in children]
        return roots[0]

    def parent_joint(self, link: str) -> Joint | None:
        for j in self.joints:
            if j.child == link:
                return j
        return None

    def child_joints(self, link: str) -> list[Joint]:
        return [j for j in self.joints if j.parent == link]

    def material(self, name: str) -> Material | None:
        for m in self.materials:
            if m.name == name:
                return m
        return None

    def topological_links(self) -> list[str]:
        """Links in depth-first order from the root (parents before children)."""
        order, stack = [], [self.root]
        while stack:
            name = stack.pop()
            order.append(name)
            stack.extend(reversed([j.child for j in self.child_joints(name)]))
        return order

    def replace_joint(self, name: str, **changes) -> Robot:
        return replace(
            self, joints=tuple(replace(j, **changes) if j.name == name else j for j in self.joints)
        )

    def replace_link(self, name: str, **changes) -> Robot:
        return replace(self, links=tuple(replace(l, **changes) if l.name == name else l for l in self.links))


# ---------------------------------------------------------------------------------------------
# Parsing
# ---------------------------------------------------------------------------------------------


def _floats(text: str | None, n: int, path, element: str, attr: str, default=None) -> tuple[float, ...]:
    if text is None:
        if default is None:
            raise InputError(
                path, element, f"missing attribute '{attr}'", f'add {attr}="..." with {n} numbers'
            )
        return tuple(default)
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        raise InputError(
            path,
            element,
            f'{attr}="{text}" is not a list of numbers',
            f"write {n} numbers separated by spaces",
        ) from None
    if len(values) != n:
        raise InputError(path, element, f'{attr}="{text}" has {len(values)} numbers, expected {n}')
    if not all(math.isfinite(v) for v in values):
        raise InputError(
            path, element, f'{attr}="{text}" is not finite', "replace nan/inf with a finite number"
        )
    return values


def _float(text: str | None, path, element: str, attr: str, default: float | None = None) -> float | None:
    if text is None:
        return default
    try:
        value = float(text)
    except ValueError:
        raise InputError(path, element, f'{attr}="{text}" is not a number') from None
    if not math.isfinite(value):
        raise InputError(
            path,
            element,
            f'{attr}="{text}" is not finite',
            'use a finite limit, or type="continuous" for an unlimited hinge',
        )
    return value


def _origin(el: ET.Element | None, path, element: str) -> Origin:
    if el is None:
        return Origin()
    return Origin(
        xyz=_floats(el.get("xyz"), 3, path, element + "/origin", "xyz", (0.0, 0.0, 0.0)),
        rpy=_floats(el.get("rpy"), 3, path, element + "/origin", "rpy", (0.0, 0.0, 0.0)),
    )


def _geometry(el: ET.Element | None, path, element: str) -> Geometry:
    if el is None or len(el) == 0:
        raise InputError(
            path, element, "has no <geometry> child", "add <geometry><mesh filename=.../></geometry>"
        )
    g = el[0]
    where = f"{element}/geometry/{g.tag}"
    if g.tag == "mesh":
        filename = g.get("filename")
        if not filename:
            raise InputError(path, where, "mesh without filename")
        return Geometry(
            "mesh", filename=filename, scale=_floats(g.get("scale"), 3, path, where, "scale", (1, 1, 1))
        )
    if g.tag == "box":
        return Geometry("box", size=_floats(g.get("size"), 3, path, where, "size"))
    if g.tag == "cylinder":
        return Geometry(
            "cylinder",
            radius=_float(g.get("radius"), path, where, "radius"),
            length=_float(g.get("length"), path, where, "length"),
        )
    if g.tag == "sphere":
        return Geometry("sphere", radius=_float(g.get("radius"), path, where, "radius"))
    raise InputError(path, where, f"unknown geometry <{g.tag}>", "use mesh, box, cylinder or sphere")


def _material(el: ET.Element, path, element: str) -> Material:
    color = el.find("color")
    texture = el.find("texture")
    rgba = None
    if color is not None:
        rgba = _floats(color.get("rgba"), 4, path, element + "/color", "rgba")
    return Material(
        name=el.get("name", ""),
        rgba=rgba,
        texture=texture.get("filename") if texture is not None else None,
    )


def parse_urdf(path: str | Path) -> Robot:
    """Read and validate a URDF file. Raises :class:`InputError` naming the element on bad input."""
    path = Path(path)
    try:
        tree = ET.parse(path)
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except ET.ParseError as e:
        line, col = e.position
        raise InputError(
            path,
            f"line {line}, column {col}",
            f"malformed XML ({e.msg if hasattr(e, 'msg') else e})",
            "fix the XML syntax",
        ) from None
    root = tree.getroot()
    if root.tag != "robot":
        raise InputError(
            path, f"<{root.tag}>", "root element is not <robot>", "a URDF starts with <robot name=...>"
        )

    materials = [_material(m, path, f'<material name="{m.get("name")}">') for m in root.findall("material")]
    links = []
    for lel in root.findall("link"):
        name = lel.get("name")
        if not name:
            raise InputError(path, "<link>", "link without a name")
        where = f'<link name="{name}">'
        visuals = []
        for i, v in enumerate(lel.findall("visual")):
            vw = f"{where}/visual[{i}]"
            mat = v.find("material")
            mat_name = None
            if mat is not None:
                mat_name = mat.get("name") or f"{name}_visual{i}"
                if mat.find("color") is not None or mat.find("texture") is not None:
                    materials.append(replace(_material(mat, path, vw + "/material"), name=mat_name))
            visuals.append(
                Visual(
                    _geometry(v.find("geometry"), path, vw),
                    _origin(v.find("origin"), path, vw),
                    v.get("name"),
                    mat_name,
                )
            )
        collisions = [
            Collision(
                _geometry(c.find("geometry"), path, f"{where}/collision[{i}]"),
                _origin(c.find("origin"), path, f"{where}/collision[{i}]"),
                c.get("name"),
            )
            for i, c in enumerate(lel.findall("collision"))
        ]
        inertial = None
        iel = lel.find("inertial")
        if iel is not None:
            mel, tel = iel.find("mass"), iel.find("inertia")
            mass = _float(
                mel.get("value") if mel is not None else None, path, where + "/inertial/mass", "value"
            )
            if mass is None or mass <= 0:
                raise InputError(
                    path,
                    where + "/inertial/mass",
                    f"mass must be positive, got {mass}",
                    "remove <inertial> to have it computed from the meshes",
                )
            keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
            inertia = tuple(
                _float(tel.get(k) if tel is not None else None, path, where + "/inertial/inertia", k, 0.0)
                for k in keys
            )
            inertial = Inertial(mass, inertia, _origin(iel.find("origin"), path, where + "/inertial"))
        links.append(Link(name, tuple(visuals), tuple(collisions), inertial))

    joints = []
    for jel in root.findall("joint"):
        name = jel.get("name") or "?"
        where = f'<joint name="{name}">'
        jtype = jel.get("type")
        if jtype in KNOWN_UNSUPPORTED:
            raise InputError(
                path,
                where,
                f"joint type '{jtype}' is not supported",
                "PartNet-IAD parts are 1-DoF: use revolute, prismatic, continuous or fixed",
            )
        if jtype not in SUPPORTED_TYPES:
            raise InputError(
                path, where, f"unknown joint type '{jtype}'", "use revolute, prismatic, continuous or fixed"
            )
        pel, cel = jel.find("parent"), jel.find("child")
        if pel is None or cel is None or not pel.get("link") or not cel.get("link"):
            raise InputError(path, where, "needs <parent link=.../> and <child link=.../>")
        axis = (1.0, 0.0, 0.0)
        ael = jel.find("axis")
        if ael is not None:
            axis = _floats(ael.get("xyz"), 3, path, where + "/axis", "xyz")
        if jtype != "fixed" and float(np.linalg.norm(axis)) < 1e-9:
            raise InputError(
                path, where + "/axis", f"axis {axis} has zero length", "give a non-zero direction"
            )
        limit = None
        lel = jel.find("limit")
        if lel is not None:
            limit = Limit(
                lower=_float(lel.get("lower"), path, where + "/limit", "lower", 0.0),
                upper=_float(lel.get("upper"), path, where + "/limit", "upper", 0.0),
                effort=_float(lel.get("effort"), path, where + "/limit", "effort"),
                velocity=_float(lel.get("velocity"), path, where + "/limit", "velocity"),
            )
            if jtype in ("revolute", "prismatic") and limit.lower > limit.upper:
                raise InputError(
                    path,
                    where + "/limit",
                    f"lower {limit.lower} > upper {limit.upper}",
                    "swap the two values",
                )
        elif jtype in ("revolute", "prismatic"):
            raise InputError(
                path,
                where,
                f"{jtype} joint without <limit>",
                'add <limit lower=.. upper=../>, or use type="continuous" for an unlimited hinge',
            )
        dynamics = None
        del_ = jel.find("dynamics")
        if del_ is not None:
            dynamics = Dynamics(
                damping=_float(del_.get("damping"), path, where + "/dynamics", "damping", 0.0),
                friction=_float(del_.get("friction"), path, where + "/dynamics", "friction", 0.0),
            )
        joints.append(
            Joint(
                name,
                jtype,
                pel.get("link"),
                cel.get("link"),
                _origin(jel.find("origin"), path, where),
                axis,
                limit,
                dynamics,
            )
        )

    robot = Robot(
        root.get("name", path.stem), tuple(links), tuple(joints), tuple(materials), source=str(path)
    )
    validate_tree(robot, path)
    return robot


def validate_tree(robot: Robot, path=None) -> None:
    """One root, every joint's links exist, each link has at most one parent, no cycles."""
    names = [link.name for link in robot.links]
    if not names:
        raise InputError(path, "<robot>", "has no <link>")
    seen = set()
    for n in names:
        if n in seen:
            raise InputError(
                path, f'<link name="{n}">', "link name is used twice", "give every link a unique name"
            )
        seen.add(n)
    parents: dict[str, str] = {}
    jnames = set()
    for j in robot.joints:
        where = f'<joint name="{j.name}">'
        if j.name in jnames:
            raise InputError(path, where, "joint name is used twice", "give every joint a unique name")
        jnames.add(j.name)
        for role, link in (("parent", j.parent), ("child", j.child)):
            if link not in seen:
                raise InputError(
                    path, where, f"{role} link '{link}' does not exist", "add the <link> or fix the name"
                )
        if j.child in parents:
            raise InputError(path, where, f"link '{j.child}' has two parent joints", "a URDF must be a tree")
        parents[j.child] = j.parent
    roots = [n for n in names if n not in parents]
    if len(roots) != 1:
        raise InputError(
            path,
            "<robot>",
            f"expected one root link, found {len(roots)}: {roots[:5]}",
            "connect every link to the tree with a joint",
        )
    for n in names:  # cycle check: walking up must reach the root
        steps, cur = 0, n
        while cur in parents:
            cur = parents[cur]
            steps += 1
            if steps > len(names):
                raise InputError(path, f'<link name="{n}">', "joint cycle", "a URDF must be a tree")


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def _num(v) -> str:
    v = float(v)
    return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)


def _fmt(values) -> str:
    """Shortest round-trip text for numbers: the written URDF reads back to the same floats."""
    return " ".join(_num(v) for v in values)


def _origin_el(parent: ET.Element, origin: Origin) -> None:
    if origin != Origin():
        ET.SubElement(parent, "origin", xyz=_fmt(origin.xyz), rpy=_fmt(origin.rpy))


def _geometry_el(parent: ET.Element, g: Geometry) -> None:
    gel = ET.SubElement(parent, "geometry")
    if g.kind == "mesh":
        attrs = {"filename": g.filename}
        if tuple(g.scale) != (1.0, 1.0, 1.0):
            attrs["scale"] = _fmt(g.scale)
        ET.SubElement(gel, "mesh", **attrs)
    elif g.kind == "box":
        ET.SubElement(gel, "box", size=_fmt(g.size))
    elif g.kind == "cylinder":
        ET.SubElement(gel, "cylinder", radius=_fmt([g.radius]), length=_fmt([g.length]))
    elif g.kind == "sphere":
        ET.SubElement(gel, "sphere", radius=_fmt([g.radius]))


def to_xml(robot: Robot) -> str:
    """Serialise deterministically (same robot -> same bytes)."""
    rel = ET.Element("robot", name=robot.name)
    for m in robot.materials:
        mel = ET.SubElement(rel, "material", name=m.name)
        if m.rgba is not None:
            ET.SubElement(mel, "color", rgba=_fmt(m.rgba))
        if m.texture is not None:
            ET.SubElement(mel, "texture", filename=m.texture)
    for link in robot.links:
        lel = ET.SubElement(rel, "link", name=link.name)
        if link.inertial is not None:
            iel = ET.SubElement(lel, "inertial")
            _origin_el(iel, link.inertial.origin)
            ET.SubElement(iel, "mass", value=_fmt([link.inertial.mass]))
            ET.SubElement(
                iel,
                "inertia",
                **dict(
                    zip(
                        ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"),
                        (_fmt([v]) for v in link.inertial.inertia),
                        strict=True,
                    )
                ),
            )
        for v in link.visuals:
            vel = ET.SubElement(lel, "visual", **({"name": v.name} if v.name else {}))
            _origin_el(vel, v.origin)
            _geometry_el(vel, v.geometry)
            if v.material:
                ET.SubElement(vel, "material", name=v.material)
        for c in link.collisions:
            cel = ET.SubElement(lel, "collision", **({"name": c.name} if c.name else {}))
            _origin_el(cel, c.origin)
            _geometry_el(cel, c.geometry)
    for j in robot.joints:
        jel = ET.SubElement(rel, "joint", name=j.name, type=j.type)
        _origin_el(jel, j.origin)
        if j.type != "fixed":
            ET.SubElement(jel, "axis", xyz=_fmt(j.axis))
        ET.SubElement(jel, "parent", link=j.parent)
        ET.SubElement(jel, "child", link=j.child)
        if j.limit is not None and j.type != "fixed":
            attrs = {"lower": _fmt([j.limit.lower or 0.0]), "upper": _fmt([j.limit.upper or 0.0])}
            for key in ("effort", "velocity"):
                if getattr(j.limit, key) is not None:
                    attrs[key] = _fmt([getattr(j.limit, key)])
            ET.SubElement(jel, "limit", **attrs)
        if j.dynamics is not None:
            ET.SubElement(
                jel, "dynamics", damping=_fmt([j.dynamics.damping]), friction=_fmt([j.dynamics.friction])
            )
    ET.indent(rel, space="  ")
    return '<?xml version="1.0" ?>\n' + ET.tostring(rel, encoding="unicode") + "\n"


def write_urdf(robot: Robot, path: str | Path) -> None:
    Path(path).write_text(to_xml(robot))
