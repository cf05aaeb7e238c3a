"""Anomaly types as URDF edits: turn a normal articulated object folder into an anomalous twin.

    python -m mjx_iad.anomalies SRC --type T --part LINK --severity X -o DIR [--end open|close] [--seed S]
    python -m mjx_iad.anomalies --list

:func:`inject` reads ``SRC/mobility.urdf`` (a PartNet-Mobility-style folder), edits the joint that
drives one movable part (link), copies every other file of the folder unchanged (meshes, textures,
``meta.json``, ``semantics.txt``) and writes ``DIR/mobility.urdf`` plus ``DIR/anomaly.json``::

    {"part": LINK, "joint": JOINT, "type": T, "severity": X, "params": {...}, "source": SRC}

``joint`` is the part's original joint (the one whose child is LINK; for a part driven by a stacked
chain, the last joint of the chain). ``params`` holds the concrete numbers of the edit (old and new
limits, tilt angle and axis, offset vector ...), in the joint frame (= the link frame, URDF units:
metres, radians) and, with a ``_world`` suffix, in the world (root-link) frame at the rest pose.
Everything is deterministic: the same (SRC, type, part, severity, params, seed) give the same bytes.
``semantics.txt`` is copied as is: it describes the part's designed function, not its defect.

Conventions. ``rest`` is the converter's rest value, 0 clipped into the range. The *opening* end of
a range is the end farther from rest (PartNet ranges may open towards negative values, e.g.
[-pi, 0] with rest 0; ties go to the upper end). The part's geometry (centre, extents) is that of
its visuals (collisions if it has none), plus links fixed to it, in its link frame. Edits that
change the hinge or slide keep the part's REST pose unchanged (the joint origin is recomputed from
the old rest pose), so an anomalous twin looks exactly like the normal object until it moves.
The one exception, by design, is ``range_limited`` with ``end="close"``: the part cannot close, so it
rests partly open.

The types (severity s in (0, 1]):

- ``range_limited``: the range loses 0.9 s of its span at the opening end (``end="open"``, default)
  or at the closing end (``end="close"``: the part cannot close fully; its rest pose becomes the new
  closing limit, so it rests partly open). A continuous joint becomes a revolute one with range
  +-pi (1 - 0.9 s) about rest (``end`` has no meaning there).
- ``over_travel``: the opening limit moves s * span further out (revolute spans capped at 2 pi;
  not applicable to continuous joints or revolute joints already spanning 2 pi).
- ``jammed``: range [rest, rest] (a continuous joint becomes revolute [0, 0]); the joint limits
  hold the part still. Severity is recorded but has no effect (a jammed part is fully jammed: the
  benchmark always uses 1.0).
- ``stiff``: joint damping multiplied by 100 * 100**s (x100 .. x10000, log-interpolated) from the
  URDF's damping (1.0 N s/m or N m s/rad where the URDF has none, as the converter does); friction
  is kept. (x10..x100 barely shows under a 50 N suction cup: the two-link cabinet's drawer still
  opens 86 % as far at x100; at x400 it opens a third, at x1000 a tenth.)
- ``axis_tilt``: the joint axis is rotated by 30 s degrees about a unit direction perpendicular to it,
  at a seeded angle around the axis (``seed``).
- ``pivot_offset`` (revolute, continuous): the hinge line moves perpendicular to the axis by
  0.5 s * (the part's extent along the move), towards the part's centre (a seeded perpendicular
  direction if the centre lies on the axis, e.g. a knob). At s = 1 an edge-hinged door turns about
  its middle. The link frame moves with the hinge: the link's visual, collision and inertial
  origins and its child joints' origins are shifted back, so the rest pose is unchanged.
- ``reversed`` (revolute, prismatic): the axis is negated (limits kept): opening moves the part
  into the body (contacts are off in the engine, so it passes through). Severity is recorded but has
  no effect (1.0 in the benchmark).
- ``type_swap`` (revolute <-> prismatic, single-joint parts): a revolute part slides along the
  initial direction of motion of its centre, axis x (centre - anchor), normalised, over
  (angle span) x (centre's distance from the axis), capped at the part's largest extent (range
  mapped linearly from the old one, rest at 0); if the centre lies on the axis (< 5 % of the
  part's size) it slides along the axis over half its largest extent. A prismatic part becomes a
  door hinged along one edge of its leading face (the face in the opening direction): the edge runs
  across the slide along one of the link frame's two axes most perpendicular to it, on one side of
  the face (axis and side seeded), range [0, pi/2], opening outwards. Severity is recorded but has no effect (1.0 in the
  benchmark).
- ``loose`` (single-joint parts): a spurious extra degree of freedom through an inserted empty link
  ``<link>_helper``: parent -(original joint)-> helper -(``<joint>_loose``)-> link. A revolute or
  continuous part gets a prismatic play along its hinge axis of +-0.05 s * (its largest extent)
  (a sagging hinge); a prismatic part gets a revolute wobble of +-10 s degrees about an axis
  perpendicular to the slide through the part's centre (seeded choice between the link frame's two
  axes most perpendicular to the slide). The engine's template runs (slide, hinge), (hinge, slide)
  and (slide, slide) chains, hence no hinge-on-hinge. The converter merges the helper link.

Bad input (unknown type, link or parameter, a link that is not a movable part, a type that does not
apply to the part's joint, severity outside (0, 1]) raises :class:`converters.errors.InputError`
naming the file or element and the fix; nothing is written then (the output is assembled in a
temporary folder and renamed into place).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from converters.atomic import atomic_folder
from converters.errors import InputError
from converters.kinematics import axis_angle_matrix, is_helper, joint_motion, link_poses, rest_value
from converters.urdf import Dynamics, Joint, Limit, Link, Origin, Robot, parse_urdf, to_xml, validate_tree

DEFAULT_DAMPING = 1.0  # converters.urdf2mjcf.ConvertOptions.damping: what a joint without <dynamics> gets
TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------
# Small geometry helpers
# ---------------------------------------------------------------------------------------------


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`converters.urdf.rpy_to_matrix` (R = Rz(y) Ry(p) Rx(r))."""
    sp = -float(np.clip(r[2, 0], -1.0, 1.0))
    pitch = math.asin(sp)
    if abs(sp) > 1.0 - 1e-12:  # gimbal lock: put everything in yaw
        return 0.0, pitch, math.atan2(-r[0, 1], r[1, 1])
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def origin_from_matrix(t: np.ndarray, like: Origin | None = None) -> Origin:
    """(4, 4) transform -> Origin; keeps ``like.rpy`` exactly when the rotation is unchanged."""
    if like is not None and np.allclose(t[:3, :3], like.matrix()[:3, :3], rtol=0.0, atol=1e-12):
        rpy = like.rpy
    else:
        rpy = matrix_to_rpy(t[:3, :3])
    return Origin(tuple(float(x) for x in t[:3, 3]), tuple(float(x) for x in rpy))


