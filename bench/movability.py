"""Does a motion prior's movability tell actions that move a part from those that do not?

The anticipation (docs/evaluation.md) draws a part's first candidates among all unexamined points,
most of them on static bodies, and samples from softmax(Omega / lambda_T); a prior whose Omega is not
near zero on static points plans actions that hit the base. This script generates engine data on
procedural objects (half the actions on static points unless --static-fraction says otherwise),
predicts each action's motion with every bundle given, and prints per bundle:

- AUROC of the predicted Omega (local frame, as the anticipation uses it) against the action's success
  (scikit-learn), and of Omega against "on a part" vs "on a static point";
- the mean predicted Omega on static, non-moving part and moving actions, and the true Omega;
- the share of static-point actions with Omega above the anticipation's floor (min_movability);
- mask precision and recall on the actions on parts (over- or under-segmentation), and the share of
  the cloud the masks cover;
- a magnitude calibration check: the least-squares gain k minimising sum |k x_pred - x_true|^2, for x
  the displacement t_L of p and the rotation vector of R_L, over the actions on parts, over the
  actions the anticipation could choose (Omega above the floor, static ones included) and over the
  moving actions. k near 1 says the predicted magnitudes are not biased as a whole (what is off is
  which actions move and in which direction); k >> 1 would call for scaling the predictions;
- on the moving actions, the median angle between the predicted and the true displacement t_L of p,
  and the median one-step error |t_L - t_L_true| / |t_L_true|: where a normal part moves, its
  anticipation departs from the observation by that fraction of the step, while a jammed part departs
  by the whole anticipated step, so the trajectory score can only rank a jammed part above a normal
  one where this ratio is well below 1 (docs/evaluation.md, the fourth session of 2026-12-21).

Run on CPU: ``python bench/movability.py assets/checkpoints/motion_prior runs/gpu/motion_prior``
(each bundle uses the engine cloud size it was trained with). ``--json FILE`` also writes the numbers there.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bundles", nargs="+", help="motion-prior bundles (folders with params.msgpack)")
    ap.add_argument(
        "--categories",
        choices=("test", "train"),
        nargs="+",
        default=["test", "train"],
        help="procedural objects of the 10 test categories and/or the 11 training ones (default both)",
    )
    ap.add_argument(
        "--objects", type=int, default=20, help="procedural objects per category set (default 20)"
    )
    ap.add_argument("--states", type=int, default=64, help="observed states (default 64)")
    ap.add_argument("--actions", type=int, default=8, help="actions per state (default 8)")
    ap.add_argument(
        "--static-fraction", type=float, default=0.5, help="share of actions on static points (default 0.5)"
    )
    ap.add_argument(
        "--zbuffer", type=int, default=64, help="engine camera resolution, pixels a side (default 64)"
    )
    ap.add_argument("--seed", type=int, default=777, help="seed of the objects and the data (default 777)")
    ap.add_argument(
        "--per-category",
        action="store_true",
        help="also print, per category, the moving actions' one-step error, direction error and mean "
        "|t_L| predicted / true, and the objects' size (where a category set's error comes from)",
    )
    ap.add_argument("--json", default=None, help="also write the numbers to this JSON file")
    return ap


def predict(bundle, batch):
    """One bundle's predictions on one engine batch: (motion, mask logits (B, K, N))."""
    from mjx_iad.model.motion_prior import MotionPrior

    model, params = bundle.model, bundle.params
    features = model.apply(
        {"params": params}, batch.cloud.xyz, batch.cloud.features, train=False, method=MotionPrior.encode
    )
    motion = model.apply(
        {"params": params},
        features,
        batch.cloud_index,
        batch.position,
        batch.direction,
        method=MotionPrior.motion,
    )
    logits = model.apply(
        {"params": params}, features, batch.cloud_index, batch.cloud.xyz, method=MotionPrior.mask
    )
    return motion, logits


