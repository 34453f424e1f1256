"""Write the report folder: metrics.csv/json, tables, figures, report.tex, index.html, report.pdf.

``write_report`` is the one entry point. It builds everything in a staging folder beside the
target and exchanges it with the old one in one rename at the end (``fahex_analysis.atomic``), so
a failure (bad input, full disk, an exception anywhere, kill -9) leaves either the previous report
or nothing — never a half-written folder; staging left by a killed run is removed by the next.
It refuses to replace an existing non-empty folder that it did not write (no ``.fahex-report``
marker). ``check_report_target`` makes that check alone, for callers that validate up front.
OSError while writing becomes one ``OutputError`` line naming the path and the cause.
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import pandas as pd
from markupsafe import Markup

if TYPE_CHECKING:
    from matplotlib.figure import Figure

import fahex_analysis
from fahex_analysis.atomic import check_output_dir, clean_stale, new_staging, swap_in, writing
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONDITIONS, CONTROLLERS, EXPERIMENTS
from fahex_analysis.report import figures as figs
from fahex_analysis.report.comparisons import (
    COMPARISON_FILE,
    ComparisonTable,
    build_comparison_table,
    render_comparison_html,
    render_comparison_tex,
)
from fahex_analysis.report.definitions import (
    METRIC_DEFINITIONS,
    METRICS_COLUMNS,
    REPRESENTATIVE_RUN_RULE,
    STATISTIC_DEFINITIONS,
)
from fahex_analysis.report.figures import Case, RunSeries, Window
from fahex_analysis.report.tables import (
    TableData,
    TableOptions,
    build_tables,
    check_metrics_frame,
    html_environment,
    latex_escape,
    render_table_html,
    render_table_tex,
    spread_note,
    tex_environment,
)

MARKER = ".fahex-report"
METRICS_JSON_SCHEMA = "fahex-metrics/1"
_METRIC_ORDER = tuple(METRIC_DEFINITIONS)
_STATISTIC_ORDER = tuple(STATISTIC_DEFINITIONS)
_SAFE_STEM = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-")


class ExtraFigure(NamedTuple):
    """A figure made by the caller (replay residual, disturbance wrench …) and its caption."""

    figure: Figure
    caption: str


@dataclass(frozen=True)
class ReportOptions:
    """What to write and how: table formats, title, PDF build (pdflatex), PNG resolution."""

    tables: TableOptions = field(default_factory=TableOptions)
    title: str = "fahex-analysis report"
    build_pdf: bool = True
    pdflatex: str = "pdflatex"
    latex_timeout_s: float = 300.0
    png_dpi: int = figs.PNG_DPI
    exp4_figure_condition: str = "50hz"
    figure_jobs: int = 1  # figures saved in parallel by this many forked processes (see below)


@dataclass(frozen=True)
class ReportPaths:
    """Where ``write_report`` put everything (paths inside the final folder)."""

    root: Path
    metrics_csv: Path
    metrics_json: Path
    report_tex: Path
    index_html: Path
    report_pdf: Path | None
    tables: tuple[Path, ...]  # the paper's tables, then comparisons.tex when written
    figures: tuple[Path, ...]  # .pdf and .png, in figure order
    warnings: tuple[str, ...]


# --- metrics.csv / metrics.json ------------------------------------------------------------------


def _rank(value: str, known: Sequence[str]) -> tuple[int, str]:
    return (known.index(value), "") if value in known else (len(known), value)


def _row_key(row: Mapping[str, Any]) -> tuple[tuple[int, str], ...]:
    exp, ctrl, cond = str(row["experiment"]), str(row["controller"]), str(row["condition"])
    return (
        _rank(exp, EXPERIMENTS),
        _rank(ctrl, CONTROLLERS),
        _rank(cond, CONDITIONS.get(exp, ())),
        _rank(str(row["metric"]), _METRIC_ORDER),
        _rank(str(row["statistic"]), _STATISTIC_ORDER),
    )


def metrics_records(metrics_df: pd.DataFrame) -> list[dict[str, Any]]:
    """Rows of the metrics frame as plain dicts (contract columns only), in canonical order.

    Order: experiments exp1..exp5, controllers geo, indi, conditions as in the spec, metrics and
    statistics as in ``definitions``; unknown identifiers after the known ones, alphabetically.
    Values are float or None (NaN); counts int or None.
    """
    check_metrics_frame(metrics_df)
    records = []
    for row in metrics_df[list(METRICS_COLUMNS)].to_dict(orient="records"):
        rec: dict[str, Any] = {c: str(row[c]) for c in METRICS_COLUMNS[:5]}
        rec["value"] = _float_or_none(row["value"])
        rec["unit"] = "" if _is_missing(row["unit"]) else str(row["unit"])
        for c in ("n_runs", "n_samples"):
            v = _float_or_none(row[c])
            rec[c] = None if v is None else int(v)
        records.append(rec)
    records.sort(key=_row_key)
    return records


def _is_missing(value: object) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value)) or value is pd.NA


def _float_or_none(value: object) -> float | None:
    if _is_missing(value):
        return None
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"metrics frame holds a non-numeric value {value!r}") from exc
    return None if math.isnan(v) else v


def format_float(value: float | None) -> str:
    """CSV text of a float: shortest repr that round-trips exactly; empty for missing/NaN."""
    return "" if value is None else repr(float(value))


# A spreadsheet runs a cell that starts with one of these as a formula (CSV injection).
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_text(value: str) -> str:
    """A text cell safe to open in a spreadsheet: a leading ``= + - @`` gets a ``'`` before it.

    Identities fit the identity grammar and metric names are the project's own, so this only
    ever fires on a string that slipped past them; numbers are written by ``format_float``.
    """
    return "'" + value if value.startswith(_FORMULA_START) else value


def write_metrics_csv(metrics_df: pd.DataFrame, path: Path) -> Path:
    """Write metrics.csv: the contract columns in order, canonical row order, round-trip floats."""
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(METRICS_COLUMNS)
        for rec in metrics_records(metrics_df):
            writer.writerow(
                [
                    *(csv_text(rec[c]) for c in METRICS_COLUMNS[:5]),
                    format_float(rec["value"]),
                    csv_text(rec["unit"]),
                    "" if rec["n_runs"] is None else rec["n_runs"],
                    "" if rec["n_samples"] is None else rec["n_samples"],
                ]
            )
    return path


def _case_key(case: Case) -> str:
    return "/".join(case)


def metrics_document(
    metrics_df: pd.DataFrame,
    *,
    provenance: Mapping[str, Any] | None = None,
    windows_by_case: Mapping[Case, Sequence[Window]] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The metrics.json content: numbers with definition ids, run counts, windows, provenance."""
    records = metrics_records(metrics_df)
    for rec in records:
        d = METRIC_DEFINITIONS.get(rec["metric"])
        s = STATISTIC_DEFINITIONS.get(rec["statistic"])
        rec["definition"] = d.id if d else None
        rec["statistic_definition"] = s.id if s else None
    run_counts: dict[str, int] = {}
    for rec in records:
        if rec["n_runs"] is not None:
            key = "/".join((rec["experiment"], rec["controller"], rec["condition"]))
            run_counts[key] = max(run_counts.get(key, 0), rec["n_runs"])
    doc: dict[str, Any] = {
        "schema": METRICS_JSON_SCHEMA,
        "tool_version": fahex_analysis.__version__,
        "columns": list(METRICS_COLUMNS),
        "definitions": {
            "metrics": {k: d._asdict() for k, d in METRIC_DEFINITIONS.items()},
            "statistics": {k: d._asdict() for k, d in STATISTIC_DEFINITIONS.items()},
            "representative_run": REPRESENTATIVE_RUN_RULE,
        },
        "run_counts": run_counts,
        "windows": {
            _case_key(case): [
                {"label": label, "t_start_s": float(t0), "t_end_s": float(t1)}
                for label, t0, t1 in wins
            ]
            for case, wins in sorted((windows_by_case or {}).items())
        },
        "metrics": records,
        "provenance": dict(provenance or {}),
    }
    for key, value in (extra or {}).items():
        if key in doc:
            raise ConfigError(f"metrics.json extra key '{key}' collides with a standard key")
        doc[key] = value
    return doc


