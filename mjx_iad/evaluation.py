"""CPU evaluation in C MuJoCo: the interactive anomaly-detection loop on a benchmark (paper, sections
3.3-3.4 and 4.3), and the random-action ASR report of earlier releases (:func:`random_policy`).

Per test object (a manifest row of :mod:`mjx_iad.benchmark`):

1. **Observe.** A :class:`mjx_iad.execution.Scene` of the (possibly anomalous) object at rest, a fixed
   paper camera drawn per object, the first RGB-D frame and the input cloud S_0 back-projected from it.
2. **Plan and anticipate**, by method:
   - ``ours``: :func:`mjx_iad.anticipation.anticipate` with the motion prior, from S_0 alone (several
     objects' network calls are batched); the plan's per-part masks define the parts;
   - ``oracle-anticipation``: an upper bound on what the benchmark allows. The NORMAL twin (the
     object without its anomaly: regenerated from the manifest's category and seed, or the real
     object's normal row) is simulated in its own C MuJoCo scene with the same camera; each
     ground-truth movable part is driven by a kinematic policy (a visible point of the part whose
     lever, its speed per unit joint motion, lies in the middle of the part's levers; the direction
     of that point's velocity under the joint) to its opening end, ``overshoot_steps`` past it, then
     back to its closing end, at most ``max_steps`` actions per part; the twin's true motions are the
     anticipation;
   - ``random``: the paper's baseline-B action sampler, ``max_steps`` actions per ground-truth part,
     each at a random visible point of the part with a direction uniform on the sphere, anticipated
     with the normal twin as the oracle (so ``random`` vs ``oracle-anticipation`` isolates the policy);
   - ``oracle-actions`` (an ablation): the oracle's actions, each anticipated by the motion prior from
     the test object's cloud rendered just before it (one step at a time, at the cloud point nearest
     the action's), so ``oracle-actions`` vs ``oracle-anticipation`` isolates the prior's
     anticipation and ``ours`` vs ``oracle-actions`` what its planning (part discovery, masks, the
     action choice, the open-loop state) costs.
3. **Execute** the same camera-frame actions on the test object (each from the state the previous one
   left), render after every action (and ``ExecutionConfig.frames_per_action - 1`` times during it).
4. **Observe motion** per action: optical flow + Kabsch/RANSAC (:mod:`mjx_iad.observe.flow`, the fit
   restricted to the part's pixels: its points in S_0 moved by the part's observed motion so far,
   projected into the frame before the action; ``flow_region="moving"`` uses the moving pixels
   instead), or the simulator's true motion of the body the cup held (``observed="true"``, the check
   mode).
5. **Score** (:mod:`mjx_iad.scoring`): per part, the Hausdorff distance between the anticipated and
   the observed trajectory of its points (up to ``trajectory_points`` of them, camera frame); also the
   score relative to the anticipated travel, and the score after 1..T_max steps.
6. **Map to ground-truth parts.** A predicted part (``ours``) belongs to the movable part that most of
   its mask's points show in S_0 (majority vote of the points' body ids, a fixed child counting for
   its movable ancestor); parts voted to a static body are dropped. A ground-truth part examined by
   several predicted parts takes the largest score (its steps add up). A ground-truth part that was
   never examined is reported with ``steps`` 0, ``examined`` false and score 0: nothing anomalous
   was seen, so it ranks as normal (an anomalous part missed this way costs AUROC, as it should).

ASR (paper Table 2) counts every executed action; PSR counts every ground-truth part with a limited
joint: it succeeded if its primary joint reached an end state (fully open or closed) other than the
one it started in at any point of the object's execution (:func:`mjx_iad.scoring.part_success`).
The paper evaluates both on normal objects of the test categories; ``summary.json`` gives them over
the normal objects (``asr``, ``psr``) and over every object (``asr_all``, ``psr_all``).

:func:`random_policy` (``evaluate.py`` without ``--bench``) is the earlier report: the ASR of random
actions (a random movable part, a visible point of it, u uniform on the sphere) from random states.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from converters.errors import InputError, require_choice
from mjx_iad.anticipation import AnticipationConfig
from mjx_iad.baselines import BASELINES, NETWORK_METHODS, BaselineConfig
from mjx_iad.execution import ExecutionConfig
from mjx_iad.observe.flow import FlowConfig

TWIN_METHODS = ("oracle-anticipation", "oracle-actions", "random")  # actions chosen on the normal twin
METHODS = ("ours", *TWIN_METHODS, *BASELINES)  # A-E: mjx_iad.baselines
OBSERVED = ("flow", "true")
SPLITS = ("test_seen", "test_unseen", "all")
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / "motion_prior"


@dataclass(frozen=True)
class LoopConfig:
    method: str = "ours"
    observed: str = "flow"
    seed: int = 0
    anticipation: AnticipationConfig = field(default_factory=AnticipationConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)  # A-E: budget and action sampling
    flow_region: str = "tracked"  # "tracked" (the part's points moved by its observed motion) | "moving"
    # The tracked region's border (execution.region_mask): the part's projected points dilated by a
    # pixel, where a border pixel goes to the nearest visible point of the cloud, the part's or
    # another's ("nearest"), or to the part whatever lies nearer ("dilate", before the fifteenth
    # session: a drawer front a few pixels tall was 40% frame and neighbour). The baselines keep "dilate".
    region_border: str = "nearest"
    # The anticipated motion of each action is one more start of the observed-motion depth refinement:
    # ICP tests the normal hypothesis against the frames, and it is kept unless another start explains
    # frame 1's depth better by FlowConfig.hint_margin (docs/evaluation.md).
    anticipated_start: bool = True
    # An action whose motion the frames cannot measure (flow found too few consistent correspondences
    # on the part's region, and the region is too small for the depth refinement: a flap seen edge-on,
    # a part gone out of view) is observed as "identity" (the part did not move: the evidence of a jam,
    # though nothing was seen) or as its "anticipated" motion (no evidence either way: the step adds
    # nothing to the score, and the tracked region follows the normal motion instead of staying where
    # the part was). "anticipated" needs the action's anticipated motion: ours, the oracle methods and
    # random have one; the baselines do not and keep the identity. Measured in docs/evaluation.md
    # (fourteenth session).
    unmeasured: str = "identity"
    # ours: a predicted part examines the movable part most of its actions held ("held"; the cup's
    # weld body, as D and E map actions; the mask's vote where none held one) or the part most of its
    # predicted mask's S_0 points show ("mask").
    part_map: str = "mask"
    # ours: where a planned action is executed. "planned": at p of the anticipated state S_t (camera
    # frame), the paper's literal replay; "tracked": at the same point of the part (the action's cloud
    # point where the part's examination began) moved by the part's OBSERVED motion so far, so an
    # anticipation that drifts does not send the cup to a spot the part has not moved to. The
    # direction u and the anticipated motion are the plan's either way.
    action_anchor: str = "planned"
    # ours: the state the prior plans the next action on. "predicted": S_{t+1} = the predicted motion
    # applied to the predicted mask, the whole plan made before the object is touched (the paper's
    # long-term anticipation, then execution); "observed": each action runs as soon as it is planned
    # and S_{t+1} moves the mask by the OBSERVED motion (evaluation.ObservedStates), so the prior
    # anticipates every action's normal motion from the state the object is really in.
    state_update: str = "predicted"
    # ours with state_update "observed": the mask the part memory keeps per action. "predicted": the
    # prior's mask; "observed": the prior's mask less the points the frame after the action shows
    # left behind (:func:`left_behind`: still where they were, and not where the observed motion
    # would have taken them), so a mask that spills onto the static body next to a part does not
    # send the part's later actions there, and the next state does not move those points.
    mask_update: str = "predicted"
    # ours: the step masks m_p. "predicted": the prior's (the method); "true": a diagnostic, like
    # observed="true" for the estimator: every planned action's mask is the one a perfect mask head
    # would give, the S_0 points that move with p's part (its own bodies and those of the parts nested
    # in it; for a static p, the static body's points, as the training labels have it), among the points
    # not yet examined. The prior still chooses the actions and anticipates their motion, so the run
    # separates what the masks cost (coverage, the part memory, the anticipated state) from the rest.
    masks: str = "predicted"
    left_behind_tolerance: float = 0.03  # metres: a depth sample agrees with a point within this
    cloud_points: int = 4096  # S_0 size for the twin methods (ours uses the prior's training N)
    trajectory_points: int = 512  # part points whose trajectories are compared (seeded subset)
    # Oracle: points drawn among those whose lever (speed per unit joint motion) lies between these
    # quantiles: a long lever turns a hinge little per 0.18 m action, a very short one needs much torque.
    lever_band: tuple[float, float] = (0.3, 0.7)
    # Twin methods: the state the normal twin starts each part's examination from. "object": the test
    # object's joint values (Scene.match_joints), so that what earlier parts did differently (a
    # range-limited part that rests open, a flap an action moved on the object and not on the twin)
    # does not send the next part's actions, chosen on the twin's frame, to another part of the object;
    # "own": the twin's own state, as it was left by the same actions (before the fifteenth session).
    twin_state: str = "object"
    video: bool = False
    figures: bool = True

    def __post_init__(self):
        require_choice(self.method, METHODS, "--method", "method")
        require_choice(self.observed, OBSERVED, "--observed", "mode")
        require_choice(self.action_anchor, ("planned", "tracked"), "LoopConfig.action_anchor", "anchor")
        require_choice(self.part_map, ("held", "mask"), "LoopConfig.part_map", "mapping")
        require_choice(self.state_update, ("predicted", "observed"), "LoopConfig.state_update", "update")
        require_choice(self.mask_update, ("predicted", "observed"), "LoopConfig.mask_update", "update")
        require_choice(self.masks, ("predicted", "true"), "--masks", "masks")
        if self.masks == "true" and self.method != "ours":
            raise InputError(
                None,
                "--masks",
                "true replaces the motion prior's step masks, which only ours plans with",
                "use --method ours",
            )
        require_choice(self.twin_state, ("object", "own"), "--twin-state", "state")
        require_choice(self.region_border, ("nearest", "dilate"), "--region-border", "border")
        # Options that read an executed action's observation before the next action is planned.
        for active, element, what, instead in (
            (
                self.anticipation.end_state_rule == "observed",
                "AnticipationConfig.end_state_rule",
                "'observed' ends a phase on the executed action's observed motion",
                "end_state_rule 'token'",
            ),
            (
                self.mask_update == "observed",
                "LoopConfig.mask_update",
                "'observed' refines each mask with the frame after its action",
                "mask_update 'predicted'",
            ),
            (
                self.anticipation.probe_radius > 0,
                "AnticipationConfig.probe_radius",
                "a probe radius > 0 ends a part whose first executed action left its point still",
                "probe_radius 0",
            ),
        ):
            if active and self.state_update != "observed":
                raise InputError(
                    None,
                    element,
                    f"{what}, which only state_update 'observed' has before the next action is planned",
                    f"add --state-update observed, or use {instead}",
                )
        if self.state_update == "observed" and self.action_anchor != "planned":
            raise InputError(
                None,
                "LoopConfig.action_anchor",
                "'tracked' has no meaning with state_update 'observed' (the planned point "
                "already follows the observed motion)",
                "use action_anchor 'planned'",
            )
        require_choice(self.flow_region, ("tracked", "moving"), "LoopConfig.flow_region", "region")
        require_choice(self.unmeasured, ("identity", "anticipated"), "--unmeasured", "rule")
        if not self.left_behind_tolerance > 0:
            raise InputError(
                None,
                "LoopConfig.left_behind_tolerance",
                f"must be a positive distance in metres (got {self.left_behind_tolerance})",
                "use e.g. 0.03",
            )

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def object_seed(object_id: str, seed: int) -> int:
    return (zlib.crc32(object_id.encode()) ^ (seed * 2654435761)) & 0x7FFFFFFF


# ---------------------------------------------------------------------------------------------
# Benchmark rows
# ---------------------------------------------------------------------------------------------


def select_rows(
    rows: list[dict], split: str, limit: int | None = None, per_category: int | None = None
) -> list[dict]:
    """The test rows of ``split`` (``all``: both test splits) in manifest order, the first ``limit``;
    with ``per_category``, only the first that many objects of each (split, category): a stratified
    subset that keeps every category in the per-category AUROC mean."""
    require_choice(split, SPLITS, "--split", "split")
    keep = ("test_seen", "test_unseen") if split == "all" else (split,)
    out = [r for r in rows if r.get("split") in keep]
    if per_category is not None:
        seen: dict[tuple, int] = {}
        kept = []
        for r in out:
            key = (r.get("split"), r.get("category"))
            seen[key] = seen.get(key, 0) + 1
            if seen[key] <= per_category:
                kept.append(r)
        out = kept
    return out[:limit] if limit is not None else out


def model_path(bench: Path, row: dict) -> Path:
    """The converted model.xml of a manifest row; InputError naming the file and the fix if missing."""
    rel = row.get("mjcf")
    if not rel:
        raise InputError(
            bench / "manifest.jsonl",
            f"object {row.get('id')}",
            "has no converted model (mjcf is null)",
            "rebuild the benchmark with --convert",
        )
    xml = bench / rel / "model.xml"
    if not xml.is_file():
        raise InputError(xml, None, "missing", "rebuild the benchmark with --convert (or restore the folder)")
    return xml


def twin_model(bench: Path, row: dict, rows_by_id: dict[str, dict], cache: Path) -> Path:
    """model.xml of the NORMAL twin of ``row`` (the row itself if it is normal).

    Procedural objects are regenerated from (category, seed) and converted into ``cache``; a real
    object's twin is its normal row ``pm_<origin>`` of the manifest.
    """
    if not any(p.get("anomaly") for p in row["parts"]):
        return model_path(bench, row)
    if row.get("source") == "partnet":
        normal = rows_by_id.get(f"pm_{row.get('origin')}")
        if normal is None:
            raise InputError(
                bench / "manifest.jsonl",
                f"object {row['id']}",
                "its normal twin is not in the manifest",
                "rebuild the benchmark",
            )
        return model_path(bench, normal)
    from converters.atomic import atomic_folder
    from converters.urdf2mjcf import convert
    from mjx_iad.objects.registry import generate

    out = cache / row["id"]
    if not (out / "mjcf" / "model.xml").is_file():
        with atomic_folder(out) as tmp:
            generate(row["category"], int(row["seed"])).write(tmp / "urdf")
            convert(tmp / "urdf", tmp / "mjcf")
    return out / "mjcf" / "model.xml"


# ---------------------------------------------------------------------------------------------
# One object
# ---------------------------------------------------------------------------------------------


@dataclass
class Prepared:
    row: dict
    scene: object  # execution.Scene of the test object
    cloud: object  # PointCloud S_0
    seed: int
    seconds_prepare: float


def prepare(bench: Path, row: dict, cfg: LoopConfig, num_points: int, camera) -> Prepared:
    from mjx_iad.execution import Scene, sample_view

    t0 = time.perf_counter()
    seed = object_seed(row["id"], cfg.seed)
    xml = model_path(bench, row)
    try:
        scene = Scene(xml, sample_view(row["id"], cfg.seed, camera), camera, cfg.execution)
    except InputError:
        raise
    except Exception as e:  # a broken model file: name it
        raise InputError(
            xml,
            None,
            f"cannot be simulated or rendered ({type(e).__name__}: {e})",
            "rebuild the benchmark with --convert",
        ) from None
    try:
        cloud = scene.cloud(num_points, seed)
    except ValueError as e:
        scene.close()
        raise InputError(xml, None, str(e), "check the object's size and the camera distance") from None
    return Prepared(row, scene, cloud, seed, time.perf_counter() - t0)


def _identity_motion() -> np.ndarray:
    return np.eye(4)


class _Observer:
    """Observed motion per action of one part: flow (tracked region) or the simulator's true motion.

    With several frames per action (``ExecutionConfig.frames_per_action``) the flow motion is the
    product of the motions between consecutive frames, each fitted in the region tracked so far.
    """

    def __init__(self, scene, cfg: LoopConfig, points_c: np.ndarray, others_c: np.ndarray | None = None):
        """``points_c`` (N, 3): the part's points (camera frame) when its examination begins;
        ``others_c`` (M, 3): the cloud's other points then, which keep the tracked region's border off
        the neighbours (``LoopConfig.region_border``); None: the border is dilated."""
        self.scene, self.cfg, self.points = scene, cfg, points_c
        self.others = others_c if cfg.region_border == "nearest" else None
        self.acc = np.eye(4)

    def __call__(self, action, anticipated: np.ndarray | None = None) -> np.ndarray:
        """The action's observed motion (4, 4, camera frame); ``anticipated`` (4, 4): the motion expected
        of a normal part, one more start of the depth refinement (``LoopConfig.anticipated_start``)."""
        from mjx_iad.execution import region_mask
        from mjx_iad.geometry import apply_transform
        from mjx_iad.observe import flow
        from mjx_iad.observe.camera import world_to_camera

        scene, cfg = self.scene, self.cfg
        if action.link is None and not action.detached:  # nothing was held: nothing moved
            motion = _identity_motion()
        elif cfg.observed == "true":
            motion = flow.true_motion(
                scene.model, action.qpos_before, action.qpos_after, action.contact.body, action.frame_before
            ).transform
        else:
            motion = np.eye(4)
            frames = action.frames or [action.frame_before, action.frame_after]
            # The point the cup holds (camera frame) moves at most the pull distance: a gate on
            # gross estimates (FlowConfig.reach_margin), from the robot's command, not the simulator.
            held = world_to_camera(np.asarray(action.contact.position), frames[0].r_wc, frames[0].eye)
            reach = scene.sim.cfg.distance
            hints = ()
            if anticipated is not None and cfg.anticipated_start and len(frames) == 2:
                hints = (("anticipated", np.asarray(anticipated)),)
            measured = []
            for before, after in zip(frames[:-1], frames[1:], strict=True):
                mask = None
                if cfg.flow_region == "tracked":
                    acc = motion @ self.acc
                    mask = region_mask(
                        apply_transform(acc, self.points),
                        before,
                        scene.camera,
                        dilate=1,
                        others_c=self.others,
                        tolerance=cfg.left_behind_tolerance,
                    )
                anchor = apply_transform(motion, held)
                estimate = flow.observed_motion(
                    before, after, scene.camera, mask, cfg.flow, anchor, reach, hints
                )
                measured.append(estimate.moved or mask is None)  # no region: not moving is a measurement
                motion = estimate.transform @ motion
            # With several frame pairs, the action counts as measured if any pair was (the others add
            # the identity); the anticipated motion covers the whole action, so it stands in only where
            # no pair measured.
            action.measured = any(measured)
            if cfg.unmeasured == "anticipated" and anticipated is not None and not action.measured:
                motion = np.asarray(anticipated, np.float64)
        self.acc = motion @ self.acc
        return motion


def _subset(points: np.ndarray, n: int, seed: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.sort(np.random.default_rng(seed).choice(len(points), n, replace=False))]


def _score_part(points: np.ndarray, anticipated: np.ndarray, observed: np.ndarray, max_steps: int) -> dict:
    from mjx_iad import scoring

    by_steps = scoring.scores_by_steps(points, anticipated, observed, max_steps)
    rel = scoring.trajectory_score(points, anticipated, observed, relative=True)
    return {"score": float(by_steps[-1]), "score_relative": float(rel), "score_by_steps": by_steps.tolist()}


def _link_of_body(scene, body_index: np.ndarray) -> list[str | None]:
    """Movable-part link per cloud body index (MuJoCo id - 1); None for static bodies and background."""
    out = []
    for b in body_index:
        part = scene.part_of_body[int(b) + 1] if 0 <= int(b) + 1 < len(scene.part_of_body) else -1
        out.append(scene.model.body(int(part)).name if part > 0 else None)
    return out


def link_counts(scene, body_index: np.ndarray) -> dict[str, int]:
    """Cloud points per movable-part link of these cloud body indices; static bodies under "" (JSON keys)."""
    from collections import Counter

    return dict(sorted(Counter(x or "" for x in _link_of_body(scene, body_index)).items()))


def parts_moving_with(scene, body_index: np.ndarray) -> tuple[np.ndarray, list[frozenset]]:
    """Per cloud point (its body index, MuJoCo id - 1): its own movable part (MuJoCo body id, -1 for
    static bodies and background), and every part whose motion moves it (its own and those it is nested
    in; empty when static)."""
    from mjx_iad.sim import tree

    model = scene.model
    chains: dict[int, frozenset] = {}
    own, out = [], []
    for b in body_index:
        body = int(b) + 1
        body = body if 0 < body < model.nbody else 0
        if body not in chains:
            parts = (int(scene.part_of_body[a]) for a in tree.ancestors(model, body))
            chains[body] = frozenset(p for p in parts if p > 0)
        own.append(int(scene.part_of_body[body]) if body > 0 else -1)
        out.append(chains[body])
    return np.asarray(own, np.int64), out


def true_step_mask(
    own: np.ndarray, moves_with: list[frozenset], point: int, allowed: np.ndarray
) -> np.ndarray:
    """(N,) bool: what a perfect mask head predicts for an action at cloud point ``point`` (LoopConfig
    masks "true"): the points that p's part's motion moves (for a static p, the static points, as the
    training labels have it), among ``allowed`` (N,) bool, and p itself. ``own``, ``moves_with``:
    :func:`parts_moving_with` of the cloud."""
    part = int(own[point])
    if part > 0:
        mask = np.fromiter((part in c for c in moves_with), bool, len(moves_with))
    else:
        mask = np.fromiter((not c for c in moves_with), bool, len(moves_with))
    mask &= np.asarray(allowed, bool)
    mask[point] = True
    return mask


def _majority(counts: dict[str, int]) -> str | None:
    """The link of :func:`link_counts` with the most points (the first in sorted order on a tie; None:
    no points, or a static majority)."""
    return (max(counts, key=counts.get) or None) if counts else None


def majority_link(scene, body_index: np.ndarray) -> str | None:
    """The movable part most of these cloud points show (None if most are static)."""
    return _majority(link_counts(scene, body_index))


def held_link(held: list[str | None]) -> str | None:
    """The movable link most of a part's actions held (None: none held one); ties go to the first held."""
    from collections import Counter

    counts = Counter(x for x in held if x is not None)
    if not counts:
        return None
    best = max(counts.values())
    return next(x for x in held if x is not None and counts[x] == best)