def _trans(v) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = v
    return t


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing unit ``a`` to a right-handed orthonormal frame (deterministic)."""
    ref = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _clean(x):
    """JSON-ready: numpy -> python, tuples -> lists (floats exact, so they match the URDF; -0.0 -> 0.0)."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_clean(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) + 0.0
    return x


# ---------------------------------------------------------------------------------------------
# The part being edited
# ---------------------------------------------------------------------------------------------


@dataclass
class Part:
    """One movable part of a robot: its link, the joint driving it and derived geometry."""

    robot: Robot
    link: str
    folder: Path  # where mesh paths resolve
    urdf: Path
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    @property
    def joint(self) -> Joint:
        return self.robot.parent_joint(self.link)

    @property
    def where(self) -> str:
        return f'<joint name="{self.joint.name}">'

    @property
    def rest(self) -> float:
        return rest_value(self.joint)

    @property
    def chain_length(self) -> int:
        n, j = 1, self.joint
        while is_helper(self.robot, j.parent):
            n += 1
            j = self.robot.parent_joint(j.parent)
        return n

    @property
    def span(self) -> float | None:
        r = self.joint.range
        return None if r is None else r[1] - r[0]

    @property
    def opens_up(self) -> bool:
        """True if the opening end is the upper limit (the end farther from rest; ties: upper)."""
        lo, hi = self.joint.range
        return hi - self.rest >= self.rest - lo

    @cached_property
    def world(self) -> np.ndarray:
        """(4, 4) link frame -> world at the rest pose of every joint."""
        q = {j.name: rest_value(j) for j in self.robot.joints if j.movable}
        return link_poses(self.robot, q)[self.link]

    @cached_property
    def vertices(self) -> np.ndarray:
        """(V, 3) the part's geometry in its link frame (visuals, else collisions; fixed children too)."""
        from converters.meshes import load_mesh_parts
        from converters.urdf2mjcf import resolve_mesh_path

        pts = []
        stack = [(self.link, np.eye(4))]
        while stack:
            name, t = stack.pop()
            lk = self.robot.link(name)
            for i, el in enumerate(lk.visuals or lk.collisions):
                g = el.geometry
                what = "visual" if lk.visuals else "collision"
                if g.kind == "mesh":
                    parts = load_mesh_parts(
                        resolve_mesh_path(g.filename, self.folder),
                        g.scale,
                        element=f'<link name="{name}">/{what}[{i}]',
                    )
                    v = np.concatenate([p.vertices for p in parts])
                elif g.kind == "box":
                    v = (
                        np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
                        * np.asarray(g.size)
                        / 2
                    )
                else:  # cylinder (along z) or sphere: their bounding boxes
                    r, h = g.radius, (g.length if g.kind == "cylinder" else 2 * g.radius)
                    v = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T * np.array(
                        [r, r, h / 2]
                    )
                m = t @ el.origin.matrix()
                pts.append(v @ m[:3, :3].T + m[:3, 3])
            for cj in self.robot.child_joints(name):
                if cj.type == "fixed":
                    stack.append((cj.child, t @ cj.origin.matrix()))
        if not pts:
            raise InputError(
                self.urdf,
                f'<link name="{self.link}">',
                "the part has no visual or collision geometry",
                "this anomaly type needs the part's shape; pick another type or add geometry",
            )
        return np.concatenate(pts)

    @cached_property
    def centre(self) -> np.ndarray:
        v = self.vertices
        return (v.min(axis=0) + v.max(axis=0)) / 2

    @cached_property
    def size(self) -> float:
        """Largest bounding-box extent of the part (link frame)."""
        v = self.vertices
        return float((v.max(axis=0) - v.min(axis=0)).max())

    def extent_along(self, d: np.ndarray) -> float:
        p = self.vertices @ d
        return float(p.max() - p.min())

    def to_world(self, v: np.ndarray, point: bool = False) -> np.ndarray:
        return self.world[:3, :3] @ v + (self.world[:3, 3] if point else 0.0)


