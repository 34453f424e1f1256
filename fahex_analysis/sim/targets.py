"""Calibration targets: published numbers of the study, one cell per (case, metric, statistic).

A targets file is TOML (docs/simulator.md#calibration)::

    description = "Study, tables 1 and 3"      # optional, free text
    study_runs = 10                             # optional: runs per case behind the numbers
    cells = [
      { experiment = "exp1", controller = "geo", condition = "nominal", metric = "dx",
        statistic = "mean", value = 0.08 },
    ]
    limits = [                                  # optional: one-sided bounds, no numbers to fit
      { experiment = "exp4", controller = "indi", condition = "50hz", metric = "e_lon",
        statistic = "peak", at_most = 15.0 },
    ]

A limit states what a study reports without a number to fit — "every case flew stably" — as a
bound the twin must not exceed; it costs nothing while it holds.

The identifiers are those of ``metrics.csv`` (docs/metrics.md): the metric and statistic names
are given by the caller (the metrics stage owns them; the core may not import it), so an unknown
one is refused with a line naming the file, the cell and the known names.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONDITIONS, CONTROLLERS, EXPERIMENTS
from fahex_analysis.vehicle import read_config_toml

CellKey = tuple[str, str, str, str, str]  # experiment, controller, condition, metric, statistic
Case = tuple[str, str, str]
CELL_KEYS = ("experiment", "controller", "condition", "metric", "statistic", "value")
LIMIT_KEYS = (*CELL_KEYS[:5], "at_most")
_TOP_KEYS = ("description", "study_runs", "cells", "limits")


@dataclass(frozen=True)
class Cell:
    """One published number the twin must reproduce (``value`` in the metric's unit)."""

    experiment: str
    controller: str
    condition: str
    metric: str
    statistic: str
    value: float  # the study's number; for a limit, the bound the twin must stay at or below
    limit: bool = False

    @property
    def key(self) -> CellKey:
        """The metrics.csv key of this number."""
        return (self.experiment, self.controller, self.condition, self.metric, self.statistic)

    @property
    def case(self) -> Case:
        """The (experiment, controller, condition) the twin must fly for it."""
        return (self.experiment, self.controller, self.condition)

    def label(self) -> str:
        """``exp1/geo/nominal dx mean`` (for messages and tables)."""
        return (
            f"{self.experiment}/{self.controller}/{self.condition} {self.metric} {self.statistic}"
        )


@dataclass(frozen=True)
class Targets:
    """The cells of one targets file, its path and the sha256 of its bytes."""

    path: Path
    sha256: str
    cells: tuple[Cell, ...]
    description: str = ""
    study_runs: int | None = None
    limits: tuple[Cell, ...] = ()

    @property
    def cases(self) -> tuple[Case, ...]:
        """The cases the cells and limits need, in first-mention order."""
        return tuple(dict.fromkeys(c.case for c in (*self.cells, *self.limits)))


def _cell_problem(
    raw: object, known: Mapping[str, Sequence[str]], keys: tuple[str, ...] = CELL_KEYS
) -> str | None:
    """Why one raw cell (or limit, with LIMIT_KEYS) cannot be a Cell (None when it can)."""
    what = "a limit" if keys == LIMIT_KEYS else "a cell"
    if not isinstance(raw, dict):
        return f"must be a table with keys {', '.join(keys)}, got {raw!r}"
    missing = [k for k in keys if k not in raw]
    extra = sorted(set(raw) - set(keys))
    if missing or extra:
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"unknown keys {', '.join(extra)}"] if extra else []
        )
        return f"{'; '.join(parts)} ({what} has exactly {', '.join(keys)})"
    exp, ctrl, cond = raw["experiment"], raw["controller"], raw["condition"]
    metric, stat, value = raw["metric"], raw["statistic"], raw[keys[-1]]
    if exp not in EXPERIMENTS:
        return f"experiment {exp!r} is not one of {', '.join(EXPERIMENTS)}"
    if ctrl not in CONTROLLERS:
        return f"controller {ctrl!r} is not one of {', '.join(CONTROLLERS)}"
    if cond not in CONDITIONS[exp]:
        return f"condition {cond!r} is not one of {exp}'s ({', '.join(CONDITIONS[exp])})"
    if metric not in known:
        return f"unknown metric {metric!r}; known metrics: {', '.join(known)}"
    if stat not in known[metric]:
        return (
            f"statistic {stat!r} does not exist for metric {metric!r}; "
            f"known for it: {', '.join(known[metric])}"
        )
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{keys[-1]} must be a number, got {value!r}"
    if not (math.isfinite(value) and value > 0):
        return f"{keys[-1]} must be finite and > 0 (the objective is a log-ratio), got {value!r}"
    return None


