"""MAVLink tlog / DataFlash readers, the tlog writer, and the NED/FRD → ENU/FLU conventions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from scipy.spatial.transform import Rotation

from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import Provenance
from fahex_analysis.frames import (
    enu_from_ned,
    flu_from_frd,
    q_enu_flu_from_ned_frd,
    q_ned_frd_from_enu_flu,
    q_wxyz_from_euler_ned,
)
from fahex_analysis.ingest.mavlink_reader import MG_TO_M_S2, read_dataflash, read_tlog
from fahex_analysis.logformat.tlog_writer import write_run_tlog

REAL = Path(__file__).resolve().parents[2] / "shared" / "reallogs"
START_NS = 1_700_000_000_000_000_000


def _real(name: str) -> Path:
    path = REAL / name
    if not path.exists():
        pytest.skip(f"real log {name} not available")
    return path


# --------------------------------------------------------------------------- conventions


def test_level_nose_north_is_yaw_plus_90_in_enu() -> None:
    q = q_enu_flu_from_ned_frd(np.array([1.0, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-12)


def test_known_rotation_converts_consistently_with_vectors() -> None:
    # NED/FRD: yaw 30° (east of north), pitch 10° nose up, roll 5° right wing down.
    q_ned = q_wxyz_from_euler_ned(np.radians(5.0), np.radians(10.0), np.radians(30.0))[0]
    q_enu = q_enu_flu_from_ned_frd(q_ned)
    body_frd = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    world_ned = Rotation.from_quat(q_ned, scalar_first=True).apply(body_frd)
    world_enu = Rotation.from_quat(q_enu, scalar_first=True).apply(flu_from_frd(body_frd))
    np.testing.assert_allclose(world_enu, enu_from_ned(world_ned), atol=1e-12)
    # The nose points 30° east of north, i.e. at ENU heading 60°, 10° up.
    nose = world_enu[0]
    assert math.degrees(math.atan2(nose[1], nose[0])) == pytest.approx(60.0)
    assert math.degrees(math.asin(nose[2])) == pytest.approx(10.0)
    np.testing.assert_allclose(q_ned_frd_from_enu_flu(q_enu), q_ned, atol=1e-12)
    np.testing.assert_allclose(enu_from_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(flu_from_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])


# --------------------------------------------------------------------------- writer round trip


def _tables(seed: int = 3) -> dict[str, pd.DataFrame]:
    rng = np.random.default_rng(seed)
    t = np.arange(1000) / 500.0
    imu = pd.DataFrame(
        {
            "t": t,
            **{c: rng.normal(size=t.size) for c in ("ax", "ay", "az")},
            **{c: rng.normal(size=t.size) for c in ("gx", "gy", "gz")},
        }
    )
    tp = np.arange(500) / 250.0
    q = rng.normal(size=(tp.size, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    pose = pd.DataFrame(
        {
            "t": tp,
            "x": rng.normal(size=tp.size),
            "y": 1.0,
            "z": 2.0,
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        }
    )
    te = np.arange(200) / 100.0
    esc = pd.DataFrame(
        [
            (ti, r, 300.0 + 7.3 * r + ti, 15.0 + 0.01 * r, 4.2, 35.0)
            for ti in te
            for r in range(1, 7)
        ],
        columns=["t", "rotor", "speed", "voltage", "current", "temperature"],
    )
    return {"imu": imu, "pose": pose, "esc": esc}


def test_tlog_writer_reader_round_trip(tmp_path: Path) -> None:
    tables = _tables()
    path = tmp_path / "fc.tlog"
    write_run_tlog(
        path, tables, start_ns=START_NS, fc_offset_s=10.0, fc_drift_ppm=0.0, timesync_rate_hz=2.0
    )
    prov = Provenance()
    out = read_tlog(path, prov)
    imu, pose, esc = out["imu"], out["pose"], out["esc"]
    np.testing.assert_array_equal(imu["t_ns"], 10_000_000_000 + np.arange(1000) * 2_000_000)
    for c in ("ax", "ay", "az", "gx", "gy", "gz"):  # float32 on the wire, FLU both ends
        np.testing.assert_allclose(imu[c], tables["imu"][c], rtol=1e-6, atol=1e-6)
    for c in ("x", "y", "z"):
        np.testing.assert_allclose(pose[c], tables["pose"][c], rtol=1e-6, atol=1e-6)
    dots = np.abs(
        np.sum(
            pose[["qw", "qx", "qy", "qz"]].to_numpy()
            * tables["pose"][["qw", "qx", "qy", "qz"]].to_numpy(),
            axis=1,
        )
    )
    np.testing.assert_allclose(dots, 1.0, atol=1e-6)
    # Six rotors from _1_TO_4 + _5_TO_8; rotors 7, 8 report nothing and are left out.
    assert sorted(esc["rotor"].unique()) == [1, 2, 3, 4, 5, 6]
    assert len(esc) == 1200
    want = tables["esc"].sort_values(["t", "rotor"], kind="mergesort")
    rpm_step = 2 * math.pi / 60
    assert np.max(np.abs(esc["speed"].to_numpy() - want["speed"].to_numpy())) <= rpm_step / 2
    np.testing.assert_allclose(esc["voltage"], want["voltage"], atol=0.005)
    np.testing.assert_allclose(esc["temperature"], 35.0)
    np.testing.assert_array_equal(
        esc["t_ns"].to_numpy(), 10_000_000_000 + np.round(want["t"].to_numpy() * 1e9)
    )
    assert prov.repairs["esc.stamp_from_log_time"] == 400
    sync = out["timesync"]
    assert len(sync) == 8 and int((sync["tc1"] == 0).sum()) == 4
    assert prov.message_counts["HIGHRES_IMU"] == 1000


def test_tlog_writer_frames_are_pymavlinks_own(tmp_path: Path) -> None:
    """pymavlink parses every bulk-packed frame (CRC ok) and packs it back to the same bytes."""
    path = tmp_path / "fc.tlog"
    tables = _tables(5)
    write_run_tlog(
        path, tables, start_ns=START_NS, fc_offset_s=3.25, fc_drift_ppm=40.0, timesync_rate_hz=5.0
    )
    data = path.read_bytes()
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = False
    pos = 0
    counts: dict[str, int] = {}
    stamps: list[int] = []
    while pos < len(data):
        stamps.append(int.from_bytes(data[pos : pos + 8], "big"))
        length = data[pos + 9]
        frame = data[pos + 8 : pos + 8 + 10 + length + 2]
        msgs = parser.parse_buffer(frame)
        assert msgs is not None and len(msgs) == 1, f"frame at byte {pos}"
        msg = msgs[0]
        assert msg.get_type() != "BAD_DATA"
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        sender = mavlink2.MAVLink(
            None, srcSystem=msg.get_srcSystem(), srcComponent=msg.get_srcComponent()
        )
        sender.seq = msg.get_seq()
        assert msg.pack(sender) == frame, f"{msg.get_type()} at byte {pos}"
        pos += 8 + len(frame)
    assert pos == len(data)
    assert counts == {
        "HIGHRES_IMU": 1000,
        "ATT_POS_MOCAP": 500,
        "ESC_TELEMETRY_1_TO_4": 200,
        "ESC_TELEMETRY_5_TO_8": 200,
        "TIMESYNC": 20,  # 10 pairs: 5 Hz over the 2 s span
    }
    assert stamps == sorted(stamps)  # arrival order on the companion clock


def test_scaled_imu_units_and_attitude_euler(tmp_path: Path) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "old.tlog"
    with path.open("wb") as fh:
        for k in range(5):
            t_ms = 1000 + 20 * k
            frames = [
                mav.scaled_imu_encode(t_ms, 100, -200, -1000, 10, 20, -30, 0, 0, 0),
                mav.attitude_encode(t_ms, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3),
            ]
            for msg in frames:
                fh.write(((1_600_000_000 + k) * 1_000_000).to_bytes(8, "big"))
                fh.write(msg.pack(mav))
    prov = Provenance()
    out = read_tlog(path, prov)
    imu = out["imu"]
    np.testing.assert_array_equal(imu["t_ns"], (1000 + 20 * np.arange(5)) * 1_000_000)
    row = imu.iloc[0]
    assert (row.ax, row.ay, row.az) == pytest.approx((0.1 * 9.80665, 0.2 * 9.80665, 9.80665))
    assert pytest.approx(9.80665e-3) == MG_TO_M_S2
    assert (row.gx, row.gy, row.gz) == pytest.approx((0.010, -0.020, 0.030))
    state = out["state"].iloc[0]
    # Level, nose north → yaw +90° in ENU; body rates FRD (0.1, 0.2, 0.3) → FLU (0.1, -0.2, -0.3).
    assert abs(state.qw) == pytest.approx(math.sqrt(0.5)) and abs(state.qz) == pytest.approx(
        math.sqrt(0.5)
    )
    assert (state.wx, state.wy, state.wz) == pytest.approx((0.1, -0.2, -0.3))
    assert np.isnan(state.x)
    assert prov.metadata["old.tlog.imu_source"] == "SCALED_IMU"


def test_truncated_and_garbage_tlogs(tmp_path: Path) -> None:
    path = tmp_path / "fc.tlog"
    write_run_tlog(path, _tables(), start_ns=START_NS, fc_offset_s=1.0, fc_drift_ppm=0.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 7])  # ends inside a frame
    prov = Provenance()
    out = read_tlog(cut, prov)
    assert 0 < len(out["imu"]) < 1000
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(bytes(8) + b"\xfe" + bytes(range(200)))
    with pytest.raises(LogFormatError, match="no MAVLink message"):
        read_tlog(junk, Provenance())


# --------------------------------------------------------------------------- real logs


def test_real_tlog_arduplane() -> None:
    prov = Provenance()
    out = read_tlog(_real("eaics-plane385-cube-bench.tlog"), prov)
    assert set(out) == {"imu", "state", "rc_out"}  # no ESC telemetry, no mocap: not fatal
    imu = out["imu"]
    assert (
        len(imu) == 301 and prov.metadata["eaics-plane385-cube-bench.tlog.imu_source"] == "RAW_IMU"
    )
    span_s = (imu["t_ns"].iloc[-1] - imu["t_ns"].iloc[0]) / 1e9
    assert 80 < span_s < 90 and 3.0 < len(imu) / span_s < 4.0
    assert float(imu["az"].median()) == pytest.approx(9.7, abs=0.3)  # FLU z up on the bench
    assert len(out["state"]) == 270 and prov.message_counts["PARAM_VALUE"] == 934
    assert list(out["rc_out"].columns[:3]) == ["t_ns", "ch_1", "ch_2"]


def test_real_dataflash_copter() -> None:
    prov = Provenance()
    out = read_dataflash(_real("dkla-copter33-pixhawk-log171.bin"), prov)
    assert set(out) == {"imu", "state", "rc_out"}
    imu = out["imu"]
    assert len(imu) == 11916
    rate = 1e9 / np.median(np.diff(imu["t_ns"]))
    assert rate == pytest.approx(50.0, rel=0.05)
    assert float(imu["az"].iloc[0]) == pytest.approx(9.59, abs=0.05)  # AccZ −9.59 FRD
    assert len(out["state"]) == 2383
    q = out["state"][["qw", "qx", "qy", "qz"]].to_numpy()
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    assert [c for c in out["rc_out"].columns] == ["t_ns", "ch_1", "ch_2", "ch_3", "ch_4"]
    assert prov.message_counts["IMU2"] == 11916


def test_dataflash_garbage_is_a_log_format_error(tmp_path: Path) -> None:
    path = tmp_path / "x.bin"
    path.write_bytes(b"\xa3\x95" + bytes(50))
    with pytest.raises(LogFormatError):
        read_dataflash(path, Provenance())
