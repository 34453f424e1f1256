"""Read ROS logs (MCAP with embedded ros2msg schemas, ROS 1 bags, ROS 2 bag folders) into tables.

Tables come back with the columns of ``TABLE_COLUMNS`` except time, which is ``t_ns`` (int64 ns,
header stamp or px4 ``timestamp``; a zero stamp falls back to log time); the front-end picks the
clock origin.

MCAP is read by this module's own record walker: it needs the raw payloads in bulk, not one
Python object per message. With a valid summary it reads the footer, the summary and every
chunk's message indexes first (a few bytes per message), which give the channels, their types
and exact message counts; the topics feeding tables are then chosen, and the chunks are streamed
one at a time (seek, inflate, gather, free). Messages of a fixed-layout topic are located with
numpy, decoded with one structured dtype built from the *embedded* schema (``logformat.cdr``)
and copied into a per-topic array preallocated from the counts, keeping only the fields the
table's converter reads; other topics keep their payloads for rosbags, one message at a time,
with types registered from the same embedded schema. Without a valid summary (recorder died,
file cut) the walker scans records sequentially and recovers every complete message, including
those at the start of a cut chunk. Chunks failing their CRC are skipped; the message index
records after them say how many messages were lost. Every chunk is inflated within the limits of
``inflate`` (declared size capped, output bounded by it; ``docs/logs.md#damage``).

ROS 1 bags and ROS 2 bag folders are read by rosbags, after ``bag1_scan`` has walked a ROS 1
bag's record headers (chunk sizes checked, rosbags' decompressors bounded) or every chunk of a
ROS 2 bag's MCAP storage has been inflated within the limits. A ROS 1 bag without a usable index
(recorder died, file cut) is read chunk by chunk from the start instead, as ``rosbag reindex``
does.
"""

from __future__ import annotations

import contextlib
import functools
import struct
import zlib
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

import numpy as np
import numpy.typing as npt
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, ChunkIndex, Metadata, MetadataIndex, Schema
from rosbags.typesys import Stores, get_typestore

from fahex_analysis.errors import FahexError, LogFormatError, MissingSignalError
from fahex_analysis.flightlog import REQUIRED_TABLES, TABLE_COLUMNS, Provenance
from fahex_analysis.ingest import bag1_scan
from fahex_analysis.ingest.errtext import lost_data_note, one_line
from fahex_analysis.ingest.inflate import chunk_limit_problem, inflate
from fahex_analysis.ingest.topics import ACCEPTED_TYPES, NOT_BY_TYPE, TopicMap
from fahex_analysis.logformat.cdr import FixedLayout, NotFixedLayout, layout_from_payload
from fahex_analysis.logformat.messages import MSG_DEFINITIONS, parse_schema
from fahex_analysis.logformat.tables import (
    CONVERTERS,
    FIELDS_USED,
    TIME_FIELDS,
    empty_table_ns,
    sample_times_ns,
    uses_field,
)

if TYPE_CHECKING:  # rosbags' reader stack (~0.1 s) loads only for ROS 1/2 bags, not for MCAP
    from rosbags.highlevel import AnyReader

MAGIC = b"\x89MCAP0\r\n"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_METADATA, _OP_METADATA_INDEX = 7, 8, 0x0C, 0x0D
_OP_DATA_END, _OP_MAX = 0x0F, 0x0F
_FOOTER_SIZE = 1 + 8 + 20
_MESSAGE_HEAD = 31  # opcode, length, channel, sequence, log time, publish time
# Errors that corrupt bytes can provoke inside parsers and decoders; turned into warnings or
# LogFormatError at the boundary of the unit that failed.
_DATA_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    KeyError,
    IndexError,
    TypeError,
    struct.error,
    OverflowError,
    UnicodeDecodeError,
    McapError,
    zstandard.ZstdError,
    RuntimeError,
    AssertionError,
    MemoryError,
)
_PARTIAL_ERRORS: tuple[type[BaseException], ...] = (*_DATA_ERRORS, EOFError)
# Topic-name hints that a pose comes from motion capture, preferred when searching by type.
_MOCAP_HINTS = ("vrpn", "mocap", "vicon", "optitrack", "vision", "qualisys")

# What a channel's messages are gathered for: "raw" keeps payloads (bags, scans, per-message
# decoding), "bulk" fills a _Bulk, "count" only counts them (topics feeding no table), "skip"
# ignores them (a second pass for other channels), "failed" waits for that second pass.
_RAW, _BULK, _COUNT, _SKIP, _FAILED = "raw", "bulk", "count", "skip", "failed"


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
class _Bulk:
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

    def add(self, ch: _Channel, rows: npt.NDArray[np.uint8], log_ns: npt.NDArray[np.int64]) -> None:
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
class _Channel:
    """One topic's raw messages, whatever the container: log times and payloads."""

    topic: str
    typename: str
    fielddefs: dict[str, Any] | None  # None: schema missing or unparseable
    encoding: str  # "cdr" or "ros1"
    schema_error: str = ""
    count: int = 0  # messages read (before an indexed MCAP is streamed: messages indexed)
    mode: str = _RAW
    bulk: _Bulk | None = None
    log_parts: list[npt.NDArray[np.int64]] = field(default_factory=list)
    payload_parts: list[npt.NDArray[np.uint8] | list[bytes]] = field(default_factory=list)


def read_ros_log(
    path: Path,
    topic_map: TopicMap,
    provenance: Provenance,
    *,
    required: Sequence[str] = REQUIRED_TABLES,
    bulk: bool = True,
) -> dict[str, pd.DataFrame]:
    """Tables (``t_ns`` int64 ns instead of ``t``) from an MCAP, a ROS 1 bag or a ROS 2 bag folder.

    Fills ``provenance.message_counts`` (per topic), ``provenance.metadata`` (the MCAP
    ``fahex_run`` record) and warnings. Tables in ``required`` that are found neither by topic
    nor by message type raise MissingSignalError; the others come back empty. ``bulk=False``
    forces per-message decoding (for tests and benchmarks). Raises LogFormatError for anything
    that is not a readable ROS log.
    """
    path = Path(path)
    try:
        if _is_mcap(path):
            with open(path, "rb") as fh:
                walker = _McapWalker(path, fh, provenance)
                channels = walker.open()
                collect = walker.collect if walker.indexed else None
                return _tables(path, channels, collect, topic_map, provenance, required, bulk)
        channels = _read_channels(path, provenance)
        return _tables(path, channels, None, topic_map, provenance, required, bulk)
    except FahexError:
        raise
    except OSError as exc:
        raise LogFormatError(path, f"cannot read: {exc.strerror or exc}") from exc
    except _DATA_ERRORS as exc:
        raise LogFormatError(
            path, f"unreadable ROS log ({type(exc).__name__}: {one_line(exc)})"
        ) from exc


