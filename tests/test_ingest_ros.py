"""ROS log reader: MCAP round trips (bulk and per-message), broken files, bags, real logs."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.errors import ConfigError, FahexError, LogFormatError, MissingSignalError
from fahex_analysis.flightlog import TABLE_COLUMNS, Provenance, RunId
from fahex_analysis.ingest.ros_reader import read_ros_log
from fahex_analysis.ingest.topics import TopicMap, load_topic_map
from fahex_analysis.logformat.mcap_writer import encode_table_cdr, write_run_mcap
from fahex_analysis.logformat.messages import DEFAULT_TOPICS, build_typestore
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.logformat.tables import rad_s_from_rpm, rpm_from_rad_s

START_NS = 1_712_000_000_000_000_000
# The real logs sit beside the repository (../shared/reallogs); tests using them skip without it.
REAL = Path(__file__).resolve().parents[2] / "shared" / "reallogs"
VELOCITY = ("vx", "vy", "vz")


@pytest.fixture(scope="module")
def tables() -> dict[str, pd.DataFrame]:
    return random_run_tables(np.random.default_rng(7), 3.0)


def _write(path: Path, tables: dict[str, pd.DataFrame], **kwargs: Any) -> Path:
    write_run_mcap(
        path,
        tables,
        run=RunId("exp1", "indi", "cf0.5", 3),
        metadata={"cf_scale": 0.5, "seed": 11},
        start_ns=START_NS,
        **kwargs,
    )
    return path


def _expected(name: str, df: pd.DataFrame) -> pd.DataFrame:
    """What a reader must return for a written table: t -> t_ns, rpm through float32."""
    out = df.copy()
    out.insert(0, "t_ns", START_NS + np.rint(df["t"].to_numpy() * 1e9).astype(np.int64))
    out = out.drop(columns=["t"])
    if name == "esc":
        out["speed"] = rad_s_from_rpm(rpm_from_rad_s(df["speed"]))
        for c in ("voltage", "current", "temperature"):
            out[c] = df[c].to_numpy().astype(np.float32).astype(np.float64)
    return out.reset_index(drop=True)


def _assert_tables_equal(got: dict[str, pd.DataFrame], want: dict[str, pd.DataFrame]) -> None:
    for name, df in want.items():
        expected = _expected(name, df)
        actual = got[name]
        assert list(actual.columns) == ["t_ns", *TABLE_COLUMNS[name][1:]], name
        assert len(actual) == len(expected), name
        exact = [c for c in expected.columns if not (name.endswith("state") and c in VELOCITY)]
        for c in exact:
            np.testing.assert_array_equal(
                actual[c].to_numpy(), expected[c].to_numpy(), err_msg=f"{name}.{c}"
            )
        if name.endswith("state"):
            np.testing.assert_allclose(
                actual[list(VELOCITY)].to_numpy(),
                expected[list(VELOCITY)].to_numpy(),
                rtol=0,
                atol=1e-14,
            )


def test_round_trip_exact_bulk_and_per_message(
    tmp_path: Path, tables: dict[str, pd.DataFrame]
) -> None:
    path = _write(tmp_path / "exp1_indi_cf0.5_run03.mcap", tables)
    prov = Provenance()
    fast = read_ros_log(path, TopicMap(), prov)
    _assert_tables_equal(fast, tables)
    assert prov.warnings == []
    assert prov.metadata == {
        "cf_scale": "0.5",
        "condition": "cf0.5",
        "controller": "indi",
        "experiment": "exp1",
        "run": "3",
        "seed": "11",
    }
    assert prov.message_counts["/fahex/imu"] == 1500
    assert prov.message_counts["/fahex/esc"] == 1500
    assert prov.message_counts["/vrpn_mocap/fahex/pose"] == 750
    assert prov.message_counts["/fahex/events"] == 4
    slow = read_ros_log(path, TopicMap(), Provenance(), bulk=False)
    for name in TABLE_COLUMNS:
        pd.testing.assert_frame_equal(fast[name], slow[name], check_exact=True, obj=name)
    assert fast["controller"]["saturated"].dtype == bool
    assert set(fast["controller"]["controller"]) == {"indi"}


def test_renamed_topics_round_trip(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    renamed = TopicMap(
        pose="/mocap/hex/pose",
        imu="/px/imu",
        esc="/px/esc",
        state="/ekf/odom",
        setpoint="/ref",
        controller="/ctl",
        events="/ev",
    )
    path = _write(tmp_path / "r.mcap", tables, topic_map=renamed)
    got = read_ros_log(path, renamed, Provenance())
    _assert_tables_equal(got, tables)
    # With the default map the names are absent: signals are found by message type.
    prov = Provenance()
    by_type = read_ros_log(path, TopicMap(), prov, required=("pose", "imu", "esc", "state"))
    assert len(by_type["pose"]) == 750 and len(by_type["imu"]) == 1500
    assert any("/mocap/hex/pose" in w and "by message type" in w for w in prov.warnings)
    assert by_type["setpoint"].empty  # never guessed by type
    with pytest.raises(MissingSignalError, match=r"setpoint.*topics present: /ctl"):
        read_ros_log(path, TopicMap(), Provenance())


def test_topic_map_toml(tmp_path: Path) -> None:
    cfg = tmp_path / "topics.toml"
    cfg.write_text('[topics]\npose = "/mocap/pose"\nimu = "/imu"\n')
    tm = load_topic_map(cfg)
    assert tm.pose == "/mocap/pose" and tm.imu == "/imu" and tm.esc == "/fahex/esc"
    assert dict(tm)["sim_wrench"] == "/sim/wrench"
    assert {k: v[0] for k, v in DEFAULT_TOPICS.items()} == dict(TopicMap())
    cfg.write_text('[topics]\npose = "/p"\ngps = "/gps"\nbaro = "/b"\n')
    with pytest.raises(ConfigError, match="unknown \\[topics\\] keys baro, gps"):
        load_topic_map(cfg)
    cfg.write_text("[topics\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_topic_map(cfg)


def test_truncated_file_recovers_complete_messages(
    tmp_path: Path, tables: dict[str, pd.DataFrame]
) -> None:
    path = _write(tmp_path / "full.mcap", tables, chunk_size=128 * 1024)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # inside a chunk, no summary/footer
    prov = Provenance()
    got = read_ros_log(cut, TopicMap(), prov, required=())
    full = read_ros_log(path, TopicMap(), Provenance())
    assert any("no MCAP footer" in w for w in prov.warnings)
    assert any("cut inside a chunk" in w and "lost" in w for w in prov.warnings)
    assert 0.45 * 1500 < len(got["imu"]) < 0.75 * 1500
    for name in ("pose", "imu", "state", "controller"):
        n = len(got[name])
        pd.testing.assert_frame_equal(got[name], full[name].iloc[:n], check_exact=True)
    # Uncompressed chunks: every message before the cut is recovered (none partially lost).
    raw = _write(tmp_path / "raw.mcap", tables, compression="none", chunk_size=128 * 1024)
    data = raw.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    got = read_ros_log(cut, TopicMap(), Provenance(), required=())
    assert len(got["imu"]) > 0.45 * 1500


def test_corrupt_chunk_is_skipped(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    path = _write(tmp_path / "c.mcap", tables, compression="none", chunk_size=128 * 1024)
    data = bytearray(path.read_bytes())
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    second = summary.chunk_indexes[1]
    data[second.chunk_start_offset + second.chunk_length - 100] ^= 0xFF  # inside its payloads
    path.write_bytes(bytes(data))
    prov = Provenance()
    got = read_ros_log(path, TopicMap(), prov)
    assert any("CRC mismatch" in w for w in prov.warnings)
    assert prov.repairs["mcap.corrupt_chunks"] == 1
    total = sum(
        len(got[t]) for t in ("pose", "imu", "state", "controller", "sim_state", "sim_wrench")
    )
    total += len(got["esc"]) // 6
    lost = prov.repairs["mcap.lost_messages"]
    assert lost > 100
    read = sum(prov.message_counts.values())
    assert total + len(got["setpoint"]) + len(got["events"]) == read
    assert read + lost == 750 + 6 * 1500 + 3 + 4  # the chunk index says exactly what was lost


def test_bad_files_raise_log_format_error(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    empty = tmp_path / "e.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogFormatError, match=r"e\.mcap: empty file"):
        read_ros_log(empty, TopicMap(), Provenance())
    text = tmp_path / "t.mcap"
    text.write_text("hello, not a log\n")
    with pytest.raises(LogFormatError, match="unknown magic"):
        read_ros_log(text, TopicMap(), Provenance())
    magic_only = tmp_path / "m.mcap"
    magic_only.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(LogFormatError, match="no schemas or channels"):
        read_ros_log(magic_only, TopicMap(), Provenance())
    path = _write(tmp_path / "x.mcap", {"imu": tables["imu"]})
    with pytest.raises(MissingSignalError, match="'pose' not found; topics present: /fahex/imu"):
        read_ros_log(path, TopicMap(), Provenance())
    got = read_ros_log(path, TopicMap(), Provenance(), required=("imu",))
    assert got["pose"].empty and list(got["pose"].columns) == ["t_ns", *TABLE_COLUMNS["pose"][1:]]
    assert got["pose"]["t_ns"].dtype == np.int64
    # A schema the parser cannot read, on a topic that feeds a table.
    data = path.read_bytes().replace(
        b"float64[9] orientation_covariance", b"float64[9] orientation-covariance"
    )
    path.write_bytes(data)
    with pytest.raises(LogFormatError, match="unparseable schema"):
        read_ros_log(path, TopicMap(), Provenance(), required=("imu",))


def test_zero_stamp_falls_back_to_log_time(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    from fahex_analysis.logformat.cdr import layout_from_payload

    store = build_typestore()
    stamps, payloads = encode_table_cdr("imu", tables["imu"], start_ns=START_NS, typestore=store)
    layout = layout_from_payload(store.fielddefs, "sensor_msgs/msg/Imu", payloads[0])
    rec = layout.decode(payloads[:10])
    rec["header.stamp.sec"][3] = 0
    rec["header.stamp.nanosec"][3] = 0
    bag = tmp_path / "bag"
    _write_ros2_bag(
        bag, [("/fahex/imu", "sensor_msgs/msg/Imu", stamps[:10] + 5, layout.encode_list(rec))]
    )
    prov = Provenance()
    got = read_ros_log(bag, TopicMap(), prov, required=("imu",))
    assert got["imu"]["t_ns"].iloc[3] == stamps[3] + 5
    assert got["imu"]["t_ns"].iloc[4] == stamps[4]
    assert prov.repairs == {"/fahex/imu.zero_stamp": 1}


def _write_ros2_bag(path: Path, topics: list[tuple[str, str, np.ndarray, list[bytes]]]) -> None:
    from rosbags.rosbag2 import Writer

    store = build_typestore()
    with Writer(path, version=9) as writer:
        for topic, typename, log_ns, payloads in topics:
            conn = writer.add_connection(topic, typename, typestore=store)
            for t, p in zip(log_ns.tolist(), payloads, strict=True):
                writer.write(conn, t, p)


def test_ros2_bag_folder_and_ros1_bag(tmp_path: Path, tables: dict[str, pd.DataFrame]) -> None:
    store = build_typestore()
    names = ["pose", "imu", "esc", "state", "setpoint", "controller", "events"]
    encoded = {n: encode_table_cdr(n, tables[n], start_ns=START_NS, typestore=store) for n in names}
    _write_ros2_bag(
        tmp_path / "bag2",
        [(DEFAULT_TOPICS[n][0], DEFAULT_TOPICS[n][1], *encoded[n]) for n in names],
    )
    got = read_ros_log(tmp_path / "bag2", TopicMap(), Provenance())
    _assert_tables_equal(got, {n: tables[n] for n in names})
    got_db3 = read_ros_log(tmp_path / "bag2" / "bag2.db3", TopicMap(), Provenance())
    pd.testing.assert_frame_equal(got_db3["imu"], got["imu"])

    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from fahex_analysis.logformat.messages import MSG_DEFINITIONS

    # ROS 1 definitions (Header with seq) as a ROS 1 recorder stores them; cdr_to_ros1 adds seq.
    ros1 = get_typestore(Stores.ROS1_NOETIC)
    ros1.register(
        {
            k: v
            for t in (
                "fahex_msgs/msg/EscTelemetry",
                "fahex_msgs/msg/ControllerState",
                "fahex_msgs/msg/Event",
            )
            for k, v in get_types_from_msg(MSG_DEFINITIONS[t], t).items()
        }
    )
    bag1 = tmp_path / "old.bag"
    with Writer1(bag1) as writer:
        for n in names:
            topic, typename = DEFAULT_TOPICS[n]
            conn = writer.add_connection(topic, typename, typestore=ros1)
            stamps, payloads = encoded[n]
            for t, p in zip(stamps.tolist(), payloads, strict=True):
                writer.write(conn, t, store.cdr_to_ros1(p, typename))
    prov = Provenance()
    got1 = read_ros_log(bag1, TopicMap(), prov)
    _assert_tables_equal(got1, {n: tables[n] for n in names})
    slow1 = read_ros_log(bag1, TopicMap(), Provenance(), bulk=False)
    pd.testing.assert_frame_equal(got1["state"], slow1["state"], check_exact=True)
    assert prov.message_counts["/fahex/esc"] == 1500


def test_fuzz_only_fahex_errors_escape(tmp_path: Path) -> None:
    small = random_run_tables(np.random.default_rng(3), 0.3)
    src = _write(tmp_path / "src.mcap", small, chunk_size=8 * 1024)
    src_none = _write(tmp_path / "src_none.mcap", small, chunk_size=8 * 1024, compression="none")
    rng = np.random.default_rng(2024)
    target = tmp_path / "fuzz.mcap"
    outcomes = {"ok": 0, "error": 0}
    for case in range(200):
        data = bytearray((src if case % 2 else src_none).read_bytes())
        if case % 3 == 0:
            data = data[: int(rng.integers(0, len(data)))]
        else:
            for _ in range(int(rng.integers(1, 8))):
                i = int(rng.integers(0, len(data)))
                data[i] ^= int(rng.integers(1, 256))
        target.write_bytes(bytes(data))
        try:
            read_ros_log(target, TopicMap(), Provenance(), required=())
            outcomes["ok"] += 1
        except FahexError as exc:
            assert str(exc).startswith(str(target)), exc
            outcomes["error"] += 1
    assert outcomes["ok"] > 100  # most damage is recovered from, not fatal


REAL_REQUIRED = pytest.mark.skipif(not REAL.exists(), reason="shared/reallogs not available")


@REAL_REQUIRED
def test_real_ros1_bag_mocap_found_by_type() -> None:
    prov = Provenance()
    got = read_ros_log(
        REAL / "bintel-mocap-visionpose-2019-05-03.bag", TopicMap(), prov, required=("pose", "imu")
    )
    assert len(got["pose"]) == 3204  # /mavros/vision_pose/pose (mocap), not local_position
    assert len(got["imu"]) == 993
    assert got["esc"].empty and got["state"].empty
    assert prov.message_counts["/mavros/local_position/pose"] == 1069
    t = got["pose"]["t_ns"].to_numpy()
    assert 26.0 < (t[-1] - t[0]) / 1e9 < 27.5
    q = got["pose"][["qw", "qx", "qy", "qz"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


@REAL_REQUIRED
def test_real_ros1_bag_odometry() -> None:
    got = read_ros_log(
        REAL / "rl-ardrone2-imu-odom.bag",
        TopicMap(),
        Provenance(),
        required=("pose", "imu", "state"),
    )
    assert len(got["imu"]) == 25217 and len(got["state"]) == 25217 and len(got["pose"]) == 25217
    slow = read_ros_log(
        REAL / "rl-ardrone2-imu-odom.bag", TopicMap(), Provenance(), required=("imu",), bulk=False
    )
    pd.testing.assert_frame_equal(got["imu"], slow["imu"], check_exact=True)


@REAL_REQUIRED
def test_real_mcap_custom_schemas() -> None:
    prov = Provenance()
    got = read_ros_log(REAL / "crab-loadcell-servo-ros2jazzy.mcap", TopicMap(), prov, required=())
    assert prov.message_counts == {
        "/servo/encoder_data": 52,
        "/servo/position_data": 1300,
        "/load_cell_data": 4285,
    }
    assert all(df.empty for df in got.values())
    with pytest.raises(MissingSignalError, match="/load_cell_data"):
        read_ros_log(REAL / "crab-loadcell-servo-ros2jazzy.mcap", TopicMap(), Provenance())


# ---------------------------------------------------------------------------------------------
# Alternative message types (docs/logs.md#accepted-types): px4_msgs on ROS 2 topics,
# TransformStamped, Odometry.
# Written by the mcap_ros2 writer (not the project's) with schemas defined here, in the real
# px4_msgs field names and types, so the reader can only know them from the embedded schema.

PX4_SENSOR_COMBINED = """uint64 timestamp
float32[3] gyro_rad
uint32 gyro_integral_dt
int32 accelerometer_timestamp_relative
float32[3] accelerometer_m_s2
uint32 accelerometer_integral_dt
uint8 CLIPPING_X = 1
uint8 CLIPPING_Y = 2
uint8 CLIPPING_Z = 4
uint8 accelerometer_clipping
uint8 gyro_clipping
uint8 accel_calibration_count
uint8 gyro_calibration_count
"""
PX4_VEHICLE_ODOMETRY = """uint64 timestamp
uint64 timestamp_sample
uint8 POSE_FRAME_UNKNOWN = 0
uint8 POSE_FRAME_NED = 1
uint8 POSE_FRAME_FRD = 2
uint8 pose_frame
float32[3] position
float32[4] q
uint8 VELOCITY_FRAME_UNKNOWN = 0
uint8 VELOCITY_FRAME_NED = 1
uint8 VELOCITY_FRAME_FRD = 2
uint8 VELOCITY_FRAME_BODY_FRD = 3
uint8 velocity_frame
float32[3] velocity
float32[3] angular_velocity
float32[3] position_variance
float32[3] orientation_variance
float32[3] velocity_variance
uint8 reset_counter
int8 quality
"""
PX4_ESC_REPORT = """uint64 timestamp
uint32 esc_errorcount
int32 esc_rpm
float32 esc_voltage
float32 esc_current
float32 esc_temperature
uint8 esc_address
uint8 esc_cmdcount
uint8 esc_state
uint8 actuator_function
uint16 failures
int8 esc_power
"""
PX4_ESC_STATUS = (
    "uint64 timestamp\nuint8 CONNECTED_ESC_MAX = 8\nuint16 counter\nuint8 esc_count\n"
    "uint8 esc_connectiontype\nuint8 esc_online_flags\nuint8 esc_armed_flags\nEscReport[8] esc\n"
    f"{'=' * 80}\nMSG: px4_msgs/EscReport\n{PX4_ESC_REPORT}"
)
S45 = float(np.sqrt(0.5))


def _px4_log(path: Path, n: int = 40) -> Path:
    """px4 SensorCombined / VehicleOdometry / EscStatus and a TransformStamped pose, n each."""
    from mcap_ros2.writer import Writer as Ros2Writer

    from fahex_analysis.logformat.messages import schema_text

    with open(path, "wb") as fh:
        writer = Ros2Writer(fh, chunk_size=4096)
        sensor = writer.register_msgdef("px4_msgs/msg/SensorCombined", PX4_SENSOR_COMBINED)
        odom = writer.register_msgdef("px4_msgs/msg/VehicleOdometry", PX4_VEHICLE_ODOMETRY)
        esc = writer.register_msgdef("px4_msgs/msg/EscStatus", PX4_ESC_STATUS)
        tf = writer.register_msgdef(
            "geometry_msgs/msg/TransformStamped", schema_text("geometry_msgs/msg/TransformStamped")
        )
        for k in range(n):
            stamp_us = 5_000_000 + 2000 * k
            log_ns = START_NS + k * 2_000_000
            writer.write_message(
                "/fmu/out/sensor_combined",
                sensor,
                {
                    "timestamp": stamp_us,
                    "gyro_rad": [0.25, 0.5, -0.125],
                    "accelerometer_m_s2": [0.5 * k, 1.0, -9.75],
                },
                log_time=log_ns,
            )
            body = k % 2 == 1  # odd messages: velocity in the body frame, nose east
            writer.write_message(
                "/fmu/out/vehicle_odometry",
                odom,
                {
                    "timestamp": stamp_us,
                    "timestamp_sample": stamp_us,
                    "pose_frame": 1,
                    "position": [1.0, 2.0, -3.0 - k],
                    "q": [S45, 0.0, 0.0, S45] if body else [1.0, 0.0, 0.0, 0.0],
                    "velocity_frame": 3 if body else 1,
                    "velocity": [1.0, 0.0, 0.0],
                    "angular_velocity": [0.25, 0.5, 0.75],
                },
                log_time=log_ns,
            )
            online = 4 if k == 3 else 6
            reports = [
                {
                    "esc_rpm": 1000 * (i + 1) + k,
                    "esc_voltage": 16.5,
                    "esc_current": 2.5 + i,
                    "esc_temperature": 40.0,
                }
                for i in range(8)
            ]
            writer.write_message(
                "/fmu/out/esc_status",
                esc,
                {"timestamp": stamp_us, "esc_count": online, "esc": reports},
                log_time=log_ns,
            )
            writer.write_message(
                "/vicon/fahex/transform",
                tf,
                {
                    "header": {
                        "stamp": {"sec": START_NS // 10**9, "nanosec": k * 4_000_000},
                        "frame_id": "world",
                    },
                    "child_frame_id": "fahex",
                    "transform": {
                        "translation": {"x": 0.5 * k, "y": -1.0, "z": 2.0},
                        "rotation": {"x": 0.0, "y": 0.0, "z": S45, "w": S45},
                    },
                },
                log_time=log_ns,
            )
        writer.finish()
    return path


@pytest.mark.parametrize("bulk", [True, False])
def test_px4_and_transform_types_convert_to_enu_flu(tmp_path: Path, bulk: bool) -> None:
    path = _px4_log(tmp_path / "px4.mcap")
    prov = Provenance()
    got = read_ros_log(path, TopicMap(), prov, required=("pose", "imu", "esc", "state"), bulk=bulk)
    k = np.arange(40)
    t_ns = (5_000_000 + 2000 * k) * 1000  # px4 `timestamp` (µs) is the sample time
    imu = got["imu"]
    np.testing.assert_array_equal(imu["t_ns"], t_ns)
    np.testing.assert_array_equal(imu["ax"], 0.5 * k)  # FRD -> FLU: y and z negated
    np.testing.assert_array_equal(
        imu[["ay", "az", "gx", "gy", "gz"]].iloc[0], [-1.0, 9.75, 0.25, -0.5, 0.125]
    )
    state = got["state"]
    np.testing.assert_array_equal(state["t_ns"], t_ns)
    np.testing.assert_array_equal(state[["x", "y"]].iloc[5], [2.0, 1.0])  # NED -> ENU
    np.testing.assert_array_equal(state["z"], 3.0 + k)
    # Level, nose north (NED identity) is yaw +90° in ENU; nose east is yaw 0.
    np.testing.assert_allclose(state[["qw", "qx", "qy", "qz"]].iloc[0], [S45, 0, 0, S45], atol=1e-7)
    np.testing.assert_allclose(
        np.abs(state[["qw", "qx", "qy", "qz"]].iloc[1]), [1, 0, 0, 0], atol=1e-7
    )
    # North velocity (world NED) -> ENU +y; forward (body FRD) with the nose east -> ENU +x.
    np.testing.assert_allclose(state[["vx", "vy", "vz"]].iloc[0], [0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(state[["vx", "vy", "vz"]].iloc[1], [1, 0, 0], atol=1e-7)
    np.testing.assert_array_equal(state[["wx", "wy", "wz"]].iloc[7], [0.25, -0.5, -0.75])
    esc = got["esc"]
    assert len(esc) == 6 * 40
    np.testing.assert_array_equal(esc["rotor"].iloc[:6], [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(esc["t_ns"], np.repeat(t_ns, 6))
    rpm = (1000 * (np.arange(6)[None, :] + 1) + k[:, None]).astype(float)
    rpm[3, 4:] = np.nan  # esc_count 4: rotors 5, 6 did not answer
    np.testing.assert_allclose(esc["speed"], rpm.ravel() * 2 * np.pi / 60, rtol=1e-15)
    np.testing.assert_array_equal(esc["current"].iloc[:6], 2.5 + np.arange(6))
    assert esc["voltage"].iloc[0] == 16.5 and esc["temperature"].iloc[5] == 40.0
    pose = got["pose"]
    np.testing.assert_array_equal(pose["t_ns"], (START_NS // 10**9) * 10**9 + k * 4_000_000)
    np.testing.assert_array_equal(pose["x"], 0.5 * k)
    np.testing.assert_array_equal(pose[["y", "z", "qw", "qz"]].iloc[0], [-1.0, 2.0, S45, S45])
    assert any("/fmu/out/sensor_combined" in w and "by message type" in w for w in prov.warnings)
    assert prov.message_counts["/fmu/out/esc_status"] == 40


def test_odometry_as_pose_and_layout_change_mid_log(tmp_path: Path) -> None:
    """Odometry feeds pose; a frame id that changes in a later chunk is read message by message."""
    from mcap_ros2.writer import Writer as Ros2Writer

    from fahex_analysis.logformat.messages import schema_text

    path = tmp_path / "odom.mcap"
    with open(path, "wb") as fh:
        writer = Ros2Writer(fh, chunk_size=2048)
        odom = writer.register_msgdef("nav_msgs/msg/Odometry", schema_text("nav_msgs/msg/Odometry"))
        for k in range(60):
            writer.write_message(
                "/vrpn_mocap/fahex/pose",
                odom,
                {
                    "header": {
                        "stamp": {"sec": 100, "nanosec": k * 1000},
                        "frame_id": "world" if k < 30 else "map",
                    },
                    "pose": {"pose": {"position": {"x": float(k)}, "orientation": {"w": 1.0}}},
                },
                log_time=START_NS + k,
            )
        writer.finish()
    prov = Provenance()
    got = read_ros_log(path, TopicMap(), prov, required=("pose",))
    pose = got["pose"]
    np.testing.assert_array_equal(pose["x"], np.arange(60.0))
    np.testing.assert_array_equal(pose["t_ns"], 100 * 10**9 + np.arange(60) * 1000)
    np.testing.assert_array_equal(pose["qw"], 1.0)
    assert prov.message_counts["/vrpn_mocap/fahex/pose"] == 60
    slow = read_ros_log(path, TopicMap(), Provenance(), required=("pose",), bulk=False)
    pd.testing.assert_frame_equal(pose, slow["pose"], check_exact=True)


def test_corrupt_chunk_count_exact_without_summary(
    tmp_path: Path, tables: dict[str, pd.DataFrame]
) -> None:
    """Scanning (no footer), a chunk failing its CRC is counted from the indexes after it."""
    from io import BytesIO

    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    path = _write(tmp_path / "c.mcap", tables, compression="none", chunk_size=128 * 1024)
    data = bytearray(path.read_bytes())
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    second, fourth = summary.chunk_indexes[1], summary.chunk_indexes[3]
    chunk_bytes = bytes(
        data[second.chunk_start_offset : second.chunk_start_offset + second.chunk_length]
    )
    chunk = Chunk.read(ReadDataStream(BytesIO(chunk_bytes[9:])))  # after opcode and length
    in_second = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
    data[second.chunk_start_offset + second.chunk_length - 100] ^= 0xFF
    # Cut after the fourth chunk's message indexes: no summary, no footer.
    cut = fourth.chunk_start_offset + fourth.chunk_length + fourth.message_index_length
    path.write_bytes(bytes(data[:cut]))
    prov = Provenance()
    read_ros_log(path, TopicMap(), prov, required=())
    assert any("no MCAP footer" in w for w in prov.warnings)
    assert prov.repairs["mcap.lost_messages"] == in_second > 100
    assert any(f"{in_second} messages lost" in w for w in prov.warnings), prov.warnings
    # Its first message index damaged too (records length not a multiple of 16): unknown.
    records_len_at = second.chunk_start_offset + second.chunk_length + 11
    data[records_len_at] ^= 0x01
    path.write_bytes(bytes(data[:cut]))
    prov = Provenance()
    read_ros_log(path, TopicMap(), prov, required=())
    assert any("an unknown number of messages lost" in w for w in prov.warnings), prov.warnings
    assert "mcap.lost_messages" not in prov.repairs


def test_peak_memory_under_three_times_file_size(tmp_path: Path) -> None:
    import tracemalloc

    tables = random_run_tables(np.random.default_rng(1), 10.0)
    path = _write(tmp_path / "m.mcap", tables)
    size = path.stat().st_size
    tracemalloc.start()
    try:
        got = read_ros_log(path, TopicMap(), Provenance())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(got["imu"]) == 5000
    assert peak < 3 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"
