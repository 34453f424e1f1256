"""fahex-identify: the twin flown with a non-default plant is identified within the issue's
tolerances; what a log cannot identify is said; the TOML flies and replays; bad input exits 2."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.flightlog import FlightLog, Provenance
from fahex_analysis.sim.campaign import write_result
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.records import SimResult
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import PlantDeviation, VehicleConfig, load_vehicle_config


def drawn_plant(seed: int) -> VehicleConfig:
    """The shipped config with a seeded plant drawn within plausible bounds (not the default)."""
    config = load_vehicle_config()
    rng = np.random.default_rng(seed)
    plant = PlantDeviation(
        cf_scale=tuple(float(v) for v in rng.uniform(0.85, 1.02, 6)),
        ctau_scale=float(rng.uniform(0.9, 1.25)),
        mass_scale=1.0,
        inertia_scale=tuple(float(v) for v in rng.uniform(0.9, 1.2, 3)),  # type: ignore[arg-type]
        com_offset_m=tuple(float(v) for v in rng.uniform(-1, 1, 3) * [0.006, 0.006, 0.012]),  # type: ignore[arg-type]
        drag_coefficient=(0.25, 0.25, 0.35),
    )
    return dataclasses.replace(
        config, plant=plant, motor_time_constant_s=float(rng.uniform(0.035, 0.07))
    )


def _fly(config: VehicleConfig, experiment: str, condition: str, scale: float) -> SimResult:
    spec = make_spec(experiment, "geo", condition, 1, duration_scale=scale)
    return simulate_batch([spec], config, load_sim_params())[0]


def _log(result: SimResult) -> FlightLog:
    return FlightLog(
        tables=dict(result.tables),
        run=result.spec.run,
        provenance=Provenance(metadata=dict(result.metadata)),
    )


@pytest.fixture(scope="module")
def flown() -> tuple[VehicleConfig, SimResult]:
    truth = drawn_plant(3)
    return truth, _fly(truth, "exp1", "nominal", 0.2)


@pytest.fixture(scope="module")
def identified(flown: tuple[VehicleConfig, SimResult]):  # type: ignore[no-untyped-def]
    from fahex_analysis.replay.identify import identify

    return identify([_log(flown[1])], load_vehicle_config())


def test_identifies_a_non_default_plant_within_tolerance(flown, identified) -> None:  # type: ignore[no-untyped-def]
    truth, _ = flown
    nominal = load_vehicle_config()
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
    assert abs(identified["latency_pose"].value - 0.004) < 0.001
    assert abs(identified["latency_esc"].value - 0.002) < 0.001
    assert identified.residual_rms_force_n < 0.05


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

    truth, result = flown
    nominal = load_vehicle_config()
    j_true = tuple(np.asarray(nominal.inertia_kg_m2) * np.asarray(truth.plant.inertia_scale))
    given = dataclasses.replace(nominal, inertia_kg_m2=j_true)  # type: ignore[arg-type]
    res = identify([_log(result)], given, known_inertia=True)
    k = res["ctau_over_cf"]
    assert k.identifiable
    assert abs(k.value / (nominal.ctau_over_cf_m * truth.plant.ctau_scale) - 1) < 0.05
    assert not res["inertia_zz"].identifiable


def test_hover_only_log_leaves_inertia_nominal() -> None:
    from fahex_analysis.replay.identify import identify

    result = _fly(drawn_plant(5), "exp4", "500hz", 0.1)
    res = identify([_log(result)], load_vehicle_config())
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
    assert config.plant.cf_scale != load_vehicle_config().plant.cf_scale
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
