"""The product's main job: logs → ingest (cached) → metrics → report folder.

``analyse_log`` is the per-run work (ingest, error signals, per-run metrics and, when a report
is written, the run's figure inputs: series and replay results, ``FigureData``); it runs through
``fahex_analysis.executor.per_log`` on any ``concurrent.futures.Executor`` (a process pool, a
Dask cluster) or here. ``analyse_logs`` spools each run's figure inputs to a temporary folder as
it arrives, so the parent's memory does not grow with them. ``build_report`` groups the results
by case, picks the representative run of each case (the run whose mean position error is
closest to the case median, ties to the lowest run index), reads those runs' figure inputs back
and writes the report atomically: no log is loaded or replayed twice. ``campaign_numbers`` is
the numbers alone (``--check``), computed once and handed to ``build_report``. Both record their
stages' wall times (``LogAnalysis.timings``, ``ReportBuild.timings``).

Each output asks only for the tables it uses: the tracking metrics and their figures need pose and
a reference — the controller's reference model, else the setpoint (``reference`` per run in
metrics.json, docs/metrics.md#reference); the replay-based outputs (residuals, windows detected
from the disturbance wrench, the replay figures) need what the controllers read (``REPLAY_TABLES``:
state, imu, esc, setpoint) and a controller table. A run lacking the latter gets its metrics, and
every output it could not give is a ``SkippedOutput`` (run, output, reason), listed on the console,
in metrics.json (``skipped_outputs``) and in index.html. A run is refused only when its metrics
cannot be computed (no pose, no controller or setpoint); ``required`` (``--strict``) restores the
all-or-nothing ingest.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Callable, Hashable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple, TypedDict

import pandas as pd

import fahex_analysis
from fahex_analysis.errors import ConfigError, FahexError, MissingSignalError
from fahex_analysis.executor import open_executor, per_log
from fahex_analysis.flightlog import FlightLog, RunId
from fahex_analysis.identity import run_id_from_name
from fahex_analysis.ingest.load import group_by_run, load_flightlog
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.metrics import CampaignMetrics, RunMetrics, error_signals, run_metrics
from fahex_analysis.metrics.campaign import CampaignRunRecord
from fahex_analysis.metrics.compare import COMPARE_COLUMNS
from fahex_analysis.metrics.signals import ErrorSignals, log_label
from fahex_analysis.metrics.windows import Window as MetricWindow
from fahex_analysis.replay import (
    ReplayResult,
    detect_windows,
    disturbance_wrench,
    replay,
    residual_report,
)
from fahex_analysis.replay.inputs import REPLAY_TABLES
from fahex_analysis.replay.residuals import ResidualSummary
from fahex_analysis.report.definitions import REPRESENTATIVE_RUN_RULE
from fahex_analysis.report.figures import (
    Case,
    RunSeries,
    Window,
    figure_disturbance,
    figure_replay_residual,
    representative_run,
    run_series_from_flightlog,
)
from fahex_analysis.report.outputs import ExtraFigure, ReportOptions, ReportPaths, write_report


class SkippedOutput(NamedTuple):
    """An output of the report a run's log cannot give (its inputs are absent), and why."""

    run: str  # run stem
    output: str  # e.g. "residuals", "figure replay_residual"
    reason: str  # one line: which tables are missing

    def record(self) -> dict[str, str]:
        """The metrics.json entry."""
        return self._asdict()


# What the tracking metrics (and their figures) read: the pose and a reference, the
# controller's (its reference model) or else the setpoint (``metrics.reference_source``).
METRIC_TABLES = ("pose",)
REFERENCE_TABLES = ("controller", "setpoint")


class NotAnalysableError(MissingSignalError):
    """A log lacks what the tracking metrics need: one line naming it and what the log has."""

    def __init__(self, path: str, missing: Sequence[str], present: Sequence[str], run: bool):
        super().__init__(path, missing[0], present)
        listing = ", ".join(sorted(present)) or "none"
        plural = "s" if len(missing) > 1 else ""
        unnamed = "" if run else "; nor a run identity (exp<N>_<controller>_<condition>_run<NN>)"
        self.args = (
            f"{path}: no {', '.join(missing)} table{plural}: no tracking metrics (they need "
            f"pose and a reference: the controller's or the setpoint){unnamed}; "
            f"tables present: {listing}",
        )


def replay_blocker(log: FlightLog) -> str | None:
    """Why ``log`` cannot be replayed (a missing input table, no controller table), or None.

    Looks at the table names first: a cached log reads the controller table only when the
    replay's inputs are all there.
    """
    missing = [name for name in REPLAY_TABLES if name not in log.tables]
    if missing:
        return (
            f"no {', '.join(missing)} table{'s' if len(missing) > 1 else ''} in the log "
            f"(replay reads {', '.join(REPLAY_TABLES)})"
        )
    if not len(log.controller):
        return "no controller table in the log (replay recomputes the logged controller ticks)"
    return None


