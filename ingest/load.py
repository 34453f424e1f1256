"""Turn the log file(s) of one run into a FlightLog: detect, read, clean, align, merge, cache.

The files of one run (e.g. ``exp2_indi_nominal_run01.mcap`` + ``.tlog``) are merged: the first
companion-computer log (MCAP, ROS 1/2 bag) is the *primary*, its clock is the run's clock, and its
tables win; tables only another file has are mapped onto the primary clock (TIMESYNC, else
angular-rate cross-correlation; see ``clock``) and added. The clock origin is the earliest stamp
of the primary's tables; ``t = (t_ns − origin_ns) / 1e9`` is computed from int64 differences so
simulator stamps round-trip exactly.

Run identity, per file, first found wins: the MCAP ``fahex_run`` metadata (``provenance.metadata``),
the file name (``exp1_geo_cf0.5_run03.mcap``), a manifest next to the logs. A manifest is either
``manifest.toml`` with ``[[run]]`` tables (``file``, ``experiment``, ``controller``, ``condition``,
``run``) or ``manifest.csv`` with those five columns; ``file`` matches a file name or its stem.
Every identity must fit the grammar of ``fahex_analysis.identity``; one that does not is ignored
with a warning naming the file (a bad manifest entry is an error). Companions that name different
runs, or two ROS logs in one run, are refused naming both files. The identity is found at every
load (never cached): the cache is keyed by content, and a renamed copy is another run.

Cache: ``<cache_dir>/<key>/`` holds every table as Parquet plus ``provenance.json``; the key is the
sha256 of the input files' contents, the topic map and ``INGEST_VERSION``, so a changed log, map
or ingest version never hits a stale entry (the required tables are checked on every load).
Entries are written to a temporary folder and renamed into place. Input logs are only ever opened
read-only.

A saved FlightLog folder (``save_flightlog``'s output, ``fahex-ingest --out DIR``'s runs) is a log
like the others: ``load_flightlog`` reads it back (``is_saved_flightlog``), with its identity and
the provenance of the logs it was made from.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
import tomllib
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fahex_analysis.columns import Columns, as_columns
from fahex_analysis.errors import ConfigError, LogFormatError, MissingSignalError, RunIdentityError
from fahex_analysis.flightlog import (
    AUX_TABLE_COLUMNS,
    REQUIRED_TABLES,
    TABLE_COLUMNS,
    FlightLog,
    Provenance,
    RunId,
)
from fahex_analysis.identity import log_stem, quote, run_id_from_metadata, run_id_from_name
from fahex_analysis.ingest import clock
from fahex_analysis.ingest.detect import ROS_FORMATS, LogFormat, locate_log
from fahex_analysis.ingest.errtext import lost_data_note
from fahex_analysis.ingest.quiet import captured_output
from fahex_analysis.ingest.timeline import clean_columns_stats
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.lazytables import LazyTables, TableReader
from fahex_analysis.schema import TABLES, Dtype, conform, conform_columns, empty_column
from fahex_analysis.sources import Source as Source

if TYPE_CHECKING:  # DataFrames are built for callers; ingesting and saving never need pandas
    import pandas as pd

# 2: the run identity is no longer cached (it depends on the file names, found at each load).
INGEST_VERSION = "2"
SAVED_FORMAT = "fahex-flightlog"
SAVED_VERSION = 1
PROVENANCE_FILE = "provenance.json"
# Reader-internal tables that feed the clock mapping but are not part of a FlightLog.
_INTERNAL_TABLES = frozenset({"timesync"})
# Every table a saved FlightLog may hold: the declared ones and the flight-controller-only ones.
_SAVED_TABLES: dict[str, list[str]] = {**TABLE_COLUMNS, **AUX_TABLE_COLUMNS}
_HASH_BLOCK = 1 << 20


# --------------------------------------------------------------------------- sources


def _hash_file(path: Path, digest: Any) -> int:
    size = 0
    with path.open("rb", buffering=0) as stream:
        buf = bytearray(_HASH_BLOCK)
        view = memoryview(buf)
        while n := stream.readinto(buf):
            digest.update(view[:n])
            size += n
    return size


def _locate(path: Path) -> tuple[Path, LogFormat]:
    """Detect ``path``'s format, once (a bare .db3 becomes its bag folder); see ``locate_log``."""
    return locate_log(path)


def _digest(path: Path) -> tuple[int, str]:
    """(bytes, sha256 hex) of a file, or of a folder's files with their relative names."""
    digest = hashlib.sha256()
    if path.is_dir():
        size = 0
        for member in sorted(p for p in path.rglob("*") if p.is_file()):
            digest.update(str(member.relative_to(path)).encode() + b"\0")
            size += _hash_file(member, digest)
    else:
        size = _hash_file(path, digest)
    if size == 0:
        raise LogFormatError(path, "file is empty")
    return size, digest.hexdigest()


