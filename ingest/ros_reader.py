"""Read ROS logs (MCAP with embedded ros2msg schemas, ROS 1 bags, ROS 2 bag folders) into tables.

Tables come back with the columns of ``TABLE_COLUMNS`` except time, which is ``t_ns`` (int64 ns,
header stamp or px4 ``timestamp``; a zero stamp falls back to log time); the front-end picks the
clock origin.

This module holds the ROS-level logic: which topic feeds each table (by name, else by message
type), which fields its converter needs, decoding (one structured dtype for fixed-layout
messages, rosbags one message at a time for the rest) and the conversion to tables. The
container's bytes are read elsewhere: MCAP by the project's record walker (``mcap_walker``),
which gathers only what ``_plan_channels`` asks for; ROS 1 bags and ROS 2 bag folders by
rosbags, after ``bag1_scan`` has walked a ROS 1 bag's record headers (chunk sizes checked,
rosbags' decompressors bounded) or every chunk of a ROS 2 bag's MCAP storage has been inflated
within the limits (``mcap_walker.check_mcap_chunks``). A ROS 1 bag without a usable index
(recorder died, file cut) is read chunk by chunk from the start instead, as ``rosbag reindex``
does. Both produce ``channels.Channel`` batches.

The format is detected once, by ``detect.locate_log``, and passed in (``fmt``). Only the
exceptions the parsers raise for malformed input are turned into LogFormatError or warnings,
around the calls into them; any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import functools
import sqlite3
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TypeVar

import numpy as np
import numpy.typing as npt
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.base import TypesysError

from fahex_analysis.columns import Columns
from fahex_analysis.errors import FahexError, LogFormatError, MissingSignalError
from fahex_analysis.flightlog import REQUIRED_TABLES, TABLE_COLUMNS, Provenance
from fahex_analysis.ingest import bag1_scan
from fahex_analysis.ingest.channels import Bulk, Channel, Gather
from fahex_analysis.ingest.detect import ROS_FORMATS, LogFormat, locate_log
from fahex_analysis.ingest.errtext import lost_data_note, one_line
from fahex_analysis.ingest.mcap_walker import McapWalker, check_mcap_chunks
from fahex_analysis.ingest.topics import ACCEPTED_TYPES, NOT_BY_TYPE, TopicMap
from fahex_analysis.logformat.cdr import NotFixedLayout, layout_from_payload
from fahex_analysis.logformat.messages import MSG_DEFINITIONS
from fahex_analysis.logformat.tables import (
    CONVERTERS,
    FIELDS_USED,
    empty_table_ns,
    sample_times_ns,
)

if TYPE_CHECKING:  # rosbags' reader stack (~0.1 s) loads only for ROS 1/2 bags, not for MCAP
    import pandas as pd
    from rosbags.highlevel import AnyReader

_T = TypeVar("_T")
# The walker under its former name here (tests patch its methods through this module).
_McapWalker = McapWalker
# What rosbags raises for a malformed message payload: its deserialisers wrap struct.error,
# UnicodeDecodeError and ValueError into SerdeError; a corrupt sequence length can still end in
# IndexError, or MemoryError when it sizes an allocation (both seen fuzzing).
_PAYLOAD_ERRORS: tuple[type[Exception], ...] = (SerdeError, IndexError, MemoryError)
# What rosbags' message-definition parser raises for a malformed definition.
_DEFINITION_ERRORS: tuple[type[Exception], ...] = (TypesysError, ValueError)
# Topic-name hints that a pose comes from motion capture, preferred when searching by type.
_MOCAP_HINTS = ("vrpn", "mocap", "vicon", "optitrack", "vision", "qualisys")


@functools.cache
def _bag_errors() -> tuple[type[BaseException], ...]:
    """What rosbags' bag readers raise for a malformed bag, around the calls into them.

    Their own errors, and what their pure-Python parsers let through from corrupt bytes: a
    length field read as 2**40 bytes (MemoryError), an index or offset past a buffer
    (IndexError, KeyError, struct.error, ValueError), a record header that fails one of the
    ROS 1 reader's ``assert`` checks (AssertionError), a damaged SQLite storage (apsw.Error,
    which rosbags reads .db3 files with, or sqlite3.DatabaseError), and the ValueError of
    ``bag1_scan.inflate_chunk``, which rosbags calls to inflate ROS 1 chunks. Imported here:
    rosbags' reader stack loads only when a bag is read.
    """
    import apsw
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Bag1Error
    from rosbags.rosbag2 import ReaderError as Bag2Error

    return (
        AnyReaderError,
        Bag1Error,
        Bag2Error,
        SerdeError,
        TypesysError,
        struct.error,
        ValueError,
        IndexError,
        KeyError,
        UnicodeDecodeError,
        OverflowError,
        EOFError,
        MemoryError,
        AssertionError,
        apsw.Error,
        sqlite3.DatabaseError,
    )


def _from_bag(items: Iterable[_T], path: Path) -> Iterator[_T]:
    """``items`` (rosbags' message iterator), its parser errors raised as LogFormatError.

    Only the step into rosbags is guarded; the caller's loop body is the project's code.
    """
    it = iter(items)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except FahexError:
            raise
        except _bag_errors() as exc:
            raise LogFormatError(
                path, f"unreadable ROS bag ({type(exc).__name__}: {one_line(exc)})"
            ) from exc
        yield item


def read_ros_log(
    path: Path,
    topic_map: TopicMap,
    provenance: Provenance,
    *,
    required: Sequence[str] = REQUIRED_TABLES,
    bulk: bool = True,
) -> dict[str, pd.DataFrame]:
    """``read_ros_columns`` with each table as a DataFrame (RangeIndex)."""
    tables = read_ros_columns(path, topic_map, provenance, required=required, bulk=bulk)
    return {name: table.to_pandas() for name, table in tables.items()}


def read_ros_columns(
    path: Path,
    topic_map: TopicMap,
    provenance: Provenance,
    *,
    fmt: LogFormat | None = None,
    required: Sequence[str] = REQUIRED_TABLES,
    bulk: bool = True,
) -> dict[str, Columns]:
    """Tables (``t_ns`` int64 ns instead of ``t``) from an MCAP, a ROS 1 bag or a ROS 2 bag folder.

    ``fmt`` is the format ``detect.locate_log`` found for ``path`` (None: detect it here, for
    callers that did not). Fills ``provenance.message_counts`` (per topic),
    ``provenance.metadata`` (the MCAP ``fahex_run`` record) and warnings. Tables in ``required``
    that are found neither by topic nor by message type raise MissingSignalError; the others
    come back empty. ``bulk=False`` forces per-message decoding (for tests and benchmarks).
    Raises LogFormatError for anything that is not a readable ROS log.
    """
    path = Path(path)
    if fmt is None:
        path, fmt = locate_log(path)
    if fmt not in ROS_FORMATS:
        raise LogFormatError(path, f"not an MCAP file, ROS 1 bag or ROS 2 bag folder (a {fmt} log)")
    try:
        if fmt is LogFormat.MCAP:
            with open(path, "rb") as fh:
                walker = McapWalker(path, fh, provenance)
                channels = walker.open()
                collect = walker.collect if walker.indexed else None
                return _tables(path, channels, collect, topic_map, provenance, required, bulk)
        if fmt is LogFormat.ROS1:
            channels = _read_bag1(path, provenance)
        elif fmt is LogFormat.ROS2:
            channels = _read_bag2(path, provenance)
        else:  # a bare SQLite storage file: locate_log names its bag folder
            raise LogFormatError(path, "SQLite storage file; pass its ROS 2 bag folder")
        return _tables(path, channels, None, topic_map, provenance, required, bulk)
    except OSError as exc:
        raise LogFormatError(path, f"cannot read: {exc.strerror or exc}") from exc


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


def _read_bag1(path: Path, provenance: Provenance) -> list[Channel]:
    """A ROS 1 bag: rosbags through its index when complete, else a sequential chunk scan."""
    with open(path, "rb") as fh:
        layout = bag1_scan.read_layout(path, fh)  # refuses chunks past the inflation limits
        if not layout.indexed:
            return _scan_bag1(path, fh, layout, provenance)
    return _read_bag(path, provenance, layout)


def _read_bag2(path: Path, provenance: Provenance) -> list[Channel]:
    """A ROS 2 bag folder through rosbags, its MCAP storage files' chunks checked first."""
    for member in sorted(path.iterdir()):
        if member.suffix == ".mcap" and member.is_file():
            check_mcap_chunks(member)
    return _read_bag(path, provenance)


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
) -> list[Channel]:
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
        except _DEFINITION_ERRORS as exc:
            raise LogFormatError(
                path,
                f"topic {topic}: unreadable message definition of {msgtype} "
                f"({type(exc).__name__}: {one_line(exc)})",
            ) from exc
        names[conn.conn] = (topic, msgtype)
    try:
        store.register(types)
    except _DEFINITION_ERRORS as exc:  # conflicting definitions of one type
        raise LogFormatError(path, f"inconsistent message definitions ({one_line(exc)})") from exc
    by_key: dict[tuple[str, str], Channel] = {}
    batches: dict[tuple[str, str], tuple[list[int], list[bytes]]] = {}
    orphans = 0
    for cid, log_ns, raw in scan.messages:
        key = names.get(cid)
        if key is None:
            orphans += 1
            continue
        if key not in by_key:
            by_key[key] = Channel(key[0], key[1], dict(store.fielddefs), "ros1")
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
) -> list[Channel]:
    """Channels through rosbags; ``layout``: a ROS 1 bag's walked chunks, to bound inflation."""
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([path], default_typestore=_default_typestore())
        reader.open()
    except FahexError:
        raise
    except _bag_errors() as exc:
        raise LogFormatError(
            path, f"not a readable ROS bag ({type(exc).__name__}: {one_line(exc)})"
        ) from exc
    if layout is not None and not _bound_chunks(reader, layout):
        reader.close()
        provenance.warn(f"{path.name}: bag index disagrees with its chunks; read sequentially")
        with open(path, "rb") as fh:
            return _scan_bag1(path, fh, layout, provenance)
    try:
        by_topic: dict[tuple[str, str], Channel] = {}
        for conn in reader.connections:
            key = (conn.topic, conn.msgtype)
            if key not in by_topic:
                ros1 = conn.msgdef.format.name == "MSG" and not path.is_dir()
                by_topic[key] = Channel(
                    conn.topic,
                    conn.msgtype,
                    dict(reader.typestore.fielddefs),
                    "ros1" if ros1 else "cdr",
                )
        batches: dict[int, tuple[list[int], list[bytes]]] = {}
        for conn, log_ns, raw in _from_bag(reader.messages(), path):
            ch = by_topic[(conn.topic, conn.msgtype)]
            logs, raws = batches.setdefault(id(ch), ([], []))
            logs.append(log_ns)
            raws.append(bytes(raw))
        for ch in by_topic.values():
            logs, raws = batches.get(id(ch), ([], []))
            ch.log_parts.append(np.asarray(logs, dtype=np.int64))
            ch.payload_parts.append(raws)
            ch.count += len(raws)
    finally:
        reader.close()
    return list(by_topic.values())


