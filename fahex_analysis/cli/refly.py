"""``fahex-sim refly``: re-fly a logged run in the twin; ``fahex-report --compare``: two runs.

Examples::

    fahex-sim refly logs/exp2/exp2_geo_nominal_run01.mcap --out refly
    fahex-sim refly LOG --plant identified.toml --controller both --out refly
    fahex-report --compare LOG refly/exp2_geo_nominal_run01.refly-geo.mcap --out compare

The glue between the ingest and metrics stages and the simulator core (the core may not import a
stage): :func:`refly_log` reads the log through ``ingest.load.load_flightlog`` (a raw MCAP/bag or a
saved FlightLog folder), hands its setpoint and event tables to ``sim.refly`` and writes the
re-flown MCAPs; :func:`compare_logs` computes both runs' metrics for ``report.compare_runs``.
docs/simulator.md#re-flying-a-log describes the method.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

from fahex_analysis.atomic import check_output_dir, writing
from fahex_analysis.cli.common import add_log_options, output_path, printable, run_command
from fahex_analysis.cli.validate import check_config_file, check_input, usable_cache_dir
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONTROLLERS

if TYPE_CHECKING:
    from fahex_analysis.flightlog import FlightLog, RunId
    from fahex_analysis.ingest.topics import TopicMap
    from fahex_analysis.report.compare_runs import RunComparison
    from fahex_analysis.sim.records import SimResult
    from fahex_analysis.sim.refly import LoggedSchedule

PROG = "fahex-sim refly"
COMPARE_PROG = "fahex-report --compare"
CONTROLLER_CHOICES = (*CONTROLLERS, "both")


class ReflyOutcome(NamedTuple):
    """What ``refly_log`` flew and wrote."""

    flown: RunId  # the log's identity
    flown_controller: str  # what flew it (the controller table, else the identity)
    schedule: LoggedSchedule
    results: tuple[SimResult, ...]  # one per re-flying controller
    paths: tuple[Path, ...]  # the re-flown MCAPs, same order


def read_log(
    log: Path,
    *,
    topic_map: TopicMap | None = None,
    cache_dir: Path | None = None,
    use_cache: bool = True,
) -> FlightLog:
    """The log's FlightLog (whatever tables it has), with a run identity; ConfigError without."""
    from fahex_analysis.ingest.load import load_flightlog

    flightlog = load_flightlog(
        log, topic_map=topic_map, cache_dir=cache_dir, use_cache=use_cache, required=()
    )
    if flightlog.run is None:
        raise ConfigError(
            f"{log}: run identity unknown (no fahex_run metadata, run name or manifest entry); "
            "name it like exp2_geo_nominal_run01.mcap so the twin knows the experiment"
        )
    return flightlog


def _flown_controller(flightlog: FlightLog) -> tuple[str, float | None]:
    """(controller, rate [Hz]) of the controller table, else the identity's controller."""
    import numpy as np

    assert flightlog.run is not None  # read_log checked it
    table = flightlog.table("controller", ["t", "controller", "rate_hz"])
    controller = flightlog.run.controller
    rate: float | None = None
    if len(table):
        names = [str(n) for n in table["controller"].dropna().unique() if str(n) in CONTROLLERS]
        if len(names) == 1:
            controller = names[0]
        rates = table["rate_hz"].to_numpy(dtype=float)
        rates = rates[np.isfinite(rates) & (rates > 0)]
        if rates.size:
            rate = float(np.median(rates))
    return controller, rate


def schedule_of(flightlog: FlightLog, source: str) -> LoggedSchedule:
    """The twin's Scenario from the log's setpoint and events tables (``sim.refly``)."""
    from fahex_analysis.sim.refly import schedule_from_log

    assert flightlog.run is not None
    sp = flightlog.table("setpoint")
    ev = flightlog.table("events")
    events = list(
        zip(
            ev["t"].to_numpy(dtype=float).tolist(),
            ev["name"].astype(str).tolist(),
            ev["detail"].astype(str).tolist(),
            strict=True,
        )
    )
    return schedule_from_log(
        sp["t"].to_numpy(dtype=float),
        sp[["x", "y", "z"]].to_numpy(dtype=float),
        sp[["qw", "qx", "qy", "qz"]].to_numpy(dtype=float),
        events,
        experiment=flightlog.run.experiment,
        source=source,
    )


