"""What an identification produces, and how a vehicle TOML carries it (docs/identification.md).

``Identification`` is the typed result of ``replay.identify.identify``: one ``IdentifiedParameter``
per plant parameter (value, 95 % interval, nominal, identifiable and why), the logs used and the
residual RMS. ``vehicle_toml(config, result)`` writes it as a vehicle TOML that every command
reads: ``[geometry]``/``[rotor]`` hold the identified common model (mean c_f, c_τ/c_f, inertia,
rotor time constant; the controllers' model of ``control_model``), ``[plant]`` the identified
per-rotor c_f scales, CoM offset and drag (so ``plant_model`` is the whole identified vehicle),
``[identification]`` the intervals. ``full_model`` is that whole vehicle as a controller model
(``fahex-replay --model``); ``plant_as`` re-expresses it against another nominal config
(``fahex-sim --plant``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from fahex_analysis.errors import ConfigError
from fahex_analysis.toml_text import toml_value
from fahex_analysis.vehicle import (
    N_ROTORS,
    ControlModel,
    G,
    PlantDeviation,
    VehicleConfig,
    plant_model,
)

if TYPE_CHECKING:
    import pandas as pd

# Parameter names, in the order of the result and of the TOML's [identification] block.
CF_NAMES = tuple(f"cf_{i}" for i in range(1, N_ROTORS + 1))
COM_NAMES = ("com_x", "com_y", "com_z")
INERTIA_NAMES = ("inertia_xx", "inertia_yy", "inertia_zz")
DRAG_NAMES = ("drag_x", "drag_y", "drag_z")
LATENCY_NAMES = ("latency_esc", "latency_pose", "command_dead_time")
PARAMETER_NAMES = (
    *CF_NAMES,
    "ctau_over_cf",
    *COM_NAMES,
    *INERTIA_NAMES,
    *DRAG_NAMES,
    "motor_time_constant",
    *LATENCY_NAMES,
)
UNITS = {
    **dict.fromkeys(CF_NAMES, "N s^2/rad^2"),
    "ctau_over_cf": "m",
    **dict.fromkeys(COM_NAMES, "m"),
    **dict.fromkeys(INERTIA_NAMES, "kg m^2"),
    **dict.fromkeys(DRAG_NAMES, "N/(m/s)^2"),
    "motor_time_constant": "s",
    **dict.fromkeys(LATENCY_NAMES, "s"),
}


@dataclass(frozen=True)
class IdentifiedParameter:
    """One parameter: estimate, 95 % interval, nominal value, whether the logs identify it."""

    name: str
    value: float  # the estimate; the nominal value when not identifiable
    low: float  # 95 % interval (NaN when not identifiable)
    high: float
    nominal: float
    identifiable: bool
    why: str  # what made it (not) identifiable
    unit: str

    @property
    def half_width(self) -> float:
        """Half the 95 % interval (NaN when not identifiable)."""
        return 0.5 * (self.high - self.low)

    def covers(self, truth: float) -> bool:
        """True when ``truth`` lies in the 95 % interval."""
        return bool(self.low <= truth <= self.high)


@dataclass(frozen=True)
class Identification:
    """The identified vehicle: parameters, logs used, residual RMS, samples and method."""

    parameters: tuple[IdentifiedParameter, ...]
    logs: tuple[str, ...]
    residual_rms_force_n: float
    residual_rms_torque_nm: float
    residual_rms_rotor_rad_s: float  # rotor-lag fit, NaN without commanded speeds
    samples: int  # Newton–Euler samples fitted (after exclusion and decimation)
    excluded_s: float  # seconds left out for known external loads
    mass_kg: float  # the weighed mass every force is measured against
    method: str

    def __getitem__(self, name: str) -> IdentifiedParameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(f"no identified parameter '{name}'; known: {', '.join(PARAMETER_NAMES)}")

    def value(self, name: str) -> float:
        """The parameter's value (the nominal one when not identifiable)."""
        return self[name].value

    def to_pandas(self) -> pd.DataFrame:
        """One row per parameter: name, value, low, high, nominal, identifiable, why, unit."""
        import pandas as pd

        return pd.DataFrame([asdict(p) for p in self.parameters])


