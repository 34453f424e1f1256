"""Fly runs closed-loop: physics, sensors, estimator and the controller, batched over runs.

``simulate_batch(specs)`` flies several runs of one experiment and controller at once (each run
is a row of every array, with its own seed, condition and model), because numpy's per-call cost
dominates a 1 kHz loop and is shared by the rows. Every random stream is drawn per run from the
run's own seed before the loop, so a run's log does not depend on which runs share its batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control import ControllerInputs, ModelArrays, controller_step, default_params
from fahex_analysis.control.controller import ControllerOutput, design_filter
from fahex_analysis.control.law import matvec
from fahex_analysis.errors import ConfigError
from fahex_analysis.quaternion import quat_exp, quat_multiply
from fahex_analysis.sim.disturbance import (
    jet_direction,
    jet_speed_field,
    load_tension,
)
from fahex_analysis.sim.estimator import Estimate, correct, predict
from fahex_analysis.sim.kernel import pack, step_compiled, unpack
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.physics import Dynamics, Forcing, RigidState, external_wrench
from fahex_analysis.sim.records import (
    SimResult,
    collect_run,
    stack_outputs,
)
from fahex_analysis.sim.scenario import RunSpec, build_scenario
from fahex_analysis.sim.streams import (
    TURBULENCE_RATE_HZ,
    draw_streams,
    imu_noise_sigma,
    rotor_plane_basis,
)
from fahex_analysis.units import rad_s_to_rpm, rpm_to_rad_s
from fahex_analysis.vehicle import N_ROTORS, VehicleConfig, control_model, plant_model

Array = NDArray[np.float64]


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
            specific = dyn.specific_force(state.rotor, f_ext)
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
            rpm = np.round(rad_s_to_rpm(delayed) / sim.esc_rpm_quantum) * sim.esc_rpm_quantum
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

    stacked = stack_outputs(ctrl_outputs)
    return [
        collect_run(
            i, specs[i], scenario, config, sim, step_ns, imu_div, esc_div, ctrl_div,
            imu_log, state_log, truth_log, wrench_log, esc_rpm_log, pose_log[:n_pose],
            pose_t_ns[:n_pose], stacked, ctrl_noise, rate_hz,
        )
        for i in range(batch)
    ]  # fmt: skip
