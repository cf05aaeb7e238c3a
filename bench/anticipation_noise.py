"""How good must the anticipation be? Degrade a twin run's exact anticipation and measure the AUROC.

Reads the ``objects/*.json`` of an ``evaluate.py --method oracle-anticipation`` run (best with
``--observed true``, so that only the anticipation varies): per ground-truth part, the centroid
trajectory its normal twin anticipates and the one observed on the test object (camera frame,
metres). Each anticipated centroid step d_t (the twin's, exact) is replaced by

    d'_t = gain * d_t + rel * |d_t| * e_t + abs * f_t,

e_t and f_t independent seeded normal 3-vectors of unit mean squared length: ``gain`` shrinks (< 1) or
stretches the anticipated steps, ``rel`` adds an error proportional to the step, ``abs`` one of fixed
size on every step, also where the part stays still (a prior that anticipates motion past a stop).
Each part is then scored by the symmetric Hausdorff distance between its degraded anticipated and its
observed centroid trajectories (start included; the loop's score uses up to 512 of the part's points,
the record keeps centroids only, so the undegraded row is printed beside the run's own AUROC).

On a run of another method (``oracle-actions``, ``ours``) the same degradation applies to the
motion prior's recorded anticipation instead: ``--gains`` alone (``--rel 0 --abs 0``) then rescales it,
to see whether a calibrated step length would change that run's AUROC.

Per setting it prints what ``bench/loop_report.py`` measures on runs of ``ours``: the median one-step
error of the normal parts' moving steps (|d' - o| / |o| where the observed step |o| > 2 cm), the share
of their still steps (|o| < 1 cm) anticipated to move more than 2 cm, and the AUROC per split (mean
over categories, as ``summary.json``), beside the anticipation-free reference of the same run (each
part scored by how little it moved, ``loop_report.REFERENCE_TRAVEL``). So a prior's one-step error on
the loop's steps can be read against the AUROC it would allow with these actions.

Rows that add errors are averaged over ``--repeats`` seeds, and the AUROC's standard deviation over
them is printed (one seed's noisy rows on the 420-object ``paper`` benchmark move by up to ~4 points).

Run on CPU (seconds a repeat): ``python bench/anticipation_noise.py RUN [--gains 1 0.7 0.4]
[--rel 0 0.5 1] [--abs 0 0.02 0.05] [--seed 0] [--repeats 5] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import loop_report  # noqa: E402  (bench/ is not a package)
from loop_report import MOVED_STEP, STILL_STEP, centroid_steps  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "run",
        help="evaluate.py output folder of --method oracle-anticipation (or oracle-actions, random, ours: "
        "their recorded anticipation is degraded instead)",
    )
    ap.add_argument("--gains", type=float, nargs="+", default=[1.0, 0.7, 0.4], help="step gains to try")
    ap.add_argument(
        "--rel", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0], help="relative step errors"
    )
    ap.add_argument(
        "--abs", type=float, nargs="+", default=[0.0, 0.02, 0.05], help="absolute step errors (metres)"
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the error vectors (the first repeat's)")
    ap.add_argument("--repeats", type=int, default=5, help="seeds averaged for each row that adds errors")
    ap.add_argument("--json", default=None, help="also write the table to this JSON file")
    return ap


def degrade(
    steps: np.ndarray, gain: float, rel: float, abs_err: float, rng: np.random.Generator
) -> np.ndarray:
    """(T, 3) steps -> gain * d + rel * |d| * e + abs_err * f, e and f normal with E|e|^2 = 1."""
    e = rng.normal(size=steps.shape) / np.sqrt(3.0)
    f = rng.normal(size=steps.shape) / np.sqrt(3.0)
    return gain * steps + rel * np.linalg.norm(steps, axis=-1, keepdims=True) * e + abs_err * f


def centroid_score(start: np.ndarray, ant: np.ndarray, obs: np.ndarray) -> float:
    """Hausdorff distance between the two centroid trajectories (start included) built from steps."""
    from mjx_iad import scoring

    a = start + np.vstack([np.zeros(3), np.cumsum(ant, axis=0)])
    o = start + np.vstack([np.zeros(3), np.cumsum(obs, axis=0)])
    return scoring.hausdorff(a, o)


def sweep(results: list[dict], gains, rels, abss, seed: int = 0, repeats: int = 1) -> list[dict]:
    """One row per (gain, rel, abs): one-step error, still steps anticipated to move and AUROC per split,
    means over ``repeats`` seeds (one where the row adds no error), and the AUROC's standard deviation."""
    base = loop_report.part_rows(results)  # one row per ground-truth part, in results order
    out = []
    for gain, rel, abs_err in itertools.product(gains, rels, abss):
        n = repeats if (rel > 0 or abs_err > 0) else 1
        runs = [degraded_auroc(results, base, gain, rel, abs_err, seed + k) for k in range(n)]
        row = {"gain": gain, "rel": rel, "abs": abs_err, "repeats": n}
        for key in ("one_step_error", "still_anticipated_moving"):
            row[key] = float(np.mean([r[key] for r in runs]))
        for key in ("auroc", "auroc_pooled"):
            row[key] = {split: float(np.mean([r[key][split] for r in runs])) for split in runs[0][key]}
        row["auroc_std"] = {
            split: float(np.std([r["auroc"][split] for r in runs])) for split in runs[0]["auroc"]
        }
        out.append(row)
    return out


