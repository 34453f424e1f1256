"""The study's findings (docs/experiments.md#findings) checked on a campaign's metrics.csv.

Each finding of the study is split into directional checks that the numbers of one report can
decide: "INDI tracks attitude more accurately in exp1" becomes one comparison per angle and
condition. A check reads only metrics.csv (the report's per-case statistics, docs/report.md), so
any campaign — the twin's or a lab's — can be scored:

    fahex-sim campaign --runs 10 --out logs --jobs 2
    fahex-report logs --out report --jobs 2
    fahex-sim campaign --runs 10 --out logs --jobs 2 2> sim.log   # (the per-run lines: stderr)
    python benchmarks/study_findings.py report/metrics.csv [--compare other/metrics.csv] \
        [--sim-log sim.log [--sim-log other-sim.log]]

Finding 1 (every case flown stably) comes from fahex-sim's per-run lines (``--sim-log``): runs
that ended ``ok`` (not diverged), and per case the largest share of saturated ticks and tilt.
Prints one line per check (the numbers compared, pass/FAIL) and the count per finding; with
``--compare`` both campaigns side by side (e.g. the twin before and after a calibration).
Statistics: ``mean``/``peak`` are the mean over runs of each run's mean/peak; ``e_lon`` and
``e_pos`` use the pooled mean over the case's samples (the report's tables 2, 5 and 6).
"""

from __future__ import annotations

import argparse
import csv
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

Cell = tuple[str, str, str, str, str]  # experiment, controller, condition, metric, statistic
Values = dict[Cell, float]

RATES = ("500hz", "250hz", "125hz", "62.5hz", "50hz")
NOISE = ("noise0", "noise1", "noise3", "noise7", "noise15", "noise31")


def read_metrics(path: Path) -> Values:
    """metrics.csv → {(experiment, controller, condition, metric, statistic): value}."""
    out: Values = {}
    with path.open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            value = float(row["value"]) if row["value"] else math.nan
            key = (row["experiment"], row["controller"], row["condition"])
            out[(*key, row["metric"], row["statistic"])] = value
    return out


def stat(metric: str) -> str:
    return "pooled_mean" if metric in ("e_lon", "e_pos") else "mean"


@dataclass(frozen=True)
class Check:
    finding: int
    text: str
    cells: tuple[Cell, ...]
    holds: Callable[[list[float]], bool]
    rule: str  # how the values are compared, printed beside them


def less(a: Cell, b: Cell, finding: int, text: str) -> Check:
    return Check(finding, text, (a, b), lambda v: v[0] < v[1], "<")


def cell(exp: str, ctrl: str, cond: str, metric: str, statistic: str | None = None) -> Cell:
    return (exp, ctrl, cond, metric, statistic or stat(metric))