_W_CMD = ["t", *(f"w_cmd_{i}" for i in range(1, 7))]


class FigureData(NamedTuple):
    """What the figures need of one run, made where its log was analysed (picklable).

    ``series``: the figure series over the evaluation window (None: not made). ``replayed``:
    the replay figures' inputs were asked for; then either ``blocker`` (why the log cannot be
    replayed), or ``logged`` / ``recomputed`` (t, w_cmd_1..6 [rad/s]: the replay_residual
    figure; None with ``errors["replay_residual"]`` when the replay failed) and, for exp2,
    ``wrench`` (the disturbance wrench frame, or ``errors["disturbance_exp2"]``).
    """

    series: RunSeries | None
    replayed: bool = False
    blocker: str | None = None
    logged: pd.DataFrame | None = None
    recomputed: pd.DataFrame | None = None
    wrench: pd.DataFrame | None = None
    errors: dict[str, str] | None = None  # figure name → one-line FahexError text


def figure_data(
    log: FlightLog,
    run: RunId,
    series: RunSeries | None,
    flown: ReplayResult | None = None,
    *,
    replay_figures: bool = False,
) -> FigureData:
    """``log``'s figure inputs: ``series`` and (``replay_figures``) the replay figures' frames.

    ``flown``: the replay of the flown controller when the analysis made one already (it is
    not replayed again). A replay or wrench failure (FahexError) is kept as text, not raised:
    the figure is left out with a warning, the rest of the report does not depend on it.
    """
    if not replay_figures:
        return FigureData(series)
    blocker = replay_blocker(log)
    if blocker is not None:
        return FigureData(series, True, blocker)
    errors: dict[str, str] = {}
    if flown is None:
        try:
            flown = replay(log, controller=run.controller)
        except FahexError as exc:
            errors = {"replay_residual": str(exc), "disturbance_exp2": str(exc)}
            return FigureData(series, True, errors=errors)
    recomputed = flown.get(run.controller).to_pandas(flown.t)
    logged = log.controller[_W_CMD]
    wrench = None
    if run.experiment == "exp2":
        try:
            wrench = disturbance_wrench(flown, calibrate=True).to_pandas()
        except FahexError as exc:
            errors["disturbance_exp2"] = str(exc)
    return FigureData(series, True, None, logged, recomputed[_W_CMD], wrench, errors)


@dataclass(frozen=True)
class LogAnalysis:
    """What one run contributes to a report."""

    run: RunId
    metrics: RunMetrics
    # The run's figure inputs: in memory, spooled to a file by ``analyse_logs`` (read back
    # only if the run is drawn), or None (made by build_report from the log, if drawn).
    figures: FigureData | Path | None
    windows: tuple[Window, ...]
    log_hashes: dict[str, str]  # file name → sha256
    warnings: tuple[str, ...]
    paths: tuple[Path, ...] = ()
    residual: ResidualSummary | None = None  # replay of the flown controller vs the log
    detected: tuple[Window, ...] = ()  # windows found by replay, not events
    timings: dict[str, float] = field(default_factory=dict)  # stage → wall seconds
    skipped: tuple[SkippedOutput, ...] = ()  # outputs this run's log cannot give

    @property
    def series(self) -> RunSeries | None:
        """The figure series when they are in memory (not spooled), else None."""
        return self.figures.series if isinstance(self.figures, FigureData) else None


@dataclass
class ReportBuild:
    """The outcome of ``build_report``."""

    paths: ReportPaths | None
    metrics_df: pd.DataFrame
    campaign: CampaignMetrics
    log_hashes: dict[str, str]
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)  # report stage → wall seconds
    skipped: list[SkippedOutput] = field(default_factory=list)  # every run's and the figures'


def _shading(windows: Sequence[MetricWindow]) -> tuple[Window, ...]:
    out: list[Window] = []
    for w in windows:
        label = str(w.axis) if w.axis is not None else str(w.kind)
        out.append(Window(label, float(w.t_start), float(w.t_end)))
    return tuple(out)


def _has_events(log: FlightLog, names: tuple[str, ...]) -> bool:
    events = log.events
    return bool(len(events)) and bool(events["name"].isin(names).any())


