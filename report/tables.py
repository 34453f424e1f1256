"""The paper's six tables: layout, number formatting and rendering to LaTeX (jinja2) and HTML.

A metrics DataFrame with the metrics.csv columns (see ``definitions.METRICS_COLUMNS``) is the only
input. Each table is laid out once as data (``TABLE_SPECS``: rows × columns, each cell a
(controller, condition, metric, statistic) key), filled into a ``TableData`` and rendered by the
templates in ``templates/``. Cells whose number is absent or NaN render as ``--``; a table whose
experiment has no rows at all is not produced.
"""

from __future__ import annotations

import functools
import math
import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, NamedTuple

import jinja2
import pandas as pd
from markupsafe import Markup

from fahex_analysis.errors import ConfigError
from fahex_analysis.report.definitions import KEY_COLUMNS, METRIC_DEFINITIONS, METRICS_COLUMNS

TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"
MISSING = "--"

_LATEX_SPECIALS = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    # OT1/T1 print these as other glyphs in text mode; spell them out.
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
}
_LATEX_SPECIAL_RE = re.compile("|".join(re.escape(c) for c in _LATEX_SPECIALS))
_CONTROL_RE = re.compile(r"[\x00-\x08\x0b-\x1f\x7f]")


@functools.lru_cache(maxsize=1)
def _tex_unicode() -> frozenset[str]:
    """The non-ASCII characters report.tex.j2 declares (``\\DeclareUnicodeCharacter``)."""
    text = (TEMPLATE_DIR / "report.tex.j2").read_text(encoding="utf-8")
    codes = re.findall(r"\\DeclareUnicodeCharacter\{([0-9A-Fa-f]+)\}", text)
    return frozenset(chr(int(c, 16)) for c in codes)


def _tex_settable(text: str) -> str:
    # pdflatex stops at a character no loaded font or declaration covers (a 🚀 in a file name
    # cost the whole PDF). Keep ASCII and the declared symbols; strip accents (é → e) and put
    # "?" for the rest. Only the LaTeX sees this; HTML and JSON keep the original text.
    if text.isascii():
        return text
    declared = _tex_unicode()
    out = []
    for ch in text:
        if ch.isascii() or ch in declared:
            out.append(ch)
            continue
        base = "".join(c for c in unicodedata.normalize("NFKD", ch) if c.isascii())
        out.append(base if base.isprintable() and base else "?")
    return "".join(out)


def latex_escape(text: object) -> str:
    """Escape a string (from a log, a file name, metadata) so LaTeX prints it verbatim.

    Characters pdflatex cannot set (emoji, CJK …) become ``?``; accented letters lose the accent.
    """
    s = _CONTROL_RE.sub("", str(text))
    s = s.replace("\r\n", " ").replace("\n", " ").replace("\t", " ")
    s = _tex_settable(s)
    return _LATEX_SPECIAL_RE.sub(lambda m: _LATEX_SPECIALS[m.group(0)], s)


def _finalize_tex(value: object) -> object:
    # Autoescape for LaTeX: everything printed by \VAR{} is escaped unless it is Markup
    # (pre-rendered LaTeX built by this module).
    if isinstance(value, Markup):
        return value
    return latex_escape(value)


