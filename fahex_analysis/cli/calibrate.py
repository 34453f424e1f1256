"""``fahex-sim calibrate``: fit the twin's declared unknowns to a study's published numbers.

Examples::

    fahex-sim calibrate --targets data/calibration/study_tables_1_3.toml --out calibrated.toml
    fahex-sim calibrate --targets t.toml --out c.toml --unknowns k_p,k_q,cf_scale --runs 3 --jobs 2
    fahex-sim exp2 --config calibrated.toml --runs 10 --out logs/exp2   # fly the calibrated twin

Also the glue between the simulator core and the metrics stage (the core may not import a
stage): :class:`MetricsEvaluator` computes the target cells from flown runs in memory (sim →
FlightLog tables → ``run_metrics`` → ``CampaignMetrics``, no MCAP), and :func:`calibrate_twin`
is the library entry point with it filled in. docs/simulator.md#calibration describes the method.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from fahex_analysis.atomic import check_output_file, writing
from fahex_analysis.cli.common import run_command
from fahex_analysis.cli.validate import check_config_file, check_finite, check_jobs
from fahex_analysis.errors import ConfigError, EmptyWindowError

if TYPE_CHECKING:
    from fahex_analysis.sim.calibrate import CalibrationResult, Evaluation, Loss, Method
    from fahex_analysis.sim.records import SimResult
    from fahex_analysis.sim.targets import Cell, CellKey, Targets

PROG = "fahex-sim calibrate"
# sim.calibrate.METHODS, spelled here so that --help loads no numpy (a test checks they agree).
METHODS = ("least_squares", "powell")
LOSSES = ("squared", "soft_l1")


def known_statistics() -> dict[str, tuple[str, ...]]:
    """Each metric identifier of metrics.csv and the statistics computed for it."""
    from fahex_analysis.metrics.campaign import METRICS, POOLED_METRICS, STATISTICS

    out: dict[str, tuple[str, ...]] = {}
    for metric in METRICS:
        wanted: tuple[str, ...]
        if metric == "rise_roll":
            wanted = ("mean", "run_mean", "run_std", "not_reached")
        else:
            wanted = ("mean", "peak", "run_mean", "run_std")
            if metric in POOLED_METRICS:
                wanted += ("pooled_mean", "pooled_std")
        out[metric] = tuple(s for s in STATISTICS if s in wanted)
    return out


def read_targets(path: Path) -> Targets:
    """The targets file at ``path``, checked against the metric identifiers the pipeline has."""
    from fahex_analysis.sim.targets import load_targets

    return load_targets(path, known_statistics())


@dataclass(frozen=True)
class MetricsEvaluator:
    """The target cells from flown runs, with the metrics stage's own code (picklable)."""

    def run_summary(self, result: SimResult) -> object:
        """The run's ``RunMetrics`` over its evaluation window, None when it has no metrics."""
        from fahex_analysis.flightlog import FlightLog
        from fahex_analysis.metrics import run_metrics

        try:
            return run_metrics(FlightLog(tables=result.tables, run=result.spec.run))
        except EmptyWindowError:  # a diverged run: NaN poses leave the window empty
            return None

    def cell_values(
        self, summaries: Sequence[object], cells: Sequence[Cell]
    ) -> dict[CellKey, float]:
        """The value of every cell the runs' metrics.csv rows hold."""
        from fahex_analysis.metrics import CampaignMetrics, RunMetrics

        runs = [s for s in summaries if isinstance(s, RunMetrics)]
        if not runs:
            return {}
        frame = CampaignMetrics.from_runs(runs).to_pandas()
        key_columns = ("experiment", "controller", "condition", "metric", "statistic")
        keys = zip(*(frame[c].astype(str) for c in key_columns), strict=True)
        table = dict(zip(keys, frame["value"].to_numpy(dtype=float).tolist(), strict=True))
        return {c.key: table[c.key] for c in cells if c.key in table}


