"""Trajectory scores, AUROC, action / part success rates and their aggregations (paper, 3.4 and 4).

Trajectory of a part. Let x_1..x_N be the part's points in the initial observation S_0 (camera
frame, metres; e.g. the cloud points of the part's predicted mask) and M_1..M_T the part's per-action
rigid motions (4x4, camera frame, ``p_after = M_t p_before``). The accumulated motion after t actions
is A_t = M_t ... M_2 M_1 (:func:`accumulate`), and the trajectory is the stack of the points' positions
after every action,

    zeta_{1:T} = { A_t x_i : t = 1..T, i = 1..N },  an array (T, N, 3) (:func:`trajectory`).

The anticipated trajectory uses the motion prior's predicted M_t, the observed one the estimated
M_hat_t (:mod:`mjx_iad.observe.flow`), both applied to the same points x_i, so their difference is
the motion alone. The anomaly score of the part is the symmetric Hausdorff distance between the two
trajectories taken as point sets (paper, Eq. 9; :func:`hausdorff`):

    Delta = max( max_{a in zeta} min_{b in zeta_hat} |a - b|,  max_{b in zeta_hat} min_{a in zeta} |a - b| ).

Optionally the score is relative to the anticipated travel, the largest displacement of any part
point along the anticipated trajectory, ``max_{t,i} |A_t x_i - x_i|`` (floored at ``min_travel``): a
button that should travel 1 cm but travels 0 scores like a drawer that should travel 30 cm but
travels 0 (issue 10 asks to measure whether this separates small parts better).

Success rates (paper, Table 2), with the engine's own thresholds and formulas
(:mod:`mjx_iad.sim.outcome`, ``EngineConfig.outcome``):
- ASR: an action succeeds if its contact point moves more than ``success_displacement`` (0.01 m) or
  the part's primary joint moves more than ``success_range_fraction`` (0.5) of its span, at any time
  step;
- PSR: a part succeeds if, over its actions, its primary joint reaches an end state (within
  ``end_state_tolerance`` of its span from a limit: fully open or fully closed) other than any it
  started in (a drawer that starts shut must open fully, or one that starts half open must reach
  either end); parts without a limited joint have no end state and are left out (NaN).

AUROC wraps scikit-learn's ``roc_auc_score``: NaN with a warning when only one class is present.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree
from sklearn.metrics import roc_auc_score

from mjx_iad.sim import outcome
from mjx_iad.sim.outcome import OutcomeConfig

SUCCESS_DISPLACEMENT = OutcomeConfig().success_displacement  # metres: also the floor of the relative score


# ---------------------------------------------------------------------------------------------
# Trajectories and their distance
# ---------------------------------------------------------------------------------------------


def accumulate(motions: np.ndarray) -> np.ndarray:
    """(T, 4, 4) per-action motions M_1..M_T -> (T, 4, 4) accumulated A_t = M_t ... M_1."""
    motions = np.asarray(motions, np.float64)
    out = np.empty_like(motions)
    acc = np.eye(4)
    for t in range(len(motions)):  # T <= T_max = 15 matrix products
        acc = motions[t] @ acc
        out[t] = acc
    return out


def trajectory(points: np.ndarray, motions: np.ndarray) -> np.ndarray:
    """(T, N, 3) positions A_t x_i of points (N, 3) under the per-action motions (T, 4, 4)."""
    acc = accumulate(motions)
    return np.einsum("tij,nj->tni", acc[:, :3, :3], np.asarray(points, np.float64)) + acc[:, None, :3, 3]


def hausdorff(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between point sets a (..., 3) and b (..., 3) (leading axes flattened)."""
    a, b = np.asarray(a, np.float64).reshape(-1, 3), np.asarray(b, np.float64).reshape(-1, 3)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("Hausdorff distance of an empty point set")
    d_ab, _ = cKDTree(b).query(a)
    d_ba, _ = cKDTree(a).query(b)
    return float(max(d_ab.max(), d_ba.max()))


def travel(points: np.ndarray, motions: np.ndarray) -> float:
    """Largest displacement (metres) of any of the points along the trajectory of ``motions``."""
    return float(np.linalg.norm(trajectory(points, motions) - np.asarray(points)[None], axis=-1).max())


