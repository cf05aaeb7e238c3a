"""Online pseudo-anomalies on engine frames, checked against C MuJoCo kinematics and scipy.

Each perturbed frame is re-derived independently: which points belong to the part (MuJoCo's body
tree), the hinge line and slide axis (MuJoCo's ``xanchor`` / ``xaxis`` at the frame's joint values),
the over-travel motion (MuJoCo body poses before and after), rotations (scipy ``Rotation``). Objects:
the two-link cabinet (a drawer and a door) and procedural Door and Safe objects, whose handle, knob
(a continuous joint) and inner door are nested in a door leaf that the engine opens.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from converters.errors import InputError
from converters.urdf2mjcf import convert
from mjx_iad import pseudo_anomalies
from mjx_iad.objects.registry import generate as generate_object
from mjx_iad.observe.camera import CameraConfig
from mjx_iad.observe.pointcloud import PointCloudConfig
from mjx_iad.pseudo_anomalies import KINDS, PseudoAnomalyConfig
from mjx_iad.sim.interaction import Engine, EngineConfig
from mjx_iad.sim.library import LibraryConfig, build_library, to_device
from mjx_iad.sim.template import JOINT_KIND, TemplateConfig, map_chain

B = 4  # frames per batch
N = 256  # points per cloud
ALWAYS = PseudoAnomalyConfig(anomaly_probability=1.0, kind_weights=(1.0, 1.0, 1.0, 1.0))
# Nested parts (a handle, a knob) show few of 256 points: let one point do, and draw the joint-aware kinds.
NESTED = PseudoAnomalyConfig(anomaly_probability=1.0, kind_weights=(1.0, 0.0, 0.0, 1.0), min_points=1)
ENGINE = EngineConfig(camera=CameraConfig(height=64, width=64), cloud=PointCloudConfig(num_points=N))


OBSERVE = jax.jit(pseudo_anomalies.observe_frames, static_argnums=(0, 3))
PERTURB = jax.jit(pseudo_anomalies.perturb, static_argnames=("cfg", "kinds"))


def make_setup(folders: list[str], engine_cfg: EngineConfig):
    lib, meta = build_library(folders, LibraryConfig(num_points=4096))
    models = [mujoco.MjModel.from_xml_path(str(Path(f) / "model.xml")) for f in folders]
    return to_device(lib), meta, Engine(engine_cfg), OBSERVE, PERTURB, models


@pytest.fixture(scope="module")
def setup(two_link_model):
    return make_setup([str(two_link_model.parent)], ENGINE)


@pytest.fixture(scope="module")
def nested_setup(tmp_path_factory):
    """Door (a handle on a door leaf) and Safe (a knob and an inner door on a door leaf); parts never at
    rest, so a nested part's parent has usually moved."""
    root = tmp_path_factory.mktemp("nested_objects")
    folders = []
    for category in ("Door", "Safe"):
        convert(generate_object(category, 7).write(root / f"{category}_urdf"), root / category)
        folders.append(str(root / category))
    return make_setup(folders, dataclasses.replace(ENGINE, rest_probability=0.0))


def frames_and_outputs(setup, cfg: PseudoAnomalyConfig, batches: int, seed: int = 0):
    """(frames, outputs) of ``batches`` batches of B frames, host numpy (one compile per cfg)."""
    lib, _, engine, observe, perturb, _ = setup
    out = []
    for i in range(batches):
        frames = observe(engine, jax.random.PRNGKey(1000 * seed + i), lib, B)
        result = perturb(jax.random.PRNGKey(7000 + 1000 * seed + i), frames, lib, cfg, engine.kinds)
        out.append(jax.device_get((frames, result)))
    return out


