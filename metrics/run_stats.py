"""Per-run statistics (docs/metrics.md#per-run-statistics): :class:`RunMetrics`.

:func:`run_metrics` computes, over the run's evaluation window (see ``windows.py``):

- ``mean`` and ``peak`` (maximum) of each absolute error signal (``SIGNAL_NAMES``: ``dx, dy, dz``
  [m], ``e_roll, e_pitch, e_yaw`` [deg], ``e_lon`` [deg], ``e_pos`` [m]) over the valid samples;
- the valid-sample count ``n_samples``, the excluded-sample count ``n_nan`` (NaN, zero-norm
  quaternion, or no reference yet) and the window bounds;
- the roll rise time ``rise_roll`` [s]: for each roll step of the setpoint with ``|Δ| ≥ 2°`` inside
  the window, the time the measured (Vicon) roll takes from 10 % to 90 % of the way from its value
  at the step to the new setpoint, crossings linearly interpolated between samples. A step whose
  10 % or 90 % level is not reached before the next setpoint change (or the window's end) is kept
  as a :class:`RollStep` with ``rise_s = None``. The run's value is the mean over reached steps
  (``None`` when no step was reached or there was no roll step);
- the per-sample ``e_lon`` and ``e_pos`` of the window (valid samples only), for pooling;
- the step / load / gust windows (``steps``, ``loads``, ``gusts``) for figure shading.

A window with fewer than ``min_samples`` (default 10) valid samples raises ``EmptyWindowError``
naming the run and the window — never a zero.

``RunMetrics.to_pandas()`` is long form with the columns ``RUN_COLUMNS``: one row per
(metric, statistic) with statistics ``mean``, ``peak`` for signals and ``mean``, ``n_steps``,
``not_reached`` for ``rise_roll`` (``value`` NaN when no step was reached; ``n_samples`` there
is the number of reached steps).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.asof import asof_index
from fahex_analysis.errors import ConfigError, EmptyWindowError
from fahex_analysis.flightlog import CONDITIONS, CONTROLLERS, EXPERIMENTS, FlightLog, RunId
from fahex_analysis.metrics.signals import (
    SIGNAL_NAMES,
    SIGNAL_UNITS,
    ErrorSignals,
    ReferenceSource,
    error_signals,
    log_label,
    wrap_deg,
)
from fahex_analysis.metrics.windows import (
    Axis,
    DetectedIntervals,
    SetpointStep,
    Window,
    evaluation_window,
    gust_windows,
    load_windows,
    setpoint_steps,
    step_windows,
)

FloatArray = npt.NDArray[np.float64]

MIN_WINDOW_SAMPLES = 10
MIN_ROLL_STEP_DEG = 2.0
RISE_LOW, RISE_HIGH = 0.1, 0.9

RUN_COLUMNS = [
    "experiment",
    "controller",
    "condition",
    "run",
    "metric",
    "statistic",
    "value",
    "unit",
    "n_samples",
    "n_nan",
    "t_start",
    "t_end",
]


class SignalStats(NamedTuple):
    """Mean and peak of one absolute error signal over a window (unit of the signal)."""

    mean: float
    peak: float


class Moments(NamedTuple):
    """Count, mean and sum of squared deviations (M2) of one run's samples of a signal.

    What the pooled statistics of a case need of a run: pooling runs combines their moments
    (``pooled``), so a report keeps three numbers per run instead of every sample, and the
    parent's memory does not grow with the samples of its runs.
    """

    n: int
    mean: float
    m2: float

    @classmethod
    def of(cls, values: FloatArray) -> Moments:
        """The moments of ``values`` (finite samples; empty: n = 0, mean and M2 NaN / 0)."""
        if not values.size:
            return NO_SAMPLES
        mean = float(np.mean(values))
        return cls(int(values.size), mean, float(np.sum((values - mean) ** 2)))


NO_SAMPLES = Moments(0, float("nan"), 0.0)


def pooled(parts: Sequence[Moments]) -> Moments:
    """The moments of the runs' samples taken together (Chan et al.'s exact combination)."""
    parts = [p for p in parts if p.n]
    if not parts:
        return NO_SAMPLES
    n = sum(p.n for p in parts)
    mean = sum(p.n * p.mean for p in parts) / n
    m2 = sum(p.m2 + p.n * (p.mean - mean) ** 2 for p in parts)
    return Moments(n, mean, m2)


@dataclass(frozen=True)
class RollStep:
    """One roll step of the setpoint and the measured response; ``rise_s`` None = not reached."""

    t_step: float  # [s] setpoint change
    setpoint_from_deg: float
    setpoint_to_deg: float
    roll_at_step_deg: float  # measured roll as-of the step
    t10: float | None  # [s] 10 % crossing
    t90: float | None  # [s] 90 % crossing

    @property
    def reached(self) -> bool:
        """True when both the 10 % and the 90 % level were crossed."""
        return self.t10 is not None and self.t90 is not None

    @property
    def rise_s(self) -> float | None:
        """10–90 % rise time in seconds, or None when not reached."""
        if self.t10 is None or self.t90 is None:
            return None
        return self.t90 - self.t10


@dataclass(frozen=True)
class RunMetrics:
    """Statistics of one run over its evaluation window (see module docstring for units)."""

    run: RunId
    window: Window
    n_samples: int
    n_nan: int
    dx: SignalStats
    dy: SignalStats
    dz: SignalStats
    e_roll: SignalStats
    e_pitch: SignalStats
    e_yaw: SignalStats
    e_lon: SignalStats
    e_pos: SignalStats
    roll_steps: tuple[RollStep, ...] = ()
    steps: tuple[Window, ...] = ()
    loads: tuple[Window, ...] = ()
    gusts: tuple[Window, ...] = ()
    # What the errors were taken against: the controller's reference model, else the setpoint.
    reference: ReferenceSource = ReferenceSource.CONTROLLER
    # The pooled statistics' inputs (``moments``): the valid samples' count, mean and M2.
    e_lon_moments: Moments = NO_SAMPLES
    e_pos_moments: Moments = NO_SAMPLES

    def stats(self, metric: str) -> SignalStats:
        """Mean/peak of signal ``metric`` (one of ``SIGNAL_NAMES``)."""
        if metric not in SIGNAL_NAMES:
            raise KeyError(f"unknown signal metric '{metric}'; known: {', '.join(SIGNAL_NAMES)}")
        value: SignalStats = getattr(self, metric)
        return value

    def moments(self, metric: str) -> Moments:
        """Count, mean and M2 of ``e_lon`` or ``e_pos`` over the window's valid samples."""
        if metric == "e_lon":
            return self.e_lon_moments
        if metric == "e_pos":
            return self.e_pos_moments
        raise KeyError(f"sample moments are kept for 'e_lon' and 'e_pos' only, not '{metric}'")

    @property
    def n_roll_steps(self) -> int:
        """Roll steps (|Δ| ≥ 2°) in the window."""
        return len(self.roll_steps)

    @property
    def n_roll_reached(self) -> int:
        """Roll steps whose 90 % level was reached."""
        return sum(1 for s in self.roll_steps if s.reached)

    @property
    def rise_roll(self) -> float | None:
        """Mean 10–90 % roll rise time over reached steps [s]; None when none was reached."""
        rises = [s.rise_s for s in self.roll_steps if s.rise_s is not None]
        return float(np.mean(rises)) if rises else None

    def to_pandas(self) -> pd.DataFrame:
        """Long-form per-run table with columns ``RUN_COLUMNS`` (see module docstring)."""
        rows: list[tuple[str, str, float, str, int]] = []
        for metric in SIGNAL_NAMES:
            st = self.stats(metric)
            unit = SIGNAL_UNITS[metric]
            rows.append((metric, "mean", st.mean, unit, self.n_samples))
            rows.append((metric, "peak", st.peak, unit, self.n_samples))
        if self.roll_steps:
            rise = self.rise_roll
            reached = self.n_roll_reached
            rows.append(("rise_roll", "mean", np.nan if rise is None else rise, "s", reached))
            rows.append(("rise_roll", "n_steps", float(self.n_roll_steps), "count", reached))
            rows.append(
                ("rise_roll", "not_reached", float(self.n_roll_steps - reached), "count", reached)
            )
        frame = pd.DataFrame(rows, columns=["metric", "statistic", "value", "unit", "n_samples"])
        frame.insert(0, "experiment", self.run.experiment)
        frame.insert(1, "controller", self.run.controller)
        frame.insert(2, "condition", self.run.condition)
        frame.insert(3, "run", self.run.run)
        frame["n_nan"] = self.n_nan
        frame["t_start"] = self.window.t_start
        frame["t_end"] = self.window.t_end
        frame = frame.astype(
            {"value": "float64", "n_samples": "int64", "n_nan": "int64", "run": "int64"}
        )
        return frame.loc[:, RUN_COLUMNS]

    def roll_steps_to_pandas(self) -> pd.DataFrame:
        """One row per roll step: t_step, setpoint_from_deg, setpoint_to_deg, roll_at_step_deg,
        t10, t90, rise_s (NaN when not reached), reached."""
        cols = ["t_step", "setpoint_from_deg", "setpoint_to_deg", "roll_at_step_deg", "t10", "t90"]
        data = {
            c: np.array(
                [np.nan if getattr(s, c) is None else getattr(s, c) for s in self.roll_steps],
                dtype=np.float64,
            )
            for c in cols
        }
        data["rise_s"] = np.array(
            [np.nan if s.rise_s is None else s.rise_s for s in self.roll_steps], dtype=np.float64
        )
        frame = pd.DataFrame(data)
        frame["reached"] = np.array([s.reached for s in self.roll_steps], dtype=np.bool_)
        return frame


