"""Read MAVLink telemetry logs (.tlog) and ArduPilot DataFlash logs (.bin) via pymavlink.

Both come from the flight controller: every returned table has an int64 ``t_ns`` on the
flight-controller clock (the message's own ``time_usec`` / ``time_boot_ms`` / ``TimeUS``), and the
columns of ``TABLE_COLUMNS`` otherwise. MAVLink and ArduPilot use NED/FRD; everything is
converted to the project's ENU/FLU with ``fahex_analysis.frames``.

Tables produced when the log has the signal:

- ``imu``: HIGHRES_IMU, else SCALED_IMU / RAW_IMU / SCALED_IMU2 / SCALED_IMU3 (ArduPilot sends
  both in mg and mrad/s) — DataFlash ``IMU`` (first instance);
- ``pose``: ATT_POS_MOCAP, else VISION_POSITION_ESTIMATE — DataFlash ``VISP``. (``VISO`` holds
  position/angle *increments*, not a pose, so it is counted but not turned into one.)
- ``state``: ATTITUDE_QUATERNION, else ATTITUDE, with LOCAL_POSITION_NED when present (position
  and velocity NaN otherwise) — DataFlash ``ATT`` (degrees, no rates);
- ``esc``: ESC_TELEMETRY_1_TO_4 and _5_TO_8 (RPM → rad/s, cV → V, cA → A) — DataFlash ``ESC``
  (one instance per rotor, or the old ``ESC1``…``ESC8`` names);
- ``rc_out``: SERVO_OUTPUT_RAW / DataFlash ``RCOU`` (PWM µs per channel, ``ch_1``…);
- ``timesync``: TIMESYNC messages as ``t_ns`` (recorder stamp), ``tc1``, ``ts1`` (ns), for
  ``fahex_analysis.ingest.clock``. A tlog's recorder stamps are on the recorder's clock.

ESC_TELEMETRY has no stamp of its own: its flight-controller time is the last stamped message's
time plus the recorder time elapsed since (counted as ``esc.stamp_from_log_time``).

Damage is counted, not fatal: a message stamp that cannot be a time (an unsigned wrap-around, a
flipped high bit) is missing — placed at log time in a tlog (``<table>.stamp_out_of_range`` and
``<table>.stamp_from_log_time``), dropped from a DataFlash table (``<table>.stamp_out_of_range``);
a tlog record whose recorder stamp is out of range is skipped (``tlog.bad_recorder_stamps``).
Whatever pymavlink raises on bytes it cannot parse becomes a LogFormatError naming the file.
"""

from __future__ import annotations

import os
from collections import Counter, defaultdict
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.errors import LogFormatError
from fahex_analysis.esc_layout import esc_long, esc_sorted
from fahex_analysis.flightlog import Provenance
from fahex_analysis.frames import (
    enu_from_ned,
    flu_from_frd,
    q_enu_flu_from_ned_frd,
    q_wxyz_from_euler_ned,
)
from fahex_analysis.ingest.timeline import (
    MAX_STAMP_NS,
    NO_STAMP,
    checked_quaternions,
    drop_unstamped,
)
from fahex_analysis.schema import READER_TIME, reader_frame
from fahex_analysis.units import rpm_to_rad_s

# Unit conversions of SCALED_IMU/RAW_IMU (ArduPilot's send_raw_imu uses the same scaling).
STANDARD_GRAVITY = 9.80665  # m/s² per g; "mg" is defined by standard gravity
MG_TO_M_S2 = STANDARD_GRAVITY * 1e-3
MRAD_TO_RAD = 1e-3

_IMU_PRIORITY = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU", "SCALED_IMU2", "SCALED_IMU3")
_POSE_PRIORITY = ("ATT_POS_MOCAP", "VISION_POSITION_ESTIMATE")
_ATT_PRIORITY = ("ATTITUDE_QUATERNION", "ATTITUDE")
_ESC_TYPES = ("ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8")
# An ESC_TELEMETRY_* message as _tlog_row keeps it: recorder ns, then rpm, voltage [cV],
# current [cA], temperature [°C] and count, four slots each.
EscTelemetryRow = tuple[
    int, tuple[int, ...], tuple[int, ...], tuple[int, ...], tuple[int, ...], tuple[int, ...]
]
_GCS_SYSTEM = 255  # ground-station traffic recorded in the same tlog
_NS_PER_US, _NS_PER_MS = 1000, 1_000_000


