"""The interactive AD loop end to end on the two-link cabinet (mjx_iad.evaluation, evaluate.py):
anomalous drawers score above their normal twin, outputs and their format, resume after a kill, broken
manifest rows, the mapping of predicted parts to ground-truth parts."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from tests.conftest import ROOT, TWO_LINK

# The test benchmark: the two-link cabinet (drawer link_0, door link_1) and anomalous twins of its drawer.
VARIANTS = {
    "pm_cab": None,
    "pm_cab_t1": ("jammed", "link_0", 1.0, {}),
    "pm_cab_t2": ("range_limited", "link_0", 0.8, {"end": "open"}),
}


# Quality a shipped prior needs before the loop test with it is meaningful (its model card's validation).
MIN_MASK_IOU = 0.5
MAX_CONTACT_ERROR = 0.03  # metres


def _row(oid: str, record: dict | None, parts: list[dict]) -> dict:
    rows = []
    for p in parts:
        an = None
        if record is not None and record["part"] == p["link"]:
            an = {"type": record["type"], "severity": record["severity"], "params": record["params"]}
        rows.append({**p, "anomaly": an})
    return {
        "id": oid,
        "split": "test_seen",
        "category": "StorageFurniture",
        "source": "partnet",
        "origin": "cab",
        "path": f"objects/{oid}",
        "mjcf": f"mjcf/{oid}",
        "parts": rows,
    }


@pytest.fixture(scope="module")
def cabinet_bench(tmp_path_factory) -> Path:
    """A benchmark folder in the manifest format of mjx_iad.benchmark (real-object rows: the normal twin of
    ``pm_cab_t*`` is ``pm_cab``)."""
    import shutil

    from converters.urdf import parse_urdf
    from converters.urdf2mjcf import convert
    from mjx_iad import anomalies
    from mjx_iad.benchmark import part_rows

    root = tmp_path_factory.mktemp("cabinet_bench")
    parts = part_rows(parse_urdf(TWO_LINK / "mobility.urdf"))
    rows = []
    for oid, an in VARIANTS.items():
        obj = root / "objects" / oid
        if an is None:
            shutil.copytree(TWO_LINK, obj)
            record = None
        else:
            record = anomalies.inject(TWO_LINK, obj, an[0], an[1], an[2], **an[3])
        convert(obj, root / "mjcf" / oid)
        rows.append(_row(oid, record, parts))
    (root / "manifest.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
    return root


def _scores(out: Path) -> dict[tuple[str, str], dict]:
    with open(out / "scores.csv") as f:
        return {(r["object_id"], r["part"]): r for r in csv.DictReader(f)}


def _assert_drawers_flagged(out: Path) -> None:
    s = _scores(out)
    normal = float(s[("pm_cab", "link_0")]["score"])
    for oid in ("pm_cab_t1", "pm_cab_t2"):
        assert float(s[(oid, "link_0")]["score"]) > normal, (oid, s[(oid, "link_0")], normal)
        assert s[(oid, "link_0")]["label"] == "1" and int(s[(oid, "link_0")]["steps"]) > 0


@pytest.fixture(scope="module")
def oracle_run(cabinet_bench, tmp_path_factory) -> Path:
    """The whole loop with observed motion from optical flow, anticipation by the normal twin."""
    from mjx_iad import evaluation

    out = tmp_path_factory.mktemp("oracle_run")
    cfg = evaluation.LoopConfig(method="oracle-anticipation", observed="flow")
    evaluation.run_benchmark(cabinet_bench, out, cfg, split="all", progress=False, log=lambda m: None)
    return out


def test_oracle_loop_scores_jammed_and_range_limited_drawers_above_normal(oracle_run):
    _assert_drawers_flagged(oracle_run)


def test_anticipation_noise_sweep_against_scipy(oracle_run):
    """bench/anticipation_noise.py: undegraded, its centroid score is scipy's Hausdorff distance of the
    recorded centroid trajectories; its error vectors have unit mean squared length."""
    from scipy.spatial.distance import directed_hausdorff

    sys.path.insert(0, str(ROOT / "bench"))
    import anticipation_noise
    import loop_report

    results = loop_report.load_results(oracle_run)
    (row,) = anticipation_noise.sweep(results, [1.0], [0.0], [0.0])
    labels, scores = [], []
    for res in results:
        mine = {p["link"]: p["trajectory"] for p in res["predicted_parts"]}
        for gt in res["parts"]:
            t = mine.get(gt["part"])
            a = np.vstack([t["start"], t["anticipated"]]) if t else None
            o = np.vstack([t["start"], t["observed"]]) if t else None
            labels.append(int(gt["label"]))
            scores.append(max(directed_hausdorff(a, o)[0], directed_hausdorff(o, a)[0]) if t else 0.0)
    assert row["auroc_pooled"]["test_seen"] == pytest.approx(100 * roc_auc_score(labels, scores))
    steps = np.random.default_rng(1).normal(size=(20000, 3))
    noisy = anticipation_noise.degrade(steps, 1.0, 1.0, 0.0, np.random.default_rng(2))
    ratio = np.mean(np.sum((noisy - steps) ** 2, -1)) / np.mean(np.sum(steps**2, -1))
    assert ratio == pytest.approx(1.0, abs=0.05)  # independent of |d|: E|e|^2 = 1
    shrunk = anticipation_noise.degrade(steps, 0.5, 0.0, 0.0, np.random.default_rng(2))
    np.testing.assert_allclose(shrunk, 0.5 * steps)


@pytest.mark.parametrize("tool", ["loop_report", "anticipation_noise"])
def test_run_readers_refuse_an_empty_or_foreign_run(tool, tmp_path, capsys):
    """bench/loop_report.py and bench/anticipation_noise.py exit 2 naming the folder when it holds no
    finished object, or objects of a method whose predicted parts they cannot read (a baseline's)."""
    import importlib

    sys.path.insert(0, str(ROOT / "bench"))
    module = importlib.import_module(tool)
    (tmp_path / "objects").mkdir()
    assert module.main([str(tmp_path)]) == 2
    assert f"{tool}: error: {tmp_path}: no objects/*.json" in capsys.readouterr().err
    (tmp_path / "objects" / "x.json").write_text(json.dumps({"id": "x", "method": "A"}))
    assert module.main([str(tmp_path)]) == 2
    assert f"{tool}: error: {tmp_path}: not a run of --method ours" in capsys.readouterr().err


def test_outputs_and_their_format(oracle_run):
    from mjx_iad.evaluation import CSV_COLUMNS

    with open(oracle_run / "scores.csv") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == CSV_COLUMNS
        rows = list(reader)
    assert len(rows) == 2 * len(VARIANTS)  # one row per ground-truth movable part
    assert {r["part"] for r in rows} == {"link_0", "link_1"}
    by = {(r["object_id"], r["part"]): r for r in rows}
    assert (
        by[("pm_cab_t1", "link_0")]["anomaly_type"] == "jammed" and by[("pm_cab", "link_1")]["label"] == "0"
    )
    summary = json.loads((oracle_run / "summary.json").read_text())
    assert set(summary["auroc"]) >= {"test_seen", "test_unseen", "per_category", "per_type"}
    for key in ("asr", "psr", "seconds_per_object"):
        assert summary[key] is not None
    # AUROC in percent, the same as scikit-learn's over the CSV rows.
    want = 100 * roc_auc_score([int(r["label"]) for r in rows], [float(r["score"]) for r in rows])
    assert summary["auroc"]["pooled"]["test_seen"] == pytest.approx(want, abs=0.01)
    assert summary["auroc"]["test_seen"] == summary["auroc"]["per_category"]["StorageFurniture"]
    # The coverage ceiling, by scikit-learn over the CSV rows (one category): examined parts +-1, others 0.
    perfect = [(1 if r["label"] == "1" else -1) if int(r["steps"]) > 0 else 0 for r in rows]
    want = 100 * roc_auc_score([int(r["label"]) for r in rows], perfect)
    assert summary["auroc"]["coverage_ceiling"]["test_seen"] == pytest.approx(want, abs=0.01)
    table = (oracle_run / "table.md").read_text()
    assert "procedural" in table and "coverage ceiling" in table
    for name in ("roc.png", "auroc_vs_steps.png", "figures/pm_cab_t1.png", "objects/pm_cab.json"):
        assert (oracle_run / name).is_file(), name
    res = json.loads((oracle_run / "objects" / "pm_cab.json").read_text())
    phases = [a["phase"] for a in res["actions"] if a["target"] == "link_0"]
    assert phases[0] == "forward" and "overshoot" in phases and phases[-1] == "reverse"


def test_oracle_actions_anticipate_with_the_prior_one_step_at_a_time(cabinet_bench, oracle_run, tmp_path):
    """--method oracle-actions: the oracle's actions exactly (the twin's kinematic policy), each
    anticipated by the motion prior from the object's cloud rendered just before it; the first one
    recomputed here from a fresh scene, the model applied directly."""
    import jax.numpy as jnp

    from mjx_iad import evaluation
    from mjx_iad.benchmark import read_manifest
    from mjx_iad.model import checkpoint
    from mjx_iad.observe.camera import CameraConfig

    cfg = evaluation.LoopConfig(method="oracle-actions", observed="true", figures=False)
    evaluation.run_benchmark(
        cabinet_bench, tmp_path, cfg, split="all", limit=1, progress=False, log=lambda m: None
    )
    res = json.loads((tmp_path / "objects" / "pm_cab.json").read_text())
    ref = json.loads((oracle_run / "objects" / "pm_cab.json").read_text())
    keys = ("target", "phase", "planned_position_c", "direction_w")
    assert [[a[k] for k in keys] for a in res["actions"]] == [[a[k] for k in keys] for a in ref["actions"]]
    assert set(_scores(tmp_path)) == {("pm_cab", "link_0"), ("pm_cab", "link_1")}

    bundle = checkpoint.load(evaluation.DEFAULT_CHECKPOINT)
    prep = evaluation.prepare(
        cabinet_bench, read_manifest(cabinet_bench)[0], cfg, cfg.cloud_points, CameraConfig()
    )
    try:
        first = res["actions"][0]
        p_c = np.asarray(first["planned_position_c"])
        u_c = prep.scene.r_wc.T @ np.asarray(first["direction_w"])
        cloud = prep.scene.cloud(bundle.engine_config.cloud.num_points, prep.seed + 7919)
        index = int(np.argmin(np.linalg.norm(np.asarray(cloud.xyz) - p_c, axis=1)))
        xyz = jnp.asarray(cloud.xyz)
        pred = bundle.model.apply(
            {"params": bundle.params},
            xyz[None],
            jnp.asarray(cloud.features)[None],
            jnp.full((1, 1), index, jnp.int32),
            xyz[index][None, None],
            jnp.asarray(u_c, jnp.float32)[None, None],
        )
    finally:
        prep.scene.close()
    transform = np.asarray(pred.transform[0, 0], np.float64)
    part = next(p for p in res["predicted_parts"] if p["link"] == first["target"])
    start = np.asarray(part["trajectory"]["start"])
    want = transform[:3, :3] @ start + transform[:3, 3]
    np.testing.assert_allclose(part["trajectory"]["anticipated"][0], want, atol=2e-4)
    twin_part = next(p for p in ref["predicted_parts"] if p["link"] == first["target"])
    twin_first = np.asarray(twin_part["trajectory"]["anticipated"][0])
    assert np.linalg.norm(twin_first - want) > 1e-3  # the prior's anticipation, not the twin's
    # bench/loop_report.py reads twin-method runs too: its one-step error, recomputed here.
    sys.path.insert(0, str(ROOT / "bench"))
    import loop_report

    rep = loop_report.report(loop_report.load_results(tmp_path))
    assert rep["examined"] == sum(int(r["steps"]) > 0 for r in _scores(tmp_path).values())
    errors = []
    for part in res["predicted_parts"]:
        t = part["trajectory"]
        da = np.diff(np.vstack([t["start"], t["anticipated"]]), axis=0)
        do = np.diff(np.vstack([t["start"], t["observed"]]), axis=0)
        moved = np.linalg.norm(do, axis=1) > 0.02
        errors += list(np.linalg.norm(da - do, axis=1)[moved] / np.linalg.norm(do, axis=1)[moved])
    assert errors and rep["steps_normal"]["error_ratio_median"] == pytest.approx(np.median(errors))


@pytest.mark.slow
def test_ours_loop_with_the_shipped_checkpoint(cabinet_bench, tmp_path):
    from mjx_iad import evaluation

    # MJX_IAD_LOOP_BUNDLE=DIR runs this test on a candidate bundle, whatever its card says.
    candidate = os.environ.get("MJX_IAD_LOOP_BUNDLE")
    bundle = Path(candidate) if candidate else evaluation.DEFAULT_CHECKPOINT
    if not (bundle / "params.msgpack").is_file():
        pytest.skip(f"no motion prior at {bundle} (train.py exports it)")
    # The loop can only flag the drawers if the prior predicts the drawer's motion and mask at all: a
    # smoke-test bundle (a few CPU steps) is skipped with its validation metrics, a trained one must pass.
    val = json.loads((bundle / "card.json").read_text()).get("validation", {})
    weak = val.get("mask_iou", 0.0) < MIN_MASK_IOU or val.get("contact_error_m", 1.0) > MAX_CONTACT_ERROR
    if weak and not candidate:
        pytest.skip(
            f"the shipped prior is too weak for the loop test: validation {val} (needs mask IoU >= "
            f"{MIN_MASK_IOU} and contact error <= {MAX_CONTACT_ERROR} m; MJX_IAD_LOOP_BUNDLE=DIR runs it anyway)"
        )
    cfg = evaluation.LoopConfig(method="ours", observed="flow")
    evaluation.run_benchmark(
        cabinet_bench, tmp_path, cfg, bundle, split="all", progress=False, log=lambda m: None
    )
    _assert_drawers_flagged(tmp_path)


@pytest.mark.parametrize(
    "state_update, end_rule, mask_update, masks",
    [
        ("predicted", "token", "predicted", "predicted"),
        ("observed", "observed", "observed", "predicted"),
        ("predicted", "token", "predicted", "true"),
    ],
)
def test_ours_wiring_with_a_random_prior(cabinet_bench, tmp_path, state_update, end_rule, mask_update, masks):
    """The 'ours' path end to end (plan -> execute -> map -> score) with an untrained network: wiring
    only; the plan made whole before execution (the paper), or action by action on observed states;
    with the prior's masks or the true ones (each predicted part then maps to the part of its first
    action's point, which its mask holds)."""
    import jax
    import jax.numpy as jnp

    from mjx_iad import evaluation
    from mjx_iad.anticipation import AnticipationConfig
    from mjx_iad.model import checkpoint
    from mjx_iad.model.config import MotionPriorConfig
    from mjx_iad.model.motion_prior import MotionPrior
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import EngineConfig

    n = 256
    model_cfg = MotionPriorConfig.small()
    x = jnp.asarray(np.random.default_rng(0).normal(size=(1, n, 3)) * 0.3 + [0, 0, 5], jnp.float32)
    params = jax.jit(MotionPrior(model_cfg).init)(
        jax.random.PRNGKey(0), x, jnp.zeros((1, n, 6)), jnp.zeros((1, 2), jnp.int32), x[:, :2], x[:, :2]
    )["params"]
    bundle = checkpoint.export(
        params, model_cfg, EngineConfig(cloud=PointCloudConfig(num_points=n)), tmp_path / "p"
    )
    cfg = evaluation.LoopConfig(
        method="ours",
        observed="true",
        figures=False,
        state_update=state_update,
        mask_update=mask_update,
        masks=masks,
        anticipation=AnticipationConfig(
            first_points=32,
            later_points=16,
            directions=16,
            min_movability=0.0,
            max_steps=3,
            max_parts=2,
            end_state_rule=end_rule,
        ),
    )
    summary = evaluation.run_benchmark(
        cabinet_bench, tmp_path / "out", cfg, bundle, limit=2, batch=2, progress=False, log=lambda m: None
    )
    assert summary["objects"] == 2 and summary["errors"] == 0
    rows = _scores(tmp_path / "out")
    assert set(rows) == {(o, p) for o in ("pm_cab", "pm_cab_t1") for p in ("link_0", "link_1")}
    for oid in ("pm_cab", "pm_cab_t1"):
        res = json.loads((tmp_path / "out" / "objects" / f"{oid}.json").read_text())
        assert res["predicted_parts"] and res["scoring_calls"] >= 1
        for part in res["predicted_parts"]:
            assert part["link"] in (None, "link_0", "link_1") and 1 <= part["steps"] <= 3
            if masks == "true":  # a later step's point is drawn from the part's mask: one part throughout
                assert len(part["mask_links"]) == 1 and part["link"] == (
                    next(iter(part["mask_links"])) or None
                )
        assert len(res["actions"]) == sum(p["steps"] for p in res["predicted_parts"])
    # bench/loop_report.py reads the same run back: its AUROC and coverage are the run's own.
    sys.path.insert(0, str(ROOT / "bench"))
    import loop_report

    results = loop_report.load_results(tmp_path / "out")
    rep = loop_report.report(results)
    steps = {(o, p): int(r["steps"]) for (o, p), r in rows.items()}
    assert rep["examined"] == sum(v > 0 for v in steps.values())
    assert rep["actions"] == sum(len(r["actions"]) for r in results)
    places = rep["by_place"]  # every action has one place; a part's first action opens it
    assert sum(v["actions"] for v in places.values()) == rep["actions"]
    assert places["first"]["actions"] == rep["predicted_parts"]
    first = [
        res["actions"][sum(p["steps"] for p in res["predicted_parts"][:i])]
        for res in results
        for i in range(len(res["predicted_parts"]))
    ]
    assert places["first"]["void"] == pytest.approx(np.mean([a["void"] for a in first]))
    for v in places.values():
        assert v["void"] + v["static"] + v["part"] == pytest.approx(1.0)
    # Action signals: the AUROC of the confidence for holding a movable part is the Mann-Whitney U
    # (scipy) over the planned actions; this prior has no success head (its records say 1 throughout).
    from scipy.stats import mannwhitneyu

    signals = rep["action_signals"]
    assert "success_probability" not in signals and {"confidence", "movability"} <= set(signals)
    planned = [a for r in results for a in r["actions"] if a.get("confidence") is not None]
    held = np.array([loop_report.surface(a) == "part" for a in planned])
    confidence = np.array([a["confidence"] for a in planned])
    assert signals["confidence"]["actions"] == len(planned)
    if 0 < held.sum() < len(held):
        u = mannwhitneyu(confidence[held], confidence[~held]).statistic
        assert signals["confidence"]["held"] == pytest.approx(100 * u / (held.sum() * (~held).sum()))
    else:
        assert np.isnan(signals["confidence"]["held"])
    for split, a in rep["auroc"].items():
        want = summary["auroc"].get(split)
        if want is not None and np.isfinite(a["mean"]):
            assert a["mean"] == pytest.approx(want, abs=0.01)  # the summary rounds to 0.01

    # The anticipation-free reference ranks examined parts by how little they moved (largest observed
    # centroid displacement), unexamined ones last: the same ranking as -travel, unexamined at -inf.
    # The observation-free reference ranks them by their largest anticipated centroid displacement.
    def travel(kind, parts):
        return [
            np.linalg.norm(np.subtract(p["trajectory"][kind], p["trajectory"]["start"]), axis=1).max()
            for p in parts
        ]

    labels, minus_travel, anticipated = [], [], []
    for res in results:
        for gt in res["parts"]:
            mine = [p for p in res["predicted_parts"] if p["link"] == gt["part"]]
            labels.append(int(gt["label"]))
            minus_travel.append(-max(travel("observed", mine)) if mine else -1e9)
            anticipated.append(max(travel("anticipated", mine)) if mine else 0.0)
    if len(set(labels)) == 2:
        assert rep["auroc_reference"]["test_seen"]["pooled"] == pytest.approx(
            100 * roc_auc_score(labels, minus_travel)
        )
        assert rep["auroc_anticipated"]["test_seen"]["pooled"] == pytest.approx(
            100 * roc_auc_score(labels, anticipated)
        )
    for res in results:
        held = loop_report.part_rows([res], "held")
        # A predicted part goes to the link its actions held, else to its recorded (mask-vote) link.
        mapped = {
            evaluation.held_link([a["link"] for a in acts]) or p["link"]
            for acts, p in zip(loop_report.actions_by_part(res), res["predicted_parts"], strict=True)
        }
        for gt, row in zip(res["parts"], held, strict=True):
            assert row["examined"] == (gt["part"] in mapped)


def _evaluate_cmd(bench: Path, out: Path) -> list[str]:
    return [
        sys.executable,
        str(ROOT / "evaluate.py"),
        "--bench",
        str(bench),
        "--out",
        str(out),
        "--method",
        "oracle-anticipation",
        "--observed",
        "true",
        "--no-figures",
        "-q",
    ]


def test_resume_after_a_kill(cabinet_bench, tmp_path):
    import evaluate

    out = tmp_path / "run"
    proc = subprocess.Popen(
        _evaluate_cmd(cabinet_bench, out),
        cwd=ROOT,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.time() + 300
        while time.time() < deadline and proc.poll() is None and not list((out / "objects").glob("*.json")):
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    done = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in (out / "objects").glob("*.json")}
    assert 1 <= len(done) < len(VARIANTS), f"the kill came too late or too early: {sorted(done)}"
    assert evaluate.main(_evaluate_cmd(cabinet_bench, out)[2:]) == 0
    after = {p.name: p for p in (out / "objects").glob("*.json")}
    assert len(after) == len(VARIANTS)
    for name, (mtime, data) in done.items():  # finished objects were not recomputed
        assert after[name].stat().st_mtime_ns == mtime and after[name].read_bytes() == data
    # A recomputed object gives the same scores.
    first = _scores(out)
    victim = sorted(done)[0]
    (out / "objects" / victim).unlink()
    assert evaluate.main(_evaluate_cmd(cabinet_bench, out)[2:]) == 0
    again = _scores(out)
    for key, row in first.items():
        assert float(again[key]["score"]) == pytest.approx(float(row["score"]), abs=1e-9), key
    # A run.json written before a setting existed resumes as that setting's default (nothing recomputed).
    run_file = out / "run.json"
    run = json.loads(run_file.read_text())
    del run["config"]["anticipation"]["part_memory"]
    run_file.write_text(json.dumps(run))
    kept = {p.name: p.stat().st_mtime_ns for p in (out / "objects").glob("*.json")}
    assert evaluate.main(_evaluate_cmd(cabinet_bench, out)[2:]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "objects").glob("*.json")} == kept
    # Another configuration in the same OUT is refused.
    other = _evaluate_cmd(cabinet_bench, out)[2:]
    other[other.index("true")] = "flow"
    assert evaluate.main(other) == 2


