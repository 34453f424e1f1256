"""Typed records that cross stage borders: an input log (``Source``) and its format.

Ingest fills a FlightLog's ``provenance.sources`` with ``Source`` records; replay, metrics and
the report read them by attribute. They live in the core (ingest detects the format, the other
stages only read it), so no stage imports another for them. In ``provenance.json`` a source is
``{"path", "size", "sha256", "format"}`` (``record`` / ``from_record``), the layout saved
folders have always had.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import TypedDict


class SourceRecord(TypedDict):
    """A ``Source`` as provenance.json holds it."""

    path: str
    size: int
    sha256: str
    format: str


class LogFormat(StrEnum):
    """The log formats ingest can read."""

    MCAP = "mcap"
    ROS1 = "ros1"  # ROS 1 bag (V2.0 record format)
    ROS2 = "ros2"  # ROS 2 bag folder (metadata.yaml + sqlite3 or mcap storage)
    SQLITE = "sqlite"  # a bare ROS 2 .db3 storage file
    TLOG = "tlog"  # MAVLink telemetry log: 8-byte timestamp before every frame
    DATAFLASH = "dataflash"  # ArduPilot DataFlash .bin
    ULOG = "ulog"  # PX4 ULog


ROS_FORMATS = frozenset({LogFormat.MCAP, LogFormat.ROS1, LogFormat.ROS2, LogFormat.SQLITE})


@dataclass(frozen=True)
class Source:
    """One input log: where it is, what it is, and its content hash (size in bytes)."""

    path: Path
    format: LogFormat
    size: int
    sha256: str

    def record(self) -> SourceRecord:
        """The JSON form (``provenance.json``'s ``sources`` entry)."""
        return {
            "path": str(self.path),
            "size": self.size,
            "sha256": self.sha256,
            "format": str(self.format),
        }

    @classmethod
    def from_record(cls, record: Mapping[str, object]) -> Source:
        """A Source from its JSON form; ValueError naming what is wrong with it."""
        path, size, sha, fmt = (record.get(k) for k in ("path", "size", "sha256", "format"))
        if not isinstance(path, str) or not path:
            raise ValueError(f"source 'path' must be a non-empty string, got {path!r:.60}")
        if not isinstance(size, int) or isinstance(size, bool) or size < 0:
            raise ValueError(f"source 'size' must be a byte count, got {size!r:.60}")
        if not isinstance(sha, str):
            raise ValueError(f"source 'sha256' must be a string, got {sha!r:.60}")
        known = [f.value for f in LogFormat]
        if fmt not in known or not isinstance(fmt, str):
            raise ValueError(f"source 'format' {fmt!r:.40} is not one of {', '.join(known)}")
        return cls(Path(path), LogFormat(fmt), size, sha)