def measure(motion, logits, batch, min_movability: float) -> dict:
    """The movability statistics of one bundle's predictions (:func:`predict`) on one engine batch
    (numpy floats)."""
    import numpy as np
    from sklearn.metrics import roc_auc_score

    from mjx_iad.anticipation import movability

    predicted_mask = np.asarray(logits > 0)  # (B, K, N)
    valid = np.asarray(batch.valid)  # (B, K)
    omega = np.asarray(movability(motion.rotation, motion.local_translation, motion.transform))[valid]
    true = np.asarray(movability(batch.local_rotation, batch.local_translation, batch.motion))[valid]
    success = np.asarray(batch.success)[valid]
    static = (np.asarray(batch.part) < 0)[valid]
    t_pred = np.asarray(motion.local_translation)[valid]  # (M, 3) metres
    t_true = np.asarray(batch.local_translation)[valid]
    w_pred = rotation_vector(np.asarray(motion.rotation)[valid])  # (M, 3) radians
    w_true = rotation_vector(np.asarray(batch.local_rotation)[valid])
    # Masks of the actions on parts: does the predicted mask over- or under-segment the part?
    on_part = valid & (np.asarray(batch.part) >= 0) & np.asarray(batch.mask).any(-1)
    pm, tm = predicted_mask[on_part], np.asarray(batch.mask)[on_part]  # (M, N)
    hit = (pm & tm).sum(-1)
    # The candidates the anticipation can choose: predicted to move (Omega >= the floor), anywhere.
    chosen = omega >= min_movability
    return {
        "actions": int(valid.sum()),
        "success_rate": float(success.mean()),
        "auroc_success": float(100 * roc_auc_score(success, omega)),
        "auroc_part_vs_static": float(100 * roc_auc_score(~static, omega)),
        "omega_static": float(omega[static].mean()),
        "omega_part_still": float(omega[~static & ~success].mean()),
        "omega_moving": float(omega[success].mean()),
        "true_omega_moving": float(true[success].mean()),
        "static_above_floor": float((omega[static] > min_movability).mean()),
        "translation_gain": least_squares_gain(t_pred[~static], t_true[~static]),
        "rotation_gain": least_squares_gain(w_pred[~static], w_true[~static]),
        "translation_gain_chosen": least_squares_gain(t_pred[chosen], t_true[chosen]),
        "rotation_gain_chosen": least_squares_gain(w_pred[chosen], w_true[chosen]),
        "translation_gain_moving": least_squares_gain(t_pred[success], t_true[success]),
        "rotation_gain_moving": least_squares_gain(w_pred[success], w_true[success]),
        "direction_error_moving_deg": float(np.median(angle_deg(t_pred[success], t_true[success]))),
        "step_error_ratio_moving": float(
            np.median(
                np.linalg.norm(t_pred[success] - t_true[success], axis=-1)
                / np.maximum(np.linalg.norm(t_true[success], axis=-1), 1e-9)
            )
        ),
        "mask_precision": float(np.mean(hit / np.maximum(pm.sum(-1), 1))),
        "mask_recall": float(np.mean(hit / np.maximum(tm.sum(-1), 1))),
        "mask_fraction_pred": float(pm.mean()),
        "mask_fraction_true": float(tm.mean()),
        "mean_translation_pred": float(np.linalg.norm(t_pred[~static], axis=-1).mean()),
        "mean_translation_true": float(np.linalg.norm(t_true[~static], axis=-1).mean()),
    }


def per_category(motion, batch, categories: list[str], extents) -> dict:
    """Per category (library order ``categories``): the moving actions' statistics of one bundle's
    predicted ``motion`` (:func:`predict`) on one engine batch (numpy floats).

    ``extents`` (O,) is each library object's largest bounding-box side in metres.
    """
    import numpy as np

    obj = np.broadcast_to(np.asarray(batch.object)[:, None], batch.valid.shape)  # (B, K)
    valid, success = np.asarray(batch.valid), np.asarray(batch.success)
    t_pred = np.asarray(motion.local_translation)  # (B, K, 3) metres
    t_true = np.asarray(batch.local_translation)
    out = {}
    for name in sorted(set(categories)):
        objects = [i for i, c in enumerate(categories) if c == name]
        mine = valid & np.isin(obj, objects)
        sel = mine & success
        if not sel.any():
            continue
        tp, tt = t_pred[sel], t_true[sel]
        out[name] = {
            "moving_actions": int(sel.sum()),
            "success_rate": float(success[mine].mean()),
            "step_error_ratio_moving": float(
                np.median(np.linalg.norm(tp - tt, axis=-1) / np.maximum(np.linalg.norm(tt, axis=-1), 1e-9))
            ),
            "direction_error_moving_deg": float(np.median(angle_deg(tp, tt))),
            "mean_translation_pred": float(np.linalg.norm(tp, axis=-1).mean()),
            "mean_translation_true": float(np.linalg.norm(tt, axis=-1).mean()),
            "object_extent_m": float(np.mean(np.asarray(extents)[objects])),
        }
    return out


def least_squares_gain(pred, true) -> float:
    """argmin_k sum |k pred - true|^2 over (M, 3) vectors: sum(pred . true) / sum |pred|^2."""
    import numpy as np

    return float(np.sum(pred * true) / max(float(np.sum(pred * pred)), 1e-12))