@functools.lru_cache(maxsize=1)
def tex_environment() -> jinja2.Environment:
    """The jinja2 environment for LaTeX: ``\\VAR{}``, ``\\BLOCK{}``, ``\\#{}`` delimiters."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        block_start_string=r"\BLOCK{",
        block_end_string="}",
        variable_start_string=r"\VAR{",
        variable_end_string="}",
        comment_start_string=r"\#{",
        comment_end_string="}",
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
        finalize=_finalize_tex,
    )
    env.filters["trusted"] = Markup  # LaTeX written by this package, not from a log
    return env


@functools.lru_cache(maxsize=1)
def html_environment() -> jinja2.Environment:
    """The jinja2 environment for HTML templates (autoescaping on)."""
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        autoescape=True,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined,
    )


@dataclass(frozen=True)
class TableOptions:
    """Number formats and statistic choices for the tables (decimals per kind of cell)."""

    decimals_mean_peak_deg: int = 2  # tables 1, 3, 4
    decimals_mean_peak_m: int = 2  # tables 1, 3
    decimals_rise_s: int = 2  # table 1, roll rise time
    decimals_norm_deg: int = 2  # tables 2, 5, 6 (angle norms)
    decimals_norm_m: int = 4  # tables 2, 5, 6 (position norms)
    spread: Literal["pooled", "run"] = "pooled"  # "norm ± std": pooled samples or run-level
    placement: str = "t"

    def __post_init__(self) -> None:
        for name in (
            "decimals_mean_peak_deg",
            "decimals_mean_peak_m",
            "decimals_rise_s",
            "decimals_norm_deg",
            "decimals_norm_m",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or not 0 <= value <= 12:
                raise ConfigError(f"table option {name} must be an integer 0..12, got {value!r}")
        if self.spread not in ("pooled", "run"):
            raise ConfigError(f"table option spread must be 'pooled' or 'run', got {self.spread!r}")


class Header(NamedTuple):
    """One row or column of a table: its labels and the part of the cell key it fixes."""

    tex: str  # LaTeX source (trusted, written here)
    html: str  # plain text for HTML (escaped on output)
    key: Mapping[str, str]  # some of controller, condition, metric, statistic ("pair" = a ± b)


class TableSpec(NamedTuple):
    """Layout of one table: experiment, rows (in groups) × columns, template and label."""

    number: int
    name: str
    experiment: str
    title: str
    template: str
    label: str
    row_title: Header
    row_groups: tuple[tuple[Header, ...], ...]
    columns: tuple[Header, ...]


class Cell(NamedTuple):
    """A table cell: a value, optionally a spread (``a ± b``), its decimals; None = missing."""

    value: float | None
    spread: float | None
    decimals: int
    paired: bool

    def tex(self) -> Markup:
        """LaTeX for the cell: ``0.12``, ``$0.1234 \\pm 0.0050$`` or ``--``."""
        if self.value is None:
            return Markup(MISSING)
        a = format_number(self.value, self.decimals)
        if not self.paired:
            return Markup(a)
        if self.spread is None:
            return Markup(rf"${a} \pm \mbox{{{MISSING}}}$")
        return Markup(rf"${a} \pm {format_number(self.spread, self.decimals)}$")

    def text(self) -> str:
        """Plain text for the cell (HTML, terminals): ``0.1234 ± 0.0050`` or ``--``."""
        if self.value is None:
            return MISSING
        a = format_number(self.value, self.decimals)
        if not self.paired:
            return a
        b = MISSING if self.spread is None else format_number(self.spread, self.decimals)
        return f"{a} ± {b}"


class TableRow(NamedTuple):
    """One rendered row: labels and cells."""

    header: Header
    cells: tuple[Cell, ...]


class TableData(NamedTuple):
    """A filled table, ready for a template."""

    spec: TableSpec
    groups: tuple[tuple[TableRow, ...], ...]
    n_runs_min: int | None
    n_runs_max: int | None
    n_missing: int

    @property
    def n_columns(self) -> int:
        """Number of value columns (the row-label column excluded)."""
        return len(self.spec.columns)

    def runs_note(self, dash: str = "--") -> str:
        """E.g. ``10 runs per case`` or ``8--10 runs per case`` (``dash`` between the bounds)."""
        lo, hi = self.n_runs_min, self.n_runs_max
        if lo is None or hi is None:
            return "no runs"
        if lo == hi:
            return f"{lo} run{'s' if lo != 1 else ''} per case"
        return f"{lo}{dash}{hi} runs per case"


def format_number(value: float, decimals: int) -> str:
    """Fixed-point text with ``decimals`` digits; never ``-0.00``."""
    text = f"{value:.{decimals}f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text


# --- layouts -------------------------------------------------------------------------------------


def _h(tex: str, html: str, **key: str) -> Header:
    return Header(tex, html, key)


_METRIC = _h("Metric", "Metric")

_POS_TEX = {"dx": r"$|\Delta x|$", "dy": r"$|\Delta y|$", "dz": r"$|\Delta z|$"}
_POS_HTML = {"dx": "|Δx|", "dy": "|Δy|", "dz": "|Δz|"}
_ATT_TEX = {"e_roll": r"$|e_\phi|$", "e_pitch": r"$|e_\theta|$", "e_yaw": r"$|e_\psi|$"}
_ATT_HTML = {"e_roll": "|e_φ|", "e_pitch": "|e_θ|", "e_yaw": "|e_ψ|"}


def _rows(
    labels_tex: Mapping[str, str], labels_html: Mapping[str, str], stat: str, unit: str
) -> tuple[Header, ...]:
    return tuple(
        _h(
            f"{labels_tex[m]} {stat} [{unit}]",
            f"{labels_html[m]} {stat} [{unit}]",
            metric=m,
            statistic=stat,
        )
        for m in labels_tex
    )


def _case(tex: str, html: str, controller: str, condition: str) -> Header:
    return _h(tex, html, controller=controller, condition=condition)


_NORM_LON = _h(
    r"Lon.\ att.\ error [deg]", "Lon. att. error [deg]", metric="e_lon", statistic="pair"
)
_NORM_POS = _h(r"Pos.\ error [m]", "Pos. error [m]", metric="e_pos", statistic="pair")


def _per_controller_norms(angle: str) -> tuple[Header, ...]:
    out = []
    for ctrl, label in (("indi", "INDI"), ("geo", "GEO")):
        out.append(
            _h(
                f"{label} {angle}\\ [deg]",
                f"{label} {angle} [deg]",
                controller=ctrl,
                metric="e_lon",
                statistic="pair",
            )
        )
        out.append(
            _h(
                f"{label} pos.\\ [m]",
                f"{label} pos. [m]",
                controller=ctrl,
                metric="e_pos",
                statistic="pair",
            )
        )
    return tuple(out)


TABLE_SPECS: tuple[TableSpec, ...] = (
    TableSpec(
        1,
        "table1",
        "exp1",
        "Experiment 1: metrics for parameter uncertainty",
        "table1.tex.j2",
        "tab:exp1_metrics",
        _METRIC,
        (
            _rows(_POS_TEX, _POS_HTML, "mean", "m"),
            _rows(_POS_TEX, _POS_HTML, "peak", "m"),
            _rows(_ATT_TEX, _ATT_HTML, "mean", "deg"),
            (_h("Roll rise time [s]", "Roll rise time [s]", metric="rise_roll", statistic="mean"),),
        ),
        (
            _case("GEO", "GEO", "geo", "nominal"),
            _case("INDI", "INDI", "indi", "nominal"),
            _case(r"GEO ($0.5\times c_f$)", "GEO (0.5× c_f)", "geo", "cf0.5"),
            _case(r"INDI ($0.5\times c_f$)", "INDI (0.5× c_f)", "indi", "cf0.5"),
        ),
    ),
    TableSpec(
        2,
        "table2",
        "exp1",
        "Aggregate norm error statistics across all repeated-test cases",
        "table2.tex.j2",
        "tab:exp1_norms",
        _h("Case", "Case"),
        (
            (
                _case("INDI", "INDI", "indi", "nominal"),
                _case("GEO", "GEO", "geo", "nominal"),
                _case(r"INDI ($0.5\times c_f$)", "INDI (0.5× c_f)", "indi", "cf0.5"),
                _case(r"GEO ($0.5\times c_f$)", "GEO (0.5× c_f)", "geo", "cf0.5"),
            ),
        ),
        (_NORM_LON, _NORM_POS),
    ),
    TableSpec(
        3,
        "table3",
        "exp2",
        "Experiment 2: metrics for hover disturbance rejection",
        "table3.tex.j2",
        "tab:exp2_metrics",
        _METRIC,
        (
            _rows(_POS_TEX, _POS_HTML, "mean", "m"),
            _rows(_POS_TEX, _POS_HTML, "peak", "m"),
            _rows(_ATT_TEX, _ATT_HTML, "mean", "deg"),
            _rows(_ATT_TEX, _ATT_HTML, "peak", "deg"),
        ),
        (
            _case("GEO", "GEO", "geo", "nominal"),
            _case("INDI", "INDI", "indi", "nominal"),
        ),
    ),
    TableSpec(
        4,
        "table4",
        "exp3",
        "Experiment 3: attitude tracking error statistics under nominal and gust disturbances",
        "table4.tex.j2",
        "tab:exp3_metrics",
        _METRIC,
        (
            _rows(_ATT_TEX, _ATT_HTML, "mean", "deg"),
            _rows(_ATT_TEX, _ATT_HTML, "peak", "deg"),
        ),
        (
            _case("INDI", "INDI", "indi", "nominal"),
            _case("INDI (gust)", "INDI (gust)", "indi", "gust"),
            _case("GEO", "GEO", "geo", "nominal"),
            _case("GEO (gust)", "GEO (gust)", "geo", "gust"),
        ),
    ),
    TableSpec(
        5,
        "table5",
        "exp4",
        "Controller frequency norm error statistics",
        "table5.tex.j2",
        "tab:exp4_norms",
        _h(r"$f_c$ [Hz]", "f_c [Hz]"),
        (tuple(_h(hz, hz, condition=f"{hz}hz") for hz in ("50", "62.5", "125", "250", "500")),),
        _per_controller_norms("lon."),
    ),
    TableSpec(
        6,
        "table6",
        "exp5",
        "Sensor-degradation norm error statistics",
        "table6.tex.j2",
        "tab:exp5_norms",
        _h(r"Noise [$\times\sigma^2$]", "Noise [× σ²]"),
        (
            tuple(
                _h(level, level, condition=f"noise{level}")
                for level in ("0", "1", "3", "7", "15", "31")
            ),
        ),
        _per_controller_norms("ang."),
    ),
)


# --- filling -------------------------------------------------------------------------------------


def check_metrics_frame(metrics_df: pd.DataFrame) -> None:
    """Raise ConfigError unless the frame has the metrics.csv columns and unique keys."""
    missing = [c for c in METRICS_COLUMNS if c not in metrics_df.columns]
    if missing:
        raise ConfigError(
            f"metrics frame lacks column(s) {', '.join(missing)}; "
            f"expected {', '.join(METRICS_COLUMNS)}"
        )
    dup = metrics_df.duplicated(subset=list(KEY_COLUMNS), keep=False)
    if bool(dup.any()):
        first = metrics_df.loc[dup, list(KEY_COLUMNS)].iloc[0].tolist()
        raise ConfigError(
            f"metrics frame has {int(dup.sum())} rows with repeated keys, "
            f"e.g. {'/'.join(map(str, first))}"
        )


class _Lookup:
    """(experiment, controller, condition, metric, statistic) → (value, n_runs) with NaN → None."""

    def __init__(self, metrics_df: pd.DataFrame) -> None:
        check_metrics_frame(metrics_df)
        self._cells: dict[tuple[str, ...], tuple[float | None, int | None]] = {}
        self.experiments: set[str] = set()
        for row in metrics_df.itertuples(index=False):
            key = tuple(str(getattr(row, c)) for c in KEY_COLUMNS)
            self.experiments.add(key[0])
            self._cells[key] = (finite_float(row.value), finite_count(row.n_runs))

    def get(self, *key: str) -> tuple[float | None, int | None]:
        return self._cells.get(key, (None, None))


def finite_float(value: object) -> float | None:
    """``value`` as a finite float, or None (NaN, inf, None, not a number)."""
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def finite_count(value: object) -> int | None:
    """``value`` as an int count, or None when it is not a finite number."""
    v = finite_float(value)
    return None if v is None else int(v)


def _decimals(metric: str, paired: bool, options: TableOptions) -> int:
    unit = METRIC_DEFINITIONS[metric].unit if metric in METRIC_DEFINITIONS else "m"
    if paired:
        return options.decimals_norm_deg if unit == "deg" else options.decimals_norm_m
    if unit == "s":
        return options.decimals_rise_s
    return options.decimals_mean_peak_deg if unit == "deg" else options.decimals_mean_peak_m


def fill_table(spec: TableSpec, lookup: _Lookup, options: TableOptions) -> TableData:
    """Fill one table's cells from the metrics lookup."""
    mean_stat, std_stat = (
        ("pooled_mean", "pooled_std") if options.spread == "pooled" else ("run_mean", "run_std")
    )
    runs: list[int] = []
    n_missing = 0
    groups = []
    for group in spec.row_groups:
        rows = []
        for row in group:
            cells = []
            for col in spec.columns:
                key = {**row.key, **col.key}
                ctrl, cond, metric, stat = (
                    key["controller"],
                    key["condition"],
                    key["metric"],
                    key["statistic"],
                )
                paired = stat == "pair"
                value, n = lookup.get(
                    spec.experiment, ctrl, cond, metric, mean_stat if paired else stat
                )
                spread = (
                    lookup.get(spec.experiment, ctrl, cond, metric, std_stat)[0] if paired else None
                )
                if n is not None:
                    runs.append(n)
                if value is None or (paired and spread is None):
                    n_missing += 1
                cells.append(Cell(value, spread, _decimals(metric, paired, options), paired))
            rows.append(TableRow(row, tuple(cells)))
        groups.append(tuple(rows))
    return TableData(
        spec,
        tuple(groups),
        min(runs) if runs else None,
        max(runs) if runs else None,
        n_missing,
    )


