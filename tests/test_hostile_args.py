"""Every argument and file is checked before any work: one line, exit 2, in seconds.

The analysis (``fahex-report``) is patched to fail the test if it starts; the other commands get
inputs they would take long to read, or none at all.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from fahex_analysis.cli import ingest as ingest_cli
from fahex_analysis.cli import replay as replay_cli
from fahex_analysis.cli import report as report_cli
from fahex_analysis.cli import sim as sim_cli
from fahex_analysis.errors import CheckError
from fahex_analysis.report import golden
from fahex_analysis.report.expected import check_expected, read_expected, write_expected

HASHES = {"exp1_geo_nominal_run01.mcap": "ab" * 32}


@pytest.fixture
def no_analysis(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if fahex-report gets as far as analysing a log."""
    from fahex_analysis.report import pipeline

    def analyse_logs(*_: Any, **__: Any) -> Any:
        raise AssertionError("the analysis started before the arguments were checked")

    for module in (pipeline, report_cli):
        monkeypatch.setattr(module, "analyse_logs", analyse_logs, raising=False)


@pytest.fixture
def log(tmp_path: Path) -> Path:
    path = tmp_path / "exp1_geo_nominal_run01.mcap"
    path.write_bytes(b"never read")
    return path


def _expected(tmp_path: Path, edit: Any = None, text: str | None = None) -> Path:
    path = write_expected(golden.golden_metrics_frame(), tmp_path / "ci.json",
                          tool_version="0.1.0", log_hashes=HASHES)  # fmt: skip
    if text is not None:
        path.write_text(text)
    elif edit is not None:
        doc = json.loads(path.read_text())
        edit(doc)
        path.write_text(json.dumps(doc))
    return path


def _one_line(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    return err


def _set(path: list[Any], value: object) -> Any:
    def edit(doc: dict[str, Any]) -> None:
        target: Any = doc
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (_set(["metrics", 3, "value"], "0.5"), "metrics[3].value must be a number or null"),
        (_set(["metrics", 0, "n_runs"], 2.5), "metrics[0].n_runs must be a non-negative integer"),
        (_set(["metrics", 1, "metric"], 7), "metrics[1].metric must be a string"),
        (_set(["metrics", 2], "row"), "metrics[2] must be an object"),
        (_set(["logs", "sha256", "a.mcap"], 5), "must be a 64-digit hex sha256"),
        (_set(["tool_version"], 1), "'tool_version' must be a string"),
    ],
)
def test_check_file_with_wrong_types_is_one_line_before_any_work(
    tmp_path: Path, log: Path, no_analysis: None, capsys: pytest.CaptureFixture[str],
    edit: Any, needle: str,
) -> None:  # fmt: skip
    path = _expected(tmp_path, edit)
    rc = report_cli.main([str(log), "--check", str(path), "--no-report", "--quiet"])
    assert rc == 2
    _one_line(capsys, str(path), needle)


def test_check_file_with_duplicate_keys_or_rows_is_refused(tmp_path: Path) -> None:
    path = _expected(tmp_path)
    text = path.read_text()
    dup = tmp_path / "dup.json"
    dup.write_text(text.replace('"schema": ', '"tool_version": "9", "schema": ', 1))
    with pytest.raises(CheckError, match="duplicate key 'tool_version'"):
        read_expected(dup)
    doc = json.loads(text)
    doc["metrics"].append(dict(doc["metrics"][0]))
    rows = tmp_path / "rows.json"
    rows.write_text(json.dumps(doc))
    with pytest.raises(CheckError, match=r"metrics\[\d+\] repeats exp"):
        read_expected(rows)


def test_check_file_of_another_version_is_compared_with_a_warning(
    tmp_path: Path, log: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    import fahex_analysis

    path = _expected(tmp_path, _set(["tool_version"], "0.0.1"))
    monkeypatch.setattr(fahex_analysis, "__version__", "9.9.9")
    from fahex_analysis.report import pipeline

    def stop(*_: Any, **__: Any) -> Any:
        raise KeyboardInterrupt  # the warning is printed before the analysis starts

    for module in (pipeline, report_cli):
        monkeypatch.setattr(module, "analyse_logs", stop, raising=False)
    assert report_cli.main([str(log), "--check", str(path), "--no-report", "--quiet"]) == 130
    err = capsys.readouterr().err
    assert "recorded by fahex-analysis 0.0.1, this is 9.9.9; comparing anyway" in err
    result = check_expected(golden.golden_metrics_frame(), path, log_hashes=HASHES)
    assert result.ok and result.expected_tool_version == "0.0.1"


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--jobs", "0"], "--jobs must be ≥ 1"),
        (["--rtol", "-1"], "--rtol must be a finite number"),
        (["--atol", "nan"], "--atol must be a finite number"),
        (["--rtol", "inf"], "--rtol must be a finite number"),
    ],
)
def test_report_numeric_options(
    log: Path, no_analysis: None, capsys: pytest.CaptureFixture[str], extra: list[str],
    needle: str,
) -> None:  # fmt: skip
    assert report_cli.main([str(log), "--no-report", "--quiet", *extra]) == 2
    _one_line(capsys, needle)


