"""Calibrate the digital twin against published numbers: fit declared unknowns of the config.

The unknowns are parameters of the vehicle/simulator TOML that a study does not state (gains,
reference model, thrust and yaw-moment error, CoM offset, inertia error, rotor lag, delays,
vibration). Each has a name (``PARAMETERS``: where the twin reads it) and physical bounds,
declared in a ``[calibration.unknowns]`` table (the config's own, else the shipped
``data/vehicle/unknowns.toml``). The objective is ``Σ_cells ln(twin / study)²`` over the cells
of a targets file (``sim/targets.py``); every evaluation flies the same runs with the same seeds
(common random numbers), so it is a deterministic, smooth-as-the-physics function of the
unknowns, minimised by a bounded optimizer of ``scipy.optimize``. The metrics of the flown runs
are computed in memory by an ``evaluator`` the caller passes (the metrics stage lives above the
core; ``fahex_analysis.cli.calibrate`` has the one this project uses).

The result is the input config with the new values, its comments kept, and a ``[calibration]``
block: targets sha256, objective, per-cell table, seeds, runs per case, unknowns with bounds and
values (docs/simulator.md#calibration).
"""

from __future__ import annotations

import math
import re
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Literal, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from fahex_analysis import __version__
from fahex_analysis.control.params import FilterParams, Gains, ReferenceParams
from fahex_analysis.errors import ConfigError
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.records import RunSummary, SimResult
from fahex_analysis.sim.scenario import RunSpec, make_spec
from fahex_analysis.sim.targets import Cell, CellKey, Targets
from fahex_analysis.toml_text import toml_value
from fahex_analysis.vehicle import N_ROTORS, default_config_path, read_config_toml

Array = NDArray[np.float64]
Method = Literal["least_squares", "powell"]
METHODS: tuple[Method, ...] = ("least_squares", "powell")
Loss = Literal["squared", "soft_l1"]
LOSSES: tuple[Loss, ...] = ("squared", "soft_l1")
# soft_l1's scale: a cell 2× off is where its cost turns from quadratic to linear in ln(ratio),
# so a few cells no parameter within bounds can reach do not outweigh the rest.
SOFT_L1_SCALE = math.log(2.0)


# A limit's residual is weighted this much against a cell's: a stability bound broken (a run
# diverged: 10 × 5) costs more than the whole fit can gain elsewhere, so the fit keeps it.
LIMIT_WEIGHT = 10.0


def _costs(residuals: NDArray[np.float64], loss: Loss) -> NDArray[np.float64]:
    """Each residual's cost: r² (squared), or 2c²(√(1 + (r/c)²) − 1) (soft_l1, c = ln 2), which
    is r² for small r and grows as 2c|r| for large ones (scipy's soft_l1 loss)."""
    if loss == "squared":
        return residuals**2
    c = SOFT_L1_SCALE
    return 2 * c * c * (np.sqrt(1 + (residuals / c) ** 2) - 1)


def loss_of(residuals: NDArray[np.float64], loss: Loss) -> float:
    """The objective of these residuals: the sum of their costs."""
    return float(np.sum(_costs(residuals, loss)))


def weighted(residuals: Array, n_cells: int, loss: Loss) -> Array:
    """Residuals whose squares sum to the objective: each cell's r, or sign(r) √ρ(r) under
    soft_l1 (ρ of ``loss_of``); then each limit's r × LIMIT_WEIGHT — squared, not softened, so
    a broken bound is never traded for cells."""
    cells, limits = residuals[:n_cells], residuals[n_cells:]
    if loss == "soft_l1":
        cells = np.sign(cells) * np.sqrt(_costs(cells, loss))
    return np.concatenate([cells, LIMIT_WEIGHT * limits])


COMMON = -1  # Parameter.element: one factor on every element of a list, their ratios kept
# A cell whose twin value is NaN, ≤ 0 or whose runs diverged counts as a factor e⁵ ≈ 150 off:
# far worse than any fit, but finite, so the optimizer steps back instead of stopping.
PENALTY_RESIDUAL = 5.0
# Forward-difference step in the unit coordinates (a share of each unknown's range; of its log
# range for positive ones). Wider than a float's noise, narrow enough for a local slope.
DIFF_STEP = 0.02
_SIGNIFICANT = 7  # digits written for a calibrated value (evaluated as written)