def _json_safe(value: Any) -> Any:
    # NaN/inf are not JSON; write them as null rather than emitting invalid files.
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def dump_json(document: Mapping[str, Any]) -> str:
    """Deterministic JSON text (2-space indent, UTF-8, NaN → null, other types via ``str``)."""
    return (
        json.dumps(_json_safe(document), indent=2, ensure_ascii=False, allow_nan=False, default=str)
        + "\n"
    )


# --- figures ----------------------------------------------------------------------------------


class _FigureOut(NamedTuple):
    stem: str
    caption: str
    width_in: float
    pdf: Path
    png: Path


def _runs_shown(series: Mapping[Case, RunSeries], experiment: str) -> str:
    stems = sorted(
        s.run.stem for case, s in series.items() if case[0] == experiment and s.run is not None
    )
    return f" Runs shown: {', '.join(stems)}." if stems else ""


def _paper_figures(
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]],
    options: ReportOptions,
) -> list[tuple[str, Callable[[], Figure], str]]:
    """(stem, how to draw it, caption) of each paper figure the series allow (not drawn yet)."""
    present = {case[0] for case in series}
    out: list[tuple[str, Callable[[], Figure], str]] = []
    rule = " " + REPRESENTATIVE_RUN_RULE
    if "exp1" in present:
        out.append(("fig1_exp1", functools.partial(figs.figure_exp1, series, windows), "fig1_exp1"))
    if "exp2" in present:
        out.append(("fig2_exp2", functools.partial(figs.figure_exp2, series, windows), "fig2_exp2"))
    if "exp3" in present:
        out.append(("fig3_exp3", functools.partial(figs.figure_exp3, series, windows), "fig3_exp3"))
    cond = options.exp4_figure_condition
    if any(case[0] == "exp4" and case[2] == cond for case in series):
        stem = f"fig4_exp4_{cond.replace('.', 'p')}"  # no dots: graphicx reads them as extension
        draw = functools.partial(figs.figure_exp4, series, condition=cond)
        out.append((stem, draw, "fig4_exp4_50hz"))
    return [
        (
            stem,
            draw,
            figs.FIGURE_CAPTIONS[key].replace("50 Hz", f"{cond.removesuffix('hz')} Hz")
            + rule
            + _runs_shown(series, stem.split("_")[1]),
        )
        for stem, draw, key in out
    ]


