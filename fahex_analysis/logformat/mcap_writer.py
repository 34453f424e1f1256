"""Write one run's tables as a ROS 2 MCAP file, the way the lab's recorder lays it out.

Profile ``ros2``, CDR messages, ``ros2msg`` schemas with dependencies embedded (custom
``fahex_msgs`` too), chunks compressed with zstd, message indexes after each chunk, a summary
(schemas, channels, statistics, chunk and metadata indexes, summary offsets) and a ``fahex_run``
metadata record. Built for the simulator's volume (~80 k messages per run, hundreds of runs): each
table is encoded in bulk through ``cdr.FixedLayout`` and message records are assembled with numpy,
so no Python code runs per message except for the rare variable-layout ones (events).
Deterministic: no clock is read, chunk boundaries depend only on the data, messages are
interleaved in log-time order with ties kept in table order.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import numpy.typing as npt
import pandas as pd
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

import fahex_analysis
from fahex_analysis.flightlog import TABLE_COLUMNS, RunId
from fahex_analysis.logformat.cdr import (
    PRIMITIVE_DTYPES,
    FixedLayout,
    NotFixedLayout,
    fixed_layout,
)
from fahex_analysis.logformat.messages import DEFAULT_TOPICS, build_typestore, schema_text
from fahex_analysis.logformat.tables import FRAME_IDS, fields_from_table

MAGIC = b"\x89MCAP0\r\n"
LIBRARY = f"fahex-analysis/{fahex_analysis.__version__}"
CHUNK_SIZE = 1024 * 1024  # uncompressed bytes per chunk (the mcap library's default)
COMPRESSIONS = ("zstd", "lz4", "none")
# What `ros2 bag record` stores per channel; readers of ROS 2 bags expect the key.
QOS_PROFILE = (
    "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)
# Message record: opcode u8, length u64, channel u16, sequence u32, log time u64, publish time u64.
_MESSAGE_HEADER = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
_INDEX_ENTRY = np.dtype([("log", "<u8"), ("offset", "<u8")])


def _record(rec: McapRecord) -> bytes:
    builder = RecordBuilder()
    rec.write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]


class _Topic:
    """One channel's messages: log times and complete MCAP message records, in table order."""

    def __init__(
        self, channel_id: int, log_ns: npt.NDArray[np.int64], records: list[bytes]
    ) -> None:
        self.channel_id = channel_id
        self.log_ns = log_ns
        self.records = records


def _message_records(
    channel_id: int, log_ns: npt.NDArray[np.int64], payloads: bytes | list[bytes], size: int
) -> list[bytes]:
    """MCAP message records for ``payloads`` (one buffer of fixed-size payloads, or a list)."""
    n = len(log_ns)
    if isinstance(payloads, bytes):
        rec = np.empty(n, dtype=np.dtype([("h", _MESSAGE_HEADER), ("data", "u1", (size,))]))
        rec["data"] = np.frombuffer(payloads, dtype=np.uint8).reshape(n, size)
        header = rec["h"]
        lengths: npt.NDArray[np.int64] | int = size
    else:
        header = np.empty(n, dtype=_MESSAGE_HEADER)
        lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)
    header["op"] = int(Opcode.MESSAGE)
    header["len"] = np.asarray(lengths) + (_MESSAGE_HEADER.itemsize - 9)
    header["ch"] = channel_id
    header["seq"] = np.arange(n, dtype=np.uint32)
    header["log"] = log_ns
    header["pub"] = log_ns
    if isinstance(payloads, bytes):
        buf = rec.tobytes()
        width = rec.dtype.itemsize
        return [buf[i : i + width] for i in range(0, len(buf), width)]
    heads = header.tobytes()
    w = _MESSAGE_HEADER.itemsize
    return [heads[i * w : (i + 1) * w] + p for i, p in enumerate(payloads)]


