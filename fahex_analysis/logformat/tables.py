"""The one mapping between tidy-table columns and ROS message fields, both directions.

Messages are handled as *field columns*: a mapping from dotted field path (``pose.position.x``, the
names of ``cdr.FixedLayout`` dtypes) to an array with one entry per message. The bulk CDR decoder
yields that directly, and per-message decoders flatten into the same shape, so every reader and
the writer share these conversions.

Conventions (``docs/platform.md#frames``): quaternions scalar first in tables; Odometry twist is in
the child (body) frame while the ``state`` table's vx, vy, vz are world frame, so linear velocity is
rotated with the message's own orientation; angular rates are body rates in both.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from fahex_analysis.columns import Columns
from fahex_analysis.esc_layout import esc_long, esc_wide
from fahex_analysis.flightlog import TABLE_COLUMNS
from fahex_analysis.frames import enu_from_ned, flu_from_frd, q_enu_flu_from_ned_frd
from fahex_analysis.quaternion import quat_rotate, quat_rotate_inverse
from fahex_analysis.units import rad_s_to_rpm, rpm_to_rad_s

if TYPE_CHECKING:  # the writer's direction takes DataFrames; readers never import pandas
    import pandas as pd

FieldColumns = Mapping[str, npt.NDArray[np.generic]]

N_ROTORS = 6


def rpm_from_rad_s(speed: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Rotor speed rad/s -> rpm as the EscTelemetry message stores it (float32)."""
    return rad_s_to_rpm(speed).astype(np.float32)


# The reader's conversion is the simulator's: one formula, so logged speeds round-trip exactly.
rad_s_from_rpm = rpm_to_rad_s


# Header frame ids the lab's recorder and the simulator write (child frame for Odometry).
FRAME_IDS: dict[str, dict[str, str]] = {
    "pose": {"header.frame_id": "world"},
    "imu": {"header.frame_id": "fahex/imu"},
    "esc": {"header.frame_id": "fahex/base_link"},
    "state": {"header.frame_id": "world", "child_frame_id": "fahex/base_link"},
    "setpoint": {"header.frame_id": "world"},
    "controller": {"header.frame_id": "fahex/base_link"},
    "events": {"header.frame_id": ""},
    "sim_state": {"header.frame_id": "world", "child_frame_id": "fahex/base_link"},
    "sim_wrench": {"header.frame_id": "fahex/base_link"},
}

_XYZ = ("x", "y", "z")
_WXYZ = ("w", "x", "y", "z")
# ControllerState vector fields -> table column names, in field order.
_CONTROLLER_VECTORS: tuple[tuple[str, list[str]], ...] = (
    ("p_ref", [f"p_ref_{a}" for a in _XYZ]),
    ("v_ref", [f"v_ref_{a}" for a in _XYZ]),
    ("a_ref", [f"a_ref_{a}" for a in _XYZ]),
    ("q_ref", [f"q_ref_{a}" for a in _WXYZ]),
    ("w_ref", [f"w_ref_{a}" for a in _XYZ]),
    ("dw_ref", [f"dw_ref_{a}" for a in _XYZ]),
    ("nu", [f"nu_{i}" for i in range(1, 7)]),
    ("u", [f"u_{i}" for i in range(1, 7)]),
    ("w_cmd", [f"w_cmd_{i}" for i in range(1, 7)]),
    ("injected_noise", [f"noise_{i}" for i in range(1, 7)]),
    ("y_dot0", [f"y_dot0_{i}" for i in range(1, 7)]),
    ("u0", [f"u0_{i}" for i in range(1, 7)]),
)


def table_columns_ns(name: str) -> list[str]:
    """Columns of table ``name`` as readers return it: ``t_ns`` (int64 ns) in place of ``t``."""
    return ["t_ns", *TABLE_COLUMNS[name][1:]]


