"""Read PX4 ULog files via pyulog into tables with ``t_ns`` on the flight-controller clock.

PX4 uses NED (world) and FRD (body); everything is converted to ENU/FLU (see
``fahex_analysis.frames``). Sample times are ``timestamp_sample`` when the topic has it,
else ``timestamp`` (µs since boot).

- ``imu``: ``sensor_combined`` (gyro_rad, accelerometer_m_s2);
- ``state``: ``vehicle_odometry``, else ``vehicle_local_position`` + ``vehicle_attitude``
  (+ ``vehicle_angular_velocity``) joined as-of onto the attitude stamps;
- ``pose``: motion capture, ``vehicle_mocap_odometry`` or ``vehicle_visual_odometry`` — never the
  EKF's own estimate (a log without external vision has no pose);
- ``esc``: ``esc_status`` (``esc[i].esc_rpm`` RPM → rad/s, for ``i < esc_count``).

A sample whose stamp cannot be a time (beyond ``MAX_STAMP_NS``, a flipped high bit) is dropped and
counted as ``<table>.stamp_out_of_range``; whatever pyulog raises on a file it cannot parse is a
LogFormatError naming the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.errors import LogFormatError
from fahex_analysis.esc_layout import esc_long, esc_sorted
from fahex_analysis.flightlog import Provenance
from fahex_analysis.frames import enu_from_ned, flu_from_frd, q_enu_flu_from_ned_frd
from fahex_analysis.ingest.timeline import (
    NO_STAMP,
    checked_quaternions,
    drop_unstamped,
    stamps_ns,
)
from fahex_analysis.schema import READER_TIME, reader_frame
from fahex_analysis.units import rpm_to_rad_s

TOPICS = (
    "sensor_combined",
    "vehicle_odometry",
    "vehicle_local_position",
    "vehicle_attitude",
    "vehicle_angular_velocity",
    "vehicle_mocap_odometry",
    "vehicle_visual_odometry",
    "esc_status",
)
# vehicle_odometry.velocity_frame (PX4 ≥ 1.14): 1 NED, 2 FRD (world-aligned), 3 body FRD.
_VELOCITY_FRAME_BODY_FRD = 3
_AS_OF_TOLERANCE_NS = 100_000_000


def _time_ns(data: dict[str, np.ndarray]) -> np.ndarray:
    """Sample stamps in int64 ns (µs uint64 in the log); ``NO_STAMP`` where out of range."""
    stamps = data.get("timestamp_sample")
    if stamps is None or not np.any(stamps):
        stamps = data["timestamp"]
    return stamps_ns(stamps, 1000)


def _vec(data: dict[str, np.ndarray], *names: str) -> np.ndarray | None:
    """Stack the first complete set of fields named like ``name[i]`` or explicit names."""
    if all(n in data for n in names):
        return np.stack([np.asarray(data[n], dtype=np.float64) for n in names], axis=1)
    return None


def _array(data: dict[str, np.ndarray], base: str, n: int) -> np.ndarray | None:
    return _vec(data, *(f"{base}[{i}]" for i in range(n)))


def _imu(data: dict[str, np.ndarray]) -> pd.DataFrame | None:
    acc_frd, gyro_frd = _array(data, "accelerometer_m_s2", 3), _array(data, "gyro_rad", 3)
    if acc_frd is None or gyro_frd is None:
        return None
    acc, gyro = flu_from_frd(acc_frd), flu_from_frd(gyro_frd)
    return pd.DataFrame(
        {
            "t_ns": _time_ns(data),
            "ax": acc[:, 0],
            "ay": acc[:, 1],
            "az": acc[:, 2],
            "gx": gyro[:, 0],
            "gy": gyro[:, 1],
            "gz": gyro[:, 2],
        }
    )


def _odometry(
    data: dict[str, np.ndarray],
    table: str = "state",
    provenance: Provenance | None = None,
    source: str = "",
) -> dict[str, np.ndarray] | None:
    """Position, velocity (world NED), quaternion (NED/FRD), rates (FRD) of an odometry topic.

    The quaternions are checked (``table``'s counters in ``provenance``) before anything
    rotates by them.
    """
    p = _array(data, "position", 3)
    if p is None:
        p = _vec(data, "x", "y", "z")  # PX4 < 1.14 layout
    q = _array(data, "q", 4)
    if p is None or q is None:
        return None
    q = checked_quaternions(table, q, provenance or Provenance(), source)
    v = _array(data, "velocity", 3)
    if v is None:
        v = _vec(data, "vx", "vy", "vz")
    w = _array(data, "angular_velocity", 3)
    if w is None:
        w = _vec(data, "rollspeed", "pitchspeed", "yawspeed")
    n = len(p)
    v = np.full((n, 3), np.nan) if v is None else v
    w = np.full((n, 3), np.nan) if w is None else w
    frame = data.get("velocity_frame")
    if frame is not None:
        body = np.asarray(frame) == _VELOCITY_FRAME_BODY_FRD
        if np.any(body):
            from scipy.spatial.transform import Rotation

            finite = body & np.all(np.isfinite(q), axis=1)
            v[finite] = Rotation.from_quat(q[finite], scalar_first=True).apply(v[finite])
    return {"p": p, "v": v, "q": q, "w": w}


def _state_frame(
    t_ns: np.ndarray, p: np.ndarray, v: np.ndarray, q: np.ndarray, w: np.ndarray
) -> pd.DataFrame:
    pe, ve = enu_from_ned(p), enu_from_ned(v)
    qe, wf = q_enu_flu_from_ned_frd(q), flu_from_frd(w)
    return pd.DataFrame(
        {
            "t_ns": t_ns,
            "x": pe[:, 0],
            "y": pe[:, 1],
            "z": pe[:, 2],
            "vx": ve[:, 0],
            "vy": ve[:, 1],
            "vz": ve[:, 2],
            "qw": qe[:, 0],
            "qx": qe[:, 1],
            "qy": qe[:, 2],
            "qz": qe[:, 3],
            "wx": wf[:, 0],
            "wy": wf[:, 1],
            "wz": wf[:, 2],
        }
    )


def _as_of(t_ns: np.ndarray, source_t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Nearest-in-time rows of ``values`` at ``t_ns`` (NaN farther than 100 ms)."""
    left = pd.DataFrame({"t_ns": t_ns, "_row": np.arange(len(t_ns))}).sort_values("t_ns")
    cols = [f"c{i}" for i in range(values.shape[1])]
    right = pd.DataFrame(values, columns=cols)
    right.insert(0, "t_ns", source_t_ns)
    right = right[right["t_ns"] != NO_STAMP].sort_values("t_ns", kind="mergesort")
    joined = pd.merge_asof(
        left, right, on="t_ns", direction="nearest", tolerance=_AS_OF_TOLERANCE_NS
    ).sort_values("_row")
    return joined[cols].to_numpy(np.float64)


def _esc(data: Mapping[str, npt.NDArray[np.generic]]) -> pd.DataFrame | None:
    """The esc table of ``esc_status``: ``esc[i]`` is rotor i + 1, a sample where i < esc_count.

    None when the topic reports no ESC. The (messages, ESCs) blocks become long rows through
    ``esc_layout.esc_long`` (the one wide → long function), columns as ``schema`` declares them.
    """
    t_ns = stamps_ns(data["timestamp"], 1000)
    count = np.asarray(data.get("esc_count", np.zeros(len(t_ns))), dtype=np.int64)
    n_max = int(count.max()) if len(count) else 0
    n = 0  # ESC slots the log holds, up to the largest count (esc[0..7] in PX4's message)
    while n < n_max and f"esc[{n}].esc_rpm" in data:
        n += 1
    if n == 0:
        return None

    def block(field: str) -> npt.NDArray[np.float64]:
        # A field missing from a damaged format section is NaN for every sample, not a crash.
        missing = np.full(len(t_ns), np.nan)
        return np.column_stack(
            [np.asarray(data.get(f"esc[{i}].{field}", missing), np.float64) for i in range(n)]
        )

    long = esc_long(
        t_ns,
        {
            "speed": rpm_to_rad_s(block("esc_rpm")),
            "voltage": block("esc_voltage"),
            "current": block("esc_current"),
            "temperature": block("esc_temperature"),
        },
        rotors=range(1, n + 1),
        present=count[:, None] > np.arange(n)[None, :],
    )
    rows = esc_sorted(long)
    return reader_frame("esc", {READER_TIME: rows.pop("t"), **rows})


def read_ulog(path: Path, provenance: Provenance) -> dict[str, pd.DataFrame]:
    """Tables (``t_ns`` on the flight-controller clock) from a PX4 ULog; see module doc."""
    path = Path(path)
    from pyulog import ULog

    try:
        ulog = ULog(str(path), list(TOPICS))
    except Exception as exc:  # pyulog raises bare Exception/struct.error on corrupt files
        raise LogFormatError(path, f"not a readable ULog ({type(exc).__name__}: {exc})") from exc
    topics: dict[str, dict[str, npt.NDArray[np.generic]]] = {}
    for d in ulog.data_list:
        key = d.name if d.multi_id == 0 else f"{d.name}.{d.multi_id}"
        provenance.message_counts[key] = provenance.message_counts.get(key, 0) + len(
            d.data["timestamp"]
        )
        if d.multi_id == 0:
            topics[d.name] = d.data
    if not topics:
        raise LogFormatError(
            path, f"ULog holds none of the topics ingest reads ({', '.join(TOPICS)})"
        )
    if ulog.file_corruption:
        provenance.warn(f"{path.name}: pyulog reports a corrupt section; data after it may be lost")
        provenance.count("ulog.corrupt", 1)

    tables: dict[str, pd.DataFrame] = {}
    imu = _imu(topics["sensor_combined"]) if "sensor_combined" in topics else None
    if imu is not None:
        tables["imu"] = imu

    odo = topics.get("vehicle_odometry")
    parsed = _odometry(odo, "state", provenance, path.name) if odo is not None else None
    if parsed is not None and odo is not None:
        tables["state"] = _state_frame(
            _time_ns(odo), parsed["p"], parsed["v"], parsed["q"], parsed["w"]
        )
    elif "vehicle_attitude" in topics:
        att = topics["vehicle_attitude"]
        t_ns = _time_ns(att)
        q = _array(att, "q", 4)
        if q is None:  # PX4 always logs q[0..3]; a damaged format section may not
            raise LogFormatError(path, "vehicle_attitude has no q[0..3] fields")
        q = checked_quaternions("state", q, provenance, path.name)
        n = len(t_ns)
        p = v = np.full((n, 3), np.nan)
        w = np.full((n, 3), np.nan)
        lpos = topics.get("vehicle_local_position")
        if lpos is not None:
            pv = _vec(lpos, "x", "y", "z", "vx", "vy", "vz")
            if pv is not None:
                joined = _as_of(t_ns, _time_ns(lpos), pv)
                p, v = joined[:, :3], joined[:, 3:]
        rates = topics.get("vehicle_angular_velocity")
        if rates is not None:
            xyz = _array(rates, "xyz", 3)
            if xyz is not None:
                w = _as_of(t_ns, _time_ns(rates), xyz)
        tables["state"] = _state_frame(t_ns, p, v, q, w)

    for name in ("vehicle_mocap_odometry", "vehicle_visual_odometry"):
        data = topics.get(name)
        mocap = _odometry(data, "pose", provenance, path.name) if data is not None else None
        if mocap is not None and data is not None:
            pe = enu_from_ned(mocap["p"])
            qe = q_enu_flu_from_ned_frd(mocap["q"])
            tables["pose"] = pd.DataFrame(
                {
                    "t_ns": _time_ns(data),
                    "x": pe[:, 0],
                    "y": pe[:, 1],
                    "z": pe[:, 2],
                    "qw": qe[:, 0],
                    "qx": qe[:, 1],
                    "qy": qe[:, 2],
                    "qz": qe[:, 3],
                }
            )
            break

    if "esc_status" in topics:
        esc = _esc(topics["esc_status"])
        if esc is not None and len(esc):
            tables["esc"] = esc
    return {name: drop_unstamped(name, f, provenance, path.name) for name, f in tables.items()}