# ---------------------------------------------------------------------------------------------
# Robot edits
# ---------------------------------------------------------------------------------------------


def _shift_link(robot: Robot, link: str, delta: np.ndarray) -> Robot:
    """Move ``link``'s frame by ``delta`` (old link coordinates) without moving anything attached to it."""
    delta = np.asarray(delta, float)

    def so(o: Origin) -> Origin:
        return Origin(tuple(float(x) for x in np.asarray(o.xyz) - delta), o.rpy)

    lk = robot.link(link)
    inertial = None if lk.inertial is None else replace(lk.inertial, origin=so(lk.inertial.origin))
    robot = robot.replace_link(
        link,
        visuals=tuple(replace(v, origin=so(v.origin)) for v in lk.visuals),
        collisions=tuple(replace(c, origin=so(c.origin)) for c in lk.collisions),
        inertial=inertial,
    )
    for cj in robot.child_joints(link):
        robot = robot.replace_joint(cj.name, origin=so(cj.origin))
    return robot


def _rejoint(robot: Robot, old: Joint, new: Joint, delta=None) -> Robot:
    """Replace joint ``old`` by ``new`` (same name), keeping the child's rest pose.

    ``delta`` (child link coordinates at rest) moves the child's frame, i.e. the joint anchor: the
    new origin is O' = O M_old(rest) T(delta) M_new(rest')^-1 and the child's contents shift by -delta.
    """
    delta = np.zeros(3) if delta is None else np.asarray(delta, float)
    p = old.origin.matrix() @ joint_motion(old, rest_value(old)) @ _trans(delta)
    t = p @ np.linalg.inv(joint_motion(new, rest_value(new)))
    robot = robot.replace_joint(
        old.name,
        **{f: getattr(new, f) for f in ("type", "axis", "limit", "dynamics")},
        origin=origin_from_matrix(t, like=old.origin),
    )
    if np.any(delta != 0):
        robot = _shift_link(robot, old.child, delta)
    return robot


def _limit(old: Limit | None, lower: float, upper: float) -> Limit:
    return Limit(float(lower), float(upper), old.effort if old else None, old.velocity if old else None)


def _axis_tuple(a: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(x) for x in _unit(np.asarray(a, float)))


# ---------------------------------------------------------------------------------------------
# The anomaly types: each returns (edited robot, params)
# ---------------------------------------------------------------------------------------------


