"""Whole-log ``evaluate_log`` equals tick-by-tick ``controller_step`` (the replay's guarantee)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fahex_analysis.control import (
    ControllerInputs,
    ControllerKind,
    ControllerOutput,
    ModelArrays,
    controller_step,
    default_params,
    evaluate_log,
)
from fahex_analysis.control.controller import design_filter
from fahex_analysis.control.reference import Reference
from fahex_analysis.quaternion import quat_exp, quat_multiply
from fahex_analysis.vehicle import G, VehicleConfig, load_vehicle_config

CONFIG: VehicleConfig = load_vehicle_config()
N_TICKS = 150


def random_log(seed: int, noisy: bool) -> ControllerInputs:
    """A plausible but random log: wandering state, piecewise-constant setpoints, IMU and ESC
    samples with noise, and (optionally) injected feedback noise; leading axis = ticks."""
    rng = np.random.default_rng(seed)
    n = N_TICKS
    p = np.cumsum(rng.normal(scale=0.003, size=(n, 3)), axis=0)
    v = rng.normal(scale=0.1, size=(n, 3))
    start = quat_exp(rng.normal(scale=0.05, size=3))
    attitude = np.cumsum(rng.normal(scale=0.003, size=(n, 3)), axis=0)
    q = quat_multiply(start, quat_exp(attitude))
    w = rng.normal(scale=0.2, size=(n, 3))
    acc = np.array([0.0, 0.0, G]) + rng.normal(scale=0.8, size=(n, 3))
    gyro = w + rng.normal(scale=0.05, size=(n, 3))
    w_meas = 400.0 + rng.normal(scale=30.0, size=(n, 6))
    # Setpoints: a few steps in position and attitude (large enough to hit the rate limits).
    change = np.sort(rng.choice(np.arange(1, n), size=3, replace=False))
    segment = np.searchsorted(change, np.arange(n), side="right")
    p_levels = rng.normal(scale=0.1, size=(4, 3))
    q_levels = quat_exp(rng.normal(scale=0.1, size=(4, 3)))
    q_levels[1] *= -1.0  # the double cover must not matter
    noise = (
        np.concatenate(
            (rng.normal(scale=0.5, size=(n, 3)), rng.normal(scale=0.05, size=(n, 3))), axis=-1
        )
        if noisy
        else np.zeros((n, 6))
    )
    return ControllerInputs(
        p=p,
        v=v,
        q=q,
        w=w,
        acc=acc,
        gyro=gyro,
        w_meas=w_meas,
        p_cmd=p_levels[segment],
        q_cmd=q_levels[segment],
        noise=noise,
    )


def step_log(
    inputs: ControllerInputs, kind: ControllerKind, rate_hz: float, apply_noise: bool
) -> ControllerOutput:
    """Run controller_step tick by tick from state=None; outputs stacked over ticks."""
    params = default_params(kind, CONFIG, rate_hz=rate_hz).with_overrides(
        apply_injected_noise=apply_noise
    )
    arrays = ModelArrays.from_model(params.model)
    filt = design_filter(params)
    state = None
    outs: list[ControllerOutput] = []
    for k in range(len(inputs.p)):
        tick = ControllerInputs(*(field[k] for field in inputs))
        out, state = controller_step(tick, state, params, arrays, filt)
        outs.append(out)
    ref = Reference(*(np.stack([o.reference[i] for o in outs]) for i in range(6)))
    stacked = [np.stack([o[i] for o in outs]).astype(np.float64) for i in (1, 2, 3, 5, 6)]
    nu, u, w_cmd, y_dot0, u0 = stacked
    saturated = np.stack([o.saturated for o in outs])
    return ControllerOutput(ref, nu, u, w_cmd, saturated, y_dot0, u0)


@pytest.mark.parametrize("kind", ["geo", "indi"])
@pytest.mark.parametrize("rate_hz", [500.0, 125.0, 62.5, 50.0])
@settings(
    max_examples=4,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    seed=st.integers(min_value=0, max_value=2**32 - 1),
    supply_reference=st.booleans(),
    noisy=st.booleans(),
    apply_noise=st.booleans(),
)
def test_evaluate_log_equals_stepping(
    kind: ControllerKind,
    rate_hz: float,
    seed: int,
    supply_reference: bool,
    noisy: bool,
    apply_noise: bool,
) -> None:
    inputs = random_log(seed, noisy)
    stepped = step_log(inputs, kind, rate_hz, apply_noise)
    params = default_params(kind, CONFIG, rate_hz=rate_hz).with_overrides(
        apply_injected_noise=apply_noise
    )
    arrays = ModelArrays.from_model(params.model)
    logged = stepped.reference if supply_reference else None
    whole = evaluate_log(inputs, params, arrays, reference=logged)

    for name, a, b in zip(Reference._fields, whole.reference, stepped.reference, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(whole.nu, stepped.nu, rtol=0, atol=1e-9)
    np.testing.assert_allclose(whole.u, stepped.u, rtol=0, atol=1e-6)
    np.testing.assert_allclose(whole.w_cmd, stepped.w_cmd, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(whole.saturated, stepped.saturated)
    np.testing.assert_allclose(whole.u0, stepped.u0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(whole.y_dot0, stepped.y_dot0, rtol=0, atol=1e-8)
    # The comparison is not vacuous: the commands move and the setpoint steps excite them.
    assert np.ptp(stepped.w_cmd) > 10.0


def test_injected_noise_changes_the_command_only_when_applied() -> None:
    """Noise in the log reproduces the flown command; apply_injected_noise=False removes it.
    GEO sees only the gyro part, INDI both accelerometer and gyro parts."""
    noisy = random_log(5, noisy=True)
    clean = noisy._replace(noise=np.zeros_like(noisy.noise))
    for kind in ("geo", "indi"):
        params = default_params(kind, CONFIG)
        arrays = ModelArrays.from_model(params.model)
        with_noise = evaluate_log(noisy, params, arrays)
        without = evaluate_log(noisy, params.with_overrides(apply_injected_noise=False), arrays)
        baseline = evaluate_log(clean, params, arrays)
        np.testing.assert_allclose(without.u, baseline.u, rtol=0, atol=1e-9)
        assert np.max(np.abs(with_noise.u - without.u)) > 100.0
        # Accelerometer-only noise: ignored by GEO, felt by INDI.
        acc_only = noisy._replace(noise=noisy.noise * np.array([1, 1, 1, 0, 0, 0]))
        diff = np.max(np.abs(evaluate_log(acc_only, params, arrays).u - baseline.u))
        if kind == "geo":
            assert diff == 0.0
        else:
            assert diff > 100.0
