"""ROS 1 bag (format 2.0) structure: chunk headers walked before rosbags reads the bag, and a
sequential chunk scan for bags whose index is missing or cut.

``read_layout`` walks the top-level records (headers only; chunk data is skipped) and tells
whether the bag is complete and indexed; every chunk's declared uncompressed ``size`` is
checked against ``inflate.chunk_limit_problem`` before anything is inflated. A bag whose recorder
died (no index, ``index_pos`` 0) or that was cut (``index_pos`` past the end, a record cut) is
read by ``scan_messages`` the way ``rosbag reindex`` does: the chunks from the start, each
inflated within its declared size; complete chunks are kept whole, the complete messages at the
start of a cut chunk are recovered, and what was lost is counted.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from fahex_analysis.errors import LogFormatError
from fahex_analysis.ingest.inflate import chunk_limit_problem, inflate

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG_DATA, OP_BAG_HEADER, OP_INDEX_DATA, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_KNOWN_OPS = frozenset(range(2, 8))


@dataclass(frozen=True)
class BagChunk:
    """One chunk record: where it is, its compression, declared size and data extent (bytes)."""

    pos: int  # file offset of the record (what the bag's chunk infos point at)
    compression: str
    size: int  # declared uncompressed size
    data_pos: int
    data_len: int  # declared compressed length
    cut: bool  # the file ends inside its data


@dataclass(frozen=True)
class BagConnection:
    """A connection record: id, topic, message type and definition (ROS 1 ``.msg`` text)."""

    conn: int
    topic: str
    msgtype: str
    msgdef: str


@dataclass
class BagLayout:
    """What a header walk of a bag found; ``problem`` says why it is not complete and indexed."""

    chunks: list[BagChunk] = field(default_factory=list)
    connections: dict[int, BagConnection] = field(default_factory=dict)
    problem: str = ""

    @property
    def indexed(self) -> bool:
        """True when rosbags can read the bag through its index."""
        return not self.problem


@dataclass
class BagScan:
    """Messages recovered by a sequential scan: (connection id, log time ns, payload)."""

    connections: dict[int, BagConnection]
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)
    chunks: int = 0  # complete chunks read
    corrupt: int = 0  # chunks that could not be inflated
    cut_recovered: int | None = None  # messages recovered from a cut last chunk (None: none cut)
    cut_lost: int | None = None  # estimate of the messages lost in it (None: unknown)


def _fields(header: bytes) -> dict[str, bytes]:
    """``name=value`` fields of a record header; ValueError when malformed."""
    out: dict[str, bytes] = {}
    pos, n = 0, len(header)
    while pos < n:
        if pos + 4 > n:
            raise ValueError("header field length cut")
        (size,) = struct.unpack_from("<I", header, pos)
        pos += 4
        if pos + size > n:
            raise ValueError("header field overruns its header")
        name, sep, value = header[pos : pos + size].partition(b"=")
        if not sep:
            raise ValueError("header field without '='")
        out[name.decode("latin-1")] = value
        pos += size
    return out


def _uint(fields: dict[str, bytes], name: str, width: int) -> int:
    value = fields.get(name)
    if value is None or len(value) != width:
        raise ValueError(f"header field {name!r} missing or not {width} bytes")
    return int.from_bytes(value, "little")


def _op(fields: dict[str, bytes]) -> int:
    return _uint(fields, "op", 1)


def _connection(fields: dict[str, bytes], data: bytes) -> BagConnection:
    inner = _fields(data)
    return BagConnection(
        conn=_uint(fields, "conn", 4),
        topic=fields.get("topic", b"").decode(),
        msgtype=inner.get("type", b"").decode(),
        msgdef=inner.get("message_definition", b"").decode(),
    )


def read_layout(path: Path, fh: BinaryIO) -> BagLayout:
    """Walk the top-level records of the bag open as ``fh``; LogFormatError past the limits."""
    size = fh.seek(0, 2)
    fh.seek(0)
    if fh.read(len(MAGIC)) != MAGIC:
        raise LogFormatError(path, "not a ROS 1 bag (format 2.0): bad magic line")
    layout = BagLayout()
    index_pos: int | None = None
    pos = len(MAGIC)
    while pos < size:
        fh.seek(pos)
        head = fh.read(4)
        if len(head) < 4:
            layout.problem = f"file ends inside a record header at byte {pos}"
            break
        (hlen,) = struct.unpack("<I", head)
        if pos + 4 + hlen + 4 > size:
            layout.problem = f"file ends inside the record at byte {pos}"
            break
        header = fh.read(hlen)
        (dlen,) = struct.unpack("<I", fh.read(4))
        data_pos = pos + 8 + hlen
        try:
            fields = _fields(header)
            op = _op(fields)
        except (ValueError, UnicodeDecodeError) as exc:
            layout.problem = f"damaged record header at byte {pos} ({exc})"
            break
        if op not in _KNOWN_OPS:
            layout.problem = f"unknown record op {op} at byte {pos}"
            break
        cut = data_pos + dlen > size
        try:
            if op == OP_BAG_HEADER:
                index_pos = _uint(fields, "index_pos", 8)
            elif op == OP_CHUNK:
                chunk = BagChunk(
                    pos,
                    fields.get("compression", b"").decode(),
                    _uint(fields, "size", 4),
                    data_pos,
                    dlen,
                    cut,
                )
                _check_chunk(path, chunk)
                layout.chunks.append(chunk)
            elif op == OP_CONNECTION and not cut:
                conn = _connection(fields, fh.read(dlen))
                layout.connections.setdefault(conn.conn, conn)
        except LogFormatError:
            raise  # a chunk past the limits: refused, not "damaged"
        except (ValueError, UnicodeDecodeError) as exc:
            layout.problem = f"damaged record at byte {pos} ({exc})"
            break
        if cut:
            layout.problem = f"file ends inside the record at byte {pos}"
            break
        pos = data_pos + dlen
    if not layout.problem:
        if index_pos is None:
            layout.problem = "no bag header record"
        elif index_pos == 0:
            layout.problem = "not indexed (recording did not end cleanly)"
        elif not len(MAGIC) < index_pos < size:
            layout.problem = f"index position {index_pos} outside the file (file cut)"
    return layout


def _check_chunk(path: Path, chunk: BagChunk) -> None:
    """Refuse the bag when a chunk declares more than the inflation limits allow."""
    if chunk.compression == "none":
        return
    problem = chunk_limit_problem(chunk.size, chunk.data_len)
    if problem is not None:
        raise LogFormatError(path, f"ROS 1 bag chunk at byte {chunk.pos} {problem}")


def inflate_chunk(chunk: BagChunk, data: bytes) -> bytes:
    """A complete chunk's records, exactly its declared size; ValueError otherwise."""
    inner = inflate(chunk.compression, data, chunk.size)
    if len(inner) != chunk.size:
        raise ValueError(
            f"chunk at byte {chunk.pos} inflates to {len(inner)} bytes, not {chunk.size}"
        )
    return inner


