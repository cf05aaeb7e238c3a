"""Train the motion prior (or a baseline's network) on interaction data generated on the fly by the MJX engine.

    python train.py                          # CPU: the small preset, a few minutes on 2 cores
    python train.py --preset gpu --out runs/gpu --steps 20000
    python train.py --preset gpu --out runs/gpu --time-budget 3600   # fit the schedule to an hour
    python train.py --out runs/gpu --resume  # continue that run (same data stream, same losses)
    python train.py --model where2act        # the baselines' networks, same loop: where2act, classifier

With no GPU the default preset is ``cpu`` (a small model on 11 procedural objects of the paper's
training categories; it visibly learns), with a GPU it is ``gpu`` (the full model, 4,096 points,
64 states x 16 actions per step). No dataset is written: each step's batch comes straight from the
engine. Every step uses all visible devices (data parallel). Outputs in --out: metrics.csv,
validation.csv (normal objects of the 10 TEST categories, never trained on), TensorBoard files in
tb/, orbax checkpoints in checkpoints/, config.json, curves.png, predictions.png, summary.json and
the inference bundle OUT/MODEL/ (motion_prior/: what evaluate.py --checkpoint loads).

Multi-host: run the same command on every host after setting JAX's coordinator variables (see
``--distributed``); each process then drives its local devices and the gradients are all-reduced.
"""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--preset",
        choices=["cpu", "gpu"],
        default=None,
        help="cpu: small model, 512 points, 8 states x 8 actions, 300 steps; gpu: full model, 4096 "
        "points, 64 x 16, 20000 steps (default: gpu if JAX sees a GPU, else cpu)",
    )
    ap.add_argument("--out", default=None, help="run folder (default runs/train-PRESET)")
    ap.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint up to --steps (its config.json wins "
        "over the other flags except --steps)",
    )
    ap.add_argument("--steps", type=int, default=None, help="total optimiser steps of the run")
    ap.add_argument("--checkpoint-every", type=int, default=None, help="steps between orbax checkpoints")
    ap.add_argument(
        "--log-every", type=int, default=None, help="steps between metrics.csv rows (cpu preset: 1)"
    )
    ap.add_argument("--validate-every", type=int, default=None, help="steps between validation passes")
    ap.add_argument(
        "--states", type=int, default=None, help="observed states per step (B), across all devices"
    )
    ap.add_argument(
        "--actions-per-state",
        type=int,
        default=None,
        help="actions per state (K): one backbone pass serves K action-motion pairs",
    )
    ap.add_argument("--points", type=int, default=None, help="points per cloud (N)")
    ap.add_argument(
        "--grid-size",
        type=float,
        default=None,
        metavar="METRES",
        help="new motion_prior runs: the backbone's finest grid cell edge (default: the network's, 0.05 m "
        "small, 0.02 m base); scale it with the point spacing when --points changes (half the edge for "
        "four times the points). With --init the bundle's weights are kept, only the grid changes",
    )
    ap.add_argument("--lr", type=float, default=None, help="peak learning rate (AdamW)")
    ap.add_argument("--warmup", type=int, default=None, help="linear warm-up steps")
    ap.add_argument(
        "--schedule",
        choices=["cosine", "constant"],
        default=None,
        help="learning-rate schedule after the warm-up",
    )
    ap.add_argument(
        "--seed", type=int, default=None, help="seed of objects, initialisation and the data stream"
    )
    ap.add_argument(
        "--model",
        choices=["motion_prior", "where2act", "classifier"],
        default="motion_prior",
        help="which network: motion_prior (the method), where2act (actionability + joints: baselines C, "
        "D, E) or classifier (frame-wise anomaly classifier: baselines A, B, C); one training loop; the "
        "bundle is written to OUT/MODEL",
    )
    ap.add_argument(
        "--size",
        choices=["small", "base"],
        default=None,
        help="network size preset (default: small for --preset cpu, base for gpu)",
    )
    ap.add_argument(
        "--motion-head",
        choices=["direct", "joint", "projected"],
        default=None,
        help="motion_prior only: direct regresses the motion (6D rotation + displacement of p, the "
        "paper's form; default); joint predicts the joint of p's part (axis, lever, turn or slide, the "
        "share of the action realised) and derives the motion the action gives it; projected builds the "
        "direct head's motion on directions predicted at p, which it reads against u (README, Training the "
        "motion prior)",
    )
    ap.add_argument(
        "--objects",
        default=None,
        help="folder of PartNet-Mobility-style object folders to train on (converted once, cached in "
        "--out); default: procedural objects of the 11 training categories",
    )
    ap.add_argument("--num-objects", type=int, default=None, help="how many procedural training objects")
    ap.add_argument(
        "--cache", default=None, help="folder caching generated/converted objects (default: --out)"
    )
    ap.add_argument(
        "--all-categories",
        action="store_true",
        help="allow --objects of the 10 test categories (they are refused otherwise)",
    )
    ap.add_argument(
        "--static-fraction",
        type=float,
        default=None,
        help="share of actions on static points, labelled with the identity motion (paper: 0.05)",
    )
    ap.add_argument(
        "--joint-fraction",
        type=float,
        default=None,
        help="share of the part actions pulled along the part's joint (the velocity of p under it, "
        "either sign, about 20 deg of noise) instead of a direction uniform on the sphere (default 0, the "
        "paper's sampler): such pulls are the AD loop's informed actions and are rare under uniform u "
        "(mjx_iad.sim.interaction.EngineConfig)",
    )
    ap.add_argument(
        "--moving-weight",
        type=float,
        default=None,
        help="weight w of the motion loss on actions that moved their contact point (default 1, the "
        "paper's Eq. 6): with w > 1 the prior anticipates the moving outcome wherever its chance exceeds "
        "1 / (1 + w) instead of the still median (mjx_iad.model.losses)",
    )
    ap.add_argument(
        "--confidence",
        choices=("weighted", "detached"),
        default=None,
        help="how the confidence c enters the loss: weighted (default, the paper's Eq. 6: c times the "
        "motion term, so at c's optimum the term is a logarithm of the error and the worst-predicted "
        "actions teach least) or detached (the motion term at full weight; c fitted to it through a "
        "stopped gradient, the same c* = min(1, lambda_c / L) for the loop's filter; mjx_iad.model.losses)",
    )
    ap.add_argument(
        "--mix-fraction",
        type=float,
        default=None,
        help="share of training states whose cloud keeps half its points and takes the other half "
        "from another object, overlapping it in the image (out-of-context mixing, Mix3D; default 0): "
        "the prior must then read an action's motion from p's neighbourhood, not from the whole "
        "object's shape (mjx_iad.training.mix_objects); motion_prior only",
    )
    ap.add_argument(
        "--roll",
        type=float,
        default=None,
        metavar="RADIANS",
        help="turn each training state about the camera's optical axis by an angle uniform in "
        "[-RADIANS, RADIANS] (cloud, actions and motions alike; default 0): doors hinged about the "
        "camera's vertical then also appear hinged about other in-plane axes "
        "(mjx_iad.training.roll_about_optical_axis); motion_prior only",
    )
    ap.add_argument(
        "--mask-head",
        choices=["split", "relational"],
        default=None,
        help="motion_prior only: split reads concat(F_i, F_p) through an MLP whose first layer is split "
        "per state and per action (default); relational adds a learned similarity of F_i and F_p and "
        "the offset of each point from p to that layer (mjx_iad.model.heads.MaskHead). With --init from "
        "a split bundle, pass --init-partial",
    )
    ap.add_argument(
        "--success-head",
        action="store_true",
        help="motion_prior only: add a success head, concat(F_p, u) -> MLP -> the logit that the "
        "action moves p more than 1 cm (the engine's success; Where2Act's actionability), trained "
        "by BCE beside Eq. 6 (mjx_iad.model.heads.SuccessHead); evaluate.py --min-success reads it. "
        "With --init from a bundle without one, pass --init-partial",
    )
    ap.add_argument(
        "--train-only",
        default=None,
        metavar="MODULE",
        help="with --init, on a new run: train only this top-level module of the network (e.g. "
        "success_head, with --success-head --init-partial); every other parameter keeps the bundle's "
        "value exactly, so the prior anticipates as before and the data (--static-fraction, "
        "--online-sampler) can be chosen for that module alone (TrainConfig.train_only)",
    )
    ap.add_argument(
        "--init-partial",
        action="store_true",
        help="with --init: every parameter of this run's network that the bundle lacks (e.g. those "
        "--mask-head relational adds to a split bundle; any other missing one too) starts fresh "
        "instead of failing, and the log names them; differing shapes and bundle parameters the "
        "network has no place for are still refused",
    )
    ap.add_argument(
        "--init",
        default=None,
        help="motion-prior bundle (e.g. assets/checkpoints/motion_prior) whose parameters start the run "
        "(fine-tuning; the optimiser starts fresh); same --model and --size. The bundle is checked "
        "against this run's network before any object is built",
    )
    ap.add_argument(
        "--online-after",
        type=int,
        default=None,
        help="warm-up steps before 30%% of each state's actions are chosen by the model's movability",
    )
    ap.add_argument(
        "--online-fraction", type=float, default=None, help="share of online actions (paper: 0.3)"
    )
    ap.add_argument(
        "--online-candidates",
        type=int,
        default=None,
        help="(point, direction) candidates the online sampler scores per state (cpu preset 32, gpu 64)",
    )
    ap.add_argument(
        "--online-sampler",
        choices=["part", "loop"],
        default=None,
        help="part (default): candidates on the acted part, ranked by the camera-frame Omega; loop: "
        "candidates on the acted part and the static body, ranked by the local-frame Omega and "
        "filtered by the AD loop's confidence and movability floors (AnticipationConfig), so choices "
        "close to the loop's own, its mistakes on static points included, are what the engine labels; "
        "new runs only",
    )
    ap.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="wall-clock seconds for this invocation (set-up and compiles included): the step time is "
        "measured after the first steps and the cosine schedule is fitted to end inside the budget, "
        "leaving time for the last validation, checkpoint and export; the run stops there (exit 0) and "
        "--resume can continue it. Without it the schedule ends at --steps",
    )
    ap.add_argument("--chunk", type=int, default=None, help="engine vmap chunk (bounds device memory)")
    ap.add_argument(
        "--distributed",
        action="store_true",
        help="call jax.distributed.initialize() first (multi-host; reads JAX's coordinator settings "
        "from the environment or the cluster)",
    )
    ap.add_argument("--no-progress", action="store_true", help="no progress bar (logs only)")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    if args.distributed:
        jax.distributed.initialize()
    from converters.errors import InputError
    from mjx_iad import training

    if args.train_only is not None and (args.resume or not args.init):
        print("train: error: --train-only goes with --init, on a new run", file=sys.stderr)
        return 2
    if args.init_partial and (args.resume or not args.init):
        print("train: error: --init-partial goes with --init, on a new run", file=sys.stderr)
        return 2
    if args.mask_head is not None and (args.resume or args.model != "motion_prior"):
        print("train: error: --mask-head is for new motion_prior runs", file=sys.stderr)
        return 2
    if args.success_head and (args.resume or args.model != "motion_prior"):
        print("train: error: --success-head is for new motion_prior runs", file=sys.stderr)
        return 2
    name = args.preset or ("gpu" if jax.default_backend() == "gpu" else "cpu")
    out = args.out or (f"runs/train-{name}" if args.model == "motion_prior" else f"runs/{args.model}-{name}")
    if args.resume:
        try:
            cfg = training.load_config(out)
        except training.TrainingError as e:
            print(f"train: error: {e}", file=sys.stderr)
            return 2
        overrides = {
            "out": out,  # the folder named now: a run copied or moved elsewhere continues there
            "steps": args.steps,
            "checkpoint_every": args.checkpoint_every,
            "log_every": args.log_every,
            "validate_every": args.validate_every,
        }
    else:
        overrides = {
            "out": out,
            "steps": args.steps,
            "checkpoint_every": args.checkpoint_every,
            "log_every": args.log_every,
            "validate_every": args.validate_every,
            "states": args.states,
            "actions_per_state": args.actions_per_state,
            "points": args.points,
            "learning_rate": args.lr,
            "warmup_steps": args.warmup,
            "schedule": args.schedule,
            "seed": args.seed,
            "object_dir": args.objects,
            "cache": args.cache,
            "objects": args.num_objects,
            "all_categories": args.all_categories or None,
            "online_after": args.online_after,
            "online_fraction": args.online_fraction,
            "online_candidates": args.online_candidates,
            "online_sampler": args.online_sampler,
            "static_fraction": args.static_fraction,
            "joint_fraction": args.joint_fraction,
            "init": args.init,
            "init_partial": args.init_partial or None,
            "train_only": args.train_only,
            "chunk": args.chunk,
        }
        from mjx_iad import tasks

        if args.size:
            overrides["model"] = tasks.get(args.model).model_config(args.size)
        elif args.init:  # fine-tuning: the bundle's own network
            from mjx_iad.model import checkpoint as model_checkpoint

            try:
                overrides["model"] = model_checkpoint.load(args.init, task=args.model).config
            except InputError as e:
                print(f"train: error: --init: {e}", file=sys.stderr)
                return 2
        cfg = training.preset(name, task=args.model)
    import dataclasses

    if args.motion_head is not None:
        if args.resume or args.model != "motion_prior":
            print("train: error: --motion-head is for new motion_prior runs", file=sys.stderr)
            return 2
        model_cfg = overrides.get("model") or cfg.model
        overrides["model"] = dataclasses.replace(
            model_cfg, heads=dataclasses.replace(model_cfg.heads, motion=args.motion_head)
        )

    if args.mask_head is not None:
        model_cfg = overrides.get("model") or cfg.model
        overrides["model"] = dataclasses.replace(
            model_cfg, heads=dataclasses.replace(model_cfg.heads, mask=args.mask_head)
        )

    if args.success_head:
        model_cfg = overrides.get("model") or cfg.model
        overrides["model"] = dataclasses.replace(
            model_cfg, heads=dataclasses.replace(model_cfg.heads, success=True)
        )

    if args.grid_size is not None:
        if args.resume or args.model != "motion_prior":
            print("train: error: --grid-size is for new motion_prior runs", file=sys.stderr)
            return 2
        model_cfg = overrides.get("model") or cfg.model
        try:  # BackboneConfig holds the bound (grid_size > 0)
            backbone = dataclasses.replace(model_cfg.backbone, grid_size=args.grid_size)
        except InputError as e:
            print(f"train: error: --grid-size {args.grid_size}: {e}", file=sys.stderr)
            return 2
        overrides["model"] = dataclasses.replace(model_cfg, backbone=backbone)

    try:  # TrainConfig refuses values out of range when built (ConfigError, naming the flag)
        cfg = dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
        if args.moving_weight is not None:
            if args.resume or args.model != "motion_prior":
                print("train: error: --moving-weight is for new motion_prior runs", file=sys.stderr)
                return 2
            if not args.moving_weight > 0:
                print(
                    f"train: error: --moving-weight must be positive (got {args.moving_weight})",
                    file=sys.stderr,
                )
                return 2
            cfg = dataclasses.replace(
                cfg, loss=dataclasses.replace(cfg.loss, moving_weight=args.moving_weight)
            )
        if args.confidence is not None:
            if args.resume or args.model != "motion_prior":
                print("train: error: --confidence is for new motion_prior runs", file=sys.stderr)
                return 2
            cfg = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, confidence=args.confidence))
        for flag, field in (("--mix-fraction", "mix_fraction"), ("--roll", "roll")):
            value = getattr(args, field)
            if value is not None:
                if args.resume:
                    print(f"train: error: {flag} is for new motion_prior runs", file=sys.stderr)
                    return 2
                cfg = dataclasses.replace(cfg, augment=dataclasses.replace(cfg.augment, **{field: value}))
        if args.resume and (args.online_sampler is not None or args.online_candidates is not None):
            print("train: error: --online-sampler and --online-candidates are for new runs", file=sys.stderr)
            return 2
        cfg = dataclasses.replace(cfg, time_budget_s=args.time_budget)  # per invocation, never inherited
    except training.ConfigError as e:
        print(f"train: error: {e}", file=sys.stderr)
        return 2
    try:
        summary = training.train(cfg, resume=args.resume, progress=not args.no_progress)
    except (training.TrainingError, InputError) as e:  # ConfigError (--init, ...) before any work: usage
        print(f"train: error: {e}", file=sys.stderr)
        return 1 if isinstance(e, training.TrainingError) and not isinstance(e, training.ConfigError) else 2
    val = summary.get("validation", {})
    print(
        f"trained {summary['step']} steps ({summary['pairs_seen']:,} pairs) in {summary['wall_s']:.0f} s; "
        + ", ".join(f"{k} {v:.4f}" for k, v in val.items())
        + f"; bundle {summary['bundle']}"
    )
    if summary.get("stopped_by") in ("SIGINT", "SIGTERM"):
        return 130 if summary["stopped_by"] == "SIGINT" else 143
    return 0


if __name__ == "__main__":
    sys.exit(main())
