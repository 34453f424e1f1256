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

from fahex_analysis.logformat.cdr import FixedLayout, NotFixedLayout, layout_from_payload
from fahex_analysis.logformat.tables import TIME_FIELDS, uses_field


def windows(buf: npt.NDArray[np.uint8], width: int) -> npt.NDArray[np.void]:
    """Every ``width``-byte window of ``buf``, one void item per byte offset (a view, no copy).

    Gathering items of this view copies each ``width``-byte record as one block: 2-10× faster
    than gathering rows of a (n, width) uint8 window view, which numpy copies byte by byte.
    """
    if not 0 < width <= len(buf):
        raise ValueError(f"window of {width} bytes in a buffer of {len(buf)}")
    return np.ndarray((len(buf) - width + 1,), np.dtype((np.void, width)), buffer=buf, strides=(1,))


def gather_rows(
    buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], width: int
) -> npt.NDArray[np.uint8]:
    """The ``width`` bytes at each of ``starts`` in ``buf``, as a (len(starts), width) matrix."""
    if width == 0:
        return np.zeros((len(starts), 0), dtype=np.uint8)  # empty payloads
    return windows(buf, width)[starts].view(np.uint8).reshape(len(starts), width)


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
    log_ns: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    n: int = 0
    _runs: list[tuple[int, int, int]] = field(default_factory=list)  # (payload, record, bytes)
    _run_bytes: list[npt.NDArray[np.void]] = field(default_factory=list)  # each run's bytes
    _run_dtypes: list[np.dtype[np.void]] = field(default_factory=list)  # each run's fields
    _keep: list[str] = field(default_factory=list)  # the kept fields, in payload order

    def add(
        self,
        ch: Channel,
        buf: npt.NDArray[np.uint8],
        starts: npt.NDArray[np.int64],
        size: int,
        log_ns: npt.NDArray[np.int64],
    ) -> None:
        """Decode the ``size``-byte payloads at ``starts`` of ``buf`` into the next records.

        NotFixedLayout when they differ from the layout. The payloads are never copied whole:
        their constant bytes are checked in one gather of the few leading bytes that hold them,
        and each kept run of fields is gathered into its own array.
        """
        if self.layout is None:
            assert ch.fielddefs is not None
            first = int(starts[0])
            self._start(ch, buf[first : first + size].tobytes(), len(starts))
        assert self.layout is not None
        if size != self.layout.size:
            raise NotFixedLayout(
                f"{self.layout.typename}: payloads of {size} bytes, layout has {self.layout.size}"
            )
        where, want = self.layout.constant_bytes
        if len(where):
            lead = gather_rows(buf, starts, int(where.max()) + 1)
            same = lead[:, where] == want
            if not same.all():
                column = int(np.flatnonzero(~same.all(axis=0))[0])
                raise NotFixedLayout(
                    f"{self.layout.typename}: bytes at offset {int(where[column])} vary"
                )
        k, n = len(starts), self.n
        if n + k > len(self.log_ns):
            self._grow(max(n + k, 2 * len(self.log_ns)))
        # The kept fields are the few contiguous byte runs they form in the payload (an
        # Odometry's 15 fields are 3 runs): one gather per run and chunk group, no row copy.
        # (np.take would first copy the whole window view into a contiguous array.)
        for (src, _dst, length), out in zip(self._runs, self._run_bytes, strict=True):
            out[n : n + k] = windows(buf, length)[starts + src]
        self.log_ns[n : n + k] = log_ns
        self.n = n + k

    def _start(self, ch: Channel, payload: bytes, k: int) -> None:
        """The layout (from the first payload), the kept fields' runs and their arrays."""
        assert ch.fielddefs is not None
        self.layout = layout_from_payload(ch.fielddefs, ch.typename, payload)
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
        # Each run's fields, at their offsets within the run: a run's bytes view as records.
        self._run_dtypes = []
        for _src, dst, length in self._runs:
            inside = [n for n in keep if dst <= packed[n][1] < dst + length]
            self._run_dtypes.append(
                np.dtype(
                    {
                        "names": inside,
                        "formats": [packed[n][0] for n in inside],
                        "offsets": [packed[n][1] - dst for n in inside],
                        "itemsize": length,
                    }
                )
            )
        self._keep = keep
        capacity = max(self.capacity, k)
        self._run_bytes = [np.empty(capacity, np.dtype((np.void, n))) for _, _, n in self._runs]
        self.log_ns = np.empty(capacity, dtype=np.int64)

    def _grow(self, size: int) -> None:
        """More rows than the indexes announced: every array to ``size`` rows."""
        n = self.n
        grown = []
        for old in self._run_bytes:
            new = np.empty(size, old.dtype)
            new[:n] = old[:n]
            grown.append(new)
        self._run_bytes = grown
        self.log_ns = np.concatenate([self.log_ns[:n], np.empty(size - n, np.int64)])

    def columns(self) -> dict[str, npt.NDArray[Any]]:
        """Field columns of the records gathered so far (views), constant strings included."""
        assert self.layout is not None
        views: dict[str, npt.NDArray[Any]] = {}
        for run, dtype in zip(self._run_bytes, self._run_dtypes, strict=True):
            records = run[: self.n].view(dtype).reshape(self.n)
            views.update({name: records[name] for name in dtype.names or ()})
        out = {name: views[name] for name in self._keep}  # in payload order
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