def analyse_flightlog(
    log: FlightLog,
    log_hashes: dict[str, str],
    paths: tuple[Path, ...] = (),
    *,
    residuals: bool = False,
    series: bool = True,
    replay_figures: bool = False,
) -> LogAnalysis:
    """Per-run metrics, plotted series, shading windows and (``residuals``) replay residuals.

    Load (exp2) and gust (exp3) windows come from the log's events; without them, from the
    disturbance wrench that the replay estimates (``replay.detect_windows``). The replay runs
    only when needed: for ``residuals`` or for such a detection; a log that cannot be replayed
    (``replay_blocker``) gets its metrics and names those outputs in ``LogAnalysis.skipped``.
    ``series=False`` leaves the figure series to ``build_report``, which makes them for the
    drawn runs only. ``replay_figures``: also the replay figures' inputs (``figure_data``),
    from the replay already made when there is one.
    """
    missing = [name for name in METRIC_TABLES if name not in log.tables]
    if not any(name in log.tables for name in REFERENCE_TABLES):
        missing.append(" or ".join(REFERENCE_TABLES))
    if missing:  # before the identity: a foreign log learns what it lacks, not only its name
        raise NotAnalysableError(log_label(log), missing, list(log.tables), log.run is not None)
    if log.run is None:
        sources = ", ".join(log_hashes) or "?"
        raise ConfigError(
            f"{sources}: cannot tell which run this is (no fahex_run metadata, the file name is "
            "not exp<N>_<controller>_<condition>_run<NN>, and no manifest): rename it or add a "
            "manifest"
        )
    run = log.run
    residual: ResidualSummary | None = None
    detected: list[Window] = []
    loads = gusts = None
    # Only a run with a load (a fan) is searched for one: experiment 3's no-gust runs have no
    # fan and are not replayed for gusts (docs/metrics.md#load-and-gust-windows).
    find_loads = run.has_load and not _has_events(log, ("load_on", "load_off"))
    find_gusts = run.has_gust and not _has_events(log, ("gust_on", "gust_off"))
    timings: dict[str, float] = {}
    skipped: list[SkippedOutput] = []
    start = time.perf_counter()
    wanted = ["residuals"] if residuals else []
    if find_loads or find_gusts:
        wanted.append(f"{'load' if find_loads else 'gust'} windows from replay")
    # The condition first: a cached log then reads the wide controller table only if replayed.
    blocker = replay_blocker(log) if wanted else None
    flown: ReplayResult | None = None
    if blocker is not None:
        skipped.extend(SkippedOutput(run.stem, output, blocker) for output in wanted)
    elif wanted:
        flown = replay(log, controller=run.controller)
        if residuals:
            residual = residual_report(flown, run.controller).summary()
        if find_loads:
            loads = detect_windows(disturbance_wrench(flown, calibrate=True), "load")
            detected = [Window("load", float(w.t_start), float(w.t_end)) for w in loads]
        if find_gusts:
            gusts = detect_windows(disturbance_wrench(flown, calibrate=True), "gust")
            detected = [Window("gust", float(w.t_start), float(w.t_end)) for w in gusts]
    timings["replay"] = time.perf_counter() - start
    start = time.perf_counter()
    signals = error_signals(log)  # computed once for the numbers and for the plots
    metrics = run_metrics(log, signals=signals, detected_loads=loads, detected_gusts=gusts)
    timings["metrics"] = time.perf_counter() - start
    start = time.perf_counter()
    plotted = _series(log, metrics, signals) if series else None
    timings["series"] = time.perf_counter() - start
    figures = None
    if series:
        start = time.perf_counter()
        figures = figure_data(log, run, plotted, flown, replay_figures=replay_figures)
        timings["figure_replay"] = time.perf_counter() - start
    windows = _shading((*metrics.steps, *metrics.loads, *metrics.gusts))
    return LogAnalysis(
        run,
        metrics,
        figures,
        windows,
        log_hashes,
        tuple(log.provenance.warnings),
        paths,
        residual,
        tuple(detected),
        timings,
        tuple(skipped),
    )


def _series(log: FlightLog, metrics: RunMetrics, signals: ErrorSignals | None = None) -> RunSeries:
    """The figure series of ``log`` over its evaluation window."""
    return run_series_from_flightlog(
        log, t_start_s=metrics.window.t_start, t_end_s=metrics.window.t_end, signals=signals
    )


