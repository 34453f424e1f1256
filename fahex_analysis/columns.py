"""A table as named numpy columns: the form ingest reads, cleans and writes tables in.

pandas costs about half a second to import, more than a whole ingest of a short log does; the
ingest path (reader → timeline cleaning → Parquet) therefore works on ``Columns`` and builds
DataFrames only for a caller that asks for them (``to_pandas``). The Parquet files it writes read
back with ``pandas.read_parquet`` as the frames ``to_pandas`` gives (tests/test_columns.py).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

Column = npt.NDArray[Any]


class Columns:
    """Named 1-D numpy arrays of one length, in order. Strings are object arrays of ``str``."""

    __slots__ = ("_data", "_n")

    def __init__(self, data: Mapping[str, npt.ArrayLike] | None = None, *, n: int | None = None):
        self._data: dict[str, Column] = {}
        self._n = n
        for name, values in (data or {}).items():
            self[name] = values

    # ---------------------------------------------------------------- mapping of columns

    def __len__(self) -> int:
        """Rows (0 for a table without columns)."""
        return 0 if self._n is None else self._n

    @property
    def columns(self) -> list[str]:
        return list(self._data)

    def __contains__(self, name: object) -> bool:
        return name in self._data

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __getitem__(self, name: str) -> Column:
        return self._data[name]

    def __setitem__(self, name: str, values: npt.ArrayLike) -> None:
        """Set a column; a scalar fills every row."""
        array = np.asarray(values)
        if array.ndim == 0:
            array = np.full(len(self), array[()])
        if array.ndim != 1:
            raise ValueError(f"column {name!r} must be 1-D, got shape {array.shape}")
        if self._n is None:
            self._n = len(array)
        elif len(array) != self._n:
            raise ValueError(f"column {name!r} has {len(array)} rows, the table has {self._n}")
        self._data[name] = array

    def get(self, name: str) -> Column | None:
        return self._data.get(name)

    def items(self) -> Iterable[tuple[str, Column]]:
        return self._data.items()

    def matrix(self, names: Iterable[str], dtype: npt.DTypeLike = np.float64) -> Column:
        """Columns ``names`` side by side, shape (rows, len(names))."""
        parts = [np.asarray(self._data[c], dtype=dtype) for c in names]
        return np.column_stack(parts) if parts else np.zeros((len(self), 0), dtype=dtype)

    # ---------------------------------------------------------------- row selection

    def take(self, rows: npt.ArrayLike) -> Columns:
        """The rows at ``rows`` (indices, or a boolean mask of length ``len(self)``)."""
        index = np.asarray(rows)
        n = int(np.count_nonzero(index)) if index.dtype == bool else len(index)
        return Columns({c: v[index] for c, v in self._data.items()}, n=n)

    def select(self, names: Iterable[str]) -> Columns:
        """These columns, in this order (a view of the same arrays)."""
        return Columns({c: self._data[c] for c in names}, n=len(self))

    def copy(self) -> Columns:
        """A shallow copy: columns may be replaced without touching this table."""
        return Columns(self._data, n=self._n)

    # ---------------------------------------------------------------- conversions

    def to_pandas(self) -> pd.DataFrame:
        """A DataFrame with a RangeIndex, the same columns and dtypes (strings: pandas' str)."""
        import pandas as pd

        frame = pd.DataFrame(self._data, columns=self.columns)
        return frame if len(frame) == len(self) else frame.reindex(range(len(self)))

    @classmethod
    def from_pandas(cls, frame: pd.DataFrame) -> Columns:
        """The columns of ``frame`` as numpy arrays (its index is dropped)."""
        data: dict[str, Column] = {}
        for name in frame.columns:
            series = frame[name]
            if series.dtype.kind in "biufcmM":
                data[str(name)] = series.to_numpy()
            else:  # strings, categoricals, objects: python objects, NaN for missing
                data[str(name)] = series.to_numpy(dtype=object, na_value=np.nan)
        return cls(data, n=len(frame))

    def to_arrow(self) -> pa.Table:
        """A pyarrow Table of the columns (strings as arrow strings, None/NaN in them as null).

        Built from the arrays' buffers: ``pyarrow.array`` imports pandas (~0.5 s) on first use.
        Float NaN stays a NaN value, as ``pyarrow.array`` of a numpy array keeps it.
        """
        import pyarrow as pa

        arrays = [_arrow_array(values) for values in self._data.values()]
        return pa.Table.from_arrays(arrays, names=self.columns)

    def __repr__(self) -> str:
        return f"Columns({len(self)} rows: {', '.join(self.columns)})"


def missing(values: Column) -> npt.NDArray[np.bool_]:
    """Mask of missing entries: NaN in float columns, None/NaN in object columns."""
    if values.dtype.kind == "f":
        return np.isnan(values)
    if values.dtype == object:
        return np.fromiter(
            (v is None or (isinstance(v, float) and v != v) for v in values), bool, len(values)
        )
    return np.zeros(len(values), dtype=bool)


def as_columns(table: Columns | pd.DataFrame) -> Columns:
    """``table`` as Columns (a DataFrame is converted, Columns returned as is)."""
    return table if isinstance(table, Columns) else Columns.from_pandas(table)


def _arrow_array(values: Column) -> pa.Array:
    """One numpy column as a pyarrow Array, without ``pyarrow.array`` (see ``to_arrow``)."""
    import pyarrow as pa

    n = len(values)
    if values.dtype.kind in "iuf":
        data = np.ascontiguousarray(values)
        return pa.Array.from_buffers(pa.from_numpy_dtype(data.dtype), n, [None, pa.py_buffer(data)])
    if values.dtype.kind == "b":
        bits = np.packbits(np.asarray(values, dtype=bool), bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), n, [None, pa.py_buffer(bits)])
    if (
        values.dtype.kind in "UO"
        and n
        and isinstance(values[0], str)
        and (values == values[0]).all()
    ):
        # One string in every row (a controller's name, a constant field of the layout).
        one = str(values[0]).encode("utf-8")
        offsets = np.arange(n + 1, dtype=np.int64) * len(one)
        if offsets[-1] < 2**31:
            buffers = [None, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(one * n)]
            return pa.Array.from_buffers(pa.string(), n, buffers)
    if values.dtype.kind == "U" and n:
        # numpy strings cannot be missing: encode and pack them without a Python loop.
        as_bytes = np.char.encode(values, "utf-8")
        width = as_bytes.dtype.itemsize
        lengths = np.char.str_len(as_bytes).astype(np.int64)
        grid = np.frombuffer(as_bytes.tobytes(), dtype=np.uint8).reshape(n, max(width, 1))
        packed = (
            grid[np.arange(grid.shape[1])[None, :] < lengths[:, None]] if width else grid[:0, 0]
        )
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if offsets[-1] < 2**31 and np.array_equal(values, np.char.decode(as_bytes, "utf-8")):
            buffers = [None, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(packed.tobytes())]
            return pa.Array.from_buffers(pa.string(), n, buffers)
        # else (a string ending in NUL, which numpy's bytes drop; or > 2 GiB): the loop below
    if values.dtype.kind in "UO":
        absent = missing(values)
        encoded = [
            b"" if m else str(v).encode("utf-8") for v, m in zip(values, absent, strict=True)
        ]
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum([len(e) for e in encoded], out=offsets[1:])
        if offsets[-1] >= 2**31:
            raise ValueError("string column too large for an arrow string array")
        validity = None
        if absent.any():
            validity = pa.py_buffer(np.packbits(~absent, bitorder="little"))
        return pa.Array.from_buffers(
            pa.string(),
            n,
            [validity, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b"".join(encoded))],
            null_count=int(np.count_nonzero(absent)),
        )
    return pa.array(values)  # other kinds (dates, bytes): pyarrow's own conversion