def checks() -> list[Check]:
    out: list[Check] = []
    # 2. exp1: INDI tracks attitude more accurately; GEO larger position errors; with 0.5 c_f GEO
    # slower, less accurate, larger vertical offset; INDI close to its nominal response.
    for cond in ("nominal", "cf0.5"):
        for angle in ("e_roll", "e_pitch", "e_yaw"):
            out.append(
                less(
                    cell("exp1", "indi", cond, angle),
                    cell("exp1", "geo", cond, angle),
                    2,
                    f"exp1 {cond}: INDI {angle} mean < GEO",
                )
            )
        out.append(
            less(
                cell("exp1", "indi", cond, "e_pos"),
                cell("exp1", "geo", cond, "e_pos"),
                2,
                f"exp1 {cond}: INDI e_pos < GEO",
            )
        )
    for metric, text in (
        ("rise_roll", "exp1: GEO slower with 0.5 c_f (roll rise time grows)"),
        ("e_lon", "exp1: GEO less accurate with 0.5 c_f (e_lon grows)"),
        ("dz", "exp1: GEO's vertical offset grows with 0.5 c_f"),
    ):
        geo = (cell("exp1", "geo", "nominal", metric), cell("exp1", "geo", "cf0.5", metric))
        out.append(less(*geo, 2, text))
    for metric in ("rise_roll", "e_lon"):
        out.append(
            Check(
                2,
                f"exp1: INDI {metric} with 0.5 c_f within 25 % of nominal",
                (cell("exp1", "indi", "cf0.5", metric), cell("exp1", "indi", "nominal", metric)),
                lambda v: abs(v[0] / v[1] - 1.0) <= 0.25,
                "ratio-1 ≤ 0.25",
            )
        )
    # 3. exp2: INDI a brief ≈ ±1° transient and small position error; GEO holds a pitch
    # deviation and a large position offset.
    out.append(
        Check(
            3,
            "exp2: INDI's pitch transient is brief and ≈ 1° (peak ≤ 2°)",
            (cell("exp2", "indi", "nominal", "e_pitch", "peak"),),
            lambda v: v[0] <= 2.0,
            "≤ 2",
        )
    )
    out.append(
        less(
            cell("exp2", "indi", "nominal", "e_pitch"),
            cell("exp2", "geo", "nominal", "e_pitch"),
            3,
            "exp2: GEO holds a pitch deviation (mean |e_θ| above INDI's)",
        )
    )
    for axis in ("dx", "dz"):
        out.append(
            less(
                cell("exp2", "indi", "nominal", axis),
                cell("exp2", "geo", "nominal", axis),
                3,
                f"exp2: GEO's position offset larger ({axis} mean)",
            )
        )
    out.append(
        Check(
            3,
            "exp2: INDI's position error small (pooled e_pos ≤ 0.02 m)",
            (cell("exp2", "indi", "nominal", "e_pos"),),
            lambda v: v[0] <= 0.02,
            "≤ 0.02",
        )
    )
    # 4. exp3: similar position tracking; under gust GEO's attitude errors grow more.
    for cond in ("nominal", "gust"):
        out.append(
            Check(
                4,
                f"exp3 {cond}: similar position tracking (e_pos within 3×)",
                (cell("exp3", "geo", cond, "e_pos"), cell("exp3", "indi", cond, "e_pos")),
                lambda v: 1 / 3 <= v[0] / v[1] <= 3.0,
                "ratio in [1/3, 3]",
            )
        )
    for angle in ("e_roll", "e_pitch"):
        out.append(
            Check(
                4,
                f"exp3: the gust raises GEO's {angle} mean more than INDI's",
                (
                    cell("exp3", "geo", "gust", angle),
                    cell("exp3", "geo", "nominal", angle),
                    cell("exp3", "indi", "gust", angle),
                    cell("exp3", "indi", "nominal", angle),
                ),
                lambda v: v[0] - v[1] > v[2] - v[3],
                "Δgeo > Δindi",
            )
        )
    # 5. exp4: INDI's attitude error grows at low rates, 50 Hz clearly worst, above GEO's at
    # 50 Hz; INDI's position error far below GEO's at every rate.
    out.append(
        Check(
            5,
            "exp4: INDI's e_lon at 50 Hz ≥ 1.5 × at 500 Hz",
            (cell("exp4", "indi", "50hz", "e_lon"), cell("exp4", "indi", "500hz", "e_lon")),
            lambda v: v[0] >= 1.5 * v[1],
            "ratio ≥ 1.5",
        )
    )
    out.append(
        Check(
            5,
            "exp4: 50 Hz is INDI's worst rate (e_lon)",
            tuple(cell("exp4", "indi", r, "e_lon") for r in RATES),
            lambda v: v[-1] == max(v),
            "last = max",
        )
    )
    out.append(
        less(
            cell("exp4", "geo", "50hz", "e_lon"),
            cell("exp4", "indi", "50hz", "e_lon"),
            5,
            "exp4: INDI's e_lon above GEO's at 50 Hz",
        )
    )
    for rate in RATES:
        out.append(
            Check(
                5,
                f"exp4 {rate}: INDI's e_pos far below GEO's (≤ GEO/3)",
                (cell("exp4", "indi", rate, "e_pos"), cell("exp4", "geo", rate, "e_pos")),
                lambda v: v[0] <= v[1] / 3,
                "≤ 1/3",
            )
        )
    # 6. exp5: INDI lower angle and position norms at every level; both grow with noise.
    for level in NOISE:
        for metric in ("e_lon", "e_pos"):
            out.append(
                less(
                    cell("exp5", "indi", level, metric),
                    cell("exp5", "geo", level, metric),
                    6,
                    f"exp5 {level}: INDI {metric} < GEO",
                )
            )
    for ctrl in ("geo", "indi"):
        for metric in ("e_lon", "e_pos"):
            out.append(
                less(
                    cell("exp5", ctrl, "noise0", metric),
                    cell("exp5", ctrl, "noise31", metric),
                    6,
                    f"exp5: {ctrl.upper()} {metric} grows with noise (0 → 31)",
                )
            )
    # 7. GEO's position error a steady offset of tenths of a metre, INDI's mm to cm.
    for exp, cond in (
        ("exp1", "nominal"),
        ("exp2", "nominal"),
        ("exp4", "500hz"),
        ("exp5", "noise0"),
    ):
        out.append(
            Check(
                7,
                f"{exp} {cond}: GEO's e_pos ≥ 0.1 m",
                (cell(exp, "geo", cond, "e_pos"),),
                lambda v: v[0] >= 0.1,
                "≥ 0.1",
            )
        )
        out.append(
            Check(
                7,
                f"{exp} {cond}: INDI's e_pos ≤ 0.05 m",
                (cell(exp, "indi", cond, "e_pos"),),
                lambda v: v[0] <= 0.05,
                "≤ 0.05",
            )
        )
    return out