def calibrate_twin(
    targets: Path | Targets,
    *,
    config_path: Path | None = None,
    unknowns: Sequence[str] | None = None,
    declaration: Path | None = None,
    runs: int = 3,
    base_seed: int = 0,
    duration_scale: float = 1.0,
    jobs: int = 1,
    max_evals: int = 200,
    method: Method = "least_squares",
    on_evaluation: Callable[[Evaluation], None] | None = None,
    loss: Loss = "squared",
) -> CalibrationResult:
    """Calibrate the twin of ``config_path`` to a targets file (library entry point).

    See :func:`fahex_analysis.sim.calibrate.calibrate`; the result's ``toml`` is the
    calibrated config, to be written by the caller.
    """
    from fahex_analysis.sim.calibrate import calibrate
    from fahex_analysis.sim.targets import Targets

    loaded = targets if isinstance(targets, Targets) else read_targets(Path(targets))
    return calibrate(
        loaded, MetricsEvaluator(), config_path=config_path, unknowns=unknowns,
        declaration=declaration, runs=runs, base_seed=base_seed,
        duration_scale=duration_scale, jobs=jobs, max_evals=max_evals, method=method,
        on_evaluation=on_evaluation, loss=loss,
    )  # fmt: skip


def write_text_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file beside it and one rename."""
    with writing(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def build_parser() -> argparse.ArgumentParser:
    """The ``fahex-sim calibrate`` options."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Fit the twin's unknowns (gains, reference model, thrust and c_τ error, CoM\n"
        "offset, inertia error, rotor lag, delays, vibration) to a study's published numbers:\n"
        "minimise Σ ln(twin/study)² over the target cells with a bounded scipy optimizer, every\n"
        "evaluation flying the same runs with the same seeds (common random numbers). Writes\n"
        "the input config with the fitted values and a [calibration] block\n"
        "(docs/simulator.md#calibration).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1].split("\n\n", 2)[1] if __doc__ else None,
    )
    parser.add_argument(
        "--targets", type=Path, required=True,
        help="targets TOML: cells = [{experiment, controller, condition, metric, statistic, "
        "value}, …] with metrics.csv identifiers (e.g. data/calibration/study_tables_1_3.toml)",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=Path, required=True,
        help="calibrated config TOML to write (atomically): the input config, new values, "
        "[calibration] block",
    )  # fmt: skip
    parser.add_argument(
        "--config", type=Path, default=None,
        help="vehicle/simulator TOML to start from (default: the shipped data/vehicle/fahex.toml)",
    )  # fmt: skip
    parser.add_argument(
        "--declared", type=Path, default=None,
        help="TOML with [calibration.unknowns.NAME] bounds = [low, high] (default: the config's "
        "own [calibration.unknowns], else the shipped data/vehicle/unknowns.toml)",
    )  # fmt: skip
    parser.add_argument(
        "--unknowns", default=None,
        help="comma list of declared unknowns to fit, e.g. k_p,k_q,cf_scale (default: all)",
    )  # fmt: skip
    parser.add_argument(
        "--runs", type=int, default=3,
        help="runs per case and evaluation; their seeds stay fixed (default 3)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=int, default=0, help="campaign seed the run seeds derive from (default 0)"
    )
    parser.add_argument(
        "--duration-scale", type=float, default=1.0,
        help="scale every hold of the schedules, e.g. 0.3 for a quick look (default 1)",
    )  # fmt: skip
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--max-evals", type=int, default=200,
        help="most objective evaluations (each flies every case once; default 200)",
    )  # fmt: skip
    parser.add_argument(
        "--method", choices=METHODS, default="least_squares",
        help="least_squares: trust-region on the log-ratio residuals (default); powell: "
        "derivative-free line searches (moves the whole-ms delays across their range)",
    )  # fmt: skip
    parser.add_argument(
        "--loss", choices=LOSSES, default="squared",
        help="squared: Σ ln(twin/study)² (default); soft_l1: quadratic within 2×, linear "
        "beyond, so a few cells no parameter within bounds reaches do not outweigh the rest",
    )  # fmt: skip
    parser.add_argument("--quiet", action="store_true", help="no per-evaluation lines")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def _split(value: str | None) -> list[str] | None:
    return None if value is None else [v.strip() for v in value.split(",") if v.strip()]


