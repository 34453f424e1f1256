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

from fahex_analysis.quaternion import (
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_rotate,
)
from fahex_analysis.sim.params import SimParams
from fahex_analysis.vehicle import G

Array = NDArray[np.float64]
E3 = np.array([0.0, 0.0, 1.0])


class Estimate(NamedTuple):
    """Estimated state (B, ...): p, v world; q; w body."""

    p: Array
    v: Array
    q: Array
    w: Array


def predict(est: Estimate, acc: Array, gyro: Array, dt: float) -> Estimate:
    """IMU propagation over dt [s]."""
    q = quat_multiply(est.q, quat_exp(gyro * dt))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    a_world = quat_rotate(est.q, acc) - G * E3
    v = est.v + a_world * dt
    p = est.p + est.v * dt + 0.5 * a_world * dt * dt
    return Estimate(p, v, q, gyro)


def correct(
    est: Estimate, p_meas: Array, q_meas: Array, dt_meas: float, params: SimParams
) -> Estimate:
    """Vicon correction; dt_meas is the Vicon period [s]."""
    innov = p_meas - est.p
    p = est.p + params.est_position_gain * dt_meas * innov
    v = est.v + params.est_velocity_gain * dt_meas * innov
    dq = quat_log(quat_multiply(quat_conjugate(est.q), q_meas))
    q = quat_multiply(est.q, quat_exp(params.est_attitude_gain * dt_meas * dq))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return Estimate(p, v, q, est.w)