def trajectory_score(
    points: np.ndarray,
    anticipated: np.ndarray,
    observed: np.ndarray,
    relative: bool = False,
    min_travel: float = SUCCESS_DISPLACEMENT,
) -> float:
    """Anomaly score of one part: Hausdorff distance between its anticipated and observed trajectories.

    points (N, 3) the part's points in S_0 (camera frame), anticipated (T, 4, 4) and observed (T', 4, 4)
    per-action motions. With ``relative``, divided by max(anticipated travel, ``min_travel``).
    """
    score = hausdorff(trajectory(points, anticipated), trajectory(points, observed))
    if relative:
        score /= max(travel(points, anticipated), min_travel)
    return score


def scores_by_steps(
    points: np.ndarray,
    anticipated: np.ndarray,
    observed: np.ndarray,
    max_steps: int,
    relative: bool = False,
    min_travel: float = SUCCESS_DISPLACEMENT,
) -> np.ndarray:
    """(max_steps,) the score after the first 1..max_steps actions (the part's last score past its T)."""
    steps = min(len(anticipated), len(observed))
    if steps == 0:
        raise ValueError("a part with no action has no trajectory score")
    out = np.empty(max_steps)
    for t in range(1, max_steps + 1):
        k = min(t, steps)
        out[t - 1] = (
            out[k - 1]
            if t > steps
            else trajectory_score(points, anticipated[:k], observed[:k], relative, min_travel)
        )
    return out


# ---------------------------------------------------------------------------------------------
# AUROC and its aggregations
# ---------------------------------------------------------------------------------------------


def auroc(labels: Sequence[int], scores: Sequence[float]) -> float:
    """Area under the ROC curve (fraction in [0, 1]; label 1 = anomalous, higher score = more anomalous).

    NaN, with a warning, when the labels hold one class only. Scores must be finite.
    """
    labels, scores = np.asarray(labels).astype(int).reshape(-1), np.asarray(scores, np.float64).reshape(-1)
    if labels.shape != scores.shape:
        raise ValueError(f"{labels.shape[0]} labels but {scores.shape[0]} scores")
    if not np.isfinite(scores).all():
        raise ValueError("scores must be finite: give parts that were never examined a score (or drop them)")
    if len(np.unique(labels)) < 2:
        warnings.warn(
            f"AUROC undefined with one class only ({len(labels)} samples, label {labels[:1]}): NaN",
            stacklevel=2,
        )
        return float("nan")
    return float(roc_auc_score(labels, scores))


def grouped_auroc(
    labels: Sequence[int],
    scores: Sequence[float],
    groups: Sequence,
    shared_negatives: bool = False,
) -> dict:
    """AUROC per group value (category, anomaly type, severity bin, ...): {group: auroc}.

    By default a group's AUROC uses its own rows (per category: that category's normal and anomalous
    parts). With ``shared_negatives`` every normal row is a negative of every group and a group is
    named by its anomalous rows (per anomaly type / severity: the group value of normal rows is
    ignored, e.g. None).
    """
    labels = np.asarray(labels).astype(int)
    scores = np.asarray(scores, np.float64)
    groups = np.asarray(groups, dtype=object)
    if shared_negatives:
        keys = sorted({g for g, y in zip(groups, labels, strict=True) if y == 1}, key=str)
        neg = labels == 0
        return {
            g: auroc(
                np.r_[labels[neg], labels[(groups == g) & (labels == 1)]],
                np.r_[scores[neg], scores[(groups == g) & (labels == 1)]],
            )
            for g in keys
        }
    return {g: auroc(labels[groups == g], scores[groups == g]) for g in sorted(set(groups.tolist()), key=str)}


