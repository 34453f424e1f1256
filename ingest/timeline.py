"""Timeline cleaning applied to every table of every reader, on the source clock (``t_ns``).

Nothing is silently passed on: time running backwards is sorted (and counted), exactly duplicated
stamps are dropped (counted), gaps longer than 3× the median period and sustained rate drops are
counted, and NaN/Inf samples are kept as NaN gaps (counted). Counters go to
``Provenance.repairs`` under ``<table>.backwards``, ``<table>.duplicates``, ``<table>.gaps``,
``<table>.rate_drops`` and ``<table>.nan_samples``, each with one readable warning.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pandas as pd

from fahex_analysis.flightlog import Provenance

GAP_FACTOR = 3.0  # an interval longer than this many median periods is a gap
RATE_DROP_FRACTION = 0.5  # a window with fewer than this fraction of the nominal samples
RATE_WINDOW_S = 1.0
# Published on change or sporadically: periods carry no meaning, so no gap/rate checks.
IRREGULAR_TABLES = frozenset({"setpoint", "events", "timesync"})
# Long-form tables hold several rows per sample; the stamp is unique per (t_ns, key).
GROUP_KEYS: dict[str, str] = {"esc": "rotor", "events": "name"}


class TimelineStats(NamedTuple):
    """What cleaning found in one table (counts) and its nominal rate (Hz, NaN if unknown)."""

    rows: int
    backwards: int
    duplicates: int
    gaps: int
    rate_drops: int
    nan_samples: int
    rate_hz: float
    max_gap_s: float


def _count_backwards(t_ns: np.ndarray) -> int:
    return int(np.count_nonzero(np.diff(t_ns) < 0))


def _window_s(rate_hz: float) -> float:
    """Rate-check window: 1 s, or 20 nominal periods for slow streams."""
    return max(RATE_WINDOW_S, 20.0 / rate_hz) if rate_hz > 0 else RATE_WINDOW_S


def _gaps_and_drops(t_ns: np.ndarray) -> tuple[int, int, float, float]:
    """(gaps, rate-drop windows, nominal rate Hz, longest interval s) of sorted unique stamps."""
    if t_ns.size < 3:
        return 0, 0, float("nan"), float("nan")
    dt = np.diff(t_ns).astype(np.float64)
    median = float(np.median(dt))
    if median <= 0.0:
        return 0, 0, float("nan"), float("nan")
    gaps = int(np.count_nonzero(dt > GAP_FACTOR * median))
    rate_hz = 1e9 / median
    span_s = (t_ns[-1] - t_ns[0]) / 1e9
    window_s = _window_s(rate_hz)
    drops = 0
    n_windows = int(span_s // window_s)
    if n_windows >= 3:
        edges = t_ns[0] + (np.arange(n_windows + 1) * window_s * 1e9).astype(np.int64)
        counts = np.histogram(t_ns, bins=edges)[0]
        drops = int(np.count_nonzero(counts < RATE_DROP_FRACTION * rate_hz * window_s))
    return gaps, drops, rate_hz, float(dt.max()) / 1e9


def _nan_rows(frame: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Replace ±Inf with NaN in numeric columns; count rows with a non-finite value.

    Columns that are NaN throughout (a signal the source simply does not have, e.g. position in a
    state built from an attitude message) are not counted as bad samples.
    """
    numeric = [
        c for c in frame.columns if c != "t_ns" and pd.api.types.is_float_dtype(frame[c].dtype)
    ]
    if not numeric:
        return frame, 0
    values = frame[numeric].to_numpy(dtype=np.float64, copy=True)
    infinite = np.isinf(values)
    if infinite.any():
        values[infinite] = np.nan
        frame = frame.copy()
        frame[numeric] = values
    bad = np.isnan(values)
    present = ~np.all(bad, axis=0)
    return frame, int(np.count_nonzero(np.any(bad[:, present], axis=1)))


def clean_table(name: str, frame: pd.DataFrame, provenance: Provenance) -> pd.DataFrame:
    """Sort, de-duplicate and check one table with an int64 ``t_ns`` column; counts → provenance."""
    return clean_table_stats(name, frame, provenance)[0]


def clean_table_stats(
    name: str, frame: pd.DataFrame, provenance: Provenance
) -> tuple[pd.DataFrame, TimelineStats]:
    """As ``clean_table`` and also return the counts and the nominal rate of the table."""
    if "t_ns" not in frame.columns:
        raise ValueError(f"table '{name}' has no t_ns column (columns: {list(frame.columns)})")
    frame = frame.reset_index(drop=True)
    frame["t_ns"] = frame["t_ns"].astype(np.int64)
    key = GROUP_KEYS.get(name)
    if key is not None and key not in frame.columns:
        key = None

    if key is None:
        backwards = _count_backwards(frame["t_ns"].to_numpy())
    else:
        backwards = sum(_count_backwards(g.to_numpy()) for _, g in frame.groupby(key)["t_ns"])
    if backwards:
        # A stable sort keeps the reader's order among equal stamps (first copy wins below).
        frame = frame.sort_values("t_ns", kind="mergesort").reset_index(drop=True)

    subset = ["t_ns"] if key is None else ["t_ns", key]
    duplicated = frame.duplicated(subset=subset, keep="first").to_numpy()
    duplicates = int(np.count_nonzero(duplicated))
    if duplicates:
        frame = frame.loc[~duplicated].reset_index(drop=True)

    frame, nan_samples = _nan_rows(frame)

    gaps = drops = 0
    rate_hz = max_gap_s = float("nan")
    if name not in IRREGULAR_TABLES:
        if key is None:
            gaps, drops, rate_hz, max_gap_s = _gaps_and_drops(frame["t_ns"].to_numpy())
        else:
            per_group = [_gaps_and_drops(g.to_numpy()) for _, g in frame.groupby(key)["t_ns"]]
            if per_group:
                gaps = sum(p[0] for p in per_group)
                drops = sum(p[1] for p in per_group)
                rate_hz = float(np.nanmedian([p[2] for p in per_group]))
                max_gap_s = float(np.nanmax([p[3] for p in per_group]))

    for what, n, text in (
        ("backwards", backwards, "time ran backwards {n}× (rows sorted by stamp)"),
        ("duplicates", duplicates, "{n} duplicated stamps dropped"),
        ("gaps", gaps, "{n} gaps longer than 3× the median period (longest {gap:.3f} s)"),
        ("rate_drops", drops, "rate below half of {rate:.0f} Hz in {n} windows of {win:.0f} s"),
        ("nan_samples", nan_samples, "{n} samples with NaN/Inf values kept as NaN"),
    ):
        if n:
            provenance.count(f"{name}.{what}", n)
            provenance.warn(
                f"{name}: " + text.format(n=n, gap=max_gap_s, rate=rate_hz, win=_window_s(rate_hz))
            )

    stats = TimelineStats(
        rows=len(frame),
        backwards=backwards,
        duplicates=duplicates,
        gaps=gaps,
        rate_drops=drops,
        nan_samples=nan_samples,
        rate_hz=rate_hz,
        max_gap_s=max_gap_s,
    )
    return frame, stats


def clean_tables(
    tables: dict[str, pd.DataFrame], provenance: Provenance
) -> dict[str, pd.DataFrame]:
    """``clean_table`` on every table of one reader's output."""
    return {name: clean_table(name, frame, provenance) for name, frame in tables.items()}