def _parser_error(path: Path, exc: Exception) -> LogFormatError:
    """The one-line error for an exception pymavlink raised while parsing ``path``."""
    text = " ".join(str(exc).split())[:200]
    return LogFormatError(path, f"pymavlink cannot parse it ({type(exc).__name__}: {text})")


def _stamp(value: Any, ns_per_unit: int) -> int:
    """One message stamp in ns; ``NO_STAMP`` when it is not a time (out of range, not a number)."""
    try:
        raw = int(value)
    except (TypeError, ValueError, OverflowError):  # a NaN or text where a stamp belongs
        return NO_STAMP
    return raw * ns_per_unit if 0 <= raw <= MAX_STAMP_NS // ns_per_unit else NO_STAMP


def _ensure_mavlink2_dialect() -> Any:
    """pymavlink's mavutil with the MAVLink 2 ardupilotmega dialect loaded (parses v1 and v2).

    ESC_TELEMETRY_* have ids above 255, which only MAVLink 2 frames can carry. pymavlink selects
    its protocol through the process environment; it would switch itself on the first v2 frame,
    but only if that frame comes first, so select v2 up front.
    """
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    if mavutil.current_dialect != "ardupilotmega" or "v20" not in mavutil.mavlink.__name__:
        mavutil.set_dialect("ardupilotmega")
    return mavutil


# --------------------------------------------------------------------------- table builders


def _imu_table(t_ns: np.ndarray, acc_frd: np.ndarray, gyro_frd: np.ndarray) -> pd.DataFrame:
    acc = flu_from_frd(acc_frd)
    gyro = flu_from_frd(gyro_frd)
    return pd.DataFrame(
        {
            "t_ns": t_ns.astype(np.int64),
            "ax": acc[:, 0],
            "ay": acc[:, 1],
            "az": acc[:, 2],
            "gx": gyro[:, 0],
            "gy": gyro[:, 1],
            "gz": gyro[:, 2],
        }
    )


def _pose_table(t_ns: np.ndarray, p_ned: np.ndarray, q_ned_frd: np.ndarray) -> pd.DataFrame:
    p = enu_from_ned(p_ned)
    q = q_enu_flu_from_ned_frd(q_ned_frd)
    return pd.DataFrame(
        {
            "t_ns": t_ns.astype(np.int64),
            "x": p[:, 0],
            "y": p[:, 1],
            "z": p[:, 2],
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        }
    )


def _state_table(
    t_ns: np.ndarray,
    q_ned_frd: np.ndarray,
    w_frd: np.ndarray,
    position: pd.DataFrame | None,
) -> pd.DataFrame:
    """State from an attitude stream; position/velocity (NED, t_ns) joined as-of when present."""
    q = q_enu_flu_from_ned_frd(q_ned_frd)
    w = flu_from_frd(w_frd)
    frame = pd.DataFrame({"t_ns": t_ns.astype(np.int64)})
    nan = np.full(len(frame), np.nan)
    for c in ("x", "y", "z", "vx", "vy", "vz"):
        frame[c] = nan
    if position is not None and len(position):
        pos = position.sort_values("t_ns")
        p = enu_from_ned(pos[["x", "y", "z"]].to_numpy(np.float64))
        v = enu_from_ned(pos[["vx", "vy", "vz"]].to_numpy(np.float64))
        enu = pd.DataFrame(
            {
                "t_ns": pos["t_ns"].to_numpy(np.int64),
                "x": p[:, 0],
                "y": p[:, 1],
                "z": p[:, 2],
                "vx": v[:, 0],
                "vy": v[:, 1],
                "vz": v[:, 2],
            }
        )
        order = np.argsort(frame["t_ns"].to_numpy(), kind="mergesort")
        joined = pd.merge_asof(
            frame[["t_ns"]].iloc[order],
            enu,
            on="t_ns",
            direction="nearest",
            tolerance=100_000_000,  # position streams run at ≥ 10 Hz; farther means missing
        )
        for c in ("x", "y", "z", "vx", "vy", "vz"):
            values = np.empty(len(frame))
            values[order] = joined[c].to_numpy(np.float64)
            frame[c] = values
    for i, c in enumerate(("qw", "qx", "qy", "qz")):
        frame[c] = q[:, i]
    for i, c in enumerate(("wx", "wy", "wz")):
        frame[c] = w[:, i]
    return frame