def refly_log(
    log: Path,
    out_dir: Path,
    *,
    plant: Path | None = None,
    config: Path | None = None,
    controller: str | None = None,
    seed: int | None = None,
    topic_map: TopicMap | None = None,
    cache_dir: Path | None = None,
    use_cache: bool = True,
) -> ReflyOutcome:
    """Re-fly ``log`` in the twin and write ``<flown stem>.refly-<controller>.mcap`` to ``out_dir``.

    ``plant``: fly this vehicle TOML's plant (e.g. fahex-identify's) with ``config``'s controllers;
    ``controller``: geo, indi, both, or None for the flown one; ``seed``: campaign seed the run
    seed derives from (default: the seed a fahex-sim log recorded, else 0).
    """
    from fahex_analysis.sim.campaign import write_result
    from fahex_analysis.sim.params import load_sim_params
    from fahex_analysis.sim.refly import check_rate, refly, refly_file_name, refly_seed
    from fahex_analysis.vehicle import load_vehicle_config

    if controller is not None and controller not in CONTROLLER_CHOICES:
        raise ConfigError(f"--controller must be one of {', '.join(CONTROLLER_CHOICES)}")
    flightlog = read_log(log, topic_map=topic_map, cache_dir=cache_dir, use_cache=use_cache)
    flown = flightlog.run
    assert flown is not None
    schedule = schedule_of(flightlog, str(log))
    flown_controller, logged_rate = _flown_controller(flightlog)
    if controller is None:
        controllers: tuple[str, ...] = (flown_controller,)
    elif controller == "both":
        controllers = CONTROLLERS
    else:
        controllers = (controller,)
    metadata = flightlog.provenance.metadata
    logged_seed = (
        metadata.get("seed") if metadata.get("source", "").startswith("fahex-sim") else None
    )
    with tempfile.TemporaryDirectory(prefix="fahex-refly-") as tmp:
        config_path = config
        if plant is not None:  # the controllers of --config flying the plant of --plant
            from fahex_analysis.replay.identify_model import plant_toml

            config_path = Path(tmp) / "plant.toml"
            config_path.write_text(plant_toml(config, plant) + "\n", encoding="utf-8")
        vehicle = load_vehicle_config(config_path)
        sim = load_sim_params(config_path)
    from fahex_analysis.sim.scenario import RunSpec

    # Without a controller table, the rate the run's condition implies (exp4's, else 500 Hz).
    rate = logged_rate if logged_rate is not None else RunSpec(run=flown, seed=0).rate_hz
    results = refly(
        schedule, flown, vehicle, sim,
        controllers=controllers, seed=refly_seed(flown, seed, logged_seed),
        rate_hz=check_rate(rate, sim, str(log)),
    )  # fmt: skip
    paths = []
    with writing(out_dir):
        out_dir.mkdir(parents=True, exist_ok=True)
        for result in results:
            path = output_path(out_dir, refly_file_name(flown, result.spec.run.controller))
            if plant is not None:
                result.metadata["plant"] = plant.name
            write_result(result, path, write_tlog=False)
            paths.append(path)
    return ReflyOutcome(flown, flown_controller, schedule, tuple(results), tuple(paths))


