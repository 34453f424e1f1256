"""GEO and INDI: identity INDI = GEO on an exact model, restoring signs, model mismatch."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray
from oracle_vehicle import ORACLE_VEHICLE

from fahex_analysis.control import (
    ControllerInputs,
    ControllerKind,
    ControllerParams,
    ModelArrays,
    controller_step,
    default_params,
)
from fahex_analysis.control.law import (
    allocate,
    attitude_error,
    geo_input,
    indi_input,
    rotor_input,
)
from fahex_analysis.control.reference import reference_series
from fahex_analysis.errors import ConfigError
from fahex_analysis.quaternion import (
    quat_exp,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
)
from fahex_analysis.vehicle import G, VehicleConfig, control_model, hover_input, load_vehicle_config

Array = NDArray[np.float64]
E3 = np.array([0.0, 0.0, 1.0])
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def config() -> VehicleConfig:
    # The controller equations are checked on a vehicle with the spec's assumed gains, reference
    # and filter (the numbers below are theirs); the shipped one carries calibrated ones.
    return load_vehicle_config(ORACLE_VEHICLE)


def model_dynamics(q: Array, w: Array, u: Array, arrays: ModelArrays) -> tuple[Array, Array]:
    """What the controller model predicts: p̈ = −g e3 + R F1 u / m, ω̇ = J⁻¹ (F2 u − ω × J ω)."""
    wrench = np.einsum("...ij,...j->...i", arrays.f_b, u)
    p_ddot = -G * E3 + quat_rotate(q, wrench[..., :3]) / arrays.mass
    jw = np.einsum("ij,...j->...i", arrays.inertia, w)
    w_dot = np.linalg.solve(arrays.inertia, (wrench[..., 3:] - np.cross(w, jw))[..., None])[..., 0]
    return p_ddot, w_dot


def hover_inputs(
    config: VehicleConfig,
    *,
    p: Array | None = None,
    q: Array | None = None,
    w: Array | None = None,
) -> ControllerInputs:
    """One tick at the hover setpoint (origin, level) with the state perturbed as given; the
    measurements are those of a vehicle at rest in that state spinning at the hover speed."""
    q = IDENTITY if q is None else q
    w = np.zeros(3) if w is None else w
    speed = np.sqrt(hover_input(control_model(config)))
    return ControllerInputs(
        p=np.zeros(3) if p is None else p,
        v=np.zeros(3),
        q=q,
        w=w,
        acc=quat_rotate_inverse(q, G * E3),
        gyro=w,
        w_meas=speed,
        p_cmd=np.zeros(3),
        q_cmd=IDENTITY,
        noise=np.zeros(6),
    )


def body_wrench(params: ControllerParams, inputs: ControllerInputs) -> Array:
    """The corrective body wrench the command adds, with the model's F_B: F_B u minus the wrench
    that just holds the vehicle — GEO: [Rᵀ m g e3; ω × Jω]; INDI: what u0 produces now."""
    out, _ = controller_step(inputs, None, params, ModelArrays.from_model(params.model))
    if params.kind == "indi":
        return params.model.f_b @ (out.u - out.u0)
    jw = params.model.inertia_kg_m2 @ inputs.w
    hover = np.concatenate(
        (quat_rotate_inverse(inputs.q, params.model.mass_kg * G * E3), np.cross(inputs.w, jw))
    )
    return params.model.f_b @ out.u - hover


# -- identity: with exact measurements INDI's u is GEO's u ---------------------------------------


def test_indi_equals_geo_when_measurements_match_the_model(config: VehicleConfig) -> None:
    rng = np.random.default_rng(11)
    arrays = ModelArrays.from_model(control_model(config))
    n = 500
    q = quat_normalize(rng.normal(size=(n, 4)))
    w = rng.normal(scale=2.0, size=(n, 3))
    nu = rng.normal(scale=5.0, size=(n, 6))
    u0 = hover_input(control_model(config)) * rng.uniform(0.2, 2.0, size=(n, 6))
    p_ddot0, w_dot0 = model_dynamics(q, w, u0, arrays)
    u_geo = geo_input(q, w, nu, arrays)
    u_indi = indi_input(q, nu, u0, p_ddot0, w_dot0, arrays)
    scale = np.max(np.abs(u_geo))
    assert scale > 1e5  # rad²/s²: the test is not trivially near zero
    np.testing.assert_allclose(u_indi, u_geo, rtol=0, atol=1e-10 * scale)


def test_indi_equals_geo_through_controller_step_after_filters_settle(
    config: VehicleConfig,
) -> None:
    """Constant inputs consistent with the model (ω̇ = 0: u0 balances ω × Jω) after a
    disturbed start: once the filters settle, INDI's command is GEO's to round-off."""
    model = control_model(config)
    arrays = ModelArrays.from_model(model)
    q = quat_normalize(np.array([0.97, 0.12, -0.15, 0.1]))
    w = np.array([0.4, -0.3, 0.8])
    force_body = np.array([1.5, -2.0, 30.0])
    u0 = np.linalg.solve(
        model.f_b, np.concatenate((force_body, np.cross(w, model.inertia_kg_m2 @ w)))
    )
    assert np.all(u0 > 0)
    p_ddot0, w_dot0 = model_dynamics(q, w, u0, arrays)
    np.testing.assert_allclose(w_dot0, 0.0, atol=1e-12)
    steady = ControllerInputs(
        p=np.array([0.1, -0.2, 1.0]),
        v=np.array([0.05, 0.0, -0.1]),
        q=q,
        w=w,
        acc=quat_rotate_inverse(q, p_ddot0 + G * E3),
        gyro=w,
        w_meas=np.sqrt(u0),
        p_cmd=np.array([0.0, 0.0, 1.0]),
        q_cmd=IDENTITY,
        noise=np.zeros(6),
    )
    disturbed = steady._replace(
        acc=steady.acc + 2.0, gyro=steady.gyro - 0.5, w_meas=steady.w_meas * 0.8
    )
    indi = default_params("indi", config)
    geo = default_params("geo", config)
    state_indi = state_geo = None
    for k in range(200):  # 0.4 s at 500 Hz: e^{−ω_c t} (1 + ω_c t) ≈ 2e-16
        inputs = disturbed if k < 5 else steady
        out_indi, state_indi = controller_step(inputs, state_indi, indi, arrays)
        out_geo, state_geo = controller_step(inputs, state_geo, geo, arrays)
    np.testing.assert_allclose(out_indi.nu, out_geo.nu, rtol=0, atol=0)
    np.testing.assert_allclose(out_indi.u0, u0, rtol=1e-12)
    np.testing.assert_allclose(out_indi.y_dot0, np.concatenate((p_ddot0, w_dot0)), atol=1e-9)
    np.testing.assert_allclose(out_indi.u, out_geo.u, rtol=0, atol=1e-8 * np.max(np.abs(u0)))
    np.testing.assert_allclose(out_indi.w_cmd, out_geo.w_cmd, rtol=0, atol=1e-9)
    assert np.max(np.abs(out_geo.u - u0)) > 1e4  # ν ≠ 0 here: the comparison is not trivial


# -- signs: errors produce restoring wrenches ------------------------------------------------


@pytest.mark.parametrize("kind", ["geo", "indi"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_attitude_error_gives_restoring_torque(
    config: VehicleConfig, kind: ControllerKind, axis: int
) -> None:
    """Rolled / pitched / yawed by +0.05 rad about body axis i: the torque about i is negative,
    τ_i = −J_ii K_q 2 sin(0.025), the other torques vanish."""
    params = default_params(kind, config)
    rotvec = np.zeros(3)
    rotvec[axis] = 0.05
    wrench = body_wrench(params, hover_inputs(config, q=quat_exp(rotvec)))
    j = config.inertia_kg_m2[axis]
    expected = -j * params.gains.k_q * 2.0 * math.sin(0.025)
    assert wrench[3 + axis] < 0
    assert wrench[3 + axis] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(np.delete(wrench[3:], axis), 0.0, atol=1e-12)
    np.testing.assert_allclose(wrench[:3], 0.0, atol=1e-9)  # no position error: weight only


@pytest.mark.parametrize("kind", ["geo", "indi"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_position_error_gives_restoring_force(
    config: VehicleConfig, kind: ControllerKind, axis: int
) -> None:
    """Displaced by +0.1 m along world axis i (level): force −m K_p 0.1 along i, no torque."""
    params = default_params(kind, config)
    p = np.zeros(3)
    p[axis] = 0.1
    wrench = body_wrench(params, hover_inputs(config, p=p))
    expected = -config.mass_kg * params.gains.k_p * 0.1  # −4.72 N
    assert wrench[axis] < 0
    assert wrench[axis] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(np.delete(wrench[:3], axis), 0.0, atol=1e-9)
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-10)


@pytest.mark.parametrize("kind", ["geo", "indi"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rate_error_gives_damping_torque(
    config: VehicleConfig, kind: ControllerKind, axis: int
) -> None:
    """Spinning at +0.2 rad/s about body axis i: torque −J_ii K_ω 0.2 opposing the rate."""
    params = default_params(kind, config)
    w = np.zeros(3)
    w[axis] = 0.2
    wrench = body_wrench(params, hover_inputs(config, w=w))
    expected = -config.inertia_kg_m2[axis] * params.gains.k_w * 0.2
    assert wrench[3 + axis] * w[axis] < 0
    assert wrench[3 + axis] == pytest.approx(expected, rel=1e-9)
    np.testing.assert_allclose(np.delete(wrench[3:], axis), 0.0, atol=1e-12)


def test_attitude_error_is_body_frame_desired_minus_current() -> None:
    """e_R = 2 vec(q⁻¹ ⊗ q_ref): rotation from current to desired in body axes, shortest."""
    yaw = quat_exp(np.array([0.0, 0.0, math.pi / 2]))
    q_ref = quat_exp(np.array([0.2, 0.0, 0.0]))  # desired: rolled +0.2 rad in the world
    # Seen from a body yawed +90°, the world x axis is body −y.
    e = attitude_error(yaw, quat_multiply(q_ref, yaw))
    np.testing.assert_allclose(e, [0.0, -2 * math.sin(0.1), 0.0], atol=1e-15)
    # q and −q give the same error (shortest rotation).
    q_far = quat_exp(np.array([0.0, 0.0, 0.3]))
    np.testing.assert_allclose(attitude_error(IDENTITY, -q_far), attitude_error(IDENTITY, q_far))
    np.testing.assert_allclose(attitude_error(IDENTITY, q_far), [0, 0, 2 * math.sin(0.15)])


# -- model mismatch --------------------------------------------------------------------------


def test_halved_cf_doubles_geo_hover_command(config: VehicleConfig) -> None:
    arrays_full = ModelArrays.from_model(control_model(config, 1.0))
    arrays_half = ModelArrays.from_model(control_model(config, 0.5))
    nu = np.zeros(6)
    u_full = geo_input(IDENTITY, np.zeros(3), nu, arrays_full)
    u_half = geo_input(IDENTITY, np.zeros(3), nu, arrays_half)
    np.testing.assert_allclose(u_half / u_full, 2.0, rtol=0, atol=1e-9)
    # Through the full controller too (so the experiment-1 default_params path is covered).
    inputs = hover_inputs(config)
    params = default_params("geo", config, cf_scale=0.5)
    out, _ = controller_step(inputs, None, params, arrays_half)
    np.testing.assert_allclose(out.u / u_full, 2.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.w_cmd / np.sqrt(u_full), math.sqrt(2.0), rtol=1e-12)


@pytest.mark.parametrize("cf_scale", [1.0, 0.5])
def test_indi_increment_vanishes_when_measurements_match_setpoint(
    config: VehicleConfig, cf_scale: float
) -> None:
    """At hover on the setpoint ν = 0 = measured accelerations, so u = u0 whatever the model."""
    arrays = ModelArrays.from_model(control_model(config, cf_scale))
    inputs = hover_inputs(config)
    params = default_params("indi", config, cf_scale=cf_scale)
    state = None
    for _ in range(20):
        out, state = controller_step(inputs, state, params, arrays)
    np.testing.assert_allclose(out.nu, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.u - out.u0, 0.0, atol=1e-7)  # |u| ≈ 1.6e5 rad²/s²
    np.testing.assert_allclose(out.u0, inputs.w_meas**2, rtol=1e-12)
    # Off hover, ν equal to the measured accelerations: still no increment, for any state.
    rng = np.random.default_rng(3)
    q = quat_normalize(rng.normal(size=(100, 4)))
    nu = rng.normal(scale=4.0, size=(100, 6))
    u0 = rng.uniform(3e3, 3e5, size=(100, 6))
    u = indi_input(q, nu, u0, nu[:, :3], nu[:, 3:], arrays)
    np.testing.assert_allclose(u - u0, 0.0, atol=1e-9)


def test_geo_with_halved_cf_overshoots_what_the_plant_needs(config: VehicleConfig) -> None:
    """GEO's mismatch is open loop: the doubled command gives the nominal vehicle 2 m g."""
    nominal = control_model(config)
    u_half = geo_input(
        IDENTITY, np.zeros(3), np.zeros(6), ModelArrays.from_model(control_model(config, 0.5))
    )
    assert (nominal.f_b @ u_half)[2] == pytest.approx(2 * config.mass_kg * G, rel=1e-12)


