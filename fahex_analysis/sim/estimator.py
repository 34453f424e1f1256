"""The companion computer's state estimator: a fixed-gain (steady-state) Kalman filter fusing the
500 Hz IMU with 250 Hz Vicon — the equivalent of the lab's EKF at its steady state, batched.

Prediction at every IMU sample: attitude integrates the gyro, velocity the rotated specific
force, position the velocity. Correction at every Vicon arrival: position/velocity from the
position innovation (second-order observer gains), attitude from the rotation-vector innovation.
The angular rate handed to the controllers is the gyro sample (the EKF does not filter it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.sim.params import SimParams

Array = NDArray[np.float64]


class Estimate(NamedTuple):
    """Estimated state (B, ...): p, v world; q; w body."""

    p: Array
    v: Array
    q: Array
    w: Array


def pack(est: Estimate) -> Array:
    """Estimate → (B, 13) [p, v, q, w], the layout the compiled steps update in place."""
    return np.ascontiguousarray(np.concatenate(est, axis=-1), dtype=np.float64)


def unpack(x: Array) -> Estimate:
    """(B, 13) → Estimate (views)."""
    return Estimate(x[:, 0:3], x[:, 3:6], x[:, 6:10], x[:, 10:13])


def predict(est: Estimate, acc: Array, gyro: Array, dt: float) -> Estimate:
    """IMU propagation over dt [s] (compiled: ``kernel.predict_rows``)."""
    from fahex_analysis.sim.kernel import predict_rows

    x = pack(est)
    imu = np.ascontiguousarray(np.concatenate((acc, gyro), axis=-1), dtype=np.float64)
    predict_rows(x, imu, dt)
    return unpack(x)


def correct(
    est: Estimate, p_meas: Array, q_meas: Array, dt_meas: float, params: SimParams
) -> Estimate:
    """Vicon correction; dt_meas is the Vicon period [s] (compiled: ``kernel.correct_rows``)."""
    from fahex_analysis.sim.kernel import correct_rows

    x = pack(est)
    correct_rows(
        x, np.ascontiguousarray(p_meas, dtype=np.float64),
        np.ascontiguousarray(q_meas, dtype=np.float64), *gains(params, dt_meas),
    )  # fmt: skip
    return unpack(x)


def gains(params: SimParams, dt_meas: float) -> tuple[float, float, float]:
    """(position, velocity, attitude) gains times the Vicon period, as the correction uses them."""
    return (
        params.est_position_gain * dt_meas,
        params.est_velocity_gain * dt_meas,
        params.est_attitude_gain * dt_meas,
    )
