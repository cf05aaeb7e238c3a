"""The object library: many converted objects packed into padded device arrays for the engine.

Built once on the host from converted MJCF folders (``converters.urdf2mjcf`` output) with C MuJoCo
as the single source of truth for frames, joints and inertias, so the MJX template and the C
reference simulate the same parts. Shapes: O objects, M part slots per object, S template slots,
Bn bodies per object, P surface points per object. All poses are world frame at the REST pose
(keyframe ``rest``: every joint at 0 clipped into its range), metres and radians.

A *part* is a body with joints (its joint chain; helper links are already merged by the
converter). Its *subtree* (the part and all descendants) moves rigidly with it in an interaction.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from converters.errors import InputError
from converters.kinematics import quat_from_matrix
from mjx_iad.observe.surface import sample_surface
from mjx_iad.sim import tree
from mjx_iad.sim.template import (
    JOINT_KIND,
    UNLIMITED,
    PartParams,
    TemplateConfig,
    UnsupportedChain,
    map_chain,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LibraryConfig:
    num_points: int = 16384  # surface samples per object
    max_parts: int | None = None  # M; None: the largest part count in the library
    max_bodies: int | None = None  # Bn; None: the largest body count
    seed: int = 0


@struct.dataclass
class ObjectLibrary:
    """Padded per-object arrays (device or host). Leading axis O everywhere.

    ``parts`` is the template's :class:`~mjx_iad.sim.template.PartParams` with leading axes (O, M):
    ``lib.parts[obj, part]`` selects one part's template fields with one gather per leaf.
    """

    # surface pool, rest pose
    points: jax.Array  # (O, P, 3) world
    normals: jax.Array  # (O, P, 3) world
    rgb: jax.Array  # (O, P, 3) [0, 1]
    point_body: jax.Array  # (O, P) int32 body index within the object (MuJoCo id - 1)
    center: jax.Array  # (O, 3) bounding-box centre at rest
    # parts
    num_parts: jax.Array  # (O,) int32
    part_valid: jax.Array  # (O, M) bool
    part_subtree: jax.Array  # (O, M, Bn) bool: bodies moving with the part
    static_body: jax.Array  # (O, Bn) bool: bodies moving with no part (the base and its fixed children)
    parts: PartParams  # (O, M, ...) the template fields of every part (padding: inactive slots)
    category: jax.Array  # (O,) int32 index into LibraryMeta.categories

    @property
    def num_objects(self) -> int:
        return self.points.shape[0]

    # Read-only views under the names of the flat layout (bench/physics_fidelity.py, evaluation.py).
    @property
    def slot_active(self) -> jax.Array:  # (O, M, S)
        return self.parts.active

    @property
    def slot_range(self) -> jax.Array:  # (O, M, S, 2)
        return self.parts.range

    @property
    def slot_limited(self) -> jax.Array:  # (O, M, S)
        return self.parts.limited


@dataclass
class LibraryMeta:
    """Host-side names for the library's indices."""

    names: list[str] = field(default_factory=list)  # (O,) object folder names
    paths: list[str] = field(default_factory=list)
    categories: list[str] = field(default_factory=list)  # category vocabulary
    part_links: list[list[str]] = field(default_factory=list)  # (O, num_parts) link names
    body_names: list[list[str]] = field(default_factory=list)


@dataclass
class _Part:
    body: int
    subtree: list[int]
    frame0: tuple[np.ndarray, np.ndarray]
    mass: float
    ipos: np.ndarray
    iquat: np.ndarray
    inertia: np.ndarray
    invweight: np.ndarray
    slots: dict[int, dict]  # slot -> joint fields
    primary: int


def _composite_inertia(m: mujoco.MjModel, d: mujoco.MjData, bodies: list[int], frame_pos, frame_mat):
    """Mass, COM, principal quat and moments of ``bodies`` (world poses in ``d``) in the given frame."""
    mass = sum(float(m.body_mass[b]) for b in bodies)
    com_w = sum(m.body_mass[b] * d.xipos[b] for b in bodies) / mass
    inertia_w = np.zeros((3, 3))
    for b in bodies:
        r = d.ximat[b].reshape(3, 3)
        i_b = r @ np.diag(m.body_inertia[b]) @ r.T
        off = d.xipos[b] - com_w
        inertia_w += i_b + m.body_mass[b] * (off @ off * np.eye(3) - np.outer(off, off))
    i_local = frame_mat.T @ inertia_w @ frame_mat
    w, v = np.linalg.eigh(0.5 * (i_local + i_local.T))
    if np.linalg.det(v) < 0:
        v[:, 0] *= -1
    return mass, frame_mat.T @ (com_w - frame_pos), quat_from_matrix(v), np.maximum(w, 1e-9)


