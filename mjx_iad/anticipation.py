"""Long-term normal-motion anticipation with the motion prior (paper, section 3.3).

Given the first observation S_0 of an object (a camera-frame point cloud), plan a sequence of atomic
actions per part and anticipate the normal motion of each, without touching the object:

- **Part memory.** ``examined`` (the paper's B, (N,) bool) marks points of parts already examined;
  ``current`` (B+) the part being examined. A part starts with ``current = ~examined``; after each
  step ``current`` is the predicted mask of the chosen action (mask logits > 0, restricted to
  ``~examined``, always holding the action point). When the part is done,
  ``examined |= union of its step masks``.
- **Candidates.** ``first_points`` (1000) points drawn from ``current`` at a part's first step,
  ``later_points`` (250) after (slot 0 then holds the previous action's point, which moved with the
  part), times ``directions`` (128) unit directions: a Fibonacci sphere, rotated once per object by a
  seeded random rotation. :meth:`Prior.score` draws the points and runs the backbone ONCE per state
  and the motion head over all candidates in one jitted call (leading object axis: several objects
  are scored together). Static shapes: the two point counts are two compiled variants.
- **Filtering** (host, :func:`select_action`): drop confidence < ``min_confidence`` (0.1) and
  candidates predicted not to move (movability < ``min_movability``; the paper's softmax with
  temperature 0.3 alone barely separates them); DBSCAN (scikit-learn) on the motion features: the unit
  rotation axis and the unit displacement of p (the local translation t_L), each gated by its
  magnitude (see :func:`motion_features`); DBSCAN's noise points are dropped. Consistency: after a
  part's first step, only the clusters whose mean feature lies within ``consistency_cos`` of the
  previous step's chosen motion (or of its opposite in the reversal phase) are kept.
- **Choice.** Movability Omega = ||I - T||_F of the 4x4 motion (by default T in the local frame at p
  of the paper's Eq. 3, ``movability_frame="local"``: the camera-frame T adds (I - R) p with |p| about
  5 m, which makes any rotation look like a large motion); the action is sampled from
  softmax(Omega / ``temperature``) over the kept candidates.
- **State update** (:meth:`Prior.advance`, one jitted call): the chosen motion moves the predicted
  mask's points (``mask_rule``: the prior's m_p, or its mutual part) and rotates their normals
  (flipped to face the camera, as in the training clouds): S_{t+1}. Rendering effects (occlusion, newly visible surfaces) are not predicted.
- **Phases per part** (issue 10: drive each part to its end states): ``forward`` until the chosen
  action's end-state probability e > ``end_state_threshold`` (``end_state_rule="token"``; with
  ``"hazard"``: until 1 - prod(1 - e) over the phase's actions does) or no consistent moving candidate
  is left;
  then ``overshoot_steps`` actions *past* the end state (the last point, which moved with the part, and
  the last direction again: a normal part should not move, an over-travelling one does); then, with
  ``reversal``, ``reverse`` (consistent with the opposite of the last forward motion) until its end
  state. At most ``max_steps`` (T_max = 15) actions per part in all.
- **Next part / stop.** The next part starts from ``~examined``. Planning stops when (a) fewer than
  ``min_unexamined_fraction`` of the points are unexamined, (b) at a part's first step no candidate
  among the unexamined points passes the confidence and movability filters and DBSCAN ("no
  unexamined movable region left"), or (c) ``max_parts`` parts were examined.

Frames: camera (OpenCV: x right, y down, z forward), metres, as the motion prior; :func:`to_world` gives
the world-frame actions for execution. Output: :class:`Plan` (per part: steps with p, u, predicted
motion, confidence, end-state probability, mask).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from mjx_iad import geometry
from mjx_iad.observe.pointcloud import systematic_sample
from mjx_iad.sim.outcome import OutcomeConfig

PHASES = ("forward", "overshoot", "reverse")


PART_MEMORY_RULES = ("union", "first", "consensus")  # AnticipationConfig.part_memory
MASK_RULES = ("forward", "mutual")  # AnticipationConfig.mask_rule


@dataclass(frozen=True)
class AnticipationConfig:
    first_points: int = 1000  # N_p at a part's first step (paper, section 4.2)
    later_points: int = 250  # N_p after the first step
    directions: int = 128  # N_u, uniform on the sphere
    min_confidence: float = 0.1  # candidates below are dropped
    min_movability: float = 0.02  # ... and those predicted not to move (Omega below; ~2 cm or ~1 degree)
    # ... and those whose anticipated displacement of p, t_L, points away from the pull u: cos(u, t_L)
    # below this (-1 = off, the paper). The cup follows u and lets go once the gripper is
    # SuctionConfig.stretch (0.15 m) from p, so of a 0.18 m pull, a part that moves p at more than ~56
    # degrees from u detaches the cup before the pull ends: an anticipation that does is implausible
    min_alignment: float = -1.0
    # ... and those whose success probability (the prior's success head, HeadConfig.success: that the
    # action moves p more than 1 cm) is below this (0 = off, the paper; > 0 needs a prior with the head)
    min_success: float = 0.0
    # Draw the action from exp(Omega / T) * P(success) instead of Eq. 8's exp(Omega / T): the expected
    # movability, where P(success) is the success head's (Where2Act's actionability times the motion);
    # False = the paper's draw; True needs a prior with the head
    success_weight: bool = False
    dbscan_eps: float = 0.3  # in the motion-feature space (two gated unit vectors)
    dbscan_min_samples: int = 10  # at least; see dbscan_min_fraction
    dbscan_min_fraction: float = 0.005  # min_samples = max(dbscan_min_samples, fraction * points clustered)
    dbscan_max_points: int = 1024  # larger sets: DBSCAN on a random subset, the rest joins via core samples
    rotation_scale: float = 0.05  # rad: the rotation axis counts fully from this angle on (linear below)
    translation_scale: float = 0.02  # metres: the same for the displacement of p
    consistency_cos: float = 0.5  # cluster mean within 60 degrees of the previous motion
    temperature: float = 0.3  # lambda_T of Eq. 8
    movability_frame: str = "local"  # "local" (T at p, Eq. 3) or "camera" (the camera-frame T)
    end_state_threshold: float = 0.5  # e > this ends a phase ("token"), or 1 - prod(1 - e) ("hazard")
    # "token": a phase ends at the first action whose end-state probability e exceeds the threshold (the
    # paper's end-state token); "hazard": once the probability that one of the phase's actions reached the
    # end state, 1 - prod(1 - e), does. The same for a prior whose e jumps from ~0 to ~1 at the limit; a
    # prior unsure of where the limit lies (e of 0.1-0.3 on every step) no longer anticipates 15 steps
    # of motion past it. "observed" (only with evaluation's state_update="observed", where each action
    # runs as soon as it is planned): the token, or the executed action left its point still (the
    # observed motion moved p less than ``still_distance``): the part stopped, at an end state, against
    # a jam, or it was never a part.
    end_state_rule: str = "token"
    still_distance: float = OutcomeConfig().success_displacement  # metres: the ASR's threshold
    max_steps: int = 15  # T_max: actions per part over all phases
    overshoot_steps: int = 1  # actions past the forward end state
    reversal: bool = True  # then drive the part back to its other end state
    max_parts: int = 8
    min_unexamined_fraction: float = 0.02  # stop when fewer points are unexamined
    # What a finished part adds to B: "union" of its step masks (each step's B+), "first" the mask of its
    # first step only (predicted on the state where the part's examination began, before any anticipated
    # motion moved it), "consensus" the points in at least half of its step masks (the first mask where
    # no point is). A step mask predicted on a moved state spills onto the static points the moved part
    # now overlaps; the union keeps every spill, and the cloud is used up within ~3 parts.
    part_memory: str = "union"
    # The predicted mask m_p of an action: "forward", the prior's points moving with p (the paper);
    # "mutual", those of them whose own mask, with the cup at the point, also holds p. A mask that
    # spills from a static point onto a door beside it loses the door's points, because the door's
    # mask does not hold the static point: the spill otherwise joins B and hides the door (it is
    # "swallowed", bench/loop_report.py), and moves in the anticipated state although it does not.
    mask_rule: str = "forward"
    # Probes (only with evaluation's state_update="observed"; 0 = off, the paper's loop): a part whose
    # FIRST executed action left its point still (observed motion of p < ``still_distance``) ends after
    # that action. It is scored and mapped like any part (a jammed part is flagged by its one step),
    # but only its mask's points within ``probe_radius`` metres of p join B, and it does not count
    # towards ``max_parts``: a first action that held a static body (55-60% of them with the priors
    # measured) then costs one action and a patch of B, not up to ``max_steps`` actions and a mask
    # spread over the static body that would hide the parts beside it. At most ``max_probes``.
    probe_radius: float = 0.0
    max_probes: int = 8

    def __post_init__(self):
        from converters.errors import InputError, require_choice

        require_choice(
            self.end_state_rule, ("token", "hazard", "observed"), "AnticipationConfig.end_state_rule", "rule"
        )
        require_choice(self.part_memory, PART_MEMORY_RULES, "AnticipationConfig.part_memory", "memory")
        require_choice(self.mask_rule, MASK_RULES, "AnticipationConfig.mask_rule", "rule")
        require_choice(
            self.movability_frame, ("local", "camera"), "AnticipationConfig.movability_frame", "frame"
        )
        if not (self.temperature > 0 and self.min_movability >= 0 and 0.0 <= self.min_confidence < 1.0):
            raise InputError(
                None,
                "AnticipationConfig",
                f"temperature must be positive, min_movability not negative and min_confidence in [0, 1) "
                f"(c_a is a sigmoid output; got {self.temperature}, {self.min_movability}, "
                f"{self.min_confidence})",
                "use lambda_T > 0 (the paper's 0.3), an Omega floor >= 0 and a confidence cut in [0, 1) "
                "(the paper's 0.1, or 0 to keep every candidate)",
            )
        if not 0.0 <= self.min_success < 1.0:
            raise InputError(
                None,
                "AnticipationConfig",
                f"min_success is a probability floor in [0, 1) (got {self.min_success})",
                "use 0 (off, the paper's loop) or e.g. 0.5 with a prior trained with train.py --success-head",
            )
        if not -1.0 <= self.min_alignment <= 1.0:
            raise InputError(
                None,
                "AnticipationConfig",
                f"min_alignment is a cosine, in [-1, 1] (got {self.min_alignment})",
                "use -1 (off, the paper's loop) or e.g. 0.5 (t_L within 60 degrees of u)",
            )
        if not (self.probe_radius >= 0 and self.max_probes >= 0):
            raise InputError(
                None,
                "AnticipationConfig",
                f"probe_radius must be a distance >= 0 in metres and max_probes >= 0 (got "
                f"{self.probe_radius}, {self.max_probes})",
                "use probe_radius 0 (no probes, the paper's loop) or e.g. 0.1 m, and a probe count >= 0",
            )
        if min(self.first_points, self.later_points, self.directions, self.max_steps, self.max_parts) < 1:
            raise InputError(
                None,
                "AnticipationConfig",
                "point, direction, step and part counts must be >= 1",
                "use positive counts",
            )


# ---------------------------------------------------------------------------------------------
# Pure helpers (numpy / jax through xp=)
# ---------------------------------------------------------------------------------------------


def move_part(transform, xyz, normal, mask, xp=jnp):
    """The next state: the masked points moved by ``transform`` (4, 4, camera frame), the rest kept.

    xyz, normal (N, 3) camera frame; mask (N,) bool. Normals are rotated with the part and flipped to
    face the camera (the origin), as in training clouds. Returns (xyz', normal'), both (N, 3). The
    planner's imagined step (the predicted motion) and the observed-state update of
    ``LoopConfig.state_update="observed"`` (the observed motion) both use it.
    """
    moved = geometry.apply_transform(transform, xyz)  # (N, 3)
    turned = normal @ transform[:3, :3].T
    turned = xp.where(xp.sum(turned * moved, -1, keepdims=True) > 0, -turned, turned)
    keep = mask[:, None]
    return xp.where(keep, moved, xyz), xp.where(keep, turned, normal)


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread uniformly over the sphere (Fibonacci lattice, equal-area in z)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) rotation uniform on SO(3) (QR of a Gaussian matrix with the sign fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def movability(rotation, local_translation, transform, frame: str = "local", xp=jnp):
    """Omega = ||I - T||_F (paper, Eq. 7) of (..., 4, 4) motions.

    ``frame="local"``: T is the motion in the frame centred at p (R_L, t_L of Eq. 3), so
    Omega^2 = ||I - R||_F^2 + |t_L|^2; ``"camera"``: the camera-frame ``transform`` as given.
    """
    if frame == "camera":
        return xp.sqrt(xp.sum((xp.eye(4) - transform) ** 2, axis=(-2, -1)))
    return xp.sqrt(xp.sum((xp.eye(3) - rotation) ** 2, axis=(-2, -1)) + xp.sum(local_translation**2, axis=-1))


def motion_features(rotation, local_translation, rotation_scale: float, translation_scale: float, xp=jnp):
    """(..., 6) DBSCAN features of motions: [rotation axis * g(angle), unit t_L * h(|t_L|)].

    The axis (the direction of vee(R - R^T), sign by the right-hand rule, so opening and closing a
    hinge give opposite axes) and the direction of p's displacement are unit vectors, each gated by
    min(1, magnitude / scale): a drawer's tiny spurious rotation then adds almost nothing, while two
    motions that differ only in direction stay far apart. Angles near pi are not expected from one
    0.18 m action (the axis from vee() is ill-conditioned there).
    """
    w = xp.stack(
        [
            rotation[..., 2, 1] - rotation[..., 1, 2],
            rotation[..., 0, 2] - rotation[..., 2, 0],
            rotation[..., 1, 0] - rotation[..., 0, 1],
        ],
        axis=-1,
    )  # (..., 3) = 2 sin(angle) axis
    w_norm = xp.sqrt(xp.sum(w * w, axis=-1, keepdims=True))
    cos = (rotation[..., 0, 0] + rotation[..., 1, 1] + rotation[..., 2, 2] - 1.0) / 2.0
    angle = xp.arccos(xp.clip(cos, -1.0, 1.0))[..., None]
    axis = w / xp.maximum(w_norm, 1e-12) * xp.minimum(1.0, angle / rotation_scale)
    t_norm = xp.sqrt(xp.sum(local_translation**2, axis=-1, keepdims=True))
    trans = local_translation / xp.maximum(t_norm, 1e-12) * xp.minimum(1.0, t_norm / translation_scale)
    return xp.concatenate([axis, trans], axis=-1)


def dbscan_labels(features: np.ndarray, cfg: AnticipationConfig, rng: np.random.Generator) -> np.ndarray:
    """(M,) DBSCAN cluster labels of (M, 6) features, -1 for noise (scikit-learn's DBSCAN, euclidean).

    With M <= ``dbscan_max_points`` this IS sklearn's DBSCAN(eps, min_samples) with
    min_samples = max(dbscan_min_samples, dbscan_min_fraction * M). Larger sets (a part's first step
    has up to 128k candidates, and DBSCAN's neighbourhood lists grow with density squared) run DBSCAN on
    a random subset of ``dbscan_max_points``; every other point takes the label of its nearest core
    sample within eps, else -1: DBSCAN's own rule for border points, with the subset's cores.
    """
    from scipy.spatial import cKDTree
    from sklearn.cluster import DBSCAN

    m = len(features)
    if m == 0:
        return np.zeros(0, np.int64)
    sub = (
        np.arange(m)
        if m <= cfg.dbscan_max_points
        else np.sort(rng.choice(m, cfg.dbscan_max_points, replace=False))
    )
    min_samples = max(cfg.dbscan_min_samples, int(math.ceil(cfg.dbscan_min_fraction * len(sub))))
    db = DBSCAN(eps=cfg.dbscan_eps, min_samples=min_samples).fit(features[sub])
    if len(sub) == m:
        return db.labels_.astype(np.int64)
    labels = np.full(m, -1, np.int64)
    labels[sub] = db.labels_
    cores = db.core_sample_indices_
    if len(cores):
        dist, nearest = cKDTree(features[sub][cores]).query(
            features, k=1, distance_upper_bound=cfg.dbscan_eps
        )
        hit = np.isfinite(dist)
        rest = np.ones(m, bool)
        rest[sub] = False
        labels[rest & hit] = db.labels_[cores][nearest[rest & hit]]
    return labels


def end_state_reached(end_probabilities, cfg: AnticipationConfig, still: bool | None = None) -> bool:
    """Whether a phase has reached its end state after actions with these end-state probabilities e.

    ``token``: the last action's e > threshold; ``hazard``: 1 - prod(1 - e) over the phase's actions
    > threshold; ``observed``: the token, or ``still`` (the last executed action left its point still;
    None where nothing was executed).
    """
    e = np.asarray(end_probabilities, np.float64)
    if cfg.end_state_rule == "hazard":
        return bool(1.0 - np.prod(1.0 - e) > cfg.end_state_threshold)
    token = bool(e[-1] > cfg.end_state_threshold)
    return token or (cfg.end_state_rule == "observed" and bool(still))


def alignment(direction, local_translation, xp=np):
    """cos of the angle between the pull u (..., 3) (unit) and the anticipated displacement t_L (..., 3)
    of the action point (one frame, e.g. the camera's) -> (...,); 0 where t_L vanishes (p does not
    follow the pull at all)."""
    norm = xp.sqrt(xp.sum(local_translation**2, axis=-1))
    return xp.sum(direction * local_translation, axis=-1) / xp.maximum(norm, 1e-9)


def passes_filters(
    confidence: np.ndarray,
    omega: np.ndarray,
    cfg: AnticipationConfig,
    cosine: np.ndarray | None = None,
    success: np.ndarray | None = None,
) -> np.ndarray:
    """Bool mask of the candidates that pass the first filtering stage: confidence >= ``min_confidence``
    and movability Omega >= ``min_movability`` (same shapes as the inputs); where ``cosine`` (the
    :func:`alignment` of each candidate) is given, cos(u, t_L) >= ``min_alignment``; where
    ``success`` (the success head's probabilities) is given, success >= ``min_success``."""
    keep = (confidence >= cfg.min_confidence) & (omega >= cfg.min_movability)
    if cosine is not None and cfg.min_alignment > -1.0:
        keep &= cosine >= cfg.min_alignment
    if success is not None and cfg.min_success > 0.0:
        keep &= success >= cfg.min_success
    return keep


SUCCESS_FLOOR = 1e-6  # the least success probability the weighted draw reads (log of 0 is -inf)


def softmax_probabilities(
    omega: np.ndarray, temperature: float, weight: np.ndarray | None = None
) -> np.ndarray:
    """Eq. 8: exp(Omega / T) normalised (stable: the maximum is subtracted first); with ``weight``
    (same shape, in (0, 1]: e.g. success probabilities) exp(Omega / T) * weight normalised."""
    z = omega / temperature
    if weight is not None:
        z = z + np.log(np.maximum(weight, SUCCESS_FLOOR))
    e = np.exp(z - z.max())
    return e / e.sum()


def sample_softmax(
    omega: np.ndarray,
    temperature: float,
    rng: np.random.Generator,
    size: int | None = None,
    weight: np.ndarray | None = None,
):
    """Index (or ``size`` indices) drawn with the probabilities of Eq. 8 (times ``weight``, if given)."""
    return rng.choice(len(omega), size=size, p=softmax_probabilities(omega, temperature, weight))


@dataclass
class Selection:
    """The chosen candidate of one step (indices into the score grid)."""

    point_slot: int  # index into the candidate points (P,)
    direction: int  # index into the directions (U,)
    cluster: int
    feature: np.ndarray  # (6,) motion feature of the chosen candidate
    kept: int  # candidates left after all filters
    passed_confidence: int  # candidates with confidence and movability above the thresholds
    clusters: int  # DBSCAN clusters found


def select_action(
    confidence: np.ndarray,
    omega: np.ndarray,
    features: np.ndarray,
    reference: np.ndarray | None,
    cfg: AnticipationConfig,
    rng: np.random.Generator,
    cosine: np.ndarray | None = None,
    success: np.ndarray | None = None,
) -> Selection | None:
    """Two-stage filtering, consistency and the movability softmax over one state's (P, U) candidates.

    ``reference`` (6,): the motion feature the next motion must agree with (the previous step's, or its
    opposite for the reversal phase); None at a part's first step. ``cosine`` (P, U): cos(u, t_L) of
    the candidates, for ``cfg.min_alignment``; ``success`` (P, U): their success probabilities, for
    ``cfg.min_success`` and ``cfg.success_weight``. Returns None when nothing is left.
    """
    shape = confidence.shape
    conf, om, feat = confidence.reshape(-1), omega.reshape(-1), features.reshape(-1, features.shape[-1])
    cos = None if cosine is None else cosine.reshape(-1)
    succ = None if success is None else success.reshape(-1)
    passed = np.flatnonzero(passes_filters(conf, om, cfg, cos, succ))
    if len(passed) == 0:
        return None
    labels = dbscan_labels(feat[passed], cfg, rng)
    clusters = [c for c in np.unique(labels) if c >= 0]
    if not clusters:
        return None
    allowed = clusters
    if reference is not None:
        ref = reference / max(np.linalg.norm(reference), 1e-12)
        allowed = []
        for c in clusters:
            mean = feat[passed[labels == c]].mean(axis=0)
            if mean @ ref >= cfg.consistency_cos * np.linalg.norm(mean):
                allowed.append(c)
    keep = np.isin(labels, allowed)
    if not keep.any():
        return None
    idx = passed[keep]
    weight = succ[idx] if (cfg.success_weight and succ is not None) else None
    k = int(sample_softmax(om[idx], cfg.temperature, rng, weight=weight))
    flat = int(idx[k])
    slot, direction = np.unravel_index(flat, shape)
    return Selection(
        int(slot),
        int(direction),
        int(labels[keep][k]),
        feat[flat].copy(),
        int(len(idx)),
        int(len(passed)),
        len(clusters),
    )


class PartMemory:
    """The paper's part memory: B (``examined``) and B+ (``current``) over the N points of S_t."""

    def __init__(self, num_points: int, rule: str = "union"):
        if rule not in PART_MEMORY_RULES:
            raise ValueError(f"PartMemory rule {rule!r}: use one of {', '.join(PART_MEMORY_RULES)}")
        self.rule = rule  # AnticipationConfig.part_memory: what a finished part adds to B
        self.examined = np.zeros(num_points, bool)  # B
        self.current = np.ones(num_points, bool)  # B+
        self._votes = np.zeros(num_points, np.int32)  # how many of the part's step masks hold each point
        self._first = np.zeros(num_points, bool)  # the part's first step mask
        self._steps = 0

    def start_part(self) -> None:
        """B+ <- 1 - B: a new part may be anywhere not yet examined."""
        self.current = ~self.examined
        self._votes[:] = 0
        self._first[:] = False
        self._steps = 0

    def update(self, mask: np.ndarray) -> None:
        """After a step: B+ <- the predicted mask (outside B)."""
        self.current = mask & ~self.examined
        if self._steps == 0:
            self._first = self.current.copy()
        self._votes += self.current
        self._steps += 1

    @property
    def part_mask(self) -> np.ndarray:
        """(N,) bool what the part adds to B when it is done (``rule``): the union of its step masks, the
        first, or the points in at least half of them (the first where no point is: masks that wander)."""
        if self.rule == "union":
            return self._votes > 0
        if self.rule == "consensus" and self._steps:
            agreed = 2 * self._votes >= self._steps
            if agreed.any():
                return agreed
        return self._first.copy()

    def finish_part(self, within: np.ndarray | None = None) -> None:
        """B <- B or the part's mask (only its points in ``within`` (N,) bool, if given: a probe's patch)."""
        self.examined |= self.part_mask if within is None else self.part_mask & within

    @property
    def unexamined_fraction(self) -> float:
        return float(1.0 - self.examined.mean())


# ---------------------------------------------------------------------------------------------
# The network calls (jitted, leading object axis)
# ---------------------------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclass
class Scores:
    """Motion-prior predictions over a candidate grid: B objects, P points, U directions (camera frame)."""

    features: jax.Array  # (B, N, d) backbone features F of the state (reused by Prior.advance)
    cloud_index: jax.Array  # (B, P) int32 the candidate points
    transform: jax.Array  # (B, P, U, 4, 4) T, camera frame (Eq. 3)
    rotation: jax.Array  # (B, P, U, 3, 3) R_L = R
    local_translation: jax.Array  # (B, P, U, 3) t_L, metres
    confidence: jax.Array  # (B, P, U)
    end_probability: jax.Array  # (B, P, U) sigmoid of the end-state logit
    success: jax.Array  # (B, P, U) sigmoid of the success head's logit (1 for a prior without one)
    movability: jax.Array  # (B, P, U) Omega
    motion_features: jax.Array  # (B, P, U, 6) see motion_features()


def cpu_config(model_cfg):
    """The model config with float32 compute and XLA attention (bf16 / cuDNN are for the GPU)."""
    bb = dataclasses.replace(model_cfg.backbone, dtype="float32", attention=None)
    return dataclasses.replace(model_cfg, backbone=bb)


class Prior:
    """The motion prior's inference calls for anticipation: one jitted scoring call per step and state."""

    def __init__(
        self,
        model,
        params,
        num_points: int,
        cfg: AnticipationConfig = AnticipationConfig(),
        engine_config=None,
        path: Path | None = None,
    ):
        heads_cfg = getattr(getattr(model, "config", None), "heads", None)
        if (cfg.min_success > 0 or cfg.success_weight) and not getattr(heads_cfg, "success", False):
            from converters.errors import InputError

            what = f"min_success {cfg.min_success}" if cfg.min_success > 0 else "success_weight"
            raise InputError(
                path,
                None,
                f"{what} reads the prior's success head, and this prior has none",
                "train one with train.py --success-head (e.g. --init BUNDLE --init-partial), or use "
                "--min-success 0 without --success-weight",
            )
        self.model, self.params, self.num_points, self.cfg = model, params, num_points, cfg
        self.engine_config, self.path = engine_config, path
        self.score = jax.jit(self._score, static_argnums=(5,))
        # the mask rule is a static argument read from cfg at each call, so a copy with another cfg
        # shares the compiled calls and still uses its own rule
        self._advance_jit = jax.jit(self._advance, static_argnames=("mask_rule",))
        self._masks = jax.jit(self._mask_logits)

    @classmethod
    def load(cls, path: str | Path, cfg: AnticipationConfig = AnticipationConfig()) -> Prior:
        """From a bundle written by ``mjx_iad.model.checkpoint.export`` (CPU float32 compute)."""
        from mjx_iad.model import checkpoint
        from mjx_iad.model.motion_prior import MotionPrior

        loaded = checkpoint.load(path)
        model = MotionPrior(cpu_config(loaded.config))
        return cls(
            model,
            loaded.params,
            loaded.engine_config.cloud.num_points,
            cfg,
            loaded.engine_config,
            loaded.path,
        )

    def _score(self, params, xyz, features, weights, tracked, num_points: int, keys, directions) -> Scores:
        """Draw ``num_points`` candidates per object and score them against every direction.

        xyz (B, N, 3), features (B, N, 6) the states; weights (B, N) >= 0 the candidate region (B+);
        tracked (B,) int32 a point forced into slot 0 (-1: none); keys (B, 2); directions (B, U, 3).
        """
        from mjx_iad.model.motion_prior import MotionPrior

        cfg = self.cfg
        cand = jax.vmap(lambda k, w: systematic_sample(k, w, num_points))(keys, weights)  # (B, P)
        cand = cand.at[:, 0].set(jnp.where(tracked >= 0, tracked, cand[:, 0]))
        b, p, u = cand.shape[0], num_points, directions.shape[1]
        f = self.model.apply({"params": params}, xyz, features, method=MotionPrior.encode)  # (B, N, d)
        index = jnp.repeat(cand, u, axis=1)  # (B, P * U): point-major
        position = jnp.take_along_axis(xyz, index[..., None], axis=1)  # (B, P * U, 3)
        direction = jnp.tile(directions, (1, p, 1))  # (B, P * U, 3)
        m = self.model.apply({"params": params}, f, index, position, direction, method=MotionPrior.motion)
        rot = m.rotation.reshape(b, p, u, 3, 3)
        trans = m.local_translation.reshape(b, p, u, 3)
        transform = m.transform.reshape(b, p, u, 4, 4)
        return Scores(
            features=f,
            cloud_index=cand,
            transform=transform,
            rotation=rot,
            local_translation=trans,
            confidence=m.confidence.reshape(b, p, u),
            end_probability=jax.nn.sigmoid(m.end_state_logit).reshape(b, p, u),
            success=(
                jnp.ones((b, p, u))
                if m.success_logit is None
                else jax.nn.sigmoid(m.success_logit).reshape(b, p, u)
            ),
            movability=movability(rot, trans, transform, cfg.movability_frame),
            motion_features=motion_features(rot, trans, cfg.rotation_scale, cfg.translation_scale),
        )

    def _mask_logits(self, params, features, xyz):
        from mjx_iad.model.motion_prior import MotionPrior

        n = features.shape[1]
        return self.model.apply(
            {"params": params}, features, jnp.arange(n)[None], xyz, method=MotionPrior.mask
        )

    def masks(self, features, xyz) -> np.ndarray:
        """(1, N, d) F and (1, N, 3) camera-frame points of one state -> (N, N) mask logits with every
        point as the action point (row p): the mask does not depend on the direction. For diagnostics
        (``bench/first_step.py``)."""
        return np.asarray(self._masks(self.params, jnp.asarray(features), jnp.asarray(xyz, jnp.float32)))[0]

    def advance(self, params, features, xyz, normal, point, transform, allowed):
        """Predicted mask of the chosen action and the next state S_{t+1}, by ``cfg.mask_rule`` (one call
        of the jitted ``_advance``, the rule its static argument).

        features (B, N, d) F of S_t; xyz, normal (B, N, 3); point (B,) int32 the action point; transform
        (B, 4, 4) its predicted motion (camera frame); allowed (B, N) bool the points that may move
        (not yet examined). Returns mask (B, N) bool (always holding the point), xyz', normal'.
        """
        return self._advance_jit(
            params, features, xyz, normal, point, transform, allowed, mask_rule=self.cfg.mask_rule
        )

    def _advance(self, params, features, xyz, normal, point, transform, allowed, mask_rule="forward"):
        from mjx_iad.model.motion_prior import MotionPrior

        logits = self.model.apply({"params": params}, features, point[:, None], xyz, method=MotionPrior.mask)[
            :, 0
        ]  # (B, N)
        member = logits > 0
        if mask_rule == "mutual":  # i joins p's part only if p also joins i's
            reverse = self.model.apply(
                {"params": params}, features, point[:, None], xyz, method=MotionPrior.reverse_mask
            )[:, 0]  # (B, N)
            member = member & (reverse > 0)
        n = xyz.shape[1]
        is_point = jnp.arange(n)[None, :] == point[:, None]
        mask = (member & allowed) | is_point  # (B, N)
        new_xyz, new_normal = jax.vmap(move_part)(transform, xyz, normal, mask)
        return mask, new_xyz, new_normal


# ---------------------------------------------------------------------------------------------
# Planning
# ---------------------------------------------------------------------------------------------


@dataclass
class Step:
    """One planned action and its anticipated motion (camera frame)."""

    phase: str  # forward | overshoot | reverse
    cloud_index: int  # the action point in S_t (the same index in every state: points move, indices stay)
    position: np.ndarray  # (3,) p in S_t
    normal: np.ndarray  # (3,) the state's normal at p (faces the camera)
    direction: np.ndarray  # (3,) unit u
    transform: np.ndarray  # (4, 4) anticipated T
    rotation: np.ndarray  # (3, 3) R_L
    local_translation: np.ndarray  # (3,) t_L
    confidence: float
    end_probability: float
    movability: float
    mask: np.ndarray  # (N,) bool predicted points moving with p
    candidates_kept: int = 0
    clusters: int = 0
    success: float = 1.0  # the success head's probability (1 for a prior without one)


@dataclass
class PartPlan:
    index: int
    start_xyz: np.ndarray  # (N, 3) the state S when the part's examination began
    steps: list[Step] = field(default_factory=list)
    mask: np.ndarray | None = None  # (N,) bool the part's points (AnticipationConfig.part_memory)
    probe: bool = False  # one still action (AnticipationConfig.probe_radius): only a patch joined B

    def transforms(self) -> np.ndarray:
        """(T, 4, 4) the anticipated per-step motions."""
        return np.stack([s.transform for s in self.steps]) if self.steps else np.zeros((0, 4, 4))

    def world_actions(self, r_wc: np.ndarray, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, 3) p and (T, 3) u of the steps in the world frame of the camera (R_wc, eye)."""
        if not self.steps:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return to_world(
            np.stack([s.position for s in self.steps]), np.stack([s.direction for s in self.steps]), r_wc, eye
        )


@dataclass
class Plan:
    parts: list[PartPlan]
    stop_reason: str  # "unexamined" | "no_movable_region" | "max_parts"
    scoring_calls: int  # jitted scoring calls made for this object

    @property
    def probes(self) -> int:
        """Parts that ended as probes (one still first action)."""
        return sum(p.probe for p in self.parts)


@dataclass
class _Request:
    xyz: np.ndarray  # (N, 3)
    features: np.ndarray  # (N, 6)
    weights: np.ndarray  # (N,)
    tracked: int
    num_points: int
    seed: int


def _planner(
    xyz: np.ndarray, rgb: np.ndarray, normal: np.ndarray, cfg: AnticipationConfig, seed: int
) -> Generator[tuple[str, object], object, Plan]:
    """The per-object planning logic as a generator: yields ("score", _Request) or ("advance", args) and
    receives host copies of the results, so a driver can batch several objects' calls."""
    rng = np.random.default_rng(seed)
    n = len(xyz)
    xyz, normal = xyz.astype(np.float32).copy(), normal.astype(np.float32).copy()
    memory = PartMemory(n, cfg.part_memory)
    parts: list[PartPlan] = []
    calls = probes = 0
    stop = "max_parts"
    while len(parts) - probes < cfg.max_parts:
        if memory.unexamined_fraction < cfg.min_unexamined_fraction:
            stop = "unexamined"
            break
        memory.start_part()
        part = PartPlan(len(parts), xyz.copy())
        phase, reference, last, overshoots = "forward", None, None, 0
        last_direction_index, forward_feature = 0, np.zeros(6)
        scores = None
        while len(part.steps) < cfg.max_steps:
            if scores is None:
                first = not part.steps
                req = _Request(
                    xyz,
                    np.concatenate([rgb, normal], -1),
                    memory.current.astype(np.float32),
                    -1 if first else last.cloud_index,
                    cfg.first_points if first else cfg.later_points,
                    int(rng.integers(2**31)),
                )
                scores = yield "score", req
                calls += 1
            if phase == "overshoot":
                sel_slot, sel_dir = 0, last_direction_index
                feature = scores["motion_features"][0, sel_dir]
                kept = clusters = 0
            else:
                cosine = (  # (P, U), only where the filter reads it: the host's hot path
                    alignment(scores["directions"][None], scores["local_translation"])
                    if cfg.min_alignment > -1.0
                    else None
                )
                sel = select_action(
                    scores["confidence"],
                    scores["movability"],
                    scores["motion_features"],
                    reference,
                    cfg,
                    rng,
                    cosine,
                    scores["success"],
                )
                if sel is None:
                    if phase == "forward" and part.steps:
                        # Nothing consistent moves any more: treat as the forward end state.
                        phase, reference = ("overshoot" if cfg.overshoot_steps else "reverse"), None
                        if phase == "reverse":
                            if not cfg.reversal:
                                break
                            reference = -forward_feature
                        continue
                    break
                sel_slot, sel_dir, feature, kept, clusters = (
                    sel.point_slot,
                    sel.direction,
                    sel.feature,
                    sel.kept,
                    sel.clusters,
                )
            point = int(scores["cloud_index"][sel_slot])
            transform = scores["transform"][sel_slot, sel_dir]
            mask, new_xyz, new_normal, still = yield (
                "advance",
                (scores, point, transform, ~memory.examined, sel_dir, phase),
            )
            step = Step(
                phase,
                point,
                xyz[point].copy(),
                normal[point].copy(),
                scores["directions"][sel_dir].copy(),
                transform.copy(),
                scores["rotation"][sel_slot, sel_dir].copy(),
                scores["local_translation"][sel_slot, sel_dir].copy(),
                float(scores["confidence"][sel_slot, sel_dir]),
                float(scores["end_probability"][sel_slot, sel_dir]),
                float(scores["movability"][sel_slot, sel_dir]),
                mask.copy(),
                kept,
                clusters,
                float(scores["success"][sel_slot, sel_dir]),
            )
            part.steps.append(step)
            memory.update(mask)
            xyz, normal = new_xyz, new_normal
            scores = None
            last, last_direction_index = step, sel_dir
            if cfg.probe_radius > 0 and len(part.steps) == 1 and still and probes < cfg.max_probes:
                part.probe = True
                break
            ended = end_state_reached([s.end_probability for s in part.steps if s.phase == phase], cfg, still)
            if phase == "forward":
                forward_feature = feature
                reference = feature
                if ended:
                    phase = "overshoot" if cfg.overshoot_steps else "reverse"
                    if phase == "reverse":
                        if not cfg.reversal:
                            break
                        reference = -forward_feature
            elif phase == "overshoot":
                overshoots += 1
                if overshoots >= cfg.overshoot_steps:
                    if not cfg.reversal:
                        break
                    phase, reference = "reverse", -forward_feature
            else:  # reverse
                reference = feature
                if ended:
                    break
        if not part.steps:
            stop = "no_movable_region"
            break
        part.mask = memory.part_mask
        if part.probe:
            probes += 1
            patch = np.linalg.norm(part.start_xyz - part.steps[0].position, axis=-1) <= cfg.probe_radius
            memory.finish_part(within=patch)
        else:
            memory.finish_part()
        parts.append(part)
    return Plan(parts, stop, calls)


def _host(tree):
    return jax.tree_util.tree_map(np.asarray, jax.device_get(tree))


@dataclass
class Advance:
    """One chosen action as the planner hands it to a ``feedback`` hook (camera frame)."""

    phase: str  # forward | overshoot | reverse
    point: int  # the action point's index in the state
    position: np.ndarray  # (3,) p in S_t
    direction: np.ndarray  # (3,) unit u
    transform: np.ndarray  # (4, 4) the predicted motion
    xyz: np.ndarray  # (N, 3) S_t
    normal: np.ndarray  # (N, 3)
    mask: np.ndarray  # (N,) bool the predicted mask (what moves with p)
    allowed: np.ndarray  # (N,) bool the points that may move (not yet examined: 1 - B)


def anticipate(
    prior: Prior,
    clouds: list[dict],
    seeds: list[int],
    batch: int | None = None,
    feedback: Callable[[int, Advance], tuple[np.ndarray, np.ndarray, bool, np.ndarray]] | None = None,
) -> list[Plan]:
    """Plan every object of ``clouds`` (dicts with camera-frame ``xyz``, ``rgb``, ``normal`` (N, 3) arrays).

    The objects advance in lockstep: each round, all pending scoring calls of the same point count go
    to the network as ONE batched call (padded to ``batch`` objects, default len(clouds), so the
    compiled shapes stay fixed), then the mask/state updates likewise.

    ``feedback(i, advance) -> (xyz', normal', still, mask)``, if given, replaces object i's imagined
    next state (the predicted motion applied to the predicted mask, the paper's S_{t+1}) with one it
    returns, e.g. after executing the action and moving the mask by the OBSERVED motion; ``still``:
    whether the executed action left its point still (``end_state_rule="observed"`` ends a phase on
    it); ``mask`` (N,) bool: the mask the part memory and the plan keep for the step (``advance.mask``
    to keep the predicted one). The plan's steps keep the predicted motions either way. Called in
    plan order for each object.
    """
    cfg = prior.cfg
    if cfg.end_state_rule == "observed" and feedback is None:
        raise ValueError(
            "end_state_rule 'observed' ends a phase on the executed action's observed motion: it needs "
            "the feedback hook (evaluate.py --state-update observed)"
        )
    if cfg.probe_radius > 0 and feedback is None:
        raise ValueError(
            "probe_radius > 0 ends a part whose first executed action left its point still: it needs "
            "the feedback hook (evaluate.py --state-update observed)"
        )
    batch = batch or len(clouds)
    base = fibonacci_directions(cfg.directions)
    directions = [base @ random_rotation(np.random.default_rng([s, 7])).T for s in seeds]  # (U, 3) each
    gens = [
        _planner(np.asarray(c["xyz"]), np.asarray(c["rgb"]), np.asarray(c["normal"]), cfg, s)
        for c, s in zip(clouds, seeds, strict=True)
    ]
    plans: list[Plan | None] = [None] * len(gens)
    pending = {}
    for i, g in enumerate(gens):
        pending[i] = next(g)
    while pending:
        sends = {}
        for kind in ("score", "advance"):
            groups: dict = {}
            for i, (k, req) in pending.items():
                if k == kind:
                    groups.setdefault(req.num_points if kind == "score" else 0, []).append(i)
            for key, ids in groups.items():
                for start in range(0, len(ids), batch):
                    chunk = ids[start : start + batch]
                    pad = chunk + [chunk[0]] * (batch - len(chunk))
                    if kind == "score":
                        out = _score_batch(
                            prior, [pending[i][1] for i in pad], [directions[i] for i in pad], key
                        )
                    else:
                        out = _advance_batch(prior, [pending[i][1] for i in pad])
                        if feedback is not None:
                            out = [_fed_back(feedback, i, pending[i][1], out[j]) for j, i in enumerate(chunk)]
                    for j, i in enumerate(chunk):
                        sends[i] = out[j]
        for i, value in sends.items():
            try:
                pending[i] = gens[i].send(value)
            except StopIteration as stop:
                plans[i] = stop.value
                del pending[i]
    return plans


def _fed_back(feedback, i: int, args: tuple, result: tuple) -> tuple:
    scores, point, transform, allowed, direction_index, phase = args
    mask = result[0]
    xyz, normal = scores["_xyz"], np.asarray(scores["_normal"])
    advance = Advance(
        phase,
        point,
        xyz[point].copy(),
        scores["directions"][direction_index],
        transform,
        xyz,
        normal,
        mask,
        np.asarray(allowed, bool),
    )
    new_xyz, new_normal, still, mask = feedback(i, advance)
    return np.asarray(mask, bool), np.asarray(new_xyz, np.float32), np.asarray(new_normal, np.float32), still


def _score_batch(
    prior: Prior, reqs: list[_Request], directions: list[np.ndarray], num_points: int
) -> list[dict]:
    xyz = jnp.asarray(np.stack([r.xyz for r in reqs]), jnp.float32)
    feats = jnp.asarray(np.stack([r.features for r in reqs]), jnp.float32)
    weights = jnp.asarray(np.stack([r.weights for r in reqs]), jnp.float32)
    tracked = jnp.asarray([r.tracked for r in reqs], jnp.int32)
    keys = jnp.stack([jax.random.PRNGKey(r.seed) for r in reqs])
    dirs = jnp.asarray(np.stack(directions), jnp.float32)
    s = prior.score(prior.params, xyz, feats, weights, tracked, num_points, keys, dirs)
    host = _host(
        {
            k: getattr(s, k)
            for k in (
                "cloud_index",
                "transform",
                "rotation",
                "local_translation",
                "confidence",
                "end_probability",
                "success",
                "movability",
                "motion_features",
            )
        }
    )
    out = []
    for j in range(len(reqs)):
        d = {k: v[j] for k, v in host.items()}
        d["directions"] = directions[j]
        d["_features"] = s.features[j]
        d["_xyz"], d["_normal"] = reqs[j].xyz, reqs[j].features[:, 3:]
        out.append(d)
    return out


def _advance_batch(prior: Prior, args: list[tuple]) -> list[tuple]:
    feats = jnp.stack([a[0]["_features"] for a in args])
    xyz = jnp.asarray(np.stack([a[0]["_xyz"] for a in args]), jnp.float32)
    normal = jnp.asarray(np.stack([a[0]["_normal"] for a in args]), jnp.float32)
    point = jnp.asarray([a[1] for a in args], jnp.int32)
    transform = jnp.asarray(np.stack([a[2] for a in args]), jnp.float32)
    allowed = jnp.asarray(np.stack([a[3] for a in args]))
    mask, new_xyz, new_normal = _host(
        prior.advance(prior.params, feats, xyz, normal, point, transform, allowed)
    )
    return [(mask[j], new_xyz[j], new_normal[j], None) for j in range(len(args))]


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------


def to_world(
    position_c: np.ndarray, direction_c: np.ndarray, r_wc: np.ndarray, eye: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame p (..., 3) and u (..., 3) -> world p = R_wc p + eye, u = R_wc u."""
    return position_c @ r_wc.T + eye, direction_c @ r_wc.T


def camera_motion_to_world(transform_c: np.ndarray, r_wc: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """(..., 4, 4) camera-frame motion -> world frame: C T C^-1 with C = [R_wc, eye]."""
    c = np.eye(4)
    c[:3, :3], c[:3, 3] = r_wc, eye
    return c @ transform_c @ np.linalg.inv(c)
