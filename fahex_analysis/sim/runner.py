"""Fly runs closed-loop: physics, sensors, estimator and the controller, batched over runs.

``simulate_batch(specs)`` flies several runs of one experiment and controller at once (each run
is a row of every array, with its own seed, condition and model), because numpy's per-call cost
dominates a 1 kHz loop and is shared by the rows. Every random stream is drawn per run from the
run's own seed before the loop, so a run's log does not depend on which runs share its batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from fahex_analysis import __version__
from fahex_analysis.control import ControllerInputs, ModelArrays, controller_step, default_params
from fahex_analysis.control.controller import ControllerOutput, design_filter
from fahex_analysis.control.law import matvec, rotor_input
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, TABLE_COLUMNS
from fahex_analysis.quaternion import quat_exp, quat_multiply
from fahex_analysis.sim.disturbance import (
    jet_direction,
    jet_speed_field,
    load_tension,
    turbulence,
)
from fahex_analysis.sim.estimator import Estimate, correct, predict
from fahex_analysis.sim.kernel import pack, step_compiled, unpack
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.physics import Dynamics, Forcing, RigidState, external_wrench
from fahex_analysis.sim.scenario import RunSpec, Scenario, build_scenario
from fahex_analysis.units import RAD_S_TO_RPM, rpm_to_rad_s
from fahex_analysis.vehicle import N_ROTORS, VehicleConfig, control_model, plant_model, rotor_axes

Array = NDArray[np.float64]
START_EPOCH_S = 1_765_000_000  # stamps are ROS-like wall-clock nanoseconds; fixed for determinism
TURBULENCE_RATE_HZ = 100.0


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


def _rotor_plane_basis(config: VehicleConfig) -> tuple[Array, Array]:
    """Two unit vectors per rotor perpendicular to its thrust axis, (6, 3) each."""
    n = rotor_axes(config)
    ref = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    return e1, e2


# Spread of the per-rotor vibration amplitude scale U(0.7, 1.3): E[s²] = 1 + 0.6² / 12.
_VIB_AMP_MEAN_SQUARE = 1.0 + 0.6**2 / 12.0


def imu_noise_sigma(config: VehicleConfig, sim: SimParams) -> Array:
    """σ per axis of the IMU's error [accel xyz m/s², gyro xyz rad/s]; (6,): experiment 5's unit.

    ``sim.injected_noise_basis`` says what "the IMU's nominal noise variance" is:
    ``"hover"`` (default): the variance of the IMU's error in nominal hover, white noise plus
    rotor vibration — what a lab estimates from its own hover logs; ``"datasheet"``: the white
    noise of the data-sheet densities only (then vibration dwarfs even 31 σ²).
    """
    white_a = sim.imu_accel_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    white_g = sim.imu_gyro_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    white = np.array([white_a] * 3 + [white_g] * 3)
    if sim.injected_noise_basis == "datasheet":
        return white
    if sim.injected_noise_basis != "hover":
        raise ConfigError(
            f"injected_noise_basis must be 'hover' or 'datasheet', got {sim.injected_noise_basis!r}"
        )
    # Each rotor adds A s (cos φ e1 + sin φ e2) with a uniform phase: per-axis variance
    # A² E[s²] (e1² + e2²) / 2, summed over the rotors (independent phases).
    e1, e2 = _rotor_plane_basis(config)
    per_axis = 0.5 * _VIB_AMP_MEAN_SQUARE * (e1**2 + e2**2).sum(axis=0)
    vib = np.concatenate((sim.vibration_accel**2 * per_axis, sim.vibration_gyro**2 * per_axis))
    return np.sqrt(white**2 + vib)


@dataclass
class _Streams:
    """Random streams of one batch, drawn per run: arrays (n, B, k)."""

    imu_noise: Array
    accel_bias: Array
    gyro_bias: Array
    vicon_noise: Array
    injected: Array
    turbulence: Array
    vib_amp: Array  # (B, 6) per-rotor imbalance scale
    vib_phase: Array  # (B, 6)
    p0: Array  # (B, 3)
    att0: Array  # (B, 3) rotation vector
    est_noise: Array  # (B, 6) initial estimator error


def _draw_streams(
    specs: Sequence[RunSpec], n_imu: int, n_vic: int, n_ctrl: int, n_turb: int, sim: SimParams
) -> _Streams:
    per_run: list[dict[str, Array]] = []
    dt_imu = 1.0 / sim.imu_rate_hz
    for spec in specs:
        rng = np.random.default_rng(spec.seed)
        d: dict[str, Array] = {}
        d["p0"] = rng.normal(0.0, sim.init_position_sigma, 3)
        d["att0"] = rng.normal(0.0, math.radians(sim.init_attitude_sigma_deg), 3)
        d["est_noise"] = rng.normal(0.0, 1.0, 6)
        d["imu_noise"] = rng.standard_normal((n_imu, 6))
        walk_a = rng.standard_normal((n_imu, 3)) * sim.imu_accel_bias_walk * math.sqrt(dt_imu)
        walk_g = rng.standard_normal((n_imu, 3)) * sim.imu_gyro_bias_walk * math.sqrt(dt_imu)
        d["accel_bias"] = rng.normal(0.0, sim.imu_accel_bias_sigma, 3) + np.cumsum(walk_a, 0)
        d["gyro_bias"] = rng.normal(0.0, sim.imu_gyro_bias_sigma, 3) + np.cumsum(walk_g, 0)
        d["vicon_noise"] = rng.standard_normal((n_vic, 6))
        d["injected"] = rng.standard_normal((n_ctrl, 6))
        d["vib_amp"] = rng.uniform(0.7, 1.3, N_ROTORS)  # see _VIB_AMP_MEAN_SQUARE
        d["vib_phase"] = rng.uniform(0.0, 2 * math.pi, N_ROTORS)
        d["turbulence"] = turbulence(rng, n_turb, 1.0 / TURBULENCE_RATE_HZ, sim)
        per_run.append(d)

    def stack(key: str, axis: int = 1) -> Array:
        return np.stack([d[key] for d in per_run], axis=axis)

    return _Streams(
        imu_noise=stack("imu_noise"),
        accel_bias=stack("accel_bias"),
        gyro_bias=stack("gyro_bias"),
        vicon_noise=stack("vicon_noise"),
        injected=stack("injected"),
        turbulence=stack("turbulence"),
        vib_amp=stack("vib_amp", 0),
        vib_phase=stack("vib_phase", 0),
        p0=stack("p0", 0),
        att0=stack("att0", 0),
        est_noise=stack("est_noise", 0),
    )


def _check_batch(specs: Sequence[RunSpec]) -> None:
    if not specs:
        raise ConfigError("no runs to simulate")
    first = specs[0]
    for s in specs[1:]:
        same = (
            s.run.experiment == first.run.experiment
            and s.run.controller == first.run.controller
            and s.rate_hz == first.rate_hz
            and s.duration_scale == first.duration_scale
        )
        if not same:
            raise ConfigError(
                "a batch must share experiment, controller, rate and duration scale: "
                f"{first.run.stem} vs {s.run.stem}"
            )


def simulate_batch(
    specs: Sequence[RunSpec],
    config: VehicleConfig,
    sim: SimParams,
    progress: Callable[[float], None] | None = None,
) -> list[SimResult]:
    """Fly ``specs`` (same experiment, controller, rate, duration scale) closed-loop."""
    _check_batch(specs)
    batch = len(specs)
    scenario = build_scenario(specs[0])
    kind = specs[0].run.controller
    rate_hz = specs[0].rate_hz
    params = default_params(kind, config, rate_hz=rate_hz)  # type: ignore[arg-type]
    model = ModelArrays.stack([control_model(config, s.cf_scale) for s in specs])
    filt = design_filter(params)
    plant = plant_model(config)
    dyn = Dynamics(plant)

    dt = 1.0 / sim.physics_rate_hz
    step_ns = round(1e9 * dt)
    imu_div = sim.divisor(sim.imu_rate_hz)
    vic_div = sim.divisor(sim.vicon_rate_hz)
    esc_div = sim.divisor(sim.esc_rate_hz)
    ctrl_div = sim.divisor(rate_hz)
    lat = round(sim.vicon_latency_ms * 1e-3 * sim.physics_rate_hz)
    esc_delay = round(sim.esc_delay_ms * 1e-3 * sim.physics_rate_hz)
    n_steps = round(scenario.duration_s * sim.physics_rate_hz)
    n_imu = n_steps // imu_div + 1
    n_vic = n_steps // vic_div + 1
    n_esc = n_steps // esc_div + 1
    n_ctrl = n_steps // ctrl_div + 1
    n_turb = int(scenario.duration_s * TURBULENCE_RATE_HZ) + 2
    streams = _draw_streams(specs, n_imu, n_vic, n_ctrl, n_turb, sim)

    # Per-run condition arrays.
    noise_std = np.array([math.sqrt(s.noise_level) for s in specs])[:, None]
    accel_sigma = sim.imu_accel_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    gyro_sigma = sim.imu_gyro_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    inj_scale = noise_std * imu_noise_sigma(config, sim)
    gust = np.array([s.gust for s in specs])[:, None]
    drag = np.tile(plant.drag_coefficient, (batch, 1))
    plate = np.where(gust, np.asarray(sim.plate_drag), 0.0)
    plate_arm = np.tile([0.0, 0.0, -sim.plate_offset_below_m], (batch, 1)) - plant.com_offset_m
    # The hook hangs under the rear arm, 0.13 m below the (true) CoM: 4.905 N × 0.13 m = 0.638 N·m.
    hook = np.array([-config.arm_length_m - plant.com_offset_m[0], -plant.com_offset_m[1], 0.0])
    hook[2] = -sim.load_hook_below_m
    hook_arm = np.tile(hook, (batch, 1))
    jet_dir = jet_direction(sim)
    e1, e2 = _rotor_plane_basis(config)
    hover_rotor = dyn.hover_rotor_speeds()
    omega_h = float(np.mean(hover_rotor))

    # Initial true state: hovering near the first setpoint with the seeded offsets.
    q0 = quat_multiply(np.tile(scenario.setpoint_q[0], (batch, 1)), quat_exp(streams.att0))
    state = RigidState(
        p=scenario.setpoint_p[0] + streams.p0,
        v=np.zeros((batch, 3)),
        q=q0,
        w=np.zeros((batch, 3)),
        rotor=np.tile(hover_rotor, (batch, 1)),
    )
    est = Estimate(
        p=state.p + sim.vicon_position_sigma * streams.est_noise[:, :3],
        v=np.zeros((batch, 3)),
        q=quat_multiply(state.q, quat_exp(sim.vicon_attitude_sigma * streams.est_noise[:, 3:])),
        w=np.zeros((batch, 3)),
    )
    xs = pack(state)  # the compiled integrator advances this array in place
    state = unpack(xs)
    phase = streams.vib_phase.copy()
    rotor_hist = np.zeros((esc_delay + 1, batch, N_ROTORS))
    rotor_hist[:] = state.rotor

    # Logs.
    imu_log = np.empty((n_imu, batch, 6))
    state_log = np.empty((n_imu, batch, 13))
    truth_log = np.empty((n_imu, batch, 13))
    wrench_log = np.empty((n_imu, batch, 6))
    esc_rpm_log = np.empty((n_esc, batch, N_ROTORS), dtype=np.float32)
    pose_log = np.empty((n_vic, batch, 7))
    pose_t_ns = np.empty(n_vic, dtype=np.int64)
    ctrl_outputs: list[ControllerOutput] = []
    ctrl_noise = np.empty((n_ctrl, batch, 6))
    pending_vicon: list[tuple[int, Array, Array]] = []
    n_pose = 0
    w_cmd = state.rotor.copy()
    ctrl_state = None
    acc_meas = np.zeros((batch, 3))
    gyro_meas = np.zeros((batch, 3))
    w_meas = state.rotor.copy()
    report_every = max(1, n_steps // 50)

    for n in range(n_steps + 1):
        t = n * dt
        # Disturbances held over this step.
        wind = np.zeros((batch, 3))
        if gust.any():
            speed = jet_speed_field(state.p, sim)
            turb = streams.turbulence[min(int(t * TURBULENCE_RATE_HZ), n_turb - 1)]
            wind = np.where(
                gust,
                speed[:, None] * (jet_dir + sim.turbulence_intensity * turb),
                0.0,
            )
        force_world = np.zeros((batch, 3))
        if scenario.load_on_s is not None and scenario.load_off_s is not None:
            tension = load_tension(t, scenario.load_on_s, scenario.load_off_s, sim)
            force_world[:, 0] = -tension
        forcing = Forcing(w_cmd, wind, drag, plate_arm, plate, force_world, hook_arm)

        if n % imu_div == 0:
            k = n // imu_div
            f_ext, tau_ext = external_wrench(state, forcing)
            specific = (matvec(dyn.plant.f1, rotor_input(state.rotor)) + f_ext) / dyn.mass
            amp = streams.vib_amp * (state.rotor / omega_h) ** 2
            c, s = np.cos(phase), np.sin(phase)
            vib_a = sim.vibration_accel * (matvec(e1.T, amp * c) + matvec(e2.T, amp * s))
            vib_g = sim.vibration_gyro * (matvec(e1.T, amp * s) - matvec(e2.T, amp * c))
            acc_meas = (
                specific + streams.accel_bias[k] + accel_sigma * streams.imu_noise[k, :, :3] + vib_a
            )
            gyro_meas = (
                state.w + streams.gyro_bias[k] + gyro_sigma * streams.imu_noise[k, :, 3:] + vib_g
            )
            imu_log[k, :, :3] = acc_meas
            imu_log[k, :, 3:] = gyro_meas
            est = (
                predict(est, acc_meas, gyro_meas, dt * imu_div) if n else est._replace(w=gyro_meas)
            )
            while pending_vicon and pending_vicon[0][0] <= n:
                _, p_m, q_m = pending_vicon.pop(0)
                est = correct(est, p_m, q_m, dt * vic_div, sim)
            state_log[k] = np.concatenate(est, axis=-1)
            truth_log[k] = np.concatenate(state[:4], axis=-1)
            wrench_log[k, :, :3] = f_ext
            wrench_log[k, :, 3:] = tau_ext
        if n % esc_div == 0:
            delayed = (
                rotor_hist[(n - esc_delay) % (esc_delay + 1)] if n >= esc_delay else rotor_hist[0]
            )
            rpm = np.round(delayed * RAD_S_TO_RPM / sim.esc_rpm_quantum) * sim.esc_rpm_quantum
            rpm32 = rpm.astype(np.float32)
            esc_rpm_log[n // esc_div] = rpm32
            w_meas = rpm_to_rad_s(rpm32)
        if n % vic_div == 0:
            j = n // vic_div
            p_m = state.p + sim.vicon_position_sigma * streams.vicon_noise[j, :, :3]
            q_m = quat_multiply(
                state.q, quat_exp(sim.vicon_attitude_sigma * streams.vicon_noise[j, :, 3:])
            )
            q_m = np.where(q_m[:, :1] < 0, -q_m, q_m)
            pending_vicon.append((n + lat, p_m, q_m))
            if n + lat <= n_steps:
                pose_log[n_pose, :, :3] = p_m
                pose_log[n_pose, :, 3:] = q_m
                pose_t_ns[n_pose] = (n + lat) * step_ns
                n_pose += 1
        if n % ctrl_div == 0:
            kc = n // ctrl_div
            i_sp = int(np.searchsorted(scenario.setpoint_t, t, side="right")) - 1
            noise = inj_scale * streams.injected[kc]
            ctrl_noise[kc] = noise
            inputs = ControllerInputs(
                est.p, est.v, est.q, est.w, acc_meas, gyro_meas, w_meas,
                np.broadcast_to(scenario.setpoint_p[i_sp], (batch, 3)),
                np.broadcast_to(scenario.setpoint_q[i_sp], (batch, 4)),
                noise,
            )  # fmt: skip
            out, ctrl_state = controller_step(inputs, ctrl_state, params, model, filt)
            ctrl_outputs.append(out)
            w_cmd = out.w_cmd
        if n == n_steps:
            break
        step_compiled(dyn, xs, forcing, dt)
        state = unpack(xs)
        phase = phase + state.rotor * dt
        rotor_hist[(n + 1) % (esc_delay + 1)] = state.rotor
        if progress is not None and n % report_every == 0:
            progress(n / n_steps)
    if progress is not None:
        progress(1.0)

    stacked = _stack_outputs(ctrl_outputs)
    return [
        _collect(
            i, specs[i], scenario, config, sim, step_ns, imu_div, esc_div, ctrl_div,
            imu_log, state_log, truth_log, wrench_log, esc_rpm_log, pose_log[:n_pose],
            pose_t_ns[:n_pose], stacked, ctrl_noise, rate_hz,
        )
        for i in range(batch)
    ]  # fmt: skip


def _times(n: int, div: int, step_ns: int) -> Array:
    return (np.arange(n, dtype=np.int64) * div * step_ns) / 1e9


def _collect(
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
    tables["imu"] = _frame(TABLE_COLUMNS["imu"], t_imu, imu_log[:, i])
    tables["pose"] = _frame(TABLE_COLUMNS["pose"], pose_t_ns / 1e9, pose_log[:, i])
    tables["state"] = _frame(TABLE_COLUMNS["state"], t_imu, state_log[:, i])
    tables["sim_state"] = _frame(TABLE_COLUMNS["sim_state"], t_imu, truth_log[:, i])
    tables["sim_wrench"] = _frame(TABLE_COLUMNS["sim_wrench"], t_imu, wrench_log[:, i])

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
    tables["esc"] = pd.DataFrame(
        {
            "t": np.repeat(t_esc, N_ROTORS),
            "rotor": np.tile(np.arange(1, N_ROTORS + 1, dtype=np.int64), len(t_esc)),
            "speed": speed.reshape(-1),
            "voltage": voltage.astype(np.float64).reshape(-1),
            "current": current.reshape(-1),
            "temperature": temperature.astype(np.float64).reshape(-1),
        }
    )

    tables["setpoint"] = _frame(
        TABLE_COLUMNS["setpoint"],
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
    tables["events"] = pd.DataFrame(
        {
            "t": np.array([e[0] for e in events], dtype=float),
            "name": [e[1] for e in events],
            "detail": [e[2] for e in events],
        }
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


def _frame(columns: list[str], t: Array, values: Array) -> pd.DataFrame:
    data = {"t": np.asarray(t, dtype=float)}
    for j, col in enumerate(columns[1:]):
        data[col] = np.ascontiguousarray(values[:, j], dtype=float)
    return pd.DataFrame(data)


def _stack_outputs(outputs: list[ControllerOutput]) -> dict[str, Array]:
    """Per-tick controller outputs of the whole batch as arrays (n_ctrl, B, k)."""
    stacked = {f: np.stack([getattr(o.reference, f) for o in outputs]) for f in o_ref_fields()}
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
    blocks = [outputs[f][:, i] for f in (*o_ref_fields(), "nu", "u", "w_cmd")]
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
    return pd.DataFrame(data)[CONTROLLER_COLUMNS]


def o_ref_fields() -> tuple[str, ...]:
    """Reference fields in the order of the controller table's columns."""
    return ("p_ref", "v_ref", "a_ref", "q_ref", "w_ref", "dw_ref")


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
