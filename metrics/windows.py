"""Time windows of a run (docs/metrics.md#windows): evaluation, attitude steps, load, gust.

All bounds are seconds on the run's clock and *inclusive* (a sample at ``t_end`` belongs to the
window). Every window is a :class:`Window` (frozen, ordered by ``t_start``); the report stage uses
the lists below directly for the figures' shading.

- :func:`evaluation_window` — ``experiment_start`` .. ``experiment_end`` events (first start, last
  end after it). Fallback when an event is absent: the start is the first setpoint change (the
  first setpoint row that differs from the previous one; for a log whose setpoint never changes,
  the first setpoint row; with no setpoint at all, the first pose sample) and the end is the last
  pose sample (no landing detection). ``Window.source`` says which: ``"<start>..<end>"`` with each
  side one of ``events``, ``setpoint``, ``pose``. A window not bounded by the events on both sides
  (no events, one missing, or ``experiment_end`` only before ``experiment_start``) is a data
  problem worth knowing: it is counted in the log's provenance (``events.window_fallback``) with
  one warning saying which bound fell back and why.
- :func:`setpoint_steps` — every change of the attitude setpoint's ZYX Euler angles, one
  :class:`SetpointStep` per changed axis (used for rise times).
- :func:`step_windows` — experiment 1's shaded regions: an axis (roll, pitch, yaw) is active from
  its step until the next step of *another* axis, or the end of the evaluation window; when one
  setpoint change moves several axes the largest change names the axis.
- :func:`load_windows` / :func:`gust_windows` — from ``load_on``/``load_off`` (``gust_on``/
  ``gust_off``) events; when the log has none, from ``detected`` intervals (anything with float
  ``t_start`` and ``t_end`` attributes, e.g. the replay stage's detections, or ``(start, end)``
  pairs). An ``on`` with no ``off`` lasts to the end of the evaluation window; an ``off`` with no
  earlier ``on`` starts at its beginning. Windows are clipped to the evaluation window.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.metrics.signals import euler_zyx_deg, log_label, wrap_deg

# A setpoint angle change smaller than this is float round-off of an unchanged axis.
STEP_TOLERANCE_DEG = 1e-3


class WindowKind(StrEnum):
    """What a window marks."""

    EVALUATION = "evaluation"
    STEP = "step"
    LOAD = "load"
    GUST = "gust"


class Axis(StrEnum):
    """Attitude command axis of an experiment 1 step (ZYX Euler angle)."""

    ROLL = "roll"
    PITCH = "pitch"
    YAW = "yaw"


_AXES = (Axis.ROLL, Axis.PITCH, Axis.YAW)


@dataclass(frozen=True, order=True)
class Window:
    """An inclusive time interval [t_start, t_end] in seconds, with what it marks."""

    t_start: float
    t_end: float
    kind: WindowKind
    axis: Axis | None = None  # set for step windows only
    # Where the bounds came from: "events", "setpoint", "pose", "detected", or "given" (by a
    # caller); evaluation windows use "<start>..<end>" (see the module docstring).
    source: str = "given"

    @property
    def duration(self) -> float:
        """Length in seconds (negative when the bounds are reversed)."""
        return self.t_end - self.t_start

    def contains(self, t: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Mask of the times inside the window (bounds inclusive); same shape as ``t``."""
        ts = np.asarray(t, dtype=np.float64)
        return np.asarray((ts >= self.t_start) & (ts <= self.t_end), dtype=np.bool_)

    def describe(self) -> str:
        """Short human-readable form, e.g. ``step(roll) window [5.000 s, 20.000 s]``."""
        label = f"{self.kind.value}({self.axis.value})" if self.axis else self.kind.value
        return f"{label} window [{self.t_start:.3f} s, {self.t_end:.3f} s]"


class TimeInterval(Protocol):
    """Anything with float ``t_start`` and ``t_end`` (seconds); e.g. replay's detections."""

    @property
    def t_start(self) -> float: ...

    @property
    def t_end(self) -> float: ...


DetectedIntervals = Sequence[TimeInterval | tuple[float, float]]


@dataclass(frozen=True, order=True)
class SetpointStep:
    """One change of one attitude-setpoint axis at time ``t`` [s]: ``from_deg`` → ``to_deg``."""

    t: float
    axis: Axis
    from_deg: float
    to_deg: float

    @property
    def delta_deg(self) -> float:
        """Signed step size in degrees, wrapped to (−180, 180]."""
        return float(wrap_deg(self.to_deg - self.from_deg))


