"""Fly runs closed-loop: physics, sensors, estimator and the controller, batched over runs.

``simulate_batch(specs)`` flies several runs of one experiment and controller at once (each run
is a row of every array, with its own seed, condition and model). Every random stream is drawn
per run from the run's own seed before the loop, so a run's log does not depend on which runs
share its batch. The 1 kHz loop itself is one compiled call (``sim/kernel.py`` ``fly``): Python
prepares the streams, the schedule and the load's force per step, then builds the tables.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control import ModelArrays, default_params
from fahex_analysis.control.controller import (
    control_vector,
    design_filter,
    model_rows,
)
from fahex_analysis.errors import ConfigError
from fahex_analysis.quaternion import quat_exp, quat_multiply
from fahex_analysis.sim.disturbance import (
    jet_direction,
    load_tension,
)
from fahex_analysis.sim.estimator import Estimate, gains
from fahex_analysis.sim.estimator import pack as pack_estimate
from fahex_analysis.sim.kernel import LoopArrays, LoopConst, LoopLogs, LoopState, fly, pack
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.physics import Dynamics, RigidState
from fahex_analysis.sim.records import SimResult, collect_run
from fahex_analysis.sim.scenario import RunSpec, Scenario, build_scenario
from fahex_analysis.sim.streams import (
    TURBULENCE_RATE_HZ,
    draw_streams,
    imu_noise_sigma,
    rotor_plane_basis,
)
from fahex_analysis.vehicle import (
    N_ROTORS,
    ControlModel,
    VehicleConfig,
    control_model,
    plant_model,
)

Array = NDArray[np.float64]


# Columns of each per-tick output (records' names) in the kernels' packed output rows.
_OUTPUT_SLICES = {
    "p_ref": (0, 3), "v_ref": (3, 6), "a_ref": (6, 9), "q_ref": (9, 13), "w_ref": (13, 16),
    "dw_ref": (16, 19), "nu": (19, 25), "u": (25, 31), "w_cmd": (31, 37), "saturated": (37, 38),
    "y_dot0": (38, 44), "u0": (44, 50),
}  # fmt: skip


def _stacked_outputs(ctrl_log: Array) -> dict[str, Array]:
    """Per-tick controller outputs (n_ctrl, B, 50) as records' arrays (n_ctrl, B, k)."""
    out = {name: ctrl_log[..., a:b] for name, (a, b) in _OUTPUT_SLICES.items()}
    out["saturated"] = out["saturated"][..., 0]
    return out


