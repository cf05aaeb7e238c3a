"""CPU evaluation entry point: interactive anomaly detection on a benchmark, in C MuJoCo.

    python evaluate.py --bench DIR --out OUT [--checkpoint CKPT] [--split test_seen|test_unseen|all]
                       [--method ours|oracle-anticipation|oracle-actions|random|A|B|C|D|E|all]
                       [--observed flow|true]
                       [--frames-per-action K] [--resolution HxW] [--workers K] [--batch B] [--limit N] [--video] [--seed S]

For every test object of the benchmark (``python -m mjx_iad.benchmark build -o DIR --convert``): plan
actions and anticipate the normal motion (``ours``: the motion prior, without touching the object),
execute the actions on the (possibly anomalous) object in C MuJoCo, render RGB-D after every action,
estimate the observed motion (optical flow + Kabsch/RANSAC, or the simulator's true motion with
``--observed true``), and score every movable part by the Hausdorff distance between the anticipated
and the observed trajectory. See docs/evaluation.md.

Outputs in OUT: ``objects/<id>.json`` (one per finished object: a killed run resumes where it stopped;
objects already there are not recomputed), ``scores.csv`` (one row per ground-truth movable part),
``summary.json`` (AUROC in percent per split, category, anomaly type and severity; ASR, PSR, seconds
per object), ``table.md``, ``roc.png``, ``auroc_vs_steps.png``, ``figures/<id>.png`` (anticipated vs
observed trajectories over the first frame), ``videos/<id>.mp4`` with ``--video``, ``errors.json``.
A manifest row whose files are missing or broken is reported on stderr and in errors.json, and the
run goes on (exit status 1 at the end).

Without --bench, the older random-action mode: ASR of random actions on converted folders
(``--objects``) or procedural objects (``--procedural N``), written to OUT/evaluation.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "egl")

from converters.errors import InputError  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", help="benchmark folder (holds manifest.jsonl; build it with --convert)")
    ap.add_argument("--out", default=None, help="output folder (default runs/eval; reuse it to resume a run)")
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="motion-prior bundle for --method ours, oracle-actions and E (default "
        "assets/checkpoints/motion_prior)",
    )
    ap.add_argument(
        "--where2act",
        default=None,
        help="Where2Act-style bundle for baselines C, D, E (default assets/checkpoints/where2act)",
    )
    ap.add_argument(
        "--classifier",
        default=None,
        help="frame-classifier bundle for baselines A, B, C (default assets/checkpoints/classifier)",
    )
    ap.add_argument(
        "--split",
        choices=("test_seen", "test_unseen", "all"),
        default="all",
        help="which test split(s) to evaluate (default all: both)",
    )
    ap.add_argument(
        "--method",
        choices=("ours", "oracle-anticipation", "oracle-actions", "random", "A", "B", "C", "D", "E", "all"),
        default="ours",
        help="ours: motion-prior planning and anticipation; oracle-anticipation: a kinematic policy "
        "anticipated by simulating the normal twin (an upper bound); oracle-actions: the oracle's actions "
        "anticipated one at a time by the motion prior from the cloud rendered before each (an "
        "ablation: the prior's anticipation without its planning); random: random actions "
        "anticipated by the normal twin; the paper's baselines: A no interaction + frame classifier, "
        "B random interaction + classifier, C Where2Act actions + classifier, D Where2Act + joint "
        "heuristics (observed motion vs predicted joint), E Where2Act actions + the motion prior's "
        "anticipation; all: A-E, ours and oracle-anticipation into OUT/METHOD with a side-by-side "
        "OUT/table.md and OUT/auroc_vs_steps.png (default ours)",
    )
    ap.add_argument(
        "--observed",
        choices=("flow", "true"),
        default="flow",
        help="observed motion from optical flow + Kabsch/RANSAC, or the simulator's true motion "
        "(a check that separates estimator error from detection error; default flow)",
    )
    ap.add_argument(
        "--flow-region",
        choices=("tracked", "moving"),
        default="tracked",
        help="pixels each action's flow motion is fitted on: tracked: the part's S_0 points moved by the "
        "motion observed so far, projected into the frame before the action; moving: the pixels whose "
        "flow supports the dominant motion (default tracked)",
    )
    ap.add_argument(
        "--no-anticipated-start",
        action="store_true",
        help="do not give each action's anticipated motion to the observed-motion estimate as one more "
        "ICP start (by default it is tested against the frames and kept unless another start fits them "
        "better by --hint-margin)",
    )
    ap.add_argument(
        "--unmeasured",
        choices=("identity", "anticipated"),
        default="identity",
        help="what an action is observed to do when the frames cannot measure it (too few flow "
        "correspondences on the part's tracked region, too small a region for the depth refinement): "
        "identity: the part did not move (evidence of a jam); anticipated: its anticipated motion (no "
        "evidence either way; the tracked region follows the normal motion; for ours and the oracle "
        "methods, which anticipate each action: the baselines keep the identity) (default identity)",
    )
    ap.add_argument(
        "--hint-margin",
        type=float,
        default=None,
        help="squared pixel footprints by which the anticipated start's ICP cost may exceed the flow "
        "start's and still win (FlowConfig.hint_margin; default %(default)s = the config's)",
    )
    ap.add_argument(
        "--hint-trust",
        type=float,
        default=None,
        help="metres: the depth refinement may move the anticipated start's region points at most this far "
        "from where the anticipation puts them and keep it the anticipated start (FlowConfig.hint_trust); "
        "0 or less: no trust region, the refinement of any start (default %(default)s = the config's)",
    )
    ap.add_argument(
        "--hint-trust-fraction",
        type=float,
        default=None,
        help="widens --hint-trust to this share of the farthest the anticipated motion moves a region point "
        "(FlowConfig.hint_trust_fraction; default %(default)s = the config's)",
    )
    ap.add_argument(
        "--icp-min-points",
        type=int,
        default=None,
        help="fewest valid pixels of a part's tracked region for the depth refinement (ICP) of its observed "
        "motion; a smaller region keeps the flow estimate (FlowConfig.icp_min_points; default "
        "%(default)s = the config's)",
    )
    ap.add_argument(
        "--icp-slant-floor",
        type=float,
        default=None,
        help="the depth refinement's association gate widens by 1 / |cos incidence|, floored at this, for "
        "surfaces seen at a grazing angle (a laptop lid turned nearly edge-on); 1 = no widening, in (0, 1] "
        "(FlowConfig.icp_slant_floor; default %(default)s = the config's)",
    )
    ap.add_argument(
        "--temperature",
        type=float,
        default=None,
        help="lambda_T of the action choice softmax(Omega / lambda_T) (paper Eq. 8; default "
        "AnticipationConfig.temperature)",
    )
    ap.add_argument(
        "--first-points",
        type=int,
        default=None,
        help="N_p, the candidate points drawn from the unexamined points at a part's first step (paper: "
        "1000; default AnticipationConfig.first_points)",
    )
    ap.add_argument(
        "--later-points",
        type=int,
        default=None,
        help="N_p at a part's later steps, drawn from its current mask; the first slot always holds the "
        "previous action's point, so 1 keeps every action of a part at the point its first action "
        "chose, moved with the part, and chooses only the direction anew (paper: 250; default "
        "AnticipationConfig.later_points)",
    )
    ap.add_argument(
        "--min-confidence",
        type=float,
        default=None,
        help="candidates whose predicted confidence c_a is below this are dropped before the choice "
        "(the paper's first filter, 0.1; default AnticipationConfig.min_confidence)",
    )
    ap.add_argument(
        "--min-movability",
        type=float,
        default=None,
        help="candidates predicted to move less than this Omega are dropped before the choice (default "
        "AnticipationConfig.min_movability)",
    )
    ap.add_argument(
        "--min-alignment",
        type=float,
        default=None,
        help="candidates whose anticipated displacement of the action point makes more than arccos(COS) "
        "with the pull direction are dropped before the choice: the cup follows the pull and lets go "
        "once the gripper is 0.15 m from the point, so a part that moved the point far off the pull "
        "would have detached it (-1 = off, the paper's loop; in [-1, 1]; default "
        "AnticipationConfig.min_alignment)",
    )
    ap.add_argument(
        "--min-success",
        type=float,
        default=None,
        help="candidates whose success probability (that the action moves its point more than 1 cm) "
        "is below this are dropped before the choice; needs a prior trained with train.py "
        "--success-head (0 = off, the paper's loop; in [0, 1); default AnticipationConfig.min_success)",
    )
    ap.add_argument(
        "--success-weight",
        action="store_true",
        default=None,
        help="draw each action from exp(Omega / T) * P(success) instead of the paper's exp(Omega / T) "
        "(Eq. 8): the expected movability, with P(success) the prior's success head; needs a prior "
        "trained with train.py --success-head (default off: AnticipationConfig.success_weight)",
    )
    ap.add_argument(
        "--end-state-rule",
        choices=("token", "hazard", "observed"),
        default=None,
        help="when a part's phase (forward, reverse) ends: token = at the first action whose end-state "
        "probability e exceeds 0.5 (the paper's end-state token); hazard = once 1 - prod(1 - e) over the "
        "phase's actions does; observed (with --state-update observed) = at the token or once an executed "
        "action left its point still (observed motion < 1 cm) (default AnticipationConfig.end_state_rule)",
    )
    ap.add_argument(
        "--part-memory",
        # anticipation.PART_MEMORY_RULES, written out so that --help does not import JAX (a test checks)
        choices=("union", "first", "consensus"),
        default=None,
        help="what a finished part adds to the part memory B (the points later parts may not start from, "
        "and the part's trajectory points): union = every step's predicted mask; first = the mask of its "
        "first step, predicted on the state where its examination began; consensus = the points in at "
        "least half of its step masks (default AnticipationConfig.part_memory)",
    )
    ap.add_argument(
        "--mask-rule",
        # anticipation.MASK_RULES, written out so that --help does not import JAX
        choices=("forward", "mutual"),
        default=None,
        help="--method ours: the predicted mask of each planned action (the part the anticipated state "
        "moves and B records): forward = the prior's points moving with p (the paper); mutual = those whose own "
        "predicted mask, with the cup at them, also holds p, so a mask spilling from a static point "
        "onto a part beside it does not hide that part (default AnticipationConfig.mask_rule)",
    )
    ap.add_argument(
        "--probe-radius",
        type=float,
        default=None,
        metavar="M",
        help="with --state-update observed: a part whose first executed action left its point still "
        "(observed motion < 1 cm) ends after it as a probe; it is scored like any part, but only its "
        "mask's points within M metres of the action point join the part memory B and it does not count "
        "towards the 8 parts (0 = no probes, the paper's loop; default AnticipationConfig.probe_radius)",
    )
    ap.add_argument(
        "--max-probes",
        type=int,
        default=None,
        metavar="N",
        help="at most N probes per object (default AnticipationConfig.max_probes)",
    )
    ap.add_argument(
        "--action-anchor",
        choices=("planned", "tracked"),
        default=None,
        help="where ours executes a planned action: planned = at p of the anticipated state (camera frame, "
        "the plan replayed as is); tracked = at the same point of the part moved by the part's observed "
        "motion so far (direction and anticipated motion unchanged; default LoopConfig.action_anchor)",
    )
    ap.add_argument(
        "--state-update",
        choices=("predicted", "observed"),
        default=None,
        help="the state ours plans each next action on: predicted = the predicted motion applied to the "
        "predicted mask, the whole plan made before the object is touched (the paper); observed = each "
        "action runs as soon as it is planned and the mask moves by the observed motion, so every "
        "anticipation starts from the state the object is really in (default LoopConfig.state_update)",
    )
    ap.add_argument(
        "--mask-update",
        choices=("predicted", "observed"),
        default=None,
        help="with --state-update observed, the mask each action of ours keeps: predicted = the prior's; "
        "observed = the prior's less the points the frame after the action shows left behind (still "
        "where they were, not where the observed motion took them): static points next to a part "
        "(default LoopConfig.mask_update)",
    )
    ap.add_argument(
        "--masks",
        choices=("predicted", "true"),
        default=None,
        help="ours: the step masks. predicted = the prior's (the method); true = a diagnostic (as "
        "--observed true is for the estimator): each planned action's mask is the one a perfect mask head "
        "would give, the S_0 points that move with p's part (a static p: the static points) not yet "
        "examined, while the prior still chooses the actions and anticipates their motion "
        "(default LoopConfig.masks)",
    )
    ap.add_argument(
        "--part-map",
        choices=("held", "mask"),
        default=None,
        help="how a predicted part of ours is mapped to a ground-truth part: held = the movable part most "
        "of its actions held (the cup's weld body, as baselines D and E map actions), the mask's vote "
        "where none held one; mask = the movable part most of its predicted mask's S_0 points show "
        "(default LoopConfig.part_map)",
    )
    ap.add_argument(
        "--region-border",
        choices=("nearest", "dilate"),
        default=None,
        help="ours and the twin methods: the border of the region whose flow and depth measure a part's "
        "motion (its S_0 points moved by its observed motion so far, projected and dilated by a pixel): "
        "nearest = a border pixel belongs to the part only if no visible other cloud point lies nearer; "
        "dilate = every border pixel, as before 2026-12-24 (default LoopConfig.region_border)",
    )
    ap.add_argument(
        "--twin-state",
        choices=("object", "own"),
        default=None,
        help="oracle-anticipation, oracle-actions and random: the state the normal twin starts each part's "
        "examination from: object = the test object's joint values (clamped to the twin's limits), so "
        "that what earlier parts did differently on the object does not send the next part's actions to "
        "another part; own = the state the same actions left the twin in, as before 2026-12-24 "
        "(default LoopConfig.twin_state)",
    )
    ap.add_argument(
        "--frames-per-action",
        type=int,
        default=1,
        help="RGB-D frames rendered per action (default 1: only after it); K > 1 also renders K - 1 states during "
        "the action and chains the flow between them (smaller flow per frame: more robust, K times the cost)",
    )
    ap.add_argument(
        "--resolution",
        default="240x320",
        metavar="HxW",
        help="rendered RGB-D frames, height x width in pixels (default 240x320; the vertical field of view "
        "stays the training camera's, so more pixels make each one cover less of the object: 1.3 cm at "
        "5 m for 240 rows). S_0, the optical flow and the depth ICP all use these frames",
    )
    ap.add_argument(
        "--workers", type=int, default=1, help="processes evaluating objects in parallel (default 1)"
    )
    ap.add_argument(
        "--batch",
        type=int,
        default=1,
        help="objects per worker task whose motion-prior calls are batched together (default 1)",
    )
    ap.add_argument("--limit", type=int, default=None, help="evaluate only the first N objects of the split")
    ap.add_argument(
        "--per-category",
        type=int,
        default=None,
        help="evaluate only the first N objects of each category in each split (a stratified subset)",
    )
    ap.add_argument("--video", action="store_true", help="also write OUT/videos/<id>.mp4 of each interaction")
    ap.add_argument("--no-figures", action="store_true", help="skip the per-object trajectory figures")
    ap.add_argument(
        "--seed", type=int, default=0, help="seed for cameras, clouds and action sampling (default 0)"
    )
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    legacy = ap.add_argument_group("random-action ASR mode (without --bench)")
    legacy.add_argument(
        "--objects", nargs="*", default=[], help="MJCF folders (model.xml), URDF files or PartNet folders"
    )
    legacy.add_argument(
        "--procedural",
        type=int,
        default=None,
        help="add this many procedural objects of the 10 test categories (default 10 without --objects)",
    )
    legacy.add_argument("--actions", type=int, default=64, help="random actions per object (default 64)")
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    if args.bench is None:
        return _random_asr(ap, args)
    try:
        height, width = (int(v) for v in args.resolution.lower().split("x"))
    except ValueError:
        ap.error(f"--resolution: expected HEIGHTxWIDTH in pixels, e.g. 480x640 (got {args.resolution!r})")
    if not (16 <= height <= 4096 and 16 <= width <= 4096):
        ap.error(f"--resolution: {height}x{width} is outside 16..4096 pixels a side")
    if min(args.workers, args.batch, args.frames_per_action) < 1 or (
        (args.limit is not None and args.limit < 1)
        or (args.per_category is not None and args.per_category < 1)
    ):
        ap.error("--workers, --batch, --frames-per-action, --limit and --per-category must be positive")
    from mjx_iad import evaluation

    out = Path(args.out or "runs/eval")
    methods = list(evaluation.COMPARED) if args.method == "all" else [args.method]
    networks = {"where2act": args.where2act, "classifier": args.classifier, "motion_prior": args.checkpoint}
    summaries, errors = {}, 0
    from mjx_iad.observe.flow import FlowConfig

    flow_config = FlowConfig()
    if args.hint_margin is not None:
        flow_config = dataclasses.replace(flow_config, hint_margin=args.hint_margin)
    if args.hint_trust is not None:
        flow_config = dataclasses.replace(
            flow_config, hint_trust=args.hint_trust if args.hint_trust > 0 else None
        )
    if args.hint_trust_fraction is not None:
        if args.hint_trust_fraction < 0:
            ap.error("--hint-trust-fraction: a share of the anticipated displacement is >= 0")
        flow_config = dataclasses.replace(flow_config, hint_trust_fraction=args.hint_trust_fraction)
    if args.icp_min_points is not None:
        if args.icp_min_points < 3:
            ap.error("--icp-min-points: a rigid fit needs at least 3 points")
        flow_config = dataclasses.replace(flow_config, icp_min_points=args.icp_min_points)
    if args.icp_slant_floor is not None:
        if not 0.0 < args.icp_slant_floor <= 1.0:
            ap.error("--icp-slant-floor: a floor of |cos incidence| lies in (0, 1]")
        flow_config = dataclasses.replace(flow_config, icp_slant_floor=args.icp_slant_floor)
    from mjx_iad.anticipation import AnticipationConfig

    chosen = {
        k: getattr(args, k)
        for k in (
            "temperature",
            "first_points",
            "later_points",
            "min_confidence",
            "min_movability",
            "min_alignment",
            "min_success",
            "success_weight",
            "end_state_rule",
            "part_memory",
            "mask_rule",
            "probe_radius",
            "max_probes",
        )
        if getattr(args, k) is not None
    }
    try:
        anticipation = AnticipationConfig(**chosen)
    except InputError as e:
        ap.error(f"{' / '.join('--' + k.replace('_', '-') for k in chosen)}: {e}")
    for method in methods:
        try:
            from mjx_iad.execution import ExecutionConfig

            cfg = evaluation.LoopConfig(
                method=method,
                observed=args.observed,
                flow_region=args.flow_region,
                **{
                    k: getattr(args, k)
                    for k in (
                        "part_map",
                        "action_anchor",
                        "state_update",
                        "mask_update",
                        "masks",
                        "twin_state",
                        "region_border",
                    )
                    if getattr(args, k)
                },
                anticipated_start=not args.no_anticipated_start,
                unmeasured=args.unmeasured,
                flow=flow_config,
                anticipation=anticipation,
                seed=args.seed,
                video=args.video,
                figures=not args.no_figures,
                execution=ExecutionConfig(
                    height=height, width=width, frames_per_action=args.frames_per_action
                ),
            )
            summary = evaluation.run_benchmark(
                args.bench,
                out / method if args.method == "all" else out,
                cfg,
                args.checkpoint,
                args.split,
                args.limit,
                args.workers,
                args.batch,
                progress=not args.quiet,
                log=lambda m: print(m, file=sys.stderr),
                networks=networks,
                per_category=args.per_category,
            )
        except InputError as e:
            print(f"evaluate: error ({method}): {e}", file=sys.stderr)
            return 2
        summaries[method] = summary
        errors += summary["errors"]
        a = summary["auroc"]

        def pct(x):
            return "n/a" if x is None else f"{x:.1f}"

        print(
            f"{method} ({args.observed}): AUROC test_seen {pct(a['test_seen'])}, test_unseen "
            f"{pct(a['test_unseen'])}; ASR {pct(summary['asr'])}, PSR {pct(summary['psr'])}; "
            f"{summary['objects']} objects, {summary['seconds_per_object']} s per object (median)"
        )
    if args.method == "all":
        import json

        from mjx_iad.model import checkpoint

        prior = checkpoint.load(args.checkpoint or evaluation.DEFAULT_CHECKPOINT)
        (out / "table.md").write_text(
            evaluation.comparison_table(summaries, prior.card.get("validation", {}))
        )
        (out / "summary.json").write_text(json.dumps(summaries, indent=1, default=float) + "\n")
        evaluation.plot_methods_vs_steps(summaries, out / "auroc_vs_steps.png")
        print(f"wrote {out / 'table.md'}, {out / 'summary.json'}, {out / 'auroc_vs_steps.png'}")
    else:
        print(f"wrote {out / 'summary.json'}, {out / 'scores.csv'}, {out / 'table.md'}")
    return 1 if errors else 0


def _random_asr(ap: argparse.ArgumentParser, args) -> int:
    """The random-interaction ASR report of earlier releases (mjx_iad.evaluation.random_policy)."""
    from converters.urdf2mjcf import convert
    from mjx_iad import evaluation
    from mjx_iad.datagen import procedural_objects
    from mjx_iad.objects.registry import TEST_CATEGORIES

    out = Path(args.out or "runs/eval")
    folders = []
    try:
        for src in args.objects:
            src = Path(src)
            if (src / "model.xml").is_file():
                folders.append(str(src))
            else:
                dst = out / "converted" / (src.stem if src.is_file() else src.name)
                convert(src, dst)
                folders.append(str(dst))
    except InputError as e:
        print(f"evaluate: error: {e}", file=sys.stderr)
        return 2
    procedural = args.procedural if args.procedural is not None else (0 if folders else 10)
    if procedural:
        folders += procedural_objects(out / "objects", procedural, TEST_CATEGORIES, args.seed + 1)
    if not folders:
        ap.error("no objects: give --bench DIR, or --objects / --procedural N for the random-action ASR")
    report = evaluation.random_policy(
        folders, evaluation.RandomPolicyConfig(actions=args.actions, seed=args.seed)
    )
    evaluation.save(report, out)
    print(
        f"random policy: ASR {report['asr']:.3f} over {report['actions']} actions; wrote {out / 'evaluation.json'}, "
        f"{out / 'asr.png'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
