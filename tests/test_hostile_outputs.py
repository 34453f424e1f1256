"""Hostile output conditions: kills mid-swap, stale staging, locks, write errors, pdflatex, cache.

Each test builds its inputs in ``tmp_path`` with the project's own writers; the CLI tests patch
the analysis out (``cli.report.analyse_logs`` / ``build_report``) so they take seconds.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import stat
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli import ingest as ingest_cli
from fahex_analysis.cli import report as report_cli
from fahex_analysis.errors import FahexError
from fahex_analysis.flightlog import TABLE_COLUMNS, RunId
from fahex_analysis.report import golden
from fahex_analysis.report.outputs import ReportOptions, write_report
from fahex_analysis.report.pipeline import ReportBuild

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap"
HASHES = {"exp1_geo_nominal_run01.mcap": "ab" * 32}


def _no_pdf() -> ReportOptions:
    return ReportOptions(build_pdf=False, png_dpi=40)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _tiny_report(out: Path, df: pd.DataFrame | None = None) -> None:
    write_report(out, metrics_df=golden.golden_metrics_frame() if df is None else df,
                 options=_no_pdf())  # fmt: skip


# --- staging and the swap -----------------------------------------------------------------------


def test_stale_staging_of_dead_runs_is_removed(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    _tiny_report(out)
    dead = _dead_pid()
    stale = tmp_path / f".rep.tmp-{dead}-abc123"
    stale.mkdir()
    (stale / "metrics.csv").write_text("half")
    alive = tmp_path / f".rep.tmp-{os.getppid()}-live01"  # a live process's work: kept
    alive.mkdir()
    _tiny_report(out)
    assert not stale.exists()
    assert alive.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [alive.name, "rep"]


def test_kill_between_the_two_renames_gets_the_report_back(tmp_path: Path) -> None:
    from fahex_analysis.atomic import clean_stale

    out = tmp_path / "rep"
    _tiny_report(out)
    before = (out / "metrics.csv").read_bytes()
    # What a kill -9 between "move the old one aside" and "move the new one in" leaves.
    aside = tmp_path / f".rep.old-{_dead_pid()}-x1y2z3"
    os.replace(out, aside)
    clean_stale(out)
    assert (out / "metrics.csv").read_bytes() == before
    assert not aside.exists()


def test_swap_exchanges_in_one_step(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fahex_analysis import atomic

    out = tmp_path / "rep"
    _tiny_report(out)
    renames: list[tuple[str, str]] = []
    real = os.replace

    def spy(a: Any, b: Any) -> None:
        renames.append((Path(a).name, Path(b).name))
        real(a, b)

    monkeypatch.setattr(atomic.os, "replace", spy)
    _tiny_report(out, golden.golden_metrics_frame().iloc[:5])
    # renameat2(RENAME_EXCHANGE): no moment without --out, so no two-rename dance
    assert renames == []
    assert len((out / "metrics.csv").read_text().splitlines()) == 6


# --- the lock -----------------------------------------------------------------------------------


def _fake_pipeline(monkeypatch: pytest.MonkeyPatch, df: pd.DataFrame) -> list[str]:
    """Patch the analysis out of ``fahex-report``: every log yields ``df``'s numbers."""
    calls: list[str] = []
    run = RunId("exp1", "geo", "nominal", 1)

    def analyse_logs(logs: list[Path], **_: Any) -> tuple[list[Any], list[Any]]:
        calls.append("analyse")
        return [SimpleNamespace(run=run)], []

    def build_report(analyses: Any, out: Path | None, **kw: Any) -> ReportBuild:
        calls.append(f"build {out is not None}")
        paths = None
        if out is not None:
            paths = write_report(out, metrics_df=df, options=_no_pdf(),
                                 before_swap=kw.get("before_swap"))  # fmt: skip
        return ReportBuild(paths, df, None, dict(HASHES), [])  # type: ignore[arg-type]

    from fahex_analysis.report import pipeline

    for module in (pipeline, report_cli):  # the CLI imports them lazily, or at the top
        monkeypatch.setattr(module, "analyse_logs", analyse_logs, raising=False)
        monkeypatch.setattr(module, "build_report", build_report, raising=False)
    return calls


