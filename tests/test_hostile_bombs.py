"""Decompression bombs: ingest memory stays bounded, the file is refused with one line (issue 12).

Each bomb is built from a log the project's own writers (or rosbags') made, with one chunk
replaced by a crafted one. All bombs are ingested by fahex-ingest's ``main`` in one subprocess
under an address-space limit (``RLIMIT_AS``), so code that inflates without bound fails fast
instead of eating gigabytes (and the interpreter starts once). The limits themselves are
``ingest/inflate.py``'s.
"""

from __future__ import annotations

import bz2
import json
import os
import resource
import struct
import subprocess
import sys
from collections.abc import Callable
from io import BytesIO
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.records import Chunk

from fahex_analysis.flightlog import RunId
from fahex_analysis.logformat.mcap_writer import encode_table_cdr, write_run_mcap
from fahex_analysis.logformat.messages import build_typestore
from fahex_analysis.logformat.samples import random_run_tables

ZEROS = 1 << 30  # bytes of zeros a bomb inflates to
STEP = 8 << 20
# Python with numpy/pandas/pyarrow/rosbags maps ~1.5 GB of address space before reading a byte.
AS_LIMIT = 2_500_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
STEM = "exp1_geo_nominal_run01"

Builder = Callable[[Path, bytes], Path]
BOMBS: dict[str, tuple[Builder, tuple[str, ...]]] = {}  # name -> builder, words of the error


def bomb(*needles: str) -> Callable[[Builder], Builder]:
    """Register a bomb builder ``(folder, 1 GiB of zeros as zstd) -> log`` and its error's words."""

    def register(builder: Builder) -> Builder:
        BOMBS[builder.__name__] = (builder, needles)
        return builder

    return register