def _encode_table(
    name: str, df: pd.DataFrame, typename: str, start_ns: int, typestore: Any
) -> tuple[npt.NDArray[np.int64], bytes | list[bytes], int]:
    """Stamps and CDR payloads of table ``name`` (one buffer when fixed-layout, else a list)."""
    missing = [c for c in TABLE_COLUMNS[name] if c not in df.columns]
    if missing:
        raise ValueError(f"table '{name}' lacks columns {missing}")
    t = df["t"].to_numpy(dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"table '{name}' has non-finite times")
    stamp_ns = start_ns + np.rint(t * 1e9).astype(np.int64)
    if len(stamp_ns) and stamp_ns.min() < 0:
        raise ValueError(f"table '{name}': stamps before 1970 (start_ns={start_ns})")
    fields, stamps = fields_from_table(name, df, stamp_ns)
    strings = dict(FRAME_IDS[name])
    string_fields = {k: v for k, v in fields.items() if v.dtype == object}
    for key, values in string_fields.items():
        if len(set(values.tolist())) == 1:
            strings[key] = str(values[0])
    try:
        layout = fixed_layout(typestore.fielddefs, typename, strings)
    except NotFixedLayout:
        return stamps, _encode_each(typename, fields, stamps, strings, typestore), 0
    return stamps, layout.encode(_fill(layout, fields, stamps)), layout.size


def _fill(
    layout: FixedLayout,
    fields: Mapping[str, npt.NDArray[np.generic]],
    stamps: npt.NDArray[np.int64],
) -> npt.NDArray[np.void]:
    rec = layout.empty(len(stamps))
    rec["header.stamp.sec"] = stamps // 1_000_000_000
    rec["header.stamp.nanosec"] = stamps % 1_000_000_000
    names = set(rec.dtype.names or ())
    for key, values in fields.items():
        if values.dtype == object:
            continue  # constant strings are part of the layout
        if key not in names:
            raise KeyError(f"{layout.typename} has no field '{key}'")
        rec[key] = values
    return rec