def _range_limited(part: Part, s: float, end: str = "open") -> tuple[Robot, dict]:
    j = part.joint
    if end not in ("open", "close"):
        raise InputError(None, "--end", f"unknown end '{end}'", "use open or close")
    if j.type == "continuous":
        h = math.pi * (1.0 - 0.9 * s)
        params = {"old_range": None, "new_range": [-h, h], "end": "both", "old_rest": 0.0, "new_rest": 0.0}
        return part.robot.replace_joint(j.name, type="revolute", limit=_limit(j.limit, -h, h)), params
    lo, hi = j.range
    shrink = 0.9 * s * (hi - lo)
    open_upper = part.opens_up
    at_upper = open_upper if end == "open" else not open_upper
    nlo, nhi = (lo, hi - shrink) if at_upper else (lo + shrink, hi)
    new = replace(j, limit=_limit(j.limit, nlo, nhi))
    params = {
        "end": end,
        "opening_end": "upper" if open_upper else "lower",
        "old_range": [lo, hi],
        "new_range": [nlo, nhi],
        "old_rest": part.rest,
        "new_rest": rest_value(new),
    }
    return part.robot.replace_joint(j.name, limit=new.limit), params


def _over_travel(part: Part, s: float) -> tuple[Robot, dict]:
    j = part.joint
    lo, hi = j.range
    span = hi - lo
    grow = s * span
    if j.type == "revolute":
        grow = min(grow, TWO_PI - span)
    nlo, nhi = (lo, hi + grow) if part.opens_up else (lo - grow, hi)
    params = {
        "opening_end": "upper" if part.opens_up else "lower",
        "old_range": [lo, hi],
        "new_range": [nlo, nhi],
        "extra_travel": grow,
    }
    return part.robot.replace_joint(j.name, limit=_limit(j.limit, nlo, nhi)), params


def _jammed(part: Part, s: float) -> tuple[Robot, dict]:
    j = part.joint
    r = part.rest
    params = {
        "old_range": None if j.range is None else list(j.range),
        "new_range": [r, r],
        "note": "severity has no effect: a jammed part is fully jammed",
    }
    return part.robot.replace_joint(
        j.name, type="revolute" if j.type == "continuous" else j.type, limit=_limit(j.limit, r, r)
    ), params


def stiff_factor(s: float) -> float:
    """Damping multiplier of ``stiff``: 100 at s -> 0, 1000 at s = 0.5, 10000 at s = 1 (log-linear)."""
    return 100.0 * 100.0**s


def _stiff(part: Part, s: float) -> tuple[Robot, dict]:
    j = part.joint
    old = j.dynamics.damping if j.dynamics is not None and j.dynamics.damping > 0 else DEFAULT_DAMPING
    friction = j.dynamics.friction if j.dynamics is not None else 0.0
    factor = stiff_factor(s)
    params = {
        "old_damping": old,
        "old_damping_from_urdf": j.dynamics is not None and j.dynamics.damping > 0,
        "factor": factor,
        "new_damping": old * factor,
        "friction": friction,
    }
    return part.robot.replace_joint(
        j.name, dynamics=Dynamics(damping=old * factor, friction=friction)
    ), params


def _axis_tilt(part: Part, s: float, seed: int = 0) -> tuple[Robot, dict]:
    j = part.joint
    a = j.unit_axis
    e1, e2 = _perp_basis(a)
    phi = float(np.random.default_rng(seed).uniform(0.0, TWO_PI))
    w = math.cos(phi) * e1 + math.sin(phi) * e2
    angle = math.radians(30.0 * s)
    a_new = axis_angle_matrix(w, angle) @ a
    new = replace(j, axis=_axis_tuple(a_new))
    params = {
        "angle_deg": 30.0 * s,
        "seed": seed,
        "phi_deg": math.degrees(phi),
        "tilt_axis": w,
        "old_axis": a,
        "new_axis": new.axis,
        "tilt_axis_world": part.to_world(w),
        "old_axis_world": part.to_world(a),
        "new_axis_world": part.to_world(np.asarray(new.axis)),
    }
    return _rejoint(part.robot, j, new), params


