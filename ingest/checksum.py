"""CRC-32 of MCAP records and chunks, as fast as the machine allows.

Every chunk's decompressed bytes are checked against the CRC its record declares (a flipped bit
must not become a silently wrong sample). zlib's CRC-32 runs at ~0.5–1 GB/s, about a sixth of a
fixed-layout ingest's time; ISA-L's (the ``isal`` package, a dependency) computes the same
polynomial with SIMD several times faster. zlib stays the fallback where isal has no wheel.
"""

from __future__ import annotations

from collections.abc import Callable

try:
    from isal.isal_zlib import crc32 as _crc32
except ImportError:  # pragma: no cover - isal is a dependency; a platform without its wheel
    from zlib import crc32 as _crc32

crc32: Callable[[bytes | bytearray | memoryview], int] = _crc32
"""CRC-32 (IEEE 802.3, as ``zlib.crc32``) of a buffer."""
