"""INDI's second-order low-pass filter, discretised exactly for the controller's sample time.

Continuous: state x = [y, ẏ], ẋ = A x + B m with A = [[0, 1], [−ω_c², −2ζ_c ω_c]], B = [0, ω_c²],
so the second state is the filtered derivative (used for ω̇₀).

Discrete (exact, zero-order hold): at tick k the newest sample m_k is taken as the input held over
the interval (t_{k−1}, t_k] that it summarises, so ``x_k = A_d x_{k−1} + B_d m_k`` and the outputs
are read from x_k. This uses the latest sample without an extra tick of delay, and the step
response equals the continuous one at the sample instants (the step entering at t_{k0−1}).

Initial state (the rule the flight code and the replay share): the filter starts at rest on the
first sample, x_{−1} = [m_0, 0], so x_0 = [m_0, 0].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DiscreteFilter:
    """The exact discretisation of H(s) for sample time ``dt``; ``ad`` (2, 2), ``bd`` (2,)."""

    ad: Array
    bd: Array
    dt: float

    @classmethod
    def design(cls, w_c: float, zeta_c: float, dt: float) -> DiscreteFilter:
        """Zero-order-hold discretisation of the second-order low-pass at sample time dt [s]."""
        a = np.array([[0.0, 1.0], [-(w_c**2), -2.0 * zeta_c * w_c]])
        b = np.array([0.0, w_c**2])
        aug = np.zeros((3, 3))
        aug[:2, :2] = a * dt
        aug[:2, 2] = b * dt
        from scipy.linalg import expm  # scipy where it is used: importing control stays light

        phi = expm(aug)
        return cls(ad=phi[:2, :2].copy(), bd=phi[:2, 2].copy(), dt=dt)

    def initial_state(self, m0: Array) -> Array:
        """State at rest on the first sample: shape (..., 2) from m0 (...)."""
        return np.stack((m0, np.zeros_like(m0)), axis=-1)

    def step(self, x_prev: Array, m: Array) -> Array:
        """x_k = A_d x_{k−1} + B_d m_k; x (..., 2), m (...) → new x (..., 2)."""
        # einsum, not matmul: identical bits whatever the batch size (see law.matvec).
        return np.einsum("ij,...j->...i", self.ad, x_prev) + m[..., None] * self.bd

    def transfer_functions(self) -> tuple[Array, Array, Array]:
        """(b_value, b_derivative, a): m → y and m → ẏ as polynomials in z⁻¹ (the DC gains)."""
        a11, a12, a21, a22 = self.ad[0, 0], self.ad[0, 1], self.ad[1, 0], self.ad[1, 1]
        den = np.array([1.0, -(a11 + a22), a11 * a22 - a12 * a21])
        # adj(I − A_d z⁻¹) = I + z⁻¹ [[−a22, a12], [a21, −a11]]
        adj1 = np.array([[-a22, a12], [a21, -a11]])
        b_val = np.array([self.bd[0], (adj1 @ self.bd)[0]])
        b_der = np.array([self.bd[1], (adj1 @ self.bd)[1]])
        return b_val, b_der, den

    def filter_series(self, m: Array) -> tuple[Array, Array]:
        """Filter a whole series along axis 0 from rest on m[0]; (T, ...) → (value, derivative).

        The same recurrence, in the same order, as the flight code's per-tick filter (the
        compiled ``kernels.filter_series_rows``), not scipy's lfilter: equal bits, and no
        import of scipy.signal (~1 s: it loads scipy.stats, optimize, interpolate).
        """
        from fahex_analysis.control import kernels

        series = np.asarray(m, dtype=np.float64)
        if series.size == 0:
            return series.copy(), series.copy()
        flat = np.ascontiguousarray(series.reshape(series.shape[0], -1))
        value, deriv = np.empty_like(flat), np.empty_like(flat)
        kernels.filter_series_rows(flat, kernels.filter_prm(self.ad, self.bd), value, deriv)
        return value.reshape(series.shape), deriv.reshape(series.shape)
