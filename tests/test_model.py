"""The motion prior network: rotations and Eq. 3 against scipy / analytic motions, serialization and grid
structure against brute-force numpy, backbone permutation equivariance, the split mask head against the
unsplit formula, Eq. 6 against a numpy + scipy re-implementation, finite gradients, shapes, sizes.

One small-preset model (B = 2 states, K = 4 actions, N = 512 points) is compiled once per module.
"""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from converters.errors import InputError
from mjx_iad.model import (
    BackboneConfig,
    LossConfig,
    MotionPrior,
    MotionPriorConfig,
    count_parameters,
    gathers,
    geodesic_distance,
    global_motion,
    grid,
    heads,
    hypothesis_loss,
    local_motion,
    motion_prior_loss,
    rotation_from_6d,
    serialization,
)
from mjx_iad.model.backbone import PointTransformer

B, K, N = 2, 4, 512
CONFIG = MotionPriorConfig.small()


def gelu_tanh(x: np.ndarray) -> np.ndarray:
    """flax.linen.gelu's default (tanh approximation), in numpy."""
    return 0.5 * x * (1 + np.tanh(np.sqrt(2 / np.pi) * (x + 0.044715 * x**3)))


def bce(logits: np.ndarray, targets: np.ndarray) -> np.ndarray:
    p = 1 / (1 + np.exp(-logits.astype(np.float64)))
    return -(targets * np.log(p) + (1 - targets) * np.log(1 - p))


def distinct_cell_cloud(rng: np.random.Generator, n: int, cell: float, extent: int = 12) -> np.ndarray:
    """(n, 3) points ~5 m in front of the camera, each in its own cell of a grid of edge ``cell``.

    Cells come in mirror pairs about the origin and the jitter (within 0.3 cells of the cell centres)
    has zero mean, so the cloud's mean is exactly a cell corner: re-centring on it keeps every point
    0.2 cells inside its cell.
    """
    flat = rng.choice(extent * (2 * extent) ** 2, size=n // 2, replace=False)
    half = np.stack(np.unravel_index(flat, (extent, 2 * extent, 2 * extent)), axis=-1) - np.array(
        [0, extent, extent]
    )
    cells = np.concatenate([half, -half - 1]).astype(np.float64)  # centres c + 0.5 and -(c + 0.5)
    jitter = rng.uniform(-0.3, 0.3, size=cells.shape)
    jitter -= jitter.mean(axis=0)
    return ((cells + 0.5 + jitter) * cell + np.array([0.1, -0.2, 5.0])).astype(np.float32)


def surface_cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) points on three faces of a 1 m box about 5 m away (a partial view of a cabinet)."""
    face = rng.integers(0, 3, n)
    uv = rng.uniform(0, 1, size=(n, 2))
    xyz = np.zeros((n, 3))
    xyz[face == 0] = np.c_[uv[face == 0], np.zeros((face == 0).sum())]
    xyz[face == 1] = np.c_[np.zeros((face == 1).sum()), uv[face == 1]]
    xyz[face == 2] = np.c_[uv[face == 2, 0], np.zeros((face == 2).sum()), uv[face == 2, 1]]
    return (xyz + np.array([-0.5, -0.5, 4.5])).astype(np.float32)


@pytest.fixture(scope="module")
def inputs():
    """A batch of two clouds; cloud 1 is cloud 0 with its points permuted (and its actions re-indexed)."""
    rng = np.random.default_rng(0)
    xyz0 = distinct_cell_cloud(rng, N, CONFIG.backbone.grid_size)
    feat0 = rng.uniform(0, 1, size=(N, 6)).astype(np.float32)
    perm = rng.permutation(N)
    xyz = np.stack([xyz0, xyz0[perm]])
    feat = np.stack([feat0, feat0[perm]])
    index0 = rng.choice(N, K, replace=False)
    inverse = np.argsort(perm)
    cloud_index = np.stack([index0, inverse[index0]]).astype(np.int32)  # the same points in both clouds
    position = np.take_along_axis(xyz, cloud_index[..., None], axis=1)
    u = rng.normal(size=(K, 3))
    direction = np.stack([u, u]) / np.linalg.norm(u, axis=-1, keepdims=True)
    return SimpleNamespace(
        xyz=jnp.asarray(xyz),
        features=jnp.asarray(feat),
        cloud_index=jnp.asarray(cloud_index),
        position=jnp.asarray(position, jnp.float32),
        direction=jnp.asarray(direction, jnp.float32),
        perm=perm,
    )


@pytest.fixture(scope="module")
def model():
    return MotionPrior(CONFIG)


@pytest.fixture(scope="module")
def params(model, inputs):
    i = inputs
    return jax.jit(model.init)(
        jax.random.PRNGKey(0), i.xyz, i.features, i.cloud_index, i.position, i.direction
    )


@pytest.fixture(scope="module")
def encoded(model, params, inputs):
    """F (B, N, d) of the two clouds, eval mode."""
    encode = jax.jit(lambda p, x, f: model.apply(p, x, f, method=MotionPrior.encode))
    return encode(params, inputs.xyz, inputs.features)


@pytest.fixture(scope="module")
def run_heads(model):
    """Jitted motion and mask heads on a given F (any K)."""

    @jax.jit
    def run(params, features, cloud_index, position, direction):
        motion = model.apply(params, features, cloud_index, position, direction, method=MotionPrior.motion)
        return motion, model.apply(params, features, cloud_index, method=MotionPrior.mask)

    return run


@pytest.fixture(scope="module")
def prediction(params, inputs, encoded, run_heads):
    """The training forward pass's outputs, as encode + heads (the same modules __call__ chains)."""
    motion, mask_logits = run_heads(params, encoded, inputs.cloud_index, inputs.position, inputs.direction)
    return SimpleNamespace(**vars(motion), mask_logits=mask_logits)


