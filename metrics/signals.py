"""Error signals at the motion-capture samples (metrics.md, "Signals").

Conventions (pinned by ``tests/test_metrics.py``):

- Quaternions are ``(w, x, y, z)`` (``q_wxyz``); ``R(q)`` maps body → world. SciPy's ``Rotation``
  is scalar-last, so every conversion goes through :func:`rotation_from_wxyz`.
- Position error ``e_p = p_ref − p`` (world frame, m); ``dx, dy, dz = |e_p|`` per axis,
  ``e_pos = ‖e_p‖``.
- Attitude error rotation ``q_ref ⊗ q⁻¹`` (the paper's ``e_q = q_d ⊗ q_b⁻¹``), written as intrinsic
  ZYX (yaw–pitch–roll) Euler angles ``e_roll, e_pitch, e_yaw`` in degrees wrapped to (−180, 180];
  ``e_lon = √(e_roll² + e_pitch²)``. Because the error is taken on rotations, ``q`` and ``−q`` and
  yaw 370° vs 10° give zero error.
- The reference at a pose sample is the controller's latest reference at or before it
  (``pandas.merge_asof``, direction backward, no interpolation): no look-ahead across a step.
- Samples with a non-finite value or a zero-norm quaternion (pose or reference), and pose samples
  before the first controller tick (no reference yet), are *invalid*: their signals are NaN and
  ``valid`` is False. Windows count them (``n_nan``) and exclude them from statistics.

Public API: :func:`error_signals` → :class:`ErrorSignals` (arrays over all pose samples, with
``.to_pandas()`` for plots), :func:`euler_zyx_deg`, :func:`rotation_from_wxyz`, :func:`wrap_deg`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.spatial.transform import Rotation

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

# Metric names (report.md identifiers) of the per-sample signals, and their units.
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
    if log.provenance.sources:
        path = log.provenance.sources[0].get("path")
        if path:
            return str(path)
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


def _euler_zyx_deg_rot(rot: Rotation) -> FloatArray:
    """(roll, pitch, yaw) in degrees, shape (N, 3), from intrinsic ZYX of ``rot``."""
    with warnings.catch_warnings():
        # At ±90° pitch SciPy warns and sets the third angle to zero; the result is still a valid
        # ZYX decomposition, and a per-sample warning would drown real messages.
        warnings.filterwarnings("ignore", message="Gimbal lock detected", category=UserWarning)
        ypr = np.atleast_2d(rot.as_euler("ZYX", degrees=True))
    return wrap_deg(ypr[:, ::-1])


def euler_zyx_deg(q_wxyz: npt.ArrayLike) -> FloatArray:
    """(roll, pitch, yaw) in degrees from quaternions ``(w, x, y, z)``; (N, 4) → (N, 3).

    Intrinsic ZYX (yaw, then pitch, then roll); angles wrapped to (−180, 180].
    """
    q = np.atleast_2d(np.asarray(q_wxyz, dtype=np.float64))
    if q.shape[0] == 0:
        return np.empty((0, 3), dtype=np.float64)
    return _euler_zyx_deg_rot(rotation_from_wxyz(q))


def _readonly(a: FloatArray | BoolArray) -> None:
    a.setflags(write=False)


@dataclass(frozen=True, eq=False)
class ErrorSignals:
    """Per-pose-sample error signals of one run; arrays of shape (N,), NaN where invalid.

    ``t`` [s]; ``dx, dy, dz, e_pos`` [m]; ``e_roll, e_pitch, e_yaw, e_lon`` [deg];
    ``roll, pitch, yaw`` [deg] are the measured (Vicon) ZYX angles, used for rise times and plots
    (NaN only where the pose itself is invalid).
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
            _readonly(getattr(self, name))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def signal(self, name: str) -> FloatArray:
        """The array of metric ``name`` (one of ``SIGNAL_NAMES``); shape (N,)."""
        if name not in SIGNAL_NAMES:
            raise KeyError(f"unknown signal '{name}'; known: {', '.join(SIGNAL_NAMES)}")
        arr: FloatArray = getattr(self, name)
        return arr

    def to_pandas(self) -> pd.DataFrame:
        """One row per pose sample: t, valid, ex, ey, ez, the ``SIGNAL_NAMES``, roll, pitch, yaw."""
        cols = ("t", "valid", "ex", "ey", "ez", *SIGNAL_NAMES, "roll", "pitch", "yaw")
        return pd.DataFrame({c: getattr(self, c) for c in cols})


