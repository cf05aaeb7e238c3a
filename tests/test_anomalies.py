"""Anomaly injection: every type changes the motion of a part in C MuJoCo the way it says, normal
objects do not look anomalous to the same detectors, and bad input fails cleanly.

Protocol. A part is probed by a fixed policy derived from the NORMAL object's part ("nominal": its
joint kind, opening direction, range, shape), the way a motion prior would expect it to behave:
- ``open``: pulls along the outward face normal at the front face (re-gripping the same material
  point after every pull) until the nominal range would be covered 1.3 times;
- ``pull``: one such pull from rest; ``push``: one push into the body from rest;
- ``side``: one pull across the nominal motion (along a hinge's axis, across a slide).
Measurements are normalised by the part's own nominal range and the 0.18 m action distance, so the
per-type signatures below compare objects of different sizes and ranges.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from converters.errors import InputError
from converters.urdf import parse_urdf
from converters.urdf2mjcf import convert, visual_vertices
from mjx_iad import anomalies as A
from mjx_iad.objects.registry import generate
from mjx_iad.sim.cpu import CpuSim
from tests.conftest import ROOT, TWO_LINK

DRAWER, DOOR = "link_0", "link_1"
DIST = 0.18  # action distance (SuctionConfig.distance)

# (case id, type, link, severity, params)
CASES = [
    ("range_limited-drawer", "range_limited", DRAWER, 0.5, {}),
    ("range_limited-door", "range_limited", DOOR, 0.5, {}),
    ("range_limited_close-drawer", "range_limited", DRAWER, 0.5, {"end": "close"}),
    ("over_travel-drawer", "over_travel", DRAWER, 0.5, {}),
    ("over_travel-door", "over_travel", DOOR, 0.5, {}),
    ("jammed-drawer", "jammed", DRAWER, 1.0, {}),
    ("jammed-door", "jammed", DOOR, 1.0, {}),
    ("stiff-drawer", "stiff", DRAWER, 0.5, {}),
    ("stiff-door", "stiff", DOOR, 0.5, {}),
    ("stiff_low-drawer", "stiff", DRAWER, 0.3, {}),
    ("axis_tilt-drawer", "axis_tilt", DRAWER, 0.5, {"seed": 3}),
    ("axis_tilt-door", "axis_tilt", DOOR, 0.5, {"seed": 3}),
    ("pivot_offset-door", "pivot_offset", DOOR, 0.5, {}),
    ("reversed-drawer", "reversed", DRAWER, 1.0, {}),
    ("reversed-door", "reversed", DOOR, 1.0, {}),
    ("type_swap-drawer", "type_swap", DRAWER, 1.0, {"seed": 0}),
    ("type_swap-door", "type_swap", DOOR, 1.0, {}),
    ("loose-drawer", "loose", DRAWER, 0.5, {"seed": 3}),
    ("loose-door", "loose", DOOR, 0.5, {}),
]


# ---------------------------------------------------------------------------------------------
# Probing
# ---------------------------------------------------------------------------------------------


def _body_points(m: mujoco.MjModel, d: mujoco.MjData, body: int) -> np.ndarray:
    return visual_vertices(m, d, body)


def _rest_data(m):
    d = mujoco.MjData(m)
    d.qpos[:] = m.key_qpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "rest")]
    mujoco.mj_kinematics(m, d)
    return d


@dataclass
class Nominal:
    """What a normal part is expected to be: read from a NORMAL model at rest (world frame)."""

    body: str
    kind: str  # hinge | slide
    axis: np.ndarray  # unit; positive motion along / about it opens the part
    anchor: np.ndarray  # a point of the hinge line (slides: the joint position)
    span: float
    centre: np.ndarray
    points: np.ndarray  # the part's visual vertices at rest
    p: np.ndarray  # contact point: the front face, in line with the centre
    n: np.ndarray  # outward normal there (= the opening direction of that point)

    @property
    def size(self) -> float:
        return float((self.points.max(0) - self.points.min(0)).max())

    def side_direction(self) -> np.ndarray:
        """A pull the nominal part cannot follow: along a hinge's axis, diagonally across a slide."""
        if self.kind == "hinge":
            return self.axis
        e1 = np.cross(self.axis, [0.0, 0.0, 1.0])
        e1 = e1 / np.linalg.norm(e1) if np.linalg.norm(e1) > 1e-6 else np.array([0.0, 1.0, 0.0])
        e2 = np.cross(self.axis, e1)
        return (e1 + e2) / np.linalg.norm(e1 + e2)