def _is_mcap(path: Path) -> bool:
    if path.is_dir():
        return False
    with open(path, "rb") as fh:
        head = fh.read(16)
    if not head:
        raise LogFormatError(path, "empty file")
    return head.startswith(MAGIC)


def _read_channels(path: Path, provenance: Provenance) -> list[_Channel]:
    if path.is_dir():
        return _read_bag2(path, provenance)
    with open(path, "rb") as fh:
        head = fh.read(16)
    if head.startswith(ROSBAG1_MAGIC):
        return _read_bag1(path, provenance)
    if path.suffix in (".db3", ".mcap", ".yaml") and (path.parent / "metadata.yaml").exists():
        return _read_bag2(path.parent, provenance)
    raise LogFormatError(path, "not an MCAP file, ROS 1 bag or ROS 2 bag folder (unknown magic)")


# ---------------------------------------------------------------------------------------------
# MCAP


def _record(data: bytes, pos: int, end: int) -> tuple[int, int, int]:
    """(opcode, body start, body end) of the record at ``pos``; ValueError if it overruns."""
    if pos + 9 > end:
        raise ValueError(f"record header at byte {pos} overruns the section")
    op = data[pos]
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    if pos + 9 + length > end:
        raise ValueError(f"record at byte {pos} (opcode {op:#x}) overruns the section")
    return op, pos + 9, pos + 9 + length


def _stream(data: bytes, start: int, stop: int) -> ReadDataStream:
    return ReadDataStream(BytesIO(data[start:stop]))


def _windows(buf: npt.NDArray[np.uint8], width: int) -> npt.NDArray[np.uint8]:
    """Every ``width``-byte window of ``buf`` as rows of a strided view (no copy).

    What ``sliding_window_view(buf, width)`` gives, without its ~0.1 ms of argument checks,
    which ran several times per chunk and channel. Row gathers from it copy whole rows with no
    (n, width) index array.
    """
    if width == 0:
        return np.zeros((len(buf) + 1, 0), dtype=np.uint8)  # empty payloads
    if width > len(buf):
        raise ValueError(f"window of {width} bytes in a buffer of {len(buf)}")
    return np.ndarray((len(buf) - width + 1, width), np.uint8, buffer=buf, strides=(1, 1))


@dataclass
class _ChunkPlan:
    """A chunk to stream: its index, and message record offsets by channel (None: walk it)."""

    index: ChunkIndex
    offsets: dict[int, npt.NDArray[np.int64]] | None