def _pivot_offset(part: Part, s: float, seed: int = 0) -> tuple[Robot, dict]:
    j = part.joint
    a = j.unit_axis
    c = part.centre
    perp = c - (c @ a) * a
    if np.linalg.norm(perp) > 1e-3 * max(part.size, 1e-9):
        e, how = _unit(perp), "towards_centre"
    else:  # the centre is on the axis (a knob): a seeded perpendicular direction
        e1, e2 = _perp_basis(a)
        phi = float(np.random.default_rng(seed).uniform(0.0, TWO_PI))
        e, how = math.cos(phi) * e1 + math.sin(phi) * e2, "seeded"
    extent = part.extent_along(e)
    distance = 0.5 * s * extent
    delta = distance * e
    params = {
        "distance": distance,
        "extent": extent,
        "direction": how,
        "offset": delta,
        "offset_world": part.to_world(delta),
        "old_anchor_world": part.world[:3, 3],
        "new_anchor_world": part.to_world(delta, point=True),
        "axis_world": part.to_world(a),
    }
    if how == "seeded":
        params["seed"] = seed
    return _rejoint(part.robot, j, j, delta), params


def _reversed(part: Part, s: float) -> tuple[Robot, dict]:
    j = part.joint
    new = replace(j, axis=tuple(-float(x) for x in j.axis))
    params = {
        "old_axis": j.unit_axis,
        "new_axis": -j.unit_axis,
        "range": list(j.range),
        "note": "severity has no effect on reversed",
        "old_axis_world": part.to_world(j.unit_axis),
        "new_axis_world": part.to_world(-j.unit_axis),
    }
    return _rejoint(part.robot, j, new), params


def _type_swap(part: Part, s: float, seed: int = 0) -> tuple[Robot, dict]:
    j = part.joint
    lo, hi = j.range
    r = part.rest
    a = j.unit_axis
    params = {
        "old_type": j.type,
        "old_range": [lo, hi],
        "old_axis": a,
        "note": "severity has no effect on type_swap",
    }
    if j.type == "revolute":
        c = part.centre
        perp = c - (c @ a) * a
        dist = float(np.linalg.norm(perp))
        if dist > 0.05 * part.size:
            d = _unit(np.cross(a, perp))
            travel = min((hi - lo) * dist, part.size)
            how = "centre_motion"
        else:
            d, travel, how = a, 0.5 * part.size, "along_axis"
        k = travel / (hi - lo)
        new = replace(
            j, type="prismatic", axis=_axis_tuple(d), limit=_limit(j.limit, k * (lo - r), k * (hi - r))
        )
        params.update(
            {
                "new_type": "prismatic",
                "direction": how,
                "centre_distance": dist,
                "new_axis": new.axis,
                "new_axis_world": part.to_world(d),
                "new_range": list(new.range),
                "travel": travel,
            }
        )
        return _rejoint(part.robot, j, new), params
    # prismatic -> revolute: hinge along an edge of the leading face
    s_open = a if part.opens_up else -a
    rng = np.random.default_rng(seed)
    order = np.argsort(np.abs(np.eye(3) @ s_open), kind="stable")[
        :2
    ]  # link axes most perpendicular to the slide
    pick = int(order[int(rng.integers(2))])
    sign = 1.0 if rng.integers(2) == 0 else -1.0
    e = np.eye(3)[pick] - (np.eye(3)[pick] @ s_open) * s_open
    e = sign * _unit(e)
    h = np.cross(s_open, e)
    v = part.vertices
    c = part.centre
    point = (v @ s_open).max() * s_open + (v @ e).max() * e + (c @ h) * h
    new = replace(j, type="revolute", axis=_axis_tuple(h), limit=_limit(j.limit, 0.0, math.pi / 2))
    params.update(
        {
            "new_type": "revolute",
            "seed": seed,
            "hinge_point": point,
            "new_axis": new.axis,
            "hinge_point_world": part.to_world(point, point=True),
            "new_axis_world": part.to_world(h),
            "new_range": [0.0, math.pi / 2],
        }
    )
    return _rejoint(part.robot, j, new, point), params