def analyse_log(
    paths: tuple[Path, ...],
    cache_dir: Path | None = None,
    use_cache: bool = True,
    residuals: bool = False,
    *,
    topic_map: TopicMap | None = None,
    required: Sequence[str] = (),
    figures: bool = False,
    replay_figures: bool = False,
) -> LogAnalysis:
    """Ingest one run's files (cached; or a saved FlightLog folder) and analyse it.

    ``required``: tables whose absence refuses the run (``--strict``: ``REQUIRED_TABLES``);
    by default the run gives what its tables allow. ``figures``: make the run's figure inputs
    here, from the log in hand (a report is written; the run may be drawn), with the replay
    figures' inputs when ``replay_figures``. Without ``figures`` and with the cache, they are
    left to ``build_report`` (which reads the drawn runs back); without the cache, the series
    are made here.
    """
    start = time.perf_counter()
    log = load_flightlog(
        list(paths),
        topic_map=topic_map,
        cache_dir=cache_dir,
        use_cache=use_cache,
        required=required,
    )
    read_s = time.perf_counter() - start
    hashes = {s.path.name: s.sha256 for s in log.provenance.sources}
    analysis = analyse_flightlog(
        log,
        hashes,
        paths,
        residuals=residuals,
        series=figures or not use_cache,
        replay_figures=figures and replay_figures,
    )
    # Tables of a cached log are read on first use, so "read" here is the hashing, the cache
    # lookup and the provenance; the Parquet reads fall in the stages that ask for them.
    analysis.timings["read"] = read_s
    return analysis


@dataclass(frozen=True)
class LogFailure:
    """A run that could not be analysed (a broken log, a too-short window …): why, in one line."""

    paths: tuple[Path, ...]
    message: str


class _Work(NamedTuple):
    """One run's work item for a worker process (picklable)."""

    paths: tuple[Path, ...]
    cache_dir: Path | None
    use_cache: bool
    residuals: bool
    topic_map: TopicMap | None
    required: tuple[str, ...]
    figures: bool = False  # make the figure inputs (a report is written)
    replay_figures: bool = False  # and the replay figures' (the run may be drawn with them)


def _analyse_star(work: _Work) -> LogAnalysis | LogFailure:
    # A user's bad log is reported and skipped, not a crash of the whole report; bugs (any
    # other exception) still propagate with their traceback.
    try:
        return analyse_log(
            work.paths,
            work.cache_dir,
            work.use_cache,
            work.residuals,
            topic_map=work.topic_map,
            required=work.required,
            figures=work.figures,
            replay_figures=work.replay_figures,
        )
    except FahexError as exc:
        message = str(exc)
        if not any(p.name in message for p in work.paths):  # a stage's error names no file
            message = f"{', '.join(str(p) for p in work.paths)}: {message}"
        return LogFailure(work.paths, message)


def _replay_hints(groups: Sequence[tuple[Path, ...]]) -> list[bool]:
    """Per run: may it be drawn in a replay figure? Guessed from its file name.

    The replay figures show the representative run of the first case (in sorted order) and
    one of exp2; a run is replayed for them by its worker when its name puts it in one of
    those cases. With a run not named like one (identity from metadata or a manifest), every
    run is. A wrong guess costs a reload of that run's log in ``build_report``, not a figure.
    """
    cases: list[tuple[str, str, str] | None] = []
    for group in groups:
        try:
            run = run_id_from_name(group[0])
        except FahexError:  # a malformed name: the worker reports it
            run = None
        cases.append(None if run is None else run.case)
    if any(c is None for c in cases):
        return [True] * len(groups)
    first = min(c for c in cases if c is not None) if cases else None
    return [c is not None and (c == first or c[0] == "exp2") for c in cases]


def analyse_logs(
    paths: Sequence[Path],
    *,
    jobs: int = 1,
    cache_dir: Path | None = None,
    use_cache: bool = True,
    residuals: bool = False,
    on_done: Callable[[LogAnalysis | LogFailure], None] | None = None,
    topic_map: TopicMap | None = None,
    required: Sequence[str] = (),
    executor: Executor | None = None,
    figures: bool = False,
    spool: Path | None = None,
) -> tuple[list[LogAnalysis], list[LogFailure]]:
    """Analyse every run of ``paths`` (grouped by folder and stem) on ``executor``.

    ``paths`` may hold log files, ROS 2 bag folders and saved FlightLog folders. Returns the
    analyses and the runs that failed (FahexError: broken log, no pose or reference, empty
    window), so one bad file does not cost the report of the others. Same-named runs from
    different folders are distinct flights: see ``_distinct_runs``. ``required``: see
    ``analyse_log``. ``executor``: any ``concurrent.futures.Executor`` (a Dask client's);
    without one, ``jobs`` > 1 worker processes, or this process. ``figures``: each worker also
    makes its run's figure inputs (``FigureData``; a report is written), and with ``spool`` (a
    folder) they are written there as each result arrives, so the parent keeps a file name,
    not the arrays, per run.
    """
    groups = [tuple(g) for g in group_by_run(paths).values()]
    if not groups:
        raise ConfigError("no logs given")
    hints = _replay_hints(groups) if figures else [False] * len(groups)
    work = [
        _Work(g, cache_dir, use_cache, residuals, topic_map, tuple(required), figures, hint)
        for g, hint in zip(groups, hints, strict=True)
    ]
    results: list[LogAnalysis] = []
    failures: list[LogFailure] = []

    def take(result: LogAnalysis | LogFailure) -> None:
        if isinstance(result, LogFailure):
            failures.append(result)
        else:
            if spool is not None and isinstance(result.figures, FigureData):
                path = spool / f"{len(results):06d}.pickle"
                path.write_bytes(pickle.dumps(result.figures, protocol=pickle.HIGHEST_PROTOCOL))
                result = replace(result, figures=path)
            results.append(result)
        if on_done is not None:
            on_done(result)

    if executor is not None:
        for result in per_log(_analyse_star, work, executor):
            take(result)
    else:
        with open_executor(jobs if len(work) > 1 else 1) as pool:
            for result in per_log(_analyse_star, work, pool):
                take(result)
    return _distinct_runs(results), failures