def nominal(sim: CpuSim, body_name: str) -> Nominal:
    m = sim.model
    d = _rest_data(m)
    body = m.body(body_name).id
    jnt = m.body_jntadr[body]
    assert m.body_jntnum[body] == 1, "nominal parts have one joint"
    r = d.xmat[body].reshape(3, 3)
    axis = r @ m.jnt_axis[jnt]
    anchor = d.xpos[body] + r @ m.jnt_pos[jnt]
    lo, hi = m.jnt_range[jnt]
    q0 = sim.rest_qpos[m.jnt_qposadr[jnt]]
    if hi - q0 < q0 - lo:
        axis = -axis
    pts = _body_points(m, d, body)
    centre = (pts.min(0) + pts.max(0)) / 2
    kind = "hinge" if m.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_HINGE else "slide"
    o = axis if kind == "slide" else np.cross(axis, centre - anchor)
    o = o / np.linalg.norm(o)
    p = centre + o * ((pts - centre) @ o).max()
    return Nominal(body_name, kind, axis, anchor, float(hi - lo), centre, pts, p, o)


@dataclass
class Run:
    poses: list  # (x, R) of the body at rest and after each action
    contact: np.ndarray  # (T, 3) contact point (the gripped material point) after every step
    q: np.ndarray


def _pose(sim, q, body):
    return sim.body_pose(q, body)


def run(sim: CpuSim, nom: Nominal, u_of, pulls: int = 1, q0=None) -> Run:
    """``pulls`` actions at the nominal contact point; ``u_of(n)`` -> action direction from the current normal."""
    m = sim.model
    body = m.body(nom.body).id
    q = sim.rest_qpos.copy() if q0 is None else q0.copy()
    x0, r0 = _pose(sim, q, body)
    p_l, n_l = r0.T @ (nom.p - x0), r0.T @ nom.n
    poses, contact = [(x0, r0)], [x0 + r0 @ p_l]
    for _ in range(pulls):
        x, r = _pose(sim, q, body)
        out = sim.act(q, body, x + r @ p_l, r @ n_l, u_of(r @ n_l))
        for qq in out.qpos_trace:
            xx, rr = _pose(sim, qq, body)
            contact.append(xx + rr @ p_l)
        q = out.qpos
        poses.append(_pose(sim, q, body))
    return Run(poses, np.array(contact), q)


@dataclass
class Motion:
    angle: float  # rad, rotation of the part from rest
    rot_axis: np.ndarray | None
    translation: np.ndarray  # body-origin displacement
    contact: np.ndarray  # contact-point displacement
    pivot_u: float | None  # hinge line position along (hinge -> centre), in units of the part's extent

    def motion_axis(self) -> np.ndarray | None:
        if self.angle > 0.05:
            return self.rot_axis
        n = np.linalg.norm(self.translation)
        return self.translation / n if n > 1e-4 else None


def motion(nom: Nominal, r: Run) -> Motion:
    (x0, r0), (x1, r1) = r.poses[0], r.poses[-1]
    rel = r1 @ r0.T
    rv = Rotation.from_matrix(rel).as_rotvec()
    angle = float(np.linalg.norm(rv))
    rot_axis = rv / angle if angle > 1e-9 else None
    t = x1 - rel @ x0  # y -> rel y + t maps rest points to their final positions
    pivot_u = None
    if angle > 0.05:
        pivot = np.linalg.lstsq(np.eye(3) - rel, t, rcond=None)[0]  # a point of the rotation axis
        e = nom.centre - nom.anchor
        e -= (e @ nom.axis) * nom.axis
        e /= np.linalg.norm(e)
        proj = nom.points @ e
        pivot_u = float((pivot @ e - proj.min()) / (proj.max() - proj.min()))
    return Motion(angle, rot_axis, x1 - x0, r.contact[-1] - r.contact[0], pivot_u)


@dataclass
class Features:
    reach: float  # after the open sequence, fraction of the nominal range covered
    pull: Motion
    push: Motion
    side: Motion
    pull_contact: np.ndarray  # contact trajectory of the single pull

    @property
    def m_pull(self) -> float:
        return float(np.linalg.norm(self.pull.contact)) / DIST

    @property
    def m_push(self) -> float:
        return float(np.linalg.norm(self.push.contact)) / DIST

    @property
    def m_side(self) -> float:
        return float(np.linalg.norm(self.side.contact)) / DIST


