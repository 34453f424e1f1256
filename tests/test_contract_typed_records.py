"""Issue 10 item 4: typed records across stage borders.

``Provenance.sources`` is a list of ``sources.Source`` (one frozen type for ingest, replay,
metrics and report, was ``list[dict[str, Any]]`` beside ingest's own ``Source``); the report's
shading windows are ``figures.Window`` records (was ``tuple[str, float, float]`` filtered by
``w[0] == "load"``). The saved layout does not change: a provenance.json written before reads,
and what is written now has the same ``sources`` entries. ``COMPARISON_KEYS`` is derived from
``compare.COMPARE_COLUMNS``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from fahex_analysis.errors import LogFormatError
from fahex_analysis.flightlog import FlightLog, Provenance
from fahex_analysis.ingest.detect import LogFormat as IngestLogFormat
from fahex_analysis.ingest.load import load_flightlog, read_saved_flightlog, save_flightlog
from fahex_analysis.metrics.compare import COMPARE_COLUMNS
from fahex_analysis.report import pipeline
from fahex_analysis.report.figures import Window
from fahex_analysis.sources import LogFormat, Source

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap"
SHA = hashlib.sha256(SAMPLE.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = load_flightlog(SAMPLE, use_cache=False)
    return save_flightlog(log, tmp_path_factory.mktemp("saved") / SAMPLE.stem)


def test_sources_are_typed_everywhere(saved: Path, tmp_path: Path) -> None:
    assert IngestLogFormat is LogFormat  # one format type, in the core
    raw = load_flightlog(SAMPLE, use_cache=False)
    cached = load_flightlog(SAMPLE, cache_dir=tmp_path)  # written to the cache …
    again = load_flightlog(SAMPLE, cache_dir=tmp_path)  # … and read back from it
    back = load_flightlog(saved)
    want = Source(SAMPLE, LogFormat.MCAP, SAMPLE.stat().st_size, SHA)
    for log in (raw, cached, again, back):
        assert log.provenance.sources == [want]
        assert isinstance(log.provenance.sources[0].path, Path)
    assert raw.provenance.label() == str(SAMPLE)
    analysis = pipeline.analyse_flightlog(raw, {SAMPLE.name: SHA}, series=False)
    assert analysis.log_hashes == {SAMPLE.name: SHA}


def test_saved_provenance_layout_is_unchanged(saved: Path) -> None:
    meta = json.loads((saved / "provenance.json").read_text())
    assert meta["provenance"]["sources"] == [
        {"path": str(SAMPLE), "size": SAMPLE.stat().st_size, "sha256": SHA, "format": "mcap"}
    ]
    assert set(meta["provenance"]) == {
        "sources",
        "message_counts",
        "time_origin",
        "clock_offsets",
        "repairs",
        "warnings",
        "metadata",
    }


def test_a_folder_saved_before_reads(saved: Path, tmp_path: Path) -> None:
    """provenance.json as the code before typed sources wrote it (``dataclasses.asdict`` of a
    Provenance holding source dicts, ``json.dump(indent=1, sort_keys=True)``)."""
    old = tmp_path / SAMPLE.stem
    old.mkdir()
    for table in saved.glob("*.parquet"):
        (old / table.name).write_bytes(table.read_bytes())
    meta = json.loads((saved / "provenance.json").read_text())
    source = {"format": "tlog", "path": "/old/x.tlog", "sha256": "ab" * 32, "size": 12}
    meta["provenance"] = {
        "clock_offsets": {},
        "message_counts": {"/fahex/imu": 3},
        "metadata": {"time_origin_ns": "0"},
        "repairs": {},
        "sources": [source],
        "time_origin": 0.0,
        "warnings": [],
    }
    (old / "provenance.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
    log = read_saved_flightlog(old)
    assert log.provenance.sources == [Source(Path("/old/x.tlog"), LogFormat.TLOG, 12, "ab" * 32)]
    assert log.provenance.message_counts == {"/fahex/imu": 3}
    # Saved again, the entry is the one it was.
    again = save_flightlog(log, tmp_path / "again")
    assert json.loads((again / "provenance.json").read_text())["provenance"]["sources"] == [source]
    # A damaged entry is refused (a cache entry is then rebuilt), not half-read.
    for bad in ({**source, "format": "wav"}, {**source, "size": "12"}, {"path": 3}):
        meta["provenance"]["sources"] = [bad]
        (old / "provenance.json").write_text(json.dumps(meta))
        with pytest.raises(LogFormatError, match="invalid provenance"):
            read_saved_flightlog(old)


def test_provenance_record_round_trips() -> None:
    prov = Provenance(
        sources=[Source(Path("/a/b.ulg"), LogFormat.ULOG, 5, "cd")], repairs={"imu.gaps": 1}
    )
    assert Provenance.from_record(json.loads(json.dumps(prov.record()))) == prov
    with pytest.raises(ValueError, match="not one of mcap"):
        Source.from_record({"path": "x", "size": 1, "sha256": "", "format": "pdf"})


def test_windows_are_typed_records() -> None:
    log = load_flightlog(SAMPLE, use_cache=False)
    events = log.table("events")
    log.tables["events"] = events[~events["name"].isin(["load_on", "load_off"])]
    analysis = pipeline.analyse_flightlog(log, {SAMPLE.name: SHA}, series=False)
    assert analysis.detected and all(isinstance(w, Window) for w in analysis.detected)
    assert all(isinstance(w, Window) for w in analysis.windows)
    assert [w.label for w in analysis.detected] == ["load"]
    load = analysis.detected[0]
    assert 1.8 < load.t_start_s < 2.3 and 3.3 < load.t_end_s < 3.8  # the load is on 2.0–3.5 s
    # metrics.json keeps the layout [label, t_start_s, t_end_s].
    assert json.loads(json.dumps(list(analysis.detected))) == [list(load)]


def test_comparison_keys_are_derived_from_compare_columns() -> None:
    assert pipeline.COMPARISON_KEYS == (
        "experiment",
        "condition",
        "metric",
        "statistic",
        "diff",
        "ci_low",
        "ci_high",
        "p_value",
        "boot_low",
        "boot_high",
    )
    assert set(pipeline.COMPARISON_KEYS) <= set(COMPARE_COLUMNS)
    order = [c for c in COMPARE_COLUMNS if c in pipeline.COMPARISON_KEYS]
    assert tuple(order) == pipeline.COMPARISON_KEYS


def test_flightlog_without_sources_is_named_by_its_run() -> None:
    assert Provenance().label() is None
    assert FlightLog({}, None).provenance.sources == []