def nominal_values(config: VehicleConfig) -> dict[str, float]:
    """What the controllers' model assumes for every parameter (drag: the config's [plant])."""
    values = dict.fromkeys(CF_NAMES, config.cf)
    values["ctau_over_cf"] = config.ctau_over_cf_m
    values.update(dict.fromkeys(COM_NAMES, 0.0))
    values.update(zip(INERTIA_NAMES, config.inertia_kg_m2, strict=True))
    values.update(zip(DRAG_NAMES, config.plant.drag_coefficient, strict=True))
    values["motor_time_constant"] = config.motor_time_constant_s
    values.update(dict.fromkeys(LATENCY_NAMES, 0.0))
    return values


def identified_config(config: VehicleConfig, result: Identification) -> VehicleConfig:
    """``config`` with the identified vehicle: common model in the nominal part, rest in plant."""
    cf = np.array([result.value(n) for n in CF_NAMES])
    cf_mean = float(np.mean(cf))
    return replace(
        config,
        inertia_kg_m2=tuple(result.value(n) for n in INERTIA_NAMES),  # type: ignore[arg-type]
        thrust_to_weight=cf_mean * N_ROTORS * config.speed_max_rad_s**2 / (config.mass_kg * G),
        ctau_over_cf_m=result.value("ctau_over_cf"),
        motor_time_constant_s=result.value("motor_time_constant"),
        plant=PlantDeviation(
            cf_scale=tuple(float(c / cf_mean) for c in cf),
            ctau_scale=1.0,
            mass_scale=1.0,
            inertia_scale=(1.0, 1.0, 1.0),
            com_offset_m=tuple(result.value(n) for n in COM_NAMES),  # type: ignore[arg-type]
            drag_coefficient=tuple(result.value(n) for n in DRAG_NAMES),  # type: ignore[arg-type]
        ),
    )


def full_model(config: VehicleConfig) -> ControlModel:
    """The whole vehicle a config describes (its plant: per-rotor c_f, CoM) as a control model."""
    plant = plant_model(config)
    return ControlModel(
        mass_kg=plant.mass_kg,
        inertia_kg_m2=plant.inertia_kg_m2,
        f1=plant.f1,
        f2=plant.f2,
        speed_min_rad_s=plant.speed_min_rad_s,
        speed_max_rad_s=plant.speed_max_rad_s,
    )


_GEOMETRY_KEYS = ("arm_length_m", "tilt_deg", "arm_azimuth_step_deg")


def plant_as(nominal: VehicleConfig, vehicle: VehicleConfig, where: str) -> VehicleConfig:
    """``nominal`` (the controllers' model) flying ``vehicle``'s plant, re-expressed against it.

    Both must share the rotor geometry; ``where`` names the vehicle file in the error.
    """
    differ = [k for k in _GEOMETRY_KEYS if getattr(nominal, k) != getattr(vehicle, k)]
    if differ:
        raise ConfigError(
            f"{where}: rotor geometry ({', '.join(differ)}) differs from the controllers' config; "
            "a plant can only be flown on the same airframe"
        )
    true = plant_model(vehicle)
    dev = vehicle.plant
    cf_true = vehicle.cf * np.asarray(dev.cf_scale)
    ratio_true = vehicle.ctau_over_cf_m * dev.ctau_scale
    inertia_true = np.asarray(vehicle.inertia_kg_m2) * np.asarray(dev.inertia_scale)
    plant = PlantDeviation(
        cf_scale=tuple(float(c / nominal.cf) for c in cf_true),
        ctau_scale=float(ratio_true / nominal.ctau_over_cf_m) if nominal.ctau_over_cf_m else 1.0,
        mass_scale=float(true.mass_kg / nominal.mass_kg),
        inertia_scale=tuple(float(v) for v in inertia_true / np.asarray(nominal.inertia_kg_m2)),  # type: ignore[arg-type]
        com_offset_m=dev.com_offset_m,
        drag_coefficient=dev.drag_coefficient,
    )
    return replace(nominal, plant=plant, motor_time_constant_s=vehicle.motor_time_constant_s)