def probe(sim: CpuSim, nom: Nominal) -> Features:
    arm = 1.0 if nom.kind == "slide" else float(np.linalg.norm(np.cross(nom.axis, nom.p - nom.anchor)))
    pulls = math.ceil(1.3 * nom.span * arm / DIST) + 1
    opened = run(sim, nom, lambda n: n, pulls)
    om = motion(nom, opened)
    reach = (om.angle if nom.kind == "hinge" else om.translation @ nom.axis) / nom.span
    pull = run(sim, nom, lambda n: n)
    side_u = nom.side_direction()
    return Features(
        reach=float(reach),
        pull=motion(nom, pull),
        push=motion(nom, run(sim, nom, lambda n: -n)),
        side=motion(nom, run(sim, nom, lambda n: side_u)),
        pull_contact=pull.contact,
    )


# ---------------------------------------------------------------------------------------------
# Per-type anomaly signatures: (reference features of a normal part, observed features) -> bool
# ---------------------------------------------------------------------------------------------


def _rotates(f: Features) -> bool:
    return f.pull.angle > 0.05


def _axis_angle_deg(a, b) -> float:
    if a is None or b is None:
        return 90.0
    return math.degrees(math.acos(min(1.0, abs(float(a @ b)))))


SIGNATURES = {
    "range_limited": lambda ref, obs: ref.reach > 0.9 and obs.reach < ref.reach - 0.1,
    "over_travel": lambda ref, obs: obs.reach > ref.reach + 0.1,
    "jammed": lambda ref, obs: ref.m_pull > 0.3 and obs.m_pull < 0.02,
    "stiff": lambda ref, obs: obs.m_pull < ref.m_pull / 3,
    "axis_tilt": lambda ref, obs: _axis_angle_deg(ref.pull.motion_axis(), obs.pull.motion_axis()) > 5.0,
    "pivot_offset": lambda ref, obs: (
        _rotates(ref) and _rotates(obs) and abs(obs.pull.pivot_u - ref.pull.pivot_u) > 0.1
    ),
    "reversed": lambda ref, obs: ref.m_push < 0.05 and obs.m_push > 0.2,
    "type_swap": lambda ref, obs: _rotates(ref) != _rotates(obs) and obs.m_pull > 0.2,
    "loose": lambda ref, obs: ref.m_side < 0.005 and obs.m_side > 0.02,
}


# ---------------------------------------------------------------------------------------------
# Fixtures: the normal cabinet and every twin, converted once
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("anomalies")


@pytest.fixture(scope="module")
def normal(workdir):
    convert(TWO_LINK, workdir / "normal_mjcf")
    sim = CpuSim(workdir / "normal_mjcf" / "model.xml")
    noms = {link: nominal(sim, link) for link in (DRAWER, DOOR)}
    return sim, noms, {link: probe(sim, noms[link]) for link in (DRAWER, DOOR)}


@pytest.fixture(scope="module")
def twins(workdir):
    out = {}
    for cid, atype, link, sev, params in CASES:
        rec = A.inject(TWO_LINK, workdir / cid, atype, link, sev, **params)
        convert(workdir / cid, workdir / f"{cid}_mjcf")
        out[cid] = (CpuSim(workdir / f"{cid}_mjcf" / "model.xml"), rec)
    return out


@pytest.fixture(scope="module")
def features(normal, twins):
    _, noms, _ = normal
    return {
        cid: probe(sim, noms[link]) for (cid, _, link, _, _), (sim, _) in ((c, twins[c[0]]) for c in CASES)
    }


def _visual_rest(sim: CpuSim) -> tuple[np.ndarray, np.ndarray]:
    m = sim.model
    d = _rest_data(m)
    g = [i for i in range(m.ngeom) if m.geom_group[i] == 2]
    return d.geom_xpos[g].copy(), d.geom_xmat[g].copy()


def _jq(sim, q, joint):
    m = sim.model
    return float(q[m.jnt_qposadr[m.joint(joint).id]])


# ---------------------------------------------------------------------------------------------
# Every type, on the drawer and / or the door
# ---------------------------------------------------------------------------------------------


def test_every_type_is_tested():
    assert {c[1] for c in CASES} == set(A.TYPES)
    assert {c[1] for c in CASES if c[3] < 1.0} >= {t for t, v in A.TYPES.items() if v.uses_severity}