def test_broken_manifest_rows_are_reported_and_the_run_goes_on(cabinet_bench, tmp_path, capsys):
    import evaluate

    bench = tmp_path / "bench"
    bench.mkdir()
    rows = [json.loads(line) for line in (cabinet_bench / "manifest.jsonl").read_text().splitlines()]
    normal = next(r for r in rows if r["id"] == "pm_cab")
    (bench / "mjcf").symlink_to(cabinet_bench / "mjcf")
    (bench / "broken" / "model").mkdir(parents=True)
    (bench / "broken" / "model" / "model.xml").write_text("<mujoco><worldbody><body name='x'>")
    bad = [
        {**normal, "id": "missing_files", "mjcf": "mjcf/nowhere"},
        {**normal, "id": "bad_xml", "mjcf": "broken/model"},
        {**normal, "id": "not_converted", "mjcf": None},
    ]
    (bench / "manifest.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in [bad[0], normal, bad[1], bad[2]])
    )
    out = tmp_path / "out"
    code = evaluate.main(
        [
            "--bench",
            str(bench),
            "--out",
            str(out),
            "--method",
            "random",
            "--observed",
            "true",
            "--no-figures",
            "-q",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    errors = json.loads((out / "errors.json").read_text())
    assert set(errors) == {"missing_files", "bad_xml", "not_converted"}
    assert "mjcf/nowhere/model.xml" in errors["missing_files"] and "--convert" in errors["missing_files"]
    assert "broken/model/model.xml" in errors["bad_xml"]
    assert all(f"evaluate: error: {k}" in err for k in errors)
    assert {k[0] for k in _scores(out)} == {"pm_cab"}  # the good object was evaluated


def test_held_link_is_the_part_most_actions_held():
    from mjx_iad.evaluation import held_link

    assert held_link([None, "link_1", "link_0", "link_1", None]) == "link_1"
    assert held_link([None, None]) is None and held_link([]) is None
    assert held_link(["link_0", "link_1"]) == "link_0"  # a tie goes to the part held first
    assert held_link([None, "link_1", "link_0"]) == "link_1"


def test_predicted_parts_map_to_ground_truth_by_majority_vote(two_link_model):
    from mjx_iad.evaluation import majority_link
    from mjx_iad.execution import Scene

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        body = np.asarray(scene.cloud(2048, 0).body)
        m = scene.model
        drawer, door, base = m.body("link_0").id - 1, m.body("link_1").id - 1, m.body("link_2").id - 1
        assert {drawer, door, base} <= set(body.tolist())
        mixed = np.r_[
            np.flatnonzero(body == drawer)[:30],
            np.flatnonzero(body == base)[:20],
            np.flatnonzero(body == door)[:10],
        ]
        assert majority_link(scene, body[mixed]) == "link_0"
        assert majority_link(scene, body[np.flatnonzero(body == base)]) is None  # a static majority: no part
        # The renderer's camera is the paper camera of the view: p_w = R_wc p_c + eye.
        from mjx_iad.execution import look_at_pose

        r_wc, eye = look_at_pose(scene.center, scene.camera.distance, 200.0, 30.0)
        np.testing.assert_allclose(scene.r_wc, r_wc, atol=1e-6)
        np.testing.assert_allclose(scene.eye, eye, atol=1e-5)


def test_contact_is_the_surface_point_on_the_camera_ray(two_link_model):
    from mjx_iad.execution import ExecutionConfig, Scene

    with Scene(two_link_model, (200.0, 30.0), cfg=ExecutionConfig(frames_per_action=3)) as scene:
        cloud = scene.cloud(2048, 0)
        drawer = scene.model.body("link_0").id
        i = np.flatnonzero(cloud.body == drawer - 1)[5]
        # A point 0.3 m in front of the drawer on the same camera ray lands on the drawer surface.
        p = cloud.xyz[i] * (1 - 0.3 / np.linalg.norm(cloud.xyz[i]))
        c = scene.contact(p)
        assert c.body == drawer
        np.testing.assert_allclose(c.position, cloud.xyz[i] @ scene.r_wc.T + scene.eye, atol=0.02)
        assert np.dot(c.normal, scene.eye - c.position) > 0  # the normal faces the camera
        action = scene.act(p, np.array([-1.0, 0.0, 0.0]) @ scene.r_wc)  # pull the drawer out (world -x)
        assert action.link == "link_0" and action.success
        moved = action.true_motion["link_0"]
        np.testing.assert_allclose(moved[:3, :3], np.eye(3), atol=1e-6)
        assert scene.joint_value(drawer) > 0.1
        # Intermediate frames of the rollout: the drawer opens through them, the last is the end state.
        q = [scene.joint_value(drawer, qpos) for qpos in action.frame_qpos]
        assert len(action.frames) == 4 and q == sorted(q) and q[0] < q[1] < q[-1]
        assert action.frames[-1] is action.frame_after and action.frames[0] is action.frame_before


@pytest.fixture(scope="module")
def drawer_rests_open(tmp_path_factory) -> Path:
    """model.xml of the two-link cabinet whose drawer cannot close (range_limited at the closing end):
    it rests open, so its visual centre differs from its normal twin's."""
    from converters.urdf2mjcf import convert
    from mjx_iad import anomalies

    root = tmp_path_factory.mktemp("rests_open")
    anomalies.inject(TWO_LINK, root / "urdf", "range_limited", "link_0", 0.8, end="close")
    convert(root / "urdf", root / "mjcf")
    return root / "mjcf" / "model.xml"


def test_a_twin_sees_through_the_object_camera_and_takes_its_state(two_link_model, drawer_rests_open):
    """The oracle's twin renders from the object's camera (Scene(center=...)) and starts a part in the
    object's joint values (Scene.match_joints): then one camera-frame action is one place on both."""
    from mjx_iad.execution import Scene

    view = (200.0, 30.0)
    with (
        Scene(drawer_rests_open, view) as obj,
        Scene(two_link_model, view) as own,
        Scene(two_link_model, view, center=obj.center) as twin,
    ):
        drawer = obj.model.body("link_0").id
        assert obj.joint_value(drawer) > 0.1 and twin.joint_value(drawer) == 0.0  # rests open / closed
        assert np.linalg.norm(own.eye - obj.eye) > 0.02  # about its own centre the camera moves
        np.testing.assert_allclose(twin.eye, obj.eye, atol=1e-9)
        np.testing.assert_allclose(twin.r_wc, obj.r_wc, atol=1e-9)
        assert twin.match_joints(obj) == []
        assert twin.joint_value(drawer) == pytest.approx(obj.joint_value(drawer))
        # Same state, same camera: the same picture, body by body (the static bodies and the door).
        assert np.mean(twin.frame.body != obj.frame.body) < 1e-3
        both = np.isfinite(twin.frame.depth) & np.isfinite(obj.frame.depth)
        assert np.max(np.abs(twin.frame.depth[both] - obj.frame.depth[both])) < 1e-3
        # A value past the twin's limit is clamped to it, and named.
        hi = twin.joint_range(drawer)[0][1]
        obj.qpos[obj.model.jnt_qposadr[obj.primary_joint(drawer)]] = hi + 0.1
        assert twin.match_joints(obj) == [obj.model.jnt(obj.primary_joint(drawer)).name]
        assert twin.joint_value(drawer) == pytest.approx(hi)


def test_oracle_on_an_object_that_rests_open_holds_the_part_it_targets(drawer_rests_open, tmp_path):
    """On the cabinet whose drawer rests open, every oracle action on the (normal) door holds the door,
    and with the true motion the door scores ~0: its twin moved it the same way. Before the twin took
    the object's camera, the door's actions landed 0.1 m off, on the frame or nothing."""
    import shutil

    from converters.urdf import parse_urdf
    from mjx_iad import evaluation
    from mjx_iad.benchmark import part_rows

    bench = tmp_path / "bench"
    shutil.copytree(drawer_rests_open.parent, bench / "mjcf" / "pm_cab_t3")
    shutil.copytree(TWO_LINK, bench / "objects" / "pm_cab")
    shutil.copytree(drawer_rests_open.parent.parent / "urdf", bench / "objects" / "pm_cab_t3")
    from converters.urdf2mjcf import convert

    convert(TWO_LINK, bench / "mjcf" / "pm_cab")
    parts = part_rows(parse_urdf(TWO_LINK / "mobility.urdf"))
    record = {"part": "link_0", "type": "range_limited", "severity": 0.8, "params": {"end": "close"}}
    rows = [_row("pm_cab", None, parts), _row("pm_cab_t3", record, parts)]
    (bench / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    cfg = evaluation.LoopConfig(method="oracle-anticipation", observed="true", figures=False)
    evaluation.run_benchmark(bench, tmp_path / "out", cfg, split="all", progress=False, log=lambda m: None)
    res = json.loads((tmp_path / "out" / "objects" / "pm_cab_t3.json").read_text())
    door = [a for a in res["actions"] if a["target"] == "link_1"]
    assert door and all(a["link"] == "link_1" for a in door), [a["link"] for a in door]
    s = _scores(tmp_path / "out")
    assert float(s[("pm_cab_t3", "link_1")]["score"]) < 0.01
    assert float(s[("pm_cab_t3", "link_0")]["score"]) > 0.05  # the drawer that cannot close is flagged


@pytest.mark.parametrize("anchor", ["planned", "tracked"])
def test_tracked_anchor_follows_the_part_the_plan_lost(two_link_model, anchor):
    """A plan that anticipates no motion pulls the drawer twice at its S_0 point: the tracked anchor
    executes the second pull where the drawer's point moved (observed motion), the planned one at S_0."""
    from mjx_iad import evaluation
    from mjx_iad.anticipation import PartPlan, Plan, Step
    from mjx_iad.execution import Scene

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        cloud = scene.cloud(512, 0)
        drawer = scene.model.body("link_0").id
        on_drawer = cloud.body == drawer - 1
        i = int(np.flatnonzero(on_drawer)[5])
        pull = np.array([-1.0, 0.0, 0.0]) @ scene.r_wc  # world -x: out of the cabinet
        step = Step(
            "forward",
            i,
            cloud.xyz[i],
            cloud.normal[i],
            pull,
            np.eye(4),
            np.eye(3),
            np.zeros(3),
            1.0,
            0.0,
            0.0,
            on_drawer,
        )
        plan = Plan(
            [PartPlan(0, np.asarray(cloud.xyz), [step, dataclasses.replace(step)], on_drawer)], "max_parts", 1
        )
        prep = evaluation.Prepared({"id": "cab"}, scene, cloud, 0, 0.0)
        cfg = evaluation.LoopConfig(observed="true", action_anchor=anchor, figures=False)
        parts, actions = evaluation.run_ours(prep, plan, cfg)
        first, second = (np.asarray(a["position_w"]) for a in actions)
        assert actions[0]["link"] == "link_0" and actions[0]["success"]
        shift = actions[0]["displacement"]  # how far the pulled point moved (metres)
        ray = (first - scene.eye) / np.linalg.norm(first - scene.eye)
        off_ray = np.linalg.norm(np.cross(second - scene.eye, ray))
        if anchor == "tracked":  # the cup goes to the drawer's point where it moved to
            assert actions[1]["link"] == "link_0"
            assert shift > 0.1 and np.linalg.norm(second - first) > 0.5 * shift and off_ray > 0.02
        else:  # the cup goes back to the S_0 pixel: the contact lies on the same camera ray
            assert off_ray < 0.02


def test_an_action_the_frames_cannot_measure_is_identity_or_its_anticipated_motion(two_link_model):
    """The drawer is pulled out. Tracked from its S_0 points the frames measure the pull (close to the
    simulator's motion); tracked from one point (a region of 9 pixels: too few flow correspondences and
    too small for the depth refinement) they cannot: the action is recorded as unmeasured and observed
    as the identity, or as the anticipated motion with ``unmeasured="anticipated"``."""
    from mjx_iad import evaluation
    from mjx_iad.execution import Scene
    from mjx_iad.observe import flow

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        cloud = scene.cloud(512, 0)
        drawer = scene.model.body("link_0").id
        on_drawer = np.asarray(cloud.body) == drawer - 1
        points = np.asarray(cloud.xyz, np.float64)[on_drawer]  # (K, 3) camera frame
        i = int(np.flatnonzero(on_drawer)[5])
        pull = np.array([-1.0, 0.0, 0.0]) @ scene.r_wc  # world -x: out of the cabinet (camera frame)
        action = scene.act(np.asarray(cloud.xyz[i], np.float64), pull)
        assert action.link == "link_0" and action.displacement > 0.1
        truth = flow.true_motion(
            scene.model, action.qpos_before, action.qpos_after, drawer, action.frame_before
        ).transform
        anticipated = np.eye(4)
        anticipated[:3, 3] = [0.3, 0.0, 0.0]  # any motion: it is only a stand-in
        for rule in ("identity", "anticipated"):
            cfg = evaluation.LoopConfig(unmeasured=rule, figures=False)
            seen = evaluation._Observer(scene, cfg, points)(action, anticipated)
            assert action.measured is True
            np.testing.assert_allclose(seen[:3, 3], truth[:3, 3], atol=0.01)
            blind = evaluation._Observer(scene, cfg, points[:1])(action, anticipated)
            assert action.measured is False
            np.testing.assert_array_equal(blind, np.eye(4) if rule == "identity" else anticipated)
    from converters.errors import InputError

    with pytest.raises(InputError, match="--unmeasured"):
        evaluation.LoopConfig(unmeasured="zero")


def test_observed_state_update_moves_the_mask_by_the_observed_motion(two_link_model):
    """state_update="observed": the planner's next state is S_t with the mask moved by the motion the
    drawer really made (its body pose from the recorded joint values by MuJoCo's forward kinematics),
    the rest unchanged; the next pull, planned on that state, lands on the drawer again."""
    import mujoco

    from mjx_iad import evaluation
    from mjx_iad.anticipation import Advance
    from mjx_iad.execution import Scene
    from mjx_iad.observe.camera import world_to_camera

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        cloud = scene.cloud(512, 0)
        drawer = scene.model.body("link_0").id
        on_drawer = np.asarray(cloud.body) == drawer - 1
        i = int(np.flatnonzero(on_drawer)[5])
        pull = np.array([-1.0, 0.0, 0.0]) @ scene.r_wc  # world -x: out of the cabinet (camera frame)
        prep = evaluation.Prepared({"id": "cab"}, scene, cloud, 0, 0.0)
        cfg = evaluation.LoopConfig(observed="true", state_update="observed", figures=False)
        live = evaluation.ObservedStates(prep, cfg)
        data = mujoco.MjData(scene.model)

        def drawer_origin(qpos):  # camera frame
            data.qpos[:] = qpos
            mujoco.mj_kinematics(scene.model, data)
            return world_to_camera(data.xpos[drawer].copy(), scene.r_wc, scene.eye)

        xyz, normal = np.asarray(cloud.xyz, np.float32), np.asarray(cloud.normal, np.float32)
        for _ in range(2):
            new_xyz, new_normal, still, kept = live(
                Advance(
                    "forward", i, xyz[i], pull, np.eye(4), xyz, normal, on_drawer, np.ones(len(xyz), bool)
                )
            )
            np.testing.assert_array_equal(kept, on_drawer)  # mask_update "predicted": the prior's mask
            action = live.pairs[-1][0]
            assert not still  # the pull moved the drawer's point (> 1 cm)
            assert action.link == "link_0"  # the second pull found the drawer where it moved to
            shift = drawer_origin(action.qpos_after) - drawer_origin(action.qpos_before)
            assert np.linalg.norm(shift) > 0.05
            moved = new_xyz[on_drawer] - xyz[on_drawer]  # (M, 3)
            np.testing.assert_allclose(moved, np.broadcast_to(shift, moved.shape), atol=2e-3)
            np.testing.assert_array_equal(new_xyz[~on_drawer], xyz[~on_drawer])
            np.testing.assert_array_equal(new_normal[~on_drawer], normal[~on_drawer])
            xyz, normal = new_xyz, new_normal
        # The loop's scoring reads the recorded pairs per planned part.
        from mjx_iad.anticipation import PartPlan, Plan, Step

        step = Step(
            "forward", i, xyz[i], normal[i], pull, np.eye(4), np.eye(3), np.zeros(3), 1.0, 0.0, 0.0, on_drawer
        )
        plan = Plan([PartPlan(0, np.asarray(cloud.xyz), [step, step], on_drawer)], "max_parts", 2)
        parts, actions = evaluation.run_ours(prep, plan, cfg, live.by_part(plan))
        assert [a["link"] for a in actions] == ["link_0", "link_0"]
        assert parts[0]["link"] == "link_0" and parts[0]["score"] > 0.1  # anticipated still, observed opened
        with pytest.raises(RuntimeError, match="3 planned steps"):
            live.by_part(Plan([PartPlan(0, np.asarray(cloud.xyz), [step] * 3, on_drawer)], "max_parts", 3))


def test_observed_mask_update_drops_the_static_points_of_a_spilling_mask(two_link_model):
    """mask_update="observed": a mask over the whole cabinet, one pull of the drawer (true motion);
    the kept mask holds the drawer (MuJoCo's segmentation) and drops the static points on faces across
    the motion, and the next state moves only what was kept."""
    from mjx_iad import evaluation
    from mjx_iad.anticipation import Advance
    from mjx_iad.execution import Scene

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        cloud = scene.cloud(512, 0)
        on_drawer = np.asarray(cloud.body) == scene.model.body("link_0").id - 1
        i = int(np.flatnonzero(on_drawer)[5])
        pull = np.array([-1.0, 0.0, 0.0]) @ scene.r_wc
        prep = evaluation.Prepared({"id": "cab"}, scene, cloud, 0, 0.0)
        cfg = evaluation.LoopConfig(
            observed="true", state_update="observed", mask_update="observed", figures=False
        )
        xyz, normal = np.asarray(cloud.xyz, np.float32), np.asarray(cloud.normal, np.float32)
        everything = np.ones(len(xyz), bool)
        new_xyz, _, still, kept = evaluation.ObservedStates(prep, cfg)(
            Advance("forward", i, xyz[i], pull, np.eye(4), xyz, normal, everything, everything)
        )
        assert not still and kept[i]
        assert kept[on_drawer].mean() > 0.9, kept[on_drawer].mean()
        # Static faces across the drawer's motion (the carcass front) are told apart; faces along it
        # (the carcass top and sides, which the sliding drawer leaves looking the same) stay.
        across = ~on_drawer & (np.abs(normal @ pull) > 0.5)
        assert across.sum() > 20 and kept[across].mean() < 0.2, (across.sum(), kept[across].mean())
        np.testing.assert_array_equal(new_xyz[~kept], xyz[~kept])  # dropped points stay where they were


def test_cli_help_lists_every_flag(capsys):
    import evaluate

    with pytest.raises(SystemExit) as e:
        evaluate.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in (
        "--bench",
        "--out",
        "--checkpoint",
        "--split",
        "--method",
        "--observed",
        "--workers",
        "--limit",
        "--video",
        "--batch",
        "--seed",
        "--frames-per-action",
        "--temperature",
        "--first-points",
        "--later-points",
        "--min-confidence",
        "--min-movability",
        "--min-alignment",
        "--min-success",
        "--end-state-rule",
        "--part-memory",
        "--probe-radius",
        "--max-probes",
        "--part-map",
        "--action-anchor",
        "--state-update",
        "--mask-update",
        "--masks",
        "--hint-margin",
        "--hint-trust",
        "--hint-trust-fraction",
        "--icp-min-points",
        "--icp-slant-floor",
    ):
        assert flag in text


@pytest.mark.parametrize(
    "args",
    [
        ["--temperature", "0"],
        ["--temperature", "-1"],
        ["--first-points", "0"],
        ["--later-points", "0"],
        ["--min-movability", "-0.1"],
        ["--min-alignment", "1.5"],
        ["--min-success", "1"],
        ["--min-confidence", "1"],
        ["--min-confidence", "-0.5"],
        ["--part-memory", "intersection"],
        ["--probe-radius", "-0.1"],
        ["--max-probes", "-1"],
        ["--icp-min-points", "2"],
        ["--icp-slant-floor", "0"],
        ["--icp-slant-floor", "1.5"],
        ["--hint-trust-fraction", "-0.5"],
    ],
)
def test_cli_refuses_bad_anticipation_values(args, tmp_path, capsys):
    import evaluate

    with pytest.raises(SystemExit) as e:
        evaluate.main(["--bench", str(tmp_path), *args])
    assert e.value.code == 2
    assert args[0] in capsys.readouterr().err


def test_lever_band_picks_the_middle_quantiles_and_is_never_empty():
    """The oracle's push points: levers within the (0.3, 0.7) quantiles (numpy's own quantiles); a part
    showing two pixels, whose interpolated quantiles fall between them, keeps both."""
    from mjx_iad.evaluation import lever_band

    lever = np.random.default_rng(0).uniform(0.0, 0.3, 101)
    good = lever_band(lever, (0.3, 0.7))
    lo, hi = np.quantile(lever, (0.3, 0.7))
    assert set(good) == set(np.flatnonzero((lever >= lo) & (lever <= hi))) and len(good) == 41
    two = np.array([0.0969, 0.3196])
    assert lever_band(two, (0.3, 0.7)).tolist() == [0, 1]  # quantiles 0.164 and 0.252: between the two


def test_observed_rules_need_the_observed_state_update():
    from converters.errors import InputError
    from mjx_iad import evaluation
    from mjx_iad.anticipation import AnticipationConfig

    observed_end = AnticipationConfig(end_state_rule="observed")
    with pytest.raises(InputError, match="state_update 'observed'"):
        evaluation.LoopConfig(anticipation=observed_end)
    with pytest.raises(InputError, match="'tracked' has no meaning"):
        evaluation.LoopConfig(state_update="observed", action_anchor="tracked")
    with pytest.raises(InputError, match="use one of predicted, observed"):
        evaluation.LoopConfig(state_update="imagined")
    evaluation.LoopConfig(state_update="observed", anticipation=observed_end)  # the valid pair
    probes = AnticipationConfig(probe_radius=0.1)
    with pytest.raises(InputError, match="probe radius > 0 .* state_update 'observed'"):
        evaluation.LoopConfig(anticipation=probes)
    evaluation.LoopConfig(state_update="observed", anticipation=probes)


def test_loop_report_step_agreement_by_hand():
    """Two normal-part steps and one anomalous: the moving step's angle and lengths, the still step
    anticipated to move; the anomalous part and the static-voting part are left out."""
    sys.path.insert(0, str(ROOT / "bench"))
    import loop_report

    traj = {  # centroid: moves 0.1 m along x (anticipated along x+y at 45 deg), then stays (anticipated on)
        "start": [0.0, 0.0, 5.0],
        "anticipated": [[0.1, 0.1, 5.0], [0.1, 0.15, 5.0]],
        "observed": [[0.1, 0.0, 5.0], [0.1, 0.0, 5.0]],
    }
    other = {"start": [0.0, 0.0, 5.0], "anticipated": [[0.0, 0.0, 5.0]], "observed": [[0.3, 0.0, 5.0]]}
    pull = {"void": False, "link": "door", "detached": False, "end_state": False}
    res = {
        "actions": [pull, dict(pull, link=None), dict(pull, link="lid"), dict(pull, link=None)],
        "parts": [{"part": "door", "label": 0}, {"part": "lid", "label": 1}],
        "predicted_parts": [
            {"link": "door", "steps": 2, "trajectory": traj},
            {"link": "lid", "steps": 1, "trajectory": other},
            {"link": None, "steps": 1, "trajectory": other},
        ],
    }
    st = loop_report.step_agreement([res])
    assert st["moving_steps"] == 1 and st["still_steps"] == 1
    assert st["angle_median"] == pytest.approx(45.0)
    assert st["within_45"] == 0.0  # 45 is not < 45
    assert st["anticipated_median"] == pytest.approx(np.hypot(0.1, 0.1))
    assert st["observed_median"] == pytest.approx(0.1)
    assert st["anticipated_past_stop"] == 1.0  # 5 cm anticipated where it stayed ...
    assert st["past_stop_held"]["static"] == 1.0  # ... because the second pull held the static body


def test_loop_report_unexamined_causes_by_hand():
    """The two-link failure of the seventeenth session: a mask mapped to the door holds 116 of the
    drawer's 130 points (swallowed); a hidden part has no S_0 point; an in-view part in no mask is
    unreached; a mapped part is not counted; a run without the records reports None."""
    sys.path.insert(0, str(ROOT / "bench"))
    import loop_report

    res = {
        "cloud_links": {"": 203, "door": 179, "drawer": 130, "knob": 12},
        "parts": [
            {"part": "door", "label": 0},
            {"part": "drawer", "label": 1},
            {"part": "knob", "label": 0},
            {"part": "lid", "label": 1},
        ],
        "predicted_parts": [
            {"link": "door", "mask_links": {"": 17, "door": 171, "drawer": 116}},
            {"link": None, "mask_links": {"": 119, "knob": 5}},  # 5 of 12 < half: not swallowed
        ],
    }
    out = loop_report.unexamined([res])
    assert out == {  # dict equality ignores order
        "hidden": {"parts": 1, "anomalous": 1},
        "swallowed": {"parts": 1, "anomalous": 1, "by_static": 0},  # the door's mask holds it
        "unreached": {"parts": 1, "anomalous": 0},
    }
    static = dict(
        res, predicted_parts=[dict(res["predicted_parts"][0], link=None), res["predicted_parts"][1]]
    )
    # the same mask voted static: it swallows the door too
    assert loop_report.unexamined([static])["swallowed"] == {"parts": 2, "anomalous": 1, "by_static": 2}
    assert loop_report.unexamined([res], swallowed=0.95)["swallowed"]["parts"] == 0  # 116 / 130 = 0.89
    old = {k: v for k, v in res.items() if k != "cloud_links"}
    assert loop_report.unexamined([old]) is None


def test_coverage_ceiling_against_sklearn():
    """The coverage ceiling (scoring.coverage_ceiling, as summary.json and bench/loop_report.py report
    it): examined anomalous parts above every normal one, the unexamined tied in the middle; its AUROC
    by hand and by scikit-learn, 100 only at full coverage."""
    from sklearn.metrics import roc_auc_score

    sys.path.insert(0, str(ROOT / "bench"))
    import loop_report

    label = np.array([1, 1, 1, 0, 0, 0, 0])
    examined = np.array([True, False, True, True, False, False, True])
    from mjx_iad import scoring

    score = scoring.coverage_ceiling(label, examined)
    np.testing.assert_array_equal(score, [1, 0, 1, -1, 0, 0, -1])
    # By hand: of the 3 x 4 pairs the 2 examined anomalous parts beat all 4 normal ones (8); the unexamined
    # anomalous one beats the 2 examined normal ones and ties the 2 unexamined (2 + 1): 11 / 12.
    assert roc_auc_score(label, score) == pytest.approx(11 / 12)
    assert roc_auc_score(label, scoring.coverage_ceiling(label, np.ones(7, bool))) == 1.0
    rows = [
        {"split": "test_seen", "category": c, "label": int(y), "score": 0.0, "examined": bool(e)}
        for c, y, e in zip("aaaaaaa", label, examined, strict=True)
    ]
    table = loop_report.auroc_table(rows)["test_seen"]
    assert table["coverage_ceiling"] == pytest.approx(100 * 11 / 12)


def test_observed_states_keep_a_failing_object_to_itself(two_link_model, monkeypatch):
    """A simulation failure while one object's action runs is recorded for that object; its planner
    gets its state back unchanged (still) instead of the whole batch stopping."""
    from mjx_iad import evaluation
    from mjx_iad.anticipation import Advance
    from mjx_iad.execution import Scene

    with Scene(two_link_model, (200.0, 30.0)) as scene:
        cloud = scene.cloud(256, 0)
        prep = evaluation.Prepared({"id": "cab"}, scene, cloud, 0, 0.0)
        live = evaluation.ObservedStates(
            prep, evaluation.LoopConfig(observed="true", state_update="observed")
        )

        def broken(*args, **kwargs):
            raise RuntimeError("mj_step: simulation unstable")

        monkeypatch.setattr(scene, "act", broken)
        xyz, normal = np.asarray(cloud.xyz), np.asarray(cloud.normal)
        mask = np.ones(len(xyz), bool)
        for _ in range(2):
            new_xyz, new_normal, still, kept = live(
                Advance("forward", 0, xyz[0], np.array([0.0, 0.0, -1.0]), np.eye(4), xyz, normal, mask, ~mask)
            )
            assert kept is mask
            assert still and new_xyz is xyz and new_normal is normal
        assert live.pairs == [] and "RuntimeError: mj_step: simulation unstable" in live.error


def test_first_step_static_shares_by_hand():
    """bench/first_step.py's shares on a 4-candidate grid worked out by hand (temperature 1 / ln 2)."""
    import math

    sys.path.insert(0, str(ROOT / "bench"))
    import first_step

    from mjx_iad.anticipation import AnticipationConfig

    cfg = AnticipationConfig(min_confidence=0.1, min_movability=0.02, temperature=1.0 / math.log(2.0))
    on_static = np.array([True, True, False, False])
    confidence = np.array([0.5, 0.05, 0.5, 0.5])  # candidate 1 fails the confidence filter
    omega = np.array([0.02, 0.9, 1.02, 0.01])  # candidate 3 fails the movability floor
    s = first_step.static_shares(on_static, confidence, omega, cfg)
    # Passing: 0 (static) and 2 (movable); weights exp((Omega - 1.02) ln 2) = 2^(Omega - 1.02): 1/2 and 1.
    assert s["static_passing"] == pytest.approx(0.5)
    assert s["static_mass"] == pytest.approx(0.5 / 1.5)
    assert s["static_top1"] == 0.0  # the single top-1% candidate is 2 (Omega 1.02), movable
    assert s["omega_static_median"] == pytest.approx(0.46)
    assert s["omega_movable_median"] == pytest.approx(0.515)
    # Movable Omegas {1.02, 0.01} vs static {0.02, 0.9}: pairs won 1.02 > both, 0.01 > neither -> 50%.
    assert s["omega_auroc"] == pytest.approx(50.0)


def test_left_behind_keeps_moving_and_sliding_points_drops_static_ones():
    """A wall at z = 5 m and a door patch of it that moved 0.2 m toward the camera, by hand."""
    from mjx_iad.evaluation import left_behind
    from mjx_iad.execution import project_points
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.render import Frame

    camera = CameraConfig(height=64, width=64)
    depth = np.full((64, 64), 5.0, np.float32)
    depth[:, 40:] = 4.8  # the door (columns 40-63) after the action
    body = np.ones((64, 64), np.int32)
    frame = Frame(np.zeros((64, 64, 3), np.uint8), depth, body, np.eye(3), np.zeros(3))
    x_of = lambda col: (col + 0.5 - 32) * 5.0 / camera.focal  # noqa: E731 (x at z = 5 m of a pixel column)
    points = np.array(
        [
            [x_of(10), 0.0, 5.0],  # wall: still there, not where the door's motion would take it
            [x_of(50), 0.0, 5.0],  # door: its pixel now shows the door 0.2 m nearer
        ]
    )
    toward = np.eye(4)
    toward[2, 3] = -0.2
    assert left_behind(points, toward, frame, camera, 0.03).tolist() == [True, False]
    # Sliding within the wall's plane: the frame agrees at both places, so nothing is dropped.
    slide = np.eye(4)
    slide[0, 3] = 0.1
    assert not left_behind(points[:1], slide, frame, camera, 0.03).any()
    # A motion below the tolerance tells nothing.
    tiny = np.eye(4)
    tiny[2, 3] = -0.02
    assert not left_behind(points[:1], tiny, frame, camera, 0.03).any()
    assert np.floor(project_points(points, camera)[:, 0]).tolist() == [10, 50]


def test_region_border_goes_to_the_nearest_visible_point():
    """A strip of part points on a wall at z = 5 m, its neighbours' points one column either side: the
    dilated border spills onto them, the nearest rule stops at them; hidden neighbours claim nothing."""
    from mjx_iad.execution import region_mask
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.render import Frame

    camera = CameraConfig(height=32, width=32)
    depth = np.full((32, 32), 5.0, np.float32)
    frame = Frame(np.zeros((32, 32, 3), np.uint8), depth, np.ones((32, 32), np.int32), np.eye(3), np.zeros(3))

    def pixel(col, row, z=5.0):  # the camera-frame point at depth z on a pixel's centre
        return [(col + 0.5 - 16) * z / camera.focal, (row + 0.5 - 16) * z / camera.focal, z]

    part = np.array([pixel(10, r) for r in range(8, 24)])  # column 10, rows 8-23
    others = np.array([pixel(c, r) for r in range(32) for c in (9, 11)])  # columns 9 and 11
    dilated = region_mask(part, frame, camera, dilate=1)
    nearest = region_mask(part, frame, camera, dilate=1, others_c=others)
    assert np.flatnonzero(dilated.any(axis=0)).tolist() == [9, 10, 11]
    assert np.flatnonzero(nearest.any(axis=0)).tolist() == [10]
    # The strip's ends grow by a pixel each (rows 7 and 24): no neighbour lies nearer (a tie keeps it).
    assert nearest[7:25, 10].all() and nearest.sum() == 18
    # Neighbours 0.5 m in front of what the frame shows are hidden behind nothing: they are not seen
    # there, so they do not claim the border.
    hidden = others.copy()
    hidden[:, 2] = 4.5
    hidden[:, :2] *= 4.5 / 5.0  # the same pixels
    assert (region_mask(part, frame, camera, dilate=1, others_c=hidden) == dilated).all()


def test_observed_mask_update_needs_the_observed_state_update():
    from converters.errors import InputError
    from mjx_iad import evaluation

    with pytest.raises(InputError, match="mask_update"):
        evaluation.LoopConfig(mask_update="observed")
    assert evaluation.LoopConfig(mask_update="observed", state_update="observed").mask_update == "observed"
    with pytest.raises(InputError, match="left_behind_tolerance"):
        evaluation.LoopConfig(left_behind_tolerance=0.0)


def test_first_step_mask_measures_by_hand():
    """bench/first_step.py's mask measures on 4 points (2 static, 2 on part 5) worked out by hand."""
    sys.path.insert(0, str(ROOT / "bench"))
    import first_step

    part = np.array([0, 0, 5, 5])
    mask = np.array(
        [
            [1, 1, 1, 1],  # static p: the whole cloud (fraction 1)
            [1, 1, 0, 0],  # static p: the static body (0.5)
            [0, 0, 1, 0],  # movable p: itself (0.25): purity 1, coverage 0.5
            [1, 0, 1, 1],  # movable p: its part and a static point (0.75): purity 2/3, coverage 1
        ],
        bool,
    )
    m = first_step.mask_measures(mask, part)
    # movable fractions 0.25, 0.75 against static 1.0, 0.5: 3 of the 4 pairs ranked right
    assert m["mask_fraction_auroc"] == pytest.approx(75.0)
    assert m["mask_purity"] == pytest.approx((1 + 2 / 3) / 2)
    assert m["mask_coverage"] == pytest.approx(0.75)
    # static p spill onto the part: row 0 holds both movable points, row 1 none
    assert m["mask_spill"] == pytest.approx((1.0 + 0.0) / 2)
    assert np.isnan(first_step.mask_measures(mask, np.zeros(4, int))["mask_purity"])
    # The mutual rule keeps (p, q) where q's row holds p too: row 0 loses point 2 (row 2 lacks 0).
    mutual = first_step.mask_measures(mask & mask.T, part)
    assert mutual["mask_spill"] == pytest.approx((0.5 + 0.0) / 2)


def test_first_step_names_a_missing_benchmark(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "bench"))
    import first_step

    assert first_step.main(["assets/checkpoints/motion_prior", "--bench", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert "manifest.jsonl not found" in err and "mjx_iad.benchmark build" in err


def test_true_step_masks_are_the_parts_that_move_with_p(cabinet_bench):
    """--masks true: an action's mask is its part's S_0 points (against the link each point's body maps
    to), a static point's the static points, within the points not yet examined, and p always."""
    from converters.errors import InputError
    from mjx_iad import evaluation
    from mjx_iad.observe.camera import CameraConfig

    cfg = evaluation.LoopConfig(method="ours", masks="true", figures=False)
    rows = [json.loads(x) for x in (cabinet_bench / "manifest.jsonl").read_text().splitlines()]
    prep = evaluation.prepare(cabinet_bench, rows[0], cfg, 256, CameraConfig())
    try:
        body = np.asarray(prep.cloud.body)
        links = np.array([x or "" for x in evaluation._link_of_body(prep.scene, body)])
        own, moves_with = evaluation.parts_moving_with(prep.scene, body)
        everything = np.ones(len(body), bool)
        for link in sorted(set(links)):
            point = int(np.flatnonzero(links == link)[0])
            np.testing.assert_array_equal(
                evaluation.true_step_mask(own, moves_with, point, everything), links == link
            )
        assert {"", "link_0", "link_1"} <= set(links)
        allowed = np.random.default_rng(0).random(len(body)) < 0.5
        point = int(np.flatnonzero((links == "link_0") & ~allowed)[0])
        mask = evaluation.true_step_mask(own, moves_with, point, allowed)
        want = (links == "link_0") & allowed
        want[point] = True
        np.testing.assert_array_equal(mask, want)
    finally:
        prep.scene.close()
    with pytest.raises(InputError, match="--method ours"):
        evaluation.LoopConfig(method="random", masks="true")


def test_parts_moving_with_includes_the_parts_a_point_is_nested_in():
    """A knob (its own part) on a door: the door's motion moves the knob's points, not the other way."""
    from types import SimpleNamespace

    import mujoco

    from mjx_iad import evaluation

    model = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody><body name="base"><geom size="0.1"/>
        <body name="door"><joint type="hinge"/><geom size="0.1"/>
        <body name="panel"><geom size="0.1"/>
        <body name="knob"><joint type="slide"/><geom size="0.1"/></body></body></body></body>
        </worldbody></mujoco>"""
    )
    ids = {name: model.body(name).id for name in ("base", "door", "panel", "knob")}
    part_of_body = np.array([-1, -1, ids["door"], ids["door"], ids["knob"]])
    scene = SimpleNamespace(model=model, part_of_body=part_of_body)
    body = np.array([ids[n] - 1 for n in ("base", "door", "panel", "knob", "knob")])
    own, moves_with = evaluation.parts_moving_with(scene, body)
    assert own.tolist() == [-1, ids["door"], ids["door"], ids["knob"], ids["knob"]]
    assert moves_with[0] == frozenset() and moves_with[3] == {ids["door"], ids["knob"]}
    everything = np.ones(5, bool)
    assert evaluation.true_step_mask(own, moves_with, 1, everything).tolist() == [0, 1, 1, 1, 1]
    assert evaluation.true_step_mask(own, moves_with, 4, everything).tolist() == [0, 0, 0, 1, 1]
    assert evaluation.true_step_mask(own, moves_with, 0, everything).tolist() == [1, 0, 0, 0, 0]
