"""A cached report reads what it uses: tables on first use, figure series for the drawn runs only.

Logs are flown by the simulator (short), ingested into a cache in ``tmp_path`` and read back.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import TABLE_COLUMNS, FlightLog
from fahex_analysis.ingest.load import load_flightlog, read_saved_flightlog, save_flightlog
from fahex_analysis.lazytables import LazyTables
from fahex_analysis.metrics.signals import REFERENCE_COLUMNS
from fahex_analysis.report import pipeline
from fahex_analysis.report.outputs import ReportOptions
from fahex_analysis.sim.campaign import simulate_one, write_result
from fahex_analysis.sim.scenario import make_spec


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    folder = tmp_path_factory.mktemp("logs")
    out = []
    for run in (1, 2):
        result = simulate_one(make_spec("exp1", "geo", "nominal", run, duration_scale=0.15))
        path = folder / f"{result.spec.run.stem}.mcap"
        write_result(result, path, write_tlog=False)
        out.append(path)
    return out


def test_lazy_tables_read_on_first_use_and_only_the_columns_asked() -> None:
    reads: list[tuple[str, tuple[str, ...] | None]] = []
    full = pd.DataFrame({"t": [0.0, 1.0], "a": [1.0, 2.0], "b": [3.0, 4.0]})

    def read(name: str, columns: object) -> pd.DataFrame:
        cols = None if columns is None else tuple(columns)  # type: ignore[call-overload]
        reads.append((name, cols))
        return full if cols is None else full[[c for c in cols if c in full.columns]]

    tables = LazyTables(["x", "y"], read)
    assert "x" in tables and list(tables) == ["x", "y"] and len(tables) == 2 and not reads
    assert list(tables.columns("x", ["t", "zz"]).columns) == ["t"]
    assert list(tables.columns("x", ["t", "a", "zz"]).columns) == ["t", "a"]
    tables.columns("x", ["t", "a", "zz"])  # nothing new to read, an absent column not retried
    assert reads == [("x", ("t", "zz")), ("x", ("a",))]
    pd.testing.assert_frame_equal(tables["x"], full)
    assert tables.columns("x", ["a"]) is tables["x"]  # read in full once: no partial reads
    assert tables.loaded() == ("x",) and len(reads) == 3
    del tables["y"]
    tables["z"] = full
    assert list(tables) == ["x", "z"] and len(reads) == 3


def test_saved_log_reads_tables_lazily_and_round_trips(tmp_path: Path) -> None:
    pose = pd.DataFrame({c: np.arange(3.0) for c in TABLE_COLUMNS["pose"]})
    tables = {"pose": pose, "events": pd.DataFrame({"t": [0.5], "name": ["a"], "detail": [""]})}
    save_flightlog(FlightLog(tables=tables), tmp_path / "run")
    back = read_saved_flightlog(tmp_path / "run")
    assert isinstance(back.tables, LazyTables) and back.tables.read_count == 0
    assert sorted(back.tables) == ["events", "pose"]
    assert list(back.table("pose", ["x", "nope"]).columns) == ["x"]
    pd.testing.assert_frame_equal(back.tables["events"], tables["events"])
    assert back.tables.loaded() == ("events",)
    (tmp_path / "run" / "pose.parquet").unlink()
    with pytest.raises(LogFormatError, match="missing"):
        read_saved_flightlog(tmp_path / "run")


def test_saved_tables_read_as_pandas_reads_them(logs: list[Path], tmp_path: Path) -> None:
    """The cache's Parquet reader (pyarrow's file reader) gives pandas.read_parquet's frames."""
    from fahex_analysis.ingest.load import _parquet_reader
    from fahex_analysis.schema import conform

    load_flightlog(logs[0], cache_dir=tmp_path)
    (folder,) = {p.parent for p in tmp_path.rglob("pose.parquet")}
    read = _parquet_reader(folder)
    for path in sorted(folder.glob("*.parquet")):
        names = list(pd.read_parquet(path).columns)
        for columns in (None, names[:3], [], [names[-1], "absent"]):
            got = read(path.stem, columns)
            kept = None if columns is None else [c for c in columns if c in names]
            pd.testing.assert_frame_equal(
                got, conform(path.stem, pd.read_parquet(path, columns=kept))
            )


def test_cached_run_metrics_read_pose_setpoint_events_and_reference_columns(
    logs: list[Path], tmp_path: Path
) -> None:
    eager = load_flightlog(logs[0], cache_dir=tmp_path)  # ingests and writes the cache
    # A fresh ingest holds its tables in memory (as Columns, DataFrames built on first use) ...
    assert isinstance(eager.tables, LazyTables) and eager.tables.columnar("pose") is not None
    cached = load_flightlog(logs[0], cache_dir=tmp_path)
    # ... a cached run reads each from its Parquet file when asked.
    assert isinstance(cached.tables, LazyTables) and cached.tables.columnar("pose") is None
    assert len(cached.tables) >= 8  # every table is known, none read yet
    assert cached.tables.read_count == 0

    lazy = pipeline.analyse_flightlog(cached, {}, (logs[0],), series=False)
    assert set(cached.tables.loaded()) <= {"pose", "setpoint", "events"}
    # Of the controller table, only the reference the error signals join: a partial read.
    assert "controller" not in cached.tables.loaded()
    ctrl = cached.tables.columns("controller", REFERENCE_COLUMNS)
    assert set(ctrl.columns) == set(REFERENCE_COLUMNS)
    assert lazy.series is None

    full = pipeline.analyse_flightlog(eager, {}, (logs[0],))
    for f in dataclasses.fields(full.metrics):  # the same numbers, read lazily or not
        a, b = getattr(lazy.metrics, f.name), getattr(full.metrics, f.name)
        if isinstance(b, np.ndarray):
            np.testing.assert_array_equal(a, b)
        else:
            assert a == b, f.name
    assert lazy.windows == full.windows


def test_figure_series_are_made_for_the_drawn_runs_only(
    logs: list[Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[object] = []
    real = pipeline.run_series_from_flightlog

    def counting(log: FlightLog, **kw: object) -> pipeline.RunSeries:
        calls.append(log.run)
        return real(log, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(pipeline, "run_series_from_flightlog", counting)
    cache = tmp_path / "cache"
    analyses, failures = pipeline.analyse_logs(logs, cache_dir=cache)
    assert not failures and len(analyses) == 2
    assert calls == [] and all(a.series is None for a in analyses)
    build = pipeline.build_report(
        analyses, tmp_path / "report", options=ReportOptions(build_pdf=False), cache_dir=cache
    )
    assert build.paths is not None and (build.paths.root / "figures" / "fig1_exp1.png").is_file()
    assert len(calls) == 1  # one case, one representative run drawn
    assert {"series", "write"} <= set(build.timings)
    assert {"read", "metrics", "series"} <= set(analyses[0].timings)

    # Without the cache the log is in hand: its series are made in the analysis, as before.
    no_cache, _ = pipeline.analyse_logs(logs[:1], use_cache=False)
    assert no_cache[0].series is not None
