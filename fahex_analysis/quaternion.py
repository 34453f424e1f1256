"""Vectorised unit-quaternion helpers, scalar first ``(w, x, y, z)``.

Conventions (see docs/conventions.md): ``R(q)`` maps body to world; ``quat_multiply(a, b)`` is the
Hamilton product ``a ⊗ b`` (apply b first, then a). All functions broadcast over leading axes.
They are hand-written rather than ``scipy.spatial.transform.Rotation`` because the simulator and
the controllers call them on tiny batches tens of thousands of times, where Rotation's per-call
overhead dominates; the tests pin them against scipy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def cross3(a: Array, b: Array) -> Array:
    """Cross product over the last axis (3); ``np.cross`` costs ~50 µs a call in the hot loops."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = ay * bz - az * by
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def quat_multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b``; shapes (..., 4)."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def quat_conjugate(q: Array) -> Array:
    """Conjugate (the inverse of a unit quaternion); shape (..., 4)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: Array) -> Array:
    """Scale to unit norm; shape (..., 4)."""
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_rotate(q: Array, v: Array) -> Array:
    """``R(q) v``: body vector to world; q (..., 4), v (..., 3)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross3(u, v)
    return v + w * t + cross3(u, t)


def quat_rotate_inverse(q: Array, v: Array) -> Array:
    """``R(q)ᵀ v``: world vector to body; q (..., 4), v (..., 3)."""
    w = q[..., :1]
    u = -q[..., 1:]
    t = 2.0 * cross3(u, v)
    return v + w * t + cross3(u, t)


def matrix_from_quaternion(q: Array) -> Array:
    """Rotation matrix ``R(q)`` (body→world); q (..., 4) → (..., 3, 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty((*q.shape[:-1], 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quat_exp(rotvec: Array) -> Array:
    """Unit quaternion of a rotation vector [rad]; (..., 3) → (..., 4)."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half)/angle → 1/2 as angle → 0; the series keeps small angles exact to round-off.
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    scale = np.where(small, 0.5 - angle * angle / 48.0, np.sin(half) / safe)
    return np.concatenate((np.cos(half), rotvec * scale), axis=-1)


def quat_log(q: Array) -> Array:
    """Rotation vector [rad] of a unit quaternion, shortest rotation; (..., 4) → (..., 3)."""
    sign = np.where(q[..., :1] < 0.0, -1.0, 1.0)
    qs = q * sign
    vec = qs[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, qs[..., :1])
    small = s < 1e-12
    scale = np.where(
        small, 2.0 / np.where(small, qs[..., :1], 1.0), angle / np.where(small, 1.0, s)
    )
    return vec * scale


def quat_from_euler_zyx(yaw: Array, pitch: Array, roll: Array) -> Array:
    """Quaternion of intrinsic ZYX (yaw, pitch, roll) Euler angles [rad]."""
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    return np.stack(
        (
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ),
        axis=-1,
    )


def euler_zyx_from_quaternion(q: Array) -> Array:
    """Intrinsic ZYX Euler angles ``(roll, pitch, yaw)`` [rad] of q; (..., 4) → (..., 3)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack((roll, pitch, yaw), axis=-1)