def _parts(m: mujoco.MjModel, d: mujoco.MjData, tcfg: TemplateConfig, where: str) -> list[_Part]:
    parts = []
    for b in range(1, m.nbody):
        n = m.body_jntnum[b]
        if n == 0:
            continue
        joints = list(range(m.body_jntadr[b], m.body_jntadr[b] + n))
        kinds = [JOINT_KIND[int(m.jnt_type[j])] for j in joints]
        try:
            slot_of = map_chain(kinds, tcfg.slots)
        except UnsupportedChain as e:
            raise InputError(
                where,
                f"body '{m.body(b).name}'",
                str(e),
                "pass a TemplateConfig whose slots contain this chain",
            ) from None
        parent = m.body_parentid[b]
        # The template body sits where this body is at zero joint values, with its parent at rest.
        pr = d.xmat[parent].reshape(3, 3)
        pos0 = d.xpos[parent] + pr @ m.body_pos[b]
        quat0 = np.zeros(4)
        mujoco.mju_mulQuat(quat0, d.xquat[parent], m.body_quat[b])
        sub = tree.subtree(m, b)
        mass, ipos, iquat, inertia = _composite_inertia(m, d, sub, d.xpos[b], d.xmat[b].reshape(3, 3))
        slots, spans = {}, {}
        for j, s in zip(joints, slot_of, strict=True):
            limited = bool(m.jnt_limited[j])
            rng = m.jnt_range[j].copy() if limited else np.array([-UNLIMITED, UNLIMITED])
            dof = m.jnt_dofadr[j]
            slots[s] = {
                "pos": m.jnt_pos[j].copy(),
                "axis": m.jnt_axis[j] / np.linalg.norm(m.jnt_axis[j]),
                "range": rng,
                "limited": limited,
                "rest": float(d.qpos[m.jnt_qposadr[j]]),
                "damping": float(m.dof_damping[dof]),
                "frictionloss": float(m.dof_frictionloss[dof]),
                "armature": float(m.dof_armature[dof]),
                "invweight": float(m.dof_invweight0[dof]),
            }
            spans[s] = (rng[1] - rng[0]) if limited else 2 * np.pi
        primary = max(spans, key=spans.get)
        parts.append(
            _Part(
                b, sub, (pos0, quat0), mass, ipos, iquat, inertia, m.body_invweight0[b].copy(), slots, primary
            )
        )
    return parts


def load_object(folder: str | Path, cfg: LibraryConfig, tcfg: TemplateConfig) -> dict:
    """Host-side arrays of one converted object folder (unpadded)."""
    folder = Path(folder)
    xml = folder / "model.xml"
    if not xml.is_file():
        raise InputError(
            folder, None, "no model.xml", "convert it first: python -m converters.urdf2mjcf SRC -o DIR"
        )
    m = mujoco.MjModel.from_xml_path(str(xml))
    d = mujoco.MjData(m)
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "rest")
    if key >= 0:
        mujoco.mj_resetDataKeyframe(m, d, key)
    mujoco.mj_forward(m, d)
    parts = _parts(m, d, tcfg, str(xml))
    if not parts:
        raise InputError(xml, None, "object has no movable part", "the engine needs at least one joint")
    surf = sample_surface(m, d, cfg.num_points, seed=cfg.seed)
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").is_file() else {}
    lo, hi = surf.points.min(axis=0), surf.points.max(axis=0)
    moving = set(b for p in parts for b in p.subtree)
    return {
        "name": folder.name,
        "path": str(folder),
        "category": summary.get("category") or "unknown",
        "points": surf.points,
        "normals": surf.normals,
        "rgb": surf.rgb,
        "point_body": surf.body - 1,
        "center": (lo + hi) / 2,
        "parts": parts,
        "nbody": m.nbody - 1,
        "static": [b not in moving for b in range(1, m.nbody)],
        "part_links": [m.body(p.body).name for p in parts],
        "body_names": [m.body(b).name for b in range(1, m.nbody)],
    }