def _source(path: Path, memo: Path | None = None) -> Source:
    """Detect and hash ``path`` (a bare .db3 becomes its bag folder); see ``_memo_digest``."""
    path, fmt = _locate(path)
    size, sha256 = _digest(path) if memo is None else _memo_digest(path, memo)
    return Source(path=path, format=fmt, size=size, sha256=sha256)


DIGEST_MEMO = "digests"  # folder of the cache holding the hashes of files seen before


def _stat_identity(path: Path) -> str | None:
    """What changes whenever a file's content may have: device, inode, size, mtime, ctime.

    ctime cannot be set back by a user (``touch -d`` sets mtime only), and any write moves it;
    a file whose identity is unchanged has the content it had when it was hashed.
    """
    try:
        st = path.stat()
    except OSError:
        return None
    if not path.is_file():
        return None  # a ROS 2 bag folder: hashed each time (its members could change alone)
    real = os.path.realpath(path)
    return f"{real}\0{st.st_dev}\0{st.st_ino}\0{st.st_size}\0{st.st_mtime_ns}\0{st.st_ctime_ns}"


def _memo_digest(path: Path, memo: Path) -> tuple[int, str]:
    """``_digest`` of ``path``, remembered in ``memo`` by the file's stat identity.

    A cached re-report of a campaign would otherwise read and hash every log (1.9 GB for the
    full campaign: seconds of CPU) only to find the tables it cached. The memo is a cache: any
    problem with it (unreadable, damaged, unwritable) costs a re-hash, never a wrong answer.
    """
    identity = _stat_identity(path)
    if identity is None:
        return _digest(path)
    entry = memo / hashlib.sha256(identity.encode("utf-8", "surrogateescape")).hexdigest()
    try:
        size_text, sha = entry.read_text(encoding="ascii").split()
        size = int(size_text)
        if size > 0 and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha):
            return size, sha
    except (OSError, ValueError, UnicodeDecodeError):
        pass
    size, sha = _digest(path)
    if _stat_identity(path) == identity:  # not changed while being read
        try:
            memo.mkdir(parents=True, exist_ok=True)
            tmp = entry.with_name(f".{entry.name}.{os.getpid()}")
            tmp.write_text(f"{size} {sha}\n", encoding="ascii")
            os.replace(tmp, entry)
        except OSError:
            pass  # an unwritable cache: the next run hashes again
    return size, sha


class _Hashing:
    """Hash input files in a thread while they are ingested (no cache: nothing needs it before).

    sha256 runs at ~170–500 MB/s without SHA instructions (1.2 s for a 10-minute log) and
    releases the GIL, so on a second core it costs no wall time. ``result`` joins the thread
    and re-raises what hashing raised.
    """

    def __init__(self, paths: Sequence[Path]) -> None:
        import threading

        self.paths = list(paths)
        self.digests: list[tuple[int, str]] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="fahex-hash", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.digests = [_digest(p) for p in self.paths]
        except BaseException as exc:  # re-raised in the caller's thread by ``result``
            self.error = exc

    def result(self) -> list[tuple[int, str]]:
        """(bytes, sha256) per path, once hashing is done."""
        self.thread.join()
        if self.error is not None:
            raise self.error
        return self.digests


def _read_source(
    source: Source, topic_map: TopicMap, provenance: Provenance
) -> Mapping[str, Columns | pd.DataFrame]:
    """The reader's tables (``t_ns`` on the source's clock) for one source."""
    if source.format in ROS_FORMATS:
        from fahex_analysis.ingest.ros_reader import read_ros_columns

        return dict(
            read_ros_columns(source.path, topic_map, provenance, fmt=source.format, required=())
        )
    # pymavlink and pyulog print diagnostics about damaged records to stdout/stderr; those lines
    # quote log bytes and would reach the terminal raw, so they are captured and counted instead.
    with captured_output() as chatter:
        if source.format is LogFormat.TLOG:
            from fahex_analysis.ingest.mavlink_reader import read_tlog

            tables = read_tlog(source.path, provenance)
        elif source.format is LogFormat.DATAFLASH:
            from fahex_analysis.ingest.mavlink_reader import read_dataflash

            tables = read_dataflash(source.path, provenance)
        elif source.format is LogFormat.ULOG:
            from fahex_analysis.ingest.ulog_reader import read_ulog

            tables = read_ulog(source.path, provenance)
        else:
            raise LogFormatError(source.path, f"no reader for format '{source.format}'")
    lines = chatter.lines()
    if lines:
        provenance.count(f"{source.format}.parser_messages", len(lines))
        provenance.warn(
            f"{source.path.name}: the {source.format} parser reported {len(lines)} problem(s), "
            f"first: {quote(lines[0])}"
        )
    return tables


