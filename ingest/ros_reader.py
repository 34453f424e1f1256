"""Read ROS logs (MCAP with embedded ros2msg schemas, ROS 1 bags, ROS 2 bag folders) into tables.

Tables come back with the columns of ``TABLE_COLUMNS`` except time, which is ``t_ns`` (int64 ns,
header stamp; a zero stamp falls back to log time); the front-end picks the clock origin.

MCAP is read by this module's own record walker: it needs the raw payloads in bulk, not one
Python object per message. Through the summary's chunk indexes and each chunk's message indexes it
locates every message record with numpy, gathers each topic's payloads into an (n, size) byte
matrix and decodes it with one structured dtype built from the *embedded* schema
(``logformat.cdr``). Topics whose payloads do not share one layout go through rosbags, one
message at a time, with types registered from the same embedded schema. Without a valid summary
(recorder died, file cut) the walker scans records sequentially and recovers every complete
message, including those at the start of a cut chunk. Chunks failing their CRC are skipped.
"""

from __future__ import annotations

import contextlib
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import numpy.typing as npt
import pandas as pd
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, ChunkIndex, Metadata, MetadataIndex, Schema
from numpy.lib.stride_tricks import sliding_window_view
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from fahex_analysis.errors import FahexError, LogFormatError, MissingSignalError
from fahex_analysis.flightlog import REQUIRED_TABLES, TABLE_COLUMNS, Provenance
from fahex_analysis.ingest.topics import ACCEPTED_TYPES, NOT_BY_TYPE, TopicMap
from fahex_analysis.logformat.cdr import NotFixedLayout, layout_from_payload
from fahex_analysis.logformat.messages import MSG_DEFINITIONS, parse_schema
from fahex_analysis.logformat.tables import CONVERTERS, empty_table_ns, stamps_ns

MAGIC = b"\x89MCAP0\r\n"
ROSBAG1_MAGIC = b"#ROSBAG V2.0"
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 1, 2, 3, 4, 5, 6
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END, _OP_MAX = 7, 0x0C, 0x0F, 0x0F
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
_MAX_CHUNK = 1 << 31  # refuse to inflate a chunk that claims more than 2 GiB (corrupt header)


@dataclass
class _Channel:
    """One topic's raw messages, whatever the container: log times and payloads."""

    topic: str
    typename: str
    fielddefs: dict[str, Any] | None  # None: schema missing or unparseable
    encoding: str  # "cdr" or "ros1"
    schema_error: str = ""
    log_parts: list[npt.NDArray[np.int64]] = field(default_factory=list)
    payload_parts: list[npt.NDArray[np.uint8] | list[bytes]] = field(default_factory=list)

    @property
    def count(self) -> int:
        return int(sum(len(p) for p in self.log_parts))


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
        channels = _read_channels(path, provenance)
        return _tables(path, channels, topic_map, provenance, required, bulk)
    except FahexError:
        raise
    except OSError as exc:
        raise LogFormatError(path, f"cannot read: {exc.strerror or exc}") from exc
    except _DATA_ERRORS as exc:
        raise LogFormatError(path, f"unreadable ROS log ({type(exc).__name__}: {exc})") from exc


def _read_channels(path: Path, provenance: Provenance) -> list[_Channel]:
    if path.is_dir():
        return _read_bag(path, provenance)
    with open(path, "rb") as fh:
        head = fh.read(16)
    if not head:
        raise LogFormatError(path, "empty file")
    if head.startswith(MAGIC):
        return _McapWalker(path, path.read_bytes(), provenance).read()
    if head.startswith(ROSBAG1_MAGIC):
        return _read_bag(path, provenance)
    if path.suffix in (".db3", ".mcap", ".yaml") and (path.parent / "metadata.yaml").exists():
        return _read_bag(path.parent, provenance)
    raise LogFormatError(path, "not an MCAP file, ROS 1 bag or ROS 2 bag folder (unknown magic)")


# ---------------------------------------------------------------------------------------------
# MCAP


