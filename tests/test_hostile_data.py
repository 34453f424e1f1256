"""Issue 12, data sanity: all-NaN ESC telemetry, events that do not bound the window, degenerate
quaternions and impossible rotor speeds are counted in provenance, never silent or fatal.

Logs are written with the project's MCAP writer (from ``random_run_tables`` or the committed
sample run), MAVLink frames with pymavlink's own ``pack``.
"""

from __future__ import annotations

import struct
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fahex_analysis.flightlog import FlightLog, Provenance, RunId
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.ingest.mavlink_reader import read_tlog
from fahex_analysis.ingest.timeline import MAX_ROTOR_SPEED_RAD_S, clean_table
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.metrics.windows import evaluation_window
from fahex_analysis.units import rpm_to_rad_s
from fahex_analysis.vehicle import load_vehicle_config

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap"
START_NS = 1_700_000_000 * 1_000_000_000
RUN = RunId("exp2", "indi", "nominal", 1)


def _mcap(path: Path, tables: dict[str, pd.DataFrame]) -> Path:
    write_run_mcap(path, tables, run=RUN, metadata={}, start_ns=START_NS)
    return path


def _small_tables() -> dict[str, pd.DataFrame]:
    tables = random_run_tables(np.random.default_rng(7), 1.0)
    return {k: tables[k].copy() for k in ("imu", "pose", "esc")}


# --------------------------------------------------------------------------- ESC telemetry


def test_all_nan_esc_telemetry_is_warned_naming_the_file(tmp_path: Path) -> None:
    tables = _small_tables()
    tables["esc"]["speed"] = np.nan
    path = _mcap(tmp_path / f"{RUN.stem}.mcap", tables)
    log = load_flightlog(path, use_cache=False, required=())
    assert log.provenance.repairs.get("esc.all_nan_columns") == 1
    assert any(
        w.startswith(f"{path.name}: esc: 'speed' NaN in all") for w in log.provenance.warnings
    )


def test_figure_without_hover_baseline_is_skipped_naming_its_run(tmp_path: Path) -> None:
    from fahex_analysis.report.pipeline import _replay_figures

    sample = load_flightlog(SAMPLE, use_cache=False)
    tables = {name: sample.tables[name] for name in sample.tables}
    tables["esc"] = tables["esc"].assign(speed=np.nan)
    origin_ns = int(sample.provenance.metadata["time_origin_ns"])
    path = tmp_path / SAMPLE.name
    write_run_mcap(path, tables, run=sample.run, metadata={}, start_ns=origin_ns)
    rep: Any = SimpleNamespace(paths=(path,), run=sample.run, windows=())
    warnings: list[str] = []
    figures = _replay_figures({("exp2", "indi", "nominal"): rep}, None, False, warnings)
    assert "disturbance_exp2" not in figures
    assert [w for w in warnings if "disturbance_exp2" in w] == [
        "exp2_indi_nominal_run01: figure disturbance_exp2 skipped: no hover baseline in the "
        "first 0.5 s to calibrate c_f"
    ]


# --------------------------------------------------------------------------- rotor speeds


def test_impossible_rotor_speeds_become_nan_and_are_counted(tmp_path: Path) -> None:
    tables = _small_tables()
    speed = tables["esc"]["speed"].to_numpy().copy()
    speed[[0, 7]] = [rpm_to_rad_s(3e38), -40.0]  # 3e38 rpm (float32 in the log), negative
    tables["esc"]["speed"] = speed
    log = load_flightlog(_mcap(tmp_path / f"{RUN.stem}.mcap", tables), use_cache=False, required=())
    assert log.provenance.repairs.get("esc.speed_out_of_range") == 2
    assert int(log.esc["speed"].isna().sum()) == 2
    assert float(log.esc["speed"].max()) < MAX_ROTOR_SPEED_RAD_S


def test_rotor_speed_bound_is_five_times_the_vehicle_maximum() -> None:
    assert pytest.approx(5.0 * load_vehicle_config().speed_max_rad_s) == MAX_ROTOR_SPEED_RAD_S
    ok = pd.DataFrame({"t_ns": [0, 1, 2], "rotor": 1, "speed": [0.0, 600.0, 3000.0]})
    prov = Provenance()
    assert clean_table("esc", ok, prov)["speed"].notna().all() and not prov.repairs


# --------------------------------------------------------------------------- quaternions


