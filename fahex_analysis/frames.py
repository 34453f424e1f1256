"""Frame conversions between NED/FRD (PX4, ArduPilot, MAVLink) and the project's ENU/FLU.

Core, not ingest: the readers convert NED/FRD sources on the way in, and the simulator's
writers (``logformat.tlog_writer``, ``logformat.tables``) convert back on the way out, so both
sides use these functions without the core importing a stage.

The project's frames (see docs/platform.md#frames): world ENU (x east, y north, z up), body FLU
(x forward, y left, z up), quaternions scalar first ``(w, x, y, z)`` with ``R(q)`` mapping body
to world.

The one transform, written once:

- world vectors  ``v_enu = T_NE v_ned`` with ``T_NE = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]``
  (swap north/east, flip down to up);
- body vectors   ``v_flu = T_BF v_frd`` with ``T_BF = diag(1, -1, -1)`` (rotation by π about x);
- attitudes      ``R_enu_flu = T_NE · R_ned_frd · T_BF`` (both ``T`` are their own inverse), i.e.
  ``q_enu_flu = q_NE ⊗ q_ned_frd ⊗ q_BF`` with ``q_NE = (0, 1/√2, 1/√2, 0)`` and
  ``q_BF = (0, 1, 0, 0)``.

Check: a level vehicle whose nose points north has ``q_ned_frd = (1, 0, 0, 0)``; in ENU its nose
points along +y, a yaw of +90°, ``q_enu_flu = (cos 45°, 0, 0, sin 45°)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

# scipy.spatial.transform (~0.3 s to import) loads inside the functions converting attitudes:
# ingest of an ENU/FLU log (MCAP, ROS bags) never needs it.

FloatArray = npt.NDArray[np.float64]

T_NE: FloatArray = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_BF: FloatArray = np.diag([1.0, -1.0, -1.0])

# |‖q‖ − 1| up to this is rounding of a unit quaternion (float32 fields give ~1e-7): left as is.
QUATERNION_NORM_TOLERANCE = 1e-3
# ‖q‖ below this (or not finite) is no rotation at all: it has no direction to normalise.
ZERO_NORM = 1e-6


class QuaternionCheck(NamedTuple):
    """What ``check_quaternions`` repaired: rows set to NaN (no rotation), rows normalised."""

    zero_norm: int
    non_unit: int


def check_quaternions(q_wxyz: npt.ArrayLike) -> tuple[FloatArray, QuaternionCheck]:
    """Validate quaternion rows, shape (N, 4): zero-norm rows → NaN, non-unit rows normalised.

    A row is zero-norm when ``‖q‖ < ZERO_NORM`` or its norm overflows, non-unit when
    ``|‖q‖ − 1| > QUATERNION_NORM_TOLERANCE``; other rows (and NaN rows, dropouts) are returned
    bit for bit. Returns the repaired copy (or the input when nothing was repaired) and the counts.
    """
    q = np.asarray(q_wxyz, dtype=np.float64)
    finite = np.all(np.isfinite(q), axis=-1)
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(np.where(finite[..., None], q, 0.0), axis=-1)
    zero = finite & ~(norm >= ZERO_NORM) | finite & ~np.isfinite(norm)
    off = finite & ~zero & (np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE)
    check = QuaternionCheck(int(np.count_nonzero(zero)), int(np.count_nonzero(off)))
    if not (check.zero_norm or check.non_unit):
        return q, check
    out = q.copy()
    out[zero] = np.nan
    out[off] = q[off] / norm[off, None]
    return out, check


def enu_from_ned(v_ned: npt.ArrayLike) -> FloatArray:
    """World vectors NED → ENU; shape (..., 3) in, same shape out."""
    v = np.asarray(v_ned, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_from_enu(v_enu: npt.ArrayLike) -> FloatArray:
    """World vectors ENU → NED (the same swap/flip); shape (..., 3)."""
    return enu_from_ned(v_enu)


def flu_from_frd(v_frd: npt.ArrayLike) -> FloatArray:
    """Body vectors FRD → FLU (y and z negated); shape (..., 3)."""
    v = np.asarray(v_frd, dtype=np.float64)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], axis=-1)


def frd_from_flu(v_flu: npt.ArrayLike) -> FloatArray:
    """Body vectors FLU → FRD; shape (..., 3)."""
    return flu_from_frd(v_flu)


def _conjugate_frames(q_wxyz: npt.ArrayLike) -> FloatArray:
    """``q_NE ⊗ q ⊗ q_BF`` for attitude quaternions, shape (N, 4) or (4,), scalar first."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    single = q.ndim == 1
    q2 = np.atleast_2d(q)
    # scipy normalises; keep NaN rows (dropouts) as NaN instead of letting scipy reject them.
    finite = np.all(np.isfinite(q2), axis=1) & (np.linalg.norm(q2, axis=1) > 0.0)
    out = np.full(q2.shape, np.nan)
    if np.any(finite):
        from scipy.spatial.transform import Rotation

        r = Rotation.from_quat(q2[finite], scalar_first=True)
        r_ne, r_bf = Rotation.from_matrix(T_NE), Rotation.from_matrix(T_BF)
        # Not canonicalised: the product is bilinear, so a sign-continuous input stays continuous.
        # The overall −1 only picks the sign so identity maps to +(cos 45°, 0, 0, sin 45°);
        # applying the conjugation twice still returns the input exactly.
        out[finite] = -(r_ne * r * r_bf).as_quat(scalar_first=True, canonical=False)
    return out[0] if single else out


def q_enu_flu_from_ned_frd(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Attitude quaternion NED/FRD → ENU/FLU, scalar first; shape (N, 4) or (4,)."""
    return _conjugate_frames(q_wxyz)


def q_ned_frd_from_enu_flu(q_wxyz: npt.ArrayLike) -> FloatArray:
    """Attitude quaternion ENU/FLU → NED/FRD (the same conjugation); shape (N, 4) or (4,)."""
    return _conjugate_frames(q_wxyz)


def q_wxyz_from_euler_ned(
    roll: npt.ArrayLike, pitch: npt.ArrayLike, yaw: npt.ArrayLike
) -> FloatArray:
    """Aerospace ZYX Euler angles (rad, NED/FRD) → quaternion NED/FRD scalar first; shape (N, 4)."""
    angles = np.stack(
        [np.asarray(yaw, np.float64), np.asarray(pitch, np.float64), np.asarray(roll, np.float64)],
        axis=-1,
    )
    angles = np.atleast_2d(angles)
    out = np.full((angles.shape[0], 4), np.nan)
    finite = np.all(np.isfinite(angles), axis=1)
    if np.any(finite):
        from scipy.spatial.transform import Rotation

        out[finite] = Rotation.from_euler("ZYX", angles[finite]).as_quat(scalar_first=True)
    return out
