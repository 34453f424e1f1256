"""Compiled (numba) per-sample kernels of the control law: the one implementation behind both the
simulator's tick-by-tick ``controller_step`` and the replay's whole-log ``evaluate_log``.

Each kernel loops over rows (runs of a batch, or ticks of a log) of packed float64 arrays, so a
control tick of a whole batch is one call instead of ~200 small numpy calls. The arithmetic
follows the numpy formulation operation by operation (no fastmath; sums of 3-vectors left to
right, as ``np.linalg.norm`` does); only the order of the 3×3 and 6×6 matrix–vector sums differs
from ``np.einsum``'s, at round-off. ``tests/test_sim_speed_paths.py`` holds the numpy oracle.

This module imports numba: import it inside the functions that use it (start-up stays fast).

Packed layouts (columns of the last axis):

- inputs ``IN`` (38): p 0:3, v 3:6, q 6:10, w 10:13, acc 13:16, gyro 16:19, w_meas 19:25,
  p_cmd 25:28, q_cmd 28:32, noise 32:38 (``ControllerInputs`` order).
- state ``ST`` (37): reference p 0:3, v 3:6, q 6:10, w 10:13; filter states (channel-major,
  [value, derivative]) acc 13:19, gyro 19:25, esc 25:37.
- outputs ``OUT`` (50): p_ref 0:3, v_ref 3:6, a_ref 6:9, q_ref 9:13, w_ref 13:16, dw_ref 16:19,
  nu 19:25, u 25:31, w_cmd 31:37, saturated 37, y_dot0 38:44, u0 44:50.
- parameters ``PRM`` (23): k_p, k_v, k_q, k_w; w_p, zeta_p, v_max, a_max, w_q, zeta_q, rate_max,
  accel_max; dt; A_d (row-major, 4); B_d (2); speed_min, speed_max; is_indi, apply_noise.
- model: mass (M,), inertia (M, 3, 3), F_B⁻¹ (M, 6, 6); row r uses model r % M.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from fahex_analysis.vehicle import G

Array = NDArray[np.float64]

N_IN = 38
N_ST = 37
N_OUT = 50
N_REF = 19
N_PRM = 23

_jit = numba.njit(cache=True, fastmath=False)


# -- quaternion and vector helpers on scalars (same expressions as fahex_analysis.quaternion) ----


@_jit
def qmul(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    """Hamilton product a ⊗ b."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@_jit
def qexp(rx: float, ry: float, rz: float) -> tuple[float, float, float, float]:
    """Unit quaternion of a rotation vector [rad]."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    half = 0.5 * angle
    # sin(half)/angle → 1/2 as angle → 0; the series keeps small angles exact to round-off.
    scale = 0.5 - angle * angle / 48.0 if angle < 1e-8 else math.sin(half) / angle
    return math.cos(half), rx * scale, ry * scale, rz * scale


@_jit
def qlog(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Rotation vector [rad] of a unit quaternion, shortest rotation."""
    sign = -1.0 if w < 0.0 else 1.0
    w, x, y, z = w * sign, x * sign, y * sign, z * sign
    s = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 / w if s < 1e-12 else 2.0 * math.atan2(s, w) / s
    return x * scale, y * scale, z * scale


