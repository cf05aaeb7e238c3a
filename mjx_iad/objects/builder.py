"""Build PartNet-Mobility-style object folders from primitives.

A generator describes an object in a Z-up world frame (metres, front facing -x, so a camera at
azimuth 180 deg sees the front) as links made of textured primitives and joints between them.
:meth:`ObjectBuilder.write` emits exactly what a PartNet-Mobility folder holds, so procedural objects
take the same converter path as real ones:

- ``mobility.urdf``: an empty ``base`` link, a fixed joint base -> body with rpy (pi/2, 0, -pi/2)
  (PartNet meshes are Y-up), link frames at joint anchors, visual origins = -anchor;
- ``textured_objs/<link>.obj`` + ``.mtl`` (one ``usemtl`` group per material) + PNG textures;
- ``meta.json`` (``model_cat``), ``semantics.txt`` (``link kind label``).

Everything is deterministic: the same calls give byte-identical files.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from converters.urdf import Collision, Dynamics, Geometry, Joint, Limit, Link, Origin, Robot, Visual, to_xml

# PartNet-Mobility's root joint turns Y-up meshes Z-up: world = R_ROOT @ mesh.
ROOT_RPY = (math.pi / 2, 0.0, -math.pi / 2)
_R_ROOT = Origin(rpy=ROOT_RPY).matrix()[:3, :3]
_R_ROOT_INV = _R_ROOT.T

KIND = {"revolute": "hinge", "continuous": "hinge", "prismatic": "slider"}


def _clean(v: np.ndarray) -> np.ndarray:
    """Round away float noise from the fixed root rotation (1e-17 instead of 0) for readable URDFs."""
    return np.round(np.asarray(v, float), 10) + 0.0


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


# ---------------------------------------------------------------------------------------------
# Textures
# ---------------------------------------------------------------------------------------------


def _smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Tileable value noise in [0, 1], (size, size)."""
    grid = rng.random((cells, cells))
    x = np.arange(size) * cells / size
    i0 = np.floor(x).astype(int)
    f = x - i0
    f = f * f * (3 - 2 * f)
    i1 = (i0 + 1) % cells
    rows = grid[i0][:, i0] * (1 - f)[None] + grid[i0][:, i1] * f[None]
    rows1 = grid[i1][:, i0] * (1 - f)[None] + grid[i1][:, i1] * f[None]
    return rows * (1 - f)[:, None] + rows1 * f[:, None]


def make_texture(kind: str, rgb: tuple[float, float, float], seed: int, size: int = 128) -> bytes:
    """A PNG texture with enough structure for optical flow: wood grain, speckle, brushed metal or plain noise."""
    rng = np.random.default_rng(seed)
    base = np.asarray(rgb, dtype=np.float64)
    n1 = _smooth_noise(rng, size, 8)
    n2 = _smooth_noise(rng, size, 32)
    if kind == "wood":
        y = np.arange(size)[:, None] / size
        rings = np.sin(2 * math.pi * (6 * y + 1.5 * n1)) * 0.5 + 0.5
        shade = 0.75 + 0.25 * rings + 0.1 * (n2 - 0.5)
    elif kind == "metal":
        streak = _smooth_noise(rng, size, 64).mean(axis=0, keepdims=True)
        shade = 0.85 + 0.2 * (streak - 0.5) + 0.08 * (n2 - 0.5)
    elif kind == "speckle":
        dots = (rng.random((size, size)) > 0.97).astype(float)
        shade = 0.9 + 0.15 * (n1 - 0.5) - 0.35 * dots
    elif kind == "fabric":  # woven threads
        yy, xx = np.mgrid[0:size, 0:size]
        weave = 0.5 + 0.5 * np.sin(2 * math.pi * xx / 4) * np.sin(2 * math.pi * yy / 4)
        shade = 0.78 + 0.18 * weave + 0.2 * (n1 - 0.5) + 0.06 * (rng.random((size, size)) - 0.5)
    elif kind == "glass":  # dark, with soft diagonal reflections
        yy, xx = np.mgrid[0:size, 0:size] / size
        streak = np.sin(2 * math.pi * (2 * (xx + yy) + 0.6 * n1)) * 0.5 + 0.5
        shade = 0.7 + 0.35 * streak**4 + 0.15 * (n2 - 0.5)
    elif kind == "cardboard":  # fibres and stains
        fibre = _smooth_noise(rng, size, 64).mean(axis=1, keepdims=True)
        shade = 0.82 + 0.25 * (fibre - 0.5) + 0.25 * (n1 - 0.5) + 0.1 * (n2 - 0.5)
    else:  # "noise"
        shade = 0.8 + 0.25 * (n1 - 0.5) + 0.2 * (n2 - 0.5)
    img = np.clip(base[None, None, :] * shade[..., None], 0, 1)
    buf = io.BytesIO()
    Image.fromarray((img * 255).round().astype(np.uint8), "RGB").save(buf, format="PNG", compress_level=6)
    return buf.getvalue()


