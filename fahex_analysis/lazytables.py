"""A FlightLog's tables read on first use: a mapping whose values are loaded when asked for.

A cached run holds nine tables, but a stage usually needs three or four, and of the wide
controller table only a few columns (the metrics read ``t``, ``p_ref_*`` and ``q_ref_*`` of its
~70). ``LazyTables`` is a ``MutableMapping`` like the plain dict a FlightLog otherwise holds:
the keys are known up front (``in``, ``len`` and iteration read nothing), a table is read in
full the first time it is looked up, and ``columns(name, wanted)`` reads only the columns
asked for. The reader is a callable, so this layer knows nothing about the file format.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping, MutableMapping, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pandas is imported when a table is combined, not with the FlightLog type
    import pandas as pd

    from fahex_analysis.columns import Columns

TableReader = Callable[[str, Sequence[str] | None], "pd.DataFrame"]
"""``read(name, columns)``: table ``name``, all columns when ``columns`` is None, else those
of ``columns`` that the table has (in the table's order)."""


class LazyTables(MutableMapping[str, "pd.DataFrame"]):
    """Tables ``names`` read by ``read`` when first looked up; assignments and deletions as a dict.

    ``read_count`` counts the reads done so far (full or partial), for tests and benchmarks.
    ``columnar``: the tables as ``Columns`` when they are in memory already (a fresh ingest),
    returned by ``columnar(name)`` until a table is replaced.
    """

    def __init__(
        self,
        names: Iterable[str],
        read: TableReader,
        *,
        columnar: Mapping[str, Columns] | None = None,
    ) -> None:
        self._names: dict[str, None] = dict.fromkeys(names)  # ordered set
        self._read = read
        self._columnar: dict[str, Columns] = dict(columnar or {})
        self._full: dict[str, pd.DataFrame] = {}
        self._partial: dict[str, pd.DataFrame] = {}
        self._absent: dict[str, set[str]] = {}  # columns asked for that a table lacks
        self.read_count = 0

    def __getitem__(self, name: str) -> pd.DataFrame:
        if name not in self._names:
            raise KeyError(name)
        frame = self._full.get(name)
        if frame is None:
            frame = self._read(name, None)
            self.read_count += 1
            self._full[name] = frame
            self._partial.pop(name, None)
        return frame

    def __setitem__(self, name: str, frame: pd.DataFrame) -> None:
        self._names[name] = None
        self._columnar.pop(name, None)
        self._full[name] = frame
        self._partial.pop(name, None)
        self._absent.pop(name, None)

    def __delitem__(self, name: str) -> None:
        del self._names[name]
        self._columnar.pop(name, None)
        self._full.pop(name, None)
        self._partial.pop(name, None)
        self._absent.pop(name, None)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._names

    def __repr__(self) -> str:
        loaded = sorted(self._full)
        return f"LazyTables({list(self._names)}, loaded={loaded})"

    def columnar(self, name: str) -> Columns | None:
        """Table ``name`` as the ``Columns`` it was built from, if it is one (None otherwise)."""
        return self._columnar.get(name)

    def loaded(self) -> tuple[str, ...]:
        """Names of the tables read in full so far."""
        return tuple(self._full)

    def columns(self, name: str, wanted: Sequence[str]) -> pd.DataFrame:
        """Table ``name`` with at least those of ``wanted`` that it has (read only those).

        A table already read in full is returned as is; otherwise the missing columns are read
        and kept beside the ones read before, so asking twice reads nothing the second time.
        """
        if name not in self._names:
            raise KeyError(name)
        full = self._full.get(name)
        if full is not None:
            return full
        have = self._partial.get(name)
        absent = self._absent.setdefault(name, set())
        missing = [c for c in wanted if c not in absent and (have is None or c not in have.columns)]
        if missing or have is None:
            part = self._read(name, missing)
            self.read_count += 1
            absent.update(c for c in missing if c not in part.columns)
            if have is None or not len(have.columns):
                have = part
            elif len(part.columns):
                import pandas as pd

                have = pd.concat([have, part], axis=1)
            self._partial[name] = have
        return have