def _esc_table(*parts: Mapping[str, npt.NDArray[np.generic]]) -> pd.DataFrame:
    """The esc table from long rows (``t`` int64 ns, rotor, speed rad/s, voltage V, current A,
    temperature °C), in the table's row order (``esc_layout.esc_sorted``), as declared."""
    rows = esc_sorted(*parts)
    return reader_frame("esc", {READER_TIME: rows.pop("t"), **rows})


def _tlog_esc(
    entries: Sequence[EscTelemetryRow], t_ns: npt.NDArray[np.int64], first: int
) -> dict[str, npt.NDArray[np.generic]]:
    """Long esc rows of one ESC_TELEMETRY kind (rotors ``first`` … ``first`` + 3).

    Rotors 1-4 are always there once the message is; 5-8 only when an ESC reports (a count or
    any value non-zero in some message): the other slots of the message are padding.
    """
    # (messages, field, slot): rpm, voltage cV, current cA, temperature °C, count.
    values = np.array([e[1:] for e in entries], dtype=np.float64).reshape(len(entries), 5, 4)
    rpm, centivolt, centiamp, temperature, count = (values[:, k] for k in range(5))
    reports = np.any((count != 0) | (rpm != 0) | (centivolt != 0) | (centiamp != 0), axis=0)
    present = np.ones(4, dtype=bool) if first == 1 else reports
    return esc_long(
        t_ns,
        {
            "speed": rpm_to_rad_s(rpm),
            "voltage": centivolt / 100.0,
            "current": centiamp / 100.0,
            "temperature": temperature,
        },
        rotors=range(first, first + 4),
        present=present[None, :],
    )


def _dataflash_esc(
    rows: Sequence[tuple[int, int, float, float, float, float]],
) -> dict[str, npt.NDArray[np.generic]]:
    """Long esc rows of DataFlash ``ESC`` messages: (t_ns, rotor, rpm, V, A, °C) each.

    One message is one rotor's sample, already the long layout: columns, no change of layout.
    """
    values = np.array([r[2:] for r in rows], dtype=np.float64).reshape(len(rows), 4)
    return {
        "t": np.array([r[0] for r in rows], dtype=np.int64),
        "rotor": np.array([r[1] for r in rows], dtype=np.int64),
        "speed": rpm_to_rad_s(values[:, 0]),
        "voltage": values[:, 1],
        "current": values[:, 2],
        "temperature": values[:, 3],
    }


def _rc_table(t_ns: np.ndarray, pwm: np.ndarray) -> pd.DataFrame:
    frame = pd.DataFrame({"t_ns": t_ns.astype(np.int64)})
    used = [k for k in range(pwm.shape[1]) if np.any(pwm[:, k] > 0)]
    for k in used:
        frame[f"ch_{k + 1}"] = pwm[:, k].astype(np.float64)
    return frame


# --------------------------------------------------------------------------- tlog


def _fill_from_log_time(
    recv_ns: np.ndarray, pair_recv_ns: np.ndarray, pair_fc_ns: np.ndarray
) -> np.ndarray:
    """Flight-controller ns for recorder stamps: last stamped message + recorder time since."""
    order = np.argsort(pair_recv_ns, kind="mergesort")
    pr, pf = pair_recv_ns[order], pair_fc_ns[order]
    j = np.clip(np.searchsorted(pr, recv_ns, side="right") - 1, 0, len(pr) - 1)
    return np.asarray(pf[j] + (recv_ns - pr[j]), dtype=np.int64)


