"""Report tables: golden files, layout, number formats, gaps, escaping, pdflatex compilation."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from fahex_analysis.errors import ConfigError
from fahex_analysis.report import golden
from fahex_analysis.report.definitions import METRICS_COLUMNS
from fahex_analysis.report.tables import (
    TableOptions,
    build_tables,
    latex_escape,
    render_table_html,
    render_tables,
)

GOLDEN = Path(__file__).parent / "golden"
TABLES = [f"table{i}.tex" for i in range(1, 7)]


def frame(rows: list[tuple[object, ...]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=list(METRICS_COLUMNS))


@pytest.mark.parametrize("name", TABLES)
def test_table_matches_golden_file(name: str) -> None:
    rendered = golden.rendered_golden()
    assert (GOLDEN / name).read_text(encoding="utf-8") == rendered[name], (
        f"{name} differs from tests/golden; if intended run "
        "`python -m fahex_analysis.report.golden --update` and review the diff"
    )


def test_golden_check_command_reports_current_and_stale(tmp_path: Path) -> None:
    assert golden.main(["--dir", str(GOLDEN)]) == 0
    golden.update(tmp_path)
    (tmp_path / "table3.tex").write_text("old\n", encoding="utf-8")
    assert golden.stale_files(tmp_path) == ["table3.tex"]
    assert golden.main(["--dir", str(tmp_path)]) == 1


def test_golden_table1_has_paper_layout_and_formats() -> None:
    text = (GOLDEN / "table1.tex").read_text(encoding="utf-8")
    header = r"Metric & GEO & INDI & GEO ($0.5\times c_f$) & INDI ($0.5\times c_f$) \\"
    assert header in text
    body = [ln for ln in text.splitlines() if ln.endswith(r"\\") and ln != header]
    assert [ln.split(" & ")[0] for ln in body] == [
        r"$|\Delta x|$ mean [m]",
        r"$|\Delta y|$ mean [m]",
        r"$|\Delta z|$ mean [m]",
        r"$|\Delta x|$ peak [m]",
        r"$|\Delta y|$ peak [m]",
        r"$|\Delta z|$ peak [m]",
        r"$|e_\phi|$ mean [deg]",
        r"$|e_\theta|$ mean [deg]",
        r"$|e_\psi|$ mean [deg]",
        "Roll rise time [s]",
    ]
    # golden value of (exp1, geo, nominal, dx, mean) is 0.1 + 0.0131 = 0.1131 -> 2 decimals
    assert body[0] == r"$|\Delta x|$ mean [m] & 0.11 & 0.13 & 0.12 & 0.13 \\"
    # INDI cf0.5 rise time was left out of the golden frame -> a marked gap
    assert body[-1] == r"Roll rise time [s] & 0.12 & 0.13 & 0.13 & -- \\"
    assert "--: not available." in text
    assert "10 runs per case." in text


def test_norm_tables_use_pooled_mean_pm_std_with_4_decimals_for_position() -> None:
    df = frame(
        [
            ("exp4", "indi", "50hz", "e_lon", "pooled_mean", 1.23456, "deg", 10, 25000),
            ("exp4", "indi", "50hz", "e_lon", "pooled_std", 0.5, "deg", 10, 25000),
            ("exp4", "indi", "50hz", "e_pos", "pooled_mean", 0.0123456, "m", 10, 25000),
            ("exp4", "indi", "50hz", "e_pos", "pooled_std", 0.00444, "m", 10, 25000),
            ("exp4", "indi", "50hz", "e_pos", "run_mean", 0.02, "m", 10, 25000),
            ("exp4", "indi", "50hz", "e_pos", "run_std", 0.001, "m", 10, 25000),
        ]
    )
    text = render_tables(df)["table5.tex"]
    assert r"50 & $1.23 \pm 0.50$ & $0.0123 \pm 0.0044$ & -- & -- \\" in text
    run = render_tables(df, TableOptions(spread="run", decimals_norm_m=3))["table5.tex"]
    assert r"50 & -- & $0.020 \pm 0.001$ & -- & -- \\" in run
    assert "per-run means across the runs" in run
    assert r"125 & -- & -- & -- & -- \\" in text


def test_only_tables_of_present_experiments_are_rendered() -> None:
    df = frame([("exp2", "geo", "nominal", "dx", "mean", 0.5, "m", 10, 100)])
    assert list(render_tables(df)) == ["table3.tex"]
    df1 = frame([("exp1", "geo", "nominal", "e_pos", "pooled_mean", 0.5, "m", 10, 100)])
    assert list(render_tables(df1)) == ["table1.tex", "table2.tex"]
    assert render_tables(frame([])) == {}


def test_negative_zero_and_nan_cells() -> None:
    df = frame(
        [
            ("exp3", "indi", "nominal", "e_roll", "mean", -0.001, "deg", 3, 100),
            ("exp3", "indi", "nominal", "e_pitch", "mean", float("nan"), "deg", 3, 100),
        ]
    )
    (table,) = build_tables(df)
    cells = [row.cells[0] for row in table.groups[0]]
    assert [c.text() for c in cells] == ["0.00", "--", "--"]
    assert table.n_missing == 23  # 6 rows x 4 columns, one present
    assert table.runs_note() == "3 runs per case"


def test_bad_frames_raise_config_error_naming_the_problem() -> None:
    with pytest.raises(ConfigError, match="lacks column"):
        render_tables(pd.DataFrame({"experiment": ["exp1"]}))
    row = ("exp1", "geo", "nominal", "dx", "mean", 0.1, "m", 10, 100)
    with pytest.raises(ConfigError, match="exp1/geo/nominal/dx/mean"):
        render_tables(frame([row, row]))
    with pytest.raises(ConfigError, match="decimals_norm_m"):
        TableOptions(decimals_norm_m=-1)


def test_latex_escape_covers_specials() -> None:
    raw = "a\\b_c%d&e$f#g{h}i~j^k<l>m|n"
    assert latex_escape(raw) == (
        r"a\textbackslash{}b\_c\%d\&e\$f\#g\{h\}i\textasciitilde{}j\textasciicircum{}k"
        r"\textless{}l\textgreater{}m\textbar{}n"
    )
    assert latex_escape("line1\nline2\x00") == "line1 line2"


def test_html_table_is_escaped() -> None:
    df = frame([("exp2", "geo", "nominal", "dx", "mean", 0.5, "m", 10, 100)])
    html = render_table_html(build_tables(df)[0])
    assert "<td>0.50</td>" in html
    assert "|Δx| mean [m]" in html
    assert "<script" not in html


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
@pytest.mark.parametrize("name", TABLES)
def test_each_golden_table_compiles_with_pdflatex(tmp_path: Path, name: str) -> None:
    proc = _compile(tmp_path, (GOLDEN / name).read_text(encoding="utf-8"))
    assert proc.returncode == 0, proc.stdout.decode(errors="replace")[-2000:]
    assert (tmp_path / "doc.pdf").stat().st_size > 1000


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not on PATH")
def test_escaped_string_compiles_and_prints_verbatim(tmp_path: Path) -> None:
    proc = _compile(tmp_path, latex_escape("run \\ _ % & $ # { } ~ ^ <x>|"))
    assert proc.returncode == 0, proc.stdout.decode(errors="replace")[-2000:]
