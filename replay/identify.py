"""Identify the vehicle from its own logs: least squares on the Newton–Euler equations.

``identify(logs, config)`` estimates what the controllers' model relies on — per-rotor c_f,
c_τ/c_f, CoM offset, inertia diagonal, body drag — from the IMU (specific force, angular rate),
the ESC rotor speeds and the motion capture, jointly with the ESC latency (``identify_ne``); the
rotor time constant from the commanded vs the measured speeds; and the motion capture's latency
against the IMU. 95 % intervals: per parameter the larger of a Newey–West HAC sandwich and a
delete-a-block jackknife (``identify_stats``), because the residuals are coloured; a parameter
the logs cannot separate from c_τ/c_f (when it is not identified) gets the whole range the
config declares for it. Parameters the logs do not excite are reported as not identifiable, kept
at their nominal value, and the rest refitted. Equations, frames and limits:
docs/identification.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.errors import ConfigError, MissingSignalError
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.quaternion import quat_rotate_inverse
from fahex_analysis.replay import identify_ne as ne
from fahex_analysis.replay.identify_model import (
    CF_NAMES,
    COM_NAMES,
    DRAG_NAMES,
    INERTIA_NAMES,
    PARAMETER_NAMES,
    UNITS,
    Identification,
    IdentifiedParameter,
    nominal_values,
)
from fahex_analysis.replay.identify_ne import THETA_NAMES, Fit
from fahex_analysis.replay.identify_stats import Z95, joint_cov, scalar_se
from fahex_analysis.replay.inputs import esc_wide, log_label
from fahex_analysis.vehicle import N_ROTORS, G, VehicleConfig

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

LOWPASS_HZ = 8.0  # zero-phase low-pass of every signal: removes rotor vibration (≈ 60 Hz)
FIT_RATE_HZ = 50.0  # samples kept after filtering (the filter leaves little above 8 Hz)
EDGE_S = 0.4  # trimmed at each end of a log and around excluded windows (filter transients)
LOAD_MARGIN_S = (0.3, 0.8)  # before on / after off: string take-up and release, gust decay
POSE_MIN_SNR = 20.0  # rotation RMS over rate-noise RMS a log needs for the pose latency
BIAS_KNOT_S = 10.0  # knots of the accelerometer bias's drift (docs/identification.md#bias)
# A parameter counts as identified when its 95 % half-width is below this (the issue's
# tolerances halved: then the estimate is within tolerance in ≳ 95 % of logs).
RESOLUTION = {
    **dict.fromkeys(CF_NAMES, ("rel", 0.01)),
    "ctau_over_cf": ("rel", 0.025),
    **dict.fromkeys(COM_NAMES, ("abs", 0.00075)),
    **dict.fromkeys(INERTIA_NAMES, ("rel", 0.05)),
    **dict.fromkeys(DRAG_NAMES, ("abs", 0.05)),
    "motor_time_constant": ("rel", 0.05),
    "latency_esc": ("abs", 0.001),
    "latency_pose": ("abs", 0.001),
    "command_dead_time": ("abs", 0.001),
}

# c_τ/c_f relative to nominal when the config declares no range for it (``ctau_scale``).
CTAU_RANGE_DEFAULT = (0.7, 1.3)
_ESC_GRID_S = np.arange(-0.002, 0.0121, 0.001)
_POSE_GRID_S = np.arange(-0.002, 0.0201, 0.0005)
_CMD_GRID_TICKS = np.arange(0.0, 5.01, 0.25)  # dead time grid [controller ticks]


class IdentificationError(ConfigError):
    """A log cannot be used for identification (too short, no usable samples)."""


@dataclass(frozen=True)
class _Raw:
    """One log's signals, sorted, SI; the IMU grid is the common clock."""

    label: str
    experiment: str
    t: Array  # (N,) IMU stamps
    acc: Array  # (N, 3) specific force, body
    gyro: Array  # (N, 3) angular rate, body
    esc_t: Array  # (M,)
    esc_w: Array  # (M, 6) measured rotor speeds [rad/s]
    pose_t: Array  # (K,)
    pose_p: Array  # (K, 3) world
    pose_q: Array  # (K, 4) wxyz body→world
    cmd_t: Array | None  # (C,) controller ticks
    cmd_w: Array | None  # (C, 6) commanded speeds [rad/s]
    windows: tuple[tuple[float, float], ...]  # excluded (known external load)


def _table(log: FlightLog, name: str, columns: Sequence[str]) -> Array:
    frame = log.table(name)
    missing = [c for c in ("t", *columns) if c not in frame.columns]
    if len(frame) == 0 or missing:
        present = [n for n, df in log.tables.items() if len(df)]
        what = name if len(frame) == 0 else f"{name}.{missing[0]}"
        raise MissingSignalError(log_label(log), what, present)
    data = frame[["t", *columns]].to_numpy(dtype=np.float64)
    data = data[np.all(np.isfinite(data), axis=1)]
    return data[np.argsort(data[:, 0], kind="stable")]