def _loose(part: Part, s: float, seed: int = 0) -> tuple[Robot, dict]:
    robot, j, link = part.robot, part.joint, part.link
    helper, extra = f"{link}_helper", f"{j.name}_loose"  # free: checked by _not_applicable
    a = j.unit_axis
    damping = j.dynamics.damping if j.dynamics is not None and j.dynamics.damping > 0 else DEFAULT_DAMPING
    params = {"helper_link": helper, "extra_joint": extra}
    if j.type in ("revolute", "continuous"):
        play = 0.05 * s * part.size
        new = Joint(
            extra,
            "prismatic",
            helper,
            link,
            Origin(),
            _axis_tuple(a),
            Limit(-play, play),
            Dynamics(damping=damping),
        )
        delta = np.zeros(3)
        params.update(
            {"extra_type": "prismatic", "play": play, "axis": new.axis, "axis_world": part.to_world(a)}
        )
    else:
        rng = np.random.default_rng(seed)
        order = np.argsort(np.abs(np.eye(3) @ a), kind="stable")[:2]
        pick = int(order[int(rng.integers(2))])
        w = _unit(np.eye(3)[pick] - (np.eye(3)[pick] @ a) * a)
        wobble = math.radians(10.0 * s)
        delta = part.centre
        new = Joint(
            extra,
            "revolute",
            helper,
            link,
            Origin(tuple(float(x) for x in delta)),
            _axis_tuple(w),
            Limit(-wobble, wobble),
            Dynamics(damping=damping),
        )
        params.update(
            {
                "extra_type": "revolute",
                "seed": seed,
                "wobble_deg": 10.0 * s,
                "axis": new.axis,
                "axis_world": part.to_world(w),
                "pivot": delta,
                "pivot_world": part.to_world(delta, True),
            }
        )
    links, joints = [], []
    for lk in robot.links:
        if lk.name == link:
            links.append(Link(helper))
        links.append(lk)
    for jj in robot.joints:
        joints.append(replace(jj, child=helper) if jj.name == j.name else jj)
        if jj.name == j.name:
            joints.append(new)
    robot = replace(robot, links=tuple(links), joints=tuple(joints))
    if np.any(delta != 0):
        robot = _shift_link(robot, link, delta)  # the new joint's origin moved the link frame to delta
    return robot, params


# ---------------------------------------------------------------------------------------------
# Registry
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AnomalyType:
    name: str
    description: str
    joint_types: tuple[str, ...]  # joint types it applies to
    edit: Callable[..., tuple[Robot, dict]]
    params: tuple[str, ...] = ()  # extra keyword parameters it takes
    single_joint: bool = False  # only parts driven by one joint (not stacked chains)
    uses_severity: bool = True


ALL = ("revolute", "prismatic", "continuous")
LIMITED = ("revolute", "prismatic")
TYPES: dict[str, AnomalyType] = {
    t.name: t
    for t in (
        AnomalyType(
            "range_limited",
            "stops early: the range loses 0.9*severity of its span at the opening end "
            "(end=close: at the closing end, so it rests partly open)",
            ALL,
            _range_limited,
            ("end",),
        ),
        AnomalyType(
            "over_travel",
            "moves past its range: the opening limit grows by severity*span (hinges <= 2 pi)",
            LIMITED,
            _over_travel,
        ),
        AnomalyType(
            "jammed",
            "does not move: range [rest, rest] (severity has no effect)",
            ALL,
            _jammed,
            uses_severity=False,
        ),
        AnomalyType("stiff", "much higher damping: x100..x10000 (log-interpolated by severity)", ALL, _stiff),
        AnomalyType(
            "axis_tilt",
            "joint axis tilted by severity*30 deg about a seeded perpendicular direction",
            ALL,
            _axis_tilt,
            ("seed",),
        ),
        AnomalyType(
            "pivot_offset",
            "hinge line moved by severity*0.5*extent towards the part's centre, rest pose unchanged",
            ("revolute", "continuous"),
            _pivot_offset,
            ("seed",),
        ),
        AnomalyType(
            "reversed",
            "opens the other way (axis negated, limits kept): into the body (severity has no effect)",
            LIMITED,
            _reversed,
            uses_severity=False,
        ),
        AnomalyType(
            "type_swap",
            "revolute <-> prismatic: a door slides, a drawer swings on an edge (severity has no effect)",
            LIMITED,
            _type_swap,
            ("seed",),
            single_joint=True,
            uses_severity=False,
        ),
        AnomalyType(
            "loose",
            "spurious extra DoF via <link>_helper: hinge play +-0.05*severity*size along its axis, "
            "or slide wobble +-10*severity deg",
            ALL,
            _loose,
            ("seed",),
            single_joint=True,
        ),
    )
}


def movable_parts(robot: Robot) -> list[tuple[str, Joint]]:
    """(link, joint) of every movable part, in the URDF's joint order; helper links are not parts."""
    out = []
    for j in robot.joints:
        if j.movable and not is_helper(robot, j.child):
            out.append((j.child, j))
    return out