@dataclass(frozen=True)
class MaterialSpec:
    name: str
    rgb: tuple[float, float, float]
    texture: str | None = None  # wood | metal | speckle | noise | fabric | glass | cardboard | None (plain)
    seed: int = 0
    tile: float = 0.5  # metres of surface per texture repeat


# ---------------------------------------------------------------------------------------------
# Primitive meshes (world frame, outward normals, per-face planar UVs in metres / tile)
# ---------------------------------------------------------------------------------------------


@dataclass
class Piece:
    material: str
    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray  # (F, 3)
    uv: np.ndarray  # (V, 2)


def _planar_uv(points: np.ndarray, normal: np.ndarray, tile: float) -> np.ndarray:
    k = int(np.argmax(np.abs(normal)))
    a, b = [i for i in range(3) if i != k]
    return np.stack([points[:, a], points[:, b]], axis=1) / tile


def box_piece(center, size, material: MaterialSpec, rot: np.ndarray | None = None) -> Piece:
    """Axis-aligned box of full extents ``size`` (optionally rotated by ``rot`` about its centre)."""
    center, half = np.asarray(center, float), np.asarray(size, float) / 2
    rot = np.eye(3) if rot is None else np.asarray(rot, float)
    verts, faces, uvs = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            u, v = [i for i in range(3) if i != axis]
            if np.cross(np.eye(3)[u], np.eye(3)[v]) @ n < 0:
                u, v = v, u  # counter-clockwise seen from outside
            corners = []
            for cu, cv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = n * half
                p[u] = cu * half[u]
                p[v] = cv * half[v]
                corners.append(p)
            corners = np.array(corners) @ rot.T + center
            base = len(verts) * 4
            verts.append(corners)
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
            uvs.append(_planar_uv(corners, rot @ n, material.tile))
    return Piece(material.name, np.concatenate(verts), np.array(faces), np.concatenate(uvs))


def cylinder_piece(
    center,
    radius: float,
    height: float,
    material: MaterialSpec,
    axis: str | np.ndarray = "z",
    segments: int = 20,
) -> Piece:
    """Closed cylinder along ``axis`` ('x', 'y', 'z' or a unit vector) centred at ``center``."""
    if isinstance(axis, str):
        axis = np.eye(3)["xyz".index(axis)]
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    ref = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    center = np.asarray(center, float)
    ang = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2  # (S, 3)
    bottom = center - axis * height / 2 + radius * ring
    top = center + axis * height / 2 + radius * ring
    verts = np.concatenate([bottom, top, [center - axis * height / 2], [center + axis * height / 2]])
    s = segments
    faces = []
    for i in range(s):
        j = (i + 1) % s
        faces += [[i, j, s + j], [i, s + j, s + i]]  # side, outward
        faces += [[2 * s, j, i], [2 * s + 1, s + i, s + j]]  # caps
    arc = np.concatenate([ang, ang, [0, 0]]) * radius
    h = np.concatenate([np.full(s, -height / 2), np.full(s, height / 2), [0, 0]])
    uv = np.stack([arc, h], axis=1) / material.tile
    return Piece(material.name, verts, np.array(faces), uv)


# ---------------------------------------------------------------------------------------------
# Object description
# ---------------------------------------------------------------------------------------------