def evaluate(check: Check, values: Values) -> tuple[list[float], bool | None]:
    got = [values.get(c, math.nan) for c in check.cells]
    if not all(math.isfinite(v) for v in got):
        return got, None
    return got, bool(check.holds(got))


def _fmt(got: list[float], ok: bool | None) -> str:
    numbers = ", ".join(f"{v:.4g}" for v in got)
    verdict = "missing" if ok is None else ("pass" if ok else "FAIL")
    return f"{numbers} {verdict}"


RUN_LINE = re.compile(
    r"^(exp\d)_(geo|indi)_(\S+)_run(\d+): .*saturated ([\d.]+) % of ticks.*"
    r"max tilt ([\d.]+)°, (\w+)"
)


def stability(path: Path) -> tuple[int, int, dict[tuple[str, str, str], tuple[float, float]]]:
    """(runs ok, runs, per case (largest saturated %, largest tilt °)) from a fahex-sim log."""
    ok = total = 0
    cases: dict[tuple[str, str, str], tuple[float, float]] = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        m = RUN_LINE.match(line)
        if m is None:
            continue
        total += 1
        ok += m.group(7) == "ok"
        key = (m.group(1), m.group(2), m.group(3))
        sat, tilt = cases.get(key, (0.0, 0.0))
        cases[key] = (max(sat, float(m.group(5))), max(tilt, float(m.group(6))))
    return ok, total, cases


def print_stability(paths: list[Path]) -> None:
    found = [stability(p) for p in paths]
    keys = sorted({k for _, _, c in found for k in c})
    for key in keys:
        cols = [
            f"sat ≤ {c[key][0]:.1f} %, tilt ≤ {c[key][1]:.1f}°" if key in c else "-"
            for _, _, c in found
        ]
        print(f"[1] {'/'.join(key)}: " + " | ".join(cols))
    print("finding 1: " + " | ".join(f"{ok}/{n} runs flown stably" for ok, n, _ in found))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("metrics", type=Path, help="a report's metrics.csv")
    parser.add_argument("--compare", type=Path, help="a second metrics.csv, printed beside")
    parser.add_argument(
        "--sim-log",
        type=Path,
        action="append",
        default=[],
        help="fahex-sim's output for the campaign (finding 1); twice with --compare",
    )
    args = parser.parse_args(argv)
    if args.sim_log:
        print_stability(args.sim_log)
    campaigns = [read_metrics(args.metrics)]
    if args.compare:
        campaigns.append(read_metrics(args.compare))
    all_checks = checks()
    totals = [[0, 0] for _ in campaigns]
    per_finding: dict[int, list[list[int]]] = {}
    for check in all_checks:
        columns = []
        for i, values in enumerate(campaigns):
            got, ok = evaluate(check, values)
            columns.append(_fmt(got, ok))
            counts = per_finding.setdefault(check.finding, [[0, 0] for _ in campaigns])
            counts[i][1] += 1
            totals[i][1] += 1
            if ok:
                counts[i][0] += 1
                totals[i][0] += 1
        print(f"[{check.finding}] {check.text} ({check.rule}): " + " | ".join(columns))
    for finding, counts in sorted(per_finding.items()):
        print(f"finding {finding}: " + " | ".join(f"{a}/{b}" for a, b in counts))
    print("all: " + " | ".join(f"{a}/{b} checks hold" for a, b in totals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
