"""The vehicle: geometry, rotor frames, allocation matrix F_B, limits, nominal and plant values.

``VehicleConfig`` is read from a TOML file (default ``data/vehicle/fahex.toml``, shipped as package
data). ``control_model(config, cf_scale)`` is what a controller believes; ``plant_model(config)`` is
the simulator's true vehicle. Conventions: body frame x forward, y left, z up, origin at the
(nominal) centre of mass; rotor i thrust axis ``n_i = Rz(ψ_i) Rx(α_i) e3``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.errors import ConfigError

Array = NDArray[np.float64]
G = 9.81  # m/s^2, gravity used throughout the project (spec)
N_ROTORS = 6
HZ_TO_RAD_S = 2.0 * math.pi


@dataclass(frozen=True)
class PlantDeviation:
    """How the true vehicle differs from the nominal one."""

    cf_scale: tuple[float, ...]
    ctau_scale: float
    mass_scale: float
    inertia_scale: tuple[float, float, float]
    com_offset_m: tuple[float, float, float]
    drag_coefficient: tuple[float, float, float]


@dataclass(frozen=True)
class VehicleConfig:
    """Nominal vehicle parameters plus the plant deviation (one TOML file)."""

    mass_kg: float
    arm_length_m: float
    tilt_deg: float
    arm_azimuth_step_deg: float
    inertia_kg_m2: tuple[float, float, float]
    thrust_to_weight: float
    ctau_over_cf_m: float
    speed_min_hz: float
    speed_max_hz: float
    motor_time_constant_s: float
    plant: PlantDeviation

    @property
    def speed_min_rad_s(self) -> float:
        return self.speed_min_hz * HZ_TO_RAD_S

    @property
    def speed_max_rad_s(self) -> float:
        return self.speed_max_hz * HZ_TO_RAD_S

    @property
    def cf(self) -> float:
        """Nominal rotor force coefficient c_f [N s²/rad²] from the thrust-to-weight ratio."""
        return self.thrust_to_weight * self.mass_kg * G / (N_ROTORS * self.speed_max_rad_s**2)

    @property
    def ctau(self) -> float:
        """Nominal yaw-moment coefficient c_τ [N m s²/rad²]."""
        return self.ctau_over_cf_m * self.cf


def default_config_path() -> Path:
    """Path of the vehicle config shipped with the package."""
    return Path(str(resources.files("fahex_analysis.data").joinpath("fahex.toml")))


def _floats(table: dict[str, Any], key: str, n: int, where: str) -> tuple[float, ...]:
    value = table.get(key)
    if not isinstance(value, list) or len(value) != n:
        raise ConfigError(f"{where}: '{key}' must be a list of {n} numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _float(table: dict[str, Any], key: str, where: str) -> float:
    if key not in table:
        raise ConfigError(f"{where}: missing key '{key}'")
    value = table[key]
    if not isinstance(value, int | float):
        raise ConfigError(f"{where}: '{key}' must be a number, got {value!r}")
    return float(value)


def load_vehicle_config(path: Path | None = None) -> VehicleConfig:
    """Read a vehicle TOML file (default: the shipped ``fahex.toml``)."""
    path = default_config_path() if path is None else Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"vehicle config not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    try:
        geo, rotor, plant = raw["geometry"], raw["rotor"], raw["plant"]
    except KeyError as exc:
        raise ConfigError(f"{path}: missing section [{exc.args[0]}]") from exc
    where = str(path)
    inertia = _floats(geo, "inertia", 3, where)
    config = VehicleConfig(
        mass_kg=_float(geo, "mass", where),
        arm_length_m=_float(geo, "arm_length", where),
        tilt_deg=_float(geo, "tilt_deg", where),
        arm_azimuth_step_deg=_float(geo, "arm_azimuth_step_deg", where),
        inertia_kg_m2=(inertia[0], inertia[1], inertia[2]),
        thrust_to_weight=_float(rotor, "thrust_to_weight", where),
        ctau_over_cf_m=_float(rotor, "ctau_over_cf", where),
        speed_min_hz=_float(rotor, "speed_min_hz", where),
        speed_max_hz=_float(rotor, "speed_max_hz", where),
        motor_time_constant_s=_float(rotor, "motor_time_constant", where),
        plant=PlantDeviation(
            cf_scale=_floats(plant, "cf_scale", N_ROTORS, where),
            ctau_scale=_float(plant, "ctau_scale", where),
            mass_scale=_float(plant, "mass_scale", where),
            inertia_scale=_floats(plant, "inertia_scale", 3, where),  # type: ignore[arg-type]
            com_offset_m=_floats(plant, "com_offset", 3, where),  # type: ignore[arg-type]
            drag_coefficient=_floats(plant, "drag_coefficient", 3, where),  # type: ignore[arg-type]
        ),
    )
    if config.mass_kg <= 0 or min(config.inertia_kg_m2) <= 0:
        raise ConfigError(f"{path}: mass and inertia must be positive")
    if not 0 < config.speed_min_hz < config.speed_max_hz:
        raise ConfigError(f"{path}: need 0 < speed_min_hz < speed_max_hz")
    return config


def rotor_positions(config: VehicleConfig) -> Array:
    """Rotor positions p_i in the body frame [m]; (6, 3)."""
    psi = np.deg2rad(config.arm_azimuth_step_deg * np.arange(N_ROTORS))
    length = config.arm_length_m
    return np.stack((length * np.cos(psi), length * np.sin(psi), np.zeros(N_ROTORS)), axis=-1)


def rotor_axes(config: VehicleConfig) -> Array:
    """Thrust axes n_i = Rz(ψ_i) Rx(α_i) e3 in the body frame, α_i = (−1)^(i−1) tilt; (6, 3)."""
    psi = np.deg2rad(config.arm_azimuth_step_deg * np.arange(N_ROTORS))
    alpha = np.deg2rad(config.tilt_deg) * spin_directions()
    # Rx(α) e3 = (0, −sin α, cos α); then rotate by ψ about z.
    nx = np.sin(psi) * np.sin(alpha)
    ny = -np.cos(psi) * np.sin(alpha)
    nz = np.cos(alpha)
    return np.stack((nx, ny, nz), axis=-1)


def spin_directions() -> Array:
    """(−1)^(i−1) for rotors i = 1..6: the tilt sign and the yaw-moment sign; (6,)."""
    return np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])


def allocation_matrices(
    positions: Array, axes: Array, cf: Array | float, ctau: Array | float
) -> tuple[Array, Array]:
    """F1 (force) and F2 (torque) body-frame effectiveness, each (3, 6): f = F1 u, τ = F2 u."""
    cf_arr = np.broadcast_to(np.asarray(cf, dtype=float), (N_ROTORS,))
    ctau_arr = np.broadcast_to(np.asarray(ctau, dtype=float), (N_ROTORS,))
    f1 = (axes * cf_arr[:, None]).T
    f2 = (
        np.cross(positions, axes) * cf_arr[:, None] + axes * (spin_directions() * ctau_arr)[:, None]
    ).T
    return f1, f2


@dataclass(frozen=True)
class ControlModel:
    """What a controller believes about the vehicle: m, J, F_B and its inverse, speed limits."""

    mass_kg: float
    inertia_kg_m2: Array  # (3, 3)
    f1: Array  # (3, 6)
    f2: Array  # (3, 6)
    speed_min_rad_s: float
    speed_max_rad_s: float
    cf_scale: float = 1.0

    @property
    def f_b(self) -> Array:
        """The 6×6 effectiveness [F1; F2]."""
        return np.vstack((self.f1, self.f2))

    @property
    def f_b_inv(self) -> Array:
        """Inverse of F_B (constant per model)."""
        return np.asarray(np.linalg.inv(self.f_b), dtype=np.float64)


def control_model(config: VehicleConfig, cf_scale: float = 1.0) -> ControlModel:
    """The controllers' nominal model; ``cf_scale`` scales c_f only (experiment 1 uses 0.5)."""
    if cf_scale <= 0:
        raise ConfigError(f"cf_scale must be positive, got {cf_scale}")
    f1, f2 = allocation_matrices(
        rotor_positions(config), rotor_axes(config), config.cf * cf_scale, config.ctau
    )
    return ControlModel(
        mass_kg=config.mass_kg,
        inertia_kg_m2=np.diag(config.inertia_kg_m2),
        f1=f1,
        f2=f2,
        speed_min_rad_s=config.speed_min_rad_s,
        speed_max_rad_s=config.speed_max_rad_s,
        cf_scale=cf_scale,
    )