@pytest.fixture(scope="module")
def targets(inputs):
    """Identity motions (static points) for half the actions, hinge rotations for the rest."""
    rng = np.random.default_rng(1)
    rot = (
        Rotation.from_rotvec(rng.normal(size=(B, K, 3)).reshape(-1, 3) * 0.3).as_matrix().reshape(B, K, 3, 3)
    )
    rot[:, : K // 2] = np.eye(3)
    local_t = rng.normal(size=(B, K, 3)) * 0.05
    local_t[:, : K // 2] = 0
    motion = np.asarray(global_motion(jnp.asarray(rot), jnp.asarray(local_t), inputs.position))
    return SimpleNamespace(
        local_rotation=jnp.asarray(rot, jnp.float32),
        local_translation=jnp.asarray(local_t, jnp.float32),
        motion=jnp.asarray(motion),
        mask=jnp.asarray(rng.uniform(size=(B, K, N)) < 0.3),
        end_state=jnp.asarray(rng.uniform(size=(B, K)) < 0.5),
        success=jnp.asarray(np.linalg.norm(local_t, axis=-1) > 0.01),  # p moved more than 1 cm
    )


@pytest.fixture(scope="module")
def loss_and_grad(model, inputs, targets):
    """Jitted training loss and gradient (train=True: orders shuffled with the given key)."""
    i = inputs
    valid = jnp.ones((B, K), bool)

    @jax.jit
    def run(params, key):
        def loss(p):
            pred = model.apply(
                p,
                i.xyz,
                i.features,
                i.cloud_index,
                i.position,
                i.direction,
                train=True,
                rngs={"shuffle": key},
            )
            return motion_prior_loss(pred, targets, valid)

        return jax.value_and_grad(loss, has_aux=True)(params)

    return run


# ---------------------------------------------------------------- rotations, Eq. 3


def test_rotation_from_6d_is_gram_schmidt_as_scipy():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(64, 6))
    r = np.asarray(rotation_from_6d(jnp.asarray(x)), np.float64)
    np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, np.broadcast_to(np.eye(3), r.shape), atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)
    a1, a2 = x[:, :3], x[:, 3:]
    b1 = a1 / np.linalg.norm(a1, axis=1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    expected = Rotation.from_matrix(np.stack([b1, b2, np.cross(b1, b2)], axis=-1)).as_matrix()
    np.testing.assert_allclose(r, expected, atol=1e-5)
    # The same formula on numpy arrays (xp=np) gives the same result.
    np.testing.assert_allclose(rotation_from_6d(x, xp=np), expected, atol=1e-12)


def test_geodesic_distance_matches_scipy_including_near_0_and_pi():
    rng = np.random.default_rng(3)
    ra = Rotation.random(200, random_state=4)
    angles = np.concatenate([rng.uniform(0, np.pi, 190), [0.0, 1e-3, 1e-2, np.pi - 1e-2, np.pi - 1e-3] * 2])
    axes = rng.normal(size=(200, 3))
    rb = ra * Rotation.from_rotvec(axes / np.linalg.norm(axes, axis=1, keepdims=True) * angles[:, None])
    got = np.asarray(geodesic_distance(jnp.asarray(ra.as_matrix()), jnp.asarray(rb.as_matrix())))
    np.testing.assert_allclose(got, (ra.inv() * rb).magnitude(), atol=2e-6)


def test_eq3_round_trip_on_hinge_and_slide_motions():
    """T from a rotation about an off-origin hinge plus a slide; t_L is p's displacement; Eq. 3 gives T back."""
    rng = np.random.default_rng(5)
    rot = Rotation.random(32, random_state=6).as_matrix()
    pivot = rng.normal(size=(32, 3)) + np.array([0, 0, 5.0])
    slide = rng.normal(size=(32, 3)) * 0.1
    t = pivot - np.einsum("nij,nj->ni", rot, pivot) + slide  # rotate about the pivot, then slide
    motion = np.tile(np.eye(4), (32, 1, 1))
    motion[:, :3, :3], motion[:, :3, 3] = rot, t
    p = rng.normal(size=(32, 3)) + np.array([0, 0, 5.0])
    r_local, t_local = local_motion(jnp.asarray(motion), jnp.asarray(p))
    moved = np.einsum("nij,nj->ni", rot, p) + t
    np.testing.assert_allclose(t_local, moved - p, atol=1e-5)
    np.testing.assert_allclose(r_local, rot, atol=1e-6)
    np.testing.assert_allclose(global_motion(r_local, t_local, jnp.asarray(p)), motion, atol=1e-5)
    np.testing.assert_allclose(global_motion(rot, moved - p, p, xp=np), motion, atol=1e-12)


def test_model_transform_is_eq3_of_its_local_motion(prediction, inputs):
    """The predicted T maps p to p + t_L and rotates by R_L (checked in numpy, float64)."""
    T = np.asarray(prediction.transform, np.float64)
    p = np.asarray(inputs.position, np.float64)
    r = np.asarray(prediction.rotation, np.float64)
    moved = np.einsum("bkij,bkj->bki", T[..., :3, :3], p) + T[..., :3, 3]
    np.testing.assert_allclose(moved, p + np.asarray(prediction.local_translation), atol=1e-4)
    np.testing.assert_allclose(T[..., :3, :3], r, atol=1e-6)
    np.testing.assert_allclose(T[..., 3, :], np.broadcast_to([0, 0, 0, 1.0], T[..., 3, :].shape))


def _closest_turn(axis, pivot, p, target):
    """Brute force (scipy rotations): the angle about the hinge line (axis, pivot) that brings p closest to target."""
    angles = np.linspace(-np.pi, np.pi, 200001)
    rot = Rotation.from_rotvec(angles[:, None] * axis[None, :])
    positions = pivot + rot.apply(p - pivot)
    return angles[np.argmin(np.linalg.norm(positions - target, axis=1))]


def test_joint_motion_turns_and_slides_p_to_the_closest_point_of_its_path():
    """The joint head's formula against a brute-force search of the hinge's circle and the slide's line."""
    rng = np.random.default_rng(11)
    d = 0.18
    for _ in range(8):
        axis = Rotation.random(random_state=rng.integers(1 << 30)).apply([0, 0, 1.0])
        pivot = rng.normal(size=3) + np.array([0, 0, 5.0])
        p = pivot + rng.normal(size=3) * 0.3
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        s = rng.uniform(0.2, 1.2)
        # A lever with an arbitrary component along the axis and an axis of either sign and length.
        lever = p - pivot + 0.7 * axis
        sign = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 2.0)
        rotation, turn, slide = heads.joint_motion(sign * axis, lever, np.float64(s), u, d, xp=np)
        theta = _closest_turn(axis, pivot, p, p + d * u)
        expected = Rotation.from_rotvec(s * theta * axis)
        np.testing.assert_allclose(rotation, expected.as_matrix(), atol=1e-4)
        np.testing.assert_allclose(turn, pivot + expected.apply(p - pivot) - p, atol=1e-4)
        # The slide: the closest point of the line p + x a to p + d u, scaled by s.
        x = minimize_scalar(lambda x, a=axis, du=d * u: np.linalg.norm(x * a - du)).x
        np.testing.assert_allclose(slide, s * x * axis, atol=1e-6)
    # No share of the action realised: no motion.
    rotation, turn, slide = heads.joint_motion(axis, lever, np.float64(0.0), u, d, xp=np)
    np.testing.assert_allclose(rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(turn, 0, atol=1e-12)
    np.testing.assert_allclose(slide, 0, atol=1e-12)


@pytest.fixture(scope="module")
def joint_model_run(inputs, targets):
    """The small network with the joint motion head: its prediction, loss and gradient (jitted once)."""
    cfg = MotionPriorConfig(backbone=CONFIG.backbone, heads=dataclasses.replace(CONFIG.heads, motion="joint"))
    assert MotionPriorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    model = MotionPrior(cfg)
    i = inputs
    params = jax.jit(model.init)(
        jax.random.PRNGKey(1), i.xyz, i.features, i.cloud_index, i.position, i.direction
    )

    @jax.jit
    def run(params):
        def loss(p):
            pred = model.apply(p, i.xyz, i.features, i.cloud_index, i.position, i.direction)
            total, metrics = motion_prior_loss(pred, targets, jnp.ones((B, K), bool))
            return total, (metrics, pred)

        return jax.value_and_grad(loss, has_aux=True)(params)

    (loss, (metrics, pred)), grads = run(params)
    return SimpleNamespace(loss=loss, metrics=metrics, prediction=pred, grads=grads)


def test_joint_head_predicts_the_likelier_of_its_turn_and_slide(joint_model_run, inputs, targets):
    """The motion fields are the hypothesis with the higher logit; T is Eq. 3; the loss mixes both."""
    pred = joint_model_run.prediction
    assert pred.hypothesis_rotation.shape == (B, K, 2, 3, 3) and pred.hypothesis_logit.shape == (B, K, 2)
    turns = np.asarray(pred.hypothesis_logit[..., 0] > pred.hypothesis_logit[..., 1])
    pick = np.where(turns, 0, 1)[:, :, None]  # (B, K, 1)
    rot = np.take_along_axis(np.asarray(pred.hypothesis_rotation), pick[..., None, None], axis=2)[:, :, 0]
    trans = np.take_along_axis(np.asarray(pred.hypothesis_translation), pick[..., None], axis=2)[:, :, 0]
    np.testing.assert_allclose(pred.rotation, rot, atol=1e-6)
    np.testing.assert_allclose(pred.local_translation, trans, atol=1e-6)
    np.testing.assert_allclose(pred.hypothesis_rotation[:, :, 1], np.broadcast_to(np.eye(3), (B, K, 3, 3)))
    np.testing.assert_allclose(
        pred.transform, global_motion(pred.rotation, pred.local_translation, inputs.position), atol=1e-5
    )
    # The untrained head moves p by about half the action along its joint, never more than 1.5 d.
    moved = np.linalg.norm(np.asarray(pred.hypothesis_translation), axis=-1)
    assert np.all(moved <= 1.5 * 0.18 * 2 + 1e-6) and np.any(moved > 0.01)
    # The motion term (numpy, scipy angles): the labelled hypothesis where the true motion turned p's
    # part by > 0.02 rad (a turn) or moved p > 1 cm turning it < 0.003 rad (a slide), else the
    # probability-weighted mean; the turn-or-slide BCE only where labelled.
    w = np.asarray(jax.nn.softmax(pred.hypothesis_logit, axis=-1))
    angle = Rotation.from_matrix(np.asarray(targets.local_rotation, np.float64).reshape(-1, 3, 3)).magnitude()
    angle = angle.reshape(B, K)
    moved = np.linalg.norm(np.asarray(targets.local_translation), axis=-1)
    turns, slides = angle > 0.02, (angle < 0.003) & (moved > 0.01)
    assert turns.any() and not slides.any()
    terms = []
    for h in range(2):
        geo = np.asarray(geodesic_distance(pred.hypothesis_rotation[:, :, h], targets.local_rotation))
        err = np.linalg.norm(
            np.asarray(pred.hypothesis_translation[:, :, h] - targets.local_translation), axis=-1
        )
        terms.append(geo + 5.0 * err)
    expected = np.where(
        turns, terms[0], np.where(slides, terms[1], w[..., 0] * terms[0] + w[..., 1] * terms[1])
    )
    term, type_bce = hypothesis_loss(pred, targets)
    np.testing.assert_allclose(term, expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(type_bce, np.where(turns, -np.log(w[..., 0]), 0.0), rtol=1e-4, atol=1e-6)
    # A slide of 5 cm without a turn is labelled a slide.
    slide_targets = SimpleNamespace(
        local_rotation=jnp.broadcast_to(jnp.eye(3), (B, K, 3, 3)),
        local_translation=jnp.broadcast_to(jnp.asarray([0.05, 0.0, 0.0]), (B, K, 3)),
    )
    term, type_bce = hypothesis_loss(pred, slide_targets)
    np.testing.assert_allclose(type_bce, -np.log(w[..., 1]), rtol=1e-4, atol=1e-6)
    assert np.isfinite(float(joint_model_run.loss))
    norms = [float(jnp.linalg.norm(g)) for g in jax.tree_util.tree_leaves(joint_model_run.grads)]
    assert all(np.isfinite(norms)) and max(norms) > 0
    with pytest.raises(InputError, match="HeadConfig.motion"):
        MotionPriorConfig.from_dict({"heads": {"motion": "screw"}})
    # A bundle written before the field existed is a direct head.
    assert MotionPriorConfig.from_dict({"heads": {"mask_hidden": [32, 32]}}).heads.motion == "direct"


def test_rotation_from_vector_is_rodrigues_as_scipy_and_smooth_at_identity():
    rng = np.random.default_rng(21)
    axes = rng.normal(size=(40, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, 3.0, 34), [0.0, 1e-6, 1e-5, 5e-5, 2e-4, 1e-3]])
    omega = axes * angles[:, None]
    expected = Rotation.from_rotvec(omega).as_matrix()
    np.testing.assert_allclose(
        heads.rotation_from_vector(jnp.asarray(omega, jnp.float32)), expected, atol=2e-6
    )
    np.testing.assert_allclose(heads.rotation_from_vector(omega, xp=np), expected, atol=1e-12)
    # d R / d omega at 0 is the generators of so(3): [e_i]_x, finite through the series branch.
    jac = np.asarray(jax.jacfwd(heads.rotation_from_vector)(jnp.zeros(3)))  # (3, 3, 3): R_ab / omega_i
    generators = np.stack([np.cross(np.eye(3)[i], -np.eye(3)) for i in range(3)], axis=-1)
    np.testing.assert_allclose(jac, generators, atol=1e-6)


def _projected_reference(head, feature, direction):
    """heads.ProjectedMotionHead in numpy (float64) from its parameters: (R, t_L, conf logit, end logit)."""
    k = heads.PROJECTED_DIRECTIONS
    basis = (feature @ head["basis"]["kernel"] + head["basis"]["bias"]).reshape(feature.shape[:-1] + (k, 3))
    basis /= np.linalg.norm(basis, axis=-1, keepdims=True)
    along = np.einsum("...kj,...j->...k", basis, direction)
    h = np.concatenate([feature, direction, along], axis=-1)
    for i in range(len(CONFIG.heads.motion_hidden)):
        h = gelu_tanh(h @ head[f"dense{i}"]["kernel"] + head[f"dense{i}"]["bias"])
    out = h @ head["out"]["kernel"] + head["out"]["bias"]
    translation = np.einsum("...k,...kj->...j", out[..., :k], basis) + out[..., 2 * k : 2 * k + 3]
    omega = np.einsum("...k,...kj->...j", out[..., k : 2 * k], basis) + out[..., 2 * k + 3 : 2 * k + 6]
    rotation = Rotation.from_rotvec(omega.reshape(-1, 3)).as_matrix().reshape(omega.shape + (3,))
    return rotation, translation, out[..., 2 * k + 6], out[..., 2 * k + 7]


def test_projected_head_is_its_formula_and_starts_near_no_motion(inputs, encoded):
    """The projected motion head against a numpy + scipy re-implementation, through MotionPrior.motion
    (R, t_L, Eq. 3's T, the logits); untrained, it predicts little motion."""
    cfg = MotionPriorConfig(
        backbone=CONFIG.backbone, heads=dataclasses.replace(CONFIG.heads, motion="projected")
    )
    assert MotionPriorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    model = MotionPrior(cfg)
    i = inputs
    feature = jnp.take_along_axis(encoded, i.cloud_index[..., None], axis=1)  # (B, K, d) F_p
    head_module = heads.ProjectedMotionHead(cfg.heads.motion_hidden, cfg.heads.confidence_init)
    head = head_module.init(jax.random.PRNGKey(3), feature, i.direction)["params"]
    motion = jax.jit(
        lambda p: model.apply(
            {"params": {"motion_head": p}},
            encoded,
            i.cloud_index,
            i.position,
            i.direction,
            method=MotionPrior.motion,
        )
    )(head)
    ref = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), head)
    rotation, translation, conf, end = _projected_reference(
        ref, np.asarray(feature, np.float64), np.asarray(i.direction, np.float64)
    )
    np.testing.assert_allclose(motion.rotation, rotation, atol=1e-5)
    np.testing.assert_allclose(motion.local_translation, translation, atol=1e-5)
    np.testing.assert_allclose(motion.confidence_logit, conf, atol=1e-4)
    np.testing.assert_allclose(motion.end_state_logit, end, atol=1e-4)
    np.testing.assert_allclose(
        motion.transform, global_motion(motion.rotation, motion.local_translation, i.position), atol=1e-5
    )
    assert motion.hypothesis_rotation is None  # a direct motion: the loss's plain term
    angle = Rotation.from_matrix(np.asarray(motion.rotation, np.float64).reshape(-1, 3, 3)).magnitude()
    assert angle.max() < np.radians(10) and np.linalg.norm(translation, axis=-1).max() < 0.1
    assert np.allclose(1 / (1 + np.exp(-conf)), 1 / (1 + np.exp(-2.0)), atol=0.05)


