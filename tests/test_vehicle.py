"""The vehicle model: geometry, F_B, hover, c_f, config errors and the plant deviation."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog
from scipy.spatial.transform import Rotation

from fahex_analysis.control.law import ModelArrays, geo_input
from fahex_analysis.errors import ConfigError
from fahex_analysis.vehicle import (
    G,
    VehicleConfig,
    allocation_matrices,
    control_model,
    default_config_path,
    hover_input,
    load_vehicle_config,
    plant_model,
    rotor_axes,
    rotor_positions,
    spin_directions,
)


@pytest.fixture(scope="module")
def config() -> VehicleConfig:
    return load_vehicle_config()


def test_rotor_geometry_matches_spec(config: VehicleConfig) -> None:
    """p_i = L (cos ψ_i, sin ψ_i, 0) and n_i = Rz(ψ_i) Rx(α_i) e3, α_i = (−1)^(i−1) 30°."""
    psi = np.deg2rad(60.0 * np.arange(6))
    alpha = np.deg2rad(30.0) * np.array([1, -1, 1, -1, 1, -1])
    expected_p = 0.375 * np.stack((np.cos(psi), np.sin(psi), np.zeros(6)), axis=-1)
    np.testing.assert_allclose(rotor_positions(config), expected_p, atol=1e-15)
    # scipy: upper-case axes are intrinsic, so "ZX" is Rz(ψ) · Rx(α).
    frames = Rotation.from_euler("ZX", np.stack((psi, alpha), axis=-1))
    np.testing.assert_allclose(rotor_axes(config), frames.apply([0.0, 0.0, 1.0]), atol=1e-15)
    # Rotor 1 (on +x, tilt +30°) leans its thrust towards −y.
    np.testing.assert_allclose(rotor_axes(config)[0], [0.0, -0.5, math.sqrt(3) / 2], atol=1e-15)
    np.testing.assert_array_equal(spin_directions(), [1, -1, 1, -1, 1, -1])


def test_allocation_columns_follow_rotor_model(config: VehicleConfig) -> None:
    """F1[:, i] = c_f n_i and F2[:, i] = c_f (p_i × n_i) + (−1)^(i−1) c_τ n_i."""
    model = control_model(config)
    p, n = rotor_positions(config), rotor_axes(config)
    for i in range(6):
        np.testing.assert_allclose(model.f1[:, i], config.cf * n[i], rtol=0, atol=1e-20)
        f2 = config.cf * np.cross(p[i], n[i]) + (-1) ** i * config.ctau * n[i]
        np.testing.assert_allclose(model.f2[:, i], f2, rtol=0, atol=1e-20)


def test_effectiveness_condition_number(config: VehicleConfig) -> None:
    cond = np.linalg.cond(control_model(config).f_b)
    assert 4.5 <= cond <= 5.5  # measured 4.963


def test_cf_from_thrust_to_weight(config: VehicleConfig) -> None:
    """Six rotors at 100 Hz give 2.8 m g of summed thrust magnitude → c_f ≈ 3.42e-5 N s²/rad²."""
    w_max = 100.0 * 2 * math.pi
    assert config.cf == pytest.approx(2.8 * 2.95 * 9.81 / (6 * w_max**2), rel=1e-12)
    assert config.cf == pytest.approx(3.4209e-5, rel=1e-4)
    f1 = control_model(config).f1
    thrust_at_max = np.linalg.norm(f1 * w_max**2, axis=0).sum()
    assert thrust_at_max == pytest.approx(2.8 * config.mass_kg * G, rel=1e-12)
    assert config.ctau == pytest.approx(0.015 * config.cf, rel=1e-12)
    assert config.speed_min_rad_s == pytest.approx(8.0 * 2 * math.pi)
    assert config.speed_max_rad_s == pytest.approx(w_max)


def test_hover_input_from_geo_with_exact_model(config: VehicleConfig) -> None:
    """GEO at level hover with ν = 0 gives F_B⁻¹ [0, 0, m g, 0, 0, 0]: every rotor ≈ 64.2 Hz."""
    model = control_model(config)
    arrays = ModelArrays.from_model(model)
    u = geo_input(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(6), arrays)
    expected = np.linalg.solve(model.f_b, [0, 0, config.mass_kg * G, 0, 0, 0])
    np.testing.assert_allclose(u, expected, rtol=1e-12)
    np.testing.assert_allclose(hover_input(model), expected, rtol=1e-12)
    speed_hz = np.sqrt(u) / (2 * math.pi)
    np.testing.assert_allclose(speed_hz, 64.2, atol=0.5)  # measured 64.218 Hz, all equal
    # The wrench it produces is exactly the weight, no torque.
    np.testing.assert_allclose(model.f_b @ u, [0, 0, config.mass_kg * G, 0, 0, 0], atol=1e-9)


def test_lateral_force_available_at_level_hover(config: VehicleConfig) -> None:
    """Spec: ≈ 8–11 N of pure lateral force at level hover within the 8–100 Hz limits."""
    model = control_model(config)
    bounds = [(config.speed_min_rad_s**2, config.speed_max_rad_s**2)] * 6
    forces = []
    for direction in np.deg2rad(np.arange(0.0, 360.0, 15.0)):
        d = np.array([np.cos(direction), np.sin(direction), 0.0])
        # Maximise d·f subject to: no force across d, f_z = m g, zero torque.
        across = np.cross([0.0, 0.0, 1.0], d)
        a_eq = np.vstack((across @ model.f1, model.f1[2], model.f2))
        b_eq = np.array([0.0, config.mass_kg * G, 0.0, 0.0, 0.0])
        res = linprog(-(d @ model.f1), A_eq=a_eq, b_eq=b_eq, bounds=bounds)
        assert res.status == 0
        forces.append(-res.fun)
    # Measured 8.22 N (worst direction) to 11.90 N (best): the spec's "≈ 8–11 N".
    assert 8.0 <= min(forces) <= max(forces) <= 12.0
    assert min(forces) == pytest.approx(8.224, abs=0.01)


def test_plant_deviates_as_configured(config: VehicleConfig) -> None:
    nominal = control_model(config)
    plant = plant_model(config)
    dev = config.plant
    cf_scale = np.asarray(dev.cf_scale)
    np.testing.assert_allclose(plant.f1, nominal.f1 * cf_scale, rtol=1e-14, atol=1e-22)
    assert plant.mass_kg == pytest.approx(config.mass_kg * dev.mass_scale)
    np.testing.assert_allclose(
        np.diag(plant.inertia_kg_m2), np.asarray(config.inertia_kg_m2) * dev.inertia_scale
    )
    # Rotor lever arms are measured from the true CoM.
    p = rotor_positions(config) - np.asarray(dev.com_offset_m)
    n = rotor_axes(config)
    ctau = config.ctau * dev.ctau_scale * cf_scale
    f2 = (
        np.cross(p, n) * (config.cf * cf_scale)[:, None] + n * (spin_directions() * ctau)[:, None]
    ).T
    np.testing.assert_allclose(plant.f2, f2, rtol=1e-14, atol=1e-22)
    np.testing.assert_array_equal(plant.drag_coefficient, dev.drag_coefficient)
    assert plant.motor_time_constant_s == config.motor_time_constant_s
    # Nominal hover input on the plant: the mean c_f deficit in lift (≈ 11 %) and a parasitic
    # torque from the CoM offset and the c_f scatter (0.1–0.2 N m with the shipped plant).
    wrench = np.vstack((plant.f1, plant.f2)) @ hover_input(nominal)
    assert wrench[2] / (config.mass_kg * G) == pytest.approx(cf_scale.mean(), rel=1e-12)
    assert 0.05 < np.linalg.norm(wrench[3:5]) < 0.3


def test_allocation_broadcasts_scalar_and_per_rotor_coefficients(config: VehicleConfig) -> None:
    p, n = rotor_positions(config), rotor_axes(config)
    f1a, f2a = allocation_matrices(p, n, 2e-5, 3e-7)
    f1b, f2b = allocation_matrices(p, n, np.full(6, 2e-5), np.full(6, 3e-7))
    np.testing.assert_array_equal(f1a, f1b)
    np.testing.assert_array_equal(f2a, f2b)


def test_control_model_cf_scale(config: VehicleConfig) -> None:
    half = control_model(config, cf_scale=0.5)
    np.testing.assert_allclose(half.f1, 0.5 * control_model(config).f1, rtol=1e-15)
    assert half.cf_scale == 0.5
    with pytest.raises(ConfigError, match="cf_scale must be positive"):
        control_model(config, cf_scale=0.0)


# -- config errors ---------------------------------------------------------------------------


def _write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = default_config_path().read_text()
    changed, count = re.subn(old, new, text, count=1, flags=re.MULTILINE)
    assert count == 1, old
    path = tmp_path / "vehicle.toml"
    path.write_text(changed)
    return path


def test_shipped_config_values(config: VehicleConfig) -> None:
    assert config.mass_kg == 2.95
    assert config.arm_length_m == 0.375
    assert config.tilt_deg == 30.0
    assert config.inertia_kg_m2 == (0.045, 0.045, 0.085)


def test_modified_config_is_read(tmp_path: Path) -> None:
    path = _write_variant(tmp_path, r"^mass = 2\.95", "mass = 3.5")
    assert load_vehicle_config(path).mass_kg == 3.5


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        (r"^mass = 2\.95.*$", "", r"missing key 'mass'"),
        (r"^speed_max_hz = .*$", "", r"missing key 'speed_max_hz'"),
        (r"^ctau_scale = .*$", "", r"missing key 'ctau_scale'"),
        (r"^inertia = .*$", "inertia = [0.045, 0.045]", r"'inertia' must be a list of 3 numbers"),
        (r"^cf_scale = .*$", "cf_scale = [0.9, 0.9, 0.9]", r"'cf_scale' must be a list of 6"),
        (r"^com_offset = .*$", 'com_offset = "zero"', r"'com_offset' must be a list of 3"),
        (r"^tilt_deg = .*$", 'tilt_deg = "thirty"', r"'tilt_deg' must be a number"),
        (r"^\[plant\]$", "[plant_x]", r"missing section \[plant\]"),
        (r"^mass = 2\.95", "mass = -1.0", r"mass and inertia must be positive"),
        (r"^speed_min_hz = .*$", "speed_min_hz = 120.0", r"speed_min_hz < speed_max_hz"),
        (r"^mass = 2\.95", "mass = = 2.95", r"not valid TOML"),
    ],
)
def test_config_errors_name_the_problem(tmp_path: Path, old: str, new: str, message: str) -> None:
    path = _write_variant(tmp_path, old, new)
    with pytest.raises(ConfigError, match=message) as info:
        load_vehicle_config(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value).strip() or "TOML" in str(info.value)


def test_missing_config_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError, match="vehicle config not found") as info:
        load_vehicle_config(path)
    assert str(path) in str(info.value)
