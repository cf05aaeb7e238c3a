"""The benchmark build: determinism, split rules, anomaly scheme, conversion, real PartNet folders, CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import pytest

from converters.urdf import parse_urdf
from mjx_iad import anomalies as A
from mjx_iad import benchmark as B
from mjx_iad.objects.registry import TEST_CATEGORIES, TRAIN_CATEGORIES
from mjx_iad.sim.cpu import CpuSim
from tests.conftest import PARTNET, ROOT

REAL = ("Switch_100952", "Bucket_100441", "Faucet_167")  # a training category, a test one, one outside the 21


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    base = tmp_path_factory.mktemp("bench")
    B.build(base / "a", seed=0, scale="small", workers=2, log=lambda *_: None)
    B.build(base / "b", seed=0, scale="small", workers=1, log=lambda *_: None)
    return base


@pytest.fixture(scope="module")
def rows(builds):
    return B.read_manifest(builds / "a")


@pytest.fixture(scope="module")
def converted(builds):
    """small + 3 real folders, converted (2 workers)."""
    folders = [PARTNET / n for n in REAL]
    if not all((f / "mobility.urdf").is_file() for f in folders):
        pytest.skip(f"real PartNet-Mobility samples not found at {PARTNET}")
    out = builds / "c"
    B.build(
        out,
        seed=0,
        scale="small",
        from_urdf=[str(f) for f in folders],
        convert=True,
        workers=2,
        log=lambda *_: None,
    )
    return out, B.read_manifest(out)


def test_same_seed_is_byte_identical_whatever_the_workers(builds):
    a, b = _files(builds / "a"), _files(builds / "b")
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    assert "manifest.jsonl" in a and len(a) > 200
    assert not [p for p in builds.iterdir() if p.name.startswith(".")], "temp folders left behind"


def test_other_seed_gives_other_objects(tmp_path, rows):
    plan = B.plan_procedural(1, B.SCALES["small"])
    assert {t.seed for t in plan}.isdisjoint({r["seed"] for r in rows})


def test_manifest_rows_and_paths(builds, rows):
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids))
    assert [r["split"] for r in rows] == sorted((r["split"] for r in rows), key=B.SPLITS.index)
    for r in rows:
        assert set(r) == {"id", "split", "category", "source", "seed", "path", "parts"}
        folder = builds / "a" / r["path"]
        assert (folder / "mobility.urdf").is_file() and not Path(r["path"]).is_absolute()
        robot = parse_urdf(folder / "mobility.urdf")
        an = [p for p in r["parts"] if p["anomaly"]]
        assert len(an) <= 1, "exactly one anomalous part per anomalous object"
        assert (folder / "anomaly.json").is_file() == bool(an)
        if an:
            rec = json.loads((folder / "anomaly.json").read_text())
            assert {k: rec[k] for k in ("type", "severity", "params")} == an[0]["anomaly"]
            assert rec["part"] == an[0]["link"] and rec["joint"] == an[0]["joint"]
            assert rec["source"] == f"procedural:{r['category']}:{r['seed']}"
        else:
            assert [(p["link"], p["joint"], p["type"]) for p in r["parts"]] == [
                (link, j.name, j.type) for link, j in A.movable_parts(robot)
            ]
        for p in r["parts"]:
            assert set(p) >= {"link", "joint", "type", "anomaly"}


def test_split_rules(rows):
    by = defaultdict(list)
    for r in rows:
        by[r["split"]].append(r)
    assert set(by) == set(B.SPLITS)
    assert all(p["anomaly"] is None for r in by["train"] for p in r["parts"])
    assert {r["category"] for r in by["train"]} == set(TRAIN_CATEGORIES)
    assert {r["category"] for r in by["test_seen"]} == set(TRAIN_CATEGORIES)
    assert {r["category"] for r in by["test_unseen"]} == set(TEST_CATEGORIES)
    seeds = {s: {r["seed"] for r in by[s]} for s in B.SPLITS}
    assert seeds["train"].isdisjoint(seeds["test_seen"]) and seeds["train"].isdisjoint(seeds["test_unseen"])
    assert seeds["test_seen"].isdisjoint(seeds["test_unseen"])
    assert len(by["train"]) == len(TRAIN_CATEGORIES)
    assert len(by["test_seen"]) == 2 * len(TRAIN_CATEGORIES) and len(by["test_unseen"]) == 2 * len(
        TEST_CATEGORIES
    )


def test_anomaly_scheme(rows):
    test = [r for r in rows if r["split"] != "train"]
    for split in ("test_seen", "test_unseen"):
        types = {
            p["anomaly"]["type"] for r in test if r["split"] == split for p in r["parts"] if p["anomaly"]
        }
        assert types == set(A.TYPES), (split, set(A.TYPES) - types)
    # every object with >= 2 parts is anomalous; half of each category's one-part objects (rounded by a coin)
    singles = defaultdict(list)
    for r in test:
        anomalous = any(p["anomaly"] for p in r["parts"])
        if len(r["parts"]) >= 2:
            assert anomalous, r["id"]
        elif len(r["parts"]) == 1:
            singles[(r["split"], r["category"])].append(anomalous)
    for key, flags in singles.items():
        assert abs(sum(flags) - len(flags) / 2) <= 0.5, key
    parts = [p for r in test for p in r["parts"]]
    share = sum(p["anomaly"] is not None for p in parts) / len(parts)
    assert 0.25 <= share <= 0.7, share  # one anomaly per object caps an n-part object at 1/n
    for r in test:
        for p in r["parts"]:
            if p["anomaly"]:
                t = p["anomaly"]["type"]
                assert p["link"] in [q["link"] for q in r["parts"]]
                sev = p["anomaly"]["severity"]
                assert (0.3 <= sev <= 1.0) if A.TYPES[t].uses_severity else sev == 1.0
                if t == "pivot_offset":
                    assert p["type"] in ("revolute", "continuous")


def test_converted_build_loads_in_mujoco(converted, builds):
    out, rows = converted
    assert all(r["mjcf"] is not None for r in rows)
    for r in rows:
        model = mujoco.MjModel.from_xml_path(str(out / r["mjcf"] / "model.xml"))
        summary = json.loads((out / r["mjcf"] / "summary.json").read_text())
        assert summary["source"] == f"{r['path']}/mobility.urdf"  # relative: the build can move
        njoints = sum(len(p.get("chain", [p["joint"]])) for p in r["parts"])
        extra = sum(1 for p in r["parts"] if p["anomaly"] and p["anomaly"]["type"] == "loose")
        assert model.njnt == njoints + extra, r["id"]
    # the suction engine runs on an anomalous twin of each kind of source
    for r in rows:
        if any(p["anomaly"] for p in r["parts"]) and r["split"] == "test_unseen":
            sim = CpuSim(out / r["mjcf"] / "model.xml")
            link = next(p["link"] for p in r["parts"] if p["anomaly"])
            body = sim.model.body(link).id
            x, _ = sim.body_pose(sim.rest_qpos, body)
            out_ = sim.act(sim.rest_qpos, body, x, np.array([1.0, 0, 0]), np.array([1.0, 0, 0]))
            assert np.isfinite(out_.qpos).all()
    # procedural objects are the same as in the unconverted build
    a = _files(builds / "a" / "objects")
    c = {k: v for k, v in _files(out / "objects").items() if not k.split("/")[1].startswith("pm_")}
    assert a == c


def test_from_urdf_real_folders(converted):
    out, rows = converted
    real = [r for r in rows if r["source"] == "partnet"]
    by_origin = defaultdict(list)
    for r in real:
        by_origin[r["origin"]].append(r)
    assert set(by_origin) == set(REAL)
    expect = {
        "Switch_100952": ("Switch", "test_seen"),
        "Bucket_100441": ("Bucket", "test_unseen"),
        "Faucet_167": ("Faucet", "test_unseen"),
    }
    for origin, group in by_origin.items():
        cat, split = expect[origin]
        assert {(r["category"], r["split"]) for r in group} == {(cat, split)}
        normal = [r for r in group if not any(p["anomaly"] for p in r["parts"])]
        twins = [r for r in group if any(p["anomaly"] for p in r["parts"])]
        assert len(normal) == 1 and 1 <= len(twins) <= min(3, len(normal[0]["parts"]))
        src = PARTNET / origin
        assert _files(out / normal[0]["path"]) == _files(src)  # the normal object is the real folder
        anomalous_links = [next(p["link"] for p in r["parts"] if p["anomaly"]) for r in twins]
        assert len(set(anomalous_links)) == len(twins)  # each twin a different part
        for r in twins:
            rec = json.loads((out / r["path"] / "anomaly.json").read_text())
            assert rec["source"] == f"partnet:{origin}"
            assert sum(p["anomaly"] is not None for p in r["parts"]) == 1


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "mjx_iad.benchmark", *map(str, args)], capture_output=True, text=True, cwd=ROOT
    )


def test_stats_cli(builds, rows):
    r = _cli("stats", builds / "a")
    assert r.returncode == 0, r.stderr
    for name in A.TYPES:
        assert name in r.stdout
    for split in B.SPLITS:
        assert split in r.stdout
    r = _cli("stats", builds / "a", "--json")
    s = json.loads(r.stdout)
    assert s["splits"]["train"]["objects"] == len(TRAIN_CATEGORIES)
    assert sum(v["objects"] for v in s["splits"].values()) == len(rows)
    assert set(s["anomaly_types"]["test_seen"]) == set(A.TYPES)


@pytest.mark.parametrize(
    "args, needle",
    [
        (("stats", "/nonexistent/bench"), "no manifest"),
        (("build", "-o", "{a}", "--scale", "small"), "not empty"),
        (("build", "-o", "{tmp}/x", "--from-urdf", "/nonexistent/folder"), "no mobility.urdf"),
    ],
)
def test_cli_errors(builds, tmp_path, args, needle):
    args = [a.format(a=builds / "a", tmp=tmp_path) for a in args]
    r = _cli(*args)
    assert r.returncode == 2, (r.stdout, r.stderr)
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x").exists() and not list(tmp_path.iterdir())
