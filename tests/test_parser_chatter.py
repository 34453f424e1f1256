"""Third-party parsers' printed diagnostics never reach the terminal raw: captured and counted."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from fahex_analysis.cli.ingest import main
from fahex_analysis.ingest.load import load_flightlog

IMU_COLUMNS = "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"


def _fmt(msg_type: int, length: int, name: str, fmt: str, columns: str) -> bytes:
    body = struct.pack(
        "<BB4s16s64s", msg_type, length, name.encode(), fmt.encode(), columns.encode()
    )
    return b"\xa3\x95\x80" + body


def _dataflash_with_junk(path: Path) -> Path:
    """A DataFlash log with junk bytes (a terminal escape among them) between two records."""
    out = bytearray(_fmt(128, 89, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns"))
    out += _fmt(10, 36, "IMU", "QBffffff", IMU_COLUMNS)
    for k in range(100):
        fields = struct.pack("<QB6f", 1_000_000 + 20_000 * k, 0, 0.01, 0, 0, 0, 0, -9.81)
        out += b"\xa3\x95\x0a" + fields
        if k == 50:
            out += b"\x1b]0;pwned\x07"  # would retitle a terminal if echoed raw
    path.write_bytes(bytes(out))
    return path


def test_parser_prints_are_captured_and_counted(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    log = load_flightlog(_dataflash_with_junk(tmp_path / "x.bin"), use_cache=False, required=())
    out, err = capfd.readouterr()
    assert "bad header" not in out + err
    assert log.provenance.repairs.get("dataflash.parser_messages", 0) >= 1
    assert any("parser reported" in w and "\x1b" not in w for w in log.provenance.warnings)


def test_cli_output_has_no_raw_escape_from_the_parser(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    log = _dataflash_with_junk(tmp_path / "x.bin")
    main([str(log), "--no-cache", "--out", str(tmp_path / "out")])
    out, err = capfd.readouterr()
    assert "\x1b" not in out and "\x1b" not in err