@dataclass
class LinkSpec:
    name: str
    label: str  # semantic label, e.g. drawer, rotation_door, furniture_body
    pieces: list[Piece] = field(default_factory=list)


@dataclass
class JointSpec:
    name: str
    type: str  # revolute | prismatic | continuous | fixed
    parent: str
    child: str
    anchor: np.ndarray  # (3,) world point on the axis (metres)
    axis: np.ndarray  # (3,) world direction
    lower: float = 0.0
    upper: float = 0.0
    damping: float | None = None


class ObjectBuilder:
    """Accumulate links (world-frame geometry at rest) and joints, then :meth:`write` a folder."""

    def __init__(self, name: str, category: str):
        self.name, self.category = name, category
        self.materials: dict[str, MaterialSpec] = {}
        self.links: dict[str, LinkSpec] = {}
        self.joints: list[JointSpec] = []

    # -- materials and geometry ----------------------------------------------------------------
    def material(
        self, name: str, rgb, texture: str | None = None, seed: int = 0, tile: float = 0.5
    ) -> MaterialSpec:
        spec = MaterialSpec(name, tuple(float(c) for c in rgb), texture, seed, tile)
        self.materials[name] = spec
        return spec

    def link(self, name: str, label: str) -> LinkSpec:
        if name in self.links:
            raise ValueError(f"link {name} defined twice")
        self.links[name] = LinkSpec(name, label)
        return self.links[name]

    def box(self, link: str, center, size, material: MaterialSpec, rot=None) -> None:
        self.links[link].pieces.append(box_piece(center, size, material, rot))

    def cylinder(
        self, link: str, center, radius, height, material: MaterialSpec, axis="z", segments=20
    ) -> None:
        self.links[link].pieces.append(cylinder_piece(center, radius, height, material, axis, segments))

    def add(self, link: str, piece: Piece) -> Piece:
        """Append a ready-made :class:`Piece` (e.g. from :func:`lathe_piece`) to ``link``."""
        self.links[link].pieces.append(piece)
        return piece

    def lathe(
        self,
        link: str,
        center,
        profile,
        material: MaterialSpec,
        segments: int = 24,
        scale=(1.0, 1.0),
        rot=None,
        arc: float = 2 * math.pi,
    ) -> Piece:
        return self.add(link, lathe_piece(center, profile, material, segments, scale, rot, arc))

    def prism(self, link: str, center, polygon, height: float, material: MaterialSpec, rot=None) -> Piece:
        return self.add(link, prism_piece(center, polygon, height, material, rot))

    def tube(
        self,
        link: str,
        points,
        radius: float,
        material: MaterialSpec,
        segments: int = 10,
        caps: bool = True,
        end_radius: float | None = None,
    ) -> Piece:
        return self.add(link, tube_piece(points, radius, material, segments, caps, end_radius))

    def transform(self, rot, translate=(0.0, 0.0, 0.0)) -> None:
        """Move everything built so far: world points p -> rot @ p + translate, joints included.

        ``rot`` may be a reflection (det -1, e.g. ``diag(1, -1, 1)`` to swap left and right): triangles
        are then re-wound to keep facing outward and hinge axes flipped so positive angles still open.
        """
        rot, t = np.asarray(rot, float), np.asarray(translate, float)
        det = float(np.sign(np.linalg.det(rot)))
        for lk in self.links.values():
            for p in lk.pieces:
                p.vertices = p.vertices @ rot.T + t
                if det < 0:
                    p.faces = p.faces[:, ::-1].copy()
        for j in self.joints:
            j.anchor = rot @ j.anchor + t
            j.axis = rot @ j.axis * (det if j.type in ("revolute", "continuous") else 1.0)

    # -- joints ---------------------------------------------------------------------------------
    def joint(
        self,
        type: str,
        parent: str,
        child: str,
        anchor=(0, 0, 0),
        axis=(0, 0, 1),
        lower=0.0,
        upper=0.0,
        damping: float | None = None,
    ) -> JointSpec:
        j = JointSpec(
            f"joint_{len(self.joints)}",
            type,
            parent,
            child,
            np.asarray(anchor, float),
            np.asarray(axis, float) / np.linalg.norm(axis),
            float(lower),
            float(upper),
            damping,
        )
        self.joints.append(j)
        return j

    # -- output ---------------------------------------------------------------------------------
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate([p.vertices for lk in self.links.values() for p in lk.pieces])
        return pts.min(axis=0), pts.max(axis=0)

    def robot(self) -> Robot:
        """The URDF in PartNet-Mobility form (Y-up link frames under a rotated root)."""
        names = list(self.links)
        child_of = {j.child: j for j in self.joints}
        roots = [n for n in names if n not in child_of]
        if len(roots) != 1:
            raise ValueError(f"{self.name}: expected one body link, got {roots}")
        anchor_mesh = {roots[0]: np.zeros(3)}  # each link frame's origin, in mesh (Y-up) coordinates
        for j in self.joints:
            anchor_mesh[j.child] = _clean(_R_ROOT_INV @ j.anchor)
        links = [Link("base")]
        for n in names:
            offset = tuple(float(-x) for x in anchor_mesh[n])
            geom = Geometry("mesh", filename=f"textured_objs/{n}.obj")
            links.append(
                Link(
                    n,
                    visuals=(Visual(geom, Origin(xyz=offset), name=n),),
                    collisions=(Collision(geom, Origin(xyz=offset)),),
                )
            )
        joints = [Joint(f"joint_{len(self.joints)}", "fixed", "base", roots[0], Origin(rpy=ROOT_RPY))]
        for j in self.joints:
            rel = anchor_mesh[j.child] - anchor_mesh[j.parent]
            limit = None if j.type in ("fixed", "continuous") else Limit(j.lower, j.upper, 100.0, 10.0)
            dyn = Dynamics(damping=j.damping) if j.damping is not None else None
            joints.append(
                Joint(
                    j.name,
                    j.type,
                    j.parent,
                    j.child,
                    Origin(xyz=tuple(float(x) for x in rel)),
                    tuple(float(x) for x in _clean(_R_ROOT_INV @ j.axis)),
                    limit,
                    dyn,
                )
            )
        return Robot(f"{self.category}_{self.name}", tuple(links), tuple(joints))

    def semantics(self) -> str:
        child_of = {j.child: j for j in self.joints}
        lines = []
        for n, lk in self.links.items():
            j = child_of.get(n)
            kind = "free" if j is None else KIND.get(j.type, "static")
            lines.append(f"{n} {kind} {lk.label}")
        return "\n".join(lines) + "\n"

    def write(self, outdir: str | Path) -> Path:
        out = Path(outdir)
        (out / "textured_objs").mkdir(parents=True, exist_ok=True)
        (out / "images").mkdir(exist_ok=True)
        for spec in self.materials.values():
            if spec.texture:
                png = make_texture(spec.texture, spec.rgb, spec.seed)
                (out / "images" / f"{spec.name}.png").write_bytes(png)
        for n, lk in self.links.items():
            _write_link_obj(out / "textured_objs", n, lk.pieces, self.materials)
        (out / "mobility.urdf").write_text(to_xml(self.robot()))
        (out / "meta.json").write_text(
            json.dumps(
                {"model_cat": self.category, "model_id": self.name, "generator": "mjx_iad.objects"}, indent=1
            )
            + "\n"
        )
        (out / "semantics.txt").write_text(self.semantics())
        return out