def test_projected_head_learns_a_slide_faster_than_the_direct_head():
    """A one-sided slide, t_L = d max(u . a, 0) a with an axis a per part (F_p a fixed code of the
    part): after the same Adam steps on the same batches, the head that reads u against directions
    predicted from F_p is clearly closer than the concat head (measured: 0.75-0.81 against 1.20-1.34
    cm over four seeds)."""
    import optax

    rng = np.random.default_rng(0)
    parts, width = 64, 32
    axes = rng.normal(size=(parts, 3))
    axes = jnp.asarray(axes / np.linalg.norm(axes, axis=1, keepdims=True), jnp.float32)
    codes = jnp.asarray(rng.normal(size=(parts, width)), jnp.float32)

    def batch(key, n=512):
        k_part, k_u = jax.random.split(key)
        part = jax.random.randint(k_part, (n,), 0, parts)
        u = jax.random.normal(k_u, (n, 3))
        u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
        a = axes[part]
        slide = 0.18 * jnp.maximum(jnp.sum(u * a, -1), 0.0)[:, None] * a
        return codes[part][None], u[None], slide[None]

    def error(kind: str) -> float:
        if kind == "projected":
            head = heads.ProjectedMotionHead((64, 64))
            translation = lambda p, f, u: head.apply(p, f, u)[1]  # noqa: E731
        else:
            head = heads.MotionHead((64, 64))
            translation = lambda p, f, u: head.apply(p, f, u)[..., 6:9]  # noqa: E731
        f, u, _ = batch(jax.random.PRNGKey(99))
        params = head.init(jax.random.PRNGKey(0), f, u)
        tx = optax.adam(3e-3)

        def loss(p, key):
            f, u, t = batch(key)
            return jnp.mean(jnp.linalg.norm(translation(p, f, u) - t, axis=-1))

        def step(carry, key):
            p, opt = carry
            g = jax.grad(loss)(p, key)
            updates, opt = tx.update(g, opt, p)
            return (optax.apply_updates(p, updates), opt), None

        keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(300))
        (params, _), _ = jax.jit(lambda c: jax.lax.scan(step, c, keys))((params, tx.init(params)))
        return float(jax.jit(loss)(params, jax.random.PRNGKey(12345)))

    direct, projected = error("direct"), error("projected")
    assert projected < 0.85 * direct, (direct, projected)
    assert projected < 0.012  # metres