def _require(log: FlightLog, table: str, columns: tuple[str, ...]) -> pd.DataFrame:
    df = log.table(table)
    available = [name for name, t in log.tables.items() if len(t)]
    for col in columns:
        if col not in df.columns:
            raise MissingSignalError(log_label(log), f"{table}.{col}", available)
    if len(df) == 0:
        raise MissingSignalError(log_label(log), table, available)
    return df


def _finite_quat_mask(q: FloatArray) -> BoolArray:
    norm = np.linalg.norm(q, axis=1)
    return np.asarray(np.isfinite(q).all(axis=1) & (norm > 1e-9), dtype=np.bool_)


def error_signals(log: FlightLog) -> ErrorSignals:
    """Error signals at every pose sample with the controller reference as-of each sample.

    Reads ``pose`` and ``controller`` (t, p_ref_*, q_ref_*); raises ``MissingSignalError`` when
    either is absent or lacks a column. Pose rows are sorted by time (stable) first.
    """
    pose = _require(log, "pose", POSE_COLUMNS)
    ctrl = _require(log, "controller", REFERENCE_COLUMNS)

    left = pose.loc[:, list(POSE_COLUMNS)].astype("float64")
    left = left.sort_values("t", kind="stable", ignore_index=True)
    right = ctrl.loc[:, list(REFERENCE_COLUMNS)].astype("float64")
    right = right[np.isfinite(right["t"].to_numpy())]
    right = right.sort_values("t", kind="stable", ignore_index=True)
    right = right.rename(columns={"t": "t_ref"})

    t_pose = left["t"].to_numpy(dtype=np.float64)
    finite_t = np.isfinite(t_pose)
    # merge_asof refuses NaN keys; NaN-stamped pose rows stay invalid with a NaN reference.
    joined = pd.merge_asof(
        left[finite_t],
        right,
        left_on="t",
        right_on="t_ref",
        direction="backward",
        allow_exact_matches=True,
    )
    n = len(left)
    ref = np.full((n, 7), np.nan)
    ref[finite_t] = joined.loc[:, list(REFERENCE_COLUMNS[1:])].to_numpy(dtype=np.float64)

    p = left[["x", "y", "z"]].to_numpy(dtype=np.float64)
    q = left[["qw", "qx", "qy", "qz"]].to_numpy(dtype=np.float64)
    p_ref = ref[:, :3]
    q_ref = ref[:, 3:]

    valid = (
        finite_t
        & np.isfinite(p).all(axis=1)
        & np.isfinite(p_ref).all(axis=1)
        & _finite_quat_mask(q)
        & _finite_quat_mask(q_ref)
    )

    e_p = np.full((n, 3), np.nan)
    e_p[valid] = p_ref[valid] - p[valid]
    e_att = np.full((n, 3), np.nan)
    meas = np.full((n, 3), np.nan)
    if valid.any():
        r_err = rotation_from_wxyz(q_ref[valid]) * rotation_from_wxyz(q[valid]).inv()
        e_att[valid] = _euler_zyx_deg_rot(r_err)
    # The measured attitude needs no reference (rise times use it against the setpoint).
    meas_ok = finite_t & _finite_quat_mask(q)
    if meas_ok.any():
        meas[meas_ok] = euler_zyx_deg(q[meas_ok])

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
    )
