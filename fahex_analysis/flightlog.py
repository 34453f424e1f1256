"""The FlightLog: one run as tidy tables, plus its identity and provenance.

This is the contract between ingest (which fills it), replay, metrics and report (which read it),
and the simulator (which writes logs whose ingest must reproduce it exactly).
Tables are pandas DataFrames, one row per sample, SI units, ``t`` in seconds (float64) on the
run's common clock. Column lists live here once (``TABLE_COLUMNS``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from fahex_analysis.errors import ConfigError

CONTROLLERS = ("geo", "indi")
EXPERIMENTS = ("exp1", "exp2", "exp3", "exp4", "exp5")
CONDITIONS: dict[str, tuple[str, ...]] = {
    "exp1": ("nominal", "cf0.5"),
    "exp2": ("nominal",),
    "exp3": ("nominal", "gust"),
    "exp4": ("500hz", "250hz", "125hz", "62.5hz", "50hz"),
    "exp5": ("noise0", "noise1", "noise3", "noise7", "noise15", "noise31"),
}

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

# File suffixes of the log formats ingest reads (it picks the reader by content, not by these).
LOG_SUFFIXES = (".mcap", ".bag", ".tlog", ".bin", ".ulg", ".db3")

# Tables a FlightLog must have for replay; the others may be empty.
REQUIRED_TABLES = ("pose", "imu", "esc", "state", "setpoint")

_RUN_NAME = re.compile(
    r"^(?P<experiment>exp[1-5])_(?P<controller>geo|indi)_(?P<condition>[A-Za-z0-9.]+)_run(?P<run>\d+)$"
)


@dataclass(frozen=True, order=True)
class RunId:
    """Identity of one run: (experiment, controller, condition, run index)."""

    experiment: str
    controller: str
    condition: str
    run: int

    @property
    def stem(self) -> str:
        """File stem as the spec names logs, e.g. ``exp1_geo_cf0.5_run03``."""
        return f"{self.experiment}_{self.controller}_{self.condition}_run{self.run:02d}"

    @property
    def case(self) -> tuple[str, str, str]:
        """The grouping key (experiment, controller, condition)."""
        return (self.experiment, self.controller, self.condition)

    @classmethod
    def from_stem(cls, stem: str) -> RunId:
        """Parse ``exp<N>_<controller>_<condition>_run<NN>``; ConfigError when it does not match."""
        match = _RUN_NAME.match(stem)
        if match is None:
            raise ConfigError(
                f"'{stem}' is not a run name like 'exp1_geo_cf0.5_run03' "
                "(exp<N>_<geo|indi>_<condition>_run<NN>)"
            )
        return cls(
            experiment=match["experiment"],
            controller=match["controller"],
            condition=match["condition"],
            run=int(match["run"]),
        )

    @classmethod
    def try_from_path(cls, path: Path) -> RunId | None:
        """Run identity from a file name, or None when the name does not follow the spec."""
        name = path.name
        for suffix in LOG_SUFFIXES:
            if name.endswith(suffix):
                name = name[: -len(suffix)]
                break
        try:
            return cls.from_stem(name)
        except ConfigError:
            return None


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
    return pd.DataFrame({c: pd.Series(dtype="float64") for c in TABLE_COLUMNS[name]})


@dataclass
class FlightLog:
    """One run: tidy tables keyed by name (see ``TABLE_COLUMNS``), identity and provenance."""

    tables: dict[str, pd.DataFrame]
    run: RunId | None = None
    provenance: Provenance = field(default_factory=Provenance)

    def table(self, name: str) -> pd.DataFrame:
        """The table ``name``, or an empty one with the canonical columns when absent."""
        if name in self.tables:
            return self.tables[name]
        if name in TABLE_COLUMNS:
            return empty_table(name)
        raise KeyError(f"unknown table '{name}'; known: {', '.join(TABLE_COLUMNS)}")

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