@_jit
def cross(
    ax: float, ay: float, az: float, bx: float, by: float, bz: float
) -> tuple[float, float, float]:
    """a × b."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@_jit
def qrot(
    w: float, ux: float, uy: float, uz: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """R(q) v with q = (w, u); pass −u for Rᵀ v (as ``quat_rotate_inverse`` does)."""
    cx, cy, cz = cross(ux, uy, uz, vx, vy, vz)
    tx, ty, tz = 2.0 * cx, 2.0 * cy, 2.0 * cz
    dx, dy, dz = cross(ux, uy, uz, tx, ty, tz)
    return vx + w * tx + dx, vy + w * ty + dy, vz + w * tz + dz


# -- the control law, one row ----------------------------------------------------------------


@_jit
def _feedback_row(x: Array, prm: Array, fb: Array) -> None:
    """fb (9,) = [angular rate for the error controller, accelerometer, gyro], noise applied."""
    noise = prm[22] != 0.0
    indi = prm[21] != 0.0
    for i in range(3):
        g_n = x[35 + i] if noise else 0.0
        fb[i] = x[10 + i] + g_n if noise else x[10 + i]
        fb[3 + i] = x[13 + i] + x[32 + i] if (noise and indi) else x[13 + i]
        fb[6 + i] = x[16 + i] + g_n if noise else x[16 + i]


@_jit
def _clip(a: float, lo: float, hi: float) -> float:
    return min(max(a, lo), hi)


@_jit
def _reference_row(st: Array, x: Array, prm: Array, o: Array) -> None:
    """One reference-model tick: outputs into o[0:19], next state into st[0:13] (in place)."""
    w_p, zeta_p, v_max, a_max = prm[4], prm[5], prm[6], prm[7]
    w_q, zeta_q, rate_max, accel_max = prm[8], prm[9], prm[10], prm[11]
    dt = prm[12]
    kp2 = w_p**2
    kd = 2.0 * zeta_p * w_p
    for i in range(3):
        p, v = st[i], st[3 + i]
        a = _clip(kp2 * (x[25 + i] - p) - kd * v, -a_max, a_max)
        v_next = _clip(v + a * dt, -v_max, v_max)
        o[i], o[3 + i], o[6 + i] = p, v, (v_next - v) / dt
        st[i], st[3 + i] = p + v_next * dt, v_next
    qw, qx, qy, qz = st[6], st[7], st[8], st[9]
    wx, wy, wz = st[10], st[11], st[12]
    o[9], o[10], o[11], o[12] = qw, qx, qy, qz
    o[13], o[14], o[15] = wx, wy, wz
    ew, ex, ey, ez = qmul(qw, -qx, -qy, -qz, x[28], x[29], x[30], x[31])
    rx, ry, rz = qlog(ew, ex, ey, ez)
    kq2 = w_q**2
    kdq = 2.0 * zeta_q * w_q
    dx, dy, dz = kq2 * rx - kdq * wx, kq2 * ry - kdq * wy, kq2 * rz - kdq * wz
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    s = min(1.0, accel_max / max(norm, 1e-300))
    dx, dy, dz = dx * s, dy * s, dz * s
    nx, ny, nz = wx + dx * dt, wy + dy * dt, wz + dz * dt
    norm = math.sqrt(nx * nx + ny * ny + nz * nz)
    s = min(1.0, rate_max / max(norm, 1e-300))
    nx, ny, nz = nx * s, ny * s, nz * s
    o[16], o[17], o[18] = (nx - wx) / dt, (ny - wy) / dt, (nz - wz) / dt
    hw, hx, hy, hz = qexp(nx * dt, ny * dt, nz * dt)
    pw, px, py, pz = qmul(qw, qx, qy, qz, hw, hx, hy, hz)
    norm = math.sqrt(pw * pw + px * px + py * py + pz * pz)
    st[6], st[7], st[8], st[9] = pw / norm, px / norm, py / norm, pz / norm
    st[10], st[11], st[12] = nx, ny, nz


@_jit
def _law_row(
    x: Array, fb: Array, filt: Array, prm: Array, mass: float, inertia: Array, fbinv: Array,
    o: Array, wrench: Array,
) -> None:  # fmt: skip
    """ν, then GEO or INDI, then allocation, from the reference in o[0:19]; writes o[19:50].

    ``filt`` (12,) holds INDI's filtered [specific force (3), ω̇0 (3), rotor speeds (6)].
    """
    k_p, k_v, k_q, k_w = prm[0], prm[1], prm[2], prm[3]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    w0, w1, w2 = fb[0], fb[1], fb[2]
    # ν_p = a_ref + k_p (p_ref − p) + k_v (v_ref − v), world
    for i in range(3):
        o[19 + i] = o[6 + i] + k_p * (o[i] - x[i]) + k_v * (o[3 + i] - x[3 + i])
    ew, ex, ey, ez = qmul(qw, -qx, -qy, -qz, o[9], o[10], o[11], o[12])
    sign = 2.0 * (-1.0 if ew < 0.0 else 1.0)
    er = (sign * ex, sign * ey, sign * ez)
    # R(q⁻¹ ⊗ q_ref): the reference's rates seen in the current body frame.
    rel = (
        (1 - 2 * (ey * ey + ez * ez), 2 * (ex * ey - ew * ez), 2 * (ex * ez + ew * ey)),
        (2 * (ex * ey + ew * ez), 1 - 2 * (ex * ex + ez * ez), 2 * (ey * ez - ew * ex)),
        (2 * (ex * ez - ew * ey), 2 * (ey * ez + ew * ex), 1 - 2 * (ex * ex + ey * ey)),
    )
    w_fb = (w0, w1, w2)
    for i in range(3):
        r = rel[i]
        w_ref_b = r[0] * o[13] + r[1] * o[14] + r[2] * o[15]
        dw_ref_b = r[0] * o[16] + r[1] * o[17] + r[2] * o[18]
        o[22 + i] = k_q * er[i] + k_w * (w_ref_b - w_fb[i]) + dw_ref_b
    indi = prm[21] != 0.0
    if indi:
        for i in range(6):
            s = filt[6 + i]
            o[44 + i] = s * abs(s)  # u0 = w|w|
        a0, a1, a2 = qrot(qw, qx, qy, qz, filt[0], filt[1], filt[2])
        o[38], o[39], o[40] = a0 - 0.0, a1 - 0.0, a2 - G  # p̈0 = R a_f − g e3
        o[41], o[42], o[43] = filt[3], filt[4], filt[5]
        f0, f1, f2 = qrot(qw, -qx, -qy, -qz, o[19] - o[38], o[20] - o[39], o[21] - o[40])
        d0, d1, d2 = o[22] - o[41], o[23] - o[42], o[24] - o[43]
        for i in range(3):
            wrench[3 + i] = inertia[i, 0] * d0 + inertia[i, 1] * d1 + inertia[i, 2] * d2
    else:
        for i in range(12):
            o[38 + i] = 0.0
        f0, f1, f2 = qrot(qw, -qx, -qy, -qz, o[19] + 0.0, o[20] + 0.0, o[21] + G)
        for i in range(3):
            jw_i = inertia[i, 0] * w0 + inertia[i, 1] * w1 + inertia[i, 2] * w2
            wrench[i] = jw_i  # scratch: J ω
        c0, c1, c2 = cross(w0, w1, w2, wrench[0], wrench[1], wrench[2])
        cr = (c0, c1, c2)
        for i in range(3):
            jn = inertia[i, 0] * o[22] + inertia[i, 1] * o[23] + inertia[i, 2] * o[24]
            wrench[3 + i] = jn + cr[i]
    wrench[0], wrench[1], wrench[2] = mass * f0, mass * f1, mass * f2
    w_min, w_max = prm[19], prm[20]
    saturated = False
    for i in range(6):
        acc = fbinv[i, 0] * wrench[0]
        for j in range(1, 6):
            acc += fbinv[i, j] * wrench[j]
        u = o[44 + i] + acc if indi else acc
        o[25 + i] = u
        w = math.copysign(math.sqrt(abs(u)), u) if u != 0.0 else 0.0
        w_cmd = _clip(w, w_min, w_max)
        o[31 + i] = w_cmd
        saturated = saturated or w_cmd != w
    o[37] = 1.0 if saturated else 0.0


@_jit
def _filter_row(xf: Array, base: int, m: float, prm: Array) -> None:
    """x_k = A_d x_{k−1} + B_d m_k for the filter state at xf[base:base+2] (in place)."""
    y, yd = xf[base], xf[base + 1]
    xf[base] = prm[13] * y + prm[14] * yd + m * prm[17]
    xf[base + 1] = prm[15] * y + prm[16] * yd + m * prm[18]


def filter_prm(ad: Array, bd: Array) -> Array:
    """A ``PRM`` vector holding only the filter's A_d and B_d (what ``_filter_row`` reads)."""
    prm = np.zeros(N_PRM)
    prm[13:17], prm[17:19] = np.ravel(ad), bd
    return prm


