"""Error signals at the motion-capture samples (docs/metrics.md#signals).

Conventions (pinned by ``tests/test_metrics.py``):

- Quaternions are ``(w, x, y, z)`` (``q_wxyz``); ``R(q)`` maps body → world. The per-sample maths
  uses vectorised helpers (:func:`quat_multiply_wxyz`, :func:`euler_zyx_deg`; SciPy's
  ``Rotation`` costs ~5 ms per product on 10 k samples); they are tested against SciPy, whose
  scalar-last layout is crossed only in :func:`rotation_from_wxyz`.
- Position error ``e_p = p_ref − p`` (world frame, m); ``dx, dy, dz = |e_p|`` per axis,
  ``e_pos = ‖e_p‖``.
- Attitude error rotation ``q_ref ⊗ q⁻¹`` (the paper's ``e_q = q_d ⊗ q_b⁻¹``), written as intrinsic
  ZYX (yaw–pitch–roll) Euler angles ``e_roll, e_pitch, e_yaw`` in degrees wrapped to (−180, 180];
  ``e_lon = √(e_roll² + e_pitch²)``. Because the error is taken on rotations, ``q`` and ``−q`` and
  yaw 370° vs 10° give zero error.
- The reference (:class:`ReferenceSource`, chosen by :func:`reference_source`) is the
  controller's reference-model output (``controller.p_ref_*``, ``q_ref_*``) when the log has it,
  else the commanded setpoint (``setpoint.x…z``, ``qw…qz``; docs/metrics.md#reference). At a pose
  sample it is the latest one at or before it (``fahex_analysis.asof``, replay's rule too; no
  interpolation): no look-ahead across a step.
- Samples with a non-finite value or a zero-norm quaternion (pose or reference), and pose samples
  before the first reference sample (no reference yet), are *invalid*: their signals are NaN and
  ``valid`` is False. Windows count them (``n_nan``) and exclude them from statistics.

Public API: :func:`error_signals` → :class:`ErrorSignals` (arrays over all pose samples, with
``.to_pandas()`` for plots), :func:`reference_source`, :class:`ReferenceSource`,
:func:`euler_zyx_deg`, :func:`quat_multiply_wxyz`, :func:`rotation_from_wxyz` (the SciPy
boundary), :func:`wrap_deg`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.spatial.transform import Rotation

from fahex_analysis.asof import asof_index
from fahex_analysis.errors import MissingSignalError
from fahex_analysis.flightlog import FlightLog

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

POSE_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")
REFERENCE_COLUMNS = (
    "t",
    "p_ref_x",
    "p_ref_y",
    "p_ref_z",
    "q_ref_w",
    "q_ref_x",
    "q_ref_y",
    "q_ref_z",
)

SETPOINT_COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")


class ReferenceSource(StrEnum):
    """What the tracking errors are taken against (docs/metrics.md#reference)."""

    CONTROLLER = "controller"  # the reference model's output, as the controller tracked it
    SETPOINT = "setpoint"  # the commanded pose, held from one change to the next


# The table and its columns (t, position xyz, quaternion wxyz) each reference is read from.
REFERENCE_TABLES: dict[ReferenceSource, tuple[str, tuple[str, ...]]] = {
    ReferenceSource.CONTROLLER: ("controller", REFERENCE_COLUMNS),
    ReferenceSource.SETPOINT: ("setpoint", SETPOINT_COLUMNS),
}

# Metric names (docs/report.md#identifiers) of the per-sample signals, and their units.
SIGNAL_NAMES = ("dx", "dy", "dz", "e_roll", "e_pitch", "e_yaw", "e_lon", "e_pos")
SIGNAL_UNITS: dict[str, str] = {
    "dx": "m",
    "dy": "m",
    "dz": "m",
    "e_roll": "deg",
    "e_pitch": "deg",
    "e_yaw": "deg",
    "e_lon": "deg",
    "e_pos": "m",
}


def log_label(log: FlightLog) -> str:
    """A name for a log in error messages: its source path, else its run stem."""
    label = log.provenance.label()
    if label is not None:
        return label
    if log.run is not None:
        return log.run.stem
    return "<flight log>"


def wrap_deg(angle_deg: npt.ArrayLike) -> FloatArray:
    """Wrap angles to (−180, 180] degrees; any shape."""
    a = np.asarray(angle_deg, dtype=np.float64)
    return np.asarray(180.0 - np.mod(180.0 - a, 360.0), dtype=np.float64)


def rotation_from_wxyz(q_wxyz: npt.ArrayLike) -> Rotation:
    """SciPy ``Rotation`` from quaternions ``(w, x, y, z)``, shape (4,) or (N, 4); normalised."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    # SciPy's default layout is scalar-last: reorder explicitly at this one boundary.
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


def quat_multiply_wxyz(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` of quaternions (w, x, y, z); (N, 4) × (N, 4) → (N, 4)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def euler_zyx_deg(q_wxyz: npt.ArrayLike) -> FloatArray:
    """(roll, pitch, yaw) in degrees from quaternions ``(w, x, y, z)``; (N, 4) → (N, 3).

    Intrinsic ZYX (yaw, then pitch, then roll), i.e. ``R = Rz(yaw) Ry(pitch) Rx(roll)``; angles
    wrapped to (−180, 180], pitch in [−90, 90]. Quaternions are normalised first; every term is
    quadratic in q, so q and −q give the same angles. Agrees with SciPy's
    ``Rotation.as_euler("ZYX")`` (pinned by a test) at a fraction of its cost.
    """
    q = np.atleast_2d(np.asarray(q_wxyz, dtype=np.float64))
    if q.shape[0] == 0:
        return np.empty((0, 3), dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    # Clip: round-off can push |sin(pitch)| a hair above 1 near ±90°.
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    angles = np.degrees(np.stack([roll, pitch, yaw], axis=1))
    # arctan2 already lies in [−180°, 180°]: only −180° needs moving to fit (−180, 180].
    return np.asarray(np.where(angles <= -180.0, angles + 360.0, angles), dtype=np.float64)


def _readonly(a: FloatArray | BoolArray) -> None:
    a.setflags(write=False)


def _has_reference(log: FlightLog, source: ReferenceSource) -> bool:
    """Whether ``log`` has rows of ``source``'s table with all its columns (reads only those)."""
    table, columns = REFERENCE_TABLES[source]
    if table not in log.tables:
        return False
    frame = log.table(table, columns)
    return len(frame) > 0 and all(c in frame.columns for c in columns)


def reference_source(log: FlightLog) -> ReferenceSource:
    """The reference the tracking errors of ``log`` are taken against.

    The controller's reference model output when the log has a controller table with it (the
    simulator's, the lab recorder's logs); else the setpoint (a log of another recorder).
    Raises ``MissingSignalError`` when it has neither.
    """
    for source in (ReferenceSource.CONTROLLER, ReferenceSource.SETPOINT):
        if _has_reference(log, source):
            return source
    available = [name for name, t in log.tables.items() if len(t)]
    raise MissingSignalError(log_label(log), "controller or setpoint", available)


@dataclass(frozen=True, eq=False)
class ErrorSignals:
    """Per-pose-sample error signals of one run; arrays of shape (N,), NaN where invalid.

    ``t`` [s]; ``dx, dy, dz, e_pos`` [m]; ``e_roll, e_pitch, e_yaw, e_lon`` [deg];
    ``roll, pitch, yaw`` [deg] are the measured (Vicon) ZYX angles, used for rise times and plots
    (NaN only where the pose itself is invalid); ``ref_roll, ref_pitch, ref_yaw`` [deg] those of
    the as-of reference q_ref (NaN where there is none), for plots.
    """

    t: FloatArray
    valid: BoolArray
    ex: FloatArray  # signed e_p components, world frame [m]
    ey: FloatArray
    ez: FloatArray
    e_roll: FloatArray
    e_pitch: FloatArray
    e_yaw: FloatArray
    roll: FloatArray
    pitch: FloatArray
    yaw: FloatArray
    ref_roll: FloatArray
    ref_pitch: FloatArray
    ref_yaw: FloatArray
    reference: ReferenceSource = ReferenceSource.CONTROLLER  # what e_p and e_q are taken against
    dx: FloatArray = field(init=False)
    dy: FloatArray = field(init=False)
    dz: FloatArray = field(init=False)
    e_pos: FloatArray = field(init=False)
    e_lon: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "dx", np.abs(self.ex))
        object.__setattr__(self, "dy", np.abs(self.ey))
        object.__setattr__(self, "dz", np.abs(self.ez))
        object.__setattr__(self, "e_pos", np.sqrt(self.ex**2 + self.ey**2 + self.ez**2))
        object.__setattr__(self, "e_lon", np.hypot(self.e_roll, self.e_pitch))
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, np.ndarray):
                _readonly(value)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def signal(self, name: str) -> FloatArray:
        """The array of metric ``name`` (one of ``SIGNAL_NAMES``); shape (N,)."""
        if name not in SIGNAL_NAMES:
            raise KeyError(f"unknown signal '{name}'; known: {', '.join(SIGNAL_NAMES)}")
        arr: FloatArray = getattr(self, name)
        return arr

    def to_pandas(self) -> pd.DataFrame:
        """One row per pose sample: t, valid, ex, ey, ez, the ``SIGNAL_NAMES``, measured and
        reference roll, pitch, yaw."""
        angles = ("roll", "pitch", "yaw", "ref_roll", "ref_pitch", "ref_yaw")
        cols = ("t", "valid", "ex", "ey", "ez", *SIGNAL_NAMES, *angles)
        return pd.DataFrame({c: getattr(self, c) for c in cols})


