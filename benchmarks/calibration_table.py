"""The study's target cells against campaigns: study, twin before, twin after, ratios.

Reads a targets file (``data/calibration/study_tables_1_3.toml``) and the metrics.csv of one or
two reports (e.g. a full campaign of the twin before and after its calibration) and prints a
Markdown table — one row per cell, the twin's value and its ratio to the study's for each
campaign — and the share of cells within 1.5× and 2× (docs/simulator.md#shipped-calibration):

    python benchmarks/calibration_table.py data/calibration/study_tables_1_3.toml \\
        before/report/metrics.csv after/report/metrics.csv
"""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path

from study_findings import read_metrics  # this folder's metrics.csv reader (run as a script)


def share_within(ratios: list[float], factor: float) -> float:
    return sum(1 / factor <= r <= factor for r in ratios if math.isfinite(r)) / len(ratios)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("targets", type=Path)
    parser.add_argument("metrics", type=Path, nargs="+", help="metrics.csv of each campaign")
    args = parser.parse_args(argv)
    cells = tomllib.loads(args.targets.read_text(encoding="utf-8"))["cells"]
    campaigns = [read_metrics(p) for p in args.metrics]
    names = ["before", "after"] if len(campaigns) == 2 else [str(p) for p in args.metrics]
    head = "| case | metric | study | " + " | ".join(f"{n} | ratio" for n in names) + " |"
    print(head)
    print("|" + " --- |" * (3 + 2 * len(campaigns)))
    ratios: list[list[float]] = [[] for _ in campaigns]
    for c in cells:
        key = (c["experiment"], c["controller"], c["condition"], c["metric"], c["statistic"])
        row = [f"{key[0]} {key[1].upper()} {key[2]}", f"{key[3]} {key[4]}", f"{c['value']:g}"]
        for i, values in enumerate(campaigns):
            v = values.get(key, math.nan)
            r = v / c["value"]
            ratios[i].append(r)
            row += [f"{v:.3g}", f"{r:.2f}"]
        print("| " + " | ".join(row) + " |")
    for name, rs in zip(names, ratios, strict=True):
        ln2 = sum(math.log(r) ** 2 for r in rs if r > 0 and math.isfinite(r))
        print(
            f"{name}: {100 * share_within(rs, 1.5):.0f} % of {len(rs)} cells within 1.5×, "
            f"{100 * share_within(rs, 2.0):.0f} % within 2×; Σ ln² = {ln2:.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
