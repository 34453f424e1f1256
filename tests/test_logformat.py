"""Message definitions, bulk CDR against rosbags, and the MCAP writer."""

from __future__ import annotations

import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from fahex_analysis.flightlog import RunId
from fahex_analysis.logformat.cdr import (
    PRIMITIVE_DTYPES,
    NotFixedLayout,
    fixed_layout,
    is_fixed_type,
    layout_from_payload,
)
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.messages import (
    DEFAULT_TOPICS,
    MSG_DEFINITIONS,
    build_typestore,
    parse_schema,
    schema_text,
)
from fahex_analysis.logformat.samples import random_run_tables

START_NS = 1_700_000_000_123_456_789
STORE = build_typestore()
MESSAGE_TYPES = [
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TransformStamped",
    "geometry_msgs/msg/WrenchStamped",
    "sensor_msgs/msg/Imu",
    "nav_msgs/msg/Odometry",
    "fahex_msgs/msg/EscTelemetry",
    "fahex_msgs/msg/ControllerState",
    "fahex_msgs/msg/Event",
]


def _random_value(rng: np.random.Generator, rostype: str, shape: tuple[int, ...] = ()) -> Any:
    dtype = np.dtype(PRIMITIVE_DTYPES[rostype])
    size = shape or (1,)
    if dtype.kind == "f":
        value = (rng.normal(size=size) * 100).astype(dtype)
    elif dtype.kind == "b":
        value = rng.random(size=size) < 0.5
    else:
        info = np.iinfo(dtype)
        value = rng.integers(info.min, info.max, size=size, dtype=dtype, endpoint=True)
    return value if shape else value[0].item()


def _random_message(
    rng: np.random.Generator, typename: str, strings: dict[str, str], prefix: str = ""
) -> Any:
    """A rosbags message of ``typename`` with random numbers and the given string values."""
    kwargs: dict[str, Any] = {}
    for name, desc in STORE.fielddefs[typename][1]:
        path = f"{prefix}{name}"
        kind = int(desc[0])
        if kind == 2:
            kwargs[name] = _random_message(rng, desc[1], strings, f"{path}.")
        elif kind == 1 and desc[1][0] == "string":
            kwargs[name] = strings[path]
        elif kind == 1:
            kwargs[name] = _random_value(rng, desc[1][0])
        else:
            (_, sub), count = desc[1]
            kwargs[name] = _random_value(rng, sub[0], (int(count),))
    return STORE.types[typename](**kwargs)


def _strings_for(typename: str) -> dict[str, str]:
    layout_strings: dict[str, str] = {}

    def visit(typ: str, prefix: str) -> None:
        for name, desc in STORE.fielddefs[typ][1]:
            if int(desc[0]) == 2:
                visit(desc[1], f"{prefix}{name}.")
            elif int(desc[0]) == 1 and desc[1][0] == "string":
                # lengths 0..6 exercise every alignment after the string
                layout_strings[f"{prefix}{name}"] = "abcdefg"[: len(layout_strings) * 3 % 7]

    visit(typename, "")
    return layout_strings


