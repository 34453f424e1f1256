"""GEO vs INDI comparisons with 95 % confidence intervals (docs/metrics.md#comparisons).

:func:`compare_controllers` pairs, for each (experiment, condition, metric, statistic) flown with
both controllers, the run-level values (each run's mean — or peak — of the signal; each run's mean
roll rise time) and reports ``diff = mean(INDI) − mean(GEO)`` with

- a Welch t interval (``ci_low``, ``ci_high``) and its two-sided ``p_value`` (``scipy.stats``);
- a percentile bootstrap interval (``boot_low``, ``boot_high``): runs resampled with replacement
  within each controller, ``n_boot`` draws from ``numpy.random.default_rng(seed)`` restarted for
  every cell, so a cell's interval does not depend on which other cells exist (deterministic).

Both intervals need ≥ 2 runs per controller, otherwise NaN. When both groups have zero spread the
Welch interval degenerates to ``[diff, diff]`` with ``p_value`` NaN. Columns: ``COMPARE_COLUMNS``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.errors import ConfigError
from fahex_analysis.metrics.run_stats import RunMetrics, case_sort_key
from fahex_analysis.metrics.signals import SIGNAL_NAMES, SIGNAL_UNITS

FloatArray = npt.NDArray[np.float64]

COMPARE_COLUMNS = [
    "experiment",
    "condition",
    "metric",
    "statistic",
    "unit",
    "geo",
    "indi",
    "diff",
    "ci_low",
    "ci_high",
    "p_value",
    "boot_low",
    "boot_high",
    "n_geo",
    "n_indi",
    "confidence",
]


def welch_interval(
    indi: FloatArray, geo: FloatArray, confidence: float = 0.95
) -> tuple[float, float, float]:
    """Welch t interval of mean(indi) − mean(geo) and its two-sided p-value: (low, high, p)."""
    if indi.size < 2 or geo.size < 2:
        return (np.nan, np.nan, np.nan)
    diff = float(np.mean(indi) - np.mean(geo))
    if np.var(indi) == 0.0 and np.var(geo) == 0.0:
        return (diff, diff, np.nan)
    # scipy.stats.ttest_ind(equal_var=False) and its confidence_interval, written out on the
    # Student-t functions they use (scipy.special's stdtr/stdtrit): scipy.stats costs ~0.8 s
    # to import, scipy.special ~0.25 s (tests/test_metrics.py pins the two to each other).
    from scipy.special import stdtr, stdtrit

    vn1 = float(np.var(indi, ddof=1)) / indi.size
    vn2 = float(np.var(geo, ddof=1)) / geo.size
    with np.errstate(divide="ignore", invalid="ignore"):
        df = (vn1 + vn2) ** 2 / (vn1**2 / (indi.size - 1) + vn2**2 / (geo.size - 1))
    df = 1.0 if np.isnan(df) else df  # scipy's choice when both variances vanish
    se = float(np.sqrt(vn1 + vn2))
    t = diff / se
    p = float(2.0 * stdtr(df, -abs(t)))
    q = float(stdtrit(df, 0.5 * (1.0 + confidence)))
    return (diff - q * se, diff + q * se, p)


# Resample indices drawn per chunk of at most this many (2 MB of int64): a case of 1,000 runs
# would otherwise hold 10,000 × 1,000 indices and their values at once (160 MB).
_CHUNK_ELEMENTS = 1 << 18


def _resampled_means(values: FloatArray, n_boot: int, rng: np.random.Generator) -> FloatArray:
    """``values[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)``, drawn in row chunks.

    The draws are those of the one call: the generator fills element by element (two 32-bit
    draws per 64-bit word for a range below 2³², a half-word left over only after an odd count),
    so the chunks hold an even number of elements each (``tests/test_metrics.py``).
    """
    n = values.size
    rows = max(2, _CHUNK_ELEMENTS // n)
    rows -= rows % 2  # even rows × n: an even element count, whatever n
    out = np.empty(n_boot)
    for start in range(0, n_boot, rows):
        stop = min(n_boot, start + rows)
        out[start:stop] = values[rng.integers(0, n, size=(stop - start, n))].mean(axis=1)
    return out


def bootstrap_interval(
    indi: FloatArray,
    geo: FloatArray,
    confidence: float = 0.95,
    n_boot: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(indi) − mean(geo), resampling runs per group."""
    if indi.size < 2 or geo.size < 2:
        return (np.nan, np.nan)
    rng = np.random.default_rng(seed)
    a = _resampled_means(indi, n_boot, rng)
    b = _resampled_means(geo, n_boot, rng)
    alpha = 1.0 - confidence
    low, high = np.quantile(a - b, [alpha / 2.0, 1.0 - alpha / 2.0])
    return (float(low), float(high))