def build_parser() -> argparse.ArgumentParser:
    """The ``fahex-sim refly`` options."""
    doc = __doc__ or ""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Re-fly a logged run in the twin: its own setpoints and events (experiment "
        "start/end, steps, the exp2 load where the log says; exp3's gust from the fan jet and "
        "the path, as the twin models it), closed-loop, with the flown controller and rate or "
        "the other one. Writes <flown stem>.refly-<controller>.mcap (docs/simulator.md).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=doc.split("Examples::", 1)[1].split("\n\n", 2)[1] if "Examples::" in doc else None,
    )
    add = parser.add_argument
    add("log", type=Path, help="the log: a raw MCAP/bag or a saved FlightLog folder")
    add("--out", type=Path, required=True, help="folder for the re-flown MCAP(s)")
    add(
        "--plant", type=Path, default=None, metavar="VEHICLE.toml",
        help="fly this vehicle's [plant] (e.g. fahex-identify's) with --config's controllers",
    )  # fmt: skip
    add(
        "--config", type=Path, default=None,
        help="vehicle/simulator TOML (default: the shipped data/vehicle/fahex.toml)",
    )  # fmt: skip
    add(
        "--controller", choices=CONTROLLER_CHOICES, default=None,
        help="re-fly with geo, indi or both (default: the flown controller)",
    )  # fmt: skip
    add(
        "--seed", type=int, default=None,
        help="campaign seed the run's seed derives from (default: the seed a fahex-sim log "
        "recorded, else 0)",
    )  # fmt: skip
    add_log_options(parser)
    add("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def _cache(args: argparse.Namespace, prog: str) -> bool:
    """Whether to use the ingest cache (a warning and no cache when it cannot be written)."""
    if args.no_cache:
        return False
    warning = usable_cache_dir(args.cache_dir)
    if warning is not None:
        print(f"{prog}: warning: {warning}", file=sys.stderr)
        return False
    return True


def _body(args: argparse.Namespace) -> int:
    from fahex_analysis.ingest.topics import load_topic_map

    check_input(args.log)
    for option, path in (("--config", args.config), ("--plant", args.plant)):
        if path is not None:
            check_config_file(path, option)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    check_output_dir(args.out)
    outcome = refly_log(
        args.log, args.out, plant=args.plant, config=args.config, controller=args.controller,
        seed=args.seed, topic_map=load_topic_map(args.topic_map), cache_dir=args.cache_dir,
        use_cache=_cache(args, PROG),
    )  # fmt: skip
    for note in outcome.schedule.notes:
        print(f"{PROG}: note: {printable(note)}", file=sys.stderr)
    for result, path in zip(outcome.results, outcome.paths, strict=True):
        print(printable(result.summary.line()))
        print(f"{PROG}: wrote {printable(str(path))}", file=sys.stderr)
    return 1 if any(r.summary.diverged for r in outcome.results) else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-sim refly`` (dispatched by ``fahex-sim``)."""
    return run_command(PROG, build_parser(), _body, argv)


# --------------------------------------------------------------------------- compare


def compare_logs(
    flown: Path,
    reflown: Path,
    *,
    topic_map: TopicMap | None = None,
    cache_dir: Path | None = None,
    use_cache: bool = True,
) -> RunComparison:
    """Both runs' run-level metrics side by side (``report.compare_runs``)."""
    from fahex_analysis.metrics import run_metrics
    from fahex_analysis.report.compare_runs import compare_run_metrics

    metrics = [
        run_metrics(read_log(p, topic_map=topic_map, cache_dir=cache_dir, use_cache=use_cache))
        for p in (flown, reflown)
    ]
    return compare_run_metrics(metrics[0], metrics[1])


def build_compare_parser() -> argparse.ArgumentParser:
    """The ``fahex-report --compare`` options."""
    parser = argparse.ArgumentParser(
        prog=COMPARE_PROG,
        description="Compare two runs metric by metric — a flown log and its re-flight "
        "(fahex-sim refly), or any two logs: each run-level metric of both, their difference "
        "and ratio, as compare.csv, compare.tex and index.html in --out.",
    )
    add = parser.add_argument
    add(
        "--compare", nargs=2, type=Path, required=True, metavar=("FLOWN", "REFLOWN"),
        help="the two logs (raw MCAP/bag or saved FlightLog folders)",
    )  # fmt: skip
    add("--out", type=Path, required=True, help="output folder (a report folder)")
    add_log_options(parser)
    add("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def _compare_body(args: argparse.Namespace) -> int:
    from fahex_analysis.ingest.topics import load_topic_map
    from fahex_analysis.report.compare_runs import write_comparison
    from fahex_analysis.report.outputs import check_report_target

    for path in args.compare:
        check_input(path)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    check_report_target(args.out)
    comparison = compare_logs(
        args.compare[0], args.compare[1], topic_map=load_topic_map(args.topic_map),
        cache_dir=args.cache_dir, use_cache=_cache(args, COMPARE_PROG),
    )  # fmt: skip
    out = write_comparison(comparison, args.out)
    for r in comparison.rows:
        print(
            f"{r.metric:10s} {r.statistic:12s} {r.flown:12.6g} {r.reflown:12.6g} "
            f"{r.diff:12.4g} {r.ratio:8.4f}"
        )
    print(f"{COMPARE_PROG}: {len(comparison.rows)} metrics, wrote {printable(str(out))}")
    return 0


def compare_main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-report --compare`` (dispatched by ``fahex-report``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    parser = build_compare_parser()
    # ``--compare -h`` would read -h as one of the two logs: help wherever it stands.
    if any(a in ("-h", "--help") for a in args[: args.index("--") if "--" in args else None]):
        parser.print_help()
        return 0
    return run_command(COMPARE_PROG, parser, _compare_body, args)


if __name__ == "__main__":
    sys.exit(main())
