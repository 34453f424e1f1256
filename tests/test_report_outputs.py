"""Report folder: metrics.csv/json, report.tex, index.html, report.pdf, atomic writing."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import stat
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.errors import ConfigError
from fahex_analysis.report import figures as figs
from fahex_analysis.report import golden, outputs
from fahex_analysis.report.definitions import METRICS_COLUMNS
from fahex_analysis.report.figures import RunSeries
from fahex_analysis.report.outputs import ExtraFigure, ReportOptions, write_report

NASTY = "run\\01_a%b&c$d#e{f}g~h^i<j>"


def tiny_series(case: tuple[str, str, str]) -> RunSeries:
    t = np.arange(0.0, 2.0, 0.02)
    z = np.zeros((t.size, 3))
    ref = z.copy()
    ref[t >= 0.5, 0] = 8.0
    att = ref * (1 - np.exp(-np.maximum(t - 0.5, 0) / 0.1))[:, None]
    return RunSeries(None, t, att, ref, ref - att, z + 0.01, t, np.full((t.size, 6), 600.0))


def no_pdf() -> ReportOptions:
    return ReportOptions(build_pdf=False, png_dpi=60)


def report_inputs() -> dict[str, object]:
    series = {c: tiny_series(c) for c in [("exp1", "geo", "nominal"), ("exp4", "indi", "50hz")]}
    t = np.arange(0.0, 1.0, 0.01)
    wrench = pd.DataFrame({"t": t, **{c: 0.0 * t for c in ("fx", "fy", "fz", "mx", "my", "mz")}})
    return {
        "metrics_df": golden.golden_metrics_frame(),
        "run_series_by_case": series,
        "windows_by_case": {("exp1", "geo", "nominal"): [("roll", 0.4, 1.5)]},
        "extra_figures": {
            "disturbance_exp2": ExtraFigure(figs.figure_disturbance(wrench), f"wrench {NASTY}")
        },
        "provenance": {"sources": [{"path": f"/logs/{NASTY}.mcap", "sha256": "ab" * 32}]},
    }


def test_report_folder_contents(tmp_path: Path) -> None:
    paths = write_report(tmp_path / "rep", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    root = tmp_path / "rep"
    assert paths.root == root
    assert sorted(p.name for p in root.iterdir()) == [
        ".fahex-report",
        "figures",
        "index.html",
        "metrics.csv",
        "metrics.json",
        "report.tex",
        "tables",
    ]
    assert [p.name for p in paths.tables] == [f"table{i}.tex" for i in range(1, 7)]
    assert sorted(p.name for p in (root / "figures").iterdir()) == sorted(
        f"{s}.{e}"
        for s in ("fig1_exp1", "fig4_exp4_50hz", "disturbance_exp2")
        for e in ("pdf", "png")
    )
    assert all(p.stat().st_size > 1000 for p in paths.figures)
    assert paths.report_pdf is None and paths.warnings == ()
    assert not list(tmp_path.glob(".rep.*"))  # no staging or backup left beside it


def test_metrics_csv_columns_order_and_round_trip(tmp_path: Path) -> None:
    df = golden.golden_metrics_frame()
    df.loc[0, "value"] = 0.1 + 0.2  # 0.30000000000000004 must survive exactly
    shuffled = df.sample(frac=1.0, random_state=1)
    outputs.write_metrics_csv(shuffled, tmp_path / "m.csv")
    with (tmp_path / "m.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == METRICS_COLUMNS
    assert len(rows) == len(df) + 1
    first = rows[1]
    assert first[:5] == ["exp1", "geo", "nominal", "dx", "mean"]
    assert first[5] == "0.30000000000000004" and float(first[5]) == 0.1 + 0.2
    back = pd.read_csv(tmp_path / "m.csv")
    merged = back.merge(df, on=list(METRICS_COLUMNS[:5]), suffixes=("_csv", ""))
    assert len(merged) == len(df)
    both = merged["value"].notna()
    assert (merged.loc[both, "value_csv"] == merged.loc[both, "value"]).all()  # bit-exact
    assert merged.loc[~both, "value_csv"].isna().all()  # NaN written as an empty field
    # canonical order regardless of input order: exp4 conditions 500hz ... 50hz as in the spec
    exp4 = [r[2] for r in rows[1:] if r[0] == "exp4" and r[1] == "geo"]
    assert list(dict.fromkeys(exp4)) == ["500hz", "250hz", "125hz", "62.5hz", "50hz"]
    outputs.write_metrics_csv(df, tmp_path / "again.csv")
    assert (tmp_path / "again.csv").read_bytes() == (tmp_path / "m.csv").read_bytes()


def test_metrics_json_has_definitions_counts_windows_provenance(tmp_path: Path) -> None:
    write_report(tmp_path / "rep", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    doc = json.loads((tmp_path / "rep" / "metrics.json").read_text(encoding="utf-8"))
    assert doc["schema"] == "fahex-metrics/1"
    assert doc["run_counts"]["exp5/geo/noise31"] == 9
    assert doc["run_counts"]["exp1/geo/nominal"] == 10
    assert doc["windows"]["exp1/geo/nominal"] == [
        {"label": "roll", "t_start_s": 0.4, "t_end_s": 1.5}
    ]
    key = ("indi", "noise15", "e_pos", "pooled_std")
    rec = next(
        m
        for m in doc["metrics"]
        if (m["controller"], m["condition"], m["metric"], m["statistic"]) == key
    )
    assert rec["value"] is None  # NaN -> null, never an invalid JSON token
    # Ids come from the metrics stage and point into docs/metrics.md (anchors checked by
    # test_docs_references).
    assert rec["definition"] == "docs/metrics.md#position-error"
    assert doc["definitions"]["metrics"]["e_lon"]["unit"] == "deg"
    assert doc["provenance"]["sources"][0]["path"] == f"/logs/{NASTY}.mcap"
    assert len(doc["metrics"]) == len(golden.golden_metrics_frame())


def test_log_strings_are_escaped_in_tex_and_html(tmp_path: Path) -> None:
    write_report(tmp_path / "rep", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    tex = (tmp_path / "rep" / "report.tex").read_text(encoding="utf-8")
    escaped = (
        r"run\textbackslash{}01\_a\%b\&c\$d\#e\{f\}g\textasciitilde{}h\textasciicircum{}i"
        r"\textless{}j\textgreater{}"
    )
    assert f"/logs/{escaped}.mcap" in tex
    assert f"wrench {escaped}" in tex
    assert NASTY not in tex
    html = (tmp_path / "rep" / "index.html").read_text(encoding="utf-8")
    assert "/logs/run\\01_a%b&amp;c$d#e{f}g~h^i&lt;j&gt;.mcap" in html
    assert "<j>" not in html
    assert '<img src="figures/fig1_exp1.png"' in html
    assert r"\input{tables/table1.tex}" in tex
    assert r"\includegraphics[width=7.16in]{figures/fig1_exp1.pdf}" in tex


def test_existing_report_is_replaced_and_foreign_folder_refused(tmp_path: Path) -> None:
    inputs = report_inputs()
    write_report(tmp_path / "rep", options=no_pdf(), **inputs)  # type: ignore[arg-type]
    (tmp_path / "rep" / "stale.txt").write_text("old")
    only_exp2 = pd.DataFrame(
        [("exp2", "geo", "nominal", "dx", "mean", 0.5, "m", 10, 100)], columns=list(METRICS_COLUMNS)
    )
    paths = write_report(tmp_path / "rep", metrics_df=only_exp2, options=no_pdf())
    assert [p.name for p in paths.tables] == ["table3.tex"]
    assert not (tmp_path / "rep" / "stale.txt").exists()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    with pytest.raises(ConfigError, match="not written by fahex-report"):
        write_report(foreign, metrics_df=only_exp2, options=no_pdf())
    assert (foreign / "thesis.tex").read_text() == "precious"
    with pytest.raises(ConfigError, match="figure name"):
        write_report(
            tmp_path / "x",
            metrics_df=only_exp2,
            options=no_pdf(),
            extra_figures={"../evil": inputs["extra_figures"]["disturbance_exp2"]},
        )  # type: ignore[index]


def test_failure_midway_leaves_no_folder_and_keeps_previous(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def boom(path: Path, text: str) -> Path:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(outputs, "write_index_html", boom)
    with pytest.raises(OSError, match="No space"):
        write_report(tmp_path / "rep", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    assert list(tmp_path.iterdir()) == []  # neither the folder nor a staging folder

    monkeypatch.undo()
    write_report(tmp_path / "rep", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    before = (tmp_path / "rep" / "metrics.csv").read_bytes()
    monkeypatch.setattr(outputs, "write_index_html", boom)
    with pytest.raises(OSError):
        write_report(
            tmp_path / "rep", metrics_df=golden.golden_metrics_frame().iloc[:3], options=no_pdf()
        )
    assert (tmp_path / "rep" / "metrics.csv").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_failed_latex_is_a_counted_warning_not_a_crash(tmp_path: Path) -> None:
    fake = tmp_path / "bin" / "fakelatex"
    fake.parent.mkdir()
    fake.write_text("#!/bin/sh\necho '! Undefined control sequence.' > report.log\nexit 1\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    df = golden.golden_metrics_frame()
    paths = write_report(tmp_path / "rep", metrics_df=df, options=ReportOptions(pdflatex=str(fake)))
    assert paths.report_pdf is None
    assert paths.warnings == (
        "pdflatex failed on report.tex (Undefined control sequence.); report.pdf not written",
    )
    assert (tmp_path / "rep" / "report.tex").exists()


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not on PATH")
def test_report_pdf_compiles_and_is_reproducible(tmp_path: Path) -> None:
    inputs = report_inputs()
    a = write_report(tmp_path / "a", **inputs)  # type: ignore[arg-type]
    assert a.warnings == ()
    assert a.report_pdf is not None and a.report_pdf.read_bytes()[:5] == b"%PDF-"
    assert a.report_pdf.stat().st_size > 20_000
    b = write_report(tmp_path / "b", **report_inputs())  # type: ignore[arg-type]
    assert b.report_pdf is not None
    assert a.report_pdf.read_bytes() == b.report_pdf.read_bytes()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked savers on Linux only")
def test_figures_saved_side_by_side_equal_serial_saves(tmp_path: Path) -> None:
    # fahex-report --jobs N saves the figures in N forked processes: the same files.
    serial = write_report(tmp_path / "serial", options=no_pdf(), **report_inputs())  # type: ignore[arg-type]
    options = dataclasses.replace(no_pdf(), figure_jobs=2)
    parallel = write_report(tmp_path / "parallel", options=options, **report_inputs())  # type: ignore[arg-type]
    assert [p.name for p in serial.figures] == [p.name for p in parallel.figures]
    assert len(serial.figures) >= 4
    for a, b in zip(serial.figures, parallel.figures, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked savers on Linux only")
def test_a_figure_that_cannot_be_drawn_fails_the_report_with_its_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Drawn in a forked saver, a figure's error still reaches the report, its type kept (the
    # CLI prints a FahexError as one line), and no report folder is left behind.
    from fahex_analysis.errors import EmptyWindowError
    from fahex_analysis.report import figures

    def empty(*_: object, **__: object) -> None:
        raise EmptyWindowError("exp4: no rows to plot")

    monkeypatch.setattr(figures, "figure_exp4", empty)
    options = dataclasses.replace(no_pdf(), figure_jobs=2)
    with pytest.raises(EmptyWindowError, match="no rows to plot"):
        write_report(tmp_path / "rep", options=options, **report_inputs())  # type: ignore[arg-type]
    assert not (tmp_path / "rep").exists()