def _crossing(t: FloatArray, progress: FloatArray, level: float) -> float | None:
    """First time ``progress`` reaches ``level``, linearly interpolated; None if never."""
    idx = np.flatnonzero(progress >= level)
    if idx.size == 0:
        return None
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    p0, p1 = progress[i - 1], progress[i]
    frac = (level - p0) / (p1 - p0)
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


def roll_rise_steps(
    sig: ErrorSignals,
    log: FlightLog,
    window: Window,
    *,
    steps: Sequence[SetpointStep] | None = None,
) -> list[RollStep]:
    """Roll steps (|Δ| ≥ 2°) of the setpoint inside ``window`` with their measured rise.

    ``steps`` reuses a :func:`setpoint_steps` result.
    """
    all_steps = list(steps) if steps is not None else setpoint_steps(log)
    change_times = np.unique(np.array([s.t for s in all_steps], dtype=np.float64))
    ok = np.isfinite(sig.roll)
    t, roll = sig.t[ok], sig.roll[ok]
    out: list[RollStep] = []
    for step in all_steps:
        if step.axis is not Axis.ROLL or abs(step.delta_deg) < MIN_ROLL_STEP_DEG:
            continue
        if not (window.t_start <= step.t <= window.t_end):
            continue
        if t.size == 0:
            continue
        later = change_times[change_times > step.t]
        t_stop = min(float(later[0]), window.t_end) if later.size else window.t_end
        i_at = int(asof_index(t, step.t))  # docs/metrics.md#asof
        # As-of the step (no look-ahead); when no sample precedes it, the first one after.
        r0 = float(roll[max(i_at, 0)])
        span = (t >= step.t) & (t <= t_stop)
        d = float(wrap_deg(step.to_deg - r0))
        t10 = t90 = None
        if abs(d) > 1e-9 and span.any():
            progress = wrap_deg(roll[span] - r0) / d
            t10 = _crossing(t[span], progress, RISE_LOW)
            t90 = _crossing(t[span], progress, RISE_HIGH)
        out.append(
            RollStep(
                t_step=step.t,
                setpoint_from_deg=step.from_deg,
                setpoint_to_deg=step.to_deg,
                roll_at_step_deg=r0,
                t10=t10,
                t90=t90,
            )
        )
    return out


