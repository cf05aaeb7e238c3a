"""Where does an evaluation run of ``ours`` lose AUROC? Coverage, action outcomes and travel, per run.

Reads the ``objects/*.json`` that ``evaluate.py --method ours`` writes (any finished subset of a run;
also runs of the twin methods, ``oracle-anticipation``, ``oracle-actions`` and ``random``, whose
predicted parts are the ground-truth parts) and prints, per run folder given:

- **AUROC** per split (the mean over categories and pooled over parts, as ``summary.json``), and the
  pooled AUROC over the *examined* ground-truth parts only: what the anticipation's ranking is worth
  where it looked; and the **coverage ceiling**, the mean AUROC of a perfect scorer that sees only the
  examined parts (anomalous +1, normal -1, never examined 0): the most this run's coverage allows;
- **coverage**: ground-truth movable parts examined (a predicted part was mapped to them), and those
  some action held (the cup welded to them) without any predicted part being mapped there;
- **actions**: shares that found no surface near the planned point (void), held a static body, or held
  a movable part, and the share of those that moved it (ASR's success); the same shares by the
  action's place in its predicted part (its first action, drawn among all unexamined points; the 2nd
  and 3rd; the 4th on, planned on an anticipated state that has drifted furthest);
- **travel**: the median distance the part's centroid is anticipated to move, and observed to move,
  from the start of its examination to its end (normal and anomalous parts apart), and the median
  number of actions per predicted part;
- **steps** of the predicted parts mapped to *normal* parts, action by action (the centroid's step
  under the anticipated and the observed motion): where the part moved (observed step > 2 cm), the
  angle between the two steps, their lengths and the one-step error |anticipated - observed| /
  |observed| (median; near 1 the trajectory score cannot tell a normal part that moves from a jammed
  one that stays put, near 0 it can); where it did not (observed step < 1 cm), the share
  of steps anticipated to move more than 2 cm (motion anticipated past a stop), and what those
  actions held (a static body, nothing near the point, another part, the part with the cup detaching,
  the part at an end state, the part);
- **unexamined** ground-truth parts, by cause: hidden in S_0, swallowed by a mask mapped elsewhere (the
  part memory then marks them examined), or unreached (runs from the seventeenth session on, which
  record each mask's points per link);
- **action signals**: how well each of the prior's per-action numbers that the plan filters or
  samples on (its confidence, Omega, and the success head's probability where the prior has one)
  separates the chosen actions that held a movable part from the rest, and those that moved their
  point more than 1 cm (the engine's success) from the rest: AUROC (``scoring.auroc``) over all actions
  and over the predicted parts' first actions. Near 50 the plan cannot use the number to choose
  where to pull;
- the same AUROC with the predicted parts mapped by the body their actions held (``evaluate.py
  --part-map held``), recomputed from the recorded actions without rerunning;
- an **anticipation-free reference** on the same actions and observations: each examined part
  scored by how little it was observed to move, exp(-travel / 5 cm) with travel the largest
  observed displacement of its centroid from the start of its examination (0 for an unexamined
  part, as in the run). Where the run's AUROC is not above this one, the anticipation adds nothing
  to "the parts that moved least are anomalous";
- an **observation-free reference**: each examined part scored by its anticipated travel alone (the
  largest anticipated displacement of its centroid from the start of its examination), which uses
  nothing the camera saw. Where the run's AUROC follows this one, its scores are made by how far
  the prior anticipated each part to move, not by how the part moved.

Run on CPU: ``python bench/loop_report.py runs/eval_a runs/eval_b [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "runs",
        nargs="+",
        help="evaluate.py output folders (objects/*.json of method ours or a twin method: "
        "oracle-anticipation, oracle-actions, random)",
    )
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    return ap


MOVED_STEP, STILL_STEP = 0.02, 0.01  # metres: a centroid step that moved, one that stayed still


def load_results(run: Path) -> list[dict]:
    """The finished objects of a run (error rows left out)."""
    out = []
    for path in sorted((run / "objects").glob("*.json")):
        res = json.loads(path.read_text())
        if "error" not in res:
            out.append(res)
    return out


def load_run(run: Path) -> list[dict]:
    """The finished objects of an evaluate.py run of ``ours`` or of a twin method (ValueError otherwise,
    naming the folder)."""
    from mjx_iad.evaluation import TWIN_METHODS  # their predicted parts are the ground-truth parts

    results = load_results(run)
    if not results:
        raise ValueError(f"{run}: no objects/*.json of a finished object")
    if any(res.get("method") not in ("ours", *TWIN_METHODS) for res in results):
        raise ValueError(f"{run}: not a run of --method ours or of a twin method ({', '.join(TWIN_METHODS)})")
    return results


def centroid_steps(part: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """start (3,), anticipated and observed centroid steps (T, 3) of a recorded predicted part (camera
    frame, metres: the displacement over each action along its ``trajectory``)."""
    t = part["trajectory"]
    start = np.asarray(t["start"], np.float64)
    anticipated = np.diff(np.vstack([start, np.asarray(t["anticipated"], np.float64)]), axis=0)
    observed = np.diff(np.vstack([start, np.asarray(t["observed"], np.float64)]), axis=0)
    return start, anticipated, observed


def actions_by_part(res: dict) -> list[list[dict]]:
    """The executed actions of each predicted part, in plan order (they are recorded part after part)."""
    out, i = [], 0
    for part in res["predicted_parts"]:
        out.append(res["actions"][i : i + part["steps"]])
        i += part["steps"]
    return out


REFERENCE_TRAVEL = 0.05  # metres: the scale of the anticipation-free reference exp(-travel / scale)


def centroid_travel(part: dict, kind: str = "observed") -> float:
    """Largest observed (or, with ``kind="anticipated"``, anticipated) displacement (m) of a predicted
    part's centroid from its examination's start."""
    t = part["trajectory"]
    return float(np.linalg.norm(np.asarray(t[kind]) - np.asarray(t["start"]), axis=-1).max())


def part_rows(results: list[dict], part_map: str = "recorded") -> list[dict]:
    """One row per ground-truth part: split, category, label, score, reference, anticipated, examined,
    touched.

    ``reference``: the anticipation-free score exp(-travel / REFERENCE_TRAVEL) of the predicted parts
    mapped to it (their largest observed centroid travel), 0 where none is. ``anticipated``: the
    observation-free score, their largest anticipated centroid travel (m), 0 where none is.

    ``part_map``: "recorded" keeps the run's mapping; "held" maps each predicted part to the movable
    link most of its actions held (``evaluation.held_link``), the recorded link where none held one.
    """
    from mjx_iad.evaluation import held_link

    rows = []
    for res in results:
        links = [p["link"] for p in res["predicted_parts"]]
        if part_map == "held":
            links = [
                held_link([a["link"] for a in acts]) or link
                for acts, link in zip(actions_by_part(res), links, strict=True)
            ]
        touched = {a["link"] for a in res["actions"] if a["link"] is not None}
        for gt in res["parts"]:
            mine = [p for p, link in zip(res["predicted_parts"], links, strict=True) if link == gt["part"]]
            rows.append(
                {
                    "split": res["split"],
                    "category": res["category"],
                    "label": int(gt["label"]),
                    "score": max(p["score"] for p in mine) if mine else 0.0,
                    "reference": (
                        float(np.exp(-max(centroid_travel(p) for p in mine) / REFERENCE_TRAVEL))
                        if mine
                        else 0.0
                    ),
                    "anticipated": max(centroid_travel(p, "anticipated") for p in mine) if mine else 0.0,
                    "examined": bool(mine),
                    "touched": gt["part"] in touched,
                }
            )
    return rows


def auroc_table(rows: list[dict], key: str = "score") -> dict:
    """Per split: mean-over-categories and pooled AUROC (percent) of ``rows[key]``, and pooled over
    examined parts."""
    from mjx_iad import scoring

    out = {}
    for split in sorted({r["split"] for r in rows}):
        s = [r for r in rows if r["split"] == split]
        y = np.array([r["label"] for r in s])
        score = np.array([r[key] for r in s])
        examined = np.array([r["examined"] for r in s])
        per_category = scoring.grouped_auroc(y, score, [r["category"] for r in s])
        ceiling = scoring.grouped_auroc(y, scoring.coverage_ceiling(y, examined), [r["category"] for r in s])
        out[split] = {
            "mean": 100 * scoring.mean_auroc(per_category),
            "coverage_ceiling": 100 * scoring.mean_auroc(ceiling),
            "pooled": 100 * scoring.auroc(y, score),
            "examined_pooled": 100 * scoring.auroc(y[examined], score[examined]),
            "parts": len(s),
            "examined": int(examined.sum()),
            "anomalous_examined": int((examined & (y == 1)).sum()),
            "anomalous": int((y == 1).sum()),
        }
    return out


def step_agreement(results: list[dict], moved: float = MOVED_STEP, still: float = STILL_STEP) -> dict:
    """Anticipated vs observed centroid steps of the predicted parts mapped to normal parts.

    A step is the centroid's displacement (camera frame, metres) over one action along the recorded
    ``trajectory``. Over steps whose observed length exceeds ``moved``: the angle (degrees) between
    the anticipated and the observed step (steps anticipated shorter than 5 mm have no direction and
    are left out), and both lengths; over steps observed shorter than ``still``: the share anticipated
    longer than ``moved``, and what the actions of those held (``why``: shares of static / void /
    other part / detached / end state / part).
    """
    angles, anticipated, observed, errors, past_stop, why = [], [], [], [], [], Counter()
    for res in results:
        labels = {gt["part"]: int(gt["label"]) for gt in res["parts"]}
        for part, acts in zip(res["predicted_parts"], actions_by_part(res), strict=True):
            if part["link"] is None or labels[part["link"]] != 0:
                continue
            _, da, do = centroid_steps(part)  # (T, 3) each
            la, lo = np.linalg.norm(da, axis=1), np.linalg.norm(do, axis=1)
            for a, o, na, no, act in zip(da, do, la, lo, acts, strict=True):
                if no > moved:
                    anticipated.append(na)
                    observed.append(no)
                    errors.append(np.linalg.norm(a - o) / no)
                    if na > 0.005:
                        angles.append(np.degrees(np.arccos(np.clip(a @ o / (na * no), -1.0, 1.0))))
                elif no < still:
                    past_stop.append(na > moved)
                    if na > moved:
                        why[_held(act, part["link"])] += 1
    nan = float("nan")
    return {
        "moving_steps": len(observed),
        "angle_median": float(np.median(angles)) if angles else nan,
        "within_45": float(np.mean(np.asarray(angles) < 45.0)) if angles else nan,
        "anticipated_median": float(np.median(anticipated)) if anticipated else nan,
        "observed_median": float(np.median(observed)) if observed else nan,
        "error_ratio_median": float(np.median(errors)) if errors else nan,
        "still_steps": len(past_stop),
        "anticipated_past_stop": float(np.mean(past_stop)) if past_stop else nan,
        "past_stop_held": {k: why[k] / max(sum(why.values()), 1) for k in HELD},
    }


SWALLOWED = 0.5  # share of a part's S_0 points inside one predicted part's mask that hides it


def unexamined(results: list[dict], swallowed: float = SWALLOWED) -> dict | None:
    """Why the ground-truth movable parts that no predicted part was mapped to were missed.

    Each such part is "hidden" (none of its points is in the S_0 cloud: shut inside or behind the
    object), "swallowed" (one predicted part's mask, mapped to another link or voted static, holds at
    least ``swallowed`` of its S_0 points, so the part memory marked it examined with that part), or
    "unreached" (in view, in no such mask: the plan stopped or spent its parts elsewhere). Counts for
    all parts and for the anomalous ones, and how many of the swallowed ones a mask voted static holds
    (``by_static``); None for runs recorded before ``cloud_links`` and ``mask_links`` (seventeenth
    session).
    """
    counts = {kind: [0, 0] for kind in ("hidden", "swallowed", "unreached")}
    by_static = 0
    recorded = False
    for res in results:
        if "cloud_links" not in res or any("mask_links" not in p for p in res["predicted_parts"]):
            continue
        recorded = True
        mapped = {p["link"] for p in res["predicted_parts"]}
        for gt in res["parts"]:
            link = gt["part"]
            if link in mapped:
                continue
            shown = res["cloud_links"].get(link, 0)
            holder = max(res["predicted_parts"], key=lambda p: p["mask_links"].get(link, 0), default=None)
            inside = holder["mask_links"].get(link, 0) if holder else 0
            kind = "hidden" if shown == 0 else "swallowed" if inside >= swallowed * shown else "unreached"
            counts[kind][0] += 1
            counts[kind][1] += int(gt["label"])
            by_static += kind == "swallowed" and holder["link"] is None
    if not recorded:
        return None
    out = {kind: {"parts": n, "anomalous": a} for kind, (n, a) in counts.items()}
    out["swallowed"]["by_static"] = by_static
    return out


HELD = ("static", "void", "other", "detached", "end_state", "part")


def _held(action: dict, link: str) -> str:
    """What an action of a predicted part mapped to ``link`` held, one of HELD (first that applies)."""
    found = surface(action)
    if found != "part":
        return found
    if action["link"] != link:
        return "other"
    if action["detached"]:
        return "detached"
    return "end_state" if action["end_state"] else "part"


ACTION_PLACES = (("first", 0, 1), ("2-3", 1, 3), ("4+", 3, None))  # (name, start, stop) in a part


def surface(action: dict) -> str:
    """What an executed action's cup found: "void" (no surface near the planned point), "static" (a
    static body) or "part" (a movable part)."""
    if action["void"]:
        return "void"
    return "static" if action["link"] is None else "part"


def outcome_by_place(results: list[dict]) -> dict:
    """{place: {"actions": n, "void": share, "static": share, "part": share}} for the places of
    ``ACTION_PLACES`` (an action's index among its predicted part's actions)."""
    parts = [acts for res in results for acts in actions_by_part(res)]
    out = {}
    for name, start, stop in ACTION_PLACES:
        found = Counter(surface(a) for acts in parts for a in acts[start:stop])
        n = sum(found.values())
        void, static = found["void"] / max(n, 1), found["static"] / max(n, 1)
        out[name] = {"actions": n, "void": void, "static": static, "part": 1 - void - static}
    return out


ACTION_SIGNALS = ("confidence", "movability", "success_probability")  # keys of the action records


def action_signals(results: list[dict]) -> dict:
    """{signal: {"held": AUROC, "held_first": .., "moved": .., "moved_first": .., "actions": n}} in
    percent, for each of ``ACTION_SIGNALS`` that the run's planned actions record: how well it
    ranks the actions that held a movable part ("held") and those that moved their point (the
    engine's success, "moved") above the rest; "_first" over the predicted parts' first actions. NaN
    where one class is missing."""
    from mjx_iad import scoring

    parts = [acts for res in results for acts in actions_by_part(res)]
    every = [a for acts in parts for a in acts]
    first = [acts[0] for acts in parts if acts]

    def auroc(actions, key, label):  # NaN (scoring.auroc's warning) where one class is missing
        return 100.0 * scoring.auroc([label(a) for a in actions], [a[key] for a in actions])

    out = {}
    for key in ACTION_SIGNALS:
        planned = [a for a in every if a.get(key) is not None]  # probes and old records carry none
        if len({a[key] for a in planned}) < 2:  # none, or constant (a prior without a success head: 1)
            continue
        firsts = [a for a in first if a.get(key) is not None]
        row = {"actions": len(planned)}
        for name, label in (
            ("held", lambda a: surface(a) == "part"),
            ("moved", lambda a: bool(a["success"])),
        ):
            row[name] = auroc(planned, key, label)
            row[f"{name}_first"] = auroc(firsts, key, label)
        out[key] = row
    return out


def report(results: list[dict]) -> dict:
    """Coverage, action outcomes, travel and AUROC (both mappings) of one run's results."""
    actions = [a for res in results for a in res["actions"]]
    held = [a for a in actions if a["link"] is not None]
    rows = part_rows(results)
    travel = {0: ([], []), 1: ([], [])}
    steps = []
    for res in results:
        labels = {gt["part"]: int(gt["label"]) for gt in res["parts"]}
        for part in res["predicted_parts"]:
            steps.append(part["steps"])
            if part["link"] is None:
                continue
            t = part["trajectory"]
            start = np.asarray(t["start"])
            travel[labels[part["link"]]][0].append(
                float(np.linalg.norm(np.asarray(t["anticipated"][-1]) - start))
            )
            travel[labels[part["link"]]][1].append(
                float(np.linalg.norm(np.asarray(t["observed"][-1]) - start))
            )
    n = max(len(actions), 1)
    # Whether the frames measured each action observed from them (records before the fourteenth
    # session, and --observed true, do not say).
    measured = [a["measured"] for a in actions if a.get("measured") is not None]

    def median(x):
        return float(np.median(x)) if x else float("nan")

    return {
        "objects": len(results),
        "auroc": auroc_table(rows),
        "auroc_held_map": auroc_table(part_rows(results, "held")),
        "auroc_reference": auroc_table(rows, "reference"),
        "auroc_anticipated": auroc_table(rows, "anticipated"),
        "parts": len(rows),
        "examined": sum(r["examined"] for r in rows),
        "touched_not_examined": sum(r["touched"] and not r["examined"] for r in rows),
        "actions": len(actions),
        "void": sum(surface(a) == "void" for a in actions) / n,
        "static": sum(surface(a) == "static" for a in actions) / n,
        "held": len(held) / n,
        "held_moved": sum(a["success"] for a in held) / max(len(held), 1),
        "unmeasured": measured.count(False) / len(measured) if measured else None,
        "by_place": outcome_by_place(results),
        "action_signals": action_signals(results),
        "predicted_parts": len(steps),
        "predicted_parts_static": sum(p["link"] is None for res in results for p in res["predicted_parts"]),
        "steps_per_part": median(steps),
        "stop_reasons": dict(Counter(res.get("stop_reason", "") for res in results)),
        "probes": sum(res.get("probes", 0) for res in results),
        "travel_normal": {"anticipated": median(travel[0][0]), "observed": median(travel[0][1])},
        "travel_anomalous": {"anticipated": median(travel[1][0]), "observed": median(travel[1][1])},
        "steps_normal": step_agreement(results),
        "unexamined": unexamined(results),
    }


def _print(run: str, r: dict) -> None:
    print(f"{run}: {r['objects']} objects, {r['parts']} ground-truth parts")
    tables = (
        ("AUROC", r["auroc"]),
        ("AUROC, held-body map", r["auroc_held_map"]),
        ("AUROC, anticipation-free reference (least observed travel)", r["auroc_reference"]),
        ("AUROC, observation-free reference (anticipated travel only)", r["auroc_anticipated"]),
    )
    for name, table in tables:
        for split, a in table.items():
            print(
                f"  {name} {split}: mean {a['mean']:.1f}, pooled {a['pooled']:.1f}, examined only "
                f"{a['examined_pooled']:.1f} ({a['examined']}/{a['parts']} examined, anomalous "
                f"{a['anomalous_examined']}/{a['anomalous']}; a perfect score of the examined parts: mean "
                f"{a['coverage_ceiling']:.1f})"
            )
    print(
        f"  coverage: {r['examined']}/{r['parts']} examined, {r['touched_not_examined']} held by an action "
        f"but not examined; {r['predicted_parts']} predicted parts, {r['predicted_parts_static']} voted static, "
        f"{r['steps_per_part']:.0f} actions each (median), {r['probes']} of them probes; stops "
        f"{r['stop_reasons']}"
    )
    if r["unexamined"] is not None:
        print(
            "  parts no predicted part was mapped to (all / anomalous): "
            + "; ".join(f"{kind} {v['parts']} / {v['anomalous']}" for kind, v in r["unexamined"].items())
            + f" (swallowed: >= {SWALLOWED:.0%} of its S_0 points in one mask mapped elsewhere; "
            f"{r['unexamined']['swallowed']['by_static']} of them by masks voted static)"
        )
    print(
        f"  actions: {r['actions']}; void {100 * r['void']:.0f}%, static body {100 * r['static']:.0f}%, "
        f"movable part {100 * r['held']:.0f}% (of which moved {100 * r['held_moved']:.0f}%)"
        + (
            ""
            if r["unmeasured"] is None
            else f"; of those observed from frames, {100 * r['unmeasured']:.1f}% not measurable (too small a region)"
        )
    )
    print(
        "  actions by place in their predicted part (void / static body / movable part): "
        + "; ".join(
            f"{name} ({v['actions']}) {100 * v['void']:.0f} / {100 * v['static']:.0f} / {100 * v['part']:.0f}%"
            for name, v in r["by_place"].items()
        )
    )
    if r["action_signals"]:
        print(
            "  action signals, AUROC (all / first actions) for holding a movable part; for moving p: "
            + "; ".join(
                f"{key} {v['held']:.1f} / {v['held_first']:.1f}; {v['moved']:.1f} / {v['moved_first']:.1f}"
                for key, v in r["action_signals"].items()
            )
        )
    tn, ta = r["travel_normal"], r["travel_anomalous"]
    print(
        f"  centroid travel (median, m): normal anticipated {tn['anticipated']:.3f} / observed "
        f"{tn['observed']:.3f}; anomalous {ta['anticipated']:.3f} / {ta['observed']:.3f}"
    )
    st = r["steps_normal"]
    print(
        f"  steps of normal parts: {st['moving_steps']} moved > 2 cm, anticipated direction within "
        f"{st['angle_median']:.0f} deg (median; {100 * st['within_45']:.0f}% within 45 deg), step "
        f"{st['anticipated_median']:.3f} m anticipated / {st['observed_median']:.3f} m observed, one-step "
        f"error {st['error_ratio_median']:.2f} of the step; "
        f"{st['still_steps']} still (< 1 cm), {100 * st['anticipated_past_stop']:.0f}% of them "
        "anticipated to move > 2 cm; their actions held: "
        + ", ".join(f"{k} {100 * v:.0f}%" for k, v in st["past_stop_held"].items())
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    out = {}
    for run in args.runs:
        try:
            results = load_run(Path(run))
        except ValueError as e:
            print(f"loop_report: error: {e}", file=sys.stderr)
            return 2
        with warnings.catch_warnings():  # categories with one class only: NaN, left out of the means
            warnings.simplefilter("ignore", UserWarning)
            out[run] = report(results)
        _print(run, out[run])
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
