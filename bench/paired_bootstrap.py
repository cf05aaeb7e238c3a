"""How far does the AUROC of one evaluation run differ from another's, beyond chance?

Two runs of ``evaluate.py`` on the same benchmark objects (e.g. the defaults and one flag changed)
are compared by a **paired bootstrap over objects**: each resample draws the objects with
replacement (the same draw for both runs, so the objects' own difficulty cancels), recomputes each
run's AUROC per split exactly as ``summary.json`` does (per category, then the mean over categories,
:func:`mjx_iad.scoring.grouped_auroc`), and records the difference B - A. The report gives the
difference on the full set and its 2.5-97.5 percentile interval. Objects are resampled, not parts,
because an object's parts share one plan, one camera and one anomaly draw.

Only the objects that both runs scored (``scores.csv``) count; a split absent from both is skipped.

Run on CPU: ``python bench/paired_bootstrap.py runs/defaults runs/variant [--resamples 1000] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mjx_iad import scoring  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("baseline", help="run folder A (holds scores.csv), e.g. the defaults")
    ap.add_argument("variant", help="run folder B, the change; the report gives B - A")
    ap.add_argument("--resamples", type=int, default=1000, help="bootstrap resamples of the objects (1000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the resampling (0)")
    return ap


def load_scores(run: Path) -> dict[str, list[dict]]:
    """{object_id: [scores.csv rows of its ground-truth parts]} of one run; a ValueError naming the
    file where it is missing."""
    path = Path(run) / "scores.csv"
    if not path.is_file():
        raise ValueError(f"{path}: no scores.csv (a finished evaluate.py run writes one)")
    out: dict[str, list[dict]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            out.setdefault(row["object_id"], []).append(row)
    return out


def split_auroc(rows: list[dict]) -> float:
    """Category-mean AUROC (percent) of scores.csv rows, as summary.json's ``auroc[split]``."""
    labels = [int(r["label"]) for r in rows]
    scores = [float(r["score"]) for r in rows]
    with warnings.catch_warnings():  # a category with one class in a resample: NaN, left out of the mean
        warnings.simplefilter("ignore", UserWarning)
        per_category = scoring.grouped_auroc(labels, scores, [r["category"] for r in rows])
    return 100.0 * scoring.mean_auroc(per_category)


def compare(a: dict, b: dict, resamples: int = 1000, seed: int = 0) -> dict:
    """{split: {"objects", "a", "b", "difference", "low", "high"}} for the splits of the objects both
    runs ``a`` and ``b`` (:func:`load_scores`) scored: AUROC in percent, the interval the 2.5 and
    97.5 percentiles of the paired bootstrap's B - A."""
    rng = np.random.default_rng(seed)
    shared = sorted(set(a) & set(b))
    out = {}
    for split in sorted({rows[0]["split"] for rows in a.values()}):
        ids = [o for o in shared if a[o][0]["split"] == split]
        if not ids:
            continue
        full_a = split_auroc([r for o in ids for r in a[o]])
        full_b = split_auroc([r for o in ids for r in b[o]])
        diffs = []
        for _ in range(resamples):
            draw = rng.integers(0, len(ids), len(ids))
            ra = [r for i in draw for r in a[ids[i]]]
            rb = [r for i in draw for r in b[ids[i]]]
            diffs.append(split_auroc(rb) - split_auroc(ra))
        diffs = np.asarray(diffs)
        diffs = diffs[np.isfinite(diffs)]
        out[split] = {
            "objects": len(ids),
            "a": full_a,
            "b": full_b,
            "difference": full_b - full_a,
            "low": float(np.percentile(diffs, 2.5)),
            "high": float(np.percentile(diffs, 97.5)),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        a, b = load_scores(Path(args.baseline)), load_scores(Path(args.variant))
    except ValueError as e:
        print(f"paired_bootstrap: error: {e}", file=sys.stderr)
        return 2
    result = compare(a, b, args.resamples, args.seed)
    if not result:
        print("paired_bootstrap: error: the two runs scored no object in common", file=sys.stderr)
        return 2
    for split, r in result.items():
        print(
            f"{split} ({r['objects']} objects): A {r['a']:.1f}, B {r['b']:.1f}, B - A {r['difference']:+.1f} "
            f"[{r['low']:+.1f}, {r['high']:+.1f}] (paired bootstrap over objects, {args.resamples} resamples)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
