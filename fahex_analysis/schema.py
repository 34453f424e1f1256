"""The tidy tables of a FlightLog, declared once: each column's name, dtype, unit and meaning.

Every producer (readers, simulator, sample writer, saved-table writer) and consumer (replay,
metrics, report) takes the column lists from here (``flightlog.TABLE_COLUMNS`` etc. are views of
``TABLES``), and tests check what producers make with :func:`check_table`. Units are SI (``""``
for none: quaternion components, counts, names); ``t`` is seconds on the run's common clock.
Frames: world ENU, body FLU, quaternions scalar first (docs/logs.md#tidy-tables, which lists
these tables and is checked against them by ``tests/test_contract_schema.py``).

This module imports nothing heavy at import time (numpy and pandas inside the functions).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, NamedTuple

from fahex_analysis.errors import FahexError

# numpy loads inside the functions: flightlog imports this module, and the commands' --help
# (which imports flightlog for the identifiers) must not pay numpy's ~0.25 s.
if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt
    import pandas as pd

    from fahex_analysis.columns import Columns


class Dtype(StrEnum):
    """The dtypes a table column may have (strings: Python ``str``, pandas' string dtype)."""

    FLOAT = "float64"
    INT = "int64"
    BOOL = "bool"
    STRING = "string"


class Column(NamedTuple):
    """One declared column: name, dtype, unit (SI, ``""`` for none) and a one-line meaning."""

    name: str
    dtype: Dtype
    unit: str
    meaning: str


@dataclass(frozen=True)
class TableSpec:
    """One declared table: its name, what a row is, its columns in order (``t`` first)."""

    name: str
    meaning: str
    columns: tuple[Column, ...]
    aux: bool = False  # only flight-controller logs give it; no stage reads it

    @property
    def names(self) -> list[str]:
        """Column names in order (a fresh list)."""
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column:
        """The declared column ``name`` (KeyError naming the table when it has none)."""
        for c in self.columns:
            if c.name == name:
                return c
        raise KeyError(f"table '{self.name}' has no column '{name}'")

    @property
    def units(self) -> dict[str, str]:
        """Column name → unit."""
        return {c.name: c.unit for c in self.columns}


class TableSchemaError(FahexError, ValueError):
    """A table's columns or dtypes disagree with its declaration (``schema.TABLES``)."""

    def __init__(self, table: str, problems: Iterable[str]) -> None:
        self.table = table
        self.problems = list(problems)
        super().__init__(f"table '{table}' breaks its declaration: {'; '.join(self.problems)}")


# ----------------------------------------------------------------------------- declarations

_F, _I, _B, _S = Dtype.FLOAT, Dtype.INT, Dtype.BOOL, Dtype.STRING
_XYZ = ("x", "y", "z")
_T = Column("t", _F, "s", "sample time since the run's clock origin")


def _vec(prefix: str, unit: str, what: str, axes: Iterable[str] = _XYZ) -> list[Column]:
    return [Column(f"{prefix}{a}", _F, unit, f"{what}, {a}") for a in axes]


def _six(prefix: str, unit: str, what: str) -> list[Column]:
    return [Column(f"{prefix}_{i}", _F, unit, f"{what}, {i} of 6") for i in range(1, 7)]


def _split(prefix: str, units: tuple[str, str], what: str) -> list[Column]:
    """Six columns, the first three in ``units[0]``, the last three in ``units[1]``."""
    return [Column(f"{prefix}_{i}", _F, units[i > 3], f"{what}, {i}") for i in range(1, 7)]


def _quat(prefix: str, what: str) -> list[Column]:
    return [Column(f"{prefix}{a}", _F, "", f"{what} quaternion (w, x, y, z), {a}") for a in "wxyz"]


def _pose(what: str) -> list[Column]:
    return [_T, *_vec("", "m", f"{what} position (world ENU)"), *_quat("q", f"{what} attitude")]


def _state(what: str) -> list[Column]:
    return [
        _T,
        *_vec("", "m", f"{what} position (world ENU)"),
        *_vec("v", "m/s", f"{what} velocity (world ENU)"),
        *_quat("q", f"{what} attitude (body FLU → world)"),
        *_vec("w", "rad/s", f"{what} body angular rate (FLU)"),
    ]


def _ref(prefix: str, unit: str, what: str) -> list[Column]:
    return [Column(f"{prefix}_{a}", _F, unit, f"{what}, {a}") for a in _XYZ]


_TABLES: tuple[TableSpec, ...] = (
    TableSpec("pose", "one motion-capture (Vicon) sample", tuple(_pose("measured"))),
    TableSpec(
        "imu",
        "one IMU sample",
        (
            _T,
            *_vec("a", "m/s²", "specific force (body FLU)"),
            *_vec("g", "rad/s", "angular rate (body FLU)"),
        ),
    ),
    TableSpec(
        "esc",
        "one rotor of one ESC telemetry message (long form: six rows per message)",
        (
            _T,
            Column("rotor", _I, "", "rotor number 1..6"),
            Column("speed", _F, "rad/s", "measured mechanical rotor speed"),
            Column("voltage", _F, "V", "ESC supply voltage"),
            Column("current", _F, "A", "ESC current"),
            Column("temperature", _F, "°C", "ESC temperature"),
        ),
    ),
    TableSpec("state", "one state-estimator (EKF odometry) sample", tuple(_state("estimated"))),
    TableSpec("setpoint", "one commanded pose (on change)", tuple(_pose("commanded"))),
    TableSpec(
        "controller",
        "one controller tick",
        (
            _T,
            Column("controller", _S, "", "controller name (geo, indi)"),
            Column("rate_hz", _F, "Hz", "controller rate"),
            *_ref("p_ref", "m", "reference-model position (world)"),
            *_ref("v_ref", "m/s", "reference-model velocity (world)"),
            *_ref("a_ref", "m/s²", "reference-model acceleration (world)"),
            *[
                Column(f"q_ref_{a}", _F, "", f"reference attitude (w, x, y, z), {a}")
                for a in "wxyz"
            ],
            *_ref("w_ref", "rad/s", "reference body rate"),
            *_ref("dw_ref", "rad/s²", "reference body angular acceleration"),
            *_split("nu", ("m/s²", "rad/s²"), "pseudo-controls [ν_p (world); ν_att (body)]"),
            *_six("u", "rad²/s²", "unclipped rotor input u = w·abs(w)"),
            *_six("w_cmd", "rad/s", "commanded rotor speed after limits"),
            Column("saturated", _B, "", "a rotor command hit a limit"),
            *_split("noise", ("m/s²", "rad/s"), "noise injected into the feedback [accel; gyro]"),
            *_split("y_dot0", ("m/s²", "rad/s²"), "INDI filtered [p̈0; ω̇0] (zeros for GEO)"),
            *_six("u0", "rad²/s²", "INDI filtered measured input (zeros for GEO)"),
        ),
    ),
    TableSpec(
        "events",
        "one experiment event",
        (
            _T,
            Column("name", _S, "", "event name (experiment_start, load_on, gust_off, …)"),
            Column("detail", _S, "", "free text"),
        ),
    ),
    TableSpec("sim_state", "one simulator ground-truth state sample", tuple(_state("true"))),
    TableSpec(
        "sim_wrench",
        "one simulator ground-truth disturbance wrench sample",
        (
            _T,
            *_vec("f", "N", "disturbance force (body FLU)"),
            *_vec("m", "N·m", "disturbance moment (body FLU)"),
        ),
    ),
    TableSpec(
        "rc_out",
        "one servo/motor output message of a flight controller (the channels it uses)",
        (
            _T,
            *[
                Column(f"ch_{i}", _F, "µs", f"PWM output per channel (only those used), {i}")
                for i in range(1, 17)
            ],
        ),
        aux=True,
    ),
)

TABLES: dict[str, TableSpec] = {spec.name: spec for spec in _TABLES}
"""Every table a FlightLog may hold, by name, in the documented order."""


def table_spec(name: str) -> TableSpec:
    """The declaration of table ``name`` (KeyError listing the known tables)."""
    try:
        return TABLES[name]
    except KeyError:
        raise KeyError(f"unknown table '{name}'; known: {', '.join(TABLES)}") from None


# ----------------------------------------------------------------------------- checks


def _dtype_of(values: object) -> Dtype | None:
    """Which declared dtype a column's values (array, Series) have (None: none of them)."""
    import numpy as np

    dtype = getattr(values, "dtype", None)
    kind = getattr(dtype, "kind", "O")
    if kind == "f" and dtype == np.float64:
        return Dtype.FLOAT
    if kind == "i" and dtype == np.int64:
        return Dtype.INT
    if kind == "b":
        return Dtype.BOOL
    if kind in "OUT" or str(dtype) in ("str", "string"):
        return Dtype.STRING
    return None


def _null(value: object) -> bool:
    return value is None or (isinstance(value, float) and value != value) or str(value) == "<NA>"


def _strings_ok(values: Iterable[object]) -> bool:
    return all(isinstance(v, str) or _null(v) for v in values)


def table_problems(
    name: str,
    table: Columns | pd.DataFrame | Mapping[str, npt.ArrayLike],
    *,
    complete: bool = True,
) -> list[str]:
    """What in ``table`` disagrees with table ``name``'s declaration (empty list: nothing).

    Checked: no undeclared column, the time column present, every present column of its
    declared dtype (strings: ``str`` or missing). ``complete``: every declared column present
    (a producer's tables); False for a foreign log's, which may lack controller internals.
    """
    import numpy as np

    spec = table_spec(name)
    have = [str(c) for c in table.columns] if hasattr(table, "columns") else list(table)
    problems: list[str] = []
    declared = spec.names
    extra = [c for c in have if c not in declared]
    if extra:
        problems.append(f"undeclared columns {', '.join(extra[:5])}")
    absent = [c for c in declared if c not in have]
    if complete and absent:
        problems.append(f"missing columns {', '.join(absent[:5])}")
    elif declared[0] in absent:
        problems.append(f"no time column '{declared[0]}'")
    for col in spec.columns:
        if col.name not in have:
            continue
        raw: object = table[col.name]
        # A DataFrame gives Series, Columns and mappings numpy arrays (or array-likes).
        values = raw if hasattr(raw, "dtype") else np.asarray(raw)
        dtype = getattr(values, "dtype", None)
        got = _dtype_of(values)
        if got is not col.dtype:
            problems.append(f"{col.name} is {dtype}, declared {col.dtype}")
        elif (
            got is Dtype.STRING
            and str(dtype) not in ("str", "string")
            and not _strings_ok(np.asarray(values, dtype=object))
        ):
            problems.append(f"{col.name} holds non-strings, declared {col.dtype}")
    return problems


def check_table(
    name: str,
    table: Columns | pd.DataFrame | Mapping[str, npt.ArrayLike] | Iterable[str],
    *,
    complete: bool = True,
) -> None:
    """Raise ``TableSchemaError`` when ``table`` breaks table ``name``'s declaration.

    ``table``: a DataFrame, ``Columns`` or mapping of arrays (columns and dtypes checked), or
    just column names (an iterable of ``str``: names and order only). See ``table_problems``.
    """
    if isinstance(table, (str, bytes)):
        raise TypeError("check_table takes a table or an iterable of column names, not a string")
    if hasattr(table, "columns") or isinstance(table, Mapping):
        problems = table_problems(name, table, complete=complete)  # type: ignore[arg-type]
    else:
        names = [str(c) for c in table]
        declared = table_spec(name).names
        problems = []
        extra = [c for c in names if c not in declared]
        if extra:
            problems.append(f"undeclared columns {', '.join(extra[:5])}")
        if complete and names != declared:
            problems.append(f"columns {names[:4]}… are not the declared {declared[:4]}…")
    if problems:
        raise TableSchemaError(name, problems)


# ----------------------------------------------------------------------------- building


def empty_column(dtype: Dtype, n: int = 0) -> npt.NDArray[np.generic]:
    """``n`` missing values of ``dtype``: NaN floats, None strings; ints 0, bools False."""
    import numpy as np

    if dtype is Dtype.FLOAT:
        return np.full(n, np.nan)
    if dtype is Dtype.STRING:
        return np.full(n, None, dtype=object)
    return np.zeros(n, dtype=np.int64 if dtype is Dtype.INT else np.bool_)


def empty_frame(name: str) -> pd.DataFrame:
    """An empty DataFrame with table ``name``'s declared columns and dtypes."""
    import pandas as pd

    spec = table_spec(name)
    return pd.DataFrame({c.name: pd.Series(dtype=_pandas_dtype(c.dtype)) for c in spec.columns})


def table_frame(name: str, data: Mapping[str, object]) -> pd.DataFrame:
    """Table ``name`` as a DataFrame from ``data`` (column → array or scalar), as declared.

    Columns come in the declared order, each in its declared dtype (a column already in it is
    not copied or changed); a missing or undeclared column raises ``TableSchemaError``. What
    the simulator and the sample writer build their tables with.
    """
    import pandas as pd

    spec = table_spec(name)
    declared = spec.names
    problems = [f"undeclared column {c}" for c in data if c not in declared]
    problems += [f"missing column {c}" for c in declared if c not in data]
    if problems:
        raise TableSchemaError(name, problems)
    frame = pd.DataFrame({c: data[c] for c in declared}, columns=declared)
    casts = {
        c.name: _pandas_dtype(c.dtype)
        for c in spec.columns
        if _dtype_of(frame[c.name]) is not c.dtype
        or (c.dtype is Dtype.STRING and str(frame[c.name].dtype) not in ("str", "string"))
    }
    if casts:
        frame = frame.astype(casts)
    check_table(name, frame)
    return frame


READER_TIME = "t_ns"  # a reader's time column: int64 ns on the log's own clock, before the origin


def reader_frame(name: str, data: Mapping[str, npt.ArrayLike]) -> pd.DataFrame:
    """Table ``name`` as a log reader returns it, from ``data`` (column → array).

    ``READER_TIME`` (int64 ns on the log's clock; the front end picks the clock origin and
    makes ``t``) in place of ``t``, then the other declared columns in order, each in its
    declared dtype (a column already in it is not changed). A missing or undeclared column
    raises ``TableSchemaError``. What the pymavlink and pyulog readers build ``esc`` with.
    """
    import numpy as np
    import pandas as pd

    spec = table_spec(name)
    declared = [READER_TIME, *spec.names[1:]]
    problems = [f"undeclared column {c}" for c in data if c not in declared]
    problems += [f"missing column {c}" for c in declared if c not in data]
    if problems:
        raise TableSchemaError(name, problems)
    columns: dict[str, object] = {READER_TIME: np.asarray(data[READER_TIME], dtype=np.int64)}
    for col in spec.columns[1:]:
        values = data[col.name]
        if col.dtype is Dtype.STRING:
            columns[col.name] = pd.Series(np.asarray(values, dtype=object), dtype="str")
        else:
            columns[col.name] = np.asarray(values, dtype=col.dtype.value)
    return pd.DataFrame(columns, columns=declared)


def _pandas_dtype(dtype: Dtype) -> str:
    # pandas' own string dtype ("str": what reading a saved string column gives back).
    return "str" if dtype is Dtype.STRING else str(dtype)


def conform(name: str, frame: pd.DataFrame) -> pd.DataFrame:
    """``frame`` with each declared column that is empty or all-missing in its declared dtype.

    A saved table read back may hold such a column in another dtype (an empty table written
    before the dtypes were declared had float64 everywhere); it is cast. A column with values
    is left as it is (``check_table`` reports it): numbers read back are never changed.
    """
    import pandas as pd

    spec = TABLES.get(name)
    if spec is None:
        return frame
    out = frame
    for col in spec.columns:
        if col.name not in frame.columns or _dtype_of(frame[col.name]) is col.dtype:
            continue
        series = frame[col.name]
        n = len(series)
        if n and (col.dtype in (Dtype.INT, Dtype.BOOL) or not bool(series.isna().all())):
            continue  # values, or missing ones an int/bool column cannot hold: left as read
        if out is frame:
            out = frame.copy()
        values = empty_column(col.dtype, n)
        out[col.name] = pd.Series(values, index=frame.index, dtype=_pandas_dtype(col.dtype))
    return out


def conform_columns(name: str, table: Columns) -> Columns:
    """``conform`` for numpy ``Columns`` (what ingest writes): the same rule, no pandas."""
    spec = TABLES.get(name)
    if spec is None:
        return table
    from fahex_analysis.columns import missing

    out = table
    for col in spec.columns:
        values = table.get(col.name)
        if values is None or _dtype_of(values) is col.dtype:
            continue
        n = len(values)
        if n and (col.dtype in (Dtype.INT, Dtype.BOOL) or not bool(missing(values).all())):
            continue
        if out is table:
            out = table.copy()
        out[col.name] = empty_column(col.dtype, n)
    return out


# ----------------------------------------------------------------------------- documentation

DOCS_FILE = "docs/logs.md"  # from the repository root
DOCS_BEGIN = "<!-- schema:tables begin (generated: python -m fahex_analysis.schema --write) -->"
DOCS_END = "<!-- schema:tables end -->"


def _base(meaning: str) -> str:
    return meaning.rsplit(", ", 1)[0]


def _groups(spec: TableSpec) -> list[list[Column]]:
    """Runs of consecutive columns sharing dtype, unit and meaning (x, y, z; 1 of 6 … 6 of 6)."""
    groups: list[list[Column]] = []
    for c in spec.columns:
        last = groups[-1][-1] if groups else None
        if (
            last is not None
            and (last.dtype, last.unit) == (c.dtype, c.unit)
            and ", " in c.meaning
            and ", " in last.meaning
            and _base(last.meaning) == _base(c.meaning)
        ):
            groups[-1].append(c)
        else:
            groups.append([c])
    return groups


def docs_section() -> str:
    """The column reference of docs/logs.md#tidy-tables (from ``DOCS_BEGIN`` to ``DOCS_END``)."""
    lines = [
        DOCS_BEGIN,
        "",
        "| table | columns | dtype | unit | meaning |",
        "| --- | --- | --- | --- | --- |",
    ]
    for spec in _TABLES:
        for k, group in enumerate(_groups(spec)):
            names = ", ".join(c.name for c in group)
            meaning = group[0].meaning if len(group) == 1 else _base(group[0].meaning)
            table = f"`{spec.name}`" if k == 0 else ""
            unit = group[0].unit or "—"
            lines.append(f"| {table} | {names} | {group[0].dtype} | {unit} | {meaning} |")
    lines += ["", DOCS_END]
    return "\n".join(lines)


def replace_docs_section(text: str) -> str:
    """``text`` (docs/logs.md) with its generated section replaced by ``docs_section()``."""
    start, end = text.index(DOCS_BEGIN), text.index(DOCS_END) + len(DOCS_END)
    return text[:start] + docs_section() + text[end:]


def main(argv: list[str] | None = None) -> int:
    """Print the docs section, or (``--write [PATH]``) rewrite it in docs/logs.md."""
    import sys
    from pathlib import Path

    args = sys.argv[1:] if argv is None else argv
    if not args:
        print(docs_section())
        return 0
    default = Path(__file__).resolve().parents[1] / DOCS_FILE
    path = Path(args[1]) if len(args) > 1 else default
    path.write_text(replace_docs_section(path.read_text(encoding="utf-8")), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