class _McapWalker:
    """Reads the message records of an MCAP file into per-channel batches.

    ``open`` reads what describes the file; with a usable summary (``indexed``) the messages are
    read afterwards by ``collect``, for the modes set on the channels; otherwise ``open`` has
    already scanned the whole file.
    """

    def __init__(self, path: Path, fh: BinaryIO, provenance: Provenance) -> None:
        self.path = path
        self.fh = fh
        self.size = fh.seek(0, 2)
        self.provenance = provenance
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.out: dict[int, _Channel] = {}
        self.metadata: dict[str, str] = {}
        self.orphans = 0  # messages on channels never declared
        self.indexed = False
        self.plan: list[_ChunkPlan] = []
        self.quiet = False  # a second pass over chunks already reported on

    def read_at(self, offset: int, length: int) -> bytes:
        """``length`` bytes at ``offset`` (fewer at the end of the file)."""
        # Clamped to the file: a length field of a damaged index must not size an allocation.
        length = min(length, self.size - offset)
        if offset < 0 or length <= 0:
            return b""
        self.fh.seek(offset)
        return self.fh.read(length)

    def open(self) -> list[_Channel]:
        """Every declared channel; message counts from the indexes, or messages already read."""
        summary = self._summary()
        if summary is not None:
            self.indexed = self._index(*summary)
        if not self.indexed:
            self.schemas.clear()
            self.channels.clear()
            self.metadata.clear()
            self._scan(self.read_at(0, self.size))
        if not self.schemas and not self.channels:
            raise LogFormatError(self.path, "MCAP file holds no schemas or channels")
        self.provenance.metadata.update(self.metadata)
        if not self.indexed:
            self._report_orphans()
        result: list[_Channel] = []
        for cid in sorted(self.channels):
            ch = self._out(cid)
            if ch is not None:
                result.append(ch)
        return result

    def collect(self) -> None:
        """Stream the chunks, gathering each channel's messages as its ``mode`` says."""
        for ch in self.out.values():
            ch.count = 0
        self._pass()
        self._report_orphans()
        failed = [ch for ch in self.out.values() if ch.mode == _FAILED]
        if failed:
            # A layout that changed mid-log: read those channels again, payload by payload.
            others = {id(ch): ch.mode for ch in self.out.values()}
            for ch in self.out.values():
                ch.mode = _SKIP
            for ch in failed:
                ch.mode, ch.bulk, ch.count = _RAW, None, 0
            self.quiet = True
            self._pass()
            for ch in self.out.values():
                if ch.mode == _SKIP:
                    ch.mode = others[id(ch)]

    def _report_orphans(self) -> None:
        if self.orphans:
            self.provenance.warn(f"{self.orphans} messages on undeclared channels ignored")
            self.orphans = 0

    def _take(self, op: int, data: bytes, start: int, stop: int) -> None:
        """Register schema/channel/metadata records (others are ignored here)."""
        if op == _OP_SCHEMA:
            schema = Schema.read(_stream(data, start, stop))
            self.schemas.setdefault(schema.id, schema)
        elif op == _OP_CHANNEL:
            channel = Channel.read(_stream(data, start, stop))
            self.channels.setdefault(channel.id, channel)
        elif op == _OP_METADATA:
            meta = Metadata.read(_stream(data, start, stop))
            if meta.name == "fahex_run":
                self.metadata.update(meta.metadata)

    # -- summary / indexed reading -----------------------------------------------------------

    def _summary(self) -> tuple[list[ChunkIndex], list[MetadataIndex]] | None:
        """Chunk and metadata indexes from a valid footer + summary, or None (then scan)."""
        footer = self.size - len(MAGIC) - _FOOTER_SIZE
        tail = self.read_at(footer, _FOOTER_SIZE + len(MAGIC)) if footer >= len(MAGIC) else b""
        if len(tail) < _FOOTER_SIZE + len(MAGIC) or tail[-8:] != MAGIC or tail[0] != _OP_FOOTER:
            self.provenance.warn(
                f"{self.path.name}: no MCAP footer (recording did not end cleanly); "
                "recovering messages by sequential scan"
            )
            return None
        summary_start, _summary_offsets, crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0:
            return None  # valid file without summary: a scan reads it all
        if not len(MAGIC) <= summary_start <= footer:
            self.provenance.warn(f"{self.path.name}: footer points outside the file; scanning")
            return None
        blob = self.read_at(summary_start, footer + 9 + 16 - summary_start)
        if crc and zlib.crc32(blob) != crc:
            self.provenance.warn(f"{self.path.name}: summary CRC mismatch; scanning instead")
            return None
        chunks: list[ChunkIndex] = []
        metas: list[MetadataIndex] = []
        pos, end = 0, footer - summary_start
        try:
            while pos < end:
                op, start, stop = _record(blob, pos, end)
                if op == _OP_CHUNK_INDEX:
                    chunks.append(ChunkIndex.read(_stream(blob, start, stop)))
                elif op == _OP_METADATA_INDEX:
                    metas.append(MetadataIndex.read(_stream(blob, start, stop)))
                else:
                    self._take(op, blob, start, stop)
                pos = stop
        except _DATA_ERRORS as exc:
            self.provenance.warn(f"{self.path.name}: unreadable summary ({exc}); scanning")
            return None
        if not chunks:
            return None
        return chunks, metas

    def _index(self, chunks: list[ChunkIndex], metas: list[MetadataIndex]) -> bool:
        """Metadata, channels and per-chunk message offsets; False: scan the file instead."""
        for meta in metas:
            try:
                data = self.read_at(meta.offset, meta.length)
                op, start, stop = _record(data, 0, len(data))
                if op == _OP_METADATA:
                    self._take(op, data, start, stop)
            except _DATA_ERRORS as exc:
                self.provenance.warn(f"{self.path.name}: unreadable metadata record ({exc})")
        if not self.channels or not self.schemas:
            # Summary without repeated schemas/channels: they are in the data section.
            self._scan_top_level()
        if not self.channels:
            return False  # declared only inside chunks: a full scan finds them
        counts: dict[int, int] = {}
        for index in sorted(chunks, key=lambda c: c.chunk_start_offset):
            offsets = self._message_offsets(index)
            self.plan.append(_ChunkPlan(index, offsets))
            for cid, o in (offsets or {}).items():
                counts[cid] = counts.get(cid, 0) + len(o)
        for cid in self.channels:
            ch = self._out(cid)
            if ch is not None:
                ch.count = counts.get(cid, 0)
        return True

    def top_level_records(self) -> Iterator[tuple[int, int, int]]:
        """(opcode, offset, body length) of each record outside chunks, up to the data end."""
        pos = len(MAGIC)
        while pos + 9 <= self.size:
            head = self.read_at(pos, 9)
            op = head[0]
            (length,) = struct.unpack_from("<Q", head, 1)
            if op == 0 or op > _OP_MAX or op in (_OP_FOOTER, _OP_DATA_END):
                return
            yield op, pos, length
            pos += 9 + length

    def _scan_top_level(self) -> None:
        """Schema, channel and metadata records outside chunks, skipping over everything else."""
        for op, pos, length in self.top_level_records():
            if op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
                body = self.read_at(pos + 9, length)
                with contextlib.suppress(*_DATA_ERRORS):
                    self._take(op, body, 0, len(body))

    def _message_offsets(self, index: ChunkIndex) -> dict[int, npt.NDArray[np.int64]] | None:
        """Message record offsets inside the chunk by channel, from its message indexes."""
        if not index.message_index_offsets:
            return None
        base = index.chunk_start_offset + index.chunk_length
        region = self.read_at(base, index.message_index_length)
        out: dict[int, npt.NDArray[np.int64]] = {}
        for cid, offset in index.message_index_offsets.items():
            pos = offset - base
            if pos < 0:
                return None
            try:
                op, start, stop = _record(region, pos, len(region))
            except ValueError:
                return None
            if op != _OP_MESSAGE_INDEX or stop - start < 6:
                return None
            (records_len,) = struct.unpack_from("<I", region, start + 2)
            if start + 6 + records_len > stop or records_len % 16:
                return None
            entries = np.frombuffer(region, dtype="<u8", count=records_len // 8, offset=start + 6)
            out[int(cid)] = entries[1::2].astype(np.int64)
        return out

    def _pass(self) -> None:
        """Stream every chunk of the plan once, gathering its messages."""
        for plan in self.plan:
            index = plan.index
            pos = index.chunk_start_offset
            channels = plan.offsets.keys() if plan.offsets is not None else self.out.keys()
            if all(self.out[c].mode == _SKIP for c in channels if c in self.out):
                continue
            lost = sum(len(o) for o in plan.offsets.values()) if plan.offsets else None
            try:
                data = self.read_at(pos, index.chunk_length)
                op, start, stop = _record(data, 0, len(data))
                if op != _OP_CHUNK:
                    raise ValueError(f"no chunk at byte {pos}")
                inner = self._inflate(data, start, stop, pos, index.uncompressed_size)
            except FahexError:
                raise
            except _DATA_ERRORS as exc:
                if not self.quiet:
                    self._lost_chunk(pos, exc, lost)
                continue
            del data
            offsets = None
            if plan.offsets is not None and plan.offsets:
                if self._gather_indexed(inner, plan.offsets):
                    del inner
                    continue
                offsets = np.unique(np.concatenate(list(plan.offsets.values())))
                if offsets.max() + _MESSAGE_HEAD > len(inner):
                    offsets = None
            self._gather_chunk(inner, offsets, pos)
            del inner  # one chunk inflated at a time

    # -- sequential scan -----------------------------------------------------------------------

    def _scan(self, data: bytes) -> None:
        """Walk records from the start; recover what is complete; stop at the first damage."""
        n = len(data)
        pos = len(MAGIC)
        lost: tuple[int, BaseException] | None = None  # a skipped chunk awaiting its indexes
        lost_count: int | None = None
        loose: list[int] = []  # message records outside chunks
        while pos < n:
            if pos + 9 > n:
                self.provenance.warn(f"{self.path.name}: file ends inside a record header")
                break
            op = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            if op == 0 or op > _OP_MAX:
                self.provenance.warn(
                    f"{self.path.name}: unknown record opcode {op:#x} at byte {pos}; "
                    "the rest of the file is unreadable"
                )
                break
            start, stop = pos + 9, pos + 9 + length
            if stop > n:
                if op == _OP_CHUNK:
                    self._partial_chunk(data, start, n, pos)
                else:
                    self.provenance.warn(
                        f"{self.path.name}: file cut inside a record (opcode {op:#x}) at byte {pos}"
                    )
                break
            if op == _OP_MESSAGE_INDEX and lost is not None:
                # The skipped chunk's message indexes follow it: they count what it held.
                count = _index_record_count(data, start, stop)
                lost_count = None if count is None or lost_count is None else lost_count + count
                pos = stop
                continue
            if lost is not None:
                self._lost_chunk(lost[0], lost[1], lost_count or None)
                lost = None
            if op in (_OP_FOOTER, _OP_DATA_END):
                break
            try:
                if op == _OP_CHUNK:
                    try:
                        inner = self._inflate(data, start, stop, pos)
                    except FahexError:
                        raise
                    except _DATA_ERRORS as exc:
                        lost, lost_count = (pos, exc), 0
                    else:
                        self._gather_chunk(inner, None, pos)
                        del inner  # one chunk inflated at a time
                elif op == _OP_MESSAGE:
                    loose.append(pos)
                elif op != _OP_MESSAGE_INDEX:
                    self._take(op, data, start, stop)
            except FahexError:
                raise
            except _DATA_ERRORS as exc:
                self.provenance.warn(f"{self.path.name}: bad record at byte {pos} skipped ({exc})")
            pos = stop
        if lost is not None:
            self._lost_chunk(lost[0], lost[1], lost_count or None)
        if loose:
            buf = np.frombuffer(data, dtype=np.uint8)
            self._gather(data, buf, np.asarray(loose, dtype=np.int64), 0)

    def _partial_chunk(self, data: bytes, start: int, stop: int, pos: int) -> None:
        """Recover the complete messages at the start of a chunk cut by the end of the file."""
        try:
            stream = _stream(data, start, stop)
            _t0, _t1, size, _crc = (stream.read8(), stream.read8(), stream.read8(), stream.read4())
            compression = stream.read(stream.read4()).decode()
            compressed = stream.read8()
            body = data[start + stream.count : stop]
            self._check_limit(pos, compression, size, compressed)
            # Bounded by the declared size: the cut stream's decodable start, never more.
            inner = inflate(compression, body, size, partial=True)
        except FahexError:
            raise
        except _PARTIAL_ERRORS as exc:
            self.provenance.warn(
                f"{self.path.name}: file cut inside a chunk at byte {pos}; "
                f"nothing recovered ({one_line(exc)})"
            )
            self.provenance.count("mcap.truncated_chunk", 1)
            return
        recovered, used = self._gather_chunk(inner, None, pos, partial=True)
        lost = "an unknown number of"
        if recovered and used:
            lost = f"about {max(0, round((size - used) / (used / recovered)))}"
        self.provenance.warn(
            f"{self.path.name}: file cut inside a chunk at byte {pos}: recovered {recovered} "
            f"messages from it, {lost} lost"
        )
        self.provenance.count("mcap.truncated_chunk", 1)

    # -- chunks ----------------------------------------------------------------------------------

    def _inflate(
        self, data: bytes, start: int, stop: int, pos: int, indexed_size: int | None = None
    ) -> bytes:
        """The records inside the chunk record ``data[start:stop]`` (at file byte ``pos``).

        ValueError when the chunk is damaged (skipped by the callers); LogFormatError when it
        declares more than ``inflate.chunk_limit_problem`` allows (the file is refused).
        """
        chunk = Chunk.read(_stream(data, start, stop))
        if indexed_size is not None and chunk.uncompressed_size != indexed_size:
            # Header and chunk index disagree: a damaged header, not a bomb; skip the chunk.
            raise ValueError(
                f"chunk header says {chunk.uncompressed_size} bytes, its index {indexed_size}"
            )
        self._check_limit(pos, chunk.compression, chunk.uncompressed_size, len(chunk.data))
        inner = inflate(chunk.compression, chunk.data, chunk.uncompressed_size)
        if len(inner) != chunk.uncompressed_size:
            raise ValueError("chunk size differs from its header")
        if chunk.uncompressed_crc and zlib.crc32(inner) != chunk.uncompressed_crc:
            raise ValueError("CRC mismatch")
        return inner

    def _check_limit(self, pos: int, compression: str, declared: int, compressed: int) -> None:
        """Refuse the file when a chunk declares more than the inflation limits allow."""
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"unknown chunk compression {compression!r}")
        problem = chunk_limit_problem(declared, compressed) if compression else None
        if problem is not None:
            raise LogFormatError(self.path, f"MCAP chunk at byte {pos} {problem}")

    def _lost_chunk(self, pos: int, exc: BaseException, lost: int | None) -> None:
        what = f"{lost} messages" if lost is not None else "an unknown number of messages"
        self.provenance.warn(
            f"{self.path.name}: corrupt chunk at byte {pos} skipped ({exc}); {what} lost"
        )
        self.provenance.count("mcap.corrupt_chunks", 1)
        if lost:
            self.provenance.count("mcap.lost_messages", lost)

    def _gather_chunk(
        self, inner: bytes, offsets: npt.NDArray[np.int64] | None, pos: int, partial: bool = False
    ) -> tuple[int, int]:
        """Collect the chunk's messages; (messages recovered, bytes of complete records)."""
        used = len(inner)
        if offsets is None:
            found: list[int] = []
            p = 0
            n = len(inner)
            while p + 9 <= n:
                op = inner[p]
                (length,) = struct.unpack_from("<Q", inner, p + 1)
                if p + 9 + length > n or op == 0 or op > _OP_MAX:
                    if not partial and not self.quiet:
                        self.provenance.warn(
                            f"{self.path.name}: chunk at byte {pos} has a bad record"
                        )
                    break
                if op == _OP_MESSAGE:
                    found.append(p)
                else:
                    with contextlib.suppress(*_DATA_ERRORS):
                        self._take(op, inner, p + 9, p + 9 + length)
                p += 9 + length
            used = p
            offsets = np.asarray(found, dtype=np.int64)
        buf = np.frombuffer(inner, dtype=np.uint8)
        return self._gather(inner, buf, offsets, pos), used

    def _gather(
        self, data: bytes, buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64], pos: int
    ) -> int:
        """Hand the message records at ``offsets`` of ``data`` to their channels, by channel."""
        if len(offsets) == 0:
            return 0
        warn = not self.quiet
        if len(buf) < _MESSAGE_HEAD or offsets.max() + _MESSAGE_HEAD > len(buf):
            keep = offsets + _MESSAGE_HEAD <= len(buf)
            if warn:
                self.provenance.warn(
                    f"{self.path.name}: {int((~keep).sum())} message records past the end of "
                    f"the chunk at byte {pos} skipped"
                )
            offsets = offsets[keep]
            if len(offsets) == 0:
                return 0
        head = _windows(buf, _MESSAGE_HEAD)[offsets]
        ok = head[:, 0] == _OP_MESSAGE
        length = np.ascontiguousarray(head[:, 1:9]).view("<u8").ravel().astype(np.int64)
        ok &= (length >= _MESSAGE_HEAD - 9) & (offsets + 9 + length <= len(data))
        if not ok.all():
            if warn:
                self.provenance.warn(
                    f"{self.path.name}: {int((~ok).sum())} malformed message records in chunk "
                    f"at byte {pos} skipped"
                )
            offsets, head, length = offsets[ok], head[ok], length[ok]
        channel = np.ascontiguousarray(head[:, 9:11]).view("<u2").ravel()
        log_ns = np.ascontiguousarray(head[:, 15:23]).view("<u8").ravel().astype(np.int64)
        size = length - (_MESSAGE_HEAD - 9)
        for cid in np.unique(channel).tolist():
            sel = channel == cid
            out = self._out(int(cid))
            if out is None:
                if warn:
                    self.orphans += int(sel.sum())
                continue
            self._hand(out, data, buf, offsets[sel], size[sel], log_ns[sel])
        return len(offsets)

    def _gather_indexed(self, data: bytes, by_channel: dict[int, npt.NDArray[np.int64]]) -> bool:
        """Hand each channel the records its message index lists; False: walk by headers instead.

        The fast path of an undamaged chunk: no sort of all offsets, no split by channel. Every
        record is checked as ``_gather`` checks it (opcode, length inside the chunk) and must
        carry the channel id its index names; on any doubt nothing is handed over and the
        caller gathers the chunk through ``_gather``, which warns and skips what is damaged.
        """
        n_data = len(data)
        buf = np.frombuffer(data, dtype=np.uint8)
        if n_data < _MESSAGE_HEAD:
            return False
        heads = _windows(buf, _MESSAGE_HEAD)
        todo: list[tuple[_Channel, npt.NDArray[np.int64], npt.NDArray[np.int64], Any]] = []
        for cid, o in by_channel.items():
            if not len(o):
                continue
            out = self._out(int(cid))
            if out is None:
                return False  # orphans: counted by the general path
            if len(o) > 1 and not bool((o[1:] > o[:-1]).all()):
                o = np.unique(o)  # record order, each record once (as the general path has it)
            if int(o[0]) < 0 or int(o[-1]) + _MESSAGE_HEAD > n_data:
                return False
            head = heads[o]
            length = np.ascontiguousarray(head[:, 1:9]).view("<u8").ravel()
            channel = np.ascontiguousarray(head[:, 9:11]).view("<u2").ravel()
            # uint64 compare first: a damaged huge length must not wrap when made int64.
            ok = (head[:, 0] == _OP_MESSAGE) & (channel == cid) & (length <= n_data)
            if not bool(ok.all()):
                return False
            length = length.astype(np.int64)
            if not bool(((length >= _MESSAGE_HEAD - 9) & (o + 9 + length <= n_data)).all()):
                return False
            todo.append((out, o, length - (_MESSAGE_HEAD - 9), head))
        for out, o, size, head in todo:
            if out.mode in (_SKIP, _FAILED):
                continue
            log_ns = np.ascontiguousarray(head[:, 15:23]).view("<u8").ravel().astype(np.int64)
            self._hand(out, data, buf, o, size, log_ns)
        return True

    def _hand(
        self,
        out: _Channel,
        data: bytes,
        buf: npt.NDArray[np.uint8],
        o: npt.NDArray[np.int64],
        s: npt.NDArray[np.int64],
        log_ns: npt.NDArray[np.int64],
    ) -> None:
        """Give one channel its message records (offsets ``o``, payload sizes ``s``) of a chunk."""
        if out.mode in (_SKIP, _FAILED):
            return
        out.count += len(o)
        if out.mode == _COUNT:
            return
        uniform = bool(len(s)) and bool((s == s[0]).all())
        if out.mode == _BULK:
            assert out.bulk is not None
            if uniform:
                rows = _windows(buf, int(s[0]))[o + _MESSAGE_HEAD]
                try:
                    out.bulk.add(out, rows, log_ns)
                    return
                except NotFixedLayout:
                    pass
            if out.bulk.n:
                out.mode = _FAILED  # read again in a second pass, payload by payload
                return
            out.mode, out.bulk = _RAW, None
        out.log_parts.append(log_ns)
        if uniform:
            out.payload_parts.append(_windows(buf, int(s[0]))[o + _MESSAGE_HEAD])
        else:
            out.payload_parts.append(
                [
                    data[a + _MESSAGE_HEAD : a + _MESSAGE_HEAD + b]
                    for a, b in zip(o.tolist(), s.tolist(), strict=True)
                ]
            )

    def _out(self, cid: int) -> _Channel | None:
        if cid in self.out:
            return self.out[cid]
        channel = self.channels.get(cid)
        if channel is None:
            return None
        schema = self.schemas.get(channel.schema_id)
        fielddefs: dict[str, Any] | None = None
        error = ""
        typename = schema.name if schema is not None else ""
        if schema is None:
            error = f"schema {channel.schema_id} missing"
        elif schema.encoding != "ros2msg":
            error = f"schema encoding {schema.encoding!r} (need ros2msg)"
        elif channel.message_encoding != "cdr":
            error = f"message encoding {channel.message_encoding!r} (need cdr)"
        else:
            try:
                fielddefs = parse_schema(schema.name, schema.data.decode())
            except Exception as exc:  # rosbags raises its own parser errors; any is "bad schema"
                error = f"unparseable schema {schema.name!r} ({type(exc).__name__})"
        self.out[cid] = _Channel(channel.topic, typename, fielddefs, "cdr", schema_error=error)
        return self.out[cid]