# ---------------------------------------------------------------- serialization and grid


def _interleave_reference(g: np.ndarray, depth: int) -> np.ndarray:
    code = np.zeros(len(g), np.int64)
    for bit in range(depth):
        for axis in range(3):
            code |= ((g[:, axis] >> bit) & 1).astype(np.int64) << (3 * bit + 2 - axis)
    return code


def test_z_order_is_bit_interleaving_and_fits_30_bits():
    rng = np.random.default_rng(7)
    g = rng.integers(0, 1024, size=(1000, 3)).astype(np.int32)
    np.testing.assert_array_equal(
        np.asarray(serialization.encode(jnp.asarray(g), "z")), _interleave_reference(g, 10)
    )
    np.testing.assert_array_equal(
        np.asarray(serialization.encode(jnp.asarray(g), "z-trans")),
        _interleave_reference(g[:, [1, 0, 2]], 10),
    )
    corner = jnp.full((1, 3), 1023, jnp.int32)
    for order in serialization.ORDERS:
        code = serialization.encode(corner, order)
        assert code.dtype == jnp.uint32 and int(code[0]) < 2**30


@pytest.mark.parametrize("order", serialization.ORDERS)
def test_codes_are_a_bijection_of_the_cube_and_hilbert_steps_are_face_adjacent(order):
    depth = 4
    cube = (
        np.stack(np.meshgrid(*[np.arange(2**depth)] * 3, indexing="ij"), axis=-1)
        .reshape(-1, 3)
        .astype(np.int32)
    )
    codes = np.asarray(serialization.encode(jnp.asarray(cube), order, depth))
    np.testing.assert_array_equal(np.sort(codes), np.arange(len(cube)))  # unique codes for distinct cells
    if order.startswith("hilbert"):
        steps = np.abs(np.diff(cube[np.argsort(codes)], axis=0)).sum(axis=1)
        assert np.all(steps == 1)


def test_codes_are_unique_for_distinct_cells_at_full_depth():
    rng = np.random.default_rng(8)
    g = np.unique(rng.integers(0, 1024, size=(5000, 3)), axis=0).astype(np.int32)
    for order in serialization.ORDERS:
        assert len(np.unique(np.asarray(serialization.encode(jnp.asarray(g), order)))) == len(g)