# --- TOML ---------------------------------------------------------------------------------------


def _table(name: str, values: Mapping[str, object]) -> list[str]:
    return [f"[{name}]", *(f"{k} = {toml_value(v)}" for k, v in values.items()), ""]


def config_tables(config: VehicleConfig) -> dict[str, dict[str, object]]:
    """The [geometry], [rotor] and [plant] tables of ``config`` as ``load_vehicle_config`` reads."""
    dev = config.plant
    return {
        "geometry": {
            "mass": config.mass_kg,
            "arm_length": config.arm_length_m,
            "tilt_deg": config.tilt_deg,
            "arm_azimuth_step_deg": config.arm_azimuth_step_deg,
            "inertia": list(config.inertia_kg_m2),
        },
        "rotor": {
            "thrust_to_weight": config.thrust_to_weight,
            "ctau_over_cf": config.ctau_over_cf_m,
            "speed_min_hz": config.speed_min_hz,
            "speed_max_hz": config.speed_max_hz,
            "motor_time_constant": config.motor_time_constant_s,
        },
        "plant": {
            "cf_scale": list(dev.cf_scale),
            "ctau_scale": dev.ctau_scale,
            "mass_scale": dev.mass_scale,
            "inertia_scale": list(dev.inertia_scale),
            "com_offset": list(dev.com_offset_m),
            "drag_coefficient": list(dev.drag_coefficient),
        },
    }


def vehicle_toml(config: VehicleConfig, result: Identification, sources: Sequence[str]) -> str:
    """The identified vehicle TOML text: ``identified_config`` plus an [identification] block."""
    tables = config_tables(identified_config(config, result))
    lines = [
        "# Vehicle identified from its own logs by fahex-identify (docs/identification.md).",
        "# [geometry]/[rotor]: the identified common model (what control_model gives the",
        "# controllers); [plant]: per-rotor c_f scales, CoM offset and drag, so that plant_model",
        "# is the whole identified vehicle; [identification]: values, 95 % intervals, nominal.",
        "",
    ]
    for name, values in tables.items():
        lines += _table(name, values)
    lines += _table(
        "identification",
        {
            "logs": list(sources),
            "method": result.method,
            "samples": result.samples,
            "excluded_s": result.excluded_s,
            "mass_kg": result.mass_kg,
            "residual_rms_force_n": result.residual_rms_force_n,
            "residual_rms_torque_nm": result.residual_rms_torque_nm,
            "residual_rms_rotor_rad_s": result.residual_rms_rotor_rad_s,
        },
    )
    for p in result.parameters:
        lines += _table(
            f"identification.parameters.{p.name}",
            {k: v for k, v in asdict(p).items() if k != "name"},
        )
    return "\n".join(lines)


def plant_toml(nominal_path: Path | None, vehicle_path: Path) -> str:
    """TOML of the ``nominal_path`` config (its controllers: the model, the ``[control]`` gains,
    reference and filter; its ``[sim]``) flying ``vehicle_path``'s plant."""
    from fahex_analysis.vehicle import default_config_path, load_vehicle_config, read_config_toml

    nominal = load_vehicle_config(nominal_path)
    vehicle = load_vehicle_config(vehicle_path)
    merged = plant_as(nominal, vehicle, str(vehicle_path))
    lines = [f"# {nominal_path or 'the shipped config'} flying the plant of {vehicle_path}", ""]
    for name, values in config_tables(merged).items():
        lines += _table(name, values)
    raw = read_config_toml(
        default_config_path() if nominal_path is None else nominal_path, "config"
    )
    for name in ("control", "sim"):
        table = raw.get(name)
        if isinstance(table, dict) and table:
            lines += _table(name, table)
    return "\n".join(lines)