def _windows(log: FlightLog) -> tuple[tuple[float, float], ...]:
    """Known external-load windows from the events (load_on/off, gust_on/off), with margins."""
    events = log.events
    if not len(events) or "name" not in events.columns:
        return ()
    t_end = math.inf
    out: list[tuple[float, float]] = []
    for kind in ("load", "gust"):
        rows = events[events["name"].isin((f"{kind}_on", f"{kind}_off"))].sort_values("t")
        start: float | None = None
        for t, name in zip(rows["t"].to_numpy(float), rows["name"], strict=True):
            if name.endswith("_on") and start is None:
                start = float(t)
            elif name.endswith("_off") and start is not None:
                out.append((start - LOAD_MARGIN_S[0], float(t) + LOAD_MARGIN_S[1]))
                start = None
        if start is not None:
            out.append((start - LOAD_MARGIN_S[0], t_end))
    return tuple(sorted(out))


def _raw(log: FlightLog) -> _Raw:
    label = log_label(log)
    imu = _table(log, "imu", ("ax", "ay", "az", "gx", "gy", "gz"))
    esc = esc_wide(log)
    pose = _table(log, "pose", ("x", "y", "z", "qw", "qx", "qy", "qz"))
    cmd_t = cmd_w = None
    ctrl = log.controller
    cols = [f"w_cmd_{i}" for i in range(1, N_ROTORS + 1)]
    if len(ctrl) and all(c in ctrl.columns for c in ("t", *cols)):
        data = ctrl[["t", *cols]].to_numpy(dtype=np.float64)
        data = data[np.all(np.isfinite(data), axis=1)]
        if len(data) > 100:
            data = data[np.argsort(data[:, 0], kind="stable")]
            cmd_t, cmd_w = data[:, 0], data[:, 1:]
    if len(imu) < 500:
        raise IdentificationError(f"{label}: only {len(imu)} IMU samples; need ≥ 1 s of flight")
    q = pose[:, 4:8]
    # One hemisphere, so that interpolating between neighbours never crosses the sign flip.
    flip = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0))
    q[1:] *= flip[:, None]
    experiment = log.run.experiment if log.run is not None else ""
    return _Raw(
        label, experiment, imu[:, 0], imu[:, 1:4], imu[:, 4:7],
        esc.t, esc.values, pose[:, 0], pose[:, 1:4], q, cmd_t, cmd_w, _windows(log),
    )  # fmt: skip


def _lowpass(x: Array, rate_hz: float) -> Array:
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, LOWPASS_HZ / (0.5 * rate_hz), output="sos")
    return np.asarray(sosfiltfilt(sos, x, axis=0))


def _interp(t: Array, tp: Array, values: Array) -> Array:
    return np.stack([np.interp(t, tp, values[:, j]) for j in range(values.shape[1])], axis=1)


def _derivative(x: Array, dt: float) -> Array:
    """Time derivative along axis 0 by the fourth-order central difference (second-order at the
    ends, which the edge trim drops). np.gradient's second-order one attenuates a component of
    frequency f by (2π f dt)²/6 — 7e-4 at 5 Hz and 500 Hz — which, with the inertia given, c_τ/c_f
    absorbs as a bias of two to four standard errors."""
    out = np.gradient(x, dt, axis=0)
    if len(x) >= 5:
        out[2:-2] = (x[:-4] - 8 * x[1:-3] + 8 * x[3:-1] - x[4:]) / (12 * dt)
    return np.asarray(out)


def _keep_mask(raw: _Raw, t: Array) -> BoolArray:
    """Samples inside every source's span, away from the edges and the excluded windows."""
    t0 = max(raw.t[0], raw.esc_t[0], raw.pose_t[0]) + EDGE_S
    t1 = min(raw.t[-1], raw.esc_t[-1], raw.pose_t[-1]) - EDGE_S
    keep = (t >= t0) & (t <= t1)
    for a, b in raw.windows:
        keep &= (t < a - EDGE_S) | (t > b + EDGE_S)
    return keep


@dataclass(frozen=True)
class _Base:
    """What the signals share across ESC latencies: everything but the rotor inputs."""

    fit: Fit  # u, du left empty
    idx: NDArray[np.intp]  # IMU samples kept
    rate_hz: float