def empty_table_ns(name: str) -> Columns:
    """An empty reader-side table: ``t_ns`` int64, the other columns float64."""
    data: dict[str, npt.NDArray[np.generic]] = {"t_ns": np.zeros(0, np.int64)}
    for col in TABLE_COLUMNS[name][1:]:
        data[col] = np.zeros(0, np.float64)
    return Columns(data, n=0)


# --------------------------------------------------------------------------------------------
# Messages -> tables


def stamps_ns(fields: FieldColumns) -> npt.NDArray[np.int64]:
    """Header stamps in int64 nanoseconds."""
    sec = np.asarray(fields["header.stamp.sec"], dtype=np.int64)
    nsec = np.asarray(fields["header.stamp.nanosec"], dtype=np.int64)
    return sec * 1_000_000_000 + nsec


def _f64(fields: FieldColumns, path: str) -> npt.NDArray[np.float64]:
    return np.asarray(fields[path], dtype=np.float64)


def _quat_wxyz(fields: FieldColumns, prefix: str) -> dict[str, npt.NDArray[np.float64]]:
    return {f"q{a}": _f64(fields, f"{prefix}.{a}") for a in _WXYZ}


def _vec(
    fields: FieldColumns, prefix: str, names: tuple[str, ...]
) -> dict[str, npt.NDArray[np.float64]]:
    return {n: _f64(fields, f"{prefix}.{a}") for n, a in zip(names, _XYZ, strict=True)}


