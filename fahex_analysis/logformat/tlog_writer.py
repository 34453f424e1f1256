"""Write the flight-controller side of a run as a MAVLink 2 telemetry log (``.tlog``).

A tlog is a sequence of records ``[8-byte big-endian µs recorder stamp][MAVLink frame]``. The
recorder (the companion computer) stamps each frame when it receives it, so record stamps are on
the companion clock; the messages' own ``time_usec`` fields are on the flight-controller clock

    t_fc_s = fc_offset_s + (1 + fc_drift_ppm·1e-6) · (t_companion_s − start_s),

i.e. the flight controller reads ``fc_offset_s`` when the run starts and its oscillator runs
``fc_drift_ppm`` fast. Tables carry ``t`` in seconds since ``start_ns`` on the companion clock
(the FlightLog convention); vectors are converted ENU/FLU → NED/FRD as MAVLink defines them.

TIMESYNC follows the MAVLink protocol: the companion sends ``(tc1=0, ts1=now_ns)``; the flight
controller answers ``(tc1=its own ns, ts1=echo)``. Both directions are recorded; the one-way link
delay is ``LINK_DELAY_NS`` in either direction.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fahex_analysis.ingest.frames import frd_from_flu, ned_from_enu, q_ned_frd_from_enu_flu

LINK_DELAY_NS = 1_500_000  # one-way serial/UDP link delay between flight controller and companion
FC_SYSTEM, FC_COMPONENT = 1, 1  # autopilot
COMPANION_SYSTEM, COMPANION_COMPONENT = 1, 191  # onboard computer
_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

# (arrival ns on the companion clock, tie-break order, message, the sender that packs it)
_Record = tuple[int, int, "mavlink2.MAVLink_message", "mavlink2.MAVLink"]


class _Clock:
    """The flight-controller clock as a function of companion-clock nanoseconds."""

    def __init__(self, start_ns: int, fc_offset_s: float, fc_drift_ppm: float) -> None:
        self.start_ns = start_ns
        self.offset_ns = round(fc_offset_s * 1e9)
        self.rate = 1.0 + fc_drift_ppm * 1e-6

    def fc_ns(self, companion_ns: np.ndarray) -> np.ndarray:
        """Flight-controller ns at companion ns (int64 arrays)."""
        elapsed = (companion_ns - self.start_ns).astype(np.float64)
        return self.offset_ns + np.round(elapsed * self.rate).astype(np.int64)


def _companion_ns(frame: pd.DataFrame, start_ns: int) -> np.ndarray:
    """Companion-clock ns of a table's ``t`` (seconds since ``start_ns``)."""
    return start_ns + np.round(frame["t"].to_numpy(dtype=np.float64) * 1e9).astype(np.int64)


def _u16(values: np.ndarray) -> list[int]:
    return [int(v) for v in np.clip(np.nan_to_num(np.round(values)), 0, 65535)]


def _records_imu(
    mav: mavlink2.MAVLink, imu: pd.DataFrame, clock: _Clock, start_ns: int
) -> list[_Record]:
    t_ns = _companion_ns(imu, start_ns)
    t_fc_us = clock.fc_ns(t_ns) // 1000
    acc = frd_from_flu(imu[["ax", "ay", "az"]].to_numpy(dtype=np.float64))
    gyro = frd_from_flu(imu[["gx", "gy", "gz"]].to_numpy(dtype=np.float64))
    out = []
    for i in range(len(imu)):
        msg = mav.highres_imu_encode(
            int(t_fc_us[i]),
            *(float(v) for v in acc[i]),
            *(float(v) for v in gyro[i]),
            0.0,
            0.0,
            0.0,  # magnetometer: not simulated
            0.0,
            0.0,
            0.0,
            0.0,
            0b111111,  # fields_updated: accelerometer and gyroscope
        )
        out.append((int(t_ns[i]) + LINK_DELAY_NS, 0, msg, mav))
    return out


def _records_pose(
    mav: mavlink2.MAVLink, pose: pd.DataFrame, clock: _Clock, start_ns: int
) -> list[_Record]:
    t_ns = _companion_ns(pose, start_ns)
    t_fc_us = clock.fc_ns(t_ns) // 1000
    p = ned_from_enu(pose[["x", "y", "z"]].to_numpy(dtype=np.float64))
    q = q_ned_frd_from_enu_flu(pose[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64))
    out = []
    for i in range(len(pose)):
        msg = mav.att_pos_mocap_encode(
            int(t_fc_us[i]),
            [float(v) for v in q[i]],
            float(p[i, 0]),
            float(p[i, 1]),
            float(p[i, 2]),
        )
        out.append((int(t_ns[i]) + LINK_DELAY_NS, 1, msg, mav))
    return out


