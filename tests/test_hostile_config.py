"""Hostile vehicle/simulator/controller configuration: one ConfigError line naming every bad key."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from oracle_vehicle import ORACLE_VEHICLE

from fahex_analysis.cli import sim as sim_cli
from fahex_analysis.control.params import ControllerParams, FilterParams, Gains
from fahex_analysis.errors import ConfigError
from fahex_analysis.sim.params import SimParams, load_sim_params
from fahex_analysis.vehicle import control_model, load_vehicle_config

# The variants edit a plain vehicle file: the twin before its calibration (the shipped one also
# has [control], [sim] and [calibration] tables, which an appended table would repeat).
SHIPPED = ORACLE_VEHICLE.read_text(encoding="utf-8")


def _variant(tmp_path: Path, *edits: tuple[str, str], extra: str = "") -> Path:
    text = SHIPPED
    for old, new in edits:
        text, n = re.subn(old, new, text, count=1, flags=re.MULTILINE)
        assert n == 1, old
    path = tmp_path / "vehicle.toml"
    path.write_text(text + extra, encoding="utf-8")
    return path


def _error(load: object, path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load(path)  # type: ignore[operator]
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    return message


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ((r"^tilt_deg = .*$", "tilt_deg = 0.0"), "allocation matrix F_B has rank"),
        ((r"^motor_time_constant = .*$", "motor_time_constant = 0.0"), "'motor_time_constant'"),
        ((r"^mass = .*$", "mass = nan"), "'mass' = nan: mass and inertia must be positive"),
        ((r"^inertia = .*$", "inertia = [0.045, inf, 0.085]"), "'inertia'"),
        ((r"^thrust_to_weight = .*$", 'thrust_to_weight = "high"'), "must be a number"),
        ((r"^cf_scale = .*$", "cf_scale = [0.9, 0.9, 0.9, 0.9, 0.9, -0.9]"), "'cf_scale'"),
        ((r"^mass_scale = .*$", "mass_scale = true"), "'mass_scale' must be a number"),
    ],
)
def test_bad_vehicle_values_are_config_errors(
    tmp_path: Path, edit: tuple[str, str], needle: str
) -> None:
    assert needle in _error(load_vehicle_config, _variant(tmp_path, edit))


def test_every_bad_key_is_named_at_once(tmp_path: Path) -> None:
    path = _variant(
        tmp_path,
        (r"^mass = .*$", "mass = -2.0"),
        (r"^speed_max_hz = .*$", 'speed_max_hz = "100"'),
        (r"^ctau_scale = .*$", "ctau_scale = 0.0"),
        (r"^drag_coefficient = .*$", "drag_coefficient = [0.25, 0.25]"),
    )
    message = _error(load_vehicle_config, path)
    for key in ("'mass'", "'speed_max_hz'", "'ctau_scale'", "'drag_coefficient'"):
        assert key in message


def test_unreadable_config_files(tmp_path: Path) -> None:
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(SHIPPED.replace("# kg", "# kg \xb5".encode("latin-1").decode("latin-1"),
                                       1).encode("latin-1"))  # fmt: skip
    assert "not UTF-8" in _error(load_vehicle_config, latin1)
    assert "not UTF-8" in _error(load_sim_params, latin1)
    folder = tmp_path / "cfg"
    folder.mkdir()
    assert "is a folder" in _error(load_vehicle_config, folder)
    assert "is a folder" in _error(load_sim_params, folder)


@pytest.mark.parametrize(
    ("sim", "needle"),
    [
        ("physics_rate_hz = 0.0", "'physics_rate_hz' must be positive"),
        ("physics_rate_hz = 1e12", "'physics_rate_hz' must be in"),
        ('imu_rate_hz = "fast"', "'imu_rate_hz' must be a number"),
        ("imu_rate_hz = 300.0", "'imu_rate_hz' = 300 Hz does not divide"),
        ("vicon_latency_ms = 2.5", "'vicon_latency_ms' must be a non-negative integer"),
        ("jet_speed = nan", "'jet_speed' must be finite"),
        ("load_release_tau = 0.0", "'load_release_tau' must be positive"),
        ('injected_noise_basis = "loud"', "'injected_noise_basis' must be one of hover"),
        ("fan_direction = [0.0, 0.0]", "'fan_direction' must be a list of 3 numbers"),
        ("fan_direction = [0.0, 0.0, 0.0]", "'fan_direction' must not be the zero vector"),
    ],
)
def test_bad_sim_values_are_config_errors(tmp_path: Path, sim: str, needle: str) -> None:
    path = _variant(tmp_path, extra=f"\n[sim]\n{sim}\n")
    assert needle in _error(load_sim_params, path)


def test_sim_params_in_code_are_validated_too() -> None:
    with pytest.raises(ConfigError, match="'physics_rate_hz' must be positive"):
        SimParams(physics_rate_hz=0.0)
    with pytest.raises(ConfigError, match="k_p = nan"):
        Gains(k_p=float("nan"))
    with pytest.raises(ConfigError, match="w_c = 0"):
        FilterParams(w_c=0)
    model = control_model(load_vehicle_config())
    with pytest.raises(ConfigError, match="controller rate must be positive and finite"):
        ControllerParams(kind="geo", model=model, rate_hz=float("inf"))
    with pytest.raises(ConfigError, match="cf_scale must be positive and finite"):
        control_model(load_vehicle_config(), float("nan"))


def test_fahex_sim_refuses_a_bad_config_before_flying(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _variant(tmp_path, (r"^tilt_deg = .*$", "tilt_deg = 0.0"))
    out = tmp_path / "logs"
    argv = ["exp1", "--runs", "1", "--duration-scale", "0.2", "--quiet", "--out", str(out)]
    assert sim_cli.main([*argv, "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rank" in err and "Traceback" not in err
    assert sim_cli.main([*argv, "--config", str(tmp_path)]) == 2
    assert "--config" in capsys.readouterr().err
    assert not out.exists()