def _index_record_count(data: bytes, start: int, stop: int) -> int | None:
    """Entries of the message index record whose body is ``data[start:stop]`` (None: damaged)."""
    if stop - start < 6:
        return None
    (records_len,) = struct.unpack_from("<I", data, start + 2)
    if start + 6 + records_len != stop or records_len % 16:
        return None
    return records_len // 16


# ---------------------------------------------------------------------------------------------
# ROS 1 bags and ROS 2 bag folders (rosbags)


def _default_typestore() -> Any:
    """ROS 2 Humble types plus the lab's messages, for ROS 2 bags without embedded definitions."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for name in (
        "fahex_msgs/msg/EscTelemetry",
        "fahex_msgs/msg/ControllerState",
        "fahex_msgs/msg/Event",
    ):
        types.update(get_types_from_msg(MSG_DEFINITIONS[name], name))
    store.register(types)
    return store


def _read_bag1(path: Path, provenance: Provenance) -> list[_Channel]:
    """A ROS 1 bag: rosbags through its index when complete, else a sequential chunk scan."""
    with open(path, "rb") as fh:
        layout = bag1_scan.read_layout(path, fh)  # refuses chunks past the inflation limits
        if not layout.indexed:
            return _scan_bag1(path, fh, layout, provenance)
    return _read_bag(path, provenance, layout)


def _read_bag2(path: Path, provenance: Provenance) -> list[_Channel]:
    """A ROS 2 bag folder through rosbags, its MCAP storage files' chunks checked first."""
    for member in sorted(path.iterdir()):
        if member.suffix == ".mcap" and member.is_file():
            _check_mcap_chunks(member)
    return _read_bag(path, provenance)


