"""Bulk CDR encode/decode with numpy structured dtypes, for messages of fixed layout.

A ROS 2 message is CDR (XCDR1, little endian here): a 4-byte encapsulation header
(``00 01 00 00``), then the fields, each primitive aligned to min(size, 8) bytes *relative to the
byte after the header*, strings as uint32 length (with the NUL) + bytes + NUL. When a type has no
sequences and every string field is fixed (``header.frame_id`` constant per topic, the
controller name constant per log), every message of a topic has the same length and the same field
offsets: one structured dtype describes them all, and a whole topic encodes or decodes with a few
numpy operations instead of one Python call per message.

Field names of the dtype are dotted paths (``pose.position.x``; fixed arrays keep their shape,
``rpm`` is ``(6,)``). ``NotFixedLayout`` says a type or a set of payloads does not fit; callers then
fall back to per-message (de)serialisation with rosbags.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

# rosbags Nodetype values (rosbags.interfaces.Nodetype): BASE, NAME, ARRAY, SEQUENCE.
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
CDR_LE_HEADER = b"\x00\x01\x00\x00"

PRIMITIVE_DTYPES: dict[str, str] = {
    "bool": "?",
    "byte": "u1",
    "char": "u1",
    "octet": "u1",
    "int8": "i1",
    "uint8": "u1",
    "int16": "<i2",
    "uint16": "<u2",
    "int32": "<i4",
    "uint32": "<u4",
    "int64": "<i8",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}

Fielddefs = Mapping[str, Any]  # rosbags Typestore.fielddefs: name -> (constants, fields)


class NotFixedLayout(ValueError):
    """A type or a batch of payloads does not have one fixed CDR layout (use per-message CDR)."""


def _align(pos: int, size: int) -> int:
    return pos + (-pos % size)


@dataclass(frozen=True)
class FixedLayout:
    """The fixed CDR layout of one message type with given string values.

    ``dtype`` is a structured dtype whose itemsize is the payload length (header included);
    ``constants`` lists (offset, bytes) spans every payload must carry (encapsulation header,
    string lengths and contents); ``strings`` maps string field paths to their values.
    """

    typename: str
    dtype: np.dtype[np.void]
    constants: tuple[tuple[int, bytes], ...]
    strings: tuple[tuple[str, str], ...]

    @property
    def size(self) -> int:
        """Payload length in bytes (encapsulation header included)."""
        return int(self.dtype.itemsize)

    def template(self) -> bytes:
        """One payload with every numeric field zero and the constant spans filled in."""
        buf = bytearray(self.size)
        for offset, data in self.constants:
            buf[offset : offset + len(data)] = data
        return bytes(buf)

    def empty(self, n: int) -> npt.NDArray[np.void]:
        """``n`` records, numeric fields zero, constant spans filled (ready to assign fields)."""
        # Not .copy(): numpy copies structured arrays field by field and would drop the constant
        # bytes that sit between fields (string contents, the encapsulation header).
        return np.frombuffer(bytearray(self.template() * n), dtype=self.dtype)

    def encode(self, records: npt.NDArray[np.void]) -> bytes:
        """One contiguous buffer of ``len(records)`` payloads, ``self.size`` bytes each."""
        if records.dtype != self.dtype:
            raise ValueError(f"records have dtype {records.dtype}, expected {self.dtype}")
        return records.tobytes()

    def encode_list(self, records: npt.NDArray[np.void]) -> list[bytes]:
        """The payloads of ``records`` as separate bytes objects."""
        buf = self.encode(records)
        size = self.size
        return [buf[i : i + size] for i in range(0, len(buf), size)]

    @functools.cached_property
    def constant_bytes(self) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.uint8]]:
        """Offsets of every constant byte in a payload, and the value each must hold."""
        if not self.constants:
            return np.zeros(0, np.intp), np.zeros(0, np.uint8)
        where = np.concatenate([np.arange(o, o + len(d), dtype=np.intp) for o, d in self.constants])
        want = np.frombuffer(b"".join(d for _, d in self.constants), dtype=np.uint8)
        return where, want

    def decode_matrix(self, rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.void]:
        """Decode an (n, size) uint8 matrix of payloads; NotFixedLayout when a constant differs."""
        if rows.ndim != 2 or rows.shape[1] != self.size:
            raise NotFixedLayout(
                f"{self.typename}: payloads of {rows.shape[-1]} bytes, layout has {self.size}"
            )
        where, want = self.constant_bytes
        # Every constant byte (header, string lengths and contents) in one gather and compare:
        # a few times faster than one comparison per span, and decoding runs once per chunk.
        same = rows[:, where] == want
        if not same.all():
            column = int(np.flatnonzero(~same.all(axis=0))[0])
            raise NotFixedLayout(f"{self.typename}: bytes at offset {int(where[column])} vary")
        return np.ascontiguousarray(rows).view(self.dtype).reshape(rows.shape[0])

    def decode(self, payloads: Sequence[bytes | memoryview]) -> npt.NDArray[np.void]:
        """Decode payloads of equal length; NotFixedLayout when lengths or constants differ."""
        if payloads and set(map(len, payloads)) != {self.size}:
            raise NotFixedLayout(f"{self.typename}: payload lengths differ from {self.size}")
        # bytearray.join: one copy into a writable buffer (callers may edit the records).
        rows = np.frombuffer(bytearray().join(payloads), dtype=np.uint8).reshape(-1, self.size)
        return self.decode_matrix(rows)

    def with_size(self, size: int) -> FixedLayout:
        """The same layout padded to ``size`` bytes (writers may pad payloads to 4 or 8 bytes)."""
        if size < self.size:
            raise NotFixedLayout(f"{self.typename}: payload of {size} bytes < layout {self.size}")
        fields: Mapping[str, Any] = self.dtype.fields or {}
        names = list(fields)
        dtype = np.dtype(
            {
                "names": names,
                "formats": [fields[n][0] for n in names],
                "offsets": [fields[n][1] for n in names],
                "itemsize": size,
            }
        )
        return FixedLayout(self.typename, dtype, self.constants, self.strings)


class _Walker:
    """Walks a type definition, laying out fields; strings come from a mapping or a payload."""

    def __init__(
        self,
        fielddefs: Fielddefs,
        strings: Mapping[str, str] | None,
        payload: bytes | memoryview | None,
        ros1: bool = False,
    ) -> None:
        self.fielddefs = fielddefs
        self.ros1 = ros1
        # ROS 1 serialisation: no encapsulation header, no alignment, strings without NUL.
        self.origin = 0 if ros1 else 4
        self.strings = strings
        self.payload = payload
        self.pos = 0  # relative to the byte after the encapsulation header
        self.names: list[str] = []
        self.formats: list[Any] = []
        self.offsets: list[int] = []
        self.constants: list[tuple[int, bytes]] = [] if ros1 else [(0, CDR_LE_HEADER[:2])]
        self.found: list[tuple[str, str]] = []

    def struct(self, typename: str, prefix: str) -> None:
        if typename not in self.fielddefs:
            raise NotFixedLayout(f"unknown type {typename!r}")
        for name, desc in self.fielddefs[typename][1]:
            path = f"{prefix}{name}"
            kind, args = int(desc[0]), desc[1]
            if kind == _BASE:
                self.base(args[0], path, ())
            elif kind == _NAME:
                self.struct(args, f"{path}.")
            elif kind == _ARRAY:
                (subkind, subargs), count = args
                if int(subkind) == _BASE and subargs[0] not in ("string", "wstring"):
                    self.base(subargs[0], path, (int(count),))
                elif int(subkind) == _NAME:
                    for i in range(int(count)):
                        self.struct(subargs, f"{path}[{i}].")
                else:
                    raise NotFixedLayout(f"{path}: array of strings has no fixed layout")
            else:
                raise NotFixedLayout(f"{path}: sequence has no fixed layout")

    def base(self, typ: str, path: str, shape: tuple[int, ...]) -> None:
        if typ == "string":
            self.string(path)
            return
        if typ not in PRIMITIVE_DTYPES:
            raise NotFixedLayout(f"{path}: type {typ!r} has no fixed layout")
        dtype = np.dtype(PRIMITIVE_DTYPES[typ])
        if not self.ros1:
            self.pos = _align(self.pos, min(dtype.itemsize, 8))
        self.names.append(path)
        self.formats.append((dtype, shape) if shape else dtype)
        self.offsets.append(self.origin + self.pos)
        self.pos += dtype.itemsize * int(np.prod(shape, dtype=np.int64))

    def string(self, path: str) -> None:
        if not self.ros1:
            self.pos = _align(self.pos, 4)
        nul = 0 if self.ros1 else 1
        if self.strings is not None:
            if path not in self.strings:
                raise NotFixedLayout(f"{path}: no constant value given for this string")
            value = self.strings[path].encode()
        else:
            assert self.payload is not None
            start = self.origin + self.pos
            if start + 4 > len(self.payload):
                raise NotFixedLayout(f"{path}: payload too short")
            (length,) = struct.unpack_from("<I", self.payload, start)
            end = start + 4 + length
            if length < nul or end > len(self.payload) or (nul and self.payload[end - 1] != 0):
                raise NotFixedLayout(f"{path}: malformed string")
            value = bytes(self.payload[start + 4 : end - nul])
        data = struct.pack("<I", len(value) + nul) + value + b"\x00" * nul
        self.constants.append((self.origin + self.pos, data))
        self.found.append((path, value.decode(errors="replace")))
        self.pos += len(data)

    def layout(self, typename: str) -> FixedLayout:
        self.struct(typename, "")
        dtype = np.dtype(
            {
                "names": self.names,
                "formats": self.formats,
                "offsets": self.offsets,
                "itemsize": self.origin + self.pos,
            }
        )
        return FixedLayout(typename, dtype, tuple(self.constants), tuple(self.found))


def fixed_layout(
    fielddefs: Fielddefs,
    typename: str,
    strings: Mapping[str, str] | None = None,
    *,
    ros1: bool = False,
) -> FixedLayout:
    """Layout of ``typename`` with constant ``strings`` (path -> value); NotFixedLayout if none.

    ``ros1=True`` lays out ROS 1 serialisation instead of CDR.
    """
    return _Walker(fielddefs, strings or {}, None, ros1).layout(typename)


def layout_from_payload(
    fielddefs: Fielddefs, typename: str, payload: bytes | memoryview, *, ros1: bool = False
) -> FixedLayout:
    """Layout of ``typename`` taking the string values from one payload (sized to that payload)."""
    if not ros1 and (len(payload) < 4 or bytes(payload[:2]) != CDR_LE_HEADER[:2]):
        raise NotFixedLayout(f"{typename}: not little-endian CDR")
    layout = _Walker(fielddefs, None, payload, ros1).layout(typename)
    if ros1 and len(payload) != layout.size:
        raise NotFixedLayout(f"{typename}: payload {len(payload)} bytes, layout {layout.size}")
    if len(payload) != layout.size:
        # Some middlewares pad the payload to a multiple of 4; anything longer is not this layout.
        if len(payload) - layout.size >= 8:
            raise NotFixedLayout(f"{typename}: payload {len(payload)} bytes, layout {layout.size}")
        layout = layout.with_size(len(payload))
    return layout


def is_fixed_type(fielddefs: Fielddefs, typename: str) -> bool:
    """Whether ``typename`` has a fixed layout once its string fields are fixed."""
    walker = _Walker(fielddefs, _AnyString(), None)
    try:
        walker.struct(typename, "")
    except NotFixedLayout:
        return False
    return True


class _AnyString(dict[str, str]):
    """A strings mapping that answers every path with the empty string (for is_fixed_type)."""

    def __contains__(self, key: object) -> bool:
        return True

    def __missing__(self, key: str) -> str:
        return ""