# ---------------------------------------------------------------------------------------------
# Channels -> tables


def _decode_bulk(ch: Channel) -> dict[str, npt.NDArray[Any]] | None:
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


_TYPESTORES: dict[str, Any] = {}  # message definitions (repr) → their rosbags typestore
_TYPESTORES_MAX = 32  # a log's definitions are untrusted: the cache stays small


def _typestore(fielddefs: dict[str, Any]) -> Any:
    """A rosbags typestore of ``fielddefs``, shared by the logs that declare the same ones.

    rosbags compiles a deserializer per type on first use (~10 ms for the events topic); a
    worker ingesting a campaign compiles it once instead of once per log.
    """
    key = repr(sorted(fielddefs.items()))
    store = _TYPESTORES.get(key)
    if store is None:
        store = get_typestore(Stores.EMPTY)
        store.register(fielddefs)
        if len(_TYPESTORES) >= _TYPESTORES_MAX:
            _TYPESTORES.pop(next(iter(_TYPESTORES)))  # the oldest
        _TYPESTORES[key] = store
    return store


def _decode_each(
    ch: Channel, provenance: Provenance
) -> tuple[dict[str, npt.NDArray[Any]], npt.NDArray[np.bool_]]:
    """Field columns through rosbags, one message at a time; mask of the decodable messages."""
    assert ch.fielddefs is not None
    store = _typestore(ch.fielddefs)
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
            except _PAYLOAD_ERRORS:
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
    channels: list[Channel], topic_map: TopicMap, provenance: Provenance
) -> dict[str, Channel]:
    """The channel feeding each table: by topic name, else by accepted message type."""
    chosen: dict[str, Channel] = {}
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
    channels: list[Channel],
    collect: Callable[[], None] | None,
    topic_map: TopicMap,
    provenance: Provenance,
    required: Sequence[str],
    bulk: bool,
) -> dict[str, Columns]:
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
    tables: dict[str, Columns] = {}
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


def _count_messages(channels: list[Channel], provenance: Provenance) -> None:
    for ch in channels:
        provenance.message_counts[ch.topic] = provenance.message_counts.get(ch.topic, 0) + ch.count


def _plan_channels(channels: list[Channel], chosen: dict[str, Channel], bulk: bool) -> None:
    """Set what an indexed MCAP read gathers per channel: the fields its tables convert."""
    prefixes: dict[int, tuple[str, ...] | None] = {}
    for table, source in chosen.items():
        used = FIELDS_USED.get((table, source.typename))
        before = prefixes.get(id(source), ())
        prefixes[id(source)] = None if used is None or before is None else (*before, *used)
    for ch in channels:
        if id(ch) not in prefixes:
            ch.mode = Gather.COUNT
        elif bulk:
            ch.mode, ch.bulk = Gather.BULK, Bulk(prefixes[id(ch)], ch.count)
        else:
            ch.mode = Gather.RAW


def _decode(
    ch: Channel, provenance: Provenance, bulk: bool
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
