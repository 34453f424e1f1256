"""Walk the records of an MCAP file into per-channel message batches (``channels.Channel``).

The project's own record walker: ingest needs the raw payloads in bulk, not one Python object per
message (``benchmarks/bench_ingest_mcap.py``). With a valid summary it reads the footer, the
summary and every chunk's message indexes first (a few bytes per message), which give the
channels, their types and exact message counts; the caller then sets each channel's
``Channel.mode`` (what to gather: payloads, bulk-decoded fields, a count) and the chunks are
streamed in file order (read and inflated on a second thread a few chunks ahead, gathered in
groups of up to 16 MB inflated, then freed). Messages of a fixed-layout channel are decoded with
one structured dtype built from the *embedded* schema (``logformat.cdr``) into a
``channels.Bulk`` preallocated from the counts. Without a valid summary (recorder died, file
cut) the walker scans records sequentially and recovers every complete message, including those
at the start of a cut chunk. Chunks failing their CRC are skipped; the message index records
after them say how many messages were lost. Every chunk is inflated within the limits of
``inflate`` (declared size capped, output bounded by it; ``docs/logs.md#damage``).

Interface: ``McapWalker(path, fh, provenance)``; ``open()`` → the declared channels (counts from
the indexes, or messages already read when ``indexed`` is False); ``collect()`` streams the
chunks of an indexed file for the modes set; ``check_mcap_chunks(path)`` proves every chunk of a
file inflates within the limits (a ROS 2 bag's MCAP storage, before rosbags reads it). Damage is
recorded in the provenance (warnings, ``mcap.*`` counts); a file past the inflation limits, or
with no channels at all, raises LogFormatError. Only the exceptions in ``DAMAGE`` are taken for
bad bytes; any other escapes with its traceback.
"""

from __future__ import annotations

import contextlib
import struct
import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel as McapChannel
from mcap.records import Chunk, ChunkIndex, Metadata, MetadataIndex, Schema
from rosbags.typesys.base import TypesysError

from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest.channels import Channel, Gather, gather_rows
from fahex_analysis.ingest.checksum import crc32
from fahex_analysis.ingest.errtext import one_line
from fahex_analysis.ingest.inflate import chunk_limit_problem, inflate
from fahex_analysis.logformat.cdr import NotFixedLayout
from fahex_analysis.logformat.messages import parse_schema

MAGIC = b"\x89MCAP0\r\n"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_METADATA, _OP_METADATA_INDEX = 7, 8, 0x0C, 0x0D
_OP_DATA_END, _OP_MAX = 0x0F, 0x0F
_FOOTER_SIZE = 1 + 8 + 20
_MESSAGE_HEAD = 31  # opcode, length, channel, sequence, log time, publish time
# Indexed chunks are inflated and handed over in groups of about this many bytes (a bound on
# the memory a group holds: each chunk's inflated size is itself capped by ``inflate``).
_GROUP_BYTES = 16 << 20
_READ_AHEAD = 2  # chunks at least inflated ahead of the one gathered (``_inflated_plan``)
_INFLATERS = 2  # threads inflating them
_AHEAD_GROUPS = 2  # groups' bytes inflated ahead of the gathering (``_inflated_plan``)


