"""The report is assembled once (issue 10, deliverable 5; issue 14: work only where used).

In a whole ``fahex-report`` (with ``--check`` too) no log is replayed twice and no run that is
not drawn is replayed or read for figures: with the cache, the workers compute every run's
metrics from the tables the metrics read, and only the drawn runs (known once every run's
metrics are in) are opened again for their figure inputs (series, replay frames), each replayed
once. Without the cache, each worker makes its run's figure inputs from the log in hand (a log
is ingested once). The campaign statistics and the GEO–INDI comparisons are computed once, and
metrics.json stores each number once (docs/report.md#metrics-json).
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli.report import main as report_main
from fahex_analysis.metrics import CampaignMetrics
from fahex_analysis.report import pipeline

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"
LOGS = sorted(SAMPLES.glob("exp2_*_nominal_run01.mcap"))


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> Counter[str]:
    """Counts of log loads (by file name), replays, campaign statistics and comparisons."""
    counts: Counter[str] = Counter()
    load, replay = pipeline.load_flightlog, pipeline.replay
    from_runs, compare = CampaignMetrics.from_runs.__func__, CampaignMetrics.compare  # type: ignore[attr-defined]

    def counting_load(paths: list[Path], **kw: Any) -> Any:
        counts.update(f"load {Path(p).name}" for p in paths)
        return load(paths, **kw)

    def counting_replay(log: Any, **kw: Any) -> Any:
        counts["replay"] += 1
        return replay(log, **kw)

    def counting_from_runs(cls: type[CampaignMetrics], runs: Any) -> CampaignMetrics:
        counts["campaign"] += 1
        return from_runs(cls, runs)  # type: ignore[no-any-return]

    def counting_compare(self: CampaignMetrics, **kw: Any) -> Any:
        counts["compare"] += 1
        return compare(self, **kw)

    monkeypatch.setattr(pipeline, "load_flightlog", counting_load)
    monkeypatch.setattr(pipeline, "replay", counting_replay)
    monkeypatch.setattr(CampaignMetrics, "from_runs", classmethod(counting_from_runs))
    monkeypatch.setattr(CampaignMetrics, "compare", counting_compare)
    return counts


def test_each_log_is_loaded_and_replayed_once(counted: Counter[str], tmp_path: Path) -> None:
    assert len(LOGS) == 2
    logs = tmp_path / "logs"
    logs.mkdir()
    for log in LOGS:
        shutil.copy(log, logs / log.name)
    cache = tmp_path / "cache"
    common = [str(logs), "--cache-dir", str(cache), "--quiet", "--no-pdf"]
    assert report_main([*common, "--no-report", "--write-expected", str(tmp_path / "e.json")]) == 0
    counted.clear()

    out = tmp_path / "report"
    assert report_main([*common, "--out", str(out), "--check", str(tmp_path / "e.json")]) == 0
    # Both runs are drawn (one per case): each is opened for its metrics, then for its figure
    # inputs (was three times: the analysis, its series, its replay figure); each is replayed
    # once (replay_residual of the first case, disturbance_exp2 of exp2/indi/nominal).
    assert {k: v for k, v in counted.items() if k.startswith("load")} == {
        f"load {log.name}": 2 for log in LOGS
    }
    assert counted["replay"] == len(LOGS)
    assert counted["campaign"] == 1 and counted["compare"] == 1  # were 2 and 2 with --check
    figures = {p.name for p in (out / "figures").glob("*.png")}
    assert figures == {"fig2_exp2.png", "replay_residual.png", "disturbance_exp2.png"}

    doc = json.loads((out / "metrics.json").read_text())
    assert "campaign" not in doc  # the second copy of every statistic and definition
    keys = [
        (c["experiment"], c["condition"], c["metric"], c["statistic"]) for c in doc["comparisons"]
    ]
    assert keys and len(keys) == len(set(keys))
    assert len(doc["metrics"]) == len((out / "metrics.csv").read_text().splitlines()) - 1
    # Per-run records hold what the rows do not (windows, counts), no statistic.
    assert [r["stem"] for r in doc["runs"]] == [log.name.removesuffix(".mcap") for log in LOGS]
    assert not any("metrics" in r or "mean" in r for r in doc["runs"])
    assert doc["drawn_runs"] == {
        "exp2/geo/nominal": "exp2_geo_nominal_run01",
        "exp2/indi/nominal": "exp2_indi_nominal_run01",
    }


def test_runs_not_drawn_are_read_once_and_never_replayed(
    counted: Counter[str], tmp_path: Path
) -> None:
    """Three runs of one case: the two not drawn cost their metrics' reads, nothing more."""
    from fahex_analysis.cli.sim import main as sim_main

    logs = tmp_path / "logs"
    flags = ["--controllers", "geo", "--conditions", "nominal", "--duration-scale", "0.2"]
    assert sim_main(["exp2", "--runs", "3", *flags, "--out", str(logs), "--quiet"]) == 0
    counted.clear()
    out = tmp_path / "report"
    common = ["--cache-dir", str(tmp_path / "cache"), "--quiet", "--no-pdf", "--jobs", "1"]
    assert report_main([str(logs), *common, "--out", str(out)]) == 0
    drawn = json.loads((out / "metrics.json").read_text())["drawn_runs"]["exp2/geo/nominal"]
    loads = {
        k.removeprefix("load ").removesuffix(".mcap"): v
        for k, v in counted.items()
        if k.startswith("load")
    }
    assert loads == {
        f"exp2_geo_nominal_run0{i}": 2 if f"exp2_geo_nominal_run0{i}" == drawn else 1
        for i in (1, 2, 3)
    }
    # One replay, of the drawn run: both replay figures show the one exp2 case.
    assert counted["replay"] == 1
    assert {p.name for p in (out / "figures").glob("*.png")} >= {
        "replay_residual.png",
        "disturbance_exp2.png",
    }


def test_worker_figure_inputs_equal_those_made_from_a_reload(tmp_path: Path) -> None:
    """The spooled figure inputs are what re-reading and replaying the log gives (bit-exact)."""
    cache = tmp_path / "cache"
    spool = tmp_path / "spool"
    spool.mkdir()
    ran, failures = pipeline.analyse_logs(LOGS, cache_dir=cache, figures=True, spool=spool)
    assert not failures and all(isinstance(a.figures, Path) for a in ran)  # spooled, not held
    again, _ = pipeline.analyse_logs(LOGS, cache_dir=cache)  # no figure inputs: logs reloaded
    assert all(a.figures is None for a in again)
    for worker, parent in zip(ran, again, strict=True):
        a = pipeline._figure_inputs(worker, True, cache, True, None, series=True)
        b = pipeline._figure_inputs(parent, True, cache, True, None, series=True)
        assert a.replayed and b.replayed and a.blocker is None and not a.errors and not b.errors
        assert a.series is not None and b.series is not None and a.series.run == worker.run
        for x, y in zip(a.series, b.series, strict=True):
            np.testing.assert_array_equal(x, y) if isinstance(x, np.ndarray) else None
        for name in ("logged", "recomputed", "wrench"):
            pd.testing.assert_frame_equal(getattr(a, name), getattr(b, name))