def _zstd_zeros(n: int = ZEROS) -> bytes:
    """One zstd frame inflating to ``n`` zeros (no content size in its header)."""
    compressor = zstandard.ZstdCompressor(level=1).compressobj()
    block = bytes(STEP)
    out = [compressor.compress(block) for _ in range(n // STEP)]
    return b"".join(out) + compressor.flush()


# Runs fahex-ingest's main on each (log, out) pair in one interpreter.
_SCRIPT = """
import contextlib, io, json, sys
from fahex_analysis.cli.ingest import main
results = {}
for log, out in zip(sys.argv[1::2], sys.argv[2::2]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main([log, "--out", out, "--no-cache"])
        except BaseException as exc:  # what the old code let escape, MemoryError included
            code = type(exc).__name__
    results[log] = [code, err.getvalue().strip().splitlines()]
print(json.dumps(results))
"""


def _run_ingest(logs: list[Path], out: Path) -> dict[str, list[object]]:
    """Exit code and stderr lines of fahex-ingest per log, under the address-space limit."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT, AS_LIMIT))

    argv = [str(a) for log in logs for a in (log, out / log.name)]
    proc = subprocess.run(
        [sys.executable, "-c", _SCRIPT, *argv],
        capture_output=True,
        text=True,
        timeout=900,
        preexec_fn=limit,
        env={
            "OPENBLAS_NUM_THREADS": "1",
            "OMP_NUM_THREADS": "1",
            "PATH": "/usr/bin:/bin",
            "PYTHONPATH": os.environ.get("PYTHONPATH", ""),
        },
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    results: dict[str, list[object]] = json.loads(proc.stdout)
    return results


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, list[object]]]:
    """Every bomb built, then ingested in one limited subprocess: log, [exit code, stderr]."""
    root = tmp_path_factory.mktemp("bombs")
    zeros = _zstd_zeros()
    logs: dict[str, Path] = {}
    for name, (builder, _) in BOMBS.items():
        folder = root / name
        folder.mkdir()
        logs[name] = builder(folder, zeros)
    results = _run_ingest(list(logs.values()), root / "out")
    return {name: (log, results[str(log)]) for name, log in logs.items()}


# ----------------------------------------------------------------------------- MCAP


def _chunk_record(compression: str, data: bytes, declared: int) -> bytes:
    builder = RecordBuilder()
    Chunk(
        message_start_time=0,
        message_end_time=0,
        uncompressed_size=declared,
        uncompressed_crc=0,
        compression=compression,
        data=data,
    ).write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]


def _mcap_parts(folder: Path) -> tuple[bytes, bytes]:
    """(file head up to the first chunk, that chunk's uncompressed records) of a valid log."""
    path = folder / "valid.mcap"
    tables = random_run_tables(np.random.default_rng(5), 0.2)
    write_run_mcap(
        path,
        tables,
        run=RunId("exp1", "geo", "nominal", 1),
        metadata={},
        start_ns=10**18,
        compression="none",
    )
    data = path.read_bytes()
    path.unlink()
    pos = len(MCAP_MAGIC)
    while data[pos] != 0x06:  # walk top-level records to the first chunk
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        pos += 9 + length
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    chunk = Chunk.read(ReadDataStream(BytesIO(data[pos + 9 : pos + 9 + length])))
    return data[:pos], chunk.data


@bomb("decompression bomb", "1.0 GiB")
def cut_mcap_chunk_of_1gib(folder: Path, zeros: bytes) -> Path:
    """The last chunk of a cut MCAP declaring 1 GiB (zeros after real messages)."""
    head, inner = _mcap_parts(folder)
    stream = zstandard.ZstdCompressor().compressobj()
    body = stream.compress(inner) + stream.flush(zstandard.COMPRESSOBJ_FLUSH_BLOCK)
    record = _chunk_record("zstd", body + zeros, len(inner) + ZEROS)
    path = folder / f"{STEM}.mcap"
    path.write_bytes(head + record[: len(record) - 1000])  # cut: no summary, no footer
    return path


@bomb("not found", "chunk cut by the end of the file")
def cut_mcap_chunk_lying_small(folder: Path, zeros: bytes) -> Path:
    """A cut chunk declaring 64 KiB that inflates to 1 GiB: costs its declared size only."""
    head, _ = _mcap_parts(folder)
    record = _chunk_record("zstd", zeros, 64 * 1024)
    path = folder / f"{STEM}.mcap"
    path.write_bytes(head + record[: len(record) - 100])
    return path


@bomb("decompression bomb", "256.0 MiB limit")
def complete_zstd_chunk_of_1gib(folder: Path, zeros: bytes) -> Path:
    head, inner = _mcap_parts(folder)
    frames = zstandard.ZstdCompressor().compress(inner) + zeros
    path = folder / f"{STEM}.mcap"
    path.write_bytes(head + _chunk_record("zstd", frames, len(inner) + ZEROS))
    return path


@bomb("not found", "1 corrupt chunks skipped")
def lz4_chunk_past_its_size(folder: Path, zeros: bytes) -> Path:
    """lz4 data of 1 GiB under a header declaring the real records' size: a damaged chunk."""
    head, inner = _mcap_parts(folder)
    compressor = lz4.frame.LZ4FrameCompressor()
    block = bytes(STEP)
    data = (
        compressor.begin()
        + compressor.compress(inner)
        + b"".join(compressor.compress(block) for _ in range(ZEROS // STEP))
        + compressor.flush()
    )
    path = folder / f"{STEM}.mcap"
    path.write_bytes(head + _chunk_record("lz4", data, len(inner)))
    return path


@bomb("decompression bomb")
def ros2_bag_mcap_storage(folder: Path, zeros: bytes) -> Path:
    """rosbags inflates a ROS 2 bag's MCAP chunks without limit: they are checked first."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = build_typestore()
    tables = random_run_tables(np.random.default_rng(6), 0.2)
    stamps, payloads = encode_table_cdr("imu", tables["imu"], start_ns=10**18, typestore=store)
    bag = folder / STEM
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/fahex/imu", "sensor_msgs/msg/Imu", typestore=store)
        for t, p in zip(stamps.tolist(), payloads, strict=True):
            writer.write(conn, t, p)
    (storage,) = bag.glob("*.mcap")
    data = storage.read_bytes()
    pos = len(MCAP_MAGIC)
    while data[pos] != 0x06:
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        pos += 9 + length
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    chunk = Chunk.read(ReadDataStream(BytesIO(data[pos + 9 : pos + 9 + length])))
    inner = zstandard.ZstdDecompressor().decompress(chunk.data) if chunk.compression else chunk.data
    frames = zstandard.ZstdCompressor().compress(inner) + zeros
    record = _chunk_record("zstd", frames, len(inner) + ZEROS)
    storage.write_bytes(data[:pos] + record + data[pos + 9 + length :])
    return bag


# ----------------------------------------------------------------------------- ROS 1


def _bag_records(data: bytes) -> list[tuple[dict[str, bytes], bytes]]:
    """Top-level records of a ROS 1 bag: (header fields, data)."""
    out = []
    pos = 13
    while pos < len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4 : pos + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        body = data[pos + 8 + hlen : pos + 8 + hlen + dlen]
        fields = {}
        p = 0
        while p < hlen:
            (flen,) = struct.unpack_from("<I", header, p)
            name, _, value = header[p + 4 : p + 4 + flen].partition(b"=")
            fields[name.decode()] = value
            p += 4 + flen
        out.append((fields, body))
        pos += 8 + hlen + dlen
    return out


def _bag_record(fields: dict[str, bytes], body: bytes) -> bytes:
    header = b"".join(
        struct.pack("<I", len(k) + 1 + len(v)) + k.encode() + b"=" + v for k, v in fields.items()
    )
    return struct.pack("<I", len(header)) + header + struct.pack("<I", len(body)) + body


def _bomb_bag(folder: Path, declared_extra: int | None) -> Path:
    """A valid, indexed ROS 1 bag whose bz2 chunk also holds 2 GiB of zeros after its records.

    ``declared_extra``: bytes beyond the real records the chunk's ``size`` field declares (None:
    the honest 2 GiB).
    """
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = build_typestore()
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    tables = random_run_tables(np.random.default_rng(6), 0.1)
    stamps, payloads = encode_table_cdr("imu", tables["imu"], start_ns=10**18, typestore=store)
    valid = folder / "valid.bag"
    writer = Writer(valid)
    writer.set_compression(Writer.CompressionFormat.BZ2)
    with writer:
        conn = writer.add_connection("/fahex/imu", "sensor_msgs/msg/Imu", typestore=ros1)
        for t, p in zip(stamps.tolist(), payloads, strict=True):
            writer.write(conn, t, store.cdr_to_ros1(p, "sensor_msgs/msg/Imu"))
    data = valid.read_bytes()
    valid.unlink()
    records = _bag_records(data)
    # bz2.decompress reads concatenated streams: 512 copies of 4 MiB of zeros make 2 GiB.
    zeros = bz2.compress(bytes(4 << 20), 1) * 512
    out = [data[:13]]
    delta = 0
    for fields, body in records:
        if fields["op"] == b"\x05":
            inner = bz2.decompress(body)
            size = len(inner) + (2 * ZEROS if declared_extra is None else declared_extra)
            fields = {**fields, "size": struct.pack("<I", size)}
            delta += len(zeros)
            body += zeros
        out.append(_bag_record(fields, body))
    head_fields, head_body = records[0]
    (index_pos,) = struct.unpack("<Q", head_fields["index_pos"])
    index_pos += delta  # the index records after the chunk moved by what was added
    out[1] = _bag_record({**head_fields, "index_pos": struct.pack("<Q", index_pos)}, head_body)
    path = folder / f"{STEM}.bag"
    path.write_bytes(b"".join(out))
    return path


@bomb("ROS 1 bag chunk at byte 4109 declares 2.0 GiB", "decompression bomb")
def ros1_bz2_chunk_of_2gib(folder: Path, zeros: bytes) -> Path:
    return _bomb_bag(folder, None)


@bomb("inflates")
def ros1_bz2_chunk_lying_small(folder: Path, zeros: bytes) -> Path:
    """A bz2 chunk declaring 4 KiB more than its records but holding 2 GiB of zeros."""
    return _bomb_bag(folder, 4096)


@pytest.mark.parametrize("name", list(BOMBS))
def test_bomb_refused_in_one_line_within_memory(
    name: str, outcomes: dict[str, tuple[Path, list[object]]]
) -> None:
    log, (code, err) = outcomes[name]
    assert isinstance(err, list)
    assert code == 2, (code, err)
    assert len(err) == 1, err
    assert str(err[0]).startswith(f"fahex-ingest: {log}"), err  # a bag folder: its file
    for needle in BOMBS[name][1]:
        assert needle in str(err[0]), err
    assert str(err[0]).count(str(log)) == 1, err  # no error wrapped inside another
    assert log.stat().st_size < 5_000_000 if log.is_file() else True
