"""SE(3) / SO(3) helpers against MuJoCo's own quaternion routines and scipy's rotations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mjx_iad import geometry

F32 = 2e-6  # float32 tolerance on unit-scale entries (a few ulps)


def _random_rotations(n: int, seed: int) -> Rotation:
    return Rotation.random(n, random_state=seed)


def _pi_rotations(n: int, seed: int, offsets: np.ndarray) -> Rotation:
    """Rotations by pi - offset about random axes (offset 0: exactly pi)."""
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.pi - rng.choice(offsets, size=n)
    return Rotation.from_rotvec(axes * angles[:, None])


def _coordinate_pi_rotations() -> Rotation:
    """Exactly pi about the coordinate axes and the diagonals: every off-diagonal difference is 0."""
    axes = np.array(
        [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1], [1, -1, 1]], float
    )
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return Rotation.from_rotvec(axes * np.pi)


def _mujoco_quat(mat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(mat, dtype=np.float64).reshape(-1))
    return q


def _assert_same_up_to_sign(q: np.ndarray, ref: np.ndarray, atol: float):
    sign = np.where(np.sum(q * ref, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    np.testing.assert_allclose(q, sign * ref, atol=atol)


CASES = {
    "random": _random_rotations(200, 0),
    "exactly_pi": _pi_rotations(200, 1, np.array([0.0])),
    "nearly_pi": _pi_rotations(200, 2, np.array([1e-6, 1e-5, 1e-4, 1e-3])),
    "coordinate_pi": _coordinate_pi_rotations(),
    "identity": Rotation.identity(3),
}


@pytest.fixture(scope="module")
def mat_to_quat():
    return jax.jit(geometry.mat_to_quat)


@pytest.mark.parametrize("case", sorted(CASES))
def test_mat_to_quat_rebuilds_the_matrix_and_matches_mujoco_and_scipy(case, mat_to_quat):
    rot = CASES[case]
    mats = rot.as_matrix()  # (n, 3, 3) float64
    q = np.asarray(mat_to_quat(jnp.asarray(mats, jnp.float32)), np.float64)  # (n, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=F32)
    # The rebuilt matrix is the input (float64 rebuild, so only mat_to_quat's float32 error counts).
    rebuilt = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(rebuilt, mats, atol=5 * F32)
    rebuilt_jax = np.asarray(geometry.quat_to_mat(jnp.asarray(q, jnp.float32)))
    np.testing.assert_allclose(rebuilt_jax, mats, atol=5 * F32)
    # Quaternions equal MuJoCo's and scipy's up to sign.
    _assert_same_up_to_sign(q, np.stack([_mujoco_quat(m) for m in mats]), atol=5 * F32)
    _assert_same_up_to_sign(q, rot.as_quat()[:, [3, 0, 1, 2]], atol=5 * F32)
    # Canonical sign: w >= 0 (at exactly pi, w = 0 up to rounding and either sign is the same rotation).
    assert (q[:, 0] >= -5 * F32).all()
    if case == "random":
        assert (q[:, 0] >= 0).all()


def test_quat_to_mat_matches_mujoco():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = np.zeros((50, 9))
    for i in range(50):
        mujoco.mju_quat2Mat(ref[i], q[i])
    np.testing.assert_allclose(
        np.asarray(geometry.quat_to_mat(jnp.asarray(q, jnp.float32))), ref.reshape(50, 3, 3), atol=F32
    )


def test_quat_mul_and_conj_match_mujoco():
    rng = np.random.default_rng(4)
    a, b = rng.normal(size=(2, 50, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    ref_mul, ref_conj = np.zeros((50, 4)), np.zeros((50, 4))
    for i in range(50):
        mujoco.mju_mulQuat(ref_mul[i], a[i], b[i])
        mujoco.mju_negQuat(ref_conj[i], a[i])
    np.testing.assert_allclose(
        np.asarray(geometry.quat_mul(jnp.asarray(a), jnp.asarray(b))), ref_mul, atol=F32
    )
    np.testing.assert_allclose(np.asarray(geometry.quat_conj(jnp.asarray(a))), ref_conj, atol=F32)


def test_axis_angle_to_mat_matches_scipy():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(50, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(-2 * np.pi, 2 * np.pi, size=50)
    angles[:3] = [0.0, np.pi, -np.pi]
    ref = Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    out = geometry.axis_angle_to_mat(jnp.asarray(axes, jnp.float32), jnp.asarray(angles, jnp.float32))
    np.testing.assert_allclose(np.asarray(out), ref, atol=5 * F32)


def test_transforms_invert_and_apply():
    rng = np.random.default_rng(6)
    rot = _random_rotations(20, 7).as_matrix()
    t = rng.normal(size=(20, 3))
    m = np.asarray(geometry.make_transform(jnp.asarray(rot, jnp.float32), jnp.asarray(t, jnp.float32)))
    ref = np.tile(np.eye(4), (20, 1, 1))
    ref[:, :3, :3], ref[:, :3, 3] = rot, t
    np.testing.assert_allclose(m, ref, atol=F32)
    inv = np.asarray(geometry.inverse_transform(jnp.asarray(m)))
    np.testing.assert_allclose(inv, np.linalg.inv(ref), atol=10 * F32)
    points = rng.normal(size=(30, 3))
    out = np.asarray(geometry.apply_transform(jnp.asarray(m[0]), jnp.asarray(points, jnp.float32)))
    np.testing.assert_allclose(out, points @ rot[0].T + t[0], atol=10 * F32)


def test_geodesic_distance_matches_scipy():
    a, b = _random_rotations(100, 8), _random_rotations(100, 9)
    # include tiny and near-pi relative rotations
    b = Rotation.concatenate(
        [b[:96], a[96:98] * Rotation.from_rotvec([[1e-3, 0, 0], [0, 0, np.pi - 1e-3]])[:2], a[98:]]
    )
    ref = (a.inv() * b).magnitude()
    out = geometry.geodesic_distance(
        jnp.asarray(a.as_matrix(), jnp.float32), jnp.asarray(b.as_matrix(), jnp.float32)
    )
    # arccos loses precision near 0 and pi: |d angle| ~ eps / sin(angle); 1e-3 rad is ample for float32.
    np.testing.assert_allclose(np.asarray(out), ref, atol=1e-3)
    well_conditioned = np.sin(ref) > 0.1
    np.testing.assert_allclose(np.asarray(out)[well_conditioned], ref[well_conditioned], atol=2e-5)


def test_gripper_quat_points_z_into_the_surface():
    rng = np.random.default_rng(10)
    normals = rng.normal(size=(50, 3))
    normals[:4] = [[1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, -1, 0]]
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    q = np.asarray(geometry.gripper_quat(jnp.asarray(normals, jnp.float32)), np.float64)
    z = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()[:, :, 2]
    np.testing.assert_allclose(z, -normals, atol=5 * F32)
