"""Procedural PartNet-Mobility-style objects: every category generates, converts, loads and moves.

Objects are generated, written and converted once per session (3 seeds per category) and shared.
"""

from __future__ import annotations

import filecmp
from pathlib import Path

import mujoco
import numpy as np
import pytest

from converters.urdf2mjcf import convert, visual_vertices
from mjx_iad.objects.registry import GENERATORS, TEST_CATEGORIES, TRAIN_CATEGORIES, generate
from mjx_iad.objects.storage import two_link_cabinet
from tests.conftest import TWO_LINK

CATEGORIES = TRAIN_CATEGORIES + TEST_CATEGORIES
SEEDS = (0, 1, 2)
CASES = [(c, s) for c in CATEGORIES for s in SEEDS]
MOVABLE = {"revolute", "prismatic", "continuous"}


@pytest.fixture(scope="session")
def objects(tmp_path_factory) -> dict[tuple[str, int], dict]:
    """(category, seed) -> {"builder", "src" (PartNet folder), "model" (MjModel)}."""
    root = tmp_path_factory.mktemp("objects")
    out = {}
    for c, s in CASES:
        b = generate(c, s)
        src = b.write(root / f"{c}_{s}")
        convert(src, root / f"{c}_{s}_mjcf")
        out[(c, s)] = {
            "builder": b,
            "src": src,
            "model": mujoco.MjModel.from_xml_path(str(root / f"{c}_{s}_mjcf" / "model.xml")),
        }
    return out


def _files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def _same_tree(a: Path, b: Path) -> None:
    assert _files(a) == _files(b)
    for rel in _files(a):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def test_every_category_has_a_generator():
    assert set(GENERATORS) == set(CATEGORIES)
    assert len(CATEGORIES) == 21


@pytest.mark.parametrize("category", CATEGORIES)
def test_generates_converts_and_loads(objects, category):
    for s in SEEDS:
        o = objects[(category, s)]
        b, m = o["builder"], o["model"]
        movable = [j for j in b.joints if j.type in MOVABLE]
        assert movable, (category, s)
        assert m.njnt == len(movable), (category, s)
        assert m.nbody == len(b.links) + 2, (category, s)  # + world + the empty PartNet base link
        lo, hi = b.bounds()
        diag = float(np.linalg.norm(hi - lo))
        assert 1.2 <= diag <= 3.0, (category, s, diag)
        for j in b.joints:
            if j.type in ("revolute", "prismatic"):
                assert j.lower < j.upper and j.lower <= 0.0 <= j.upper, (category, s, j.name)
            assert np.isfinite(j.anchor).all() and abs(np.linalg.norm(j.axis) - 1) < 1e-9
        # Moving parts hang off the body (depth 1); nesting (a knob on a door) at most one more level.
        parent = {j.child: j.parent for j in b.joints}
        for name in b.links:
            depth, k = 0, name
            while k in parent:
                k, depth = parent[k], depth + 1
            assert depth <= 2, (category, s, name)
        # PartNet-style semantics: one line per link, a label each.
        lines = (o["src"] / "semantics.txt").read_text().split("\n")[:-1]
        assert [ln.split()[0] for ln in lines] == list(b.links)
        assert all(len(ln.split()) == 3 for ln in lines)
        assert (o["src"] / "meta.json").read_text().count(f'"{category}"') == 1


def _body_vertices(m: mujoco.MjModel, d: mujoco.MjData, body: int) -> np.ndarray:
    return visual_vertices(m, d, body)


@pytest.mark.parametrize("category", CATEGORIES)
def test_every_joint_moves_its_part(objects, category):
    """At its upper limit (1 rad for continuous joints) each joint moves its body and that body's meshes."""
    for s in SEEDS:
        m = objects[(category, s)]["model"]
        d = mujoco.MjData(m)
        for j in range(m.njnt):
            mujoco.mj_resetDataKeyframe(m, d, 0)
            assert np.all(d.qpos == 0.0), (category, s)  # the rest pose is q = 0 (closed)
            mujoco.mj_forward(m, d)
            body = m.jnt_bodyid[j]
            pos0, quat0 = d.xpos[body].copy(), d.xquat[body].copy()
            v0 = _body_vertices(m, d, body)
            q = m.jnt_range[j][1] if m.jnt_limited[j] else 1.0
            d.qpos[m.jnt_qposadr[j]] = q
            mujoco.mj_forward(m, d)
            moved = np.linalg.norm(d.xpos[body] - pos0) + np.linalg.norm(d.xquat[body] - quat0)
            assert moved > 1e-4, (category, s, m.joint(j).name)
            assert np.abs(_body_vertices(m, d, body) - v0).max() > 2e-3, (category, s, m.joint(j).name)


@pytest.mark.parametrize("category", CATEGORIES)
def test_same_seed_gives_identical_files(objects, category, tmp_path):
    for s in SEEDS[:2]:
        again = generate(category, s).write(tmp_path / f"{s}")
        _same_tree(objects[(category, s)]["src"], again)
    a, b = objects[(category, 0)]["src"], objects[(category, 1)]["src"]
    assert (a / "mobility.urdf").read_bytes() != (b / "mobility.urdf").read_bytes()  # seeds differ


def test_two_link_cabinet_regenerates_identically(tmp_path):
    out = two_link_cabinet().write(tmp_path / "two_link_cabinet")
    _same_tree(TWO_LINK, out)
    assert not filecmp.dircmp(TWO_LINK, out).diff_files
