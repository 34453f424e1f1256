"""Quaternion helpers pinned against scipy's Rotation (scalar-last there, scalar-first here)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from fahex_analysis.quaternion import (
    euler_zyx_from_quaternion,
    matrix_from_quaternion,
    quat_conjugate,
    quat_exp,
    quat_from_euler_zyx,
    quat_log,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
)

Array = NDArray[np.float64]
N = 200


def to_scipy(q_wxyz: Array) -> Rotation:
    """Our (w, x, y, z) → scipy Rotation (which stores (x, y, z, w))."""
    return Rotation.from_quat(np.roll(q_wxyz, -1, axis=-1))


def from_scipy(rot: Rotation) -> Array:
    """scipy Rotation → our (w, x, y, z)."""
    return np.roll(rot.as_quat(), 1, axis=-1)


def assert_same_rotation(a: Array, b: Array) -> None:
    """Equal as rotations: equal quaternions up to the sign (q and −q)."""
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    np.testing.assert_allclose(a * sign, b, atol=1e-14)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240517)


@pytest.fixture
def quats(rng: np.random.Generator) -> Array:
    """Random unit quaternions, both signs of w present; (N, 4)."""
    return quat_normalize(rng.normal(size=(N, 4)))


def test_scalar_first_layout() -> None:
    """90° about z: ours (cos 45°, 0, 0, sin 45°), scipy's (0, 0, sin 45°, cos 45°)."""
    s = math.sqrt(0.5)
    np.testing.assert_allclose(from_scipy(Rotation.from_euler("z", 90, degrees=True)), [s, 0, 0, s])
    np.testing.assert_allclose(quat_exp(np.array([0.0, 0.0, math.pi / 2])), [s, 0, 0, s])


