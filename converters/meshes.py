"""Mesh I/O for the converter: OBJ+MTL loading split per material (trimesh), OBJ writing, and mass
properties that stay sane for the thin, open and degenerate meshes PartNet-Mobility is full of.

All geometry is in the mesh file's own frame with the URDF ``scale`` applied (metres).
"""

from __future__ import annotations

import hashlib
import io
import logging
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from converters.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)


@dataclass
class MeshPart:
    """One material's share of a mesh file."""

    vertices: np.ndarray  # (V, 3) float64, metres, mesh frame
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None  # (V, 2) texture coordinates, OBJ convention (v up)
    rgba: tuple[float, float, float, float]
    texture_png: bytes | None  # the texture re-encoded as PNG (deterministic bytes)
    name: str

    @property
    def texture_key(self) -> str | None:
        return hashlib.sha1(self.texture_png).hexdigest()[:12] if self.texture_png is not None else None


def _material_rgba_and_texture(visual) -> tuple[tuple[float, float, float, float], bytes | None]:
    material = getattr(visual, "material", None)
    if material is None:
        colors = getattr(visual, "face_colors", None)
        if colors is not None and len(colors):
            c = np.asarray(colors, dtype=float).mean(axis=0) / 255.0
            return (float(c[0]), float(c[1]), float(c[2]), 1.0), None
        return DEFAULT_RGBA, None
    if hasattr(material, "to_simple"):
        material = material.to_simple()
    diffuse = getattr(material, "diffuse", None)
    rgba = DEFAULT_RGBA
    if diffuse is not None:
        d = np.asarray(diffuse, dtype=float).reshape(-1)
        d = d / 255.0 if d.max() > 1.0 else d
        # Opaque always: point clouds treat every surface as opaque, and alpha 0 hides geoms from rays.
        rgba = (float(d[0]), float(d[1]), float(d[2]), 1.0)
    image = getattr(material, "image", None)
    return rgba, (_png(image) if image is not None else None)


_PNG_CACHE: dict[str, bytes] = {}


def _png(image) -> bytes:
    """Texture as PNG bytes; PartNet reuses one texture in many OBJs, so encode each once."""
    rgb = image.convert("RGB")
    key = hashlib.sha1(rgb.tobytes() + repr(rgb.size).encode()).hexdigest()
    if key not in _PNG_CACHE:
        buf = io.BytesIO()
        rgb.save(buf, format="PNG", compress_level=1)
        _PNG_CACHE[key] = buf.getvalue()
    return _PNG_CACHE[key]