class _McapWalker:
    """Reads every message record of an MCAP file into per-channel payload batches."""

    def __init__(self, path: Path, data: bytes, provenance: Provenance) -> None:
        self.path = path
        self.data = data
        self.buf = np.frombuffer(data, dtype=np.uint8)
        self.provenance = provenance
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.out: dict[int, _Channel] = {}
        self.metadata: dict[str, str] = {}
        self.orphans = 0  # messages on channels never declared

    def read(self) -> list[_Channel]:
        summary = self._summary()
        if summary is None:
            self._scan()
        else:
            self._indexed(summary)
        if not self.schemas and not self.channels:
            raise LogFormatError(self.path, "MCAP file holds no schemas or channels")
        self.provenance.metadata.update(self.metadata)
        if self.orphans:
            self.provenance.warn(f"{self.orphans} messages on undeclared channels ignored")
        result: list[_Channel] = []
        for cid in sorted(self.channels):
            ch = self._channel(cid)
            if ch is not None:
                result.append(ch)
        return result

    # -- records ---------------------------------------------------------------------------

    def _record(self, pos: int, end: int) -> tuple[int, int, int]:
        """(opcode, body start, body end) of the record at ``pos``; ValueError if it overruns."""
        if pos + 9 > end:
            raise ValueError(f"record header at byte {pos} overruns the section")
        op = self.data[pos]
        (length,) = struct.unpack_from("<Q", self.data, pos + 1)
        if pos + 9 + length > end:
            raise ValueError(f"record at byte {pos} (opcode {op:#x}) overruns the section")
        return op, pos + 9, pos + 9 + length

    def _stream(self, start: int, stop: int, data: bytes | None = None) -> ReadDataStream:
        source = self.data if data is None else data
        return ReadDataStream(BytesIO(source[start:stop]))

    def _take(self, op: int, start: int, stop: int, data: bytes | None = None) -> None:
        """Register schema/channel/metadata records (others are ignored here)."""
        if op == _OP_SCHEMA:
            schema = Schema.read(self._stream(start, stop, data))
            self.schemas.setdefault(schema.id, schema)
        elif op == _OP_CHANNEL:
            channel = Channel.read(self._stream(start, stop, data))
            self.channels.setdefault(channel.id, channel)
        elif op == _OP_METADATA:
            meta = Metadata.read(self._stream(start, stop, data))
            if meta.name == "fahex_run":
                self.metadata.update(meta.metadata)

    # -- summary / indexed reading -----------------------------------------------------------

    def _summary(self) -> tuple[list[ChunkIndex], list[MetadataIndex]] | None:
        """Chunk and metadata indexes from a valid footer + summary, or None (then scan)."""
        data = self.data
        n = len(data)
        footer = n - len(MAGIC) - _FOOTER_SIZE
        if footer < len(MAGIC) or data[-len(MAGIC) :] != MAGIC or data[footer] != _OP_FOOTER:
            self.provenance.warn(
                f"{self.path.name}: no MCAP footer (recording did not end cleanly); "
                "recovering messages by sequential scan"
            )
            return None
        summary_start, _summary_offsets, crc = struct.unpack_from("<QQI", data, footer + 9)
        if summary_start == 0:
            return None  # valid file without summary: a scan reads it all
        if not len(MAGIC) <= summary_start <= footer:
            self.provenance.warn(f"{self.path.name}: footer points outside the file; scanning")
            return None
        if crc and zlib.crc32(data[summary_start : footer + 9 + 16]) != crc:
            self.provenance.warn(f"{self.path.name}: summary CRC mismatch; scanning instead")
            return None
        chunks: list[ChunkIndex] = []
        metas: list[MetadataIndex] = []
        pos = summary_start
        try:
            while pos < footer:
                op, start, stop = self._record(pos, footer)
                if op == 0x08:
                    chunks.append(ChunkIndex.read(self._stream(start, stop)))
                elif op == 0x0D:
                    metas.append(MetadataIndex.read(self._stream(start, stop)))
                else:
                    self._take(op, start, stop)
                pos = stop
        except _DATA_ERRORS as exc:
            self.provenance.warn(f"{self.path.name}: unreadable summary ({exc}); scanning")
            self.schemas.clear()
            self.channels.clear()
            return None
        if not chunks:
            return None
        return chunks, metas

    def _indexed(self, summary: tuple[list[ChunkIndex], list[MetadataIndex]]) -> None:
        chunks, metas = summary
        for meta in metas:
            try:
                op, start, stop = self._record(meta.offset, len(self.data))
                if op == _OP_METADATA:
                    self._take(op, start, stop)
            except _DATA_ERRORS as exc:
                self.provenance.warn(f"{self.path.name}: unreadable metadata record ({exc})")
        if not self.channels or not self.schemas:
            # Summary without repeated schemas/channels: they are in the data section.
            self._scan(top_level_only=True)
        for index in chunks:
            lost = self._index_count(index)
            try:
                op, start, stop = self._record(index.chunk_start_offset, len(self.data))
                if op != _OP_CHUNK:
                    raise ValueError(f"no chunk at byte {index.chunk_start_offset}")
                inner = self._inflate(start, stop)
            except _DATA_ERRORS as exc:
                self._lost_chunk(index.chunk_start_offset, exc, lost)
                continue
            offsets = self._indexed_offsets(index, len(inner))
            self._gather_chunk(inner, offsets, index.chunk_start_offset)

    def _index_count(self, index: ChunkIndex) -> int | None:
        total = 0
        for offset in index.message_index_offsets.values():
            if offset + 15 > len(self.data) or self.data[offset] != _OP_MESSAGE_INDEX:
                return None
            (records_len,) = struct.unpack_from("<I", self.data, offset + 11)
            total += records_len // 16
        return total

    def _indexed_offsets(self, index: ChunkIndex, size: int) -> npt.NDArray[np.int64] | None:
        """Message record offsets inside the chunk from its message indexes (None: scan)."""
        parts: list[npt.NDArray[np.int64]] = []
        if not index.message_index_offsets:
            return None
        for offset in index.message_index_offsets.values():
            try:
                op, start, stop = self._record(offset, len(self.data))
            except ValueError:
                return None
            if op != _OP_MESSAGE_INDEX or stop - start < 6:
                return None
            (records_len,) = struct.unpack_from("<I", self.data, start + 2)
            if start + 6 + records_len > stop or records_len % 16:
                return None
            entries = np.frombuffer(
                self.data, dtype="<u8", count=records_len // 8, offset=start + 6
            )
            parts.append(entries[1::2].astype(np.int64))
        offsets = np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
        if len(offsets) and (offsets.max() + _MESSAGE_HEAD > size):
            return None
        return offsets

    # -- sequential scan -----------------------------------------------------------------------

    def _scan(self, top_level_only: bool = False) -> None:
        """Walk records from the start; recover what is complete; stop at the first damage."""
        data = self.data
        n = len(data)
        pos = len(MAGIC)
        lost_pending: list[int] = []  # message counts of skipped chunks, from their indexes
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
                if op == _OP_CHUNK and not top_level_only:
                    self._partial_chunk(start, n, pos)
                else:
                    self.provenance.warn(
                        f"{self.path.name}: file cut inside a record (opcode {op:#x}) at byte {pos}"
                    )
                break
            if op in (_OP_FOOTER, _OP_DATA_END):
                break
            try:
                if op == _OP_CHUNK and not top_level_only:
                    try:
                        inner = self._inflate(start, stop)
                    except _DATA_ERRORS as exc:
                        lost_pending.append(pos)
                        self._lost_chunk(pos, exc, None)
                    else:
                        self._gather_chunk(inner, None, pos)
                elif op == _OP_MESSAGE and not top_level_only:
                    loose.append(pos)
                elif op == _OP_MESSAGE_INDEX and lost_pending:
                    pass  # counts of skipped chunks are reported as unknown in scan mode
                else:
                    self._take(op, start, stop)
            except _DATA_ERRORS as exc:
                self.provenance.warn(f"{self.path.name}: bad record at byte {pos} skipped ({exc})")
            pos = stop
        if loose:
            self._gather(self.data, self.buf, np.asarray(loose, dtype=np.int64), 0)

    def _partial_chunk(self, start: int, stop: int, pos: int) -> None:
        """Recover the complete messages at the start of a chunk cut by the end of the file."""
        try:
            stream = self._stream(start, stop)
            _t0, _t1, size, _crc = (stream.read8(), stream.read8(), stream.read8(), stream.read4())
            compression = stream.read(stream.read4()).decode()
            stream.read8()
            body = self.data[start + stream.count : stop]
            if compression == "zstd":
                inner = zstandard.ZstdDecompressor().decompressobj().decompress(body)
            elif compression == "lz4":
                inner = lz4.frame.LZ4FrameDecompressor().decompress(body)
            elif compression == "":
                inner = body
            else:
                raise ValueError(f"unknown compression {compression!r}")
        except _PARTIAL_ERRORS as exc:
            self.provenance.warn(
                f"{self.path.name}: file cut inside a chunk at byte {pos}; "
                f"nothing recovered ({exc})"
            )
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

    def _inflate(self, start: int, stop: int) -> bytes:
        chunk = Chunk.read(self._stream(start, stop))
        if chunk.uncompressed_size > _MAX_CHUNK:
            raise ValueError(f"chunk claims {chunk.uncompressed_size} bytes")
        if chunk.compression == "zstd":
            inner = zstandard.ZstdDecompressor().decompress(
                chunk.data, max_output_size=chunk.uncompressed_size
            )
        elif chunk.compression == "lz4":
            inner = lz4.frame.decompress(chunk.data)
        elif chunk.compression == "":
            inner = chunk.data
        else:
            raise LogFormatError(self.path, f"unknown chunk compression {chunk.compression!r}")
        if len(inner) != chunk.uncompressed_size:
            raise ValueError("chunk size differs from its header")
        if chunk.uncompressed_crc and zlib.crc32(inner) != chunk.uncompressed_crc:
            raise ValueError("CRC mismatch")
        return bytes(inner)

    def _lost_chunk(self, pos: int, exc: BaseException, lost: int | None) -> None:
        what = f"{lost} messages" if lost is not None else "its messages"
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
                    if not partial:
                        self.provenance.warn(
                            f"{self.path.name}: chunk at byte {pos} has a bad record"
                        )
                    break
                if op == _OP_MESSAGE:
                    found.append(p)
                else:
                    with contextlib.suppress(*_DATA_ERRORS):
                        self._take(op, p + 9, p + 9 + length, inner)
                p += 9 + length
            used = p
            offsets = np.asarray(found, dtype=np.int64)
        buf = np.frombuffer(inner, dtype=np.uint8)
        return self._gather(inner, buf, offsets, pos), used

    def _gather(
        self, data: bytes, buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64], pos: int
    ) -> int:
        """Group message records at ``offsets`` of ``data`` by channel, payloads as matrices."""
        if len(offsets) == 0:
            return 0
        if len(buf) < _MESSAGE_HEAD or offsets.max() + _MESSAGE_HEAD > len(buf):
            keep = offsets + _MESSAGE_HEAD <= len(buf)
            self.provenance.warn(
                f"{self.path.name}: {int((~keep).sum())} message records past the end of the chunk "
                f"at byte {pos} skipped"
            )
            offsets = offsets[keep]
            if len(offsets) == 0:
                return 0
        # Row gathers from a strided window view copy whole rows, with no (n, width) index array.
        head = sliding_window_view(buf, _MESSAGE_HEAD)[offsets]
        ok = head[:, 0] == _OP_MESSAGE
        length = np.ascontiguousarray(head[:, 1:9]).view("<u8").ravel().astype(np.int64)
        ok &= (length >= _MESSAGE_HEAD - 9) & (offsets + 9 + length <= len(data))
        if not ok.all():
            self.provenance.warn(
                f"{self.path.name}: {int((~ok).sum())} malformed message records in chunk at "
                f"byte {pos} skipped"
            )
            offsets, head, length = offsets[ok], head[ok], length[ok]
        channel = np.ascontiguousarray(head[:, 9:11]).view("<u2").ravel()
        log_ns = np.ascontiguousarray(head[:, 15:23]).view("<u8").ravel().astype(np.int64)
        size = length - (_MESSAGE_HEAD - 9)
        for cid in np.unique(channel).tolist():
            sel = channel == cid
            out = self._out(int(cid))
            if out is None:
                self.orphans += int(sel.sum())
                continue
            o, s = offsets[sel], size[sel]
            out.log_parts.append(log_ns[sel])
            if len(s) and (s == s[0]).all():
                width = int(s[0])
                out.payload_parts.append(sliding_window_view(buf, width)[o + _MESSAGE_HEAD])
            else:
                out.payload_parts.append(
                    [
                        data[a + _MESSAGE_HEAD : a + _MESSAGE_HEAD + b]
                        for a, b in zip(o.tolist(), s.tolist(), strict=True)
                    ]
                )
        return len(offsets)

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

    def _channel(self, cid: int) -> _Channel | None:
        if cid in self.out:
            return self.out[cid]
        # Declared but without messages: keep it so the topic is listed with count 0.
        return self._out(cid)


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


