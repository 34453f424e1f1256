"""Issue 12, items 4 and 5: wild stamps cost neither memory nor a traceback; the simulator's tlog
is ingestible.

Fixtures are written by the project's writers (``write_result``, ``write_run_tlog``), pymavlink's
own ``pack`` for crafted MAVLink frames, and a small byte-level ULog builder.
"""

from __future__ import annotations

import struct
import time
import tracemalloc
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest import clock
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.ingest.mavlink_reader import read_tlog
from fahex_analysis.ingest.timeline import clean_table_stats
from fahex_analysis.ingest.ulog_reader import read_ulog
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.logformat.tlog_writer import write_run_tlog

YEAR_NS = int(365.25 * 86400 * 1e9)
START_NS = 1_700_000_000 * 1_000_000_000
RUN = RunId("exp2", "indi", "nominal", 1)
MEMORY_BUDGET_BYTES = 64 * 2**20  # what one 30k-row table may cost, whatever its stamps say


def _peak_bytes(work: Callable[[], Any]) -> tuple[Any, int, float]:
    """(result, peak traced allocation in bytes, seconds) of ``work()``."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        result = work()
        return result, tracemalloc.get_traced_memory()[1], time.perf_counter() - start
    finally:
        tracemalloc.stop()


def _imu_frame(t_ns: np.ndarray) -> pd.DataFrame:
    return pd.DataFrame({"t_ns": t_ns, "gx": 0.1, "gy": 0.0, "gz": 0.0})


# --------------------------------------------------------------------------- timeline


@pytest.mark.parametrize("years", [3, 100])
def test_one_wild_stamp_is_dropped_counted_and_costs_no_memory(years: int) -> None:
    t_ns = START_NS + np.arange(30_000, dtype=np.int64) * 2_000_000  # 60 s at 500 Hz
    t_ns[12_345] += years * YEAR_NS
    prov = Provenance()
    (clean, stats), peak, seconds = _peak_bytes(
        lambda: clean_table_stats("imu", _imu_frame(t_ns), prov)
    )
    assert stats.outlier_stamps == 1 and len(clean) == 29_999
    assert (stats.backwards, stats.gaps, stats.rate_drops) == (0, 0, 0)  # the rest is clean
    assert prov.repairs == {"imu.outlier_stamps": 1}
    assert any("1 stamps more than 1 h from all others dropped" in w for w in prov.warnings)
    assert peak < MEMORY_BUDGET_BYTES and seconds < 2.0


def test_two_recordings_far_apart_are_kept_and_counted_in_bounded_memory() -> None:
    # Not isolated: half the rows 100 years on. Kept (no guess which half is right), the gap
    # and the empty rate windows counted — without allocating one window per second.
    t_ns = START_NS + np.arange(30_000, dtype=np.int64) * 2_000_000
    t_ns[15_000:] += 100 * YEAR_NS
    prov = Provenance()
    (clean, stats), peak, _ = _peak_bytes(lambda: clean_table_stats("imu", _imu_frame(t_ns), prov))
    assert stats.outlier_stamps == 0 and len(clean) == 30_000
    assert stats.gaps == 1 and stats.rate_drops > 3_000_000_000
    assert peak < MEMORY_BUDGET_BYTES


def test_rate_drops_count_as_before_on_ordinary_stamps() -> None:
    # The count np.histogram gave over every window edge, which the cleaner no longer builds.
    rng = np.random.default_rng(12)
    for _ in range(40):
        n_rows = int(rng.integers(500, 4000))
        t_ns = np.unique(rng.integers(0, int(rng.uniform(30, 120) * 1e9), n_rows)) + START_NS
        _, stats = clean_table_stats("imu", _imu_frame(t_ns), Provenance())
        rate_hz = 1e9 / float(np.median(np.diff(t_ns)))
        window_s = max(1.0, 20.0 / rate_hz)
        n = int((t_ns[-1] - t_ns[0]) / 1e9 // window_s)
        edges = t_ns[0] + (np.arange(n + 1) * window_s * 1e9).astype(np.int64)
        counts = np.histogram(t_ns, bins=edges)[0]
        assert stats.rate_drops == int(np.count_nonzero(counts < 0.5 * rate_hz * window_s))


def test_clock_correlation_refuses_a_span_of_years() -> None:
    t_ns = START_NS + np.arange(2000, dtype=np.int64) * 2_000_000
    rate = np.sin(np.arange(2000) / 30.0)
    wild = t_ns.copy()
    wild[-1] += 100 * YEAR_NS
    with pytest.raises(clock.ClockSyncError, match="span"):
        clock.fit_xcorr(wild, rate, t_ns, rate)


# --------------------------------------------------------------------------- ULog


def _ulog_message(kind: bytes, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), kind[0]) + body


def _write_ulog(path: Path, stamps_us: Sequence[int]) -> Path:
    """A minimal ULog: one ``sensor_combined`` subscription, one message per stamp (µs)."""
    fields = "uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;"
    out = bytearray(b"ULog\x01\x12\x35\x01" + struct.pack("<Q", 0))
    out += _ulog_message(b"B", bytes(40))  # flag bits: none set
    out += _ulog_message(b"F", f"sensor_combined:{fields}".encode())
    out += _ulog_message(b"A", struct.pack("<BH", 0, 0) + b"sensor_combined")
    for k, t_us in enumerate(stamps_us):
        payload = struct.pack("<HQ6f", 0, t_us, 0.01 * k, 0.0, 0.0, 0.0, 0.0, -9.81)
        out += _ulog_message(b"D", payload)
    path.write_bytes(bytes(out))
    return path


def test_ulog_with_a_flipped_high_bit_and_a_stamp_years_off(tmp_path: Path) -> None:
    stamps = [1_000_000 + 4000 * k for k in range(5000)]  # 20 s at 250 Hz
    stamps[100] += 100 * YEAR_NS // 1000  # a flipped high bit: 100 years later
    stamps[200] |= 1 << 63  # beyond any time: would wrap negative in int64
    path = _write_ulog(tmp_path / "wild.ulg", stamps)
    prov = Provenance()
    tables = read_ulog(path, prov)
    assert prov.repairs == {"imu.stamp_out_of_range": 1}
    assert any("wild.ulg: imu: 1 samples with an out-of-range stamp" in w for w in prov.warnings)
    log, peak, seconds = _peak_bytes(
        lambda: load_flightlog(path, use_cache=False, required=("imu",))
    )
    assert log.provenance.repairs == {"imu.stamp_out_of_range": 1, "imu.outlier_stamps": 1}
    assert len(log.imu) == 4998 and len(tables["imu"]) == 4999
    assert float(log.imu["t"].max()) < 21.0  # the origin and span are the flight's
    assert peak < MEMORY_BUDGET_BYTES and seconds < 5.0


# --------------------------------------------------------------------------- tlog


def _sim_pair(folder: Path) -> tuple[Path, Path]:
    """What ``fahex-sim --tlog`` writes for one run (its own ``write_result``), without flying."""
    from fahex_analysis.sim.campaign import write_result

    tables = random_run_tables(np.random.default_rng(5), 2.6)  # 2 TIMESYNC pairs
    result: Any = SimpleNamespace(
        spec=SimpleNamespace(run=RUN), tables=tables, metadata={"seed": "5"}, start_ns=START_NS
    )
    mcap = folder / f"{RUN.stem}.mcap"
    write_result(result, mcap, write_tlog=True)
    return mcap, mcap.with_suffix(".tlog")


def test_simulator_tlog_ingests_with_its_mcap_and_alone(tmp_path: Path) -> None:
    mcap, tlog = _sim_pair(tmp_path)
    both = load_flightlog([mcap, tlog], use_cache=False)
    offsets = both.provenance.clock_offsets[tlog.name]
    assert offsets["timesync"] == 1.0
    # The flight controller booted 12.5 s before the recording and runs 40 ppm fast.
    assert offsets["offset_s"] == pytest.approx(-12.5 + START_NS / 1e9 - 40e-6 * 1.0, abs=1e-3)
    assert offsets["drift_ppm"] == pytest.approx(40.0, abs=0.5)
    alone = load_flightlog(tlog, use_cache=False, required=("imu", "pose", "esc"))
    assert "imu.stamp_out_of_range" not in alone.provenance.repairs
    assert "imu.stamp_from_log_time" not in alone.provenance.repairs
    assert len(alone.imu) == len(both.imu) and float(alone.imu["t"].iloc[0]) == 0.0


def test_writer_refuses_a_flight_controller_time_before_boot(tmp_path: Path) -> None:
    tables = random_run_tables(np.random.default_rng(1), 1.0)
    with pytest.raises(ValueError, match="before its boot"):
        write_run_tlog(
            tmp_path / "x.tlog",
            {"imu": tables["imu"]},
            start_ns=START_NS,
            fc_offset_s=-12.5,
            fc_drift_ppm=0.0,
        )
    assert not (tmp_path / "x.tlog").exists()


def _records(items: Iterator[tuple[int, Any]]) -> bytes:
    """tlog records (8-byte big-endian µs recorder stamp + frame) of (recorder µs, message)."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    return b"".join(struct.pack(">Q", stamp_us) + msg.pack(mav) for stamp_us, msg in items)