def _files(analysis: LogAnalysis) -> str:
    return ", ".join(str(p) for p in analysis.paths) or ", ".join(analysis.log_hashes)


def _renumbered(analysis: LogAnalysis, run: RunId, warning: str) -> LogAnalysis:
    return replace(
        analysis,
        run=run,
        metrics=replace(analysis.metrics, run=run),  # spooled series: renamed when read
        warnings=(*analysis.warnings, warning),
    )


def _distinct_runs(results: Sequence[LogAnalysis]) -> list[LogAnalysis]:
    """Every flight once, under its own run number and its own log names.

    Two runs with one identity are two flights (``fahex-report monday tuesday``, the same
    campaign flown twice with the same file names): the later one (in the order given) becomes
    the next free run number of its case, with a warning naming both. Exact copies (same
    content) are one flight, counted once. Log names given by two runs are keyed by their path
    in the provenance, so no log's hash hides another's.
    """
    used: dict[tuple[str, str, str], set[int]] = {}
    for r in results:
        used.setdefault(r.run.case, set()).add(r.run.run)
    first: dict[RunId, int] = {}
    out: list[LogAnalysis] = []
    for r in results:
        if r.run not in first:
            first[r.run] = len(out)
            out.append(r)
            continue
        kept = out[first[r.run]]
        if sorted(kept.log_hashes.values()) == sorted(r.log_hashes.values()):
            note = f"{_files(r)}: same content as {_files(kept)}; counted once"
            out[first[r.run]] = replace(kept, warnings=(*kept.warnings, note))
            continue
        number = max(used[r.run.case]) + 1
        used[r.run.case].add(number)
        run = RunId(*r.run.case, number)
        first[run] = len(out)
        out.append(
            _renumbered(
                r,
                run,
                f"{_files(r)} is also {r.run.stem}, like {_files(kept)} (another flight with "
                f"the same identity): analysed as run {number} of its case",
            )
        )
    names: dict[str, int] = {}
    for r in out:
        for name in r.log_hashes:
            names[name] = names.get(name, 0) + 1
    return [
        r
        if all(names[n] == 1 for n in r.log_hashes)
        else replace(r, log_hashes={_log_key(r, n, names): h for n, h in r.log_hashes.items()})
        for r in out
    ]


def _log_key(analysis: LogAnalysis, name: str, counts: dict[str, int]) -> str:
    """``name``, or the path given for it when another run has a log of that name too."""
    if counts[name] == 1:
        return name
    given = next((p for p in analysis.paths if p.name == name), None)
    return str(given) if given is not None else str(Path(*analysis.paths[:1]).parent / name)


def campaign_numbers(analyses: Sequence[LogAnalysis]) -> ReportBuild:
    """The campaign's numbers (no report folder): statistics, metrics frame, log hashes.

    Computed once: ``build_report(..., numbers=…)`` writes the report from them.
    """
    runs = sorted(analyses, key=lambda a: a.run)
    campaign = CampaignMetrics.from_runs([a.metrics for a in runs])
    log_hashes: dict[str, str] = {}
    for a in runs:
        log_hashes.update(a.log_hashes)
    warnings = [f"{a.run.stem}: {w}" for a in runs for w in a.warnings]
    skipped = [s for a in runs for s in a.skipped]
    return ReportBuild(None, campaign.to_pandas(), campaign, log_hashes, warnings, skipped=skipped)