def _base(raw: _Raw, mass: float, pose_latency: float) -> _Base:
    """The filtered IMU and motion-capture signals on the IMU grid, decimated."""
    t = raw.t
    dt = float(np.median(np.diff(t)))
    rate = 1.0 / dt
    # A source stamped d late reports at s the truth of s − d: the truth at t is its value at t+d.
    p = _interp(t + pose_latency, raw.pose_t, raw.pose_p)
    q = _interp(t + pose_latency, raw.pose_t, raw.pose_q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    block = _lowpass(np.concatenate((raw.acc, raw.gyro, p), axis=1), rate)
    acc, gyro, pf = block[:, 0:3], block[:, 3:6], block[:, 6:9]
    dw = _derivative(gyro, dt)
    v = _derivative(pf, dt)
    a_world = _derivative(v, dt)
    keep = _keep_mask(raw, t)
    if np.count_nonzero(keep) < rate:
        raise IdentificationError(
            f"{raw.label}: less than 1 s of flight outside the known-load windows and edges"
        )
    # The accelerometer's bias is what its specific force has beyond the motion capture's
    # (a mean of a derivative telescopes, so the mocap side is almost noise-free at the low
    # frequencies the bias has); its error is carried into θ's intervals (identify_ne).
    mocap_sf = quat_rotate_inverse(q, a_world + G * np.array([0.0, 0.0, 1.0]))
    step = max(1, round(rate / FIT_RATE_HZ))
    idx = np.flatnonzero(keep)[::step]
    basis, bias = ne.bias_track(acc[idx], mocap_sf[idx], t[idx], BIAS_KNOT_S)
    empty = np.empty((0, N_ROTORS))
    fit = Fit(
        u=empty,
        du=empty,
        u_torque=empty,
        du_torque=empty,
        acc=acc[idx],
        sf_mocap=mocap_sf[idx],
        basis=basis,
        w=gyro[idx],
        dw=dw[idx],
        v_body=quat_rotate_inverse(q[idx], v[idx]),
        bias=bias,
        lateral_n=float(mass * np.sqrt(np.mean(np.sum((acc[idx] - bias)[:, :2] ** 2, axis=1)))),
        n_full=int(np.count_nonzero(keep)),
    )
    return _Base(fit, idx, rate)


class _RotorRipple:
    """The identified rotor lag between the ESC samples: what interpolating them misses.

    Between two ESC samples the rotor follows its lag towards commands that switch in between,
    not the chord that interpolation draws. Two equations see it: the force one compares the
    accelerometer's instant with the rotor at that instant (an ESC latency that is not a whole
    number of ESC samples falls between them: the chord's error acts like a latency of
    Δ²/(8τ), several standard errors); the torque one compares the gyro's derivative D ω,
    which is D applied to the integral of the torque, with D(∫u) — the rotor's response within
    each sample aliases to the manoeuvre's frequencies when the controller, the IMU and the
    ESC run at one rate (the twin), and biases c_τ/c_f or J by about a standard error. From the
    identified first-order lag (τ, dead time) and the logged commands, u and ∫u are exact
    between the switches (docs/identification.md#ripple); ``corrections`` gives, at stamps s,
    u − chord and D(∫u) − chord, the chord through the model at the ESC stamps. Rotor speeds
    are positive (u = w²)."""

    def __init__(self, raw: _Raw, tau: float, dead_time: float) -> None:
        assert raw.cmd_t is not None and raw.cmd_w is not None
        self.tau = tau
        self.t0 = raw.cmd_t + dead_time  # a command acts from here, in ESC stamps
        self.cmd = raw.cmd_w
        decay = np.exp(-np.diff(self.t0) / tau)
        w = np.empty_like(self.cmd)
        w[0] = _interp(self.t0[:1], raw.esc_t, raw.esc_w)[0]
        for m in range(len(decay)):  # speed at each switch
            w[m + 1] = self.cmd[m] + (w[m] - self.cmd[m]) * decay[m]
        self.w = w
        seg = self._integral(np.diff(self.t0)[:, None], w[:-1], self.cmd[:-1])
        self.cum = np.concatenate((np.zeros((1, N_ROTORS)), np.cumsum(seg, axis=0)))
        self.esc_t = raw.esc_t
        self.esc_w = self._at(raw.esc_t)[2]  # the model at the ESC stamps

    def _integral(self, sigma: Array, w0: Array, c: Array) -> Array:
        """∫₀^σ w² of w = c + (w0 − c) e^(−s/τ)."""
        e = np.exp(-sigma / self.tau)
        d = w0 - c
        return np.asarray(
            c * c * sigma + 2 * c * d * self.tau * (1 - e) + d * d * 0.5 * self.tau * (1 - e * e)
        )

    def _at(self, s: Array) -> tuple[Array, Array, Array]:
        """(∫u up to s, u, w) at stamps s (n,), each (n, 6)."""
        m = np.clip(np.searchsorted(self.t0, s, side="right") - 1, 0, len(self.t0) - 1)
        sigma = np.maximum(s - self.t0[m], 0.0)[:, None]
        w0, c = self.w[m], self.cmd[m]
        w = c + (w0 - c) * np.exp(-sigma / self.tau)
        return self.cum[m] + self._integral(sigma, w0, c), w * w, w

    def corrections(self, s: Array, dt: float) -> tuple[Array, Array]:
        """(u − chord, D(∫u) − chord) at stamps s, D the fourth-order central difference of
        step dt, the chord w² of the model's w interpolated between the ESC stamps."""
        chord = _interp(s, self.esc_t, self.esc_w) ** 2
        c = [self._at(s + k * dt)[0] for k in (-2, -1, 1, 2)]
        derivative = (c[0] - 8 * c[1] + 8 * c[2] - c[3]) / (12 * dt)
        return self._at(s)[1] - chord, np.asarray(derivative - chord)


class _LogSignals:
    """One log's Newton–Euler signals at any ESC latency (``identify_ne.Source``): the IMU and
    motion-capture part once, the rotor inputs per latency (the last one kept)."""

    def __init__(
        self, raw: _Raw, mass: float, pose_latency: float, ripple: _RotorRipple | None
    ) -> None:
        self.raw = raw
        self.base = _base(raw, mass, pose_latency)
        self.ripple = ripple
        self._last: tuple[float, Fit] | None = None

    def __call__(self, latency: float) -> Fit:
        if self._last is not None and self._last[0] == latency:
            return self._last[1]
        raw, base = self.raw, self.base
        dt = 1.0 / base.rate_hz
        w = _interp(raw.t + latency, raw.esc_t, raw.esc_w)
        u_f = u_t = w * np.abs(w)
        if self.ripple is not None:
            at_instant, derivative = self.ripple.corrections(raw.t + latency, dt)
            u_f, u_t = u_f + at_instant, u_t + derivative
        # u(t + d) filtered is the filtered u shifted: its d-derivative is its time derivative.
        u = _lowpass(u_f, base.rate_hz)
        du = _derivative(u, dt)
        if self.ripple is not None:
            u_t = _lowpass(u_t, base.rate_hz)
            du_t = _derivative(u_t, dt)
        else:
            u_t, du_t = u, du
        i = base.idx
        fit = replace(base.fit, u=u[i], du=du[i], u_torque=u_t[i], du_torque=du_t[i])
        self._last = (latency, fit)
        return fit


def _parabola_min(grid: Array, cost: Array) -> float:
    """Minimum of ``cost`` over ``grid``, refined by a parabola through its neighbours."""
    i = int(np.argmin(cost))
    if i == 0 or i == len(grid) - 1:
        return float(grid[i])
    c0, c1, c2 = cost[i - 1], cost[i], cost[i + 1]
    denom = c0 - 2 * c1 + c2
    if denom <= 0:
        return float(grid[i])
    h = grid[i + 1] - grid[i]
    return float(grid[i] + 0.5 * h * (c0 - c2) / denom)


def _pose_latency(raw: _Raw) -> tuple[float, float, float]:
    """Motion-capture latency vs the gyro [s], its standard error, and the rate excitation
    over the motion capture's rate noise (RMS of the body rate over RMS of the residual).

    The body rate is differenced from the motion capture's attitude at its own rate and
    low-passed like the gyro before it is shifted: shifting the raw attitude would interpolate
    its noise, whose variance then depends on where between two samples the shift falls — a
    ripple of the cost with the sample period that, where the vehicle hardly rotates (exp3),
    outweighs the latency's own signal and pulls the estimate by milliseconds."""
    from scipy.optimize import minimize_scalar

    from fahex_analysis.quaternion import quat_conjugate, quat_log, quat_multiply

    t = raw.t
    dt = float(np.median(np.diff(t)))
    gyro = _lowpass(raw.gyro, 1 / dt)
    keep = _keep_mask(raw, t)
    tp, q = raw.pose_t, raw.pose_q
    rel = quat_multiply(quat_conjugate(q[:-2]), q[2:])
    # Central difference: the body rate at the middle sample.
    rate = _lowpass(quat_log(rel) / (tp[2:] - tp[:-2])[:, None], 1 / float(np.median(np.diff(tp))))

    def rate_residual(d: float) -> Array:
        diff = (_interp(t + d, tp[1:-1], rate) - gyro)[keep]
        return diff - diff.mean(axis=0)  # the gyro bias is a constant offset

    def cost(d: float) -> float:
        return float(np.sum(rate_residual(d) ** 2))

    grid = _POSE_GRID_S
    i = int(np.argmin([cost(float(d)) for d in grid]))
    lo, hi = float(grid[max(i - 1, 0)]), float(grid[min(i + 1, len(grid) - 1)])
    d = float(minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7}).x)
    se = scalar_se(rate_residual, d, 0.0005)
    excitation = float(np.sqrt(np.mean(np.sum((gyro[keep] - gyro.mean(0)) ** 2, axis=1))))
    noise = float(np.sqrt(np.mean(np.sum(rate_residual(d) ** 2, axis=1))))
    return d, se, excitation / max(noise, 1e-12)