def _records_esc(mav: mavlink2.MAVLink, esc: pd.DataFrame, start_ns: int) -> list[_Record]:
    """ESC_TELEMETRY_1_TO_4 and _5_TO_8 per sample; these messages carry no stamp of their own."""
    wide = esc.pivot_table(
        index="t",
        columns="rotor",
        values=["speed", "voltage", "current", "temperature"],
        aggfunc="first",
        dropna=False,
    )
    t_ns = start_ns + np.round(wide.index.to_numpy(dtype=np.float64) * 1e9).astype(np.int64)

    def block(field: str, first: int) -> np.ndarray:
        cols = [
            wide[(field, r)].to_numpy(np.float64)
            if (field, r) in wide.columns
            else np.zeros(len(wide))
            for r in range(first, first + 4)
        ]
        return np.stack(cols, axis=1)

    out = []
    for first, encode, order in (
        (1, mav.esc_telemetry_1_to_4_encode, 2),
        (5, mav.esc_telemetry_5_to_8_encode, 3),
    ):
        rotors = [r for r in range(first, first + 4) if ("speed", r) in wide.columns]
        if not rotors:
            continue
        rpm = np.abs(block("speed", first)) * _RPM_PER_RAD_S
        volt = block("voltage", first) * 100.0  # centivolt
        curr = block("current", first) * 100.0  # centiampere
        temp = np.clip(np.nan_to_num(np.round(block("temperature", first))), 0, 255)
        present = np.array([r in rotors for r in range(first, first + 4)])
        for i in range(len(wide)):
            count = [(i + 1) % 65536 if present[k] else 0 for k in range(4)]
            msg = encode(
                [int(v) for v in temp[i]],
                _u16(volt[i]),
                _u16(curr[i]),
                [0, 0, 0, 0],
                _u16(rpm[i]),
                count,
            )
            out.append((int(t_ns[i]) + LINK_DELAY_NS, order, msg, mav))
    return out


def _records_timesync(
    fc: mavlink2.MAVLink,
    companion: mavlink2.MAVLink,
    clock: _Clock,
    first_ns: int,
    last_ns: int,
    rate_hz: float,
) -> list[_Record]:
    if rate_hz <= 0.0:
        return []
    period_ns = round(1e9 / rate_hz)
    requests = np.arange(first_ns + period_ns // 2, last_ns, period_ns, dtype=np.int64)
    arrivals = clock.fc_ns(requests + LINK_DELAY_NS)
    out = []
    for ts1, tc1 in zip(requests, arrivals, strict=True):
        ask = companion.timesync_encode(0, int(ts1))
        out.append((int(ts1), 4, ask, companion))
        answer = fc.timesync_encode(int(tc1), int(ts1))
        out.append((int(ts1) + 2 * LINK_DELAY_NS, 4, answer, fc))
    return out


def write_run_tlog(
    path: Path,
    tables: Mapping[str, pd.DataFrame],
    *,
    start_ns: int,
    fc_offset_s: float,
    fc_drift_ppm: float,
    timesync_rate_hz: float = 1.0,
) -> None:
    """Write ``imu``/``pose``/``esc`` (FlightLog tables, t in s since ``start_ns``) as a tlog.

    HIGHRES_IMU from ``imu``, ATT_POS_MOCAP from ``pose``, ESC_TELEMETRY_1_TO_4 and _5_TO_8
    from ``esc`` (rad/s → RPM), plus TIMESYNC pairs at ``timesync_rate_hz`` (0 for none).
    """
    clock = _Clock(start_ns, fc_offset_s, fc_drift_ppm)
    fc = mavlink2.MAVLink(None, srcSystem=FC_SYSTEM, srcComponent=FC_COMPONENT)
    companion = mavlink2.MAVLink(None, srcSystem=COMPANION_SYSTEM, srcComponent=COMPANION_COMPONENT)
    records: list[_Record] = []
    stamps: list[int] = []
    if "imu" in tables and len(tables["imu"]):
        records += _records_imu(fc, tables["imu"], clock, start_ns)
    if "pose" in tables and len(tables["pose"]):
        records += _records_pose(fc, tables["pose"], clock, start_ns)
    if "esc" in tables and len(tables["esc"]):
        records += _records_esc(fc, tables["esc"], start_ns)
    for name in ("imu", "pose", "esc"):
        if name in tables and len(tables[name]):
            stamps += [int(v) for v in _companion_ns(tables[name], start_ns)[[0, -1]]]
    if stamps:
        records += _records_timesync(
            fc, companion, clock, min(stamps), max(stamps), timesync_rate_hz
        )
    # Packed in arrival order so each sender's sequence numbers run without gaps.
    records.sort(key=lambda r: (r[0], r[1]))
    tmp = path.with_name(path.name + ".part")
    with tmp.open("wb") as stream:
        for recv_ns, _, msg, sender in records:
            stream.write((recv_ns // 1000).to_bytes(8, "big"))
            stream.write(msg.pack(sender))
    tmp.replace(path)