class Parameter(NamedTuple):
    """Where the twin reads an unknown: ``[section] key`` (``element``: of a list)."""

    section: str
    key: str
    element: int | None = None  # None: a scalar; 0..n-1: one element; COMMON: all, ratios kept
    unit: str = ""
    signed: bool = False  # may be ≤ 0: fitted in linear, not logarithmic, coordinates
    integer: bool = False  # rounded to an integer when applied
    # A damping ratio ζ written as the gain ``key`` = 2 ζ √(``damping_of``): zeta_pos sets k_v
    # from k_p, zeta_att sets k_w from k_q (docs/control.md#gains: the error dynamics
    # ë + k_v ė + k_p e = 0), so the damping stays what it is whatever the stiffness.
    damping_of: str | None = None

    def where(self) -> str:
        """``plant.cf_scale[3]``, ``plant.cf_scale[*]``, ``control.k_p``."""
        suffix = (
            "" if self.element is None else "[*]" if self.element == COMMON else f"[{self.element}]"
        )
        if self.damping_of is not None:
            suffix = f" = 2ζ√{self.damping_of}"
        return f"{self.section}.{self.key}{suffix}"


def _parameters() -> dict[str, Parameter]:
    out: dict[str, Parameter] = {}
    units = {"k_p": "1/s²", "k_v": "1/s", "k_q": "1/s²", "k_w": "1/s", "w_p": "rad/s",
             "v_max": "m/s", "a_max": "m/s²", "w_q": "rad/s", "rate_max": "rad/s",
             "accel_max": "rad/s²", "w_c": "rad/s"}  # fmt: skip
    for f in (*fields(Gains), *fields(ReferenceParams), *fields(FilterParams)):
        out[f.name] = Parameter("control", f.name, unit=units.get(f.name, ""))
    out["zeta_pos"] = Parameter("control", "k_v", damping_of="k_p")
    out["zeta_att"] = Parameter("control", "k_w", damping_of="k_q")
    out["cf_scale"] = Parameter("plant", "cf_scale", COMMON)
    for i in range(N_ROTORS):
        out[f"cf_scale_{i + 1}"] = Parameter("plant", "cf_scale", i)
    out["ctau_scale"] = Parameter("plant", "ctau_scale")
    out["inertia_scale"] = Parameter("plant", "inertia_scale", COMMON)
    for i, axis in enumerate("xyz"):
        out[f"inertia_scale_{axis}"] = Parameter("plant", "inertia_scale", i)
        out[f"com_offset_{axis}"] = Parameter("plant", "com_offset", i, "m", signed=True)
    out["motor_time_constant"] = Parameter("rotor", "motor_time_constant", unit="s")
    out["esc_delay_ms"] = Parameter("sim", "esc_delay_ms", unit="ms", signed=True, integer=True)
    out["vicon_latency_ms"] = Parameter(
        "sim", "vicon_latency_ms", unit="ms", signed=True, integer=True
    )
    out["vibration_accel"] = Parameter("sim", "vibration_accel", unit="m/s²")
    out["vibration_gyro"] = Parameter("sim", "vibration_gyro", unit="rad/s")
    return out


PARAMETERS: dict[str, Parameter] = _parameters()
"""Every unknown the tool can fit, by name, with where the twin reads it."""


def default_declaration_path() -> Path:
    """The shipped declaration of unknowns and bounds (``data/vehicle/unknowns.toml``)."""
    return default_config_path().with_name("unknowns.toml")


@dataclass(frozen=True)
class Unknown:
    """A declared unknown: its parameter and physical bounds (the parameter's unit)."""

    name: str
    parameter: Parameter
    low: float
    high: float

    def to_unit(self, value: float) -> float:
        """The value in [0, 1] coordinates (logarithmic for positive parameters)."""
        if self.parameter.signed:
            return (value - self.low) / (self.high - self.low)
        return math.log(value / self.low) / math.log(self.high / self.low)

    def from_unit(self, x: float) -> float:
        """The value at unit coordinate ``x`` (clipped to [0, 1]; integers rounded)."""
        x = min(max(float(x), 0.0), 1.0)
        if self.parameter.signed:
            value = self.low + x * (self.high - self.low)
        else:
            value = self.low * (self.high / self.low) ** x
        if self.parameter.integer:
            return float(round(value))
        return float(f"{value:.{_SIGNIFICANT}g}")