@pytest.mark.parametrize("cid", [c[0] for c in CASES if c[0] != "range_limited_close-drawer"])
def test_rest_pose_unchanged(normal, twins, cid):
    """Every twin except the closing-end range limit looks exactly like the normal cabinet at rest."""
    pos0, mat0 = _visual_rest(normal[0])
    pos, mat = _visual_rest(twins[cid][0])
    np.testing.assert_allclose(pos, pos0, atol=1e-6)
    np.testing.assert_allclose(mat, mat0, atol=1e-6)


@pytest.mark.parametrize(
    "cid", [c[0] for c in CASES if c[0] not in ("range_limited_close-drawer", "stiff_low-drawer")]
)
def test_signature_fires(normal, features, cid):
    atype, link = next((c[1], c[2]) for c in CASES if c[0] == cid)
    ref = normal[2][link]
    assert SIGNATURES[atype](ref, features[cid]), (ref, features[cid])


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_normal_parts_reach_their_range_and_move(normal, link):
    ref = normal[2][link]
    assert ref.reach == pytest.approx(1.0, abs=0.02)
    assert ref.m_pull > 0.5 and ref.m_push < 0.01 and ref.m_side < 0.002


@pytest.mark.parametrize("link, joint", [(DRAWER, "joint_0"), (DOOR, "joint_1")])
def test_range_limited_stops_at_the_new_limit(normal, twins, features, link, joint):
    cid = f"range_limited-{'drawer' if link == DRAWER else 'door'}"
    sim, rec = twins[cid]
    new_hi = rec["params"]["new_range"][1]
    assert new_hi == pytest.approx(rec["params"]["old_range"][1] * (1 - 0.45))
    ref, obs = normal[2][link], features[cid]
    assert obs.reach == pytest.approx(new_hi / ref_span(normal, link), abs=0.02)
    assert obs.reach < ref.reach - 0.3


def ref_span(normal, link):
    return normal[1][link].span


def test_range_limited_closing_end_rests_open_and_cannot_close(normal, twins):
    sim, rec = twins["range_limited_close-drawer"]
    lo = rec["params"]["new_range"][0]
    assert lo == pytest.approx(0.9 * 0.5 * 0.35) and rec["params"]["new_rest"] == pytest.approx(lo)
    assert _jq(sim, sim.rest_qpos, "joint_0") == pytest.approx(lo)
    # Push both drawers closed from the same open state (q = 0.3), twice: the normal one closes fully,
    # the twin stops at its new closed limit.
    nsim, nom = normal[0], normal[1][DRAWER]
    opened = replace(nom, p=nom.p + 0.3 * nom.axis)
    finals = []
    for s in (nsim, sim):
        q0 = s.rest_qpos.copy()
        q0[s.model.jnt_qposadr[s.model.joint("joint_0").id]] = 0.3
        finals.append(_jq(s, run(s, opened, lambda n: -n, pulls=2, q0=q0).q, "joint_0"))
    assert finals[0] < 0.01
    assert finals[1] == pytest.approx(lo, abs=0.01)


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_over_travel_goes_past_the_normal_limit(normal, twins, features, link):
    cid = f"over_travel-{'drawer' if link == DRAWER else 'door'}"
    sim, rec = twins[cid]
    assert rec["params"]["new_range"][1] == pytest.approx(1.5 * rec["params"]["old_range"][1])
    assert normal[2][link].reach <= 1.01
    assert features[cid].reach > 1.2  # past the normal upper limit (1.0 of the nominal range)


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_jammed_does_not_move(normal, features, link):
    obs = features[f"jammed-{'drawer' if link == DRAWER else 'door'}"]
    assert normal[2][link].m_pull > 0.5
    assert obs.m_pull < 0.01 and obs.reach < 0.01 and obs.pull.angle < 1e-3


