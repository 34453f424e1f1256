"""The random streams of a batch, drawn per run from its own seed, and the IMU noise model.

Drawing everything before the loop, run by run, makes a run's log independent of which runs
share its batch, and the loop free of random-number calls.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.errors import ConfigError
from fahex_analysis.sim.disturbance import turbulence
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.scenario import RunSpec
from fahex_analysis.vehicle import N_ROTORS, VehicleConfig, rotor_axes

Array = NDArray[np.float64]

TURBULENCE_RATE_HZ = 100.0


def rotor_plane_basis(config: VehicleConfig) -> tuple[Array, Array]:
    """Two unit vectors per rotor perpendicular to its thrust axis, (6, 3) each."""
    n = rotor_axes(config)
    ref = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    return e1, e2


# Spread of the per-rotor vibration amplitude scale U(0.7, 1.3): E[s²] = 1 + 0.6² / 12.
_VIB_AMP_MEAN_SQUARE = 1.0 + 0.6**2 / 12.0


def imu_noise_sigma(config: VehicleConfig, sim: SimParams) -> Array:
    """σ per axis of the IMU's error [accel xyz m/s², gyro xyz rad/s]; (6,): experiment 5's unit.

    ``sim.injected_noise_basis`` says what "the IMU's nominal noise variance" is:
    ``"hover"`` (default): the variance of the IMU's error in nominal hover, white noise plus
    rotor vibration — what a lab estimates from its own hover logs; ``"datasheet"``: the white
    noise of the data-sheet densities only (then vibration dwarfs even 31 σ²).
    """
    white_a = sim.imu_accel_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    white_g = sim.imu_gyro_noise_density * math.sqrt(sim.imu_rate_hz / 2)
    white = np.array([white_a] * 3 + [white_g] * 3)
    if sim.injected_noise_basis == "datasheet":
        return white
    if sim.injected_noise_basis != "hover":
        raise ConfigError(
            f"injected_noise_basis must be 'hover' or 'datasheet', got {sim.injected_noise_basis!r}"
        )
    # Each rotor adds A s (cos φ e1 + sin φ e2) with a uniform phase: per-axis variance
    # A² E[s²] (e1² + e2²) / 2, summed over the rotors (independent phases).
    e1, e2 = rotor_plane_basis(config)
    per_axis = 0.5 * _VIB_AMP_MEAN_SQUARE * (e1**2 + e2**2).sum(axis=0)
    vib = np.concatenate((sim.vibration_accel**2 * per_axis, sim.vibration_gyro**2 * per_axis))
    return np.sqrt(white**2 + vib)


@dataclass
class Streams:
    """Random streams of one batch, drawn per run: arrays (n, B, k)."""

    imu_noise: Array
    accel_bias: Array
    gyro_bias: Array
    vicon_noise: Array
    injected: Array
    turbulence: Array
    vib_amp: Array  # (B, 6) per-rotor imbalance scale
    vib_phase: Array  # (B, 6)
    p0: Array  # (B, 3)
    att0: Array  # (B, 3) rotation vector
    est_noise: Array  # (B, 6) initial estimator error


def draw_streams(
    specs: Sequence[RunSpec], n_imu: int, n_vic: int, n_ctrl: int, n_turb: int, sim: SimParams
) -> Streams:
    per_run: list[dict[str, Array]] = []
    dt_imu = 1.0 / sim.imu_rate_hz
    for spec in specs:
        rng = np.random.default_rng(spec.seed)
        d: dict[str, Array] = {}
        d["p0"] = rng.normal(0.0, sim.init_position_sigma, 3)
        d["att0"] = rng.normal(0.0, math.radians(sim.init_attitude_sigma_deg), 3)
        d["est_noise"] = rng.normal(0.0, 1.0, 6)
        d["imu_noise"] = rng.standard_normal((n_imu, 6))
        walk_a = rng.standard_normal((n_imu, 3)) * sim.imu_accel_bias_walk * math.sqrt(dt_imu)
        walk_g = rng.standard_normal((n_imu, 3)) * sim.imu_gyro_bias_walk * math.sqrt(dt_imu)
        d["accel_bias"] = rng.normal(0.0, sim.imu_accel_bias_sigma, 3) + np.cumsum(walk_a, 0)
        d["gyro_bias"] = rng.normal(0.0, sim.imu_gyro_bias_sigma, 3) + np.cumsum(walk_g, 0)
        d["vicon_noise"] = rng.standard_normal((n_vic, 6))
        d["injected"] = rng.standard_normal((n_ctrl, 6))
        d["vib_amp"] = rng.uniform(0.7, 1.3, N_ROTORS)  # see _VIB_AMP_MEAN_SQUARE
        d["vib_phase"] = rng.uniform(0.0, 2 * math.pi, N_ROTORS)
        d["turbulence"] = turbulence(rng, n_turb, 1.0 / TURBULENCE_RATE_HZ, sim)
        per_run.append(d)

    def stack(key: str, axis: int = 1) -> Array:
        return np.stack([d[key] for d in per_run], axis=axis)

    return Streams(
        imu_noise=stack("imu_noise"),
        accel_bias=stack("accel_bias"),
        gyro_bias=stack("gyro_bias"),
        vicon_noise=stack("vicon_noise"),
        injected=stack("injected"),
        turbulence=stack("turbulence"),
        vib_amp=stack("vib_amp", 0),
        vib_phase=stack("vib_phase", 0),
        p0=stack("p0", 0),
        att0=stack("att0", 0),
        est_noise=stack("est_noise", 0),
    )