def _check_part(robot: Robot, link: str, urdf) -> None:
    where = f'<link name="{link}">'
    parts = [p for p, _ in movable_parts(robot)]
    hint = f"movable parts: {', '.join(parts) if parts else 'none'}"
    try:
        robot.link(link)
    except KeyError:
        raise InputError(urdf, where, "no such link", hint) from None
    j = robot.parent_joint(link)
    if j is None:
        raise InputError(urdf, where, "is the root link, not a movable part", hint)
    if is_helper(robot, link):
        child = robot.child_joints(link)[0].child
        raise InputError(
            urdf, where, "is a helper link of a stacked joint chain", f"pass the driven link '{child}'"
        )
    if not j.movable:
        raise InputError(urdf, where, f"is not a movable part: its joint '{j.name}' is {j.type}", hint)


def _not_applicable(part: Part, atype: AnomalyType) -> str | None:
    """Why ``atype`` cannot be applied to ``part`` (None if it can)."""
    j = part.joint
    if j.type not in atype.joint_types:
        return f"'{atype.name}' does not apply to a {j.type} joint (only {'/'.join(atype.joint_types)})"
    if atype.single_joint and part.chain_length > 1:
        return f"'{atype.name}' needs a part driven by one joint; this one has a chain of {part.chain_length}"
    if j.range is not None and j.range[1] - j.range[0] <= 0:
        return f"the joint's range {list(j.range)} is empty: the part does not move in the normal object"
    if atype.name == "over_travel" and j.type == "revolute" and j.range[1] - j.range[0] >= TWO_PI - 1e-9:
        return "'over_travel' cannot grow a revolute range that already spans 2 pi"
    if atype.name == "loose":
        taken = [n for n in (f"{part.link}_helper",) if n in {lk.name for lk in part.robot.links}]
        taken += [n for n in (f"{j.name}_loose",) if n in {jj.name for jj in part.robot.joints}]
        if taken:
            return f"'loose' would insert '{taken[0]}', but that name is taken"
    return None


def applicable_types(robot: Robot, link: str) -> list[str]:
    """Anomaly types that :func:`inject` accepts for ``link`` (registry order)."""
    part = Part(robot, link, Path("."), Path(robot.source or "."))
    return [name for name, t in TYPES.items() if _not_applicable(part, t) is None]


def describe_types() -> list[str]:
    return [
        f"{t.name:14s} [{'/'.join(t.joint_types)}{', one joint' if t.single_joint else ''}] {t.description}"
        for t in TYPES.values()
    ]


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------


def _resolve_urdf(src: Path) -> Path:
    if src.is_dir():
        urdf = src / "mobility.urdf"
        if urdf.is_file():
            return urdf
        cands = sorted(src.glob("*.urdf"))
        if len(cands) == 1:
            return cands[0]
        raise InputError(
            src, None, "folder has no mobility.urdf", "pass a PartNet-Mobility-style object folder"
        )
    raise InputError(src, None, "no such folder", "pass a PartNet-Mobility-style object folder")


def edit_robot(
    robot: Robot, type: str, part_link: str, severity: float, *, folder: Path | None = None, **params
) -> tuple[Robot, dict]:
    """The in-memory edit behind :func:`inject`: (anomalous robot, record without 'source')."""
    urdf = Path(robot.source) if robot.source else None
    if type not in TYPES:
        raise InputError(None, "--type", f"unknown anomaly type '{type}'", f"use one of {', '.join(TYPES)}")
    atype = TYPES[type]
    try:
        s = float(severity)
    except (TypeError, ValueError):
        raise InputError(
            None, "--severity", f"severity '{severity}' is not a number", "pass a number in (0, 1]"
        ) from None
    if not 0.0 < s <= 1.0:
        raise InputError(
            None, "--severity", f"severity {severity} is outside (0, 1]", "pass a number in (0, 1]"
        )
    allowed = set(atype.params) | {"seed"}
    for key, value in params.items():
        if key not in allowed:
            raise InputError(
                None,
                f"--{key}",
                f"'{type}' takes no parameter '{key}'",
                f"its parameters: {', '.join(sorted(allowed))}",
            )
        if key == "seed" and (isinstance(value, bool) or not isinstance(value, (int, np.integer))):
            raise InputError(None, "--seed", f"seed {value!r} is not an integer", "pass an integer seed")
    _check_part(robot, part_link, urdf)
    part = Part(
        robot,
        part_link,
        folder if folder is not None else (urdf.parent if urdf else Path(".")),
        urdf or Path("."),
    )
    why = _not_applicable(part, atype)
    if why is not None:
        ok = [n for n, t in TYPES.items() if _not_applicable(part, t) is None]
        raise InputError(
            urdf, part.where, why, f"types that apply to '{part_link}': {', '.join(ok) or 'none'}"
        )
    kwargs = {k: v for k, v in params.items() if k in atype.params}
    if "seed" in atype.params:
        kwargs["seed"] = int(params.get("seed", 0))
    new_robot, p = atype.edit(part, s, **kwargs)
    validate_tree(new_robot, urdf)
    p = {"joint_type": part.joint.type, **p}
    record = {"part": part_link, "joint": part.joint.name, "type": type, "severity": s, "params": _clean(p)}
    return new_robot, record