def mean_auroc(per_group: dict) -> float:
    """Average of the defined (non-NaN) per-group AUROCs: the paper's per-category average; NaN if none."""
    values = [v for v in per_group.values() if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def coverage_ceiling(labels: Sequence[int], examined: Sequence[bool]) -> np.ndarray:
    """(P,) the scores of a perfect scorer that sees only the examined parts: +1 anomalous, -1 normal,
    0 (tied, unknown) for a part never examined. Their AUROC is the most a run with this coverage allows,
    whatever its anticipation and observation."""
    y, seen = np.asarray(labels), np.asarray(examined, bool)
    return np.where(seen, np.where(y == 1, 1.0, -1.0), 0.0)


def severity_bins(
    severity: Sequence[float | None], edges: Sequence[float] = (0.0, 1 / 3, 2 / 3, 1.0)
) -> list:
    """Label each severity in (0, 1] by its bin '(lo, hi]' of ``edges``; None (normal parts) stays None."""
    out = []
    for s in severity:
        if s is None or not np.isfinite(s):
            out.append(None)
            continue
        k = int(np.clip(np.searchsorted(edges, s, side="left") - 1, 0, len(edges) - 2))
        out.append(f"({edges[k]:.2f}, {edges[k + 1]:.2f}]")
    return out


def auroc_vs_steps(labels: Sequence[int], step_scores: np.ndarray) -> np.ndarray:
    """(T,) AUROC using each part's score after t = 1..T actions (paper, Fig. 5).

    step_scores (P, T): row p holds part p's scores by step (:func:`scores_by_steps`); NaN entries
    (steps past the part's last action) take the part's last finite score.
    """
    s = np.asarray(step_scores, np.float64).copy()
    for t in range(1, s.shape[1]):  # forward fill along the steps
        s[:, t] = np.where(np.isnan(s[:, t]), s[:, t - 1], s[:, t])
    return np.array([auroc(labels, s[:, t]) for t in range(s.shape[1])])


# ---------------------------------------------------------------------------------------------
# Action and part success (paper, Table 2)
# ---------------------------------------------------------------------------------------------


def action_success(
    displacement, joint_change, joint_range, limited=True, cfg: OutcomeConfig = OutcomeConfig()
) -> np.ndarray:
    """(A,) bool: the contact point moved more than ``cfg.success_displacement`` metres or the primary
    joint more than ``cfg.success_range_fraction`` of its span (the engine's ``success`` label).

    displacement (A,) metres (the largest over the action's time steps, for "at any timestep"),
    joint_change (A,) the largest |q_t - q_0| over the action, joint_range (A, 2), limited (A,) bool.
    """
    r = np.asarray(joint_range, np.float64)
    return np.asarray(
        outcome.success(
            np.asarray(displacement, np.float64),
            0.0,
            np.abs(joint_change),
            r[..., 0],
            r[..., 1],
            np.asarray(limited),
            cfg,
            xp=np,
        )
    )


def asr(successes: Sequence[bool]) -> float:
    """Action success rate: the fraction of successful actions (NaN for no action)."""
    s = np.asarray(successes, bool)
    return float(s.mean()) if s.size else float("nan")


def end_states(q, joint_range, limited=True, cfg: OutcomeConfig = OutcomeConfig()) -> np.ndarray:
    """(..., 2) bool: q is at the (lower, upper) limit within the engine's end-state tolerance.

    Their "or" is :func:`mjx_iad.sim.outcome.end_state`; they are kept apart so that PSR can tell
    reaching the open end from staying at the closed one.
    """
    r = np.asarray(joint_range, np.float64)
    lo, hi = r[..., 0], r[..., 1]
    tol = cfg.end_state_tolerance * outcome.joint_span(lo, hi, limited, xp=np)
    q = np.asarray(q, np.float64)
    return np.stack([limited & (q - lo <= tol), limited & (hi - q <= tol)], axis=-1)


def part_success(q_trace, joint_range, limited: bool = True, cfg: OutcomeConfig = OutcomeConfig()) -> float:
    """1.0 if the joint reaches an end state it did not start in, else 0.0; NaN for an unlimited joint.

    q_trace (T + 1,) the part's primary joint value before the first action and after each action.
    """
    if not limited:
        return float("nan")
    ends = end_states(np.asarray(q_trace), joint_range, True, cfg)  # (T + 1, 2)
    return float((ends[1:].any(axis=0) & ~ends[0]).any())


def psr(part_successes: Sequence[float]) -> float:
    """Part success rate over parts with an end state (NaN entries, unlimited joints, are left out)."""
    s = np.asarray(part_successes, np.float64)
    s = s[np.isfinite(s)]
    return float(s.mean()) if s.size else float("nan")
