"""Can the motion prior fit one fixed batch? The classic capacity check, on the engine's own labels.

Every prior trained so far ends well above the labels' own spread (``bench/label_noise.py``) and its
training loss is flat after a few hundred steps, on its training objects as on unseen ones
(docs/evaluation.md, nineteenth session). That is underfitting, and it has two readings:

- the network can represent the labels but the data stream is too varied for it (a capacity or
  generalisation limit): then it fits one fixed batch, repeated, to well below the no-motion error;
- something stops it from fitting even that (the loss, the confidence weighting, the features at p,
  the optimiser): then it does not, and no amount of data or GPU time will help.

This script draws ONE batch of B states x K actions from the training engine (procedural objects of
the training categories), and runs the training step of ``mjx_iad.training`` on that same batch S
times. Every ``--log-every`` steps it prints the eval-mode (no augmentation) error on that batch,
and at the end on a second batch of the same objects that it never trained on, beside the error of
predicting no motion at all (the identity). Flags switch the loss's parts (``--moving-weight``,
``--confidence``) and the augmentation (``--no-augment``), so each reading can be tested.

Errors: ``transform_mse`` the mean squared error of the 16 entries of the camera-frame 4x4 motion
(the validation's unit), ``contact`` the error of p's predicted position after the motion (cm),
``geodesic`` the rotation error (deg), and the same over the actions that moved p (``moving``).

Run on CPU: ``python bench/memorize.py`` (a few minutes on 2 cores); ``--json FILE`` writes every
logged row. Camera frame, metres.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--objects", type=int, default=4, help="procedural training objects (default 4)")
    ap.add_argument("--states", type=int, default=8, help="states in the fixed batch (default 8)")
    ap.add_argument("--actions", type=int, default=16, help="actions per state (default 16)")
    ap.add_argument("--points", type=int, default=512, help="points per cloud (default 512)")
    ap.add_argument("--steps", type=int, default=600, help="optimiser steps on the batch (default 600)")
    ap.add_argument("--log-every", type=int, default=50, help="steps between printed rows (default 50)")
    ap.add_argument("--size", choices=("small", "base"), default="small", help="network size (default small)")
    ap.add_argument(
        "--motion-head", choices=("direct", "joint"), default="direct", help="motion head (default direct)"
    )
    ap.add_argument("--lr", type=float, default=1e-3, help="peak learning rate (default 1e-3)")
    ap.add_argument("--warmup", type=int, default=30, help="linear warm-up steps (default 30)")
    ap.add_argument(
        "--schedule",
        choices=("cosine", "constant"),
        default="constant",
        help="after warm-up (default constant)",
    )
    ap.add_argument("--moving-weight", type=float, default=1.0, help="LossConfig.moving_weight (default 1)")
    ap.add_argument(
        "--confidence",
        choices=("weighted", "detached"),
        default="weighted",
        help="LossConfig.confidence: weighted (Eq. 6, the default) or detached (the motion term at full weight)",
    )
    ap.add_argument("--no-augment", action="store_true", help="train on the batch exactly as drawn")
    ap.add_argument(
        "--static-fraction", type=float, default=0.05, help="share of static actions (default 0.05)"
    )
    ap.add_argument(
        "--joint-fraction", type=float, default=0.0, help="share of joint-aligned pulls (default 0)"
    )
    ap.add_argument("--init", default=None, help="motion-prior bundle to start from (default: fresh)")
    ap.add_argument("--seed", type=int, default=0, help="seed of objects, batch and initialisation")
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    return ap


def batch_errors(prediction, targets, valid):
    """Eval-mode errors of a prediction, over valid actions and over those that moved p.

    Returns a dict of floats: transform_mse, contact_cm, geodesic_deg, mask_iou (the metrics of
    :func:`mjx_iad.model.motion_prior_loss`), and with a ``moving_`` prefix the same over the actions
    whose label moved p (the engine's success), NaN where none did; ``identity_mse`` /
    ``moving_identity_mse``: the transform MSE of predicting no motion.
    """
    import numpy as np

    from mjx_iad.model import motion_prior_loss

    valid = np.asarray(valid, bool)
    moving = valid & np.asarray(targets.success, bool)
    identity = np.mean((np.eye(4) - np.asarray(targets.motion)) ** 2, axis=(-2, -1))  # (B, K)
    out = {}
    for prefix, keep in (("", valid), ("moving_", moving)):
        _, metrics = motion_prior_loss(prediction, targets, keep)
        row = {
            "transform_mse": float(metrics["transform_mse"]),
            "identity_mse": float(identity[keep].mean()) if keep.any() else math.nan,
            "contact_cm": 100 * float(metrics["translation_l2"]),
            "geodesic_deg": math.degrees(float(metrics["geodesic"])),
            "mask_iou": float(metrics["mask_iou"]),
        }
        if not keep.any():  # the loss's means count at least one action; an empty set has no error
            row = dict.fromkeys(row, math.nan)
        out.update({f"{prefix}actions": int(keep.sum()), **{f"{prefix}{k}": v for k, v in row.items()}})
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    import dataclasses

    import jax

    from mjx_iad import tasks, training
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.model.losses import LossConfig
    from mjx_iad.objects.registry import TRAIN_CATEGORIES
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    task = tasks.get("motion_prior")
    model_cfg = task.model_config(args.size)
    if args.motion_head != "direct":
        model_cfg = dataclasses.replace(
            model_cfg, heads=dataclasses.replace(model_cfg.heads, motion=args.motion_head)
        )
    loss_cfg = LossConfig(moving_weight=args.moving_weight, confidence=args.confidence)
    augment = training.AugmentConfig()
    if args.no_augment:
        augment = training.AugmentConfig(depth_noise=0.0, normal_noise=0.0, rgb_noise=0.0, drop_fraction=0.0)
    cfg = training.preset(
        "cpu",
        steps=args.steps,
        states=args.states,
        actions_per_state=args.actions,
        points=args.points,
        learning_rate=args.lr,
        warmup_steps=args.warmup,
        schedule=args.schedule,
        static_fraction=args.static_fraction,
        joint_fraction=args.joint_fraction,
        seed=args.seed,
        init=args.init,
        model=model_cfg,
        loss=loss_cfg,
        augment=augment,
    )
    engine = training.make_engine(cfg)
    model = task.network(cfg.model)
    tx = training.make_optimizer(cfg)
    state = training.init_state(model, tx, cfg)
    if args.init:
        state, _ = training.initial_parameters(state, tx, cfg)
    rows: list[dict] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folders = procedural_objects(Path(tmp), args.objects, TRAIN_CATEGORIES, args.seed)
        lib = to_device(
            build_library(folders, LibraryConfig(num_points=cfg.surface_points, seed=args.seed))[0]
        )
        generate = jax.jit(lambda key: engine.generate(key, lib, args.states, args.actions))
        batch = generate(jax.random.PRNGKey(args.seed + 1))
        held_out = generate(jax.random.PRNGKey(args.seed + 2))
    train_step = jax.jit(training.make_train_step(model, tx, cfg), donate_argnums=(0,))

    @jax.jit
    def predict(params, batch):
        inputs, targets = training.prepare(jax.random.PRNGKey(0), batch, cfg, train=False)
        return model.apply({"params": params}, *inputs, train=False), targets

    def evaluate(step, which, data):
        prediction, targets = predict(state.params, data)
        row = {"step": step, "batch": which, **batch_errors(prediction, targets, data.valid)}
        rows.append(row)
        print(
            f"step {step:5d} {which:8s}: transform MSE {row['transform_mse']:.4f} (no motion "
            f"{row['identity_mse']:.4f}), contact {row['contact_cm']:.1f} cm, rotation "
            f"{row['geodesic_deg']:.1f} deg, mask IoU {row['mask_iou']:.2f} | moving ({row['moving_actions']}): "
            f"MSE {row['moving_transform_mse']:.4f} (no motion {row['moving_identity_mse']:.4f}), contact "
            f"{row['moving_contact_cm']:.1f} cm, rotation {row['moving_geodesic_deg']:.1f} deg",
            flush=True,
        )

    print(
        f"memorize: {args.objects} objects, one batch of {args.states} x {args.actions} actions, "
        f"{args.size} network, {args.steps} steps at lr {args.lr:g}; set-up {time.perf_counter() - t0:.0f} s"
    )
    evaluate(0, "train", batch)
    for step in range(1, args.steps + 1):
        state, metrics = train_step(state, batch)
        if step % args.log_every == 0 or step == args.steps:
            m = jax.device_get(metrics)
            print(
                f"step {step:5d} loss {float(m['loss']):.4f} (motion {float(m['motion_loss']):.4f}, "
                f"confidence {float(m['confidence']):.2f}, grad norm {float(m['grad_norm']):.2f}); "
                f"{time.perf_counter() - t0:.0f} s",
                flush=True,
            )
            evaluate(step, "train", batch)
    evaluate(args.steps, "held-out", held_out)
    if int(state.bad_steps):
        print(f"memorize: {int(state.bad_steps)} steps had a non-finite loss and were skipped")
    if args.json:
        Path(args.json).write_text(json.dumps({"config": vars(args), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
