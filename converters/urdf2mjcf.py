"""URDF / PartNet-Mobility folder -> self-contained MuJoCo MJCF folder.

    python -m converters.urdf2mjcf SRC -o OUTDIR [--json]

SRC is a ``.urdf`` file or a PartNet-Mobility folder (``mobility.urdf``, ``meta.json``,
``semantics.txt``, ``textured_objs/``). OUTDIR receives ``model.xml``, ``meshes/``, ``textures/``
and ``summary.json``; it is written to a temporary folder first and swapped in only once MuJoCo
has loaded the result, so a failed conversion leaves nothing half-written.

What the model looks like (docs/engine.md has the rationale):
- one body per URDF link (helper links between two stacked joints are merged into the driven
  link's body, which then carries both joints); the root link is fixed to the world;
- ``angle="radian"``; revolute -> limited hinge, continuous -> unlimited hinge, prismatic -> slide;
  axes are normalised; a ``rest`` keyframe puts every joint at 0 clipped into its range;
- visuals: one mesh per material (OBJ colours and textures), geom group 2, no contacts; each visual
  mesh also gets a reversed-winding copy in geom group 1 (``--single-sided`` drops them): PartNet
  meshes are thin one-sided shells, often wound inwards, and renderers cull back faces, so the copy
  lets a camera see both sides of every shell. Point samplers read group 2 only (each surface once);
  collisions: geom group 3 (same meshes, thin boxes for flat ones, or none / convex pieces);
- inertia from the URDF ``<inertial>`` if given, else from geometry: solid density for closed
  meshes, a shell of ``shell_thickness`` for open or flat ones, with floors on mass and inertia;
- every pair of bodies is excluded from contact unless ``--self-collision``;
- optional ``--normalize SIZE``: scale so the rest-pose bounding-box diagonal is SIZE and move its
  centre to the origin (PartNet-Mobility objects are about 2 units across; the camera sits 5 away).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np

from converters import meshes as M
from converters.atomic import atomic_folder
from converters.errors import InputError
from converters.kinematics import BodyPlan, body_plan, link_poses, quat_from_matrix, rest_value
from converters.urdf import Geometry, Inertial, Origin, Robot, parse_urdf

log = logging.getLogger(__name__)

COLLISION_MODES = ("mesh", "none", "decompose")
VISUAL_GROUP, COLLISION_GROUP = 2, 3
BACKFACE_GROUP = 1  # reversed copies of the visual meshes: drawn (MuJoCo's viewer shows 0-2), never sampled
LOCKED_HALF_WIDTH = 1e-6  # rad or m: a URDF joint with lower == upper becomes this narrow a range


@dataclass(frozen=True)
class ConvertOptions:
    """Conversion settings. Defaults suit PartNet-Mobility objects (units ~ metres, ~2 across)."""

    # kg/m^3 for closed meshes. PartNet-Mobility objects are normalised to ~1.5-2 units across, 1.5-3x
    # their real size, so at wood's 600 kg/m^3 a cabinet drawer would weigh 14 kg; 300 gives a few kg.
    density: float = 300.0
    shell_thickness: float = 0.01  # m, for open / flat meshes
    min_mass: float = 0.05  # kg per moving body
    min_radius: float = 0.02  # m: principal inertia >= mass * min_radius^2
    damping: float = 1.0  # N s/m or N m s/rad, where the URDF gives no <dynamics>
    frictionloss: float = 0.0
    armature: float = 0.0
    collision: str = "mesh"  # mesh | none | decompose
    self_collision: bool = False
    normalize: float | None = None  # target bounding-box diagonal; None keeps URDF units
    double_sided: bool = True  # add a reversed-winding copy of every visual mesh (geom group 1)


@dataclass
class _Assets:
    meshes: list[tuple[str, str]] = field(default_factory=list)  # (name, file)
    materials: dict[tuple, str] = field(default_factory=dict)  # (rgba, texture key) -> name
    textures: dict[str, bytes] = field(default_factory=dict)  # key -> png bytes
    warnings: list[str] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------
# Source resolution
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Source:
    urdf: Path
    folder: Path
    category: str | None
    semantics: dict[str, dict]  # link -> {"kind": ..., "label": ...}


def resolve_source(src: str | Path) -> Source:
    src = Path(src)
    if src.is_dir():
        urdf = src / "mobility.urdf"
        if not urdf.is_file():
            candidates = sorted(src.glob("*.urdf"))
            if len(candidates) != 1:
                raise InputError(
                    src, None, "folder has no mobility.urdf", "pass a PartNet-Mobility folder or a .urdf file"
                )
            urdf = candidates[0]
    elif src.is_file():
        urdf = src
    else:
        raise InputError(src, None, "no such file or folder")
    folder = urdf.parent
    category = None
    meta = folder / "meta.json"
    if meta.is_file():
        try:
            category = json.loads(meta.read_text()).get("model_cat")
        except json.JSONDecodeError as e:
            raise InputError(meta, f"line {e.lineno}", "malformed JSON", "fix or delete meta.json") from None
    semantics = {}
    sem = folder / "semantics.txt"
    if sem.is_file():
        for n, line in enumerate(sem.read_text().splitlines(), 1):
            words = line.split()
            if not words:
                continue
            if len(words) < 3:
                raise InputError(sem, f"line {n}", f"expected 'LINK KIND LABEL', got '{line.strip()}'")
            semantics[words[0]] = {"kind": words[1], "label": words[2]}
    return Source(urdf, folder, category, semantics)


def resolve_mesh_path(filename: str, folder: Path) -> Path:
    """URDF mesh filenames are relative to the URDF's folder; ``package://pkg/`` is stripped."""
    name = re.sub(r"^package://[^/]+/", "", filename)
    name = re.sub(r"^file://", "", name)
    return (folder / name) if not os.path.isabs(name) else Path(name)


