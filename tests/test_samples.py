"""The committed sample logs still give the committed numbers (a guard on ingest, metrics and
report that does not depend on the simulator reproducing its bytes)."""

from __future__ import annotations

from pathlib import Path

from fahex_analysis.cli.report import main as report_main
from fahex_analysis.ingest.load import load_flightlog

DATA = Path(__file__).resolve().parents[1] / "data"


def test_sample_logs_reproduce_their_expected_metrics(tmp_path: Path) -> None:
    logs = sorted((DATA / "samples").glob("*.mcap"))
    assert len(logs) == 2
    args = [*map(str, logs), "--no-report", "--cache-dir", str(tmp_path), "--quiet"]
    assert report_main([*args, "--check", str(DATA / "expected" / "samples.json")]) == 0


def test_sample_logs_carry_their_identity_and_events(tmp_path: Path) -> None:
    log = load_flightlog(DATA / "samples" / "exp2_indi_nominal_run01.mcap", cache_dir=tmp_path)
    assert log.run is not None and log.run.stem == "exp2_indi_nominal_run01"
    assert log.provenance.metadata["source"] == "fahex-sim"
    names = set(log.events["name"])
    assert {"experiment_start", "experiment_end", "load_on", "load_off"} <= names
