"""Replay: the flown command reproduced to round-off, counterfactuals, residual attribution, Δ."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.errors import ConfigError, FahexError, MissingSignalError
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.replay.disturbance import detect_windows, disturbance_wrench
from fahex_analysis.replay.engine import replay
from fahex_analysis.replay.inputs import NotReplayableError
from fahex_analysis.replay.residuals import residual_report
from fahex_analysis.sim.campaign import simulate_one, write_result
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import load_vehicle_config

REALLOGS = Path(__file__).resolve().parents[2] / "shared" / "reallogs"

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
    with pytest.raises(MissingSignalError, match="no 'imu' table: cannot replay"):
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

    log_path = logs["exp2"].provenance.sources[0].path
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
    raw = pd.read_parquet(out / "wrench.parquet")
    calibrated = pd.read_parquet(out / "wrench_calibrated.parquet")
    assert list(raw.columns) == list(calibrated.columns) == [
        "t", "fx", "fy", "fz", "mx", "my", "mz",
    ]  # fmt: skip
    assert len(raw) == len(calibrated) == summary["ticks"]
    wrench = summary["wrench"]
    assert wrench["detection_input"] == "calibrated" and wrench["detection_kind"] == "load"
    assert wrench["calibrated"] == "wrench_calibrated.parquet"
    # The model's c_f error shows as a vertical force in raw Δ only (the hover before the load).
    hover = (raw.t > 0.3) & (raw.t < 0.8)
    assert abs(float(raw.fz[hover].mean())) > 2.0 > 10 * abs(float(calibrated.fz[hover].mean()))
    assert (out / "residual.png").stat().st_size > 1000
    with (tmp_path / "rep.mcap").open("rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {"/replay/indi/controller"}
    assert main([str(tmp_path / "missing.mcap"), "--out", str(out)]) == 2


def _cli_run(log: FlightLog, out: Path, *extra: str) -> dict[str, object]:
    import json

    from fahex_analysis.cli.replay import main

    path = log.provenance.sources[0].path
    assert main([str(path), "--out", str(out), *extra]) == 0
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def test_cli_cf_scale_half_doubles_geo_u(logs: dict[str, FlightLog], tmp_path: Path) -> None:
    import pandas as pd

    log = logs["exp4_50hz"]  # GEO at hover, nominal c_f
    _cli_run(log, tmp_path / "a", "--controller", "geo")
    summary = _cli_run(log, tmp_path / "b", "--controller", "geo", "--cf-scale", "0.5")
    assert summary["options"]["cf_scale"] == 0.5  # type: ignore[index]
    base = pd.read_parquet(tmp_path / "a" / "commands.parquet")
    half = pd.read_parquet(tmp_path / "b" / "commands.parquet")
    hover = (base.t > 0.3).to_numpy()
    cols = [f"u_{i}" for i in range(1, 7)]
    ratio = half.loc[hover, cols].to_numpy() / base.loc[hover, cols].to_numpy()
    assert np.all(np.abs(ratio - 2.0) <= 0.02)  # u = F⁻¹ν with F ∝ c_f: twice, to 1 %


def test_cli_rate_halves_the_ticks(logs: dict[str, FlightLog], tmp_path: Path) -> None:
    log = logs["exp2"]  # 500 Hz
    summary = _cli_run(log, tmp_path, "--controller", "indi", "--rate", "250")
    n = len(log.controller)
    assert summary["ticks_logged"] is False and summary["options"]["rate_hz"] == 250.0  # type: ignore[index]
    assert abs(int(summary["ticks"]) - n / 2) <= 1  # type: ignore[call-overload]
    assert summary["options"]["reference"] == "model"  # type: ignore[index]


def test_cli_injected_noise_option(logs: dict[str, FlightLog], tmp_path: Path) -> None:
    import pandas as pd

    log = logs["exp5_noise"]  # INDI, noise31
    with_noise = _cli_run(log, tmp_path / "a", "--controller", "indi")
    indi = with_noise["residuals"]["indi"]  # type: ignore[index]
    assert max(indi["max_rad_s"]) <= 1e-6
    without = _cli_run(log, tmp_path / "b", "--controller", "indi", "--no-injected-noise")
    assert without["options"]["injected_noise"] is False  # type: ignore[index]
    assert min(without["residuals"]["indi"]["rmse_rad_s"]) > 0.1  # type: ignore[index]
    cols = [f"w_cmd_{i}" for i in range(1, 7)]
    a = pd.read_parquet(tmp_path / "a" / "commands.parquet")[cols].to_numpy()
    b = pd.read_parquet(tmp_path / "b" / "commands.parquet")[cols].to_numpy()
    assert float(np.max(np.abs(a - b))) > 1.0


def test_cli_mcap_holds_both_recomputed_channels(
    logs: dict[str, FlightLog], tmp_path: Path
) -> None:
    from mcap.reader import make_reader

    summary = _cli_run(logs["exp4_50hz"], tmp_path / "o", "--mcap", str(tmp_path / "r.mcap"))
    for kind in ("geo", "indi"):
        with (tmp_path / f"r-{kind}.mcap").open("rb") as f:
            reader = make_reader(f)
            topics = {c.topic for c in reader.get_summary().channels.values()}
            n = sum(1 for _ in reader.iter_messages(topics=[f"/replay/{kind}/controller"]))
        assert topics == {f"/replay/{kind}/controller"}
        assert n == summary["ticks"]
    replayed = load_flightlog(tmp_path / "r-geo.mcap", required=(), use_cache=False)
    logged = logs["exp4_50hz"].controller
    assert len(replayed.controller) == len(logged)
    cols = [f"w_cmd_{i}" for i in range(1, 7)]
    diff = replayed.controller[cols].to_numpy() - logged[cols].to_numpy()
    assert float(np.max(np.abs(diff))) <= 1e-6  # GEO flew: its recomputed command is the log's


def test_perturbed_setpoint_is_named_when_reference_is_regenerated(
    logs: dict[str, FlightLog],
) -> None:
    log = logs["exp1_cf"]  # INDI, one setpoint row per attitude step
    sp = log.setpoint.copy()
    row = 3
    sp.loc[row, "x"] += 0.01  # 1 cm on a held setpoint: a step from the tick that takes it up
    bad = FlightLog(tables={**log.tables, "setpoint": sp}, run=log.run, provenance=log.provenance)
    # With the logged reference the setpoints do not act: nothing diverges.
    assert residual_report(replay(bad, "indi")).divergence is None
    result = replay(bad, "indi", use_logged_reference=False)
    assert result.reference is None
    div = residual_report(result).divergence
    assert div is not None
    assert div.t == pytest.approx(float(sp.t[row]), abs=1e-6)
    assert div.input_group == "setpoint" and div.change == "step"
    assert div.explained["setpoint"] > 0.99 and div.explained["reference"] == 0.0
    # Unperturbed, the regenerated reference reproduces the logged command.
    clean = residual_report(replay(log, "indi", use_logged_reference=False))
    assert clean.divergence is None and max(clean.max_rad_s) <= 1e-6


GUST_CASES = (("geo", "gust", 1), ("indi", "gust", 2), ("indi", "nominal", 1))


@pytest.fixture(scope="module")
def gust_logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, FlightLog]:
    """Exp3 at scale 0.3 (two jet crossings, 2 m and 4 m from the fan), one batch, via MCAP."""
    root = tmp_path_factory.mktemp("gust_logs")
    out: dict[str, FlightLog] = {}
    config, sim = load_vehicle_config(), load_sim_params()
    for kind in ("geo", "indi"):  # a batch shares its controller
        specs = [
            make_spec("exp3", c, cond, r, duration_scale=0.3)
            for c, cond, r in GUST_CASES
            if c == kind
        ]
        for result in simulate_batch(specs, config, sim):
            path = root / f"{result.spec.run.stem}.mcap"
            write_result(result, path, write_tlog=False)
            out[result.spec.run.stem] = load_flightlog(path, cache_dir=root / "cache")
    return out


GUST_EDGE_TOL_S = 0.3


@pytest.mark.parametrize("stem", ["exp3_geo_gust_run01", "exp3_indi_gust_run02"])
def test_gust_windows_match_the_fan_jet_events(gust_logs: dict[str, FlightLog], stem: str) -> None:
    log = gust_logs[stem]
    ev = log.events
    on = ev.t[ev.name == "gust_on"].to_numpy()
    off = ev.t[ev.name == "gust_off"].to_numpy()
    assert len(on) == len(off) == 2
    wrench = disturbance_wrench(replay(log, log.run.controller), calibrate=True)  # type: ignore[union-attr]
    windows = detect_windows(wrench, "gust")
    assert [w.kind for w in windows] == ["gust", "gust"]
    # Turbulence (×(1 ± 0.3)² on the drag) blurs the jet's edge by ~0.1 s; a lull on an edge of
    # the weaker 4 m crossing by up to ~0.3 s (measured ≤ 0.28 s on 6 seeds × 2 controllers).
    for w, a, b in zip(windows, on, off, strict=True):
        assert w.t_start == pytest.approx(a, abs=GUST_EDGE_TOL_S)
        assert w.t_end == pytest.approx(b, abs=GUST_EDGE_TOL_S)
    # The 2 m crossing (3 m/s jet) pushes harder than the 4 m one (2 m/s): drag ∝ speed².
    assert windows[0].force_n > 1.0 and windows[1].force_n > 0.6
    assert detect_windows(wrench, "gust", on_n=20.0) == []


def test_nominal_waypoints_give_no_gust_window(gust_logs: dict[str, FlightLog]) -> None:
    log = gust_logs["exp3_indi_nominal_run01"]
    assert not log.events.name.isin(["gust_on", "gust_off"]).any()
    wrench = disturbance_wrench(replay(log, "indi"), calibrate=True)
    assert detect_windows(wrench, "gust") == []
    # Without the own-drag fit, flying at 1 m/s alone (0.25 N/(m/s)²) is close to a gust edge.
    from fahex_analysis.replay.disturbance import GUST_EDGE_N, disturbance_excess

    excess = disturbance_excess(wrench, "gust")
    assert float(np.max(excess[wrench.t > 0.3])) < GUST_EDGE_N


def test_report_searches_gust_windows_only_in_the_gust_condition(
    gust_logs: dict[str, FlightLog], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The report replays an exp3 log for its gust windows only when the run had the fan."""
    from fahex_analysis.report import pipeline

    replayed: list[str] = []

    def counting(log: FlightLog, **kw: object) -> object:
        replayed.append(log.run.stem if log.run else "?")
        return replay(log, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline, "replay", counting)
    for stem in ("exp3_indi_nominal_run01", "exp3_geo_gust_run01"):
        log = gust_logs[stem]
        events = log.events
        kept = events[~events.name.isin(["gust_on", "gust_off"])]
        stripped = replace(log, tables={**log.tables, "events": kept})
        analysis = pipeline.analyse_flightlog(stripped, {stem: "0"}, series=False)
        if stem.endswith("gust_run01"):  # no gust events: found in the disturbance wrench
            assert [w.label for w in analysis.detected] == ["gust", "gust"]
        else:  # no fan, so nothing to find and no replay
            assert analysis.detected == () and not analysis.skipped
    assert replayed == ["exp3_geo_gust_run01"]


def test_foreign_logs_fail_with_one_clear_line(tmp_path: Path) -> None:
    if not REALLOGS.is_dir():
        pytest.skip(f"{REALLOGS} is absent")
    cases = {
        "dkla-copter33-pixhawk-log171.bin": "imu, rc_out, state",
        "pyulog-cubeorange-vtol-small.ulg": "imu, state",
    }
    for name, present in cases.items():
        log = load_flightlog(REALLOGS / name, required=(), cache_dir=tmp_path)
        with pytest.raises(NotReplayableError) as info:
            replay(log)
        message = str(info.value)
        assert isinstance(info.value, FahexError) and "\n" not in message
        assert message.startswith(f"{REALLOGS / name}: no controller table and no 'esc', ")
        assert "'setpoint' tables: cannot replay" in message
        assert message.endswith(f"tables present: {present}")
