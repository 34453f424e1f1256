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
    # Optional [control] table: gains and reference-model parameters shared by both controllers,
    # by field name (control.params.CONTROL_KEYS); what a calibration identifies. () = defaults.
    control: tuple[tuple[str, float], ...] = ()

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


# Allocation matrices worse than this amplify a wrench error by more than 10⁴ in the rotor
# commands: rotors (nearly) parallel or on one line; the vehicle is not fully actuated.
MAX_ALLOCATION_CONDITION = 1e4

# What each key must hold: "positive" (> 0), "nonneg" (≥ 0) or "finite"; lists give a length.
_SECTIONS: dict[str, dict[str, tuple[str, int]]] = {
    "geometry": {
        "mass": ("positive", 0),
        "arm_length": ("positive", 0),
        "tilt_deg": ("finite", 0),
        "arm_azimuth_step_deg": ("finite", 0),
        "inertia": ("positive", 3),
    },
    "rotor": {
        "thrust_to_weight": ("positive", 0),
        "ctau_over_cf": ("finite", 0),
        "speed_min_hz": ("positive", 0),
        "speed_max_hz": ("positive", 0),
        "motor_time_constant": ("positive", 0),
    },
    "plant": {
        "cf_scale": ("positive", N_ROTORS),
        "ctau_scale": ("positive", 0),
        "mass_scale": ("positive", 0),
        "inertia_scale": ("positive", 3),
        "com_offset": ("finite", 3),
        "drag_coefficient": ("nonneg", 3),
    },
}
_RULE_TEXT = {"positive": "positive", "nonneg": "non-negative", "finite": "finite"}


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _value_problem(key: str, value: object, rule: str, n: int) -> str | None:
    """Why ``value`` cannot be ``key`` (None when it can)."""
    if n:
        if not isinstance(value, list) or len(value) != n or not all(map(_is_real, value)):
            return f"'{key}' must be a list of {n} numbers, got {value!r}"
        numbers = [float(v) for v in value]
    else:
        if not _is_real(value):
            return f"'{key}' must be a number, got {value!r}"
        numbers = [float(value)]  # type: ignore[arg-type]
    ok = all(
        math.isfinite(v) and (v > 0 if rule == "positive" else v >= 0 if rule == "nonneg" else True)
        for v in numbers
    )
    if ok:
        return None
    if key in ("mass", "inertia"):
        return f"'{key}' = {value!r}: mass and inertia must be positive and finite"
    return f"'{key}' must be {_RULE_TEXT[rule]} and finite, got {value!r}"


def read_config_toml(path: Path, what: str) -> dict[str, Any]:
    """The TOML document at ``path``; ConfigError (one line) for a missing file, a folder, bytes
    that are not UTF-8, invalid TOML."""
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise ConfigError(f"{what} not found: {path}") from exc
    except IsADirectoryError as exc:
        raise ConfigError(f"{path}: is a folder; give the {what} TOML file") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the {what} ({exc.strerror or exc})") from exc
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc


def _allocation_problem(f_b: Array, what: str) -> str | None:
    """Why the 6×6 effectiveness ``f_b`` cannot be inverted reliably (None when it can)."""
    if not np.all(np.isfinite(f_b)):
        return f"the {what} allocation matrix F_B is not finite"
    cond = float(np.linalg.cond(f_b))
    rank = int(np.linalg.matrix_rank(f_b))
    if rank < 6 or not cond <= MAX_ALLOCATION_CONDITION:
        return (
            f"the {what} allocation matrix F_B has rank {rank} and condition number {cond:.3g} "
            f"(needs rank 6 and at most {MAX_ALLOCATION_CONDITION:g}): the rotor axes do not "
            "span every force and torque (tilt_deg = 0 makes them all parallel)"
        )
    return None


def _control_table(table: object, problems: list[str]) -> tuple[tuple[str, float], ...]:
    """The optional ``[control]`` overrides as sorted (name, value) pairs; problems appended."""
    # The names belong to the controllers' parameter classes; imported here, not at module
    # level, because control.params itself imports this module.
    from fahex_analysis.control.params import CONTROL_KEYS

    if not isinstance(table, dict):
        problems.append(f"[control] must be a table, got {table!r}")
        return ()
    unknown = sorted(set(table) - set(CONTROL_KEYS))
    if unknown:
        problems.append(
            f"unknown [control] keys: {', '.join(unknown)} (known: {', '.join(CONTROL_KEYS)})"
        )
    pairs: list[tuple[str, float]] = []
    for key in sorted(set(table) & set(CONTROL_KEYS)):
        problem = _value_problem(key, table[key], "positive", 0)
        if problem is not None:
            problems.append(f"[control] {problem}")
        else:
            pairs.append((key, float(table[key])))
    return tuple(pairs)