# ---------------------------------------------------------------------------------------------
# Geometry and inertia
# ---------------------------------------------------------------------------------------------


def _primitive_trimesh(g: Geometry):
    import trimesh

    if g.kind == "box":
        return trimesh.creation.box(extents=g.size)
    if g.kind == "cylinder":
        return trimesh.creation.cylinder(radius=g.radius, height=g.length, sections=32)
    return trimesh.creation.icosphere(subdivisions=2, radius=g.radius)


class _MeshCache:
    def __init__(self, folder: Path, robot: Robot):
        self.folder, self.robot, self._cache = folder, robot, {}

    def parts(self, g: Geometry, element: str) -> list[M.MeshPart]:
        key = (g.filename, tuple(g.scale))
        if key not in self._cache:
            path = resolve_mesh_path(g.filename, self.folder)
            try:
                self._cache[key] = M.load_mesh_parts(path, g.scale, element=element)
            except InputError as e:
                # Name the URDF and its element too: the user edits the URDF or fixes the mesh.
                raise InputError(self.robot.source, element, f"mesh '{path}': {e.message}", e.hint) from None
        return self._cache[key]

    def merged(self, g: Geometry, element: str) -> tuple[np.ndarray, np.ndarray]:
        if g.kind != "mesh":
            tm = _primitive_trimesh(g)
            return np.asarray(tm.vertices), np.asarray(tm.faces)
        parts = self.parts(g, element)
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return (
            np.concatenate([p.vertices for p in parts]),
            np.concatenate([p.faces + o for p, o in zip(parts, offsets, strict=True)]),
        )


def _transform(vertices: np.ndarray, origin: Origin) -> np.ndarray:
    t = origin.matrix()
    return vertices @ t[:3, :3].T + t[:3, 3]


