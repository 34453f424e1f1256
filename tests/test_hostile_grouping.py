"""Which files form one run (issue 12, item 2): one folder, one stem, companions (one ROS log +
flight-controller logs). Same-named logs in other folders are other flights — never merged, never
silently overwritten, never mislabelled."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli.ingest import main as ingest_main
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.errors import LogFormatError, RunIdentityError
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, RunId
from fahex_analysis.ingest.load import group_by_run, load_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.tlog_writer import write_run_tlog
from fahex_analysis.report.pipeline import analyse_logs

START_NS = 1_700_000_000_000_000_000
RUN = RunId("exp1", "geo", "nominal", 1)


def _flight(offset_m: float, duration_s: float = 2.0) -> dict[str, pd.DataFrame]:
    """A hover ``offset_m`` beside the setpoint: every table the report needs, at 100 Hz."""
    t = np.arange(0.0, duration_s, 0.01)
    n = t.size
    level = {"qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
    pose = pd.DataFrame({"t": t, "x": offset_m, "y": 0.0, "z": 1.0, **level})
    zeros = {c: 0.0 for c in ("vx", "vy", "vz", "wx", "wy", "wz")}
    state = pd.DataFrame({"t": t, "x": offset_m, "y": 0.0, "z": 1.0, **zeros, **level})
    imu = pd.DataFrame(
        {"t": t, "ax": 0.0, "ay": 0.0, "az": 9.81, "gx": 0.01 * np.sin(7 * t), "gy": 0.0, "gz": 0.0}
    )
    esc = pd.DataFrame(
        {
            "t": np.repeat(t, 6),
            "rotor": np.tile(np.arange(1, 7), n),
            "speed": 600.0,
            "voltage": 16.0,
            "current": 5.0,
            "temperature": 40.0,
        }
    )
    setpoint = pd.DataFrame({"t": [0.0], "x": [0.0], "y": [0.0], "z": [1.0], **level})
    ctrl = pd.DataFrame({c: np.zeros(n) for c in CONTROLLER_COLUMNS})
    ctrl["t"], ctrl["controller"], ctrl["rate_hz"] = t, "geo", 100.0
    ctrl["p_ref_z"], ctrl["q_ref_w"] = 1.0, 1.0
    return {
        "pose": pose,
        "state": state,
        "imu": imu,
        "esc": esc,
        "setpoint": setpoint,
        "controller": ctrl,
    }


def _mcap(path: Path, offset_m: float = 0.01, run: RunId | None = RUN) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run_mcap(path, _flight(offset_m), run=run, metadata={}, start_ns=START_NS)
    return path


def _tlog(path: Path, offset_m: float = 0.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tables = {k: v for k, v in _flight(offset_m).items() if k in ("imu", "pose")}
    write_run_tlog(path, tables, start_ns=START_NS, fc_offset_s=5.0, fc_drift_ppm=0.0)
    return path


# --------------------------------------------------------------------------- grouping


def test_groups_are_one_folder_and_one_stem(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    for name in ("monday/run01.mcap", "monday/run01.tlog", "tuesday/run01.mcap", "bag/run01"):
        Path(name).parent.mkdir(parents=True, exist_ok=True)
        Path(name).mkdir() if name == "bag/run01" else Path(name).write_bytes(b"x")
    given = [
        Path("monday/run01.mcap"),
        Path("tuesday/run01.mcap"),
        Path("./monday/run01.tlog"),  # a companion, spelt another way
        Path("monday/run01.mcap"),  # given twice: one file
        Path("bag/run01"),  # a ROS 2 bag folder
    ]
    groups = list(group_by_run(given).values())
    assert groups == [
        [Path("monday/run01.mcap"), Path("monday/run01.tlog")],
        [Path("tuesday/run01.mcap")],
        [Path("bag/run01")],
    ]


def test_two_ros_logs_for_one_run_are_refused_naming_both(tmp_path: Path) -> None:
    first = _mcap(tmp_path / "exp1_geo_nominal_run01.mcap")
    second = _mcap(tmp_path / "exp1_geo_nominal_run01.bag", 0.2)  # MCAP content, .bag name
    (files,) = group_by_run([first, second]).values()
    with pytest.raises(LogFormatError) as info:
        load_flightlog(files, use_cache=False)
    assert str(info.value).startswith(str(second)) and str(first) in str(info.value)


def test_companions_naming_different_runs_are_refused_naming_both(tmp_path: Path) -> None:
    mcap = _mcap(tmp_path / "exp1_geo_nominal_run01.mcap", run=RunId("exp1", "indi", "nominal", 1))
    tlog = _tlog(tmp_path / "exp1_geo_nominal_run01.tlog")
    with pytest.raises(RunIdentityError) as info:
        load_flightlog([mcap, tlog], use_cache=False)
    text = str(info.value)
    assert str(mcap) in text and str(tlog) in text
    assert "exp1_indi_nominal_run01" in text and "exp1_geo_nominal_run01" in text


# --------------------------------------------------------------------------- fahex-ingest


def test_ingest_refuses_two_folders_flights_with_one_identity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monday = _tlog(tmp_path / "monday" / "exp1_geo_nominal_run01.tlog", 0.0)
    tuesday = _tlog(tmp_path / "tuesday" / "exp1_geo_nominal_run01.tlog", 0.3)
    single = _tlog(tmp_path / "monday" / "exp1_geo_nominal_run02.tlog")
    out = tmp_path / "out"
    previous = out / "exp1_geo_nominal_run01"
    previous.mkdir(parents=True)
    (previous / "keep.txt").write_text("earlier ingest")
    args = [str(monday), str(tuesday), str(single), "--out", str(out), "--no-cache"]
    assert ingest_main([*args, "--allow-missing"]) == 2
    err = [e for e in capsys.readouterr().err.splitlines() if "ingesting:" not in e]
    assert len(err) == 2
    assert err[0].startswith(
        f"fahex-ingest: {monday}: same run exp1_geo_nominal_run01 as {tuesday}"
    )
    assert err[1].startswith(
        f"fahex-ingest: {tuesday}: same run exp1_geo_nominal_run01 as {monday}"
    )
    # Neither written, the earlier output untouched, the other run written, no staging left.
    assert (previous / "keep.txt").read_text() == "earlier ingest"
    assert sorted(p.name for p in out.iterdir()) == [
        "exp1_geo_nominal_run01",
        "exp1_geo_nominal_run02",
    ]


def test_ingest_refuses_two_names_with_one_metadata_identity(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = _mcap(tmp_path / "flight_a.mcap", 0.01)
    b = _mcap(tmp_path / "flight_b.mcap", 0.02)
    out = tmp_path / "out"
    assert ingest_main([str(a), str(b), "--out", str(out), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert f"{a}: same run exp1_geo_nominal_run01 as {b}" in err
    assert not out.exists() or not any(out.iterdir())


# --------------------------------------------------------------------------- fahex-report


def test_report_analyses_same_named_flights_of_two_folders_as_two_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monday = _mcap(tmp_path / "monday" / "exp1_geo_nominal_run01.mcap", 0.01)
    tuesday = _mcap(tmp_path / "tuesday" / "exp1_geo_nominal_run01.mcap", 0.05)
    expected = tmp_path / "expected.json"
    args = [str(monday.parent), str(tuesday.parent), "--no-report", "--no-cache", "--quiet"]
    assert report_main([*args, "--write-expected", str(expected)]) == 0
    captured = capsys.readouterr()
    assert "2 runs in 1 cases" in captured.out
    assert f"{tuesday} is also exp1_geo_nominal_run01, like {monday}" in captured.err
    assert "analysed as run 2 of its case" in captured.err
    # Both flights' logs in the provenance, neither hiding the other.
    hashes = json.loads(expected.read_text())["logs"]["sha256"]
    assert len(hashes) == 2 and len(set(hashes.values())) == 2

    analyses, failures = analyse_logs([monday, tuesday], use_cache=False)
    assert not failures
    assert [a.run for a in analyses] == [RUN, RunId("exp1", "geo", "nominal", 2)]
    # Each run keeps its own numbers: Monday's 1 cm, Tuesday's 5 cm.
    assert [round(a.metrics.e_pos.mean, 6) for a in analyses] == [0.01, 0.05]


def test_report_counts_an_exact_copy_once(tmp_path: Path) -> None:
    monday = _mcap(tmp_path / "monday" / "exp1_geo_nominal_run01.mcap")
    backup = tmp_path / "backup" / monday.name
    backup.parent.mkdir()
    backup.write_bytes(monday.read_bytes())
    analyses, failures = analyse_logs([monday, backup], use_cache=False)
    assert not failures and len(analyses) == 1
    assert any("same content" in w and str(backup) in w for w in analyses[0].warnings)
