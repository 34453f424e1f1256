"""GEO vs INDI comparison table: run-level differences with Welch 95 % intervals (LaTeX, HTML).

Input: the frame of ``CampaignMetrics.compare()`` (columns ``metrics.compare.COMPARE_COLUMNS``).
One row per (experiment, condition) present and metric in ``COMPARISON_METRICS``, statistic
``mean`` (the mean over runs of each run's mean): GEO, INDI, INDI − GEO, the Welch interval and its
p-value. A row whose interval excludes 0 is *significant* and its difference is set in bold. With
fewer than 2 runs per controller the frame holds NaN and the cells render as ``--``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import pandas as pd
from markupsafe import Markup

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONDITIONS, EXPERIMENTS
from fahex_analysis.metrics.compare import COMPARE_COLUMNS
from fahex_analysis.report.tables import (
    MISSING,
    TableOptions,
    finite_count,
    finite_float,
    format_number,
    html_environment,
    tex_environment,
)

COMPARISON_METRICS: tuple[str, ...] = ("e_lon", "e_pos")
COMPARISON_STATISTIC = "mean"
COMPARISON_FILE = "comparisons.tex"
COMPARISON_LABEL = "tab:geo_vs_indi"
P_FLOOR = 1e-6  # below this p prints as "< 1e-6": more digits would claim a precision t lacks

_METRIC_TEX = {"e_lon": r"$e_{\mathrm{lon}}$ [deg]", "e_pos": r"$\|e_p\|$ [m]"}
_METRIC_HTML = {"e_lon": "e_lon [deg]", "e_pos": "‖e_p‖ [m]"}
_UNITS = {"e_lon": "deg", "e_pos": "m"}


class ComparisonRow(NamedTuple):
    """One (experiment, condition, metric) of the comparison table; None = not available."""

    experiment: str
    condition: str
    metric: str
    geo: float | None
    indi: float | None
    diff: float | None  # INDI − GEO
    ci_low: float | None
    ci_high: float | None
    p_value: float | None
    n_geo: int | None
    n_indi: int | None
    decimals: int
    first_of_case: bool  # the case label is printed on the first row of its case only

    @property
    def significant(self) -> bool:
        """True when the interval is known and excludes 0 (the runs resolve the difference)."""
        if self.ci_low is None or self.ci_high is None:
            return False
        return self.ci_low > 0.0 or self.ci_high < 0.0

    def _num(self, value: float | None) -> str | None:
        return None if value is None else format_number(value, self.decimals)

    def metric_tex(self) -> Markup:
        """LaTeX label of the metric (trusted, written here)."""
        return Markup(_METRIC_TEX[self.metric])

    def metric_html(self) -> str:
        """Plain-text label of the metric."""
        return _METRIC_HTML[self.metric]

    def value_tex(self, value: float | None) -> Markup:
        """A GEO or INDI cell: ``0.1234`` or ``--``."""
        return Markup(self._num(value) or MISSING)

    def diff_tex(self) -> Markup:
        """The difference in math mode (a real minus sign), bold when significant."""
        d = self._num(self.diff)
        if d is None:
            return Markup(MISSING)
        return Markup(rf"$\mathbf{{{d}}}$" if self.significant else f"${d}$")

    def ci_tex(self) -> Markup:
        """``$[-0.0123, 0.0045]$`` or ``--``."""
        lo, hi = self._num(self.ci_low), self._num(self.ci_high)
        if lo is None or hi is None:
            return Markup(MISSING)
        return Markup(f"$[{lo}, {hi}]$")

    def p_text(self) -> str:
        """The p-value as plain text (``3e-2``, ``< 1e-6`` or ``--``); escaped on output."""
        return format_p_value(self.p_value)

    def value_text(self, value: float | None) -> str:
        """A GEO or INDI cell as plain text."""
        return self._num(value) or MISSING

    def diff_text(self) -> str:
        """The difference as plain text."""
        return self._num(self.diff) or MISSING

    def ci_text(self) -> str:
        """The interval as plain text: ``[-0.0123, 0.0045]`` or ``--``."""
        lo, hi = self._num(self.ci_low), self._num(self.ci_high)
        return MISSING if lo is None or hi is None else f"[{lo}, {hi}]"


class ComparisonTable(NamedTuple):
    """The filled comparison table: rows grouped by experiment, the interval's confidence."""

    groups: tuple[tuple[ComparisonRow, ...], ...]
    confidence: float
    n_runs_min: int | None
    n_runs_max: int | None

    @property
    def rows(self) -> tuple[ComparisonRow, ...]:
        """All rows, in table order."""
        return tuple(r for g in self.groups for r in g)

    @property
    def n_missing(self) -> int:
        """Rows without an interval (fewer than 2 runs for a controller)."""
        return sum(1 for r in self.rows if r.ci_low is None or r.ci_high is None)

    @property
    def n_significant(self) -> int:
        """Rows whose interval excludes 0."""
        return sum(1 for r in self.rows if r.significant)

    def confidence_label(self) -> str:
        """The level as text, e.g. ``95``."""
        return f"{self.confidence * 100:g}"

    def runs_note(self, dash: str = "--") -> str:
        """E.g. ``10 runs per controller and case`` or ``2--10 runs …``."""
        lo, hi = self.n_runs_min, self.n_runs_max
        if lo is None or hi is None:
            return "no runs"
        if lo == hi:
            return f"{lo} run{'s' if lo != 1 else ''} per controller and case"
        return f"{lo}{dash}{hi} runs per controller and case"