def _drawn(fig: Figure) -> Figure:
    """A figure drawn already (the replay figures), as a paper figure's drawing step."""
    return fig


def _write_figures(
    directory: Path,
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]],
    extra: Mapping[str, ExtraFigure | Figure],
    options: ReportOptions,
) -> list[_FigureOut]:
    items = _paper_figures(series, windows, options)
    for name, item in extra.items():
        if not name or not set(name) <= _SAFE_STEM:
            raise ConfigError(
                f"figure name {name!r} must use only letters, digits, '_' and '-' "
                "(it becomes a file name)"
            )
        if any(name == stem for stem, _, _ in items):
            raise ConfigError(f"figure name {name!r} is already used by a paper figure")
        fig, caption = item if isinstance(item, ExtraFigure) else (item, name)
        items.append((name, functools.partial(_drawn, fig), caption))
    saved = _save_all([(stem, draw) for stem, draw, _ in items], directory, options)
    return [
        _FigureOut(stem, caption, width, pdf, png)
        for (stem, _, caption), (width, pdf, png) in zip(items, saved, strict=True)
    ]


# The figures a forked saver process inherits from the report process (set only around the fork).
_TO_SAVE: list[tuple[str, Callable[[], Figure]]] = []


def _draw_and_save(
    stem: str, draw: Callable[[], Figure], directory: Path, dpi: int
) -> tuple[float, Path, Path]:
    """Draw one figure and save it: (width [in], pdf, png)."""
    fig = draw()
    pdf, png = figs.save_figure(fig, directory, stem, dpi=dpi)
    return float(fig.get_size_inches()[0]), pdf, png


def _save_one(index: int, directory: Path, dpi: int) -> tuple[float, Path, Path]:
    stem, draw = _TO_SAVE[index]
    return _draw_and_save(stem, draw, directory, dpi)


def _save_all(
    items: Sequence[tuple[str, Callable[[], Figure]]], directory: Path, options: ReportOptions
) -> list[tuple[float, Path, Path]]:
    """Draw and save every figure: in ``options.figure_jobs`` forked processes if > 1.

    Drawing (0.02–0.2 s) and saving (layout, text, font subsets, PNG and PDF encoding: 0.2–1 s)
    are matplotlib's single-threaded work; the figures are independent files, so forked
    children (which inherit the series and the drawn replay figures, nothing is pickled) draw
    and save them side by side, and this process only waits. Each file is the one a serial
    save writes (``tests/test_report_outputs.py``). Serial where ``fork`` is not the
    platform's safe default (macOS, Windows) or for one figure.
    """
    import sys

    jobs = min(options.figure_jobs, len(items))
    if jobs <= 1 or not sys.platform.startswith("linux"):
        return [_draw_and_save(stem, draw, directory, options.png_dpi) for stem, draw in items]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    _TO_SAVE[:] = items
    try:
        context = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
            futures = [
                pool.submit(_save_one, i, directory, options.png_dpi) for i in range(len(items))
            ]
            return [f.result() for f in futures]
    finally:
        _TO_SAVE.clear()