# -- allocation and parameters ---------------------------------------------------------------


def test_allocation_signs_and_limits(config: VehicleConfig) -> None:
    arrays = ModelArrays.from_model(control_model(config))
    w_min, w_max = config.speed_min_rad_s, config.speed_max_rad_s
    u = np.array([[400.0**2, 100.0**2, -(200.0**2), 0.0, 700.0**2, w_max**2]])
    w_cmd, saturated = allocate(u, arrays)
    np.testing.assert_allclose(w_cmd, [[400.0, 100.0, w_min, w_min, w_max, w_max]], rtol=1e-15)
    assert saturated.tolist() == [True]
    w_ok, sat_ok = allocate(np.full((1, 6), 300.0**2), arrays)
    np.testing.assert_allclose(w_ok, 300.0)
    assert sat_ok.tolist() == [False]
    np.testing.assert_allclose(rotor_input(np.array([-3.0, 2.0])), [-9.0, 4.0])


def test_stacked_models_one_per_batch_row(config: VehicleConfig) -> None:
    """ModelArrays.stack: row b uses model b (the simulator batches runs with different c_f)."""
    arrays = ModelArrays.stack([control_model(config, 1.0), control_model(config, 0.5)])
    u = geo_input(np.tile(IDENTITY, (2, 1)), np.zeros((2, 3)), np.zeros((2, 6)), arrays)
    np.testing.assert_allclose(u[1] / u[0], 2.0, rtol=1e-12)
    np.testing.assert_allclose(u[0], hover_input(control_model(config)), rtol=1e-12)