def run_ours(prep: Prepared, plan, cfg: LoopConfig, executed: list[list[tuple]] | None = None):
    """Execute a plan on the test object: per predicted part its scores, link and actions.

    ``executed``: per part, (action, observed motion) per step, already run by the
    ``state_update="observed"`` loop (:class:`ObservedStates`); else the plan is executed here, each
    action starting where the last one left the object.
    """
    from mjx_iad.geometry import apply_transform

    scene, cloud = prep.scene, prep.cloud
    body = np.asarray(cloud.body)
    parts, actions = [], []
    for index, part in enumerate(plan.parts):
        mask_links = link_counts(scene, body[part.mask])
        link = _majority(mask_links)
        points = _subset(part.start_xyz[part.mask], cfg.trajectory_points, prep.seed)
        if executed is None:
            observer, pairs = _Observer(scene, cfg, points, part.start_xyz[~part.mask]), []
            for step in part.steps:
                position = step.position
                if cfg.action_anchor == "tracked":
                    position = apply_transform(observer.acc, part.start_xyz[step.cloud_index])
                action = scene.act(position, step.direction)
                pairs.append((action, observer(action, step.transform)))
        else:
            pairs = executed[index]
        done = [a for a, _ in pairs]
        observed = np.stack([m for _, m in pairs])  # (T, 4, 4)
        anticipated = np.stack([s.transform for s in part.steps])  # (T, 4, 4)
        if cfg.part_map == "held":
            link = held_link([a.link for a in done]) or link
        actions.extend(_action_record(a, link, s.phase, s) for a, s in zip(done, part.steps, strict=True))
        rec = {
            "link": link,
            "steps": len(part.steps),
            "phases": [s.phase for s in part.steps],
            "mask_points": int(part.mask.sum()),
            "mask_links": mask_links,
            "trajectory": _trajectory_record(points, anticipated, observed),
        }
        rec.update(_score_part(points, anticipated, observed, cfg.anticipation.max_steps))
        parts.append(rec)
    return parts, actions


