"""One topic's messages as a ROS log reader holds them, whatever the container.

The records shared by the MCAP walker (``mcap_walker``), which fills them chunk by chunk, and the
ROS-level reader (``ros_reader``: rosbags for bags, decoding, topic selection), which plans what
the walker gathers and decodes what it gathered. Imports nothing else of ingest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from fahex_analysis.logformat.cdr import FixedLayout, layout_from_payload
from fahex_analysis.logformat.tables import TIME_FIELDS, uses_field


class Gather(StrEnum):
    """What a channel's messages are gathered for.

    RAW keeps payloads (bags, scans, per-message decoding), BULK fills a ``Bulk``, COUNT only
    counts them (topics feeding no table), SKIP ignores them (a second pass for other channels),
    FAILED waits for that second pass.
    """

    RAW = "raw"
    BULK = "bulk"
    COUNT = "count"
    SKIP = "skip"
    FAILED = "failed"


def _byte_runs(spans: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
    """(payload offset, record offset, length) spans of fields merged where both are contiguous."""
    runs: list[tuple[int, int, int]] = []
    for src, dst, length in spans:
        if runs and runs[-1][0] + runs[-1][2] == src and runs[-1][1] + runs[-1][2] == dst:
            runs[-1] = (runs[-1][0], runs[-1][1], runs[-1][2] + length)
        else:
            runs.append((src, dst, length))
    return runs


@dataclass
class Bulk:
    """One fixed-layout channel's decoded records, preallocated and filled chunk by chunk.

    ``prefixes`` names the fields kept (None: all); ``capacity`` is the expected message count
    (exact from the message indexes; the arrays grow if more arrive).
    """

    prefixes: tuple[str, ...] | None
    capacity: int
    layout: FixedLayout | None = None
    records: npt.NDArray[np.void] = field(default_factory=lambda: np.zeros(0, np.void))
    log_ns: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    n: int = 0
    _runs: list[tuple[int, int, int]] = field(default_factory=list)  # (payload, record, bytes)

    def add(self, ch: Channel, rows: npt.NDArray[np.uint8], log_ns: npt.NDArray[np.int64]) -> None:
        """Decode a (k, size) payload matrix into the next k records; NotFixedLayout: differs."""
        if self.layout is None:
            assert ch.fielddefs is not None
            self.layout = layout_from_payload(ch.fielddefs, ch.typename, rows[0].tobytes())
            fields: dict[str, Any] = dict(self.layout.dtype.fields or {})
            keep = [
                name
                for name in fields
                if self.prefixes is None or uses_field((*self.prefixes, *TIME_FIELDS), name)
            ]
            if not keep:
                keep = list(fields)
            dtype = np.dtype([(name, fields[name][0]) for name in keep])  # packed, in order
            packed: dict[str, Any] = dict(dtype.fields or {})
            self._runs = _byte_runs(
                [(fields[name][1], packed[name][1], fields[name][0].itemsize) for name in keep]
            )
            capacity = max(self.capacity, len(rows))
            self.records = np.empty(capacity, dtype=dtype)
            self.log_ns = np.empty(capacity, dtype=np.int64)
        self.layout.decode_matrix(rows)  # the constant bytes checked: NotFixedLayout
        k, n = len(rows), self.n
        if n + k > len(self.records):
            size = max(n + k, 2 * len(self.records))
            grown = np.empty(size, dtype=self.records.dtype)
            grown[:n] = self.records[:n]
            self.records = grown
            self.log_ns = np.concatenate([self.log_ns[:n], np.empty(size - n, np.int64)])
        # The kept fields copied as the few contiguous byte runs they form in the payload (an
        # Odometry's 15 fields are 3 runs): the copies are per chunk, their count is the cost.
        out = self.records.view(np.uint8).reshape(len(self.records), self.records.itemsize)
        for src, dst, length in self._runs:
            out[n : n + k, dst : dst + length] = rows[:, src : src + length]
        self.log_ns[n : n + k] = log_ns
        self.n = n + k

    def columns(self) -> dict[str, npt.NDArray[Any]]:
        """Field columns of the records gathered so far (views), constant strings included."""
        assert self.layout is not None
        out: dict[str, npt.NDArray[Any]] = {
            name: self.records[name][: self.n] for name in self.records.dtype.names or ()
        }
        for path, value in self.layout.strings:
            if self.prefixes is None or uses_field(self.prefixes, path):  # not frame ids
                out[path] = np.full(self.n, value, dtype=object)
        return out


@dataclass
class Channel:
    """One topic's raw messages, whatever the container: log times and payloads."""

    topic: str
    typename: str
    fielddefs: dict[str, Any] | None  # None: schema missing or unparseable
    encoding: str  # "cdr" or "ros1"
    schema_error: str = ""
    count: int = 0  # messages read (before an indexed MCAP is streamed: messages indexed)
    mode: Gather = Gather.RAW
    bulk: Bulk | None = None
    log_parts: list[npt.NDArray[np.int64]] = field(default_factory=list)
    payload_parts: list[npt.NDArray[np.uint8] | list[bytes]] = field(default_factory=list)
