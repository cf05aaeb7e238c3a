"""Does the motion prior find the movable parts in the AD loop's own input, the rendered S_0?

The anticipation (docs/evaluation.md) starts every object with candidates drawn among ALL points of
S_0 (B+ = 1 - B, B empty), keeps those with confidence >= ``min_confidence`` and Omega >=
``min_movability``, and samples from softmax(Omega / temperature) (Eq. 8). This script runs exactly
that first scoring call (the planner's batched ``Prior.score``: 1,000 candidate points x 128
directions on the cloud back-projected from the first rendered RGB-D frame of each benchmark object,
the loop's camera and cloud seed; the directions are the unrotated Fibonacci sphere and the candidate
draw is keyed by the object's seed, where the planner rotates the sphere per object and draws its own
key) and measures, per bundle, how much of the first action's probability lands on static bodies
(the segmentation's labels, which the prior never sees):

- ``static points``: the share of S_0 on static bodies (what a prior that cannot tell gets);
- ``static passing``: the share of the candidates passing both filters that lie on static bodies;
- ``static mass``: the softmax probability on static candidates (DBSCAN's noise removal aside);
- ``static top 1%``: the share of static candidates among the 1% with the highest Omega;
- Omega on static vs movable candidates: median, and the AUROC of Omega separating them
  (scikit-learn; 50 = no separation).

It also predicts the mask of every point of S_0 as the action point (the mask does not depend on
u) and reports, per object:

- ``mask fraction AUROC``: how well the predicted mask's share of the cloud separates movable from
  static points (small masks for movable points: a static action's label is the whole static body,
  a part's only the part, so a prior that learned that would rank them apart; 50 = no separation);
- ``mask purity`` / ``coverage`` of movable points: the share of p's predicted mask on p's own part,
  and the share of p's part its mask holds (what the part memory marks examined with it);
- ``static spill``: for static p, the share of the cloud's movable points in p's mask (what a static
  action hides from the later parts);
- the same for the mutual rule (``AnticipationConfig.mask_rule``: the masks and their transpose).

Means are over objects. Unlike ``bench/movability.py`` (engine clouds of fresh procedural objects),
this is the benchmark's objects as the loop sees them.

    python bench/first_step.py assets/checkpoints/motion_prior runs/train/motion_prior \\
        --bench runs/bench_paper --per-category 2

Run on CPU (headless EGL). ``--json FILE`` also writes every number.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bundles", nargs="+", help="motion-prior bundles (folders with params.msgpack)")
    ap.add_argument("--bench", type=Path, default=Path("runs/bench_paper"), help="benchmark folder")
    ap.add_argument("--split", default="all", choices=("test_seen", "test_unseen", "all"), help="test split")
    ap.add_argument("--per-category", type=int, default=2, help="objects per (split, category)")
    ap.add_argument("--limit", type=int, default=None, help="at most this many objects")
    ap.add_argument("--seed", type=int, default=0, help="the loop's seed (cameras, clouds, candidates)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to this file")
    return ap


def first_step(prior, prep, directions: np.ndarray, seed: int) -> dict:
    """The first scoring call of one object and its static-body shares (see the module docstring)."""
    from mjx_iad import anticipation

    cfg, cloud = prior.cfg, prep.cloud
    static = prep.scene.part_of_body[np.asarray(cloud.body) + 1] < 0  # (N,)
    features = np.concatenate([cloud.rgb, cloud.normal], -1)  # (N, 6) as the planner feeds them
    # The planner's own batched scoring call: B+ = every point, no tracked point.
    request = anticipation._Request(cloud.xyz, features, np.ones(len(cloud.xyz)), -1, cfg.first_points, seed)
    scores = anticipation._score_batch(prior, [request], [directions], cfg.first_points)[0]
    # (P * U,) point-major, as the grid
    on_static = np.repeat(static[scores["cloud_index"]], directions.shape[0])
    shares = static_shares(on_static, scores["confidence"].reshape(-1), scores["movability"].reshape(-1), cfg)
    points = point_shares(static[scores["cloud_index"]], scores["confidence"], scores["movability"], cfg)
    logits = prior.masks(scores["_features"][None], cloud.xyz[None])  # (N as p, N)
    part = prep.scene.part_of_body[np.asarray(cloud.body) + 1]  # (N,) movable part body, <= 0 static
    forward = logits > 0
    mutual = forward & forward.T  # AnticipationConfig.mask_rule = "mutual"
    return {
        "static_points": float(static.mean()),
        **shares,
        **points,
        **mask_measures(forward, part),
        **{f"mutual_{k}": v for k, v in mask_measures(mutual, part).items()},
    }


def mask_measures(mask: np.ndarray, part: np.ndarray) -> dict:
    """Masks predicted with every point as p: mask (N, N) bool (row p), part (N,) each point's movable
    part (<= 0: static). The AUROC of the mask's share of the cloud separating movable from static p
    (smaller for movable), and over movable p the mean purity (share of the mask on p's part) and
    coverage (share of p's part in the mask), and over static p the spill: the share of the cloud's
    movable points its mask holds (what the part memory hides with a static action). NaN where a
    class is missing."""
    from sklearn.metrics import roc_auc_score

    static = part <= 0
    same = (part[:, None] == part[None, :]) & ~static[:, None]  # (N, N): q on p's movable part
    inside = (mask & same).sum(1)  # (N,)
    movable = ~static
    nan = float("nan")
    both = static.any() and movable.any()
    return {
        "mask_fraction_auroc": float(100 * roc_auc_score(movable, -mask.mean(1))) if both else nan,
        "mask_purity": float(np.mean(inside[movable] / np.maximum(mask[movable].sum(1), 1)))
        if movable.any()
        else nan,
        "mask_coverage": float(np.mean(inside[movable] / np.maximum(same[movable].sum(1), 1)))
        if movable.any()
        else nan,
        "mask_spill": float(np.mean(mask[static][:, movable].sum(1) / movable.sum())) if both else nan,
    }


POINT_AGGREGATES = ("max", "mean", "passing")


def point_aggregates(confidence: np.ndarray, omega: np.ndarray, cfg) -> dict[str, np.ndarray]:
    """Per candidate point, over its U directions (confidence, omega (P, U)): the largest Omega, the
    mean Omega, and the share of directions that pass both filters (Where2Act's actionability: how
    many pulls would move the point, not how far the best one would)."""
    from mjx_iad.anticipation import passes_filters

    passed = passes_filters(confidence, omega, cfg)  # (P, U)
    return {"max": omega.max(-1), "mean": omega.mean(-1), "passing": passed.mean(-1)}


def point_shares(on_static: np.ndarray, confidence: np.ndarray, omega: np.ndarray, cfg) -> dict:
    """For each per-point aggregate: the AUROC of it separating movable from static candidate points
    (on_static (P,) bool) and the static share among the 5% of points it ranks highest."""
    from sklearn.metrics import roc_auc_score

    both = on_static.any() and (~on_static).any()
    out = {}
    for name, value in point_aggregates(confidence, omega, cfg).items():
        top = np.argsort(value)[-max(1, len(value) // 20) :]
        out[f"point_{name}_auroc"] = float(100 * roc_auc_score(~on_static, value)) if both else float("nan")
        out[f"point_{name}_static_top5"] = float(on_static[top].mean())
    return out


def static_shares(on_static: np.ndarray, confidence: np.ndarray, omega: np.ndarray, cfg) -> dict:
    """Static-body shares of one candidate grid, flattened: on_static, confidence, omega (C,).

    ``cfg``: the AnticipationConfig whose filters (min_confidence, min_movability) and temperature
    the planner applies (DBSCAN's noise removal aside).
    """
    from sklearn.metrics import roc_auc_score

    from mjx_iad.anticipation import passes_filters, softmax_probabilities

    passed = passes_filters(confidence, omega, cfg)  # (C,)
    top = np.argsort(omega)[-max(1, len(omega) // 100) :]
    nan = float("nan")
    both = on_static.any() and (~on_static).any()
    mass = nan
    if passed.any():  # Eq. 8 over the passing candidates
        mass = float(softmax_probabilities(omega[passed], cfg.temperature)[on_static[passed]].sum())
    return {
        "static_passing": float(on_static[passed].mean()) if passed.any() else nan,
        "static_mass": mass,
        "static_top1": float(on_static[top].mean()),
        "omega_static_median": float(np.median(omega[on_static])) if on_static.any() else nan,
        "omega_movable_median": float(np.median(omega[~on_static])) if (~on_static).any() else nan,
        "omega_auroc": float(100 * roc_auc_score(~on_static, omega)) if both else nan,
    }


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from converters.errors import InputError
    from mjx_iad import anticipation, evaluation

    manifest = args.bench / "manifest.jsonl"
    if not manifest.is_file():
        print(
            f"first_step: error: {manifest} not found: build it with python -m mjx_iad.benchmark build",
            file=sys.stderr,
        )
        return 2
    rows = [json.loads(line) for line in manifest.read_text().splitlines() if line.strip()]
    rows = evaluation.select_rows(rows, args.split, args.limit, args.per_category)
    loop = evaluation.LoopConfig(seed=args.seed)
    results: dict = {}
    for path in args.bundles:
        try:
            prior = anticipation.Prior.load(path, loop.anticipation)
        except InputError as e:
            print(f"first_step: error: {e}", file=sys.stderr)
            return 2
        directions = anticipation.fibonacci_directions(prior.cfg.directions)
        per_object = {}
        for row in rows:
            prep = evaluation.prepare(args.bench, row, loop, prior.num_points, prior.engine_config.camera)
            try:
                per_object[row["id"]] = first_step(prior, prep, directions, prep.seed)
            finally:
                prep.scene.close()
        keys = next(iter(per_object.values())).keys()
        results[path] = {
            "objects": len(per_object),
            "mean": {k: float(np.nanmean([o[k] for o in per_object.values()])) for k in keys},
            "per_object": per_object,
        }
    print(
        "| bundle | objects | static points | static passing | static mass | static top 1% | Omega static / movable (median) | Omega AUROC movable vs static |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for path, r in results.items():
        m = r["mean"]
        print(
            f"| {path} | {r['objects']} | {m['static_points']:.2f} | {m['static_passing']:.2f} | {m['static_mass']:.2f} "
            f"| {m['static_top1']:.2f} | {m['omega_static_median']:.3f} / {m['omega_movable_median']:.3f} | {m['omega_auroc']:.1f} |"
        )
    print()
    print(
        "Masks with every point as p (mask fraction AUROC movable vs static; purity / coverage of movable p):"
    )
    print("| bundle | mask rule | mask fraction AUROC | mask purity | mask coverage | static spill |")
    print("|---|---|---|---|---|---|")
    for path, r in results.items():
        m = r["mean"]
        for rule, pre in (("forward", ""), ("mutual", "mutual_")):
            print(
                f"| {path} | {rule} | {m[pre + 'mask_fraction_auroc']:.1f} | {m[pre + 'mask_purity']:.2f} "
                f"| {m[pre + 'mask_coverage']:.2f} | {m[pre + 'mask_spill']:.3f} |"
            )
    print()
    print("Per point, over its directions (AUROC movable vs static points; static share of the top 5%):")
    print(
        "| bundle | "
        + " | ".join(f"{a} Omega" if a != "passing" else "passing share" for a in POINT_AGGREGATES)
        + " |"
    )
    print("|---|" + "---|" * len(POINT_AGGREGATES))
    for path, r in results.items():
        m = r["mean"]
        cells = [f"{m[f'point_{a}_auroc']:.1f} ({m[f'point_{a}_static_top5']:.2f})" for a in POINT_AGGREGATES]
        print(f"| {path} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
