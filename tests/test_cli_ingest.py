"""fahex-ingest: outputs, summary, exit codes and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli.ingest import main
from fahex_analysis.ingest.load import group_by_run
from fahex_analysis.logformat.tlog_writer import write_run_tlog

REAL = Path(__file__).resolve().parents[2] / "shared" / "reallogs"


def _tlog(path: Path) -> Path:
    t = np.arange(1000) / 500.0
    imu = pd.DataFrame(
        {"t": t, "ax": 0.0, "ay": 0.0, "az": 9.81, "gx": np.sin(t), "gy": 0.0, "gz": 0.0}
    )
    tp = np.arange(500) / 250.0
    pose = pd.DataFrame(
        {"t": tp, "x": 0.0, "y": 0.0, "z": 1.0, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
    )
    write_run_tlog(
        path, {"imu": imu, "pose": pose}, start_ns=10**18, fc_offset_s=5.0, fc_drift_ppm=0.0
    )
    return path


def test_ingest_writes_tables_and_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _tlog(tmp_path / "exp4_geo_250hz_run07.tlog")
    out = tmp_path / "out"
    code = main(
        [str(log), "--out", str(out), "--cache-dir", str(tmp_path / "c"), "--allow-missing"]
    )
    assert code == 0
    run_dir = out / "exp4_geo_250hz_run07"
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "imu.parquet",
        "pose.parquet",
        "provenance.json",
    ]
    assert len(pd.read_parquet(run_dir / "imu.parquet")) == 1000
    meta = json.loads((run_dir / "provenance.json").read_text())
    assert meta["run"] == {
        "experiment": "exp4",
        "controller": "geo",
        "condition": "250hz",
        "run": 7,
    }
    text = capsys.readouterr().out
    assert "run exp4_geo_250hz_run07" in text
    assert "HIGHRES_IMU 1000" in text
    assert "imu" in text and "500.0 Hz" in text and "missing: esc, state, setpoint" in text


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"", "empty file"),
        (bytes(range(7, 250)) * 3, "not a recognised flight log"),
        (b"just some notes\n", "not a recognised flight log"),
    ],
)
def test_bad_input_exit_2_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, problem: str
) -> None:
    bad = tmp_path / "exp1_geo_nominal_run01.mcap"
    bad.write_bytes(content)
    assert main([str(bad), "--out", str(tmp_path / "o"), "--no-cache"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"fahex-ingest: {bad}: {problem}")
    assert "Traceback" not in err[0]


def test_missing_required_and_debug_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _tlog(tmp_path / "flight.tlog")
    # Missing tables refuse a run only with --strict (the default writes what the log has).
    assert main([str(log), "--out", str(tmp_path / "o"), "--no-cache", "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"fahex-ingest: {log}: required signal 'esc' not found; topics present: imu, pose"
    ]
    args = [str(log), "--out", str(tmp_path / "o"), "--no-cache", "--strict", "--debug"]
    assert main(args) == 2
    assert "Traceback" in capsys.readouterr().err


def test_jobs_and_progress_with_one_bad_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = [_tlog(tmp_path / f"exp5_indi_noise{n}_run01.tlog") for n in (0, 1)]
    bad = tmp_path / "broken.tlog"
    bad.write_bytes(b"\x00" * 3)
    code = main(
        [
            *map(str, logs),
            str(bad),
            "--out",
            str(tmp_path / "o"),
            "--jobs",
            "2",
            "--allow-missing",
            "--cache-dir",
            str(tmp_path / "c"),
        ]
    )
    assert code == 2
    captured = capsys.readouterr()
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "exp5_indi_noise0_run01",
        "exp5_indi_noise1_run01",
    ]
    assert "3/3" in captured.err
    assert f"fahex-ingest: {bad}: not a recognised flight log" in captured.err


def test_group_runs_by_stem(tmp_path: Path) -> None:
    paths = [tmp_path / "a.mcap", tmp_path / "a.tlog", tmp_path / "b.mcap"]
    # Keys are <folder>/<stem>: same-named files in other folders are other runs.
    assert group_by_run(paths) == {str(tmp_path / "a"): paths[:2], str(tmp_path / "b"): paths[2:]}


def test_real_logs_ingest_with_allow_missing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    names = [
        "eaics-plane385-cube-bench.tlog",
        "dkla-copter33-pixhawk-log171.bin",
        "pyulog-cubeorange-vtol-small.ulg",
    ]
    if not all((REAL / n).exists() for n in names):
        pytest.skip("real logs not available")
    code = main(
        [
            *(str(REAL / n) for n in names),
            "--out",
            str(tmp_path / "o"),
            "--allow-missing",
            "--no-cache",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "imu            11916 rows" in text and "imu             1298 rows" in text
    assert text.count("missing: pose, esc, setpoint") == 3


def test_a_folder_is_searched_for_logs_as_the_report_searches_it(tmp_path: Path) -> None:
    """``fahex-ingest logs --out tables`` takes the logs ``fahex-report logs`` analyses."""
    logs = tmp_path / "logs"
    (logs / "exp4").mkdir(parents=True)
    _tlog(logs / "exp4" / "exp4_geo_250hz_run01.tlog")
    _tlog(logs / "exp4_indi_250hz_run02.tlog")
    (logs / "notes.txt").write_text("not a log\n")
    out = tmp_path / "tables"
    assert main([str(logs), "--out", str(out), "--no-cache"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "exp4_geo_250hz_run01",
        "exp4_indi_250hz_run02",
    ]