@pytest.mark.parametrize(
    "cid, link", [("stiff-drawer", DRAWER), ("stiff-door", DOOR), ("stiff_low-drawer", DRAWER)]
)
def test_stiff_moves_far_less(normal, twins, features, cid, link):
    ref, obs = normal[2][link], features[cid]
    sev = twins[cid][1]["severity"]
    assert twins[cid][1]["params"]["factor"] == pytest.approx(A.stiff_factor(sev))
    assert obs.m_pull > 1e-3  # it still moves (unlike jammed)
    # x1000 (severity 0.5): a tenth or less; x400 (0.3, the benchmark's lowest): about a third
    assert obs.m_pull < ref.m_pull / (3 if sev >= 0.5 else 2.5), (obs.m_pull, ref.m_pull)
    if sev >= 0.5:
        assert obs.m_pull < ref.m_pull / 8


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_axis_tilt_tilts_the_motion_axis_by_the_injected_angle(normal, twins, features, link):
    cid = f"axis_tilt-{'drawer' if link == DRAWER else 'door'}"
    rec = twins[cid][1]
    ref, obs = normal[2][link], features[cid]
    tilt = _axis_angle_deg(ref.pull.motion_axis(), obs.pull.motion_axis())
    assert tilt == pytest.approx(rec["params"]["angle_deg"], abs=0.5)
    assert rec["params"]["angle_deg"] == pytest.approx(15.0)
    new_axis = np.array(rec["params"]["new_axis_world"])
    assert _axis_angle_deg(new_axis, obs.pull.motion_axis()) < 0.5


def test_pivot_offset_keeps_the_look_and_moves_the_hinge(normal, twins, features):
    sim, rec = twins["pivot_offset-door"]
    ref, obs = normal[2][DOOR], features["pivot_offset-door"]
    # rest pose identical (test_rest_pose_unchanged), the contact point's trajectory is not
    assert np.linalg.norm(obs.pull_contact - ref.pull_contact, axis=1).max() > 0.02
    assert ref.pull.pivot_u == pytest.approx(0.0, abs=0.05)  # the normal door turns about its edge
    assert obs.pull.pivot_u == pytest.approx(0.25, abs=0.05)  # severity 0.5: a quarter of the width in
    assert rec["params"]["distance"] == pytest.approx(0.25 * rec["params"]["extent"])


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_reversed_moves_into_the_body_under_a_push(normal, features, link):
    ref = normal[2][link]
    obs = features[f"reversed-{'drawer' if link == DRAWER else 'door'}"]
    nom = normal[1][link]
    assert ref.m_push < 0.01  # the normal part stays at its closed limit
    assert obs.m_push > 0.5
    assert obs.push.contact @ nom.n < -0.1  # it went inwards, against the opening direction
    assert obs.reach < 0.01  # and does not open


def test_type_swap_door_slides_and_drawer_swings(normal, twins, features):
    door, drawer = features["type_swap-door"], features["type_swap-drawer"]
    assert normal[2][DOOR].pull.angle > 0.2 and door.pull.angle < 1e-3
    assert np.linalg.norm(door.pull.translation) > 0.1
    assert normal[2][DRAWER].pull.angle < 1e-3 and drawer.pull.angle > 0.2
    rec = twins["type_swap-door"][1]
    assert rec["params"]["new_type"] == "prismatic"
    assert _axis_angle_deg(door.pull.motion_axis(), np.array(rec["params"]["new_axis_world"])) < 0.5


@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_loose_extra_dof_moves_under_a_sideways_pull(normal, twins, features, link):
    cid = f"loose-{'drawer' if link == DRAWER else 'door'}"
    sim, rec = twins[cid]
    ref, obs = normal[2][link], features[cid]
    m = sim.model
    extra = rec["params"]["extra_joint"]
    assert m.njnt == normal[0].model.njnt + 1  # the helper link merged: one body, one more joint
    assert m.body(link).jntnum[0] == 2
    with pytest.raises(KeyError):
        normal[0].model.joint(extra)
    assert ref.m_side < 0.002 and obs.m_side > 0.05
    nom = normal[1][link]
    side = run(sim, nom, lambda n: nom.side_direction())
    q_extra = _jq(sim, side.q, extra)
    limit = rec["params"]["play"] if link == DOOR else math.radians(rec["params"]["wobble_deg"])
    assert abs(q_extra) > 0.5 * limit


# ---------------------------------------------------------------------------------------------
# Normal objects do not trigger the detectors
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def storage_normals(workdir, normal):
    out = {"cabinet": (normal[1], normal[2])}
    for seed in (1, 2):
        generate("StorageFurniture", seed).write(workdir / f"sf{seed}")
        convert(workdir / f"sf{seed}", workdir / f"sf{seed}_mjcf")
        sim = CpuSim(workdir / f"sf{seed}_mjcf" / "model.xml")
        noms = {link: nominal(sim, link) for link in (DRAWER, DOOR)}  # seeds 1, 2: link_0 drawer, link_1 door
        assert noms[DRAWER].kind == "slide" and noms[DOOR].kind == "hinge"
        out[f"sf{seed}"] = (noms, {link: probe(sim, noms[link]) for link in (DRAWER, DOOR)})
    return out


