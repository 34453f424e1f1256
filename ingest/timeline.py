"""Timeline cleaning applied to every table of every reader, on the source clock (``t_ns``).

Nothing is silently passed on: isolated stamps far from all the others (a corrupt stamp years
off) are dropped (counted), time running backwards is sorted (and counted), exactly duplicated
stamps are dropped (counted), gaps longer than 3× the median period and sustained rate drops are
counted, and NaN/Inf samples are kept as NaN gaps (counted). Counters go to
``Provenance.repairs`` under ``<table>.outlier_stamps``, ``<table>.backwards``,
``<table>.duplicates``, ``<table>.gaps``, ``<table>.rate_drops`` and ``<table>.nan_samples``,
each with one readable warning. A signal column that is NaN in every row of a table with rows
(all-NaN ESC telemetry: the table is there but carries nothing) is counted as
``<table>.all_nan_columns`` and warned about, naming the source file when it is given. Values
that cannot be physical are repaired and counted: zero-norm quaternions become NaN
(``<table>.zero_norm_quaternions``), non-unit ones are normalised
(``<table>.non_unit_quaternions``, see ``frames.check_quaternions``), rotor speeds below 0 or
above ``MAX_ROTOR_SPEED_RAD_S`` become NaN (``esc.speed_out_of_range``). Memory and time depend
on the number of rows, never on the time span the stamps cover.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple, overload

import numpy as np
import numpy.typing as npt

from fahex_analysis.columns import Columns, as_columns, missing
from fahex_analysis.flightlog import Provenance

if TYPE_CHECKING:  # readers of MAVLink and ULog logs hand in DataFrames; the ROS path does not
    import pandas as pd

GAP_FACTOR = 3.0  # an interval longer than this many median periods is a gap
RATE_DROP_FRACTION = 0.5  # a window with fewer than this fraction of the nominal samples
RATE_WINDOW_S = 1.0
# A stamp separated from the body of its table by more than this is an outlier when the rows
# beyond the gap are few (at most OUTLIER_MAX_FRACTION of the table, or one row): one log of a
# run spans minutes, and a flipped high bit moves a stamp by hours to centuries.
OUTLIER_GAP_S = 3600.0
OUTLIER_MAX_FRACTION = 0.01
# Published on change or sporadically: periods carry no meaning, so no gap/rate checks.
IRREGULAR_TABLES = frozenset({"setpoint", "events", "timesync"})
# Long-form tables hold several rows per sample; the stamp is unique per (t_ns, key).
GROUP_KEYS: dict[str, str] = {"esc": "rotor", "events": "name"}
# Largest stamp a reader accepts (≈146 years of ns): a larger one is corrupt, and the margin keeps
# the difference or sum of two stamps inside int64.
MAX_STAMP_NS = 1 << 62
NO_STAMP = -1  # what ``stamps_ns`` returns for a stamp that is out of range
# Rotor speeds above this are no measurement: 5× the shipped vehicle's speed_max_hz (100 Hz in
# data/vehicle/fahex.toml, 628 rad/s), ≈ 30,000 rpm — beyond the motors of any vehicle this tool
# is meant for, and far beyond float round-off or ESC noise.
MAX_ROTOR_SPEED_RAD_S = 5 * 100.0 * 2.0 * np.pi
QUATERNION_COLUMNS = ("qw", "qx", "qy", "qz")
# Columns without which a table carries no signal; NaN throughout is warned about. (Other
# columns may be absent from a source by design: position in an attitude-only state.)
SIGNAL_COLUMNS: dict[str, tuple[str, ...]] = {
    "esc": ("speed",),
    "imu": ("ax", "ay", "az", "gx", "gy", "gz"),
    "pose": ("x", "y", "z", "qw", "qx", "qy", "qz"),
}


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
    outlier_stamps: int = 0


def stamps_ns(values: npt.ArrayLike, ns_per_unit: int) -> npt.NDArray[np.int64]:
    """Source stamps (any integer dtype, e.g. uint64 µs) → int64 ns; ``NO_STAMP`` out of range.

    Out of range is negative or beyond ``MAX_STAMP_NS`` after scaling: what a flipped high bit or
    an unsigned wrap-around gives; converting those would overflow int64.
    """
    raw = np.asarray(values)
    if raw.dtype.kind not in "iu":
        raw = raw.astype(np.float64)
        ok = np.isfinite(raw) & (raw >= 0) & (raw <= MAX_STAMP_NS / ns_per_unit)
        scaled = np.where(ok, raw, 0).astype(np.int64) * ns_per_unit
    else:
        limit = MAX_STAMP_NS // ns_per_unit
        ok = raw <= limit if raw.dtype.kind == "u" else (raw >= 0) & (raw <= limit)
        scaled = np.where(ok, raw, 0).astype(np.int64) * ns_per_unit
    return np.where(ok, scaled, NO_STAMP).astype(np.int64)


def drop_unstamped(
    name: str, frame: pd.DataFrame, provenance: Provenance, source: str
) -> pd.DataFrame:
    """Drop rows whose ``t_ns`` is ``NO_STAMP`` (out of range), counted as missing samples."""
    bad = frame["t_ns"].to_numpy() == NO_STAMP
    n = int(np.count_nonzero(bad))
    if not n:
        return frame
    provenance.count(f"{name}.stamp_out_of_range", n)
    provenance.warn(f"{source}: {name}: {n} samples with an out-of-range stamp dropped")
    return frame.loc[~bad].reset_index(drop=True)


def checked_quaternions(
    name: str, q_wxyz: npt.ArrayLike, provenance: Provenance, source: str = ""
) -> npt.NDArray[np.float64]:
    """``frames.check_quaternions`` on a table's quaternions (N, 4), its repairs counted.

    Readers of NED/FRD sources call it before the frame conversion (which would normalise
    silently); ``clean_table`` calls it on every table with ``qw``…``qz``.
    """
    # frames imports scipy.spatial; only tables with quaternions need it.
    from fahex_analysis.frames import check_quaternions

    q, check = check_quaternions(q_wxyz)
    where = f"{source}: {name}" if source else name
    if check.zero_norm:
        provenance.count(f"{name}.zero_norm_quaternions", check.zero_norm)
        provenance.warn(f"{where}: {check.zero_norm} zero-norm quaternions kept as NaN")
    if check.non_unit:
        provenance.count(f"{name}.non_unit_quaternions", check.non_unit)
        provenance.warn(f"{where}: {check.non_unit} quaternions of norm ≠ 1 normalised")
    return q


def _count_backwards(t_ns: np.ndarray) -> int:
    return int(np.count_nonzero(np.diff(t_ns) < 0))


def _outlier_rows(t_ns: np.ndarray) -> np.ndarray:
    """Mask of isolated outlier stamps: rows beyond a gap > ``OUTLIER_GAP_S`` from the body.

    Sorted stamps are split at every such gap; the cluster with the most rows is the body. The
    other clusters are outliers when together they hold at most ``OUTLIER_MAX_FRACTION`` of the
    rows (at least one row allowed) and fewer rows than the body; otherwise nothing is flagged
    (two real recordings far apart are not "isolated").
    """
    flagged = np.zeros(t_ns.size, dtype=bool)
    if t_ns.size < 3:
        return flagged
    # A reader's table is almost always in order already: then the stamps are their own sort.
    in_order = bool((t_ns[1:] >= t_ns[:-1]).all())
    order = np.arange(t_ns.size) if in_order else np.argsort(t_ns, kind="mergesort")
    ordered = t_ns if in_order else t_ns[order]
    # float64 differences: int64 ones could overflow between stamps of opposite extremes.
    jumps = np.flatnonzero(np.diff(ordered.astype(np.float64)) > OUTLIER_GAP_S * 1e9)
    if not jumps.size:
        return flagged
    bounds = np.concatenate(([0], jumps + 1, [t_ns.size]))
    sizes = np.diff(bounds)
    body = int(np.argmax(sizes))
    others = t_ns.size - int(sizes[body])
    if others > max(1, int(OUTLIER_MAX_FRACTION * t_ns.size)) or others >= sizes[body]:
        return flagged
    flagged[order] = True
    flagged[order[bounds[body] : bounds[body + 1]]] = False
    return flagged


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
        drops = _rate_drops(t_ns, n_windows, window_s, RATE_DROP_FRACTION * rate_hz * window_s)
    return gaps, drops, rate_hz, float(dt.max()) / 1e9


def _window_edge(k: np.ndarray, window_s: float) -> np.ndarray:
    """ns from the first stamp to the start of window ``k`` (int64), rounded as always."""
    return (k.astype(np.float64) * window_s * 1e9).astype(np.int64)


def _rate_drops(t_ns: np.ndarray, n_windows: int, window_s: float, minimum: float) -> int:
    """Windows of ``window_s`` from the first sorted stamp holding fewer than ``minimum`` samples.

    The count ``np.histogram`` would give over the ``n_windows`` window edges (the last window
    closed), computed from the samples' window indices so that memory grows with the samples,
    not with the span: windows without any sample are counted, not allocated.
    """
    elapsed = t_ns - t_ns[0]
    k = np.floor(elapsed.astype(np.float64) / (window_s * 1e9)).astype(np.int64)
    # The float quotient can be one off the edges' own rounding; settle each index on them.
    k -= _window_edge(k, window_s) > elapsed
    k += _window_edge(k + 1, window_s) <= elapsed
    last = _window_edge(np.array([n_windows]), window_s)[0]
    k[(k == n_windows) & (elapsed == last)] = n_windows - 1  # the last window is closed
    inside = k[(k >= 0) & (k < n_windows)]
    # Sorted stamps give sorted window indices: their runs are the windows, no sort needed.
    starts = np.flatnonzero(np.concatenate(([True], inside[1:] != inside[:-1])))
    counts = np.diff(np.append(starts, inside.size)) if inside.size else starts
    empty = n_windows - starts.size if inside.size else n_windows
    return int(np.count_nonzero(counts < minimum)) + (empty if minimum > 0 else 0)


def _group_codes(values: npt.NDArray[np.generic]) -> npt.NDArray[np.int64]:
    """Integer code per row for the group key ``values``; -1 where the key is missing.

    Rows without a key belong to no group (as in a pandas ``groupby``): they are not checked for
    time running backwards, gaps or rate drops, and are duplicates only of each other.
    """
    present = ~missing(values)
    codes = np.full(len(values), -1, dtype=np.int64)
    if present.any():
        keys = values[present]
        if keys.dtype == object:
            keys = keys.astype(str)
        elif keys.dtype.kind in "iuf":
            low, high = keys.min(), keys.max()
            # Small whole numbers (rotor 1..6): their offset is the code, no sort needed; the
            # codes differ from np.unique's by gaps only, which keep their order.
            if high - low < 64 and np.array_equal(keys, np.floor(keys)):
                codes[present] = (keys - low).astype(np.int64)
                return codes
        codes[present] = np.unique(keys, return_inverse=True)[1].reshape(-1)
    return codes


def _groups(codes: npt.NDArray[np.int64]) -> list[npt.NDArray[np.intp]]:
    """Row indices of each group (codes ≥ 0), in code order, rows in table order."""
    if not len(codes):
        return []
    top = int(codes.max())
    if top < 64:  # a few groups (six rotors): one comparison pass each beats a stable sort
        return [rows for k in range(top + 1) if len(rows := np.flatnonzero(codes == k))]
    order = np.argsort(codes, kind="stable")
    sorted_codes = codes[order]
    starts = np.flatnonzero(np.diff(sorted_codes, prepend=sorted_codes[0] - 1))
    parts = np.split(order, starts[1:])
    return [part for part in parts if codes[part[0]] >= 0]


def _duplicated(
    t_ns: npt.NDArray[np.int64],
    codes: npt.NDArray[np.int64] | None,
    groups: list[npt.NDArray[np.intp]] | None = None,
) -> np.ndarray:
    """Rows repeating an earlier row's (stamp, key): every copy but the first in table order.

    With ``codes``, each group's stamps must be in order already (as cleaning leaves them):
    each group (``groups``, default ``_groups(codes)``) is then checked by neighbours instead
    of one sort of the whole table. Rows without a key are duplicates only of each other.
    """
    flagged = np.zeros(len(t_ns), dtype=bool)
    if len(t_ns) < 2:
        return flagged
    if codes is not None:
        for rows in _groups(codes) if groups is None else groups:
            stamps = t_ns[rows]
            flagged[rows[1:][stamps[1:] == stamps[:-1]]] = True
        keyless = np.flatnonzero(codes < 0)  # in any order
        if len(keyless) > 1:
            flagged[keyless] = _duplicated(t_ns[keyless], None)
        return flagged
    if np.all(t_ns[1:] >= t_ns[:-1]):
        flagged[1:] = t_ns[1:] == t_ns[:-1]
        return flagged
    order = np.argsort(t_ns, kind="stable")
    same = t_ns[order][1:] == t_ns[order][:-1]
    flagged[order[1:][same]] = True
    return flagged


def _nan_rows(frame: Columns) -> tuple[Columns, int]:
    """Replace ±Inf with NaN in float columns; count rows with a non-finite value.

    Columns that are NaN throughout (a signal the source simply does not have, e.g. position in a
    state built from an attitude message) are not counted as bad samples.
    """
    numeric = [c for c in frame.columns if c != "t_ns" and frame[c].dtype.kind == "f"]
    if not numeric or not len(frame):
        return frame, 0
    bad_rows = np.zeros(len(frame), dtype=bool)
    replaced: dict[str, npt.NDArray[np.float64]] = {}
    for c in numeric:
        values = frame[c]
        # Most columns hold no NaN/Inf: then their sum is finite (one pass, no mask allocated).
        # A finite sum proves it; a non-finite one (also an overflow) takes the exact check.
        with np.errstate(over="ignore", invalid="ignore"):
            if np.isfinite(values.sum(dtype=np.float64)):
                continue
        finite = np.isfinite(values)
        if finite.all():
            continue
        infinite = np.isinf(values)
        if infinite.any():
            values = np.where(infinite, np.nan, values).astype(values.dtype)
            replaced[c] = values
        if finite.any():  # a column NaN throughout is a signal the source lacks, not bad rows
            bad_rows |= ~finite
    if replaced:
        frame = frame.copy()
        for c, values in replaced.items():
            frame[c] = values
    return frame, int(np.count_nonzero(bad_rows))


def _physical(name: str, frame: Columns, provenance: Provenance, source: str) -> Columns:
    """Quaternions checked, impossible rotor speeds → NaN; each repair counted."""
    if len(frame) and all(c in frame for c in QUATERNION_COLUMNS):
        raw = frame.matrix(QUATERNION_COLUMNS)
        q = checked_quaternions(name, raw, provenance, source)
        if q is not raw:
            frame = frame.copy()
            for i, c in enumerate(QUATERNION_COLUMNS):
                frame[c] = q[:, i]
    if name == "esc" and "speed" in frame and len(frame):
        speed = np.asarray(frame["speed"], dtype=np.float64)
        wild = (speed < 0.0) | (speed > MAX_ROTOR_SPEED_RAD_S)
        n = int(np.count_nonzero(wild))
        if n:
            frame = frame.copy()
            frame["speed"] = np.where(wild, np.nan, speed)
            provenance.count("esc.speed_out_of_range", n)
            provenance.warn(
                f"{source + ': ' if source else ''}esc: {n} rotor speeds below 0 or above "
                f"{MAX_ROTOR_SPEED_RAD_S:.0f} rad/s set to NaN"
            )
    return frame


def _all_nan_columns(name: str, frame: Columns) -> list[str]:
    """The ``SIGNAL_COLUMNS`` of ``name`` that are NaN in every row (none for an empty table)."""
    if not len(frame):
        return []
    return [c for c in SIGNAL_COLUMNS.get(name, ()) if c in frame and missing(frame[c]).all()]


@overload
def clean_table(
    name: str, frame: pd.DataFrame, provenance: Provenance, source: str = ""
) -> pd.DataFrame: ...
@overload
def clean_table(name: str, frame: Columns, provenance: Provenance, source: str = "") -> Columns: ...
def clean_table(
    name: str, frame: pd.DataFrame | Columns, provenance: Provenance, source: str = ""
) -> pd.DataFrame | Columns:
    """Sort, de-duplicate and check one table with an int64 ``t_ns`` column; counts → provenance.

    ``source`` (a file name) prefixes the warnings that concern the source, not one stamp.
    A DataFrame comes back as a DataFrame (RangeIndex), Columns as Columns.
    """
    cleaned = clean_columns_stats(name, as_columns(frame), provenance, source)[0]
    return cleaned if isinstance(frame, Columns) else cleaned.to_pandas()


def clean_table_stats(
    name: str, frame: pd.DataFrame | Columns, provenance: Provenance, source: str = ""
) -> tuple[pd.DataFrame, TimelineStats]:
    """As ``clean_table`` on a DataFrame, and also the counts and nominal rate of the table."""
    cleaned, stats = clean_columns_stats(name, as_columns(frame), provenance, source)
    return cleaned.to_pandas(), stats


def clean_columns_stats(
    name: str, frame: Columns, provenance: Provenance, source: str = ""
) -> tuple[Columns, TimelineStats]:
    """``clean_table`` of a ``Columns`` table, with the counts and the nominal rate found."""
    if "t_ns" not in frame:
        raise ValueError(f"table '{name}' has no t_ns column (columns: {frame.columns})")
    frame = frame.copy()
    frame["t_ns"] = np.asarray(frame["t_ns"]).astype(np.int64, copy=False)
    key = GROUP_KEYS.get(name)
    if key is not None and key not in frame:
        key = None

    # First, so that a stray stamp neither counts as time running backwards nor as a gap.
    outliers = _outlier_rows(frame["t_ns"])
    outlier_stamps = int(np.count_nonzero(outliers))
    if outlier_stamps:
        frame = frame.take(~outliers)

    codes = None if key is None else _group_codes(frame[key])
    groups = None if codes is None else _groups(codes)
    t_ns = frame["t_ns"]
    if groups is None:
        backwards = _count_backwards(t_ns)
    else:
        backwards = sum(_count_backwards(t_ns[rows]) for rows in groups)
    if backwards:
        # A stable sort keeps the reader's order among equal stamps (first copy wins below).
        order = np.argsort(t_ns, kind="stable")
        frame = frame.take(order)
        codes = None if codes is None else codes[order]
        groups = None if codes is None else _groups(codes)

    # Each group's stamps are in order now (sorted, or none ran backwards).
    duplicated = _duplicated(frame["t_ns"], codes, groups)
    duplicates = int(np.count_nonzero(duplicated))
    if duplicates:
        frame = frame.take(~duplicated)
        codes = None if codes is None else codes[~duplicated]
        groups = None if codes is None else _groups(codes)

    frame, nan_samples = _nan_rows(frame)
    frame = _physical(name, frame, provenance, source)
    empty_columns = _all_nan_columns(name, frame)
    if empty_columns:
        provenance.count(f"{name}.all_nan_columns", len(empty_columns))
        listing = ", ".join(f"'{c}'" for c in empty_columns)
        provenance.warn(
            f"{source + ': ' if source else ''}{name}: {listing} NaN in all {len(frame)} rows "
            "(no usable samples of that signal)"
        )

    gaps = drops = 0
    rate_hz = max_gap_s = float("nan")
    if name not in IRREGULAR_TABLES:
        t_ns = frame["t_ns"]
        if codes is None:
            gaps, drops, rate_hz, max_gap_s = _gaps_and_drops(t_ns)
        else:
            per_group = [_gaps_and_drops(t_ns[rows]) for rows in groups or []]
            if per_group:
                gaps = sum(p[0] for p in per_group)
                drops = sum(p[1] for p in per_group)
                rate_hz = float(np.nanmedian([p[2] for p in per_group]))
                max_gap_s = float(np.nanmax([p[3] for p in per_group]))

    for what, n, text in (
        (
            "outlier_stamps",
            outlier_stamps,
            "{n} stamps more than {far:.0f} h from all others dropped",
        ),
        ("backwards", backwards, "time ran backwards {n}× (rows sorted by stamp)"),
        ("duplicates", duplicates, "{n} duplicated stamps dropped"),
        ("gaps", gaps, "{n} gaps longer than 3× the median period (longest {gap:.3f} s)"),
        ("rate_drops", drops, "rate below half of {rate:.0f} Hz in {n} windows of {win:.0f} s"),
        ("nan_samples", nan_samples, "{n} samples with NaN/Inf values kept as NaN"),
    ):
        if n:
            provenance.count(f"{name}.{what}", n)
            provenance.warn(
                f"{name}: "
                + text.format(
                    n=n,
                    gap=max_gap_s,
                    rate=rate_hz,
                    win=_window_s(rate_hz),
                    far=OUTLIER_GAP_S / 3600.0,
                )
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
        outlier_stamps=outlier_stamps,
    )
    return frame, stats