def link_mass_properties(
    robot: Robot, link: str, cache: _MeshCache, opts: ConvertOptions
) -> M.MassProperties:
    """Mass properties in the link frame: the URDF's if given, else from collision (or visual) geometry."""
    lk = robot.link(link)
    if lk.inertial is not None:
        ixx, ixy, ixz, iyy, iyz, izz = lk.inertial.inertia
        r = lk.inertial.origin.matrix()[:3, :3]
        inertia = r @ np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]) @ r.T
        mp = M.MassProperties(lk.inertial.mass, np.asarray(lk.inertial.origin.xyz, float), inertia)
        return M.regularize(mp, opts.min_mass, opts.min_radius)
    sources = lk.collisions or lk.visuals
    total = None
    for i, el in enumerate(sources):
        what = "collision" if lk.collisions else "visual"
        v, f = cache.merged(el.geometry, f'<link name="{link}">/{what}[{i}]')
        mp = M.mesh_mass_properties(_transform(v, el.origin), f, opts.density, opts.shell_thickness)
        if mp is not None:
            total = mp if total is None else total + mp
    if total is None:  # empty link, or only zero-area geometry
        total = M.MassProperties(opts.min_mass, np.zeros(3), np.eye(3) * opts.min_mass * opts.min_radius**2)
    return M.regularize(total, opts.min_mass, opts.min_radius)


# ---------------------------------------------------------------------------------------------
# Scaling
# ---------------------------------------------------------------------------------------------


def scale_robot(robot: Robot, s: float) -> Robot:
    """The same object ``s`` times larger (same density): origins, meshes, slide ranges, inertials."""

    def so(o: Origin) -> Origin:
        return Origin(tuple(s * x for x in o.xyz), o.rpy)

    def sg(g: Geometry) -> Geometry:
        return replace(
            g,
            scale=tuple(s * x for x in g.scale),
            size=None if g.size is None else tuple(s * x for x in g.size),
            radius=None if g.radius is None else s * g.radius,
            length=None if g.length is None else s * g.length,
        )

    links = []
    for lk in robot.links:
        inertial = lk.inertial
        if inertial is not None:
            inertial = Inertial(
                inertial.mass * s**3, tuple(v * s**5 for v in inertial.inertia), so(inertial.origin)
            )
        links.append(
            replace(
                lk,
                inertial=inertial,
                visuals=tuple(replace(v, origin=so(v.origin), geometry=sg(v.geometry)) for v in lk.visuals),
                collisions=tuple(
                    replace(c, origin=so(c.origin), geometry=sg(c.geometry)) for c in lk.collisions
                ),
            )
        )
    joints = []
    for j in robot.joints:
        limit = j.limit
        if j.type == "prismatic" and limit is not None:
            limit = replace(limit, lower=limit.lower * s, upper=limit.upper * s)
        joints.append(replace(j, origin=so(j.origin), limit=limit))
    return replace(robot, links=tuple(links), joints=tuple(joints))


