"""Interval covariances of identify's least-squares fits (docs/identification.md#intervals).

The residuals of an identification are coloured: every signal is low-passed, and the misfit
changes from manoeuvre to manoeuvre. ``sandwich_cov`` gives the covariance of a least-squares
estimate as, per parameter, the larger of the Newey–West HAC sandwich (Bartlett kernel, Andrews
bandwidth) and a linearised delete-a-block jackknife over ``JACKKNIFE_BLOCKS`` stretches of
flight, scaled to its Student quantile. Both take a least-squares problem as its Jacobian and
residuals per log (logs independent); ``joint_cov`` builds them by central differences.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

Z95 = 1.959963984540054
JACKKNIFE_BLOCKS = 10
_MIN_BLOCK = 20  # samples: a shorter fit gets the HAC covariance alone


def blocks(n: int, k: int) -> list[slice]:
    """``k`` contiguous stretches covering ``range(n)``."""
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in itertools.pairwise(edges) if b > a]


def hac_cov(scores: Sequence[Array], a_matrix: Array) -> Array:
    """Newey–West sandwich A⁻¹ S A⁻ᵀ from per-log score series (n_k, p); Andrews bandwidth."""
    p = a_matrix.shape[0]
    num = den = 0.0
    n_total = 0
    for g in scores:  # Andrews (1991) AR(1) plug-in for the Bartlett kernel, within each log
        n_total += len(g)
        for j in range(p):
            x = g[:, j]
            if len(x) < 3 or np.std(x) == 0:
                continue
            x = x / np.std(x)  # every parameter weighs alike, whatever its unit
            rho = float(np.clip(np.corrcoef(x[:-1], x[1:])[0, 1], -0.97, 0.97))
            s4 = float(np.var(x[1:] - rho * x[:-1])) ** 2
            num += 4 * rho**2 * s4 / ((1 - rho) ** 6 * (1 + rho) ** 2)
            den += s4 / (1 - rho) ** 4
    alpha = num / den if den > 0 else 0.0
    lags = max(4, math.ceil(1.1447 * (alpha * n_total) ** (1 / 3)))
    s = np.zeros((p, p))
    for g in scores:
        s += g.T @ g
        for lag in range(1, min(lags, len(g) - 1) + 1):
            gamma = g[lag:].T @ g[:-lag]
            s += (1 - lag / (lags + 1)) * (gamma + gamma.T)
    a_inv = np.linalg.pinv(a_matrix)
    return np.asarray(a_inv @ s @ a_inv.T)


def _jackknife_var(
    scores: Sequence[Array], a_terms: Sequence[Array], a_matrix: Array
) -> Array | None:
    """Per parameter, the linearised delete-a-block jackknife variance (one Newton step
    without each of ``JACKKNIFE_BLOCKS`` stretches of flight, shared out over the logs by
    length), scaled to the Student quantile of its B − 1 degrees of freedom; None when the
    fit is too short. A stretch holds whole manoeuvres (a few seconds), so misfit common to
    a manoeuvre counts once per stretch."""
    from scipy.stats import t as student

    total = sum(len(g) for g in scores)
    if total < _MIN_BLOCK * JACKKNIFE_BLOCKS:
        return None
    grad = sum(g.sum(axis=0) for g in scores)
    estimates = []
    for g, a_n in zip(scores, a_terms, strict=True):
        k = max(2, round(JACKKNIFE_BLOCKS * len(g) / total))
        for part in blocks(len(g), k):
            a_b = a_matrix - a_n[part].sum(axis=0)
            g_b = grad - g[part].sum(axis=0)
            estimates.append(-np.linalg.lstsq(a_b, g_b, rcond=None)[0])
    b = len(estimates)
    var = (b - 1) * np.var(np.array(estimates), axis=0)
    return np.asarray(var * (float(student.ppf(0.975, b - 1)) / Z95) ** 2)


def estimating_cov(scores: Sequence[Array], a_terms: Sequence[Array]) -> Array:
    """Covariance of an M-estimator Σ g_n(φ) = 0 from each log's per-sample estimating
    functions g (n, p) and their derivatives ∂g_n/∂φ (n, p, p): per parameter the larger of the
    HAC sandwich and the jackknife, HAC's correlations kept. A least-squares fit has
    g_n = J_nᵀ r_n and ∂g_n/∂φ = J_nᵀ J_n (``sandwich_cov``); a two-step one stacks the first
    step's functions, whose error the second step then carries (identify_ne.solve)."""
    a_matrix = np.asarray(sum(a.sum(axis=0) for a in a_terms))
    cov = hac_cov(scores, a_matrix)
    jack = _jackknife_var(scores, a_terms, a_matrix)
    if jack is None:
        return cov
    grow = np.sqrt(np.maximum(jack / np.maximum(np.diag(cov), 1e-300), 1.0))
    return np.asarray(cov * np.outer(grow, grow))


def sandwich_cov(jacs: Sequence[Array], residuals: Sequence[Array]) -> Array:
    """``estimating_cov`` of a least-squares estimate from each log's Jacobian (n, k, p) and
    residuals (n, k) at it."""
    scores = [np.einsum("nkp,nk->np", j, r) for j, r in zip(jacs, residuals, strict=True)]
    return estimating_cov(scores, [np.einsum("nkp,nkq->npq", j, j) for j in jacs])


def joint_cov(residual: Callable[[Array], Array], x: Array, h: Array) -> tuple[Array, Array]:
    """``sandwich_cov`` of a least-squares estimate ``x`` (p,) of ``residual(x)`` (time,
    equations), its Jacobian by central differences of steps ``h``; and the residuals at x."""
    r = residual(x)
    p = len(x)
    eye = np.eye(p)
    jac = np.stack(
        [
            (residual(x + h[j] * eye[j]) - residual(x - h[j] * eye[j])) / (2 * h[j])
            for j in range(p)
        ],
        axis=-1,
    )  # (time, equations, p)
    return sandwich_cov([jac], [r]), r


def scalar_se(residual: Callable[[float], Array], x: float, h: float) -> float:
    """Standard error of a one-parameter least-squares estimate ``x`` (``joint_cov``)."""
    d = (residual(x + h) - residual(x - h)) / (2 * h)
    if float(np.sum(d * d)) == 0:
        return math.inf
    cov, _ = joint_cov(lambda v: residual(float(v[0])), np.array([x]), np.array([h]))
    return float(np.sqrt(max(cov[0, 0], 0.0)))