def left_behind(
    points_c: np.ndarray, motion: np.ndarray, frame_after, camera, tolerance: float
) -> np.ndarray:
    """(N,) bool: points the frame after an action shows where they were and not where ``motion`` took them.

    points_c (N, 3) camera frame, before the action; motion (4, 4) the action's observed motion
    (camera frame); frame_after its rendered frame (depth: camera z, metres). A point agrees with the
    frame at q when the object pixel q projects to has depth within ``tolerance`` of q's z. A point
    is left behind when it agrees at its own position, does not agree at its moved position, and
    the motion moved it by more than ``tolerance``: a static point inside the mask of a part that
    moved. A surface moving within its own plane (a drawer front sliding sideways) agrees at both
    and stays in the mask; a point the moved part now hides agrees at neither and stays too.
    """
    from mjx_iad.execution import shown_at
    from mjx_iad.geometry import apply_transform

    moved = apply_transform(motion, points_c)  # (N, 3)
    here = shown_at(points_c, frame_after, camera, tolerance)  # (N,) it agrees where it was
    there = shown_at(moved, frame_after, camera, tolerance)  # (N,) and where the motion took it
    shift = np.linalg.norm(moved - points_c, axis=-1)
    return here & ~there & (shift > tolerance)


class ObservedStates:
    """``state_update="observed"``: execute each planned action as soon as it is chosen, and give the
    planner the observed next state instead of the imagined one.

    The planner still anticipates every action's normal motion with the prior before the action runs
    (that is what gets compared), but on the state the object is really in: S_{t+1} is S_t with the
    predicted mask's points moved by the action's OBSERVED motion (flow + ICP in the mask's pixels, or
    the true motion with ``observed="true"``), so an anticipation error does not compound over a part's
    steps and the next action is planned where the part is. Records (action, observed motion) per step
    in plan order; :meth:`by_part` splits them by the plan's parts.
    """

    def __init__(self, prep: Prepared, cfg: LoopConfig):
        self.prep, self.cfg = prep, cfg
        self.pairs: list[tuple] = []
        # The objects of a batch are planned together: a failure while executing one object's action
        # is kept here (and reported for that object alone), and its plan runs on without executing.
        self.error: str | None = None

    def __call__(self, advance) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        """Execute ``advance`` (anticipation.Advance); the next state (xyz', normal'), whether the
        action left its point still (observed displacement of p below ``still_distance``) and the
        mask the part memory keeps (``LoopConfig.mask_update``)."""
        from mjx_iad.anticipation import move_part
        from mjx_iad.geometry import apply_transform

        if self.error is not None:
            return advance.xyz, advance.normal, True, advance.mask
        try:
            action = self.prep.scene.act(advance.position, advance.direction)
            region = _subset(advance.xyz[advance.mask], self.cfg.trajectory_points, self.prep.seed)
            others = advance.xyz[~advance.mask]
            motion = _Observer(self.prep.scene, self.cfg, region, others)(action, advance.transform)
        except Exception as e:  # noqa: BLE001 (any failure of this object's simulation or rendering)
            self.error = f"executing an action failed ({type(e).__name__}: {e})"
            return advance.xyz, advance.normal, True, advance.mask
        self.pairs.append((action, motion))
        shift = float(np.linalg.norm(apply_transform(motion, advance.position) - advance.position))
        still = shift < self.cfg.anticipation.still_distance
        mask = advance.mask
        if self.cfg.mask_update == "observed":
            behind = np.zeros_like(mask)
            behind[mask] = left_behind(
                advance.xyz[mask],
                motion,
                action.frame_after,
                self.prep.scene.camera,
                self.cfg.left_behind_tolerance,
            )
            behind[advance.point] = False  # the action point stays in its part's mask
            mask = mask & ~behind
        return (*move_part(motion, advance.xyz, advance.normal, mask, xp=np), still, mask)

    def by_part(self, plan) -> list[list[tuple]]:
        out, start = [], 0
        for part in plan.parts:
            out.append(self.pairs[start : start + len(part.steps)])
            start += len(part.steps)
        if start != len(self.pairs):
            raise RuntimeError(f"{len(self.pairs)} actions executed for {start} planned steps")
        return out