def _check_mcap_chunks(path: Path) -> None:
    """Inflate every chunk of an MCAP within its limits, refusing the file on a bad one.

    rosbags inflates a chunk with no output limit, so a ROS 2 bag's MCAP storage is proven
    bounded here first (zstd and lz4 inflate at ~1 GB/s; a bag's own logs are small).
    """
    with open(path, "rb") as fh:
        walker = _McapWalker(path, fh, Provenance())
        for op, pos, length in walker.top_level_records():
            if op != _OP_CHUNK:
                continue
            data = walker.read_at(pos, 9 + length)
            if len(data) < 9 + length:
                return  # cut inside the chunk: rosbags refuses the file itself
            try:
                walker._inflate(data, 9, len(data), pos)
            except FahexError:
                raise
            except _DATA_ERRORS as exc:
                raise LogFormatError(
                    path, f"MCAP chunk at byte {pos} unreadable ({one_line(exc)})"
                ) from exc
            del data


def _bound_chunks(reader: AnyReader, layout: bag1_scan.BagLayout) -> bool:
    """Make rosbags inflate each ROS 1 chunk within its declared size (False: cannot)."""
    by_pos = {chunk.pos: chunk for chunk in layout.chunks}
    for sub in reader.readers:
        chunks = getattr(sub, "chunks", None)  # rosbags.rosbag1.Reader: chunk pos -> Chunk
        if not isinstance(chunks, dict):
            return False
        for pos, entry in list(chunks.items()):
            chunk = by_pos.get(pos)
            if chunk is None or not hasattr(entry, "_replace"):
                return False
            chunks[pos] = entry._replace(
                decompressor=functools.partial(bag1_scan.inflate_chunk, chunk)
            )
    return True