def rest_bbox(robot: Robot, cache: _MeshCache) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned bounding box (world frame, metres) of all visuals at the rest pose."""
    poses = link_poses(robot, {j.name: rest_value(j) for j in robot.joints if j.movable})
    points = []
    for lk in robot.links:
        for i, vis in enumerate(lk.visuals):
            v, _ = cache.merged(vis.geometry, f'<link name="{lk.name}">/visual[{i}]')
            t = poses[lk.name]
            points.append(_transform(v, vis.origin) @ t[:3, :3].T + t[:3, 3])
    if not points:
        return np.zeros(3), np.zeros(3)
    p = np.concatenate(points)
    return p.min(axis=0), p.max(axis=0)


# ---------------------------------------------------------------------------------------------
# MJCF writing
# ---------------------------------------------------------------------------------------------


def _num(v: float) -> str:
    return f"{float(v):.9g}"


def _vec(values) -> str:
    return " ".join(_num(v) for v in values)


def _pose_attrs(t: np.ndarray) -> dict[str, str]:
    attrs = {}
    if np.linalg.norm(t[:3, 3]) > 0:
        attrs["pos"] = _vec(t[:3, 3])
    q = quat_from_matrix(t[:3, :3])
    if np.abs(q - np.array([1, 0, 0, 0])).max() > 1e-12:
        attrs["quat"] = _vec(q)
    return attrs


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _primitive_size(g: Geometry) -> str:
    """MJCF size of a URDF primitive (half extents; radius and half length)."""
    if g.kind == "box":
        return _vec(np.asarray(g.size) / 2)
    if g.kind == "cylinder":
        return _vec([g.radius, g.length / 2])
    return _num(g.radius)


def _material(assets: _Assets, rgba, texture_png: bytes | None, texture_key: str | None) -> str:
    key = (tuple(round(c, 4) for c in rgba), texture_key)
    if key not in assets.materials:
        assets.materials[key] = f"mat{len(assets.materials)}"
        if texture_key is not None:
            assets.textures[texture_key] = texture_png
    return assets.materials[key]


def _write_visuals(
    robot, plan: BodyPlan, body: ET.Element, cache, assets: _Assets, outdir: Path, double_sided: bool = True
) -> int:
    """Visual geoms of one link (group 2) and, if ``double_sided``, their back faces (group 1); returns
    the number of group-2 geoms."""
    lk = robot.link(plan.link)
    count = 0
    for i, vis in enumerate(lk.visuals):
        element = f'<link name="{lk.name}">/visual[{i}]'
        label = _safe(vis.name) if vis.name else "visual"
        base = f"{plan.link}/{i}_{label}"
        pose = _pose_attrs(vis.origin.matrix())
        if vis.geometry.kind != "mesh":
            g = vis.geometry
            urdf_mat = robot.material(vis.material) if vis.material else None
            rgba = urdf_mat.rgba if urdf_mat is not None and urdf_mat.rgba is not None else M.DEFAULT_RGBA
            size = _primitive_size(g)
            ET.SubElement(
                body,
                "geom",
                name=base,
                type=g.kind,
                size=size,
                material=_material(assets, rgba, None, None),
                **{"class": "visual"},
                **pose,
            )
            count += 1
            continue
        for k, part in enumerate(cache.parts(vis.geometry, element)):
            why = M.is_degenerate(part.vertices)
            if why:
                assets.warnings.append(f"{element}: skipped degenerate mesh piece '{part.name}' ({why})")
                continue
            mesh_name = f"{_safe(plan.link)}_v{i}_{k}"
            M.write_obj(outdir / "meshes" / f"{mesh_name}.obj", part.vertices, part.faces, part.uv)
            assets.meshes.append((mesh_name, f"{mesh_name}.obj"))
            rgba = part.rgba
            urdf_mat = robot.material(vis.material) if vis.material else None
            if urdf_mat is not None and urdf_mat.rgba is not None and part.texture_png is None:
                rgba = urdf_mat.rgba  # URDF <material> colour overrides an untextured OBJ
            mat = _material(assets, rgba, part.texture_png, part.texture_key)
            ET.SubElement(
                body,
                "geom",
                name=f"{base}/{k}",
                type="mesh",
                mesh=mesh_name,
                material=mat,
                **{"class": "visual"},
                **pose,
            )
            if double_sided:
                # Same vertices, UVs and material, opposite winding: whichever side faces the camera,
                # one of the two copies is front-facing (the other is culled, so they never z-fight).
                M.write_obj(
                    outdir / "meshes" / f"{mesh_name}_back.obj", part.vertices, part.faces[:, ::-1], part.uv
                )
                assets.meshes.append((f"{mesh_name}_back", f"{mesh_name}_back.obj"))
                ET.SubElement(
                    body,
                    "geom",
                    name=f"{base}/{k}/back",
                    type="mesh",
                    mesh=f"{mesh_name}_back",
                    material=mat,
                    **{"class": "visual_back"},
                    **pose,
                )
            count += 1
    return count


def _obb_box(vertices: np.ndarray, min_thickness: float) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) pose and half-sizes of an oriented box around ``vertices`` (PCA axes)."""
    c = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - c, full_matrices=True)
    r = vt.T
    if np.linalg.det(r) < 0:
        r[:, 2] *= -1
    local = (vertices - c) @ r
    lo, hi = local.min(axis=0), local.max(axis=0)
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = c + r @ ((lo + hi) / 2)
    return t, np.maximum((hi - lo) / 2, min_thickness / 2)


