"""The pipeline's one as-of rule: replay and metrics pick samples by it (docs/metrics.md#asof).

*The sample in use at time t is the latest one stamped at or before t, where "at" allows
ASOF_TOL_S = 0.5 ns for float rounding.* In index form: ``searchsorted(t_samples, t + ASOF_TOL_S,
side="right") - 1`` on sorted stamps, −1 when no sample precedes t.

Why half a nanosecond: stamps are integer nanoseconds in every log format, converted to float
seconds from the run's time origin. Two stamps equal in ns give equal floats; a computed tick
(``start + k / rate``) or a sum such as ``0.1 + 0.2`` differs from the stamp it means by a rounding
of about ``t * 1.1e-16`` s, far below 0.5 ns for any t up to ~4·10⁶ s. A sample even 1 ns after t
is never used (no look-ahead), one 1 ns before t always is. The older replay rule (1 µs) and the
metrics' exact ``merge_asof`` picked the same rows on every project log (measured for issue 10).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

ASOF_TOL_S = 0.5e-9  # [s]: absorbs float rounding of equal stamps, below the 1 ns stamp resolution

IndexArray = npt.NDArray[np.intp]


def asof_index(t_samples: npt.ArrayLike, t: npt.ArrayLike) -> IndexArray:
    """Index of the sample in use at each time of ``t`` (−1 when none), by the as-of rule.

    ``t_samples`` (N,) [s] sorted non-decreasing (on equal stamps the last row wins); ``t`` any
    shape [s]; NaN in ``t`` gives the last sample, so callers mask non-finite queries themselves.
    """
    samples = np.asarray(t_samples, dtype=np.float64)
    query = np.asarray(t, dtype=np.float64) + ASOF_TOL_S
    return (np.searchsorted(samples, query, side="right") - 1).astype(np.intp)


def same_stamp(t_a: npt.ArrayLike, t_b: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Whether stamps are equal under the as-of rule (|a − b| ≤ ASOF_TOL_S), elementwise."""
    a = np.asarray(t_a, dtype=np.float64)
    b = np.asarray(t_b, dtype=np.float64)
    return np.asarray(np.abs(a - b) <= ASOF_TOL_S, dtype=np.bool_)