def build_report(
    analyses: Sequence[LogAnalysis],
    out_dir: Path | None,
    *,
    options: ReportOptions | None = None,
    extra_provenance: dict[str, Any] | None = None,
    cache_dir: Path | None = None,
    use_cache: bool = True,
    before_swap: Callable[[], None] | None = None,
    topic_map: TopicMap | None = None,
    failures: Sequence[LogFailure] = (),
    numbers: ReportBuild | None = None,
    executor: Executor | None = None,
) -> ReportBuild:
    """Campaign statistics of ``analyses`` and, when ``out_dir`` is given, the report folder.

    ``numbers``: ``campaign_numbers(analyses)`` when already computed (``--check``), not
    computed again. ``before_swap``: passed to ``write_report`` (runs when the report is
    staged, before it replaces the previous one; when it raises, the previous report stays).
    ``failures``: the runs that could not be analysed, listed in index.html beside the skipped
    outputs. ``ReportBuild.skipped`` lists every output not made (each run's, then the
    figures'). The drawn runs' figure inputs come from their analyses (in memory or spooled);
    an analysis made without them (``figures=False``: the cached report's) has its log read
    for them on ``executor`` (None: here) — the drawn runs only, each replayed at most once.
    """
    base = numbers if numbers is not None else campaign_numbers(analyses)
    if out_dir is None:
        return base
    campaign, metrics_df, log_hashes = base.campaign, base.metrics_df, base.log_hashes
    warnings, skipped = list(base.warnings), list(base.skipped)  # copies: the figures' follow
    runs = sorted(analyses, key=lambda a: a.run)

    by_case: dict[Case, list[LogAnalysis]] = {}
    for a in runs:
        by_case.setdefault(a.run.case, []).append(a)
    representatives: dict[Case, LogAnalysis] = {}
    for case, members in by_case.items():
        chosen = representative_run({a.run.run: a.metrics.e_pos.mean for a in members})
        representatives[case] = next(a for a in members if a.run.run == chosen)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    replayed = _replay_cases(representatives)
    inputs = _drawn_figure_inputs(
        representatives, replayed, cache_dir, use_cache, topic_map, executor
    )
    series = {case: fd.series for case, fd in inputs.items() if fd.series is not None}
    timings["series"] = time.perf_counter() - start
    windows = {case: rep.windows for case, rep in representatives.items()}
    provenance = {
        "tool": f"fahex-analysis {fahex_analysis.__version__}",
        "log_hashes": log_hashes,
        "representative_run_rule": REPRESENTATIVE_RUN_RULE,
        **(extra_provenance or {}),
    }
    start = time.perf_counter()
    comparisons = campaign.compare()  # once: metrics.json and the comparison table
    timings["comparisons"] = time.perf_counter() - start
    start = time.perf_counter()
    extra = _replay_figures(
        representatives,
        cache_dir,
        use_cache,
        warnings,
        skipped=skipped,
        topic_map=topic_map,
        inputs=inputs,
    )
    timings["replay_figures"] = time.perf_counter() - start
    start = time.perf_counter()
    paths = write_report(
        out_dir,
        metrics_df=metrics_df,
        run_series_by_case=series,
        windows_by_case=windows,
        provenance=provenance,
        extra_figures=extra,
        metrics_json_extra=metrics_json_sections(
            campaign, comparisons, runs, skipped, representatives
        ),
        options=options,
        comparisons_df=comparisons,
        before_swap=before_swap,
        skipped=[
            *((s.run, s.output, s.reason) for s in skipped),
            *((", ".join(str(p) for p in f.paths), "whole run", f.message) for f in failures),
        ],
    )
    timings["write"] = time.perf_counter() - start  # figures, tables, LaTeX, HTML
    warnings.extend(paths.warnings)
    return ReportBuild(paths, metrics_df, campaign, log_hashes, warnings, timings, skipped)


# What metrics.json keeps of a comparison row (``compare.COMPARE_COLUMNS``): its key and the
# numbers only it has. GEO's and INDI's values, run counts and unit are the ``metrics`` rows of
# the same case and statistic; the confidence level is in ``comparison_method``.
_STORED_ELSEWHERE = frozenset({"unit", "geo", "indi", "n_geo", "n_indi", "confidence"})
COMPARISON_KEYS = tuple(c for c in COMPARE_COLUMNS if c not in _STORED_ELSEWHERE)

COMPARISON_METHOD: dict[str, str | float] = {
    "difference": "indi - geo of run-level values",
    "confidence": 0.95,
    "welch": "scipy.stats.ttest_ind(equal_var=False) confidence interval",
    "bootstrap": "percentile, 10000 draws, numpy default_rng(0) per cell",
    "definition": "docs/metrics.md#comparisons",
}


class ReplayEntry(TypedDict):
    """metrics.json ``replay`` of one run: the flown controller's residual, detected windows."""

    residual: ResidualSummary | None
    detected_windows: list[Window]  # figures.Window records, written as [label, t0, t1]


