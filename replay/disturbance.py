"""The disturbance / model-error wrench INDI measures, and load and gust windows found from it.

Δ per tick (docs/control.md#disturbance-wrench), body axes, from INDI's filtered signals whichever
controller flew (the log's IMU and ESC, without injected noise): force ``m a_f − F1 u0`` [N], torque
``J ω̇0 + ω × Jω − F2 u0`` [N·m], with the model (m, J, F1, F2) of the replay's parameters.

Window detection (for logs without load/gust events): the lateral force excess ``|Δ_xy − b|``
(Δ_xy low-passed first, so the rotors' ~65 Hz vibration is not rectified into a 0.25 N floor), with
hysteresis (on above ``on_n``, off below ``off_ratio × on_n``); short windows are dropped and
short gaps merged; edges are moved back by the filters' group delay 2ζ_c/ω_c.

Load (exp2, hover): b is the median over the first ``baseline_s``. The load is a step-like
plateau, so the edges are refined: the onset is the last tick before the on-crossing where the
excess was below ``edge_fraction`` of the window's plateau (median excess inside), the release
the last tick before the off-crossing where it was above ``1 − edge_fraction`` of it.

Gust (exp3, waypoints at ~1 m/s through a fan jet): the vehicle's own drag ``−c v|v|`` per body
axis is as large as a weak gust, so b and c are fitted per axis over the whole log (robust:
refitted without the samples off the fit by more than the gust edge's force) and the excess is
what remains.
Thresholds come from drag magnitudes, with body + plate c ≈ 0.5 N/(m/s)² (the vehicle's 0.25 plus
the plate's 0.25; the fit finds 0.5 on the jet axis and 0.26 on nominal logs): a window is a
run where the excess exceeds ``GUST_EDGE_N`` = 0.4 N, the drag of a 0.9 m/s wind (30 % of the
3 m/s jet core, where the simulator's gust_on/off events fire), that reaches ``GUST_ON_N`` =
0.8 N (a 1.3 m/s wind) somewhere. Both are above the residual floor after the drag fit (≤ 0.25 N
on simulator logs, low-passed at ``GUST_SMOOTH_HZ`` = 3 Hz: the turbulence's 0.15 s time
constant keeps its power below ~1 Hz) and below the peak of the weaker, 4 m crossing (≈ 2 N
mean, 1.5 N seen). The turbulence (30 % of the mean speed, so ×(1 ± 0.3)² in force) moves an
edge of a Gaussian jet 0.4 m wide by ~0.1 m, i.e. ~0.1 s at 1 m/s: gust edges are good to
~0.15 s, and to ~0.3 s when a turbulence lull sits on an edge of the weaker (2 m/s) crossing,
against ~0.05 s for a load.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from fahex_analysis.control import ControllerInputs, ControllerParams
from fahex_analysis.control.controller import design_filter
from fahex_analysis.control.law import rotor_input
from fahex_analysis.errors import ConfigError
from fahex_analysis.quaternion import cross3, quat_rotate_inverse
from fahex_analysis.replay.engine import ReplayResult

Array = NDArray[np.float64]
WindowKind = Literal["load", "gust", "disturbance"]
WRENCH_COLUMNS = ("fx", "fy", "fz", "mx", "my", "mz")


@dataclass(frozen=True)
class DisturbanceWrench:
    """Δ per tick in body axes: t (T,) [s], force (T, 3) [N], torque (T, 3) [N·m]."""

    t: Array
    force: Array
    torque: Array
    velocity: Array | None = None  # (T, 3) the vehicle's EKF velocity in body axes [m/s]
    effectiveness_scale: float = 1.0  # F1, F2 multiplier used (≠ 1: hover-calibrated c_f)

    def to_pandas(self) -> pd.DataFrame:
        """Columns t, fx, fy, fz [N], mx, my, mz [N·m]."""
        data = {"t": self.t}
        values = np.concatenate((self.force, self.torque), axis=1)
        for j, name in enumerate(WRENCH_COLUMNS):
            data[name] = np.ascontiguousarray(values[:, j])
        return pd.DataFrame(data)

    def mean_over(self, t_start: float, t_end: float) -> Array:
        """Mean [fx, fy, fz, mx, my, mz] over t_start ≤ t < t_end; EmptyWindow → ConfigError."""
        sel = (self.t >= t_start) & (self.t < t_end)
        if not np.any(sel):
            raise ConfigError(f"no wrench sample in [{t_start:.3f} s, {t_end:.3f} s)")
        return np.asarray(np.concatenate((self.force, self.torque), axis=1)[sel].mean(axis=0))


@dataclass(frozen=True)
class FilteredSignals:
    """INDI's filtered measurements per tick: a_f (T, 3) [m/s²], ω̇0 (T, 3) [rad/s²], u0 (T, 6)."""

    acc_f: Array
    w_dot0: Array
    u0: Array


