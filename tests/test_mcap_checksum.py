"""Every MCAP chunk's bytes are checked against its CRC: a flipped bit is a counted loss.

The CRC is computed with ISA-L's CRC-32 (``ingest/checksum.py``) for speed; it must be the
polynomial the MCAP format uses, zlib's, or every real chunk would look damaged.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest.checksum import crc32
from fahex_analysis.ingest.ros_reader import read_ros_columns
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.samples import random_run_tables


@pytest.mark.parametrize("size", [0, 1, 7, 4096, 1_000_003])
def test_crc32_is_zlibs(size: int) -> None:
    data = os.urandom(size)
    assert crc32(data) == zlib.crc32(data)
    assert crc32(memoryview(data)) == zlib.crc32(data)


def test_a_flipped_byte_in_an_uncompressed_chunk_is_caught_by_its_crc(tmp_path: Path) -> None:
    tables = random_run_tables(np.random.default_rng(5), 2.0)
    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    run = RunId("exp1", "geo", "nominal", 1)
    write_run_mcap(log, tables, run=run, metadata={}, start_ns=10**18, compression="none")
    clean = read_ros_columns(log, TopicMap(), Provenance())
    data = bytearray(log.read_bytes())
    # A float of the IMU's specific force, in the middle of the file (inside a chunk's records).
    target = np.float64(clean["imu"]["ax"][len(clean["imu"]) // 2]).tobytes()
    at = bytes(data).find(target)
    assert at > 0
    data[at + 3] ^= 0x10
    log.write_bytes(bytes(data))
    prov = Provenance()
    damaged = read_ros_columns(log, TopicMap(), prov, required=())
    assert any("crc" in k or "corrupt" in k for k in prov.repairs), prov.repairs
    # No wrong sample gets through: the damaged chunk's rows are gone, the others equal.
    values = set(np.asarray(damaged["imu"]["ax"]).tolist())
    assert values <= set(np.asarray(clean["imu"]["ax"]).tolist())
    assert len(damaged["imu"]) < len(clean["imu"])