def _write_link_obj(folder: Path, name: str, pieces: list[Piece], materials: dict[str, MaterialSpec]) -> None:
    """One OBJ per link, Y-up mesh coordinates, one ``usemtl`` group per material."""
    lines = [f"mtllib {name}.mtl"]
    mtl = []
    used = []
    voff = 0
    by_mat: dict[str, list[Piece]] = {}
    for p in pieces:
        by_mat.setdefault(p.material, []).append(p)
    for mat, group in by_mat.items():
        used.append(mat)
        lines.append(f"usemtl {mat}")
        for p in group:
            v = p.vertices @ _R_ROOT_INV.T  # world (Z-up) -> mesh (Y-up)
            lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
            lines += [f"vt {a:.5f} {b:.5f}" for a, b in p.uv]
            lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in p.faces + 1 + voff]
            voff += len(v)
    for mat in used:
        spec = materials[mat]
        r, g, b = (1.0, 1.0, 1.0) if spec.texture else spec.rgb
        mtl += [f"newmtl {mat}", f"Kd {r:.4f} {g:.4f} {b:.4f}", "Ks 0.05 0.05 0.05", "d 1"]
        if spec.texture:
            mtl.append(f"map_Kd ../images/{mat}.png")
        mtl.append("")
    (folder / f"{name}.obj").write_text("\n".join(lines) + "\n")
    (folder / f"{name}.mtl").write_text("\n".join(mtl))