class Reference:
    """C MuJoCo's view of one frame of the two-link cabinet: bodies, joints, poses, camera frame."""

    def __init__(self, model: mujoco.MjModel, links: list[str], frame_states: np.ndarray, r_wc, eye):
        self.m = model
        self.d = mujoco.MjData(model)
        self.links = links  # library part index -> link (body) name
        self.r_wc, self.eye = np.asarray(r_wc, float), np.asarray(eye, float)
        key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "rest")
        mujoco.mj_resetDataKeyframe(model, self.d, key)
        self.rest = self.d.qpos.copy()
        for part, link in enumerate(links):  # the frame's slot values onto the joints
            for joint, slot in self.joint_slots(link):
                self.d.qpos[model.jnt_qposadr[joint]] = frame_states[part, slot]
        mujoco.mj_kinematics(model, self.d)

    def parent_moved(self, part: int) -> bool:
        """Whether a joint above the part's body is away from rest in this frame."""
        b = self.m.body_parentid[self.m.body(self.links[part]).id]
        while b > 0:
            for j in range(self.m.body_jntadr[b], self.m.body_jntadr[b] + self.m.body_jntnum[b]):
                if abs(self.d.qpos[self.m.jnt_qposadr[j]] - self.rest[self.m.jnt_qposadr[j]]) > 1e-3:
                    return True
            b = self.m.body_parentid[b]
        return False

    def joint_slots(self, link: str) -> list[tuple[int, int]]:
        body = self.m.body(link).id
        joints = list(range(self.m.body_jntadr[body], self.m.body_jntadr[body] + self.m.body_jntnum[body]))
        slots = map_chain([JOINT_KIND[int(self.m.jnt_type[j])] for j in joints], TemplateConfig().slots)
        return list(zip(joints, slots, strict=True))

    def subtree_points(self, part: int, cloud_body: np.ndarray) -> np.ndarray:
        """(N,) bool: cloud points on the part's body or a body below it (cloud body = MuJoCo id - 1)."""
        root = self.m.body(self.links[part]).id
        inside = np.zeros(self.m.nbody, bool)
        for b in range(1, self.m.nbody):
            a = b
            while a > 0 and a != root:
                a = self.m.body_parentid[a]
            inside[b] = a == root
        return inside[cloud_body + 1]

    def to_camera(self, points_w: np.ndarray) -> np.ndarray:
        return (points_w - self.eye) @ self.r_wc

    def joint_line(self, part: int) -> tuple[np.ndarray, np.ndarray, int]:
        """The part's (single) joint: anchor and unit axis in the camera frame, MuJoCo joint type."""
        (joint, _), *_ = self.joint_slots(self.links[part])
        anchor = self.to_camera(self.d.xanchor[joint])
        axis = self.d.xaxis[joint] @ self.r_wc
        return anchor, axis / np.linalg.norm(axis), int(self.m.jnt_type[joint])

    def body_transform(self, part: int, joint_value: float | None = None) -> np.ndarray:
        """(4, 4) world pose of the part's body, at the frame's state or with its joint at ``joint_value``."""
        d = mujoco.MjData(self.m)
        d.qpos[:] = self.d.qpos
        if joint_value is not None:
            (joint, _), *_ = self.joint_slots(self.links[part])
            d.qpos[self.m.jnt_qposadr[joint]] = joint_value
        mujoco.mj_kinematics(self.m, d)
        body = self.m.body(self.links[part]).id
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = d.xmat[body].reshape(3, 3), d.xpos[body]
        return t


