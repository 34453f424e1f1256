"""Rebuild the controller's inputs at each tick from a FlightLog, as the flight code saw them.

At tick t_k the controller uses the latest sample at or before t_k of each input group (EKF
``state``, ``imu``, ``esc`` pivoted to one column per rotor, ``setpoint``), plus what the
controller table logged at the tick itself (injected noise, reference). The as-of join is the
pipeline's one rule, ``fahex_analysis.asof`` (docs/metrics.md#asof): the latest sample stamped at or
before t_k within 0.5 ns of float rounding, so there is no look-ahead. The ESC table becomes one
column per rotor by ``fahex_analysis.esc_layout`` (docs/control.md#esc-layout).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from fahex_analysis.asof import ASOF_TOL_S, same_stamp
from fahex_analysis.asof import asof_index as asof_index
from fahex_analysis.control import ControllerInputs
from fahex_analysis.control.reference import Reference
from fahex_analysis.errors import ConfigError, MissingSignalError
from fahex_analysis.esc_layout import esc_wide as esc_blocks
from fahex_analysis.esc_layout import hold_per_rotor
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.vehicle import N_ROTORS

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]
TIME_TOL_S = ASOF_TOL_S  # the as-of rule's tolerance [s] (fahex_analysis.asof)

InputGroup = Literal["state", "imu", "esc", "setpoint", "reference", "noise"]
INPUT_GROUPS: tuple[InputGroup, ...] = ("state", "imu", "esc", "setpoint", "reference", "noise")

STATE_COLUMNS = ("x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
IMU_COLUMNS = ("ax", "ay", "az", "gx", "gy", "gz")
SETPOINT_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
REFERENCE_COLUMNS = (
    *(f"p_ref_{a}" for a in "xyz"),
    *(f"v_ref_{a}" for a in "xyz"),
    *(f"a_ref_{a}" for a in "xyz"),
    "q_ref_w",
    "q_ref_x",
    "q_ref_y",
    "q_ref_z",
    *(f"w_ref_{a}" for a in "xyz"),
    *(f"dw_ref_{a}" for a in "xyz"),
)
NOISE_COLUMNS = tuple(f"noise_{i}" for i in range(1, 7))
W_CMD_COLUMNS = tuple(f"w_cmd_{i}" for i in range(1, 7))
U_COLUMNS = tuple(f"u_{i}" for i in range(1, 7))


def log_label(flightlog: FlightLog) -> str:
    """A name for error messages: the first source file, else the run stem."""
    label = flightlog.provenance.label()
    if label is not None:
        return label
    return flightlog.run.stem if flightlog.run is not None else "<flightlog>"


def _require(flightlog: FlightLog, name: str, columns: tuple[str, ...]) -> pd.DataFrame:
    frame = flightlog.table(name)
    if len(frame) == 0:
        present = [n for n, df in flightlog.tables.items() if len(df)]
        raise MissingSignalError(log_label(flightlog), name, present)
    missing = [c for c in ("t", *columns) if c not in frame.columns]
    if missing:
        raise MissingSignalError(log_label(flightlog), f"{name}.{missing[0]}", frame.columns)
    return frame


def _sorted_times(frame: pd.DataFrame) -> tuple[Array, IntArray]:
    t = frame["t"].to_numpy(dtype=np.float64)
    order = np.argsort(t, kind="stable")
    return t[order], order.astype(np.intp)


@dataclass(frozen=True)
class GroupSamples:
    """One input group as sorted samples: times (N,), values (N, k), column names."""

    t: Array
    values: Array
    columns: tuple[str, ...]

    def at(self, t_ticks: Array) -> tuple[Array, IntArray]:
        """As-of values at the ticks (T, k) and the sample index used (T,)."""
        idx = asof_index(self.t, t_ticks)
        return self.values[np.maximum(idx, 0)], idx


def _group(frame: pd.DataFrame, columns: tuple[str, ...]) -> GroupSamples:
    t, order = _sorted_times(frame)
    values = frame[list(columns)].to_numpy(dtype=np.float64)[order]
    return GroupSamples(t, values, columns)


def esc_wide(flightlog: FlightLog) -> GroupSamples:
    """ESC rotor speeds [rad/s] per stamp, (N, 6), each rotor's latest sample held over gaps.

    The layout change is ``esc_layout.esc_wide`` (rows at the stamps present, NaN where a rotor
    lacks one); a gap means that rotor's latest sample is still the one in use
    (``esc_layout.hold_per_rotor``).
    """
    frame = _require(flightlog, "esc", ("rotor", "speed"))
    rotor = frame["rotor"].to_numpy(dtype=np.float64)
    present = set(np.unique(rotor[np.isfinite(rotor)]).tolist())
    absent = [r for r in range(1, N_ROTORS + 1) if r not in present]
    if absent:
        raise MissingSignalError(
            log_label(flightlog),
            f"esc rotor {absent[0]}",
            [f"rotor {r:g}" for r in sorted(present)],
        )
    cols = tuple(f"speed_{r}" for r in range(1, N_ROTORS + 1))
    t, blocks = esc_blocks(
        frame["t"].to_numpy(dtype=np.float64), rotor, {"speed": frame["speed"].to_numpy()}
    )
    return GroupSamples(np.asarray(t, dtype=np.float64), hold_per_rotor(blocks["speed"]), cols)


REPLAY_TABLES = ("state", "imu", "esc", "setpoint")


class NotReplayableError(MissingSignalError):
    """A log lacks input tables the controllers need (e.g. a foreign log): one line naming them."""

    def __init__(self, path: str, missing: list[str], present: list[str], has_controller: bool):
        super().__init__(path, missing[0], present)
        names = ", ".join(f"'{m}'" for m in missing)
        ctrl = "" if has_controller else "no controller table and "
        listing = ", ".join(sorted(present)) if present else "none"
        self.args = (
            f"{path}: {ctrl}no {names} table{'s' if len(missing) > 1 else ''}: cannot replay "
            f"(the controllers need {', '.join(REPLAY_TABLES)}); tables present: {listing}",
        )


def check_replayable(flightlog: FlightLog) -> None:
    """Raise NotReplayableError naming every input table the log lacks (all at once)."""
    # Only the replay's tables are looked at: a cached log reads the others never.
    missing = [n for n in REPLAY_TABLES if not len(flightlog.table(n))]
    if missing:
        present = [n for n, df in flightlog.tables.items() if len(df)]
        has_ctrl = len(flightlog.controller) > 0
        raise NotReplayableError(log_label(flightlog), missing, present, has_ctrl)


@dataclass(frozen=True)
class LogSamples:
    """Every input group of a log as sorted samples (the replay's view of the FlightLog)."""

    state: GroupSamples
    imu: GroupSamples
    esc: GroupSamples
    setpoint: GroupSamples
    controller: pd.DataFrame  # sorted by t; may be empty
    label: str

    @classmethod
    def from_flightlog(cls, flightlog: FlightLog) -> LogSamples:
        """Collect and validate the tables replay needs; MissingSignalError names what lacks."""
        check_replayable(flightlog)
        ctrl = flightlog.controller
        if len(ctrl):
            ctrl = ctrl.sort_values("t", kind="stable").reset_index(drop=True)
        return cls(
            state=_group(_require(flightlog, "state", STATE_COLUMNS), STATE_COLUMNS),
            imu=_group(_require(flightlog, "imu", IMU_COLUMNS), IMU_COLUMNS),
            esc=esc_wide(flightlog),
            setpoint=_group(_require(flightlog, "setpoint", SETPOINT_COLUMNS), SETPOINT_COLUMNS),
            controller=ctrl,
            label=log_label(flightlog),
        )

    def first_complete_time(self) -> float:
        """Earliest time at which every input group has a sample [s]."""
        return max(float(g.t[0]) for g in (self.state, self.imu, self.esc, self.setpoint))

    def logged_rate_hz(self) -> float | None:
        """The controller rate the log records (median of ``rate_hz``), or None."""
        if len(self.controller) == 0 or "rate_hz" not in self.controller.columns:
            return None
        rate = float(np.nanmedian(self.controller["rate_hz"].to_numpy(dtype=np.float64)))
        return rate if np.isfinite(rate) and rate > 0 else None

    def has_controller_columns(self, columns: tuple[str, ...]) -> bool:
        """Whether the controller table is present with all ``columns``."""
        return len(self.controller) > 0 and all(c in self.controller.columns for c in columns)


@dataclass(frozen=True)
class TickInputs:
    """Inputs per tick (leading axis T) plus which sample of each group was used."""

    t: Array  # (T,) tick times [s]
    inputs: ControllerInputs
    sample_index: dict[InputGroup, IntArray]  # group → as-of sample index per tick (T,)


def tick_times(samples: LogSamples, rate_hz: float | None) -> tuple[Array, bool]:
    """Controller ticks: the logged ones (``rate_hz`` None or equal to the log's), else a new
    grid at ``rate_hz`` from the logged first tick; returns (t (T,), whether they are logged)."""
    logged_rate = samples.logged_rate_hz()
    start = samples.first_complete_time()
    if len(samples.controller) and (rate_hz is None or rate_hz == logged_rate):
        t = samples.controller["t"].to_numpy(dtype=np.float64)
        t = t[t >= start - TIME_TOL_S]
        if len(t) == 0:
            raise ConfigError(f"{samples.label}: no controller tick after the first input sample")
        return t, True
    rate = rate_hz if rate_hz is not None else (logged_rate or 500.0)
    if not rate > 0:
        raise ConfigError(f"controller rate must be positive, got {rate} Hz")
    if len(samples.controller):
        start = max(start, float(samples.controller["t"].iloc[0]))
    end = min(float(g.t[-1]) for g in (samples.state, samples.imu, samples.esc))
    n = int(np.floor((end - start) * rate + 1e-9)) + 1
    if n < 2:
        raise ConfigError(f"{samples.label}: log too short for a replay at {rate} Hz")
    # Ticks as integer multiples of the period (not accumulated): no drift over a long log.
    return start + np.arange(n, dtype=np.float64) / rate, False


def inputs_at(samples: LogSamples, t: Array) -> TickInputs:
    """The controller inputs at ticks ``t`` (T,), as-of each group; noise from the tick itself."""
    state, i_state = samples.state.at(t)
    imu, i_imu = samples.imu.at(t)
    esc, i_esc = samples.esc.at(t)
    sp, i_sp = samples.setpoint.at(t)
    if samples.has_controller_columns(NOISE_COLUMNS):
        ctrl_t = samples.controller["t"].to_numpy(dtype=np.float64)
        i_noise = asof_index(ctrl_t, t)
        vals = samples.controller[list(NOISE_COLUMNS)].to_numpy(dtype=np.float64)
        # Noise belongs to its own tick: a resampled grid gets none between logged ticks.
        exact = (i_noise >= 0) & same_stamp(ctrl_t[np.maximum(i_noise, 0)], t)
        noise = np.where(exact[:, None], np.nan_to_num(vals[np.maximum(i_noise, 0)]), 0.0)
    else:
        i_noise = np.full(len(t), -1, dtype=np.intp)
        noise = np.zeros((len(t), 6))
    inputs = ControllerInputs(
        p=state[:, 0:3],
        v=state[:, 3:6],
        q=state[:, 6:10],
        w=state[:, 10:13],
        acc=imu[:, 0:3],
        gyro=imu[:, 3:6],
        w_meas=esc,
        p_cmd=sp[:, 0:3],
        q_cmd=sp[:, 3:7],
        noise=noise,
    )
    index: dict[InputGroup, IntArray] = {
        "state": i_state,
        "imu": i_imu,
        "esc": i_esc,
        "setpoint": i_sp,
        "noise": i_noise,
    }
    return TickInputs(t=t, inputs=inputs, sample_index=index)


def logged_reference(samples: LogSamples, t: Array) -> Reference | None:
    """The logged reference at ticks ``t`` (as-of), or None when the log lacks it."""
    if not samples.has_controller_columns(REFERENCE_COLUMNS):
        return None
    ctrl_t = samples.controller["t"].to_numpy(dtype=np.float64)
    idx = asof_index(ctrl_t, t)
    if idx[0] < 0:
        return None
    vals = samples.controller[list(REFERENCE_COLUMNS)].to_numpy(dtype=np.float64)[idx]
    if not np.all(np.isfinite(vals)):
        return None
    return Reference(
        p_ref=vals[:, 0:3],
        v_ref=vals[:, 3:6],
        a_ref=vals[:, 6:9],
        q_ref=vals[:, 9:13],
        w_ref=vals[:, 13:16],
        dw_ref=vals[:, 16:19],
    )


def logged_commands(
    samples: LogSamples, t: Array, columns: tuple[str, ...] = W_CMD_COLUMNS
) -> Array | None:
    """Logged command columns (w_cmd [rad/s] or u) held as-of at ticks ``t`` (T, 6), or None."""
    if not samples.has_controller_columns(columns):
        return None
    ctrl_t = samples.controller["t"].to_numpy(dtype=np.float64)
    idx = asof_index(ctrl_t, t)
    vals = samples.controller[list(columns)].to_numpy(dtype=np.float64)
    out = vals[np.maximum(idx, 0)]
    out[idx < 0] = np.nan
    return out