def _declaration_table(path: Path) -> tuple[Path, dict[str, Any]] | None:
    raw = read_config_toml(path, "calibration declaration")
    table = raw.get("calibration", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: [calibration] must be a table, got {table!r}")
    unknowns = table.get("unknowns")
    if unknowns is None:
        return None
    if not isinstance(unknowns, dict) or not unknowns:
        raise ConfigError(
            f"{path}: [calibration.unknowns] must hold one table per unknown, "
            "e.g. [calibration.unknowns.k_p] bounds = [4.0, 64.0]"
        )
    return path, unknowns


def load_declaration(config_path: Path | None, declaration: Path | None = None) -> list[Unknown]:
    """The declared unknowns: ``declaration``'s, else the config's ``[calibration.unknowns]``,
    else the shipped ``unknowns.toml``. ConfigError (file, unknown, problem) for a bad one."""
    found = None
    if declaration is not None:
        found = _declaration_table(Path(declaration))
        if found is None:
            raise ConfigError(f"{declaration}: no [calibration.unknowns] table")
    if found is None:
        found = _declaration_table(default_config_path() if config_path is None else config_path)
    if found is None:
        found = _declaration_table(default_declaration_path())
    assert found is not None, "the shipped unknowns.toml declares unknowns"
    path, table = found
    out: list[Unknown] = []
    for name, entry in table.items():
        where = f"{path}: [calibration.unknowns.{name}]"
        if name not in PARAMETERS:
            raise ConfigError(f"{where}: unknown parameter; known: {', '.join(PARAMETERS)}")
        param = PARAMETERS[name]
        bounds = entry.get("bounds") if isinstance(entry, dict) else None
        if (
            not isinstance(bounds, list)
            or len(bounds) != 2
            or not all(isinstance(b, int | float) and not isinstance(b, bool) for b in bounds)
        ):
            raise ConfigError(f"{where}: needs bounds = [low, high] (two numbers), got {entry!r}")
        low, high = float(bounds[0]), float(bounds[1])
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ConfigError(f"{where}: bounds must be finite with low < high, got {bounds!r}")
        if not param.signed and low <= 0:
            raise ConfigError(f"{where}: {name} is positive; bounds must be > 0, got {bounds!r}")
        if (param.integer and not (low == round(low) and high == round(high))) or (
            param.integer and low < 0
        ):
            raise ConfigError(
                f"{where}: {name} is a whole number of ms ≥ 0; give integer bounds, got {bounds!r}"
            )
        out.append(Unknown(name, param, low, high))
    return out


def select_unknowns(declared: Sequence[Unknown], names: Sequence[str] | None) -> list[Unknown]:
    """The chosen subset (``None``: all declared), in the order given; ConfigError otherwise."""
    by_name = {u.name: u for u in declared}
    chosen = list(declared) if names is None else []
    for name in names or ():
        if name not in by_name:
            raise ConfigError(
                f"--unknowns: {name!r} is not declared; declared: {', '.join(by_name)}"
                + (
                    ""
                    if name not in PARAMETERS
                    else " (declare its bounds in [calibration.unknowns])"
                )
            )
        if by_name[name] in chosen:
            raise ConfigError(f"--unknowns: {name!r} is given twice")
        chosen.append(by_name[name])
    if not chosen:
        raise ConfigError("no unknowns to calibrate; give --unknowns a,b,c")
    # Two unknowns may not set the same number (cf_scale and cf_scale_3 both move rotor 3;
    # zeta_pos and k_v both set k_v).
    claimed: dict[tuple[str, str, int | None], str] = {}
    for u in chosen:
        p = u.parameter
        elements = (
            [None] if p.element is None else list(range(6)) if p.element == COMMON else [p.element]
        )
        for e in elements:
            slot = (p.section, p.key, e)
            if slot in claimed:
                raise ConfigError(
                    f"unknowns {claimed[slot]} and {u.name} both set {p.section}.{p.key}; "
                    "choose one of them"
                )
            claimed[slot] = u.name
    return chosen


# --- values in the raw TOML document ------------------------------------------------------------


def _default_of(param: Parameter) -> object:
    if param.section == "control":
        for cls in (Gains, ReferenceParams, FilterParams):
            for f in fields(cls):
                if f.name == param.key:
                    return f.default
    if param.section == "sim":
        return SimParams.__dataclass_fields__[param.key].default
    raise ConfigError(f"the config has no [{param.section}] {param.key}")


def _raw_value(raw: Mapping[str, Any], param: Parameter) -> object:
    table = raw.get(param.section, {})
    if isinstance(table, dict) and param.key in table:
        return table[param.key]
    return _default_of(param)


def current_value(raw: Mapping[str, Any], unknown: Unknown) -> float:
    """The unknown's value in a raw config (a list's common factor: the mean of its elements;
    a damping ratio: gain / (2 √stiffness))."""
    value = _raw_value(raw, unknown.parameter)
    if unknown.parameter.damping_of is not None:
        stiffness = _raw_value(raw, unknown.parameter._replace(key=unknown.parameter.damping_of))
        return float(value) / (2.0 * math.sqrt(float(stiffness)))  # type: ignore[arg-type]
    index = unknown.parameter.element
    if index is None:
        return float(value)  # type: ignore[arg-type]
    values = [float(v) for v in value]  # type: ignore[attr-defined]
    return float(np.mean(values)) if index == COMMON else values[index]


def changes_for(
    raw: Mapping[str, Any], unknowns: Sequence[Unknown], values: Sequence[float]
) -> dict[tuple[str, str], object]:
    """The TOML values (section, key) → new value that set ``unknowns`` to ``values``."""
    out: dict[tuple[str, str], object] = {}
    damping: list[tuple[Parameter, float]] = []
    for u, v in zip(unknowns, values, strict=True):
        p = u.parameter
        slot = (p.section, p.key)
        if p.damping_of is not None:  # after the stiffness it refers to is set
            damping.append((p, v))
        elif p.integer:
            out[slot] = round(v)
        elif p.element is None:
            out[slot] = float(v)
        else:
            base = out.get(slot, _raw_value(raw, p))
            elements = [float(x) for x in base]  # type: ignore[attr-defined]
            if p.element == COMMON:
                mean = float(np.mean(elements))
                elements = [float(f"{x * v / mean:.{_SIGNIFICANT}g}") for x in elements]
            else:
                elements[p.element] = float(v)
            out[slot] = elements
    for p, zeta in damping:
        of = str(p.damping_of)
        stiffness = out.get((p.section, of), _raw_value(raw, p._replace(key=of)))
        gain = 2.0 * zeta * math.sqrt(float(stiffness))  # type: ignore[arg-type]
        out[(p.section, p.key)] = float(f"{gain:.{_SIGNIFICANT}g}")
    return out


# --- TOML text: the input file with new values, comments kept -----------------------------------

_HEADER = re.compile(r"^\s*\[\[?\s*([^\[\]#]+?)\s*\]\]?\s*(#.*)?$")
_KEY = r"^(\s*{key}\s*=\s*)"


def _table_of(line: str) -> str | None:
    m = _HEADER.match(line)
    return None if m is None else m.group(1).replace(" ", "").replace('"', "")


def _without_calibration(lines: list[str]) -> list[str]:
    out: list[str] = []
    skipping = False
    for line in lines:
        name = _table_of(line)
        if name is not None:
            skipping = name == "calibration" or name.startswith("calibration.")
        if not skipping:
            out.append(line)
    while out and not out[-1].strip():
        out.pop()
    return out


def _set_value(lines: list[str], section: str, key: str, value: object) -> None:
    start = next((i for i, line in enumerate(lines) if _table_of(line) == section), None)
    literal = toml_value(value)
    if start is None:
        lines.extend(["", f"[{section}]", f"{key} = {literal}"])
        return
    end = next(
        (i for i in range(start + 1, len(lines)) if _table_of(lines[i]) is not None), len(lines)
    )
    pattern = re.compile(_KEY.format(key=re.escape(key)))
    for i in range(start + 1, end):
        m = pattern.match(lines[i])
        if m is None:
            continue
        rest = lines[i][m.end() :]
        body, hash_, comment = rest.partition("#")  # numbers and number lists hold no '#'
        last = i
        depth = body.count("[") - body.count("]")
        while depth > 0 and last + 1 < end:  # a list written over several lines
            last += 1
            part = lines[last].partition("#")[0]
            depth += part.count("[") - part.count("]")
        tail = f"  {hash_}{comment}" if hash_ and last == i else ""
        lines[i : last + 1] = [m.group(1) + literal + tail]
        return
    insert = end
    while insert > start + 1 and not lines[insert - 1].strip():
        insert -= 1
    lines.insert(insert, f"{key} = {literal}")


def render_config(
    text: str, changes: Mapping[tuple[str, str], object], calibration_block: str = ""
) -> str:
    """``text`` (a config TOML) with ``changes`` applied and its ``[calibration]`` tables
    replaced by ``calibration_block``; checked by parsing it back."""
    before = tomllib.loads(text)
    lines = _without_calibration(text.splitlines())
    for (section, key), value in changes.items():
        _set_value(lines, section, key, value)
    out = "\n".join(lines) + "\n"
    if calibration_block:
        out += "\n" + calibration_block.rstrip("\n") + "\n"
    after = tomllib.loads(out)
    expected = {k: (dict(v) if isinstance(v, dict) else v) for k, v in before.items()}
    expected.pop("calibration", None)
    for (section, key), value in changes.items():
        expected.setdefault(section, {})[key] = value
    after.pop("calibration", None)
    if after != expected:  # a bug of this editor, not of the user's file
        raise RuntimeError("calibration: the rewritten config does not parse to the new values")
    return out


# --- evaluating the twin ------------------------------------------------------------------------


class RunEvaluator(Protocol):
    """Turns flown runs into the numbers of the target cells (the metrics stage's job).

    ``run_summary`` runs where the run was flown (possibly a worker process: the evaluator must
    pickle) and returns something small, or None when the run gives no metrics (diverged);
    ``cell_values`` combines the runs' summaries into the value of each cell it can compute.
    """

    def run_summary(self, result: SimResult) -> object: ...

    def cell_values(
        self, summaries: Sequence[object], cells: Sequence[Cell]
    ) -> dict[CellKey, float]: ...


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of the objective: the point, the twin's cell values, the cost."""

    index: int  # 1, 2, … (the order they were flown)
    values: tuple[float, ...]  # the unknowns, in their units
    twin: dict[CellKey, float]  # the twin's value per cell (NaN: none)
    residuals: Array  # ln(twin / study) per cell, then max(0, ln(twin / bound)) per limit
    # (PENALTY_RESIDUAL where undefined)
    objective: float  # Σ weighted(residuals)²: the cells' loss plus the weighted limits
    best: float  # lowest objective so far, this one included
    seconds: float  # wall time of the flights and metrics
    n_runs: int
    diverged: tuple[str, ...]  # stems of diverged runs
    max_saturation: float  # largest share of saturated controller ticks of a run


@dataclass(frozen=True)
class CellFit:
    """A target cell: the study's number, the twin's at the start and after the calibration."""

    cell: Cell
    twin_start: float
    twin: float

    @property
    def ratio(self) -> float:
        """twin / study after the calibration (for a limit: twin / bound)."""
        return self.twin / self.cell.value

    @property
    def holds(self) -> bool:
        """For a limit: the twin stays at or below the bound after the calibration."""
        return math.isfinite(self.twin) and self.twin <= self.cell.value


@dataclass(frozen=True)
class CalibrationResult:
    """What a calibration found, and the calibrated config as TOML text."""

    unknowns: tuple[Unknown, ...]
    start: tuple[float, ...]
    values: tuple[float, ...]
    start_objective: float
    objective: float
    cells: tuple[CellFit, ...]
    evaluations: tuple[Evaluation, ...]
    seeds: dict[str, int]  # run stem → seed
    runs_per_case: int
    base_seed: int
    duration_scale: float
    method: Method
    stop_reason: str
    toml: str  # the input config with the new values and the [calibration] block
    limits: tuple[CellFit, ...] = ()
    loss: Loss = "squared"

    def squared_log_ratio(self) -> float:
        """Σ ln(twin / study)² over the cells after the calibration (whatever the loss)."""
        r = [math.log(c.ratio) if c.ratio > 0 else PENALTY_RESIDUAL for c in self.cells]
        return float(sum(x * x for x in r))

    def share_within(self, factor: float) -> float:
        """Share of cells whose twin/study ratio lies within [1/factor, factor]."""
        ok = [1 / factor <= c.ratio <= factor for c in self.cells if math.isfinite(c.ratio)]
        return sum(ok) / len(self.cells)


def _fly(config_path: Path, batch: list[RunSpec], evaluator: RunEvaluator) -> list[
    tuple[str, object, RunSummary]
]:  # fmt: skip
    """Fly one batch with the config at ``config_path``; per run (stem, summary, RunSummary)."""
    from fahex_analysis.sim.params import load_sim_params
    from fahex_analysis.sim.runner import simulate_batch
    from fahex_analysis.vehicle import load_vehicle_config

    results = simulate_batch(batch, load_vehicle_config(config_path), load_sim_params(config_path))
    return [(r.spec.run.stem, evaluator.run_summary(r), r.summary) for r in results]


def plan_specs(
    targets: Targets, *, runs: int, base_seed: int, duration_scale: float
) -> tuple[RunSpec, ...]:
    """The runs the cells need: ``runs`` per case, seeds fixed by the names and ``base_seed``."""
    return tuple(
        make_spec(*case, r, base_seed=base_seed, duration_scale=duration_scale)
        for case in targets.cases
        for r in range(1, runs + 1)
    )


def _residual(cell: Cell, value: float) -> float:
    """ln(twin / study) for a cell; for a limit, how far above its bound (0 while it holds)."""
    ratio = math.log(value / cell.value)
    return max(ratio, 0.0) if cell.limit else ratio


class _BudgetSpent(Exception):
    """Raised inside the optimizer's callback when --max-evals evaluations were flown."""


@contextmanager
def _pool(jobs: int) -> Iterator[Executor | None]:
    if jobs <= 1:
        yield None
        return
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        yield pool


class _Objective:
    """The objective at points in unit coordinates, each flown once (the results are cached)."""

    def __init__(
        self,
        *,
        text: str,
        raw: Mapping[str, Any],
        unknowns: Sequence[Unknown],
        targets: Targets,
        specs: Sequence[RunSpec],
        evaluator: RunEvaluator,
        folder: Path,
        pool: Executor | None,
        max_evals: int,
        on_evaluation: Callable[[Evaluation], None] | None,
        loss: Loss = "squared",
    ) -> None:
        from fahex_analysis.sim.campaign import batches

        self.text, self.raw, self.unknowns, self.targets = text, raw, unknowns, targets
        self.evaluator, self.folder, self.pool = evaluator, folder, pool
        self.max_evals, self.on_evaluation, self.loss = max_evals, on_evaluation, loss
        self.batches = batches(specs)
        self.case_of = {s.run.stem: s.run.case for s in specs}
        self.cache: dict[tuple[float, ...], Evaluation] = {}
        self.evaluations: list[Evaluation] = []

    def values_at(self, x: Array) -> tuple[float, ...]:
        return tuple(u.from_unit(xi) for u, xi in zip(self.unknowns, x, strict=True))

    def config_text(self, values: Sequence[float], block: str = "") -> str:
        return render_config(self.text, changes_for(self.raw, self.unknowns, values), block)

    def evaluate(self, x: Array) -> Evaluation:
        values = self.values_at(x)
        if values in self.cache:  # common random numbers: the same point flies the same
            return self.cache[values]
        if len(self.evaluations) >= self.max_evals:
            raise _BudgetSpent
        start = time.perf_counter()
        index = len(self.evaluations) + 1
        path = self.folder / f"evaluation_{index:04d}.toml"
        path.write_text(self.config_text(values), encoding="utf-8")
        if self.pool is None:
            flown = [item for b in self.batches for item in _fly(path, b, self.evaluator)]
        else:
            futures = [self.pool.submit(_fly, path, b, self.evaluator) for b in self.batches]
            flown = [item for f in futures for item in f.result()]
        summaries = [s for _, s, _ in flown if s is not None]
        lost = {self.case_of[stem] for stem, s, _ in flown if s is None}
        everything = (*self.targets.cells, *self.targets.limits)
        twin_found = self.evaluator.cell_values(summaries, everything)
        twin: dict[CellKey, float] = {}
        residuals = np.empty(len(everything))
        for i, cell in enumerate(everything):
            if cell.key not in twin_found and cell.case not in lost:
                noun = "limit" if cell.limit else "cell"
                number = i + 1 - (len(self.targets.cells) if cell.limit else 0)
                raise ConfigError(
                    f"{self.targets.path}: {noun} {number} ({cell.label()}): the twin's metrics "
                    f"have no '{cell.statistic}' of '{cell.metric}' for this case "
                    "(e.g. rise_roll exists only where the setpoint steps in roll, exp1)"
                )
            value = float(twin_found.get(cell.key, math.nan))
            twin[cell.key] = value
            ok = math.isfinite(value) and value > 0
            residuals[i] = _residual(cell, value) if ok else PENALTY_RESIDUAL
            if cell.limit and cell.case in lost:  # a diverged run breaks any stability bound
                residuals[i] = PENALTY_RESIDUAL
        objective = float(np.sum(weighted(residuals, len(self.targets.cells), self.loss) ** 2))
        best = min([objective, *(e.objective for e in self.evaluations)])
        evaluation = Evaluation(
            index=index,
            values=values,
            twin=twin,
            residuals=residuals,
            objective=objective,
            best=best,
            seconds=time.perf_counter() - start,
            n_runs=len(flown),
            diverged=tuple(stem for stem, _, rs in flown if rs.diverged),
            max_saturation=max(rs.saturated_fraction for _, _, rs in flown),
        )
        self.cache[values] = evaluation
        self.evaluations.append(evaluation)
        path.unlink()
        if self.on_evaluation is not None:
            self.on_evaluation(evaluation)
        return evaluation

    def residuals(self, x: Array) -> Array:
        """What the optimizer squares and sums (``weighted``): Σ of their squares = objective."""
        return weighted(self.evaluate(x).residuals, len(self.targets.cells), self.loss)

    def jacobian(self, x: Array) -> Array:
        """Forward differences of the residuals, DIFF_STEP in unit coordinates (backwards at
        the upper bound); integer unknowns step by one whole unit."""
        r0 = self.residuals(x)
        jac = np.empty((len(r0), len(x)))
        for j, u in enumerate(self.unknowns):
            step = DIFF_STEP
            if u.parameter.integer:
                step = max(DIFF_STEP, 1.0 / (u.high - u.low))
            if x[j] + step > 1.0:
                step = -step
            xj = np.array(x, dtype=float)
            xj[j] = min(max(xj[j] + step, 0.0), 1.0)
            jac[:, j] = (self.residuals(xj) - r0) / step
        return jac


def calibrate(
    targets: Targets,
    evaluator: RunEvaluator,
    *,
    config_path: Path | None = None,
    unknowns: Sequence[str] | None = None,
    declaration: Path | None = None,
    runs: int = 3,
    base_seed: int = 0,
    duration_scale: float = 1.0,
    jobs: int = 1,
    max_evals: int = 100,
    method: Method = "least_squares",
    on_evaluation: Callable[[Evaluation], None] | None = None,
    loss: Loss = "squared",
) -> CalibrationResult:
    """Fit the chosen declared unknowns of ``config_path`` (default: the shipped config) to
    ``targets``; returns the best point flown (at most ``max_evals`` evaluations)."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    if loss not in LOSSES:
        raise ConfigError(f"unknown loss {loss!r}; expected one of {', '.join(LOSSES)}")
    if runs < 1 or max_evals < 1 or jobs < 1:
        raise ConfigError("runs, max_evals and jobs must be ≥ 1")
    path = default_config_path() if config_path is None else Path(config_path)
    text = path.read_text(encoding="utf-8")
    raw = read_config_toml(path, "vehicle config")
    chosen = select_unknowns(load_declaration(path, declaration), unknowns)
    start = tuple(current_value(raw, u) for u in chosen)
    for u, v in zip(chosen, start, strict=True):
        if not u.low <= v <= u.high:
            raise ConfigError(
                f"{path}: {u.name} = {v:g} ({u.parameter.where()}) lies outside its declared "
                f"bounds [{u.low:g}, {u.high:g}]; widen the bounds or fix the value"
            )
    specs = plan_specs(targets, runs=runs, base_seed=base_seed, duration_scale=duration_scale)
    x0 = np.array([u.to_unit(v) for u, v in zip(chosen, start, strict=True)])
    with tempfile.TemporaryDirectory(prefix="fahex-calibrate-") as tmp, _pool(jobs) as pool:
        obj = _Objective(
            text=text, raw=raw, unknowns=chosen, targets=targets, specs=specs,
            evaluator=evaluator, folder=Path(tmp), pool=pool, max_evals=max_evals,
            on_evaluation=on_evaluation, loss=loss,
        )  # fmt: skip
        first = obj.evaluate(x0)
        reason = _optimise(obj, x0, method)
    best = min(obj.evaluations, key=lambda e: (e.objective, e.index))
    fits = tuple(CellFit(c, first.twin[c.key], best.twin[c.key]) for c in targets.cells)
    bounds = tuple(CellFit(c, first.twin[c.key], best.twin[c.key]) for c in targets.limits)
    seeds = {s.run.stem: s.seed for s in specs}
    partial = CalibrationResult(
        unknowns=tuple(chosen), start=start, values=best.values,
        start_objective=first.objective, objective=best.objective, cells=fits,
        evaluations=tuple(obj.evaluations), seeds=seeds, runs_per_case=runs,
        base_seed=base_seed, duration_scale=duration_scale, method=method,
        stop_reason=reason, toml="", limits=bounds, loss=loss,
    )  # fmt: skip
    block = calibration_block(partial, targets, path)
    return CalibrationResult(**{**partial.__dict__, "toml": obj.config_text(best.values, block)})


def _optimise(obj: _Objective, x0: Array, method: Method) -> str:
    """Run the optimizer until it converges or the budget is spent; why it stopped."""
    from scipy.optimize import least_squares, minimize

    try:
        if method == "least_squares":
            res = least_squares(
                obj.residuals, x0, jac=obj.jacobian, bounds=(0.0, 1.0), method="trf",
                x_scale=1.0, xtol=1e-3, ftol=1e-4, gtol=1e-8,
            )  # fmt: skip
        else:
            res = minimize(
                lambda x: obj.evaluate(np.asarray(x)).objective, x0, method="Powell",
                bounds=[(0.0, 1.0)] * len(x0), options={"xtol": 1e-3, "ftol": 1e-4},
            )  # fmt: skip
    except _BudgetSpent:
        return f"evaluation budget spent ({obj.max_evals})"
    return str(res.message)


def _sig(x: float, digits: int) -> float:
    return float(f"{x:.{digits}g}")


def _fit_row(fit: CellFit, target: tuple[str, float], verdict: tuple[str, object]) -> str:
    """One inline-table line of the per-cell (or per-limit) table: the cell, its ``target``
    (study value or bound), the twin's value at the start and after, the ``verdict``."""
    c = fit.cell
    row = {
        "experiment": c.experiment, "controller": c.controller, "condition": c.condition,
        "metric": c.metric, "statistic": c.statistic, target[0]: target[1],
        "twin_start": float(f"{fit.twin_start:.6g}"), "twin": float(f"{fit.twin:.6g}"),
        verdict[0]: verdict[1],
    }  # fmt: skip
    return f"  {toml_value(row)},"


def calibration_block(result: CalibrationResult, targets: Targets, config_path: Path) -> str:
    """The ``[calibration]`` TOML block describing ``result`` (``toml`` not needed)."""
    times = [e.seconds for e in result.evaluations]
    n_cases = len(targets.cases)
    lines = [
        "# Written by fahex-sim calibrate: the values above marked in [calibration.unknowns]",
        "# were fitted to the targets below; objective = the loss of ln(twin / study) per cell",
        "# (squared: Σ ln²; soft_l1: quadratic within 2×, linear beyond), plus limits.",
        "[calibration]",
        f"tool_version = {toml_value(__version__)}",
        f"config = {toml_value(str(config_path))}",
        f"targets = {toml_value(str(targets.path))}",
        f"targets_sha256 = {toml_value(targets.sha256)}",
        f"method = {toml_value(result.method)}",
        f"stop_reason = {toml_value(result.stop_reason)}",
        f"loss = {toml_value(result.loss)}",
        f"objective = {toml_value(_sig(result.objective, 6))}",
        f"sum_squared_log_ratio = {toml_value(_sig(result.squared_log_ratio(), 6))}",
        f"objective_start = {toml_value(_sig(result.start_objective, 6))}",
        f"within_1_5x = {toml_value(round(result.share_within(1.5), 4))}",
        f"within_2x = {toml_value(round(result.share_within(2.0), 4))}",
        f"evaluations = {len(result.evaluations)}",
        f"seconds_per_evaluation = {toml_value(round(float(np.mean(times)), 2))}",
        f"seconds_per_case = {toml_value(round(float(np.mean(times)) / n_cases, 2))}",
        f"cases = {n_cases}",
        f"runs_per_case = {result.runs_per_case}",
        f"base_seed = {result.base_seed}",
        f"duration_scale = {toml_value(result.duration_scale)}",
        f"seeds = {toml_value(dict(result.seeds))}",
        "cells = [",
        *(
            _fit_row(fit, ("study", fit.cell.value), ("ratio", float(f"{fit.ratio:.4g}")))
            for fit in result.cells
        ),
        "]",
    ]
    if result.limits:
        lines += [
            "limits = [",
            *(
                _fit_row(fit, ("at_most", fit.cell.value), ("holds", fit.holds))
                for fit in result.limits
            ),
            "]",
        ]
    for u, v0, v in zip(result.unknowns, result.start, result.values, strict=True):
        lines += [
            "",
            f"[calibration.unknowns.{u.name}]",
            f"where = {toml_value(u.parameter.where())}",
            f"bounds = {toml_value([u.low, u.high])}",
            f"start = {toml_value(_sig(v0, _SIGNIFICANT))}",
            f"value = {toml_value(v)}",
        ]
        if u.parameter.unit:
            lines.append(f"unit = {toml_value(u.parameter.unit)}")
    return "\n".join(lines) + "\n"


__all__ = [
    "LOSSES",
    "METHODS",
    "PARAMETERS",
    "CalibrationResult",
    "CellFit",
    "Evaluation",
    "Loss",
    "Parameter",
    "RunEvaluator",
    "Unknown",
    "calibrate",
    "calibration_block",
    "changes_for",
    "current_value",
    "default_declaration_path",
    "load_declaration",
    "loss_of",
    "plan_specs",
    "render_config",
    "select_unknowns",
]