def load_mesh_parts(path: str | Path, scale=(1.0, 1.0, 1.0), *, element: str | None = None) -> list[MeshPart]:
    """Load a mesh file into one :class:`MeshPart` per material.

    Raises :class:`InputError` naming ``path`` (and the URDF ``element``) if the file is missing or
    unreadable. Textures referenced with ``../`` paths (PartNet-Mobility's ``../images``) resolve.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(
            path,
            element,
            "mesh file not found",
            "check the <mesh filename=...> path (relative to the URDF's folder)",
        )
    resolver = trimesh.resolvers.FilePathResolver(path.parent, allow_anywhere=True)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scene = trimesh.load(path, force="scene", process=False, resolver=resolver)
    except Exception as e:  # trimesh raises many types for bad files
        raise InputError(
            path,
            element,
            f"cannot read mesh ({type(e).__name__}: {e})",
            "re-export the mesh as a valid OBJ/STL/PLY",
        ) from None
    parts = []
    for name, geom in scene.geometry.items():
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        # Scene graph transforms (rare in OBJ) are baked in.
        nodes = scene.graph.geometry_nodes.get(name, [None])
        transform = scene.graph.get(nodes[0])[0] if nodes[0] is not None else np.eye(4)
        vertices = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), transform)
        vertices = vertices * np.asarray(scale, dtype=np.float64)
        faces = np.asarray(geom.faces, dtype=np.int64)
        if np.prod(scale) < 0:  # a mirroring scale flips the winding
            faces = faces[:, ::-1]
        uv = getattr(geom.visual, "uv", None)
        rgba, png = _material_rgba_and_texture(geom.visual)
        if uv is None or len(uv) != len(vertices):
            uv, png = None, None
        parts.append(
            MeshPart(
                vertices,
                faces,
                None if uv is None else np.asarray(uv, dtype=np.float64),
                rgba,
                png,
                str(name),
            )
        )
    parts = drop_duplicate_faces(parts)
    if not parts:
        raise InputError(path, element, "mesh has no triangles", "re-export the mesh with faces")
    if not all(np.isfinite(p.vertices).all() for p in parts):
        raise InputError(path, element, "mesh has non-finite vertex coordinates", "re-export the mesh")
    return parts


def drop_duplicate_faces(parts: list[MeshPart], decimals: int = 6) -> list[MeshPart]:
    """Remove triangles that repeat another triangle's corners (in any order or winding).

    PartNet-Mobility makes surfaces double-sided by repeating every face reversed under a second,
    untextured material. A renderer z-fights the copies; sampled point colours would be half white.
    Textured pieces are kept first, so the copy that survives carries the texture.
    """
    seen: set[bytes] = set()
    order = sorted(range(len(parts)), key=lambda i: parts[i].texture_png is None)  # stable: textured first
    kept: dict[int, MeshPart] = {}
    for i in order:
        p = parts[i]
        corners = np.round(p.vertices[p.faces], decimals)  # (F, 3, 3)
        keys = np.sort(corners.view([("", corners.dtype)] * 3).reshape(len(p.faces), 3), axis=1)
        mask = np.ones(len(p.faces), bool)
        for f, key in enumerate(keys):
            k = key.tobytes()
            if k in seen:
                mask[f] = False
            else:
                seen.add(k)
        if mask.any():
            kept[i] = (
                p if mask.all() else MeshPart(p.vertices, p.faces[mask], p.uv, p.rgba, p.texture_png, p.name)
            )
    return [kept[i] for i in range(len(parts)) if i in kept]


def write_obj(
    path: str | Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None
) -> None:
    """Minimal deterministic OBJ writer (positions, optional texture coordinates, triangles)."""
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in vertices]
    if uv is not None:
        lines += [f"vt {u:.7g} {v:.7g}" for u, v in uv]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in faces + 1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in faces + 1]
    Path(path).write_text("\n".join(lines) + "\n")


def is_degenerate(vertices: np.ndarray, tol: float = 1e-6) -> str | None:
    """Why MuJoCo cannot compile this as a mesh (fewer than 4 distinct vertices, zero area), or None."""
    unique = np.unique(np.round(vertices / tol).astype(np.int64), axis=0)
    if len(unique) < 4:
        return f"{len(unique)} distinct vertices"
    return None


def is_flat(vertices: np.ndarray, tol: float = 1e-6) -> bool:
    """All vertices (nearly) on a plane: MuJoCo cannot build a convex hull for collision."""
    centred = vertices - vertices.mean(axis=0)
    return bool(np.linalg.svd(centred, compute_uv=False)[-1] <= tol * max(1.0, np.sqrt(len(vertices))))


# ---------------------------------------------------------------------------------------------
# Mass properties
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MassProperties:
    mass: float  # kg
    com: np.ndarray  # (3,) metres, in the frame the meshes were given in
    inertia: np.ndarray  # (3, 3) about the COM, kg m^2

    def __add__(self, other: MassProperties) -> MassProperties:
        m = self.mass + other.mass
        com = (self.mass * self.com + other.mass * other.com) / m
        return MassProperties(m, com, _shift(self, com) + _shift(other, com))


def _shift(mp: MassProperties, point: np.ndarray) -> np.ndarray:
    """Inertia of ``mp`` about ``point`` (parallel-axis theorem)."""
    d = mp.com - point
    return mp.inertia + mp.mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))


def shell_mass_properties(
    vertices: np.ndarray, faces: np.ndarray, areal_density: float
) -> MassProperties | None:
    """Mass properties of a thin shell (mass spread over the triangles), exact for triangles.

    Uses the triangle second moment  int x x^T dA = A/12 (a a^T + b b^T + c c^T + s s^T),  s = a+b+c.
    Returns None for a zero-area mesh.
    """
    tri = vertices[faces]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)  # (F,)
    total = area.sum()
    if total <= 1e-12:
        return None
    mass = areal_density * total
    centroid = tri.mean(axis=1)  # (F, 3)
    com = (area[:, None] * centroid).sum(axis=0) / total
    rel = tri - com  # (F, 3, 3)
    s = rel.sum(axis=1)  # (F, 3)
    second = np.einsum("fvi,fvj->fij", rel, rel) + np.einsum("fi,fj->fij", s, s)  # (F, 3, 3)
    cov = areal_density * (area[:, None, None] / 12.0 * second).sum(axis=0)
    inertia = np.trace(cov) * np.eye(3) - cov
    return MassProperties(float(mass), com, inertia)


def solid_mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float) -> MassProperties | None:
    """Solid mass properties of a closed, consistently wound mesh; None if it is not a volume."""
    with np.errstate(all="ignore"):  # trimesh divides by a zero volume for flat meshes
        mesh = trimesh.Trimesh(vertices, faces, process=True)
        if not mesh.is_watertight or not mesh.is_winding_consistent:
            return None
        volume = float(mesh.volume)
        if volume < 0:
            mesh.invert()
            volume = -volume
        extent = float(np.max(mesh.extents))
        if not volume > 1e-6 * extent**3:  # numerically flat: treat as a shell
            return None
        mp = mesh.mass_properties  # computed at unit density
    return MassProperties(
        density * volume, np.asarray(mp["center_mass"]), density * np.asarray(mp["inertia"])
    )


def mesh_mass_properties(vertices, faces, density: float, shell_thickness: float) -> MassProperties | None:
    """Solid if the mesh encloses a volume, else a shell of ``shell_thickness`` metres."""
    solid = solid_mass_properties(vertices, faces, density)
    return solid if solid is not None else shell_mass_properties(vertices, faces, density * shell_thickness)


def regularize(mp: MassProperties, min_mass: float, min_radius: float) -> MassProperties:
    """Floors that keep MuJoCo's joint limits stiff: no near-zero mass or principal inertia.

    Each principal moment is at least ``mass * min_radius**2``; triangle inequalities hold by
    construction (a sum of physical bodies), so flooring eigenvalues keeps them physical enough.
    """
    mass = max(mp.mass, min_mass)
    inertia = mp.inertia * (mass / mp.mass) if mp.mass > 0 else np.eye(3) * mass * min_radius**2
    w, v = np.linalg.eigh(0.5 * (inertia + inertia.T))
    w = np.maximum(w, mass * min_radius**2)
    return MassProperties(mass, mp.com, (v * w) @ v.T)
