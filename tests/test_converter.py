"""URDF -> MJCF converter: real PartNet-Mobility objects against an independent URDF library (yourdfpy)."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest
import yourdfpy
from scipy.spatial.transform import Rotation

from converters.urdf import parse_urdf
from converters.urdf2mjcf import ConvertOptions, convert, main
from tests.conftest import TWO_LINK


def _model(outdir):
    return mujoco.MjModel.from_xml_path(str(outdir / "model.xml"))


def _random_cfg(urdf: yourdfpy.URDF, robot, rng) -> dict[str, float]:
    cfg = {}
    for name in urdf.actuated_joint_names:
        j = robot.joint(name)
        lo, hi = j.range if j.range is not None else (-math.pi, math.pi)
        cfg[name] = float(rng.uniform(lo, hi))
    return cfg


def _rot_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(Rotation.from_matrix(a.T @ b).magnitude())


def test_all_partnet_objects_convert_and_load(partnet_models):
    assert len(partnet_models) == 13
    for name, out in partnet_models.items():
        m = _model(out)
        robot = parse_urdf(json.loads((out / "summary.json").read_text())["source"])
        movable = [j for j in robot.joints if j.movable]
        assert m.njnt == len(movable), name
        for j in movable:
            mj = m.joint(j.name)
            expected = mujoco.mjtJoint.mjJNT_SLIDE if j.type == "prismatic" else mujoco.mjtJoint.mjJNT_HINGE
            assert mj.type[0] == expected, (name, j.name)
            if j.range is None:
                assert not m.jnt_limited[mj.id], (name, j.name)
            else:
                assert m.jnt_limited[mj.id], (name, j.name)
                np.testing.assert_allclose(mj.range, j.range, atol=1e-9, err_msg=f"{name}:{j.name}")
            assert abs(np.linalg.norm(m.jnt_axis[mj.id]) - 1) < 1e-9
        assert m.nmat >= 1


@pytest.mark.parametrize("seed", [0, 1])
def test_world_poses_match_yourdfpy(partnet_models, seed):
    """Every link's world pose for random joint values agrees with yourdfpy to 1e-5 m / 1e-5 rad."""
    rng = np.random.default_rng(seed)
    for name, out in partnet_models.items():
        summary = json.loads((out / "summary.json").read_text())
        robot = parse_urdf(summary["source"])
        ref = yourdfpy.URDF.load(summary["source"], build_scene_graph=True, load_meshes=False)
        m = _model(out)
        d = mujoco.MjData(m)
        for _ in range(3):
            cfg = _random_cfg(ref, robot, rng)
            ref.update_cfg(cfg)
            for jn, q in cfg.items():
                d.qpos[m.jnt_qposadr[m.joint(jn).id]] = q
            mujoco.mj_kinematics(m, d)
            checked = 0
            for row in summary["links"]:
                expected = ref.get_transform(row["name"], robot.root)
                if row["body"] is None:
                    continue  # a merged helper link; its child's pose covers the chain
                b = m.body(row["body"]).id
                np.testing.assert_allclose(
                    d.xpos[b], expected[:3, 3], atol=1e-5, err_msg=f"{name}:{row['name']}"
                )
                assert _rot_err(d.xmat[b].reshape(3, 3), expected[:3, :3]) < 1e-5, (name, row["name"])
                checked += 1
            assert checked == m.nbody - 1


def test_helper_chain_is_merged_into_one_body(partnet_models):
    out = partnet_models["Chair_179"]
    m = _model(out)
    seat = m.body("link_15")
    assert m.body_jntnum[seat.id] == 2
    types = [m.jnt_type[m.body_jntadr[seat.id] + k] for k in range(2)]
    assert types == [mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE]
    summary = json.loads((out / "summary.json").read_text())
    row = next(r for r in summary["links"] if r["name"] == "link_15_helper")
    assert row["merged_into"] == "link_15"
    part = next(p for p in summary["parts"] if p["link"] == "link_15")
    assert part["types"] == ["prismatic", "continuous"] and part["semantic"]["label"] == "seat"