class TrueMasks:
    """``LoopConfig.masks="true"``: the anticipation's feedback hook that replaces each planned action's
    predicted mask with :func:`true_step_mask`, then hands the action on to ``then`` (the observed-state
    hook) or, planning on predicted states, moves the true mask by the predicted motion."""

    def __init__(self, prepared: list[Prepared], then=None):
        self.truth = [parts_moving_with(p.scene, np.asarray(p.cloud.body)) for p in prepared]
        self.then = then

    def __call__(self, i: int, advance) -> tuple[np.ndarray, np.ndarray, bool | None, np.ndarray]:
        from mjx_iad.anticipation import move_part

        mask = true_step_mask(*self.truth[i], advance.point, advance.allowed)
        advance = dataclasses.replace(advance, mask=mask)
        if self.then is not None:
            return self.then(i, advance)
        return (*move_part(advance.transform, advance.xyz, advance.normal, mask, xp=np), None, mask)


def _action_record(action, target: str | None, phase: str, step=None) -> dict:
    """What one executed action did (world frame); with the plan's step, what was anticipated (camera frame)."""
    rec = {
        "target": target,
        "phase": phase,
        "link": action.link,
        "success": bool(action.success),
        "detached": bool(action.detached),
        "displacement": float(action.displacement),
        "end_state": bool(action.end_state),
        "void": action.contact.pixel is None,
        "position_w": np.round(action.contact.position, 5).tolist(),
        "direction_w": np.round(action.direction, 5).tolist(),
        "planned_position_c": np.round(action.planned_position, 5).tolist(),
        "measured": action.measured,
    }
    if step is not None:
        from mjx_iad.anticipation import alignment

        rec.update(
            confidence=step.confidence,
            end_probability=step.end_probability,
            movability=step.movability,
            # the anticipated displacement of p (metres) and its cos to the pull (camera frame)
            anticipated_displacement=float(np.linalg.norm(step.local_translation)),
            alignment=float(alignment(step.direction, step.local_translation)),
            success_probability=step.success,  # the success head's (1 for a prior without one)
            candidates_kept=step.candidates_kept,
            clusters=step.clusters,
        )
    return rec


def _trajectory_record(points: np.ndarray, anticipated: np.ndarray, observed: np.ndarray) -> dict:
    """The part's centroid under the anticipated and observed motions (camera frame), for figures."""
    from mjx_iad import scoring

    c = points.mean(axis=0, keepdims=True)
    a = scoring.trajectory(c, anticipated)[:, 0]
    o = scoring.trajectory(c, observed)[:, 0]
    return {
        "start": c[0].round(5).tolist(),
        "anticipated": a.round(5).tolist(),
        "observed": o.round(5).tolist(),
    }


# -- the twin-based methods --------------------------------------------------------------------


def _part_pixels(scene, frame, body: int) -> np.ndarray:
    """(K, 2) (row, col) of ``frame``'s pixels showing ``body`` or a body moving with it."""
    shows = np.zeros(scene.model.nbody + 1, bool)
    shows[:-1] = scene.part_of_body == body
    return np.argwhere(shows[frame.body])