def group_bytes_limit(file_size: int) -> int:
    """Inflated bytes of indexed chunks gathered as one group, for a file of ``file_size``.

    ``_GROUP_BYTES``, and at most an eighth of the file: ingest's peak memory stays a small
    multiple of the file's size (a group of one chunk is gathered as a single chunk).
    """
    return min(_GROUP_BYTES, file_size // 8)


class DamagedRecord(ValueError):
    """Bytes of an MCAP record that fail the walker's own checks (lengths, CRC, sizes)."""


# What bad bytes raise: the walker's own checks, and mcap's record parsers (a short read:
# EndOfFile, an McapError, or struct.error; a name that is not UTF-8: UnicodeDecodeError).
DAMAGE: tuple[type[Exception], ...] = (DamagedRecord, McapError, struct.error, UnicodeDecodeError)
# What the schema parser raises on a malformed ros2msg text (rosbags' parser, or a bad separator).
_SCHEMA_ERRORS: tuple[type[Exception], ...] = (TypesysError, ValueError)


def _record(data: bytes, pos: int, end: int) -> tuple[int, int, int]:
    """(opcode, body start, body end) of the record at ``pos``; DamagedRecord if it overruns."""
    if pos + 9 > end:
        raise DamagedRecord(f"record header at byte {pos} overruns the section")
    op = data[pos]
    (length,) = struct.unpack_from("<Q", data, pos + 1)
    if pos + 9 + length > end:
        raise DamagedRecord(f"record at byte {pos} (opcode {op:#x}) overruns the section")
    return op, pos + 9, pos + 9 + length


def _stream(data: bytes, start: int, stop: int) -> ReadDataStream:
    return ReadDataStream(BytesIO(data[start:stop]))


def _inflated(compression: str, data: bytes, size: int, *, partial: bool = False) -> bytes:
    """``inflate.inflate``, its ValueError for damaged compressed data made a DamagedRecord."""
    try:
        return inflate(compression, data, size, partial=partial)
    except ValueError as exc:  # inflate's documented signal for damaged data (zstd, lz4, bz2)
        raise DamagedRecord(str(exc)) from exc


@dataclass
class ChunkPlan:
    """A chunk to stream: its index, and message record offsets by channel (None: walk it)."""

    index: ChunkIndex
    offsets: dict[int, npt.NDArray[np.int64]] | None


class McapWalker:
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
        self.channels: dict[int, McapChannel] = {}
        self.out: dict[int, Channel] = {}
        self.metadata: dict[str, str] = {}
        self.orphans = 0  # messages on channels never declared
        self.indexed = False
        self.plan: list[ChunkPlan] = []
        self.quiet = False  # a second pass over chunks already reported on
        self._group_buffer = bytearray()  # inflated chunks of one group (``_gather_group``)
        self._file_lock = threading.Lock()  # the inflating threads read the file too

    def read_at(self, offset: int, length: int) -> bytes:
        """``length`` bytes at ``offset`` (fewer at the end of the file)."""
        # Clamped to the file: a length field of a damaged index must not size an allocation.
        length = min(length, self.size - offset)
        if offset < 0 or length <= 0:
            return b""
        with self._file_lock:  # seek and read as one step
            self.fh.seek(offset)
            return self.fh.read(length)

    def open(self) -> list[Channel]:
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
        result: list[Channel] = []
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
        failed = [ch for ch in self.out.values() if ch.mode == Gather.FAILED]
        if failed:
            # A layout that changed mid-log: read those channels again, payload by payload.
            others = {id(ch): ch.mode for ch in self.out.values()}
            for ch in self.out.values():
                ch.mode = Gather.SKIP
            for ch in failed:
                ch.mode, ch.bulk, ch.count = Gather.RAW, None, 0
            self.quiet = True
            self._pass()
            for ch in self.out.values():
                if ch.mode == Gather.SKIP:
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
            channel = McapChannel.read(_stream(data, start, stop))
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
        if crc and crc32(blob) != crc:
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
        except DAMAGE as exc:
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
            except DAMAGE as exc:
                self.provenance.warn(f"{self.path.name}: unreadable metadata record ({exc})")
        if not self.channels or not self.schemas:
            # Summary without repeated schemas/channels: they are in the data section.
            self._scan_top_level()
        if not self.channels:
            return False  # declared only inside chunks: a full scan finds them
        counts: dict[int, int] = {}
        for index in sorted(chunks, key=lambda c: c.chunk_start_offset):
            offsets = self._message_offsets(index)
            self.plan.append(ChunkPlan(index, offsets))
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
                with contextlib.suppress(*DAMAGE):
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
            except DamagedRecord:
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
        group: list[tuple[bytes, dict[int, npt.NDArray[np.int64]], int]] = []
        group_bytes = 0
        group_limit = group_bytes_limit(self.size)
        for plan, inner in self._inflated_plan():
            pos = plan.index.chunk_start_offset
            if not isinstance(inner, bytes):
                if not self.quiet:
                    lost = sum(len(o) for o in plan.offsets.values()) if plan.offsets else None
                    self._lost_chunk(pos, inner, lost)
                continue
            if plan.offsets:
                group.append((inner, plan.offsets, pos))
                group_bytes += len(inner)
                if group_bytes >= group_limit:
                    self._flush(group)
                    group, group_bytes = [], 0
                continue
            self._flush(group)  # chunks are handed over in file order
            group, group_bytes = [], 0
            self._gather_chunk(inner, None, pos)
            del inner
        self._flush(group)

    def _inflated_plan(self) -> Iterator[tuple[ChunkPlan, bytes | Exception]]:
        """The plan's chunks, read and inflated (or the damage found), in file order.

        ``_INFLATERS`` threads read and inflate up to ``_AHEAD_GROUPS`` groups' bytes (at least
        ``_READ_AHEAD`` chunks) ahead of the gathering: zstd, the CRC and the file read release
        the GIL, so they run beside it. Chunks holding only skipped channels are not read.
        """
        todo = [
            plan
            for plan in self.plan
            if not all(
                self.out[c].mode == Gather.SKIP
                for c in (plan.offsets.keys() if plan.offsets is not None else self.out.keys())
                if c in self.out
            )
        ]
        # Two groups ahead: the next groups inflate while this one is gathered (one was not
        # enough: the gathering waited on ~20 chunks of a 60 s log, 2-4 ms each, ~6 % of the
        # read). The sizes are the index's, untrusted: they only pace the threads (inflation
        # has its own limits).
        budget = max(group_bytes_limit(self.size), 1) * _AHEAD_GROUPS
        with ThreadPoolExecutor(max_workers=_INFLATERS, thread_name_prefix="mcap-inflate") as pool:
            ahead: deque[tuple[ChunkPlan, Future[bytes | Exception]]] = deque()
            pending = 0
            for plan in todo:
                ahead.append((plan, pool.submit(self._read_chunk, plan.index)))
                pending += plan.index.uncompressed_size
                while len(ahead) > _READ_AHEAD and pending > budget:
                    first, future = ahead.popleft()
                    pending -= first.index.uncompressed_size
                    yield first, future.result()
            while ahead:
                first, future = ahead.popleft()
                yield first, future.result()

    def _read_chunk(self, index: ChunkIndex) -> bytes | Exception:
        """The inflated records of the chunk ``index`` names, or the damage that stops it.

        LogFormatError (past the inflation limits: the file is refused) is raised, not returned.
        """
        pos = index.chunk_start_offset
        try:
            data = self.read_at(pos, index.chunk_length)
            op, start, stop = _record(data, 0, len(data))
            if op != _OP_CHUNK:
                raise DamagedRecord(f"no chunk at byte {pos}")
            return self._inflate(data, start, stop, pos, index.uncompressed_size)
        except DAMAGE as exc:
            return exc

    def _flush(self, group: list[tuple[bytes, dict[int, npt.NDArray[np.int64]], int]]) -> None:
        """Hand over a group of indexed chunks: all at once, or chunk by chunk on any doubt."""
        if len(group) > 1 and self._gather_group(group):
            return
        for inner, by_channel, pos in group:
            if self._gather_indexed(inner, by_channel):
                continue
            offsets: npt.NDArray[np.int64] | None
            offsets = np.unique(np.concatenate(list(by_channel.values())))
            # A damaged index entry (>= 2**63 read as int64) is negative: walk the chunk.
            if offsets.min() < 0 or offsets.max() + _MESSAGE_HEAD > len(inner):
                offsets = None
            self._gather_chunk(inner, offsets, pos)

    def _gather_group(
        self, group: list[tuple[bytes, dict[int, npt.NDArray[np.int64]], int]]
    ) -> bool:
        """Hand each channel the records the message indexes of ``group`` list; False: doubt.

        The fast path of undamaged chunks, no walk by record headers. The per-call cost of numpy,
        not the bytes, is what gathering a 1 MB chunk costs, so consecutive chunks are joined
        into one buffer and each channel gets the records of the whole group in one call (~16
        chunks: ~16-fold fewer calls). Every record is checked as ``_gather`` checks it (opcode,
        length inside its own chunk) and must carry the channel id its index names; on any doubt
        nothing is handed over, and the caller gathers the chunks one by one (``_flush``).
        """
        single = len(group) == 1
        sizes = np.array([len(inner) for inner, _, _ in group], dtype=np.int64)
        bases = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        parts: dict[int, tuple[list[npt.NDArray[np.int64]], list[int]]] = {}
        for i, (_, by_channel, _) in enumerate(group):
            for cid, o in by_channel.items():
                if len(o):
                    local, chunks = parts.setdefault(int(cid), ([], []))
                    local.append(o)
                    chunks.append(i)
        total = int(sizes.sum())
        data: bytes | memoryview
        if single:
            data = group[0][0]
        else:
            # One buffer reused by every group: a fresh 16 MB per group costs its page faults.
            if len(self._group_buffer) < total:
                self._group_buffer = bytearray(total)
            data = memoryview(self._group_buffer)[:total]
            for (inner, _, _), base in zip(group, bases.tolist(), strict=True):
                data[base : base + len(inner)] = inner
        buf = np.frombuffer(data, dtype=np.uint8)
        if len(buf) < _MESSAGE_HEAD:
            return False
        todo: list[tuple[Channel, npt.NDArray[np.int64], npt.NDArray[np.int64], Any]] = []
        for cid, (local, chunks) in parts.items():
            out = self._out(cid)
            if out is None:
                return False  # orphans: counted by the general path
            counts = [len(o) for o in local]
            which = np.repeat(np.asarray(chunks, dtype=np.int64), counts)
            start, end = bases[which], bases[which] + sizes[which]
            o = np.concatenate(local) + start
            # In record order within each chunk (then across chunks too, as bases grow).
            if len(o) > 1 and not bool((o[1:] > o[:-1]).all()):
                if not single:
                    return False
                o = np.unique(o)  # record order, each record once (as the general path has it)
            if not bool(((o >= start) & (o + _MESSAGE_HEAD <= end)).all()):
                return False
            head = gather_rows(buf, o, _MESSAGE_HEAD)
            length = np.ascontiguousarray(head[:, 1:9]).view("<u8").ravel()
            channel = np.ascontiguousarray(head[:, 9:11]).view("<u2").ravel()
            room = (end - o - 9).astype(np.uint64)  # > 0: o + HEAD <= end was checked
            # uint64 compare: a damaged huge length must not wrap when made int64.
            ok = (head[:, 0] == _OP_MESSAGE) & (channel == cid) & (length <= room)
            if not bool(ok.all()) or not bool((length >= _MESSAGE_HEAD - 9).all()):
                return False
            todo.append((out, o, length.astype(np.int64) - (_MESSAGE_HEAD - 9), head))
        for out, o, size, head in todo:
            if out.mode in (Gather.SKIP, Gather.FAILED):
                continue
            log_ns = np.ascontiguousarray(head[:, 15:23]).view("<u8").ravel().astype(np.int64)
            self._hand(out, data, buf, o, size, log_ns)
        return True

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
            if op == _OP_CHUNK:
                try:
                    inner = self._inflate(data, start, stop, pos)
                except DAMAGE as exc:
                    lost, lost_count = (pos, exc), 0
                else:
                    self._gather_chunk(inner, None, pos)
                    del inner  # one chunk inflated at a time
            elif op == _OP_MESSAGE:
                loose.append(pos)
            elif op != _OP_MESSAGE_INDEX:
                try:
                    self._take(op, data, start, stop)
                except DAMAGE as exc:
                    self.provenance.warn(
                        f"{self.path.name}: bad record at byte {pos} skipped ({exc})"
                    )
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
            inner = _inflated(compression, body, size, partial=True)
        except DAMAGE as exc:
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

        DAMAGE when the chunk is damaged (skipped by the callers); LogFormatError when it
        declares more than ``inflate.chunk_limit_problem`` allows (the file is refused).
        """
        chunk = Chunk.read(_stream(data, start, stop))
        if indexed_size is not None and chunk.uncompressed_size != indexed_size:
            # Header and chunk index disagree: a damaged header, not a bomb; skip the chunk.
            raise DamagedRecord(
                f"chunk header says {chunk.uncompressed_size} bytes, its index {indexed_size}"
            )
        self._check_limit(pos, chunk.compression, chunk.uncompressed_size, len(chunk.data))
        inner = _inflated(chunk.compression, chunk.data, chunk.uncompressed_size)
        if len(inner) != chunk.uncompressed_size:
            raise DamagedRecord("chunk size differs from its header")
        if chunk.uncompressed_crc and crc32(inner) != chunk.uncompressed_crc:
            raise DamagedRecord("CRC mismatch")
        return inner

    def _check_limit(self, pos: int, compression: str, declared: int, compressed: int) -> None:
        """Refuse the file when a chunk declares more than the inflation limits allow."""
        if compression not in ("zstd", "lz4", ""):
            raise DamagedRecord(f"unknown chunk compression {compression!r}")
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
                    with contextlib.suppress(*DAMAGE):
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
        if (
            len(buf) < _MESSAGE_HEAD
            or offsets.min() < 0
            or offsets.max() + _MESSAGE_HEAD > len(buf)
        ):
            keep = (offsets >= 0) & (offsets + _MESSAGE_HEAD <= len(buf))
            if warn:
                self.provenance.warn(
                    f"{self.path.name}: {int((~keep).sum())} message records past the end of "
                    f"the chunk at byte {pos} skipped"
                )
            offsets = offsets[keep]
            if len(offsets) == 0:
                return 0
        head = gather_rows(buf, offsets, _MESSAGE_HEAD)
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
        """``_gather_group`` of one chunk (records listed by its message indexes); False: doubt."""
        return self._gather_group([(data, by_channel, -1)])

    def _hand(
        self,
        out: Channel,
        data: bytes | memoryview,
        buf: npt.NDArray[np.uint8],
        o: npt.NDArray[np.int64],
        s: npt.NDArray[np.int64],
        log_ns: npt.NDArray[np.int64],
    ) -> None:
        """Give one channel its message records (offsets ``o``, payload sizes ``s``) of a chunk."""
        if out.mode in (Gather.SKIP, Gather.FAILED):
            return
        out.count += len(o)
        if out.mode == Gather.COUNT:
            return
        uniform = bool(len(s)) and bool((s == s[0]).all())
        if out.mode == Gather.BULK:
            assert out.bulk is not None
            if uniform:
                try:
                    out.bulk.add(out, buf, o + _MESSAGE_HEAD, int(s[0]), log_ns)
                    return
                except NotFixedLayout:
                    pass
            if out.bulk.n:
                out.mode = Gather.FAILED  # read again in a second pass, payload by payload
                return
            out.mode, out.bulk = Gather.RAW, None
        out.log_parts.append(log_ns)
        if uniform:
            out.payload_parts.append(gather_rows(buf, o + _MESSAGE_HEAD, int(s[0])))
        else:
            out.payload_parts.append(
                [
                    bytes(data[a + _MESSAGE_HEAD : a + _MESSAGE_HEAD + b])  # a copy, not a view
                    for a, b in zip(o.tolist(), s.tolist(), strict=True)
                ]
            )

    def _out(self, cid: int) -> Channel | None:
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
            except _SCHEMA_ERRORS as exc:
                error = f"unparseable schema {schema.name!r} ({type(exc).__name__})"
        self.out[cid] = Channel(channel.topic, typename, fielddefs, "cdr", schema_error=error)
        return self.out[cid]


def _index_record_count(data: bytes, start: int, stop: int) -> int | None:
    """Entries of the message index record whose body is ``data[start:stop]`` (None: damaged)."""
    if stop - start < 6:
        return None
    (records_len,) = struct.unpack_from("<I", data, start + 2)
    if start + 6 + records_len != stop or records_len % 16:
        return None
    return records_len // 16


def check_mcap_chunks(path: Path) -> None:
    """Inflate every chunk of an MCAP within its limits, refusing the file on a bad one.

    rosbags inflates a chunk with no output limit, so a ROS 2 bag's MCAP storage is proven
    bounded here first (zstd and lz4 inflate at ~1 GB/s; a bag's own logs are small).
    """
    with open(path, "rb") as fh:
        walker = McapWalker(path, fh, Provenance())
        for op, pos, length in walker.top_level_records():
            if op != _OP_CHUNK:
                continue
            data = walker.read_at(pos, 9 + length)
            if len(data) < 9 + length:
                return  # cut inside the chunk: rosbags refuses the file itself
            try:
                walker._inflate(data, 9, len(data), pos)
            except DAMAGE as exc:
                raise LogFormatError(
                    path, f"MCAP chunk at byte {pos} unreadable ({one_line(exc)})"
                ) from exc
            del data