def test_serialize_gives_permutations_with_inverses_stable_ties_and_close_neighbours():
    rng = np.random.default_rng(9)
    xyz = surface_cloud(rng, 2048)
    xyz[1000:1100] = xyz[900:1000]  # duplicated points (the engine repeats points): ties
    order, inverse = jax.jit(lambda p: serialization.serialize(p, 0.02))(jnp.asarray(xyz))
    order, inverse = np.asarray(order), np.asarray(inverse)
    assert order.shape == (4, 2048) and order.dtype == np.int32
    random_gap = np.linalg.norm(np.diff(xyz[rng.permutation(2048)], axis=0), axis=1).mean()
    cells = np.asarray(serialization.grid_coordinates(jnp.asarray(xyz), 0.02))
    for o in range(4):
        np.testing.assert_array_equal(np.sort(order[o]), np.arange(2048))
        np.testing.assert_array_equal(inverse[o][order[o]], np.arange(2048))
        gap = np.linalg.norm(np.diff(xyz[order[o]], axis=0), axis=1).mean()
        assert gap < 0.1 * random_gap, (serialization.ORDERS[o], gap, random_gap)
        # Ties (same cell) keep their input order.
        codes = np.asarray(serialization.encode(jnp.asarray(cells), serialization.ORDERS[o]))[order[o]]
        same = codes[1:] == codes[:-1]
        assert same.sum() >= 100 and np.all(order[o][1:][same] > order[o][:-1][same])
    # Translation invariance: codes are taken around the cloud's mean.
    shifted, _ = serialization.serialize(jnp.asarray(xyz + np.array([0.3, -1.1, 2.0], np.float32)), 0.02)
    assert np.mean(np.asarray(shifted) == order) > 0.99


def test_neighbourhood_and_cell_means_match_brute_force():
    rng = np.random.default_rng(10)
    cells = rng.integers(500, 512, size=(400, 3)).astype(np.int32)  # 1728 cells: many shared, many empty
    nb = jax.jit(lambda g: grid.neighbourhood(g, 10))(jnp.asarray(cells))
    cell, neighbours, valid = np.asarray(nb.cell), np.asarray(nb.neighbours), np.asarray(nb.valid)
    keys = {tuple(c) for c in cells}
    cell_of = {}
    for c, i in zip(map(tuple, cells), cell, strict=True):
        assert cell_of.setdefault(c, i) == i  # one id per cell
    assert sorted(cell_of.values()) == list(range(len(keys)))
    coordinates_of = {i: c for c, i in cell_of.items()}
    for p in range(len(cells)):
        for k, offset in enumerate(grid.STENCIL):
            target = tuple(cells[p] + offset)
            assert valid[p, k] == (target in keys)
            if valid[p, k]:
                assert coordinates_of[neighbours[p, k]] == target
    feats = rng.normal(size=(400, 5)).astype(np.float32)
    mean = np.asarray(grid.cell_mean(jnp.asarray(feats), nb))
    for c, i in cell_of.items():
        members = np.all(cells == np.array(c), axis=1)
        np.testing.assert_allclose(mean[i], feats[members].mean(axis=0), atol=1e-5)


def test_pooling_runs_follow_the_z_order_and_keep_the_mean():
    rng = np.random.default_rng(11)
    xyz = surface_cloud(rng, 1024)
    pool = grid.pooling_runs(jnp.asarray(xyz), 0.05, 4, 10)
    order, parent, coarse = np.asarray(pool.order), np.asarray(pool.parent), np.asarray(pool.xyz)
    np.testing.assert_array_equal(np.sort(order), np.arange(1024))
    np.testing.assert_array_equal(parent[order], np.arange(1024) // 4)
    for j in range(256):
        np.testing.assert_allclose(coarse[j], xyz[parent == j].mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(coarse.mean(axis=0), xyz.mean(axis=0), atol=1e-5)
    # Runs are compact: their spread is far below that of random groups of 4.
    spread = np.linalg.norm(xyz - coarse[parent], axis=1).mean()
    random_groups = xyz[rng.permutation(1024)].reshape(256, 4, 3)
    assert spread < 0.2 * np.linalg.norm(random_groups - random_groups.mean(1, keepdims=True), axis=2).mean()


def _plain_vjp(fn, x, g):
    """Autodiff's transpose of ``fn`` (XLA's scatter-adds) applied to the cotangent g."""
    return jax.vjp(fn, x)[1](g)[0]


def test_gather_only_transposes_equal_autodiffs_scatters():
    """Each op of mjx_iad.model.gathers: the same values as the plain gather and a backward pass equal to
    autodiff's scatter-add transpose, on a cloud with shared and empty cells (duplicated points)."""
    rng = np.random.default_rng(12)
    cells_xyz = rng.integers(500, 508, size=(256, 3)).astype(np.int32)  # 512 cells for 256 points
    cells_xyz[200:] = cells_xyz[:56]  # duplicated points share cells
    nb = grid.neighbourhood(jnp.asarray(cells_xyz), 10)
    x = jnp.asarray(rng.normal(size=(256, 5)).astype(np.float32))
    g = jnp.asarray(rng.normal(size=(256, 5)).astype(np.float32))

    order = jnp.asarray(rng.permutation(256).astype(np.int32))
    inverse = serialization.inverse_permutation(order)
    np.testing.assert_array_equal(gathers.permute(x, order, inverse), x[order])
    np.testing.assert_allclose(
        _plain_vjp(lambda v: gathers.permute(v, order, inverse), x, g), _plain_vjp(lambda v: v[order], x, g)
    )

    pool = grid.pooling_runs(jnp.asarray(rng.normal(size=(256, 3)).astype(np.float32)), 0.05, 4, 10)
    coarse = x[:64]
    np.testing.assert_array_equal(gathers.run_broadcast(coarse, pool.order, pool.parent), coarse[pool.parent])
    np.testing.assert_allclose(
        _plain_vjp(lambda v: gathers.run_broadcast(v, pool.order, pool.parent), coarse, g),
        _plain_vjp(lambda v: v[pool.parent], coarse, g),
        atol=1e-5,
    )

    # The cell-level neighbour map is the point-level one of any of the cell's points.
    np.testing.assert_array_equal(np.asarray(nb.cell_neighbours)[np.asarray(nb.cell)], nb.neighbours)
    np.testing.assert_array_equal(np.asarray(nb.cell_valid)[np.asarray(nb.cell)], nb.valid)
    assert not np.asarray(nb.cell_valid)[len(np.unique(cells_xyz, axis=0)) :].any()  # unused ids
    mean = grid.cell_mean(x, nb)
    g27 = jnp.asarray(rng.normal(size=(256, 27, 5)).astype(np.float32))
    plain = lambda v: v[nb.cell_neighbours] * nb.cell_valid[..., None]  # noqa: E731
    np.testing.assert_array_equal(
        gathers.stencil_gather(mean, nb.cell_neighbours, nb.cell_valid), plain(mean)
    )
    np.testing.assert_allclose(
        _plain_vjp(lambda v: gathers.stencil_gather(v, nb.cell_neighbours, nb.cell_valid), mean, g27),
        _plain_vjp(plain, mean, g27),
        atol=1e-5,
    )


def test_backbone_gradients_do_not_depend_on_the_transpose_kind(inputs, params):
    """BackboneConfig.gradients 'gather' (the default) and 'scatter' give the same features and the same
    parameter gradients of a training forward pass (order shuffling included)."""
    import dataclasses

    def loss(kind):
        cfg = dataclasses.replace(CONFIG.backbone, gradients=kind)
        net = PointTransformer(cfg)
        weights = jnp.asarray(np.random.default_rng(13).normal(size=(B, N, cfg.out_channels)), jnp.float32)

        def f(p):
            out = net.apply(
                {"params": p}, inputs.xyz, inputs.features, train=True, rngs={"shuffle": jax.random.key(4)}
            )
            return jnp.mean(out * weights)

        return jax.jit(jax.value_and_grad(f))(params["params"]["backbone"])

    (value_gather, grad_gather), (value_scatter, grad_scatter) = loss("gather"), loss("scatter")
    np.testing.assert_allclose(value_gather, value_scatter, rtol=1e-4, atol=1e-6)
    for a, b in zip(
        jax.tree_util.tree_leaves(grad_gather), jax.tree_util.tree_leaves(grad_scatter), strict=True
    ):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3 * float(jnp.max(jnp.abs(b))) + 1e-9)


# ---------------------------------------------------------------- backbone, heads


def test_backbone_is_equivariant_to_point_permutations(inputs, encoded):
    """Cloud 1 is cloud 0 permuted: in eval mode F_1 = F_0[perm] (distinct cells at the finest level)."""
    cells = np.asarray(serialization.grid_coordinates(inputs.xyz[0], CONFIG.backbone.grid_size))
    assert len(np.unique(cells, axis=0)) == N
    features = np.asarray(encoded)
    assert features.shape == (B, N, CONFIG.backbone.out_channels) and features.dtype == np.float32
    assert np.abs(features[0]).mean() > 0.1  # not trivially equivariant (zeros)
    np.testing.assert_allclose(features[1], features[0][inputs.perm], atol=1e-4)


def test_prediction_shapes_dtypes_and_ranges(model, params, inputs, prediction):
    i = inputs
    shapes = jax.eval_shape(model.apply, params, i.xyz, i.features, i.cloud_index, i.position, i.direction)
    expected = {
        "rotation": (B, K, 3, 3),
        "local_translation": (B, K, 3),
        "transform": (B, K, 4, 4),
        "confidence": (B, K),
        "confidence_logit": (B, K),
        "end_state_logit": (B, K),
        "mask_logits": (B, K, N),
    }
    for name, shape in expected.items():
        assert getattr(shapes, name).shape == shape and getattr(shapes, name).dtype == jnp.float32, name
        assert np.all(np.isfinite(np.asarray(getattr(prediction, name)))), name
    c = np.asarray(prediction.confidence)
    assert np.all((c > 0) & (c < 1))
    # The same actions on the permuted cloud give the same predictions (equivariance through the heads).
    np.testing.assert_allclose(prediction.transform[1], prediction.transform[0], atol=1e-4)
    np.testing.assert_allclose(
        prediction.mask_logits[1], prediction.mask_logits[0][:, inputs.perm], atol=1e-4
    )


def test_split_mask_head_equals_the_unsplit_formula(params, inputs, encoded, prediction):
    head = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), params["params"]["mask_head"])
    F = np.asarray(encoded, np.float64)
    Fp = np.take_along_axis(F, np.asarray(inputs.cloud_index)[..., None], axis=1)  # (B, K, d)
    joint = np.concatenate(
        [
            np.broadcast_to(F[:, None], (B, K, N, F.shape[-1])),
            np.broadcast_to(Fp[:, :, None], (B, K, N, F.shape[-1])),
        ],
        axis=-1,
    )
    kernel = np.concatenate([head["point_proj"]["kernel"], head["action_proj"]["kernel"]], axis=0)
    h = gelu_tanh(joint @ kernel + head["point_proj"]["bias"])
    for i in range(len(CONFIG.heads.mask_hidden) - 1):
        h = gelu_tanh(h @ head[f"layers_{i}"]["kernel"] + head[f"layers_{i}"]["bias"])
    expected = (h @ head["out"]["kernel"] + head["out"]["bias"])[..., 0]
    np.testing.assert_allclose(np.asarray(prediction.mask_logits), expected, atol=1e-4)