def build_tables(metrics_df: pd.DataFrame, options: TableOptions | None = None) -> list[TableData]:
    """The tables whose experiment has rows in ``metrics_df``, in paper order."""
    opts = options or TableOptions()
    lookup = _Lookup(metrics_df)
    return [fill_table(s, lookup, opts) for s in TABLE_SPECS if s.experiment in lookup.experiments]


def render_table_tex(table: TableData, options: TableOptions | None = None) -> str:
    """LaTeX source of one table (a ``table`` float, ``\\input``-able; needs booktabs)."""
    opts = options or TableOptions()
    template = tex_environment().get_template(table.spec.template)
    return template.render(
        table=table, placement=opts.placement, missing=MISSING, spread_note=spread_note(opts)
    )


def spread_note(options: TableOptions) -> str:
    """What "mean ± std" means under ``options`` (plain text for captions)."""
    if options.spread == "pooled":
        return "the per-sample values of all runs of the case, pooled"
    return "the per-run means across the runs of the case"


def render_table_html(table: TableData, options: TableOptions | None = None) -> str:
    """An HTML ``<table>`` fragment of one table (all text escaped)."""
    opts = options or TableOptions()
    return (
        html_environment()
        .get_template("table.html.j2")
        .render(table=table, missing=MISSING, spread_note=spread_note(opts))
    )


def render_tables(metrics_df: pd.DataFrame, options: TableOptions | None = None) -> dict[str, str]:
    """Table file name (``table1.tex`` …) → LaTeX source, for the experiments present."""
    opts = options or TableOptions()
    return {f"{t.spec.name}.tex": render_table_tex(t, opts) for t in build_tables(metrics_df, opts)}


def experiments_in(metrics_df: pd.DataFrame) -> list[str]:
    """Experiments with at least one row, in canonical order."""
    present = {str(e) for e in metrics_df["experiment"].unique()}
    return [e for e in ("exp1", "exp2", "exp3", "exp4", "exp5") if e in present]
