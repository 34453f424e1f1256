"""Disturbances of the experiments: exp2's string load, exp3's turbulent fan jet."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.sim.params import SimParams

Array = NDArray[np.float64]


def load_tension(t: float, on_s: float, off_s: float, params: SimParams) -> float:
    """String tension [N] at time t: an under-damped take-up after ``on_s`` (the falling mass is
    caught), a quick exponential release after ``off_s`` (the mass is lifted); never negative."""
    if t < on_s:
        return 0.0
    w, z = params.load_takeup_w, params.load_takeup_zeta
    wd = w * np.sqrt(1.0 - z * z)

    def takeup(tau: float) -> float:
        decay = np.exp(-z * w * tau)
        return float(1.0 - decay * (np.cos(wd * tau) + z / np.sqrt(1 - z * z) * np.sin(wd * tau)))

    if t < off_s:
        return max(0.0, params.load_force * takeup(t - on_s))
    at_off = max(0.0, params.load_force * takeup(off_s - on_s))
    return at_off * float(np.exp(-(t - off_s) / params.load_release_tau))


def turbulence(rng: np.random.Generator, n: int, dt: float, params: SimParams) -> Array:
    """Unit-variance first-order (Gauss-Markov) turbulence, 3 axes; (n, 3)."""
    from scipy.signal import lfilter

    a = np.exp(-dt / params.turbulence_time_constant)
    white = rng.standard_normal((n, 3)) * np.sqrt(1.0 - a * a)
    x0 = rng.standard_normal(3)
    # x_k = a x_{k-1} + white_k from x_{-1} = x0 (lfilter: the same products and sums).
    out, _ = lfilter([1.0], [1.0, -a], white, axis=0, zi=(a * x0)[None, :])
    return np.asarray(out, dtype=np.float64)


def jet_speed_field(p: Array, params: SimParams) -> Array:
    """Mean jet wind speed [m/s] at world positions p (B, 3); the jet's axis from the fan."""
    fan = np.asarray(params.fan_position)
    axis = np.asarray(params.fan_direction) / np.linalg.norm(params.fan_direction)
    rel = p - fan
    along = (rel * axis).sum(axis=-1)
    perp = rel - along[:, None] * axis
    dist_perp2 = np.sum(perp * perp, axis=-1)
    # Normalised so the speed on the axis at 2 m from the fan is jet_speed.
    decay = (1.0 + 2.0 / params.jet_decay_length) / (
        1.0 + np.maximum(along, 0.0) / params.jet_decay_length
    )
    profile = np.exp(-0.5 * dist_perp2 / params.jet_width**2)
    return np.where(along > 0.0, params.jet_speed * decay * profile, 0.0)


def jet_direction(params: SimParams) -> Array:
    """Unit direction of the jet (world)."""
    d = np.asarray(params.fan_direction, dtype=float)
    return d / np.linalg.norm(d)
