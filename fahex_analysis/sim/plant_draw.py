"""Seeded plants drawn within the physical bounds the config declares.

Used by the identification study (docs/identification.md#study) and its tests.

A drawn plant is the nominal vehicle with every declared unknown of the vehicle and its sensors
— ``[plant]`` (c_f, c_τ scale, CoM offset, inertia), ``[rotor]`` (time constant) and ``[sim]``
(ESC and motion-capture delays, vibration) — set to a seeded draw within its bounds. The bounds
are the calibration's (``sim/calibrate.py::load_declaration``: the config's own
``[calibration.unknowns]``, else ``data/vehicle/unknowns.toml``), so a study of the
identification and a calibration search the same physical range. The controllers' gains and
reference model (``[control]``) are not drawn: they are the controller, not the vehicle.

Each value is uniform in the calibration's unit coordinate (``Unknown.from_unit``: logarithmic
for positive parameters, linear for signed ones, whole milliseconds for delays). A list's common
unknown (``cf_scale``, ``inertia_scale``) is, as in the calibration, the mean of the list; the
elements' ratios to it are drawn log-uniformly within the ``[spread.KEY]`` bounds of the same
file (the shipped ``unknowns.toml`` when the declaration has none) and normalised to mean 1, so
the per-rotor c_f and the per-axis inertia are tested too. A list without a declared spread keeps
the config's ratios. What is not declared keeps the config's value (the mass is weighed; the
body drag has no declared unknown).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fahex_analysis.errors import ConfigError
from fahex_analysis.sim.calibrate import (
    COMMON,
    Unknown,
    default_declaration_path,
    load_declaration,
)
from fahex_analysis.sim.params import SimParams, load_sim_params
from fahex_analysis.vehicle import VehicleConfig, load_vehicle_config, read_config_toml

DRAWN_SECTIONS = ("plant", "rotor", "sim")
# [plant] key → its PlantDeviation field; [rotor] key → its VehicleConfig field.
_PLANT_FIELDS = {
    "cf_scale": "cf_scale",
    "ctau_scale": "ctau_scale",
    "inertia_scale": "inertia_scale",
    "com_offset": "com_offset_m",
}
_SPREAD_KEYS = ("cf_scale", "inertia_scale")  # lists with a common unknown
_ROTOR_FIELDS = {"motor_time_constant": "motor_time_constant_s"}


@dataclass(frozen=True)
class DrawnPlant:
    """A drawn vehicle: its config (controllers' nominal model + drawn plant) and sensors."""

    seed: int
    config: VehicleConfig
    sim: SimParams
    drawn: tuple[tuple[str, tuple[float, ...]], ...]  # (section.key, values) as drawn


def _ratio_bounds(entry: object) -> tuple[float, float] | None:
    """``entry``'s ``bounds = [low, high]`` when 0 < low ≤ 1 ≤ high (finite), else None."""
    bounds = entry.get("bounds") if isinstance(entry, dict) else None
    if not isinstance(bounds, list) or len(bounds) != 2:
        return None
    if not all(isinstance(b, int | float) and not isinstance(b, bool) for b in bounds):
        return None
    low, high = float(bounds[0]), float(bounds[1])
    return (low, high) if 0 < low <= 1 <= high < math.inf else None


def load_spread(
    config_path: Path | None = None, declaration: Path | None = None
) -> dict[str, tuple[float, float]]:
    """``[spread.KEY] bounds`` (ratio of an element to its list's mean): the declaration's,
    else the config's, else the shipped ``unknowns.toml``'s. ConfigError for a bad one."""
    for path in (declaration, config_path, default_declaration_path()):
        if path is None:
            continue
        table = read_config_toml(Path(path), "plant spread").get("spread")
        if table is None:
            continue
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [spread] must be a table, got {table!r}")
        out: dict[str, tuple[float, float]] = {}
        for key, entry in table.items():
            where = f"{path}: [spread.{key}]"
            if key not in _SPREAD_KEYS:
                raise ConfigError(f"{where}: no spread for {key}; known: {', '.join(_SPREAD_KEYS)}")
            bounds = _ratio_bounds(entry)
            if bounds is None:
                raise ConfigError(
                    f"{where}: needs bounds = [low, high], 0 < low ≤ 1 ≤ high, got {entry!r}"
                )
            low, high = bounds
            out[key] = (low, high)
        return out
    return {}


def _current(config: VehicleConfig, sim: SimParams, section: str, key: str) -> list[float]:
    if section == "plant":
        value = getattr(config.plant, _PLANT_FIELDS[key])
    elif section == "rotor":
        value = getattr(config, _ROTOR_FIELDS[key])
    else:
        value = getattr(sim, key)
    return [float(v) for v in value] if isinstance(value, tuple) else [float(value)]


def _draws(
    unknown: Unknown,
    rng: np.random.Generator,
    current: list[float],
    spread: tuple[float, float] | None,
) -> list[float]:
    """The unknown's new values for its (section, key): every element for a common one."""
    element = unknown.parameter.element
    value = unknown.from_unit(float(rng.uniform()))
    if element is None:
        return [value]
    values = list(current)
    if element != COMMON:
        values[element] = value
        return values
    if spread is None:  # the calibration's common factor: the config's ratios kept
        ratios = np.asarray(values) / np.mean(values)
    else:
        low, high = spread
        ratios = np.exp(rng.uniform(math.log(low), math.log(high), len(values)))
        ratios /= np.mean(ratios)
    return [float(f"{value * r:.7g}") for r in ratios]


def _drawn_unknowns(config_path: Path | None, declaration: Path | None) -> list[Unknown]:
    """The declaration's unknowns; without one, the config's own, completed by the shipped
    ``unknowns.toml`` in its order: a calibrated config declares only what it was fitted with
    (the gains, say, but not the delays), and a drawn plant still varies the whole vehicle."""
    declared = load_declaration(config_path, declaration)
    if declaration is not None:
        return declared
    own = {u.name: u for u in declared}
    shipped = load_declaration(None, default_declaration_path())
    return [own.pop(u.name, u) for u in shipped] + list(own.values())


def draw_plant(
    seed: int, config_path: Path | None = None, declaration: Path | None = None
) -> DrawnPlant:
    """The config at ``config_path`` (default: the shipped one) with a plant drawn from ``seed``.

    ConfigError for a bad config or declaration (``load_declaration``'s one-line messages).
    """
    config = load_vehicle_config(config_path)
    sim = load_sim_params(config_path)
    declared = _drawn_unknowns(config_path, declaration)
    spreads = load_spread(config_path, declaration)
    rng = np.random.default_rng(seed)
    values: dict[tuple[str, str], list[float]] = {}
    for u in declared:
        if u.parameter.section not in DRAWN_SECTIONS:
            continue
        slot = (u.parameter.section, u.parameter.key)
        current = values.get(slot) or _current(config, sim, *slot)
        values[slot] = _draws(u, rng, current, spreads.get(u.parameter.key))
    plant = config.plant

    def drawn_or(key: str, current: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(values.get(("plant", key), current))

    cf = drawn_or("cf_scale", plant.cf_scale)
    ctau = drawn_or("ctau_scale", (plant.ctau_scale,))[0]
    ix, iy, iz = drawn_or("inertia_scale", plant.inertia_scale)
    cx, cy, cz = drawn_or("com_offset", plant.com_offset_m)
    plant = dataclasses.replace(
        plant, cf_scale=cf, ctau_scale=ctau, inertia_scale=(ix, iy, iz), com_offset_m=(cx, cy, cz)
    )
    tau = values.get(("rotor", "motor_time_constant"), [config.motor_time_constant_s])[0]
    config = dataclasses.replace(config, plant=plant, motor_time_constant_s=tau)
    sim_changes: dict[str, Any] = {}
    for (section, key), v in values.items():
        if section == "sim":  # whole milliseconds stay integers
            whole = isinstance(SimParams.__dataclass_fields__[key].default, int)
            sim_changes[key] = round(v[0]) if whole else v[0]
    sim = dataclasses.replace(sim, **sim_changes)
    drawn = tuple((f"{s}.{k}", tuple(v)) for (s, k), v in values.items())
    return DrawnPlant(seed, config, sim, drawn)
