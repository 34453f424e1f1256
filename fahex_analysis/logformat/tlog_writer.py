"""Write the flight-controller side of a run as a MAVLink 2 telemetry log (``.tlog``).

A tlog is a sequence of records ``[8-byte big-endian µs recorder stamp][MAVLink frame]``. The
recorder (the companion computer) stamps each frame when it receives it, so record stamps are on
the companion clock; the messages' own ``time_usec`` fields are on the flight-controller clock

    t_fc_s = fc_offset_s + (1 + fc_drift_ppm·1e-6) · (t_companion_s − start_s),

i.e. the flight controller reads ``fc_offset_s`` when the run starts and its oscillator runs
``fc_drift_ppm`` fast. Its stamps are µs since boot (uint64 on the wire), so a flight controller
booted before the recording has ``fc_offset_s > 0``; a negative flight-controller time cannot be
written and is refused (ValueError) instead of wrapping around. Tables carry ``t`` in seconds
since ``start_ns`` on the companion clock (the FlightLog convention); vectors are converted
ENU/FLU → NED/FRD as MAVLink defines them.

TIMESYNC follows the MAVLink protocol: the companion sends ``(tc1=0, ts1=now_ns)``; the flight
controller answers ``(tc1=its own ns, ts1=echo)``. Both directions are recorded; the one-way link
delay is ``LINK_DELAY_NS`` in either direction.

Frames are packed in bulk: payloads as numpy structured arrays in wire order, MAVLink 2 trailing
zero truncation, and the X.25 CRC (with each message's CRC_EXTRA)
computed column by column over all frames at once. The bytes are those pymavlink's ``pack``
gives, frame for frame (tested), about two orders of magnitude faster for a 60 s run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fahex_analysis.esc_layout import N_ESC_ROTORS, esc_wide
from fahex_analysis.frames import frd_from_flu, ned_from_enu, q_ned_frd_from_enu_flu

LINK_DELAY_NS = 1_500_000  # one-way serial/UDP link delay between flight controller and companion
FC_SYSTEM, FC_COMPONENT = 1, 1  # autopilot
COMPANION_SYSTEM, COMPANION_COMPONENT = 1, 191  # onboard computer
_SENDERS = ((FC_SYSTEM, FC_COMPONENT), (COMPANION_SYSTEM, COMPANION_COMPONENT))
_FC, _COMPANION = 0, 1  # sender index into _SENDERS
_RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
_MAGIC_V2 = 0xFD
_HEADER = 10  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)

# Payloads in MAVLink wire order (fields sorted by size, extensions last), little endian.
_HIGHRES_IMU = np.dtype(
    [("time_usec", "<u8"), ("f", "<f4", (13,)), ("fields_updated", "<u2"), ("id", "u1")]
)
_ATT_POS_MOCAP = np.dtype(
    [("time_usec", "<u8"), ("q", "<f4", (4,)), ("xyz", "<f4", (3,)), ("covariance", "<f4", (21,))]
)
_ESC_TELEMETRY = np.dtype(
    [
        ("voltage", "<u2", (4,)),
        ("current", "<u2", (4,)),
        ("totalcurrent", "<u2", (4,)),
        ("rpm", "<u2", (4,)),
        ("count", "<u2", (4,)),
        ("temperature", "u1", (4,)),
    ]
)
_ESC_FIELDS = ("speed", "voltage", "current", "temperature")  # the esc table's values
_TIMESYNC = np.dtype([("tc1", "<i8"), ("ts1", "<i8")])


@dataclass
class _Batch:
    """Messages of one type from one sender: arrival ns (companion clock), tie order, payloads."""

    recv_ns: npt.NDArray[np.int64]
    order: int
    sender: int
    message: type[mavlink2.MAVLink_message]
    payloads: npt.NDArray[np.void]


class _Clock:
    """The flight-controller clock as a function of companion-clock nanoseconds."""

    def __init__(self, start_ns: int, fc_offset_s: float, fc_drift_ppm: float) -> None:
        self.start_ns = start_ns
        self.offset_ns = round(fc_offset_s * 1e9)
        self.rate = 1.0 + fc_drift_ppm * 1e-6

    def fc_ns(self, companion_ns: np.ndarray) -> np.ndarray:
        """Flight-controller ns at companion ns (int64 arrays); ValueError before its boot."""
        elapsed = (companion_ns - self.start_ns).astype(np.float64)
        fc = self.offset_ns + np.round(elapsed * self.rate).astype(np.int64)
        if fc.size and int(fc.min()) < 0:
            raise ValueError(
                f"flight-controller clock reads {int(fc.min()) / 1e9:.3f} s (before its boot); "
                "time since boot is unsigned on the wire: pass fc_offset_s so that it stays ≥ 0"
            )
        return fc


def _companion_ns(frame: pd.DataFrame, start_ns: int) -> np.ndarray:
    """Companion-clock ns of a table's ``t`` (seconds since ``start_ns``)."""
    return start_ns + np.round(frame["t"].to_numpy(dtype=np.float64) * 1e9).astype(np.int64)