@_jit
def filter_series_rows(m: Array, prm: Array, value: Array, deriv: Array) -> None:
    """``_filter_row`` over the ticks of every channel from rest on its first sample (``x_{-1} =
    [m_0, 0]``): m (T, C) → value, deriv (T, C). The flight code's own step, so a replay filters
    its log as the flight code filtered it, bit for bit."""
    xf = np.empty(2)
    for c in range(m.shape[1]):
        xf[0], xf[1] = m[0, c], 0.0
        for k in range(m.shape[0]):
            _filter_row(xf, 0, m[k, c], prm)
            value[k, c], deriv[k, c] = xf[0], xf[1]


# -- batch kernels -----------------------------------------------------------------------------


@_jit
def control_rows(
    inp: Array, state: Array, out: Array, prm: Array, mass: Array, inertia: Array, fbinv: Array
) -> None:
    """One controller tick of every row: inputs (N, 38), state (N, 37) in place → out (N, 50)."""
    fb = np.empty(9)
    filt = np.empty(12)
    wrench = np.empty(6)
    n_model = mass.shape[0]
    indi = prm[21] != 0.0
    for r in range(inp.shape[0]):
        x, st, o = inp[r], state[r], out[r]
        _feedback_row(x, prm, fb)
        _reference_row(st, x, prm, o)
        if indi:
            for c in range(3):
                _filter_row(st, 13 + 2 * c, fb[3 + c], prm)
                _filter_row(st, 19 + 2 * c, fb[6 + c], prm)
                filt[c] = st[13 + 2 * c]
                filt[3 + c] = st[19 + 2 * c + 1]
            for c in range(6):
                _filter_row(st, 25 + 2 * c, x[19 + c], prm)
                filt[6 + c] = st[25 + 2 * c]
        m = r % n_model
        _law_row(x, fb, filt, prm, mass[m], inertia[m], fbinv[m], o, wrench)