def filtered_signals(inputs: ControllerInputs, params: ControllerParams) -> FilteredSignals:
    """The log's IMU and ESC through INDI's filter at ``params``' rate (no injected noise)."""
    filt = design_filter(params)
    acc_f, _ = filt.filter_series(inputs.acc)
    _, w_dot0 = filt.filter_series(inputs.gyro)
    w_f, _ = filt.filter_series(inputs.w_meas)
    return FilteredSignals(acc_f, w_dot0, rotor_input(w_f))


def hover_effectiveness_scale(
    t: Array, signals: FilteredSignals, params: ControllerParams, baseline_s: float = 0.5
) -> float:
    """True / model thrust effectiveness from the hover baseline: median m a_f,z / (F1 u0)_z.

    At hover the vertical force is the rotors' alone, so this ratio estimates the plant's c_f
    relative to the model's (a scalar; per-rotor differences are not observable from hover).
    """
    first = t < t[0] + baseline_s
    thrust = (signals.u0[first] @ params.model.f1.T)[:, 2]
    if np.count_nonzero(first) < 2 or not np.all(thrust > 0):
        raise ConfigError(f"no hover baseline in the first {baseline_s} s to calibrate c_f")
    measured = params.model.mass_kg * signals.acc_f[first, 2]
    return float(np.median(measured / thrust))


def wrench_from_inputs(
    t: Array,
    inputs: ControllerInputs,
    params: ControllerParams,
    *,
    effectiveness_scale: float = 1.0,
) -> DisturbanceWrench:
    """Δ from per-tick inputs (T, ...) with INDI's filter at ``params``' rate and its model.

    ``effectiveness_scale`` multiplies F1 and F2 (1: the model's Δ, as
    docs/control.md#disturbance-wrench defines it;
    ``hover_effectiveness_scale``: Δ of a hover-calibrated model, i.e. the external wrench).
    """
    sig = filtered_signals(inputs, params)
    model = params.model
    inertia = model.inertia_kg_m2
    u0 = effectiveness_scale * sig.u0
    force = model.mass_kg * sig.acc_f - u0 @ model.f1.T
    jw = inputs.w @ inertia.T
    torque = sig.w_dot0 @ inertia.T + cross3(inputs.w, jw) - u0 @ model.f2.T
    velocity = quat_rotate_inverse(inputs.q, inputs.v)
    return DisturbanceWrench(
        np.asarray(t, dtype=np.float64), force, torque, velocity, effectiveness_scale
    )


def disturbance_wrench(
    result: ReplayResult, *, calibrate: bool = False, baseline_s: float = 0.5
) -> DisturbanceWrench:
    """Δ over a replay's ticks with its first controller's model (``calibrate``: c_f from hover)."""
    params = result.controllers[0].params
    scale = 1.0
    if calibrate:
        sig = filtered_signals(result.inputs, params)
        scale = hover_effectiveness_scale(result.t, sig, params, baseline_s)
    return wrench_from_inputs(result.t, result.inputs, params, effectiveness_scale=scale)


@dataclass(frozen=True)
class DetectedWindow:
    """A detected disturbance window [t_start, t_end) [s] and its mean lateral force [N]."""

    kind: WindowKind
    t_start: float
    t_end: float
    force_n: float  # median lateral force excess inside

    def summary(self) -> dict[str, object]:
        """A JSON-ready dict."""
        return {
            "kind": self.kind,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "force_n": self.force_n,
        }