@dataclass(frozen=True)
class _RotorFit:
    tau: float
    tau_se: float
    dead_time: float
    dead_se: float
    rms: float
    excitation: float  # RMS of the commanded speed's changes [rad/s]


def _rotor_fit(raws: Sequence[_Raw]) -> _RotorFit | None:
    """First-order lag w_meas ← lag_τ(w_cmd delayed): output error over every log and rotor."""
    from scipy.optimize import minimize_scalar
    from scipy.signal import lfilter

    series = []
    for raw in raws:
        if raw.cmd_t is None or raw.cmd_w is None:
            continue
        dt = float(np.median(np.diff(raw.esc_t)))
        series.append((raw, dt))
    if not series:
        return None

    # Samples before the longest dead time has a command; the recursion starts at the last of
    # them from the measured speed (from the log's first sample, the start-up transient of a
    # rotor whose earlier commands the log does not hold would bias τ and the dead time).
    skip = int(_CMD_GRID_TICKS[-1]) + 2
    held = []
    for raw, _dt in series:
        assert raw.cmd_t is not None and raw.cmd_w is not None
        idx = np.searchsorted(raw.cmd_t, raw.esc_t + 1e-9, side="right") - 1  # the as-of rule
        held.append(raw.cmd_w[np.maximum(idx, 0)])

    def residual(tau: float, lag_ticks: float) -> Array:
        """Measured minus modelled speeds (time, rotors) for a dead time of ``lag_ticks``."""
        whole = math.floor(lag_ticks)
        frac = lag_ticks - whole
        parts = []
        for (raw, dt), cmd in zip(series, held, strict=True):
            a = math.exp(-dt / tau)
            a1 = math.exp(-frac * dt / tau)  # the older command still acts for frac of a tick
            a2 = math.exp(-(1.0 - frac) * dt / tau)
            x = np.concatenate((np.repeat(cmd[:1], whole + 1, axis=0), cmd))
            drive = a2 * (1 - a1) * x[: len(cmd)] + (1 - a2) * x[1 : len(cmd) + 1]
            meas = raw.esc_w
            # y[k+1] = a y[k] + drive[k], starting on the measured speed at skip − 1.
            zi = meas[skip - 1 : skip]
            sim = lfilter([0.0, 1.0], [1.0, -a], drive[skip - 1 :], axis=0, zi=zi)[0]
            parts.append((sim - meas[skip - 1 :])[1:])
        return np.concatenate(parts)

    def best_tau(lag: float) -> tuple[float, float]:
        sol = minimize_scalar(
            lambda lt: float(np.sum(residual(math.exp(lt), lag) ** 2)),
            bounds=(math.log(0.002), math.log(1.0)),
            method="bounded",
            options={"xatol": 1e-5},
        )
        return math.exp(float(sol.x)), float(sol.fun)

    grid = _CMD_GRID_TICKS
    costs = np.array([best_tau(float(lag))[1] for lag in grid])
    lag0 = _parabola_min(grid, costs)
    tau0, _ = best_tau(lag0)
    # τ and the dead time trade off against each other (a longer lag looks like a later
    # command), so they are refined and given their intervals jointly: an interval of one
    # with the other held at its estimate is the conditional one, several times too narrow.
    from scipy.optimize import least_squares

    def joint(x: Array) -> Array:
        return residual(float(x[0]), float(x[1])).ravel()

    sol = least_squares(
        joint, [tau0, lag0], x_scale=[1e-3, 0.01], method="trf",
        bounds=([0.002, 0.0], [1.0, float(grid[-1])]),
    )  # fmt: skip
    tau, lag = float(sol.x[0]), float(sol.x[1])
    cov, r = joint_cov(
        lambda x: residual(float(x[0]), float(x[1])), np.array([tau, lag]), np.array([1e-5, 0.01])
    )
    dt0 = series[0][1]
    tau_se, lag_se = (float(np.sqrt(max(v, 0.0))) for v in np.diag(cov))
    excitation = float(
        np.sqrt(np.mean(np.concatenate([np.diff(cmd, axis=0).ravel() for cmd in held]) ** 2))
    )
    return _RotorFit(
        tau, tau_se, lag * dt0, lag_se * dt0,
        float(np.sqrt(np.mean(r**2))), excitation,
    )  # fmt: skip


