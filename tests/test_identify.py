"""fahex-identify: the twin flown with a non-default plant is identified within the issue's
tolerances; what a log cannot identify is said; the TOML flies and replays; bad input exits 2.
Plants are drawn within the declared bounds (``sim/plant_draw.py``); a noise-free twin flight is
identified exactly, so none of the twin's discrete-time effects is left to bias the intervals."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

# The plants are drawn around the vehicle the identification was studied on
# (docs/identification.md#study), whose own declaration is the shipped one (a calibrated config
# declares only what it was fitted with).
from oracle_vehicle import ORACLE_VEHICLE

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import FlightLog, Provenance
from fahex_analysis.sim.calibrate import load_declaration
from fahex_analysis.sim.campaign import write_result
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.plant_draw import DrawnPlant, draw_plant, load_spread
from fahex_analysis.sim.records import SimResult
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import load_vehicle_config

# Seeds of drawn plants GEO flies (at the declared bounds' edges some diverge; the study
# benchmarks/identify_study.py redraws those).
SEED = 1003  # c_f ≈ 0.76 of nominal, CoM (19, 8, −27) mm, ESC 5 ms late: between two samples
# A hover whose start (the initial attitude offset settling) hardly accelerates the attitude;
# a livelier one (1005: 0.36 rad/s² RMS) identifies the inertia, and its intervals cover it.
HOVER_SEED = 1002


def _fly(plant: DrawnPlant, experiment: str, condition: str, scale: float) -> SimResult:
    spec = make_spec(experiment, "geo", condition, 1, duration_scale=scale)
    return simulate_batch([spec], plant.config, plant.sim)[0]


def _log(result: SimResult) -> FlightLog:
    return FlightLog(
        tables=dict(result.tables),
        run=result.spec.run,
        provenance=Provenance(metadata=dict(result.metadata)),
    )


def test_drawn_plants_lie_within_the_declared_bounds() -> None:
    nominal = load_vehicle_config(ORACLE_VEHICLE)
    bounds = {u.name: (u.low, u.high) for u in load_declaration(ORACLE_VEHICLE)}
    spread = load_spread(ORACLE_VEHICLE)
    for seed in range(1000, 1010):
        plant = draw_plant(seed, ORACLE_VEHICLE)
        dev = plant.config.plant
        assert dev != nominal.plant and plant == draw_plant(
            seed, ORACLE_VEHICLE
        )  # not the default; seeded
        cf = np.asarray(dev.cf_scale)
        assert bounds["cf_scale"][0] <= cf.mean() <= bounds["cf_scale"][1]
        low, high = spread["cf_scale"]
        assert cf.max() / cf.min() <= high / low  # per rotor around the common factor
        j = np.asarray(dev.inertia_scale)
        assert bounds["inertia_scale"][0] <= j.mean() <= bounds["inertia_scale"][1]
        assert bounds["ctau_scale"][0] <= dev.ctau_scale <= bounds["ctau_scale"][1]
        for axis, value in zip("xyz", dev.com_offset_m, strict=True):
            assert bounds[f"com_offset_{axis}"][0] <= value <= bounds[f"com_offset_{axis}"][1]
        tau = plant.config.motor_time_constant_s
        assert bounds["motor_time_constant"][0] <= tau <= bounds["motor_time_constant"][1]
        assert isinstance(plant.sim.esc_delay_ms, int)
        assert bounds["esc_delay_ms"][0] <= plant.sim.esc_delay_ms <= bounds["esc_delay_ms"][1]
        assert dev.mass_scale == 1.0 and dev.drag_coefficient == nominal.plant.drag_coefficient


def test_a_bad_spread_declaration_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "declared.toml"
    bad.write_text("[calibration.unknowns.cf_scale]\nbounds = [0.8, 1.0]\n"
                   "[spread.cf_scale]\nbounds = [1.1, 1.2]\n")  # fmt: skip
    with pytest.raises(ConfigError, match=r"\[spread.cf_scale\]: needs bounds") as err:
        draw_plant(1, declaration=bad)
    assert "\n" not in str(err.value)


@pytest.fixture(scope="module")
def flown() -> tuple[DrawnPlant, SimResult]:
    truth = draw_plant(SEED, ORACLE_VEHICLE)
    return truth, _fly(truth, "exp1", "nominal", 0.2)


@pytest.fixture(scope="module")
def identified(flown: tuple[DrawnPlant, SimResult]):  # type: ignore[no-untyped-def]
    from fahex_analysis.replay.identify import identify

    return identify([_log(flown[1])], load_vehicle_config(ORACLE_VEHICLE))


def test_identifies_a_non_default_plant_within_tolerance(flown, identified) -> None:  # type: ignore[no-untyped-def]
    drawn, _ = flown
    truth = drawn.config
    nominal = load_vehicle_config(ORACLE_VEHICLE)
    cf_true = nominal.cf * np.asarray(truth.plant.cf_scale)
    for i in range(6):
        p = identified[f"cf_{i + 1}"]
        assert p.identifiable
        assert abs(p.value / cf_true[i] - 1) < 0.02
    for axis, name in enumerate(("com_x", "com_y", "com_z")):
        p = identified[name]
        assert p.identifiable, p.why
        assert abs(p.value - truth.plant.com_offset_m[axis]) < 0.0015
    j_true = np.asarray(nominal.inertia_kg_m2) * np.asarray(truth.plant.inertia_scale)
    for axis, name in enumerate(("inertia_xx", "inertia_yy", "inertia_zz")):
        p = identified[name]
        assert p.identifiable, p.why
        assert abs(p.value / j_true[axis] - 1) < 0.10
        assert p.covers(j_true[axis])  # widened for the confounded c_τ/c_f
    tau = identified["motor_time_constant"]
    assert tau.identifiable
    assert abs(tau.value / truth.motor_time_constant_s - 1) < 0.10
    for name, true in (
        ("latency_pose", drawn.sim.vicon_latency_ms * 1e-3),
        ("latency_esc", drawn.sim.esc_delay_ms * 1e-3),
    ):
        assert abs(identified[name].value - true) < 0.001
        assert identified[name].covers(true), identified[name]
    assert identified.residual_rms_force_n < 0.05


# Every noise source of the twin off (the ESC's resolution to a millionth of an rpm).
QUIET = {
    "imu_accel_noise_density": 0.0, "imu_gyro_noise_density": 0.0, "imu_accel_bias_sigma": 0.0,
    "imu_gyro_bias_sigma": 0.0, "imu_accel_bias_walk": 0.0, "imu_gyro_bias_walk": 0.0,
    "vibration_accel": 0.0, "vibration_gyro": 0.0, "esc_rpm_quantum": 1e-6,
    "vicon_position_sigma": 0.0, "vicon_attitude_sigma": 0.0,
}  # fmt: skip


def test_a_noise_free_flight_is_identified_exactly() -> None:
    """Without noise what is left is the method's own error. Each of the twin's discrete-time
    effects the identification models left a bias of one to several standard errors: the rotor's
    ripple between ESC samples (c_τ/c_f 5e-4 off), an ESC latency between two samples (20 µs),
    np.gradient's attenuation (c_τ/c_f 2e-3), the rotor fit's start-up transient (τ 1 %)."""
    from fahex_analysis.replay.identify import identify

    drawn = draw_plant(SEED, ORACLE_VEHICLE)
    quiet = dataclasses.replace(drawn, sim=dataclasses.replace(drawn.sim, **QUIET))
    nominal = load_vehicle_config(ORACLE_VEHICLE)
    dev = drawn.config.plant
    j_true = tuple(np.asarray(nominal.inertia_kg_m2) * np.asarray(dev.inertia_scale))
    given = dataclasses.replace(nominal, inertia_kg_m2=j_true)  # type: ignore[arg-type]
    res = identify([_log(_fly(quiet, "exp1", "nominal", 0.2))], given, known_inertia=True)
    relative = {
        **{f"cf_{i + 1}": nominal.cf * s for i, s in enumerate(dev.cf_scale)},
        "ctau_over_cf": nominal.ctau_over_cf_m * dev.ctau_scale,
        "motor_time_constant": drawn.config.motor_time_constant_s,
    }
    for name, true in relative.items():
        assert abs(res[name].value / true - 1) < 2e-5, (name, res[name].value / true - 1)
    absolute = {  # (truth, bound): CoM 10 µm (the tolerance is 1.5 mm), latencies 1 µs
        **{
            n: (c, 1e-5) for n, c in zip(("com_x", "com_y", "com_z"), dev.com_offset_m, strict=True)
        },
        "latency_esc": (drawn.sim.esc_delay_ms * 1e-3, 1e-6),
        "latency_pose": (drawn.sim.vicon_latency_ms * 1e-3, 1e-6),
        "command_dead_time": (drawn.sim.esc_delay_ms * 1e-3 + 1e-3, 1e-6),  # + the physics step
    }
    for name, (true, bound) in absolute.items():
        assert abs(res[name].value - true) < bound, (name, res[name].value - true)


def test_says_what_the_log_cannot_identify(identified) -> None:  # type: ignore[no-untyped-def]
    # exp1 hovers in place: no airspeed, so no drag; c_τ/c_f is confounded with the inertia.
    for name in ("drag_x", "drag_y", "drag_z"):
        p = identified[name]
        assert not p.identifiable and "airspeed" in p.why and p.value == p.nominal
    k = identified["ctau_over_cf"]
    assert not k.identifiable and "inertia" in k.why
    frame = identified.to_pandas()
    assert list(frame["name"])[:6] == [f"cf_{i}" for i in range(1, 7)]
    assert frame["identifiable"].dtype == bool


def test_known_inertia_identifies_ctau_over_cf(flown) -> None:  # type: ignore[no-untyped-def]
    from fahex_analysis.replay.identify import identify

    drawn, result = flown
    truth = drawn.config
    nominal = load_vehicle_config(ORACLE_VEHICLE)
    j_true = tuple(np.asarray(nominal.inertia_kg_m2) * np.asarray(truth.plant.inertia_scale))
    given = dataclasses.replace(nominal, inertia_kg_m2=j_true)  # type: ignore[arg-type]
    res = identify([_log(result)], given, known_inertia=True)
    k = res["ctau_over_cf"]
    assert k.identifiable
    assert abs(k.value / (nominal.ctau_over_cf_m * truth.plant.ctau_scale) - 1) < 0.05
    assert not res["inertia_zz"].identifiable


def test_hover_only_log_leaves_inertia_nominal() -> None:
    from fahex_analysis.replay.identify import identify

    result = _fly(draw_plant(HOVER_SEED, ORACLE_VEHICLE), "exp4", "500hz", 0.1)
    res = identify([_log(result)], load_vehicle_config(ORACLE_VEHICLE))
    for name in ("inertia_xx", "inertia_yy"):
        p = res[name]
        assert not p.identifiable, p.why
        assert "angular acceleration" in p.why and p.value == p.nominal


def test_cli_toml_flies_and_replays(flown, identified, tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    import fahex_analysis.replay.identify as identify_module
    from fahex_analysis.cli.identify import main as identify_main
    from fahex_analysis.cli.replay import main as replay_main
    from fahex_analysis.cli.sim import main as sim_main

    _, result = flown
    calls: list[int] = []

    def same_fit(logs, config, **_kw):  # type: ignore[no-untyped-def]
        # The module fixture's fit of the same log: the estimation is tested above, this test
        # is about the command's wiring (reading the log, writing and using the TOML).
        calls.append(len(logs))
        return identified

    monkeypatch.setattr(identify_module, "identify", same_fit)
    log = tmp_path / f"{result.spec.run.stem}.mcap"
    write_result(result, log, write_tlog=False)
    vehicle = tmp_path / "vehicle.toml"
    code = identify_main(
        [
            str(log),
            "--out",
            str(vehicle),
            "--report",
            str(tmp_path / "rep"),
            "--no-cache",
            "--quiet",
        ]
    )
    assert code == 0 and calls == [1]
    config = load_vehicle_config(vehicle)  # the other commands accept it
    block = tomllib.loads(vehicle.read_text())["identification"]
    assert block["parameters"]["cf_1"]["identifiable"] is True
    assert block["parameters"]["drag_x"]["identifiable"] is False
    for name in ("identification.csv", "identification.tex", "index.html"):
        assert (tmp_path / "rep" / name).is_file()
    assert config.plant.cf_scale != load_vehicle_config(ORACLE_VEHICLE).plant.cf_scale
    out = tmp_path / "replay"
    assert replay_main([str(log), "--model", str(vehicle), "--out", str(out), "--no-cache"]) == 0
    assert (out / "summary.json").is_file()
    sim_out = tmp_path / "sim"
    code = sim_main(
        ["exp4", "--runs", "1", "--duration-scale", "0.05", "--controllers", "geo",
         "--conditions", "500hz", "--plant", str(vehicle), "--out", str(sim_out), "--quiet"]
    )  # fmt: skip
    assert code == 0
    assert len(list(sim_out.glob("*.mcap"))) == 1


def test_bad_input_is_one_line_exit_2(flown, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from fahex_analysis.cli.identify import main as identify_main
    from fahex_analysis.ingest.load import save_flightlog

    _, result = flown
    for missing in ("esc", "imu"):
        tables = {k: v for k, v in result.tables.items() if k != missing}
        folder = save_flightlog(
            FlightLog(tables=tables, run=result.spec.run), tmp_path / f"no_{missing}"
        )
        code = identify_main([str(folder), "--out", str(tmp_path / "v.toml"), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2
        assert len(err) == 1 and f"'{missing}'" in err[0], err
    assert not (tmp_path / "v.toml").exists()


def test_a_plant_is_flown_with_the_configs_controllers(tmp_path: Path) -> None:
    """`--plant` (fahex-sim, refly): the plant of one file, the controllers of the config — its
    [control] gains, reference and filter as well as its [sim] (the calibrated twin's gains, not
    the defaults)."""
    from fahex_analysis.replay.identify_model import plant_toml

    path = tmp_path / "merged.toml"
    path.write_text(plant_toml(None, ORACLE_VEHICLE), encoding="utf-8")
    merged, shipped = load_vehicle_config(path), load_vehicle_config()
    assert merged.control == shipped.control and dict(shipped.control)["k_q"] != 144.0
    plant = load_vehicle_config(ORACLE_VEHICLE).plant
    np.testing.assert_allclose(merged.plant.cf_scale, plant.cf_scale, rtol=1e-12)
    assert merged.plant.com_offset_m == plant.com_offset_m
    assert load_sim_params(path) == load_sim_params()