def _write_collisions(
    robot, plan: BodyPlan, body: ET.Element, cache, assets: _Assets, outdir: Path, opts: ConvertOptions
) -> int:
    if opts.collision == "none":
        return 0
    lk = robot.link(plan.link)
    count = 0
    for i, col in enumerate(lk.collisions):
        element = f'<link name="{lk.name}">/collision[{i}]'
        name = f"{plan.link}/collision{i}"
        pose = col.origin.matrix()
        g = col.geometry
        if g.kind != "mesh":
            size = _primitive_size(g)
            ET.SubElement(
                body, "geom", name=name, type=g.kind, size=size, **{"class": "collision"}, **_pose_attrs(pose)
            )
            count += 1
            continue
        v, f = cache.merged(g, element)
        pieces = [(v, f)]
        if opts.collision == "decompose":
            pieces = _decompose(v, f, element)
        for k, (pv, pf) in enumerate(pieces):
            pname = f"{name}_{k}" if len(pieces) > 1 else name
            if M.is_degenerate(pv) or M.is_flat(pv):
                # MuJoCo cannot hull a flat mesh: a thin box of the same extent collides the same way.
                t, half = _obb_box(pv, min_thickness=0.002)
                ET.SubElement(
                    body,
                    "geom",
                    name=pname,
                    type="box",
                    size=_vec(half),
                    **{"class": "collision"},
                    **_pose_attrs(pose @ t),
                )
            else:
                mesh_name = f"{_safe(plan.link)}_c{i}_{k}"
                M.write_obj(outdir / "meshes" / f"{mesh_name}.obj", pv, pf)
                assets.meshes.append((mesh_name, f"{mesh_name}.obj"))
                ET.SubElement(
                    body,
                    "geom",
                    name=pname,
                    type="mesh",
                    mesh=mesh_name,
                    **{"class": "collision"},
                    **_pose_attrs(pose),
                )
            count += 1
    return count


def _decompose(v: np.ndarray, f: np.ndarray, element: str) -> list[tuple[np.ndarray, np.ndarray]]:
    try:
        import coacd  # optional: pip install coacd
    except ImportError:
        raise InputError(
            None,
            element,
            "--collision decompose needs the 'coacd' package",
            "pip install coacd, or use --collision mesh",
        ) from None
    parts = coacd.run_coacd(coacd.Mesh(v, f), threshold=0.05)
    return [(np.asarray(pv), np.asarray(pf)) for pv, pf in parts]


def _inertial_el(body: ET.Element, mp: M.MassProperties) -> None:
    i = mp.inertia
    ET.SubElement(
        body,
        "inertial",
        pos=_vec(mp.com),
        mass=_num(mp.mass),
        fullinertia=_vec([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]),
    )