def _rows(a: Array) -> Array:
    """C-contiguous float64, the layout the compiled loop is specialised for."""
    return np.ascontiguousarray(a, dtype=np.float64)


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
    *,
    scenario: Scenario | None = None,
    controller_model: ControlModel | None = None,
) -> list[SimResult]:
    """Fly ``specs`` (same experiment, controller, rate, duration scale) closed-loop.

    ``scenario``: fly this schedule instead of the experiment's own (``sim/refly.py``: a log's).
    ``controller_model``: the model the controllers use instead of the config's nominal one
    (e.g. an identified vehicle's, ``fahex-sim --model``); a run's cf_scale condition scales it.
    """
    _check_batch(specs)
    batch = len(specs)
    scenario = build_scenario(specs[0]) if scenario is None else scenario
    kind = specs[0].run.controller
    rate_hz = specs[0].rate_hz
    params = default_params(kind, config, rate_hz=rate_hz)  # type: ignore[arg-type]
    if controller_model is None:
        models = [control_model(config, s.cf_scale) for s in specs]
    else:  # F_B ∝ c_f: the condition's c_f scale scales both blocks
        models = [
            dataclasses.replace(
                controller_model,
                f1=controller_model.f1 * s.cf_scale,
                f2=controller_model.f2 * s.cf_scale,
                cf_scale=controller_model.cf_scale * s.cf_scale,
            )
            for s in specs
        ]
    model = ModelArrays.stack(models)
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
    streams = draw_streams(specs, n_imu, n_vic, n_ctrl, n_turb, sim)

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
    e1, e2 = rotor_plane_basis(config)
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
    xs = pack(state)  # the compiled loop advances this array in place
    rotor_hist = np.zeros((esc_delay + 1, batch, N_ROTORS))
    rotor_hist[:] = state.rotor
    from fahex_analysis.control import kernels

    # The loop is one compiled function (sim/kernel.py ``fly``); Python prepares its inputs.
    t_ctrl = (np.arange(n_ctrl) * ctrl_div) * dt
    force_x = np.zeros(n_steps + 1)
    on, off = scenario.load_on_s, scenario.load_off_s
    has_load = on is not None and off is not None
    if on is not None and off is not None:
        force_x = np.array([-load_tension(n * dt, on, off, sim) for n in range(n_steps + 1)])
    fan = np.asarray(sim.fan_position, dtype=np.float64)
    jet_axis = np.asarray(sim.fan_direction) / np.linalg.norm(sim.fan_direction)
    mass_m, inertia_m, fbinv_m = model_rows(model)
    k_est = gains(sim, dt * vic_div)
    const = LoopConst(
        n_steps=n_steps, dt=dt, imu_div=imu_div, vic_div=vic_div, esc_div=esc_div,
        ctrl_div=ctrl_div, vicon_lat=lat, esc_delay=esc_delay, dt_imu=dt * imu_div,
        mass=dyn.mass, tau=dyn.tau, w_min=plant.speed_min_rad_s, w_max=plant.speed_max_rad_s,
        omega_h=omega_h, vib_accel=sim.vibration_accel, vib_gyro=sim.vibration_gyro,
        accel_sigma=accel_sigma, gyro_sigma=gyro_sigma,
        vicon_p_sigma=sim.vicon_position_sigma, vicon_q_sigma=sim.vicon_attitude_sigma,
        rpm_quantum=sim.esc_rpm_quantum, k_p=k_est[0], k_v=k_est[1], k_q=k_est[2],
        any_gust=bool(gust.any()), has_load=has_load, turb_rate_hz=TURBULENCE_RATE_HZ,
        turb_intensity=sim.turbulence_intensity, jet_speed=sim.jet_speed,
        jet_decay_length=sim.jet_decay_length, jet_width=sim.jet_width,
    )  # fmt: skip
    ctrl_noise = inj_scale * streams.injected
    arrays = LoopArrays(
        inertia=_rows(dyn.inertia), f1t=_rows(dyn.f1_t), f2t=_rows(dyn.f2_t), f1=_rows(plant.f1),
        e1t=_rows(e1.T), e2t=_rows(e2.T), drag=_rows(drag), plate=_rows(plate),
        plate_arm=_rows(plate_arm), hook_arm=_rows(hook_arm),
        gust=np.ascontiguousarray(gust[:, 0]), vib_amp=_rows(streams.vib_amp), fan=_rows(fan),
        jet_axis=_rows(jet_axis), jet_dir=_rows(jet_dir), turbulence=_rows(streams.turbulence),
        accel_bias=_rows(streams.accel_bias), gyro_bias=_rows(streams.gyro_bias),
        imu_noise=_rows(streams.imu_noise), vicon_noise=_rows(streams.vicon_noise),
        ctrl_noise=_rows(ctrl_noise),
        setpoint_index=np.searchsorted(scenario.setpoint_t, t_ctrl, side="right") - 1,
        setpoint_p=_rows(scenario.setpoint_p), setpoint_q=_rows(scenario.setpoint_q),
        force_x=force_x, prm=control_vector(params, filt), model_mass=mass_m,
        model_inertia=inertia_m, model_fbinv=fbinv_m,
    )  # fmt: skip
    loop = LoopState(
        xs=xs, est=pack_estimate(est), phase=_rows(streams.vib_phase.copy()),
        rotor_hist=rotor_hist, w_cmd=state.rotor.copy(), w_applied=np.empty((batch, N_ROTORS)),
        wind=np.zeros((batch, 3)), force_world=np.zeros((batch, 3)),
        imu_now=np.zeros((batch, 6)), w_meas=state.rotor.copy(),
        ctrl_in=np.empty((batch, kernels.N_IN)), ctrl_state=np.empty((batch, kernels.N_ST)),
        counters=np.zeros(3, dtype=np.int64),
    )  # fmt: skip
    ctrl_log = np.empty((n_ctrl, batch, kernels.N_OUT))
    logs = LoopLogs(
        imu=np.empty((n_imu, batch, 6)), state=np.empty((n_imu, batch, 13)),
        truth=np.empty((n_imu, batch, 13)), wrench=np.empty((n_imu, batch, 6)),
        esc_rpm=np.empty((n_esc, batch, N_ROTORS), dtype=np.float32),
        vicon_p=np.empty((n_vic, batch, 3)), vicon_q=np.empty((n_vic, batch, 4)), ctrl=ctrl_log,
    )  # fmt: skip
    if progress is None:
        fly(0, n_steps + 1, const, arrays, loop, logs)
    else:
        chunk = max(1, n_steps // 50)
        for n in range(0, n_steps + 1, chunk):
            fly(n, n + chunk, const, arrays, loop, logs)
            progress(min(1.0, (n + chunk) / n_steps))
    # Vicon samples that arrive within the run are the pose log, stamped at their arrival.
    n_pose = min(n_vic, max(0, (n_steps - lat) // vic_div + 1))  # j·vic_div + lat ≤ n_steps
    pose_log = np.concatenate((logs.vicon_p[:n_pose], logs.vicon_q[:n_pose]), axis=-1)
    pose_t_ns = (np.arange(n_pose, dtype=np.int64) * vic_div + lat) * step_ns
    imu_log, state_log, truth_log = logs.imu, logs.state, logs.truth
    wrench_log, esc_rpm_log = logs.wrench, logs.esc_rpm

    stacked = _stacked_outputs(ctrl_log)
    return [
        collect_run(
            i, specs[i], scenario, config, sim, step_ns, imu_div, esc_div, ctrl_div,
            imu_log, state_log, truth_log, wrench_log, esc_rpm_log, pose_log,
            pose_t_ns, stacked, ctrl_noise, rate_hz,
        )
        for i in range(batch)
    ]  # fmt: skip
