"""Issue 12, medium item: what a third-party parser raises on bad bytes is one LogFormatError line.

DataFlash logs come from a small byte-level builder (FMT records + IMU messages), ULogs from one
too; the tlog case replaces pymavlink's frame reader to raise as it does on damaged input.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.cli.ingest import main
from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest.mavlink_reader import _ensure_mavlink2_dialect, read_dataflash, read_tlog
from fahex_analysis.ingest.ulog_reader import read_ulog
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.logformat.tlog_writer import write_run_tlog

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "reallogs"
IMU_COLUMNS = "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"


def _fmt(msg_type: int, length: int, name: str, fmt: str, columns: str) -> bytes:
    """One DataFlash FMT record (message type 128)."""
    body = struct.pack(
        "<BB4s16s64s", msg_type, length, name.encode(), fmt.encode(), columns.encode()
    )
    return b"\xa3\x95\x80" + body


def _write_dataflash(
    path: Path, imu_format: str = "QBffffff", n: int = 200, wild: dict[int, int] | None = None
) -> Path:
    """A minimal ArduPilot DataFlash log: FMT of FMT, FMT of IMU, ``n`` IMU messages at 50 Hz.

    ``wild``: message index → TimeUS to write instead of the regular one.
    """
    out = bytearray(_fmt(128, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    out += _fmt(10, 36, "IMU", imu_format, IMU_COLUMNS)
    for k in range(n):
        time_us = (wild or {}).get(k, 1_000_000 + 20_000 * k)
        fields = struct.pack("<QB6f", time_us, 0, 0.01, 0.0, 0.0, 0.0, 0.0, -9.81)
        out += b"\xa3\x95\x0a" + fields
    path.write_bytes(bytes(out))
    return path


def test_dataflash_builder_is_a_readable_log(tmp_path: Path) -> None:
    tables = read_dataflash(_write_dataflash(tmp_path / "ok.bin"), Provenance())
    assert len(tables["imu"]) == 200


def test_dataflash_stamp_beyond_any_time_is_dropped_and_counted(tmp_path: Path) -> None:
    path = _write_dataflash(tmp_path / "wrapped.bin", wild={50: 2**64 - 5_000_000})
    prov = Provenance()
    imu = read_dataflash(path, prov)["imu"]
    assert len(imu) == 199 and prov.repairs == {"imu.stamp_out_of_range": 1}
    assert any("wrapped.bin: imu: 1 samples with an out-of-range stamp" in w for w in prov.warnings)


def test_damaged_dataflash_fmt_record_is_a_log_format_error(tmp_path: Path) -> None:
    # One flipped byte in an FMT record's format string: pymavlink raises a bare Exception.
    path = _write_dataflash(tmp_path / "flipped.bin", imu_format="QBfffffY")
    with pytest.raises(LogFormatError, match=r"flipped\.bin: pymavlink cannot parse it") as info:
        read_dataflash(path, Provenance())
    assert "Unsupported format char" in str(info.value) and "\n" not in str(info.value)


def test_damaged_dataflash_is_one_line_of_the_cli_beside_a_good_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = _write_dataflash(tmp_path / "exp2_geo_nominal_run02.bin", imu_format="QBfffffY")
    good = tmp_path / "exp2_geo_nominal_run01.tlog"
    tables = random_run_tables(np.random.default_rng(0), 1.0)
    write_run_tlog(good, {"imu": tables["imu"]}, start_ns=10**18, fc_offset_s=3.0, fc_drift_ppm=0.0)
    code = main(
        [str(good), str(bad), "--out", str(tmp_path / "o"), "--allow-missing", "--no-cache"]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["exp2_geo_nominal_run01"]
    lines = [line for line in err.splitlines() if str(bad) in line]
    assert len(lines) == 1 and "pymavlink cannot parse it" in lines[0]
    assert "Traceback" not in err


def test_real_dataflash_with_a_flipped_fmt_byte(tmp_path: Path) -> None:
    real = REAL / "dkla-copter33-pixhawk-log171.bin"
    if not real.exists():
        pytest.skip("real DataFlash log not available")
    data = bytearray(real.read_bytes()[:150_000])  # a prefix is a valid, shorter log
    data[1522] ^= 0x10  # MODE FMT format "IMB" → "YMB" (a flip found by fuzzing)
    path = tmp_path / "flip.bin"
    path.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match="Unsupported format char"):
        read_dataflash(path, Provenance())


def test_tlog_parser_exception_is_a_log_format_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "x.tlog"
    tables = random_run_tables(np.random.default_rng(0), 0.5)
    write_run_tlog(path, {"imu": tables["imu"]}, start_ns=10**18, fc_offset_s=3.0, fc_drift_ppm=0.0)
    mavutil = _ensure_mavlink2_dialect()

    def broken(self: object) -> None:
        raise Exception("invalid MAVLink prefix")  # what pymavlink raises on some bad bytes

    monkeypatch.setattr(mavutil.mavlogfile, "recv_msg", broken)
    with pytest.raises(LogFormatError, match=r"x\.tlog: pymavlink cannot parse it \(Exception"):
        read_tlog(path, Provenance())


def _ulog_message(kind: bytes, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), kind[0]) + body


def test_ulog_attitude_without_quaternion_is_a_log_format_error(tmp_path: Path) -> None:
    # A damaged format section: vehicle_attitude with other fields than q[0..3].
    out = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0))
    out += _ulog_message(b"B", bytes(40))
    out += _ulog_message(b"F", b"vehicle_attitude:uint64_t timestamp;float[3] r;")
    out += _ulog_message(b"A", struct.pack("<BH", 0, 0) + b"vehicle_attitude")
    for k in range(20):
        out += _ulog_message(b"D", struct.pack("<HQ3f", 0, 1000 * (k + 1), 0.0, 0.0, 0.0))
    path = tmp_path / "noq.ulg"
    path.write_bytes(bytes(out))
    with pytest.raises(LogFormatError, match=r"noq\.ulg: vehicle_attitude has no q"):
        read_ulog(path, Provenance())
