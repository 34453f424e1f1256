"""Two runs metric by metric: a flown log and its re-flight in the twin (fahex-report --compare).

Every run-level statistic of :class:`~fahex_analysis.metrics.RunMetrics` (``to_pandas``: mean and
peak of each error signal, the roll rise time and its step counts) for both runs, their difference
(reflown − flown) and ratio (reflown / flown; NaN when the flown is 0 or missing). Written as
``compare.csv``, ``compare.tex`` (the report's table layout, ``\\input``-able, booktabs) and
``index.html``, staged and swapped into place like a report folder
(docs/simulator.md#re-flying-a-log).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import NamedTuple

import pandas as pd
from markupsafe import Markup

import fahex_analysis
from fahex_analysis.flightlog import RunId
from fahex_analysis.metrics import RunMetrics
from fahex_analysis.report.tables import (
    Cell,
    Header,
    TableData,
    TableRow,
    TableSpec,
    html_environment,
    render_table_html,
    tex_environment,
)

COMPARE_COLUMNS = ["metric", "statistic", "unit", "flown", "reflown", "diff", "ratio"]
CSV_NAME, TEX_NAME, HTML_NAME = "compare.csv", "compare.tex", "index.html"
# Decimals per unit in the rendered tables: hover errors are millimetres and hundredths of a degree.
_DECIMALS = {"m": 4, "deg": 3, "s": 3, "count": 0}
_RATIO_DECIMALS = 3
_LABELS_TEX = {
    "dx": r"$|\Delta x|$", "dy": r"$|\Delta y|$", "dz": r"$|\Delta z|$",
    "e_roll": r"$|e_\phi|$", "e_pitch": r"$|e_\theta|$", "e_yaw": r"$|e_\psi|$",
    "e_lon": r"$e_{\mathrm{lon}}$", "e_pos": r"$e_{\mathrm{pos}}$", "rise_roll": "Roll rise time",
}  # fmt: skip
_LABELS_HTML = {
    "dx": "|Δx|", "dy": "|Δy|", "dz": "|Δz|", "e_roll": "|e_φ|", "e_pitch": "|e_θ|",
    "e_yaw": "|e_ψ|", "e_lon": "e_lon", "e_pos": "e_pos", "rise_roll": "Roll rise time",
}  # fmt: skip


class MetricPair(NamedTuple):
    """One run-level statistic of both runs (unit of the metric; NaN = not computed)."""

    metric: str
    statistic: str
    unit: str
    flown: float
    reflown: float

    @property
    def diff(self) -> float:
        """reflown − flown."""
        return self.reflown - self.flown

    @property
    def ratio(self) -> float:
        """reflown / flown; NaN when flown is 0 or either is missing."""
        if not (math.isfinite(self.flown) and math.isfinite(self.reflown)) or self.flown == 0:
            return math.nan
        return self.reflown / self.flown


class RunComparison(NamedTuple):
    """Two runs' run-level metrics side by side, in the metrics' own order."""

    flown: RunId
    reflown: RunId
    flown_label: str  # e.g. "flown"
    reflown_label: str  # e.g. "re-flown"
    rows: tuple[MetricPair, ...]

    def to_pandas(self) -> pd.DataFrame:
        """One row per (metric, statistic), columns ``COMPARE_COLUMNS``."""
        frame = pd.DataFrame(
            [
                (r.metric, r.statistic, r.unit, r.flown, r.reflown, r.diff, r.ratio)
                for r in self.rows
            ],
            columns=COMPARE_COLUMNS,
        )
        return frame.astype({c: "float64" for c in COMPARE_COLUMNS[3:]})

    def pair(self, metric: str, statistic: str) -> MetricPair:
        """The row of ``metric``/``statistic``; KeyError naming the known rows."""
        for r in self.rows:
            if (r.metric, r.statistic) == (metric, statistic):
                return r
        known = ", ".join(f"{r.metric}/{r.statistic}" for r in self.rows)
        raise KeyError(f"no {metric}/{statistic} in the comparison; known: {known}")


def compare_run_metrics(
    flown: RunMetrics,
    reflown: RunMetrics,
    *,
    flown_label: str = "flown",
    reflown_label: str = "re-flown",
) -> RunComparison:
    """Every run-level statistic of ``flown`` and ``reflown`` (rows of either, flown's order)."""

    def values(frame: pd.DataFrame) -> dict[tuple[str, str], tuple[str, float]]:
        cols = (frame.metric, frame.statistic, frame.unit, frame.value)
        return {(m, s): (u, float(v)) for m, s, u, v in zip(*cols, strict=True)}

    values_a, values_b = values(flown.to_pandas()), values(reflown.to_pandas())
    keys = list(values_a) + [k for k in values_b if k not in values_a]
    rows = []
    for key in keys:
        unit = (values_a.get(key) or values_b[key])[0]
        va = values_a.get(key, (unit, math.nan))[1]
        vb = values_b.get(key, (unit, math.nan))[1]
        rows.append(MetricPair(key[0], key[1], unit, va, vb))
    return RunComparison(flown.run, reflown.run, flown_label, reflown_label, tuple(rows))


def _number(value: float) -> float | None:
    return value if math.isfinite(value) else None


def comparison_table(comparison: RunComparison) -> TableData:
    """The comparison in the report's table layout: rows (metric, statistic), four columns."""

    def head(tex: str, html: str) -> Header:
        return Header(tex, html, {})

    columns = (
        head(comparison.flown_label.capitalize(), comparison.flown_label.capitalize()),
        head(comparison.reflown_label.capitalize(), comparison.reflown_label.capitalize()),
        head(r"Difference", "Difference"),
        head(r"Ratio", "Ratio"),
    )
    groups: dict[str, list[TableRow]] = {}
    for r in comparison.rows:
        unit = "" if r.unit == "count" else f" [{r.unit}]"
        stat = r.statistic.replace("_", " ")
        header = Header(
            f"{_LABELS_TEX.get(r.metric, r.metric)} {stat}{unit}",
            f"{_LABELS_HTML.get(r.metric, r.metric)} {stat}{unit}",
            {},
        )
        d = _DECIMALS.get(r.unit, 4)
        cells = (
            Cell(_number(r.flown), None, d, False),
            Cell(_number(r.reflown), None, d, False),
            Cell(_number(r.diff), None, d, False),
            Cell(_number(r.ratio), None, _RATIO_DECIMALS, False),
        )
        groups.setdefault(r.metric, []).append(TableRow(header, cells))
    spec = TableSpec(
        number=0,
        name="compare",
        experiment=comparison.flown.experiment,
        title=f"{comparison.flown.stem} ({comparison.flown_label}) vs {comparison.reflown.stem} "
        f"({comparison.reflown_label})",
        template="compare_runs.tex.j2",
        label="tab:compare",
        row_title=Header("Metric", "Metric", {}),
        row_groups=(),
        columns=columns,
    )
    n_missing = sum(1 for g in groups.values() for row in g for c in row.cells if c.value is None)
    return TableData(spec, tuple(tuple(g) for g in groups.values()), 1, 1, n_missing)


def render_comparison_tex(comparison: RunComparison) -> str:
    """LaTeX source of the comparison table (a ``table`` float; needs booktabs)."""
    table = comparison_table(comparison)
    return (
        tex_environment()
        .get_template("compare_runs.tex.j2")
        .render(table=table, placement="t", missing="--", comparison=comparison)
    )


def render_comparison_html(comparison: RunComparison) -> str:
    """A standalone HTML page with the comparison table (all text escaped)."""
    fragment = render_table_html(comparison_table(comparison))
    return (
        html_environment()
        .get_template("compare_runs.html.j2")
        .render(
            table_html=Markup(fragment),  # rendered by the autoescaping table template
            comparison=comparison,
            tool_version=fahex_analysis.__version__,
        )
    )


def write_comparison_csv(comparison: RunComparison, path: Path) -> Path:
    """compare.csv: ``COMPARE_COLUMNS``, round-trip floats, NaN as an empty cell."""
    from fahex_analysis.report.outputs import csv_text, format_float

    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(COMPARE_COLUMNS)
        for r in comparison.rows:
            writer.writerow(
                [
                    csv_text(r.metric),
                    csv_text(r.statistic),
                    csv_text(r.unit),
                    *(format_float(_number(v)) for v in (r.flown, r.reflown, r.diff, r.ratio)),
                ]
            )
    return path


def write_comparison(comparison: RunComparison, out_dir: Path) -> Path:
    """Write compare.csv, compare.tex and index.html to ``out_dir`` (staged, swapped in)."""
    from fahex_analysis.report.outputs import staged_report

    out_dir = Path(out_dir).absolute()
    with staged_report(out_dir) as staging:
        write_comparison_csv(comparison, staging / CSV_NAME)
        (staging / TEX_NAME).write_text(render_comparison_tex(comparison), encoding="utf-8")
        (staging / HTML_NAME).write_text(render_comparison_html(comparison), encoding="utf-8")
    return out_dir