def test_second_run_on_one_out_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from fahex_analysis.atomic import output_lock

    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    log.write_bytes(b"x")
    calls = _fake_pipeline(monkeypatch, golden.golden_metrics_frame())
    out = tmp_path / "rep"
    with output_lock(out.absolute()):  # a first fahex-report still writing
        rc = report_cli.main([str(log), "--out", str(out), "--quiet", "--no-pdf"])
    err = capsys.readouterr().err
    assert rc == 2 and calls == []
    assert "another fahex-report run is writing this folder" in err
    assert len(err.strip().splitlines()) == 1
    assert report_cli.main([str(log), "--out", str(out), "--quiet", "--no-pdf"]) == 0


# --- a non-zero exit never replaces a report ----------------------------------------------------


def test_check_drift_keeps_previous_report_and_expected(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from fahex_analysis.report.expected import write_expected

    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    log.write_bytes(b"x")
    good = golden.golden_metrics_frame()
    out, expected, new_expected = tmp_path / "rep", tmp_path / "ci.json", tmp_path / "new.json"
    write_expected(good, expected, tool_version="0.1.0", log_hashes=HASHES)
    _fake_pipeline(monkeypatch, good)
    assert report_cli.main([str(log), "--out", str(out), "--quiet", "--no-pdf"]) == 0
    before = (out / "metrics.csv").read_bytes()

    drifted = good.copy()
    drifted.loc[0, "value"] = float(drifted.loc[0, "value"]) * 2 + 1.0
    _fake_pipeline(monkeypatch, drifted)
    argv = [str(log), "--out", str(out), "--quiet", "--no-pdf", "--check", str(expected)]
    rc = report_cli.main([*argv, "--write-expected", str(new_expected)])
    assert rc == 1
    assert "check FAILED" in capsys.readouterr().err
    assert (out / "metrics.csv").read_bytes() == before
    assert not new_expected.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".rep.tmp")) == []


# --- write errors -------------------------------------------------------------------------------

_WRITE_UNDER_LIMIT = textwrap.dedent(
    """
    import resource, sys
    from pathlib import Path
    from fahex_analysis.errors import FahexError
    from fahex_analysis.report import golden
    from fahex_analysis.report.outputs import ReportOptions, write_report
    resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.RLIM_INFINITY))
    try:
        write_report(Path(sys.argv[1]), metrics_df=golden.golden_metrics_frame(),
                     options=ReportOptions(build_pdf=False, png_dpi=40))
    except FahexError as exc:
        print(f"one line: {exc}", file=sys.stderr)
        sys.exit(2)
    """
)


def test_file_size_limit_is_one_line_and_keeps_previous(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    _tiny_report(out, golden.golden_metrics_frame().iloc[:3])
    before = (out / "metrics.csv").read_bytes()
    # Python ignores SIGXFSZ, so passing `ulimit -f` gives EFBIG on write().
    proc = subprocess.run([sys.executable, "-c", _WRITE_UNDER_LIMIT, str(out)],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith("one line: ") and len(proc.stderr.strip().splitlines()) == 1
    assert "file size limit" in proc.stderr
    assert (out / "metrics.csv").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_disk_full_while_writing_is_an_output_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fahex_analysis.report import outputs

    def full(path: Path, text: str) -> Path:
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(outputs, "write_index_html", full)
    with pytest.raises(FahexError, match=r"index\.html: .*disk full") as info:
        _tiny_report(tmp_path / "rep")
    assert "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_ingest_out_is_a_file_or_unwritable_cache(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    _tiny_log(log)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert ingest_cli.main([str(log), "--out", str(blocker), "--allow-missing"]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and len(err.strip().splitlines()) == 1
    # The cache is optional: a cache folder that cannot be created costs a warning.
    out = tmp_path / "out"
    rc = ingest_cli.main(
        [str(log), "--out", str(out), "--allow-missing", "--cache-dir", str(blocker / "c")]
    )
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "continuing without the ingest cache" in captured.err
    assert (out / "exp1_geo_nominal_run01" / "imu.parquet").is_file()


def test_ingest_under_file_size_limit_is_one_line(tmp_path: Path) -> None:
    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    _tiny_log(log, n=20_000)
    out = tmp_path / "out"

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))

    proc = subprocess.run(
        [sys.executable, "-m", "fahex_analysis.cli.ingest", str(log), "--out", str(out),
         "--allow-missing", "--no-cache"],
        capture_output=True, text=True, timeout=300, preexec_fn=limit,
    )  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "file size limit" in proc.stderr
    assert not (out / "exp1_geo_nominal_run01").exists()