# --- report.tex / index.html / report.pdf -------------------------------------------------------


def _flatten(prefix: str, value: Any, out: list[tuple[str, str]], limit: int) -> None:
    if len(out) >= limit:
        return
    if isinstance(value, Mapping):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out, limit)
    elif (
        isinstance(value, list | tuple)
        and value
        and not all(isinstance(v, str | int | float) for v in value)
    ):
        for i, v in enumerate(value):
            _flatten(f"{prefix}[{i}]", v, out, limit)
    else:
        text = str(value)
        out.append((prefix, text if len(text) <= 300 else text[:297] + "..."))


def provenance_lines(provenance: Mapping[str, Any], limit: int = 400) -> list[tuple[str, str]]:
    """Provenance flattened to (dotted key, text) pairs, at most ``limit`` of them."""
    out: list[tuple[str, str]] = []
    _flatten("", provenance, out, limit)
    return out


def _document_context(provenance: Mapping[str, Any], options: ReportOptions) -> dict[str, Any]:
    """What report.tex and index.html both state: title, version, definitions, provenance."""
    return {
        "title": options.title,
        "tool_version": fahex_analysis.__version__,
        "metric_definitions": METRIC_DEFINITIONS,
        "statistic_definitions": STATISTIC_DEFINITIONS,
        "representative_rule": REPRESENTATIVE_RUN_RULE,
        "provenance": provenance_lines(provenance),
    }


def render_report_tex(
    tables: Sequence[TableData],
    figures_out: Sequence[_FigureOut],
    provenance: Mapping[str, Any],
    options: ReportOptions,
    comparisons: ComparisonTable | None = None,
) -> str:
    """report.tex: a standalone article inputting tables/*.tex and including figures/*.pdf.

    ``comparisons``: when given, a section "GEO vs INDI: run-level differences" inputs
    ``tables/comparisons.tex``.
    """
    return (
        tex_environment()
        .get_template("report.tex.j2")
        .render(
            **_document_context(provenance, options),
            spread_note=spread_note(options.tables),
            tables=[f"tables/{t.spec.name}.tex" for t in tables],
            comparisons=None if comparisons is None else f"tables/{COMPARISON_FILE}",
            figures=[
                {
                    "path": f"figures/{f.stem}.pdf",
                    "caption": f.caption,
                    "label": "fig:" + f.stem,
                    "width_in": f"{f.width_in:.2f}",
                    "wide": f.width_in > figs.COLUMN_WIDTH_IN + 0.01,
                }
                for f in figures_out
            ],
        )
    )


def render_index_html(
    tables: Sequence[TableData],
    figures_out: Sequence[_FigureOut],
    provenance: Mapping[str, Any],
    options: ReportOptions,
    comparisons: ComparisonTable | None = None,
    skipped: Sequence[tuple[str, str, str]] = (),
) -> str:
    """index.html: the tables (and the GEO vs INDI comparison) as HTML, the PNG figures.

    ``skipped``: (run, output, reason) of every output the inputs did not allow, listed in a
    section of its own. Every string is escaped.
    """
    return (
        html_environment()
        .get_template("index.html.j2")
        .render(
            **_document_context(provenance, options),
            tables=[Markup(render_table_html(t, options.tables)) for t in tables],
            comparisons=None
            if comparisons is None
            else Markup(render_comparison_html(comparisons)),
            figures=[{"png": f"figures/{f.stem}.png", "caption": f.caption} for f in figures_out],
            skipped=[{"run": r, "output": o, "reason": why} for r, o, why in skipped],
        )
    )


def write_index_html(path: Path, text: str) -> Path:
    """Write index.html (UTF-8)."""
    path.write_text(text, encoding="utf-8")
    return path


def _latex_error(log_text: str) -> str:
    for line in log_text.splitlines():
        if line.startswith("!"):
            return line[1:].strip()
    return "see the LaTeX log"