def _read_bag(path: Path, provenance: Provenance) -> list[_Channel]:
    try:
        reader = AnyReader([path], default_typestore=_default_typestore())
        reader.open()
    except FahexError:
        raise
    except Exception as exc:  # rosbags raises its own reader errors for bad bags
        raise LogFormatError(path, f"not a readable ROS bag ({type(exc).__name__}: {exc})") from exc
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
    except FahexError:
        raise
    except Exception as exc:
        raise LogFormatError(path, f"unreadable ROS bag ({type(exc).__name__}: {exc})") from exc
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
    """(dotted path, getter) for every leaf field of ``typename``."""
    out: list[tuple[str, Any]] = []

    def visit(typ: str, prefix: str, chain: tuple[str, ...]) -> None:
        for name, desc in fielddefs[typ][1]:
            if int(desc[0]) == 2:
                visit(desc[1], f"{prefix}{name}.", (*chain, name))
            else:
                out.append((f"{prefix}{name}", _getter((*chain, name))))

    visit(typename, "", ())
    return out


def _getter(chain: tuple[str, ...]) -> Any:
    def get(msg: Any) -> Any:
        for name in chain:
            msg = getattr(msg, name)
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
    topic_map: TopicMap,
    provenance: Provenance,
    required: Sequence[str],
    bulk: bool,
) -> dict[str, pd.DataFrame]:
    for ch in channels:
        provenance.message_counts[ch.topic] = provenance.message_counts.get(ch.topic, 0) + ch.count
    chosen = _select(channels, topic_map, provenance)
    topics_present = sorted({ch.topic for ch in channels})
    for table in required:
        if table not in chosen:
            raise MissingSignalError(path, table, topics_present)
    tables: dict[str, pd.DataFrame] = {}
    decoded: dict[int, tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]] = {}
    for table in TABLE_COLUMNS:
        source = chosen.get(table)
        if source is None:
            tables[table] = empty_table_ns(table)
            continue
        if source.schema_error:
            raise LogFormatError(path, f"topic {source.topic}: {source.schema_error}")
        if id(source) not in decoded:
            decoded[id(source)] = _decode(source, provenance, bulk)
        fields, t_ns = decoded[id(source)]
        tables[table] = CONVERTERS[(table, source.typename)](fields, t_ns, table)
    return tables


def _decode(
    ch: _Channel, provenance: Provenance, bulk: bool
) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.int64]]:
    """Field columns and sample times (header stamp, else log time) of one channel."""
    log_ns = np.concatenate(ch.log_parts) if ch.log_parts else np.zeros(0, np.int64)
    fields = _decode_bulk(ch) if bulk and ch.count else None
    if fields is None:
        fields, ok = _decode_each(ch, provenance)
        log_ns = log_ns[ok]
    if len(log_ns) == 0:
        return fields, log_ns
    if "header.stamp.sec" in fields:
        t_ns = stamps_ns(fields)
        zero = t_ns == 0
        if zero.any():
            t_ns = np.where(zero, log_ns, t_ns)
            provenance.warn(f"{ch.topic}: {int(zero.sum())} messages with zero stamp use log time")
            provenance.count(f"{ch.topic}.zero_stamp", int(zero.sum()))
    else:
        t_ns = log_ns
    return fields, t_ns