# --------------------------------------------------------------------------- cache


def default_cache_dir() -> Path:
    """``$XDG_CACHE_HOME/fahex-analysis/ingest`` (``~/.cache/...`` when unset)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fahex-analysis" / "ingest"


def cache_key(sources: Sequence[Source], topic_map: TopicMap) -> str:
    """Hex key of an ingest result: input contents, topic map, ingest version.

    The required tables are not part of it: they decide only whether a result is refused
    (checked on every load, cached or not), never what the tables hold.
    """
    payload = json.dumps(
        {
            "ingest_version": INGEST_VERSION,
            "sources": [[str(s.format), s.sha256] for s in sources],
            "topic_map": dict(topic_map),
        },
        sort_keys=True,
    )
    return hashlib.sha256(payload.encode()).hexdigest()


def _replace_dir(tmp: Path, target: Path) -> None:
    """Move the finished folder ``tmp`` to ``target``, replacing an older ``target``."""
    if target.exists():
        trash = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, trash)
        os.replace(tmp, target)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, target)


def _provenance_json(flightlog: FlightLog) -> dict[str, Any]:
    return {
        "format": SAVED_FORMAT,
        "version": SAVED_VERSION,
        "run": None if flightlog.run is None else dataclasses.asdict(flightlog.run),
        "tables": sorted(flightlog.tables),
        # What replay would need but the log lacks (ingest wrote the rest); informative only.
        "missing_tables": missing_tables(flightlog),
        "provenance": flightlog.provenance.record(),
    }


def _write_parquet(frame: Columns, path: Path) -> None:
    """One table as Parquet, dictionary-encoding only its non-float columns.

    Float signals hardly ever repeat: pyarrow's dictionary attempt on them was ~3/4 of the write
    time and made the files larger. Written from numpy columns (no pandas metadata): read back
    with ``pandas.read_parquet`` they are the frame ``frame.to_pandas()`` gives.
    """
    import pyarrow.parquet as pq

    # An empty or all-missing column is written in its declared dtype (schema.TABLES).
    frame = conform_columns(path.stem, frame)
    dictionary = [c for c in frame.columns if frame[c].dtype.kind not in "fc"]
    table = frame.to_arrow()
    pq.write_table(table, str(path), compression="snappy", use_dictionary=dictionary or False)


def save_flightlog(flightlog: FlightLog, out_dir: Path) -> Path:
    """Write ``<table>.parquet`` per table and ``provenance.json`` into ``out_dir``, atomically."""
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.tmp-", dir=out_dir.parent))
    tmp.chmod(0o755)  # mkdtemp creates 0700; ingest outputs are for sharing
    try:
        # Two threads: pyarrow encodes and compresses without the GIL, and a run's tables are
        # independent files (each written whole by one thread: the bytes do not depend on it).
        with ThreadPoolExecutor(max_workers=2, thread_name_prefix="parquet") as pool:
            written = [
                pool.submit(_write_parquet, flightlog.columns(name), tmp / f"{name}.parquet")
                for name in flightlog.tables
            ]
            for future in written:
                future.result()
        with (tmp / PROVENANCE_FILE).open("w", encoding="utf-8") as stream:
            json.dump(_provenance_json(flightlog), stream, indent=1, sort_keys=True)
        _replace_dir(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _parquet_reader(directory: Path) -> TableReader:
    """``read(name, columns)`` of the tables saved in ``directory`` (LazyTables' reader)."""

    def read(name: str, columns: Sequence[str] | None) -> pd.DataFrame:
        import pyarrow.parquet as pq

        path = directory / f"{name}.parquet"
        try:
            # pyarrow's file reader, not pandas.read_parquet (the same frame, ~1 ms less a
            # table: a cached campaign report reads three or four tables a run); one open
            # file for the schema and the columns.
            with pq.ParquetFile(path) as file:
                wanted = None
                if columns is not None:
                    have = set(file.schema_arrow.names)
                    wanted = [c for c in columns if c in have]
                table = file.read(columns=wanted, use_pandas_metadata=True)
            # Declared dtypes on read-back: an empty table saved as float64 reads as declared.
            return conform(name, table.to_pandas())
        except (OSError, ValueError) as exc:
            raise LogFormatError(
                path, f"unreadable cached table ({exc}); delete {directory} or use --no-cache"
            ) from exc

    return read


_PROVENANCE_TYPES: dict[str, type | tuple[type, ...]] = {
    "sources": list,
    "message_counts": dict,
    "time_origin": (int, float),
    "clock_offsets": dict,
    "repairs": dict,
    "warnings": list,
    "metadata": dict,
}


def _saved_problem(meta: dict[str, Any], directory: Path) -> str | None:
    """What makes a saved FlightLog's provenance.json or tables unusable (None when nothing).

    Checks the shape of every entry and, from each Parquet footer only, that every table has
    its canonical columns: a damaged cache entry must be rebuilt, not trusted.
    """
    names = meta.get("tables")
    if not isinstance(names, list) or not all(n in _SAVED_TABLES for n in names):
        return f"'tables' must list known table names, got {str(names)[:80]}"
    if not (meta.get("run") is None or isinstance(meta.get("run"), dict)):
        return "'run' must be an object or null"
    prov = meta.get("provenance")
    if not isinstance(prov, dict) or not set(prov) <= set(_PROVENANCE_TYPES):
        return "'provenance' must be an object with the Provenance fields"
    for key, kind in _PROVENANCE_TYPES.items():
        if key in prov and not isinstance(prov[key], kind):
            return f"provenance '{key}' has the wrong type ({type(prov[key]).__name__})"
    import pyarrow.parquet as pq

    for name in names:
        path = directory / f"{name}.parquet"
        try:
            have = set(pq.read_schema(path).names)
        except FileNotFoundError:
            return f"table file {path.name} missing"
        except (OSError, ValueError) as exc:
            return f"table file {path.name} unreadable ({exc})"
        # A saved table may hold a subset of its declared columns (a foreign log has no
        # controller internals), but never other columns, and always its time column.
        known = set(_SAVED_TABLES[name])
        foreign = sorted(have - known - {"__index_level_0__"})
        if foreign:
            return f"table {name} has unknown columns {', '.join(foreign[:5])}"
        if _SAVED_TABLES[name][0] not in have:
            return f"table {name} lacks its time column {_SAVED_TABLES[name][0]}"
    return None


def missing_tables(flightlog: FlightLog) -> list[str]:
    """The tables of ``REQUIRED_TABLES`` (what metrics and replay read) that ``flightlog`` lacks."""
    return [name for name in REQUIRED_TABLES if name not in flightlog.tables]


def is_saved_flightlog(path: Path) -> bool:
    """Whether ``path`` is a folder holding a saved FlightLog (``fahex-ingest --out``'s runs).

    A folder with ``provenance.json`` and no ``metadata.yaml`` (a ROS 2 bag's) counts: a damaged
    one is then refused by ``read_saved_flightlog`` with its reason, not as "not a bag".
    """
    path = Path(path)
    try:
        return (path / PROVENANCE_FILE).is_file() and not (path / "metadata.yaml").exists()
    except OSError:
        return False


def read_saved_flightlog(directory: Path) -> FlightLog:
    """A FlightLog written by ``save_flightlog`` (LogFormatError when the folder is not one).

    Its tables are a ``LazyTables``: each Parquet file is read when first used.
    """
    directory = Path(directory)
    meta_path = directory / PROVENANCE_FILE
    try:
        with meta_path.open(encoding="utf-8") as stream:
            meta = json.load(stream)
    except FileNotFoundError as exc:
        raise LogFormatError(directory, f"not a saved FlightLog (no {PROVENANCE_FILE})") from exc
    except (OSError, json.JSONDecodeError) as exc:
        raise LogFormatError(meta_path, f"unreadable provenance ({exc})") from exc
    if not isinstance(meta, dict) or meta.get("format") != SAVED_FORMAT:
        raise LogFormatError(meta_path, f"not a {SAVED_FORMAT} provenance file")
    problem = _saved_problem(meta, directory)
    if problem is not None:
        raise LogFormatError(meta_path, problem)
    # Tables are read when a stage asks for them (most need three of nine, a few columns of
    # the controller's); the footers were checked above, so a damaged entry is rebuilt.
    tables = LazyTables(meta["tables"], _parquet_reader(directory))
    try:
        run = None if meta["run"] is None else RunId(**meta["run"])
    except (TypeError, RunIdentityError) as exc:
        raise LogFormatError(meta_path, f"invalid run identity ({exc})") from exc
    try:
        provenance = Provenance.from_record(meta["provenance"])
    except (TypeError, ValueError) as exc:
        raise LogFormatError(meta_path, f"invalid provenance ({exc})") from exc
    return FlightLog(tables=tables, run=run, provenance=provenance)


# --------------------------------------------------------------------------- run identity


def _validated_run(entry: dict[str, Any], where: Path) -> RunId:
    try:
        return RunId.parse(
            entry.get("experiment"),
            entry.get("controller"),
            entry.get("condition"),
            entry.get("run"),
        )
    except RunIdentityError as exc:
        # A manifest is the user's own file: a bad entry is an error to fix, not a warning.
        raise ConfigError(
            f"{where}: entry for {quote(entry.get('file'))}: {exc} (needs experiment, controller, "
            "condition and a run number ≥ 1)"
        ) from exc


def run_from_manifest(path: Path) -> RunId | None:
    """Run identity of ``path`` from ``manifest.toml``/``manifest.csv`` in its folder, if listed."""
    folder = path.parent
    names = {path.name, log_stem(path)}
    toml_path, csv_path = folder / "manifest.toml", folder / "manifest.csv"
    entries: list[dict[str, Any]] = []
    where = toml_path
    if toml_path.is_file():
        try:
            with toml_path.open("rb") as stream:
                doc = tomllib.load(stream)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{toml_path}: invalid TOML: {exc}") from exc
        runs = doc.get("run", [])
        if not isinstance(runs, list):
            raise ConfigError(f'{toml_path}: expected [[run]] tables with file = "..."')
        entries = [r for r in runs if isinstance(r, dict)]
    elif csv_path.is_file():
        where = csv_path
        with csv_path.open(newline="", encoding="utf-8") as stream:
            entries = list(csv.DictReader(stream))
    for entry in entries:
        if str(entry.get("file", "")).strip() in names:
            return _validated_run(entry, where)
    return None


def _file_identity(
    path: Path, metadata: dict[str, str] | None, provenance: Provenance
) -> RunId | None:
    """One file's identity: its ``fahex_run`` metadata, else its name, else a manifest entry.

    An identity that breaks the grammar is ignored with a warning naming the file (the next
    source is tried). Metadata that disagrees with a run-shaped file name wins, with a warning.
    """
    from_meta: RunId | None = None
    if metadata is not None:
        try:
            from_meta = run_id_from_metadata(metadata)
        except RunIdentityError as exc:
            provenance.warn(f"{path}: fahex_run metadata identity ignored: {exc}")
    try:
        from_name = run_id_from_name(path)
    except RunIdentityError as exc:
        from_name = None
        provenance.warn(f"{path}: file name identity ignored: {exc}")
    if from_meta is not None:
        if from_name is not None and from_name != from_meta:
            provenance.warn(
                f"{path}: named {from_name.stem} but its fahex_run metadata says "
                f"{from_meta.stem}; using the metadata"
            )
        return from_meta
    return from_name if from_name is not None else run_from_manifest(path)


def identify_run(
    paths: Sequence[Path],
    metadata: dict[str, str],
    provenance: Provenance | None = None,
    *,
    metadata_of: Path | None = None,
) -> RunId | None:
    """Run identity of one run's files; RunIdentityError when two files name different runs.

    Each file is identified on its own (``_file_identity``; ``metadata`` is the ``fahex_run``
    record of ``metadata_of``, the run's ROS log, default the first file); companions that
    name different runs are refused, naming both files. Warnings go to ``provenance``.
    """
    provenance = provenance if provenance is not None else Provenance()
    owner = metadata_of if metadata_of is not None else (paths[0] if paths else None)
    found: list[tuple[Path, RunId]] = []
    for path in paths:
        run = _file_identity(path, metadata if path == owner else None, provenance)
        if run is not None:
            found.append((path, run))
    for path, run in found[1:]:
        if run != found[0][1]:
            raise RunIdentityError(
                f"{found[0][0]} is run {found[0][1].stem} but its companion {path} is "
                f"{run.stem}: rename one, or ingest them separately"
            )
    return found[0][1] if found else None


# --------------------------------------------------------------------------- merging


def _clean_each(
    tables: Mapping[str, Columns | pd.DataFrame],
    source: str = "",
    *,
    latency_into: Provenance | None = None,
) -> dict[str, tuple[Columns, Provenance]]:
    """Clean every table, each with its own provenance so dropped tables leave no counts.

    Two threads, the largest table first: cleaning is numpy sorts, diffs and reductions, which
    release the GIL, and the tables are independent (each result is the same as alone).
    ``latency_into``: also estimate the Vicon latency from the cleaned pose and IMU (the
    primary source's) into that provenance, beside the cleaning of the other tables.
    """

    def clean(name: str) -> tuple[Columns, Provenance]:
        scratch = Provenance()
        return clean_columns_stats(name, as_columns(tables[name]), scratch, source)[0], scratch

    by_size = sorted(tables, key=lambda name: -len(tables[name]))
    pair = [name for name in ("pose", "imu") if name in tables]
    # The pose and IMU right after the largest table: the latency estimate that waits for them
    # then runs while the other thread is still on that table.
    order = by_size[:1] + [n for n in pair if n not in by_size[:1]]
    order += [n for n in by_size if n not in order]
    with ThreadPoolExecutor(max_workers=2, thread_name_prefix="clean") as pool:
        futures = {name: pool.submit(clean, name) for name in order[: 1 + len(pair)]}
        latency = None
        if latency_into is not None and len(pair) == 2:
            latency = pool.submit(
                _latency_when_clean, futures["pose"], futures["imu"], latency_into
            )
        futures.update((name, pool.submit(clean, name)) for name in order[1 + len(pair) :])
        done = {name: future.result() for name, future in futures.items()}
        if latency is not None:
            latency.result()
    return {name: done[name] for name in tables}  # in the reader's order


def _latency_when_clean(
    pose: Future[tuple[Columns, Provenance]],
    imu: Future[tuple[Columns, Provenance]],
    provenance: Provenance,
) -> None:
    """``_vicon_latency`` of the cleaned pose and IMU, once both are (a cleaning thread's task)."""
    tables = {"pose": pose.result()[0], "imu": imu.result()[0]}
    _vicon_latency({n: t for n, t in tables.items() if len(t)}, provenance)


def _absorb(target: Provenance, part: Provenance) -> None:
    for key, n in part.repairs.items():
        target.count(key, n)
    target.warnings.extend(part.warnings)


def _map_clock(
    source: Source,
    tables: dict[str, Columns],
    primary_tables: dict[str, Columns],
    provenance: Provenance,
) -> clock.ClockMap | None:
    """How to put ``source``'s stamps on the primary clock; None when no way is found."""
    sync = tables.get("timesync")
    if sync is not None:
        try:
            return clock.fit_timesync(sync)
        except clock.ClockSyncError as exc:
            provenance.warn(f"{source.path.name}: TIMESYNC unusable ({exc}); trying angular rate")
    src_imu = tables.get("imu")
    ref = primary_tables.get("imu")
    if src_imu is None or ref is None or len(src_imu) < 50 or len(ref) < 50:
        provenance.warn(
            f"{source.path.name}: no TIMESYNC and no IMU in both logs; its clock cannot be "
            "mapped onto the run clock, its tables are left out"
        )
        return None
    try:
        return clock.fit_xcorr_imu(src_imu, ref)
    except clock.ClockSyncError as exc:
        provenance.warn(f"{source.path.name}: {exc}; its tables are left out")
        return None


def _finish_table(name: str, frame: Columns, origin_ns: int) -> Columns:
    """``t_ns`` → ``t`` (s since origin, exact int64 difference first), canonical column order."""
    t = (np.asarray(frame["t_ns"], np.int64) - np.int64(origin_ns)).astype(np.float64) / 1e9
    rest = [c for c in frame.columns if c != "t_ns"]
    canonical = TABLE_COLUMNS.get(name)
    order = rest if canonical is None else canonical[1:] + [c for c in rest if c not in canonical]
    out = Columns({"t": t}, n=len(frame))
    spec = TABLES.get(name)
    for c in order:
        if c in frame:
            out[c] = frame[c]
            continue
        dtype = spec.column(c).dtype if spec is not None else Dtype.FLOAT
        # A column the reader did not give is missing: NaN, or None in a string column
        # (an int or bool column cannot hold a missing value; NaN keeps it visibly absent).
        fill = dtype if dtype in (Dtype.FLOAT, Dtype.STRING) else Dtype.FLOAT
        out[c] = empty_column(fill, len(frame))
    return out


def _vicon_latency(tables: dict[str, Columns], provenance: Provenance) -> None:
    pose, imu = tables.get("pose"), tables.get("imu")
    if pose is None or imu is None:
        return
    try:
        latency, std = clock.estimate_latency(pose, imu)
    except (clock.ClockSyncError, ValueError):
        return  # hover logs often have too little rotation; the estimate is optional
    provenance.clock_offsets["vicon_latency"] = {"latency_s": latency, "latency_std_s": std}


def _ingest(sources: Sequence[Source], topic_map: TopicMap, required: Sequence[str]) -> FlightLog:
    provenance = Provenance(sources=list(sources))
    primary_index = next((i for i, s in enumerate(sources) if s.format in ROS_FORMATS), 0)
    primary = sources[primary_index]
    ordered = [primary] + [s for i, s in enumerate(sources) if i != primary_index]

    merged: dict[str, Columns] = {}
    primary_names: list[str] = []
    for source in ordered:
        read_prov = Provenance()
        raw = _read_source(source, topic_map, read_prov)
        provenance.metadata.update(read_prov.metadata)
        for topic, n in read_prov.message_counts.items():
            provenance.message_counts[topic] = provenance.message_counts.get(topic, 0) + n
        _absorb(provenance, read_prov)
        cleaned = _clean_each(
            raw, source.path.name, latency_into=provenance if source is primary else None
        )
        tables = {k: v[0] for k, v in cleaned.items()}
        if source is not primary:
            same_clock = (source.format in ROS_FORMATS) == (primary.format in ROS_FORMATS)
            mapping = None
            if not same_clock:
                mapping = _map_clock(source, tables, merged, provenance)
                if mapping is None:
                    continue
                provenance.clock_offsets[source.path.name] = mapping.record()
                provenance.metadata[f"clock.{source.path.name}"] = mapping.method
            for name, (frame, part) in cleaned.items():
                if name in merged or name in _INTERNAL_TABLES or not len(frame):
                    continue  # the primary's signals win
                if mapping is not None:
                    frame = frame.copy()
                    frame["t_ns"] = mapping.apply(np.asarray(frame["t_ns"], np.int64))
                merged[name] = frame
                _absorb(provenance, part)
        else:
            for name, (frame, part) in cleaned.items():
                if not len(frame):
                    continue  # readers return absent signals as empty tables
                merged[name] = frame
                if name not in _INTERNAL_TABLES:
                    _absorb(provenance, part)
        if source is primary:
            primary_names = [n for n in merged if n not in _INTERNAL_TABLES and len(merged[n])]

    merged.pop("timesync", None)
    clock_tables = [merged[n] for n in primary_names if n in merged] or list(merged.values())
    # A log without any signal ingest reads (allowed with required=()) keeps origin 0.
    origin_ns = min((int(f["t_ns"].min()) for f in clock_tables if len(f)), default=0)
    provenance.time_origin = origin_ns / 1e9
    provenance.metadata["time_origin_ns"] = str(origin_ns)

    present = sorted(n for n, f in merged.items() if len(f))
    for name in REQUIRED_TABLES:
        if name in present:
            continue
        if name in required:
            raise MissingSignalError(
                primary.path, name, present, cause=lost_data_note(provenance.repairs)
            )
        provenance.warn(f"no '{name}' signal in {', '.join(s.path.name for s in sources)}")
    finished = {name: _finish_table(name, merged[name], origin_ns) for name in present}
    # DataFrames are built when a caller asks for a table: saving and summarising a run (all
    # that fahex-ingest does) work on the columns and never import pandas.
    lazy = LazyTables(present, _columns_reader(finished), columnar=finished)
    # No identity here: it depends on the file names, and this result is cached by content.
    return FlightLog(tables=lazy, run=None, provenance=provenance)


def _columns_reader(tables: dict[str, Columns]) -> TableReader:
    """``read(name, columns)`` of in-memory Columns tables, as DataFrames (LazyTables' reader)."""

    def read(name: str, columns: Sequence[str] | None) -> pd.DataFrame:
        table = tables[name]
        if columns is not None:
            table = table.select([c for c in table.columns if c in set(columns)])
        return table.to_pandas()

    return read


def _check_companions(sources: Sequence[Source]) -> None:
    """One run is at most one ROS log plus flight-controller logs; refuse two ROS logs."""
    ros = [s.path for s in sources if s.format in ROS_FORMATS]
    if len(ros) > 1:
        raise LogFormatError(
            ros[1],
            f"a second ROS log for the run of {ros[0]}; one run is one ROS log plus "
            "flight-controller logs (tlog, DataFlash, ULog): rename or move one of them",
        )


def _identified(flightlog: FlightLog, sources: Sequence[Source]) -> FlightLog:
    """``flightlog`` with the run identity of ``sources`` (found anew at every load)."""
    ros = next((s.path for s in sources if s.format in ROS_FORMATS), None)
    paths = [s.path for s in sources]
    flightlog.run = identify_run(
        paths, flightlog.provenance.metadata, flightlog.provenance, metadata_of=ros
    )
    if flightlog.run is None:
        flightlog.provenance.warn(
            "run identity unknown (no valid fahex_run metadata, run name or manifest entry)"
        )
    return flightlog


def group_by_run(paths: Sequence[Path]) -> dict[str, list[Path]]:
    """Files of one run sit in one folder and share a stem (``d/run01.mcap`` + ``d/run01.tlog``).

    Keys are ``<folder>/<stem>`` as given (so ``monday/run01.mcap`` and ``tuesday/run01.mcap``
    are two runs); groups and their files keep the given order; a file given twice counts once.
    Whether the files of a group may form one run (one ROS log at most) is checked at load.
    """
    groups: dict[str, list[Path]] = {}
    labels: dict[tuple[Path, str], str] = {}
    seen: set[Path] = set()
    for path in paths:
        path = Path(path)
        real = path.resolve()
        if real in seen:
            continue
        seen.add(real)
        stem = log_stem(path)
        # The resolved folder: ``a/run01.mcap`` and ``./a/run01.tlog`` are companions.
        label = labels.setdefault((path.parent.resolve(), stem), str(path.parent / stem))
        groups.setdefault(label, []).append(path)
    return groups


def _check_required(
    flightlog: FlightLog, sources: Sequence[Source], required: Sequence[str]
) -> None:
    """MissingSignalError for the first of ``required`` that a (cached) result lacks."""
    primary = next((s.path for s in sources if s.format in ROS_FORMATS), sources[0].path)
    for name in REQUIRED_TABLES:
        if name in required and name not in flightlog.tables:
            cause = lost_data_note(flightlog.provenance.repairs)
            raise MissingSignalError(primary, name, sorted(flightlog.tables), cause=cause)


def _load_saved(directory: Path, required: Sequence[str]) -> FlightLog:
    """A saved FlightLog folder as a log: its tables, identity (else the folder name's) and sources.

    ``provenance.sources`` stay those of the logs it was made from (paths and content hashes),
    so a report of saved folders names and checks the same logs as one of the raw files.
    """
    flightlog = read_saved_flightlog(directory)
    for name in required:
        if name not in flightlog.tables:
            raise MissingSignalError(directory, name, sorted(flightlog.tables))
    if flightlog.run is None:
        try:
            flightlog.run = run_id_from_name(directory)
        except RunIdentityError as exc:
            flightlog.provenance.warn(f"{directory}: folder name identity ignored: {exc}")
    return flightlog


def _is_file(path: Path) -> bool:
    # Path.is_file raises on EACCES (an unreadable cache folder): treat that as a miss.
    try:
        return path.is_file()
    except OSError:
        return False


def load_flightlog(
    paths: Path | str | Sequence[Path | str],
    *,
    topic_map: TopicMap | None = None,
    cache_dir: Path | str | None = None,
    use_cache: bool = True,
    required: Sequence[str] = REQUIRED_TABLES,
) -> FlightLog:
    """Ingest the log file(s) of one run into a FlightLog (cached by content hash).

    ``required`` lists the tables whose absence raises MissingSignalError; pass ``()`` to take
    what the log has (what is missing is then only warned about, ``missing_tables``).
    A saved FlightLog folder (``is_saved_flightlog``: fahex-ingest's output) is a log too: its
    tables are read as saved (``topic_map`` and the cache do not apply to it).
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    path_list = [Path(p) for p in paths]
    if not path_list:
        raise ValueError("load_flightlog needs at least one log path")
    saved = [p for p in path_list if is_saved_flightlog(p)]
    if saved:
        if len(path_list) > 1:
            raise LogFormatError(
                saved[0],
                "a saved FlightLog folder is a whole run; give it alone, not with "
                f"{', '.join(str(p) for p in path_list if p != saved[0])}",
            )
        return _load_saved(saved[0], required)
    topic_map = topic_map if topic_map is not None else TopicMap()
    cache_dir = Path(cache_dir) if cache_dir is not None else None
    required = tuple(required)
    hashing: _Hashing | None = None
    located = [_locate(p) for p in path_list] if not use_cache else []
    if located and all(path.is_file() for path, _fmt in located):
        for path, _fmt in located:
            if path.stat().st_size == 0:
                raise LogFormatError(path, "file is empty")  # before any work, as when hashed
        # No cache key to look up: hash beside the ingest; sizes and hashes are filled in below.
        hashing = _Hashing([path for path, _fmt in located])
        sources = [Source(path=p, format=f, size=0, sha256="") for p, f in located]
    else:
        base = cache_dir if cache_dir is not None else default_cache_dir()
        memo = base / DIGEST_MEMO if use_cache else None
        sources = [_source(p, memo) for p in path_list]
    _check_companions(sources)
    entry: Path | None = None
    damaged: str | None = None
    if use_cache:
        entry = (cache_dir if cache_dir is not None else default_cache_dir()) / cache_key(
            sources, topic_map
        )
        if _is_file(entry / PROVENANCE_FILE):
            try:
                cached = read_saved_flightlog(entry)
            except LogFormatError as exc:
                cached, damaged = None, str(exc)  # rebuilt below, with a warning
            if cached is not None:
                # Same contents, maybe other paths: report where the logs are now.
                cached.provenance.sources = list(sources)
                _check_required(cached, sources, required)
                return _identified(cached, sources)
    try:
        flightlog = _ingest(sources, topic_map, required)
    except BaseException:
        if hashing is not None:
            hashing.thread.join()  # the ingest error is the one to report
        raise
    if hashing is not None:
        digests = hashing.result()
        sources = [
            dataclasses.replace(s, size=size, sha256=sha)
            for s, (size, sha) in zip(sources, digests, strict=True)
        ]
        flightlog.provenance.sources = list(sources)
    if entry is not None:
        try:  # the cache is optional: an unwritable one costs a warning, not the run
            entry.parent.mkdir(parents=True, exist_ok=True)
            save_flightlog(flightlog, entry)
        except OSError as exc:
            flightlog.provenance.warn(f"cache not written ({exc})")
    if damaged is not None:  # after saving: the rebuilt entry itself is sound
        flightlog.provenance.warn(f"damaged cache entry rebuilt: {damaged}")
    return _identified(flightlog, sources)