def lever_band(lever: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    """Indices of the points whose lever (K,) (metres per unit joint velocity) lies within the quantile
    ``band``; never empty: with few points the interpolated quantiles can fall between all of them,
    and then every point is kept (a part showing a few pixels has no band to prefer)."""
    lo, hi = np.quantile(lever, band)
    good = np.flatnonzero((lever >= lo - 1e-12) & (lever <= hi + 1e-12))
    return good if len(good) else np.arange(len(lever))


def _kinematic_action(twin, body: int, sign: float, rng: np.random.Generator, cfg: LoopConfig):
    """Oracle action on the twin's current frame: (p camera, u camera) or None if the part is not visible."""
    import mujoco

    from mjx_iad.observe.depth import backproject

    pix = _part_pixels(twin, twin.frame, body)
    if len(pix) == 0:
        return None
    pts_c = backproject(twin.frame.depth, twin.camera)[pix[:, 0], pix[:, 1]]  # (K, 3)
    pts_w = pts_c @ twin.r_wc.T + twin.eye
    m, d = twin.model, twin.data
    twin._kinematics(twin.qpos)
    mujoco.mj_comPos(m, d)
    j = twin.primary_joint(body)
    dof = m.jnt_dofadr[j]
    jac = np.zeros((3, m.nv))
    vel = np.empty((len(pts_w), 3))
    for i, p in enumerate(pts_w):
        mujoco.mj_jac(m, d, jac, None, p, body)
        vel[i] = jac[:, dof]
    lever = np.linalg.norm(vel, axis=1)
    good = lever_band(lever, cfg.lever_band)
    if lever[good].max() < 1e-9:
        return None
    k = int(rng.choice(good))
    u_w = sign * vel[k] / lever[k]
    return pts_c[k], u_w @ twin.r_wc


def _random_action(twin, body: int | None, rng: np.random.Generator):
    """A random visible pixel of ``body``'s part (None: of the whole object) and u uniform on the sphere."""
    from mjx_iad.observe.depth import backproject

    frame = twin.frame
    if body is None:
        pix = np.argwhere(np.isfinite(frame.depth) & (frame.body >= 0))
    else:
        pix = _part_pixels(twin, frame, body)
    if len(pix) == 0:
        return None
    r, c = pix[rng.integers(len(pix))]
    u = rng.normal(size=3)
    return backproject(twin.frame.depth, twin.camera)[r, c], u / np.linalg.norm(u)


def _opening_sign(twin, body: int) -> float:
    """+1 if the part opens towards larger joint values from where it is (the farther end of its range)."""
    (lo, hi), limited = twin.joint_range(body)
    if not limited:
        return 1.0
    q = twin.joint_value(body)
    return 1.0 if hi - q >= q - lo else -1.0


def run_twin(prep: Prepared, twin, cfg: LoopConfig, nets=None) -> tuple[list[dict], list]:
    """Oracle / random: actions chosen on the normal twin, anticipated by simulating it, executed on the
    object. ``oracle-actions``: the oracle's actions, each anticipated by the motion prior (``nets``, a
    :class:`mjx_iad.baselines.Networks`) from the object's cloud rendered just before it."""
    scene, cloud = prep.scene, prep.cloud
    rng = np.random.default_rng(prep.seed)
    links = _link_of_body(scene, np.asarray(cloud.body))
    parts, actions = [], []
    tol = cfg.anticipation
    from mjx_iad.sim.outcome import OutcomeConfig

    end_tol = OutcomeConfig().end_state_tolerance
    for row_part in prep.row["parts"]:
        link = row_part["link"]
        try:
            body_t, body_s = twin.model.body(link).id, scene.model.body(link).id
        except KeyError:
            continue
        del body_s
        mask = np.array([x == link for x in links])
        if not mask.any():
            continue  # not visible in S_0: not examined
        points = _subset(np.asarray(cloud.xyz)[mask].astype(np.float64), cfg.trajectory_points, prep.seed)
        observer = _Observer(scene, cfg, points, np.asarray(cloud.xyz)[~mask].astype(np.float64))
        anticipated, observed, phases = [], [], []
        if cfg.twin_state == "object":
            twin.match_joints(scene)
        phase, sign, overshoots = "forward", _opening_sign(twin, body_t), 0
        (lo, hi), limited = twin.joint_range(body_t)
        span = (hi - lo) if limited else 2 * np.pi
        while len(anticipated) < tol.max_steps:
            if cfg.method == "random":
                act = _random_action(twin, body_t, rng)
            else:
                act = _kinematic_action(twin, body_t, sign, rng, cfg)
            if act is None:
                break
            p_c, u_c = act
            twin_action = twin.act(p_c, u_c, keep_frames=False)
            if cfg.method == "oracle-actions":
                step_seed = prep.seed + 7919 * (len(actions) + 1)
                anticipated.append(nets.anticipate_at(scene, p_c, u_c, step_seed)[0])
            else:
                anticipated.append(twin_action.true_motion[link] if twin_action.link else np.eye(4))
            action = scene.act(p_c, u_c)
            observed.append(observer(action, anticipated[-1]))
            actions.append(_action_record(action, link, phase))
            phases.append(phase)
            if cfg.method == "random":
                continue
            q = twin.joint_value(body_t)
            at_end = limited and (
                (sign > 0 and hi - q <= end_tol * span) or (sign < 0 and q - lo <= end_tol * span)
            )
            stalled = twin_action.displacement < 1e-3
            if phase == "forward" and (at_end or stalled):
                if tol.overshoot_steps:
                    phase = "overshoot"
                elif tol.reversal:
                    phase, sign = "reverse", -sign
                else:
                    break
            elif phase == "overshoot":
                overshoots += 1
                if overshoots >= tol.overshoot_steps:
                    if not tol.reversal:
                        break
                    phase, sign = "reverse", -sign
            elif phase == "reverse" and (at_end or stalled):
                break
        if not anticipated:
            continue
        rec = {
            "link": link,
            "steps": len(anticipated),
            "phases": phases,
            "mask_points": int(mask.sum()),
            "mask_links": {link: int(mask.sum())},
            "trajectory": _trajectory_record(points, np.stack(anticipated), np.stack(observed)),
        }
        rec.update(_score_part(points, np.stack(anticipated), np.stack(observed), tol.max_steps))
        parts.append(rec)
    return parts, actions


# -- results ----------------------------------------------------------------------------------


def part_rows(prep: Prepared, parts: list[dict], psr_by_link: dict[str, float], max_steps: int) -> list[dict]:
    """One row per ground-truth movable part of the manifest (see the module doc for the mapping)."""
    row = prep.row
    out = []
    for p in row["parts"]:
        mine = [q for q in parts if q["link"] == p["link"]]
        an = p.get("anomaly")
        rec = {
            "part": p["link"],
            "label": int(an is not None),
            "anomaly_type": an["type"] if an else "",
            "severity": an["severity"] if an else None,
            "examined": bool(mine),
            "steps": int(sum(q["steps"] for q in mine)),
            "psr": psr_by_link.get(p["link"], float("nan")),
        }
        if mine:
            rec["score"] = max(q["score"] for q in mine)
            rec["score_relative"] = max(q["score_relative"] for q in mine)
            rec["score_by_steps"] = np.max(np.stack([q["score_by_steps"] for q in mine]), axis=0).tolist()
        else:
            rec["score"], rec["score_relative"], rec["score_by_steps"] = 0.0, 0.0, [0.0] * max_steps
        out.append(rec)
    return out


def _psr(scene, trace: list[np.ndarray], links: list[str]) -> dict[str, float]:
    from mjx_iad import scoring

    out = {}
    for link in links:
        try:
            body = scene.model.body(link).id
        except KeyError:
            continue
        (lo, hi), limited = scene.joint_range(body)
        q = [scene.joint_value(body, qpos) for qpos in trace]
        out[link] = scoring.part_success(np.array(q), np.array([lo, hi]), limited)
    return out


def finish(
    prep: Prepared, parts: list[dict], actions: list, trace: list[np.ndarray], cfg: LoopConfig, extra: dict
) -> dict:
    row = prep.row
    psr = _psr(prep.scene, trace, [p["link"] for p in row["parts"]])
    seconds = prep.seconds_prepare + extra.get("seconds_anticipation", 0.0) + extra["seconds_execution"]
    return {
        "id": row["id"],
        "category": row["category"],
        "split": row["split"],
        "method": cfg.method,
        "observed": cfg.observed,
        "seconds": seconds,
        "seconds_prepare": prep.seconds_prepare,
        "view": [prep.scene.azimuth, prep.scene.altitude],
        "cloud_links": link_counts(prep.scene, np.asarray(prep.cloud.body)),
        "parts": part_rows(prep, parts, psr, cfg.anticipation.max_steps),
        "predicted_parts": parts,
        "actions": actions,
        **extra,
    }


def evaluate_objects(
    bench: Path,
    rows: list[dict],
    cfg: LoopConfig,
    prior=None,
    rows_by_id=None,
    cache: Path | None = None,
    out: Path | None = None,
) -> list[dict]:
    """Evaluate ``rows`` (anticipation batched over them for ``ours``); one result dict per row.

    A row that fails (missing or broken files) gives ``{"id", "error"}`` and the others go on.
    """
    from mjx_iad import anticipation
    from mjx_iad.execution import Scene
    from mjx_iad.observe.camera import CameraConfig

    rows_by_id = rows_by_id or {r["id"]: r for r in rows}
    cache = cache or (out / "twins" if out else Path(".twins"))
    if cfg.method in NETWORK_METHODS:
        camera, num_points = CameraConfig(), cfg.cloud_points
    elif prior is not None:
        camera = prior.engine_config.camera
        num_points = prior.num_points
    else:
        camera, num_points = CameraConfig(), cfg.cloud_points
    results: dict[str, dict] = {}
    prepared: list[Prepared] = []
    for row in rows:
        try:
            prepared.append(prepare(bench, row, cfg, num_points, camera))
        except InputError as e:
            results[row["id"]] = {"id": row["id"], "error": str(e)}
    plans, plan_share, live = [], 0.0, None
    if cfg.method == "ours" and prepared:
        t = time.perf_counter()
        clouds = [{"xyz": p.cloud.xyz, "rgb": p.cloud.rgb, "normal": p.cloud.normal} for p in prepared]
        feedback = None
        if cfg.state_update == "observed":
            live = [ObservedStates(p, cfg) for p in prepared]
            feedback = lambda i, advance: live[i](advance)  # noqa: E731
        if cfg.masks == "true":
            feedback = TrueMasks(prepared, feedback)
        plans = anticipation.anticipate(prior, clouds, [p.seed for p in prepared], feedback=feedback)
        # The batched planning (with the execution, for state_update="observed"), shared out.
        plan_share = (time.perf_counter() - t) / len(prepared)
    for i, prep in enumerate(prepared):
        t_exec = time.perf_counter()
        twin = None
        try:
            if cfg.method == "ours":
                plan = plans[i]
                if live and live[i].error is not None:
                    raise InputError(None, prep.row["id"], live[i].error, "check the object's model file")
                parts, actions = run_ours(prep, plan, cfg, live[i].by_part(plan) if live else None)
                extra = {
                    "stop_reason": plan.stop_reason,
                    "scoring_calls": plan.scoring_calls,
                    "probes": plan.probes,
                }
            elif cfg.method in BASELINES:
                from mjx_iad.baselines import run_baseline

                parts, actions = run_baseline(prep, cfg, prior, cfg.baseline)
                extra = {}
            else:
                xml = twin_model(bench, prep.row, rows_by_id, cache)
                twin = Scene(
                    xml,
                    (prep.scene.azimuth, prep.scene.altitude),
                    prep.scene.camera,
                    cfg.execution,
                    center=prep.scene.center,  # the object's camera, not one about the twin's own centre
                )
                parts, actions = run_twin(prep, twin, cfg, prior)
                extra = {}
            extra["seconds_anticipation"] = plan_share
            extra["seconds_execution"] = time.perf_counter() - t_exec
            res = finish(prep, parts, actions, prep.scene.qpos_history, cfg, extra)
            if out is not None:
                if cfg.figures:
                    draw_object(
                        res,
                        prep.scene.rgb_history[0],
                        prep.scene.camera,
                        out / "figures" / f"{res['id']}.png",
                    )
                if cfg.video:
                    write_video(prep.scene.rgb_history, out / "videos" / f"{res['id']}.mp4")
            results[prep.row["id"]] = res
        except InputError as e:
            results[prep.row["id"]] = {"id": prep.row["id"], "error": str(e)}
        finally:
            prep.scene.close()
            if twin is not None:
                twin.close()
    return [results[r["id"]] for r in rows]


# ---------------------------------------------------------------------------------------------
# Figures and video
# ---------------------------------------------------------------------------------------------


def draw_object(result: dict, rgb: np.ndarray, camera, path: Path) -> None:
    """Paper Fig. 4: anticipated (cyan) vs observed (red) trajectories of each part over the first frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_iad.execution import project_points

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = rgb.shape[:2]
    fig, ax = plt.subplots(figsize=(w / 50, h / 50), dpi=100)
    ax.imshow(rgb)
    labels = {p["part"]: p for p in result["parts"]}
    for part in result["predicted_parts"]:
        tr = part["trajectory"]
        for key, colour in (("anticipated", "cyan"), ("observed", "red")):
            pts = np.array([tr["start"]] + tr[key])
            uv = project_points(pts, camera)
            ax.plot(uv[:, 0], uv[:, 1], "-o", color=colour, ms=2, lw=1.5)
        gt = labels.get(part["link"])
        tag = f"{part['link']} {'A' if gt and gt['label'] else 'N'} {part['score']:.3f}"
        uv0 = project_points(np.array([tr["start"]]), camera)[0]
        ax.text(uv0[0], uv0[1], tag, color="yellow", fontsize=6)
    ax.set_title(f"{result['id']} ({result['method']}): cyan anticipated, red observed", fontsize=7)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_video(frames: list[np.ndarray], path: Path, fps: float = 2.0) -> None:
    """MP4 (mp4v) of the RGB frames: before the first action and after each action."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    try:
        for f in frames:
            writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
    finally:
        writer.release()


# ---------------------------------------------------------------------------------------------
# The benchmark run: workers, resume, aggregation
# ---------------------------------------------------------------------------------------------


def _atomic_write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def result_path(out: Path, object_id: str) -> Path:
    return out / "objects" / f"{object_id}.json"


def load_result(out: Path, object_id: str) -> dict | None:
    path = result_path(out, object_id)
    if not path.is_file():
        return None
    try:
        res = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None  # a torn file from a kill: recompute
    return res if "parts" in res else None


_WORKER: dict = {}


def compilation_cache_dir() -> Path:
    """JAX's persistent compilation cache (``$MJX_IAD_CACHE/jax``, default ~/.cache/mjx_iad/jax): a worker
    that finds the scoring functions compiled starts in seconds instead of a minute."""
    return Path(os.environ.get("MJX_IAD_CACHE", Path.home() / ".cache" / "mjx_iad")) / "jax"


def _init_worker(
    bench: str, cfg_json: str, checkpoint: str | None, out: str, threads: int | None, nets_json: str = "{}"
) -> None:
    if threads:  # a pool's worker (the single-process path passes None): it exits with evaluate.py
        from mjx_iad.workers import exit_with_parent

        exit_with_parent()
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false "
            "intra_op_parallelism_threads=1"
        ).strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    from mjx_iad.anticipation import Prior

    cfg = config_from_json(cfg_json)
    _WORKER.update(
        bench=Path(bench),
        cfg=cfg,
        out=Path(out),
        prior=Prior.load(checkpoint, cfg.anticipation) if cfg.method == "ours" else None,
    )
    if cfg.method in NETWORK_METHODS:
        from mjx_iad.baselines import Networks

        _WORKER["prior"] = Networks(cfg.method, json.loads(nets_json))
    from mjx_iad.benchmark import read_manifest

    _WORKER["rows_by_id"] = {r["id"]: r for r in read_manifest(bench)}