def _resolved(name: str, value: float, half: float) -> bool:
    """True when a 95 % half-width resolves the parameter (relative ones: to ``value``)."""
    kind, limit = RESOLUTION[name]
    scale = abs(value) if kind == "rel" else 1.0
    return bool(np.isfinite(half) and half <= limit * max(scale, 1e-12))


def _ne_why(name: str, fits: Sequence[Fit], ok: bool, half: float, unit_scale: float) -> str:
    """Why a Newton–Euler parameter is (not) identifiable, from what the logs excite."""
    dw = np.concatenate([f.dw for f in fits])
    v = np.concatenate([f.v_body for f in fits])
    lateral = max(f.lateral_n for f in fits)
    if name in INERTIA_NAMES:
        axis = INERTIA_NAMES.index(name)
        rms = float(np.sqrt(np.mean(dw[:, axis] ** 2)))
        what = f"angular acceleration about {'xyz'[axis]}: RMS {rms:.3g} rad/s²"
        need = "attitude manoeuvres (e.g. exp1's steps)"
    elif name in DRAG_NAMES:
        axis = DRAG_NAMES.index(name)
        what = f"airspeed along {'xyz'[axis]}: RMS {np.sqrt(np.mean(v[:, axis] ** 2)):.3g} m/s"
        need = "translation (e.g. exp3's waypoints)"
    elif name == "com_z":
        what = f"lateral body force RMS {lateral:.3g} N"
        need = "tilted hover or lateral accelerations (e.g. exp1's roll/pitch steps)"
    else:
        what = f"rotor input varied over {sum(f.n_full for f in fits)} IMU samples"
        need = "longer logs or manoeuvres"
    shown = f"±{half * unit_scale:.3g}" if np.isfinite(half) else "unbounded"
    if ok:
        return f"identified: {what}; 95 % half-width {shown}"
    return f"not identifiable: {what} (half-width {shown}); needs {need}; nominal kept"


_CONFOUNDED = (
    "the inertia was given as known (--known-inertia); c_τ/c_f was identified instead",
    "not separable from the inertia: with the tilted rotors the drag torque on each axis is "
    "parallel to the thrust's lever torque, so only J_j/(1 + c_j c_τ/c_f) is identified; "
    "give a known inertia (--known-inertia) to identify it",
)


