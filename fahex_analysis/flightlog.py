"""The FlightLog: one run as tidy tables, plus its identity and provenance.

This is the contract between ingest (which fills it), replay, metrics and report (which read it),
and the simulator (which writes logs whose ingest must reproduce it exactly).
Tables are pandas DataFrames, one row per sample, SI units, ``t`` in seconds (float64) on the
run's common clock. Column lists live here once (``TABLE_COLUMNS``).
"""

from __future__ import annotations

from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

# The identity grammar lives in ``identity``; re-exported here, where callers have found it.
from fahex_analysis.identity import CONDITIONS as CONDITIONS
from fahex_analysis.identity import CONTROLLERS as CONTROLLERS
from fahex_analysis.identity import EXPERIMENTS as EXPERIMENTS
from fahex_analysis.identity import LOG_SUFFIXES as LOG_SUFFIXES
from fahex_analysis.identity import RunId as RunId
from fahex_analysis.lazytables import LazyTables

if TYPE_CHECKING:  # pandas costs ~0.5 s to import; the commands' --help must not pay it
    import pandas as pd

    from fahex_analysis.columns import Columns

_VEC3 = ("x", "y", "z")


def _cols(prefix: str, n: int) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, n + 1)]


CONTROLLER_COLUMNS: list[str] = [
    "t",
    "controller",
    "rate_hz",
    *[f"p_ref_{a}" for a in _VEC3],
    *[f"v_ref_{a}" for a in _VEC3],
    *[f"a_ref_{a}" for a in _VEC3],
    "q_ref_w",
    "q_ref_x",
    "q_ref_y",
    "q_ref_z",
    *[f"w_ref_{a}" for a in _VEC3],
    *[f"dw_ref_{a}" for a in _VEC3],
    *_cols("nu", 6),
    *_cols("u", 6),
    *_cols("w_cmd", 6),
    "saturated",
    *_cols("noise", 6),
    *_cols("y_dot0", 6),
    *_cols("u0", 6),
]

TABLE_COLUMNS: dict[str, list[str]] = {
    "pose": ["t", "x", "y", "z", "qw", "qx", "qy", "qz"],
    "imu": ["t", "ax", "ay", "az", "gx", "gy", "gz"],
    "esc": ["t", "rotor", "speed", "voltage", "current", "temperature"],
    "state": ["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"],
    "setpoint": ["t", "x", "y", "z", "qw", "qx", "qy", "qz"],
    "controller": CONTROLLER_COLUMNS,
    "events": ["t", "name", "detail"],
    # Simulator ground truth (only in simulator logs, on /sim/... topics; never used by the
    # pipeline's own computations, only by tests and truth comparisons).
    "sim_state": ["t", "x", "y", "z", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"],
    "sim_wrench": ["t", "fx", "fy", "fz", "mx", "my", "mz"],
}

# Tables only flight-controller logs give (no ROS topic, used by no stage): kept by ingest,
# saved and read back like the others. ``rc_out``: servo/motor outputs (MAVLink
# SERVO_OUTPUT_RAW, DataFlash RCOU), PWM µs per channel; only the channels a log uses are present.
AUX_TABLE_COLUMNS: dict[str, list[str]] = {"rc_out": ["t", *_cols("ch", 16)]}

# Tables a FlightLog must have for replay; the others may be empty.
REQUIRED_TABLES = ("pose", "imu", "esc", "state", "setpoint")


@dataclass
class Provenance:
    """Where a FlightLog came from and what ingest did to it."""

    sources: list[dict[str, Any]] = field(default_factory=list)  # path, size, sha256, format
    message_counts: dict[str, int] = field(default_factory=dict)  # topic -> messages
    time_origin: float = 0.0  # seconds subtracted from source stamps (common clock origin)
    clock_offsets: dict[str, dict[str, float]] = field(default_factory=dict)
    repairs: dict[str, int] = field(default_factory=dict)  # e.g. "imu.duplicate_stamps": 3
    warnings: list[str] = field(default_factory=list)
    metadata: dict[str, str] = field(default_factory=dict)  # e.g. the MCAP fahex_run record

    def warn(self, message: str) -> None:
        """Record a warning (kept in order, shown in summaries)."""
        self.warnings.append(message)

    def count(self, key: str, n: int = 1) -> None:
        """Add ``n`` to a repair/drop counter."""
        if n:
            self.repairs[key] = self.repairs.get(key, 0) + n


def empty_table(name: str) -> pd.DataFrame:
    """An empty table with the canonical columns of ``name``."""
    import pandas as pd

    columns = TABLE_COLUMNS.get(name) or AUX_TABLE_COLUMNS[name]
    return pd.DataFrame({c: pd.Series(dtype="float64") for c in columns})


@dataclass
class FlightLog:
    """One run: tidy tables keyed by name (see ``TABLE_COLUMNS``), identity and provenance.

    ``tables`` is a dict, or a ``LazyTables`` (a cached run) that reads each table on first use.
    """

    tables: MutableMapping[str, pd.DataFrame]
    run: RunId | None = None
    provenance: Provenance = field(default_factory=Provenance)

    def table(self, name: str, columns: Sequence[str] | None = None) -> pd.DataFrame:
        """The table ``name``, or an empty one with the canonical columns when absent.

        ``columns``: the caller needs only these; the frame has at least those of them that the
        table has (a lazily read table then reads only them, a loaded one is returned whole).
        """
        if name in self.tables:
            if columns is not None and isinstance(self.tables, LazyTables):
                return self.tables.columns(name, columns)
            return self.tables[name]
        if name in TABLE_COLUMNS or name in AUX_TABLE_COLUMNS:
            return empty_table(name)
        known = ", ".join([*TABLE_COLUMNS, *AUX_TABLE_COLUMNS])
        raise KeyError(f"unknown table '{name}'; known: {known}")

    def columns(self, name: str) -> Columns:
        """Table ``name`` as numpy ``Columns`` (a freshly ingested log builds no DataFrame)."""
        from fahex_analysis.columns import Columns

        if isinstance(self.tables, LazyTables):
            columnar = self.tables.columnar(name)
            if columnar is not None:
                return columnar
        return Columns.from_pandas(self.table(name))

    @property
    def pose(self) -> pd.DataFrame:
        return self.table("pose")

    @property
    def imu(self) -> pd.DataFrame:
        return self.table("imu")

    @property
    def esc(self) -> pd.DataFrame:
        return self.table("esc")

    @property
    def state(self) -> pd.DataFrame:
        return self.table("state")

    @property
    def setpoint(self) -> pd.DataFrame:
        return self.table("setpoint")

    @property
    def controller(self) -> pd.DataFrame:
        return self.table("controller")

    @property
    def events(self) -> pd.DataFrame:
        return self.table("events")