def _run_values(runs: Sequence[RunMetrics], metric: str, statistic: str) -> FloatArray:
    if metric == "rise_roll":
        vals = [r.rise_roll for r in runs]
        return np.array([v for v in vals if v is not None], dtype=np.float64)
    return np.array([getattr(r.stats(metric), statistic) for r in runs], dtype=np.float64)


def compare_controllers(
    runs: Sequence[RunMetrics],
    *,
    confidence: float = 0.95,
    n_boot: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """INDI − GEO run-level differences with confidence intervals; columns ``COMPARE_COLUMNS``."""
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    if n_boot < 1:
        raise ConfigError(f"n_boot must be a positive number of bootstrap draws, got {n_boot}")
    groups: dict[tuple[str, str, str], list[RunMetrics]] = {}
    for r in sorted(runs, key=lambda m: (case_sort_key(*m.run.case), m.run.run)):
        groups.setdefault(r.run.case, []).append(r)
    cells = sorted(
        {(e, c) for (e, _, c) in groups if (e, "geo", c) in groups and (e, "indi", c) in groups},
        key=lambda ec: case_sort_key(ec[0], "geo", ec[1]),
    )

    rows: list[dict[str, object]] = []
    for experiment, condition in cells:
        geo_runs = groups[(experiment, "geo", condition)]
        indi_runs = groups[(experiment, "indi", condition)]
        pairs = [(m, s, SIGNAL_UNITS[m]) for m in SIGNAL_NAMES for s in ("mean", "peak")]
        if any(r.roll_steps for r in (*geo_runs, *indi_runs)):
            pairs.append(("rise_roll", "mean", "s"))
        for metric, statistic, unit in pairs:
            geo = _run_values(geo_runs, metric, statistic)
            indi = _run_values(indi_runs, metric, statistic)
            geo_mean = float(np.mean(geo)) if geo.size else np.nan
            indi_mean = float(np.mean(indi)) if indi.size else np.nan
            low, high, p = welch_interval(indi, geo, confidence)
            b_low, b_high = bootstrap_interval(indi, geo, confidence, n_boot, seed)
            rows.append(
                {
                    "experiment": experiment,
                    "condition": condition,
                    "metric": metric,
                    "statistic": statistic,
                    "unit": unit,
                    "geo": geo_mean,
                    "indi": indi_mean,
                    "diff": indi_mean - geo_mean,
                    "ci_low": low,
                    "ci_high": high,
                    "p_value": p,
                    "boot_low": b_low,
                    "boot_high": b_high,
                    "n_geo": int(geo.size),
                    "n_indi": int(indi.size),
                    "confidence": confidence,
                }
            )
    frame = pd.DataFrame(rows, columns=COMPARE_COLUMNS)
    counts = ("n_geo", "n_indi")
    float_cols = [c for c in COMPARE_COLUMNS[5:] if c not in counts]
    frame = frame.astype({**dict.fromkeys(float_cols, "float64"), **dict.fromkeys(counts, "int64")})
    for col in ("experiment", "condition", "metric", "statistic", "unit"):
        frame[col] = frame[col].astype("str")
    return frame