def ctau_range_declared(declaration: Path | None = None) -> tuple[float, float]:
    """c_τ/c_f's physical range relative to nominal: the declared ``ctau_scale`` bounds
    (``sim/calibrate.py::load_declaration``; by default the shipped
    ``data/vehicle/unknowns.toml``), else ``CTAU_RANGE_DEFAULT``."""
    from fahex_analysis.sim.calibrate import load_declaration

    for u in load_declaration(None, declaration):
        if u.name == "ctau_scale":
            return (u.low, u.high)
    return CTAU_RANGE_DEFAULT


def _with_latency(theta: Array, latency_s: float) -> Array:
    out = theta.copy()
    out[ne.LATENCY_INDEX] = latency_s / ne.LATENCY_UNIT_S
    return out


def _cost(model: ne.Model, sources: Sequence[_LogSignals], fit: ne.JointFit, d: float) -> float:
    """The weighted Newton–Euler cost of ``fit``'s θ with the rotor inputs at latency ``d``."""
    scale = np.repeat(fit.weights, 3)
    return sum(float(np.sum((model.residuals(fit.theta, s(d)) / scale) ** 2)) for s in sources)


def _initial_theta(
    model: ne.Model, sources: Sequence[_LogSignals], theta0: Array, free: BoolArray
) -> Array:
    """A start for the joint fit: θ at zero ESC latency, then twice the latency that minimises
    the residual over ``_ESC_GRID_S`` with θ held and θ refitted there (a coarse alternation;
    the joint fit then removes what it leaves of their coupling)."""
    fixed = free.copy()
    fixed[ne.LATENCY_INDEX] = False
    fit = ne.solve(model, sources, theta0, fixed)
    for _ in range(2):
        costs = [_cost(model, sources, fit, float(d)) for d in _ESC_GRID_S]
        d = _parabola_min(_ESC_GRID_S, np.array(costs))
        fit = ne.solve(model, sources, _with_latency(theta0, d), fixed, start=fit.theta)
    return fit.theta


def _resolved_fit(
    model: ne.Model,
    sources: Sequence[_LogSignals],
    theta0: Array,
    free: BoolArray,
    scale: Array,
) -> tuple[ne.JointFit, Array, BoolArray]:
    """The joint fit over what the logs resolve, the standard errors of every θ (∞ for the
    fixed) and which θ are resolved (their half-width within ``RESOLUTION``).

    An unresolved parameter the logs leave consistent with its nominal value (within its own
    95 % interval: drag in hover) is fixed there and the rest refitted, until nothing changes.
    One the logs place away from nominal (a CoM offset of 22 mm known to ±1 mm) stays free:
    fixed at nominal it would bias every other parameter by far more than its interval."""
    start = _initial_theta(model, sources, theta0, free)
    while True:
        res = ne.solve(model, sources, theta0, free, start=start)
        se = np.full(len(THETA_NAMES), np.inf)
        se[free] = np.sqrt(np.clip(np.diag(res.cov), 0, None))
        resolved = np.array(
            [
                bool(free[j]) and _resolved(n, theta0[j] * scale[j], Z95 * se[j] * scale[j])
                for j, n in enumerate(THETA_NAMES)
            ]
        )
        nominal_fits = np.abs(res.theta - theta0) <= Z95 * se
        fix = free & ~resolved & nominal_fits
        if not fix.any() or not resolved.any():
            return res, se, resolved
        free, start = free & ~fix, res.theta


def _ctau_hull(
    model: ne.Model,
    sources: Sequence[_LogSignals],
    theta0: Array,
    res: ne.JointFit,
    se: Array,
    ctau_range: tuple[float, float],
) -> tuple[Array, Array]:
    """95 % bounds of θ (θ's units) over c_τ/c_f anywhere in ``ctau_range`` × nominal.

    When c_τ/c_f is not identified it is held at nominal, and what it is confounded with
    (the inertia, and through the torque balance the CoM offset) is biased by however far the
    vehicle's c_τ/c_f is from nominal. That bias is computed, not assumed: the fit is repeated
    at both ends of the declared range, and the interval is the hull of the three intervals.
    """
    low = res.theta - Z95 * se
    high = res.theta + Z95 * se
    for k in ctau_range:
        at_k = theta0.copy()
        at_k[ne.K_INDEX] = k
        start = res.theta.copy()
        start[ne.K_INDEX] = k
        fit = ne.solve(model, sources, at_k, res.free, start=start, weights=res.weights)
        half = Z95 * np.sqrt(np.clip(np.diag(fit.cov), 0, None))
        low[res.free] = np.minimum(low[res.free], fit.theta[res.free] - half)
        high[res.free] = np.maximum(high[res.free], fit.theta[res.free] + half)
    return low, high