@pytest.mark.parametrize("a, b", [("cabinet", "sf1"), ("sf1", "sf2"), ("sf2", "cabinet")])
@pytest.mark.parametrize("link", [DRAWER, DOOR])
def test_normal_vs_normal_triggers_no_signature(storage_normals, a, b, link):
    ref, obs = storage_normals[a][1][link], storage_normals[b][1][link]
    fired = [t for t, sig in SIGNATURES.items() if sig(ref, obs)]
    assert not fired, (fired, ref, obs)


# ---------------------------------------------------------------------------------------------
# Records, determinism, geometry helpers
# ---------------------------------------------------------------------------------------------


def test_record_and_copied_files(workdir, twins):
    out = workdir / "axis_tilt-door"
    rec = json.loads((out / "anomaly.json").read_text())
    assert rec == twins["axis_tilt-door"][1]
    assert set(rec) == {"part", "joint", "type", "severity", "params", "source"}
    assert rec["part"] == DOOR and rec["joint"] == "joint_1" and rec["source"] == str(TWO_LINK)
    src = {p.relative_to(TWO_LINK) for p in TWO_LINK.rglob("*") if p.is_file()}
    dst = {p.relative_to(out) for p in out.rglob("*") if p.is_file()}
    assert dst == src | {Path("anomaly.json")}
    for f in src - {Path("mobility.urdf")}:
        assert (out / f).read_bytes() == (TWO_LINK / f).read_bytes()
    robot = parse_urdf(out / "mobility.urdf")
    assert robot.joint("joint_1").axis == tuple(rec["params"]["new_axis"])


def test_deterministic_and_seeded(tmp_path):
    a = A.inject(TWO_LINK, tmp_path / "a", "axis_tilt", DOOR, 0.7, seed=5)
    b = A.inject(TWO_LINK, tmp_path / "b", "axis_tilt", DOOR, 0.7, seed=5)
    c = A.inject(TWO_LINK, tmp_path / "c", "axis_tilt", DOOR, 0.7, seed=6)
    assert (tmp_path / "a" / "mobility.urdf").read_bytes() == (tmp_path / "b" / "mobility.urdf").read_bytes()
    assert a["params"] == b["params"] and a["params"]["tilt_axis"] != c["params"]["tilt_axis"]
    assert (tmp_path / "a" / "anomaly.json").read_text() == (tmp_path / "b" / "anomaly.json").read_text()


def test_rpy_round_trip():
    rng = np.random.default_rng(0)
    from converters.urdf import rpy_to_matrix

    for rpy in list(rng.uniform(-3, 3, (20, 3))) + [(0.3, math.pi / 2, 0.2), (0.1, -math.pi / 2, 1.0)]:
        r = rpy_to_matrix(tuple(rpy))
        np.testing.assert_allclose(rpy_to_matrix(A.matrix_to_rpy(r)), r, atol=1e-12)


def test_nonzero_rest_and_real_object(tmp_path):
    """A real PartNet part resting at its upper limit (Bucket_100441: range [-2pi, -1.59], rest -1.59):
    tilting, reversing and swapping keep its rest pose; the closing end is the upper one."""
    from tests.conftest import PARTNET

    src = PARTNET / "Bucket_100441"
    if not (src / "mobility.urdf").is_file():
        pytest.skip("real PartNet-Mobility samples not found")
    convert(src, tmp_path / "n")
    pos0, mat0 = _visual_rest(CpuSim(tmp_path / "n" / "model.xml"))
    for t, params in (
        ("axis_tilt", {"seed": 1}),
        ("reversed", {}),
        ("type_swap", {}),
        ("pivot_offset", {}),
        ("over_travel", {}),
    ):
        rec = A.inject(src, tmp_path / t, t, "link_0", 0.6, **params)
        convert(tmp_path / t, tmp_path / f"{t}_m")
        pos, mat = _visual_rest(CpuSim(tmp_path / f"{t}_m" / "model.xml"))
        np.testing.assert_allclose(pos, pos0, atol=1e-6, err_msg=t)
        np.testing.assert_allclose(mat, mat0, atol=1e-6, err_msg=t)
        if t == "over_travel":
            assert rec["params"]["opening_end"] == "lower"
            assert rec["params"]["new_range"][1] == rec["params"]["old_range"][1]


