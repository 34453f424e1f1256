"""What a flown run leaves: its one-line summary and its tables in the FlightLog layout."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from fahex_analysis import __version__
from fahex_analysis.control.controller import ControllerOutput
from fahex_analysis.control.reference import Reference
from fahex_analysis.esc_layout import esc_long
from fahex_analysis.flightlog import CONTROLLER_COLUMNS
from fahex_analysis.schema import TABLES, table_frame
from fahex_analysis.sim.disturbance import jet_speed_field
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.scenario import RunSpec, Scenario
from fahex_analysis.units import rpm_to_rad_s
from fahex_analysis.vehicle import N_ROTORS, VehicleConfig

Array = NDArray[np.float64]

START_EPOCH_S = 1_765_000_000  # stamps are ROS-like wall-clock nanoseconds; fixed for determinism


@dataclass(frozen=True)
class RunSummary:
    """One line per run: what a user checks first."""

    stem: str
    duration_s: float
    saturated_fraction: float  # share of controller ticks with a rotor at a limit
    max_rotor_hz: float
    min_rotor_hz: float
    final_position_error_m: float  # true position vs setpoint at the end
    max_tilt_deg: float
    diverged: bool

    def line(self) -> str:
        flag = "DIVERGED" if self.diverged else "ok"
        return (
            f"{self.stem}: {self.duration_s:.1f} s, "
            f"saturated {100 * self.saturated_fraction:.1f} % "
            f"of ticks, rotors {self.min_rotor_hz:.0f}–{self.max_rotor_hz:.0f} Hz, "
            f"final position error {1000 * self.final_position_error_m:.1f} mm, "
            f"max tilt {self.max_tilt_deg:.1f}°, {flag}"
        )


@dataclass
class SimResult:
    """A flown run: tables (FlightLog layout, t in s from the start), metadata, summary."""

    spec: RunSpec
    tables: dict[str, pd.DataFrame]
    metadata: dict[str, str]
    start_ns: int
    summary: RunSummary


def start_ns_of(spec: RunSpec) -> int:
    """Deterministic wall-clock start of a run [ns]."""
    return (START_EPOCH_S + 1000 * spec.run.run) * 1_000_000_000


def _times(n: int, div: int, step_ns: int) -> Array:
    return (np.arange(n, dtype=np.int64) * div * step_ns) / 1e9


def collect_run(
    i: int,
    spec: RunSpec,
    scenario: Scenario,
    config: VehicleConfig,
    sim: SimParams,
    step_ns: int,
    imu_div: int,
    esc_div: int,
    ctrl_div: int,
    imu_log: Array,
    state_log: Array,
    truth_log: Array,
    wrench_log: Array,
    esc_rpm_log: NDArray[np.float32],
    pose_log: Array,
    pose_t_ns: NDArray[np.int64],
    ctrl_outputs: dict[str, Array],
    ctrl_noise: Array,
    rate_hz: float,
) -> SimResult:
    """Tables of run ``i`` of the batch, in the FlightLog layout."""
    t_imu = _times(len(imu_log), imu_div, step_ns)
    tables: dict[str, pd.DataFrame] = {}
    tables["imu"] = _frame("imu", t_imu, imu_log[:, i])
    tables["pose"] = _frame("pose", pose_t_ns / 1e9, pose_log[:, i])
    tables["state"] = _frame("state", t_imu, state_log[:, i])
    tables["sim_state"] = _frame("sim_state", t_imu, truth_log[:, i])
    tables["sim_wrench"] = _frame("sim_wrench", t_imu, wrench_log[:, i])

    # ESC long form; voltage/current/temperature are plausible telemetry, float32 like the message.
    t_esc = _times(len(esc_rpm_log), esc_div, step_ns)
    rpm = esc_rpm_log[:, i]
    speed = rpm_to_rad_s(rpm)
    current = (8.0 * (speed / 420.0) ** 3).astype(np.float32).astype(np.float64)
    voltage = np.float32(sim.esc_voltage) - (0.01 * current.sum(axis=1, keepdims=True)).astype(
        np.float32
    ) * np.ones((1, N_ROTORS), dtype=np.float32)
    warmup = np.arange(len(t_esc))[:, None] / max(len(t_esc), 1)
    temperature = (35.0 + 0.2 * warmup * current).astype(np.float32)
    esc = esc_long(
        t_esc,
        {
            "speed": speed,
            "voltage": voltage.astype(np.float64),
            "current": current,
            "temperature": temperature.astype(np.float64),
        },
    )
    tables["esc"] = table_frame("esc", esc)

    tables["setpoint"] = _frame(
        "setpoint",
        scenario.setpoint_t,
        np.concatenate((scenario.setpoint_p, scenario.setpoint_q), axis=1),
    )
    t_ctrl = _times(len(ctrl_outputs["nu"]), ctrl_div, step_ns)
    tables["controller"] = _controller_frame(
        spec, t_ctrl, ctrl_outputs, ctrl_noise[:, i], i, rate_hz
    )

    events = list(scenario.events)
    if spec.gust:
        events += _gust_events(t_imu, truth_log[:, i, :3], sim)
        events.sort(key=lambda e: e[0])
    tables["events"] = table_frame(
        "events",
        {
            "t": np.array([e[0] for e in events], dtype=float),
            "name": [e[1] for e in events],
            "detail": [e[2] for e in events],
        },
    )

    ctrl = tables["controller"]
    w_cmd = ctrl[[f"w_cmd_{r}" for r in range(1, 7)]].to_numpy()
    truth = truth_log[:, i]
    final_err = float(np.linalg.norm(truth[-1, :3] - scenario.setpoint_p[-1]))
    qz = truth[:, 6:10]
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (qz[:, 1] ** 2 + qz[:, 2] ** 2), -1, 1)))
    finite = bool(np.all(np.isfinite(truth)))
    summary = RunSummary(
        stem=spec.run.stem,
        duration_s=scenario.duration_s,
        saturated_fraction=float(ctrl["saturated"].mean()),
        max_rotor_hz=float(np.nanmax(w_cmd) / (2 * math.pi)),
        min_rotor_hz=float(np.nanmin(w_cmd) / (2 * math.pi)),
        final_position_error_m=final_err,
        max_tilt_deg=float(np.nanmax(tilt)),
        diverged=(not finite) or final_err > 1.0 or float(np.nanmax(tilt)) > 60.0,
    )
    metadata = {
        "experiment": spec.run.experiment,
        "controller": spec.run.controller,
        "condition": spec.run.condition,
        "run": str(spec.run.run),
        "cf_scale": repr(spec.cf_scale),
        "rate_hz": repr(spec.rate_hz),
        "noise_level": repr(spec.noise_level),
        "gust": str(spec.gust).lower(),
        "seed": str(spec.seed),
        "duration_scale": repr(spec.duration_scale),
        "source": "fahex-sim",
        "simulator_version": __version__,
    }
    return SimResult(spec, tables, metadata, start_ns_of(spec), summary)


def _frame(name: str, t: Array, values: Array) -> pd.DataFrame:
    """Table ``name`` from its stamps and the (N, k) values of its other columns, in order."""
    data: dict[str, object] = {"t": np.asarray(t, dtype=float)}
    for j, col in enumerate(TABLES[name].names[1:]):
        data[col] = np.ascontiguousarray(values[:, j], dtype=float)
    return table_frame(name, data)


def stack_outputs(outputs: list[ControllerOutput]) -> dict[str, Array]:
    """Per-tick controller outputs of the whole batch as arrays (n_ctrl, B, k)."""
    # Reference's fields come in the order of the controller table's reference columns.
    stacked = {f: np.stack([getattr(o.reference, f) for o in outputs]) for f in Reference._fields}
    stacked["nu"] = np.stack([o.nu for o in outputs])
    stacked["u"] = np.stack([o.u for o in outputs])
    stacked["w_cmd"] = np.stack([o.w_cmd for o in outputs])
    stacked["saturated"] = np.stack([o.saturated for o in outputs]).astype(np.float64)
    stacked["y_dot0"] = np.stack([o.y_dot0 for o in outputs])
    stacked["u0"] = np.stack([o.u0 for o in outputs])
    return stacked


def _controller_frame(
    spec: RunSpec, t: Array, outputs: dict[str, Array], noise: Array, i: int, rate_hz: float
) -> pd.DataFrame:
    blocks = [outputs[f][:, i] for f in (*Reference._fields, "nu", "u", "w_cmd")]
    values = np.concatenate(blocks, axis=1)
    data: dict[str, object] = {"t": t, "controller": spec.run.controller, "rate_hz": float(rate_hz)}
    names = CONTROLLER_COLUMNS[3 : 3 + values.shape[1]]
    for j, name in enumerate(names):
        data[name] = np.ascontiguousarray(values[:, j])
    data["saturated"] = outputs["saturated"][:, i] > 0.5
    for prefix, block in (
        ("noise", noise),
        ("y_dot0", outputs["y_dot0"][:, i]),
        ("u0", outputs["u0"][:, i]),
    ):
        for j in range(6):
            data[f"{prefix}_{j + 1}"] = np.ascontiguousarray(block[:, j])
    return table_frame("controller", data)


def _gust_events(t: Array, p_true: Array, sim: SimParams) -> list[tuple[float, str, str]]:
    """gust_on / gust_off when the mean jet speed at the vehicle crosses a share of its peak."""
    speed = jet_speed_field(p_true, sim)
    inside = speed > sim.gust_event_fraction * sim.jet_speed
    events: list[tuple[float, str, str]] = []
    edges = np.flatnonzero(np.diff(inside.astype(np.int8)))
    for e in edges:
        name = "gust_on" if inside[e + 1] else "gust_off"
        events.append((float(t[e + 1]), name, "fan jet"))
    return events
