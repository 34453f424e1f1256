"""Issue 10: a saved FlightLog folder (fahex-ingest's output) is a log like any other.

``fahex-replay tables/<run>`` writes what ``fahex-replay <run>.mcap`` writes, ``fahex-report
tables`` gives the numbers of ``fahex-report logs``, every command takes ``--topic-map``, and a
flight-controller log's ``rc_out`` table reads back. Logs: the committed sample runs, rewritten
by the project's MCAP writer; a tlog framed with pymavlink's own ``pack``.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pandas as pd
import pytest

from fahex_analysis.cli.ingest import main as ingest_main
from fahex_analysis.cli.replay import main as replay_main
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.cli.validate import expand_logs
from fahex_analysis.errors import LogFormatError, MissingSignalError
from fahex_analysis.flightlog import REQUIRED_TABLES
from fahex_analysis.ingest.load import is_saved_flightlog, load_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples"
INDI = SAMPLES / "exp2_indi_nominal_run01.mcap"


@pytest.fixture(scope="module")
def tables(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``fahex-ingest data/samples/*.mcap --out tables``."""
    out = tmp_path_factory.mktemp("saved") / "tables"
    logs = sorted(str(p) for p in SAMPLES.glob("*.mcap"))
    assert ingest_main([*logs, "--out", str(out), "--no-cache"]) == 0
    return out


def test_report_of_saved_folders_equals_report_of_the_logs(tables: Path, tmp_path: Path) -> None:
    runs = sorted(tables.iterdir())
    stale = tables / ".exp2_geo_nominal_run01.tmp-1-x"  # an interrupted ingest's staging copy
    stale.mkdir()
    (stale / "provenance.json").write_bytes((runs[0] / "provenance.json").read_bytes())
    assert expand_logs([tables]) == runs  # was: "no logs in this folder"
    stale.joinpath("provenance.json").unlink()
    stale.rmdir()
    expected = {}
    for name, source in (("logs", SAMPLES), ("tables", tables)):
        path = tmp_path / f"{name}.json"
        args = [str(source), "--no-report", "--no-cache", "--quiet"]
        assert report_main([*args, "--write-expected", str(path)]) == 0
        expected[name] = json.loads(path.read_text())
    assert expected["tables"] == expected["logs"]  # every number, and the logs' content hashes
    assert len(expected["logs"]["metrics"]) > 40
    # And the recorded numbers check against the saved folders, matched by content.
    args = [str(tables), "--no-report", "--no-cache", "--quiet"]
    assert report_main([*args, "--check", str(tmp_path / "logs.json")]) == 0


def test_replay_of_a_saved_folder_equals_replay_of_the_log(tables: Path, tmp_path: Path) -> None:
    folder = tables / "exp2_indi_nominal_run01"
    assert is_saved_flightlog(folder) and not is_saved_flightlog(INDI)
    outs = {}
    for name, log in (("log", INDI), ("saved", folder)):
        outs[name] = tmp_path / name
        args = [str(log), "--out", str(outs[name]), "--no-cache"]
        assert replay_main(args) == 0  # was: "not a ROS 2 bag (no metadata.yaml inside)"
    names = sorted(p.name for p in outs["log"].iterdir())
    assert names == sorted(p.name for p in outs["saved"].iterdir())
    assert {"commands.parquet", "wrench.parquet", "summary.json"} <= set(names)
    for name in names:  # byte for byte
        assert (outs["log"] / name).read_bytes() == (outs["saved"] / name).read_bytes(), name


def test_saved_folder_is_one_whole_run(tables: Path, tmp_path: Path) -> None:
    folder = tables / "exp2_geo_nominal_run01"
    with pytest.raises(LogFormatError, match="a saved FlightLog folder is a whole run"):
        load_flightlog([folder, INDI])
    partial = tmp_path / "exp2_geo_nominal_run01"
    partial.mkdir()
    for item in folder.iterdir():
        if item.name != "state.parquet":
            (partial / item.name).write_bytes(item.read_bytes())
    meta = json.loads((partial / "provenance.json").read_text())
    meta["tables"].remove("state")
    (partial / "provenance.json").write_text(json.dumps(meta))
    log = load_flightlog(partial, required=())
    assert "state" not in log.tables and log.run is not None and log.run.controller == "geo"
    with pytest.raises(MissingSignalError, match="required signal 'state' not found"):
        load_flightlog(partial, required=REQUIRED_TABLES)