def test_rotation_maps_body_to_world() -> None:
    """A vehicle yawed +90°: its body x axis (forward) points along world +y."""
    q = quat_exp(np.array([0.0, 0.0, math.pi / 2]))
    np.testing.assert_allclose(quat_rotate(q, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(quat_rotate_inverse(q, np.array([0, 1.0, 0])), [1, 0, 0], atol=1e-15)
    # Rolled +90° about body x: body y (left) points up.
    q_roll = quat_exp(np.array([math.pi / 2, 0.0, 0.0]))
    np.testing.assert_allclose(quat_rotate(q_roll, np.array([0, 1.0, 0])), [0, 0, 1], atol=1e-15)


def test_rotate_matches_scipy(quats: Array, rng: np.random.Generator) -> None:
    v = rng.normal(size=(N, 3))
    rot = to_scipy(quats)
    np.testing.assert_allclose(quat_rotate(quats, v), rot.apply(v), atol=1e-14)
    np.testing.assert_allclose(quat_rotate_inverse(quats, v), rot.inv().apply(v), atol=1e-14)


def test_matrix_matches_scipy_and_rotate(quats: Array, rng: np.random.Generator) -> None:
    mats = matrix_from_quaternion(quats)
    np.testing.assert_allclose(mats, to_scipy(quats).as_matrix(), atol=1e-15)
    v = rng.normal(size=(N, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", mats, v), quat_rotate(quats, v), atol=1e-14)
    # q and −q are the same rotation.
    np.testing.assert_allclose(matrix_from_quaternion(-quats), mats, atol=1e-15)


def test_product_order_applies_right_factor_first(quats: Array, rng: np.random.Generator) -> None:
    """a ⊗ b rotates by b first, then by a: R(a ⊗ b) = R(a) R(b) (scipy: a * b)."""
    a, b = quats, np.roll(quats, 1, axis=0)
    ab = quat_multiply(a, b)
    np.testing.assert_allclose(
        matrix_from_quaternion(ab), (to_scipy(a) * to_scipy(b)).as_matrix(), atol=1e-14
    )
    v = rng.normal(size=(N, 3))
    np.testing.assert_allclose(quat_rotate(ab, v), quat_rotate(a, quat_rotate(b, v)), atol=1e-13)
    # Concretely: yaw 90° then (in world) roll 90° ≠ the other order.
    yaw = quat_exp(np.array([0, 0, math.pi / 2]))
    roll = quat_exp(np.array([math.pi / 2, 0, 0]))
    x = np.array([1.0, 0, 0])
    np.testing.assert_allclose(quat_rotate(quat_multiply(roll, yaw), x), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(quat_rotate(quat_multiply(yaw, roll), x), [0, 1, 0], atol=1e-15)


def test_conjugate_is_inverse(quats: Array) -> None:
    ident = quat_multiply(quats, quat_conjugate(quats))
    np.testing.assert_allclose(ident, np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(quat_normalize(3.0 * quats), axis=-1), 1.0)


def test_log_exp_match_scipy_rotvec(quats: Array, rng: np.random.Generator) -> None:
    rotvec = quat_log(quats)
    np.testing.assert_allclose(rotvec, to_scipy(quats).as_rotvec(), atol=1e-13)
    # Shortest rotation: angle ≤ π, and q, −q give the same vector.
    assert np.all(np.linalg.norm(rotvec, axis=-1) <= math.pi + 1e-12)
    np.testing.assert_allclose(quat_log(-quats), rotvec, atol=1e-13)
    vecs = rng.normal(size=(N, 3))
    assert_same_rotation(quat_exp(vecs), from_scipy(Rotation.from_rotvec(vecs)))
    small = vecs[: N // 2] * (math.pi / 2 / np.linalg.norm(vecs[: N // 2], axis=-1, keepdims=True))
    np.testing.assert_allclose(quat_log(quat_exp(small)), small, atol=1e-14)


@pytest.mark.parametrize("scale", [0.0, 1e-14, 1e-10, 1e-7, 1e-4])
def test_log_exp_small_angles(scale: float, rng: np.random.Generator) -> None:
    """Tiny rotations stay exact to round-off relative to their size (no 0/0)."""
    v = rng.normal(size=(20, 3)) * scale
    q = quat_exp(v)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quat_log(q), v, rtol=1e-9, atol=1e-22)
    np.testing.assert_allclose(q, from_scipy(Rotation.from_rotvec(v)), atol=1e-16)


def test_euler_zyx_matches_scipy(rng: np.random.Generator) -> None:
    """Intrinsic ZYX: q = Rz(yaw) Ry(pitch) Rx(roll); scipy "ZYX" with (yaw, pitch, roll)."""
    yaw = rng.uniform(-math.pi, math.pi, N)
    pitch = rng.uniform(-1.5, 1.5, N)
    roll = rng.uniform(-math.pi, math.pi, N)
    q = quat_from_euler_zyx(yaw, pitch, roll)
    ref = from_scipy(Rotation.from_euler("ZYX", np.stack((yaw, pitch, roll), axis=-1)))
    assert_same_rotation(q, ref)
    back = euler_zyx_from_quaternion(q)  # (roll, pitch, yaw)
    np.testing.assert_allclose(back, np.stack((roll, pitch, yaw), axis=-1), atol=1e-12)
    # Product form: Rz ⊗ Ry ⊗ Rx.
    zero = np.zeros(N)
    composed = quat_multiply(
        quat_from_euler_zyx(yaw, zero, zero),
        quat_multiply(
            quat_from_euler_zyx(zero, pitch, zero), quat_from_euler_zyx(zero, zero, roll)
        ),
    )
    np.testing.assert_allclose(composed, q, atol=1e-14)


def test_broadcasting_over_leading_axes(rng: np.random.Generator) -> None:
    q = quat_normalize(rng.normal(size=(5, 7, 4)))
    v = rng.normal(size=(5, 7, 3))
    assert quat_rotate(q, v).shape == (5, 7, 3)
    assert matrix_from_quaternion(q).shape == (5, 7, 3, 3)
    assert quat_log(q).shape == (5, 7, 3)
    np.testing.assert_allclose(quat_rotate(q, v)[2, 3], quat_rotate(q[2, 3], v[2, 3]))
    # One quaternion applied to many vectors.
    np.testing.assert_allclose(
        quat_rotate(q[0, 0], v),
        to_scipy(q[0, 0]).apply(v.reshape(-1, 3)).reshape(5, 7, 3),
        atol=1e-14,
    )
