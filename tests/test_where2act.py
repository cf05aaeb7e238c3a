"""The Where2Act-style network of baselines C, D, E: labels against C MuJoCo and the two-link cabinet's
analytic joints read from its MJCF, the loss against a numpy + scikit-learn re-implementation, part
pooling against a known line, permutation equivariance, the dense actionability map, presets, and
overfitting one fixed engine batch (slow).

One engine (N = 256 points, 64 x 64 z-buffer, other parts at random states) makes B = 4 states x K = 16
actions on the two-link cabinet and a procedural Door (a handle nested in a door); one small-preset
network is compiled once per module for its forward pass and once for its Adam step.
"""

from __future__ import annotations

import dataclasses
import json
import xml.etree.ElementTree as ElementTree

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import optax
import pytest
from scipy.spatial.transform import Rotation
from sklearn.metrics import jaccard_score

from converters.errors import InputError
from converters.urdf2mjcf import convert
from mjx_iad.model.where2act import (
    HINGE,
    SLIDE,
    JointPrediction,
    Where2Act,
    Where2ActConfig,
    Where2ActLossConfig,
    Where2ActPrediction,
    count_parameters,
    line_offset,
    pool_joint,
    where2act_labels,
    where2act_loss,
)
from mjx_iad.objects.registry import generate as generate_object
from mjx_iad.objects.storage import TWO_LINK
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.pointcloud import PointCloudConfig
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device

B, K, N = 4, 16, 256
ENGINE = EngineConfig(
    camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=N), other_parts="random"
)
CONFIG = Where2ActConfig.small()


def bce(logits: np.ndarray, targets: np.ndarray) -> np.ndarray:
    p = 1 / (1 + np.exp(-np.asarray(logits, np.float64)))
    return -(targets * np.log(p) + (1 - targets) * np.log(1 - p))


def to_camera(b, i, points_w: np.ndarray) -> np.ndarray:
    """World points of state i -> camera frame (p_c = R_wc^T (p_w - eye))."""
    return (points_w - b.camera_position[i].astype(np.float64)) @ b.camera_rotation[i].astype(np.float64)


