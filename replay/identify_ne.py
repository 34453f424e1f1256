"""The Newton–Euler least squares of identify: residuals, their Jacobian, the joint fit.

θ (``THETA_NAMES``, scaled for conditioning): c_f,i / c_f nominal (6), (c_τ/c_f) / nominal,
CoM offset [mm] (3), J / J nominal (3), drag [N/(m/s)²] (3), and the ESC latency [ms] — fitted
jointly with the rest, because a rotor input shifted in time is partly absorbed by c_f and J
(fitting it in turn biases it and leaves its interval the conditional one). The accelerometer
bias is a track fitted beforehand to the motion capture (``bias_track``), whose error the
intervals carry (``_two_step_cov``). Equations: docs/identification.md#equations; intervals:
docs/identification.md#intervals.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.replay.identify_model import CF_NAMES, COM_NAMES, DRAG_NAMES, INERTIA_NAMES
from fahex_analysis.replay.identify_stats import estimating_cov
from fahex_analysis.vehicle import VehicleConfig, rotor_axes, rotor_positions, spin_directions

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

THETA_NAMES = (*CF_NAMES, "ctau_over_cf", *COM_NAMES, *INERTIA_NAMES, *DRAG_NAMES, "latency_esc")
K_INDEX = THETA_NAMES.index("ctau_over_cf")
LATENCY_INDEX = THETA_NAMES.index("latency_esc")
INERTIA_SLICE = slice(THETA_NAMES.index(INERTIA_NAMES[0]), THETA_NAMES.index(INERTIA_NAMES[2]) + 1)
LATENCY_UNIT_S = 1e-3  # θ's latency is in ms


@dataclass(frozen=True)
class Fit:
    """Filtered, decimated Newton–Euler signals of one log at one ESC latency."""

    u: Array  # (n, 6) w|w| of the rotors at the sample instants (the force equation's input)
    du: Array  # (n, 6) its derivative with respect to the ESC latency [1/s]
    u_torque: Array  # (n, 6) the torque equation's input (identify.py: with the rotor ripple)
    du_torque: Array  # (n, 6)
    acc: Array  # (n, 3) specific force (accelerometer, its bias not removed)
    sf_mocap: Array  # (n, 3) the motion capture's specific force Rᵀ(p̈ + g e3), body axes
    basis: Array  # (n, K) the accelerometer bias's drift basis (``bias_track``)
    w: Array  # (n, 3) angular rate
    dw: Array  # (n, 3) angular acceleration
    v_body: Array  # (n, 3) velocity in body axes (drag)
    bias: Array  # (n, 3) accelerometer bias: acc − sf_mocap fitted on the basis
    lateral_n: float  # RMS of the lateral body force m·a_xy [N]
    n_full: int  # samples at the IMU rate behind the n kept


# One log's signals at an ESC latency [s] (identify.py: interpolated, filtered, cached).
Source = Callable[[float], Fit]


class Model:
    """Newton–Euler residuals and their Jacobian in θ (THETA_NAMES) and the accelerometer bias."""

    def __init__(self, config: VehicleConfig) -> None:
        self.mass = config.mass_kg
        self.cf = config.cf
        self.ratio = config.ctau_over_cf_m
        self.inertia = np.asarray(config.inertia_kg_m2)
        self.pos = rotor_positions(config)
        self.axes = rotor_axes(config)
        self.spin = spin_directions()
        self.arm = np.cross(self.pos, self.axes)  # (6, 3) p_i × n_i
        self.drag_dir = self.spin[:, None] * self.axes  # (6, 3) s_i n_i

    def nominal_theta(self, drag: Sequence[float]) -> Array:
        return np.array([*np.ones(6), 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, *drag, 0.0])

    def latency_s(self, theta: Array) -> float:
        return float(theta[LATENCY_INDEX] * LATENCY_UNIT_S)

    def _lever(self, theta: Array) -> Array:
        com = 1e-3 * theta[7:10]
        lever = self.arm - np.cross(com, self.axes) + self.ratio * theta[6] * self.drag_dir
        return np.asarray(lever)

    def residuals(self, theta: Array, fit: Fit) -> Array:
        """Force [N] and torque [N·m] residuals (n, 6): model minus measurement."""
        cf = self.cf * theta[:6]
        drag = theta[13:16]
        inertia = self.inertia * theta[10:13]
        r_f = (fit.u * cf) @ self.axes - drag * fit.v_body * np.abs(fit.v_body)
        r_f -= self.mass * (fit.acc - fit.bias)
        r_t = (fit.u_torque * cf) @ self._lever(theta)
        r_t -= inertia * fit.dw + np.cross(fit.w, inertia * fit.w)
        return np.concatenate((r_f, r_t), axis=1)

    def jacobian(self, theta: Array, fit: Fit) -> Array:
        """∂ residuals / ∂ θ, (n, 6, len(THETA_NAMES)); the latency column from the inputs'
        latency derivatives. (∂/∂ bias is +m I in the force rows.)"""
        n = len(fit.u)
        lever = self._lever(theta)
        cf = self.cf * theta[:6]
        jac = np.zeros((n, 6, len(THETA_NAMES)))
        jac[:, 0:3, 0:6] = (fit.u * self.cf)[:, None, :] * self.axes.T[None]
        jac[:, 3:6, 0:6] = (fit.u_torque * self.cf)[:, None, :] * lever.T[None]
        thrust_t = fit.u_torque * cf
        jac[:, 3:6, 6] = self.ratio * (thrust_t @ self.drag_dir)
        torque_force = thrust_t @ self.axes
        eye = np.eye(3)
        for a in range(3):
            jac[:, 3:6, 7 + a] = -1e-3 * np.cross(eye[a], torque_force)  # −(e_a × F) per mm
            jw = self.inertia[a] * fit.w[:, a : a + 1] * eye[a]
            jac[:, 3:6, 10 + a] = -(self.inertia[a] * fit.dw[:, a : a + 1] * eye[a])
            jac[:, 3:6, 10 + a] -= np.cross(fit.w, jw)
            jac[:, a, 13 + a] = -fit.v_body[:, a] * np.abs(fit.v_body[:, a])
        jac[:, 0:3, LATENCY_INDEX] = (fit.du * cf * LATENCY_UNIT_S) @ self.axes
        jac[:, 3:6, LATENCY_INDEX] = (fit.du_torque * cf * LATENCY_UNIT_S) @ lever
        return jac


@dataclass(frozen=True)
class JointFit:
    """A Newton–Euler fit: θ, the covariance of its free entries (θ's units), residual RMS."""

    theta: Array
    cov: Array
    free: BoolArray
    rms_f: float  # [N]
    rms_t: float  # [N·m]
    n: int  # samples fitted
    weights: Array  # (2,) force and torque weights the fit used
    fits: tuple[Fit, ...]  # the signals at the fitted latency


class _Problem:
    """The weighted least squares over the free θ, the accelerometer bias tracks held."""

    def __init__(
        self, model: Model, sources: Sequence[Source], theta: Array, free: BoolArray
    ) -> None:
        self.model, self.sources, self.theta, self.free = model, sources, theta, free
        self.weights = np.ones(2)
        self._cache: tuple[float, list[Fit]] | None = None

    def unpack(self, x: Array) -> tuple[Array, list[Fit]]:
        th = self.theta.copy()
        th[self.free] = x
        d = self.model.latency_s(th)
        if self._cache is None or self._cache[0] != d:  # θ steps keep the latency's signals
            self._cache = (d, [source(d) for source in self.sources])
        return th, self._cache[1]

    def residuals(self, x: Array) -> list[Array]:
        """Per log (n, 6), divided by the weights."""
        th, fits = self.unpack(x)
        scale = np.repeat(self.weights, 3)
        return [self.model.residuals(th, f) / scale for f in fits]

    def jacobians(self, x: Array) -> list[Array]:
        """Per log (n, 6, free θ), divided by the weights."""
        th, fits = self.unpack(x)
        scale = np.repeat(self.weights, 3)[None, :, None]
        return [self.model.jacobian(th, f)[:, :, self.free] / scale for f in fits]

    def fun(self, x: Array) -> Array:
        return np.concatenate([r.ravel() for r in self.residuals(x)])

    def jac(self, x: Array) -> Array:
        return np.concatenate([j.reshape(-1, len(x)) for j in self.jacobians(x)])


def bias_track(acc: Array, sf_mocap: Array, t: Array, knot_s: float) -> tuple[Array, Array]:
    """The accelerometer bias along a log: acc − sf_mocap fitted by least squares on hat
    functions of knots every ≈ ``knot_s`` (at least a line). Returns (basis (n, K), bias (n, 3)).

    The bias walks (a random walk over a minute is comparable to the drag's force at walking
    speed); a constant would leave the walk in the residuals, common to whole manoeuvres."""
    k = max(2, math.ceil((t[-1] - t[0]) / knot_s) + 1)
    knots = np.linspace(t[0], t[-1], k)
    basis = np.stack([np.interp(t, knots, np.eye(k)[j]) for j in range(k)], axis=1)
    coef = np.linalg.lstsq(basis, acc - sf_mocap, rcond=None)[0]
    return basis, np.asarray(basis @ coef)


def _two_step_cov(model: Model, problem: _Problem, x: Array) -> Array:
    """Covariance of the free θ that carries the error of the accelerometer bias tracks.

    Each log's bias is fitted to the accelerometer minus the motion capture before θ, so its
    error is common to whole stretches of the log: a fit that held it as exact would leave it
    out of every interval (the drag's and c_f's most). θ's influence function gains that of
    the track (Newey 1984): per sample h = Jᵀ r + C G⁻¹ Φᵀ ε, with Φ the basis, G = ΦᵀΦ,
    ε the track's residual and C = Σ Jᵀ ∂r/∂b Φ (∂r/∂b = m I / w_f in the force rows)."""
    _, fits = problem.unpack(x)
    jacs, res = problem.jacobians(x), problem.residuals(x)
    scores, a_terms = [], []
    for f, jac, r in zip(fits, jacs, res, strict=True):
        eps = f.acc - f.sf_mocap - f.bias  # (n, 3)
        gram_inv = np.linalg.pinv(f.basis.T @ f.basis)
        force_jac = jac[:, 0:3, :] * (model.mass / problem.weights[0])  # (n, 3, p)
        c = np.einsum("nap,nk->apk", force_jac, f.basis)  # (3, p, K)
        spread = np.einsum("apk,kl,nl,na->np", c, gram_inv, f.basis, eps)
        scores.append(np.einsum("nkp,nk->np", jac, r) + spread)
        a_terms.append(np.einsum("nkp,nkq->npq", jac, jac))
    return estimating_cov(scores, a_terms)


def solve(
    model: Model,
    sources: Sequence[Source],
    theta0: Array,
    free: BoolArray,
    *,
    start: Array | None = None,
    weights: Array | None = None,
) -> JointFit:
    """Weighted nonlinear least squares over the free θ (Levenberg–Marquardt, analytic
    Jacobian), each equation block weighted by its residual RMS (two passes unless
    ``weights`` are given); then ``_two_step_cov`` of the free θ."""
    from scipy.optimize import least_squares

    theta = (theta0 if start is None else start).copy()
    theta[~free] = theta0[~free]
    problem = _Problem(model, sources, theta, free)
    if weights is not None:
        problem.weights = weights
    x = theta[free]
    for _ in range(1 if weights is not None else 2):
        x = least_squares(problem.fun, x, jac=problem.jac, method="lm", x_scale="jac").x
        if weights is None:
            raw = [r * np.repeat(problem.weights, 3) for r in problem.residuals(x)]
            rms = [float(np.sqrt(np.mean(np.concatenate([r[:, k] for r in raw]) ** 2)))
                   for k in (slice(0, 3), slice(3, 6))]  # fmt: skip
            problem.weights = np.maximum(rms, [1e-9, 1e-12])
    th, fits = problem.unpack(x)
    raw = [r * np.repeat(problem.weights, 3) for r in problem.residuals(x)]
    rms_f = float(np.sqrt(np.mean(np.concatenate([r[:, 0:3] for r in raw]) ** 2)))
    rms_t = float(np.sqrt(np.mean(np.concatenate([r[:, 3:6] for r in raw]) ** 2)))
    cov = _two_step_cov(model, problem, x)
    n = sum(len(f.u) for f in fits)
    return JointFit(th, cov, free.copy(), rms_f, rms_t, n, problem.weights.copy(), tuple(fits))