def _imu_message(time_usec: int) -> Any:
    return mavlink2.MAVLink_highres_imu_message(
        time_usec, 0.0, 0.0, -9.81, 0.01, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0b111111, 0
    )


def test_tlog_out_of_range_stamps_are_missing_not_a_traceback(tmp_path: Path) -> None:
    recorder_us = START_NS // 1000
    fc_us = 5_000_000

    def items() -> Iterator[tuple[int, Any]]:
        for k in range(300):
            t_us = fc_us + 2000 * k
            if k in (10, 11):
                t_us = 2**64 - 12_500_000 + 2000 * k  # a negative time written as uint64
            stamp = recorder_us + 2000 * k
            if k == 20:
                stamp = 2**63  # a recorder stamp no clock gives
            yield stamp, _imu_message(t_us)

    path = tmp_path / "wrapped.tlog"
    path.write_bytes(_records(items()))
    prov = Provenance()
    tables = read_tlog(path, prov)
    assert prov.repairs == {
        "imu.stamp_out_of_range": 2,
        "imu.stamp_from_log_time": 2,
        "tlog.bad_recorder_stamps": 1,
    }
    t_ns = tables["imu"]["t_ns"].to_numpy()
    assert len(t_ns) == 299
    # Placed at log time: on the flight-controller clock, between their neighbours.
    assert t_ns[10] == (fc_us + 2000 * 9) * 1000 + 2_000_000
    assert np.all(np.diff(t_ns) > 0)