def test_zero_norm_and_non_unit_quaternions_are_counted(tmp_path: Path) -> None:
    tables = _small_tables()
    q = tables["pose"][["qw", "qx", "qy", "qz"]].to_numpy().copy()
    q[3] = 0.0
    q[5] *= 2.0
    q[6] *= 1.0 + 1e-9  # float round-off: not a repair
    tables["pose"][["qw", "qx", "qy", "qz"]] = q
    log = load_flightlog(_mcap(tmp_path / f"{RUN.stem}.mcap", tables), use_cache=False, required=())
    repairs = log.provenance.repairs
    assert repairs.get("pose.zero_norm_quaternions") == 1
    assert repairs.get("pose.non_unit_quaternions") == 1
    out = log.pose[["qw", "qx", "qy", "qz"]].to_numpy()
    assert np.isnan(out[3]).all()
    np.testing.assert_allclose(out[5], q[5] / 2.0, rtol=1e-12)
    assert np.array_equal(out[6], q[6])  # untouched, bit for bit


def _mocap_record(mav: Any, stamp_us: int, q: list[float]) -> bytes:
    msg = mavlink2.MAVLink_att_pos_mocap_message(stamp_us, q, 0.0, 0.0, -1.0, [0.0] * 21)
    return struct.pack(">Q", START_NS // 1000 + stamp_us) + msg.pack(mav)


def test_mavlink_quaternions_are_counted_before_the_frame_conversion(tmp_path: Path) -> None:
    # The NED → ENU conversion normalises; the counts must come from what the log holds.
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    quats = [[1.0, 0.0, 0.0, 0.0]] * 50
    quats[10] = [0.0, 0.0, 0.0, 0.0]
    quats[20] = [0.0, 0.0, 0.0, 3.0]
    path = tmp_path / "mocap.tlog"
    path.write_bytes(
        b"".join(_mocap_record(mav, 1_000_000 + 4000 * k, q) for k, q in enumerate(quats))
    )
    prov = Provenance()
    pose = read_tlog(path, prov)["pose"]
    assert prov.repairs == {"pose.zero_norm_quaternions": 1, "pose.non_unit_quaternions": 1}
    q = pose[["qw", "qx", "qy", "qz"]].to_numpy()
    assert np.isnan(q[10]).all()
    np.testing.assert_allclose(np.linalg.norm(q[[0, 20]], axis=1), 1.0, atol=1e-12)
    again = Provenance()
    clean_table("pose", pose, again)  # already repaired: not counted twice
    assert again.repairs == {"pose.nan_samples": 1}


# --------------------------------------------------------------------------- events


def _window_log(events: list[tuple[float, str]]) -> FlightLog:
    t = np.arange(0.0, 10.0, 0.01)
    pose = pd.DataFrame(
        {"t": t, "x": 0.0, "y": 0.0, "z": 1.0, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
    )
    sp = pd.DataFrame(
        {"t": [0.5, 2.0], "x": 0.0, "y": 0.0, "z": [1.0, 1.5], "qw": 1.0, "qx": 0.0, "qy": 0.0}
    ).assign(qz=0.0)
    ev = pd.DataFrame(
        {"t": [e[0] for e in events], "name": [e[1] for e in events], "detail": ""},
        columns=["t", "name", "detail"],
    )
    return FlightLog(tables={"pose": pose, "setpoint": sp, "events": ev}, run=RUN)


def test_events_bounding_the_window_give_no_warning() -> None:
    log = _window_log([(1.0, "experiment_start"), (8.5, "experiment_end")])
    window = evaluation_window(log)
    assert (window.t_start, window.t_end, window.source) == (1.0, 8.5, "events..events")
    assert not log.provenance.warnings and not log.provenance.repairs


def test_start_after_end_is_a_counted_warning() -> None:
    log = _window_log([(8.5, "experiment_start"), (1.0, "experiment_end")])
    window = evaluation_window(log)
    assert window.source == "events..pose"
    evaluation_window(log)  # asked again (figures, metrics): still one count
    assert log.provenance.repairs == {"events.window_fallback": 1}
    assert log.provenance.warnings == [
        "evaluation window not bounded by the events: experiment_end at 1.000 s is before "
        "experiment_start at 8.500 s, ends at the last pose sample (9.990 s)"
    ]


def test_no_events_is_a_counted_warning() -> None:
    log = _window_log([])
    window = evaluation_window(log)
    assert window.source == "setpoint..pose"
    assert log.provenance.repairs == {"events.window_fallback": 1}
    assert log.provenance.warnings == [
        "evaluation window not bounded by the events: no experiment_start event, starts at the "
        "first setpoint change (2.000 s); no experiment_end event, ends at the last pose sample "
        "(9.990 s)"
    ]


def test_window_warning_reaches_the_run_analysis() -> None:
    from fahex_analysis.report.pipeline import analyse_flightlog

    sample = load_flightlog(SAMPLE, use_cache=False)
    events = sample.events
    sample.tables["events"] = events[events["name"] != "experiment_start"].reset_index(drop=True)
    analysis = analyse_flightlog(sample, {SAMPLE.name: "x"}, (SAMPLE,), series=False)
    assert analysis.metrics.window.source == "setpoint..events"
    assert any("no experiment_start event" in w for w in analysis.warnings)
    assert sample.provenance.repairs.get("events.window_fallback") == 1
