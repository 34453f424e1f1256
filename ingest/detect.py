"""Recognise a flight log's format from its content (magic bytes), never from its extension.

The one place that sniffs a log: ``locate_log`` is called once per input on the way in, and the
``LogFormat`` it returns is passed down to the reader (``ros_reader.read_ros_columns(fmt=…)``),
which does not look at the magic again.
"""

from __future__ import annotations

import struct
from pathlib import Path

from fahex_analysis.errors import LogFormatError

# The formats are a core type (``provenance.sources`` carries them past ingest).
from fahex_analysis.sources import ROS_FORMATS as ROS_FORMATS
from fahex_analysis.sources import LogFormat as LogFormat

_MCAP_MAGIC = b"\x89MCAP0\r\n"
_ROSBAG_MAGIC = b"#ROSBAG V2.0"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_ULOG_MAGIC = b"ULog\x01\x12\x35"
_DATAFLASH_MAGIC = b"\xa3\x95"
_MAVLINK_V1 = 0xFE
_MAVLINK_V2 = 0xFD
_HEAD_BYTES = 512


def _mavlink_frame_length(head: bytes, at: int) -> int | None:
    """Length in bytes of the MAVLink frame starting at ``at``; None when no frame is there."""
    if at + 3 > len(head):
        return None
    magic, payload = head[at], head[at + 1]
    if magic == _MAVLINK_V1:
        return 6 + payload + 2
    if magic == _MAVLINK_V2:
        signed = head[at + 2] & 0x01
        return 10 + payload + 2 + (13 if signed else 0)
    return None


def _looks_like_tlog(head: bytes) -> bool:
    """True when ``head`` is [8-byte µs stamp][MAVLink frame] and the next record agrees."""
    first = _mavlink_frame_length(head, 8)
    if first is None:
        return False
    second_stamp_at = 8 + first
    if second_stamp_at + 9 > len(head):
        # A single-frame file: the one frame we saw is all the evidence there is.
        return True
    if _mavlink_frame_length(head, second_stamp_at + 8) is None:
        return False
    # Consecutive recorder stamps of one log lie within a day of each other.
    (t0,) = struct.unpack(">Q", head[:8])
    (t1,) = struct.unpack(">Q", head[second_stamp_at : second_stamp_at + 8])
    return abs(int(t1) - int(t0)) < 86_400_000_000


def detect_format(path: Path | str) -> LogFormat:
    """The format of the log at ``path`` (file or ROS 2 bag folder); LogFormatError when unknown.

    Only regular files (symlinks to them too) and folders are opened; anything else is refused.
    """
    path = Path(path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return LogFormat.ROS2
        raise LogFormatError(path, "folder is not a ROS 2 bag (no metadata.yaml inside)")
    if not path.exists():
        raise LogFormatError(path, "no such file")
    if not path.is_file():
        # Opening a FIFO blocks until a writer appears, a device may never end: refuse both.
        raise LogFormatError(path, "not a regular file or folder (a pipe, socket or device?)")
    try:
        with path.open("rb") as stream:
            head = stream.read(_HEAD_BYTES)
    except OSError as exc:
        raise LogFormatError(path, f"cannot be read ({exc.strerror})") from exc
    if not head:
        raise LogFormatError(path, "empty file")
    if head.startswith(_MCAP_MAGIC):
        return LogFormat.MCAP
    if head.startswith(_ROSBAG_MAGIC):
        return LogFormat.ROS1
    if head.startswith(_SQLITE_MAGIC):
        return LogFormat.SQLITE
    if head.startswith(_ULOG_MAGIC):
        return LogFormat.ULOG
    if head.startswith(_DATAFLASH_MAGIC):
        return LogFormat.DATAFLASH
    if _looks_like_tlog(head):
        return LogFormat.TLOG
    raise LogFormatError(
        path,
        "not a recognised flight log (unknown magic; expected MCAP, ROS 1 bag, ROS 2 bag, "
        f"MAVLink tlog, DataFlash .bin or ULog; first bytes {head[:8].hex(' ')})",
    )


def locate_log(path: Path | str) -> tuple[Path, LogFormat]:
    """The log to read for ``path`` and its format; LogFormatError when ``path`` is no log.

    A ROS 2 bag's SQLite storage file, or its metadata.yaml, names the bag folder.
    """
    path = Path(path)
    if path.name == "metadata.yaml" and path.is_file():
        return path.parent, LogFormat.ROS2
    fmt = detect_format(path)
    if fmt is LogFormat.SQLITE:
        if not (path.parent / "metadata.yaml").is_file():
            raise LogFormatError(
                path, "SQLite file without metadata.yaml beside it; pass the ROS 2 bag folder"
            )
        return path.parent, LogFormat.ROS2
    return path, fmt