def _unit_quaternions(
    q: Mapping[str, npt.NDArray[np.float64]],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Unit (N, 4) wxyz rows from scalar-first columns; a zero/non-finite row becomes identity."""
    wxyz = np.column_stack([q["qw"], q["qx"], q["qy"], q["qz"]]).astype(np.float64, copy=False)
    norm = np.linalg.norm(wxyz, axis=1) if len(wxyz) else np.zeros(0)
    valid = np.isfinite(norm) & (norm > 0)
    wxyz[~valid] = (1.0, 0.0, 0.0, 0.0)
    norm[~valid] = 1.0
    # Normalised as scipy's Rotation.from_quat would: the values agree with it to ~1e-16.
    return wxyz / norm[:, None], valid


def _rotate(
    q: Mapping[str, npt.NDArray[np.float64]], v: npt.NDArray[np.float64], inverse: bool
) -> npt.NDArray[np.float64]:
    """Apply R(q) (body -> world) or its inverse to rows of ``v``; NaN where q is invalid.

    The project's quaternion code, not scipy's Rotation: importing scipy.spatial costs ingest
    ~0.3 s of start-up, and the results agree to round-off (tests/test_ingest_speed.py).
    """
    if len(v) == 0:
        return v.reshape(0, 3)
    unit, valid = _unit_quaternions(q)
    vv = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    out = quat_rotate_inverse(unit, vv) if inverse else quat_rotate(unit, vv)
    out[~valid] = np.nan
    return out.reshape(-1, 3)


def _frame(t_ns: npt.NDArray[np.int64], cols: dict[str, npt.ArrayLike], name: str) -> Columns:
    """The reader-side table ``name``: its canonical columns, NaN where ``cols`` lacks one."""
    stamps = np.asarray(t_ns, dtype=np.int64)
    data: dict[str, npt.ArrayLike] = {"t_ns": stamps}
    for column in table_columns_ns(name)[1:]:
        data[column] = cols[column] if column in cols else np.full(len(stamps), np.nan)
    return Columns(data, n=len(stamps))


def pose_from_pose_stamped(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """pose/setpoint table from geometry_msgs/PoseStamped field columns."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "pose.position", _XYZ)}
    cols.update(_quat_wxyz(fields, "pose.orientation"))
    return _frame(t_ns, cols, name)


def pose_from_transform_stamped(
    fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str
) -> Columns:
    """pose table from geometry_msgs/TransformStamped field columns."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "transform.translation", _XYZ)}
    cols.update(_quat_wxyz(fields, "transform.rotation"))
    return _frame(t_ns, cols, name)


def pose_from_odometry(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """pose table from nav_msgs/Odometry field columns (pose part only)."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "pose.pose.position", _XYZ)}
    cols.update(_quat_wxyz(fields, "pose.pose.orientation"))
    return _frame(t_ns, cols, name)


def state_from_odometry(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """state/sim_state table from nav_msgs/Odometry; twist.linear rotated body -> world."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "pose.pose.position", _XYZ)}
    q = _quat_wxyz(fields, "pose.pose.orientation")
    v_body = np.column_stack([_f64(fields, f"twist.twist.linear.{a}") for a in _XYZ])
    v_world = _rotate(q, v_body, inverse=False)
    cols.update({f"v{a}": v_world[:, i] for i, a in enumerate(_XYZ)})
    cols.update(q)
    cols.update(_vec(fields, "twist.twist.angular", ("wx", "wy", "wz")))
    return _frame(t_ns, cols, name)


def imu_from_imu(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """imu table from sensor_msgs/Imu (specific force and body rates)."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "linear_acceleration", ("ax", "ay", "az"))}
    cols.update(_vec(fields, "angular_velocity", ("gx", "gy", "gz")))
    return _frame(t_ns, cols, name)


def _esc_frame(
    t_ns: npt.NDArray[np.int64],
    block: Callable[[str], npt.NDArray[np.float64]],
    prefix: str,
    name: str,
) -> Columns:
    """Long esc table from (messages, 6) blocks: <prefix>rpm, voltage, current, temperature."""
    long = esc_long(
        np.asarray(t_ns, dtype=np.int64),
        {
            "speed": rad_s_from_rpm(block(f"{prefix}rpm")),
            "voltage": block(f"{prefix}voltage"),
            "current": block(f"{prefix}current"),
            "temperature": block(f"{prefix}temperature"),
        },
    )
    return _frame(np.asarray(long.pop("t"), dtype=np.int64), dict(long), name)


def esc_from_esc_telemetry(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """Long-form esc table (rotor 1..6 per message) from fahex_msgs/EscTelemetry; rpm -> rad/s."""
    n = len(t_ns)

    def block(path: str) -> npt.NDArray[np.float64]:
        return np.asarray(fields[path], dtype=np.float64).reshape(n, N_ROTORS)

    return _esc_frame(t_ns, block, "", name)


def controller_from_controller_state(
    fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str
) -> Columns:
    """controller table from fahex_msgs/ControllerState (``injected_noise`` -> noise_1..6)."""
    n = len(t_ns)
    cols: dict[str, npt.ArrayLike] = {
        "controller": np.asarray(fields["controller"], dtype=object).astype(str),
        "rate_hz": _f64(fields, "rate_hz"),
        "saturated": np.asarray(fields["saturated"], dtype=np.bool_),
    }
    for field, names in _CONTROLLER_VECTORS:
        values = np.asarray(fields[field], dtype=np.float64).reshape(n, len(names))
        cols.update({c: values[:, i] for i, c in enumerate(names)})
    return _frame(t_ns, cols, name)


def events_from_event(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """events table from fahex_msgs/Event."""
    cols: dict[str, npt.ArrayLike] = {
        "name": np.asarray(fields["name"], dtype=object).astype(str),
        "detail": np.asarray(fields["detail"], dtype=object).astype(str),
    }
    return _frame(t_ns, cols, name)


def wrench_from_wrench_stamped(
    fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str
) -> Columns:
    """sim_wrench table from geometry_msgs/WrenchStamped (body frame force and torque)."""
    cols: dict[str, npt.ArrayLike] = {**_vec(fields, "wrench.force", ("fx", "fy", "fz"))}
    cols.update(_vec(fields, "wrench.torque", ("mx", "my", "mz")))
    return _frame(t_ns, cols, name)


# px4_msgs (PX4's uORB messages bridged to ROS 2): NED world, FRD body, fixed float32 arrays.
PX4_VELOCITY_BODY_FRD = 3  # VehicleOdometry.VELOCITY_FRAME_BODY_FRD; 1 (NED), 2 (FRD) are world


def _px4_vectors(fields: FieldColumns, path: str, n: int) -> npt.NDArray[np.float64]:
    return np.asarray(fields[path], dtype=np.float64).reshape(n, 3)


def imu_from_sensor_combined(
    fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str
) -> Columns:
    """imu table from px4_msgs/SensorCombined; accelerometer and gyro FRD -> FLU."""
    n = len(t_ns)
    acc = flu_from_frd(_px4_vectors(fields, "accelerometer_m_s2", n))
    gyro = flu_from_frd(_px4_vectors(fields, "gyro_rad", n))
    cols: dict[str, npt.ArrayLike] = {f"a{a}": acc[:, i] for i, a in enumerate(_XYZ)}
    cols.update({f"g{a}": gyro[:, i] for i, a in enumerate(_XYZ)})
    return _frame(t_ns, cols, name)


def state_from_vehicle_odometry(
    fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str
) -> Columns:
    """state table from px4_msgs/VehicleOdometry: NED/FRD -> ENU/FLU, body velocity -> world.

    ``q`` is (w, x, y, z) FRD body -> NED world; a world FRD pose frame (heading arbitrary) is
    taken as NED. Velocity in ``velocity_frame`` BODY_FRD is rotated into the world first.
    """
    n = len(t_ns)
    q_ned = np.asarray(fields["q"], dtype=np.float64).reshape(n, 4)
    v = _px4_vectors(fields, "velocity", n)
    body = np.asarray(fields["velocity_frame"]).reshape(n) == PX4_VELOCITY_BODY_FRD
    if body.any():
        q_cols = {f"q{a}": q_ned[body, i] for i, a in enumerate(_WXYZ)}
        v[body] = _rotate(q_cols, v[body], inverse=False)
    p = enu_from_ned(_px4_vectors(fields, "position", n))
    v_enu = enu_from_ned(v)
    q = q_enu_flu_from_ned_frd(q_ned).reshape(n, 4)
    w = flu_from_frd(_px4_vectors(fields, "angular_velocity", n))
    cols: dict[str, npt.ArrayLike] = {a: p[:, i] for i, a in enumerate(_XYZ)}
    cols.update({f"v{a}": v_enu[:, i] for i, a in enumerate(_XYZ)})
    cols.update({f"q{a}": q[:, i] for i, a in enumerate(_WXYZ)})
    cols.update({f"w{a}": w[:, i] for i, a in enumerate(_XYZ)})
    return _frame(t_ns, cols, name)


def esc_from_esc_status(fields: FieldColumns, t_ns: npt.NDArray[np.int64], name: str) -> Columns:
    """Long-form esc table from px4_msgs/EscStatus ``esc[0..5]``; esc_rpm -> rad/s.

    Reports at or beyond ``esc_count`` are not ESCs that answered: their rows are NaN.
    """
    n = len(t_ns)
    rotor_idx = np.arange(N_ROTORS)
    online = rotor_idx[None, :] < np.asarray(fields["esc_count"], dtype=np.int64).reshape(n, 1)

    def block(field: str) -> npt.NDArray[np.float64]:
        values = np.column_stack(
            [np.asarray(fields[f"esc[{i}].{field}"], dtype=np.float64) for i in rotor_idx]
        ).reshape(n, N_ROTORS)
        return np.where(online, values, np.nan)

    return _esc_frame(t_ns, block, "esc_", name)


Converter = Callable[[FieldColumns, npt.NDArray[np.int64], str], Columns]

# (table, message type) -> converter: every message type each table accepts from ROS logs.
CONVERTERS: dict[tuple[str, str], Converter] = {
    ("pose", "geometry_msgs/msg/PoseStamped"): pose_from_pose_stamped,
    ("pose", "geometry_msgs/msg/TransformStamped"): pose_from_transform_stamped,
    ("pose", "nav_msgs/msg/Odometry"): pose_from_odometry,
    ("imu", "sensor_msgs/msg/Imu"): imu_from_imu,
    ("imu", "px4_msgs/msg/SensorCombined"): imu_from_sensor_combined,
    ("esc", "fahex_msgs/msg/EscTelemetry"): esc_from_esc_telemetry,
    ("esc", "px4_msgs/msg/EscStatus"): esc_from_esc_status,
    ("state", "nav_msgs/msg/Odometry"): state_from_odometry,
    ("state", "px4_msgs/msg/VehicleOdometry"): state_from_vehicle_odometry,
    ("setpoint", "geometry_msgs/msg/PoseStamped"): pose_from_pose_stamped,
    ("controller", "fahex_msgs/msg/ControllerState"): controller_from_controller_state,
    ("events", "fahex_msgs/msg/Event"): events_from_event,
    ("sim_state", "nav_msgs/msg/Odometry"): state_from_odometry,
    ("sim_wrench", "geometry_msgs/msg/WrenchStamped"): wrench_from_wrench_stamped,
}

# Field-path prefixes each converter reads besides the sample time (header stamp, or px4
# ``timestamp``); a reader may keep only these fields (covariances are most of an Odometry).
# A converter absent here may read any field.
_PX4_ESC = tuple(
    f"esc[{i}].{f}"
    for i in range(N_ROTORS)
    for f in ("esc_rpm", "esc_voltage", "esc_current", "esc_temperature")
)
FIELDS_USED: dict[tuple[str, str], tuple[str, ...]] = {
    ("pose", "geometry_msgs/msg/PoseStamped"): ("pose",),
    ("pose", "geometry_msgs/msg/TransformStamped"): ("transform",),
    ("pose", "nav_msgs/msg/Odometry"): ("pose.pose",),
    ("imu", "sensor_msgs/msg/Imu"): ("linear_acceleration", "angular_velocity"),
    ("imu", "px4_msgs/msg/SensorCombined"): ("accelerometer_m_s2", "gyro_rad"),
    ("esc", "fahex_msgs/msg/EscTelemetry"): ("rpm", "voltage", "current", "temperature"),
    ("esc", "px4_msgs/msg/EscStatus"): ("esc_count", *_PX4_ESC),
    ("state", "nav_msgs/msg/Odometry"): ("pose.pose", "twist.twist"),
    ("state", "px4_msgs/msg/VehicleOdometry"): (
        "position",
        "q",
        "velocity_frame",
        "velocity",
        "angular_velocity",
    ),
    ("setpoint", "geometry_msgs/msg/PoseStamped"): ("pose",),
    ("sim_state", "nav_msgs/msg/Odometry"): ("pose.pose", "twist.twist"),
    ("sim_wrench", "geometry_msgs/msg/WrenchStamped"): ("wrench",),
}
TIME_FIELDS: tuple[str, ...] = ("header.stamp", "timestamp")


def uses_field(prefixes: tuple[str, ...], path: str) -> bool:
    """Whether field ``path`` is one of ``prefixes`` or lies below one (``pose`` ⊃ ``pose.x``)."""
    return any(path == p or path.startswith((f"{p}.", f"{p}[")) for p in prefixes)


def sample_times_ns(fields: FieldColumns) -> npt.NDArray[np.int64] | None:
    """Sample times (int64 ns) from the header stamp or the px4 ``timestamp`` (µs); None: none."""
    if "header.stamp.sec" in fields:
        return stamps_ns(fields)
    if "timestamp" in fields:
        return np.asarray(fields["timestamp"], dtype=np.int64) * 1000
    return None


# --------------------------------------------------------------------------------------------
# Tables -> messages (the writer's direction, for the types of messages.DEFAULT_TOPICS)


def fields_from_table(
    name: str, df: pd.DataFrame, stamp_ns: npt.NDArray[np.int64]
) -> tuple[dict[str, npt.NDArray[np.generic]], npt.NDArray[np.int64]]:
    """Field columns of the messages that carry table ``name``, and their stamps (int64 ns).

    ``stamp_ns`` holds one stamp per table row. The esc table (long form) becomes one message per
    distinct stamp, rotors 1..6 in order; a missing rotor row is written as NaN.
    """
    f: dict[str, npt.NDArray[np.generic]] = {}

    def col(c: str) -> npt.NDArray[np.float64]:
        return df[c].to_numpy(dtype=np.float64)

    def put_xyz(prefix: str, names: tuple[str, ...]) -> None:
        for n, a in zip(names, _XYZ, strict=True):
            f[f"{prefix}.{a}"] = col(n)

    def put_quat(prefix: str) -> None:
        for a in _WXYZ:
            f[f"{prefix}.{a}"] = col(f"q{a}")

    if name in ("pose", "setpoint"):
        put_xyz("pose.position", _XYZ)
        put_quat("pose.orientation")
    elif name == "imu":
        # ROS convention: orientation_covariance[0] = -1 says "no orientation estimate".
        cov = np.zeros((len(df), 9))
        cov[:, 0] = -1.0
        f["orientation_covariance"] = cov
        put_xyz("linear_acceleration", ("ax", "ay", "az"))
        put_xyz("angular_velocity", ("gx", "gy", "gz"))
    elif name in ("state", "sim_state"):
        put_xyz("pose.pose.position", _XYZ)
        put_quat("pose.pose.orientation")
        q = {f"q{a}": col(f"q{a}") for a in _WXYZ}
        v_world = np.column_stack([col(f"v{a}") for a in _XYZ])
        v_body = _rotate(q, v_world, inverse=True)
        for i, a in enumerate(_XYZ):
            f[f"twist.twist.linear.{a}"] = v_body[:, i]
        put_xyz("twist.twist.angular", ("wx", "wy", "wz"))
    elif name == "sim_wrench":
        put_xyz("wrench.force", ("fx", "fy", "fz"))
        put_xyz("wrench.torque", ("mx", "my", "mz"))
    elif name == "controller":
        f["controller"] = df["controller"].astype(str).to_numpy(dtype=object)
        f["rate_hz"] = col("rate_hz")
        f["saturated"] = df["saturated"].to_numpy(dtype=np.bool_)
        for field, names in _CONTROLLER_VECTORS:
            f[field] = np.column_stack([col(c) for c in names])
    elif name == "events":
        f["name"] = df["name"].astype(str).to_numpy(dtype=object)
        f["detail"] = df["detail"].astype(str).to_numpy(dtype=object)
    elif name == "esc":
        return _esc_fields(df, stamp_ns)
    else:
        raise KeyError(f"no message mapping for table '{name}'")
    return f, stamp_ns


def _esc_fields(
    df: pd.DataFrame, stamp_ns: npt.NDArray[np.int64]
) -> tuple[dict[str, npt.NDArray[np.generic]], npt.NDArray[np.int64]]:
    rotor = df["rotor"].to_numpy(dtype=np.int64)
    if len(rotor) and (rotor.min() < 1 or rotor.max() > N_ROTORS):
        raise ValueError(
            f"esc rotor numbers must be 1..{N_ROTORS}, got {rotor.min()}..{rotor.max()}"
        )
    columns = ("speed", "voltage", "current", "temperature")
    stamps, blocks = esc_wide(
        np.asarray(stamp_ns, dtype=np.int64), rotor, {c: df[c].to_numpy() for c in columns}
    )
    f: dict[str, npt.NDArray[np.generic]] = {"rpm": rpm_from_rad_s(blocks["speed"])}
    for column in columns[1:]:
        f[column] = blocks[column].astype(np.float32)
    return f, np.asarray(stamps, dtype=np.int64)