def _scan_bag1(
    path: Path, fh: BinaryIO, layout: bag1_scan.BagLayout, provenance: Provenance
) -> list[_Channel]:
    """Channels of a ROS 1 bag read chunk by chunk from the start (no usable index)."""
    from rosbags.rosbag1.reader import normalize
    from rosbags.typesys import get_types_from_msg
    from rosbags.typesys.msg import normalize_msgtype

    scan = bag1_scan.scan_messages(fh, layout)
    if not scan.messages:
        raise LogFormatError(path, f"ROS 1 bag {layout.problem}; no complete message to recover")
    types: dict[str, Any] = {}
    names: dict[int, tuple[str, str]] = {}
    store = get_typestore(Stores.EMPTY)
    for conn in scan.connections.values():
        topic, msgtype = normalize(conn.topic), normalize_msgtype(conn.msgtype)
        try:
            types.update(get_types_from_msg(conn.msgdef, msgtype))
        except Exception as exc:  # rosbags raises its own parser errors; any is "bad definition"
            raise LogFormatError(
                path,
                f"topic {topic}: unreadable message definition of {msgtype} "
                f"({type(exc).__name__}: {one_line(exc)})",
            ) from exc
        names[conn.conn] = (topic, msgtype)
    try:
        store.register(types)
    except Exception as exc:  # conflicting definitions of one type
        raise LogFormatError(path, f"inconsistent message definitions ({one_line(exc)})") from exc
    by_key: dict[tuple[str, str], _Channel] = {}
    batches: dict[tuple[str, str], tuple[list[int], list[bytes]]] = {}
    orphans = 0
    for cid, log_ns, raw in scan.messages:
        key = names.get(cid)
        if key is None:
            orphans += 1
            continue
        if key not in by_key:
            by_key[key] = _Channel(key[0], key[1], dict(store.fielddefs), "ros1")
        logs, raws = batches.setdefault(key, ([], []))
        logs.append(log_ns)
        raws.append(raw)
    for key, ch in by_key.items():
        logs, raws = batches[key]
        log_ns_arr = np.asarray(logs, dtype=np.int64)
        order = np.argsort(log_ns_arr, kind="stable")  # rosbags yields each topic in time order
        ch.log_parts.append(log_ns_arr[order])
        ch.payload_parts.append([raws[i] for i in order.tolist()])
        ch.count = len(raws)
    notes = [f"{len(scan.messages)} messages from {scan.chunks} complete chunks"]
    if scan.corrupt:
        notes.append(f"{scan.corrupt} damaged chunks skipped (an unknown number of messages lost)")
        provenance.count("bag1.corrupt_chunks", scan.corrupt)
    if scan.cut_recovered is not None:
        lost = "an unknown number of" if scan.cut_lost is None else f"about {scan.cut_lost}"
        notes.append(f"cut last chunk: {scan.cut_recovered} messages recovered, {lost} lost")
        provenance.count("bag1.truncated_chunk", 1)
        provenance.count("bag1.lost_messages", scan.cut_lost or 0)
    if orphans:
        notes.append(f"{orphans} messages on undeclared connections ignored")
    provenance.warn(
        f"{path.name}: ROS 1 bag {layout.problem}; read sequentially as `rosbag reindex` "
        f"does: {'; '.join(notes)}"
    )
    return list(by_key.values())