def _body(args: argparse.Namespace) -> int:
    from fahex_analysis.sim.calibrate import load_declaration, select_unknowns
    from fahex_analysis.sim.params import load_sim_params
    from fahex_analysis.vehicle import load_vehicle_config

    # Every argument and file is checked before the first flight.
    if args.runs < 1:
        raise ConfigError(f"--runs must be ≥ 1, got {args.runs}")
    if args.max_evals < 1:
        raise ConfigError(f"--max-evals must be ≥ 1, got {args.max_evals}")
    check_jobs(args.jobs)
    check_finite("--duration-scale", args.duration_scale, low=0.05, high=10.0)
    check_config_file(args.targets, "--targets")
    if args.config is not None:
        check_config_file(args.config, "--config")
    if args.declared is not None:
        check_config_file(args.declared, "--declared")
    check_output_file(args.out, "calibrated config")
    targets = read_targets(args.targets)
    load_vehicle_config(args.config)
    load_sim_params(args.config)
    chosen = select_unknowns(load_declaration(args.config, args.declared), _split(args.unknowns))

    names = [u.name for u in chosen]
    print(
        f"{PROG}: {len(targets.cells)} cells"
        + (f" and {len(targets.limits)} limits" if targets.limits else "")
        + f" in {len(targets.cases)} cases, "
        f"{args.runs} run(s) per case, unknowns: {', '.join(names)}",
        file=sys.stderr,
    )

    def show(e: Evaluation) -> None:
        if args.quiet:
            return
        point = " ".join(f"{n}={v:.4g}" for n, v in zip(names, e.values, strict=True))
        flag = f" DIVERGED {len(e.diverged)}" if e.diverged else ""
        print(
            f"eval {e.index:4d}: objective {e.objective:10.5f}  best {e.best:10.5f}  "
            f"[{e.seconds:.1f} s]{flag}  {point}",
            file=sys.stderr,
            flush=True,
        )

    result = calibrate_twin(
        targets, config_path=args.config, unknowns=names, declaration=args.declared,
        runs=args.runs, base_seed=args.seed, duration_scale=args.duration_scale,
        jobs=args.jobs, max_evals=args.max_evals, method=args.method, on_evaluation=show,
        loss=args.loss,
    )  # fmt: skip
    write_text_atomically(args.out, result.toml)
    for u, v0, v in zip(result.unknowns, result.start, result.values, strict=True):
        print(f"  {u.name:20s} {v0:10.4g} → {v:10.4g}   bounds [{u.low:g}, {u.high:g}]")
    print(
        f"{PROG}: objective {result.start_objective:.4f} → {result.objective:.4f} after "
        f"{len(result.evaluations)} evaluations ({result.stop_reason}); Σ ln² "
        f"{result.squared_log_ratio():.4f}; "
        f"{100 * result.share_within(1.5):.0f} % of cells within 1.5×, "
        f"{100 * result.share_within(2.0):.0f} % within 2×; wrote {args.out}",
        file=sys.stderr,
    )
    broken = [fit for fit in result.limits if not fit.holds]
    if result.limits:
        print(
            f"{PROG}: {len(result.limits) - len(broken)} of {len(result.limits)} limits hold"
            + "".join(f"; {f.cell.label()} = {f.twin:.4g} > {f.cell.value:g}" for f in broken),
            file=sys.stderr,
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-sim calibrate`` (dispatched by ``fahex-sim``)."""
    return run_command(PROG, build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
