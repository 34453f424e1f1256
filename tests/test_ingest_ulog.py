"""PX4 ULog reader: NED/FRD → ENU/FLU on synthetic topic data, and the real .ulg files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest import ulog_reader
from fahex_analysis.ingest.ulog_reader import read_ulog

REAL = Path(__file__).resolve().parents[2] / "shared" / "reallogs"


def _real(name: str) -> Path:
    path = REAL / name
    if not path.exists():
        pytest.skip(f"real log {name} not available")
    return path


def test_odometry_ned_frd_to_enu_flu() -> None:
    half = math.sqrt(0.5)
    data = {  # PX4 ≥ 1.14 vehicle_odometry layout: 1 m north, 2 m east, 3 m up, nose east
        "timestamp": np.array([1000, 2000]),
        "timestamp_sample": np.array([900, 1900]),
        "position[0]": np.array([1.0, 1.0]),
        "position[1]": np.array([2.0, 2.0]),
        "position[2]": np.array([-3.0, -3.0]),
        "q[0]": np.array([half, half]),
        "q[1]": np.zeros(2),
        "q[2]": np.zeros(2),
        "q[3]": np.array([half, half]),
        "velocity[0]": np.array([0.5, 0.5]),
        "velocity[1]": np.zeros(2),
        "velocity[2]": np.array([0.1, 0.1]),
        "velocity_frame": np.array([1, 3]),
        "angular_velocity[0]": np.array([0.1, 0.1]),
        "angular_velocity[1]": np.array([0.2, 0.2]),
        "angular_velocity[2]": np.array([0.3, 0.3]),
    }
    odo = ulog_reader._odometry(data)
    assert odo is not None
    frame = ulog_reader._state_frame(
        ulog_reader._time_ns(data), odo["p"], odo["v"], odo["q"], odo["w"]
    )
    np.testing.assert_array_equal(frame["t_ns"], [900_000, 1_900_000])  # timestamp_sample
    np.testing.assert_allclose(frame[["x", "y", "z"]].to_numpy()[0], [2.0, 1.0, 3.0])
    # NED velocity 0.5 north, 0.1 down → ENU (0, 0.5, −0.1).
    np.testing.assert_allclose(frame[["vx", "vy", "vz"]].to_numpy()[0], [0.0, 0.5, -0.1])
    # Body-FRD velocity 0.5 forward with the nose east → ENU 0.5 east, 0.1 body-down → −0.1 up.
    np.testing.assert_allclose(
        frame[["vx", "vy", "vz"]].to_numpy()[1], [0.5, 0.0, -0.1], atol=1e-12
    )
    # Nose east (NED yaw +90°) is ENU yaw 0: identity.
    np.testing.assert_allclose(
        np.abs(frame[["qw", "qx", "qy", "qz"]].to_numpy()[0]), [1, 0, 0, 0], atol=1e-12
    )
    np.testing.assert_allclose(frame[["wx", "wy", "wz"]].to_numpy()[0], [0.1, -0.2, -0.3])


def test_real_ulog_cube_orange() -> None:
    prov = Provenance()
    out = read_ulog(_real("pyulog-cubeorange-vtol-small.ulg"), prov)
    assert set(out) == {"imu", "state"}  # no mocap, no esc_status: reported later, not fatal
    imu = out["imu"]
    assert len(imu) == 1298
    span_s = (imu["t_ns"].iloc[-1] - imu["t_ns"].iloc[0]) / 1e9
    assert span_s == pytest.approx(6.5, abs=0.1)
    assert 1e9 / np.median(np.diff(imu["t_ns"])) == pytest.approx(200.0, rel=0.05)
    assert float(imu["az"].median()) == pytest.approx(9.7, abs=0.3)  # FLU: +g at rest
    state = out["state"]
    assert len(state) == 1298 and state["z"].notna().all()
    np.testing.assert_allclose(
        np.linalg.norm(state[["qw", "qx", "qy", "qz"]].to_numpy(), axis=1), 1.0, atol=1e-6
    )
    assert prov.message_counts["vehicle_local_position"] == 636


def test_real_ulog_esc_status_six_rotors() -> None:
    prov = Provenance()
    out = read_ulog(_real("SITL-pyulog-px4events-escstatus.ulg"), prov)
    esc = out["esc"]
    assert sorted(esc["rotor"].unique()) == [1, 2, 3, 4, 5, 6]
    assert len(esc) == 6 * 126
    assert float(esc["speed"].max()) > 0.0
    assert len(out["imu"]) == 7783
    assert 1e9 / np.median(np.diff(out["imu"]["t_ns"])) == pytest.approx(250.0)


def test_corrupt_ulog_is_a_log_format_error(tmp_path: Path) -> None:
    path = tmp_path / "bad.ulg"
    path.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(8) + b"\xff" * 64)
    with pytest.raises(LogFormatError, match=r"bad\.ulg"):
        read_ulog(path, Provenance())