def _events(log: FlightLog) -> pd.DataFrame:
    ev = log.table("events")
    if len(ev) == 0 or "t" not in ev.columns or "name" not in ev.columns:
        return pd.DataFrame({"t": pd.Series(dtype="float64"), "name": pd.Series(dtype="str")})
    out = pd.DataFrame(
        {"t": ev["t"].astype("float64").to_numpy(), "name": ev["name"].astype("str").to_numpy()}
    )
    return out.sort_values("t", kind="stable", ignore_index=True)


def _pose_times(log: FlightLog) -> npt.NDArray[np.float64]:
    pose = log.table("pose", ["t"])  # a cached log reads (or has read) only the stamps
    if "t" not in pose.columns:
        return np.empty(0)
    t = pose["t"].to_numpy(dtype=np.float64)
    return np.asarray(t[np.isfinite(t)], dtype=np.float64)


def _setpoint_table(log: FlightLog) -> pd.DataFrame:
    sp = log.table("setpoint")
    cols = ["t", "x", "y", "z", "qw", "qx", "qy", "qz"]
    if len(sp) == 0 or any(c not in sp.columns for c in cols):
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in cols})
    sp = sp.loc[:, cols].astype("float64")
    sp = sp[np.isfinite(sp.to_numpy()).all(axis=1)]
    out: pd.DataFrame = sp.sort_values("t", kind="stable", ignore_index=True)
    return out


def _first_setpoint_change(log: FlightLog) -> float | None:
    sp = _setpoint_table(log)
    if len(sp) == 0:
        return None
    values = sp.drop(columns="t").to_numpy()
    # q and −q are the same setpoint; compare with a sign-aligned quaternion.
    q = values[:, 3:]
    sign = np.where(np.sum(q[1:] * q[:-1], axis=1) < 0, -1.0, 1.0)
    dq = q[1:] * sign[:, None] - q[:-1]
    dp = values[1:, :3] - values[:-1, :3]
    changed = np.flatnonzero((np.abs(dp) > 1e-9).any(axis=1) | (np.abs(dq) > 1e-9).any(axis=1))
    row = int(changed[0]) + 1 if changed.size else 0
    return float(sp["t"].iloc[row])


def evaluation_window(log: FlightLog) -> Window:
    """The run's evaluation window (events, else the fallback in the module docstring)."""
    ev = _events(log)
    t_pose = _pose_times(log)
    starts = ev.loc[ev["name"] == "experiment_start", "t"].to_numpy()
    ends = ev.loc[ev["name"] == "experiment_end", "t"].to_numpy()

    if starts.size:
        t_start, start_src = float(starts[0]), "events"
    else:
        first_change = _first_setpoint_change(log)
        if first_change is not None:
            t_start, start_src = first_change, "setpoint"
        elif t_pose.size:
            t_start, start_src = float(t_pose.min()), "pose"
        else:
            raise ConfigError(f"{log_label(log)}: no events, setpoints or pose samples to window")

    later_ends = ends[ends >= t_start]
    if later_ends.size:
        t_end, end_src = float(later_ends[-1]), "events"
    elif t_pose.size:
        t_end, end_src = float(t_pose.max()), "pose"
    else:
        raise ConfigError(f"{log_label(log)}: no experiment_end event and no pose samples")
    window = Window(t_start, t_end, WindowKind.EVALUATION, source=f"{start_src}..{end_src}")
    if start_src != "events" or end_src != "events":
        _warn_fallback(log, window, starts.size > 0, ends)
    return window


_START_FALLBACK = {"setpoint": "the first setpoint change", "pose": "the first pose sample"}


def _warn_fallback(
    log: FlightLog, window: Window, has_start: bool, ends: npt.NDArray[np.float64]
) -> None:
    """Count and explain (once per log) an evaluation window not bounded by both events."""
    start_src, end_src = window.source.split("..")
    why = []
    if start_src != "events":
        why.append(
            f"no experiment_start event, starts at {_START_FALLBACK[start_src]} "
            f"({window.t_start:.3f} s)"
        )
    if end_src != "events":
        if ends.size:
            start = "experiment_start" if has_start else "the window's start"
            cause = (
                f"experiment_end at {float(ends[-1]):.3f} s is before {start} at "
                f"{window.t_start:.3f} s"
            )
        else:
            cause = "no experiment_end event"
        why.append(f"{cause}, ends at the last pose sample ({window.t_end:.3f} s)")
    message = "evaluation window not bounded by the events: " + "; ".join(why)
    provenance = log.provenance
    # Windows are asked for more than once per run (metrics, figures): one count per log.
    if message not in provenance.warnings:
        provenance.count("events.window_fallback", 1)
        provenance.warn(message)


