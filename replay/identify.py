"""Identify the vehicle from its own logs: least squares on the Newton–Euler equations.

``identify(logs, config)`` estimates what the controllers' model relies on — per-rotor c_f,
c_τ/c_f, CoM offset, inertia diagonal, body drag — from the IMU (specific force, angular rate),
the ESC rotor speeds and the motion capture; the rotor time constant from the commanded vs the
measured speeds; and each source's latency against the IMU. 95 % intervals come from a
heteroskedasticity-and-autocorrelation-consistent (Newey–West, Bartlett kernel, Andrews
bandwidth) sandwich covariance, because the residuals are coloured. Parameters the logs do not
excite are reported as not identifiable, kept at their nominal value, and the rest refitted.
Equations, frames and limits: docs/identification.md.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.errors import ConfigError, MissingSignalError
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.quaternion import quat_rotate_inverse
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
from fahex_analysis.replay.inputs import esc_wide, log_label
from fahex_analysis.vehicle import (
    N_ROTORS,
    G,
    VehicleConfig,
    rotor_axes,
    rotor_positions,
    spin_directions,
)

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

LOWPASS_HZ = 8.0  # zero-phase low-pass of every signal: removes rotor vibration (≈ 60 Hz)
FIT_RATE_HZ = 50.0  # samples kept after filtering (the filter leaves little above 8 Hz)
EDGE_S = 0.4  # trimmed at each end of a log and around excluded windows (filter transients)
LOAD_MARGIN_S = (0.3, 0.8)  # before on / after off: string take-up and release, gust decay
Z95 = 1.959963984540054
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
# Newton–Euler parameter vector θ (scaled for conditioning): c_f,i / c_f nominal (6),
# (c_τ/c_f) / nominal, CoM offset [mm] (3), J / J nominal (3), drag [N/(m/s)²] (3).
THETA_NAMES = (*CF_NAMES, "ctau_over_cf", *COM_NAMES, *INERTIA_NAMES, *DRAG_NAMES)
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


@dataclass(frozen=True)
class _Fit:
    """Filtered, decimated Newton–Euler signals of one log at given latencies."""

    u: Array  # (n, 6) w² of the rotors
    acc: Array  # (n, 3) specific force minus the accelerometer bias
    w: Array  # (n, 3) angular rate
    dw: Array  # (n, 3) angular acceleration
    v_body: Array  # (n, 3) velocity in body axes (drag)
    lateral_n: float  # RMS of the lateral body force m·a_xy [N]
    n_full: int  # samples at the IMU rate behind the n kept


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
    """What the signals share across ESC shifts: everything but the rotor inputs."""

    fit: _Fit  # u left empty
    idx: NDArray[np.intp]  # IMU samples kept
    rate_hz: float


def _base(raw: _Raw, mass: float, pose_latency: float) -> _Base:
    """The filtered IMU and motion-capture signals on the IMU grid, bias-corrected, decimated."""
    t = raw.t
    dt = float(np.median(np.diff(t)))
    rate = 1.0 / dt
    # A source stamped d late reports at s the truth of s − d: the truth at t is its value at t+d.
    p = _interp(t + pose_latency, raw.pose_t, raw.pose_p)
    q = _interp(t + pose_latency, raw.pose_t, raw.pose_q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    block = _lowpass(np.concatenate((raw.acc, raw.gyro, p), axis=1), rate)
    acc, gyro, pf = block[:, 0:3], block[:, 3:6], block[:, 6:9]
    dw = np.gradient(gyro, dt, axis=0)
    v = np.gradient(pf, dt, axis=0)
    a_world = np.gradient(v, dt, axis=0)
    keep = _keep_mask(raw, t)
    if np.count_nonzero(keep) < rate:
        raise IdentificationError(
            f"{raw.label}: less than 1 s of flight outside the known-load windows and edges"
        )
    # The accelerometer's bias is what its specific force has beyond the motion capture's
    # (a mean of a derivative telescopes, so the mocap side is almost noise-free).
    mocap_sf = quat_rotate_inverse(q, a_world + G * np.array([0.0, 0.0, 1.0]))
    bias = np.mean(acc[keep] - mocap_sf[keep], axis=0)
    step = max(1, round(rate / FIT_RATE_HZ))
    idx = np.flatnonzero(keep)[::step]
    acc_c = acc[idx] - bias
    fit = _Fit(
        u=np.empty((0, N_ROTORS)),
        acc=acc_c,
        w=gyro[idx],
        dw=dw[idx],
        v_body=quat_rotate_inverse(q[idx], v[idx]),
        lateral_n=float(mass * np.sqrt(np.mean(np.sum(acc_c[:, :2] ** 2, axis=1)))),
        n_full=int(np.count_nonzero(keep)),
    )
    return _Base(fit, idx, rate)


def _signals(
    raw: _Raw, mass: float, esc_latency: float, pose_latency: float, base: _Base | None = None
) -> _Fit:
    """The filtered Newton–Euler signals of ``raw`` at the given latencies [s]."""
    base = _base(raw, mass, pose_latency) if base is None else base
    w = _interp(raw.t + esc_latency, raw.esc_t, raw.esc_w)
    u = _lowpass(w * np.abs(w), base.rate_hz)[base.idx]
    return replace(base.fit, u=u)


class _Model:
    """Newton–Euler residuals for θ (THETA_NAMES), stacked over logs."""

    def __init__(self, config: VehicleConfig) -> None:
        self.mass = config.mass_kg
        self.cf = config.cf
        self.ratio = config.ctau_over_cf_m
        self.inertia = np.asarray(config.inertia_kg_m2)
        self.pos = rotor_positions(config)
        self.axes = rotor_axes(config)
        self.spin = spin_directions()
        self.arm = np.cross(self.pos, self.axes)  # (6, 3) p_i × n_i

    def nominal_theta(self, drag: Sequence[float]) -> Array:
        return np.array([*np.ones(6), 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, *drag])

    def residuals(self, theta: Array, fit: _Fit) -> tuple[Array, Array]:
        """Force [N] and torque [N·m] residuals, each (n, 3): model minus measurement."""
        cf = self.cf * theta[:6]
        ratio = self.ratio * theta[6]
        com = 1e-3 * theta[7:10]
        inertia = self.inertia * theta[10:13]
        drag = theta[13:16]
        thrust = fit.u * cf  # (n, 6) per-rotor thrust magnitude
        force = thrust @ self.axes
        lever = self.arm - np.cross(com, self.axes) + ratio * self.spin[:, None] * self.axes
        torque = thrust @ lever
        r_f = force - drag * fit.v_body * np.abs(fit.v_body) - self.mass * fit.acc
        jw = inertia * fit.w
        r_t = torque - (inertia * fit.dw + np.cross(fit.w, jw))
        return r_f, r_t


def _bartlett_cov(scores: Sequence[Array], hessian: Array) -> tuple[Array, int]:
    """Newey–West sandwich H⁻¹ S H⁻¹ from per-log score series (n_k, p); Andrews bandwidth."""
    p = hessian.shape[0]
    stacked = np.concatenate(scores)
    num = den = 0.0
    for j in range(p):  # Andrews (1991) AR(1) plug-in for the Bartlett kernel
        x = stacked[:, j]
        if np.std(x) == 0 or len(x) < 3:
            continue
        rho = float(np.clip(np.corrcoef(x[:-1], x[1:])[0, 1], -0.97, 0.97))
        s4 = float(np.var(x[1:] - rho * x[:-1])) ** 2
        num += 4 * rho**2 * s4 / ((1 - rho) ** 6 * (1 + rho) ** 2)
        den += s4 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    lags = max(4, math.ceil(1.1447 * (alpha * len(stacked)) ** (1 / 3)))
    s = np.zeros((p, p))
    for g in scores:
        n = len(g)
        s += g.T @ g
        for lag in range(1, min(lags, n - 1) + 1):
            gamma = g[lag:].T @ g[:-lag]
            s += (1 - lag / (lags + 1)) * (gamma + gamma.T)
    h_inv = np.linalg.pinv(hessian)
    return h_inv @ s @ h_inv, lags


@dataclass(frozen=True)
class _NEResult:
    theta: Array
    cov: Array  # over the free parameters, in θ's scaled units
    free: BoolArray
    rms_f: float
    rms_t: float
    n: int


def _fit_ne(
    model: _Model,
    fits: Sequence[_Fit],
    theta0: Array,
    free: BoolArray,
    *,
    start: Array | None = None,
    weights: Array | None = None,
    jackknife: bool = True,
) -> _NEResult:
    """Weighted nonlinear least squares over the free θ, then the interval covariance.

    The covariance is the larger (per parameter) of the Newey–West HAC one and a delete-a-block
    jackknife over ``JACKKNIFE_BLOCKS`` stretches of flight, which also sees misfit that changes
    from manoeuvre to manoeuvre (the residuals' colour is not only short-range).
    """
    from scipy.optimize import least_squares

    fixed_weights = weights is not None
    w_now: Array = np.array([1.0, 1.0]) if weights is None else weights

    def stacked(x: Array) -> Array:
        theta = theta0.copy()
        theta[free] = x
        parts = []
        for fit in fits:
            r_f, r_t = model.residuals(theta, fit)
            parts.append(np.concatenate((r_f / w_now[0], r_t / w_now[1]), axis=1).ravel())
        return np.concatenate(parts)

    x = (theta0 if start is None else start)[free]
    for _ in range(1 if fixed_weights else 2):  # then each block weighted by its residual RMS
        sol = least_squares(stacked, x, method="lm", x_scale="jac")
        x = sol.x
        theta = theta0.copy()
        theta[free] = x
        res = [model.residuals(theta, f) for f in fits]
        rms_f = float(np.sqrt(np.mean(np.concatenate([r[0] for r in res]) ** 2)))
        rms_t = float(np.sqrt(np.mean(np.concatenate([r[1] for r in res]) ** 2)))
        if not fixed_weights:
            w_now = np.array([max(rms_f, 1e-9), max(rms_t, 1e-12)])
    jac = sol.jac
    resid = sol.fun
    scores = []
    row = 0
    for fit in fits:
        m = 6 * len(fit.u)
        jj = jac[row : row + m].reshape(len(fit.u), 6, -1)
        rr = resid[row : row + m].reshape(len(fit.u), 6)
        scores.append(np.einsum("nkp,nk->np", jj, rr))
        row += m
    cov, _ = _bartlett_cov(scores, jac.T @ jac)
    theta = theta0.copy()
    theta[free] = x
    if jackknife:
        jack = _jackknife_ne(model, fits, theta0, free, theta, w_now)
        if jack is not None:
            grow = np.sqrt(np.maximum(np.diag(jack) / np.maximum(np.diag(cov), 1e-300), 1.0))
            cov = cov * np.outer(grow, grow)
    return _NEResult(theta, cov, free.copy(), rms_f, rms_t, sum(len(f.u) for f in fits))


JACKKNIFE_BLOCKS = 10


def _blocks(n: int, k: int) -> list[slice]:
    """``k`` contiguous stretches covering ``range(n)``."""
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def _drop(fit: _Fit, part: slice) -> _Fit:
    keep = np.ones(len(fit.u), dtype=bool)
    keep[part] = False
    return _Fit(
        fit.u[keep], fit.acc[keep], fit.w[keep], fit.dw[keep], fit.v_body[keep],
        fit.lateral_n, fit.n_full,
    )  # fmt: skip


def _jackknife_ne(
    model: _Model, fits: Sequence[_Fit], theta0: Array, free: BoolArray, theta: Array,
    weights: Array,
) -> Array | None:  # fmt: skip
    """Delete-a-block jackknife covariance of the free θ, scaled to a normal 95 % quantile."""
    from scipy.stats import t as student

    total = sum(len(f.u) for f in fits)
    if total < 20 * JACKKNIFE_BLOCKS:
        return None
    estimates = []
    for i, fit in enumerate(fits):
        k = max(2, round(JACKKNIFE_BLOCKS * len(fit.u) / total))
        for part in _blocks(len(fit.u), k):
            reduced = [*fits[:i], _drop(fit, part), *fits[i + 1 :]]
            est = _fit_ne(
                model, reduced, theta0, free, start=theta, weights=weights, jackknife=False
            )
            estimates.append(est.theta[free])
    b = len(estimates)
    stack = np.array(estimates)
    cov = (b - 1) * np.cov(stack.T, bias=True)  # (b−1)/b Σ (θ_i − θ̄)²
    # The jackknife has b − 1 degrees of freedom: widen to the Student quantile.
    ratio = float(student.ppf(0.975, b - 1)) / Z95
    return np.atleast_2d(cov) * ratio**2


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


def _scalar_interval(residual: Callable[[float], Array], x: float, h: float) -> tuple[float, Array]:
    """Standard error of a one-parameter least-squares estimate ``x``; residuals at x.

    ``residual(x)`` is (time, equations); the interval of ``_joint_cov`` (HAC or the
    linearised delete-a-block jackknife, whichever is wider).
    """
    r = residual(x)
    d = (residual(x + h) - residual(x - h)) / (2 * h)
    if float(np.sum(d * d)) == 0:
        return math.inf, r
    cov, r = _joint_cov(lambda v: residual(float(v[0])), np.array([x]), np.array([h]))
    return float(np.sqrt(max(cov[0, 0], 0.0))), r


def _pose_latency(raw: _Raw) -> tuple[float, float, float]:
    """Motion-capture latency vs the gyro [s], its standard error, and the rate excitation."""
    from fahex_analysis.quaternion import quat_conjugate, quat_log, quat_multiply

    t = raw.t
    dt = float(np.median(np.diff(t)))
    gyro = _lowpass(raw.gyro, 1 / dt)
    keep = _keep_mask(raw, t)[1:-1]

    def rate_residual(d: float) -> Array:
        q = _interp(t + d, raw.pose_t, raw.pose_q)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        rel = quat_multiply(quat_conjugate(q[:-2]), q[2:])
        w = _lowpass(quat_log(rel) / (2 * dt), 1 / dt)  # central: body rate at the middle sample
        diff = w - gyro[1:-1]
        diff = diff[keep]
        return diff - diff.mean(axis=0)  # the gyro bias is a constant offset

    cost = np.array([float(np.sum(rate_residual(d) ** 2)) for d in _POSE_GRID_S])
    d = _parabola_min(_POSE_GRID_S, cost)
    se, _ = _scalar_interval(rate_residual, d, 0.0005)
    excitation = float(np.sqrt(np.mean(np.sum((gyro[1:-1][keep] - gyro.mean(0)) ** 2, axis=1))))
    return d, se, excitation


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

    skip = int(_CMD_GRID_TICKS[-1]) + 2  # samples before the longest delay has a command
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
            # y[k+1] = a y[k] + drive[k], starting on the first measured speed.
            sim = lfilter([0.0, 1.0], [1.0, -a], drive, axis=0, zi=meas[0:1])[0]
            parts.append((sim - meas)[skip:])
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
    cov, r = _joint_cov(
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


def _joint_cov(residual: Callable[[Array], Array], x: Array, h: Array) -> tuple[Array, Array]:
    """Covariance of a joint least-squares estimate ``x`` (p,), and the residuals at x.

    ``residual(x)`` is (time, equations). Per parameter the larger of the HAC sandwich and a
    linearised delete-a-block jackknife over ``JACKKNIFE_BLOCKS`` stretches (one Gauss–Newton
    step from ``x`` without each stretch), the latter scaled to the Student quantile.
    """
    from scipy.stats import t as student

    r = residual(x)
    p = len(x)
    d = np.stack(
        [
            (residual(x + h[j] * np.eye(p)[j]) - residual(x - h[j] * np.eye(p)[j])) / (2 * h[j])
            for j in range(p)
        ],
        axis=-1,
    )  # fmt: skip  (time, equations, p)
    hessian = np.einsum("nkp,nkq->pq", d, d)
    scores = np.einsum("nkp,nk->np", d, r)  # a time sample's score sums its equations
    cov, _ = _bartlett_cov([scores], hessian)
    if len(r) < 20 * JACKKNIFE_BLOCKS:
        return cov, r
    grad = scores.sum(axis=0)
    estimates = []
    for part in _blocks(len(r), JACKKNIFE_BLOCKS):
        h_b = hessian - np.einsum("nkp,nkq->pq", d[part], d[part])
        g_b = grad - scores[part].sum(axis=0)
        estimates.append(x - np.linalg.solve(h_b, g_b))
    b = len(estimates)
    jack = (b - 1) * np.atleast_2d(np.cov(np.array(estimates).T, bias=True))
    jack *= (float(student.ppf(0.975, b - 1)) / Z95) ** 2
    grow = np.sqrt(np.maximum(np.diag(jack) / np.maximum(np.diag(cov), 1e-300), 1.0))
    return cov * np.outer(grow, grow), r


def _resolved(name: str, value: float, half: float) -> bool:
    """True when a 95 % half-width resolves the parameter (relative ones: to ``value``)."""
    kind, limit = RESOLUTION[name]
    scale = abs(value) if kind == "rel" else 1.0
    return bool(np.isfinite(half) and half <= limit * max(scale, 1e-12))


def _ne_why(name: str, fits: Sequence[_Fit], ok: bool, half: float, unit_scale: float) -> str:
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


# Relative range assumed for c_τ/c_f when the inertia is identified instead (it cannot be both).
K_PRIOR = 0.3
_CONFOUNDED = (
    "the inertia was given as known (--known-inertia); c_τ/c_f was identified instead",
    "not separable from the inertia: with the tilted rotors the drag torque on each axis is "
    "parallel to the thrust's lever torque, so only J_j/(1 + c_j c_τ/c_f) is identified; "
    "give a known inertia (--known-inertia) to identify it",
)


def _confounding_widening(model: _Model, theta: Array, known_inertia: bool) -> Array:
    """Relative interval widening of the inertia for the unidentified c_τ/c_f (K_PRIOR)."""
    widen = np.zeros(len(THETA_NAMES))
    if known_inertia:
        return widen
    # Per axis the torque scales as 1 + c_j k: c_x = c_y = tan α / L, c_z = 1 / (L tan α) (with
    # the sign of the lever); J_j absorbs (1 + c_j k) / (1 + c_j k_nominal).
    k = model.ratio * theta[THETA_NAMES.index("ctau_over_cf")]
    lever = model.arm  # (6, 3)
    drag = model.spin[:, None] * model.axes
    for axis in range(3):
        c_j = float(np.sum(drag[:, axis] * lever[:, axis]) / np.sum(lever[:, axis] ** 2))
        factors = [(1 + c_j * k * (1 + s)) / (1 + c_j * k) for s in (-K_PRIOR, K_PRIOR)]
        widen[THETA_NAMES.index(INERTIA_NAMES[axis])] = max(abs(f - 1) for f in factors)
    return widen


def _latency_coupling(
    model: _Model,
    raws: Sequence[_Raw],
    esc_lat: Sequence[tuple[float, float]],
    d_pose: Sequence[float],
    res: _NEResult,
    se: Array,
) -> tuple[Array, list[tuple[float, float]]]:
    """Marginal standard errors of θ and of each log's ESC latency, which are fitted in turn.

    Each is estimated with the other held at its estimate, so each interval alone is the
    conditional one. With the Gauss–Newton Hessian blocks of (θ, d) the latency's variance is
    the conditional one over 1 − ρ² (ρ² = H_dθ H_θθ⁻¹ H_θd / H_dd), and θ gains
    b bᵀ var(d) with b = dθ/dd = −H_θθ⁻¹ H_θd (docs/identification.md#intervals).
    """
    free = res.free
    w = np.array([max(res.rms_f, 1e-9), max(res.rms_t, 1e-12)])

    def stacked(theta: Array, fit: _Fit) -> Array:
        r_f, r_t = model.residuals(theta, fit)
        return np.concatenate((r_f / w[0], r_t / w[1]), axis=1).ravel()

    h_theta = 1e-4
    blocks = []
    for raw, (d, _), dp in zip(raws, esc_lat, d_pose, strict=True):
        base = _base(raw, model.mass, dp)
        fit = _signals(raw, model.mass, d, dp, base)
        cols = []
        for j in np.flatnonzero(free):
            step = np.zeros(len(THETA_NAMES))
            step[j] = h_theta
            cols.append((stacked(res.theta + step, fit) - stacked(res.theta - step, fit)) / 2e-4)
        jac = np.stack(cols, axis=1)
        h_d = 2.5e-4
        g = (
            stacked(res.theta, _signals(raw, model.mass, d + h_d, dp, base))
            - stacked(res.theta, _signals(raw, model.mass, d - h_d, dp, base))
        ) / (2 * h_d)
        blocks.append((jac, g))
    h_tt = sum(jac.T @ jac for jac, _ in blocks)
    h_inv = np.linalg.pinv(h_tt)
    se_out = se.copy()
    extra = np.zeros((int(free.sum()), int(free.sum())))
    out = []
    for (jac, g), (d, d_se) in zip(blocks, esc_lat, strict=True):
        h_td = jac.T @ g
        h_dd = float(g @ g)
        if not (np.isfinite(d_se) and h_dd > 0):
            out.append((d, d_se))
            continue
        rho2 = float(np.clip(h_td @ h_inv @ h_td / h_dd, 0.0, 0.99))
        var_d = d_se**2 / (1 - rho2)
        b = -h_inv @ h_td
        extra += np.outer(b, b) * var_d
        out.append((d, math.sqrt(var_d)))
    se_out[free] = np.sqrt(se[free] ** 2 + np.diag(extra))
    return se_out, out


def _esc_latency(model: _Model, raw: _Raw, theta: Array, d_pose: float) -> tuple[float, float]:
    """ESC latency [s] minimising the Newton–Euler residual at ``theta``, and its HAC SE."""
    base = _base(raw, model.mass, d_pose)
    r_f0, r_t0 = model.residuals(theta, _signals(raw, model.mass, 0.0, d_pose, base))
    s_f, s_t = float(np.mean(r_f0**2)), float(np.mean(r_t0**2))

    def shifted(x: float) -> Array:
        r_f, r_t = model.residuals(theta, _signals(raw, model.mass, x, d_pose, base))
        return np.concatenate((r_f / math.sqrt(s_f), r_t / math.sqrt(s_t)), axis=1)

    cost = np.array([float(np.sum(shifted(float(d)) ** 2)) for d in _ESC_GRID_S])
    d_esc = _parabola_min(_ESC_GRID_S, cost)
    se, _ = _scalar_interval(shifted, d_esc, 0.0005)
    return d_esc, se


def identify(
    logs: Sequence[FlightLog],
    config: VehicleConfig,
    *,
    known_inertia: bool = False,
    progress: Callable[[str], None] | None = None,
) -> Identification:
    """Identify the vehicle from ``logs`` (one joint fit); nominal values from ``config``.

    ``known_inertia``: the config's inertia is the vehicle's (weighed, CAD, pendulum); then
    c_τ/c_f is identified instead of the inertia (the two are confounded).

    The mass is taken as weighed (``config``); c_f, c_τ/c_f, CoM offset [m, true − nominal CoM,
    body axes], inertia diagonal [kg m²], drag [N/(m/s)²], rotor time constant [s], latencies
    of the ESC and motion capture against the IMU and the command-to-telemetry dead time [s].
    """
    if not logs:
        raise IdentificationError("no logs to identify the vehicle from")
    say = progress or (lambda _msg: None)
    raws = [_raw(log) for log in logs]
    nominal = nominal_values(config)
    model = _Model(config)
    theta0 = model.nominal_theta(config.plant.drag_coefficient)
    params: dict[str, IdentifiedParameter] = {}

    # Motion-capture latency: the pose-derived body rate against the gyro.
    pose_lat = [_pose_latency(raw) for raw in raws]
    d_pose = [p[0] for p in pose_lat]

    # c_τ/c_f and the inertia are confounded (docs/identification.md#confounding): fit one.
    free = np.ones(len(THETA_NAMES), dtype=bool)
    k_index = THETA_NAMES.index("ctau_over_cf")
    j_slice = slice(THETA_NAMES.index(INERTIA_NAMES[0]), THETA_NAMES.index(INERTIA_NAMES[2]) + 1)
    if known_inertia:
        free[j_slice] = False
    else:
        free[k_index] = False
    forced = ~free

    # ESC latency: the Newton–Euler residual over a grid of shifts, per log, alternating with
    # the parameters (a fit at the wrong shift would pull the shift towards it).
    esc_lat: list[tuple[float, float]] = []
    for raw, dp in zip(raws, d_pose, strict=True):
        say(f"{raw.label}: ESC latency")
        d_esc, d_se = 0.0, math.inf
        for _ in range(2):
            fit = _signals(raw, model.mass, d_esc, dp)
            base = _fit_ne(model, [fit], theta0, free, jackknife=False).theta
            d_esc, d_se = _esc_latency(model, raw, base, dp)
        esc_lat.append((d_esc, d_se))

    say("Newton–Euler fit")
    fits = [
        _signals(raw, model.mass, de, dp)
        for raw, (de, _), dp in zip(raws, esc_lat, d_pose, strict=True)
    ]
    scale = _theta_scales(config)
    while True:  # drop what the logs do not resolve, refit the rest, until nothing changes
        res = _fit_ne(model, fits, theta0, free)
        se = np.full(len(THETA_NAMES), np.inf)
        se[free] = np.sqrt(np.clip(np.diag(res.cov), 0, None))
        ok = np.array(
            [
                bool(free[j]) and _resolved(n, theta0[j] * scale[j], Z95 * se[j] * scale[j])
                for j, n in enumerate(THETA_NAMES)
            ]
        )
        if np.array_equal(ok, free) or not ok.any():
            free = ok
            break
        free = ok
    theta = res.theta
    if res.free.any():
        se, esc_lat = _latency_coupling(model, raws, esc_lat, d_pose, res, se)
    widen = _confounding_widening(model, theta, known_inertia)
    for j, name in enumerate(THETA_NAMES):
        half = float(Z95 * se[j] * scale[j])
        if free[j]:
            value = float(theta[j] * scale[j])
            extra = float(widen[j] * value)
            low, high = value - half - extra, value + half + extra
            why = _ne_why(name, fits, True, half + extra, 1e3 if name in COM_NAMES else 1.0)
            if extra > 0:
                why += (
                    f" (widened by ±{extra:.3g} for c_τ/c_f within ±{K_PRIOR:.0%} of nominal, "
                    "which the logs cannot separate from it)"
                )
            params[name] = IdentifiedParameter(
                name, value, low, high, nominal[name], True, why, UNITS[name]
            )
        elif forced[j]:
            params[name] = _unidentified(name, nominal, _CONFOUNDED[name in INERTIA_NAMES])
        else:
            why = _ne_why(name, fits, False, half, 1e3 if name in COM_NAMES else 1.0)
            params[name] = IdentifiedParameter(
                name, nominal[name], math.nan, math.nan, nominal[name], False, why, UNITS[name]
            )

    say("rotor time constant")
    rotor = _rotor_fit(raws)
    if rotor is None:
        params["motor_time_constant"] = _unidentified(
            "motor_time_constant",
            nominal,
            "no controller table (commanded rotor speeds) in the logs",
        )
        params["command_dead_time"] = _unidentified(
            "command_dead_time", nominal, "no controller table (commanded rotor speeds) in the logs"
        )
        rotor_rms = math.nan
    else:
        rotor_rms = rotor.rms
        for name, value, sd in (
            ("motor_time_constant", rotor.tau, rotor.tau_se),
            ("command_dead_time", rotor.dead_time, rotor.dead_se),
        ):
            half = Z95 * sd
            resolved = _resolved(name, value, half)
            what = f"commanded speed changes RMS {rotor.excitation:.3g} rad/s per tick"
            params[name] = (
                IdentifiedParameter(
                    name, value, value - half, value + half, nominal[name], True,
                    f"identified: {what}; 95 % half-width ±{half:.3g} s", UNITS[name],
                )
                if resolved
                else _unidentified(name, nominal, f"{what}: half-width ±{half:.3g} s is too wide")
            )  # fmt: skip

    params["latency_esc"] = _pooled("latency_esc", esc_lat, nominal, "Newton–Euler torque residual")
    params["latency_pose"] = _pooled(
        "latency_pose", [(d, s) for d, s, _ in pose_lat], nominal, "pose-derived rate vs gyro"
    )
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
            f"Newton-Euler weighted least squares, {LOWPASS_HZ:g} Hz zero-phase low-pass, "
            f"{FIT_RATE_HZ:g} Hz samples; 95 % intervals: Newey-West HAC "
            "(Bartlett, Andrews bandwidth)"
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