def _u16(values: np.ndarray) -> np.ndarray:
    return np.clip(np.nan_to_num(np.round(values)), 0, 65535).astype(np.uint16)


def _batch_imu(imu: pd.DataFrame, clock: _Clock, start_ns: int) -> _Batch:
    t_ns = _companion_ns(imu, start_ns)
    rec = np.zeros(len(imu), dtype=_HIGHRES_IMU)
    rec["time_usec"] = clock.fc_ns(t_ns) // 1000
    rec["f"][:, 0:3] = frd_from_flu(imu[["ax", "ay", "az"]].to_numpy(dtype=np.float64))
    rec["f"][:, 3:6] = frd_from_flu(imu[["gx", "gy", "gz"]].to_numpy(dtype=np.float64))
    # magnetometer, pressures, temperature: not simulated (zero)
    rec["fields_updated"] = 0b111111  # accelerometer and gyroscope
    return _Batch(t_ns + LINK_DELAY_NS, 0, _FC, mavlink2.MAVLink_highres_imu_message, rec)


def _batch_pose(pose: pd.DataFrame, clock: _Clock, start_ns: int) -> _Batch:
    t_ns = _companion_ns(pose, start_ns)
    rec = np.zeros(len(pose), dtype=_ATT_POS_MOCAP)
    rec["time_usec"] = clock.fc_ns(t_ns) // 1000
    rec["q"] = q_ned_frd_from_enu_flu(pose[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64))
    rec["xyz"] = ned_from_enu(pose[["x", "y", "z"]].to_numpy(dtype=np.float64))
    return _Batch(t_ns + LINK_DELAY_NS, 1, _FC, mavlink2.MAVLink_att_pos_mocap_message, rec)


def _batches_esc(esc: pd.DataFrame, start_ns: int) -> list[_Batch]:
    """ESC_TELEMETRY_1_TO_4 and _5_TO_8 per sample; these messages carry no stamp of their own.

    One message pair per distinct stamp of the table (``esc_layout.esc_wide``, the one long →
    wide function); a rotor without a sample at a stamp is sent as zeros. A slot's ``count`` is
    non-zero for the rotors the table has at all; slots 7 and 8 are always empty.
    """
    rotor = esc["rotor"].to_numpy()
    if len(rotor) and not np.isin(rotor, np.arange(1, N_ESC_ROTORS + 1)).all():
        raise ValueError(
            f"esc rotor numbers must be 1..{N_ESC_ROTORS}, got {rotor.min()}..{rotor.max()}"
        )
    t = esc["t"].to_numpy(dtype=np.float64)
    stamps, wide = esc_wide(t, rotor, {f: esc[f].to_numpy() for f in _ESC_FIELDS})
    seconds = np.asarray(stamps, dtype=np.float64)  # the table's t, already float64
    t_ns = start_ns + np.round(seconds * 1e9).astype(np.int64)
    # Rotors with any row at a stamp: their slots count messages even when a value is NaN.
    reports = np.isin(np.arange(1, N_ESC_ROTORS + 1), rotor[np.isfinite(t)])
    slots = np.zeros(8, dtype=bool)
    slots[:N_ESC_ROTORS] = reports
    pad = ((0, 0), (0, 8 - N_ESC_ROTORS))  # ESCs 7, 8 of the second message: none

    def block(field: str, first: int) -> np.ndarray:
        padded = np.pad(wide[field], pad, constant_values=np.nan)
        return padded[:, first - 1 : first + 3]

    out = []
    for first, message, order in (
        (1, mavlink2.MAVLink_esc_telemetry_1_to_4_message, 2),
        (5, mavlink2.MAVLink_esc_telemetry_5_to_8_message, 3),
    ):
        present = slots[first - 1 : first + 3]
        if not present.any():
            continue
        rec = np.zeros(len(stamps), dtype=_ESC_TELEMETRY)
        rec["rpm"] = _u16(np.abs(block("speed", first)) * _RPM_PER_RAD_S)
        rec["voltage"] = _u16(block("voltage", first) * 100.0)  # centivolt
        rec["current"] = _u16(block("current", first) * 100.0)  # centiampere
        temp = np.clip(np.nan_to_num(np.round(block("temperature", first))), 0, 255)
        rec["temperature"] = temp.astype(np.uint8)
        counter = (np.arange(1, len(stamps) + 1) % 65536).astype(np.uint16)
        rec["count"] = np.where(present[None, :], counter[:, None], 0)
        out.append(_Batch(t_ns + LINK_DELAY_NS, order, _FC, message, rec))
    return out