def scan_messages(fh: BinaryIO, layout: BagLayout) -> BagScan:
    """Every complete message of the bag open as ``fh``, chunk by chunk from the start."""
    scan = BagScan(connections=dict(layout.connections))
    size = fh.seek(0, 2)
    for chunk in layout.chunks:
        fh.seek(chunk.data_pos)
        data = fh.read(max(0, min(chunk.data_len, size - chunk.data_pos)))
        try:
            if chunk.cut:
                inner = inflate(chunk.compression, data, chunk.size, partial=True)
            else:
                inner = inflate_chunk(chunk, data)
        except ValueError:
            scan.corrupt += 1
            continue
        del data
        found, used = _records(inner, scan)
        if chunk.cut:
            scan.cut_recovered = found
            if found and used:
                scan.cut_lost = max(0, round((chunk.size - used) / (used / found)))
        else:
            scan.chunks += 1
    return scan


def _records(inner: bytes, scan: BagScan) -> tuple[int, int]:
    """Collect the connection and message records of one chunk; (messages, bytes used)."""
    pos, n, found = 0, len(inner), 0
    while pos + 4 <= n:
        (hlen,) = struct.unpack_from("<I", inner, pos)
        if pos + 8 + hlen > n:
            break
        (dlen,) = struct.unpack_from("<I", inner, pos + 4 + hlen)
        data_pos = pos + 8 + hlen
        if data_pos + dlen > n:
            break
        try:
            fields = _fields(inner[pos + 4 : pos + 4 + hlen])
            op = _op(fields)
            if op == OP_MSG_DATA:
                conn = _uint(fields, "conn", 4)
                stamp = fields.get("time", b"")
                if len(stamp) != 8:
                    raise ValueError("message without a time")
                sec, nsec = struct.unpack("<II", stamp)
                payload = inner[data_pos : data_pos + dlen]
                scan.messages.append((conn, sec * 1_000_000_000 + nsec, payload))
                found += 1
            elif op == OP_CONNECTION:
                record = _connection(fields, inner[data_pos : data_pos + dlen])
                scan.connections.setdefault(record.conn, record)
        except (ValueError, UnicodeDecodeError):
            break  # a damaged record: its length cannot be trusted either
        pos = data_pos + dlen
    return found, pos