def read_tlog(path: Path, provenance: Provenance) -> dict[str, pd.DataFrame]:
    """Tables (``t_ns`` on the flight-controller clock) from a MAVLink .tlog; see module doc."""
    path = Path(path)
    mavutil = _ensure_mavlink2_dialect()
    try:
        conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    except OSError as exc:
        raise LogFormatError(path, f"cannot be opened ({exc.strerror})") from exc

    counts: Counter[str] = Counter()
    rows: dict[str, list[tuple[Any, ...]]] = defaultdict(list)
    # (recorder ns, flight-controller ns) of stamped messages, for messages without a stamp.
    pairs: list[tuple[int, int]] = []
    bad_recorder_stamps = 0
    try:
        while True:
            try:
                msg = conn.recv_msg()
            except Exception as exc:  # pymavlink raises bare Exception/struct.error on bad bytes
                raise _parser_error(path, exc) from exc
            if msg is None:
                break
            kind = msg.get_type()
            counts[kind] += 1
            if kind == "BAD_DATA":
                continue
            recv_ns = _stamp(round(msg._timestamp * 1e6), _NS_PER_US)
            if recv_ns == NO_STAMP:
                bad_recorder_stamps += 1
                continue
            if msg.get_srcSystem() == _GCS_SYSTEM and kind != "TIMESYNC":
                continue
            fc_ns = _tlog_row(kind, msg, recv_ns, rows)
            if fc_ns is not None and fc_ns > 0:
                pairs.append((recv_ns, fc_ns))
    finally:
        conn.close()

    decoded = sum(n for k, n in counts.items() if k != "BAD_DATA")
    if decoded == 0:
        raise LogFormatError(path, "no MAVLink message could be decoded (not a tlog or truncated)")
    if counts["BAD_DATA"]:
        provenance.count("tlog.bad_data", counts["BAD_DATA"])
        provenance.warn(f"{path.name}: {counts['BAD_DATA']} undecodable MAVLink frames skipped")
    if bad_recorder_stamps:
        provenance.count("tlog.bad_recorder_stamps", bad_recorder_stamps)
        provenance.warn(
            f"{path.name}: {bad_recorder_stamps} records with an out-of-range recorder stamp "
            "skipped"
        )
    for kind, n in counts.items():
        if kind != "BAD_DATA":
            provenance.message_counts[kind] = provenance.message_counts.get(kind, 0) + n
    return _tlog_tables(path, rows, pairs, provenance)