def test_report_out_and_write_expected_locations(
    tmp_path: Path, log: Path, no_analysis: None, capsys: pytest.CaptureFixture[str]
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert report_cli.main([str(log), "--out", str(blocker), "--quiet"]) == 2
    _one_line(capsys, "exists and is not a folder")
    assert report_cli.main([str(log), "--out", str(blocker / "sub"), "--quiet"]) == 2
    _one_line(capsys, "is not a folder")
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter.tex").write_text("precious")
    assert report_cli.main([str(log), "--out", str(foreign), "--quiet"]) == 2
    _one_line(capsys, "not written by fahex-report")
    argv = [str(log), "--no-report", "--quiet", "--write-expected", str(tmp_path)]
    assert report_cli.main(argv) == 2
    _one_line(capsys, "is a folder")


def test_fifo_and_dangling_inputs_are_refused_at_argument_time(
    tmp_path: Path, no_analysis: None, capsys: pytest.CaptureFixture[str]
) -> None:
    fifo = tmp_path / "exp1_geo_nominal_run01.mcap"
    os.mkfifo(fifo)
    out = tmp_path / "out"
    assert report_cli.main([str(fifo), "--out", str(out), "--quiet"]) == 2
    _one_line(capsys, "FIFO")
    assert ingest_cli.main([str(fifo), "--out", str(out)]) == 2
    _one_line(capsys, "FIFO")
    assert replay_cli.main([str(fifo), "--out", str(out)]) == 2
    _one_line(capsys, "FIFO")
    link = tmp_path / "gone.mcap"
    link.symlink_to(tmp_path / "nowhere.mcap")
    assert ingest_cli.main([str(link), "--out", str(out)]) == 2
    _one_line(capsys, "dangling symbolic link")
    assert not out.exists()


def test_ingest_topic_map_must_be_a_file(
    tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = ingest_cli.main([str(log), "--out", str(tmp_path / "o"), "--topic-map", str(tmp_path)])
    assert rc == 2
    _one_line(capsys, "--topic-map", "is a folder")
    assert ingest_cli.main([str(log), "--out", str(tmp_path / "o"), "--jobs", "0"]) == 2
    _one_line(capsys, "--jobs must be ≥ 1")


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--rate", "1e9"], "--rate must be a finite number in [1, 2000] Hz"),
        (["--rate", "0"], "--rate must be"),
        (["--rate", "nan"], "--rate must be"),
        (["--cf-scale", "-1"], "--cf-scale must be"),
        (["--cf-scale", "inf"], "--cf-scale must be"),
    ],
)
def test_replay_options_are_bounded(
    tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needle: str
) -> None:
    assert replay_cli.main([str(log), "--out", str(tmp_path / "o"), *extra]) == 2
    _one_line(capsys, needle)


def test_replay_mcap_path_is_checked_first(
    tmp_path: Path, log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = replay_cli.main([str(log), "--out", str(tmp_path / "o"), "--controller", "geo",
                          "--mcap", str(tmp_path)])  # fmt: skip
    assert rc == 2
    _one_line(capsys, "is a folder")


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--duration-scale", "nan"], "--duration-scale must be"),
        (["--duration-scale", "0"], "--duration-scale must be"),
        (["--jobs", "0"], "--jobs must be ≥ 1"),
    ],
)
def test_sim_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needle: str
) -> None:
    assert sim_cli.main(["exp1", "--runs", "1", "--out", str(tmp_path / "o"), *extra]) == 2
    _one_line(capsys, needle)


def test_sim_out_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "f"
    blocker.write_text("")
    assert sim_cli.main(["exp1", "--runs", "1", "--out", str(blocker), "--quiet"]) == 2
    _one_line(capsys, "exists and is not a folder")