def _batches_timesync(clock: _Clock, first_ns: int, last_ns: int, rate_hz: float) -> list[_Batch]:
    if rate_hz <= 0.0:
        return []
    period_ns = round(1e9 / rate_hz)
    requests = np.arange(first_ns + period_ns // 2, last_ns, period_ns, dtype=np.int64)
    ask = np.zeros(len(requests), dtype=_TIMESYNC)
    ask["ts1"] = requests
    answer = np.zeros(len(requests), dtype=_TIMESYNC)
    answer["tc1"] = clock.fc_ns(requests + LINK_DELAY_NS)
    answer["ts1"] = requests
    message = mavlink2.MAVLink_timesync_message
    return [
        _Batch(requests, 4, _COMPANION, message, ask),
        _Batch(requests + 2 * LINK_DELAY_NS, 4, _FC, message, answer),
    ]


def _x25_accumulate(crc: np.ndarray, byte: np.ndarray) -> np.ndarray:
    """One step of MAVLink's X.25 (CRC-16/MCRF4XX) over arrays of CRCs and bytes (uint32)."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _tlog_bytes(batches: list[_Batch]) -> bytes:
    """The tlog records of all batches in arrival order: stamp, MAVLink 2 frame each."""
    width = max(b.payloads.dtype.itemsize for b in batches)
    n = sum(len(b.recv_ns) for b in batches)
    payload = np.zeros((n, width), dtype=np.uint8)
    recv_ns = np.empty(n, np.int64)
    order = np.empty(n, np.int64)
    sender = np.empty(n, np.int64)
    msgid = np.empty(n, np.int64)
    crc_extra = np.empty(n, np.uint32)
    pos = 0
    for b in batches:
        k, size = len(b.recv_ns), b.payloads.dtype.itemsize
        rows = slice(pos, pos + k)
        payload[rows, :size] = np.frombuffer(b.payloads.tobytes(), np.uint8).reshape(k, size)
        recv_ns[rows], order[rows], sender[rows] = b.recv_ns, b.order, b.sender
        msgid[rows], crc_extra[rows] = b.message.id, b.message.crc_extra
        pos += k
    # Arrival order, ties by message kind then batch order (a stable sort of the batch list).
    sort = np.lexsort((order, recv_ns))
    payload, recv_ns, sender = payload[sort], recv_ns[sort], sender[sort]
    msgid, crc_extra = msgid[sort], crc_extra[sort]
    # MAVLink 2 drops trailing zero bytes of the payload, keeping at least one.
    nonzero = payload != 0
    plen = np.where(nonzero.any(axis=1), width - np.argmax(nonzero[:, ::-1], axis=1), 1)
    frame = np.zeros((n, 8 + _HEADER + width + 2), dtype=np.uint8)
    frame[:, :8] = (recv_ns // 1000).astype(">u8").view(np.uint8).reshape(n, 8)
    system = np.array([sy for sy, _ in _SENDERS], np.uint8)[sender]
    component = np.array([co for _, co in _SENDERS], np.uint8)[sender]
    frame[:, 8] = _MAGIC_V2
    frame[:, 9] = plen
    # Sequence byte: a running count per sender (system, component), as a link carries it, so
    # readers that check for dropped packets see none.
    seq = np.zeros(n, dtype=np.int64)
    for s in np.unique(sender):
        rows_s = np.flatnonzero(sender == s)
        seq[rows_s] = np.arange(len(rows_s)) % 256
    frame[:, 12] = seq
    frame[:, 13] = system
    frame[:, 14] = component
    frame[:, 15:18] = msgid.astype("<u4").view(np.uint8).reshape(n, 4)[:, :3]
    frame[:, 18 : 18 + width] = payload
    # CRC over the frame after the magic byte, up to the (truncated) payload end, then CRC_EXTRA.
    crc = np.full(n, 0xFFFF, dtype=np.uint32)
    end = 8 + _HEADER + plen
    for col in range(9, 8 + _HEADER + width):
        active = col < end
        crc = np.where(active, _x25_accumulate(crc, frame[:, col].astype(np.uint32)), crc)
    crc = _x25_accumulate(crc, crc_extra)
    index = np.arange(n)
    frame[index, end] = crc & 0xFF
    frame[index, end + 1] = crc >> 8
    keep = np.arange(frame.shape[1])[None, :] < (end + 2)[:, None]
    return frame[keep].tobytes()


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
    batches: list[_Batch] = []
    stamps: list[int] = []
    if "imu" in tables and len(tables["imu"]):
        batches.append(_batch_imu(tables["imu"], clock, start_ns))
    if "pose" in tables and len(tables["pose"]):
        batches.append(_batch_pose(tables["pose"], clock, start_ns))
    if "esc" in tables and len(tables["esc"]):
        batches += _batches_esc(tables["esc"], start_ns)
    for name in ("imu", "pose", "esc"):
        if name in tables and len(tables[name]):
            stamps += [int(v) for v in _companion_ns(tables[name], start_ns)[[0, -1]]]
    if stamps:
        batches += _batches_timesync(clock, min(stamps), max(stamps), timesync_rate_hz)
    batches = [b for b in batches if len(b.recv_ns)]
    data = _tlog_bytes(batches) if batches else b""
    tmp = path.with_name(path.name + ".part")
    tmp.write_bytes(data)
    tmp.replace(path)