def test_replay_out_is_a_file_fails_before_reading(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fahex_analysis.cli import replay as replay_cli

    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    log.write_bytes(b"not read")
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert replay_cli.main([str(log), "--out", str(blocker)]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and len(err.strip().splitlines()) == 1


# --- pdflatex -----------------------------------------------------------------------------------


def test_pdflatex_runs_without_shell_escape_and_paranoid_file_access(tmp_path: Path) -> None:
    record = tmp_path / "record.txt"
    fake = tmp_path / "bin" / "fakelatex"
    fake.parent.mkdir()
    fake.write_text(
        "#!/bin/sh\n"
        f'echo "$* openin=$openin_any openout=$openout_any" >> {record}\n'
        "echo '! stop.' > report.log\nexit 1\n"
    )
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    write_report(tmp_path / "rep", metrics_df=golden.golden_metrics_frame(),
                 options=ReportOptions(pdflatex=str(fake), png_dpi=40))  # fmt: skip
    line = record.read_text()
    assert "-no-shell-escape" in line.split()
    assert "openin=p" in line and "openout=p" in line


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not on PATH")
def test_emoji_in_a_log_name_does_not_cost_the_pdf(tmp_path: Path) -> None:
    paths = write_report(
        tmp_path / "rep",
        metrics_df=golden.golden_metrics_frame().iloc[:4],
        provenance={"log_hashes": {"🚀_flight_日本.mcap": "ab" * 32}, "note": "café ✓"},
        options=ReportOptions(png_dpi=40),
    )
    assert paths.warnings == ()
    assert paths.report_pdf is not None
    assert "🚀_flight" in (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")


# --- damaged cache entries ----------------------------------------------------------------------


def _tiny_log(path: Path, n: int = 400) -> None:
    from fahex_analysis.logformat.mcap_writer import write_run_mcap

    t = np.arange(n) / 500.0
    imu = pd.DataFrame({"t": t, **{c: np.zeros(n) for c in TABLE_COLUMNS["imu"][1:]}})
    imu["az"] = 9.81
    write_run_mcap(path, {"imu": imu}, run=None, metadata={}, start_ns=10**18)


def _damage(entry: Path, how: str) -> None:
    meta_path = entry / "provenance.json"
    meta = json.loads(meta_path.read_text())
    if how == "provenance-shape":
        meta["provenance"]["warnings"] = 5
    elif how == "tables-shape":
        meta["tables"] = {"imu": 1}
    elif how == "not-an-object":
        meta = [meta]
    elif how == "other-columns":
        pd.DataFrame({"t": [0.0], "bogus": [1.0]}).to_parquet(entry / "imu.parquet")
    meta_path.write_text(json.dumps(meta))


@pytest.mark.parametrize("how", ["provenance-shape", "tables-shape", "not-an-object",
                                 "other-columns"])  # fmt: skip
def test_damaged_cache_entry_is_rebuilt_with_a_warning(tmp_path: Path, how: str) -> None:
    from fahex_analysis.ingest.load import load_flightlog

    log, cache = tmp_path / "exp1_geo_nominal_run01.mcap", tmp_path / "cache"
    _tiny_log(log)
    first = load_flightlog(log, cache_dir=cache, required=())
    # The cache's entries, not its memo of input hashes (ingest.load.DIGEST_MEMO).
    (entry,) = [p for p in cache.iterdir() if p.is_dir() and p.name != "digests"]
    _damage(entry, how)
    again = load_flightlog(log, cache_dir=cache, required=())
    assert any("damaged cache entry rebuilt" in w for w in again.provenance.warnings)
    assert list(again.tables["imu"].columns) == list(first.tables["imu"].columns)
    again.provenance.warn("usable")  # warnings is a list again, not the damaged 5
    third = load_flightlog(log, cache_dir=cache, required=())  # the rebuilt entry is sound
    assert not any("damaged" in w for w in third.provenance.warnings)
