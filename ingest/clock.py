"""Map a second clock (the flight controller's) onto the run's common (companion) clock.

A ``ClockMap`` is affine: ``companion_ns = ref_companion_ns + (source_ns − ref_source_ns) · scale``
with ``scale = 1 / (1 + drift_ppm·1e-6)``: ``drift_ppm`` is how fast the source clock runs
relative to the companion clock. The reference point is the centre of the data used for the fit,
where the offset is best determined. Two estimators:

- ``fit_timesync``: MAVLink TIMESYNC pairs. A reply carries the flight controller's time ``tc1``
  when the request arrived and echoes the request's companion time ``ts1``; with a symmetric
  link, the companion time at ``tc1`` is the midpoint of ``ts1`` and the reply's receive time.
  Offset and drift by least squares, with standard errors.
- ``fit_xcorr``: no TIMESYNC. Cross-correlate the angular-rate magnitude seen by both sources
  (rotation rate does not depend on frame conventions): global lag from the full correlation,
  refined with parabolic sub-sample peak interpolation in several windows; a line through the
  window lags gives offset and drift.

``estimate_latency`` uses the same correlation between a Vicon-derived angular rate and the gyro.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple, Union

import numpy as np
import numpy.typing as npt

from fahex_analysis.columns import Columns
from fahex_analysis.errors import FahexError

if TYPE_CHECKING:
    import pandas as pd

# Tables with a ``t_ns`` column: ingest's Columns, or DataFrames (tests, other callers).
Table = Union["pd.DataFrame", Columns]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

MIN_TIMESYNC_PAIRS = 2
MIN_CORRELATION = 0.3  # normalised correlation peak below this means the signals do not match
XCORR_WINDOWS = 6
# Correlation resamples both series on a uniform grid: bound its length (memory ∝ span) far above
# any one run's log (minutes) so a stamp hours off cannot ask for gigabytes.
MAX_CORRELATION_SPAN_S = 4 * 3600.0


class ClockSyncError(FahexError, ValueError):
    """Two clocks cannot be related (no TIMESYNC pairs, no common motion)."""


class ClockMap(NamedTuple):
    """Affine map of source-clock ns onto companion-clock ns, with 1σ uncertainties."""

    ref_source_ns: int
    ref_companion_ns: int
    drift_ppm: float
    offset_std_s: float  # at the reference point
    drift_std_ppm: float
    residual_rms_s: float
    n: int  # TIMESYNC pairs or correlation windows used
    method: str  # "timesync" | "xcorr" | "identity"

    @property
    def offset_s(self) -> float:
        """companion − source at the reference point, seconds."""
        return (self.ref_companion_ns - self.ref_source_ns) / 1e9

    def apply(self, source_ns: npt.ArrayLike) -> IntArray:
        """Companion-clock ns of source-clock ns (int64 in, int64 out)."""
        src = np.asarray(source_ns, dtype=np.int64)
        elapsed = (src - self.ref_source_ns).astype(np.float64)
        scaled = np.round(elapsed / (1.0 + self.drift_ppm * 1e-6)).astype(np.int64)
        return self.ref_companion_ns + scaled

    def record(self) -> dict[str, float]:
        """The numbers for ``Provenance.clock_offsets``."""
        return {
            "offset_s": self.offset_s,
            "offset_std_s": self.offset_std_s,
            "drift_ppm": self.drift_ppm,
            "drift_std_ppm": self.drift_std_ppm,
            "residual_rms_s": self.residual_rms_s,
            "ref_source_s": self.ref_source_ns / 1e9,
            "n": float(self.n),
            "timesync": 1.0 if self.method == "timesync" else 0.0,
        }


def _line_fit(x: FloatArray, y: FloatArray) -> tuple[float, float, float, float, float]:
    """Least-squares ``y = a + b·(x − mean x)``: (a, b, σa, σb, residual rms)."""
    xc = x - x.mean()
    sxx = float(np.dot(xc, xc))
    b = float(np.dot(xc, y - y.mean()) / sxx) if sxx > 0 else 0.0
    a = float(y.mean())
    resid = y - (a + b * xc)
    n = len(x)
    dof = max(n - 2, 1)
    s2 = float(np.dot(resid, resid)) / dof
    sa = float(np.sqrt(s2 / n))
    sb = float(np.sqrt(s2 / sxx)) if sxx > 0 else float("nan")
    return a, b, sa, sb, float(np.sqrt(np.mean(resid**2)))


def _column(table: Table, name: str, dtype: npt.DTypeLike) -> npt.NDArray[Any]:
    """One column of a DataFrame or Columns table as a numpy array of ``dtype``."""
    return np.asarray(table[name], dtype=dtype)


def fit_timesync(timesync: Table) -> ClockMap:
    """Clock map from TIMESYNC rows (``t_ns`` receive time, ``tc1``, ``ts1`` in ns)."""
    tc1 = _column(timesync, "tc1", np.int64)
    ts1 = _column(timesync, "ts1", np.int64)
    recv = _column(timesync, "t_ns", np.int64)
    # Answered asks only, and a reply cannot arrive before the ask.
    replies = (tc1 > 0) & (ts1 > 0) & (recv >= ts1)
    tc1, ts1, recv = tc1[replies], ts1[replies], recv[replies]
    if len(recv) < MIN_TIMESYNC_PAIRS:
        raise ClockSyncError(f"{len(recv)} TIMESYNC replies; at least 2 are needed for a fit")
    # Midpoint in int64 relative to the first ask, so float64 keeps sub-ns resolution.
    ref_c, ref_s = int(ts1[0]), int(tc1[0])
    mid = ((ts1 - ref_c) + (recv - ts1) / 2.0).astype(np.float64)
    x = (tc1 - ref_s).astype(np.float64)
    a, b, sa, sb, rms = _line_fit(x, mid)
    x_mean = float(x.mean())
    ref_source = ref_s + round(x_mean)
    ref_companion = ref_c + round(a + b * (round(x_mean) - x_mean))
    drift = (1.0 / b - 1.0) * 1e6
    return ClockMap(
        ref_source_ns=ref_source,
        ref_companion_ns=ref_companion,
        drift_ppm=drift,
        offset_std_s=sa / 1e9,
        drift_std_ppm=sb / b**2 * 1e6,
        residual_rms_s=rms / 1e9,
        n=len(recv),
        method="timesync",
    )


def angular_rate_magnitude_imu(imu: Table) -> FloatArray:
    """|ω| from an IMU table's gx, gy, gz (rad/s)."""
    g = np.column_stack([_column(imu, c, np.float64) for c in ("gx", "gy", "gz")])
    return np.asarray(np.linalg.norm(g, axis=1), dtype=np.float64)