def angle_deg(a, b):
    """(M, 3), (M, 3) -> (M,) angle between the vectors in degrees (90 where either is zero)."""
    import numpy as np

    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    cos = np.sum(a * b, axis=-1) / np.maximum(na * nb, 1e-12)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def rotation_vector(rotation):
    """(M, 3, 3) rotations -> (M, 3) axis * angle (scipy)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotation).as_rotvec()


def _extents(lib):
    """(O,) each library object's largest bounding-box side over its surface samples, metres."""
    import numpy as np

    points = np.asarray(lib.points)  # (O, P, 3)
    return (points.max(axis=1) - points.min(axis=1)).max(axis=-1)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if not 0.0 <= args.static_fraction < 1.0:
        _parser().error(f"--static-fraction must be in [0, 1) (got {args.static_fraction})")
    import jax

    from converters.errors import InputError
    from mjx_iad.anticipation import AnticipationConfig
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.model import checkpoint
    from mjx_iad.objects.registry import TEST_CATEGORIES, TRAIN_CATEGORIES
    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    try:
        bundles = {path: checkpoint.load(path) for path in args.bundles}
    except InputError as e:
        print(f"movability: error: {e}", file=sys.stderr)
        return 2
    floor = AnticipationConfig().min_movability
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for which in args.categories:
            categories = TEST_CATEGORIES if which == "test" else TRAIN_CATEGORIES
            folders = procedural_objects(Path(tmp) / which, args.objects, categories, args.seed)
            lib, _ = build_library(folders, LibraryConfig(num_points=4096, seed=0))
            extents = _extents(lib)
            lib = to_device(lib)
            batches = {}
            for path, bundle in bundles.items():
                n = bundle.engine_config.cloud.num_points
                if n not in batches:
                    engine = Engine(
                        EngineConfig(
                            camera=CameraConfig(height=args.zbuffer, width=args.zbuffer),
                            cloud=PointCloudConfig(num_points=n),
                            static_fraction=args.static_fraction,
                        )
                    )
                    batches[n] = engine.generate(
                        jax.random.PRNGKey(args.seed), lib, args.states, args.actions
                    )
                motion, logits = predict(bundle, batches[n])
                r = measure(motion, logits, batches[n], floor)
                results.setdefault(path, {})[which] = r
                if args.per_category:
                    names = [Path(f).name.rsplit("_", 1)[0] for f in folders]
                    r["per_category"] = per_category(motion, batches[n], names, extents)
                    for name, c in r["per_category"].items():
                        print(
                            f"  {name:16s} extent {c['object_extent_m']:.2f} m, {c['moving_actions']:4d} "
                            f"moving of success {c['success_rate']:.2f}: one-step error "
                            f"{c['step_error_ratio_moving']:.2f}, direction {c['direction_error_moving_deg']:.0f} "
                            f"deg, |t_L| {c['mean_translation_pred']:.3f} / {c['mean_translation_true']:.3f} m"
                        )
                print(
                    f"{path} [{which} categories, {r['actions']} actions, success {r['success_rate']:.2f}]: "
                    f"AUROC Omega->success {r['auroc_success']:.1f}, part vs static {r['auroc_part_vs_static']:.1f}; "
                    f"mean Omega static {r['omega_static']:.3f} / still part {r['omega_part_still']:.3f} / moving "
                    f"{r['omega_moving']:.3f} (true {r['true_omega_moving']:.3f}); static above {floor}: "
                    f"{r['static_above_floor']:.2f}; gains t_L / rotation: part actions "
                    f"{r['translation_gain']:.2f} / {r['rotation_gain']:.2f}, Omega above the floor "
                    f"{r['translation_gain_chosen']:.2f} / {r['rotation_gain_chosen']:.2f}, moving actions "
                    f"{r['translation_gain_moving']:.2f} / {r['rotation_gain_moving']:.2f} (mean |t_L| on "
                    f"parts {r['mean_translation_pred']:.3f} predicted, {r['mean_translation_true']:.3f} true); "
                    f"moving actions: t_L direction off by {r['direction_error_moving_deg']:.0f} deg (median), "
                    f"one-step error {r['step_error_ratio_moving']:.2f} of the step; "
                    f"masks on parts: precision {r['mask_precision']:.2f}, recall {r['mask_recall']:.2f}, "
                    f"{r['mask_fraction_pred']:.2f} of the cloud predicted, {r['mask_fraction_true']:.2f} true"
                )
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "results": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
