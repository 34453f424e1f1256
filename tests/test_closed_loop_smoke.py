"""Closed-loop smoke test: GEO and INDI fly the true plant (own small integrator, not fahex sim).

The integrator lives here on purpose: it is independent of ``fahex_analysis.sim`` so a sign or
convention error shared by the controllers and the simulator cannot cancel out. RK4 at 1 kHz,
plant = ``vehicle.plant_model(config)``, first-order motors, perfect state feedback, IMU specific
force ``Rᵀ (p̈ + g e3)``, ESC = true rotor speed, controller at 500 Hz holding its command.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import pytest
from numpy.typing import NDArray
from oracle_vehicle import ORACLE_VEHICLE
from scipy.optimize import fsolve

from fahex_analysis.control import (
    ControllerInputs,
    ControllerKind,
    ControllerState,
    ModelArrays,
    controller_step,
    default_params,
)
from fahex_analysis.control.controller import design_filter
from fahex_analysis.control.law import attitude_error
from fahex_analysis.quaternion import (
    quat_exp,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_rotate_inverse,
)
from fahex_analysis.vehicle import (
    G,
    PlantModel,
    control_model,
    hover_input,
    load_vehicle_config,
    plant_model,
)

Array = NDArray[np.float64]
E3 = np.array([0.0, 0.0, 1.0])
SIM_DT = 1e-3  # s, RK4 step
SUBSTEPS = 2  # plant steps per controller tick (controller at 500 Hz)
# Flown on ORACLE_VEHICLE: the spec's assumed gains (a 4 rad/s position loop settles within
# these 5 s; the calibrated 2.3 rad/s, ζ 1.75 one needs longer) on the assumed plant.
DURATION_S = 5.0


class PlantState(NamedTuple):
    """True state per batch row: p, v world (B, 3); q (B, 4); ω body (B, 3); rotor speeds (B, 6)."""

    p: Array
    v: Array
    q: Array
    w: Array
    speed: Array


def cross(a: Array, b: Array) -> Array:
    """a × b over the last axis (inline: np.cross's overhead dominates on tiny batches)."""
    return np.stack(
        (
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ),
        axis=-1,
    )


def body_force_and_torque(plant: PlantModel, s: PlantState) -> tuple[Array, Array]:
    """Rotor wrench plus quadratic body drag, body frame [N], [N m]; (B, 3) each."""
    u = s.speed * np.abs(s.speed)
    v_body = quat_rotate_inverse(s.q, s.v)
    drag = -plant.drag_coefficient * v_body * np.abs(v_body)
    return u @ plant.f1.T + drag, u @ plant.f2.T


def derivative(plant: PlantModel, s: PlantState, w_cmd: Array) -> PlantState:
    """Rigid-body dynamics m p̈ = R f − m g e3, J ω̇ = τ − ω × Jω, q̇ = ½ q ⊗ (0, ω), motor lag."""
    force, torque = body_force_and_torque(plant, s)
    acc = quat_rotate(s.q, force) / plant.mass_kg - G * E3
    j = np.diag(plant.inertia_kg_m2)  # principal axes
    w_dot = (torque - cross(s.w, s.w * j)) / j
    q_dot = 0.5 * quat_multiply(s.q, np.concatenate((np.zeros_like(s.w[:, :1]), s.w), axis=-1))
    speed_dot = (w_cmd - s.speed) / plant.motor_time_constant_s
    return PlantState(s.v, acc, q_dot, w_dot, speed_dot)


def rk4_step(plant: PlantModel, s: PlantState, w_cmd: Array, dt: float) -> PlantState:
    """One classical Runge–Kutta step with the rotor command held."""

    def add(a: PlantState, b: PlantState, h: float) -> PlantState:
        return PlantState(*(x + h * y for x, y in zip(a, b, strict=True)))

    k1 = derivative(plant, s, w_cmd)
    k2 = derivative(plant, add(s, k1, dt / 2), w_cmd)
    k3 = derivative(plant, add(s, k2, dt / 2), w_cmd)
    k4 = derivative(plant, add(s, k3, dt), w_cmd)
    out = PlantState(
        *(
            x + dt / 6 * (a + 2 * b + 2 * c + d)
            for x, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
        )
    )
    return out._replace(q=quat_normalize(out.q))


class FlightResult(NamedTuple):
    """Per controller tick: position error norm [m], attitude error angle [rad], speeds [rad/s]."""

    t_s: Array  # (T,)
    position_error_m: Array  # (T, B)
    attitude_error_rad: Array  # (T, B)
    speed_rad_s: Array  # (T, B, 6) true rotor speeds
    w_cmd: Array  # (T, B, 6)
    p: Array  # (T, B, 3)
    q: Array  # (T, B, 4)


def fly(p0: Array, q0: Array) -> dict[ControllerKind, FlightResult]:
    """Both controllers from the same starts (GEO rows first, then INDI; one plant integration).

    Hover setpoint at the origin, level; start at rest at (p0, q0), rotors at the nominal hover
    speed, filters and reference initialised by ``controller_step(state=None)``.
    """
    config = load_vehicle_config(ORACLE_VEHICLE)
    plant = plant_model(config)
    kinds: tuple[ControllerKind, ControllerKind] = ("geo", "indi")
    params = {kind: default_params(kind, config) for kind in kinds}
    arrays = ModelArrays.from_model(params["geo"].model)
    filt = design_filter(params["indi"])
    n = len(p0)
    rows = {"geo": slice(0, n), "indi": slice(n, 2 * n)}
    hover_speed = np.sqrt(hover_input(control_model(config)))
    s = PlantState(
        np.concatenate((p0, p0)),
        np.zeros((2 * n, 3)),
        np.concatenate((q0, q0)),
        np.zeros((2 * n, 3)),
        np.tile(hover_speed, (2 * n, 1)),
    )
    p_cmd = np.zeros((n, 3))
    q_cmd = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    noise = np.zeros((n, 6))
    states: dict[ControllerKind, ControllerState | None] = {"geo": None, "indi": None}
    n_ticks = round(DURATION_S * params["geo"].rate_hz)
    log: list[tuple[Array, Array, Array, Array]] = []
    w_cmd = np.empty((2 * n, 6))
    for _ in range(n_ticks):
        force, _ = body_force_and_torque(plant, s)
        specific_force = force / plant.mass_kg  # Rᵀ (p̈ + g e3)
        for kind in kinds:
            r = rows[kind]
            inputs = ControllerInputs(
                p=s.p[r],
                v=s.v[r],
                q=s.q[r],
                w=s.w[r],
                acc=specific_force[r],
                gyro=s.w[r],
                w_meas=s.speed[r],
                p_cmd=p_cmd,
                q_cmd=q_cmd,
                noise=noise,
            )
            out, states[kind] = controller_step(inputs, states[kind], params[kind], arrays, filt)
            w_cmd[r] = out.w_cmd
        log.append((s.p, s.q, s.speed, w_cmd.copy()))
        for _ in range(SUBSTEPS):
            s = rk4_step(plant, s, w_cmd, SIM_DT)
    p, q, speed, cmd = (np.asarray(x) for x in zip(*log, strict=True))
    t = np.arange(n_ticks, dtype=np.float64) * params["geo"].dt
    results: dict[ControllerKind, FlightResult] = {}
    for kind in kinds:
        r = rows[kind]
        e_r = np.linalg.norm(attitude_error(q[:, r], np.tile(q_cmd, (n_ticks, 1, 1))), axis=-1)
        # e_R = 2 sin(θ/2) axis: convert to the rotation angle θ.
        angle = 2.0 * np.arcsin(np.clip(e_r / 2.0, 0.0, 1.0))
        results[kind] = FlightResult(
            t,
            np.asarray(np.linalg.norm(p[:, r], axis=-1), dtype=np.float64),
            angle,
            speed[:, r],
            cmd[:, r],
            p[:, r],
            q[:, r],
        )
    return results


def initial_conditions() -> tuple[Array, Array]:
    """Rows: 10° about a roll/pitch diagonal; 10° yaw; 0.3 m lateral+vertical; both combined."""
    tilt = math.radians(10.0) * np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    yaw = math.radians(10.0) * E3
    offset = 0.3 * np.array([0.6, -0.64, 0.48])  # |offset| = 0.3 m
    rot = np.stack((tilt, yaw, np.zeros(3), tilt))
    p0 = np.stack((np.zeros(3), np.zeros(3), offset, offset))
    return p0, quat_exp(rot)


@pytest.fixture(scope="module")
def flights() -> dict[ControllerKind, FlightResult]:
    return fly(*initial_conditions())


@pytest.fixture(params=["geo", "indi"])
def flight(
    request: pytest.FixtureRequest, flights: dict[ControllerKind, FlightResult]
) -> tuple[ControllerKind, FlightResult]:
    kind: ControllerKind = request.param
    return kind, flights[kind]


def test_initial_offsets_are_as_specified(flight: tuple[ControllerKind, FlightResult]) -> None:
    _, result = flight
    np.testing.assert_allclose(np.degrees(result.attitude_error_rad[0]), [10, 10, 0, 10], atol=1e-9)
    np.testing.assert_allclose(result.position_error_m[0], [0, 0, 0.3, 0.3], atol=1e-12)


def geo_equilibrium() -> tuple[Array, Array]:
    """Where GEO must settle on the plant: (p [m], rotation vector [rad]) at rest such that its
    command F_B⁻¹ [Rᵀ m (−K_p p + g e3); J K_q e_R] makes the plant's wrench exactly the weight.

    GEO has no integral action, so the plant mismatch (c_f deficit and scatter, CoM offset, c_τ)
    leaves this steady offset; INDI measures the mismatch away and settles at the setpoint.
    """
    config = load_vehicle_config(ORACLE_VEHICLE)
    model = control_model(config)
    plant = plant_model(config)
    gains = default_params("geo", config).gains
    identity = np.array([1.0, 0.0, 0.0, 0.0])

    def residual(x: Array) -> Array:
        q = quat_exp(x[3:])
        force = quat_rotate_inverse(q, model.mass_kg * (-gains.k_p * x[:3] + G * E3))
        torque = model.inertia_kg_m2 @ (gains.k_q * attitude_error(q, identity))
        u = np.linalg.solve(model.f_b, np.concatenate((force, torque)))
        weight = quat_rotate_inverse(q, plant.mass_kg * G * E3)
        return np.concatenate((plant.f1 @ u - weight, plant.f2 @ u))

    x = np.asarray(fsolve(residual, np.zeros(6), xtol=1e-12), dtype=float)
    assert np.max(np.abs(residual(x))) < 1e-9
    return x[:3], x[3:]


def test_recovers_and_holds_hover(flight: tuple[ControllerKind, FlightResult]) -> None:
    """Over the last of 5 s: INDI within 1° and 0.02 m of the setpoint; GEO within 0.15 m, and
    exactly (to 0.01°, 1 mm) at the steady offset its model mismatch predicts."""
    kind, result = flight
    last_second = result.t_s >= DURATION_S - 1.0
    att_deg = np.degrees(result.attitude_error_rad[last_second])
    pos = result.position_error_m[last_second]
    if kind == "indi":
        assert np.max(att_deg) < 1.0, f"indi: attitude error {np.max(att_deg):.3f}°"
        assert np.max(pos) < 0.02, f"indi: position error {np.max(pos):.4f} m"
    else:
        p_eq, rotvec_eq = geo_equilibrium()
        np.testing.assert_allclose(result.p[-1], np.tile(p_eq, (4, 1)), atol=1e-3)
        np.testing.assert_allclose(
            att_deg[-1], np.degrees(np.linalg.norm(rotvec_eq)), rtol=0, atol=0.01
        )
        # This plant: 0.075 m (mostly the c_f deficit, −z) and 1.90° (CoM offset and c_f
        # scatter; the brief's 1° holds for GEO only with a CoM offset ≲ 2 mm laterally).
        assert np.max(pos) < 0.15, f"geo: position error {np.max(pos):.4f} m"
        assert np.max(att_deg) < 2.5, f"geo: attitude error {np.max(att_deg):.3f}°"
    # Holding, not passing through: the last second is steady.
    assert np.max(np.ptp(pos, axis=0)) < 0.005
    assert np.max(np.ptp(att_deg, axis=0)) < 0.05
    # The 10° offset is mostly corrected within 1.5 s.
    early = (result.t_s >= 1.5) & (result.t_s < 2.0)
    assert np.max(np.degrees(result.attitude_error_rad[early])) < 3.0


def test_rotor_speeds_within_limits(flight: tuple[ControllerKind, FlightResult]) -> None:
    _, result = flight
    config = load_vehicle_config(ORACLE_VEHICLE)
    lo, hi = config.speed_min_rad_s, config.speed_max_rad_s
    assert np.all(result.w_cmd >= lo - 1e-9)
    assert np.all(result.w_cmd <= hi + 1e-9)
    assert np.all(result.speed_rad_s >= lo - 1e-6)
    assert np.all(result.speed_rad_s <= hi + 1e-6)
    # At the end the rotors sit near hover (≈ 64 Hz nominal, more for the weaker true rotors).
    final_hz = result.speed_rad_s[-1] / (2 * math.pi)
    assert np.all((final_hz > 55.0) & (final_hz < 80.0))