def _work(rows: list[dict]) -> list[dict]:
    w = _WORKER
    results = evaluate_objects(
        w["bench"], rows, w["cfg"], w["prior"], w["rows_by_id"], w["out"] / "twins", w["out"]
    )
    for res in results:
        if "error" not in res:
            _atomic_write(result_path(w["out"], res["id"]), json.dumps(res, default=float) + "\n")
    return results


def config_from_json(text: str) -> LoopConfig:
    from mjx_iad.model.checkpoint import config_from_dict

    return config_from_dict(LoopConfig, json.loads(text))


def _with_defaults(config: dict, defaults: dict) -> dict:
    """``config`` (a run.json's, as JSON) with the keys it lacks taken from ``defaults``, nested dicts too."""
    out = dict(config)
    for key, value in defaults.items():
        if key not in out:
            out[key] = value
        elif isinstance(value, dict) and isinstance(out[key], dict):
            out[key] = _with_defaults(out[key], value)
    return out


def run_benchmark(
    bench: str | Path,
    out: str | Path,
    cfg: LoopConfig,
    checkpoint: str | Path | None = None,
    split: str = "all",
    limit: int | None = None,
    workers: int = 1,
    batch: int = 1,
    progress: bool = True,
    log=print,
    networks: dict[str, str] | None = None,
    per_category: int | None = None,
) -> dict:
    """Evaluate a benchmark into ``out`` (resumable); returns the summary (also written to OUT/summary.json)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from mjx_iad.benchmark import read_manifest

    bench, out = Path(bench), Path(out)
    rows = select_rows(read_manifest(bench), split, limit, per_category)
    if not rows:
        raise InputError(
            bench / "manifest.jsonl",
            None,
            f"no test objects in split '{split}'",
            "build the benchmark with test splits or pick another --split",
        )
    ckpt = None
    if cfg.method == "ours":
        ckpt = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        from mjx_iad.model import checkpoint as checkpoint_module

        checkpoint_module.load(ckpt)  # fail early, with the bundle's own message, if it is missing or broken
    nets = {}
    if cfg.method in NETWORK_METHODS:
        from mjx_iad.baselines import Networks

        if checkpoint:  # the motion prior of E and oracle-actions (evaluate.py --checkpoint)
            networks = {**(networks or {}), "motion_prior": str(checkpoint)}
        nets = Networks(cfg.method, networks).paths  # fail early on a missing or wrong bundle
    run = {
        "config": cfg.to_dict(),
        "checkpoint": str(ckpt.resolve()) if ckpt else (json.dumps(nets, sort_keys=True) if nets else None),
        "bench": str(bench.resolve()),
    }
    run_file = out / "run.json"
    # Compare as JSON (tuples read back as lists); output-only switches do not change results.
    keyed = {k: v for k, v in json.loads(json.dumps(run["config"])).items() if k not in ("video", "figures")}
    if run_file.is_file():
        old = json.loads(run_file.read_text())
        # A setting added after OUT was written reads as its default, the behaviour OUT was made with.
        old["config"] = _with_defaults(old["config"], json.loads(json.dumps(LoopConfig().to_dict())))
        if {k: v for k, v in old["config"].items() if k not in ("video", "figures")} != keyed or old.get(
            "checkpoint"
        ) != run["checkpoint"]:
            raise InputError(
                run_file,
                None,
                "OUT holds results of another configuration (method, observed mode, "
                "checkpoint or settings differ)",
                "pass a new --out, or delete OUT to start over",
            )
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(run_file, json.dumps(run, indent=1, default=str) + "\n")
    todo = [r for r in rows if load_result(out, r["id"]) is None]
    log(
        f"{len(rows)} objects, {len(rows) - len(todo)} already done, {len(todo)} to evaluate ({cfg.method}, "
        f"observed {cfg.observed}, {workers} worker(s))"
    )
    errors: dict[str, str] = {}
    if todo:
        chunks = [todo[i : i + batch] for i in range(0, len(todo), batch)]
        args = (
            str(bench),
            json.dumps(cfg.to_dict()),
            str(ckpt) if ckpt else None,
            str(out),
            1 if workers > 1 else None,
            json.dumps(nets),
        )
        bar = _progress(len(todo), progress)
        if workers <= 1:
            _init_worker(*args)
            for chunk in chunks:
                for res in _work(chunk):
                    _note(res, errors, bar, log)
        else:
            with ProcessPoolExecutor(
                workers, mp_context=get_context("spawn"), initializer=_init_worker, initargs=args
            ) as ex:
                from concurrent.futures import as_completed

                for fut in as_completed([ex.submit(_work, c) for c in chunks]):
                    for res in fut.result():
                        _note(res, errors, bar, log)
        bar.close()
    results = [r for r in (load_result(out, row["id"]) for row in rows) if r is not None]
    _atomic_write(out / "errors.json", json.dumps(errors, indent=1) + "\n")
    summary = aggregate(results, cfg, errors)
    write_outputs(out, results, summary)
    return summary


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="obj", desc="evaluate", dynamic_ncols=True)


def _note(res: dict, errors: dict, bar, log) -> None:
    if "error" in res:
        errors[res["id"]] = res["error"]
        import sys

        print(f"evaluate: error: {res['id']}: {res['error']}", file=sys.stderr)
    bar.update(1)


# ---------------------------------------------------------------------------------------------
# Aggregation
# ---------------------------------------------------------------------------------------------

CSV_COLUMNS = (
    "object_id",
    "category",
    "split",
    "part",
    "anomaly_type",
    "severity",
    "label",
    "score",
    "steps",
)


def score_table(results: list[dict]) -> list[dict]:
    rows = []
    for res in results:
        for p in res["parts"]:
            rows.append(
                {
                    "object_id": res["id"],
                    "category": res["category"],
                    "split": res["split"],
                    "part": p["part"],
                    "anomaly_type": p["anomaly_type"],
                    "severity": p["severity"],
                    "label": p["label"],
                    "score": p["score"],
                    "steps": p["steps"],
                    "score_relative": p["score_relative"],
                    "score_by_steps": p["score_by_steps"],
                    "examined": p["examined"],
                    "psr": p["psr"],
                }
            )
    return rows


def _percent(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else round(100.0 * x, 2)


def aggregate(results: list[dict], cfg: LoopConfig, errors: dict | None = None) -> dict:
    """summary.json: AUROC (percent) per split (mean over categories), per category, type and severity."""
    import warnings

    from mjx_iad import scoring

    rows = score_table(results)
    out: dict = {
        "method": cfg.method,
        "observed": cfg.observed,
        "objects": len(results),
        "errors": len(errors or {}),
        "parts": len(rows),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        per_split, per_cat, pooled, relative, by_steps, ceiling = {}, {}, {}, {}, {}, {}
        for split in ("test_seen", "test_unseen"):
            sel = [r for r in rows if r["split"] == split]
            if not sel:
                continue
            y = [r["label"] for r in sel]
            cats = scoring.grouped_auroc(y, [r["score"] for r in sel], [r["category"] for r in sel])
            per_cat.update({c: _percent(v) for c, v in cats.items()})
            per_split[split] = _percent(scoring.mean_auroc(cats))
            pooled[split] = _percent(scoring.auroc(y, [r["score"] for r in sel]))
            rel = scoring.grouped_auroc(y, [r["score_relative"] for r in sel], [r["category"] for r in sel])
            relative[split] = _percent(scoring.mean_auroc(rel))
            perfect = scoring.coverage_ceiling(y, [r["examined"] for r in sel])
            ceiling[split] = _percent(
                scoring.mean_auroc(scoring.grouped_auroc(y, perfect, [r["category"] for r in sel]))
            )
            steps = np.array([r["score_by_steps"] for r in sel])
            by_steps[split] = [_percent(v) for v in scoring.auroc_vs_steps(y, steps)]
        y = [r["label"] for r in rows]
        s = [r["score"] for r in rows]
        per_type = scoring.grouped_auroc(
            y, s, [r["anomaly_type"] or None for r in rows], shared_negatives=True
        )
        per_type_rel = scoring.grouped_auroc(
            y,
            [r["score_relative"] for r in rows],
            [r["anomaly_type"] or None for r in rows],
            shared_negatives=True,
        )
        per_sev = scoring.grouped_auroc(
            y, s, scoring.severity_bins([r["severity"] for r in rows]), shared_negatives=True
        )
    out["auroc"] = {
        "test_seen": per_split.get("test_seen"),
        "test_unseen": per_split.get("test_unseen"),
        "per_category": per_cat,
        "per_type": {k: _percent(v) for k, v in per_type.items()},
        "per_severity": {k: _percent(v) for k, v in per_sev.items()},
        "per_type_relative_score": {k: _percent(v) for k, v in per_type_rel.items()},
        "pooled": pooled,
        "relative_score": relative,
        "vs_steps": by_steps,
        # The mean AUROC a perfect scorer of the examined parts would reach (scoring.coverage_ceiling).
        "coverage_ceiling": ceiling,
    }
    actions = [a for res in results for a in res["actions"]]
    normal_actions = [
        a for res in results if not any(p["label"] for p in res["parts"]) for a in res["actions"]
    ]
    out["asr"] = _percent(scoring.asr([a["success"] for a in normal_actions]))
    out["psr"] = _percent(
        scoring.psr(
            [
                p["psr"]
                for p in rows
                if p["label"] == 0 and not any(q["label"] for q in _parts_of(results, p["object_id"]))
            ]
        )
    )
    out["asr_all"] = _percent(scoring.asr([a["success"] for a in actions]))
    out["psr_all"] = _percent(scoring.psr([p["psr"] for p in rows]))
    out["detached"] = _percent(float(np.mean([a["detached"] for a in actions])) if actions else float("nan"))
    out["examined_fraction"] = round(float(np.mean([r["examined"] for r in rows])), 4) if rows else None
    secs = [res["seconds"] for res in results]
    out["seconds_per_object"] = round(float(np.median(secs)), 3) if secs else None
    out["seconds_per_object_mean"] = round(float(np.mean(secs)), 3) if secs else None
    out["steps_per_object"] = (
        round(float(np.mean([len(res["actions"]) for res in results])), 2) if results else None
    )
    return out


def _parts_of(results: list[dict], object_id: str) -> list[dict]:
    for res in results:
        if res["id"] == object_id:
            return res["parts"]
    return []


def write_outputs(out: Path, results: list[dict], summary: dict) -> None:
    import csv
    import io

    rows = score_table(results)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow(
            {**r, "severity": "" if r["severity"] is None else r["severity"], "score": f"{r['score']:.6f}"}
        )
    _atomic_write(out / "scores.csv", buf.getvalue())
    _atomic_write(out / "summary.json", json.dumps(summary, indent=1, default=float) + "\n")
    _atomic_write(out / "table.md", table_markdown(summary))
    plot_roc(rows, out / "roc.png")
    plot_steps(summary, out / "auroc_vs_steps.png")


def table_markdown(summary: dict) -> str:
    a = summary["auroc"]

    def f(x):
        return "n/a" if x is None else f"{x:.1f}"

    lines = [
        f"# Interactive anomaly detection: {summary['method']} (observed motion: {summary['observed']})",
        "",
        "The benchmark is the project's PROCEDURAL stand-in for PartNet-IAD (procedural PartNet-Mobility-style "
        "objects and injected anomalies, `mjx_iad.benchmark`), not the paper's unpublished PartNet-IAD: numbers "
        "are not comparable with the paper's Table 1 (86.1 / 83.9).",
        "",
        "| AUROC (%) | test_seen | test_unseen |",
        "|---|---|---|",
        f"| mean over categories | {f(a['test_seen'])} | {f(a['test_unseen'])} |",
        f"| pooled over parts | {f(a['pooled'].get('test_seen'))} | {f(a['pooled'].get('test_unseen'))} |",
        f"| score relative to anticipated travel | {f(a['relative_score'].get('test_seen'))} | "
        f"{f(a['relative_score'].get('test_unseen'))} |",
        f"| coverage ceiling: a perfect score of the examined parts, unexamined ones tied | "
        f"{f(a['coverage_ceiling'].get('test_seen'))} | {f(a['coverage_ceiling'].get('test_unseen'))} |",
        "",
        f"ASR {f(summary['asr'])} %, PSR {f(summary['psr'])} % (normal objects); over all objects ASR "
        f"{f(summary['asr_all'])} %, PSR {f(summary['psr_all'])} %; cup detached in {f(summary['detached'])} % of "
        f"actions. {summary['objects']} objects ({summary['errors']} failed), {summary['parts']} parts, "
        f"{summary['examined_fraction']} of the parts examined, {summary['steps_per_object']} actions per object, "
        f"{summary['seconds_per_object']} s per object (median).",
        "",
        "| category | AUROC (%) |",
        "|---|---|",
        *[f"| {c} | {f(v)} |" for c, v in sorted(a["per_category"].items())],
        "",
        "| anomaly type | AUROC (%) vs all normal parts |",
        "|---|---|",
        *[f"| {t} | {f(v)} |" for t, v in sorted(a["per_type"].items())],
        "",
        "| severity | AUROC (%) vs all normal parts |",
        "|---|---|",
        *[f"| {t} | {f(v)} |" for t, v in sorted(a["per_severity"].items())],
        "",
        "Categories with parts of one class only have no AUROC (n/a) and are left out of the means.",
        "",
    ]
    return "\n".join(lines)


def plot_roc(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.metrics import roc_curve

    fig, ax = plt.subplots(figsize=(4, 4))
    for split in ("test_seen", "test_unseen"):
        sel = [r for r in rows if r["split"] == split]
        y = [r["label"] for r in sel]
        if len(set(y)) < 2:
            continue
        fpr, tpr, _ = roc_curve(y, [r["score"] for r in sel])
        ax.plot(fpr, tpr, label=split)
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.set_title("ROC over parts (pooled)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_steps(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    for split, values in summary["auroc"]["vs_steps"].items():
        v = np.array([np.nan if x is None else x for x in values], float)
        ax.plot(np.arange(1, len(v) + 1), v, "-o", ms=3, label=split)
    ax.set_xlabel("interaction steps per part")
    ax.set_ylabel("AUROC (%)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.set_title("AUROC vs interaction steps (paper Fig. 5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# All methods side by side (issue 11: the Table 1 / Table 2 report)
# ---------------------------------------------------------------------------------------------

COMPARED = ("A", "B", "C", "D", "E", "ours", "oracle-anticipation")


def comparison_table(summaries: dict[str, dict], prior_metrics: dict | None = None) -> str:
    """OUT/table.md of ``evaluate.py --method all``: one row per method (A-E, ours, oracle-anticipation).

    Table 1 style: AUROC (%) per test category (mean over categories per split); Table 2 style:
    the motion prior's MSE / mIoU (its card's validation: ours and E use it), ASR, PSR.
    """

    def f(x, digits=1):
        return "—" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}f}"

    methods = [m for m in COMPARED if m in summaries] + [m for m in summaries if m not in COMPARED]
    cats = sorted({c for s in summaries.values() for c in s["auroc"]["per_category"]})
    lines = [
        "The benchmark is the project's procedural stand-in for PartNet-IAD (not public): numbers are "
        "not comparable with the paper's Table 1.",
        "",
        "| method | AUROC seen | AUROC unseen | " + " | ".join(cats) + " |",
        "|---|---|---|" + "---|" * len(cats),
    ]
    for m in methods:
        a = summaries[m]["auroc"]
        per = [f(a["per_category"].get(c)) for c in cats]
        lines.append(f"| {m} | {f(a['test_seen'])} | {f(a['test_unseen'])} | " + " | ".join(per) + " |")
    pm = prior_metrics or {}
    lines += [
        "",
        "| method | MSE | mIoU | ASR (%) | PSR (%) | steps / object | s / object |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        s = summaries[m]
        uses_prior = m in ("ours", "E")
        mse = f(pm.get("transform_mse"), 3) if uses_prior else "—"
        iou = f(pm.get("mask_iou"), 2) if uses_prior else "—"
        lines.append(
            f"| {m} | {mse} | {iou} | {f(s['asr'])} | {f(s['psr'])} | {f(s['steps_per_object'], 1)} | "
            f"{f(s['seconds_per_object'], 2)} |"
        )
    ours = summaries.get("ours")
    if ours:
        lines.append("")
        for m in methods:
            if m in ("ours", "oracle-anticipation"):
                continue
            b = summaries[m]["auroc"]
            parts = []
            for split in ("test_seen", "test_unseen"):
                if ours["auroc"].get(split) is not None and b.get(split) is not None:
                    parts.append(f"{split} {ours['auroc'][split] - b[split]:+.1f}")
            if parts:
                lines.append(f"- ours vs {m}: " + ", ".join(parts) + " AUROC points")
    return "\n".join(lines) + "\n"


def plot_methods_vs_steps(summaries: dict[str, dict], path: Path) -> None:
    """AUROC vs interaction steps for every method (paper Fig. 5), one panel per test split."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, split in zip(axes, ("test_seen", "test_unseen"), strict=True):
        for m, s in summaries.items():
            values = s["auroc"]["vs_steps"].get(split)
            if values:
                v = np.array([np.nan if x is None else x for x in values], float)
                ax.plot(np.arange(1, len(v) + 1), v, "-o", ms=2.5, label=m)
        ax.set_title(split)
        ax.set_xlabel("interaction steps per part")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("AUROC (%)")
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7)
    fig.suptitle("AUROC vs interaction steps (paper Fig. 5)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# The random-action ASR report (earlier releases; ``evaluate.py`` without --bench)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RandomPolicyConfig:
    actions: int = 64  # actions per object
    seed: int = 0
    points: int = 4096  # surface samples per object (action points are drawn among the visible ones)


def random_policy(folders: list[str], cfg: RandomPolicyConfig = RandomPolicyConfig(), log=print) -> dict:
    """ASR and detachment rate of random actions per object and category, executed in C MuJoCo."""
    import jax

    from mjx_iad.observe.camera import CameraConfig
    from mjx_iad.observe.pointcloud import PointCloudConfig
    from mjx_iad.sim.cpu import CpuSim
    from mjx_iad.sim.interaction import Engine, EngineConfig
    from mjx_iad.sim.library import LibraryConfig, build_library, to_device

    lib, meta = build_library(folders, LibraryConfig(num_points=cfg.points, seed=cfg.seed))
    lib = to_device(lib)
    engine = Engine(
        EngineConfig(
            camera=CameraConfig(height=64, width=64),
            cloud=PointCloudConfig(num_points=256),
            static_fraction=0.0,
        )
    )

    def sample(key, obj):
        sub = jax.tree_util.tree_map(lambda x: x[obj][None], lib)
        ks = jax.random.split(key, 3)
        st = engine.sample_setup(ks[0], sub)
        _, visible = engine.observe(ks[1], sub, st)
        p, n, u, valid = engine.choose_action(ks[2], sub, st, visible)
        return st.part, st.q0, p, n, u, valid

    n_obj = len(folders)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), n_obj * cfg.actions)
    objs = np.repeat(np.arange(n_obj), cfg.actions)
    part, q0, p, n, u, valid = jax.device_get(jax.jit(jax.vmap(sample))(keys, objs))
    active = np.asarray(lib.parts.active)
    primary = np.asarray(lib.parts.primary)
    per_object = {}
    for o, folder in enumerate(folders):
        sim = CpuSim(Path(folder) / "model.xml", engine.cfg.suction)
        m = sim.model
        ok = moved = detached = 0
        for i in np.flatnonzero((objs == o) & valid):
            k = part[i]
            body = m.body(meta.part_links[o][k]).id
            joints = range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
            slots = list(np.flatnonzero(active[o, k]))
            qpos = sim.rest_qpos.copy()
            for j, s in zip(joints, slots, strict=True):
                qpos[m.jnt_qposadr[j]] = q0[i, s]
            out = sim.act(qpos, body, p[i].astype(float), n[i].astype(float), u[i].astype(float))
            primary_joint = joints[slots.index(primary[o, k])]
            _, success, _ = action_outcome(
                sim, body, primary_joint, qpos, out.qpos, p[i].astype(float), engine.cfg.outcome
            )
            moved += bool(success)
            detached += out.detached
            ok += 1
        name = meta.names[o]
        per_object[name] = {
            "category": meta.categories[int(lib.category[o])],
            "actions": ok,
            "asr": moved / max(ok, 1),
            "detached": detached / max(ok, 1),
        }
        log(
            f"{name:40s} {per_object[name]['category']:18s} actions {ok:4d}  ASR {per_object[name]['asr']:.3f}  "
            f"detached {per_object[name]['detached']:.3f}"
        )
    per_category = {}
    for row in per_object.values():
        c = per_category.setdefault(row["category"], {"actions": 0, "moved": 0.0})
        c["actions"] += row["actions"]
        c["moved"] += row["asr"] * row["actions"]
    for c in per_category.values():
        c["asr"] = c.pop("moved") / max(c["actions"], 1)
    total = sum(r["actions"] for r in per_object.values())
    asr = sum(r["asr"] * r["actions"] for r in per_object.values()) / max(total, 1)
    return {
        "policy": "random",
        "config": cfg.__dict__,
        "asr": asr,
        "actions": total,
        "per_category": per_category,
        "per_object": per_object,
    }


