"""Baselines A-E (mjx_iad.baselines) on the two-link cabinet benchmark: every method runs through the same
loop and scores every ground-truth part; D's joint test against analytic motions; the side-by-side report."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjx_iad import baselines
from tests.test_evaluation import cabinet_bench  # noqa: F401  (the module-scoped benchmark fixture)

N = 128


def test_joint_disagreement_is_zero_for_the_predicted_joint_and_grows_with_a_tilt():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(200, 3)) * 0.2 + [0.3, 0.1, 4.0]
    axis, origin = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 4.0])

    def hinge(angle, about):
        r = Rotation.from_rotvec(angle * about / np.linalg.norm(about)).as_matrix()
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = r, origin - r @ origin
        return m

    assert baselines.joint_disagreement(points, hinge(0.4, axis), 0.9, axis, origin) < 1e-9
    assert baselines.joint_disagreement(points, hinge(0.4, axis), 0.9, -axis, origin) < 1e-9  # sign-free
    tilted = hinge(0.4, axis + np.array([0.3, 0.0, 0.0]))
    off = baselines.joint_disagreement(points, tilted, 0.9, axis, origin)
    # the reference: the best rotation about the predicted line, found by a scalar search
    ref = min(
        np.linalg.norm(
            (points @ tilted[:3, :3].T + tilted[:3, 3])
            - (points @ hinge(a, axis)[:3, :3].T + hinge(a, axis)[:3, 3]),
            axis=1,
        ).mean()
        for a in np.linspace(0.3, 0.5, 2001)
    )
    assert off > 0.01 and off <= ref + 1e-3
    slide = np.eye(4)
    slide[:3, 3] = 0.15 * axis
    assert baselines.joint_disagreement(points, slide, 0.1, axis, origin) < 1e-9
    sideways = np.eye(4)
    sideways[:3, 3] = 0.15 * axis + [0.05, 0.0, 0.0]
    assert abs(baselines.joint_disagreement(points, sideways, 0.1, axis, origin) - 0.05) < 1e-9


def test_fibonacci_sphere_is_unit_and_spread():
    d = baselines.fibonacci_sphere(64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert np.abs(d.mean(axis=0)).max() < 0.05


@pytest.fixture(scope="module")
def networks(tmp_path_factory) -> dict[str, Path]:
    """Untrained bundles of the three networks at N points (the wiring, not the quality, is tested)."""
    import jax

    from mjx_iad import tasks, training
    from mjx_iad.model import checkpoint
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import EngineConfig

    root = tmp_path_factory.mktemp("networks")
    out = {}
    for name in ("motion_prior", "where2act", "classifier"):
        task = tasks.get(name)
        cfg = training.preset("cpu", task=name, points=N)
        params = jax.jit(lambda key, task=task, cfg=cfg: task.init(task.network(cfg.model), key, cfg))(
            jax.random.PRNGKey(0)
        )
        engine_cfg = EngineConfig(cloud=PointCloudConfig(num_points=N))
        out[name] = checkpoint.export(params, cfg.model, engine_cfg, root / name, task=name)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("method", ["A", "B", "C", "D", "E"])
def test_every_baseline_scores_every_part(method, cabinet_bench, networks, tmp_path):  # noqa: F811
    from mjx_iad import evaluation

    cfg = evaluation.LoopConfig(
        method=method,
        observed="true",
        figures=False,
        cloud_points=N,
        baseline=baselines.BaselineConfig(steps_per_part=2, candidate_points=16, directions=8, top_k=4),
    )
    summary = evaluation.run_benchmark(
        cabinet_bench,
        tmp_path,
        cfg,
        networks["motion_prior"],
        limit=2,
        progress=False,
        log=lambda m: None,
        networks={k: str(v) for k, v in networks.items()},
    )
    assert summary["objects"] == 2 and summary["errors"] == 0 and summary["method"] == method
    with open(tmp_path / "scores.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["object_id"], r["part"]) for r in rows} == {
        (o, p) for o in ("pm_cab", "pm_cab_t1") for p in ("link_0", "link_1")
    }
    for oid in ("pm_cab", "pm_cab_t1"):
        res = json.loads((tmp_path / "objects" / f"{oid}.json").read_text())
        assert len(res["actions"]) == (0 if method == "A" else 2 * 2)  # the budget: 2 per part
        for part in res["predicted_parts"]:
            assert part["link"] in ("link_0", "link_1") and np.isfinite(part["score"])
        if method in ("A", "B", "C"):  # the classifier sees every visible part in S_0
            assert all(p["examined"] for p in res["parts"])
            for part in res["predicted_parts"]:  # S_0, then a frame after each of the 2 * 2 actions
                shown = part["frame_scores"]
                assert len(shown) == 1 + len(res["actions"])
                for k, s in enumerate(part["score_by_steps"], start=1):  # k steps per part: 2 * k actions
                    assert s == max((v for v in shown[: 1 + 2 * k] if v is not None), default=0.0)
                assert part["score"] == part["score_by_steps"][-1]
    run = json.loads((tmp_path / "run.json").read_text())
    assert "where2act" in run["checkpoint"] or method in ("A", "B")


def test_wrong_bundle_for_a_baseline_is_a_clear_error(networks, tmp_path):
    from converters.errors import InputError

    with pytest.raises(InputError, match="holds a 'motion_prior' network"):
        baselines.Networks("C", {"where2act": networks["motion_prior"], "classifier": networks["classifier"]})


def test_comparison_table_lists_every_method_and_the_margin():
    from mjx_iad import evaluation

    def summary(seen, unseen):
        return {
            "auroc": {
                "test_seen": seen,
                "test_unseen": unseen,
                "per_category": {"Door": seen, "Box": unseen},
                "vs_steps": {"test_seen": [seen] * 3, "test_unseen": [unseen] * 3},
            },
            "asr": 50.0,
            "psr": 40.0,
            "steps_per_object": 10.0,
            "seconds_per_object": 2.0,
        }

    summaries = {m: summary(60.0 + i, 55.0 + i) for i, m in enumerate(evaluation.COMPARED)}
    table = evaluation.comparison_table(summaries, {"transform_mse": 0.04, "mask_iou": 0.8})
    for m in evaluation.COMPARED:
        assert f"| {m} |" in table
    assert "ours vs E: test_seen +1.0, test_unseen +1.0 AUROC points" in table
    assert "| ours | 0.040 | 0.80 |" in table and "| A | — | — |" in table
    assert "procedural" in table


def test_per_category_subset_keeps_every_category():
    from mjx_iad.evaluation import select_rows

    rows = [
        {"id": f"{s}{c}{i}", "split": s, "category": c}
        for s in ("test_seen", "test_unseen", "train")
        for c in "XYZ"
        for i in range(5)
    ]
    sub = select_rows(rows, "all", per_category=2)
    assert [r["id"] for r in sub] == [
        f"{s}{c}{i}" for s in ("test_seen", "test_unseen") for c in "XYZ" for i in range(2)
    ]
    assert len(select_rows(rows, "test_unseen", limit=4, per_category=3)) == 4
