"""Scores: trajectories, Hausdorff (vs scipy), AUROC (vs scikit-learn), ASR / PSR (Table 2), aggregations."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.distance import directed_hausdorff
from scipy.spatial.transform import Rotation
from sklearn.metrics import roc_auc_score

from mjx_iad import scoring
from mjx_iad.sim import outcome
from mjx_iad.sim.outcome import OutcomeConfig


def _translation(t) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _rotation_about(axis, angle, point) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.asarray(axis, float) * angle).as_matrix()
    m[:3, 3] = point - m[:3, :3] @ point
    return m


def test_hausdorff_matches_scipy():
    rng = np.random.default_rng(0)
    for n, k in ((1, 1), (5, 300), (400, 50), (1000, 1000)):
        a, b = rng.normal(size=(n, 3)), rng.normal(size=(k, 3)) + 0.3
        expected = max(directed_hausdorff(a, b)[0], directed_hausdorff(b, a)[0])
        assert scoring.hausdorff(a, b) == pytest.approx(expected, rel=1e-12)
    traj = rng.normal(size=(4, 20, 3))  # (T, N, 3) trajectories are compared as point sets
    assert scoring.hausdorff(traj, traj[::-1]) == 0.0
    with pytest.raises(ValueError, match="empty"):
        scoring.hausdorff(np.zeros((0, 3)), traj)


def test_trajectory_accumulates_in_action_order():
    """A_t = M_t ... M_1: a 90-degree turn about the origin then a shift differs from the reverse order."""
    turn = _rotation_about([0, 0, 1], np.pi / 2, np.zeros(3))
    shift = _translation([1.0, 0, 0])
    x = np.array([[1.0, 0, 0]])
    traj = scoring.trajectory(x, np.stack([turn, shift]))
    np.testing.assert_allclose(traj[:, 0], [[0, 1, 0], [1, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(
        scoring.trajectory(x, np.stack([shift, turn]))[:, 0], [[2, 0, 0], [0, 2, 0]], atol=1e-12
    )
    np.testing.assert_allclose(scoring.accumulate(np.stack([turn, shift]))[-1], shift @ turn)
    # A door: T steps of 0.1 rad about its hinge move its edge along the arc.
    hinge, edge = np.array([0.0, -0.4, 0]), np.array([[0.0, 0.2, 0.1]])
    traj = scoring.trajectory(edge, np.stack([_rotation_about([0, 0, 1], 0.1, hinge)] * 5))
    angles = np.arctan2(traj[:, 0, 1] - hinge[1], traj[:, 0, 0] - hinge[0]) - np.pi / 2
    np.testing.assert_allclose(angles, 0.1 * np.arange(1, 6), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(traj[:, 0, :2] - hinge[:2], axis=-1), 0.6, atol=1e-12)


def test_score_of_a_drawer_that_does_not_move():
    """Anticipated: 5 pulls of 2 cm; observed: none. Points spread across the pull: the score is the 10 cm travel."""
    points = np.stack([np.zeros(5), np.linspace(-0.3, 0.3, 5), np.zeros(5)], axis=1)
    pull = np.stack([_translation([0.02, 0, 0])] * 5)
    still = np.stack([np.eye(4)] * 5)
    assert scoring.trajectory_score(points, pull, pull) == 0.0
    assert scoring.trajectory_score(points, pull, still) == pytest.approx(0.10)
    assert scoring.travel(points, pull) == pytest.approx(0.10)
    assert scoring.trajectory_score(points, pull, still, relative=True) == pytest.approx(1.0)
    # Half as far: half the score; relative scores compare a 1 cm button with the drawer.
    assert scoring.trajectory_score(
        points, pull, np.stack([_translation([0.01, 0, 0])] * 5)
    ) == pytest.approx(0.05)
    button = np.stack([_translation([0.002, 0, 0])] * 5)
    assert scoring.trajectory_score(points, button, still, relative=True) == pytest.approx(1.0)
    assert scoring.trajectory_score(points, button, still) == pytest.approx(0.01)
    # Below min_travel the relative score is floored, not blown up.
    tiny = np.stack([_translation([1e-5, 0, 0])] * 5)
    assert scoring.trajectory_score(points, tiny, still, relative=True) == pytest.approx(5e-5 / 0.01)


def test_scores_by_steps_and_auroc_vs_steps():
    points = np.zeros((1, 3))
    pull = np.stack([_translation([0.02, 0, 0])] * 4)
    still = np.stack([np.eye(4)] * 4)
    by_step = scoring.scores_by_steps(points, pull, still, max_steps=6)
    np.testing.assert_allclose(by_step, [0.02, 0.04, 0.06, 0.08, 0.08, 0.08])
    rng = np.random.default_rng(1)
    labels = np.r_[np.zeros(30, int), np.ones(10, int)]
    steps = rng.normal(size=(40, 5))
    steps[labels == 1] += np.linspace(0, 3, 5)  # anomalies separate with more steps
    steps[::7, 3:] = np.nan  # parts with fewer steps keep their last score
    curve = scoring.auroc_vs_steps(labels, steps)
    filled = steps.copy()
    for t in range(1, 5):
        filled[:, t] = np.where(np.isnan(filled[:, t]), filled[:, t - 1], filled[:, t])
    np.testing.assert_allclose(curve, [roc_auc_score(labels, filled[:, t]) for t in range(5)])
    assert curve[-1] > curve[0] + 0.3


def test_auroc_matches_scikit_learn():
    rng = np.random.default_rng(2)
    for n in (10, 101, 1000):
        labels = rng.integers(0, 2, n)
        labels[:2] = [0, 1]
        scores = rng.normal(size=n) + labels * rng.uniform(0, 2)
        assert scoring.auroc(labels, scores) == pytest.approx(roc_auc_score(labels, scores), abs=0)
    # By hand: of the 4 (negative, positive) pairs, 3 are ranked right.
    assert scoring.auroc([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8]) == pytest.approx(0.75)
    assert scoring.auroc([0, 1, 0, 1], [1.0, 1.0, 1.0, 1.0]) == pytest.approx(0.5)  # ties count half
    with pytest.warns(UserWarning, match="one class"):
        assert np.isnan(scoring.auroc([1, 1, 1], [0.1, 0.2, 0.3]))
    with pytest.raises(ValueError, match="finite"):
        scoring.auroc([0, 1], [0.1, np.nan])


def test_grouped_auroc_per_category_and_per_type():
    labels = np.array([0, 0, 1, 1, 0, 0, 1, 0])
    scores = np.array([0.1, 0.5, 0.4, 0.9, 0.2, 0.3, 0.25, 0.6])
    category = ["Cab", "Cab", "Cab", "Cab", "Oven", "Oven", "Oven", "Lamp"]
    atype = [None, None, "jammed", "axis_tilt", None, None, "jammed", None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Lamp has normal parts only -> NaN
        per_cat = scoring.grouped_auroc(labels, scores, category)
    assert (
        per_cat["Cab"] == pytest.approx(0.75)
        and per_cat["Oven"] == pytest.approx(0.5)
        and np.isnan(per_cat["Lamp"])
    )
    assert scoring.mean_auroc(per_cat) == pytest.approx(0.625)  # Lamp (NaN) left out
    per_type = scoring.grouped_auroc(labels, scores, atype, shared_negatives=True)
    neg = scores[labels == 0]
    assert set(per_type) == {"jammed", "axis_tilt"}
    assert per_type["axis_tilt"] == pytest.approx(
        roc_auc_score(np.r_[np.zeros(len(neg)), 1], np.r_[neg, 0.9])
    )
    assert per_type["jammed"] == pytest.approx(
        roc_auc_score(np.r_[np.zeros(len(neg)), 1, 1], np.r_[neg, 0.4, 0.25])
    )
    assert scoring.severity_bins([None, 0.1, 1 / 3, 0.5, 1.0]) == [
        None,
        "(0.00, 0.33]",
        "(0.00, 0.33]",
        "(0.33, 0.67]",
        "(0.67, 1.00]",
    ]


def test_action_success_uses_the_engine_thresholds():
    cfg = OutcomeConfig()
    assert (cfg.success_displacement, cfg.success_range_fraction) == (0.01, 0.5)  # the paper's Table 2
    d = cfg.success_displacement
    rng_drawer = np.array([[0.0, 0.004]] * 4)  # a 4 mm push button: half its range is 2 mm
    ok = scoring.action_success([d * 1.01, d * 0.99, 0.001, 0.0], [0.0, 0.0, 0.0021, 0.0019], rng_drawer)
    np.testing.assert_array_equal(ok, [True, False, True, False])
    # An unlimited hinge counts 2 pi as its range.
    assert scoring.action_success([0.0], [3.2], [[0.0, 0.0]], limited=[False])[0]
    assert not scoring.action_success([0.0], [3.1], [[0.0, 0.0]], limited=[False])[0]
    assert scoring.asr([True, False, True, True]) == 0.75 and np.isnan(scoring.asr([]))


def test_part_success_is_reaching_a_new_end_state():
    tol = OutcomeConfig().end_state_tolerance
    r = np.array([0.0, 0.35])
    q = np.linspace(-0.01, 0.36, 75)
    ends = scoring.end_states(q, np.tile(r, (75, 1)))  # the engine's end state, split by limit
    np.testing.assert_array_equal(ends.any(-1), outcome.end_state(q, 0.0, 0.35, True, OutcomeConfig(), xp=np))
    assert ends[0, 0] and ends[-1, 1] and not ends[37].any()
    assert scoring.part_success([0.0, 0.1, 0.2, 0.35 * (1 - tol / 2)], r) == 1.0  # closed -> fully open
    assert scoring.part_success([0.0, 0.0, 0.001], r) == 0.0  # starts closed, never opens
    assert scoring.part_success([0.2, 0.1, 0.003], r) == 1.0  # half open -> fully closed
    assert scoring.part_success([0.35, 0.35], r) == 0.0  # stays open
    assert scoring.part_success([0.0, 0.3], r) == 0.0  # 0.3 of 0.35 is not fully open
    assert np.isnan(scoring.part_success([0.0, 1.0], r, limited=False))
    assert scoring.psr([1.0, 0.0, np.nan, 1.0]) == pytest.approx(2 / 3)
