"""The frame-wise anomaly classifier of baselines A-C: loss and metrics against numpy / scikit-learn,
per-part scores against brute force and MuJoCo's body tree, permutation equivariance on real clouds,
and overfitting normal vs pseudo-anomalous two-link-cabinet frames (slow)."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax
import pytest
from sklearn.metrics import accuracy_score, jaccard_score

from converters.errors import InputError
from mjx_iad import pseudo_anomalies
from mjx_iad.model.classifier import (
    ClassifierConfig,
    ClassifierPrediction,
    FrameClassifier,
    body_part_table,
    classifier_loss,
    part_scores,
)
from mjx_iad.model.motion_prior import count_parameters
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.pointcloud import PointCloudConfig
from mjx_iad.pseudo_anomalies import PseudoAnomalyConfig
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

N = 256
CONFIG = ClassifierConfig.small()
ENGINE = EngineConfig(camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=N))


def bce(logits: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Numerically stable binary cross-entropy with logits (the textbook form)."""
    return np.maximum(logits, 0) - logits * targets + np.log1p(np.exp(-np.abs(logits)))


# ---------------------------------------------------------------- config, loss, part scores (no network)


def test_config_json_round_trip_presets_and_bad_keys():
    for cfg in (ClassifierConfig(), ClassifierConfig.small(), ClassifierConfig.base()):
        assert ClassifierConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert ClassifierConfig.small().backbone.encoder_channels == (16, 32, 64)
    assert ClassifierConfig.base().backbone.dtype == "bfloat16"
    with pytest.raises(InputError):
        ClassifierConfig.from_dict({"heads": {}})
    with pytest.raises(InputError):
        ClassifierConfig(point_positive_weight=-1.0)


def test_loss_and_metrics_match_numpy_and_sklearn():
    rng = np.random.default_rng(0)
    b, n = 4, 32
    point_logits = rng.normal(0, 2, size=(b, n)).astype(np.float32)
    frame_logit = rng.normal(0, 2, size=b).astype(np.float32)
    frame_label = np.array([True, False, True, False])
    point_label = np.zeros((b, n), bool)
    point_label[0, :10] = True
    point_label[2, 5:9] = True
    point_logits[1] = -np.abs(point_logits[1])  # frame 1: nothing predicted, nothing labelled -> IoU 1
    cfg = ClassifierConfig(frame_weight=0.7, point_weight=1.3, point_positive_weight=3.0)
    pred = ClassifierPrediction(point_logits=jnp.asarray(point_logits), frame_logit=jnp.asarray(frame_logit))
    loss, m = jax.jit(classifier_loss, static_argnums=3)(pred, frame_label, point_label, cfg)

    frame_bce = bce(frame_logit, frame_label).mean()
    w = np.where(point_label, 3.0, 1.0)
    point_bce = (w * bce(point_logits, point_label)).sum() / w.sum()
    np.testing.assert_allclose(m["frame_bce"], frame_bce, rtol=1e-5)
    np.testing.assert_allclose(m["point_bce"], point_bce, rtol=1e-5)
    np.testing.assert_allclose(loss, 0.7 * frame_bce + 1.3 * point_bce, rtol=1e-5)
    np.testing.assert_allclose(m["frame_accuracy"], accuracy_score(frame_label, frame_logit > 0))
    np.testing.assert_allclose(
        m["point_accuracy"], accuracy_score(point_label.ravel(), point_logits.ravel() > 0), rtol=1e-6
    )
    ious = [jaccard_score(point_label[i], point_logits[i] > 0, zero_division=1.0) for i in range(b)]
    np.testing.assert_allclose(m["point_iou"], np.mean(ious), rtol=1e-5)
    np.testing.assert_allclose(m["anomalous_point_iou"], np.mean([ious[0], ious[2]]), rtol=1e-5)