def run_metrics(
    log: FlightLog,
    *,
    window: Window | None = None,
    run: RunId | None = None,
    signals: ErrorSignals | None = None,
    detected_loads: DetectedIntervals | None = None,
    detected_gusts: DetectedIntervals | None = None,
    min_samples: int = MIN_WINDOW_SAMPLES,
) -> RunMetrics:
    """Per-run statistics of ``log`` over ``window`` (default: its evaluation window).

    ``run`` overrides ``log.run`` (one of them is required); ``signals`` reuses a previous
    :func:`error_signals` result; ``detected_*`` are replay's detections, used when the log has
    no load/gust events. Raises ``EmptyWindowError`` below ``min_samples`` valid samples.
    """
    run_id = run if run is not None else log.run
    if run_id is None:
        raise ConfigError(
            f"{log_label(log)}: the log has no run identity; name it like "
            "'exp1_geo_nominal_run01' or pass run=RunId(...)"
        )
    win = window if window is not None else evaluation_window(log)
    sig = signals if signals is not None else error_signals(log)

    in_win = win.contains(sig.t)
    use = in_win & sig.valid
    n_valid = int(np.count_nonzero(use))
    n_nan = int(np.count_nonzero(in_win)) - n_valid
    if n_valid < min_samples:
        raise EmptyWindowError(
            f"{run_id.stem}: {win.describe()} holds {n_valid} valid pose samples "
            f"({n_nan} excluded as NaN/invalid); at least {min_samples} are needed"
        )

    sp_steps = setpoint_steps(log)
    stats: dict[str, SignalStats] = {}
    for name in SIGNAL_NAMES:
        values = np.abs(sig.signal(name)[use])
        stats[name] = SignalStats(mean=float(np.mean(values)), peak=float(np.max(values)))

    return RunMetrics(
        run=run_id,
        window=win,
        n_samples=n_valid,
        n_nan=n_nan,
        dx=stats["dx"],
        dy=stats["dy"],
        dz=stats["dz"],
        e_roll=stats["e_roll"],
        e_pitch=stats["e_pitch"],
        e_yaw=stats["e_yaw"],
        e_lon=stats["e_lon"],
        e_pos=stats["e_pos"],
        roll_steps=tuple(roll_rise_steps(sig, log, win, steps=sp_steps)),
        steps=tuple(step_windows(log, win, steps=sp_steps)),
        loads=tuple(load_windows(log, detected=detected_loads, within=win)),
        gusts=tuple(gust_windows(log, detected=detected_gusts, within=win)),
        reference=sig.reference,
        e_lon_moments=Moments.of(sig.e_lon[use]),
        e_pos_moments=Moments.of(sig.e_pos[use]),
    )


def _rank(value: str, known: Sequence[str]) -> tuple[int, str]:
    return (known.index(value) if value in known else len(known), value)


def case_sort_key(experiment: str, controller: str, condition: str) -> tuple[tuple[int, str], ...]:
    """Sort key of a case in the spec's order (exp1.., geo/indi, conditions as listed)."""
    return (
        _rank(experiment, EXPERIMENTS),
        _rank(controller, CONTROLLERS),
        _rank(condition, CONDITIONS.get(experiment, ())),
    )


def run_sort_key(run: RunId) -> tuple[tuple[tuple[int, str], ...], int]:
    """Sort key of a run: its case in spec order, then the run index."""
    return (case_sort_key(*run.case), run.run)


def runs_to_pandas(runs: Sequence[RunMetrics]) -> pd.DataFrame:
    """Concatenated ``RunMetrics.to_pandas()`` of ``runs`` (columns ``RUN_COLUMNS``), in spec
    order of (experiment, controller, condition), then run index."""
    ordered = sorted(runs, key=lambda r: run_sort_key(r.run))
    if not ordered:
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in RUN_COLUMNS})
    return pd.concat([r.to_pandas() for r in ordered], ignore_index=True)