class MetricsJsonSections(TypedDict):
    """The pipeline's sections of metrics.json (``metrics_json_sections``)."""

    runs: list[CampaignRunRecord]
    drawn_runs: dict[str, str]  # "experiment/controller/condition" → the drawn run's stem
    comparisons: list[dict[Hashable, object]]  # COMPARISON_KEYS → str, int, float or None
    comparison_method: dict[str, str | float]
    replay: dict[str, ReplayEntry]  # run stem → entry
    skipped_outputs: list[dict[str, str]]  # SkippedOutput.record()


def metrics_json_sections(
    campaign: CampaignMetrics,
    comparisons: pd.DataFrame,
    runs: Sequence[LogAnalysis],
    skipped: Sequence[SkippedOutput],
    representatives: dict[Case, LogAnalysis],
) -> MetricsJsonSections:
    """The pipeline's sections of metrics.json (docs/report.md#metrics-json), each once.

    Beside the standard keys (``metrics``: every statistic; ``definitions``; ``windows``: the
    drawn runs' shading): ``runs`` (per run: evaluation window, sample and step counts, rise
    time, step/load/gust windows; no statistic, those are the ``metrics`` rows),
    ``drawn_runs`` (case → the representative run's stem), ``comparisons`` (per GEO vs INDI
    cell: INDI − GEO and its intervals, ``COMPARISON_KEYS``; computed once) and
    ``comparison_method``, ``replay`` and ``skipped_outputs``.
    """
    return {
        "runs": campaign.run_records(),
        "drawn_runs": {"/".join(c): rep.run.stem for c, rep in sorted(representatives.items())},
        "comparisons": comparisons[list(COMPARISON_KEYS)].to_dict(orient="records"),
        "comparison_method": COMPARISON_METHOD,
        "replay": {
            a.run.stem: {"residual": a.residual, "detected_windows": list(a.detected)}
            for a in runs
            if a.residual is not None or a.detected
        },
        # What the inputs did not allow: one entry per output not made, with the reason.
        "skipped_outputs": [s.record() for s in skipped],
    }


def _replay_cases(representatives: dict[Case, LogAnalysis]) -> set[Case]:
    """The cases whose drawn run feeds a replay figure: the first (sorted) and one of exp2."""
    cases = sorted(c for c, rep in representatives.items() if rep.paths)
    if not cases:
        return set()
    out = {cases[0]}
    exp2 = [c for c in cases if c[0] == "exp2"]
    if exp2:
        out.add(("exp2", "indi", "nominal") if ("exp2", "indi", "nominal") in exp2 else exp2[0])
    return out


def _figure_inputs(
    rep: LogAnalysis,
    replayed: bool,
    cache_dir: Path | None,
    use_cache: bool,
    topic_map: TopicMap | None,
    *,
    series: bool,
) -> FigureData:
    """A drawn run's figure inputs: from its analysis (memory or spool file), else its log.

    The log is read again (from the cache or its saved folder) only when the analysis lacks
    them: made without ``figures``, or its worker did not replay a run the figures need.
    """
    data = _held_figure_data(rep)
    enough = _enough(rep, data, replayed, series=series)
    if enough is not None:
        return enough
    if not rep.paths:
        raise ValueError(f"{rep.run.stem}: an analysis without figure inputs needs its log paths")
    log = _reload(rep, cache_dir, use_cache, topic_map)
    plotted = data.series if data is not None else None
    if plotted is None and series:
        plotted = _series(log, rep.metrics)
    return figure_data(log, rep.run, plotted, replay_figures=replayed)


def _held_figure_data(rep: LogAnalysis) -> FigureData | None:
    """The figure inputs ``rep``'s analysis made (in memory or spooled), or None."""
    held = getattr(rep, "figures", None)  # a test's stand-in for a LogAnalysis may lack it
    if isinstance(held, Path):
        data: FigureData = pickle.loads(held.read_bytes())  # our spool file (analyse_logs)
        return data
    return held if isinstance(held, FigureData) else None


def _enough(
    rep: LogAnalysis, data: FigureData | None, replayed: bool, *, series: bool
) -> FigureData | None:
    """``data`` (held by ``rep``'s analysis) when it has what is asked for, else None."""
    if data is None or (data.series is None and series) or (replayed and not data.replayed):
        return None
    if data.series is not None and data.series.run != rep.run:  # a renumbered run
        data = data._replace(series=data.series._replace(run=rep.run))
    return data