def _read_bag(
    path: Path, provenance: Provenance, layout: bag1_scan.BagLayout | None = None
) -> list[_Channel]:
    """Channels through rosbags; ``layout``: a ROS 1 bag's walked chunks, to bound inflation."""
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path], default_typestore=_default_typestore())
        reader.open()
    except FahexError:
        raise
    except Exception as exc:  # rosbags raises its own reader errors for bad bags
        raise LogFormatError(
            path, f"not a readable ROS bag ({type(exc).__name__}: {one_line(exc)})"
        ) from exc
    if layout is not None and not _bound_chunks(reader, layout):
        reader.close()
        provenance.warn(f"{path.name}: bag index disagrees with its chunks; read sequentially")
        with open(path, "rb") as fh:
            return _scan_bag1(path, fh, layout, provenance)
    try:
        by_topic: dict[tuple[str, str], _Channel] = {}
        for conn in reader.connections:
            key = (conn.topic, conn.msgtype)
            if key not in by_topic:
                ros1 = conn.msgdef.format.name == "MSG" and not path.is_dir()
                by_topic[key] = _Channel(
                    conn.topic,
                    conn.msgtype,
                    dict(reader.typestore.fielddefs),
                    "ros1" if ros1 else "cdr",
                )
        batches: dict[int, tuple[list[int], list[bytes]]] = {}
        for conn, log_ns, raw in reader.messages():
            ch = by_topic[(conn.topic, conn.msgtype)]
            logs, raws = batches.setdefault(id(ch), ([], []))
            logs.append(log_ns)
            raws.append(bytes(raw))
        for ch in by_topic.values():
            logs, raws = batches.get(id(ch), ([], []))
            ch.log_parts.append(np.asarray(logs, dtype=np.int64))
            ch.payload_parts.append(raws)
            ch.count += len(raws)
    except FahexError:
        raise
    except Exception as exc:
        raise LogFormatError(
            path, f"unreadable ROS bag ({type(exc).__name__}: {one_line(exc)})"
        ) from exc
    finally:
        reader.close()
    return list(by_topic.values())


# ---------------------------------------------------------------------------------------------
# Channels -> tables


def _decode_bulk(ch: _Channel) -> dict[str, npt.NDArray[Any]] | None:
    """Field columns via one structured dtype, or None when the payloads do not share a layout."""
    assert ch.fielddefs is not None
    parts = ch.payload_parts
    if not parts:
        return None
    matrices: list[npt.NDArray[np.uint8]] = []
    for part in parts:
        if isinstance(part, np.ndarray):
            matrices.append(part)
        elif part and len({len(p) for p in part}) == 1:
            matrices.append(np.frombuffer(b"".join(part), dtype=np.uint8).reshape(len(part), -1))
        elif part:
            return None
    matrices = [m for m in matrices if len(m)]
    if not matrices or len({m.shape[1] for m in matrices}) != 1:
        return None
    rows = np.concatenate(matrices) if len(matrices) > 1 else matrices[0]
    try:
        layout = layout_from_payload(
            ch.fielddefs, ch.typename, rows[0].tobytes(), ros1=ch.encoding == "ros1"
        )
        records = layout.decode_matrix(rows)
    except NotFixedLayout:
        return None
    fields: dict[str, npt.NDArray[Any]] = {
        name: records[name] for name in records.dtype.names or ()
    }
    for path, value in layout.strings:
        fields[path] = np.full(len(rows), value, dtype=object)
    return fields


def _decode_each(
    ch: _Channel, provenance: Provenance
) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.bool_]]:
    """Field columns through rosbags, one message at a time; mask of the decodable messages."""
    assert ch.fielddefs is not None
    store = get_typestore(Stores.EMPTY)
    store.register(ch.fielddefs)
    deserialize = store.deserialize_ros1 if ch.encoding == "ros1" else store.deserialize_cdr
    paths = _leaf_paths(ch.fielddefs, ch.typename)
    columns: dict[str, list[Any]] = {p: [] for p, _ in paths}
    ok: list[bool] = []
    bad = 0
    for part in ch.payload_parts:
        payloads = [row.tobytes() for row in part] if isinstance(part, np.ndarray) else part
        for raw in payloads:
            try:
                msg = deserialize(raw, ch.typename)
            except Exception:  # rosbags raises assorted errors on corrupt payloads
                bad += 1
                ok.append(False)
                continue
            ok.append(True)
            for p, getter in paths:
                columns[p].append(getter(msg))
    if bad:
        provenance.warn(f"{ch.topic}: {bad} undecodable messages dropped")
        provenance.count(f"{ch.topic}.undecodable", bad)
    fields: dict[str, npt.NDArray[Any]] = {}
    for p, values in columns.items():
        if values and isinstance(values[0], str):
            fields[p] = np.asarray(values, dtype=object)
        else:
            fields[p] = np.asarray(values)
    return fields, np.asarray(ok, dtype=np.bool_)


def _leaf_paths(fielddefs: dict[str, Any], typename: str) -> list[tuple[str, Any]]:
    """(dotted path, getter) for every leaf field of ``typename``; fixed arrays of messages too.

    Paths are those of ``cdr.FixedLayout`` dtypes: ``pose.position.x``, ``esc[2].esc_rpm``.
    """
    out: list[tuple[str, Any]] = []

    def visit(typ: str, prefix: str, chain: tuple[str | int, ...]) -> None:
        for name, desc in fielddefs[typ][1]:
            kind = int(desc[0])
            if kind == 2:
                visit(desc[1], f"{prefix}{name}.", (*chain, name))
            elif kind == 3 and int(desc[1][0][0]) == 2:
                for i in range(int(desc[1][1])):
                    visit(desc[1][0][1], f"{prefix}{name}[{i}].", (*chain, name, i))
            else:
                out.append((f"{prefix}{name}", _getter((*chain, name))))

    visit(typename, "", ())
    return out


