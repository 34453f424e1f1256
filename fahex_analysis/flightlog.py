"""The FlightLog: one run as tidy tables, plus its identity and provenance.

This is the contract between ingest (which fills it), replay, metrics and report (which read it),
and the simulator (which writes logs whose ingest must reproduce it exactly).
Tables are pandas DataFrames, one row per sample, SI units, ``t`` in seconds (float64) on the
run's common clock. The tables are declared once, in ``schema`` (columns, dtypes, units);
``TABLE_COLUMNS`` and the other name lists here are views of that declaration.
"""

from __future__ import annotations

from collections.abc import MutableMapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypedDict

# The identity grammar lives in ``identity``; re-exported here, where callers have found it.
from fahex_analysis.identity import CONDITIONS as CONDITIONS
from fahex_analysis.identity import CONTROLLERS as CONTROLLERS
from fahex_analysis.identity import EXPERIMENTS as EXPERIMENTS
from fahex_analysis.identity import LOG_SUFFIXES as LOG_SUFFIXES
from fahex_analysis.identity import RunId as RunId
from fahex_analysis.lazytables import LazyTables
from fahex_analysis.schema import TABLES, empty_frame
from fahex_analysis.sources import Source, SourceRecord

if TYPE_CHECKING:  # pandas costs ~0.5 s to import; the commands' --help must not pay it
    import pandas as pd

    from fahex_analysis.columns import Columns

# The column lists are views of the one declaration (``schema.TABLES``: names, dtypes, units).
CONTROLLER_COLUMNS: list[str] = TABLES["controller"].names

TABLE_COLUMNS: dict[str, list[str]] = {n: s.names for n, s in TABLES.items() if not s.aux}
"""Column names of the tables the stages use; ``sim_state``/``sim_wrench`` are simulator truth
(only in simulator logs; used by tests and truth comparisons, never by the pipeline's numbers)."""

# Tables only flight-controller logs give (no ROS topic, used by no stage): kept by ingest,
# saved and read back like the others. ``rc_out``: servo/motor outputs (MAVLink
# SERVO_OUTPUT_RAW, DataFlash RCOU), PWM µs per channel; only the channels a log uses are present.
AUX_TABLE_COLUMNS: dict[str, list[str]] = {n: s.names for n, s in TABLES.items() if s.aux}

# Tables a FlightLog must have for replay; the others may be empty.
REQUIRED_TABLES = ("pose", "imu", "esc", "state", "setpoint")


class ProvenanceRecord(TypedDict, total=False):
    """A ``Provenance`` as provenance.json holds it (its ``provenance`` object)."""

    sources: list[SourceRecord]
    message_counts: dict[str, int]
    time_origin: float
    clock_offsets: dict[str, dict[str, float]]
    repairs: dict[str, int]
    warnings: list[str]
    metadata: dict[str, str]


@dataclass
class Provenance:
    """Where a FlightLog came from and what ingest did to it."""

    sources: list[Source] = field(default_factory=list)  # the input logs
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

    def label(self) -> str | None:
        """The first source's path (a name for the log in messages), None without sources."""
        return str(self.sources[0].path) if self.sources else None

    def record(self) -> ProvenanceRecord:
        """The JSON form (``provenance.json``'s ``provenance``): sources as plain objects."""
        return ProvenanceRecord(
            sources=[s.record() for s in self.sources],
            message_counts=self.message_counts,
            time_origin=self.time_origin,
            clock_offsets=self.clock_offsets,
            repairs=self.repairs,
            warnings=self.warnings,
            metadata=self.metadata,
        )

    @classmethod
    def from_record(cls, record: ProvenanceRecord) -> Provenance:
        """A Provenance from its JSON form (any saved folder's); ValueError when malformed.

        Absent keys take their defaults; the other types are checked by the reader
        (``ingest.load``) before.
        """
        return cls(
            sources=[Source.from_record(s) for s in record.get("sources", [])],
            message_counts=dict(record.get("message_counts", {})),
            time_origin=float(record.get("time_origin", 0.0)),
            clock_offsets=dict(record.get("clock_offsets", {})),
            repairs=dict(record.get("repairs", {})),
            warnings=list(record.get("warnings", [])),
            metadata=dict(record.get("metadata", {})),
        )


def empty_table(name: str) -> pd.DataFrame:
    """An empty table with the declared columns and dtypes of ``name`` (``schema.TABLES``)."""
    return empty_frame(name)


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