def setpoint_steps(log: FlightLog) -> list[SetpointStep]:
    """Changes of the attitude setpoint, one per changed ZYX axis, in time order."""
    sp = _setpoint_table(log)
    if len(sp) < 2:
        return []
    angles = euler_zyx_deg(sp[["qw", "qx", "qy", "qz"]].to_numpy())
    delta = wrap_deg(np.diff(angles, axis=0))
    t = sp["t"].to_numpy()
    steps: list[SetpointStep] = []
    rows, cols = np.nonzero(np.abs(delta) > STEP_TOLERANCE_DEG)
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        steps.append(
            SetpointStep(
                t=float(t[r + 1]),
                axis=_AXES[c],
                from_deg=float(angles[r, c]),
                to_deg=float(angles[r + 1, c]),
            )
        )
    return sorted(steps, key=lambda s: (s.t, _AXES.index(s.axis)))


def step_windows(
    log: FlightLog, within: Window | None = None, *, steps: Sequence[SetpointStep] | None = None
) -> list[Window]:
    """Experiment 1's active-axis windows from the setpoint steps, inside ``within``.

    ``within`` defaults to :func:`evaluation_window`; steps after its end are ignored.
    ``steps`` reuses a :func:`setpoint_steps` result.
    """
    span = within if within is not None else evaluation_window(log)
    # One axis per setpoint change instant: the one that moved most.
    by_time: dict[float, SetpointStep] = {}
    for step in steps if steps is not None else setpoint_steps(log):
        best = by_time.get(step.t)
        if best is None or abs(step.delta_deg) > abs(best.delta_deg):
            by_time[step.t] = step
    changes = [by_time[t] for t in sorted(by_time) if t <= span.t_end]

    windows: list[Window] = []
    start: SetpointStep | None = None
    for step in changes:
        if start is not None and step.axis != start.axis:
            windows.append(_step_window(start, step.t, span))
            start = None
        if start is None:
            start = step
    if start is not None:
        windows.append(_step_window(start, span.t_end, span))
    return [w for w in windows if w.t_end >= w.t_start]


def _step_window(step: SetpointStep, t_end: float, span: Window) -> Window:
    return Window(
        max(step.t, span.t_start), t_end, WindowKind.STEP, axis=step.axis, source="setpoint"
    )


def _interval_bounds(item: TimeInterval | tuple[float, float]) -> tuple[float, float]:
    if isinstance(item, tuple):
        return float(item[0]), float(item[1])
    return float(item.t_start), float(item.t_end)


def disturbance_windows(
    log: FlightLog,
    kind: WindowKind,
    *,
    detected: DetectedIntervals | None = None,
    within: Window | None = None,
) -> list[Window]:
    """Load or gust windows from events, else from ``detected`` intervals; clipped to ``within``."""
    if kind not in (WindowKind.LOAD, WindowKind.GUST):
        raise ConfigError(f"disturbance windows are 'load' or 'gust', not '{kind.value}'")
    span = within if within is not None else evaluation_window(log)
    on_name, off_name = f"{kind.value}_on", f"{kind.value}_off"
    ev = _events(log)
    ev = ev[ev["name"].isin([on_name, off_name])]

    raw: list[tuple[float, float, str]] = []
    if len(ev):
        opened: float | None = None
        for t, name in zip(ev["t"].tolist(), ev["name"].tolist(), strict=True):
            if name == on_name:
                if opened is None:
                    opened = float(t)
            elif opened is not None:
                raw.append((opened, float(t), "events"))
                opened = None
            elif not raw:
                raw.append((span.t_start, float(t), "events"))
        if opened is not None:
            raw.append((opened, span.t_end, "events"))
    elif detected is not None:
        for item in detected:
            t0, t1 = _interval_bounds(item)
            if not (np.isfinite(t0) and np.isfinite(t1)) or t1 < t0:
                raise ConfigError(
                    f"{log_label(log)}: detected {kind.value} window ({t0}, {t1}) is not an "
                    "interval with finite t_start <= t_end"
                )
            raw.append((t0, t1, "detected"))

    windows = []
    for t0, t1, src in raw:
        a, b = max(t0, span.t_start), min(t1, span.t_end)
        if b >= a:
            windows.append(Window(a, b, kind, source=src))
    return sorted(windows)


def load_windows(
    log: FlightLog, *, detected: DetectedIntervals | None = None, within: Window | None = None
) -> list[Window]:
    """Experiment 2's loaded windows (``load_on`` .. ``load_off``, or ``detected``)."""
    return disturbance_windows(log, WindowKind.LOAD, detected=detected, within=within)


def gust_windows(
    log: FlightLog, *, detected: DetectedIntervals | None = None, within: Window | None = None
) -> list[Window]:
    """Experiment 3's gust windows (``gust_on`` .. ``gust_off``, or ``detected``)."""
    return disturbance_windows(log, WindowKind.GUST, detected=detected, within=within)