def build_mjcf(robot: Robot, source: Source, outdir: Path, opts: ConvertOptions) -> dict:
    """Write ``outdir/model.xml`` + assets; return the summary (see :func:`summary`)."""
    cache = _MeshCache(source.folder, robot)
    scale, offset = 1.0, np.zeros(3)
    if opts.normalize is not None:
        lo, hi = rest_bbox(robot, cache)
        diag = float(np.linalg.norm(hi - lo))
        if diag <= 0:
            raise InputError(source.urdf, None, "cannot normalise an object without visual geometry")
        scale = opts.normalize / diag
        robot = scale_robot(robot, scale)
        cache = _MeshCache(source.folder, robot)
        lo, hi = rest_bbox(robot, cache)
        offset = -(lo + hi) / 2

    (outdir / "meshes").mkdir(parents=True, exist_ok=True)
    assets = _Assets()
    plans = body_plan(robot)
    root = ET.Element("mujoco", model=_safe(robot.name))
    ET.SubElement(
        root,
        "compiler",
        angle="radian",
        meshdir="meshes",
        texturedir="textures",
        autolimits="true",
        inertiafromgeom="false",
        balanceinertia="true",
    )
    ET.SubElement(root, "option", timestep="0.01", integrator="Euler")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(
        visual, "headlight", ambient="0.35 0.35 0.35", diffuse="0.55 0.55 0.55", specular="0.1 0.1 0.1"
    )
    default = ET.SubElement(root, "default")
    ET.SubElement(
        ET.SubElement(default, "default", **{"class": "visual"}),
        "geom",
        group=str(VISUAL_GROUP),
        contype="0",
        conaffinity="0",
        mass="0",
    )
    ET.SubElement(
        ET.SubElement(default, "default", **{"class": "visual_back"}),
        "geom",
        group=str(BACKFACE_GROUP),
        contype="0",
        conaffinity="0",
        mass="0",
    )
    ET.SubElement(
        ET.SubElement(default, "default", **{"class": "collision"}),
        "geom",
        group=str(COLLISION_GROUP),
        contype="1",
        conaffinity="1",
        mass="0",
        rgba="0.5 0.5 0.9 0.3",
    )
    asset_el = ET.SubElement(root, "asset")
    world = ET.SubElement(root, "worldbody")
    ET.SubElement(world, "light", name="top", pos="0 0 6", dir="0 0 -1", directional="true")

    bodies: dict[str, ET.Element] = {}
    joint_rows, link_rows, body_rows = [], [], []
    for plan in plans:
        parent_el = world if plan.parent_link is None else bodies[plan.parent_link]
        t = plan.offset
        if plan.parent_link is None:
            t = np.eye(4)
            t[:3, 3] = offset
        body = ET.SubElement(parent_el, "body", name=plan.link, **_pose_attrs(t))
        bodies[plan.link] = body
        movable = [j for j in plan.chain if j.movable]
        if movable or plan.parent_link is not None:
            # Static bodies need no inertia, but it keeps composite inertias honest for the engine.
            _inertial_el(body, link_mass_properties(robot, plan.link, cache, opts))
        for (pos, axis), j in zip(plan.joint_frames(), plan.chain, strict=True):
            if not j.movable:
                continue
            attrs = {
                "name": j.name,
                "type": "slide" if j.type == "prismatic" else "hinge",
                "axis": _vec(axis),
            }
            if np.linalg.norm(pos) > 0:
                attrs["pos"] = _vec(pos)
            if j.range is not None:
                lo, hi = j.range
                if hi - lo < LOCKED_HALF_WIDTH:
                    # A locked (jammed) joint: MuJoCo needs lower < upper, so widen it imperceptibly.
                    mid = (lo + hi) / 2
                    lo, hi = mid - LOCKED_HALF_WIDTH, mid + LOCKED_HALF_WIDTH
                    assets.warnings.append(
                        f'<joint name="{j.name}">: zero range widened to +-{LOCKED_HALF_WIDTH}'
                    )
                attrs["range"] = _vec((lo, hi))
                attrs["limited"] = "true"
            else:
                attrs["limited"] = "false"
            dyn = j.dynamics
            attrs["damping"] = _num(dyn.damping if dyn is not None and dyn.damping > 0 else opts.damping)
            friction = dyn.friction if dyn is not None and dyn.friction > 0 else opts.frictionloss
            if friction > 0:
                attrs["frictionloss"] = _num(friction)
            if opts.armature > 0:
                attrs["armature"] = _num(opts.armature)
            ET.SubElement(body, "joint", **attrs)
        nvis = _write_visuals(robot, plan, body, cache, assets, outdir, opts.double_sided)
        ncol = _write_collisions(robot, plan, body, cache, assets, outdir, opts)
        body_rows.append(
            {
                "name": plan.link,
                "parent": plan.parent_link,
                "joints": [j.name for j in movable],
                "merged_helpers": list(plan.merged_helpers),
                "visual_geoms": nvis,
                "collision_geoms": ncol,
            }
        )
        for h in plan.merged_helpers:
            link_rows.append({"name": h, "body": None, "merged_into": plan.link})
        link_rows.append({"name": plan.link, "body": plan.link, "merged_into": None})

    if not assets.materials:
        _material(assets, M.DEFAULT_RGBA, None, None)  # mjx.ray needs at least one material
    if assets.textures:
        (outdir / "textures").mkdir(exist_ok=True)
    for key, png in sorted(assets.textures.items()):
        (outdir / "textures" / f"tex_{key}.png").write_bytes(png)
        ET.SubElement(asset_el, "texture", name=f"tex_{key}", type="2d", file=f"tex_{key}.png")
    for (rgba, tex), name in assets.materials.items():
        attrs = {"name": name, "rgba": _vec(rgba), "specular": "0.2"}
        if tex is not None:
            attrs["texture"] = f"tex_{tex}"
        ET.SubElement(asset_el, "material", **attrs)
    for name, file in assets.meshes:
        ET.SubElement(asset_el, "mesh", name=name, file=file, inertia="shell")

    if not opts.self_collision:
        contact = ET.SubElement(root, "contact")
        names = [p.link for p in plans]
        for a in range(len(names)):
            for b in range(a + 1, len(names)):
                ET.SubElement(contact, "exclude", body1=names[a], body2=names[b])

    movable_joints = [j for p in plans for j in p.chain if j.movable]
    keyframe = ET.SubElement(root, "keyframe")
    ET.SubElement(keyframe, "key", name="rest", qpos=_vec([rest_value(j) for j in movable_joints]) or "")
    custom = ET.SubElement(root, "custom")
    ET.SubElement(custom, "text", name="mjx_iad.category", data=source.category or "unknown")

    ET.indent(root, space="  ")
    (outdir / "model.xml").write_text(ET.tostring(root, encoding="unicode") + "\n")

    for j in robot.joints:
        joint_rows.append(
            {
                "name": j.name,
                "type": j.type,
                "parent": j.parent,
                "child": j.child,
                "axis": [float(x) for x in (j.unit_axis if j.type != "fixed" else j.axis)],
                "origin": {"xyz": list(j.origin.xyz), "rpy": list(j.origin.rpy)},
                "range": None if j.range is None else [float(x) for x in j.range],
                "rest": rest_value(j) if j.movable else None,
            }
        )
    parts = []
    for p in plans:
        movable = [j for j in p.chain if j.movable]
        if movable:
            sem = source.semantics.get(p.link)
            parts.append(
                {
                    "link": p.link,
                    "body": p.link,
                    "parent": p.parent_link,
                    "joints": [j.name for j in movable],
                    "types": [j.type for j in movable],
                    "semantic": sem,
                    "range": [None if j.range is None else list(j.range) for j in movable],
                }
            )
    return {
        "name": robot.name,
        "source": str(source.urdf),
        "category": source.category,
        "links": link_rows,
        "bodies": body_rows,
        "joints": joint_rows,
        "parts": parts,
        "scale": scale,
        "offset": offset.tolist(),
        "counts": {
            "links": len(robot.links),
            "joints": len(robot.joints),
            "movable": len(movable_joints),
            "bodies": len(plans),
            "meshes": len(assets.meshes),
            "materials": len(assets.materials),
            "textures": len(assets.textures),
        },
        "warnings": assets.warnings,
    }