def foot_offset(x: np.ndarray, anchor: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Offset from x to its closest point on the line (anchor, unit axis), numpy float64."""
    return anchor + ((x - anchor) @ axis) * axis - x


# ---------------------------------------------------------------------------------------------
# Fixtures
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def library(two_link_model, tmp_path_factory):
    root = tmp_path_factory.mktemp("where2act_objects")
    convert(generate_object("Door", 7).write(root / "Door_urdf"), root / "Door")
    lib, meta = build_library([two_link_model.parent, root / "Door"], LibraryConfig(num_points=2048))
    return to_device(lib), meta


@pytest.fixture(scope="module")
def engine():
    return Engine(ENGINE)


@pytest.fixture(scope="module")
def batch(engine, library):
    """B states over both objects (a mixed batch)."""
    lib, _ = library
    return jax.device_get(engine.generate(jax.random.PRNGKey(7), lib, B, K))


@pytest.fixture(scope="module")
def two_link_batch(engine, library):
    """B states on the two-link cabinet only (same padded shapes: no recompilation)."""
    lib, _ = library
    rows = jax.tree_util.tree_map(lambda x: x[np.array([0, 0])], lib)
    b = jax.device_get(engine.generate(jax.random.PRNGKey(4), rows, B, K))
    return b.replace(object=np.zeros_like(b.object))  # both rows are object 0 of the full library


@pytest.fixture(scope="module")
def labels_of(library):
    lib, _ = library
    run = jax.jit(where2act_labels)
    return lambda b, library_=lib: jax.device_get(run(b, library_))


@pytest.fixture(scope="module")
def model():
    return Where2Act(CONFIG)


@pytest.fixture(scope="module")
def params(model, batch):
    return jax.jit(model.init)(
        jax.random.PRNGKey(0),
        jnp.asarray(batch.cloud.xyz),
        jnp.asarray(batch.cloud.features),
        jnp.asarray(batch.cloud_index),
        jnp.asarray(batch.direction),
    )


@pytest.fixture(scope="module")
def forward(model):
    """Jitted eval-mode forward pass (B, N, K of the module)."""
    return jax.jit(lambda p, xyz, f, ci, u: model.apply(p, xyz, f, ci, u))


@pytest.fixture(scope="module")
def adam_step(model):
    """Jitted Adam step on one batch (train mode: orders shuffled per key) -> (params, opt, metrics, grads)."""
    tx = optax.adam(3e-3)

    @jax.jit
    def step(params, opt_state, key, inputs, labels):
        def loss(p):
            prediction = model.apply(p, *inputs, train=True, rngs={"shuffle": key})
            return where2act_loss(prediction, labels)

        (_, metrics), grads = jax.value_and_grad(loss, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, metrics, grads

    return tx, step


def network_inputs(b):
    return tuple(jnp.asarray(x) for x in (b.cloud.xyz, b.cloud.features, b.cloud_index, b.direction))


# ---------------------------------------------------------------------------------------------
# Labels
# ---------------------------------------------------------------------------------------------


def mujoco_reference(meta, lib_host, o: int, part_states: np.ndarray):
    """C MuJoCo model and data of object o with its parts at the (M, S) slot values, kinematics done."""
    m = mujoco.MjModel.from_xml_path(str(meta.paths[o]) + "/model.xml")
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("rest").id)
    for j, link in enumerate(meta.part_links[o]):
        body = m.body(link).id
        joints = range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body])
        for jnt, slot in zip(joints, np.flatnonzero(lib_host.parts.active[o, j]), strict=True):
            d.qpos[m.jnt_qposadr[jnt]] = part_states[j, slot]
    mujoco.mj_kinematics(m, d)
    return m, d


def check_against_mujoco(b, labels, meta, lib_host) -> dict:
    """Every cloud point's labels against the joint of the nearest jointed body above it in C MuJoCo
    (xaxis / xanchor in the batch's part states). Returns counts of what was checked."""
    counts = {"static": 0, "hinge": 0, "slide": 0, "nested_moved": 0}
    for i in range(b.object.shape[0]):
        o = int(b.object[i])
        m, d = mujoco_reference(meta, lib_host, o, b.part_states[i])
        for n in range(b.cloud.xyz.shape[1]):
            body = int(b.cloud.body[i, n]) + 1  # MuJoCo id
            while body and m.body_jntnum[body] == 0:
                body = m.body_parentid[body]
            if body == 0:
                assert not labels.movable[i, n] and labels.part[i, n] == -1
                np.testing.assert_array_equal(labels.axis[i, n], 0)
                np.testing.assert_array_equal(labels.pivot[i, n], 0)
                counts["static"] += 1
                continue
            jnt = m.body_jntadr[body]
            hinge = m.jnt_type[jnt] == mujoco.mjtJoint.mjJNT_HINGE
            assert labels.movable[i, n]
            assert meta.part_links[o][labels.part[i, n]] == m.body(body).name
            assert labels.joint_type[i, n] == (HINGE if hinge else SLIDE)
            axis = d.xaxis[jnt] @ b.camera_rotation[i].astype(np.float64)
            anchor = to_camera(b, i, d.xanchor[jnt])
            np.testing.assert_allclose(labels.axis[i, n], axis, atol=2e-6)
            x = b.cloud.xyz[i, n].astype(np.float64)
            # The label's anchor may be any point of the line: its offset to the reference line is 0.
            np.testing.assert_allclose(foot_offset(labels.anchor[i, n], anchor, axis), 0, atol=2e-5)
            expected = foot_offset(x, anchor, axis) if hinge else np.zeros(3)
            np.testing.assert_allclose(labels.pivot[i, n], expected, atol=2e-5)
            counts["hinge" if hinge else "slide"] += 1
            parent = m.body_parentid[body]
            while parent and m.body_jntnum[parent] == 0:
                parent = m.body_parentid[parent]
            if parent and np.any(d.qpos[m.jnt_qposadr[m.body_jntadr[parent]]] != 0):
                counts["nested_moved"] += 1  # a part inside another one that is away from rest
    return counts


def test_labels_match_c_mujoco_joint_lines(batch, labels_of, library):
    """The engine's own observed states: per point, part, type, axis and pivot equal C MuJoCo's."""
    lib, meta = library
    labels = labels_of(batch)
    counts = check_against_mujoco(batch, labels, meta, jax.device_get(lib))
    assert counts["static"] > 0 and counts["hinge"] > 100
    np.testing.assert_array_equal(labels.success, batch.success)
    np.testing.assert_array_equal(labels.valid, batch.valid)


def test_labels_follow_nested_parts_moved_by_their_ancestors(batch, labels_of, library):
    """Every part at a random state, nested ones included (a handle turned on an opened door, which the
    engine's sampler never shows), and points spread over every body of both objects (the small handle
    is rarely seen in a 256-point cloud): the joint lines still equal C MuJoCo's in that configuration.
    The labels read only bodies, states and cameras, so the points need not lie on the surfaces."""
    lib, meta = library
    lib_host = jax.device_get(lib)
    rng = np.random.default_rng(0)
    objects = np.arange(B) % 2
    low, high = lib_host.parts.range[..., 0], lib_host.parts.range[..., 1]
    low, high = np.maximum(low, -np.pi), np.minimum(high, np.pi)  # continuous hinges: any angle
    states = rng.uniform(low, high)[objects] * lib_host.parts.active[objects]  # (B, M, S)
    bodies = np.array([len(meta.body_names[o]) for o in objects])
    cloud = batch.cloud.replace(body=(np.arange(N)[None, :] % bodies[:, None]).astype(np.int32))
    moved = batch.replace(object=objects.astype(np.int32), part_states=states.astype(np.float32), cloud=cloud)
    counts = check_against_mujoco(moved, labels_of(moved), meta, lib_host)
    assert counts["nested_moved"] > 50 and counts["slide"] > 50 and counts["static"] > 50


def mjcf_joint_lines(model_xml) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World axis and anchor of every joint at rest, composing the MJCF's body frames (scipy rotations)."""
    out = {}

    def walk(element, position, rotation):
        for body in element.findall("body"):
            pos = np.array([float(v) for v in body.get("pos", "0 0 0").split()])
            w, x, y, z = (float(v) for v in body.get("quat", "1 0 0 0").split())
            child_rotation = rotation * Rotation.from_quat([x, y, z, w])
            child_position = position + rotation.apply(pos)
            for joint in body.findall("joint"):
                axis = np.array([float(v) for v in joint.get("axis", "0 0 1").split()])
                anchor = np.array([float(v) for v in joint.get("pos", "0 0 0").split()])
                out[joint.get("name")] = (
                    child_rotation.apply(axis / np.linalg.norm(axis)),
                    child_position + child_rotation.apply(anchor),
                )
            walk(body, child_position, child_rotation)

    walk(ElementTree.parse(model_xml).getroot().find("worldbody"), np.zeros(3), Rotation.identity())
    return out


def test_two_link_labels_are_the_analytic_drawer_slide_and_door_hinge(
    two_link_batch, labels_of, library, two_link_model
):
    """Read from the MJCF: the drawer slides along world -x, the door turns about world +z through
    (-depth/2 - wall, -width/2); their camera-frame images are the labels of every visible point."""
    _, meta = library
    lines = mjcf_joint_lines(two_link_model)
    slide_axis, _ = lines["joint_0"]
    hinge_axis, hinge_anchor = lines["joint_1"]
    np.testing.assert_allclose(slide_axis, [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(hinge_axis, [0, 0, 1], atol=1e-6)
    expected_anchor = [-TWO_LINK["depth"] / 2 - TWO_LINK["wall"], -TWO_LINK["width"] / 2]
    np.testing.assert_allclose(hinge_anchor[:2], expected_anchor, atol=1e-6)

    b = two_link_batch
    labels = labels_of(b)
    names = meta.body_names[0]
    seen = {"link_0": 0, "link_1": 0, "static": 0}
    for i in range(B):
        r_wc = b.camera_rotation[i].astype(np.float64)
        axis_drawer, axis_door = slide_axis @ r_wc, hinge_axis @ r_wc
        anchor_door = to_camera(b, i, hinge_anchor)
        for n in range(N):
            name = names[b.cloud.body[i, n]]
            x = b.cloud.xyz[i, n].astype(np.float64)
            if name == "link_0":
                assert labels.movable[i, n] and labels.joint_type[i, n] == SLIDE
                np.testing.assert_allclose(labels.axis[i, n], axis_drawer, atol=2e-6)
                np.testing.assert_array_equal(labels.pivot[i, n], 0)
            elif name == "link_1":
                assert labels.movable[i, n] and labels.joint_type[i, n] == HINGE
                np.testing.assert_allclose(labels.axis[i, n], axis_door, atol=2e-6)
                np.testing.assert_allclose(
                    labels.pivot[i, n], foot_offset(x, anchor_door, axis_door), atol=2e-5
                )
                # In the world: the pivot is horizontal and reaches the hinge line x = -0.27, y = -0.4.
                foot_w = (x + labels.pivot[i, n]) @ r_wc.T + b.camera_position[i]
                np.testing.assert_allclose(foot_w[:2], expected_anchor, atol=2e-5)
            else:
                assert not labels.movable[i, n]
                name = "static"
            seen[name] += 1
    assert min(seen.values()) > 20, seen
    # The per-part table holds the same two lines.
    np.testing.assert_array_equal(labels.part_type[:, :2], [[SLIDE, HINGE]] * B)
    np.testing.assert_allclose(labels.part_axis[:, 0], slide_axis @ b.camera_rotation, atol=2e-6)


def test_gather_reindexes_points_and_recomputes_the_pivot(batch, labels_of):
    """An augmentation's index map and noisy points: fields move with their points; the pivot is the
    offset of the noisy point to the same hinge line."""
    labels = labels_of(batch)
    rng = np.random.default_rng(1)
    index = np.stack([rng.choice(N, N) for _ in range(B)]).astype(np.int32)  # with repeats, as refills
    moved = np.take_along_axis(batch.cloud.xyz, index[..., None], axis=1)
    noisy = moved + rng.normal(scale=0.003, size=moved.shape).astype(np.float32)
    out = jax.device_get(labels.gather(jnp.asarray(index), jnp.asarray(noisy)))
    for name in ("movable", "part", "joint_type", "axis", "anchor"):
        expected = np.take_along_axis(
            getattr(labels, name),
            index.reshape(index.shape + (1,) * (getattr(labels, name).ndim - 2)),
            axis=1,
        )
        np.testing.assert_array_equal(getattr(out, name), expected)
    for i, n in zip(*np.nonzero(out.hinge), strict=True):
        axis, anchor = out.axis[i, n].astype(np.float64), out.anchor[i, n].astype(np.float64)
        np.testing.assert_allclose(out.pivot[i, n], foot_offset(noisy[i, n], anchor, axis), atol=1e-5)
    assert np.all(out.pivot[~out.hinge] == 0) and out.hinge.sum() > 50
    np.testing.assert_array_equal(out.success, labels.success)


# ---------------------------------------------------------------------------------------------
# Loss and pooling
# ---------------------------------------------------------------------------------------------


def random_prediction(rng: np.random.Generator, b: int, k: int, n: int) -> Where2ActPrediction:
    axis = rng.normal(size=(b, n, 3))
    return Where2ActPrediction(
        movable_logit=jnp.asarray(rng.normal(size=(b, n)) * 2, jnp.float32),
        type_logits=jnp.asarray(rng.normal(size=(b, n, 2)), jnp.float32),
        axis=jnp.asarray(axis / np.linalg.norm(axis, axis=-1, keepdims=True), jnp.float32),
        pivot=jnp.asarray(rng.normal(size=(b, n, 3)) * 0.2, jnp.float32),
        actionability_logit=jnp.asarray(rng.normal(size=(b, k)) * 2, jnp.float32),
    )


def test_loss_and_metrics_match_numpy_and_scikit_learn(batch, labels_of):
    labels = labels_of(batch)
    labels = labels.replace(valid=labels.valid & (np.arange(K) % 5 != 0))  # some invalid actions
    pred = random_prediction(np.random.default_rng(2), B, K, N)
    cfg = Where2ActLossConfig(
        actionability=1.3, movable=0.7, joint_type=0.9, axis=1.1, pivot=4.0, actionability_positive_weight=2.0
    )
    loss, metrics = where2act_loss(pred, labels, cfg)
    p = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), pred)
    valid, success, movable, hinge = labels.valid, labels.success, labels.movable, labels.hinge
    prob = 1 / (1 + np.exp(-p.actionability_logit))
    action = -(2.0 * success * np.log(prob) + (1 - success) * np.log(1 - prob))
    type_probability = np.exp(p.type_logits) / np.exp(p.type_logits).sum(-1, keepdims=True)
    type_ce = -np.log(np.take_along_axis(type_probability, labels.joint_type[..., None], -1)[..., 0])
    cosine = np.abs(np.sum(p.axis * labels.axis, -1))
    pivot = np.linalg.norm(p.pivot - labels.pivot, axis=-1)
    terms = {
        "actionability_bce": action[valid].mean(),
        "movable_bce": bce(p.movable_logit, movable).mean(),
        "joint_type_ce": type_ce[movable].mean(),
        "axis_loss": (1 - cosine[movable]).mean(),
        "pivot_loss": pivot[hinge].mean(),
    }
    weights = [1.3, 0.7, 0.9, 1.1, 4.0]
    np.testing.assert_allclose(
        float(loss), sum(w * t for w, t in zip(weights, terms.values(), strict=True)), rtol=1e-5
    )
    for name, value in terms.items():
        np.testing.assert_allclose(float(metrics[name]), value, rtol=1e-5, err_msg=name)
    accuracy = ((p.actionability_logit > 0) == success)[valid].mean()
    iou = np.mean([jaccard_score(movable[i], p.movable_logit[i] > 0) for i in range(B)])
    type_accuracy = (np.argmax(p.type_logits, -1) == labels.joint_type)[movable].mean()
    angle = np.degrees(np.arccos(np.clip(cosine, 0, 1)))[movable].mean()
    np.testing.assert_allclose(float(metrics["actionability_accuracy"]), accuracy, rtol=1e-6)
    np.testing.assert_allclose(float(metrics["movable_iou"]), iou, rtol=1e-5)
    np.testing.assert_allclose(float(metrics["joint_type_accuracy"]), type_accuracy, rtol=1e-6)
    np.testing.assert_allclose(float(metrics["axis_error_deg"]), angle, rtol=1e-4)
    np.testing.assert_allclose(float(metrics["pivot_error_m"]), pivot[hinge].mean(), rtol=1e-5)
    np.testing.assert_allclose(float(metrics["success_rate"]), success[valid].mean(), rtol=1e-6)
    assert float(metrics["hinge_points"]) == hinge.sum() > 0


def test_perfect_joints_cost_nothing_and_the_axis_is_sign_free(batch, labels_of):
    labels = labels_of(batch)
    pred = random_prediction(np.random.default_rng(3), B, K, N)
    pred = pred.replace(
        axis=jnp.asarray(np.where(np.arange(N)[None, :, None] % 2, -1, 1) * labels.axis),  # half flipped
        pivot=jnp.asarray(labels.pivot),
        type_logits=jnp.asarray(np.eye(2)[labels.joint_type] * 40.0),
    )
    _, metrics = where2act_loss(pred, labels)
    assert float(metrics["axis_loss"]) < 1e-6 and float(metrics["axis_error_deg"]) < 0.1
    assert float(metrics["pivot_error_m"]) < 1e-5 and float(metrics["joint_type_accuracy"]) == 1.0


def test_pool_joint_recovers_a_known_hinge_line():
    """Points around a line with noisy axes of both signs and exact pivots: the pooled axis is the line's
    direction, the origin lies on it, the type is the weighted mean; zero-weight points do not count."""
    rng = np.random.default_rng(4)
    direction = np.array([0.3, -0.8, 0.5]) / np.linalg.norm([0.3, -0.8, 0.5])
    anchor = np.array([0.2, 0.1, 4.8])
    x = rng.normal(size=(1, N, 3)) * 0.3 + anchor
    axes = direction + rng.normal(size=(1, N, 3)) * 0.05
    axes *= np.where(rng.uniform(size=(1, N, 1)) < 0.5, -1, 1) / np.linalg.norm(axes, axis=-1, keepdims=True)
    weight = (rng.uniform(size=(1, N)) < 0.6).astype(np.float32)
    logits = np.where(weight[..., None] > 0, [2.0, 0.0], [-5.0, 5.0])  # outside the segment: a slide
    joints = JointPrediction(
        movable_logit=jnp.zeros((1, N)),
        type_logits=jnp.asarray(logits, jnp.float32),
        axis=jnp.asarray(axes, jnp.float32),
        pivot=jnp.asarray(foot_offset_batch(x, anchor, direction), jnp.float32),
    )
    pooled = jax.device_get(pool_joint(jnp.asarray(x, jnp.float32), joints, jnp.asarray(weight)))
    assert abs(pooled.axis[0] @ direction) > 0.999
    np.testing.assert_allclose(
        foot_offset(pooled.origin[0].astype(np.float64), anchor, direction), 0, atol=1e-4
    )
    np.testing.assert_allclose(pooled.type_probability[0], np.exp([2, 0]) / np.exp([2, 0]).sum(), rtol=1e-5)
    assert pooled.weight[0] == weight.sum()


def foot_offset_batch(x: np.ndarray, anchor: np.ndarray, axis: np.ndarray) -> np.ndarray:
    return anchor + ((x - anchor) @ axis)[..., None] * axis - x


def test_line_offset_is_perpendicular_and_reaches_the_line():
    rng = np.random.default_rng(5)
    points, anchor = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    axis = rng.normal(size=(50, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    offset = np.asarray(line_offset(jnp.asarray(points), jnp.asarray(anchor), jnp.asarray(axis)), np.float64)
    np.testing.assert_allclose(np.sum(offset * axis, -1), 0, atol=1e-5)
    np.testing.assert_allclose(np.cross(points + offset - anchor, axis), 0, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# Network
# ---------------------------------------------------------------------------------------------


def distinct_cell_cloud(rng: np.random.Generator, n: int, cell: float, extent: int = 8) -> np.ndarray:
    """(n, 3) points ~5 m away, one per grid cell, whose mean is exactly a cell corner (mirror pairs of
    cells and zero-mean jitter within 0.3 cells), so re-centring keeps every point inside its cell."""
    flat = rng.choice(extent * (2 * extent) ** 2, size=n // 2, replace=False)
    half = np.stack(np.unravel_index(flat, (extent, 2 * extent, 2 * extent)), axis=-1) - [0, extent, extent]
    cells = np.concatenate([half, -half - 1]).astype(np.float64)
    jitter = rng.uniform(-0.3, 0.3, size=cells.shape)
    jitter -= jitter.mean(axis=0)
    return ((cells + 0.5 + jitter) * cell + [0.1, -0.2, 5.0]).astype(np.float32)


def test_outputs_are_equivariant_to_point_permutations(forward, params):
    """Clouds 1 and 3 are clouds 0 and 2 with permuted points and re-indexed actions: per-point outputs
    permute with them and the actionability of the same actions is unchanged (eval mode)."""
    rng = np.random.default_rng(6)
    xyz, features, index, perms = [], [], [], []
    for _ in range(2):
        x0 = distinct_cell_cloud(rng, N, CONFIG.backbone.grid_size)
        f0 = rng.uniform(0, 1, size=(N, 6)).astype(np.float32)
        i0 = rng.choice(N, K).astype(np.int32)
        perm = rng.permutation(N)
        xyz += [x0, x0[perm]]
        features += [f0, f0[perm]]
        index += [i0, np.argsort(perm)[i0].astype(np.int32)]
        perms.append(perm)
    u = rng.normal(size=(B, K, 3))
    u[1], u[3] = u[0], u[2]
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    out = jax.device_get(
        forward(
            params, *(jnp.asarray(np.stack(v)) for v in (xyz, features, index)), jnp.asarray(u, jnp.float32)
        )
    )
    for name in ("movable_logit", "type_logits", "axis", "pivot"):
        value = getattr(out, name)
        assert np.all(np.isfinite(value)) and np.abs(value[0]).mean() > 1e-3, name
        for j, perm in enumerate(perms):
            np.testing.assert_allclose(value[2 * j + 1], value[2 * j][perm], atol=1e-4, err_msg=name)
    np.testing.assert_allclose(out.actionability_logit[1], out.actionability_logit[0], atol=1e-4)
    np.testing.assert_allclose(out.actionability_logit[3], out.actionability_logit[2], atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(out.axis, axis=-1), 1, atol=1e-5)
    assert out.actionability_logit.shape == (B, K) and out.type_logits.shape == (B, N, 2)


def test_actionability_map_scores_every_point_and_direction_like_actionability(model, params, batch):
    """The split dense map at (i, u_j) equals the per-action head on the pair (i, u_j)."""
    directions = 5
    rng = np.random.default_rng(7)
    u = rng.normal(size=(B, directions, 3))
    u = jnp.asarray(u / np.linalg.norm(u, axis=-1, keepdims=True), jnp.float32)

    @jax.jit
    def run(p, xyz, f):
        features = model.apply(p, xyz, f, method=Where2Act.encode)
        dense = model.apply(p, features, u, method=Where2Act.actionability_map)  # (B, N, D)
        index = jnp.broadcast_to(jnp.arange(N, dtype=jnp.int32)[None, :, None], (B, N, directions))
        pairs = model.apply(
            p,
            features,
            index.reshape(B, -1),
            jnp.broadcast_to(u[:, None], (B, N, directions, 3)).reshape(B, -1, 3),
            method=Where2Act.actionability,
        )
        return dense, pairs.reshape(B, N, directions)

    dense, pairs = run(params, jnp.asarray(batch.cloud.xyz), jnp.asarray(batch.cloud.features))
    assert dense.shape == (B, N, directions)
    np.testing.assert_allclose(np.asarray(dense), np.asarray(pairs), atol=1e-5)


def test_config_round_trip_errors_and_preset_sizes():
    for cfg in (Where2ActConfig(), Where2ActConfig.small(), Where2ActConfig.base()):
        assert Where2ActConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert Where2ActLossConfig.from_dict(Where2ActLossConfig(pivot=2.0).to_dict()) == Where2ActLossConfig(
        pivot=2.0
    )
    with pytest.raises(InputError, match="unknown keys"):
        Where2ActConfig.from_dict({"heads": {"hidden": [3]}})
    with pytest.raises(InputError, match="positive layer size"):
        dataclasses.replace(CONFIG.heads, joint_hidden=())

    def count(cfg: Where2ActConfig, n: int) -> int:
        x = jax.ShapeDtypeStruct((1, n, 3), jnp.float32)
        f = jax.ShapeDtypeStruct((1, n, 6), jnp.float32)
        i = jax.ShapeDtypeStruct((1, 2), jnp.int32)
        u = jax.ShapeDtypeStruct((1, 2, 3), jnp.float32)
        return count_parameters(jax.eval_shape(Where2Act(cfg).init, jax.random.PRNGKey(0), x, f, i, u))

    small, base = count(Where2ActConfig.small(), 512), count(Where2ActConfig.base(), 4096)
    assert 1e5 < small < 1e6
    assert 1e6 < base and 4 * base <= 16 * 2**20, base


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------


def test_loss_is_finite_with_non_zero_gradients_in_every_module(params, adam_step, batch, labels_of):
    tx, step = adam_step
    labels = labels_of(batch)
    _, _, metrics, grads = step(params, tx.init(params), jax.random.PRNGKey(1), network_inputs(batch), labels)
    assert np.isfinite(float(metrics["loss"])) and float(metrics["valid_actions"]) > 0
    for module in ("backbone", "action_head", "joint_head"):
        leaves = [np.asarray(g) for g in jax.tree_util.tree_leaves(grads["params"][module])]
        assert all(np.all(np.isfinite(g)) for g in leaves), module
        assert sum(np.abs(g).sum() for g in leaves) > 0, module


@pytest.mark.slow
def test_the_network_overfits_one_fixed_batch(params, adam_step, forward, batch, labels_of):
    """150 Adam steps on one engine batch (train mode): actionability and joints are learnt."""
    tx, step = adam_step
    labels = labels_of(batch)
    inputs = network_inputs(batch)
    success_rate = float(labels.success[labels.valid].mean())
    assert 0.1 < success_rate < 0.9  # both classes present: accuracy > 0.95 is not a constant guess
    p, opt_state = params, tx.init(params)
    for i in range(150):
        p, opt_state, metrics, _ = step(p, opt_state, jax.random.PRNGKey(100 + i), inputs, labels)
    _, final = where2act_loss(forward(p, *inputs), labels)
    final = {k: float(v) for k, v in final.items()}
    assert final["actionability_accuracy"] > 0.95, final
    assert final["axis_error_deg"] < 10.0, final
    assert final["movable_iou"] > 0.9 and final["joint_type_accuracy"] > 0.95, final
    assert final["pivot_error_m"] < 0.1, final