def build_pdf(
    source_dir: Path, *, pdflatex: str = "pdflatex", timeout_s: float = 300.0
) -> tuple[Path | None, list[str]]:
    """Compile ``source_dir/report.tex`` twice in a temp dir; (report.pdf or None, warnings).

    Returns (None, []) when ``pdflatex`` is not on PATH; a failed or timed-out compile gives
    (None, [one warning]) — never an exception. The PDF is reproducible (SOURCE_DATE_EPOCH=0).
    Defence in depth (every string is escaped already): no ``\\write18`` shell escape, and TeX
    may open files for reading and writing only below the working folder (``openin_any=p``,
    ``openout_any=p``: no absolute paths, no ``..``, no dot files).
    """
    exe = shutil.which(pdflatex)
    if exe is None:
        return None, []
    env = {
        **os.environ,
        "SOURCE_DATE_EPOCH": "0",
        "FORCE_SOURCE_DATE": "1",
        "openin_any": "p",
        "openout_any": "p",
        "shell_escape": "f",
    }
    with tempfile.TemporaryDirectory(prefix="fahex-latex-") as tmp:
        work = Path(tmp)
        shutil.copy2(source_dir / "report.tex", work / "report.tex")
        for sub in ("tables", "figures"):
            if (source_dir / sub).is_dir():
                shutil.copytree(source_dir / sub, work / sub)
        cmd = [exe, "-no-shell-escape", "-interaction=nonstopmode", "-halt-on-error", "report.tex"]
        for _ in range(2):  # second pass resolves references
            try:
                proc = subprocess.run(
                    cmd,
                    cwd=work,
                    env=env,
                    stdin=subprocess.DEVNULL,
                    capture_output=True,
                    timeout=timeout_s,
                    check=False,
                )
            except subprocess.TimeoutExpired:
                return None, [f"pdflatex timed out after {timeout_s:g} s; report.pdf not written"]
            except OSError as exc:
                return None, [f"pdflatex could not be run ({exc}); report.pdf not written"]
            if proc.returncode != 0:
                log = work / "report.log"
                text = log.read_text("utf-8", "replace") if log.exists() else ""
                return None, [
                    f"pdflatex failed on report.tex ({_latex_error(text)}); report.pdf not written"
                ]
        target = source_dir / "report.pdf"
        shutil.copyfile(work / "report.pdf", target)
    return target, []


# --- atomic report folder -----------------------------------------------------------------------


def check_report_target(out_dir: Path | str) -> None:
    """Refuse a report location before any work: a file, a foreign non-empty folder, read-only.

    OutputError (one line) when ``out_dir`` exists and is not a folder, is a non-empty folder
    without the ``.fahex-report`` marker, or its parent cannot be written.
    """
    check_output_dir(Path(out_dir).absolute(), marker=MARKER, tool="fahex-report")


@contextmanager
def staged_report(target: Path, what: str = "cannot write") -> Iterator[Path]:
    """A staging folder for the report folder ``target``: filled by the caller, then swapped in.

    Stale staging folders of dead runs are removed first; the staging folder gets the report
    marker (``MARKER``) and replaces ``target`` whole when the block ends; on any error it is
    removed and ``target`` stays as it was. ``what``: ``writing``'s words for an OSError.
    """
    clean_stale(target)
    with writing(target, what):
        staging = new_staging(target)
        try:
            (staging / MARKER).write_text(f"fahex-analysis {fahex_analysis.__version__}\n", "utf-8")
            yield staging
            swap_in(staging, target)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise


def _stage_report(
    staging: Path,
    metrics_df: pd.DataFrame,
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]],
    extra_figures: Mapping[str, ExtraFigure | Figure] | None,
    prov: Mapping[str, Any],
    metrics_json_extra: Mapping[str, Any] | None,
    opts: ReportOptions,
    comparisons: ComparisonTable | None,
    skipped: Sequence[tuple[str, str, str]] = (),
) -> tuple[Path | None, list[str], list[Path], list[_FigureOut]]:
    """Write every report file into ``staging``; (pdf, warnings, table paths, figures)."""
    warnings: list[str] = []
    write_metrics_csv(metrics_df, staging / "metrics.csv")
    doc = metrics_document(
        metrics_df, provenance=prov, windows_by_case=windows, extra=metrics_json_extra
    )
    (staging / "metrics.json").write_text(dump_json(doc), encoding="utf-8")

    tables = build_tables(metrics_df, opts.tables)
    (staging / "tables").mkdir()
    table_paths = []
    for t in tables:
        p = staging / "tables" / f"{t.spec.name}.tex"
        p.write_text(render_table_tex(t, opts.tables), encoding="utf-8")
        table_paths.append(p)
    if comparisons is not None:
        p = staging / "tables" / COMPARISON_FILE
        p.write_text(render_comparison_tex(comparisons, opts.tables), encoding="utf-8")
        table_paths.append(p)

    (staging / "figures").mkdir()
    figures_out = _write_figures(
        staging / "figures", series, windows, dict(extra_figures or {}), opts
    )
    (staging / "report.tex").write_text(
        render_report_tex(tables, figures_out, prov, opts, comparisons), encoding="utf-8"
    )
    write_index_html(
        staging / "index.html",
        render_index_html(tables, figures_out, prov, opts, comparisons, skipped),
    )
    pdf: Path | None = None
    if opts.build_pdf:
        pdf, pdf_warnings = build_pdf(
            staging, pdflatex=opts.pdflatex, timeout_s=opts.latex_timeout_s
        )
        warnings.extend(pdf_warnings)
    return pdf, warnings, table_paths, figures_out


def write_report(
    out_dir: Path | str,
    *,
    metrics_df: pd.DataFrame,
    run_series_by_case: Mapping[Case, RunSeries] | None = None,
    windows_by_case: Mapping[Case, Sequence[Window]] | None = None,
    extra_figures: Mapping[str, ExtraFigure | Figure] | None = None,
    provenance: Mapping[str, Any] | None = None,
    metrics_json_extra: Mapping[str, Any] | None = None,
    options: ReportOptions | None = None,
    comparisons_df: pd.DataFrame | None = None,
    before_swap: Callable[[], None] | None = None,
    skipped: Sequence[tuple[str, str, str]] = (),
) -> ReportPaths:
    """Write the whole report folder atomically; return where everything is.

    ``metrics_df``: the metrics.csv columns; ``run_series_by_case``: (experiment, controller,
    condition) → the representative run's series; ``windows_by_case``: → [(label, t0_s, t1_s)]
    (shading and metrics.json); ``extra_figures``: file stem → figure (+ caption);
    ``provenance``: JSON-able dict (tool/log hashes …) recorded in metrics.json and the report;
    ``comparisons_df``: ``CampaignMetrics.compare()`` columns → ``tables/comparisons.tex``, its
    own section in report.tex and a table in index.html (nothing when it has no e_lon/e_pos rows).
    ``before_swap``: called once everything is staged, just before the swap; when it raises,
    the previous report stays (the CLI writes the expected-metrics file there).
    ``skipped``: (run, output, reason) of the outputs the inputs did not allow (index.html).
    """
    opts = options or ReportOptions()
    target = Path(out_dir).absolute()
    series = dict(run_series_by_case or {})
    windows = dict(windows_by_case or {})
    prov = dict(provenance or {})
    check_metrics_frame(metrics_df)
    # Built before the folder is touched, so a bad comparison frame fails with nothing written.
    comparisons = (
        None if comparisons_df is None else build_comparison_table(comparisons_df, opts.tables)
    )
    check_report_target(target)
    with staged_report(
        target, "cannot write the report; the previous report is unchanged"
    ) as staging:
        pdf, warnings, table_paths, figures_out = _stage_report(
            staging,
            metrics_df,
            series,
            windows,
            extra_figures,
            prov,
            metrics_json_extra,
            opts,
            comparisons,
            skipped,
        )
        if before_swap is not None:
            before_swap()

    def moved(p: Path) -> Path:
        return target / p.relative_to(staging)

    return ReportPaths(
        root=target,
        metrics_csv=target / "metrics.csv",
        metrics_json=target / "metrics.json",
        report_tex=target / "report.tex",
        index_html=target / "index.html",
        report_pdf=None if pdf is None else moved(pdf),
        tables=tuple(moved(p) for p in table_paths),
        figures=tuple(moved(p) for f in figures_out for p in (f.pdf, f.png)),
        warnings=tuple(warnings),
    )


__all__ = [
    "ExtraFigure",
    "ReportOptions",
    "ReportPaths",
    "build_pdf",
    "dump_json",
    "format_float",
    "latex_escape",
    "metrics_document",
    "metrics_records",
    "write_metrics_csv",
    "write_report",
]
