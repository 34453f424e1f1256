"""The per-log work runs through one helper on any Executor (issue 10, deliverable 6).

``fahex_analysis.executor.per_log`` maps the work on a ``concurrent.futures.Executor`` in the
order given; ``--scheduler ADDRESS`` puts it on a Dask distributed cluster (the optional
``dask`` extra), tested here on a ``LocalCluster`` of two worker processes: the same
metrics.csv as ``--jobs 2``. Without dask, ``--scheduler`` fails with one line.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from fahex_analysis import executor as executor_module
from fahex_analysis.cli.ingest import main as ingest_main
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.executor import DaskMissingError, open_executor, per_log

SAMPLES = Path(__file__).resolve().parents[1] / "data" / "samples"
LOGS = sorted(SAMPLES.glob("exp2_*_nominal_run01.mcap"))


def _square(x: int) -> int:
    return x * x


def test_per_log_keeps_the_order_on_any_executor() -> None:
    items = list(range(20))
    here = list(per_log(_square, items, None))
    with ThreadPoolExecutor(max_workers=3) as pool:
        assert list(per_log(_square, items, pool)) == here == [x * x for x in items]
    with open_executor(1) as none:
        assert none is None


def test_scheduler_without_dask_is_one_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    real = importlib.import_module

    def no_dask(name: str, *args: Any) -> Any:
        if name.startswith("dask"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args)

    monkeypatch.setattr(executor_module.importlib, "import_module", no_dask)
    missing = r"--scheduler tcp://x:1: dask.distributed is not"
    with pytest.raises(DaskMissingError, match=missing), open_executor(2, "tcp://x:1"):
        pass
    args = [str(LOGS[0]), "--scheduler", "tcp://x:1", "--quiet", "--no-cache"]
    assert report_main([*args, "--out", str(tmp_path / "r"), "--no-pdf"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fahex-report: --scheduler tcp://x:1: dask.distributed is not installed")
    assert len(err.splitlines()) == 1 and "pip install" in err
    assert ingest_main([*args[:3], "--no-cache", "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("fahex-ingest: --scheduler tcp://x:1: dask.distributed is not installed")


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(
        n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None
    ) as local:
        yield str(local.scheduler_address)


def test_scheduler_gives_the_numbers_of_jobs_2(cluster: str, tmp_path: Path) -> None:
    """Fast: the numbers only (no report drawn), recorded by --write-expected, are the same."""
    logs = [str(p) for p in LOGS]
    common = [*logs, "--quiet", "--no-report", "--no-cache"]
    pool, dask = tmp_path / "pool.json", tmp_path / "dask.json"
    assert report_main([*common, "--jobs", "2", "--write-expected", str(pool)]) == 0
    assert report_main([*common, "--scheduler", cluster, "--write-expected", str(dask)]) == 0
    assert dask.read_bytes() == pool.read_bytes()


@pytest.mark.slow  # ~45 s on 2 shared cores: two reports drawn, an ingest on the cluster
def test_scheduler_gives_the_metrics_csv_of_jobs_2(cluster: str, tmp_path: Path) -> None:
    logs = [str(p) for p in LOGS]
    common = ["--quiet", "--no-pdf", "--cache-dir", str(tmp_path / "cache")]
    assert report_main([*logs, *common, "--out", str(tmp_path / "pool"), "--jobs", "2"]) == 0
    # --no-cache: the cluster's workers ingest the logs themselves.
    dask_args = [*logs, *common, "--no-cache", "--out", str(tmp_path / "dask")]
    assert report_main([*dask_args, "--scheduler", cluster]) == 0
    for name in ("metrics.csv", "figures/fig2_exp2.png", "figures/disturbance_exp2.png"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "pool" / name).read_bytes()

    tables = tmp_path / "tables"
    assert ingest_main([*logs, "--out", str(tables), "--no-cache", "--scheduler", cluster]) == 0
    assert sorted(p.name for p in tables.iterdir()) == [p.stem for p in LOGS]