def build_library(
    folders: list[str | Path], cfg: LibraryConfig = LibraryConfig(), tcfg: TemplateConfig = TemplateConfig()
) -> tuple[ObjectLibrary, LibraryMeta]:
    """Pack converted object folders into an :class:`ObjectLibrary` (numpy arrays; ``jax.device_put`` it)."""
    objs = [load_object(f, cfg, tcfg) for f in folders]
    if not objs:
        raise ValueError("no objects")
    k = cfg.max_parts or max(len(o["parts"]) for o in objs)
    bn = cfg.max_bodies or max(o["nbody"] for o in objs)
    s = len(tcfg.slots)
    for o in objs:
        if len(o["parts"]) > k or o["nbody"] > bn:
            raise InputError(
                o["path"],
                None,
                f"{len(o['parts'])} parts / {o['nbody']} bodies exceed the library limits {k} / {bn}",
                "raise LibraryConfig.max_parts / max_bodies",
            )
    n = len(objs)
    cats = sorted({o["category"] for o in objs})
    z = np.zeros
    a = {
        "points": np.stack([o["points"] for o in objs]),
        "normals": np.stack([o["normals"] for o in objs]),
        "rgb": np.stack([o["rgb"] for o in objs]),
        "point_body": np.stack([o["point_body"] for o in objs]),
        "center": np.stack([o["center"] for o in objs]).astype(np.float32),
        "num_parts": np.array([len(o["parts"]) for o in objs], np.int32),
        "part_valid": z((n, k), bool),
        "part_subtree": z((n, k, bn), bool),
        "static_body": z((n, bn), bool),
        "category": np.array([cats.index(o["category"]) for o in objs], np.int32),
    }
    # Padding parts and slots get harmless values: unit mass and inertia, identity frames, inactive slots.
    t = {
        "frame_pos": z((n, k, 3), np.float32),
        "frame_quat": np.tile(np.float32([1, 0, 0, 0]), (n, k, 1)),
        "mass": np.ones((n, k), np.float32),
        "ipos": z((n, k, 3), np.float32),
        "iquat": np.tile(np.float32([1, 0, 0, 0]), (n, k, 1)),
        "inertia": np.ones((n, k, 3), np.float32),
        "invweight": np.ones((n, k, 2), np.float32),
        "active": z((n, k, s), bool),
        "pos": z((n, k, s, 3), np.float32),
        "axis": np.tile(np.float32([0, 0, 1]), (n, k, s, 1)),
        "range": z((n, k, s, 2), np.float32),
        "limited": np.ones((n, k, s), bool),
        "rest": z((n, k, s), np.float32),
        "damping": z((n, k, s), np.float32),
        "frictionloss": z((n, k, s), np.float32),
        "armature": z((n, k, s), np.float32),
        "slot_invweight": np.ones((n, k, s), np.float32),
        "primary": z((n, k), np.int32),
    }
    for i, o in enumerate(objs):
        a["static_body"][i, : o["nbody"]] = o["static"]
        for j, p in enumerate(o["parts"]):
            a["part_valid"][i, j] = True
            a["part_subtree"][i, j, [b - 1 for b in p.subtree]] = True
            t["frame_pos"][i, j], t["frame_quat"][i, j] = p.frame0
            t["mass"][i, j], t["ipos"][i, j], t["iquat"][i, j], t["inertia"][i, j] = (
                p.mass,
                p.ipos,
                p.iquat,
                p.inertia,
            )
            t["invweight"][i, j] = p.invweight
            t["primary"][i, j] = p.primary
            for sl, f in p.slots.items():
                t["active"][i, j, sl] = True
                for name in (
                    "pos",
                    "axis",
                    "range",
                    "limited",
                    "rest",
                    "damping",
                    "frictionloss",
                    "armature",
                ):
                    t[name][i, j, sl] = f[name]
                t["slot_invweight"][i, j, sl] = f["invweight"]
    meta = LibraryMeta(
        [o["name"] for o in objs],
        [o["path"] for o in objs],
        cats,
        [o["part_links"] for o in objs],
        [o["body_names"] for o in objs],
    )
    return ObjectLibrary(**a, parts=PartParams(**t)), meta


def to_device(lib: ObjectLibrary) -> ObjectLibrary:
    return jax.tree_util.tree_map(jnp.asarray, lib)