def _getter(chain: tuple[str | int, ...]) -> Any:
    def get(msg: Any) -> Any:
        for step in chain:
            msg = msg[step] if isinstance(step, int) else getattr(msg, step)
        return msg

    return get


def _select(
    channels: list[_Channel], topic_map: TopicMap, provenance: Provenance
) -> dict[str, _Channel]:
    """The channel feeding each table: by topic name, else by accepted message type."""
    chosen: dict[str, _Channel] = {}
    by_topic = {ch.topic: ch for ch in channels}
    for table in TABLE_COLUMNS:
        ch = by_topic.get(topic_map[table])
        if ch is None:
            continue
        if (table, ch.typename) in CONVERTERS or ch.schema_error:
            chosen[table] = ch
        else:
            provenance.warn(
                f"{table}: topic {ch.topic} has type {ch.typename}, accepted: "
                f"{', '.join(ACCEPTED_TYPES[table])}; searching by type"
            )
    for table in TABLE_COLUMNS:
        if table in chosen or table in NOT_BY_TYPE:
            continue
        for typename in ACCEPTED_TYPES[table]:
            candidates = [
                c for c in channels if c.typename == typename and not c.schema_error and c.count
            ]
            if not candidates:
                continue
            best = max(
                candidates,
                key=lambda c: (
                    table == "pose" and any(h in c.topic.lower() for h in _MOCAP_HINTS),
                    c.count,
                    # deterministic among equals: the alphabetically first topic
                    tuple(-ord(x) for x in c.topic),
                ),
            )
            chosen[table] = best
            provenance.warn(
                f"{table}: topic {topic_map[table]} absent; using {best.topic} ({typename}) "
                "found by message type"
            )
            break
    return chosen


def _tables(
    path: Path,
    channels: list[_Channel],
    collect: Callable[[], None] | None,
    topic_map: TopicMap,
    provenance: Provenance,
    required: Sequence[str],
    bulk: bool,
) -> dict[str, pd.DataFrame]:
    """Choose the channel of each table, read its messages if not yet read, convert."""
    chosen = _select(channels, topic_map, provenance)
    missing = [table for table in required if table not in chosen]
    if missing or collect is None:
        _count_messages(channels, provenance)
    if missing:
        topics = sorted({ch.topic for ch in channels})
        cause = lost_data_note(provenance.repairs)
        raise MissingSignalError(path, missing[0], topics, cause=cause)
    for source in chosen.values():
        if source.schema_error:
            raise LogFormatError(path, f"topic {source.topic}: {source.schema_error}")
    uses: dict[int, int] = {}  # tables fed per channel, to free its messages after the last
    for source in chosen.values():
        uses[id(source)] = uses.get(id(source), 0) + 1
    if collect is not None:
        _plan_channels(channels, chosen, bulk)
        collect()
        _count_messages(channels, provenance)
    tables: dict[str, pd.DataFrame] = {}
    decoded: dict[int, tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]] = {}
    for table in TABLE_COLUMNS:
        if table not in chosen:
            tables[table] = empty_table_ns(table)
            continue
        source = chosen[table]
        if id(source) not in decoded:
            decoded[id(source)] = _decode(source, provenance, bulk)
        fields, t_ns = decoded[id(source)]
        try:
            tables[table] = CONVERTERS[(table, source.typename)](fields, t_ns, table)
        except KeyError as exc:
            name = exc.args[0] if exc.args else ""
            if not isinstance(name, str) or name in fields:
                raise  # not a field the log lacks: a bug of the converter
            raise LogFormatError(
                path,
                f"topic {source.topic} ({source.typename}): field {name!r} missing from the "
                f"message definition in the log; table '{table}' needs it",
            ) from exc
        uses[id(source)] -= 1
        if uses[id(source)] == 0:
            del decoded[id(source)]
            source.bulk = None
            source.log_parts.clear()
            source.payload_parts.clear()
    return tables


def _count_messages(channels: list[_Channel], provenance: Provenance) -> None:
    for ch in channels:
        provenance.message_counts[ch.topic] = provenance.message_counts.get(ch.topic, 0) + ch.count


def _plan_channels(channels: list[_Channel], chosen: dict[str, _Channel], bulk: bool) -> None:
    """Set what an indexed MCAP read gathers per channel: the fields its tables convert."""
    prefixes: dict[int, tuple[str, ...] | None] = {}
    for table, source in chosen.items():
        used = FIELDS_USED.get((table, source.typename))
        before = prefixes.get(id(source), ())
        prefixes[id(source)] = None if used is None or before is None else (*before, *used)
    for ch in channels:
        if id(ch) not in prefixes:
            ch.mode = _COUNT
        elif bulk:
            ch.mode, ch.bulk = _BULK, _Bulk(prefixes[id(ch)], ch.count)
        else:
            ch.mode = _RAW


def _decode(
    ch: _Channel, provenance: Provenance, bulk: bool
) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]:
    """Field columns and sample times (header stamp, px4 timestamp, else log time) of a channel."""
    fields: dict[str, npt.NDArray[Any]]
    if ch.bulk is not None and ch.bulk.n:
        fields = ch.bulk.columns()
        log_ns = ch.bulk.log_ns[: ch.bulk.n]
    else:
        log_ns = np.concatenate(ch.log_parts) if ch.log_parts else np.zeros(0, np.int64)
        in_bulk = _decode_bulk(ch) if bulk and ch.count else None
        if in_bulk is None:
            fields, ok = _decode_each(ch, provenance)
            log_ns = log_ns[ok]
        else:
            fields = in_bulk
    if len(log_ns) == 0:
        return fields, log_ns
    t_ns = sample_times_ns(fields)
    if t_ns is None:
        return fields, log_ns
    zero = t_ns == 0
    if zero.any():
        t_ns = np.where(zero, log_ns, t_ns)
        provenance.warn(f"{ch.topic}: {int(zero.sum())} messages with zero stamp use log time")
        provenance.count(f"{ch.topic}.zero_stamp", int(zero.sum()))
    return fields, t_ns