def action_outcome(
    sim, body: int, primary_joint: int, qpos0: np.ndarray, qpos1: np.ndarray, p: np.ndarray, cfg=None
) -> tuple[float, bool, bool]:
    """(displacement m, success, end_state) of a C MuJoCo action on ``body`` from ``qpos0`` to ``qpos1``.

    The definition of the MJX labels (:mod:`mjx_iad.sim.outcome`): ``p`` the contact point (world) at
    the start, ``primary_joint`` the C joint of the part's primary template slot; ``cfg`` an
    :class:`~mjx_iad.sim.outcome.OutcomeConfig` (default thresholds if None).
    """
    from mjx_iad.sim import outcome

    cfg = cfg or outcome.OutcomeConfig()
    m = sim.model
    x0, r0 = sim.body_pose(qpos0, body)
    x1, r1 = sim.body_pose(qpos1, body)
    adr = m.jnt_qposadr[primary_joint]
    lo, hi = m.jnt_range[primary_joint]
    disp, success, end = outcome.outcome(
        p, x0, r0, x1, r1, qpos0[adr], qpos1[adr], lo, hi, bool(m.jnt_limited[primary_joint]), cfg, xp=np
    )
    return float(disp), bool(success), bool(end)


def plot_asr(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted(report["per_category"])
    fig, ax = plt.subplots(figsize=(max(4, 0.5 * len(cats) + 2), 3.5))
    ax.bar(cats, [report["per_category"][c]["asr"] for c in cats], color="tab:blue")
    ax.set_ylabel("action success rate")
    ax.set_ylim(0, 1)
    ax.set_title(f"random actions, C MuJoCo: ASR {report['asr']:.3f} over {report['actions']} actions")
    plt.setp(ax.get_xticklabels(), rotation=45, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save(report: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "evaluation.json").write_text(json.dumps(report, indent=1, default=float) + "\n")
    plot_asr(report, out / "asr.png")