def _tlog_row(
    kind: str, msg: Any, recv_ns: int, rows: dict[str, list[tuple[Any, ...]]]
) -> int | None:
    """Append the row of one message; return its flight-controller ns when it has a stamp."""
    if kind == "HIGHRES_IMU" or kind in ("SCALED_IMU", "RAW_IMU", "SCALED_IMU2", "SCALED_IMU3"):
        if kind == "HIGHRES_IMU" or kind == "RAW_IMU":
            t = _stamp(msg.time_usec, _NS_PER_US)
        else:
            t = _stamp(msg.time_boot_ms, _NS_PER_MS)
        rows[kind].append(
            (t, recv_ns, msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro)
        )
        return t
    if kind == "ATT_POS_MOCAP":
        t = _stamp(msg.time_usec, _NS_PER_US)
        rows[kind].append((t, recv_ns, msg.x, msg.y, msg.z, *msg.q))
        return t
    if kind == "VISION_POSITION_ESTIMATE":
        t = _stamp(msg.usec, _NS_PER_US)
        rows[kind].append((t, recv_ns, msg.x, msg.y, msg.z, msg.roll, msg.pitch, msg.yaw))
        return t
    if kind == "ATTITUDE_QUATERNION":
        t = _stamp(msg.time_boot_ms, _NS_PER_MS)
        rows[kind].append(
            (
                t,
                recv_ns,
                msg.q1,
                msg.q2,
                msg.q3,
                msg.q4,
                msg.rollspeed,
                msg.pitchspeed,
                msg.yawspeed,
            )
        )
        return t
    if kind == "ATTITUDE":
        t = _stamp(msg.time_boot_ms, _NS_PER_MS)
        rows[kind].append(
            (t, recv_ns, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        )
        return t
    if kind == "LOCAL_POSITION_NED":
        t = _stamp(msg.time_boot_ms, _NS_PER_MS)
        rows[kind].append((t, recv_ns, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))
        return t
    if kind in _ESC_TYPES:
        rows[kind].append(
            (
                recv_ns,
                tuple(msg.rpm),
                tuple(msg.voltage),
                tuple(msg.current),
                tuple(msg.temperature),
                tuple(msg.count),
            )
        )
        return None
    if kind == "SERVO_OUTPUT_RAW":
        if int(msg.port) == 0:
            t = _stamp(msg.time_usec, _NS_PER_US)
            rows[kind].append((t, recv_ns, *(getattr(msg, f"servo{k}_raw") for k in range(1, 17))))
            return t
        return None
    if kind == "TIMESYNC":
        rows[kind].append((recv_ns, int(msg.tc1), int(msg.ts1)))
        return None
    return None


def _stamps(
    kind: str, block: np.ndarray, pairs: np.ndarray, provenance: Provenance, table: str
) -> np.ndarray:
    """Own stamps of rows (column 0), zero or out-of-range ones replaced from recorder time."""
    t = block[:, 0].astype(np.int64)
    wild = int(np.count_nonzero(t == NO_STAMP))
    if wild:
        provenance.count(f"{table}.stamp_out_of_range", wild)
        provenance.warn(f"{table}: {wild} {kind} stamps out of range, taken as missing")
    zero = t <= 0
    if np.any(zero):
        if len(pairs):
            t[zero] = _fill_from_log_time(block[zero, 1].astype(np.int64), pairs[:, 0], pairs[:, 1])
        else:
            t[zero] = block[zero, 1].astype(np.int64)
        n = int(np.count_nonzero(zero))
        provenance.count(f"{table}.stamp_from_log_time", n)
        provenance.warn(f"{table}: {n} {kind} samples without a stamp placed at log time")
    return t


def _tlog_tables(
    path: Path,
    rows: dict[str, list[tuple[Any, ...]]],
    pair_list: list[tuple[int, int]],
    provenance: Provenance,
) -> dict[str, pd.DataFrame]:
    pairs = np.array(pair_list, dtype=np.int64).reshape(-1, 2)
    tables: dict[str, pd.DataFrame] = {}

    imu_kind = next((k for k in _IMU_PRIORITY if rows.get(k)), None)
    if imu_kind is not None:
        block = np.array([r[2:] for r in rows[imu_kind]], dtype=np.float64)
        ints = np.array([r[:2] for r in rows[imu_kind]], dtype=np.int64)
        t = _stamps(imu_kind, ints, pairs, provenance, "imu")
        acc, gyro = block[:, 0:3], block[:, 3:6]
        if imu_kind != "HIGHRES_IMU":
            acc = acc * MG_TO_M_S2
            gyro = gyro * MRAD_TO_RAD
        tables["imu"] = _imu_table(t, acc, gyro)
        provenance.metadata[f"{path.name}.imu_source"] = imu_kind

    pose_kind = next((k for k in _POSE_PRIORITY if rows.get(k)), None)
    if pose_kind is not None:
        block = np.array([r[2:] for r in rows[pose_kind]], dtype=np.float64)
        ints = np.array([r[:2] for r in rows[pose_kind]], dtype=np.int64)
        t = _stamps(pose_kind, ints, pairs, provenance, "pose")
        if pose_kind == "ATT_POS_MOCAP":
            # Checked before the frame conversion, which would normalise without a count.
            q = checked_quaternions("pose", block[:, 3:7], provenance, path.name)
        else:
            q = q_wxyz_from_euler_ned(block[:, 3], block[:, 4], block[:, 5])
        tables["pose"] = _pose_table(t, block[:, 0:3], q)
        provenance.metadata[f"{path.name}.pose_source"] = pose_kind

    position = None
    if rows.get("LOCAL_POSITION_NED"):
        block = np.array([r[2:] for r in rows["LOCAL_POSITION_NED"]], dtype=np.float64)
        ints = np.array([r[:2] for r in rows["LOCAL_POSITION_NED"]], dtype=np.int64)
        position = pd.DataFrame(block, columns=["x", "y", "z", "vx", "vy", "vz"])
        position.insert(0, "t_ns", ints[:, 0])
    att_kind = next((k for k in _ATT_PRIORITY if rows.get(k)), None)
    if att_kind is not None:
        block = np.array([r[2:] for r in rows[att_kind]], dtype=np.float64)
        ints = np.array([r[:2] for r in rows[att_kind]], dtype=np.int64)
        t = _stamps(att_kind, ints, pairs, provenance, "state")
        if att_kind == "ATTITUDE_QUATERNION":
            q = checked_quaternions("state", block[:, 0:4], provenance, path.name)
            w = block[:, 4:7]
        else:
            q, w = q_wxyz_from_euler_ned(block[:, 0], block[:, 1], block[:, 2]), block[:, 3:6]
        tables["state"] = _state_table(t, q, w, position)
        provenance.metadata[f"{path.name}.state_source"] = att_kind

    esc_parts: list[dict[str, npt.NDArray[np.generic]]] = []
    for kind, first in zip(_ESC_TYPES, (1, 5), strict=True):
        entries = rows.get(kind, [])
        if not entries:
            continue
        recv = np.array([e[0] for e in entries], dtype=np.int64)
        t = _fill_from_log_time(recv, pairs[:, 0], pairs[:, 1]) if len(pairs) else recv
        provenance.count("esc.stamp_from_log_time", len(entries))
        part = _tlog_esc(entries, t, first)
        if len(part["t"]):  # a _5_TO_8 kind of padding only holds no ESC
            esc_parts.append(part)
    if esc_parts:
        tables["esc"] = _esc_table(*esc_parts)

    if rows.get("SERVO_OUTPUT_RAW"):
        ints = np.array([r[:2] for r in rows["SERVO_OUTPUT_RAW"]], dtype=np.int64)
        pwm = np.array([r[2:] for r in rows["SERVO_OUTPUT_RAW"]], dtype=np.float64)
        tables["rc_out"] = _rc_table(
            _stamps("SERVO_OUTPUT_RAW", ints, pairs, provenance, "rc_out"), pwm
        )

    if rows.get("TIMESYNC"):
        sync = np.array(rows["TIMESYNC"], dtype=np.int64)
        tables["timesync"] = pd.DataFrame(
            {"t_ns": sync[:, 0], "tc1": sync[:, 1], "ts1": sync[:, 2]}
        )
    return tables


# --------------------------------------------------------------------------- DataFlash


def _df_time_ns(fields: dict[str, Any]) -> int:
    """Message time in ns from a DataFlash message's TimeUS (newer) or TimeMS (older) field."""
    if "TimeUS" in fields:
        return _stamp(fields["TimeUS"], _NS_PER_US)
    if "TimeMS" in fields:
        return _stamp(fields["TimeMS"], _NS_PER_MS)
    return 0


def read_dataflash(path: Path, provenance: Provenance) -> dict[str, pd.DataFrame]:
    """Tables (``t_ns`` on the flight-controller clock) from an ArduPilot DataFlash .bin."""
    path = Path(path)
    from pymavlink import DFReader

    try:
        reader = DFReader.DFReader_binary(str(path), zero_time_base=False)
    except OSError as exc:
        raise LogFormatError(path, f"cannot be opened ({exc.strerror})") from exc
    except Exception as exc:  # DFReader raises bare Exception (e.g. a damaged FMT record)
        raise _parser_error(path, exc) from exc
    names: dict[int, str] = {i: f.name for i, f in reader.formats.items()}
    counts = {names[i]: int(c) for i, c in enumerate(reader.counts) if c and i in names}
    if not any(n != "FMT" and n != "FMTU" for n in counts):
        raise LogFormatError(path, "DataFlash log holds no data messages (empty or truncated)")
    for name, n in counts.items():
        provenance.message_counts[name] = provenance.message_counts.get(name, 0) + n

    wanted = [
        n
        for n in counts
        if n in ("IMU", "ATT", "VISP", "VISO", "RCOU", "ESC")
        or (n.startswith("ESC") and n[3:].isdigit())
    ]
    rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
    if wanted:
        while True:
            try:
                msg = reader.recv_match(type=wanted)
                fields = None if msg is None else msg.to_dict()
            except Exception as exc:  # DFReader's parsing raises bare Exception on bad bytes
                raise _parser_error(path, exc) from exc
            if msg is None or fields is None:
                break
            rows[msg.get_type()].append(fields)
    tables = _dataflash_tables(path, rows, provenance)
    return {name: drop_unstamped(name, f, provenance, path.name) for name, f in tables.items()}


def _number(value: Any) -> float:
    """A DataFlash field as float; NaN when a damaged FMT record made it text or bytes."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def _column(entries: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([_number(e.get(key, np.nan)) for e in entries], dtype=np.float64)


def _dataflash_tables(
    path: Path, rows: dict[str, list[dict[str, Any]]], provenance: Provenance
) -> dict[str, pd.DataFrame]:
    tables: dict[str, pd.DataFrame] = {}
    imu = [e for e in rows.get("IMU", []) if _number(e.get("I", 0)) == 0]
    if imu:
        t = np.array([_df_time_ns(e) for e in imu], dtype=np.int64)
        acc = np.stack([_column(imu, k) for k in ("AccX", "AccY", "AccZ")], axis=1)
        gyro = np.stack([_column(imu, k) for k in ("GyrX", "GyrY", "GyrZ")], axis=1)
        tables["imu"] = _imu_table(t, acc, gyro)

    visp = rows.get("VISP", [])
    if visp:
        t = np.array([_df_time_ns(e) for e in visp], dtype=np.int64)
        p = np.stack([_column(visp, k) for k in ("PX", "PY", "PZ")], axis=1)
        q = q_wxyz_from_euler_ned(*(np.radians(_column(visp, k)) for k in ("Roll", "Pitch", "Yaw")))
        tables["pose"] = _pose_table(t, p, q)
    elif rows.get("VISO"):
        provenance.warn(
            f"{path.name}: VISO holds odometry increments, not a pose; no pose table from it"
        )

    att = rows.get("ATT", [])
    if att:
        t = np.array([_df_time_ns(e) for e in att], dtype=np.int64)
        q = q_wxyz_from_euler_ned(*(np.radians(_column(att, k)) for k in ("Roll", "Pitch", "Yaw")))
        tables["state"] = _state_table(t, q, np.full((len(att), 3), np.nan), None)

    esc_rows: list[tuple[int, int, float, float, float, float]] = []
    bad_instance = 0
    for kind, entries in rows.items():
        if kind == "ESC" or (kind.startswith("ESC") and kind[3:].isdigit()):
            for e in entries:
                instance = _number(e.get("Instance", 0)) if kind == "ESC" else int(kind[3:]) - 1
                if not (0 <= instance < 256 and instance == int(instance)):
                    bad_instance += 1  # NaN or a fraction: a damaged FMT record
                    continue
                esc_rows.append(
                    (
                        _df_time_ns(e),
                        int(instance) + 1,
                        _number(e.get("RPM", np.nan)),
                        _number(e.get("Volt", np.nan)),
                        _number(e.get("Curr", np.nan)),
                        _number(e.get("Temp", np.nan)),
                    )
                )
    if bad_instance:
        provenance.count("esc.bad_instance", bad_instance)
        provenance.warn(
            f"{path.name}: {bad_instance} ESC messages without a valid instance skipped"
        )
    if esc_rows:
        tables["esc"] = _esc_table(_dataflash_esc(esc_rows))

    rcou = rows.get("RCOU", [])
    if rcou:
        t = np.array([_df_time_ns(e) for e in rcou], dtype=np.int64)
        keys = sorted(
            {k for e in rcou for k in e if k[:1] == "C" and k.lstrip("Ch").isdigit()},
            key=lambda k: int(k.lstrip("Ch")),
        )
        pwm = np.stack([_column(rcou, k) for k in keys], axis=1)
        frame = pd.DataFrame({"t_ns": t})
        for k in keys:
            frame[f"ch_{int(k.lstrip('Ch'))}"] = pwm[:, keys.index(k)]
        tables["rc_out"] = frame
    return tables


READERS: dict[str, Callable[[Path, Provenance], dict[str, pd.DataFrame]]] = {
    "tlog": read_tlog,
    "dataflash": read_dataflash,
}