def _drawn_figure_inputs(
    representatives: dict[Case, LogAnalysis],
    replayed: set[Case],
    cache_dir: Path | None,
    use_cache: bool,
    topic_map: TopicMap | None,
    executor: Executor | None,
) -> dict[Case, FigureData]:
    """Every drawn run's figure inputs: those its analysis made, the others on ``executor``.

    A run whose inputs its analysis did not make (a cached report's workers make none: the
    drawn runs are known only once every run's metrics are in) has its log read again for
    them, in a worker; the spool files stay with this process (a cluster may not see them).
    """
    inputs: dict[Case, FigureData] = {}
    todo: list[Case] = []
    for case, rep in representatives.items():
        enough = _enough(rep, _held_figure_data(rep), case in replayed, series=True)
        if enough is not None:
            inputs[case] = enough  # a spool file is read once, here
        else:
            todo.append(case)
    work = [
        _Drawn(
            replace(representatives[c], figures=None),
            c in replayed,
            cache_dir,
            use_cache,
            topic_map,
        )
        for c in todo
    ]
    inputs.update(zip(todo, per_log(_drawn_inputs, work, executor), strict=True))
    return {case: inputs[case] for case in representatives}


class _Drawn(NamedTuple):
    """One drawn run's figure-input work item (picklable, for a worker process)."""

    rep: LogAnalysis
    replayed: bool  # the run feeds a replay figure
    cache_dir: Path | None
    use_cache: bool
    topic_map: TopicMap | None


def _drawn_inputs(item: _Drawn) -> FigureData:
    """``_figure_inputs`` of a drawn run, with its series (a module function: it pickles)."""
    return _figure_inputs(
        item.rep, item.replayed, item.cache_dir, item.use_cache, item.topic_map, series=True
    )


def _reload(
    rep: LogAnalysis, cache_dir: Path | None, use_cache: bool, topic_map: TopicMap | None
) -> FlightLog:
    """A drawn run's log again, from the cache (or its saved folder); no table required."""
    return load_flightlog(
        list(rep.paths), topic_map=topic_map, cache_dir=cache_dir, use_cache=use_cache, required=()
    )


def _replay_figures(
    representatives: dict[Case, LogAnalysis],
    cache_dir: Path | None,
    use_cache: bool,
    warnings: list[str] | None = None,
    *,
    skipped: list[SkippedOutput] | None = None,
    topic_map: TopicMap | None = None,
    inputs: dict[Case, FigureData] | None = None,
) -> dict[str, ExtraFigure]:
    """The replay residual of one representative run and exp2's disturbance wrench.

    ``inputs``: the drawn runs' figure inputs (``_figure_inputs``), made by the workers that
    analysed them; a case missing there is read from its log. A figure its run's data cannot
    give (a FahexError: no hover baseline, say) is left out with a line naming the run in
    ``warnings``; the rest of the report does not depend on it. A run that cannot be replayed
    at all (``replay_blocker``) leaves its figure out with a ``SkippedOutput`` in ``skipped``.
    """
    figures: dict[str, ExtraFigure] = {}
    chosen = _replay_cases(representatives)
    if not chosen:
        return figures
    cases = sorted(c for c, rep in representatives.items() if rep.paths)

    def data_of(case: Case) -> FigureData:
        if inputs is not None and case in inputs and inputs[case].replayed:
            return inputs[case]
        return _figure_inputs(
            representatives[case], True, cache_dir, use_cache, topic_map, series=False
        )

    def usable(run: RunId, data: FigureData, figure: str) -> bool:
        if data.blocker is not None:
            if skipped is not None:
                skipped.append(SkippedOutput(run.stem, f"figure {figure}", data.blocker))
            return False
        error = (data.errors or {}).get(figure)
        if error is not None:
            if warnings is not None:
                warnings.append(f"{run.stem}: figure {figure} skipped: {error}")
            return False
        return True

    first = representatives[cases[0]]
    data = data_of(cases[0])
    if (
        usable(first.run, data, "replay_residual")
        and data.logged is not None
        and data.recomputed is not None
    ):
        figures["replay_residual"] = ExtraFigure(
            figure_replay_residual(data.logged, data.recomputed, title=first.run.stem),
            f"Replay of {first.run.stem}: logged vs recomputed rotor commands "
            "(the controller that flew, recomputed open-loop from the logged inputs).",
        )
    exp2 = sorted(c for c in chosen if c[0] == "exp2")
    if exp2:
        rep = representatives[exp2[0]]
        data = data_of(exp2[0])
        if usable(rep.run, data, "disturbance_exp2") and data.wrench is not None:
            loads = [w for w in rep.windows if w.label == "load"]
            figures["disturbance_exp2"] = ExtraFigure(
                figure_disturbance(data.wrench, loads, title=rep.run.stem),
                f"Disturbance wrench estimated by replay (INDI's filtered measurements, c_f "
                f"calibrated at hover) on {rep.run.stem}, against the known load "
                "(4.905 N, 0.638 N·m); shaded: loaded window. The offset before the load is "
                "what the nominal model misses at hover (CoM offset, c_τ), so the load is the "
                "step, not the level.",
            )
    return figures