def test_applicability():
    robot = parse_urdf(TWO_LINK / "mobility.urdf")
    assert "pivot_offset" not in A.applicable_types(robot, DRAWER)
    assert set(A.applicable_types(robot, DOOR)) == set(A.TYPES)
    assert [p for p, _ in A.movable_parts(robot)] == [DRAWER, DOOR]


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "atype, link, sev, params, needles",
    [
        ("banana", DOOR, 0.5, {}, ["unknown anomaly type 'banana'", "range_limited"]),
        ("jammed", "link_9", 0.5, {}, ['link name="link_9"', "no such link", "link_0, link_1"]),
        ("jammed", "link_2", 0.5, {}, ['link name="link_2"', "not a movable part", "fixed"]),
        ("jammed", "base", 0.5, {}, ["root link"]),
        (
            "pivot_offset",
            DRAWER,
            0.5,
            {},
            ['joint name="joint_0"', "does not apply to a prismatic joint", "fix:"],
        ),
        ("jammed", DOOR, 0.0, {}, ["severity 0.0 is outside (0, 1]"]),
        ("jammed", DOOR, 1.5, {}, ["severity 1.5 is outside (0, 1]"]),
        ("jammed", DOOR, float("nan"), {}, ["outside (0, 1]"]),
        ("jammed", DOOR, 0.5, {"end": "open"}, ["'jammed' takes no parameter 'end'"]),
        ("range_limited", DOOR, 0.5, {"end": "middle"}, ["unknown end 'middle'"]),
    ],
)
def test_bad_input_raises(tmp_path, atype, link, sev, params, needles):
    with pytest.raises(InputError) as e:
        A.inject(TWO_LINK, tmp_path / "out", atype, link, sev, **params)
    for n in needles:
        assert n in str(e.value), (n, str(e.value))
    assert not list(tmp_path.iterdir()), "nothing may be written"


def test_inapplicable_on_chains_and_stacking(tmp_path):
    A.inject(TWO_LINK, tmp_path / "loose", "loose", DOOR, 0.5)
    with pytest.raises(InputError, match="already an anomalous object"):
        A.inject(tmp_path / "loose", tmp_path / "x", "jammed", DOOR, 0.5)
    shutil.copytree(tmp_path / "loose", tmp_path / "chain")
    (tmp_path / "chain" / "anomaly.json").unlink()
    for t in ("type_swap", "loose"):
        with pytest.raises(InputError, match="driven by one joint"):
            A.inject(tmp_path / "chain", tmp_path / "x", t, DOOR, 0.5)
    with pytest.raises(InputError, match="helper link"):
        A.inject(tmp_path / "chain", tmp_path / "x", "jammed", f"{DOOR}_helper", 0.5)
    rec = A.inject(tmp_path / "chain", tmp_path / "y", "jammed", DOOR, 0.5)  # edits the chain's last joint
    assert rec["joint"] == "joint_1_loose"
    assert not (tmp_path / "x").exists()


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "mjx_iad.anomalies", *map(str, args)], capture_output=True, text=True, cwd=ROOT
    )


def test_cli(tmp_path):
    r = _cli("--list")
    assert r.returncode == 0 and len(r.stdout.splitlines()) == len(A.TYPES)
    for t in A.TYPES:
        assert t in r.stdout
    r = _cli(
        TWO_LINK,
        "--type",
        "range_limited",
        "--part",
        DRAWER,
        "--severity",
        0.4,
        "--end",
        "close",
        "-o",
        tmp_path / "ok",
    )
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "ok" / "anomaly.json").read_text())
    assert rec["params"]["end"] == "close" and rec["severity"] == 0.4
    for args, needle in [
        (("--type", "stiff", "--part", "link_7", "--severity", 0.5), "no such link"),
        (("--type", "stiff", "--part", DOOR, "--severity", 1.5), "outside (0, 1]"),
        (("--type", "nope", "--part", DOOR, "--severity", 0.5), "unknown anomaly type"),
        (("--type", "pivot_offset", "--part", DRAWER, "--severity", 0.5), "prismatic"),
    ]:
        r = _cli(TWO_LINK, *args, "-o", tmp_path / "bad")
        assert r.returncode == 2, r
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and needle in err[0] and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "bad").exists()
        assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bad")]