def visual_vertices(model: mujoco.MjModel, data: mujoco.MjData, body: int | None = None) -> np.ndarray:
    """(V, 3) world-frame mesh vertices of the visual geoms (group 2), of one body or of all, posed by ``data``."""
    pts = [np.zeros((0, 3))]
    for g in range(model.ngeom):
        if model.geom_group[g] != VISUAL_GROUP or model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        if body is not None and model.geom_bodyid[g] != body:
            continue
        mid = model.geom_dataid[g]
        v = model.mesh_vert[model.mesh_vertadr[mid] : model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
        pts.append(v @ data.geom_xmat[g].reshape(3, 3).T + data.geom_xpos[g])
    return np.concatenate(pts)


def visual_bounds(model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray] | None:
    """World-frame axis-aligned bounds (min, max) of the visual geoms (group 2) in ``data``'s pose."""
    pts = [visual_vertices(model, data)]
    for g in range(model.ngeom):  # primitives: their bounding spheres
        if model.geom_group[g] == VISUAL_GROUP and model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            pts.append(data.geom_xpos[g][None] + np.array([-1, 1])[:, None] * model.geom_rbound[g])
    p = np.concatenate(pts)
    if len(p) == 0:
        return None
    return p.min(axis=0), p.max(axis=0)


def _finish_summary(summary: dict, model: mujoco.MjModel) -> dict:
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_forward(model, data)
    bounds = visual_bounds(model, data)
    summary["bbox"] = (
        None if bounds is None else {"min": bounds[0].round(6).tolist(), "max": bounds[1].round(6).tolist()}
    )
    summary["mass"] = {model.body(b).name: round(float(model.body_mass[b]), 6) for b in range(1, model.nbody)}
    return summary


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------


def convert(src: str | Path, outdir: str | Path, opts: ConvertOptions = ConvertOptions()) -> dict:
    """Convert ``src`` into ``outdir`` atomically; returns the summary dict. Raises InputError."""
    if opts.collision not in COLLISION_MODES:
        raise InputError(
            None, "--collision", f"unknown mode '{opts.collision}'", f"use one of {COLLISION_MODES}"
        )
    source = resolve_source(src)
    robot = parse_urdf(source.urdf)
    with atomic_folder(outdir) as tmp:
        summary = build_mjcf(robot, source, tmp, opts)
        try:
            model = mujoco.MjModel.from_xml_path(str(tmp / "model.xml"))
        except ValueError as e:
            msg = str(e).replace("\n", " ")
            raise InputError(
                source.urdf,
                None,
                f"MuJoCo rejected the converted model: {msg}",
                "check the named mesh/element in the URDF",
            ) from None
        summary = _finish_summary(summary, model)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m converters.urdf2mjcf",
        description="Convert a URDF file or a PartNet-Mobility folder into a self-contained MuJoCo MJCF folder "
        "(OUTDIR/model.xml, meshes/, textures/, summary.json).",
    )
    parser.add_argument("src", help="a .urdf file, or a PartNet-Mobility folder holding mobility.urdf")
    parser.add_argument("-o", "--out", required=True, help="output folder (replaced atomically if it exists)")
    parser.add_argument(
        "--json",
        action="store_true",
        help="print the summary (links, joints with ranges in rad/m, movable parts with semantic "
        "labels, category, bounding box) as JSON on stdout",
    )
    d = ConvertOptions()
    parser.add_argument(
        "--density",
        type=float,
        default=d.density,
        help=f"kg/m^3 for closed meshes without <inertial> (default {d.density})",
    )
    parser.add_argument(
        "--shell-thickness",
        type=float,
        default=d.shell_thickness,
        help=f"metres; open or flat meshes count as shells this thick (default {d.shell_thickness})",
    )
    parser.add_argument(
        "--min-mass", type=float, default=d.min_mass, help=f"kg floor per body (default {d.min_mass})"
    )
    parser.add_argument(
        "--damping",
        type=float,
        default=d.damping,
        help=f"joint damping where the URDF has no <dynamics> (default {d.damping})",
    )
    parser.add_argument(
        "--collision",
        choices=COLLISION_MODES,
        default=d.collision,
        help="collision geoms: 'mesh' = the URDF collision meshes (convex hulls in MuJoCo; thin "
        "boxes for flat ones), 'none', or 'decompose' = convex decomposition (needs coacd)",
    )
    parser.add_argument(
        "--self-collision",
        action="store_true",
        help="keep part-vs-base and part-vs-part contacts (excluded by default)",
    )
    parser.add_argument(
        "--normalize",
        type=float,
        default=None,
        metavar="SIZE",
        help="scale so the rest-pose bounding-box diagonal is SIZE and centre it at the origin",
    )
    parser.add_argument(
        "--single-sided",
        action="store_true",
        help="do not add the reversed-winding copies of the visual meshes (geom group 1) that make "
        "one-sided shells visible from both sides in renderers",
    )
    parser.add_argument(
        "-v", "--verbose", action="store_true", help="log warnings (skipped degenerate meshes)"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    opts = ConvertOptions(
        density=args.density,
        shell_thickness=args.shell_thickness,
        min_mass=args.min_mass,
        damping=args.damping,
        collision=args.collision,
        self_collision=args.self_collision,
        normalize=args.normalize,
        double_sided=not args.single_sided,
    )
    try:
        summary = convert(args.src, args.out, opts)
    except InputError as e:
        print(f"urdf2mjcf: error: {e}", file=sys.stderr)
        return 2
    for w in summary["warnings"]:
        log.info("warning: %s", w)
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        c = summary["counts"]
        print(
            f"wrote {Path(args.out) / 'model.xml'}: {c['bodies']} bodies, {c['movable']} movable joints, "
            f"{c['meshes']} meshes, {c['materials']} materials ({len(summary['warnings'])} warnings)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
