"""Inflate compressed log chunks in bounded steps: never more output than a chunk declares.

MCAP chunks and ROS 1 bag chunks state their uncompressed size in their header. A hostile or
damaged file can state a huge size (a "decompression bomb") or a small one for data that inflates
far beyond it. The rule, documented in ``docs/logs.md#damage``:

- a chunk may declare at most ``MAX_CHUNK_BYTES`` (256 MiB) uncompressed, and at most
  ``MAX_RATIO`` (100) times its compressed size plus ``RATIO_SLACK`` (4 KiB); a chunk declaring
  more is refused (``chunk_limit_problem``; the readers raise LogFormatError for the file);
- inflation stops one byte past the declared size, so data that inflates beyond it costs at most
  the declared size and is reported as a damaged chunk (ValueError), whatever the codec (zstd's
  one-shot API would trust the frame header instead, lz4's would not stop at all).

Real logs stay far inside both limits: recorders close a chunk at 0.75–4 MiB, and sensor
messages compress 2–15× (zstd, lz4, bz2). With one chunk inflated at a time, ingest memory is
bounded by the file's size times the ratio, plus one chunk.
"""

from __future__ import annotations

import bz2

import lz4.frame
import zstandard

MAX_CHUNK_BYTES = 256 * 1024 * 1024
MAX_RATIO = 100
RATIO_SLACK = 4096


def _human(n: int) -> str:
    """``n`` bytes as a short human-readable size."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def chunk_limit_problem(declared: int, compressed: int) -> str | None:
    """Why a chunk declaring ``declared`` bytes from ``compressed`` is refused (None: fine)."""
    if declared > MAX_CHUNK_BYTES:
        return (
            f"declares {_human(declared)} uncompressed, over the {_human(MAX_CHUNK_BYTES)} "
            "limit per chunk; refused as a possible decompression bomb"
        )
    if declared > MAX_RATIO * compressed + RATIO_SLACK:
        return (
            f"declares {_human(declared)} uncompressed from {_human(compressed)}, over the "
            f"{MAX_RATIO}:1 limit; refused as a possible decompression bomb"
        )
    return None


def inflate(compression: str, data: bytes, size: int, *, partial: bool = False) -> bytes:
    """The uncompressed bytes of ``data``, never more than ``size`` (the declared size).

    ``compression``: "zstd", "lz4", "bz2" or "" / "none". ValueError when the data inflates past
    ``size``, is damaged, or (unless ``partial``: a chunk cut by the end of the file, whose
    decodable start is returned) ends before the stream does. Shorter output than ``size`` is
    the caller's to judge.
    """
    if size < 0:
        raise ValueError(f"negative declared size {size}")
    if compression in ("", "none"):
        if len(data) > size:
            raise ValueError(f"uncompressed chunk holds {len(data)} bytes, declares {size}")
        return data
    if compression == "zstd":
        pieces = _zstd(data, size + 1, partial)
    elif compression == "lz4":
        pieces = _incremental(lz4.frame.LZ4FrameDecompressor, data, size + 1, partial)
    elif compression == "bz2":
        pieces = _incremental(bz2.BZ2Decompressor, data, size + 1, partial)
    else:
        raise ValueError(f"unknown compression {compression!r}")
    out = pieces[0] if len(pieces) == 1 else b"".join(pieces)
    if len(out) > size:
        raise ValueError(f"chunk inflates past its declared {size} bytes")
    return out


def _zstd(data: bytes, limit: int, partial: bool) -> list[bytes]:
    """Up to ``limit`` bytes of zstd frames (stream reader: the frame header is not trusted)."""
    pieces: list[bytes] = []
    got = 0
    reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
    try:
        while got < limit:
            piece = reader.read(limit - got)
            if not piece:
                break
            pieces.append(piece)
            got += len(piece)
    except zstandard.ZstdError as exc:
        if not partial:
            raise ValueError(f"zstd: {exc}") from exc
    return pieces or [b""]


def _incremental(
    make: type[lz4.frame.LZ4FrameDecompressor] | type[bz2.BZ2Decompressor],
    data: bytes,
    limit: int,
    partial: bool,
) -> list[bytes]:
    """Up to ``limit`` bytes from lz4 frames or bz2 streams (both may be concatenated)."""
    pieces: list[bytes] = []
    got = 0
    pending = data
    decompressor = make()
    try:
        while got < limit:
            piece = decompressor.decompress(pending, max_length=limit - got)
            pending = b""
            pieces.append(piece)
            got += len(piece)
            if decompressor.eof:
                pending = decompressor.unused_data
                if not pending:
                    break
                decompressor = make()
            elif decompressor.needs_input:
                if not partial:
                    raise ValueError("compressed data ends inside its stream")
                break
    except (OSError, RuntimeError, EOFError) as exc:  # bz2: OSError, lz4: RuntimeError
        if not partial:
            raise ValueError(f"{make.__module__}: {exc}") from exc
    return pieces or [b""]
