"""Pre-sampled surface points of a converted model, the source of every on-device point cloud.

Points are sampled once per object on the host, area-weighted over the visual geoms (group 2; the
converter's reversed-winding copies in group 1 exist for renderers only and are skipped, so every
surface is sampled once), with the colour MuJoCo would draw (material rgba times the texture at the interpolated UV) and
the face normal. Frames: positions and normals are returned in the WORLD frame at the pose held
by ``data`` (the caller sets the rest keyframe), plus the MuJoCo body id of every point.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

VISUAL_GROUP = 2


@dataclass
class SurfaceSamples:
    points: np.ndarray  # (P, 3) float32, world frame, metres
    normals: np.ndarray  # (P, 3) float32, world frame, unit (orientation arbitrary: meshes are not closed)
    rgb: np.ndarray  # (P, 3) float32 in [0, 1]
    body: np.ndarray  # (P,) int32 MuJoCo body id


def _primitive_mesh(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, np.ndarray]:
    size = m.geom_size[g]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_BOX:
        tm = trimesh.creation.box(extents=2 * size)
    elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
        tm = trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        tm = trimesh.creation.capsule(radius=size[0], height=2 * size[1])
    elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        tm.apply_scale(size)
    else:
        raise ValueError(f"geom type {t} has no surface")
    return np.asarray(tm.vertices), np.asarray(tm.faces)


def _texture(m: mujoco.MjModel, mat: int) -> np.ndarray | None:
    """(H, W, 3) uint8 RGB texture of material ``mat`` (its 'rgb' role), or None."""
    if mat < 0:
        return None
    tex = int(m.mat_texid[mat].max())  # the first assigned role; converted models use only RGB
    if tex < 0 or m.tex_type[tex] != mujoco.mjtTexture.mjTEXTURE_2D:
        return None
    h, w, c = m.tex_height[tex], m.tex_width[tex], m.tex_nchannel[tex]
    data = m.tex_data[m.tex_adr[tex] : m.tex_adr[tex] + h * w * c].reshape(h, w, c)
    return data[..., :3]


def sample_surface(m: mujoco.MjModel, d: mujoco.MjData, num_points: int, seed: int = 0) -> SurfaceSamples:
    """Area-weighted samples of all visual geoms of ``m`` at the pose in ``d`` (kinematics must be current)."""
    rng = np.random.default_rng(seed)
    tris, tri_uv, tri_geom = [], [], []
    for g in range(m.ngeom):
        if m.geom_group[g] != VISUAL_GROUP or m.geom_rgba[g, 3] == 0 and m.geom_matid[g] < 0:
            continue
        uv = None
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mid = m.geom_dataid[g]
            va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
            fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
            verts = m.mesh_vert[va : va + vn].astype(np.float64)
            faces = m.mesh_face[fa : fa + fn]
            if m.mesh_texcoordnum[mid] > 0:
                ta = m.mesh_texcoordadr[mid]
                tc = m.mesh_texcoord[ta : ta + m.mesh_texcoordnum[mid]]
                uv = tc[m.mesh_facetexcoord[fa : fa + fn]]  # (F, 3, 2)
        else:
            verts, faces = _primitive_mesh(m, g)
        world = verts @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        tris.append(world[faces])
        tri_uv.append(uv if uv is not None else np.full((len(faces), 3, 2), np.nan))
        tri_geom.append(np.full(len(faces), g))
    tris = np.concatenate(tris)  # (F, 3, 3)
    tri_uv = np.concatenate(tri_uv)
    tri_geom = np.concatenate(tri_geom)
    cross = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    keep = area > 1e-12
    tris, tri_uv, tri_geom, cross, area = tris[keep], tri_uv[keep], tri_geom[keep], cross[keep], area[keep]
    face = rng.choice(len(area), size=num_points, p=area / area.sum())
    r1, r2 = rng.random(num_points), rng.random(num_points)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)  # uniform on the triangle
    points = np.einsum("pk,pkj->pj", bary, tris[face])
    normals = cross[face] / (2 * area[face][:, None])
    geom = tri_geom[face]
    rgb = np.empty((num_points, 3))
    for g in np.unique(geom):
        sel = geom == g
        mat = m.geom_matid[g]
        base = (m.mat_rgba[mat] if mat >= 0 else m.geom_rgba[g])[:3]
        tex = _texture(m, mat)
        uv = np.einsum("pk,pkj->pj", bary[sel], tri_uv[face[sel]])
        if tex is None or np.isnan(uv).any():
            rgb[sel] = base
            continue
        h, w = tex.shape[:2]
        # MuJoCo samples textures with repeat wrapping; v is stored flipped (OpenGL convention).
        col = (np.floor(np.mod(uv[:, 0], 1.0) * w).astype(int)).clip(0, w - 1)
        row = (np.floor(np.mod(1.0 - uv[:, 1], 1.0) * h).astype(int)).clip(0, h - 1)
        rgb[sel] = base * tex[row, col] / 255.0
    return SurfaceSamples(
        points.astype(np.float32),
        normals.astype(np.float32),
        rgb.astype(np.float32),
        m.geom_bodyid[geom].astype(np.int32),
    )