def test_part_scores_match_brute_force_with_background_and_unseen_parts():
    rng = np.random.default_rng(1)
    n, num_parts = 64, 4
    logits = rng.normal(size=n).astype(np.float32)
    body_part = np.array([-1, 0, 1, 1, 2, -1])  # body 0 and 5 static; body 2 and 3 both part 1; part 3 unseen
    point_body = rng.integers(-1, 6, size=n)  # -1: background
    prob = 1 / (1 + np.exp(-logits.astype(np.float64)))
    owner = np.array([body_part[x] if x >= 0 else -1 for x in point_body])
    for reduce in ("mean", "max"):
        scores, counts = part_scores(logits, point_body, body_part, num_parts, reduce=reduce, empty=-7.0)
        for p in range(num_parts):
            inside = owner == p
            assert counts[p] == inside.sum()
            expected = (
                (prob[inside].mean() if reduce == "mean" else prob[inside].max()) if inside.any() else -7.0
            )
            np.testing.assert_allclose(scores[p], expected, rtol=1e-5)
    assert counts[3] == 0
    with pytest.raises(InputError):
        part_scores(logits, point_body, body_part, num_parts, reduce="median")


def test_body_part_table_on_the_two_link_cabinet_and_nested_parts(two_link_model):
    lib, meta = build_library([str(two_link_model.parent)], LibraryConfig(num_points=512))
    m = mujoco.MjModel.from_xml_path(str(two_link_model))
    expected = []
    for body in range(1, m.nbody):  # the nearest body with joints, walking up MuJoCo's tree
        b = body
        while b > 0 and m.body_jntnum[b] == 0:
            b = m.body_parentid[b]
        expected.append(meta.part_links[0].index(m.body(b).name) if b > 0 else -1)
    table = np.asarray(body_part_table(lib.part_subtree[0], lib.part_valid[0]))
    np.testing.assert_array_equal(table, expected)
    assert sorted(set(expected)) == [-1, 0, 1]
    # A door (part 0: bodies 1, 2, 3) carrying a movable handle (part 1: body 2); part 2 is padding.
    subtree = np.array([[0, 1, 1, 1], [0, 0, 1, 0], [1, 1, 1, 1]], bool)
    np.testing.assert_array_equal(body_part_table(subtree, np.array([True, True, False])), [-1, 0, 1, 0])


# ---------------------------------------------------------------- the network on two-link-cabinet frames


@pytest.fixture(scope="module")
def frames(two_link_model):
    """Four frames of two states: both normal, then both pseudo-anomalous (B = 4, N = 256)."""
    lib, _ = build_library([str(two_link_model.parent)], LibraryConfig(num_points=4096))
    lib = to_device(lib)
    engine = Engine(ENGINE)
    observe = jax.jit(pseudo_anomalies.observe_frames, static_argnums=(0, 3))
    perturb = jax.jit(pseudo_anomalies.perturb, static_argnums=(3, 4))
    observed = observe(engine, jax.random.PRNGKey(3), lib, 2)
    cfg = PseudoAnomalyConfig(anomaly_probability=1.0)
    out = jax.device_get(perturb(jax.random.PRNGKey(4), observed, lib, cfg, engine.kinds))
    observed = jax.device_get(observed)
    assert out.frame_label.all()
    rgb = np.concatenate([observed.cloud.rgb] * 2)
    xyz = np.concatenate([observed.cloud.xyz, out.xyz])
    normal = np.concatenate([observed.cloud.normal, out.normal])
    return {
        "xyz": jnp.asarray(xyz),
        "features": jnp.asarray(np.concatenate([rgb, normal], axis=-1)),
        "frame_label": jnp.asarray([False, False, True, True]),
        "point_label": jnp.asarray(np.concatenate([np.zeros((2, N), bool), out.point_label])),
        "body": np.concatenate([observed.cloud.body] * 2),
        "kind": out.kind,
        "body_part": np.asarray(body_part_table(lib.part_subtree[0], lib.part_valid[0])),
    }


@pytest.fixture(scope="module")
def model():
    return FrameClassifier(CONFIG)


@pytest.fixture(scope="module")
def params(model, frames):
    return jax.jit(model.init)(jax.random.PRNGKey(0), frames["xyz"], frames["features"])


@pytest.fixture(scope="module")
def forward(model):
    return jax.jit(lambda p, xyz, features: model.apply(p, xyz, features))


