"""INDI's second-order low-pass: exact ZOH discretisation, hold convention, initialisation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from fahex_analysis.control.filters import DiscreteFilter

W_C, ZETA_C = 100.0, 1.0  # the defaults of FilterParams
RATES_HZ = [500.0, 250.0, 125.0, 62.5, 50.0]
H_VALUE = ([W_C**2], [1.0, 2 * ZETA_C * W_C, W_C**2])  # H(s)
H_DERIV = ([W_C**2, 0.0], [1.0, 2 * ZETA_C * W_C, W_C**2])  # s H(s)


def step_through(filt: DiscreteFilter, m: np.ndarray) -> np.ndarray:
    """Tick-by-tick states x_k (T, ..., 2) from rest on m[0], the way controller_step runs it."""
    x = filt.initial_state(m[0])
    out = [x]
    for k in range(1, len(m)):
        x = filt.step(x, m[k])
        out.append(x)
    return np.stack(out)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_dc_gain_is_one(rate_hz: float) -> None:
    filt = DiscreteFilter.design(W_C, ZETA_C, 1.0 / rate_hz)
    b_val, b_der, den = filt.transfer_functions()
    assert b_val.sum() / den.sum() == pytest.approx(1.0, abs=1e-12)
    assert b_der.sum() / den.sum() == pytest.approx(0.0, abs=1e-9)
    # The discrete state-space's steady state for m = 1 is [1, 0].
    x_ss = np.linalg.solve(np.eye(2) - filt.ad, filt.bd)
    np.testing.assert_allclose(x_ss, [1.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_step_response_equals_continuous_at_sample_instants(rate_hz: float) -> None:
    """A step in sample k0 is the continuous step entering at t_{k0−1} (sample held over
    (t_{k−1}, t_k]): x_{k0−1+j} = [y(j dt), ẏ(j dt)] of H(s) exactly."""
    dt = 1.0 / rate_hz
    filt = DiscreteFilter.design(W_C, ZETA_C, dt)
    n, k0 = 80, 5
    m = np.zeros(n)
    m[k0:] = 1.0
    stepped = step_through(filt, m)[k0 - 1 :]
    value, deriv = filt.filter_series(m)
    t = np.arange(n - k0 + 1) * dt
    _, y_c = signal.step(H_VALUE, T=t)
    _, dy_c = signal.step(H_DERIV, T=t)
    np.testing.assert_allclose(stepped[:, 0], y_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(stepped[:, 1], dy_c, rtol=0, atol=1e-12 * W_C)
    np.testing.assert_allclose(value[k0 - 1 :], y_c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(deriv[k0 - 1 :], dy_c, rtol=0, atol=1e-12 * W_C)
    # Closed form of the critically damped case, and no response before the step.
    np.testing.assert_allclose(y_c, 1.0 - (1.0 + W_C * t) * np.exp(-W_C * t), atol=1e-12)
    np.testing.assert_array_equal(value[: k0 - 1], 0.0)


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_starts_at_rest_on_first_sample(rate_hz: float) -> None:
    """x_{−1} = [m_0, 0]: a constant input stays exactly constant with zero derivative."""
    filt = DiscreteFilter.design(W_C, ZETA_C, 1.0 / rate_hz)
    m = np.full((50, 3), [9.81, -0.3, 421.7])
    value, deriv = filt.filter_series(m)
    np.testing.assert_allclose(value, m, rtol=1e-13)
    np.testing.assert_allclose(deriv, 0.0, atol=1e-9)
    stepped = step_through(filt, m)
    np.testing.assert_allclose(stepped[..., 0], m, rtol=1e-13)
    np.testing.assert_allclose(stepped[..., 1], 0.0, atol=1e-9)
    np.testing.assert_array_equal(filt.initial_state(m[0]), [[9.81, 0], [-0.3, 0], [421.7, 0]])


@pytest.mark.parametrize("rate_hz", RATES_HZ)
def test_series_equals_stepping_on_random_input(rate_hz: float) -> None:
    rng = np.random.default_rng(7)
    filt = DiscreteFilter.design(W_C, ZETA_C, 1.0 / rate_hz)
    m = 400.0 + 30.0 * rng.normal(size=(300, 6))
    value, deriv = filt.filter_series(m)
    stepped = step_through(filt, m)
    np.testing.assert_allclose(value, stepped[..., 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(deriv, stepped[..., 1], rtol=0, atol=1e-8)


def test_derivative_of_a_ramp_is_its_slope() -> None:
    """A ramp of slope c: y follows it with slope c, lagging by 2ζ/ω_c; ẏ ≈ c."""
    dt = 1.0 / 500.0
    filt = DiscreteFilter.design(W_C, ZETA_C, dt)
    t = np.arange(1000, dtype=np.float64) * dt
    value, deriv = filt.filter_series(3.0 * t)
    # Per tick the value rises by exactly c dt; at the sample instants ẏ carries the staircase's
    # periodic ripple (≈ −0.33 % at 500 Hz), so it equals c only to O(ω_c dt²).
    np.testing.assert_allclose(np.diff(value[-100:]) / dt, 3.0, rtol=1e-9)
    np.testing.assert_allclose(deriv[-100:], 3.0, rtol=4e-3)
    # ZOH holds m_k over (t_{k−1}, t_k]: the held ramp leads by dt/2 on top of the filter lag.
    lag = 2 * ZETA_C / W_C - dt / 2
    # (the staircase ripple shifts this by 4.4e-8 s, i.e. O(ω_c dt³))
    np.testing.assert_allclose(value[-100:], 3.0 * (t[-100:] - lag), rtol=0, atol=2e-7)


def test_derivative_matches_finite_difference_of_smooth_signal() -> None:
    """ẏ_k ≈ (y_{k+1} − y_{k−1}) / 2dt on a smooth input; the gap shrinks as dt²."""
    errors = []
    for rate_hz in (1000.0, 500.0, 250.0):
        dt = 1.0 / rate_hz
        filt = DiscreteFilter.design(W_C, ZETA_C, dt)
        t = np.arange(0.0, 4.0, dt)
        m = np.sin(2 * np.pi * 1.5 * t) + 0.5 * np.cos(2 * np.pi * 0.7 * t)
        value, deriv = filt.filter_series(m)
        central = (value[2:] - value[:-2]) / (2 * dt)
        settled = slice(int(0.5 / dt), None)  # skip the start-up transient
        errors.append(np.max(np.abs(central[settled] - deriv[1:-1][settled])))
        assert np.max(np.abs(deriv)) == pytest.approx(11.4, abs=0.3)
    # measured: 0.0094, 0.038, 0.150 against a derivative amplitude of ≈ 11.4
    assert errors[1] < 0.005 * 11.4
    assert errors[1] / errors[0] == pytest.approx(4.0, rel=0.05)
    assert errors[2] / errors[1] == pytest.approx(4.0, rel=0.05)


def test_design_depends_on_sample_time() -> None:
    """Discretised for the controller's own dt: A_d = exp(A dt)."""
    fast = DiscreteFilter.design(W_C, ZETA_C, 1.0 / 500.0)
    slow = DiscreteFilter.design(W_C, ZETA_C, 1.0 / 50.0)
    np.testing.assert_allclose(fast.ad @ fast.ad, DiscreteFilter.design(W_C, ZETA_C, 1 / 250).ad)
    # exp(A dt) of the critically damped pair: e^{−ω dt} [[1 + ω dt, dt], [−ω² dt, 1 − ω dt]].
    dt = slow.dt
    e = np.exp(-W_C * dt)
    expected = e * np.array([[1 + W_C * dt, dt], [-(W_C**2) * dt, 1 - W_C * dt]])
    np.testing.assert_allclose(slow.ad, expected, rtol=1e-12, atol=1e-15)


def test_series_filter_equals_the_flight_codes_tick_filter_bit_for_bit() -> None:
    """The replay's whole-series filter and the simulator's per-tick kernel give equal bits."""
    from fahex_analysis.control import kernels

    filt = DiscreteFilter.design(W_C, ZETA_C, 1.0 / 500.0)
    m = np.random.default_rng(3).normal(size=(400, 3)).cumsum(axis=0)
    value, deriv = filt.filter_series(m)
    prm = np.zeros(kernels.N_PRM)
    prm[13:17], prm[17:19] = filt.ad.ravel(), filt.bd
    for c in range(3):
        state = np.array([m[0, c], 0.0])  # at rest on the first sample, as start_rows sets it
        for k in range(len(m)):
            kernels._filter_row(state, 0, m[k, c], prm)
            assert value[k, c] == state[0] and deriv[k, c] == state[1]