def test_relational_mask_head_against_numpy_and_its_zero_start_equals_the_split_head():
    """The relational head's first layer is F W_a + b + F_p W_b + ((F Q) * (F_p K)) W_r + [d, |d|] W_g
    (d = (x - p) / 0.3 m), checked in float64 numpy with W_r and W_g made non-zero; at its
    initialisation (W_r = W_g = 0) it gives exactly the split head's logits from the same parameters,
    so a relational run started from a split bundle (--init-partial) predicts what the bundle did."""
    rng = np.random.default_rng(3)
    b, k, n, d = 2, 3, 40, 16
    features = jnp.asarray(rng.normal(size=(b, n, d)), jnp.float32)
    xyz = jnp.asarray(rng.normal(size=(b, n, 3)) * 0.2 + [0.0, 0.0, 1.5], jnp.float32)
    index = jnp.asarray(rng.integers(0, n, size=(b, k)), jnp.int32)
    gather = jax.vmap(lambda x, i: x[i])
    action, position = gather(features, index), gather(xyz, index)
    relational = heads.MaskHead(hidden=(8, 8), relational=True)
    split = heads.MaskHead(hidden=(8, 8))
    params = relational.init(jax.random.PRNGKey(0), features, action, xyz, position)["params"]
    split_params = {
        key: v for key, v in params.items() if key in ("point_proj", "action_proj", "layers_0", "out")
    }
    assert set(split_params) == set(split.init(jax.random.PRNGKey(0), features, action)["params"])
    np.testing.assert_array_equal(
        np.asarray(relational.apply({"params": params}, features, action, xyz, position)),
        np.asarray(split.apply({"params": split_params}, features, action)),
    )
    with pytest.raises(ValueError, match="needs the points"):
        relational.apply({"params": params}, features, action)

    params = dict(params)
    for name in ("relation_proj", "geometry_proj"):
        params[name] = {"kernel": jnp.asarray(rng.normal(size=params[name]["kernel"].shape), jnp.float32)}
    w = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), params)
    F, Fp = np.asarray(features, np.float64), np.asarray(action, np.float64)
    offset = (np.asarray(xyz, np.float64)[:, None] - np.asarray(position, np.float64)[:, :, None]) / 0.3
    geometry = np.concatenate([offset, np.linalg.norm(offset, axis=-1, keepdims=True)], axis=-1)
    similarity = (F @ w["point_key"]["kernel"])[:, None] * (Fp @ w["action_key"]["kernel"])[:, :, None]
    h = (
        (F @ w["point_proj"]["kernel"] + w["point_proj"]["bias"])[:, None]
        + (Fp @ w["action_proj"]["kernel"])[:, :, None]
        + similarity @ w["relation_proj"]["kernel"]
        + geometry @ w["geometry_proj"]["kernel"]
    )  # (b, k, n, 8)
    h = gelu_tanh(gelu_tanh(h) @ w["layers_0"]["kernel"] + w["layers_0"]["bias"])
    expected = (h @ w["out"]["kernel"] + w["out"]["bias"])[..., 0]
    got = np.asarray(relational.apply({"params": params}, features, action, xyz, position))
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)
    assert not np.allclose(
        got, np.asarray(split.apply({"params": split_params}, features, action)), atol=1e-3
    )

    # transposed[k, i] = the logit at p_k with the cup at point i (every point as p, then read at p_k),
    # with the similarity and offset terms live: the roles of points and actions swapped exactly.
    every = np.asarray(relational.apply({"params": params}, features, features, xyz, xyz))  # (b, N as p, N)
    reverse = np.asarray(
        relational.apply(
            {"params": params}, features, action, xyz, position, method=heads.MaskHead.transposed
        )
    )  # (b, k, n)
    want = np.stack([every[j][:, np.asarray(index)[j]].T for j in range(b)])
    np.testing.assert_allclose(reverse, want, rtol=1e-4, atol=1e-4)


