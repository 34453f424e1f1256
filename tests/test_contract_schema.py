"""Issue 10: each table is declared once (``schema.TABLES``: columns, dtypes, units, meaning).

The name lists of ``flightlog`` are views of it; the empty-table builder, the saved-table writer
and reader, the simulator and the sample writer produce what it declares (``check_table``); the
column reference in docs/logs.md is generated from it and must be current.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis import schema
from fahex_analysis.columns import Columns
from fahex_analysis.flightlog import (
    AUX_TABLE_COLUMNS,
    CONTROLLER_COLUMNS,
    TABLE_COLUMNS,
    FlightLog,
    RunId,
    empty_table,
)
from fahex_analysis.ingest.load import load_flightlog, read_saved_flightlog, save_flightlog
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.schema import TABLES, Dtype, TableSchemaError, check_table, table_problems

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap"
DOCS = ROOT / schema.DOCS_FILE

# The column lists as flightlog.py wrote them out before the declaration: callers keep them.
_V = ("x", "y", "z")
_OLD_STATE = ["t", *_V, "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"]
OLD_TABLE_COLUMNS = {
    "pose": ["t", *_V, "qw", "qx", "qy", "qz"],
    "imu": ["t", "ax", "ay", "az", "gx", "gy", "gz"],
    "esc": ["t", "rotor", "speed", "voltage", "current", "temperature"],
    "state": _OLD_STATE,
    "setpoint": ["t", *_V, "qw", "qx", "qy", "qz"],
    "controller": [
        "t",
        "controller",
        "rate_hz",
        *[f"{p}_{a}" for p in ("p_ref", "v_ref", "a_ref") for a in _V],
        "q_ref_w",
        "q_ref_x",
        "q_ref_y",
        "q_ref_z",
        *[f"{p}_{a}" for p in ("w_ref", "dw_ref") for a in _V],
        *[f"{p}_{i}" for p in ("nu", "u", "w_cmd") for i in range(1, 7)],
        "saturated",
        *[f"{p}_{i}" for p in ("noise", "y_dot0", "u0") for i in range(1, 7)],
    ],
    "events": ["t", "name", "detail"],
    "sim_state": _OLD_STATE,
    "sim_wrench": ["t", "fx", "fy", "fz", "mx", "my", "mz"],
}


def test_name_lists_are_views_of_the_declaration() -> None:
    assert TABLE_COLUMNS == OLD_TABLE_COLUMNS  # same names, same order, for every caller
    assert list(TABLE_COLUMNS) == list(OLD_TABLE_COLUMNS)
    assert {"rc_out": ["t", *[f"ch_{i}" for i in range(1, 17)]]} == AUX_TABLE_COLUMNS
    assert TABLES["controller"].names == CONTROLLER_COLUMNS
    assert set(TABLES) == {*TABLE_COLUMNS, *AUX_TABLE_COLUMNS}
    for name, spec in TABLES.items():
        assert spec.columns[0] == schema.Column("t", Dtype.FLOAT, "s", spec.columns[0].meaning)
        assert len(set(spec.names)) == len(spec.names), name
        assert all(c.meaning and "\n" not in c.meaning for c in spec.columns), name
    # A few units and dtypes that the stages rely on.
    assert TABLES["esc"].column("rotor").dtype is Dtype.INT
    assert TABLES["esc"].units["speed"] == "rad/s"
    assert TABLES["controller"].column("saturated").dtype is Dtype.BOOL
    assert TABLES["controller"].column("controller").dtype is Dtype.STRING
    assert TABLES["imu"].units["ax"] == "m/s²" and TABLES["sim_wrench"].units["mx"] == "N·m"


@pytest.mark.parametrize("name", sorted(TABLES))
def test_empty_table_has_the_declared_dtypes(name: str) -> None:
    frame = empty_table(name)
    check_table(name, frame)  # was: every column float64 (events.name, esc.rotor, ...)
    assert list(frame.columns) == TABLES[name].names and len(frame) == 0


def test_check_table_reports_what_breaks_the_declaration() -> None:
    good = random_run_tables(np.random.default_rng(1), 0.05)["events"]
    check_table("events", good)
    check_table("events", ["t", "name", "detail"])  # names only
    with pytest.raises(TableSchemaError, match="undeclared columns extra"):
        check_table("events", good.assign(extra=1.0))
    with pytest.raises(TableSchemaError, match="missing columns detail"):
        check_table("events", good.drop(columns="detail"))
    check_table("events", good.drop(columns="detail"), complete=False)
    with pytest.raises(TableSchemaError, match="no time column"):
        check_table("events", good.drop(columns="t"), complete=False)
    with pytest.raises(TableSchemaError, match="name is float64, declared string"):
        check_table("events", good.assign(name=1.5))
    with pytest.raises(TableSchemaError, match="rotor is float64, declared int64"):
        esc = random_run_tables(np.random.default_rng(1), 0.05)["esc"]
        check_table("esc", esc.astype({"rotor": "float64"}))
    with pytest.raises(TableSchemaError, match="holds non-strings"):
        check_table("events", Columns({"t": [0.0], "name": np.array([3], object), "detail": [""]}))
    with pytest.raises(TableSchemaError, match="are not the declared"):
        check_table("events", ["t", "detail", "name"])
    with pytest.raises(KeyError, match="unknown table 'nope'"):
        check_table("nope", good)


def test_sample_writer_tables_are_as_declared() -> None:
    for name, frame in random_run_tables(np.random.default_rng(0), 0.2).items():
        check_table(name, frame)


def test_simulator_tables_are_as_declared() -> None:
    from fahex_analysis.sim.campaign import simulate_one
    from fahex_analysis.sim.scenario import make_spec

    result = simulate_one(make_spec("exp2", "geo", "nominal", 1, duration_scale=0.05))
    assert set(result.tables) == set(TABLE_COLUMNS)
    for name, frame in result.tables.items():
        check_table(name, frame)


def test_ingested_and_saved_tables_are_as_declared(tmp_path: Path) -> None:
    flightlog = load_flightlog(SAMPLE, use_cache=False)
    for name in flightlog.tables:
        check_table(name, flightlog.columns(name))  # the numpy columns ingest writes
        check_table(name, flightlog.table(name))
    back = read_saved_flightlog(save_flightlog(flightlog, tmp_path / "run"))
    for name in flightlog.tables:
        check_table(name, back.table(name))
        pd.testing.assert_frame_equal(back.table(name), flightlog.table(name))


def test_empty_and_all_missing_columns_read_back_as_declared(tmp_path: Path) -> None:
    """A table saved with float64 empty/NaN string columns (the old ``empty_table``) reads back
    with the declared dtypes; a column holding values is never changed."""
    old_empty = pd.DataFrame({c: pd.Series(dtype="float64") for c in TABLE_COLUMNS["events"]})
    ctrl = pd.DataFrame({"t": [0.0, 0.1], "controller": [np.nan, np.nan], "rate_hz": 500.0})
    tables = {"events": old_empty, "controller": ctrl}
    folder = save_flightlog(FlightLog(tables, RunId("exp1", "geo", "nominal", 1)), tmp_path / "r")
    back = read_saved_flightlog(folder)
    check_table("events", back.table("events"))
    check_table("controller", back.table("controller"), complete=False)
    assert back.table("controller")["controller"].isna().all()
    assert back.table("controller", ["t", "controller"])["controller"].dtype == "str"
    # Written before the writer conformed them: the reader alone gives the declared dtypes.
    frame = Columns({c: np.zeros(0) for c in TABLE_COLUMNS["events"]})
    from fahex_analysis.ingest import load as load_mod

    old = tmp_path / "old"
    old.mkdir()
    import pyarrow.parquet as pq

    pq.write_table(frame.to_arrow(), old / "events.parquet")
    meta = json.loads((folder / "provenance.json").read_text())
    meta["tables"] = ["events"]
    (old / "provenance.json").write_text(json.dumps(meta))
    assert pq.read_schema(old / "events.parquet").field("name").type == "double"
    check_table("events", load_mod.read_saved_flightlog(old).table("events"))
    # Values are kept as they are (and reported), never cast.
    bad = pd.DataFrame({"t": [0.0], "name": [1.5], "detail": [""]})
    assert schema.conform("events", bad) is bad
    assert table_problems("events", bad) == ["name is float64, declared string"]


def test_docs_column_reference_is_generated_and_current() -> None:
    text = DOCS.read_text(encoding="utf-8")
    start = text.index(schema.DOCS_BEGIN)
    end = text.index(schema.DOCS_END) + len(schema.DOCS_END)
    assert text[start:end] == schema.docs_section(), (
        "docs/logs.md's column reference is stale: python -m fahex_analysis.schema --write"
    )
    section = text[start:end]
    rows = [line.split(" | ") for line in section.splitlines() if line.startswith("| ")][2:]
    listed: dict[str, list[tuple[str, str, str]]] = {}
    table = ""
    for row in rows:
        table = row[0].strip("| `") or table
        for col in row[1].split(", "):
            listed.setdefault(table, []).append((col, row[2], row[3]))
    for name, spec in TABLES.items():  # every column, its dtype and unit, in order
        want = [(c.name, str(c.dtype), c.unit or "—") for c in spec.columns]
        assert listed[name] == want, name
    # The summary table above it names every table too.
    summary = text[text.index('<a id="tidy-tables"></a>') : start]
    for name in TABLES:
        assert f"`{name}`" in summary, name