def _lowpass(x: Array, dt: float, cutoff_hz: float) -> Array:
    nyq = 0.5 / dt
    if cutoff_hz >= 0.9 * nyq or len(x) < 16:
        return x.copy()
    # scipy.signal costs ~1 s to import (it loads scipy.stats, optimize, interpolate): only here,
    # so a report or a replay that estimates no disturbance wrench never pays it.
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, cutoff_hz / nyq, output="sos")
    # Zero phase, so smoothing moves no edge; the filters' own delay is removed separately.
    return np.asarray(sosfiltfilt(sos, x, axis=0))


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Index ranges [i, j) where mask is True."""
    edges = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


GUST_ON_N = 0.8  # N, drag of ≈ 0.5 N/(m/s)² in a 1.3 m/s wind: a gust is present
GUST_EDGE_N = 0.4  # N, drag in a 0.9 m/s wind (30 % of the 3 m/s jet core): its edges
GUST_SMOOTH_HZ = 3.0  # Hz, above the turbulence's band, far below the rotors' vibration
GUST_MERGE_GAP_S = 0.3  # s, turbulence lulls (time constant 0.15 s) inside one jet crossing
DRAG_FIT_ROUNDS = 3


def lateral_excess(wrench: DisturbanceWrench, baseline_s: float = 0.5) -> Array:
    """|Δ_xy − b| [N] per tick, b the median lateral force over the first ``baseline_s``."""
    return _norm_rows(wrench.force[:, :2] - _hover_baseline(wrench, baseline_s))


def _norm_rows(x: Array) -> Array:
    return np.asarray(np.linalg.norm(x, axis=1))


def _hover_baseline(wrench: DisturbanceWrench, baseline_s: float) -> Array:
    first = wrench.t < wrench.t[0] + baseline_s
    if np.count_nonzero(first) < 2:
        raise ConfigError(f"baseline of {baseline_s} s holds fewer than 2 wrench samples")
    return np.asarray(np.median(wrench.force[first, :2], axis=0))


@dataclass(frozen=True)
class DragFit:
    """Own-motion drag per body axis x, y: Δ_i ≈ b_i − c_i v_i|v_i|; b [N], c [N/(m/s)²]."""

    offset_n: Array  # (2,)
    coefficient: Array  # (2,), ≥ 0
    residual: Array  # (T, 2) Δ_xy minus the fit [N]


def fit_own_drag(force_xy: Array, velocity_xy: Array, outlier_n: float = GUST_EDGE_N) -> DragFit:
    """Robust per-axis fit of the vehicle's own quadratic drag (gust samples are the outliers).

    force_xy, velocity_xy: (T, 2) body axes [N], [m/s]. Each round refits without the samples
    whose residual exceeds ``outlier_n`` (a wind above the gust edge's; a MAD rule would not do:
    hovering samples are quiet to 0.05 N and would reject all motion).
    """
    n = len(force_xy)
    offset = np.zeros(2)
    coef = np.zeros(2)
    residual = np.empty_like(force_xy)
    for i in range(2):
        x = np.stack((np.ones(n), -velocity_xy[:, i] * np.abs(velocity_xy[:, i])), axis=1)
        keep = np.ones(n, dtype=bool)
        fit = np.zeros(2)
        for _ in range(DRAG_FIT_ROUNDS):
            if np.count_nonzero(keep) < 3:
                break
            fit, *_ = np.linalg.lstsq(x[keep], force_xy[keep, i], rcond=None)
            if fit[1] < 0:  # drag cannot push along the motion: refit the offset alone
                fit = np.array([float(np.mean(force_xy[keep, i])), 0.0])
            keep = np.abs(force_xy[:, i] - x @ fit) < outlier_n
        offset[i], coef[i] = fit
        residual[:, i] = force_xy[:, i] - x @ fit
    return DragFit(offset, coef, residual)


def disturbance_excess(
    wrench: DisturbanceWrench,
    kind: WindowKind = "load",
    *,
    baseline_s: float = 0.5,
    smooth_hz: float | None = None,
) -> Array:
    """The lateral excess force [N] (T,) that ``detect_windows`` thresholds (see module doc)."""
    t = wrench.t
    dt = float(np.median(np.diff(t)))
    hz = smooth_hz if smooth_hz is not None else (GUST_SMOOTH_HZ if kind == "gust" else 10.0)
    # Low-pass the vector, then take its norm: the norm of vibration would not average out.
    force_xy = _lowpass(wrench.force[:, :2], dt, hz)
    if kind == "gust" and wrench.velocity is not None:
        return _norm_rows(fit_own_drag(force_xy, wrench.velocity[:, :2]).residual)
    smoothed = DisturbanceWrench(t, np.column_stack((force_xy, wrench.force[:, 2])), wrench.torque)
    return lateral_excess(smoothed, baseline_s)


def detect_windows(
    wrench: DisturbanceWrench,
    kind: WindowKind = "load",
    *,
    filter_delay_s: float = 0.02,
    baseline_s: float = 0.5,
    on_n: float | None = None,
    off_ratio: float | None = None,
    smooth_hz: float | None = None,
    min_duration_s: float = 0.2,
    merge_gap_s: float | None = None,
    edge_fraction: float = 0.1,
) -> list[DetectedWindow]:
    """Windows where the lateral disturbance force stands out (see module doc); thresholds [N].

    Defaults by kind — load/disturbance: on 1.5 N, off 0.75 N, 10 Hz, gaps ≤ 0.1 s merged;
    gust: on ``GUST_ON_N``, off ``GUST_EDGE_N``, ``GUST_SMOOTH_HZ``, gaps ≤ 0.3 s merged.
    ``filter_delay_s`` is the INDI filter's group delay 2ζ_c/ω_c (0.02 s for the defaults).
    """
    gust = kind == "gust"
    on = on_n if on_n is not None else (GUST_ON_N if gust else 1.5)
    ratio = off_ratio if off_ratio is not None else (GUST_EDGE_N / GUST_ON_N if gust else 0.5)
    gap = merge_gap_s if merge_gap_s is not None else (GUST_MERGE_GAP_S if gust else 0.1)
    if not 0 < ratio <= 1 or not on > 0:
        raise ConfigError(f"need on_n > 0 and 0 < off_ratio ≤ 1, got {on}, {ratio}")
    t = wrench.t
    if len(t) < 3:
        return []
    excess = disturbance_excess(wrench, kind, baseline_s=baseline_s, smooth_hz=smooth_hz)
    off = ratio * on
    # Hysteresis: on above on_n, stays on until below off_ratio × on_n.
    state = np.zeros(len(t), dtype=bool)
    active = False
    for i, x in enumerate(excess):  # one pass, sequential by nature
        active = x > on if not active else x > off
        state[i] = active
    merged: list[list[int]] = []
    for i, j in _runs(state):
        if merged and t[i] - t[merged[-1][1] - 1] <= gap:
            merged[-1][1] = j
        else:
            merged.append([i, j])
    out: list[DetectedWindow] = []
    for i, j in merged:
        if t[j - 1] - t[i] < min_duration_s:
            continue
        plateau = float(np.median(excess[i:j]))
        start, end = i, j
        if kind == "load":
            below = np.flatnonzero(excess[:i] < edge_fraction * plateau)
            start = int(below[-1]) + 1 if len(below) else i
            above = np.flatnonzero(excess[:j] > (1.0 - edge_fraction) * plateau)
            end = int(above[-1]) + 1 if len(above) else j
        elif gust:
            # The jet's edge is where the excess rises through the off level, before the
            # on-crossing: extend the start back to it (the end already is the off-crossing).
            below = np.flatnonzero(excess[:i] <= off)
            start = int(below[-1]) + 1 if len(below) else 0
        t_start = float(t[start]) - filter_delay_s
        t_end = float(t[min(end, len(t) - 1)]) - filter_delay_s
        out.append(DetectedWindow(kind, max(t_start, float(t[0])), t_end, plateau))
    return out


def filter_delay_s(params: ControllerParams) -> float:
    """Group delay at low frequency of INDI's second-order filter, 2ζ_c/ω_c [s]."""
    return 2.0 * params.filter.zeta_c / params.filter.w_c