def _read_cells(
    path: Path, items: list[object], known: Mapping[str, Sequence[str]], *, limits: bool
) -> list[Cell]:
    keys, noun = (LIMIT_KEYS, "limit") if limits else (CELL_KEYS, "cell")
    cells: list[Cell] = []
    seen: dict[CellKey, int] = {}
    for i, item in enumerate(items, start=1):
        problem = _cell_problem(item, known, keys)
        if problem is not None:
            ident = ""
            if isinstance(item, dict):
                ident = " (" + "/".join(str(item.get(k, "?")) for k in keys[:5]) + ")"
            raise ConfigError(f"{path}: {noun} {i}{ident}: {problem}")
        assert isinstance(item, dict)
        cell = Cell(
            experiment=str(item["experiment"]),
            controller=str(item["controller"]),
            condition=str(item["condition"]),
            metric=str(item["metric"]),
            statistic=str(item["statistic"]),
            value=float(item[keys[-1]]),
            limit=limits,
        )
        if cell.key in seen:
            raise ConfigError(
                f"{path}: {noun} {i} ({cell.label()}) repeats {noun} {seen[cell.key]}; "
                "give each number once"
            )
        seen[cell.key] = i
        cells.append(cell)
    return cells


def load_targets(path: Path, known: Mapping[str, Sequence[str]]) -> Targets:
    """Read and validate a targets TOML file.

    ``known`` maps each metric identifier to its statistics (from the metrics stage). Raises
    ``ConfigError`` (one line: the file, the cell, what is wrong and the known names).
    """
    path = Path(path)
    raw = read_config_toml(path, "targets file")
    extra = sorted(set(raw) - set(_TOP_KEYS))
    if extra:
        raise ConfigError(
            f"{path}: unknown top-level keys {', '.join(extra)}; expected {', '.join(_TOP_KEYS)}"
        )
    cells_raw = raw.get("cells")
    if not isinstance(cells_raw, list) or not cells_raw:
        raise ConfigError(
            f"{path}: no target cells; give cells = [ {{ experiment = ..., controller = ..., "
            "condition = ..., metric = ..., statistic = ..., value = ... }, ... ]"
        )
    cells = _read_cells(path, cells_raw, known, limits=False)
    limits_raw = raw.get("limits", [])
    if not isinstance(limits_raw, list):
        raise ConfigError(f"{path}: limits must be a list of tables, got {limits_raw!r}")
    limits = _read_cells(path, limits_raw, known, limits=True)
    clash = {c.key for c in cells} & {c.key for c in limits}
    if clash:
        key = sorted(clash)[0]
        raise ConfigError(f"{path}: {'/'.join(key)} is both a cell and a limit; give it once")
    description = raw.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"{path}: description must be a string, got {description!r}")
    study_runs = raw.get("study_runs")
    if study_runs is not None and (
        isinstance(study_runs, bool) or not isinstance(study_runs, int) or study_runs < 1
    ):
        raise ConfigError(f"{path}: study_runs must be a positive integer, got {study_runs!r}")
    return Targets(
        path=path,
        sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        cells=tuple(cells),
        description=description,
        study_runs=study_runs,
        limits=tuple(limits),
    )


__all__ = ["CELL_KEYS", "LIMIT_KEYS", "Case", "Cell", "CellKey", "Targets", "load_targets"]
