"""The interactive-AD benchmark: procedural (and optionally real) objects, anomalous twins, splits, manifest.

    python -m mjx_iad.benchmark build -o DIR --seed 0 --scale {small,paper} [--from-urdf DIR ...]
                                     [--convert] [--workers N] [--twins K] [--force]
    python -m mjx_iad.benchmark stats DIR [--json]

Protocol (paper section 4.1, PartNet-IAD stand-in):

- ``train``: NORMAL objects of the 11 training categories only (``paper``: 402, spread as evenly as
  possible, the first 402 mod 11 categories get one more; ``small``: 1 per category);
- ``test_seen``: new objects (other seeds) of the training categories; ``test_unseen``: objects of
  the 10 test categories (``paper``: 20 per category and split; ``small``: 2).
- Object seeds: ``seed * 1_000_000 + {train: 0, test_seen: 100_000, test_unseen: 200_000} + i``
  (i = index within the category), so no seed is used in two splits.

Anomalies (test splits only). An anomalous object has exactly ONE anomalous part, the others stay
normal, so a detection is attributable to one part. Aiming at "about half of the movable parts
anomalous", an object with n movable parts is anomalous with probability min(1, n/2): every object
with two or more parts is anomalous, and exactly half (rounded by a seeded coin) of a category's
one-part objects. One anomaly per object caps the anomalous share of an n-part object at 1/n, so
the split-wide share is sum(min(1, n/2)) / sum(n): about a third with these generators (many-part
categories such as Oven or Phone pull it down; ``stats`` prints it). The anomaly types are balanced
within each split: objects are visited in a seeded order and each gets the least-used type that
applies to one of its parts (ties and the part drawn by the seeded generator), so every type shows
up in both test splits. Severity is drawn uniformly in [0.3, 1.0] (rounded to 3 decimals; 1.0 for
the types where it has no effect: jammed, reversed, type_swap), ``range_limited`` picks the
opening or closing end with equal odds, seeded types get a drawn seed.

``--from-urdf DIR ...``: real PartNet-Mobility folders (a folder holding object folders is
expanded one level). Each becomes one normal object plus up to ``--twins`` (default 3) anomalous
twins, each with a different part made anomalous by the same injector (types balanced over the
real objects). Split by ``meta.json``'s ``model_cat``: a training category -> ``test_seen``, any
other (test categories and categories outside the 21) -> ``test_unseen``.

Output: ``DIR/objects/<split>/<id>/`` (PartNet-Mobility layout, plus ``anomaly.json`` for anomalous
twins), ``DIR/mjcf/<split>/<id>/`` with ``--convert`` (converters.urdf2mjcf, paths in summary.json
relative to DIR), ``DIR/manifest.jsonl`` (one JSON object per line, keys sorted)::

    {"id", "split", "category", "source": "procedural" | "partnet", "seed" | "origin", "path",
     ["mjcf"], "parts": [{"link", "joint", "type", "anomaly": null | {"type", "severity", "params"}}]}

``parts`` describe the NORMAL kinematics (what a motion prior should expect): joint and type are
those of the normal object even where the anomaly changed them (``type_swap``, ``loose``). The
build is assembled in a temporary folder next to DIR and renamed into place; the same arguments
give byte-identical files (no timestamps, sorted keys, stable order, independent of --workers).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from converters.atomic import atomic_folder
from converters.errors import InputError
from converters.kinematics import is_helper
from converters.urdf import Robot, parse_urdf
from mjx_iad import anomalies as A
from mjx_iad.objects.registry import TEST_CATEGORIES, TRAIN_CATEGORIES, generate
from mjx_iad.workers import init_worker

SPLITS = ("train", "test_seen", "test_unseen")
SPLIT_OFFSET = {"train": 0, "test_seen": 100_000, "test_unseen": 200_000}
SEED_STRIDE = 1_000_000
SEVERITY_RANGE = (0.3, 1.0)


@dataclass(frozen=True)
class Scale:
    train_total: int  # normal training objects, spread over the training categories
    test_per_category: int  # objects per category in each test split


SCALES = {"small": Scale(len(TRAIN_CATEGORIES), 2), "paper": Scale(402, 20)}


@dataclass
class Task:
    """One object folder of the benchmark."""

    id: str
    split: str
    category: str
    source: str  # procedural | partnet
    seed: int | None = None  # procedural
    folder: str | None = None  # partnet: the real folder
    anomaly: dict | None = None  # {"type", "part", "severity", "params"}
    parts: list[dict] = field(default_factory=list)

    @property
    def path(self) -> str:
        return f"objects/{self.split}/{self.id}"

    @property
    def mjcf(self) -> str:
        return f"mjcf/{self.split}/{self.id}"


def part_rows(robot: Robot) -> list[dict]:
    """The normal object's movable parts: link, joint (the link's own), type, chain (if stacked)."""
    rows = []
    for link, j in A.movable_parts(robot):
        row = {"link": link, "joint": j.name, "type": j.type}
        chain, cur = [j.name], j
        while is_helper(robot, cur.parent):
            cur = robot.parent_joint(cur.parent)
            chain.insert(0, cur.name)
        if len(chain) > 1:
            row["chain"] = chain
        rows.append(row)
    return rows


def train_counts(scale: Scale) -> dict[str, int]:
    n, k = divmod(scale.train_total, len(TRAIN_CATEGORIES))
    return {c: n + (1 if i < k else 0) for i, c in enumerate(TRAIN_CATEGORIES)}


def object_seed(seed: int, split: str, i: int) -> int:
    return seed * SEED_STRIDE + SPLIT_OFFSET[split] + i


# ---------------------------------------------------------------------------------------------
# Planning (serial, deterministic)
# ---------------------------------------------------------------------------------------------


def _draw_anomaly(rng: np.random.Generator, atype: str, link: str) -> dict:
    t = A.TYPES[atype]
    sev = round(float(rng.uniform(*SEVERITY_RANGE)), 3) if t.uses_severity else 1.0
    params = {}
    if "seed" in t.params:
        params["seed"] = int(rng.integers(2**31))
    if "end" in t.params:
        params["end"] = "open" if rng.random() < 0.5 else "close"
    return {"type": atype, "part": link, "severity": sev, "params": params}


def _pick_type(rng: np.random.Generator, counts: Counter, cands: dict[str, list[str]]) -> str | None:
    usable = [t for t in A.TYPES if cands.get(t)]
    if not usable:
        return None
    low = min(counts[t] for t in usable)
    ties = [t for t in usable if counts[t] == low]
    return ties[int(rng.integers(len(ties)))]


def _assign_anomalies(tasks: list[Task], robots: dict[str, Robot], rng: np.random.Generator) -> None:
    """Choose the anomalous objects of one test split and one anomaly for each (see module doc)."""
    by_cat: dict[str, list[Task]] = defaultdict(list)
    for t in tasks:
        by_cat[t.category].append(t)
    chosen = []
    for cat in sorted(by_cat):
        group = by_cat[cat]
        single = [t for t in group if len(t.parts) == 1]
        chosen += [t for t in group if len(t.parts) >= 2]
        k = len(single) // 2 + (1 if len(single) % 2 and rng.random() < 0.5 else 0)
        pick = sorted(rng.permutation(len(single))[:k].tolist())
        chosen += [single[i] for i in pick]
    counts: Counter = Counter()
    chosen = sorted(chosen, key=lambda t: t.id)
    for i in rng.permutation(len(chosen)):
        t = chosen[int(i)]
        robot = robots[t.id]
        cands = defaultdict(list)
        for row in t.parts:
            for at in A.applicable_types(robot, row["link"]):
                cands[at].append(row["link"])
        atype = _pick_type(rng, counts, cands)
        if atype is None:
            continue
        link = cands[atype][int(rng.integers(len(cands[atype])))]
        counts[atype] += 1
        t.anomaly = _draw_anomaly(rng, atype, link)


def plan_procedural(seed: int, scale: Scale) -> list[Task]:
    tasks: list[Task] = []
    for cat, n in train_counts(scale).items():
        for i in range(n):
            s = object_seed(seed, "train", i)
            tasks.append(Task(f"{cat}_{s}", "train", cat, "procedural", seed=s))
    for k, (split, cats) in enumerate((("test_seen", TRAIN_CATEGORIES), ("test_unseen", TEST_CATEGORIES)), 1):
        split_tasks, robots = [], {}
        for cat in cats:
            for i in range(scale.test_per_category):
                s = object_seed(seed, split, i)
                t = Task(f"{cat}_{s}", split, cat, "procedural", seed=s)
                robots[t.id] = generate(cat, s).robot()
                t.parts = part_rows(robots[t.id])
                split_tasks.append(t)
        _assign_anomalies(split_tasks, robots, np.random.default_rng([seed, k]))
        tasks += split_tasks
    return tasks


def expand_folders(paths: list[str]) -> list[Path]:
    """Object folders (holding mobility.urdf); a folder of object folders is expanded one level."""
    out = []
    for p in paths:
        p = Path(p)
        if (p / "mobility.urdf").is_file():
            out.append(p)
        elif p.is_dir() and any((c / "mobility.urdf").is_file() for c in p.iterdir()):
            out += sorted(c for c in p.iterdir() if (c / "mobility.urdf").is_file())
        else:
            raise InputError(
                p,
                None,
                "not a PartNet-Mobility folder (no mobility.urdf)",
                "pass object folders, or a folder that holds them",
            )
    seen, uniq = set(), []
    for p in sorted(out, key=lambda q: (q.name, str(q))):
        key = p.resolve()
        if key in seen:
            continue
        if p.name in {q.name for q in uniq}:
            raise InputError(p, None, f"two --from-urdf folders are named '{p.name}'", "rename one of them")
        seen.add(key)
        uniq.append(p)
    return uniq


def plan_partnet(seed: int, folders: list[Path], twins: int) -> list[Task]:
    from converters.urdf2mjcf import resolve_source

    rng = np.random.default_rng([seed, 3])
    counts: Counter = Counter()
    tasks = []
    for folder in folders:
        src = resolve_source(folder)
        robot = parse_urdf(src.urdf)
        cat = src.category or "unknown"
        split = "test_seen" if cat in TRAIN_CATEGORIES else "test_unseen"
        base = f"pm_{folder.name}"
        rows = part_rows(robot)
        tasks.append(Task(base, split, cat, "partnet", folder=str(folder), parts=rows))
        links = [r["link"] for r in rows]
        for k, i in enumerate(rng.permutation(len(links))[:twins].tolist(), 1):
            link = links[i]
            atype = _pick_type(rng, counts, {t: [link] for t in A.applicable_types(robot, link)})
            if atype is None:
                continue
            counts[atype] += 1
            tasks.append(
                Task(
                    f"{base}_t{k}",
                    split,
                    cat,
                    "partnet",
                    folder=str(folder),
                    parts=rows,
                    anomaly=_draw_anomaly(rng, atype, link),
                )
            )
    return tasks


# ---------------------------------------------------------------------------------------------
# Execution (process pool)
# ---------------------------------------------------------------------------------------------


def _write_task(args: tuple[Task, str]) -> tuple[str, list[dict], dict | None, str | None]:
    """Write one object folder under ``root``: (id, normal part rows, anomaly record or None, error or None)."""
    t, root = args
    root = Path(root)
    out = root / t.path
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if t.source == "procedural":
            builder = generate(t.category, t.seed)
            rows = part_rows(builder.robot())
            if t.anomaly is None:
                builder.write(out)
                return t.id, rows, None, None
            with tempfile.TemporaryDirectory(dir=root / ".work") as d:
                base = builder.write(Path(d) / "normal")
                rec = A.inject(
                    base,
                    out,
                    t.anomaly["type"],
                    t.anomaly["part"],
                    t.anomaly["severity"],
                    record_source=f"procedural:{t.category}:{t.seed}",
                    **t.anomaly["params"],
                )
            return t.id, rows, rec, None
        rows = part_rows(parse_urdf(Path(t.folder) / "mobility.urdf"))
        if t.anomaly is None:
            shutil.copytree(t.folder, out)
            return t.id, rows, None, None
        rec = A.inject(
            t.folder,
            out,
            t.anomaly["type"],
            t.anomaly["part"],
            t.anomaly["severity"],
            record_source=f"partnet:{Path(t.folder).name}",
            **t.anomaly["params"],
        )
        return t.id, rows, rec, None
    except Exception as e:  # reported per object by the caller
        return t.id, [], None, str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"


def _convert_task(args: tuple[str, str, str]) -> tuple[str, str | None]:
    """Convert one folder; paths relative to the build root so summary.json is location-independent."""
    from converters.urdf2mjcf import convert

    oid, src, dst = args
    try:
        convert(src, dst)
        return oid, None
    except Exception as e:
        return oid, str(e) if isinstance(e, InputError) else f"{type(e).__name__}: {e}"


def _chdir(root: str) -> None:
    os.chdir(root)


def _run_pool(fn, items: list, workers: int, root: Path | None = None) -> list:
    if workers <= 1 or len(items) <= 1:
        ctx = contextlib.chdir(root) if root is not None else contextlib.nullcontext()
        with ctx:
            return [fn(x) for x in items]
    calls = ((_chdir, (str(root),)),) if root is not None else ()
    with ProcessPoolExecutor(max_workers=workers, initializer=init_worker, initargs=calls) as ex:
        return list(ex.map(fn, items, chunksize=max(1, min(8, len(items) // (4 * workers)))))


def manifest_rows(
    tasks: list[Task], records: dict[str, dict | None], converted: dict[str, bool] | None
) -> list[dict]:
    rows = []
    for t in tasks:
        rec = records.get(t.id)
        parts = []
        for p in t.parts:
            p = dict(p)
            p["anomaly"] = None
            if rec is not None and rec["part"] == p["link"]:
                p["anomaly"] = {"type": rec["type"], "severity": rec["severity"], "params": rec["params"]}
            parts.append(p)
        row = {
            "id": t.id,
            "split": t.split,
            "category": t.category,
            "source": t.source,
            "path": t.path,
            "parts": parts,
        }
        if t.source == "procedural":
            row["seed"] = t.seed
        else:
            row["origin"] = Path(t.folder).name
        if converted is not None:
            row["mjcf"] = t.mjcf if converted.get(t.id) else None
        rows.append(row)
    return rows


def build(
    out: str | Path,
    seed: int = 0,
    scale: str = "small",
    from_urdf: list[str] | None = None,
    convert: bool = False,
    workers: int = 1,
    twins: int = 3,
    force: bool = False,
    log=print,
) -> list[dict]:
    """Build the benchmark into ``out`` (atomically); returns the manifest rows. Raises InputError."""
    if scale not in SCALES:
        raise InputError(None, "--scale", f"unknown scale '{scale}'", f"use one of {', '.join(SCALES)}")
    if twins < 0:
        raise InputError(None, "--twins", f"{twins} is negative", "pass 0 or more")
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise InputError(out, None, "output folder exists and is not empty", "pass --force to replace it")
    folders = expand_folders(from_urdf) if from_urdf else []
    t0 = time.perf_counter()
    tasks = plan_procedural(seed, SCALES[scale])
    tasks += plan_partnet(seed, folders, twins)
    order = {s: i for i, s in enumerate(SPLITS)}
    tasks.sort(
        key=lambda t: (order[t.split], t.source != "procedural", t.id if t.source != "procedural" else "")
    )
    log(f"planned {len(tasks)} objects in {time.perf_counter() - t0:.1f} s")

    with atomic_folder(out) as tmp:
        (tmp / ".work").mkdir()
        t1 = time.perf_counter()
        results = _run_pool(_write_task, [(t, str(tmp)) for t in tasks], workers)
        errors = [(oid, err) for oid, _, _, err in results if err]
        if errors:
            for oid, err in errors:
                print(f"benchmark: error: {oid}: {err}", file=sys.stderr)
            raise InputError(None, None, f"{len(errors)} object(s) could not be written (listed above)")
        records = {oid: rec for oid, _, rec, _ in results}
        for t, (oid, rows, _, _) in zip(tasks, results, strict=True):
            assert t.id == oid and (not t.parts or t.parts == rows), oid
            t.parts = rows
        (tmp / ".work").rmdir()
        log(f"wrote {len(tasks)} objects in {time.perf_counter() - t1:.1f} s")
        converted = None
        if convert:
            t2 = time.perf_counter()
            res = _run_pool(_convert_task, [(t.id, t.path, t.mjcf) for t in tasks], workers, root=tmp)
            converted = {oid: err is None for oid, err in res}
            failed = [(oid, err) for oid, err in res if err]
            for oid, err in failed:
                print(f"benchmark: convert failed: {oid}: {err}", file=sys.stderr)
            log(
                f"converted {len(tasks) - len(failed)}/{len(tasks)} objects in {time.perf_counter() - t2:.1f} s"
            )
        rows = manifest_rows(tasks, records, converted)
        (tmp / "manifest.jsonl").write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
        build_info = {
            "seed": seed,
            "scale": scale,
            "convert": convert,
            "twins": twins,
            "from_urdf": [f.name for f in folders],
            "counts": summarize(rows)["splits"],
        }
        (tmp / "build.json").write_text(json.dumps(build_info, indent=1, sort_keys=True) + "\n")
    if convert and any(r.get("mjcf") is None for r in rows):
        raise ConvertFailed(sum(r.get("mjcf") is None for r in rows))
    return rows


class ConvertFailed(Exception):
    """Some objects did not convert (reported on stderr); the build itself was written."""

    def __init__(self, n: int):
        self.n = n
        super().__init__(f"{n} object(s) failed to convert (their manifest 'mjcf' is null)")


# ---------------------------------------------------------------------------------------------
# Stats
# ---------------------------------------------------------------------------------------------


def read_manifest(folder: str | Path) -> list[dict]:
    path = Path(folder) / "manifest.jsonl"
    if not path.is_file():
        raise InputError(
            path, None, "no manifest", "build the benchmark first (python -m mjx_iad.benchmark build)"
        )
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            raise InputError(path, f"line {n}", "malformed JSON", "rebuild the benchmark") from None
    return rows


def summarize(rows: list[dict]) -> dict:
    splits: dict[str, dict] = {}
    cats: dict[str, dict] = defaultdict(
        lambda: {"objects": 0, "anomalous_objects": 0, "parts": 0, "anomalous_parts": 0}
    )
    types: dict[str, Counter] = defaultdict(Counter)
    for r in rows:
        s = splits.setdefault(
            r["split"],
            {"objects": 0, "anomalous_objects": 0, "parts": 0, "anomalous_parts": 0, "partnet_objects": 0},
        )
        an = [p for p in r["parts"] if p["anomaly"] is not None]
        for d in (s, cats[f"{r['split']}/{r['category']}"]):
            d["objects"] += 1
            d["anomalous_objects"] += bool(an)
            d["parts"] += len(r["parts"])
            d["anomalous_parts"] += len(an)
        s["partnet_objects"] += r["source"] == "partnet"
        for p in an:
            types[r["split"]][p["anomaly"]["type"]] += 1
    for s in splits.values():
        s["anomalous_fraction"] = round(s["anomalous_parts"] / s["parts"], 4) if s["parts"] else 0.0
    ordered = {k: splits[k] for k in SPLITS if k in splits}
    return {
        "splits": ordered,
        "categories": dict(sorted(cats.items())),
        "anomaly_types": {k: dict(sorted(types[k].items())) for k in SPLITS if k in types},
    }


def print_stats(rows: list[dict]) -> None:
    s = summarize(rows)
    print(
        f"{'split':12s} {'objects':>8s} {'anom.obj':>8s} {'parts':>6s} {'anom.parts':>10s} {'share':>6s} "
        f"{'real':>5s}"
    )
    for k, v in s["splits"].items():
        print(
            f"{k:12s} {v['objects']:8d} {v['anomalous_objects']:8d} {v['parts']:6d} {v['anomalous_parts']:10d} "
            f"{v['anomalous_fraction']:6.2f} {v['partnet_objects']:5d}"
        )
    print(f"\n{'split/category':34s} {'objects':>8s} {'anom.obj':>8s} {'parts':>6s} {'anom.parts':>10s}")
    for k, v in s["categories"].items():
        print(
            f"{k:34s} {v['objects']:8d} {v['anomalous_objects']:8d} {v['parts']:6d} {v['anomalous_parts']:10d}"
        )
    names = list(A.TYPES)
    print(f"\n{'anomaly type':14s} " + " ".join(f"{k:>12s}" for k in s["anomaly_types"]))
    for n in names:
        print(f"{n:14s} " + " ".join(f"{s['anomaly_types'][k].get(n, 0):12d}" for k in s["anomaly_types"]))


# ---------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m mjx_iad.benchmark",
        description="Build the interactive-AD benchmark (splits, anomalous twins, "
        "manifest.jsonl) or print its statistics.",
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build", help="write objects, anomalous twins and DIR/manifest.jsonl")
    b.add_argument("-o", "--out", required=True, help="output folder (must be new or empty, or pass --force)")
    b.add_argument("--seed", type=int, default=0, help="build seed: the same seed gives byte-identical files")
    b.add_argument(
        "--scale",
        choices=tuple(SCALES),
        default="small",
        help="small: 1 train object per training category, 2 per category per test split; "
        "paper: 402 train, 20 per category per test split",
    )
    b.add_argument(
        "--from-urdf",
        nargs="+",
        metavar="DIR",
        default=None,
        help="real PartNet-Mobility object folders (or a folder of them): one normal object plus "
        "anomalous twins each, split by category",
    )
    b.add_argument("--twins", type=int, default=3, help="anomalous twins per real object (default 3)")
    b.add_argument("--convert", action="store_true", help="also convert every object to MJCF (DIR/mjcf/...)")
    b.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: all cores)")
    b.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    b.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    st = sub.add_parser("stats", help="print counts per split, category and anomaly type")
    st.add_argument("dir", help="a built benchmark folder")
    st.add_argument("--json", action="store_true", help="print the counts as JSON")
    args = parser.parse_args(argv)
    try:
        if args.cmd == "build":
            t0 = time.perf_counter()
            log = (lambda *a: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr))
            try:
                rows = build(
                    args.out,
                    args.seed,
                    args.scale,
                    args.from_urdf,
                    args.convert,
                    args.workers,
                    args.twins,
                    args.force,
                    log=log,
                )
            except ConvertFailed as e:
                print(f"benchmark: error: {e}", file=sys.stderr)
                return 1
            s = summarize(rows)["splits"]
            print(
                f"wrote {Path(args.out) / 'manifest.jsonl'}: "
                + ", ".join(
                    f"{k} {v['objects']} objects ({v['anomalous_parts']}/{v['parts']} parts anomalous)"
                    for k, v in s.items()
                )
                + f" in {time.perf_counter() - t0:.1f} s"
            )
        else:
            rows = read_manifest(args.dir)
            if args.json:
                print(json.dumps(summarize(rows), indent=1, sort_keys=True))
            else:
                print_stats(rows)
    except InputError as e:
        print(f"benchmark: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