def _require(log: FlightLog, table: str, columns: tuple[str, ...]) -> pd.DataFrame:
    df = log.table(table, columns)  # a cached log reads only these columns

    def available() -> list[str]:  # only on error: it reads every table of a cached log
        return [name for name, t in log.tables.items() if len(t)]

    for col in columns:
        if col not in df.columns:
            raise MissingSignalError(log_label(log), f"{table}.{col}", available())
    if len(df) == 0:
        raise MissingSignalError(log_label(log), table, available())
    return df


def _columns(df: pd.DataFrame, columns: tuple[str, ...]) -> FloatArray:
    """(N, len(columns)) float64 array; column by column, as the controller table is mixed-type."""
    return np.column_stack([df[c].to_numpy(dtype=np.float64) for c in columns])


def _finite_quat_mask(q: FloatArray) -> BoolArray:
    norm = np.linalg.norm(q, axis=1)
    return np.asarray(np.isfinite(q).all(axis=1) & (norm > 1e-9), dtype=np.bool_)


def error_signals(log: FlightLog, reference: ReferenceSource | None = None) -> ErrorSignals:
    """Error signals at every pose sample with the reference as-of each sample.

    Reads ``pose`` and the reference (``reference``, default :func:`reference_source`: the
    controller's t, p_ref_*, q_ref_*, else the setpoint's t, x…z, qw…qz); raises
    ``MissingSignalError`` when either is absent or lacks a column. Pose rows are sorted by
    time (stable) first.
    """
    pose = _require(log, "pose", POSE_COLUMNS)
    source = reference if reference is not None else reference_source(log)
    table, columns = REFERENCE_TABLES[ReferenceSource(source)]
    ctrl = _require(log, table, columns)

    pose_arr = _columns(pose, POSE_COLUMNS)
    if not np.all(np.diff(pose_arr[:, 0]) >= 0.0):
        pose_arr = pose_arr[np.argsort(pose_arr[:, 0], kind="stable")]
    ref_arr = _columns(ctrl, columns)
    ref_arr = ref_arr[np.isfinite(ref_arr[:, 0])]
    if not np.all(np.diff(ref_arr[:, 0]) >= 0.0):
        ref_arr = ref_arr[np.argsort(ref_arr[:, 0], kind="stable")]

    t_pose = pose_arr[:, 0]
    finite_t = np.isfinite(t_pose)
    n = t_pose.shape[0]
    # The pipeline's one as-of rule (docs/metrics.md#asof) on the row index; the values are
    # gathered with numpy afterwards. NaN-stamped pose rows stay invalid with no reference.
    row = asof_index(ref_arr[:, 0], t_pose[finite_t])
    has_ref = np.zeros(n, dtype=np.bool_)
    has_ref[finite_t] = row >= 0
    ref = np.full((n, 7), np.nan)
    ref[has_ref] = ref_arr[row[row >= 0], 1:]

    p = pose_arr[:, 1:4]
    q = pose_arr[:, 4:8]
    p_ref = ref[:, :3]
    q_ref = ref[:, 3:]

    valid = (
        finite_t
        & np.isfinite(p).all(axis=1)
        & np.isfinite(p_ref).all(axis=1)
        & _finite_quat_mask(q)
        & _finite_quat_mask(q_ref)
    )

    # Computed on every row (invalid rows give NaN or garbage, masked right after) because
    # boolean gathers/scatters would cost more than the arithmetic itself.
    with np.errstate(invalid="ignore", divide="ignore"):
        e_p = np.where(valid[:, None], p_ref - p, np.nan)
        q_inv = q * np.array([1.0, -1.0, -1.0, -1.0])  # conjugate = inverse of a unit quaternion
        e_att = np.where(valid[:, None], euler_zyx_deg(quat_multiply_wxyz(q_ref, q_inv)), np.nan)
        # The measured attitude needs no reference (rise times use it against the setpoint).
        meas_ok = finite_t & _finite_quat_mask(q)
        meas = np.where(meas_ok[:, None], euler_zyx_deg(q), np.nan)
        ref_ok = has_ref & _finite_quat_mask(q_ref)
        ref_angles = np.where(ref_ok[:, None], euler_zyx_deg(q_ref), np.nan)

    return ErrorSignals(
        t=t_pose.copy(),
        valid=np.asarray(valid, dtype=np.bool_),
        ex=e_p[:, 0].copy(),
        ey=e_p[:, 1].copy(),
        ez=e_p[:, 2].copy(),
        e_roll=e_att[:, 0].copy(),
        e_pitch=e_att[:, 1].copy(),
        e_yaw=e_att[:, 2].copy(),
        roll=meas[:, 0].copy(),
        pitch=meas[:, 1].copy(),
        yaw=meas[:, 2].copy(),
        ref_roll=ref_angles[:, 0].copy(),
        ref_pitch=ref_angles[:, 1].copy(),
        ref_yaw=ref_angles[:, 2].copy(),
        reference=ReferenceSource(source),
    )
