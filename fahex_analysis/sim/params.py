"""Simulator parameters: sensors, estimator, disturbances, integration. Defaults are the
*assumed* values of docs/platform.md#sensors and docs/experiments.md; a ``[sim]`` table in the
vehicle TOML overrides any field by name (e.g. ``[sim] imu_accel_noise_density = 1e-4``).
Every value is validated (finite, the right sign, sensor rates dividing the physics rate)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path

from fahex_analysis.errors import ConfigError
from fahex_analysis.vehicle import default_config_path, read_config_toml

# Fields that must be > 0 (rates, time constants, lengths a formula divides by); the other
# numbers must be ≥ 0, except the fan's position and direction (any finite vector).
_POSITIVE = frozenset(
    {
        "physics_rate_hz",
        "imu_rate_hz",
        "vicon_rate_hz",
        "esc_rate_hz",
        "esc_rpm_quantum",
        "load_takeup_w",
        "load_release_tau",
        "jet_width",
        "jet_decay_length",
        "turbulence_time_constant",
        "air_density",
    }
)
_SIGNED = frozenset({"fan_position", "fan_direction"})
_NOISE_BASES = ("hover", "datasheet")
# The RK4 step must resolve the motor lag and the sensor rates; beyond 100 kHz a run takes hours.
PHYSICS_RATE_RANGE_HZ = (100.0, 100_000.0)


@dataclass(frozen=True)
class SimParams:
    """Everything the digital twin needs beyond the vehicle config."""

    physics_rate_hz: float = 1000.0  # RK4 step rate; all sensor/controller rates divide it
    imu_rate_hz: float = 500.0
    vicon_rate_hz: float = 250.0
    esc_rate_hz: float = 500.0
    # IMU (Kakute H7 class MEMS): white noise densities, bias, bias random walk, vibration
    imu_accel_noise_density: float = 70e-6 * 9.81  # m/s²/√Hz (70 µg/√Hz)
    imu_gyro_noise_density: float = 0.003 * 3.141592653589793 / 180.0  # rad/s/√Hz
    imu_accel_bias_sigma: float = 0.02  # m/s², initial bias per axis
    imu_gyro_bias_sigma: float = 0.002  # rad/s
    imu_accel_bias_walk: float = 2e-4  # m/s² per √s
    imu_gyro_bias_walk: float = 2e-5  # rad/s per √s
    vibration_accel: float = 0.8  # m/s² per rotor at hover speed (∝ speed²), rotor frequency
    vibration_gyro: float = 0.02  # rad/s per rotor at hover speed
    # Experiment 5's σ²: "hover" = the IMU's error variance in nominal hover (white noise +
    # vibration, what a lab measures from its logs), "datasheet" = white noise only.
    injected_noise_basis: str = "hover"
    # ESC telemetry
    esc_delay_ms: int = 2
    esc_rpm_quantum: float = 10.0  # RPM resolution
    esc_voltage: float = 16.8  # V, 4S pack (reported, not used by the controllers)
    # Vicon
    vicon_latency_ms: int = 4
    vicon_position_sigma: float = 0.0002  # m
    vicon_attitude_sigma: float = 0.0009  # rad (≈ 0.05°)
    # Estimator (fixed-gain Kalman / complementary filter on the companion computer)
    est_position_gain: float = 10.0  # 1/s
    est_velocity_gain: float = 40.0  # 1/s²
    est_attitude_gain: float = 5.0  # 1/s
    # Initial offsets per run (seeded)
    init_position_sigma: float = 0.02  # m
    init_attitude_sigma_deg: float = 1.0
    # Experiment 2 load
    load_force: float = 4.905  # N, 0.5 kg × g, horizontal towards the rear (world −x)
    load_hook_below_m: float = 0.13  # m below the rear arm
    load_takeup_w: float = 30.0  # rad/s, string take-up natural frequency
    load_takeup_zeta: float = 0.35
    load_release_tau: float = 0.04  # s, string goes slack
    # Experiment 3 gust: a horizontal jet from a fan, with turbulence, and a drag plate
    fan_position: tuple[float, float, float] = (1.0, -2.0, 1.0)
    fan_direction: tuple[float, float, float] = (0.0, 1.0, 0.0)
    jet_speed: float = 3.0  # m/s at the vehicle's path (2 m from the fan)
    jet_width: float = 0.4  # m, Gaussian half-width of the jet
    jet_decay_length: float = 2.0  # m, speed ∝ 1 / (1 + d / L)
    turbulence_intensity: float = 0.3  # std / mean
    turbulence_time_constant: float = 0.15  # s
    plate_drag: tuple[float, float, float] = (0.25, 0.25, 0.5)  # N/(m/s)², added in the gust case
    plate_offset_below_m: float = 0.15  # the plate hangs under the vehicle
    gust_event_fraction: float = 0.3  # gust_on/off when the wind exceeds this share of jet_speed
    air_density: float = 1.2  # kg/m³ (folded into the drag coefficients; kept for reference)

    def __post_init__(self) -> None:
        problems = sim_params_problems(self)
        if problems:
            raise ConfigError("simulator parameters: " + "; ".join(problems))

    def divisor(self, rate_hz: float) -> int:
        """Physics steps per period of ``rate_hz`` (must be an integer)."""
        ratio = self.physics_rate_hz / rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"rate {rate_hz} Hz does not divide the physics rate {self.physics_rate_hz} Hz"
            )
        return round(ratio)


def _is_real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _field_problem(name: str, default: object, value: object) -> str | None:
    """Why ``value`` cannot be field ``name`` whose default is ``default`` (None when it can)."""
    if isinstance(default, str):
        if value not in _NOISE_BASES:
            return f"'{name}' must be one of {', '.join(_NOISE_BASES)}, got {value!r}"
        return None
    if isinstance(default, tuple):
        if (
            not isinstance(value, tuple | list)
            or len(value) != len(default)
            or not all(_is_real(v) for v in value)
        ):
            return f"'{name}' must be a list of {len(default)} numbers, got {value!r}"
        numbers = [float(v) for v in value]
    elif isinstance(default, int):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            return f"'{name}' must be a non-negative integer, got {value!r}"
        return None
    else:
        if not _is_real(value):
            return f"'{name}' must be a number, got {value!r}"
        numbers = [float(value)]  # type: ignore[arg-type]
    if not all(math.isfinite(v) for v in numbers):
        return f"'{name}' must be finite, got {value!r}"
    if name in _POSITIVE and not all(v > 0 for v in numbers):
        return f"'{name}' must be positive, got {value!r}"
    if name not in _SIGNED and name not in _POSITIVE and not all(v >= 0 for v in numbers):
        return f"'{name}' must be non-negative, got {value!r}"
    if name == "fan_direction" and not any(numbers):
        return f"'{name}' must not be the zero vector"
    if name == "gust_event_fraction" and not numbers[0] < 1:
        return f"'{name}' must be below 1, got {value!r}"
    return None


def sim_params_problems(params: SimParams) -> list[str]:
    """Every invalid field of ``params``, one line each (empty when all are valid)."""
    defaults = SimParams.__dataclass_fields__
    problems = []
    for name, f in defaults.items():
        problem = _field_problem(name, f.default, getattr(params, name))
        if problem is not None:
            problems.append(problem)
    if problems:
        return problems
    low, high = PHYSICS_RATE_RANGE_HZ
    if not low <= params.physics_rate_hz <= high:
        problems.append(
            f"'physics_rate_hz' must be in [{low:g}, {high:g}] Hz, got {params.physics_rate_hz!r}"
        )
        return problems
    for name in ("imu_rate_hz", "vicon_rate_hz", "esc_rate_hz"):
        rate = float(getattr(params, name))
        ratio = params.physics_rate_hz / rate
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            problems.append(
                f"'{name}' = {rate:g} Hz does not divide physics_rate_hz = "
                f"{params.physics_rate_hz:g} Hz"
            )
    return problems


def load_sim_params(path: Path | None = None) -> SimParams:
    """Defaults, overridden by the ``[sim]`` table of the vehicle TOML when present.

    Every bad key is reported, all in one ConfigError line naming the file.
    """
    path = default_config_path() if path is None else Path(path)
    raw = read_config_toml(path, "simulator parameters").get("sim", {})
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: [sim] must be a table, got {raw!r}")
    known = {f.name: f for f in fields(SimParams)}
    problems: list[str] = []
    unknown = sorted(set(raw) - set(known))
    if unknown:
        problems.append(f"unknown [sim] keys: {', '.join(unknown)}")
    values: dict[str, object] = {}
    for key, value in raw.items():
        if key not in known:
            continue
        problem = _field_problem(key, known[key].default, value)
        if problem is not None:
            problems.append(f"[sim] {problem}")
        values[key] = tuple(value) if isinstance(value, list) else value
    if problems:
        raise ConfigError(f"{path}: " + "; ".join(problems))
    try:
        return replace(SimParams(), **values)  # type: ignore[arg-type]
    except ConfigError as exc:
        raise ConfigError(
            f"{path}: [sim] {str(exc).removeprefix('simulator parameters: ')}"
        ) from None