def inject(
    src_folder: str | Path,
    out_folder: str | Path,
    type: str,
    part_link: str,
    severity: float,
    *,
    record_source: str | None = None,
    **params,
) -> dict:
    """Write the anomalous twin of ``src_folder`` into ``out_folder``; return the anomaly record.

    ``params``: ``end`` (range_limited), ``seed`` (axis_tilt, pivot_offset, type_swap, loose; accepted
    and ignored by the others). ``record_source`` replaces the "source" recorded in anomaly.json
    (default: ``src_folder`` as given), e.g. to keep a benchmark build independent of temp paths.
    ``out_folder`` is replaced atomically if it exists. Raises InputError on bad input.
    """
    src, out = Path(src_folder), Path(out_folder)
    urdf = _resolve_urdf(src)
    if (src / "anomaly.json").exists():
        raise InputError(
            src / "anomaly.json",
            None,
            "the source is already an anomalous object",
            "inject into the normal object's folder",
        )
    if out.resolve() == src.resolve():
        raise InputError(out, None, "output folder is the source folder", "write the twin to a new folder")
    robot = parse_urdf(urdf)
    new_robot, record = edit_robot(robot, type, part_link, severity, folder=urdf.parent, **params)
    record["source"] = str(src) if record_source is None else record_source
    text = to_xml(new_robot)
    parse_urdf_text_check(text, urdf)

    with atomic_folder(out) as tmp:
        skip = {urdf.name, "anomaly.json"}
        for item in sorted(src.iterdir()):
            if item.name in skip:
                continue
            if item.is_dir():
                shutil.copytree(item, tmp / item.name)
            else:
                shutil.copy2(item, tmp / item.name)
        (tmp / "mobility.urdf").write_text(text)
        (tmp / "anomaly.json").write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
    return record


def parse_urdf_text_check(text: str, urdf: Path) -> None:
    """The written URDF must read back (catches an edit the parser would reject)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "mobility.urdf"
        p.write_text(text)
        try:
            parse_urdf(p)
        except InputError as e:
            raise InputError(urdf, e.element, f"the edited URDF is invalid: {e.message}", e.hint) from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_iad.anomalies",
        description="Write the anomalous twin of a PartNet-Mobility-style object folder: one part's joint edited "
        "(DIR/mobility.urdf), every other file copied, the edit recorded in DIR/anomaly.json.",
    )
    parser.add_argument("src", nargs="?", help="normal object folder (holding mobility.urdf)")
    parser.add_argument("--type", help="anomaly type (see --list)")
    parser.add_argument("--part", help="the movable part's link name, e.g. link_0")
    parser.add_argument("--severity", type=float, default=None, help="in (0, 1]")
    parser.add_argument("-o", "--out", help="output folder (replaced atomically if it exists)")
    parser.add_argument(
        "--end",
        choices=("open", "close"),
        default=None,
        help="range_limited: which end of the range moves (default open)",
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed for seeded choices (tilt direction, hinge edge)"
    )
    parser.add_argument(
        "--list", action="store_true", help="list the anomaly types with one-line descriptions"
    )
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(describe_types()))
        return 0
    missing = [
        f
        for f, v in (
            ("SRC", args.src),
            ("--type", args.type),
            ("--part", args.part),
            ("--severity", args.severity),
            ("-o", args.out),
        )
        if v is None
    ]
    if missing:
        print(f"anomalies: error: missing {', '.join(missing)} (or pass --list)", file=sys.stderr)
        return 2
    params = {"seed": args.seed}
    if args.end is not None:
        params["end"] = args.end
    try:
        rec = inject(args.src, args.out, args.type, args.part, args.severity, **params)
    except InputError as e:
        print(f"anomalies: error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {args.out}: {rec['type']} on {rec['part']} (joint {rec['joint']}), severity {rec['severity']}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