def faced(normals: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unit normals flipped to face the camera at the origin (the cloud's convention)."""
    n = normals / np.linalg.norm(normals, axis=-1, keepdims=True)
    return np.where((np.sum(n * points, axis=-1) > 0)[:, None], -n, n)


def unpack(frames, result, b: int):
    cloud = frames.cloud
    return (
        np.asarray(cloud.xyz[b], float),
        np.asarray(cloud.normal[b], float),
        np.asarray(cloud.body[b]),
        np.asarray(result.xyz[b], float),
        np.asarray(result.normal[b], float),
    )


def check_frame(ref: Reference, frames, result, b: int, cfg: PseudoAnomalyConfig) -> tuple | None:
    """Re-derive frame b's perturbation from MuJoCo / scipy; returns (kind, joint type, part) or None for
    a frame that had to stay normal (no part shows ``min_points`` points)."""
    xyz, normal, body, new_xyz, new_normal = unpack(frames, result, b)
    counts = [ref.subtree_points(p, body).sum() for p in range(len(ref.links))]
    if max(counts) < cfg.min_points:
        assert not result.frame_label[b] and result.part[b] == -1 and not result.point_label[b].any()
        np.testing.assert_array_equal(result.xyz[b], frames.cloud.xyz[b])
        return None
    part, kind = int(result.part[b]), int(result.kind[b])
    mask = ref.subtree_points(part, body)
    assert result.frame_label[b] and kind >= 0 and 0 <= part < len(ref.links)
    assert mask.sum() >= cfg.min_points
    np.testing.assert_array_equal(result.point_label[b], mask)
    # The other points (the static body and the other parts) are bit-for-bit the input.
    np.testing.assert_array_equal(new_xyz[~mask], xyz[~mask])
    np.testing.assert_array_equal(new_normal[~mask], normal[~mask])
    anchor, axis, joint_type = ref.joint_line(part)
    hinged = joint_type == mujoco.mjtJoint.mjJNT_HINGE
    centroid = xyz[mask].mean(axis=0)
    transform = np.asarray(result.transform[b], float)
    name = KINDS[kind]
    if name == "tilt":
        angle, rotation_axis, pivot = float(result.angle[b]), result.rotation_axis[b], result.pivot[b]
        assert np.deg2rad(3.0) - 1e-6 <= abs(angle) <= np.deg2rad(15.0) + 1e-6
        rotation = Rotation.from_rotvec(np.asarray(rotation_axis, float) * angle)
        expected = rotation.apply(xyz[mask] - pivot) + pivot
        np.testing.assert_allclose(new_xyz[mask], expected, atol=2e-5)
        np.testing.assert_allclose(new_normal[mask], faced(rotation.apply(normal[mask]), expected), atol=1e-4)
        if hinged:  # no opening gives it: turned about an axis across the hinge, through the hinge line
            assert abs(np.dot(rotation_axis, axis)) < 1e-4
            foot = anchor + np.dot(centroid - anchor, axis) * axis
            np.testing.assert_allclose(pivot, foot, atol=1e-4)
        else:
            np.testing.assert_allclose(pivot, centroid, atol=1e-5)
    elif name == "offset":
        shift = (new_xyz[mask] - xyz[mask]).mean(axis=0)
        np.testing.assert_allclose(new_xyz[mask], xyz[mask] + shift, atol=2e-5)
        assert 0.01 - 1e-5 <= np.linalg.norm(shift) <= 0.05 + 1e-5
        np.testing.assert_allclose(new_normal[mask], normal[mask], atol=1e-5)
        if not hinged:  # a shift along the slide would be an ordinary opening
            assert abs(np.dot(shift, axis)) < 1e-4
    elif name == "geometry":
        linear = transform[:3, :3]
        np.testing.assert_allclose(linear @ centroid + transform[:3, 3], centroid, atol=2e-5)
        expected = (xyz[mask] - centroid) @ linear.T + centroid
        np.testing.assert_allclose(new_xyz[mask], expected, atol=2e-5)
        nilpotent = linear - np.eye(3)
        if np.allclose(nilpotent @ nilpotent, 0.0, atol=1e-5):  # a shear x + k (e2 . x) e1
            assert 0.1 - 1e-5 <= np.linalg.norm(nilpotent) <= 0.4 + 1e-5
        else:  # a scaling along an orthonormal frame
            np.testing.assert_allclose(linear, linear.T, atol=1e-5)
            change = np.abs(np.linalg.eigvalsh(linear) - 1.0)
            assert np.all((change >= 0.1 - 1e-5) & (change <= 0.3 + 1e-5))
        np.testing.assert_allclose(
            new_normal[mask], faced(normal[mask] @ np.linalg.inv(linear), expected), atol=1e-4
        )
    else:  # over-travel: the joint moved past its opening end (the one farther from rest), posed by MuJoCo
        joint = ref.joint_slots(ref.links[part])[0][0]
        assert ref.m.jnt_limited[joint], "a continuous joint has no limit to travel past"
        low, high = ref.m.jnt_range[joint]
        rest = ref.rest[ref.m.jnt_qposadr[joint]]
        value = float(result.joint_value[b])
        beyond = value - high if abs(high - rest) >= abs(low - rest) else low - value
        assert 0.15 * (high - low) - 1e-5 <= beyond <= 0.5 * (high - low) + 1e-5
        motion_w = ref.body_transform(part, value) @ np.linalg.inv(ref.body_transform(part))
        camera = np.eye(4)
        camera[:3, :3], camera[:3, 3] = ref.r_wc, ref.eye
        motion_c = np.linalg.inv(camera) @ motion_w @ camera
        expected = xyz[mask] @ motion_c[:3, :3].T + motion_c[:3, 3]
        np.testing.assert_allclose(new_xyz[mask], expected, atol=5e-5)
        np.testing.assert_allclose(
            new_normal[mask], faced(normal[mask] @ motion_c[:3, :3].T, expected), atol=1e-4
        )
        assert np.linalg.norm(new_xyz[mask] - xyz[mask], axis=-1).max() > 1e-3  # it shows
    return name, "hinge" if hinged else "slide", part


def check_batches(setup, batches, cfg: PseudoAnomalyConfig):
    """Every frame of the batches re-derived: (list of (object, kind, joint type, part, parent moved), skipped)."""
    _, meta, _, _, _, models = setup
    seen, skipped = [], 0
    for frames, result in batches:
        for b in range(B):
            o = int(frames.object[b])
            ref = Reference(
                models[o],
                meta.part_links[o],
                frames.part_states[b],
                frames.camera_rotation[b],
                frames.camera_position[b],
            )
            tag = check_frame(ref, frames, result, b, cfg)
            if tag is None:
                skipped += 1
            else:
                seen.append((o, *tag, ref.parent_moved(tag[2])))
    return seen, skipped


def test_every_kind_moves_exactly_the_part_by_its_intended_transform(setup):
    """Two-link cabinet, perturbation always on: each kind on the drawer and on the door, re-derived."""
    seen, skipped = check_batches(setup, frames_and_outputs(setup, ALWAYS, batches=12), ALWAYS)
    assert len(seen) + skipped == 12 * B and skipped <= 2
    assert {(kind, joint) for _, kind, joint, _, _ in seen} == {
        (k, j) for k in KINDS for j in ("hinge", "slide")
    }


def test_nested_parts_follow_their_moved_parents(nested_setup):
    """Door and Safe: tilts and over-travel of parts nested in an opened door leaf use the leaf's motion
    (MuJoCo poses the chain), and the Safe's continuous knob is perturbed but never over-travels."""
    _, meta, _, _, _, models = nested_setup
    batches = frames_and_outputs(nested_setup, NESTED, batches=60, seed=2)
    seen, skipped = check_batches(nested_setup, batches, NESTED)
    assert skipped <= 0.1 * len(seen)
    moved = {(kind, o) for o, kind, _, _, parent_moved in seen if parent_moved}
    assert {("tilt", 0), ("tilt", 1), ("over_travel", 0), ("over_travel", 1)} <= moved, moved
    knob = meta.part_links[1].index(
        next(
            models[1].body(b).name
            for b in range(models[1].nbody)
            if models[1].body_jntnum[b] and not models[1].jnt_limited[models[1].body_jntadr[b]]
        )
    )
    assert any(
        o == 1 and part == knob for o, _, _, part, _ in seen
    )  # the knob is perturbed, not over-travelled


def test_default_config_keeps_half_of_the_frames_exactly_normal(setup):
    cfg = PseudoAnomalyConfig()
    batches = frames_and_outputs(setup, cfg, batches=25, seed=1)
    labels = np.concatenate([r.frame_label for _, r in batches])
    # 100 frames, p = 0.5 (a frame where no part shows 8 points is rare): 4 standard deviations either side.
    assert 30 <= labels.sum() <= 70, labels.sum()
    for frames, result in batches:
        normal = ~result.frame_label
        np.testing.assert_array_equal(result.xyz[normal], frames.cloud.xyz[normal])
        np.testing.assert_array_equal(result.normal[normal], frames.cloud.normal[normal])
        assert not result.point_label[normal].any()
        assert (result.part[normal] == -1).all() and (result.kind[normal] == -1).all()
        np.testing.assert_array_equal(
            result.transform[normal], np.broadcast_to(np.eye(4), (normal.sum(), 4, 4))
        )
        anomalous = result.frame_label
        assert (result.point_label[anomalous].sum(axis=-1) >= cfg.min_points).all()
        assert (result.part[anomalous] >= 0).all() and (result.kind[anomalous] >= 0).all()


def test_config_round_trip_and_bad_values():
    cfg = PseudoAnomalyConfig(anomaly_probability=0.3, kind_weights=(1.0, 0.0, 0.0, 2.0))
    assert PseudoAnomalyConfig.from_dict(cfg.to_dict()) == cfg
    hash(cfg)  # static argument of jit
    for bad in (
        {"anomaly_probability": 1.5},
        {"kind_weights": (1.0, 1.0)},
        {"kind_weights": (0.0, 0.0, 0.0, 0.0)},
        {"tilt_degrees": (15.0, 3.0)},
        {"scale_range": (0.5, 1.2)},
    ):
        with pytest.raises(InputError):
            PseudoAnomalyConfig(**bad)
    with pytest.raises(InputError):
        PseudoAnomalyConfig.from_dict({"probability": 0.5})
