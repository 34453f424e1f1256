"""Container lies and damage: the real cause named in one line, what is readable read (issue 12).

Logs are written by the project's MCAP writer, mcap_ros2's or rosbags' writers in ``tmp_path``
and then damaged byte by byte.
"""

from __future__ import annotations

import contextlib
import os
import resource
import struct
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from fahex_analysis.cli.ingest import main
from fahex_analysis.errors import LogFormatError, MissingSignalError
from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest.detect import detect_format
from fahex_analysis.ingest.errtext import one_line
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.ingest.ros_reader import read_ros_log
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.logformat.mcap_writer import encode_table_cdr, write_run_mcap
from fahex_analysis.logformat.messages import build_typestore, schema_text
from fahex_analysis.logformat.samples import random_run_tables

START_NS = 1_712_000_000_000_000_000


@pytest.fixture(scope="module")
def tables() -> dict[str, pd.DataFrame]:
    return random_run_tables(np.random.default_rng(11), 2.0)


def _write(path: Path, tables: dict[str, pd.DataFrame], **kwargs: object) -> Path:
    write_run_mcap(
        path,
        tables,
        run=RunId("exp1", "geo", "nominal", 1),
        metadata={},
        start_ns=START_NS,
        **kwargs,  # type: ignore[arg-type]
    )
    return path


@contextlib.contextmanager
def _address_space_headroom(extra: int) -> Iterator[None]:
    """Limit this process's address space to what it maps now plus ``extra`` bytes."""
    with open("/proc/self/status") as fh:
        vm_kb = next(int(line.split()[1]) for line in fh if line.startswith("VmSize:"))
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (vm_kb * 1024 + extra, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


# ----------------------------------------------------------------------------- MCAP


def test_message_index_of_10_gib_falls_back_to_walking_the_chunk(
    tmp_path: Path, tables: dict[str, pd.DataFrame]
) -> None:
    path = _write(tmp_path / "m.mcap", tables)
    want = read_ros_log(path, TopicMap(), Provenance())
    data = bytearray(path.read_bytes())
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)  # footer body
    pos = summary_start
    while data[pos] != 0x08:  # the first chunk index record of the summary
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        pos += 9 + length
    (map_len,) = struct.unpack_from("<I", data, pos + 9 + 32)
    struct.pack_into("<Q", data, pos + 9 + 32 + 4 + map_len, 10 << 30)  # message_index_length
    struct.pack_into("<I", data, len(data) - 8 - 4, 0)  # summary CRC 0: not checked
    path.write_bytes(bytes(data))
    with _address_space_headroom(2 << 30):  # the old reader asked for a 10 GiB buffer
        got = read_ros_log(path, TopicMap(), Provenance())
    for name in ("pose", "imu", "esc", "state"):
        pd.testing.assert_frame_equal(got[name], want[name])


def test_lost_first_chunk_is_named_as_the_cause(
    tmp_path: Path, tables: dict[str, pd.DataFrame]
) -> None:
    # The setpoint is published once, at the start: only the first chunk holds it.
    once = {**tables, "setpoint": tables["setpoint"].iloc[:1]}
    path = _write(
        tmp_path / "exp1_geo_nominal_run01.mcap", once, compression="none", chunk_size=128 * 1024
    )
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = bytearray(path.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - 50] ^= 0xFF  # fails the chunk CRC
    path.write_bytes(bytes(data))
    with pytest.raises(MissingSignalError) as err:
        load_flightlog(path, use_cache=False)
    text = str(err.value)
    assert "not found, probably in data lost from a damaged log" in text
    assert "1 corrupt chunks skipped" in text and "messages lost" in text


def test_schema_missing_a_field_names_topic_type_and_field(tmp_path: Path) -> None:
    from mcap_ros2.writer import Writer as Ros2Writer

    full = schema_text("sensor_msgs/msg/Imu")
    lacking = "\n".join(
        line for line in full.splitlines() if not line.startswith("geometry_msgs/Vector3 linear")
    )
    path = tmp_path / "imu.mcap"
    with open(path, "wb") as fh:
        writer = Ros2Writer(fh)
        imu = writer.register_msgdef("sensor_msgs/msg/Imu", lacking)
        for k in range(20):
            msg = {
                "header": {"stamp": {"sec": 5, "nanosec": 2_000_000 * k}, "frame_id": "imu"},
                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "angular_velocity": {"x": 0.1, "y": 0.2, "z": 0.3},
            }
            writer.write_message("/fahex/imu", imu, msg, log_time=START_NS + k)
        writer.finish()
    for bulk in (True, False):
        with pytest.raises(LogFormatError) as err:
            read_ros_log(path, TopicMap(), Provenance(), required=("imu",), bulk=bulk)
        text = str(err.value)
        assert "/fahex/imu" in text and "sensor_msgs/msg/Imu" in text, text
        assert "'linear_acceleration." in text and "missing from the message definition" in text


# ----------------------------------------------------------------------------- ROS 1