@dataclass(frozen=True)
class PlantModel:
    """The simulator's true vehicle (body origin at the true CoM)."""

    mass_kg: float
    inertia_kg_m2: Array  # (3, 3)
    f1: Array  # (3, 6)
    f2: Array  # (3, 6)
    drag_coefficient: Array  # (3,)
    speed_min_rad_s: float
    speed_max_rad_s: float
    motor_time_constant_s: float
    com_offset_m: Array  # (3,), true CoM minus nominal CoM


def plant_model(config: VehicleConfig) -> PlantModel:
    """The true vehicle the simulator integrates: nominal parameters with the plant deviation."""
    dev = config.plant
    positions = rotor_positions(config) - np.asarray(dev.com_offset_m)
    cf = config.cf * np.asarray(dev.cf_scale)
    ctau = config.ctau * dev.ctau_scale * np.asarray(dev.cf_scale)
    f1, f2 = allocation_matrices(positions, rotor_axes(config), cf, ctau)
    return PlantModel(
        mass_kg=config.mass_kg * dev.mass_scale,
        inertia_kg_m2=np.diag(np.asarray(config.inertia_kg_m2) * np.asarray(dev.inertia_scale)),
        f1=f1,
        f2=f2,
        drag_coefficient=np.asarray(dev.drag_coefficient),
        speed_min_rad_s=config.speed_min_rad_s,
        speed_max_rad_s=config.speed_max_rad_s,
        motor_time_constant_s=config.motor_time_constant_s,
        com_offset_m=np.asarray(dev.com_offset_m),
    )


def hover_input(model: ControlModel) -> Array:
    """u = F_B⁻¹ [0, 0, m g, 0, 0, 0] for level hover; (6,)."""
    wrench = np.array([0.0, 0.0, model.mass_kg * G, 0.0, 0.0, 0.0])
    return model.f_b_inv @ wrench