def format_p_value(p: float | None) -> str:
    """Two-sided p-value, scientific with 1 significant digit: ``3e-2``, ``< 1e-6`` or ``--``."""
    if p is None or not math.isfinite(p):
        return MISSING
    if p < P_FLOOR:
        return f"< {_scientific(P_FLOOR)}"
    return _scientific(p)


def _scientific(x: float) -> str:
    # "3e-2" rather than Python's "3e-02": shorter in a narrow column, same meaning.
    mantissa, exponent = f"{x:.0e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def check_compare_frame(compare_df: pd.DataFrame) -> None:
    """Raise ConfigError unless the frame has the compare columns and unique keys."""
    missing = [c for c in COMPARE_COLUMNS if c not in compare_df.columns]
    if missing:
        raise ConfigError(
            f"comparison frame lacks column(s) {', '.join(missing)}; "
            f"expected {', '.join(COMPARE_COLUMNS)}"
        )
    keys = ["experiment", "condition", "metric", "statistic"]
    dup = compare_df.duplicated(subset=keys, keep=False)
    if bool(dup.any()):
        first = compare_df.loc[dup, keys].iloc[0].tolist()
        raise ConfigError(
            f"comparison frame has {int(dup.sum())} rows with repeated keys, "
            f"e.g. {'/'.join(map(str, first))}"
        )


def _rank(value: str, known: Sequence[str]) -> tuple[int, str]:
    return (known.index(value), "") if value in known else (len(known), value)


def _decimals(metric: str, options: TableOptions) -> int:
    return options.decimals_norm_deg if _UNITS[metric] == "deg" else options.decimals_norm_m


def build_comparison_table(
    compare_df: pd.DataFrame, options: TableOptions | None = None
) -> ComparisonTable | None:
    """The comparison table of ``compare_df``; None when it has no e_lon/e_pos mean rows."""
    opts = options or TableOptions()
    check_compare_frame(compare_df)
    sel = compare_df[
        compare_df["metric"].astype(str).isin(COMPARISON_METRICS)
        & (compare_df["statistic"].astype(str) == COMPARISON_STATISTIC)
    ]
    if sel.empty:
        return None
    levels = {float(c) for c in sel["confidence"]}
    if len(levels) != 1 or not all(0.0 < c < 1.0 for c in levels):
        raise ConfigError(
            "comparison frame must hold one confidence level in (0, 1), got "
            f"{', '.join(f'{c:g}' for c in sorted(levels))}"
        )
    records = sorted(
        sel.to_dict(orient="records"),
        key=lambda r: (
            _rank(str(r["experiment"]), EXPERIMENTS),
            _rank(str(r["condition"]), CONDITIONS.get(str(r["experiment"]), ())),
            COMPARISON_METRICS.index(str(r["metric"])),
        ),
    )
    groups: dict[str, list[ComparisonRow]] = {}
    runs: list[int] = []
    previous_case: tuple[str, str] | None = None
    for r in records:
        exp, cond, metric = str(r["experiment"]), str(r["condition"]), str(r["metric"])
        n_geo, n_indi = finite_count(r["n_geo"]), finite_count(r["n_indi"])
        runs += [n for n in (n_geo, n_indi) if n is not None]
        groups.setdefault(exp, []).append(
            ComparisonRow(
                exp,
                cond,
                metric,
                finite_float(r["geo"]),
                finite_float(r["indi"]),
                finite_float(r["diff"]),
                finite_float(r["ci_low"]),
                finite_float(r["ci_high"]),
                finite_float(r["p_value"]),
                n_geo,
                n_indi,
                _decimals(metric, opts),
                (exp, cond) != previous_case,
            )
        )
        previous_case = (exp, cond)
    return ComparisonTable(
        tuple(tuple(g) for g in groups.values()),
        levels.pop(),
        min(runs) if runs else None,
        max(runs) if runs else None,
    )


def render_comparison_tex(table: ComparisonTable, options: TableOptions | None = None) -> str:
    """LaTeX source of the comparison table (a page-wide float; needs booktabs)."""
    opts = options or TableOptions()
    return (
        tex_environment()
        .get_template("comparisons.tex.j2")
        .render(table=table, placement=opts.placement, missing=MISSING, label=COMPARISON_LABEL)
    )


def render_comparison_html(table: ComparisonTable) -> str:
    """An HTML ``<table>`` fragment of the comparison table (all text escaped)."""
    return (
        html_environment().get_template("comparisons.html.j2").render(table=table, missing=MISSING)
    )


def render_comparisons(
    compare_df: pd.DataFrame, options: TableOptions | None = None
) -> dict[str, str]:
    """``{"comparisons.tex": LaTeX}``, or ``{}`` when the frame has no rows to show."""
    table = build_comparison_table(compare_df, options)
    return {} if table is None else {COMPARISON_FILE: render_comparison_tex(table, options)}