def test_success_head_is_an_mlp_of_the_held_feature_and_the_direction(inputs, encoded):
    """HeadConfig.success: the logit is Dense(GELU(Dense(concat(F_p, u)))) (numpy), near 0 (p = 0.5) at
    the start, and a prior without the head gives no logit."""
    cfg = dataclasses.replace(CONFIG, heads=dataclasses.replace(CONFIG.heads, success=True))
    model = MotionPrior(cfg)
    i = inputs
    params = model.init(jax.random.PRNGKey(3), i.xyz, i.features, i.cloud_index, i.position, i.direction)
    motion = model.apply(params, encoded, i.cloud_index, i.position, i.direction, method=MotionPrior.motion)
    head = jax.tree_util.tree_map(np.asarray, params["params"]["success_head"])
    held = np.take_along_axis(np.asarray(encoded), np.asarray(i.cloud_index)[..., None], axis=1)
    x = np.concatenate([held, np.asarray(i.direction)], axis=-1)
    h = gelu_tanh(x @ head["dense0"]["kernel"] + head["dense0"]["bias"])
    want = (h @ head["out"]["kernel"] + head["out"]["bias"])[..., 0]
    np.testing.assert_allclose(np.asarray(motion.success_logit), want, atol=1e-4)
    assert np.abs(want).max() < 0.5
    plain = MotionPrior(CONFIG).apply(
        {"params": {k: v for k, v in params["params"].items() if k != "success_head"}},
        encoded,
        i.cloud_index,
        i.position,
        i.direction,
        method=MotionPrior.motion,
    )
    assert plain.success_logit is None


def test_motion_and_mask_run_on_any_number_of_actions(params, inputs, encoded, run_heads, prediction):
    """The AD loop scores many (p, u) per state with one F: K differs from training's, results agree."""
    index = jnp.tile(inputs.cloud_index, (1, 3))  # K = 12
    position = jnp.take_along_axis(inputs.xyz, index[..., None], axis=1)
    motion, mask_logits = run_heads(params, encoded, index, position, jnp.tile(inputs.direction, (1, 3, 1)))
    assert motion.transform.shape == (B, 3 * K, 4, 4) and mask_logits.shape == (B, 3 * K, N)
    np.testing.assert_allclose(motion.transform[:, 2 * K :], prediction.transform, atol=1e-5)
    np.testing.assert_allclose(mask_logits[:, K : 2 * K], prediction.mask_logits, atol=1e-5)


# ---------------------------------------------------------------- loss, gradients


@pytest.mark.parametrize("moving_weight, success_head", [(1.0, False), (4.0, False), (4.0, True)])
def test_loss_matches_a_numpy_scipy_reimplementation_of_eq6(targets, inputs, moving_weight, success_head):
    rng = np.random.default_rng(12)
    rot6 = rng.normal(size=(B, K, 6))
    rot = np.asarray(rotation_from_6d(jnp.asarray(rot6)), np.float64)
    local_t = rng.normal(size=(B, K, 3)) * 0.05
    pred = SimpleNamespace(
        rotation=jnp.asarray(rot, jnp.float32),
        local_translation=jnp.asarray(local_t, jnp.float32),
        transform=global_motion(
            jnp.asarray(rot, jnp.float32), jnp.asarray(local_t, jnp.float32), inputs.position
        ),
        confidence_logit=jnp.asarray(rng.normal(size=(B, K)), jnp.float32),
        end_state_logit=jnp.asarray(rng.normal(size=(B, K)), jnp.float32),
        mask_logits=jnp.asarray(rng.normal(size=(B, K, N)) * 3, jnp.float32),
        success_logit=jnp.asarray(rng.normal(size=(B, K)) * 2, jnp.float32) if success_head else None,
    )
    valid = np.array([[True, False, True, True], [True, True, False, True]])
    cfg = LossConfig(
        lambda_M=1.3, lambda_L2=4.0, lambda_e=0.7, lambda_c=0.4, moving_weight=moving_weight, lambda_s=0.6
    )
    loss, metrics = motion_prior_loss(pred, targets, jnp.asarray(valid), cfg)

    t = jax.tree_util.tree_map(np.asarray, vars(targets))
    geo = (
        (
            Rotation.from_matrix(rot.reshape(-1, 3, 3)).inv()
            * Rotation.from_matrix(t["local_rotation"].reshape(-1, 3, 3).astype(np.float64))
        )
        .magnitude()
        .reshape(B, K)
    )
    l2 = np.linalg.norm(local_t - t["local_translation"], axis=-1)
    end = bce(np.asarray(pred.end_state_logit), t["end_state"])
    c = 1 / (1 + np.exp(-np.asarray(pred.confidence_logit, np.float64)))
    mask = bce(np.asarray(pred.mask_logits), t["mask"]).mean(-1)
    # The motion term of an action that moved p weighs moving_weight (the fixture: half of them moved).
    assert 0 < t["success"][valid].sum() < valid.sum()
    w = np.where(t["success"], moving_weight, 1.0)
    per_action = (
        mask
        + c * (cfg.lambda_M * w * (geo + cfg.lambda_L2 * l2) + cfg.lambda_e * end)
        - cfg.lambda_c * np.log(c)
    )
    if success_head:  # the success head's BCE against the engine's success, weighted lambda_s
        per_action = per_action + cfg.lambda_s * bce(np.asarray(pred.success_logit), t["success"])
        guess = np.asarray(pred.success_logit) > 0
        np.testing.assert_allclose(
            float(metrics["success_accuracy"]), (guess == t["success"])[valid].mean(), rtol=1e-6
        )
        np.testing.assert_allclose(float(metrics["success_rate"]), t["success"][valid].mean(), rtol=1e-6)
    else:
        assert "success_accuracy" not in metrics
    np.testing.assert_allclose(float(loss), per_action[valid].mean(), rtol=1e-4)
    np.testing.assert_allclose(float(metrics["geodesic"]), geo[valid].mean(), rtol=1e-4)
    mse = ((np.asarray(pred.transform) - t["motion"]) ** 2).mean(axis=(-2, -1))
    np.testing.assert_allclose(float(metrics["transform_mse"]), mse[valid].mean(), rtol=1e-4)
    predicted = np.asarray(pred.mask_logits) > 0
    iou = (predicted & t["mask"]).sum(-1) / (predicted | t["mask"]).sum(-1)
    np.testing.assert_allclose(float(metrics["mask_iou"]), iou[valid].mean(), rtol=1e-5)
    accuracy = ((np.asarray(pred.end_state_logit) > 0) == t["end_state"])[valid].mean()
    np.testing.assert_allclose(float(metrics["end_state_accuracy"]), accuracy, rtol=1e-6)