@_jit
def start_rows(inp: Array, prm: Array, state: Array) -> None:
    """The state before the first tick (``controller.initial_state``) of every row, in place:
    the reference at rest on the setpoint (w ≥ 0 hemisphere), the filters at rest on the first
    noise-applied samples ([value, 0] per channel); inputs (N, 38) → state (N, 37)."""
    fb = np.empty(9)
    for r in range(inp.shape[0]):
        x, st = inp[r], state[r]
        _feedback_row(x, prm, fb)
        sign = -1.0 if x[28] < 0.0 else 1.0
        for i in range(3):
            st[i], st[3 + i], st[10 + i] = x[25 + i], 0.0, 0.0
        for i in range(4):
            st[6 + i] = x[28 + i] * sign
        for c in range(3):
            st[13 + 2 * c], st[14 + 2 * c] = fb[3 + c], 0.0
            st[19 + 2 * c], st[20 + 2 * c] = fb[6 + c], 0.0
        for c in range(6):
            st[25 + 2 * c], st[26 + 2 * c] = x[19 + c], 0.0


@_jit
def law_rows(
    inp: Array, filt: Array, out: Array, prm: Array, mass: Array, inertia: Array, fbinv: Array
) -> None:
    """The law over rows whose reference is in out[:, 0:19] and INDI's filtered signals in filt
    (N, 12) (ignored for GEO): inputs (N, 38) → out[:, 19:50]."""
    fb = np.empty(9)
    wrench = np.empty(6)
    n_model = mass.shape[0]
    for r in range(inp.shape[0]):
        _feedback_row(inp[r], prm, fb)
        m = r % n_model
        _law_row(inp[r], fb, filt[r], prm, mass[m], inertia[m], fbinv[m], out[r], wrench)


@_jit
def feedback_rows(inp: Array, prm: Array, fb: Array) -> None:
    """Feedback signals (N, 9) = [w_fb, acc, gyro] with the injected noise applied."""
    for r in range(inp.shape[0]):
        _feedback_row(inp[r], prm, fb[r])


@_jit
def reference_rows(state: Array, inp: Array, prm: Array, out: Array) -> None:
    """One reference tick of every row: state (N, 13) in place, setpoints in inp (N, 38)."""
    for r in range(state.shape[0]):
        _reference_row(state[r], inp[r], prm, out[r])


@_jit
def reference_series_rows(state: Array, inp: Array, prm: Array, out: Array) -> None:
    """The reference over ticks: state (R, 13) in place, inp (T, R, 38) → out (T, R, 19)."""
    for t in range(inp.shape[0]):
        for r in range(state.shape[0]):
            _reference_row(state[r], inp[t, r], prm, out[t, r])
