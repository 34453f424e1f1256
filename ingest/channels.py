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


@dataclass(frozen=True)
class _Field:
    """One kept field of a fixed layout: where it sits in its block's rows, and its type."""

    name: str
    dtype: np.dtype[Any]  # the field's dtype (a subarray for fixed arrays, e.g. (6,) rpm)
    within: int  # byte offset inside its block's row


@dataclass
class _Block:
    """Adjacent kept fields of one element size, gathered together: one gather a message.

    A gather walks the chunk group's records once per call, and the records (hundreds of bytes
    apart, a group larger than the caches) cost more than the bytes copied: a ControllerState's
    16 kept fields are 3 blocks, about a third less ingest time in the main thread. The fields
    share an element size, so each stays aligned inside the block's rows.
    """

    offset: int  # of the first field, in the payload
    width: int  # bytes per row
    fields: list[_Field]
    store: npt.NDArray[np.void]  # (capacity,) items of ``width`` bytes: the rows gathered

    def column(self, f: _Field, n: int) -> npt.NDArray[Any]:
        """Field ``f``'s first ``n`` values, typed (a view of ``store``)."""
        if not self.width:  # an empty fixed array (float64[0]) has no bytes
            return np.empty((n, *f.dtype.shape), f.dtype.base)
        rows = self.store[:n].view(np.uint8).reshape(n, self.width)
        cut = rows[:, f.within : f.within + f.dtype.itemsize]
        return cut.view(f.dtype.base).reshape((n, *f.dtype.shape))

    def grow(self, n: int, size: int) -> None:
        """Room for ``size`` rows, the first ``n`` kept."""
        grown = _rows(size, self.width)
        grown[:n] = self.store[:n]
        self.store = grown


def _rows(count: int, width: int) -> npt.NDArray[np.void]:
    """Room for ``count`` rows of ``width`` bytes, as the items a gather writes."""
    return np.empty(count, np.dtype((np.void, width)))


def _blocks(fields: list[tuple[str, int, np.dtype[Any]]], capacity: int) -> list[_Block]:
    """The kept (name, payload offset, dtype) fields joined into ``_Block``s, in payload order."""
    runs: list[tuple[int, list[_Field]]] = []  # (payload offset, fields) of each block
    end = -1  # payload offset just past the last block (-1: none, or an empty field)
    for name, offset, dtype in sorted(fields, key=lambda f: f[1]):
        joins = bool(dtype.itemsize) and offset == end
        if joins and runs[-1][1][0].dtype.base.itemsize == dtype.base.itemsize:
            runs[-1][1].append(_Field(name, dtype, offset - runs[-1][0]))
        else:
            runs.append((offset, [_Field(name, dtype, 0)]))
        end = offset + dtype.itemsize if dtype.itemsize else -1
    blocks = []
    for offset, members in runs:
        width = members[-1].within + members[-1].dtype.itemsize
        blocks.append(_Block(offset, width, members, _rows(capacity, width)))
    return blocks


@dataclass
class Bulk:
    """One fixed-layout channel's decoded fields, preallocated and filled chunk by chunk.

    ``prefixes`` names the fields kept (None: all); ``capacity`` is the expected message count
    (exact from the message indexes; the arrays grow if more arrive). The kept fields are
    gathered in blocks of adjacent fields (``_Block``), not whole records: a field's column is
    a view strided through its block's rows, a few fields wide, as the tables' columns of a
    vector field are strided through the vector anyway.
    """

    prefixes: tuple[str, ...] | None
    capacity: int
    layout: FixedLayout | None = None
    log_ns: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    n: int = 0
    _blocks: list[_Block] = field(default_factory=list)  # the kept fields, in payload order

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
        and each kept field is gathered straight into its column (one copy of its bytes).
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
        # One whole-item gather per block and chunk group: ~10 ns a message.
        # (np.take would first copy the whole window view into a contiguous array.)
        for b in self._blocks:
            if b.width:  # an empty fixed array (float64[0]) has no bytes to copy
                b.store[n : n + k] = windows(buf, b.width)[starts + b.offset]
        self.log_ns[n : n + k] = log_ns
        self.n = n + k

    def _start(self, ch: Channel, payload: bytes, k: int) -> None:
        """The layout (from the first payload), the kept fields and their columns."""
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
        capacity = max(self.capacity, k)
        kept = [(name, fields[name][1], fields[name][0]) for name in keep]
        self._blocks = _blocks(kept, capacity)
        self.log_ns = np.empty(capacity, dtype=np.int64)

    def _grow(self, size: int) -> None:
        """More rows than the indexes announced: every column to ``size`` rows."""
        n = self.n
        for b in self._blocks:
            b.grow(n, size)
        self.log_ns = np.concatenate([self.log_ns[:n], np.empty(size - n, np.int64)])

    def columns(self) -> dict[str, npt.NDArray[Any]]:
        """Field columns of the records gathered so far (views), constant strings included."""
        assert self.layout is not None
        out = {f.name: b.column(f, self.n) for b in self._blocks for f in b.fields}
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