def _flat(msg: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in msg.__dataclass_fields__:
        if name.startswith("__"):
            continue
        value = getattr(msg, name)
        if hasattr(value, "__dataclass_fields__"):
            out.update(_flat(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


@pytest.mark.parametrize("typename", MESSAGE_TYPES)
def test_bulk_cdr_equals_rosbags(typename: str) -> None:
    rng = np.random.default_rng(zlib.crc32(typename.encode()))
    strings = _strings_for(typename)
    msgs = [_random_message(rng, typename, strings) for _ in range(40)]
    raw = [bytes(STORE.serialize_cdr(m, typename)) for m in msgs]
    layout = fixed_layout(STORE.fielddefs, typename, strings)
    assert layout.size == len(raw[0])

    # decode(rosbags bytes) == rosbags' own values, bit for bit
    records = layout.decode(raw)
    for i, msg in enumerate(msgs):
        for path, value in _flat(msg).items():
            if isinstance(value, str):
                assert dict(layout.strings)[path] == value
            else:
                np.testing.assert_array_equal(records[path][i], value, strict=False)

    # encode(our records) == rosbags serialize, byte for byte
    assert layout.encode(records) == b"".join(raw)
    assert layout.encode_list(records) == raw

    # the layout probed from a payload equals the one built from the strings
    assert layout_from_payload(STORE.fielddefs, typename, raw[0]) == layout
    for payload in layout.encode_list(records[:3]):
        assert _flat(STORE.deserialize_cdr(payload, typename)).keys() == _flat(msgs[0]).keys()


def test_ros1_layout_equals_rosbags() -> None:
    typename = "nav_msgs/msg/Odometry"
    rng = np.random.default_rng(5)
    strings = {"header.frame_id": "map", "child_frame_id": "base_link"}
    msgs = [_random_message(rng, typename, strings) for _ in range(10)]
    raw = [bytes(STORE.serialize_ros1(m, typename)) for m in msgs]
    layout = layout_from_payload(STORE.fielddefs, typename, raw[0], ros1=True)
    records = layout.decode(raw)
    assert (
        layout.size == len(raw[0]) == 4 + 4 + 4 + 3 + 4 + 9 + 8 * (7 + 36 + 6 + 36)
    )  # no NUL, no padding
    np.testing.assert_array_equal(
        records["twist.twist.angular.z"], [m.twist.twist.angular.z for m in msgs]
    )


def test_not_fixed_layout_detected() -> None:
    event = "fahex_msgs/msg/Event"
    a = STORE.serialize_cdr(
        _random_message(
            np.random.default_rng(0), event, {"header.frame_id": "", "name": "step", "detail": "x"}
        ),
        event,
    )
    b = STORE.serialize_cdr(
        _random_message(
            np.random.default_rng(0),
            event,
            {"header.frame_id": "", "name": "load_on", "detail": "x"},
        ),
        event,
    )
    layout = layout_from_payload(STORE.fielddefs, event, bytes(a))
    with pytest.raises(NotFixedLayout):
        layout.decode([bytes(a), bytes(b)])
    same_length = bytes(b).replace(b"load_on", b"load_of")
    with pytest.raises(NotFixedLayout, match="vary"):
        layout_from_payload(STORE.fielddefs, event, bytes(b)).decode([bytes(b), same_length])
    with pytest.raises(NotFixedLayout, match=r"big|little"):
        layout_from_payload(STORE.fielddefs, event, b"\x00\x00\x00\x00" + bytes(a)[4:])
    seq_types = parse_schema(
        "x/msg/S",
        "std_msgs/Header header\nint32[] data\n"
        + schema_text("std_msgs/msg/Header").join(["=" * 80 + "\nMSG: std_msgs/Header\n", ""]),
    )
    assert not is_fixed_type(seq_types, "x/msg/S")
    assert all(is_fixed_type(STORE.fielddefs, t) for t in MESSAGE_TYPES)


def test_schema_text_round_trips_through_parse_schema() -> None:
    for typename in MESSAGE_TYPES:
        text = schema_text(typename)
        assert text.startswith(MSG_DEFINITIONS[typename])
        parsed = parse_schema(typename, text)
        for name, definition in parsed.items():
            assert [f[0] for f in definition[1]] == [f[0] for f in STORE.fielddefs[name][1]]
    odometry = schema_text("nav_msgs/msg/Odometry")
    assert odometry.count("=" * 80 + "\nMSG: ") == 9
    assert "\nMSG: geometry_msgs/TwistWithCovariance\n" in odometry


def _write(path: Path, tables: dict[str, Any], **kwargs: Any) -> None:
    write_run_mcap(
        path,
        tables,
        run=RunId("exp3", "geo", "gust", 2),
        metadata={"gust": "1", "seed": 42, "simulator": "fahex-sim 0.1.0"},
        start_ns=START_NS,
        **kwargs,
    )


def test_writer_is_deterministic_and_readable_by_mcap(tmp_path: Path) -> None:
    tables = random_run_tables(np.random.default_rng(1), 2.0, controller="geo")
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    _write(a, tables, chunk_size=64 * 1024)
    _write(b, tables, chunk_size=64 * 1024)
    assert a.read_bytes() == b.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.mcap", "b.mcap"]  # no temp left

    with open(a, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert header.profile == "ros2"
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        assert counts == {
            "/vrpn_mocap/fahex/pose": 500,
            "/fahex/imu": 1000,
            "/fahex/esc": 1000,
            "/fahex/odometry": 1000,
            "/fahex/setpoint": 3,
            "/fahex/controller": 1000,
            "/fahex/events": 4,
            "/sim/state": 1000,
            "/sim/wrench": 1000,
        }
        assert len(summary.chunk_indexes) > 5
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        (meta,) = list(reader.iter_metadata())
        assert meta.name == "fahex_run"
        assert meta.metadata["experiment"] == "exp3" and meta.metadata["run"] == "2"
        assert meta.metadata["seed"] == "42"
        last = -1
        seen: dict[str, Any] = {}
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=False
        ):
            assert message.log_time >= last  # interleaved in log-time order
            last = message.log_time
            seen.setdefault(channel.topic, decoded)
    imu = seen["/fahex/imu"]
    assert imu.header.frame_id == "fahex/imu"
    assert imu.orientation_covariance[0] == -1.0
    assert imu.header.stamp.sec * 10**9 + imu.header.stamp.nanosec == START_NS
    assert imu.linear_acceleration.x == tables["imu"]["ax"].iloc[0]
    esc = seen["/fahex/esc"]
    speeds = tables["esc"]["speed"].to_numpy()[:6]
    np.testing.assert_array_equal(
        np.float32(esc.rpm), (speeds * 60 / (2 * np.pi)).astype(np.float32)
    )
    assert seen["/fahex/controller"].controller == "geo"
    assert seen["/fahex/events"].name == "experiment_start"


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_writer_compressions(tmp_path: Path, compression: str) -> None:
    tables = random_run_tables(np.random.default_rng(2), 0.5, sim=False)
    path = tmp_path / "run.mcap"
    _write(path, tables, compression=compression)
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {
            "" if compression == "none" else "lz4"
        }
        assert sum(1 for _ in reader.iter_messages()) == 125 + 4 * 250 + 3 + 4


def test_writer_rejects_bad_input(tmp_path: Path) -> None:
    tables = random_run_tables(np.random.default_rng(3), 0.1, sim=False)
    with pytest.raises(ValueError, match="compression"):
        _write(tmp_path / "x.mcap", tables, compression="gzip")
    with pytest.raises(ValueError, match="unknown tables"):
        _write(tmp_path / "x.mcap", {**tables, "gps": tables["pose"]})
    with pytest.raises(ValueError, match="lacks columns"):
        _write(tmp_path / "x.mcap", {"imu": tables["imu"].drop(columns=["gz"])})
    assert not list(tmp_path.iterdir())


def test_default_topics_cover_every_writer_table() -> None:
    assert set(DEFAULT_TOPICS) == {
        "pose",
        "imu",
        "esc",
        "state",
        "setpoint",
        "controller",
        "events",
        "sim_state",
        "sim_wrench",
    }


def test_fields_used_cover_converters() -> None:
    """Readers keep only FIELDS_USED: every entry is a converter; prefixes match whole names."""
    from fahex_analysis.logformat.tables import CONVERTERS, FIELDS_USED, uses_field

    assert set(FIELDS_USED) <= set(CONVERTERS)
    # Converters without an entry read every field (strings of controller state and events).
    assert {t for t, _ in set(CONVERTERS) - set(FIELDS_USED)} == {"controller", "events"}
    assert uses_field(("pose",), "pose.position.x") and uses_field(("q",), "q")
    assert uses_field(("esc[0].esc_rpm",), "esc[0].esc_rpm")
    assert not uses_field(("pose.pose",), "pose.covariance")
    assert not uses_field(("timestamp",), "timestamp_sample")
    assert not uses_field(("esc",), "esc_count") and uses_field(("esc",), "esc[3].esc_rpm")