# ---------------------------------------------------------------------------------------------
# More primitive meshes (additions): revolved profiles, extruded polygons, swept tubes
# ---------------------------------------------------------------------------------------------


def lathe_piece(
    center,
    profile,
    material: MaterialSpec,
    segments: int = 24,
    scale=(1.0, 1.0),
    rot=None,
    arc: float = 2 * math.pi,
) -> Piece:
    """A surface of revolution: ``profile`` is a list of (r, h) points revolved about the local z axis.

    Walk the profile counter-clockwise around the solid's cross-section in the (r, h) plane (solid on
    the left, e.g. up the outside of a cup, down the inside, in across the floor) and the triangles
    face outward. Points with r = 0 close the surface with a triangle fan. ``scale`` stretches the
    local x / y radii (an elliptical bowl), ``rot`` turns local z onto another axis, ``arc`` < 2 pi
    revolves only part way (the cut faces are left open). UVs: arc length x profile length / tile.
    """
    prof = np.asarray(profile, float)
    ncol = segments + 1  # the seam column is duplicated so UVs do not wrap
    ang = np.linspace(0.0, arc, ncol)
    cos, sin = np.cos(ang), np.sin(ang)
    sx, sy = float(scale[0]), float(scale[1])
    seg_len = np.linalg.norm(np.diff(prof, axis=0), axis=1)
    vcoord = np.concatenate([[0.0], np.cumsum(seg_len)])
    rmax = max(float(prof[:, 0].max()), 1e-6)
    verts, uvs, faces = [], [], []
    ring_start = []
    for (r, h), v in zip(prof, vcoord, strict=True):
        ring_start.append(len(verts))
        if r <= 1e-9:  # one pole vertex
            verts.append((0.0, 0.0, h))
            uvs.append((0.5 * arc * rmax, v))
        else:
            for c, s, a in zip(cos, sin, ang, strict=True):
                verts.append((sx * r * c, sy * r * s, h))
                uvs.append((a * rmax, v))
    for i in range(len(prof) - 1):
        pole_a, pole_b = prof[i, 0] <= 1e-9, prof[i + 1, 0] <= 1e-9
        a0, b0 = ring_start[i], ring_start[i + 1]
        for j in range(segments):
            if pole_a and pole_b:
                break
            if pole_a:
                faces.append((a0, b0 + j + 1, b0 + j))
            elif pole_b:
                faces.append((a0 + j, a0 + j + 1, b0))
            else:
                faces += [(a0 + j, a0 + j + 1, b0 + j + 1), (a0 + j, b0 + j + 1, b0 + j)]
    rot_m = np.eye(3) if rot is None else np.asarray(rot, float)
    v = np.asarray(verts, float) @ rot_m.T + np.asarray(center, float)
    return Piece(material.name, v, np.asarray(faces, int), np.asarray(uvs, float) / material.tile)