def test_contacts_excluded_by_default_and_kept_on_request(tmp_path, partnet_models):
    m = _model(partnet_models["StorageFurniture_41083"])
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    assert d.ncon == 0
    from tests.conftest import PARTNET

    convert(PARTNET / "StorageFurniture_41083", tmp_path / "sc", ConvertOptions(self_collision=True))
    m2 = _model(tmp_path / "sc")
    d2 = mujoco.MjData(m2)
    mujoco.mj_resetDataKeyframe(m2, d2, 0)
    mujoco.mj_forward(m2, d2)
    assert d2.ncon > 0  # convex hulls of drawers overlap the carcass hull


def test_visuals_and_collisions_are_separate_groups_with_unique_names(partnet_models):
    for name, out in partnet_models.items():
        m = _model(out)
        names = [m.geom(g).name for g in range(m.ngeom)]
        assert len(set(names)) == len(names), name
        vis = m.geom_group == 2
        col = m.geom_group == 3
        assert vis.any() and col.any(), name
        assert (m.geom_contype[vis] == 0).all() and (m.geom_conaffinity[vis] == 0).all()


def test_textures_and_colours_are_carried(partnet_models):
    m = _model(partnet_models["StorageFurniture_41083"])
    assert m.ntex >= 1
    textured = [g for g in range(m.ngeom) if m.geom_matid[g] >= 0 and m.mat_texid[m.geom_matid[g]].max() >= 0]
    assert textured, "textured OBJ materials must keep their textures"
    colours = {tuple(np.round(m.mat_rgba[i], 3)) for i in range(m.nmat)}
    assert len(colours) > 1


def test_inertia_is_physical_for_every_moving_body(partnet_models):
    opts = ConvertOptions()
    for name, out in partnet_models.items():
        m = _model(out)
        for b in range(1, m.nbody):
            if m.body_jntnum[b] == 0:
                continue
            assert m.body_mass[b] >= opts.min_mass - 1e-9, (name, m.body(b).name)
            i = np.sort(m.body_inertia[b])
            assert i[0] >= m.body_mass[b] * opts.min_radius**2 * 0.999, (name, m.body(b).name)
            assert i[2] <= i[0] + i[1] + 1e-9, (name, m.body(b).name)


def test_urdf_inertial_is_used_when_given(partnet_models):
    out = partnet_models["Refrigerator_12036"]
    robot = parse_urdf(json.loads((out / "summary.json").read_text())["source"])
    m = _model(out)
    for link in robot.links:
        if link.inertial is not None and link.inertial.mass >= ConvertOptions().min_mass:
            assert m.body_mass[m.body(link.name).id] == pytest.approx(link.inertial.mass)


def test_normalize_scales_and_centres(tmp_path):
    summary = convert(TWO_LINK, tmp_path / "n", ConvertOptions(normalize=2.0))
    lo, hi = np.array(summary["bbox"]["min"]), np.array(summary["bbox"]["max"])
    assert np.linalg.norm(hi - lo) == pytest.approx(2.0, rel=1e-4)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-5)
    m = _model(tmp_path / "n")
    scale = summary["scale"]
    drawer = m.joint("joint_0")
    np.testing.assert_allclose(drawer.range, np.array([0, 0.35]) * scale, rtol=1e-6)


def test_cli_json_summary(capsys, tmp_path):
    assert main([str(TWO_LINK), "-o", str(tmp_path / "o"), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["category"] == "StorageFurniture"
    parts = {p["link"]: p for p in summary["parts"]}
    assert parts["link_0"]["types"] == ["prismatic"] and parts["link_0"]["semantic"]["label"] == "drawer"
    assert parts["link_1"]["types"] == ["revolute"]
    joints = {j["name"]: j for j in summary["joints"]}
    assert joints["joint_1"]["range"] == pytest.approx([0, math.pi / 2])
    assert set(summary["bbox"]) == {"min", "max"}
    assert (tmp_path / "o" / "model.xml").is_file() and (tmp_path / "o" / "summary.json").is_file()


def test_output_is_self_contained(tmp_path):
    """The MJCF folder loads after being moved: no path points back at the source folder."""
    convert(TWO_LINK, tmp_path / "a")
    (tmp_path / "a").rename(tmp_path / "b")
    m = mujoco.MjModel.from_xml_path(str(tmp_path / "b" / "model.xml"))
    assert m.nmesh > 0 and m.ntex > 0