def test_params_validation(config: VehicleConfig) -> None:
    with pytest.raises(ConfigError, match="unknown controller 'pid'"):
        ControllerParams(kind="pid", model=control_model(config))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="rate must be positive"):
        default_params("geo", config, rate_hz=0.0)
    params = default_params("indi", config, rate_hz=62.5)
    assert params.dt == 0.016
    assert params.with_overrides(apply_injected_noise=False).apply_injected_noise is False


# -- reference model -------------------------------------------------------------------------


def test_reference_model_integration_rule(config: VehicleConfig) -> None:
    """Semi-implicit Euler at the controller rate: tick k outputs its state and the (limited)
    acceleration applied over the coming tick, v_{k+1} = v_k + a_k dt, p_{k+1} = p_k + v_{k+1} dt,
    ω_{k+1} = ω_k + ω̇_k dt, q_{k+1} = q_k ⊗ Exp(ω_{k+1} dt); it starts at rest on the first
    setpoint and converges to a new one within its limits."""
    params = default_params("geo", config, rate_hz=125.0)
    ref_params, dt = params.reference, params.dt
    n = 1000  # 8 s
    p_cmd = np.tile([2.0, -1.0, 0.5], (n, 1))
    p_cmd[0] = 0.0
    q_target = quat_exp(np.array([0.0, 0.0, 1.2]))
    q_cmd = np.tile(q_target, (n, 1))
    q_cmd[0] = IDENTITY
    ref = reference_series(p_cmd, q_cmd, ref_params, dt)
    np.testing.assert_array_equal(ref.p_ref[:2], 0.0)  # at rest on the first setpoint
    np.testing.assert_array_equal(ref.q_ref[:2], np.tile(IDENTITY, (2, 1)))
    np.testing.assert_allclose(ref.v_ref[1:], ref.v_ref[:-1] + ref.a_ref[:-1] * dt, atol=1e-14)
    np.testing.assert_allclose(ref.p_ref[1:], ref.p_ref[:-1] + ref.v_ref[1:] * dt, atol=1e-14)
    np.testing.assert_allclose(ref.w_ref[1:], ref.w_ref[:-1] + ref.dw_ref[:-1] * dt, atol=1e-12)
    np.testing.assert_allclose(
        ref.q_ref[1:],
        quat_normalize(quat_multiply(ref.q_ref[:-1], quat_exp(ref.w_ref[1:] * dt))),
        atol=1e-14,
    )
    # First step: ω_p² Δp = (8, −4, 2) m/s², clipped to a_max per axis.
    a_max = ref_params.a_max
    np.testing.assert_allclose(ref.a_ref[1], np.clip([8.0, -4.0, 2.0], -a_max, a_max), atol=1e-12)
    assert np.max(np.abs(ref.v_ref)) <= ref_params.v_max + 1e-12
    assert np.max(np.abs(ref.a_ref)) <= ref_params.a_max + 1e-12
    assert np.max(np.linalg.norm(ref.w_ref, axis=-1)) <= ref_params.rate_max + 1e-12
    assert np.max(np.linalg.norm(ref.dw_ref, axis=-1)) <= ref_params.accel_max + 1e-9
    np.testing.assert_allclose(ref.p_ref[-1], p_cmd[-1], atol=1e-4)
    np.testing.assert_allclose(attitude_error(ref.q_ref[-1], q_target), 0.0, atol=1e-6)
    # Yaw 1.2 rad at ω_max = 3 rad/s: the rate limit is reached.
    assert np.max(np.linalg.norm(ref.w_ref, axis=-1)) == pytest.approx(3.0, abs=1e-9)
