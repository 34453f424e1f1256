"""Golden table files: fixed metrics/comparison frames, their rendered tables, regeneration.

``tests/golden/table*.tex`` are the six tables rendered from ``golden_metrics_frame()`` and
``tests/golden/comparisons.tex`` the GEO vs INDI table rendered from ``golden_compare_frame()``;
``tests/test_report_tables.py`` and ``tests/test_report_comparisons.py`` check that the current
code still renders them byte for byte. After an intended change of the layout or wording,
regenerate them and review the diff::

    python -m fahex_analysis.report.golden --update     # rewrite tests/golden/*.tex
    python -m fahex_analysis.report.golden              # exit 1 and list stale files, if any

This is a maintainer's script for the source checkout, not part of the installed CLI.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from fahex_analysis.flightlog import CONDITIONS
from fahex_analysis.metrics.compare import COMPARE_COLUMNS
from fahex_analysis.report.comparisons import render_comparisons
from fahex_analysis.report.definitions import METRIC_DEFINITIONS, METRICS_COLUMNS
from fahex_analysis.report.tables import render_tables

GOLDEN_DIR = Path(__file__).resolve().parent.parent / "tests" / "golden"

# Cells deliberately left out of the golden frame, so the files show the "--" gaps.
_OMITTED = {
    ("exp1", "indi", "cf0.5", "rise_roll", "mean"),
    ("exp4", "geo", "62.5hz", "e_pos", "pooled_mean"),
    ("exp4", "geo", "62.5hz", "e_pos", "pooled_std"),
}


def golden_metrics_frame() -> pd.DataFrame:
    """A deterministic metrics frame covering every table cell (a few left out or NaN)."""
    rows: list[tuple[object, ...]] = []
    plan = {
        "exp1": (("dx", "dy", "dz", "e_roll", "e_pitch", "e_yaw"), ("mean", "peak")),
        "exp2": (("dx", "dy", "dz", "e_roll", "e_pitch", "e_yaw"), ("mean", "peak")),
        "exp3": (("e_roll", "e_pitch", "e_yaw"), ("mean", "peak")),
    }
    pooled = ("pooled_mean", "pooled_std", "run_mean", "run_std")
    for e, (exp, conditions) in enumerate(CONDITIONS.items()):
        for c, ctrl in enumerate(("geo", "indi")):
            for k, cond in enumerate(conditions):
                n_runs = 9 if (exp, ctrl, cond) == ("exp5", "geo", "noise31") else 10
                cells: list[tuple[str, str]] = []
                if exp in plan:
                    metrics, stats = plan[exp]
                    cells += [(m, s) for m in metrics for s in stats]
                if exp == "exp1":
                    cells.append(("rise_roll", "mean"))
                if exp in ("exp1", "exp4", "exp5"):
                    cells += [(m, s) for m in ("e_lon", "e_pos") for s in pooled]
                for j, (metric, stat) in enumerate(cells):
                    if (exp, ctrl, cond, metric, stat) in _OMITTED:
                        continue
                    # Distinct, exactly representable-ish values that exercise rounding.
                    value = (1 + e) * 0.1 + (1 + c) * 0.0131 + k * 0.00517 + j * 0.000733
                    if stat.endswith("std"):
                        value /= 7.0
                    if (exp, ctrl, cond, stat) == ("exp5", "indi", "noise15", "pooled_std"):
                        value = float("nan")  # a std that could not be computed
                    n_samples = 2500 * n_runs if stat.startswith("pooled") else 2500
                    unit = METRIC_DEFINITIONS[metric].unit
                    rows.append((exp, ctrl, cond, metric, stat, value, unit, n_runs, n_samples))
    return pd.DataFrame(rows, columns=list(METRICS_COLUMNS))


_NAN = float("nan")

# (experiment, condition, metric, statistic, geo, indi, ci_low, ci_high, p, n_geo, n_indi):
# each row exercises one rendering case; rows other than e_lon/e_pos "mean" must not appear.
_COMPARE_ROWS: tuple[
    tuple[str, str, str, str, float, float, float, float, float, int, int], ...
] = (
    # INDI clearly better: interval below 0, p far below the floor -> bold, "< 1e-6"
    ("exp1", "nominal", "e_lon", "mean", 1.23456, 0.61234, -0.70123, -0.54321, 3.2e-9, 10, 10),
    # interval straddles 0 -> not marked
    ("exp1", "nominal", "e_pos", "mean", 0.012345, 0.011987, -0.00145, 0.00073, 0.4567, 10, 10),
    ("exp1", "nominal", "e_pos", "peak", 0.05, 0.04, -0.02, -0.001, 0.01, 10, 10),
    # INDI worse under c_f mismatch: interval above 0 -> bold
    ("exp1", "cf0.5", "e_lon", "mean", 1.5, 1.75, 0.04567, 0.45433, 0.0213, 10, 10),
    ("exp1", "cf0.5", "e_pos", "mean", 0.02468, 0.01357, -0.01234, -0.00988, 4.9e-6, 10, 10),
    ("exp2", "nominal", "dx", "mean", 0.01, 0.02, 0.005, 0.015, 0.001, 10, 10),
    # both controllers without spread: degenerate interval [diff, diff], p undefined
    ("exp4", "50hz", "e_lon", "mean", 2.0, 1.0, -1.0, -1.0, _NAN, 3, 3),
    ("exp4", "50hz", "e_pos", "mean", 0.03, 0.03, 0.0, 0.0, _NAN, 3, 3),
    # one run of GEO: no interval, no p
    ("exp5", "noise31", "e_lon", "mean", 0.9, 0.8, _NAN, _NAN, _NAN, 1, 10),
    ("exp5", "noise31", "e_pos", "mean", 0.0101, 0.0099, _NAN, _NAN, _NAN, 1, 10),
)


def golden_compare_frame() -> pd.DataFrame:
    """A deterministic ``CampaignMetrics.compare()`` frame covering each rendering case."""
    rows = [
        {
            "experiment": exp,
            "condition": cond,
            "metric": metric,
            "statistic": stat,
            "unit": METRIC_DEFINITIONS[metric].unit,
            "geo": geo,
            "indi": indi,
            "diff": indi - geo,
            "ci_low": low,
            "ci_high": high,
            "p_value": p,
            "boot_low": low,
            "boot_high": high,
            "n_geo": n_geo,
            "n_indi": n_indi,
            "confidence": 0.95,
        }
        for exp, cond, metric, stat, geo, indi, low, high, p, n_geo, n_indi in _COMPARE_ROWS
    ]
    return pd.DataFrame(rows, columns=COMPARE_COLUMNS)


def rendered_golden() -> dict[str, str]:
    """File name → LaTeX of every golden table (the six and the comparisons), default options."""
    return {**render_tables(golden_metrics_frame()), **render_comparisons(golden_compare_frame())}


def stale_files(directory: Path = GOLDEN_DIR) -> list[str]:
    """Golden files that are missing or differ from the current rendering."""
    stale = []
    for name, text in rendered_golden().items():
        path = directory / name
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            stale.append(name)
    return stale


def update(directory: Path = GOLDEN_DIR) -> list[Path]:
    """Rewrite the golden files in ``directory``; return the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in rendered_golden().items():
        path = directory / name
        path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """Check (default) or ``--update`` the golden table files; 0 when current."""
    parser = argparse.ArgumentParser(prog="python -m fahex_analysis.report.golden")
    parser.add_argument("--update", action="store_true", help="rewrite the golden files")
    parser.add_argument("--dir", type=Path, default=GOLDEN_DIR, help="golden folder")
    args = parser.parse_args(argv)
    if args.update:
        for path in update(args.dir):
            print(f"wrote {path}")
        return 0
    stale = stale_files(args.dir)
    for name in stale:
        print(f"stale: {args.dir / name}", file=sys.stderr)
    if stale:
        print("regenerate with: python -m fahex_analysis.report.golden --update", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
