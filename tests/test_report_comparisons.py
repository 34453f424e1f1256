"""GEO vs INDI comparison table: rows, formats, significance marks, gaps, escaping, report."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.errors import ConfigError
from fahex_analysis.metrics.compare import COMPARE_COLUMNS, welch_interval
from fahex_analysis.report import golden
from fahex_analysis.report.comparisons import (
    build_comparison_table,
    format_p_value,
    render_comparison_html,
    render_comparison_tex,
    render_comparisons,
)
from fahex_analysis.report.outputs import ReportOptions, write_report
from fahex_analysis.report.tables import TableOptions

GOLDEN = Path(__file__).parent / "golden"
NAN = math.nan


def compare_row(
    experiment: str,
    condition: str,
    metric: str,
    geo: float,
    indi: float,
    ci: tuple[float, float],
    p: float,
    n: tuple[int, int] = (10, 10),
    statistic: str = "mean",
) -> dict[str, object]:
    return {
        "experiment": experiment,
        "condition": condition,
        "metric": metric,
        "statistic": statistic,
        "unit": "deg" if metric == "e_lon" else "m",
        "geo": geo,
        "indi": indi,
        "diff": indi - geo,
        "ci_low": ci[0],
        "ci_high": ci[1],
        "p_value": p,
        "boot_low": ci[0],
        "boot_high": ci[1],
        "n_geo": n[0],
        "n_indi": n[1],
        "confidence": 0.95,
    }


def frame(rows: list[dict[str, object]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=COMPARE_COLUMNS)


def body_rows(tex: str) -> list[list[str]]:
    """The data rows of a rendered table, split into cells (header row excluded)."""
    lines = [ln for ln in tex.splitlines() if ln.endswith(r"\\") and not ln.startswith("Case &")]
    return [ln.removesuffix(r" \\").split(" & ") for ln in lines]


def test_rows_formats_and_order() -> None:
    df = frame(
        [
            # given out of order and with rows the table must leave out
            compare_row("exp4", "50hz", "e_pos", 0.0123456, 0.0098765, (-0.0031, -0.0019), 0.00049),
            compare_row("exp1", "nominal", "e_pos", 0.05, 0.0512, (-0.002, 0.0044), 0.4321),
            compare_row("exp1", "nominal", "e_lon", 1.23456, 0.98765, (-0.3012, -0.1926), 0.0312),
            compare_row("exp1", "nominal", "e_lon", 3.0, 2.0, (-1.5, -0.5), 0.01, statistic="peak"),
            compare_row("exp1", "nominal", "dx", 0.1, 0.2, (0.05, 0.15), 0.01),
        ]
    )
    rows = body_rows(render_comparisons(df)["comparisons.tex"])
    assert rows == [
        [
            "exp1 nominal",
            r"$e_{\mathrm{lon}}$ [deg]",
            "1.23",
            "0.99",
            r"$\mathbf{-0.25}$",
            "$[-0.30, -0.19]$",
            "3e-2",
        ],
        ["", r"$\|e_p\|$ [m]", "0.0500", "0.0512", "$0.0012$", "$[-0.0020, 0.0044]$", "4e-1"],
        [
            "exp4 50hz",
            r"$\|e_p\|$ [m]",
            "0.0123",
            "0.0099",
            r"$\mathbf{-0.0025}$",
            "$[-0.0031, -0.0019]$",
            "5e-4",
        ],
    ]


def test_decimals_follow_table_options() -> None:
    df = frame([compare_row("exp1", "nominal", "e_lon", 1.23456, 0.98765, (-0.3, -0.2), 0.03)])
    opts = TableOptions(decimals_norm_deg=3)
    rows = body_rows(render_comparisons(df, opts)["comparisons.tex"])
    assert rows[0][2:6] == ["1.235", "0.988", r"$\mathbf{-0.247}$", "$[-0.300, -0.200]$"]


@pytest.mark.parametrize(
    ("p", "text"),
    [
        (0.0312, "3e-2"),
        (0.4567, "5e-1"),
        (0.96, "1e0"),
        (0.00016, "2e-4"),
        (1e-6, "1e-6"),
        (9.99e-7, "< 1e-6"),
        (0.0, "< 1e-6"),
        (NAN, "--"),
        (None, "--"),
    ],
)
def test_p_value_format(p: float | None, text: str) -> None:
    assert format_p_value(p) == text


def test_significant_rows_are_marked_and_straddling_ones_not() -> None:
    df = frame(
        [
            compare_row("exp1", "nominal", "e_lon", 1.0, 0.5, (-0.6, -0.4), 1e-8),  # below 0
            compare_row("exp1", "nominal", "e_pos", 0.01, 0.02, (0.004, 0.016), 0.002),  # above 0
            compare_row("exp1", "cf0.5", "e_lon", 1.0, 1.1, (-0.05, 0.25), 0.2),  # straddles
            compare_row("exp1", "cf0.5", "e_pos", 0.01, 0.011, (0.0, 0.002), 0.05),  # touches 0
        ]
    )
    table = build_comparison_table(df)
    assert table is not None
    assert [r.significant for r in table.rows] == [True, True, False, False]
    assert table.n_significant == 2
    rows = body_rows(render_comparison_tex(table))
    assert [r[4] for r in rows] == [
        r"$\mathbf{-0.50}$",
        r"$\mathbf{0.0100}$",
        "$0.10$",
        "$0.0010$",
    ]
    assert rows[0][6] == r"\textless{} 1e-6"
    tex = render_comparison_tex(table)
    assert "Bold: the interval excludes 0" in tex
    html = render_comparison_html(table)
    assert html.count('<tr class="significant">') == 2
    assert "<td><strong>-0.50</strong></td>" in html
    assert "<td>&lt; 1e-6</td>" in html


def test_fewer_than_two_runs_show_dashes_and_a_note() -> None:
    df = frame(
        [
            compare_row("exp5", "noise31", "e_lon", 0.9, 0.8, (NAN, NAN), NAN, n=(1, 10)),
            compare_row("exp5", "noise31", "e_pos", 0.0101, 0.0099, (NAN, NAN), NAN, n=(1, 10)),
        ]
    )
    table = build_comparison_table(df)
    assert table is not None
    assert table.n_missing == 2 and table.n_significant == 0
    tex = render_comparison_tex(table)
    assert body_rows(tex) == [
        ["exp5 noise31", r"$e_{\mathrm{lon}}$ [deg]", "0.90", "0.80", "$-0.10$", "--", "--"],
        ["", r"$\|e_p\|$ [m]", "0.0101", "0.0099", "$-0.0002$", "--", "--"],
    ]
    assert "1--10 runs per controller and case." in tex
    assert "--: fewer than 2 runs for a controller." in tex


def test_dashes_agree_with_the_metrics_stage() -> None:
    # The frame's NaN for one run comes from compare.welch_interval; pin that contract here.
    low, high, p = welch_interval(np.array([0.8, 0.7]), np.array([0.9]))
    assert math.isnan(low) and math.isnan(high) and math.isnan(p)


def test_condition_with_latex_specials_is_escaped() -> None:
    cond = r"we_ird&%$#{}~^\x"
    df = frame([compare_row("exp1", cond, "e_lon", 1.0, 0.9, (-0.2, 0.0), 0.06)])
    tex = render_comparisons(df)["comparisons.tex"]
    escaped = r"exp1 we\_ird\&\%\$\#\{\}\textasciitilde{}\textasciicircum{}\textbackslash{}x"
    assert body_rows(tex)[0][0] == escaped
    table = build_comparison_table(
        frame([compare_row("exp1", "<b>x</b>", "e_lon", 1.0, 0.9, (-0.2, 0.0), 0.06)])
    )
    assert table is not None
    html = render_comparison_html(table)
    assert "&lt;b&gt;x&lt;/b&gt;" in html and "<b>" not in html


def test_no_rows_means_no_table_and_bad_frames_raise() -> None:
    only_peak = frame(
        [compare_row("exp2", "nominal", "e_pos", 0.1, 0.2, (0.0, 0.2), 0.1, statistic="peak")]
    )
    assert build_comparison_table(only_peak) is None
    assert render_comparisons(only_peak) == {}
    with pytest.raises(ConfigError, match="lacks column"):
        build_comparison_table(frame([]).drop(columns=["ci_low"]))
    dup = frame([compare_row("exp1", "nominal", "e_lon", 1.0, 0.9, (-0.2, 0.0), 0.06)] * 2)
    with pytest.raises(ConfigError, match=r"repeated keys, e\.g\. exp1/nominal/e_lon/mean"):
        build_comparison_table(dup)
    mixed = frame(
        [
            compare_row("exp1", "nominal", "e_lon", 1.0, 0.9, (-0.2, 0.0), 0.06),
            {
                **compare_row("exp1", "nominal", "e_pos", 1.0, 0.9, (-0.2, 0.0), 0.06),
                "confidence": 0.9,
            },
        ]
    )
    with pytest.raises(ConfigError, match="one confidence level"):
        build_comparison_table(mixed)


def test_confidence_level_is_stated_from_the_frame() -> None:
    row = {
        **compare_row("exp1", "nominal", "e_lon", 1.0, 0.9, (-0.2, 0.0), 0.06),
        "confidence": 0.9,
    }
    tex = render_comparisons(frame([row]))["comparisons.tex"]
    assert r"& 90\,\% CI (Welch) &" in tex and r"90\,\% Welch $t$ interval" in tex


def test_matches_golden_file() -> None:
    rendered = golden.rendered_golden()["comparisons.tex"]
    assert (GOLDEN / "comparisons.tex").read_text(encoding="utf-8") == rendered, (
        "comparisons.tex differs from tests/golden; if intended run "
        "`python -m fahex_analysis.report.golden --update` and review the diff"
    )
    rows = body_rows(rendered)
    # golden exp1 nominal e_lon: 0.61234 − 1.23456 = −0.62222, p = 3.2e-9
    assert rows[0] == [
        "exp1 nominal",
        r"$e_{\mathrm{lon}}$ [deg]",
        "1.23",
        "0.61",
        r"$\mathbf{-0.62}$",
        "$[-0.70, -0.54]$",
        r"\textless{} 1e-6",
    ]
    # peak and dx rows of the golden frame are left out; exp2 has only those -> absent
    assert len(rows) == 8 and not any(r[0].startswith("exp2") for r in rows)


def _compile(tmp_path: Path, body: str) -> subprocess.CompletedProcess[bytes]:
    doc = (
        "\\documentclass{article}\n\\usepackage{booktabs}\n\\usepackage{amsmath}\n"
        "\\begin{document}\n" + body + "\n\\end{document}\n"
    )
    (tmp_path / "doc.tex").write_text(doc, encoding="utf-8")
    return subprocess.run(
        ["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "doc.tex"],
        cwd=tmp_path,
        capture_output=True,
        timeout=120,
        check=False,
    )


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not on PATH")
def test_golden_and_escaped_tables_compile_with_pdflatex(tmp_path: Path) -> None:
    nasty = frame(
        [compare_row("exp1", r"a_b&%$#{}~^\<>|", "e_pos", 0.01, 0.02, (0.001, 0.019), 1e-9)]
    )
    body = (GOLDEN / "comparisons.tex").read_text(encoding="utf-8") + render_comparisons(nasty)[
        "comparisons.tex"
    ]
    proc = _compile(tmp_path, body)
    assert proc.returncode == 0, proc.stdout.decode(errors="replace")[-2000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 1000


def test_write_report_writes_inputs_and_shows_the_comparisons(tmp_path: Path) -> None:
    opts = ReportOptions(build_pdf=shutil.which("pdflatex") is not None, png_dpi=60)
    paths = write_report(
        tmp_path / "rep",
        metrics_df=golden.golden_metrics_frame(),
        comparisons_df=golden.golden_compare_frame(),
        options=opts,
    )
    table = tmp_path / "rep" / "tables" / "comparisons.tex"
    assert table.read_text(encoding="utf-8") == (GOLDEN / "comparisons.tex").read_text("utf-8")
    assert [p.name for p in paths.tables][-1] == "comparisons.tex"
    assert len(paths.tables) == 7
    tex = paths.report_tex.read_text(encoding="utf-8")
    section = tex.index(r"\section*{GEO vs INDI: run-level differences}")
    assert (
        tex.index(r"\input{tables/comparisons.tex}")
        > section
        > tex.index(r"\input{tables/table6.tex}")
    )
    html = paths.index_html.read_text(encoding="utf-8")
    assert "<h2>GEO vs INDI: run-level differences</h2>" in html
    assert '<table class="metrics" id="comparisons">' in html
    assert "<td><strong>-0.62</strong></td>" in html
    if opts.build_pdf:
        assert paths.warnings == ()
        assert paths.report_pdf is not None and paths.report_pdf.stat().st_size > 1000


def test_write_report_without_comparisons_is_unchanged(tmp_path: Path) -> None:
    paths = write_report(
        tmp_path / "rep",
        metrics_df=golden.golden_metrics_frame(),
        options=ReportOptions(build_pdf=False, png_dpi=60),
    )
    assert not (tmp_path / "rep" / "tables" / "comparisons.tex").exists()
    assert "GEO vs INDI" not in paths.report_tex.read_text(encoding="utf-8")
    assert 'id="comparisons"' not in paths.index_html.read_text(encoding="utf-8")


def test_bad_comparison_frame_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="comparison frame lacks column"):
        write_report(
            tmp_path / "rep",
            metrics_df=golden.golden_metrics_frame(),
            comparisons_df=pd.DataFrame({"experiment": ["exp1"]}),
            options=ReportOptions(build_pdf=False),
        )
    assert not (tmp_path / "rep").exists()
    assert list(tmp_path.iterdir()) == []
