"""The compiled per-step paths (control/kernels.py, sim/kernel.py) equal the numpy formulation.

The oracle below is the previous numpy implementation of the controller tick and the estimator,
kept small on purpose; the kernels must match it to round-off on random inputs, and a batch must
fly each of its runs exactly as that run flown alone.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from numpy.typing import NDArray

from fahex_analysis.control import ControllerInputs, ModelArrays, controller_step, default_params
from fahex_analysis.control.controller import evaluate_log
from fahex_analysis.control.filters import DiscreteFilter
from fahex_analysis.control.law import (
    allocate,
    geo_input,
    indi_input,
    measured_acceleration,
    pseudo_controls,
    rotor_input,
)
from fahex_analysis.control.reference import Reference, reference_at_rest
from fahex_analysis.quaternion import (
    quat_conjugate,
    quat_exp,
    quat_log,
    quat_multiply,
    quat_normalize,
    quat_rotate,
)
from fahex_analysis.sim.estimator import Estimate, correct, predict
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import G, control_model, load_vehicle_config

Array = NDArray[np.float64]
CONFIG = load_vehicle_config()
SIM = load_sim_params()
E3 = np.array([0.0, 0.0, 1.0])


def _clip_norm(x: Array, limit: float) -> Array:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.minimum(1.0, limit / np.maximum(norm, 1e-300))


def _oracle_tick(inputs: ControllerInputs, state: tuple[Array, ...], params, model, filt):  # type: ignore[no-untyped-def]
    """The numpy controller tick (reference model, feedback, GEO/INDI, allocation)."""
    p_ref, v_ref, q_ref, w_ref, acc_x, gyro_x, esc_x = state
    rp, dt = params.reference, params.dt
    a = rp.w_p**2 * (inputs.p_cmd - p_ref) - 2.0 * rp.zeta_p * rp.w_p * v_ref
    a = np.clip(a, -rp.a_max, rp.a_max)
    v_next = np.clip(v_ref + a * dt, -rp.v_max, rp.v_max)
    r = quat_log(quat_multiply(quat_conjugate(q_ref), inputs.q_cmd))
    dw = _clip_norm(rp.w_q**2 * r - 2.0 * rp.zeta_q * rp.w_q * w_ref, rp.accel_max)
    w_next = _clip_norm(w_ref + dw * dt, rp.rate_max)
    ref = Reference(p_ref, v_ref, (v_next - v_ref) / dt, q_ref, w_ref, (w_next - w_ref) / dt)
    gyro_n = inputs.noise[:, 3:]
    w_fb, gyro = inputs.w + gyro_n, inputs.gyro + gyro_n
    acc = inputs.acc + inputs.noise[:, :3] if params.kind == "indi" else inputs.acc
    nu = pseudo_controls(inputs.p, inputs.v, inputs.q, w_fb, ref, params.gains)
    if params.kind == "geo":
        u = geo_input(inputs.q, w_fb, nu, model)
        y_dot0 = u0 = np.zeros_like(u)
    else:
        acc_x, gyro_x = filt.step(acc_x, acc), filt.step(gyro_x, gyro)
        esc_x = filt.step(esc_x, inputs.w_meas)
        u0 = rotor_input(esc_x[..., 0])
        p_ddot0 = measured_acceleration(inputs.q, acc_x[..., 0])
        u = indi_input(inputs.q, nu, u0, p_ddot0, gyro_x[..., 1], model)
        y_dot0 = np.concatenate((p_ddot0, gyro_x[..., 1]), axis=-1)
    w_cmd, saturated = allocate(u, model)
    return ref, nu, u, w_cmd, saturated, y_dot0, u0


def _random_inputs(rng: np.random.Generator, b: int) -> ControllerInputs:
    def unit(n: int) -> Array:
        return quat_normalize(rng.normal(size=(n, 4)))

    hover = 400.0
    return ControllerInputs(
        rng.normal(size=(b, 3)), rng.normal(size=(b, 3)), unit(b), rng.normal(size=(b, 3)),
        rng.normal(size=(b, 3)) + 9.81 * E3, rng.normal(size=(b, 3)),
        hover + 30.0 * rng.normal(size=(b, 6)), rng.normal(size=(b, 3)), unit(b),
        0.1 * rng.normal(size=(b, 6)),
    )  # fmt: skip


@pytest.mark.parametrize("kind", ["geo", "indi"])
def test_compiled_tick_equals_numpy_oracle(kind: str) -> None:
    rng = np.random.default_rng(7)
    b = 5
    params = default_params(kind, CONFIG)  # type: ignore[arg-type]
    model = ModelArrays.stack([control_model(CONFIG, s) for s in rng.uniform(0.8, 1.2, b)])
    filt = DiscreteFilter.design(params.filter.w_c, params.filter.zeta_c, params.dt)
    first = _random_inputs(rng, b)
    _, state = controller_step(first, None, params, model, filt)
    # Move the reference and filters off rest so every term is exercised.
    for _ in range(3):
        _, state = controller_step(_random_inputs(rng, b), state, params, model, filt)
    inputs = _random_inputs(rng, b)
    oracle_state = (*state.reference, state.acc_filter, state.gyro_filter, state.esc_filter)
    expected = _oracle_tick(inputs, oracle_state, params, model, filt)
    out, _ = controller_step(inputs, state, params, model, filt)
    for a, e in zip(out.reference, expected[0], strict=True):
        np.testing.assert_allclose(a, e, rtol=1e-13, atol=1e-12)
    for name, e in zip(("nu", "u", "w_cmd", "y_dot0", "u0"), (1, 2, 3, 5, 6), strict=True):
        np.testing.assert_allclose(getattr(out, name), expected[e], rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(out.saturated, expected[4])


def test_whole_log_evaluation_uses_the_same_law_as_the_tick() -> None:
    rng = np.random.default_rng(3)
    params = default_params("indi", CONFIG)
    model = ModelArrays.from_model(control_model(CONFIG))
    ticks = ControllerInputs(*(np.repeat(a, 4, axis=0) for a in _random_inputs(rng, 1)))
    whole = evaluate_log(ticks, params, model)
    state = None
    for k in range(4):
        tick = ControllerInputs(*(a[k : k + 1] for a in ticks))
        out, state = controller_step(tick, state, params, model)
        np.testing.assert_allclose(out.u, whole.u[k : k + 1], rtol=1e-12, atol=1e-6)
        np.testing.assert_allclose(out.w_cmd, whole.w_cmd[k : k + 1], rtol=1e-12, atol=1e-9)


def test_compiled_estimator_equals_numpy_oracle() -> None:
    rng = np.random.default_rng(11)
    b, dt = 4, 2e-3
    q = quat_normalize(rng.normal(size=(b, 4)))
    est = Estimate(rng.normal(size=(b, 3)), rng.normal(size=(b, 3)), q, rng.normal(size=(b, 3)))
    acc, gyro = rng.normal(size=(b, 3)) + 9.81 * E3, rng.normal(size=(b, 3))
    got = predict(est, acc, gyro, dt)
    q_o = quat_normalize(quat_multiply(est.q, quat_exp(gyro * dt)))
    a_world = quat_rotate(est.q, acc) - G * E3
    np.testing.assert_allclose(got.q, q_o, rtol=0, atol=1e-15)
    np.testing.assert_allclose(got.v, est.v + a_world * dt, rtol=0, atol=1e-14)
    np.testing.assert_allclose(got.p, est.p + est.v * dt + 0.5 * a_world * dt * dt, atol=1e-14)
    np.testing.assert_array_equal(got.w, gyro)
    p_m, q_m = rng.normal(size=(b, 3)), quat_normalize(rng.normal(size=(b, 4)))
    got = correct(est, p_m, q_m, 4e-3, SIM)
    dq = quat_log(quat_multiply(quat_conjugate(est.q), q_m))
    q_c = quat_normalize(quat_multiply(est.q, quat_exp(SIM.est_attitude_gain * 4e-3 * dq)))
    np.testing.assert_allclose(got.q, q_c, rtol=0, atol=1e-15)
    innov = p_m - est.p
    np.testing.assert_allclose(got.p, est.p + SIM.est_position_gain * 4e-3 * innov, atol=1e-14)


def test_reference_at_rest_stays_at_rest() -> None:
    params = default_params("geo", CONFIG)
    inputs = _random_inputs(np.random.default_rng(5), 2)
    rest = reference_at_rest(inputs.p_cmd, inputs.q_cmd)
    out, _ = controller_step(inputs, None, params, ModelArrays.from_model(params.model))
    np.testing.assert_array_equal(out.reference.p_ref, rest.p_ref)
    np.testing.assert_allclose(out.reference.a_ref, 0.0, atol=1e-12)


@pytest.mark.parametrize("kind", ["geo", "indi"])
def test_a_batch_of_two_flies_each_run_as_alone(kind: str) -> None:
    specs = [make_spec("exp3", kind, "gust", r, duration_scale=0.05) for r in (1, 2)]
    together = simulate_batch(specs, CONFIG, SIM)
    for spec, res in zip(specs, together, strict=True):
        alone = simulate_batch([spec], CONFIG, SIM)[0]
        for name, table in alone.tables.items():
            pd.testing.assert_frame_equal(table, res.tables[name], check_exact=True)