def _ros1_bag(
    path: Path, tables: dict[str, pd.DataFrame], *, compression: str = "", threshold: int = 8192
) -> Path:
    """imu and pose of ``tables`` as a ROS 1 bag of small chunks (rosbags' writer)."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = build_typestore()
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    writer = Writer(path)
    writer.chunk_threshold = threshold
    if compression:
        writer.set_compression(Writer.CompressionFormat[compression.upper()])
    messages: list[tuple[int, int, object, bytes]] = []
    with writer:
        for k, (name, topic, typename) in enumerate(
            (
                ("imu", "/fahex/imu", "sensor_msgs/msg/Imu"),
                ("pose", "/vrpn_mocap/fahex/pose", "geometry_msgs/msg/PoseStamped"),
            )
        ):
            conn = writer.add_connection(topic, typename, typestore=ros1)
            stamps, payloads = encode_table_cdr(
                name, tables[name], start_ns=START_NS, typestore=store
            )
            for t, p in zip(stamps.tolist(), payloads, strict=True):
                messages.append((t, k, conn, store.cdr_to_ros1(p, typename)))
        for t, _, conn, raw in sorted(messages, key=lambda m: (m[0], m[1])):
            writer.write(conn, t, raw)  # type: ignore[arg-type]
    return path


@pytest.mark.parametrize("compression", ["", "bz2", "lz4"])
@pytest.mark.parametrize("keep", [0.95, 0.6])
def test_truncated_ros1_bag_recovers_complete_chunks(
    tmp_path: Path, tables: dict[str, pd.DataFrame], compression: str, keep: float
) -> None:
    full = _ros1_bag(tmp_path / "full.bag", tables, compression=compression)
    want = read_ros_log(full, TopicMap(), Provenance(), required=())
    cut = tmp_path / "cut.bag"
    data = full.read_bytes()
    cut.write_bytes(data[: int(len(data) * keep)])
    prov = Provenance()
    got = read_ros_log(cut, TopicMap(), prov, required=())
    assert any("read sequentially as `rosbag reindex` does" in w for w in prov.warnings), prov
    for name in ("imu", "pose"):
        n = len(got[name])
        assert 0.4 * keep * len(want[name]) < n <= len(want[name]), (name, n)
        pd.testing.assert_frame_equal(got[name], want[name].iloc[:n], check_exact=True)
    assert prov.repairs.get("bag1.truncated_chunk", 0) <= 1


def test_unindexed_ros1_bag_read_whole(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    """A recorder that died before writing the index (index_pos 0): every message is read."""
    full = _ros1_bag(tmp_path / "full.bag", tables, compression="bz2")
    want = read_ros_log(full, TopicMap(), Provenance(), required=())
    data = bytearray(full.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at : at + 8] = bytes(8)
    bag = tmp_path / "open.bag"
    bag.write_bytes(bytes(data))
    prov = Provenance()
    got = read_ros_log(bag, TopicMap(), prov, required=())
    assert any("not indexed" in w for w in prov.warnings), prov.warnings
    for name in ("imu", "pose"):
        pd.testing.assert_frame_equal(got[name], want[name], check_exact=True)


def test_damaged_ros1_definition_is_one_line(
    tmp_path: Path, tables: dict[str, pd.DataFrame], capsys: pytest.CaptureFixture[str]
) -> None:
    from rosbags.rosbag1 import Writer

    definition = "\n".join(
        ["Header header", "float64 x", "float64[ y", *[f"int32 f{i}" for i in range(45)]]
    )
    bag = tmp_path / "exp1_geo_nominal_run01.bag"
    with Writer(bag) as writer:
        conn = writer.add_connection(
            "/fahex/imu", "sensor_msgs/msg/Imu", msgdef=definition, md5sum="0" * 32
        )
        writer.write(conn, START_NS, b"\0" * 64)
    assert main([str(bag), "--out", str(tmp_path / "o"), "--no-cache"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"fahex-ingest: {bag}: ")
    assert len(err[0]) < len(str(bag)) + 400, err[0]


def test_one_line_helper() -> None:
    assert one_line("first\n\nsecond\nthird") == "first …"
    assert one_line("Could not parse:\n'x y'\nz") == "Could not parse: 'x y' …"
    assert one_line("Could not parse:\n'x y'") == "Could not parse: 'x y'"
    assert one_line("  x  ") == "x"
    long = one_line("a" * 1000)
    assert len(long) == 300 and long.endswith("…")
    assert one_line("") == ""


# ----------------------------------------------------------------------------- special files


def test_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "exp1_geo_nominal_run01.mcap"
    os.mkfifo(fifo)
    outcome: list[BaseException | object] = []

    def detect() -> None:
        try:
            outcome.append(detect_format(fifo))
        except LogFormatError as exc:
            outcome.append(exc)

    worker = threading.Thread(target=detect, daemon=True)
    worker.start()
    worker.join(timeout=10)
    blocked = worker.is_alive()
    if blocked:  # the old code waits in open(): give it a writer so the thread can end
        fd = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        worker.join(timeout=10)
    assert not blocked, "detect_format blocked on a FIFO"
    assert isinstance(outcome[0], LogFormatError)
    assert "not a regular file" in str(outcome[0])