def load_vehicle_config(path: Path | None = None) -> VehicleConfig:
    """Read and validate a vehicle TOML file (default: the shipped ``fahex.toml``).

    Every value must be a finite number of the right sign, lists of the right length, the
    allocation matrices of the nominal and the plant model well-conditioned (rank 6, condition
    number ≤ ``MAX_ALLOCATION_CONDITION``). All problems are reported in one ConfigError line.
    """
    path = default_config_path() if path is None else Path(path)
    raw = read_config_toml(path, "vehicle config")
    where = str(path)
    for section in _SECTIONS:
        if section not in raw:
            raise ConfigError(f"{where}: missing section [{section}]")
        if not isinstance(raw[section], dict):
            raise ConfigError(f"{where}: [{section}] must be a table, got {raw[section]!r}")
    problems: list[str] = []
    for section, keys in _SECTIONS.items():
        table = raw[section]
        for key, (rule, n) in keys.items():
            if key not in table:
                problems.append(f"missing key '{key}' in [{section}]")
                continue
            problem = _value_problem(key, table[key], rule, n)
            if problem is not None:
                problems.append(f"[{section}] {problem}")
        unknown = sorted(set(table) - set(keys))
        if unknown:
            problems.append(f"unknown [{section}] keys: {', '.join(unknown)}")
    control = _control_table(raw.get("control", {}), problems)
    if problems:
        raise ConfigError(f"{where}: " + "; ".join(problems))
    geo, rotor, plant = raw["geometry"], raw["rotor"], raw["plant"]

    def vec3(table: dict[str, Any], key: str) -> tuple[float, float, float]:
        x, y, z = (float(v) for v in table[key])
        return (x, y, z)

    config = VehicleConfig(
        mass_kg=float(geo["mass"]),
        arm_length_m=float(geo["arm_length"]),
        tilt_deg=float(geo["tilt_deg"]),
        arm_azimuth_step_deg=float(geo["arm_azimuth_step_deg"]),
        inertia_kg_m2=vec3(geo, "inertia"),
        thrust_to_weight=float(rotor["thrust_to_weight"]),
        ctau_over_cf_m=float(rotor["ctau_over_cf"]),
        speed_min_hz=float(rotor["speed_min_hz"]),
        speed_max_hz=float(rotor["speed_max_hz"]),
        motor_time_constant_s=float(rotor["motor_time_constant"]),
        plant=PlantDeviation(
            cf_scale=tuple(float(v) for v in plant["cf_scale"]),
            ctau_scale=float(plant["ctau_scale"]),
            mass_scale=float(plant["mass_scale"]),
            inertia_scale=vec3(plant, "inertia_scale"),
            com_offset_m=vec3(plant, "com_offset"),
            drag_coefficient=vec3(plant, "drag_coefficient"),
        ),
        control=control,
    )
    if not config.speed_min_hz < config.speed_max_hz:
        problems.append("need 0 < speed_min_hz < speed_max_hz")
    for what, f_b in (
        ("nominal", np.vstack(_nominal_allocation(config))),
        ("plant", np.vstack(_plant_allocation(config))),
    ):
        problem = _allocation_problem(f_b, what)
        if problem is not None:
            problems.append(problem)
    if problems:
        raise ConfigError(f"{where}: " + "; ".join(problems))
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


def _nominal_allocation(config: VehicleConfig, cf_scale: float = 1.0) -> tuple[Array, Array]:
    return allocation_matrices(
        rotor_positions(config), rotor_axes(config), config.cf * cf_scale, config.ctau
    )


def _plant_allocation(config: VehicleConfig) -> tuple[Array, Array]:
    dev = config.plant
    positions = rotor_positions(config) - np.asarray(dev.com_offset_m)
    cf = config.cf * np.asarray(dev.cf_scale)
    ctau = config.ctau * dev.ctau_scale * np.asarray(dev.cf_scale)
    return allocation_matrices(positions, rotor_axes(config), cf, ctau)


def control_model(config: VehicleConfig, cf_scale: float = 1.0) -> ControlModel:
    """The controllers' nominal model; ``cf_scale`` scales c_f only (experiment 1 uses 0.5)."""
    if not (0 < cf_scale < math.inf):
        raise ConfigError(f"cf_scale must be positive and finite, got {cf_scale}")
    f1, f2 = _nominal_allocation(config, cf_scale)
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
    f1, f2 = _plant_allocation(config)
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