def prism_piece(center, polygon, height: float, material: MaterialSpec, rot=None) -> Piece:
    """A convex polygon (local x, y; counter-clockwise) extruded along local z over ``height``, centred."""
    poly = np.asarray(polygon, float)
    n = len(poly)
    if np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]) < 0:
        poly = poly[::-1]  # make it counter-clockwise
    h = height / 2
    verts, faces, uvs = [], [], []
    rot_m = np.eye(3) if rot is None else np.asarray(rot, float)
    for z, flip in ((-h, True), (h, False)):  # caps: fans
        base = len(verts)
        pts = np.column_stack([poly, np.full(n, z)])
        verts += list(pts)
        uvs += list(poly / material.tile)
        for k in range(1, n - 1):
            faces.append((base, base + k + 1, base + k) if flip else (base, base + k, base + k + 1))
    perim = 0.0
    for k in range(n):  # sides: one quad each (flat shaded)
        p, q = poly[k], poly[(k + 1) % n]
        length = float(np.linalg.norm(q - p))
        base = len(verts)
        verts += [(*p, -h), (*q, -h), (*q, h), (*p, h)]
        uvs += [(perim, -h), (perim + length, -h), (perim + length, h), (perim, h)]
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        perim += length
    v = np.asarray(verts, float) @ rot_m.T + np.asarray(center, float)
    uv = np.asarray(uvs, float)
    uv[2 * n :] /= material.tile
    return Piece(material.name, v, np.asarray(faces, int), uv)


def rounded_rect(width: float, height: float, radius: float, corner_segments: int = 4) -> np.ndarray:
    """(N, 2) counter-clockwise outline of a ``width`` x ``height`` rectangle with rounded corners."""
    radius = min(radius, 0.5 * min(width, height) - 1e-6)
    if radius <= 1e-6:
        w, h = width / 2, height / 2
        return np.array([(-w, -h), (w, -h), (w, h), (-w, h)])
    cx, cy = width / 2 - radius, height / 2 - radius
    pts = []
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        for a in np.linspace(0, math.pi / 2, corner_segments + 1):
            t = a + k * math.pi / 2
            pts.append((sx * cx + radius * math.cos(t), sy * cy + radius * math.sin(t)))
    return np.array(pts)


def tube_piece(
    points,
    radius: float,
    material: MaterialSpec,
    segments: int = 10,
    caps: bool = True,
    end_radius: float | None = None,
) -> Piece:
    """A round tube of ``radius`` swept along a polyline (world points), capped at both ends.

    With ``end_radius`` the radius tapers linearly (by arc length) to that value at the last point.
    """
    pts = np.asarray(points, float)
    n = len(pts)
    lengths = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    radii = radius + (lengths / lengths[-1]) * ((radius if end_radius is None else end_radius) - radius)
    tangents = np.zeros_like(pts)
    tangents[0] = pts[1] - pts[0]
    tangents[-1] = pts[-1] - pts[-2]
    for i in range(1, n - 1):
        a = pts[i] - pts[i - 1]
        b = pts[i + 1] - pts[i]
        tangents[i] = a / np.linalg.norm(a) + b / np.linalg.norm(b)
    tangents /= np.linalg.norm(tangents, axis=1, keepdims=True)
    ref = np.array([0.0, 0.0, 1.0]) if abs(tangents[0][2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal = np.cross(tangents[0], ref)
    normal /= np.linalg.norm(normal)
    ang = np.linspace(0, 2 * math.pi, segments + 1)
    verts, uvs, faces = [], [], []
    dist = 0.0
    for i in range(n):
        if i > 0:
            dist += float(np.linalg.norm(pts[i] - pts[i - 1]))
            normal = normal - tangents[i] * (normal @ tangents[i])  # parallel transport
            normal /= np.linalg.norm(normal)
        binormal = np.cross(tangents[i], normal)
        for a in ang:
            verts.append(pts[i] + radii[i] * (math.cos(a) * normal + math.sin(a) * binormal))
            uvs.append((a * radius, dist))
    m = segments + 1
    for i in range(n - 1):
        for j in range(segments):
            a, b = i * m + j, i * m + j + 1
            c, d = a + m, b + m
            faces += [(a, b, d), (a, d, c)]
    if caps:
        for i, sign in ((0, -1.0), (n - 1, 1.0)):
            centre = len(verts)
            verts.append(pts[i])
            uvs.append((0.0, 0.0))
            for j in range(segments):
                a, b = i * m + j, i * m + j + 1
                faces.append((centre, b, a) if sign < 0 else (centre, a, b))
    return Piece(
        material.name,
        np.asarray(verts, float),
        np.asarray(faces, int),
        np.asarray(uvs, float) / material.tile,
    )