def degraded_auroc(
    results: list[dict], base: list[dict], gain: float, rel: float, abs_err: float, seed: int
) -> dict:
    """One seed of one setting: one-step error, still steps anticipated to move, AUROC per split.

    ``base``: ``loop_report.part_rows(results)``, whose scores are replaced by the degraded ones."""
    rng = np.random.default_rng(seed)
    rows, errors, still, still_moving = [], [], 0, 0
    i = 0
    for res in results:
        labels = {gt["part"]: int(gt["label"]) for gt in res["parts"]}
        scores: dict[str, float] = {}
        for part in res["predicted_parts"]:
            if part["link"] is None:
                continue
            start, ant, obs = centroid_steps(part)
            ant = degrade(ant, gain, rel, abs_err, rng)
            scores[part["link"]] = max(scores.get(part["link"], 0.0), centroid_score(start, ant, obs))
            if labels[part["link"]] == 0:
                o = np.linalg.norm(obs, axis=-1)
                moving = o > MOVED_STEP
                errors += list(np.linalg.norm(ant - obs, axis=-1)[moving] / o[moving])
                still += int((o < STILL_STEP).sum())
                still_moving += int(((o < STILL_STEP) & (np.linalg.norm(ant, axis=-1) > MOVED_STEP)).sum())
        for gt in res["parts"]:
            rows.append({**base[i], "score": scores.get(gt["part"], 0.0)})
            i += 1
    table = loop_report.auroc_table(rows)
    return {
        "one_step_error": float(np.median(errors)) if errors else float("nan"),
        "still_anticipated_moving": still_moving / max(still, 1),
        "auroc": {split: a["mean"] for split, a in table.items()},
        "auroc_pooled": {split: a["pooled"] for split, a in table.items()},
    }


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        results = loop_report.load_run(Path(args.run))
    except ValueError as e:
        print(f"anticipation_noise: error: {e}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():  # categories with one class only: NaN, left out of the means
        warnings.simplefilter("ignore", UserWarning)
        rows = loop_report.part_rows(results)
        recorded = loop_report.auroc_table(rows)
        reference = loop_report.auroc_table(rows, "reference")
        table = sweep(results, args.gains, args.rel, args.abs, args.seed, args.repeats)
    splits = sorted(recorded)
    print(f"{args.run}: {len(results)} objects; AUROC mean over categories ({' / '.join(splits)})")
    print("  run's own score (part points): " + " / ".join(f"{recorded[s]['mean']:.1f}" for s in splits))
    print("  anticipation-free reference:   " + " / ".join(f"{reference[s]['mean']:.1f}" for s in splits))
    print(
        f"  gain   rel   abs(m)  one-step error  still steps anticipated > 2 cm  AUROC (sd over {args.repeats} seeds)"
    )
    for r in table:
        print(
            f"  {r['gain']:4.2f}  {r['rel']:4.2f}  {r['abs']:5.3f}   {r['one_step_error']:14.2f}  "
            f"{100 * r['still_anticipated_moving']:30.0f}%  "
            + " / ".join(f"{r['auroc'][s]:.1f} ({r['auroc_std'][s]:.1f})" for s in splits)
        )
    if args.json:
        payload = {
            "run": args.run,
            "recorded": {s: recorded[s]["mean"] for s in splits},
            "reference": {s: reference[s]["mean"] for s in splits},
            "rows": table,
        }
        Path(args.json).write_text(json.dumps(payload, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
