"""Replay: the flown command reproduced to round-off, counterfactuals, residual attribution, Δ."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.errors import ConfigError, MissingSignalError
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.replay.disturbance import detect_windows, disturbance_wrench
from fahex_analysis.replay.engine import replay
from fahex_analysis.replay.residuals import residual_report
from fahex_analysis.sim.campaign import simulate_one, write_result
from fahex_analysis.sim.scenario import make_spec

CASES = {
    "exp1_cf": ("exp1", "indi", "cf0.5"),
    "exp4_50hz": ("exp4", "geo", "50hz"),
    "exp5_noise": ("exp5", "indi", "noise31"),
    "exp2": ("exp2", "indi", "nominal"),
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, FlightLog]:
    """Short simulator runs written as MCAP and read back through ingest."""
    root = tmp_path_factory.mktemp("replay_logs")
    out: dict[str, FlightLog] = {}
    for key, (exp, ctrl, cond) in CASES.items():
        result = simulate_one(make_spec(exp, ctrl, cond, 1, duration_scale=0.2))
        path = root / f"{result.spec.run.stem}.mcap"
        write_result(result, path, write_tlog=False)
        out[key] = load_flightlog(path, cache_dir=root / "cache")
    return out


@pytest.mark.parametrize("key", list(CASES))
def test_flown_controller_reproduced_at_every_tick(logs: dict[str, FlightLog], key: str) -> None:
    log = logs[key]
    result = replay(log, "both")
    assert result.flown == CASES[key][1]
    assert result.logged_w_cmd is not None
    assert len(result.t) == len(log.controller)
    flown = result.get(CASES[key][1])
    assert flown.reference_source == "logged"
    assert np.max(np.abs(flown.output.w_cmd - result.logged_w_cmd)) <= 1e-6
    report = residual_report(result)
    assert report.divergence is None and max(report.max_rad_s) <= 1e-6
    frame = result.to_pandas()
    assert len(frame) == 2 * len(result.t)
    assert {"t", "controller", "w_cmd_6", "u_1", "nu_6"} <= set(frame.columns)


def test_rate_and_cf_scale_come_from_the_log(logs: dict[str, FlightLog]) -> None:
    result = replay(logs["exp4_50hz"], "geo")
    assert result.get("geo").params.rate_hz == 50.0
    assert np.allclose(np.diff(result.t), 0.02)
    indi = replay(logs["exp1_cf"], "indi").get("indi")
    assert indi.params.model.cf_scale == 0.5


def test_injected_noise_can_be_removed(logs: dict[str, FlightLog]) -> None:
    with_noise = replay(logs["exp5_noise"], "indi")
    without = replay(logs["exp5_noise"], "indi", injected_noise=False)
    d = np.abs(with_noise.get("indi").output.w_cmd - without.get("indi").output.w_cmd)
    assert float(np.max(d)) > 1.0  # 31 σ² of feedback noise moves the command by rad/s
    rep = residual_report(without)
    # Noise is injected from the first tick on: never in agreement, no single input to blame.
    assert rep.divergence is not None and rep.divergence.tick == 0
    assert rep.divergence.input_group is None and min(rep.rmse_rad_s) > 0.1


def test_counterfactual_geo_with_half_cf_commands_sqrt2_hover_speed(
    logs: dict[str, FlightLog],
) -> None:
    result = replay(logs["exp1_cf"], "geo")
    w = result.get("geo").output.w_cmd
    hover = (result.t > 0.5) & (result.t < 1.0)  # hover before the first attitude step
    nominal_hz = 64.2
    ratio = float(np.mean(w[hover])) / (2 * math.pi * nominal_hz)
    assert ratio == pytest.approx(math.sqrt(2), rel=0.03)


def test_resampled_replay_regenerates_the_reference(logs: dict[str, FlightLog]) -> None:
    result = replay(logs["exp2"], "indi", rate_hz=250.0)
    assert not result.ticks_logged
    assert np.allclose(np.diff(result.t), 0.004)
    rep = result.get("indi")
    assert rep.reference_source == "model" and rep.params.rate_hz == 250.0
    # Hovering at the setpoint: the regenerated reference stays at it.
    assert np.allclose(rep.output.reference.p_ref, [0.0, 0.0, 1.0], atol=1e-9)
    with pytest.raises(ConfigError, match="rate must be positive"):
        replay(logs["exp2"], "indi", rate_hz=-1.0)


def test_perturbed_imu_sample_is_named_with_its_tick(logs: dict[str, FlightLog]) -> None:
    log = logs["exp2"]
    imu = log.imu.copy()
    row = 700
    imu.loc[row, "gx"] += 0.05
    bad = FlightLog(tables={**log.tables, "imu": imu}, run=log.run, provenance=log.provenance)
    result = replay(bad, "indi")
    div = residual_report(result).divergence
    assert div is not None
    assert div.t == pytest.approx(float(imu.t[row]))
    assert div.input_group == "imu" and div.change == "impulse"
    assert div.explained["imu"] > 0.99


def test_perturbed_state_sample_is_named_state(logs: dict[str, FlightLog]) -> None:
    log = logs["exp4_50hz"]
    state = log.state.copy()
    t_tick = float(log.controller.t.iloc[40])
    row = int(np.flatnonzero(np.isclose(state.t, t_tick))[0])
    state.loc[row, "vx"] += 0.05
    bad = FlightLog(tables={**log.tables, "state": state}, run=log.run, provenance=log.provenance)
    div = residual_report(replay(bad, "geo")).divergence
    assert div is not None and div.tick == 40 and div.input_group == "state"


def test_parameter_mismatch_is_not_blamed_on_an_input(logs: dict[str, FlightLog]) -> None:
    div = residual_report(replay(logs["exp2"], "indi", cf_scale=0.9)).divergence
    assert div is not None and div.tick == 0 and div.input_group is None


def test_load_wrench_and_detected_windows(logs: dict[str, FlightLog]) -> None:
    log = logs["exp2"]
    ev = log.events
    on = float(ev.t[ev.name == "load_on"].iloc[0])
    off = float(ev.t[ev.name == "load_off"].iloc[0])
    result = replay(log, "indi")
    wrench = disturbance_wrench(result, calibrate=True)
    change = wrench.mean_over(on + 0.3, off) - wrench.mean_over(0.3, on)
    assert math.hypot(change[0], change[1]) == pytest.approx(4.905, rel=0.10)
    assert change[4] == pytest.approx(0.638, rel=0.15)
    # Uncalibrated Δ also carries the model's c_f error on the rotors' counter-force.
    raw = disturbance_wrench(result)
    assert abs(raw.mean_over(0.3, on)[2]) > 2.0
    windows = detect_windows(wrench)
    assert len(windows) == 1
    assert windows[0].t_start == pytest.approx(on, abs=0.05)
    assert windows[0].t_end == pytest.approx(off, abs=0.05)
    assert detect_windows(wrench, on_n=50.0) == []


def test_missing_table_and_bad_options_are_user_errors(logs: dict[str, FlightLog]) -> None:
    log = logs["exp2"]
    tables = {k: v for k, v in log.tables.items() if k != "imu"}
    with pytest.raises(MissingSignalError, match="'imu'"):
        replay(FlightLog(tables=tables, run=log.run, provenance=log.provenance))
    with pytest.raises(ConfigError, match="unknown controller"):
        replay(log, "pid")
    no_ctrl = {k: v for k, v in log.tables.items() if k != "controller"}
    bare = FlightLog(tables=no_ctrl, run=replace(log.run) if log.run else None)
    result = replay(bare, "geo")
    assert result.logged_w_cmd is None and result.get("geo").reference_source == "model"
    with pytest.raises(ConfigError, match="no logged controller commands"):
        residual_report(result)


def test_cli_writes_outputs(logs: dict[str, FlightLog], tmp_path: Path) -> None:
    import json

    import pandas as pd
    from mcap.reader import make_reader

    from fahex_analysis.cli.replay import main

    log_path = Path(logs["exp2"].provenance.sources[0]["path"])
    out = tmp_path / "out"
    rc = main([str(log_path), "--controller", "indi", "--out", str(out), "--mcap",
               str(tmp_path / "rep.mcap"), "--plot"])  # fmt: skip
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flown_controller"] == "indi"
    assert max(summary["residuals"]["indi"]["max_rad_s"]) <= 1e-6
    (window,) = summary["detected_windows"]
    assert window["kind"] == "load"
    commands = pd.read_parquet(out / "commands.parquet")
    assert len(commands) == len(logs["exp2"].controller)
    assert list(pd.read_parquet(out / "wrench.parquet").columns) == [
        "t", "fx", "fy", "fz", "mx", "my", "mz",
    ]  # fmt: skip
    assert (out / "residual.png").stat().st_size > 1000
    with (tmp_path / "rep.mcap").open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {"/replay/indi/controller"}
    assert main([str(tmp_path / "missing.mcap"), "--out", str(out)]) == 2