def _ne_parameters(
    res: ne.JointFit,
    se: Array,
    resolved: BoolArray,
    bounds: tuple[Array, Array],
    forced: BoolArray,
    scale: Array,
    nominal: dict[str, float],
    ctau_range: tuple[float, float] | None,
) -> dict[str, IdentifiedParameter]:
    """The Newton–Euler parameters (and the ESC latency) as identified or not, and why."""
    params: dict[str, IdentifiedParameter] = {}
    fits = res.fits
    for j, name in enumerate(THETA_NAMES):
        half = float(Z95 * se[j] * scale[j])
        unit = 1e3 if name in COM_NAMES or name == "latency_esc" else 1.0
        if resolved[j]:
            value = float(res.theta[j] * scale[j])
            low, high = float(bounds[0][j] * scale[j]), float(bounds[1][j] * scale[j])
            if name == "latency_esc":
                why = (
                    "identified: Newton–Euler residual, jointly with the model; "
                    f"95 % half-width ±{half * 1e3:.3g} ms"
                )
            else:
                why = _ne_why(name, fits, True, half, unit)
            if ctau_range is not None and (
                value - low > half * 1.001 or high - value > half * 1.001
            ):
                why += (
                    f" (interval {low * unit:.4g}…{high * unit:.4g} covers c_τ/c_f anywhere in "
                    f"×{ctau_range[0]:g}–{ctau_range[1]:g} of nominal, its declared range, "
                    "which the logs cannot separate from it)"
                )
            params[name] = IdentifiedParameter(
                name, value, low, high, nominal[name], True, why, UNITS[name]
            )
        elif forced[j]:
            params[name] = _unidentified(name, nominal, _CONFOUNDED[name in INERTIA_NAMES])
        elif name == "latency_esc":
            params[name] = _unidentified(
                name, nominal, f"Newton–Euler residual: half-width ±{half * 1e3:.3g} ms is too wide"
            )
        else:
            why = _ne_why(name, fits, False, half, unit)
            if res.free[j]:
                why += " (fitted with the rest all the same: the logs place it away from nominal)"
            params[name] = IdentifiedParameter(
                name, nominal[name], math.nan, math.nan, nominal[name], False, why, UNITS[name]
            )
    return params


def _pose_parameter(
    estimates: Sequence[tuple[float, float, float]], nominal: dict[str, float]
) -> tuple[IdentifiedParameter, float]:
    """The motion-capture latency pooled over the logs that rotate enough to show it, and the
    latency the Newton–Euler signals are aligned at.

    The controller feeds the motion capture's noise back into the vehicle's rotation, and the
    zero-phase filter lets the shift see that noise before it acted: a bias that grows as the
    rotation's RMS over the rate noise's falls (in the twin: 3 ms at 1.5, 0.6 ms at 4, below a
    standard error from 20 up; docs/identification.md#latency). Logs under ``POSE_MIN_SNR``
    are left out. When none is left the latency is not identifiable, and the signals are
    aligned at the best log's estimate (better than none: it is milliseconds off, not ten)."""
    usable = [(d, s) for d, s, snr in estimates if snr >= POSE_MIN_SNR]
    how = "pose-derived rate vs gyro"
    if not usable:
        best = max(estimates, key=lambda e: e[2])
        why = (
            f"{how}: no log rotates enough against the motion capture's noise (best "
            f"{best[2]:.3g}, needs {POSE_MIN_SNR:g}); the noise the controller feeds back "
            "biases the shift; needs attitude manoeuvres (e.g. exp1's steps)"
        )
        return _unidentified("latency_pose", nominal, why), best[0]
    if len(usable) < len(estimates):
        how += f" ({len(usable)} of {len(estimates)} logs rotate enough against the noise)"
    weights = np.array([1 / s**2 if np.isfinite(s) and s > 0 else 0.0 for _, s in usable])
    values = np.array([d for d, _ in usable])
    align = float(values @ weights / weights.sum()) if weights.sum() > 0 else float(values.mean())
    return _pooled("latency_pose", usable, nominal, how), align


def _ripple(raw: _Raw, rotor: _RotorFit | None) -> _RotorRipple | None:
    """The log's rotor ripple from the identified lag (None without commands or a lag)."""
    if rotor is None or raw.cmd_t is None or not (math.isfinite(rotor.tau) and rotor.tau > 0):
        return None
    return _RotorRipple(raw, rotor.tau, rotor.dead_time)


def _rotor_parameters(
    rotor: _RotorFit | None, nominal: dict[str, float]
) -> tuple[dict[str, IdentifiedParameter], float]:
    """The rotor time constant and the command dead time, and the rotor fit's residual RMS."""
    if rotor is None:
        why = "no controller table (commanded rotor speeds) in the logs"
        return {
            n: _unidentified(n, nominal, why) for n in ("motor_time_constant", "command_dead_time")
        }, math.nan
    params = {}
    for name, value, sd in (
        ("motor_time_constant", rotor.tau, rotor.tau_se),
        ("command_dead_time", rotor.dead_time, rotor.dead_se),
    ):
        half = Z95 * sd
        what = f"commanded speed changes RMS {rotor.excitation:.3g} rad/s per tick"
        params[name] = (
            IdentifiedParameter(
                name, value, value - half, value + half, nominal[name], True,
                f"identified: {what}; 95 % half-width ±{half:.3g} s", UNITS[name],
            )
            if _resolved(name, value, half)
            else _unidentified(name, nominal, f"{what}: half-width ±{half:.3g} s is too wide")
        )  # fmt: skip
    return params, rotor.rms


