"""Compiled (numba) simulator: the plant's RK4 step, the IMU, the estimator, and ``fly``, the
whole closed loop (physics, sensors, estimator, controller) over a range of physics steps.

The 1 kHz loop is the simulator's hot spot; per step in Python it cost ~200 µs of call overhead
whatever the batch, compiled one run costs ~5–10 µs. The RK4 step uses the same equations as
``physics.Dynamics`` (``tests/test_sim.py`` checks it to round-off); the controller's
tick is ``control/kernels.py``'s, which the replay also runs. ``tests/test_sim_speed_oracle.py``
pins the loop's timing (when a command, an IMU or a Vicon sample takes effect) against runs
recorded before it was compiled. First use compiles for ~30 s; numba caches it on disk."""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.kernels import (
    control_rows,
    cross,
    qexp,
    qlog,
    qmul,
    qrot,
    start_rows,
)
from fahex_analysis.sim.physics import Dynamics, Forcing, RigidState

Array = NDArray[np.float64]
_G = 9.81


# Inlined (numba IR): a call would pay a reference-count round trip on each of its 12 arrays.
@numba.njit(cache=True, fastmath=False, inline="always")
def _deriv(
    x: Array, w_cmd: Array, wind: Array, drag: Array, plate_arm: Array, plate: Array,
    force_world: Array, force_arm: Array, mass: float, inertia: Array, f1t: Array, f2t: Array,
    tau: float, out: Array, sf: Array,
) -> None:  # fmt: skip
    # x = [p(3), v(3), q(4), w(3), rotor(6)]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # R(q) (body→world)
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    # relative air velocity and external force in body axes (Rᵀ)
    dvx, dvy, dvz = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]
    vb0 = r00 * dvx + r10 * dvy + r20 * dvz
    vb1 = r01 * dvx + r11 * dvy + r21 * dvz
    vb2 = r02 * dvx + r12 * dvy + r22 * dvz
    fe0 = r00 * force_world[0] + r10 * force_world[1] + r20 * force_world[2]
    fe1 = r01 * force_world[0] + r11 * force_world[1] + r21 * force_world[2]
    fe2 = r02 * force_world[0] + r12 * force_world[1] + r22 * force_world[2]
    pl0 = -plate[0] * vb0 * abs(vb0)
    pl1 = -plate[1] * vb1 * abs(vb1)
    pl2 = -plate[2] * vb2 * abs(vb2)
    f0 = -drag[0] * vb0 * abs(vb0) + pl0 + fe0
    f1 = -drag[1] * vb1 * abs(vb1) + pl1 + fe1
    f2 = -drag[2] * vb2 * abs(vb2) + pl2 + fe2
    t0 = plate_arm[1] * pl2 - plate_arm[2] * pl1 + force_arm[1] * fe2 - force_arm[2] * fe1
    t1 = plate_arm[2] * pl0 - plate_arm[0] * pl2 + force_arm[2] * fe0 - force_arm[0] * fe2
    t2 = plate_arm[0] * pl1 - plate_arm[1] * pl0 + force_arm[0] * fe1 - force_arm[1] * fe0
    for i in range(6):
        om = x[13 + i]
        u = om * abs(om)
        f0 += f1t[i, 0] * u
        f1 += f1t[i, 1] * u
        f2 += f1t[i, 2] * u
        t0 += f2t[i, 0] * u
        t1 += f2t[i, 1] * u
        t2 += f2t[i, 2] * u
        out[13 + i] = (w_cmd[i] - om) / tau
    sf[0] = f0 / mass
    sf[1] = f1 / mass
    sf[2] = f2 / mass
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3] = r00 * sf[0] + r01 * sf[1] + r02 * sf[2]
    out[4] = r10 * sf[0] + r11 * sf[1] + r12 * sf[2]
    out[5] = r20 * sf[0] + r21 * sf[1] + r22 * sf[2] - _G
    wx, wy, wz = x[10], x[11], x[12]
    jx, jy, jz = inertia[0] * wx, inertia[1] * wy, inertia[2] * wz
    out[10] = (t0 - (wy * jz - wz * jy)) / inertia[0]
    out[11] = (t1 - (wz * jx - wx * jz)) / inertia[1]
    out[12] = (t2 - (wx * jy - wy * jx)) / inertia[2]
    # q̇ = ½ q ⊗ (0, ω)
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)


