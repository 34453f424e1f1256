"""Thin a plotted line to what a figure can show, keeping every peak (min/max per pixel column).

A figure column is a few hundred pixels wide; a run's series has tens of thousands of samples, so
most of a line's vertices fall on the same pixel column and only its extent there is visible.
``minmax_decimate`` splits the x range into ``n_bins`` equal columns and keeps, per column, the
first and last sample (so the line joins its neighbours as before) and the lowest and highest
(so a one-sample spike survives): the M4 rule, which draws the same pixels as the full line when
the columns are the pixel columns. NaN samples break a line in matplotlib; a column with NaNs
keeps its first NaN, so a gap stays a gap.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def minmax_decimate(
    x: npt.ArrayLike, y: npt.ArrayLike, n_bins: int
) -> tuple[FloatArray, FloatArray]:
    """(x, y) reduced to at most 4 samples per column of ``n_bins`` equal-width x columns.

    ``x`` (N,) increasing (a time axis), ``y`` (N,); the kept samples are returned in their
    original order, unchanged. Returned as given (as float64) when N ≤ 4·``n_bins``, when ``x``
    is not finite and non-decreasing, or when its range is zero.
    """
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if xa.shape != ya.shape or xa.ndim != 1:
        raise ValueError(f"x and y must be 1-D of one length, got {xa.shape} and {ya.shape}")
    if n_bins < 1:
        raise ValueError(f"n_bins must be ≥ 1, got {n_bins}")
    n = xa.shape[0]
    if n <= 4 * n_bins or not np.isfinite(xa).all():
        return xa, ya
    lo, hi = float(xa[0]), float(xa[-1])
    if not hi > lo or bool(np.any(np.diff(xa) < 0.0)):
        return xa, ya
    col = np.minimum(((xa - lo) * (n_bins / (hi - lo))).astype(np.int64), n_bins - 1)
    # x is sorted, so each column is one contiguous slice [starts[k], ends[k]].
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    ends = np.r_[starts[1:] - 1, n - 1]
    nan = np.isnan(ya)
    # Per column, the first sample holding its minimum and the last holding its maximum (NaN
    # counts as neither): a reduction per contiguous slice, O(N) where a sort by value was
    # most of the cost of drawing a figure.
    lengths = np.diff(np.r_[starts, n])
    low = np.where(nan, np.inf, ya)
    high = np.where(nan, -np.inf, ya)
    keep = [starts, ends]
    for values, reduce, first in ((low, np.minimum, True), (high, np.maximum, False)):
        hits = np.flatnonzero(values == np.repeat(reduce.reduceat(values, starts), lengths))
        change = col[hits][1:] != col[hits][:-1]
        keep.append(hits[np.r_[True, change]] if first else hits[np.r_[change, True]])
    if nan.any():
        nan_idx = np.flatnonzero(nan)
        first_in_col = np.r_[True, col[nan_idx][1:] != col[nan_idx][:-1]]
        keep.append(nan_idx[first_in_col])
    idx = np.unique(np.concatenate(keep))
    return xa[idx], ya[idx]