def identify(
    logs: Sequence[FlightLog],
    config: VehicleConfig,
    *,
    known_inertia: bool = False,
    ctau_range: tuple[float, float] | None = None,
    progress: Callable[[str], None] | None = None,
) -> Identification:
    """Identify the vehicle from ``logs`` (one joint fit); nominal values from ``config``.

    ``known_inertia``: the config's inertia is the vehicle's (weighed, CAD, pendulum); then
    c_τ/c_f is identified instead of the inertia (the two are confounded). Otherwise c_τ/c_f is
    held at nominal and the intervals of what it biases cover it anywhere in ``ctau_range``
    (relative to nominal; default: the declared bounds of ``ctau_scale``,
    ``ctau_range_declared``).

    The mass is taken as weighed (``config``); c_f, c_τ/c_f, CoM offset [m, true − nominal CoM,
    body axes], inertia diagonal [kg m²], drag [N/(m/s)²], rotor time constant [s], latencies
    of the ESC and motion capture against the IMU and the command-to-telemetry dead time [s].
    """
    if not logs:
        raise IdentificationError("no logs to identify the vehicle from")
    say = progress or (lambda _msg: None)
    raws = [_raw(log) for log in logs]
    nominal = nominal_values(config)
    model = ne.Model(config)
    theta0 = model.nominal_theta(config.plant.drag_coefficient)

    say("rotor time constant")
    rotor = _rotor_fit(raws)
    rotor_params, rotor_rms = _rotor_parameters(rotor, nominal)
    # Motion-capture latency: the pose-derived body rate against the gyro.
    say("motion-capture latency")
    # A latency is a property of the setup: every log's signals are aligned at the pooled one.
    pose, d_pose = _pose_parameter([_pose_latency(raw) for raw in raws], nominal)
    sources = [_LogSignals(raw, model.mass, d_pose, _ripple(raw, rotor)) for raw in raws]

    # c_τ/c_f and the inertia are confounded (docs/identification.md#confounding): fit one.
    free = np.ones(len(THETA_NAMES), dtype=bool)
    if known_inertia:
        free[ne.INERTIA_SLICE] = False
    else:
        free[ne.K_INDEX] = False
    forced = ~free

    say("Newton–Euler fit with the ESC latency")
    scale = _theta_scales(config)
    res, se, resolved = _resolved_fit(model, sources, theta0, free, scale)
    bounds = (res.theta - Z95 * se, res.theta + Z95 * se)
    k_range = None
    if not known_inertia and res.free.any():
        say("c_τ/c_f over its declared range")
        k_range = ctau_range_declared() if ctau_range is None else ctau_range
        bounds = _ctau_hull(model, sources, theta0, res, se, k_range)
    params = _ne_parameters(res, se, resolved, bounds, forced, scale, nominal, k_range)
    params.update(rotor_params)
    params["latency_pose"] = pose
    excluded = sum(
        max(0.0, min(b, raw.t[-1]) - max(a, raw.t[0])) for raw in raws for a, b in raw.windows
    )
    return Identification(
        parameters=tuple(params[n] for n in PARAMETER_NAMES),
        logs=tuple(raw.label for raw in raws),
        residual_rms_force_n=res.rms_f,
        residual_rms_torque_nm=res.rms_t,
        residual_rms_rotor_rad_s=rotor_rms,
        samples=res.n,
        excluded_s=float(excluded),
        mass_kg=model.mass,
        method=(
            f"Newton-Euler weighted least squares jointly with the ESC latency, {LOWPASS_HZ:g} Hz "
            f"zero-phase low-pass, {FIT_RATE_HZ:g} Hz samples; 95 % intervals: per parameter the "
            "larger of Newey-West HAC (Bartlett, Andrews bandwidth) and a delete-a-block jackknife"
            + ("" if k_range is None else "; c_tau/c_f's declared range profiled")
        ),
    )


def _theta_scales(config: VehicleConfig) -> Array:
    """θ's scaled units → SI."""
    return np.array(
        [
            *(config.cf,) * 6,
            config.ctau_over_cf_m,
            1e-3,
            1e-3,
            1e-3,
            *config.inertia_kg_m2,
            1.0,
            1.0,
            1.0,
            ne.LATENCY_UNIT_S,
        ]
    )


def _unidentified(name: str, nominal: dict[str, float], why: str) -> IdentifiedParameter:
    value = nominal[name]
    return IdentifiedParameter(
        name,
        value,
        math.nan,
        math.nan,
        value,
        False,
        f"not identifiable: {why}; nominal kept",
        UNITS[name],
    )


def _pooled(
    name: str, estimates: Sequence[tuple[float, float]], nominal: dict[str, float], how: str
) -> IdentifiedParameter:
    """Inverse-variance mean of per-log estimates (a latency is a property of the setup)."""
    good = [(d, s) for d, s in estimates if np.isfinite(s) and s > 0]
    if not good:
        return _unidentified(name, nominal, f"{how}: no log constrains it")
    w = np.array([1 / s**2 for _, s in good])
    value = float(np.sum(w * np.array([d for d, _ in good])) / np.sum(w))
    half = Z95 / math.sqrt(float(np.sum(w)))
    if not _resolved(name, value, half):
        return _unidentified(name, nominal, f"{how}: half-width ±{half * 1e3:.3g} ms is too wide")
    return IdentifiedParameter(
        name, value, value - half, value + half, nominal[name], True,
        f"identified: {how}; 95 % half-width ±{half * 1e3:.3g} ms", UNITS[name],
    )  # fmt: skip
