"""bench/label_noise.py: the second contact point's draw, and the comparison of two pulls' labels.

References: brute-force numpy distances for the draw; hand-computed squared differences, flips and
floors for the comparison.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import pytest

_SPEC = importlib.util.spec_from_file_location(
    "label_noise", Path(__file__).resolve().parents[1] / "bench" / "label_noise.py"
)
label_noise = importlib.util.module_from_spec(_SPEC)
sys.modules["label_noise"] = label_noise
_SPEC.loader.exec_module(label_noise)


def test_offset_points_draws_candidates_in_the_band_uniformly():
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.1, 0.1, size=(400, 3)).astype(np.float32)
    candidates = rng.uniform(size=400) < 0.6
    position = points[:3] + np.float32(0.001)
    low, high = 0.03, 0.05
    distance = np.linalg.norm(points[None] - position[:, None], axis=-1)  # (3, 400)
    band = candidates[None] & (distance >= low) & (distance <= high)
    seen = [set() for _ in range(3)]
    for seed in range(300):
        index, ok = label_noise.offset_points(
            jax.random.PRNGKey(seed), points, candidates, position, low, high
        )
        index, ok = np.asarray(index), np.asarray(ok)
        np.testing.assert_array_equal(ok, band.any(axis=1))
        for k in range(3):
            assert band[k, index[k]], "the draw must be a candidate within [low, high] of its point"
            seen[k].add(int(index[k]))
    for k in range(3):  # uniform among the band: every member comes up in 300 draws
        assert seen[k] == set(np.flatnonzero(band[k]).tolist())


def test_offset_points_reports_an_empty_band():
    points = np.zeros((5, 3), np.float32)
    index, ok = label_noise.offset_points(
        jax.random.PRNGKey(0), points, np.ones(5, bool), np.zeros((2, 3), np.float32), 0.01, 0.02
    )
    assert not np.asarray(ok).any()


def _pulls(motion, t_local, success, detached, valid, part):
    return SimpleNamespace(
        motion=np.asarray(motion, np.float32),
        local_translation=np.asarray(t_local, np.float32),
        success=np.asarray(success),
        detached=np.asarray(detached),
        valid=np.asarray(valid),
        part=np.asarray(part),
    )


def test_compare_by_hand():
    eye = np.eye(4)
    shifted = eye.copy()
    shifted[0, 3] = 0.2  # one entry differs by 0.2: squared difference 0.04 / 16 entries = 0.0025
    # (B, K) = (1, 3): action 0 identical, action 1 shifted, action 2 on a static point (left out).
    base = _pulls(
        [[eye, eye, eye]],
        [[[0, 0, 0]] * 3],
        [[True, True, False]],
        [[False, True, True]],
        [[True, True, True]],
        [[0, 0, -1]],
    )
    again = _pulls(
        [[eye, shifted, shifted]],
        [[[0, 0, 0], [0.03, 0.04, 0], [0, 0, 0]]],
        [[True, False, False]],
        [[False, True, False]],
        [[True, True, True]],
        [[0, 0, -1]],
    )
    prior = np.stack([[eye, shifted, eye]])  # the prior errs on action 1 by the same 0.0025
    row = label_noise.compare(base, again, np.ones((1, 3), bool), prior)
    assert row["actions"] == 2
    assert row["transform_difference_mean"] == pytest.approx(0.00125)
    assert row["transform_difference_median"] == pytest.approx(0.00125)
    assert row["floor"] == pytest.approx(0.000625)
    assert row["share_above_0.01"] == 0.0
    assert row["translation_difference_mean_m"] == pytest.approx(0.025)
    assert row["success_flips"] == pytest.approx(0.5)
    assert row["detached_flips"] == 0.0
    assert row["prior_transform_mse"] == pytest.approx(0.00125)
    assert row["identity_transform_mse"] == 0.0  # both kept base motions are the identity
    # A second pull whose band held no point does not count.
    row = label_noise.compare(base, again, np.array([[True, False, True]]), prior)
    assert row["actions"] == 1 and row["transform_difference_mean"] == 0.0