def _servo_tlog(path: Path) -> Path:
    """A tlog with HIGHRES_IMU at 200 Hz and SERVO_OUTPUT_RAW (6 channels) at 50 Hz."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    start_us = 1_700_000_000 * 1_000_000
    out = bytearray()
    for k in range(400):
        us = 10_000 + k * 5000
        imu = mavlink2.MAVLink_highres_imu_message(
            us, 0.0, 0.0, -9.81, 0.01 * k, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        out += struct.pack(">Q", start_us + us) + imu.pack(mav)
        if k % 4 == 0:
            pwm = [1100 + k] * 6 + [0] * 10
            servo = mavlink2.MAVLink_servo_output_raw_message(us, 0, *pwm[:8], *pwm[8:])
            out += struct.pack(">Q", start_us + us) + servo.pack(mav)
    path.write_bytes(bytes(out))
    return path


def test_rc_out_of_a_flight_controller_log_reads_back(tmp_path: Path) -> None:
    log = _servo_tlog(tmp_path / "exp1_geo_nominal_run01.tlog")
    out = tmp_path / "tables"
    assert ingest_main([str(log), "--out", str(out), "--no-cache"]) == 0
    fresh = load_flightlog(log, use_cache=False, required=())
    # Was: "'tables' must list known table names" — a .bin/.tlog's folder could not be read.
    saved = load_flightlog(out / "exp1_geo_nominal_run01", required=())
    assert sorted(saved.tables) == ["imu", "rc_out"]
    assert list(saved.table("rc_out").columns) == ["t", *(f"ch_{i}" for i in range(1, 7))]
    pd.testing.assert_frame_equal(saved.table("rc_out"), fresh.table("rc_out"))
    # The ingest cache is the same format: a second load is a hit, not a rebuilt entry.
    cache = tmp_path / "cache"
    load_flightlog(log, cache_dir=cache, required=())
    again = load_flightlog(log, cache_dir=cache, required=())
    assert not any("damaged cache entry" in w for w in again.provenance.warnings)
    assert again.table("rc_out").shape == (100, 7)


def test_every_command_takes_a_topic_map(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The setpoint is never searched by message type: on another topic it needs the map.
    sample = load_flightlog(INDI, use_cache=False)
    log = tmp_path / "lab" / INDI.name
    log.parent.mkdir()
    write_run_mcap(
        log,
        {n: sample.tables[n] for n in sample.tables},
        run=sample.run,
        metadata={},
        start_ns=int(sample.provenance.metadata["time_origin_ns"]),
        topic_map={"setpoint": "/lab/goal"},
    )
    topic_map = tmp_path / "topics.toml"
    topic_map.write_text('[topics]\nsetpoint = "/lab/goal"\n')
    mapped = ["--topic-map", str(topic_map)]

    replay = [str(log), "--no-cache", "--controller", "indi", "--out"]
    assert replay_main([*replay, str(tmp_path / "r0")]) == 2
    assert "'setpoint'" in capsys.readouterr().err
    assert replay_main([*replay, str(tmp_path / "r1"), *mapped]) == 0

    args = [str(log), "--no-report", "--no-cache", "--quiet", "--residuals"]
    assert report_main(args) == 0
    assert "residuals not computed: no setpoint table" in capsys.readouterr().err
    assert report_main([*args, *mapped]) == 0
    assert "not computed" not in capsys.readouterr().err

    out = tmp_path / "tables"
    assert ingest_main([str(log), "--out", str(out), "--no-cache", *mapped]) == 0
    assert "setpoint" in json.loads((out / log.stem / "provenance.json").read_text())["tables"]
    # A bad map is one line before any log is read, for every command.
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\nodometry = "/x"\n')
    for main, extra in (
        (replay_main, ["--out", str(tmp_path / "r2")]),
        (report_main, ["--no-report"]),
        (ingest_main, ["--out", str(tmp_path / "o2")]),
    ):
        capsys.readouterr()
        assert main([str(log), *extra, "--no-cache", "--topic-map", str(bad)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "unknown [topics] keys odometry" in err[0], err
