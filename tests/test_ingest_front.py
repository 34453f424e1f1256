"""Ingest front-end: detection, timeline cleaning, load/merge, run identity, cache, Parquet."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.errors import ConfigError, LogFormatError, MissingSignalError
from fahex_analysis.flightlog import FlightLog, Provenance, RunId
from fahex_analysis.ingest import load as load_mod
from fahex_analysis.ingest.detect import LogFormat, detect_format
from fahex_analysis.ingest.load import (
    DIGEST_MEMO,
    load_flightlog,
    read_saved_flightlog,
    save_flightlog,
)
from fahex_analysis.ingest.timeline import clean_table_stats
from fahex_analysis.logformat.tlog_writer import write_run_tlog
from fahex_analysis.sources import Source

START_NS = 1_700_000_000_123_456_789


def _imu(duration_s: float = 2.0, rate_hz: float = 500.0, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    g = np.cumsum(rng.normal(size=(t.size, 3)), axis=0) * 0.01
    return pd.DataFrame(
        {"t": t, "ax": 0.1, "ay": -0.2, "az": 9.81, "gx": g[:, 0], "gy": g[:, 1], "gz": g[:, 2]}
    )


def _pose(duration_s: float = 2.0, rate_hz: float = 250.0) -> pd.DataFrame:
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    yaw = 0.2 * np.sin(t)
    return pd.DataFrame(
        {
            "t": t,
            "x": 1.0,
            "y": 2.0,
            "z": 0.5 + 0.01 * t,
            "qw": np.cos(yaw / 2),
            "qx": 0.0,
            "qy": 0.0,
            "qz": np.sin(yaw / 2),
        }
    )


def _esc(duration_s: float = 2.0, rate_hz: float = 100.0) -> pd.DataFrame:
    t = np.arange(int(duration_s * rate_hz)) / rate_hz
    rows = [(ti, r, 400.0 + 10 * r, 16.0, 5.0, 40.0) for ti in t for r in range(1, 7)]
    return pd.DataFrame(rows, columns=["t", "rotor", "speed", "voltage", "current", "temperature"])


def _tlog(path: Path, **kw: float) -> Path:
    write_run_tlog(
        path,
        {"imu": _imu(), "pose": _pose(), "esc": _esc()},
        start_ns=START_NS,
        fc_offset_s=kw.get("offset", 42.0),
        fc_drift_ppm=kw.get("drift", 20.0),
    )
    return path


# --------------------------------------------------------------------------- detect


@pytest.mark.parametrize(
    ("head", "expected"),
    [
        (b"\x89MCAP0\r\n" + bytes(40), LogFormat.MCAP),
        (b"#ROSBAG V2.0\n" + bytes(40), LogFormat.ROS1),
        (b"SQLite format 3\x00" + bytes(84), LogFormat.SQLITE),
        (b"ULog\x01\x12\x35\x01" + bytes(40), LogFormat.ULOG),
        (b"\xa3\x95\x80\x80YFMT" + bytes(40), LogFormat.DATAFLASH),
    ],
)
def test_detect_by_magic_not_extension(tmp_path: Path, head: bytes, expected: LogFormat) -> None:
    path = tmp_path / "log.txt"  # a misleading extension
    path.write_bytes(head)
    assert detect_format(path) is expected


def test_detect_tlog_and_ros2_folder(tmp_path: Path) -> None:
    tlog = _tlog(tmp_path / "flight.mcap")  # a tlog under a wrong extension
    assert detect_format(tlog) is LogFormat.TLOG
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert detect_format(bag) is LogFormat.ROS2
    with pytest.raises(LogFormatError, match=r"no metadata\.yaml"):
        detect_format(tmp_path)


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"", "empty file"),
        (bytes(range(256)) * 4, "not a recognised"),
        (b"time,x,y\n0,1,2\n", "not a recognised"),
    ],
)
def test_detect_rejects_non_logs(tmp_path: Path, content: bytes, problem: str) -> None:
    path = tmp_path / "x.tlog"
    path.write_bytes(content)
    with pytest.raises(LogFormatError, match=problem) as info:
        detect_format(path)
    assert str(info.value).startswith(str(path))


# --------------------------------------------------------------------------- timeline


def test_timeline_counts_backwards_duplicates_gaps_nan() -> None:
    t_ns = (np.arange(1000) * 2_000_000).astype(np.int64)  # 500 Hz
    t_ns = np.delete(t_ns, np.arange(500, 520))  # one 42 ms gap
    frame = pd.DataFrame({"t_ns": t_ns, "gx": np.arange(t_ns.size, dtype=float)})
    frame.loc[[10, 11, 12], "gx"] = np.nan
    frame.loc[13, "gx"] = np.inf
    dup = frame.iloc[[100, 200]]
    swapped = frame.iloc[[300, 301]].iloc[::-1]
    messy = pd.concat([frame.iloc[:300], swapped, frame.iloc[302:], dup], ignore_index=True)
    prov = Provenance()
    clean, stats = clean_table_stats("imu", messy, prov)
    assert stats.backwards == 2  # the swap, and the appended duplicates going back
    assert stats.duplicates == 2
    assert stats.gaps == 1
    assert stats.nan_samples == 4
    assert stats.rate_hz == pytest.approx(500.0)
    assert stats.max_gap_s == pytest.approx(0.042)
    assert len(clean) == 980
    assert np.all(np.diff(clean["t_ns"].to_numpy()) > 0)
    assert np.isnan(clean.loc[13, "gx"])  # Inf kept as a NaN gap, row not dropped
    assert prov.repairs == {
        "imu.backwards": 2,
        "imu.duplicates": 2,
        "imu.gaps": 1,
        "imu.nan_samples": 4,
    }
    assert any("2 duplicated stamps" in w for w in prov.warnings)


def test_timeline_rate_drop_and_long_form_esc() -> None:
    fast = np.arange(0, 2_000_000_000, 2_000_000)
    slow = np.arange(2_000_000_000, 4_000_000_000, 5_000_000)  # 500 → 200 Hz, no single gap
    t_ns = np.concatenate([fast, slow, np.arange(4_000_000_000, 6_000_000_000, 2_000_000)])
    prov = Provenance()
    _, stats = clean_table_stats("imu", pd.DataFrame({"t_ns": t_ns, "gx": 0.0}), prov)
    assert stats.gaps == 0 and stats.rate_drops == 2
    esc = pd.DataFrame(
        {
            "t_ns": np.repeat(np.arange(100) * 2_000_000, 6),
            "rotor": np.tile(np.arange(1, 7), 100),
            "speed": 1.0,
        }
    )
    prov = Provenance()
    clean, stats = clean_table_stats("esc", esc, prov)
    assert (stats.duplicates, stats.backwards, stats.gaps) == (0, 0, 0)
    assert stats.rate_hz == pytest.approx(500.0) and len(clean) == 600


# --------------------------------------------------------------------------- load


def test_load_tlog_run_identity_time_and_units(tmp_path: Path) -> None:
    path = _tlog(tmp_path / "exp2_indi_nominal_run01.tlog")
    fl = load_flightlog(path, cache_dir=tmp_path / "cache", required=("imu", "pose", "esc"))
    assert fl.run == RunId("exp2", "indi", "nominal", 1)
    assert len(fl.imu) == 1000 and len(fl.pose) == 500 and len(fl.esc) == 1200
    assert list(fl.imu.columns) == ["t", "ax", "ay", "az", "gx", "gy", "gz"]
    # A lone tlog is its own clock: t starts at 0 on the flight-controller clock.
    assert fl.imu["t"].iloc[0] == 0.0
    assert fl.provenance.time_origin == pytest.approx(42.0)
    np.testing.assert_allclose(np.diff(fl.imu["t"]), 0.002 * (1 + 20e-6), atol=1.1e-6)
    np.testing.assert_allclose(fl.imu["az"], 9.81, rtol=1e-6)  # FLU: specific force up
    assert fl.provenance.sources[0].format == "tlog"
    assert fl.provenance.sources[0].sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert "setpoint" not in fl.tables
    assert any("no 'setpoint'" in w for w in fl.provenance.warnings)


def test_missing_required_signal_is_an_error_unless_relaxed(tmp_path: Path) -> None:
    path = _tlog(tmp_path / "flight.tlog")
    with pytest.raises(MissingSignalError, match="required signal 'state'") as info:
        load_flightlog(path, use_cache=False)
    assert str(info.value).startswith(str(path))
    fl = load_flightlog(path, use_cache=False, required=())
    assert fl.run is None
    assert any("run identity unknown" in w for w in fl.provenance.warnings)


def test_cache_hit_skips_readers_and_keeps_input_untouched(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _tlog(tmp_path / "exp1_geo_cf0.5_run03.tlog")
    before = (path.stat().st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest())
    calls: list[Path] = []
    real = load_mod._read_source

    def counting(source: load_mod.Source, *args: object) -> dict[str, pd.DataFrame]:
        calls.append(source.path)
        return real(source, *args)  # type: ignore[arg-type]

    monkeypatch.setattr(load_mod, "_read_source", counting)
    cache = tmp_path / "cache"
    first = load_flightlog(path, cache_dir=cache, required=())
    second = load_flightlog(path, cache_dir=cache, required=())
    assert len(calls) == 1  # the second load decoded nothing
    assert second.run == first.run == RunId("exp1", "geo", "cf0.5", 3)
    for name, frame in first.tables.items():
        pd.testing.assert_frame_equal(second.tables[name], frame)
    assert second.provenance.repairs == first.provenance.repairs

    def entries() -> list[Path]:  # the cache's entries, not its memo of input hashes
        return [p for p in cache.iterdir() if p.name != DIGEST_MEMO]

    assert len(entries()) == 1
    assert (path.stat().st_mtime_ns, hashlib.sha256(path.read_bytes()).hexdigest()) == before
    # Different content (a moved copy with another drift) → a different key → decoded again.
    (tmp_path / "other").mkdir()
    other = _tlog(tmp_path / "other" / "exp1_geo_cf0.5_run03.tlog", drift=-5.0)
    load_flightlog(other, cache_dir=cache, required=())
    assert len(calls) == 2 and len(entries()) == 2
    load_flightlog(path, cache_dir=cache, required=(), use_cache=False)
    assert len(calls) == 3


def test_save_and_read_round_trip_lossless(tmp_path: Path) -> None:
    tables = {
        "imu": pd.DataFrame(
            {
                "t": [0.0, 0.002, 1e-9 * 3],
                "ax": [1.0, np.nan, -0.0],
                "ay": 0.0,
                "az": 9.81,
                "gx": 0.1,
                "gy": 0.2,
                "gz": 1e-300,
            }
        ),
        "events": pd.DataFrame(
            {"t": [0.5, 1.5], "name": ["step", "load_on"], "detail": ["roll +8°", ""]}
        ),
        "esc": pd.DataFrame(
            {
                "t": [0.0, 0.0],
                "rotor": np.array([1, 2], dtype=np.int64),
                "speed": [400.0, 401.5],
                "voltage": 16.0,
                "current": 5.0,
                "temperature": np.nan,
            }
        ),
        "controller": pd.DataFrame({"t": [0.0], "controller": ["indi"], "saturated": [True]}),
    }
    prov = Provenance(
        sources=[Source(Path("/x.mcap"), LogFormat.MCAP, 3, "ab")],
        repairs={"imu.gaps": 2},
        warnings=["w"],
        metadata={"seed": "7"},
        clock_offsets={"x.tlog": {"offset_s": 1.5, "drift_std_ppm": float("nan")}},
    )
    fl = FlightLog(tables=tables, run=RunId("exp5", "geo", "noise3", 10), provenance=prov)
    out = save_flightlog(fl, tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == [
        "controller.parquet",
        "esc.parquet",
        "events.parquet",
        "imu.parquet",
        "provenance.json",
    ]
    back = read_saved_flightlog(out)
    assert back.run == fl.run
    for name, frame in tables.items():
        pd.testing.assert_frame_equal(back.tables[name], frame, check_dtype=True)
    assert back.provenance.repairs == prov.repairs and back.provenance.metadata == prov.metadata
    assert np.isnan(back.provenance.clock_offsets["x.tlog"]["drift_std_ppm"])
    save_flightlog(fl, tmp_path / "run")  # replacing an existing folder works
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    with pytest.raises(LogFormatError, match="not a saved FlightLog"):
        read_saved_flightlog(tmp_path)


@pytest.mark.parametrize("kind", ["toml", "csv"])
def test_manifest_gives_run_identity(tmp_path: Path, kind: str) -> None:
    path = _tlog(tmp_path / "flight_0815.tlog")
    if kind == "toml":
        (tmp_path / "manifest.toml").write_text(
            '[[run]]\nfile = "flight_0815.tlog"\nexperiment = "exp3"\ncontroller = "geo"\n'
            'condition = "gust"\nrun = 4\n'
        )
    else:
        (tmp_path / "manifest.csv").write_text(
            "file,experiment,controller,condition,run\nflight_0815,exp3,geo,gust,4\n"
        )
    fl = load_flightlog(path, use_cache=False, required=())
    assert fl.run == RunId("exp3", "geo", "gust", 4)


def test_bad_manifest_entry_names_the_manifest(tmp_path: Path) -> None:
    path = _tlog(tmp_path / "flight.tlog")
    (tmp_path / "manifest.csv").write_text(
        "file,experiment,controller,condition,run\nflight.tlog,exp9,geo,x,1\n"
    )
    with pytest.raises(ConfigError, match=r"manifest\.csv"):
        load_flightlog(path, use_cache=False, required=())


def test_merge_mcap_and_tlog_on_companion_clock(tmp_path: Path) -> None:
    pytest.importorskip("fahex_analysis.ingest.ros_reader")
    from fahex_analysis.logformat.mcap_writer import write_run_mcap

    run = RunId("exp2", "indi", "nominal", 1)
    imu, pose, esc = _imu(), _pose(), _esc()
    mcap = tmp_path / "exp2_indi_nominal_run01.mcap"
    tlog = tmp_path / "exp2_indi_nominal_run01.tlog"
    write_run_mcap(mcap, {"imu": imu, "pose": pose}, run=run, metadata={}, start_ns=START_NS)
    write_run_tlog(
        tlog,
        {"imu": imu, "pose": pose, "esc": esc},
        start_ns=START_NS,
        fc_offset_s=812.5,
        fc_drift_ppm=-35.0,
    )
    fl = load_flightlog([tlog, mcap], use_cache=False, required=("imu", "pose", "esc"))
    assert fl.run == run
    assert fl.provenance.metadata["time_origin_ns"] == str(START_NS)
    # The MCAP's own signals win, exactly (integer-ns origin subtraction).
    np.testing.assert_array_equal(fl.imu["t"].to_numpy(), imu["t"].to_numpy())
    np.testing.assert_array_equal(fl.imu["gx"].to_numpy(), imu["gx"].to_numpy())
    # ESC only in the tlog: mapped from the flight-controller clock within 10 µs.
    expected = esc.sort_values(["t", "rotor"], kind="mergesort")
    assert len(fl.esc) == len(expected)
    assert np.max(np.abs(fl.esc["t"].to_numpy() - expected["t"].to_numpy())) < 1e-5
    rec = fl.provenance.clock_offsets[tlog.name]
    assert rec["timesync"] == 1.0 and rec["drift_ppm"] == pytest.approx(-35.0, abs=0.5)
    assert fl.provenance.message_counts["/fahex/imu"] == 1000
    assert fl.provenance.message_counts["ESC_TELEMETRY_5_TO_8"] == 200


def test_empty_file_and_bare_sqlite(tmp_path: Path) -> None:
    empty = tmp_path / "exp1_geo_nominal_run01.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        load_flightlog(empty, use_cache=False)
    db3 = tmp_path / "bag_0.db3"
    db3.write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(LogFormatError, match=r"metadata\.yaml"):
        load_flightlog(db3, use_cache=False)