def test_detached_confidence_keeps_the_motion_gradient_and_the_confidence_optimum(targets, inputs):
    """LossConfig.confidence = "detached": the motion term's gradient does not depend on c, and c's
    gradient is that of Eq. 6's weighted form (so c* = lambda_c / L is the same), checked by hand."""
    rng = np.random.default_rng(5)
    rot = rotation_from_6d(jnp.asarray(rng.normal(size=(B, K, 6)), jnp.float32))
    valid = jnp.ones((B, K), bool)

    def loss(translation, confidence_logit, kind):
        pred = SimpleNamespace(
            rotation=rot,
            local_translation=translation,
            transform=global_motion(rot, translation, inputs.position),
            confidence_logit=confidence_logit,
            end_state_logit=jnp.zeros((B, K)),
            mask_logits=jnp.zeros((B, K, N)),
        )
        return motion_prior_loss(pred, targets, valid, LossConfig(confidence=kind, moving_weight=4.0))

    translation = jnp.asarray(rng.normal(size=(B, K, 3)) * 0.05, jnp.float32)
    low, high = jnp.full((B, K), -2.0), jnp.full((B, K), 3.0)  # c = 0.12 and 0.95
    grad_t = jax.grad(lambda t, c, kind: loss(t, c, kind)[0])
    # Detached: the same translation gradient at any confidence; weighted: scaled by c.
    np.testing.assert_allclose(grad_t(translation, low, "detached"), grad_t(translation, high, "detached"))
    weighted_low, weighted_high = grad_t(translation, low, "weighted"), grad_t(translation, high, "weighted")
    np.testing.assert_allclose(weighted_low * (0.95257 / 0.11920), weighted_high, rtol=2e-3)
    # At c = 1 the two forms move the motion head alike.
    one = jnp.full((B, K), 30.0)
    np.testing.assert_allclose(
        grad_t(translation, one, "detached"), grad_t(translation, one, "weighted"), rtol=1e-5
    )
    # The confidence logit sees the same gradient in both forms.
    grad_c = jax.grad(lambda c, kind: loss(translation, c, kind)[0])
    np.testing.assert_allclose(grad_c(low, "detached"), grad_c(low, "weighted"), rtol=1e-5)
    # The value: mask + L + (c L - lambda_c log c), against the metrics' parts.
    total, metrics = loss(translation, low, "detached")
    c = 1 / (1 + np.exp(2.0))
    motion = float(metrics["motion_loss"])
    expected = float(metrics["mask_bce"]) + motion + c * motion - 0.5 * np.log(c)
    np.testing.assert_allclose(float(total), expected, rtol=1e-5)
    with pytest.raises(InputError, match="LossConfig.confidence: unknown kind 'ignored'"):
        LossConfig(confidence="ignored")


def test_gradients_are_finite_at_identity_rotations():
    """Exactly at R = R_bar (static points) and t_L = t_L_bar: no NaN through atan2 or the norms."""
    eye = jnp.broadcast_to(jnp.eye(3), (1, 2, 3, 3))
    six = jnp.array([[[1.0, 0, 0, 0, 1, 0], [2.0, 0, 0, 0, 3, 0]]])

    def loss(six, translation):
        rotation = rotation_from_6d(six)
        pred = SimpleNamespace(
            rotation=rotation,
            local_translation=translation,
            transform=global_motion(rotation, translation, jnp.ones((1, 2, 3))),
            confidence_logit=jnp.zeros((1, 2)),
            end_state_logit=jnp.zeros((1, 2)),
            mask_logits=jnp.zeros((1, 2, 8)),
        )
        tgt = SimpleNamespace(
            local_rotation=eye,
            local_translation=jnp.zeros((1, 2, 3)),
            motion=jnp.broadcast_to(jnp.eye(4), (1, 2, 4, 4)),
            mask=jnp.zeros((1, 2, 8), bool),
            end_state=jnp.zeros((1, 2), bool),
        )
        return motion_prior_loss(pred, tgt, jnp.ones((1, 2), bool))[0]

    grads = jax.grad(loss, argnums=(0, 1))(six, jnp.zeros((1, 2, 3)))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
    assert np.all(np.isfinite(np.asarray(jax.grad(lambda r: geodesic_distance(r, jnp.eye(3)))(jnp.eye(3)))))


def test_training_gradients_are_finite_and_orders_shuffle_per_key(loss_and_grad, params):
    (loss_a, metrics), grads = loss_and_grad(params, jax.random.PRNGKey(1))
    assert np.isfinite(float(loss_a)) and float(metrics["valid_actions"]) == B * K
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
    assert sum(float(jnp.abs(g).sum()) for g in leaves) > 0
    (loss_again, _), _ = loss_and_grad(params, jax.random.PRNGKey(1))
    assert float(loss_again) == float(loss_a)  # deterministic for one key
    losses = {float(loss_and_grad(params, jax.random.PRNGKey(k))[0][0]) for k in range(2, 6)}
    assert len(losses | {float(loss_a)}) > 1  # another key shuffles the orders: another forward pass


# ---------------------------------------------------------------- configuration


def test_config_json_round_trip_and_clear_errors():
    for cfg in (
        MotionPriorConfig(),
        MotionPriorConfig.small(),
        MotionPriorConfig.tiny(),
        MotionPriorConfig.base(),
    ):
        assert MotionPriorConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(InputError, match="unknown keys"):
        MotionPriorConfig.from_dict({"backbone": {"channels": 3}})
    with pytest.raises(InputError, match="divisible"):
        BackboneConfig(encoder_heads=(3, 4, 8, 16))
    with pytest.raises(InputError, match="cuDNN"):
        BackboneConfig(attention="cudnn")
    with pytest.raises(InputError, match="BackboneConfig.gradients.*gather, scatter"):
        BackboneConfig(gradients="autodiff")
    # A bundle written before the field existed loads with the default.
    assert BackboneConfig.from_dict({"grid_size": 0.05}).gradients == "gather"
    with pytest.raises(InputError, match="multiple of 16"):
        jax.eval_shape(
            lambda x, f: PointTransformer(CONFIG.backbone).init(jax.random.PRNGKey(0), x, f),
            jax.ShapeDtypeStruct((1, 500, 3), jnp.float32),
            jax.ShapeDtypeStruct((1, 500, 6), jnp.float32),
        )


def test_parameter_counts_of_the_presets():
    """base() fits the 16 MiB checkpoint budget in float32; small() is a few hundred K parameters."""

    def count(cfg: MotionPriorConfig, n: int) -> int:
        x = jax.ShapeDtypeStruct((1, n, 3), jnp.float32)
        f = jax.ShapeDtypeStruct((1, n, 6), jnp.float32)
        i = jax.ShapeDtypeStruct((1, 2), jnp.int32)
        u = jax.ShapeDtypeStruct((1, 2, 3), jnp.float32)
        return count_parameters(jax.eval_shape(MotionPrior(cfg).init, jax.random.PRNGKey(0), x, f, i, u, u))

    small, base = count(MotionPriorConfig.small(), 512), count(MotionPriorConfig.base(), 4096)
    assert 1e5 < small < 1e6
    assert 1e6 < base and 4 * base <= 16 * 2**20
