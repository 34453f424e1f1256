"""Statistics over repeated runs (docs/metrics.md#over-repeated-runs): :class:`CampaignMetrics`.

Runs are grouped by case (experiment, controller, condition). For each case and signal metric
(``dx, dy, dz, e_roll, e_pitch, e_yaw, e_lon, e_pos``):

- ``mean`` / ``peak``: mean over runs of each run's mean / peak of the absolute signal;
- ``run_mean`` / ``run_std``: mean and standard deviation (ddof = 1) of the per-run means
  (``run_std`` is NaN with a single run);
- ``pooled_mean`` / ``pooled_std`` (``e_lon`` and ``e_pos`` only): mean and std (ddof = 1) of the
  per-sample values of all runs' windows concatenated — the paper's "norm ± std";

``n_runs`` is the number of runs, ``n_samples`` the valid window samples summed over them.
``rise_roll`` (cases with roll steps): ``mean``, ``run_mean``, ``run_std`` over runs with a
reached step (``n_runs`` those runs, ``n_samples`` their reached steps; NaN when none), and
``not_reached``: the number of roll steps never reaching 90 % (``n_samples`` all roll steps).

The public tables — contracts for the report stage:

- :meth:`CampaignMetrics.to_pandas` — exactly ``metrics.csv``: columns ``CSV_COLUMNS``, rows
  in spec order of experiment, controller, condition, then ``METRICS`` order, then
  ``STATISTICS`` order.
- :meth:`CampaignMetrics.runs_to_pandas` — per-run long table (``run_stats.RUN_COLUMNS``).
- :meth:`CampaignMetrics.windows_to_pandas` — every run's evaluation/step/load/gust windows
  (``WINDOW_COLUMNS``), for figure shading.
- :meth:`CampaignMetrics.compare` — GEO vs INDI differences with 95 % CIs (``compare.py``).
- :meth:`CampaignMetrics.to_json_dict` — the body of ``metrics.json`` (JSON-ready: NaN → None).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TypedDict

import numpy as np
import numpy.typing as npt
import pandas as pd

from fahex_analysis.errors import ConfigError
from fahex_analysis.metrics.compare import compare_controllers
from fahex_analysis.metrics.run_stats import (
    RunMetrics,
    case_sort_key,
    pooled,
    run_sort_key,
    runs_to_pandas,
)
from fahex_analysis.metrics.signals import SIGNAL_NAMES, SIGNAL_UNITS
from fahex_analysis.metrics.windows import Window

FloatArray = npt.NDArray[np.float64]

CSV_COLUMNS = [
    "experiment",
    "controller",
    "condition",
    "metric",
    "statistic",
    "value",
    "unit",
    "n_runs",
    "n_samples",
]
METRICS = (*SIGNAL_NAMES, "rise_roll")
STATISTICS = ("mean", "peak", "pooled_mean", "pooled_std", "run_mean", "run_std", "not_reached")
POOLED_METRICS = ("e_lon", "e_pos")
METRIC_UNITS: dict[str, str] = {**SIGNAL_UNITS, "rise_roll": "s"}
WINDOW_COLUMNS = [
    "experiment",
    "controller",
    "condition",
    "run",
    "kind",
    "axis",
    "t_start",
    "t_end",
    "source",
]

_DOC = "docs/metrics.md"
# Definition ids: where each number is defined in the project's docs (metrics.json contract;
# tests/test_docs_references.py checks that every anchor exists).
DEFINITIONS: dict[str, str] = {
    "dx": f"{_DOC}#position-error",
    "dy": f"{_DOC}#position-error",
    "dz": f"{_DOC}#position-error",
    "e_roll": f"{_DOC}#attitude-error",
    "e_pitch": f"{_DOC}#attitude-error",
    "e_yaw": f"{_DOC}#attitude-error",
    "e_lon": f"{_DOC}#longitudinal-attitude-error",
    "e_pos": f"{_DOC}#position-error",
    "rise_roll": f"{_DOC}#roll-rise-time",
    "window": f"{_DOC}#windows",
    "mean": f"{_DOC}#mean-peak",
    "peak": f"{_DOC}#mean-peak",
    "pooled_mean": f"{_DOC}#pooled",
    "pooled_std": f"{_DOC}#pooled",
    "run_mean": f"{_DOC}#run-level",
    "run_std": f"{_DOC}#run-level",
    "not_reached": f"{_DOC}#not-reached",
    "comparison": f"{_DOC}#comparisons",
    "numerical_rules": f"{_DOC}#numerical-rules",
}

Case = tuple[str, str, str]


def _std(values: FloatArray) -> float:
    return float(np.std(values, ddof=1)) if values.size >= 2 else math.nan


def _json_float(x: float) -> float | None:
    return None if math.isnan(x) else x


class WindowRecord(TypedDict):
    """One window as metrics.json stores it (``runs``: evaluation, steps, loads, gusts)."""

    kind: str  # windows.WindowKind value
    axis: str | None  # windows.Axis value, step windows only
    t_start: float
    t_end: float
    source: str


class WindowRow(WindowRecord):
    """One row of ``windows_to_pandas``: the window and the run it belongs to."""

    experiment: str
    controller: str
    condition: str
    run: int


class RunRecord(TypedDict):
    """One run of a case in metrics.json: identity, windows, counts and rise time."""

    run: int
    stem: str
    reference: str  # the run's ReferenceSource value: controller (reference model) or setpoint
    window: WindowRecord
    n_samples: int
    n_nan: int
    n_roll_steps: int
    n_roll_reached: int
    rise_roll: float | None
    steps: list[WindowRecord]
    loads: list[WindowRecord]
    gusts: list[WindowRecord]


class CampaignRunRecord(RunRecord):
    """A run of ``run_records`` (metrics.json ``runs``): the record with its case."""

    experiment: str
    controller: str
    condition: str


class StatisticRecord(TypedDict):
    """One statistic of one metric of a case (``to_json_dict``); NaN stored as None."""

    value: float | None
    unit: str
    n_runs: int
    n_samples: int


class CaseRecord(TypedDict):
    """One case of ``to_json_dict``: its runs and metric → statistic → record."""

    experiment: str
    controller: str
    condition: str
    n_runs: int
    runs: list[RunRecord]
    metrics: dict[str, dict[str, StatisticRecord]]


class MetricsJson(TypedDict):
    """The body ``to_json_dict`` gives (plain JSON types only)."""

    definitions: dict[str, str]
    units: dict[str, str]
    n_runs: int
    cases: list[CaseRecord]
    comparisons: list[dict[str, object]]  # compare.COMPARE_COLUMNS → str, int, float or None
    comparison_method: dict[str, str | float]


def _window_record(w: Window) -> WindowRecord:
    return {
        "kind": w.kind.value,
        "axis": None if w.axis is None else w.axis.value,
        "t_start": w.t_start,
        "t_end": w.t_end,
        "source": w.source,
    }


@dataclass(frozen=True)
class CampaignMetrics:
    """Per-run metrics of a campaign, grouped by case, and the statistics over runs."""

    runs: tuple[RunMetrics, ...]

    @classmethod
    def from_runs(cls, runs: Iterable[RunMetrics]) -> CampaignMetrics:
        """Collect runs (any order); ``ConfigError`` when one run id appears twice."""
        ordered = tuple(sorted(runs, key=lambda r: run_sort_key(r.run)))
        for a, b in itertools.pairwise(ordered):
            if a.run == b.run:
                raise ConfigError(f"run {a.run.stem} appears twice in the campaign")
        return cls(ordered)

    @property
    def cases(self) -> list[Case]:
        """The (experiment, controller, condition) cases present, in spec order."""
        return sorted({r.run.case for r in self.runs}, key=lambda c: case_sort_key(*c))

    def runs_of(self, case: Case) -> tuple[RunMetrics, ...]:
        """The runs of one case, by run index."""
        return tuple(r for r in self.runs if r.run.case == case)

    def _case_rows(self, case: Case) -> list[tuple[str, str, float, str, int, int]]:
        runs = self.runs_of(case)
        n_runs = len(runs)
        n_samples = sum(r.n_samples for r in runs)
        rows: list[tuple[str, str, float, str, int, int]] = []
        for metric in SIGNAL_NAMES:
            unit = SIGNAL_UNITS[metric]
            means = np.array([r.stats(metric).mean for r in runs], dtype=np.float64)
            peaks = np.array([r.stats(metric).peak for r in runs], dtype=np.float64)
            rows.append((metric, "mean", float(np.mean(means)), unit, n_runs, n_samples))
            rows.append((metric, "peak", float(np.mean(peaks)), unit, n_runs, n_samples))
            if metric in POOLED_METRICS:
                both = pooled([r.moments(metric) for r in runs])
                std = math.sqrt(both.m2 / (both.n - 1)) if both.n >= 2 else math.nan
                rows.append((metric, "pooled_mean", both.mean, unit, n_runs, both.n))
                rows.append((metric, "pooled_std", std, unit, n_runs, both.n))
            rows.append((metric, "run_mean", float(np.mean(means)), unit, n_runs, n_samples))
            rows.append((metric, "run_std", _std(means), unit, n_runs, n_samples))

        stepped = [r for r in runs if r.roll_steps]
        if stepped:
            rises = np.array(
                [r.rise_roll for r in stepped if r.rise_roll is not None], dtype=np.float64
            )
            n_reached = sum(r.n_roll_reached for r in stepped)
            n_steps = sum(r.n_roll_steps for r in stepped)
            mean = float(np.mean(rises)) if rises.size else math.nan
            k = int(rises.size)
            rows.append(("rise_roll", "mean", mean, "s", k, n_reached))
            rows.append(("rise_roll", "run_mean", mean, "s", k, n_reached))
            rows.append(("rise_roll", "run_std", _std(rises), "s", k, n_reached))
            rows.append(
                (
                    "rise_roll",
                    "not_reached",
                    float(n_steps - n_reached),
                    "count",
                    len(stepped),
                    n_steps,
                )
            )
        return rows

    def to_pandas(self) -> pd.DataFrame:
        """The ``metrics.csv`` table: columns ``CSV_COLUMNS`` in order, rows sorted (see module)."""
        records: list[tuple[str, str, str, str, str, float, str, int, int]] = []
        for case in self.cases:
            for metric, statistic, value, unit, n_runs, n_samples in self._case_rows(case):
                records.append((*case, metric, statistic, value, unit, n_runs, n_samples))
        columns = [*CSV_COLUMNS[:5], "value", "unit", "n_runs", "n_samples"]
        frame = pd.DataFrame(records, columns=columns)
        order = sorted(
            range(len(records)),
            key=lambda i: (
                case_sort_key(*records[i][:3]),
                METRICS.index(records[i][3]),
                STATISTICS.index(records[i][4]),
            ),
        )
        frame = frame.iloc[order].reset_index(drop=True)
        frame = frame.astype({"value": "float64", "n_runs": "int64", "n_samples": "int64"})
        for col in ("experiment", "controller", "condition", "metric", "statistic", "unit"):
            frame[col] = frame[col].astype("str")
        return frame.loc[:, CSV_COLUMNS]

    def runs_to_pandas(self) -> pd.DataFrame:
        """Per-run long table (``run_stats.RUN_COLUMNS``), in case then run order."""
        return runs_to_pandas(self.runs)

    def windows_to_pandas(self) -> pd.DataFrame:
        """Every run's windows (evaluation, steps, loads, gusts): columns ``WINDOW_COLUMNS``."""
        rows: list[WindowRow] = []
        for r in self.runs:
            for w in (r.window, *r.steps, *r.loads, *r.gusts):
                rows.append(
                    {
                        "experiment": r.run.experiment,
                        "controller": r.run.controller,
                        "condition": r.run.condition,
                        "run": r.run.run,
                        **_window_record(w),
                    }
                )
        frame = pd.DataFrame(rows, columns=WINDOW_COLUMNS)
        return frame.astype({"run": "int64", "t_start": "float64", "t_end": "float64"})

    def run_records(self) -> list[CampaignRunRecord]:
        """Per run, in case then run order: identity, windows, counts, rise time (JSON-ready)."""
        return [
            {"experiment": r.run.experiment, "controller": r.run.controller,
             "condition": r.run.condition, **_run_record(r)}
            for r in self.runs
        ]  # fmt: skip

    def compare(
        self, *, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0
    ) -> pd.DataFrame:
        """GEO vs INDI run-level differences with CIs (``compare.COMPARE_COLUMNS``)."""
        return compare_controllers(self.runs, confidence=confidence, n_boot=n_boot, seed=seed)

    def to_json_dict(
        self, *, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0
    ) -> MetricsJson:
        """The ``metrics.json`` body: definitions, units, cases (runs, windows, statistics), and
        comparisons; plain JSON types only (NaN → None)."""
        cases: list[CaseRecord] = []
        for case in self.cases:
            metrics: dict[str, dict[str, StatisticRecord]] = {}
            for metric, statistic, value, unit, n_runs, n_samples in self._case_rows(case):
                metrics.setdefault(metric, {})[statistic] = {
                    "value": _json_float(value),
                    "unit": unit,
                    "n_runs": n_runs,
                    "n_samples": n_samples,
                }
            runs = self.runs_of(case)
            cases.append(
                {
                    "experiment": case[0],
                    "controller": case[1],
                    "condition": case[2],
                    "n_runs": len(runs),
                    "runs": [_run_record(r) for r in runs],
                    "metrics": metrics,
                }
            )
        comparisons = [
            {k: (_json_float(v) if isinstance(v, float) else v) for k, v in rec.items()}
            for rec in _records(self.compare(confidence=confidence, n_boot=n_boot, seed=seed))
        ]
        return {
            "definitions": dict(DEFINITIONS),
            "units": dict(METRIC_UNITS),
            "n_runs": len(self.runs),
            "cases": cases,
            "comparisons": comparisons,
            "comparison_method": {
                "difference": "indi - geo of run-level values",
                "confidence": confidence,
                "welch": "scipy.stats.ttest_ind(equal_var=False) confidence interval",
                "bootstrap": f"percentile, {n_boot} draws, numpy default_rng({seed}) per cell",
            },
        }


def _records(frame: pd.DataFrame) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    for rec in frame.to_dict(orient="records"):
        out.append({str(k): _plain(v) for k, v in rec.items()})
    return out


def _plain(v: object) -> object:
    if isinstance(v, (np.floating, float)):
        return float(v)
    if isinstance(v, (np.integer, int)) and not isinstance(v, bool):
        return int(v)
    return v


def _run_record(r: RunMetrics) -> RunRecord:
    rise = r.rise_roll
    return {
        "run": r.run.run,
        "stem": r.run.stem,
        "reference": str(r.reference),  # controller (reference model) or setpoint
        "window": _window_record(r.window),
        "n_samples": r.n_samples,
        "n_nan": r.n_nan,
        "n_roll_steps": r.n_roll_steps,
        "n_roll_reached": r.n_roll_reached,
        "rise_roll": rise,
        "steps": [_window_record(w) for w in r.steps],
        "loads": [_window_record(w) for w in r.loads],
        "gusts": [_window_record(w) for w in r.gusts],
    }


def campaign_metrics(runs: Sequence[RunMetrics]) -> CampaignMetrics:
    """Shorthand for :meth:`CampaignMetrics.from_runs`."""
    return CampaignMetrics.from_runs(runs)