@numba.njit(cache=True, fastmath=False)
def rk4_batch(
    xs: Array, w_cmd: Array, wind: Array, drag: Array, plate_arm: Array, plate: Array,
    force_world: Array, force_arm: Array, mass: float, inertia: Array, f1t: Array, f2t: Array,
    tau: float, w_min: float, w_max: float, dt: float,
) -> None:  # fmt: skip
    """Advance every row of xs (B, 19) by one RK4 step in place."""
    n = xs.shape[1]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    sf = np.empty(3)
    for b in range(xs.shape[0]):
        x = xs[b]
        wc, wi, dr, pa, pl = w_cmd[b], wind[b], drag[b], plate_arm[b], plate[b]
        fw, fa = force_world[b], force_arm[b]
        _deriv(x, wc, wi, dr, pa, pl, fw, fa, mass, inertia, f1t, f2t, tau, k1, sf)
        for j in range(n):
            tmp[j] = x[j] + 0.5 * dt * k1[j]
        _deriv(tmp, wc, wi, dr, pa, pl, fw, fa, mass, inertia, f1t, f2t, tau, k2, sf)
        for j in range(n):
            tmp[j] = x[j] + 0.5 * dt * k2[j]
        _deriv(tmp, wc, wi, dr, pa, pl, fw, fa, mass, inertia, f1t, f2t, tau, k3, sf)
        for j in range(n):
            tmp[j] = x[j] + dt * k3[j]
        _deriv(tmp, wc, wi, dr, pa, pl, fw, fa, mass, inertia, f1t, f2t, tau, k4, sf)
        for j in range(n):
            x[j] = x[j] + (dt / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        norm = np.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for j in range(6, 10):
            x[j] /= norm
        for j in range(13, 19):
            x[j] = min(max(x[j], w_min), w_max)


def pack(state: RigidState) -> Array:
    """RigidState → (B, 19) array [p, v, q, w, rotor]."""
    return np.ascontiguousarray(np.concatenate(state, axis=-1))


def step_compiled(dyn: Dynamics, xs: Array, forcing: Forcing, dt: float) -> None:
    """One RK4 step of all rows of xs in place, with the plant of ``dyn``."""
    b = xs.shape[0]

    def rows(a: Array) -> Array:
        if a.ndim == 2 and a.shape[0] == b and a.flags.c_contiguous and a.dtype == np.float64:
            return a
        return np.ascontiguousarray(np.broadcast_to(a, (b, a.shape[-1])), dtype=np.float64)

    rk4_batch(
        xs, rows(forcing.w_cmd), rows(forcing.wind), rows(forcing.drag), rows(forcing.drag_arm),
        rows(forcing.plate_drag), rows(forcing.force_world), rows(forcing.force_arm),
        dyn.mass, np.ascontiguousarray(dyn.inertia), dyn.f1_t, dyn.f2_t, dyn.tau,
        dyn.plant.speed_min_rad_s, dyn.plant.speed_max_rad_s, dt,
    )  # fmt: skip


@numba.njit(cache=True, fastmath=False)
def predict_rows(est: Array, imu: Array, dt: float) -> None:
    """IMU propagation of every row in place: est (B, 13) [p, v, q, w], imu (B, 6) [acc, gyro]."""
    for b in range(est.shape[0]):
        x, m = est[b], imu[b]
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        hw, hx, hy, hz = qexp(m[3] * dt, m[4] * dt, m[5] * dt)
        pw, px, py, pz = qmul(qw, qx, qy, qz, hw, hx, hy, hz)
        norm = math.sqrt(pw * pw + px * px + py * py + pz * pz)
        a0, a1, a2 = qrot(qw, qx, qy, qz, m[0], m[1], m[2])
        acc = (a0 - 0.0, a1 - 0.0, a2 - _G)
        for i in range(3):
            v = x[3 + i]
            x[3 + i] = v + acc[i] * dt
            x[i] = x[i] + v * dt + 0.5 * acc[i] * dt * dt
            x[10 + i] = m[3 + i]
        x[6], x[7], x[8], x[9] = pw / norm, px / norm, py / norm, pz / norm


@numba.njit(cache=True, fastmath=False)
def correct_rows(
    est: Array, p_meas: Array, q_meas: Array, k_p: float, k_v: float, k_q: float
) -> None:
    """Vicon correction of every row in place; gains already multiplied by the Vicon period."""
    for b in range(est.shape[0]):
        x = est[b]
        for i in range(3):
            innov = p_meas[b, i] - x[i]
            x[i] = x[i] + k_p * innov
            x[3 + i] = x[3 + i] + k_v * innov
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        mw, mx, my, mz = q_meas[b, 0], q_meas[b, 1], q_meas[b, 2], q_meas[b, 3]
        rx, ry, rz = qlog(*qmul(qw, -qx, -qy, -qz, mw, mx, my, mz))
        hw, hx, hy, hz = qexp(k_q * rx, k_q * ry, k_q * rz)
        pw, px, py, pz = qmul(qw, qx, qy, qz, hw, hx, hy, hz)
        norm = math.sqrt(pw * pw + px * px + py * py + pz * pz)
        x[6], x[7], x[8], x[9] = pw / norm, px / norm, py / norm, pz / norm


@numba.njit(cache=True, fastmath=False)
def imu_rows(
    xs: Array, wind: Array, drag: Array, plate_arm: Array, plate: Array, force_world: Array,
    force_arm: Array, mass: float, f1: Array, e1t: Array, e2t: Array, vib_amp: Array,
    phase: Array, omega_h: float, vib_accel: float, vib_gyro: float, accel_bias: Array,
    gyro_bias: Array, noise: Array, accel_sigma: float, gyro_sigma: float, imu: Array,
    wrench: Array,
) -> None:  # fmt: skip
    """One IMU sample of every row: imu (B, 6) [specific force + bias + noise + vibration,
    rate + bias + noise + vibration] and the external wrench (B, 6) at the CoM, body axes.

    The same equations as ``physics.external_wrench`` / ``Dynamics.specific_force`` and the
    vibration model of ``runner.simulate_batch`` (rotor imbalance along the rotor-plane basis).
    """
    amp_c = np.empty(6)
    amp_s = np.empty(6)
    for b in range(xs.shape[0]):
        x = xs[b]
        qw, ux, uy, uz = x[6], -x[7], -x[8], -x[9]
        vr = qrot(qw, ux, uy, uz, x[3] - wind[b, 0], x[4] - wind[b, 1], x[5] - wind[b, 2])
        fe = qrot(qw, ux, uy, uz, force_world[b, 0], force_world[b, 1], force_world[b, 2])
        pl0 = -plate[b, 0] * vr[0] * abs(vr[0])
        pl1 = -plate[b, 1] * vr[1] * abs(vr[1])
        pl2 = -plate[b, 2] * vr[2] * abs(vr[2])
        pl = (pl0, pl1, pl2)
        t_pl = cross(plate_arm[b, 0], plate_arm[b, 1], plate_arm[b, 2], pl0, pl1, pl2)
        t_fe = cross(force_arm[b, 0], force_arm[b, 1], force_arm[b, 2], fe[0], fe[1], fe[2])
        for j in range(6):
            om = x[13 + j]
            c, s = math.cos(phase[b, j]), math.sin(phase[b, j])
            amp = vib_amp[b, j] * (om / omega_h) ** 2
            amp_c[j] = amp * c
            amp_s[j] = amp * s
        for i in range(3):
            force = -drag[b, i] * vr[i] * abs(vr[i]) + pl[i] + fe[i]
            thrust = 0.0
            va1, va2, vg1, vg2 = 0.0, 0.0, 0.0, 0.0
            for j in range(6):
                om = x[13 + j]
                thrust += f1[i, j] * (om * abs(om))
                va1 += e1t[i, j] * amp_c[j]
                va2 += e2t[i, j] * amp_s[j]
                vg1 += e1t[i, j] * amp_s[j]
                vg2 += e2t[i, j] * amp_c[j]
            specific = (thrust + force) / mass
            imu[b, i] = (
                specific + accel_bias[b, i] + accel_sigma * noise[b, i] + vib_accel * (va1 + va2)
            )
            imu[b, 3 + i] = (
                x[10 + i] + gyro_bias[b, i] + gyro_sigma * noise[b, 3 + i] + vib_gyro * (vg1 - vg2)
            )
            wrench[b, i] = force
            wrench[b, 3 + i] = t_pl[i] + t_fe[i]


# -- the whole closed loop, compiled ------------------------------------------------------------


class LoopConst(NamedTuple):
    """Scalars of ``fly``: rates as divisors of the physics rate, noise scales, plant limits."""

    n_steps: int  # physics steps of the run (the loop visits n = 0 … n_steps)
    dt: float  # physics step [s]
    imu_div: int
    vic_div: int
    esc_div: int
    ctrl_div: int
    vicon_lat: int  # Vicon latency [physics steps]
    esc_delay: int  # ESC telemetry delay [physics steps]
    dt_imu: float  # IMU period [s] (the estimator's prediction step)
    mass: float  # plant mass [kg]
    tau: float  # motor time constant [s]
    w_min: float  # plant rotor speed limits [rad/s]
    w_max: float
    omega_h: float  # mean hover rotor speed [rad/s] (vibration amplitude reference)
    vib_accel: float
    vib_gyro: float
    accel_sigma: float
    gyro_sigma: float
    vicon_p_sigma: float  # [m]
    vicon_q_sigma: float  # [rad]
    rpm_quantum: float  # ESC telemetry resolution [rpm]
    k_p: float  # estimator gains times the Vicon period
    k_v: float
    k_q: float
    any_gust: bool
    has_load: bool
    turb_rate_hz: float
    turb_intensity: float
    jet_speed: float  # [m/s]
    jet_decay_length: float  # [m]
    jet_width: float  # [m]


class LoopArrays(NamedTuple):
    """Constant arrays of ``fly``: plant, per-run rows (B, k), streams (n, B, k), schedule."""

    inertia: Array  # (3,) plant inertia diagonal
    f1t: Array  # (6, 3)
    f2t: Array  # (6, 3)
    f1: Array  # (3, 6)
    e1t: Array  # (3, 6) rotor-plane basis, transposed
    e2t: Array
    drag: Array  # (B, 3)
    plate: Array  # (B, 3)
    plate_arm: Array  # (B, 3)
    hook_arm: Array  # (B, 3)
    gust: NDArray[np.bool_]  # (B,)
    vib_amp: Array  # (B, 6)
    fan: Array  # (3,) fan position, world [m]
    jet_axis: Array  # (3,) unit jet axis (for the speed field)
    jet_dir: Array  # (3,) unit jet direction (for the wind vector)
    turbulence: Array  # (n_turb, B, 3)
    accel_bias: Array  # (n_imu, B, 3)
    gyro_bias: Array  # (n_imu, B, 3)
    imu_noise: Array  # (n_imu, B, 6)
    vicon_noise: Array  # (n_vic, B, 6)
    ctrl_noise: Array  # (n_ctrl, B, 6) injected feedback noise
    setpoint_index: NDArray[np.int64]  # (n_ctrl,) setpoint in force at each controller tick
    setpoint_p: Array  # (S, 3)
    setpoint_q: Array  # (S, 4)
    force_x: Array  # (n_steps + 1,) load force along world x [N] (used when has_load)
    prm: Array  # controller parameters (control/kernels.py PRM layout)
    model_mass: Array  # (M,)
    model_inertia: Array  # (M, 3, 3)
    model_fbinv: Array  # (M, 6, 6)


class LoopState(NamedTuple):
    """What ``fly`` advances in place, so a run can be flown in chunks."""

    xs: Array  # (B, 19) true state [p, v, q, w, rotor]
    est: Array  # (B, 13) estimate [p, v, q, w]
    phase: Array  # (B, 6) rotor phases [rad]
    rotor_hist: Array  # (esc_delay + 1, B, 6) rotor speeds of the last steps (ring)
    w_cmd: Array  # (B, 6) the controller's latest command
    w_applied: Array  # (B, 6) the command held over the current step
    wind: Array  # (B, 3) wind held over the current step
    force_world: Array  # (B, 3) load force held over the current step
    imu_now: Array  # (B, 6) latest IMU sample
    w_meas: Array  # (B, 6) latest ESC speeds [rad/s]
    ctrl_in: Array  # (B, 38)
    ctrl_state: Array  # (B, 37)
    counters: NDArray[np.int64]  # [Vicon samples taken, Vicon samples applied, controller started]


class LoopLogs(NamedTuple):
    """What ``fly`` records."""

    imu: Array  # (n_imu, B, 6)
    state: Array  # (n_imu, B, 13)
    truth: Array  # (n_imu, B, 13)
    wrench: Array  # (n_imu, B, 6)
    esc_rpm: NDArray[np.float32]  # (n_esc, B, 6)
    vicon_p: Array  # (n_vic, B, 3)
    vicon_q: Array  # (n_vic, B, 4)
    ctrl: Array  # (n_ctrl, B, 50)


@numba.njit(cache=True, fastmath=False)
def _jet_speed(p: Array, c: LoopConst, a: LoopArrays) -> float:
    """Mean jet wind speed [m/s] at p (3,): ``disturbance.jet_speed_field`` for one row."""
    r0, r1, r2 = p[0] - a.fan[0], p[1] - a.fan[1], p[2] - a.fan[2]
    along = r0 * a.jet_axis[0] + r1 * a.jet_axis[1] + r2 * a.jet_axis[2]
    q0 = r0 - along * a.jet_axis[0]
    q1 = r1 - along * a.jet_axis[1]
    q2 = r2 - along * a.jet_axis[2]
    dist_perp2 = q0 * q0 + q1 * q1 + q2 * q2
    decay = (1.0 + 2.0 / c.jet_decay_length) / (1.0 + max(along, 0.0) / c.jet_decay_length)
    profile = math.exp(-0.5 * dist_perp2 / c.jet_width**2)
    return c.jet_speed * decay * profile if along > 0.0 else 0.0


@numba.njit(cache=True, fastmath=False)
def _vicon_sample(j: int, c: LoopConst, a: LoopArrays, s: LoopState, logs: LoopLogs) -> None:
    """Vicon sample j of every row: true pose plus noise, attitude in the w ≥ 0 hemisphere."""
    for b in range(s.xs.shape[0]):
        x, e = s.xs[b], a.vicon_noise[j, b]
        for i in range(3):
            logs.vicon_p[j, b, i] = x[i] + c.vicon_p_sigma * e[i]
        hw, hx, hy, hz = qexp(
            c.vicon_q_sigma * e[3], c.vicon_q_sigma * e[4], c.vicon_q_sigma * e[5]
        )
        mw, mx, my, mz = qmul(x[6], x[7], x[8], x[9], hw, hx, hy, hz)
        sign = -1.0 if mw < 0.0 else 1.0
        q = logs.vicon_q[j, b]
        q[0], q[1], q[2], q[3] = mw * sign, mx * sign, my * sign, mz * sign


@numba.njit(cache=True, fastmath=False, inline="always")
def _put(dst: Array, d0: int, src: Array, s0: int, k: int) -> None:
    """dst[b, d0:d0+k] = src[b, s0:s0+k] for every row b; a loop, because numba's sliced
    assignment costs ~0.2 µs a call (a step makes a dozen)."""
    for b in range(dst.shape[0]):
        for i in range(k):
            dst[b, d0 + i] = src[b, s0 + i]


@numba.njit(cache=True, fastmath=False, inline="always")
def _put_shared(dst: Array, d0: int, src: Array) -> None:
    """dst[b, d0:d0+len(src)] = src for every row b."""
    for b in range(dst.shape[0]):
        for i in range(src.shape[0]):
            dst[b, d0 + i] = src[i]


@numba.njit(cache=True, fastmath=False)
def fly(n_from: int, n_to: int, c: LoopConst, a: LoopArrays, s: LoopState, logs: LoopLogs) -> None:
    """Physics steps n_from ≤ n < n_to of the closed loop, every row (run) of the batch.

    Each step: the disturbances and the rotor command are held over the step (a command the
    controller computes at step n acts from step n + 1 on); the IMU samples and the estimator
    predicts, then applies the Vicon samples that have arrived; the ESC reports the delayed,
    quantised rotor speeds; Vicon samples the pose; the controller ticks; RK4 advances.
    """
    batch = s.xs.shape[0]
    n_hist = c.esc_delay + 1
    for n in range(n_from, min(n_to, c.n_steps + 1)):
        t = n * c.dt
        if c.any_gust:
            k_turb = min(int(t * c.turb_rate_hz), a.turbulence.shape[0] - 1)
            for b in range(batch):
                speed = _jet_speed(s.xs[b], c, a)
                for i in range(3):
                    turb = c.turb_intensity * a.turbulence[k_turb, b, i]
                    s.wind[b, i] = speed * (a.jet_dir[i] + turb) if a.gust[b] else 0.0
        if c.has_load:
            for b in range(batch):
                s.force_world[b, 0] = a.force_x[n]
        _put(s.w_applied, 0, s.w_cmd, 0, 6)

        if n % c.imu_div == 0:
            k = n // c.imu_div
            imu_rows(
                s.xs, s.wind, a.drag, a.plate_arm, a.plate, s.force_world, a.hook_arm, c.mass,
                a.f1, a.e1t, a.e2t, a.vib_amp, s.phase, c.omega_h, c.vib_accel, c.vib_gyro,
                a.accel_bias[k], a.gyro_bias[k], a.imu_noise[k], c.accel_sigma, c.gyro_sigma,
                s.imu_now, logs.wrench[k],
            )  # fmt: skip
            _put(logs.imu[k], 0, s.imu_now, 0, 6)
            if n:
                predict_rows(s.est, s.imu_now, c.dt_imu)
            else:
                _put(s.est, 10, s.imu_now, 3, 3)
            # Samples taken at earlier steps whose latency has passed, oldest first.
            while s.counters[1] < s.counters[0] and s.counters[1] * c.vic_div + c.vicon_lat <= n:
                j = s.counters[1]
                correct_rows(s.est, logs.vicon_p[j], logs.vicon_q[j], c.k_p, c.k_v, c.k_q)
                s.counters[1] += 1
            _put(logs.state[k], 0, s.est, 0, 13)
            _put(logs.truth[k], 0, s.xs, 0, 13)
        if n % c.esc_div == 0:
            delayed = (
                s.rotor_hist[(n - c.esc_delay) % n_hist] if n >= c.esc_delay else s.rotor_hist[0]
            )
            for b in range(batch):
                for i in range(delayed.shape[1]):
                    rpm = delayed[b, i] * 60.0 / (2.0 * math.pi)
                    rpm32 = np.float32(np.rint(rpm / c.rpm_quantum) * c.rpm_quantum)
                    logs.esc_rpm[n // c.esc_div, b, i] = rpm32
                    s.w_meas[b, i] = np.float64(rpm32) * (2.0 * math.pi) / 60.0
        if n % c.vic_div == 0:
            _vicon_sample(n // c.vic_div, c, a, s, logs)
            s.counters[0] += 1
        if n % c.ctrl_div == 0:
            kc = n // c.ctrl_div
            i_sp = a.setpoint_index[kc]
            inp = s.ctrl_in
            _put(inp, 0, s.est, 0, 13)
            _put(inp, 13, s.imu_now, 0, 6)
            _put(inp, 19, s.w_meas, 0, 6)
            _put_shared(inp, 25, a.setpoint_p[i_sp])
            _put_shared(inp, 28, a.setpoint_q[i_sp])
            _put(inp, 32, a.ctrl_noise[kc], 0, 6)
            if s.counters[2] == 0:
                start_rows(inp, a.prm, s.ctrl_state)
                s.counters[2] = 1
            control_rows(
                inp, s.ctrl_state, logs.ctrl[kc], a.prm, a.model_mass, a.model_inertia,
                a.model_fbinv,
            )  # fmt: skip
            _put(s.w_cmd, 0, logs.ctrl[kc], 31, 6)
        if n == c.n_steps:
            break
        rk4_batch(
            s.xs, s.w_applied, s.wind, a.drag, a.plate_arm, a.plate, s.force_world, a.hook_arm,
            c.mass, a.inertia, a.f1t, a.f2t, c.tau, c.w_min, c.w_max, c.dt,
        )  # fmt: skip
        for b in range(batch):
            for i in range(6):
                s.phase[b, i] = s.phase[b, i] + s.xs[b, 13 + i] * c.dt
        _put(s.rotor_hist[(n + 1) % n_hist], 0, s.xs, 13, 6)
