"""bench/memorize.py: the errors it reports, against scipy rotations and hand-computed means."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation

_SPEC = importlib.util.spec_from_file_location(
    "memorize", Path(__file__).resolve().parents[1] / "bench" / "memorize.py"
)
memorize = importlib.util.module_from_spec(_SPEC)
sys.modules["memorize"] = memorize
_SPEC.loader.exec_module(memorize)


def _motions(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """(B, K, 3, 3), (B, K, 3) -> (B, K, 4, 4)."""
    top = np.concatenate([rotations, translations[..., None]], axis=-1)
    bottom = np.broadcast_to([0.0, 0.0, 0.0, 1.0], top.shape[:-2] + (1, 4))
    return np.concatenate([top, bottom], axis=-2)


def test_batch_errors_over_all_and_over_moving_actions():
    rng = np.random.default_rng(3)
    b, k, n = 2, 3, 10
    true_rotation = Rotation.random(b * k, random_state=1).as_matrix().reshape(b, k, 3, 3)
    true_t = rng.normal(size=(b, k, 3)) * 0.05
    turn = Rotation.from_rotvec(np.tile([0.0, 0.0, np.radians(10.0)], (b * k, 1)))
    rotation = (Rotation.from_matrix(true_rotation.reshape(-1, 3, 3)) * turn).as_matrix().reshape(b, k, 3, 3)
    t = true_t + np.array([0.03, 0.0, 0.04])  # 5 cm off everywhere
    truth = rng.uniform(size=(b, k, n)) < 0.5
    logits = np.where(truth, 1.0, -1.0).astype(np.float32)
    logits[0, 0, :] = np.where(truth[0, 0], -1.0, 1.0)  # one mask exactly wrong: IoU 0
    targets = SimpleNamespace(
        motion=_motions(true_rotation, true_t),
        local_rotation=true_rotation.astype(np.float32),
        local_translation=true_t,
        mask=truth,
        success=np.array([[True, False, True], [False, False, True]]),
        end_state=np.zeros((b, k), bool),
    )
    prediction = SimpleNamespace(
        transform=_motions(rotation, t),
        rotation=rotation.astype(np.float32),
        local_translation=t,
        mask_logits=logits,
        confidence_logit=np.zeros((b, k), np.float32),
        end_state_logit=np.zeros((b, k), np.float32),
    )
    valid = np.array([[True, True, True], [True, False, True]])
    out = memorize.batch_errors(prediction, targets, valid)

    assert out["actions"] == 5 and out["moving_actions"] == 3
    np.testing.assert_allclose(out["contact_cm"], 5.0, rtol=1e-6)
    np.testing.assert_allclose(out["geodesic_deg"], 10.0, atol=0.05)
    se = np.mean((prediction.transform - targets.motion) ** 2, axis=(-2, -1))
    identity = np.mean((np.eye(4) - targets.motion) ** 2, axis=(-2, -1))
    moving = valid & targets.success
    np.testing.assert_allclose(out["transform_mse"], se[valid].mean())
    np.testing.assert_allclose(out["moving_transform_mse"], se[moving].mean())
    np.testing.assert_allclose(out["moving_identity_mse"], identity[moving].mean())
    np.testing.assert_allclose(out["mask_iou"], 4 / 5)  # the one wrong mask among 5 valid actions
    np.testing.assert_allclose(out["moving_mask_iou"], 2 / 3)

    none_moved = SimpleNamespace(**{**vars(targets), "success": np.zeros((b, k), bool)})
    out = memorize.batch_errors(prediction, none_moved, valid)
    assert out["moving_actions"] == 0 and math.isnan(out["moving_transform_mse"])