def cell_order_permutation(xyz: np.ndarray, grid_size: float, rng: np.random.Generator) -> np.ndarray:
    """A random permutation of the points that shuffles the finest grid cells but keeps the input order
    of the points inside each cell (the backbone breaks serialization ties by input order)."""
    centred = xyz - xyz.mean(axis=0)
    cells = np.floor(centred / grid_size).astype(np.int64)
    _, cell_id = np.unique(cells, axis=0, return_inverse=True)
    rank = rng.permutation(cell_id.max() + 1)[cell_id.ravel()]
    return np.lexsort((np.arange(len(xyz)), rank))


def test_point_logits_are_permutation_equivariant_and_the_frame_logit_invariant(forward, params, frames):
    rng = np.random.default_rng(0)
    xyz, features = np.asarray(frames["xyz"]), np.asarray(frames["features"])
    perms = [cell_order_permutation(xyz[b], CONFIG.backbone.grid_size, rng) for b in (0, 2)]
    # Frames 0 and 2 (one normal, one anomalous) and their permuted copies, in one batch of the same shape.
    batch_xyz = np.stack([xyz[0], xyz[0][perms[0]], xyz[2], xyz[2][perms[1]]])
    batch_features = np.stack([features[0], features[0][perms[0]], features[2], features[2][perms[1]]])
    pred = jax.device_get(forward(params, jnp.asarray(batch_xyz), jnp.asarray(batch_features)))
    assert pred.point_logits.shape == (4, N) and pred.frame_logit.shape == (4,)
    assert pred.point_logits.dtype == np.float32 and np.all(np.isfinite(pred.point_logits))
    for i, perm in enumerate(perms):
        assert (perm != np.arange(N)).mean() > 0.9
        cells = np.floor((xyz[2 * i] - xyz[2 * i].mean(axis=0)) / CONFIG.backbone.grid_size)
        assert len(np.unique(cells, axis=0)) < N - 20  # shared cells: their inner order matters
        np.testing.assert_allclose(pred.point_logits[2 * i + 1], pred.point_logits[2 * i][perm], atol=1e-4)
        np.testing.assert_allclose(pred.frame_logit[2 * i + 1], pred.frame_logit[2 * i], atol=1e-4)
    assert np.std(pred.point_logits[0]) > 1e-3  # the logits depend on the points (not a constant)


@pytest.mark.slow
def test_classifier_overfits_normal_vs_pseudo_anomalous_frames(model, params, forward, frames):
    """Two states, each normal and pseudo-anomalous: frame accuracy 1.0 in eval mode after training."""
    assert 0.1e6 < count_parameters(params) < 1e6
    tx = optax.adam(2e-3)

    @jax.jit
    def step(params, opt_state, key):
        def loss_fn(p):
            pred = model.apply(p, frames["xyz"], frames["features"], train=True, rngs={"shuffle": key})
            return classifier_loss(pred, frames["frame_label"], frames["point_label"], CONFIG)

        (loss, metrics), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, metrics

    evaluate = jax.jit(
        lambda p: classifier_loss(
            forward(p, frames["xyz"], frames["features"]),
            frames["frame_label"],
            frames["point_label"],
            CONFIG,
        )[1]
    )
    first = evaluate(params)
    opt_state = tx.init(params)
    key = jax.random.PRNGKey(1)
    for i in range(300):
        params, opt_state, _ = step(params, opt_state, jax.random.fold_in(key, i))
        if i % 25 == 24:
            metrics = evaluate(params)
            if metrics["frame_accuracy"] == 1.0 and metrics["loss"] < 0.3 * first["loss"]:
                break
    metrics = jax.device_get(evaluate(params))
    assert metrics["frame_accuracy"] == 1.0, metrics
    assert metrics["loss"] < 0.3 * first["loss"], (first, metrics)
    assert metrics["anomalous_point_iou"] > 0.5, metrics
    # The per-part scores rank the perturbed part of each anomalous frame above the other part.
    pred = jax.device_get(forward(params, frames["xyz"], frames["features"]))
    table = frames["body_part"]
    for b in (2, 3):
        scores, counts = part_scores(pred.point_logits[b], frames["body"][b], table, 2)
        perturbed = table[frames["body"][b][np.asarray(frames["point_label"][b])]][0]
        if counts.min() > 0:
            assert scores[perturbed] > scores[1 - perturbed], (scores, perturbed)