def _encode_each(
    typename: str,
    fields: Mapping[str, npt.NDArray[np.generic]],
    stamps: npt.NDArray[np.int64],
    strings: Mapping[str, str],
    typestore: Any,
) -> list[bytes]:
    """Per-message CDR through rosbags, for messages whose strings vary (events, mixed names)."""
    types = typestore.types
    fielddefs = typestore.fielddefs
    out: list[bytes] = []

    def build(typ: str, prefix: str, i: int) -> Any:
        kwargs: dict[str, Any] = {}
        for fname, desc in fielddefs[typ][1]:
            path = f"{prefix}{fname}"
            if int(desc[0]) == 2:  # nested message
                kwargs[fname] = build(desc[1], f"{path}.", i)
            elif path in fields:
                value = fields[path][i]
                if fields[path].dtype == object:
                    kwargs[fname] = str(value)
                else:
                    kwargs[fname] = value.item() if np.ndim(value) == 0 else value
            elif path == "header.stamp.sec":
                kwargs[fname] = int(stamps[i] // 1_000_000_000)
            elif path == "header.stamp.nanosec":
                kwargs[fname] = int(stamps[i] % 1_000_000_000)
            elif path in strings:
                kwargs[fname] = strings[path]
            elif int(desc[0]) == 1:
                kwargs[fname] = "" if desc[1][0] == "string" else 0
            else:
                (_, sub), count = desc[1]
                kwargs[fname] = np.zeros(int(count), dtype=PRIMITIVE_DTYPES[sub[0]])
        return types[typ](**kwargs)

    for i in range(len(stamps)):
        out.append(bytes(typestore.serialize_cdr(build(typename, "", i), typename)))
    return out


def _compress(data: bytes, compression: str) -> tuple[str, bytes]:
    if compression == "zstd":
        return "zstd", zstandard.ZstdCompressor(level=3).compress(data)
    if compression == "lz4":
        return "lz4", lz4.frame.compress(data)
    return "", data


def _message_index(
    channel_id: int, log_ns: npt.NDArray[np.int64], offsets: npt.NDArray[np.int64]
) -> bytes:
    entries = np.empty(len(log_ns), dtype=_INDEX_ENTRY)
    entries["log"] = log_ns
    entries["offset"] = offsets
    body = entries.tobytes()
    return (
        struct.pack("<BQHI", int(Opcode.MESSAGE_INDEX), 6 + len(body), channel_id, len(body)) + body
    )


def write_run_mcap(
    path: Path | str,
    tables: Mapping[str, pd.DataFrame],
    *,
    run: RunId | None,
    metadata: Mapping[str, object],
    start_ns: int,
    topic_map: Mapping[str, str] | None = None,
    compression: str = "zstd",
    chunk_size: int = CHUNK_SIZE,
) -> None:
    """Write ``tables`` (``t`` in s after ``start_ns``) as a ROS 2 MCAP at ``path``, atomically.

    Header stamp and log time of each sample are ``start_ns + round(t * 1e9)`` ns. ``topic_map``
    maps table names to topics (a ``TopicMap`` is such a mapping); tables it omits use the
    defaults of ``messages.DEFAULT_TOPICS``. Empty or absent tables get no channel. ``metadata``
    (values turned to str) goes into the ``fahex_run`` metadata record, completed with the run
    identity. Raises ValueError for an unknown table, missing columns or an unknown compression.
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    unknown = sorted(set(tables) - set(DEFAULT_TOPICS))
    if unknown:
        raise ValueError(f"unknown tables {unknown}; known: {', '.join(DEFAULT_TOPICS)}")
    typestore = build_typestore()
    schema_ids: dict[str, int] = {}
    head: list[bytes] = [MAGIC, _record(Header(profile="ros2", library=LIBRARY))]
    schemas: list[bytes] = []
    channels: list[bytes] = []
    topics: list[_Topic] = []
    for name in DEFAULT_TOPICS:  # fixed order: channel ids and tie order do not depend on dicts
        df = tables.get(name)
        if df is None or len(df) == 0:
            continue
        default_topic, typename = DEFAULT_TOPICS[name]
        topic = (topic_map or {}).get(name, default_topic)
        if typename not in schema_ids:
            schema_ids[typename] = len(schema_ids) + 1
            schemas.append(
                _record(
                    Schema(
                        id=schema_ids[typename],
                        name=typename,
                        encoding="ros2msg",
                        data=schema_text(typename).encode(),
                    )
                )
            )
        channel_id = len(topics) + 1
        channels.append(
            _record(
                Channel(
                    id=channel_id,
                    topic=topic,
                    message_encoding="cdr",
                    schema_id=schema_ids[typename],
                    metadata={"offered_qos_profiles": QOS_PROFILE},
                )
            )
        )
        stamps, payloads, size = _encode_table(name, df, typename, start_ns, typestore)
        topics.append(
            _Topic(channel_id, stamps, _message_records(channel_id, stamps, payloads, size))
        )

    meta = {k: str(v) for k, v in metadata.items()}
    if run is not None:
        for key, value in (
            ("experiment", run.experiment),
            ("controller", run.controller),
            ("condition", run.condition),
            ("run", str(run.run)),
        ):
            meta.setdefault(key, value)
    meta = dict(sorted(meta.items()))

    out: list[bytes] = [*head, *schemas, *channels]
    offset = sum(len(b) for b in out)
    metadata_index = MetadataIndex(offset=offset, length=0, name="fahex_run")
    meta_record = _record(Metadata(name="fahex_run", metadata=meta))
    metadata_index.length = len(meta_record)
    out.append(meta_record)
    offset += len(meta_record)

    chunk_indexes, stats = _write_chunks(out, offset, topics, compression, chunk_size)
    stats.schema_count = len(schemas)
    stats.channel_count = len(channels)
    stats.metadata_count = 1
    out.append(_record(DataEnd(data_section_crc=0)))
    summary_start = sum(len(b) for b in out)

    groups: list[tuple[Opcode, list[bytes]]] = [
        (Opcode.SCHEMA, schemas),
        (Opcode.CHANNEL, channels),
        (Opcode.STATISTICS, [_record(stats)]),
        (Opcode.CHUNK_INDEX, [_record(c) for c in chunk_indexes]),
        (Opcode.METADATA_INDEX, [_record(metadata_index)]),
    ]
    summary: list[bytes] = []
    offsets: list[bytes] = []
    pos = summary_start
    for opcode, records in groups:
        length = sum(len(r) for r in records)
        offsets.append(
            _record(SummaryOffset(group_opcode=opcode, group_start=pos, group_length=length))
        )
        summary.extend(records)
        pos += length
    summary_offset_start = pos
    summary_data = b"".join(summary + offsets)
    crc = zlib.crc32(summary_data)
    crc = zlib.crc32(
        struct.pack("<BQQQ", int(Opcode.FOOTER), 20, summary_start, summary_offset_start), crc
    )
    out.append(summary_data)
    out.append(
        _record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
    )
    out.append(MAGIC)
    _write_atomically(Path(path), out)


def _write_chunks(
    out: list[bytes], offset: int, topics: list[_Topic], compression: str, chunk_size: int
) -> tuple[list[ChunkIndex], Statistics]:
    """Append chunks + message indexes to ``out`` (starting at file ``offset``); indexes, stats."""
    records: list[bytes] = [r for topic in topics for r in topic.records]
    log_ns = np.concatenate([t.log_ns for t in topics]) if topics else np.zeros(0, np.int64)
    channel = (
        np.concatenate([np.full(len(t.log_ns), t.channel_id, dtype=np.int64) for t in topics])
        if topics
        else np.zeros(0, np.int64)
    )
    order = np.argsort(log_ns, kind="stable")
    sizes = np.fromiter((len(r) for r in records), dtype=np.int64, count=len(records))[order]
    ends = np.cumsum(sizes)
    stats = Statistics(
        attachment_count=0,
        channel_count=0,
        channel_message_counts={t.channel_id: len(t.log_ns) for t in topics},
        chunk_count=0,
        message_count=len(records),
        metadata_count=0,
        message_start_time=int(log_ns.min()) if len(log_ns) else 0,
        message_end_time=int(log_ns.max()) if len(log_ns) else 0,
        schema_count=0,
    )
    indexes: list[ChunkIndex] = []
    start = 0
    while start < len(order):
        base = ends[start - 1] if start else 0
        # Like the mcap Writer: a chunk closes after the message that takes it past chunk_size.
        stop = min(int(np.searchsorted(ends, base + chunk_size, side="right")) + 1, len(order))
        sel = order[start:stop]
        data = b"".join([records[i] for i in sel])
        in_chunk = ends[start:stop] - sizes[start:stop] - base
        chunk_log = log_ns[sel]
        name, compressed = _compress(data, compression)
        chunk = _record(
            Chunk(
                compression=name,
                data=compressed,
                message_start_time=int(chunk_log.min()),
                message_end_time=int(chunk_log.max()),
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            )
        )
        chunk_offset = offset
        out.append(chunk)
        offset += len(chunk)
        index_start = offset
        index_offsets: dict[int, int] = {}
        chunk_channels = channel[sel]
        for ch in np.unique(chunk_channels).tolist():
            mask = chunk_channels == ch
            rec = _message_index(int(ch), chunk_log[mask], in_chunk[mask])
            index_offsets[int(ch)] = offset
            out.append(rec)
            offset += len(rec)
        indexes.append(
            ChunkIndex(
                message_start_time=int(chunk_log.min()),
                message_end_time=int(chunk_log.max()),
                chunk_start_offset=chunk_offset,
                chunk_length=len(chunk),
                message_index_offsets=index_offsets,
                message_index_length=offset - index_start,
                compression=name,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        start = stop
    stats.chunk_count = len(indexes)
    return indexes, stats


def _write_atomically(path: Path, parts: list[bytes]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as fh:
            for part in parts:
                fh.write(part)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def encode_table_cdr(
    name: str, df: pd.DataFrame, *, start_ns: int, typestore: Any | None = None
) -> tuple[npt.NDArray[np.int64], list[bytes]]:
    """Stamps (int64 ns) and CDR payloads of table ``name`` as ``write_run_mcap`` encodes them.

    For other containers (ROS 2 bag folders, tests); the message type is the table's default.
    """
    store = typestore if typestore is not None else build_typestore()
    stamps, payloads, size = _encode_table(name, df, DEFAULT_TOPICS[name][1], start_ns, store)
    if isinstance(payloads, bytes):
        return stamps, [payloads[i : i + size] for i in range(0, len(payloads), size)]
    return stamps, payloads