def angular_rate_from_pose(t_ns: IntArray, q_wxyz: FloatArray) -> tuple[IntArray, FloatArray]:
    """Body angular rate (rad/s, shape (N−1, 3)) at midpoints of consecutive attitude samples."""
    # The project's quaternion code, not scipy's Rotation (~0.3 s to import on every ingest):
    # the same normalise, compose, rotation-vector steps, equal to round-off.
    from fahex_analysis.quaternion import quat_conjugate, quat_log, quat_multiply

    q = np.asarray(q_wxyz, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    dt = np.diff(t_ns).astype(np.float64) / 1e9
    delta = quat_log(quat_multiply(quat_conjugate(q[:-1]), q[1:]))
    with np.errstate(divide="ignore", invalid="ignore"):
        w = delta / dt[:, None]
    mid = t_ns[:-1] + np.diff(t_ns) // 2
    return mid, w


def _check_span(span_ns: int, what: str) -> None:
    """ClockSyncError when a series spans more than ``MAX_CORRELATION_SPAN_S`` (for ``what``)."""
    if span_ns > MAX_CORRELATION_SPAN_S * 1e9:
        raise ClockSyncError(
            f"stamps span {span_ns / 3.6e12:.1f} h, more than the "
            f"{MAX_CORRELATION_SPAN_S / 3600:.0f} h {what} handles"
        )


def _uniform(t_ns: IntArray, values: FloatArray, t0_ns: int, dt_ns: int, n: int) -> FloatArray:
    """Linear resampling on ``t0 + k·dt``; NaN outside the data, NaN samples removed first."""
    good = np.isfinite(values)
    grid = t0_ns + np.arange(n, dtype=np.int64) * dt_ns
    tt, vv = (t_ns[good] - t0_ns).astype(np.float64), values[good]
    out = np.interp((grid - t0_ns).astype(np.float64), tt, vv, left=np.nan, right=np.nan)
    return np.asarray(out, dtype=np.float64)


def _peak(corr: FloatArray, lo: int, hi: int) -> tuple[float, float]:
    """Sub-sample index and height of the maximum of ``corr[lo:hi]`` (parabolic interpolation)."""
    k = lo + int(np.argmax(corr[lo:hi]))
    if 0 < k < len(corr) - 1:
        y0, y1, y2 = corr[k - 1], corr[k], corr[k + 1]
        denom = y0 - 2.0 * y1 + y2
        frac = 0.5 * (y0 - y2) / denom if denom < 0 else 0.0
        return k + float(frac), float(y1)
    return float(k), float(corr[k])


def _normalised(x: FloatArray) -> FloatArray:
    x = np.where(np.isfinite(x), x, np.nan)
    x = x - np.nanmean(x)
    std = np.nanstd(x)
    return np.asarray(np.nan_to_num(x / std if std > 0 else x), dtype=np.float64)


def _correlate_full(a: FloatArray, b: FloatArray) -> FloatArray:
    """``scipy.signal.correlate(a, b, "full", method="fft")`` of two 1-D real arrays (len ≥ 2).

    The same FFT steps as scipy.signal's (``fftconvolve`` of ``a`` with ``b`` reversed, padded to
    ``next_fast_len``), so the numbers are identical (pinned by tests/test_startup_imports.py),
    without importing scipy.signal (~1 s: it loads scipy.stats, interpolate, optimize).
    """
    from scipy import fft

    n = len(a) + len(b) - 1
    size = fft.next_fast_len(n, True)
    spectrum = fft.rfft(a, size) * fft.rfft(b[::-1], size)
    return np.asarray(fft.irfft(spectrum, size)[:n], dtype=np.float64)


def _fast_len(n: int) -> int:
    """The smallest 2^i·3^j·5^k ≥ n: an FFT size pocketfft transforms fast."""
    best = 1 << max(n - 1, 0).bit_length()
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            p = p35
            while p < n:
                p *= 2
            best = min(best, p)
            p35 *= 3
        p5 *= 5
    return best


def _correlate_numpy(a: FloatArray, b: FloatArray) -> FloatArray:
    """``_correlate_full`` by numpy's FFT: equal to round-off, without importing scipy.fft.

    scipy.fft costs ~0.3 s to import (it loads scipy's array-API layer); the Vicon latency,
    estimated on every ROS log, needs only a correlation peak, not scipy.signal's exact bits.
    """
    n = len(a) + len(b) - 1
    size = _fast_len(n)
    spectrum = np.fft.rfft(a, size) * np.fft.rfft(b[::-1], size)
    return np.asarray(np.fft.irfft(spectrum, size)[:n], dtype=np.float64)


def _lag_samples(
    a: FloatArray,
    b: FloatArray,
    max_lag: int | None,
    correlate: Callable[[FloatArray, FloatArray], FloatArray] = _correlate_full,
) -> tuple[float, float]:
    """Lag L (samples, sub-sample) with a[k] ≈ b[k − L], and the normalised correlation there."""
    an, bn = _normalised(a), _normalised(b)
    corr = correlate(an, bn)
    zero = len(bn) - 1
    if max_lag is None:
        lo, hi = 0, len(corr)
    else:
        lo, hi = max(zero - max_lag, 0), min(zero + max_lag + 1, len(corr))
    overlap = float(min(np.count_nonzero(an), np.count_nonzero(bn))) or 1.0
    k, height = _peak(corr, lo, hi)
    return k - zero, height / overlap


def fit_xcorr(
    source_t_ns: IntArray,
    source_rate: FloatArray,
    ref_t_ns: IntArray,
    ref_rate: FloatArray,
    *,
    dt_s: float = 0.002,
    max_lag_s: float | None = None,
) -> ClockMap:
    """Clock map source → reference from two angular-rate magnitude series (rad/s, any clocks).

    The whole-record correlation gives a coarse lag (within ``max_lag_s`` of the starts' offset
    when given); each of ``XCORR_WINDOWS`` windows is then refined within ±50 ms.
    """
    dt_ns = round(dt_s * 1e9)
    for t_ns in (source_t_ns, ref_t_ns):
        _check_span(int(t_ns[-1]) - int(t_ns[0]), "angular-rate correlation")
    n_src = int((source_t_ns[-1] - source_t_ns[0]) // dt_ns) + 1
    n_ref = int((ref_t_ns[-1] - ref_t_ns[0]) // dt_ns) + 1
    s = _uniform(source_t_ns, source_rate, int(source_t_ns[0]), dt_ns, n_src)
    r = _uniform(ref_t_ns, ref_rate, int(ref_t_ns[0]), dt_ns, n_ref)
    max_lag = None if max_lag_s is None else int(max_lag_s / dt_s)
    # r[k] ≈ s[k − L]: reference time t0r + k·dt matches source time t0s + (k − L)·dt.
    lag, quality = _lag_samples(r, s, max_lag)
    if quality < MIN_CORRELATION:
        raise ClockSyncError(
            f"angular rates of the two sources do not correlate (peak {quality:.2f} < "
            f"{MIN_CORRELATION}); too little motion to align the clocks"
        )
    # Coarse: companion = source + offset0.
    offset0_ns = int(ref_t_ns[0]) - int(source_t_ns[0]) + round(lag * dt_ns)

    # Refine in windows of the overlap, on the reference grid.
    s_on_ref = _uniform(source_t_ns + offset0_ns, source_rate, int(ref_t_ns[0]), dt_ns, n_ref)
    both = np.flatnonzero(np.isfinite(s_on_ref) & np.isfinite(r))
    if both.size < 50:
        raise ClockSyncError("the two sources overlap by fewer than 50 samples after alignment")
    edges = np.linspace(both[0], both[-1], XCORR_WINDOWS + 1).astype(int)
    small = max(int(0.05 / dt_s), 2)
    centres, lags = [], []
    for lo, hi in itertools.pairwise(edges):
        if hi - lo < 4 * small:
            continue
        win_lag, win_q = _lag_samples(r[lo:hi], s_on_ref[lo:hi], small)
        if win_q >= MIN_CORRELATION:
            centres.append((lo + hi) / 2.0)
            lags.append(win_lag)
    ref0 = int(ref_t_ns[0])
    if len(lags) >= 3:
        # Companion time at window centre c is ref0 + c·dt; the source time there is that
        # minus offset0 and the window lag.
        x_src = np.array([(c - lg) * dt_ns for c, lg in zip(centres, lags, strict=True)])
        y_cmp = np.array(centres) * dt_ns
        a, b, sa, sb, rms = _line_fit(x_src, y_cmp)
        x_mean = float(x_src.mean())
        ref_source = ref0 - offset0_ns + round(x_mean)
        ref_companion = ref0 + round(a)
        return ClockMap(
            ref_source_ns=ref_source,
            ref_companion_ns=ref_companion,
            drift_ppm=(1.0 / b - 1.0) * 1e6,
            offset_std_s=sa / 1e9,
            drift_std_ppm=sb / b**2 * 1e6,
            residual_rms_s=rms / 1e9,
            n=len(lags),
            method="xcorr",
        )
    # Too few windows for a drift: offset only, its spread from the windows (or one sample).
    extra = float(np.mean(lags)) if lags else 0.0
    spread = float(np.std(lags)) * dt_s if len(lags) > 1 else dt_s
    ref_source = int(source_t_ns[0])
    return ClockMap(
        ref_source_ns=ref_source,
        ref_companion_ns=ref_source + offset0_ns + round(extra * dt_ns),
        drift_ppm=0.0,
        offset_std_s=spread,
        drift_std_ppm=float("nan"),
        residual_rms_s=spread,
        n=len(lags),
        method="xcorr",
    )


def fit_xcorr_imu(source_imu: Table, ref_imu: Table) -> ClockMap:
    """``fit_xcorr`` on two IMU tables with ``t_ns`` (gyro magnitude)."""
    return fit_xcorr(
        _column(source_imu, "t_ns", np.int64),
        angular_rate_magnitude_imu(source_imu),
        _column(ref_imu, "t_ns", np.int64),
        angular_rate_magnitude_imu(ref_imu),
    )


def estimate_latency(pose: Table, imu: Table, *, max_lag_s: float = 0.1) -> tuple[float, float]:
    """Vicon latency relative to the gyro and its 1σ (s, positive = pose later); t_ns tables."""
    t_ns = _column(pose, "t_ns", np.int64)
    q = np.column_stack([_column(pose, c, np.float64) for c in ("qw", "qx", "qy", "qz")])
    good = np.all(np.isfinite(q), axis=1)
    if np.count_nonzero(good) < 50 or len(imu) < 50:
        raise ClockSyncError("too few pose or IMU samples to estimate the Vicon latency")
    mid, w = angular_rate_from_pose(t_ns[good], q[good])
    rate_pose = np.linalg.norm(w, axis=1)
    rate_imu = angular_rate_magnitude_imu(imu)
    t_imu = _column(imu, "t_ns", np.int64)
    dt_ns = 1_000_000
    t0 = max(int(mid[0]), int(t_imu[0]))
    t1 = min(int(mid[-1]), int(t_imu[-1]))
    _check_span(t1 - t0, "the Vicon latency estimate")
    n = int((t1 - t0) // dt_ns)
    if n < 200:
        raise ClockSyncError("pose and IMU overlap by less than 0.2 s; no latency estimate")
    a = _uniform(mid, rate_pose, t0, dt_ns, n)
    b = _uniform(t_imu, rate_imu, t0, dt_ns, n)
    lag, quality = _lag_samples(a, b, int(max_lag_s * 1e9 / dt_ns), _correlate_numpy)
    if quality < MIN_CORRELATION:
        raise ClockSyncError(
            f"pose-derived and gyro angular rates do not correlate (peak {quality:.2f})"
        )
    halves = [
        _lag_samples(a[sl], b[sl], int(max_lag_s * 1e9 / dt_ns), _correlate_numpy)[0]
        for sl in (slice(0, n // 2), slice(n // 2, n))
    ]
    spread = float(np.std(halves)) / np.sqrt(2.0) * dt_ns / 1e9
    return lag * dt_ns / 1e9, max(spread, dt_ns / 1e9 / np.sqrt(12.0))
