"""``fahex-sim``: fly experiments in the digital twin and write the lab's logs.

Examples::

    fahex-sim exp2 --runs 10 --out logs/exp2          # one experiment, both controllers
    fahex-sim campaign --runs 10 --out logs --jobs 2  # all five → logs/exp1 … logs/exp5
    fahex-sim exp1 --conditions cf0.5 --controllers indi --runs 3 --seed 7 --out logs/exp1
    fahex-sim campaign --runs 2 --duration-scale 0.3 --out logs   # a quick CI-sized campaign
    fahex-sim calibrate --targets data/calibration/study_tables_1_3.toml --out calibrated.toml
    fahex-sim refly logs/exp2/exp2_geo_nominal_run01.mcap --controller indi --out refly
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from fahex_analysis.atomic import check_output_dir, writing
from fahex_analysis.cli.common import run_command
from fahex_analysis.cli.validate import check_config_file, check_finite, check_jobs
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONTROLLERS, EXPERIMENTS
from fahex_analysis.progress import Progress

if TYPE_CHECKING:
    from fahex_analysis.sim.records import RunSummary

PROG = "fahex-sim"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Fly the experiments closed-loop in simulation and write one MCAP per run "
        "(exp<N>_<controller>_<condition>_run<NN>.mcap).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1] if __doc__ else None,
    )
    parser.add_argument(
        "what",
        help=f"an experiment ({', '.join(EXPERIMENTS)}), 'campaign' (all five), 'calibrate' "
        "(fit the twin to published numbers: fahex-sim calibrate --help) or 'refly' (re-fly a "
        "logged run: fahex-sim refly --help)",
    )
    parser.add_argument(
        "--runs", type=int, default=10, help="runs per controller and condition (default 10)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder (campaign: one sub-folder per experiment)",
    )
    parser.add_argument(
        "--seed",
        type=int,
        default=0,
        help="campaign seed; each run's seed derives from it and the run's name (default 0)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--controllers", default=",".join(CONTROLLERS), help="comma list of geo,indi (default both)"
    )
    parser.add_argument(
        "--conditions",
        default=None,
        help="comma list of conditions (default: all of the experiment)",
    )
    parser.add_argument(
        "--duration-scale",
        type=float,
        default=1.0,
        help="scale every hold of the schedule, e.g. 0.3 for quick tests (default 1)",
    )
    parser.add_argument(
        "--tlog",
        action="store_true",
        help="also write a MAVLink .tlog of the flight-controller side (own clock)",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="vehicle/simulator TOML (default: the shipped data/vehicle/fahex.toml)",
    )
    parser.add_argument(
        "--plant",
        type=Path,
        default=None,
        metavar="VEHICLE.toml",
        help="fly this vehicle (its [plant], e.g. fahex-identify's output) with the controllers "
        "of --config",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        metavar="VEHICLE.toml",
        help="the controllers use this vehicle's whole model (per-rotor c_f, CoM, inertia; e.g. "
        "fahex-identify's output) instead of the nominal one: GEO with the identified model",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no per-run lines")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def _split(value: str | None) -> list[str] | None:
    return None if value is None else [v.strip() for v in value.split(",") if v.strip()]


def _check_config(path: Path | None) -> None:
    """Read and validate the vehicle/simulator TOML once, before any worker flies."""
    from fahex_analysis.sim.params import load_sim_params
    from fahex_analysis.vehicle import load_vehicle_config

    if path is not None:
        check_config_file(path, "--config")
    load_vehicle_config(path)  # every bad key, one line each; a singular allocation too
    load_sim_params(path)


def _body(args: argparse.Namespace) -> int:
    if args.what == "campaign":
        experiments = list(EXPERIMENTS)
    elif args.what in EXPERIMENTS:
        experiments = [args.what]
    else:
        raise ConfigError(
            f"unknown experiment '{args.what}'; "
            f"expected one of {', '.join(EXPERIMENTS)} or campaign"
        )
    if args.runs < 1:
        raise ConfigError(f"--runs must be ≥ 1, got {args.runs}")
    check_jobs(args.jobs)
    check_finite("--duration-scale", args.duration_scale, low=0.0, low_open=True, high=100.0)
    conditions = _split(args.conditions)
    if conditions is not None and len(experiments) > 1:
        raise ConfigError("--conditions applies to a single experiment, not to a campaign")
    _check_config(args.config)
    if args.plant is not None:
        check_config_file(args.plant, "--plant")
    if args.model is not None:
        check_config_file(args.model, "--model")
    check_output_dir(args.out)
    # The simulator (numba, scipy.signal, the MCAP writer) loads here, not for --help.
    from fahex_analysis.sim.campaign import CampaignPlan, fly_campaign, plan_runs

    specs = plan_runs(
        experiments,
        runs=args.runs,
        base_seed=args.seed,
        controllers=_split(args.controllers) or list(CONTROLLERS),
        conditions=conditions,
        duration_scale=args.duration_scale,
    )
    plan = CampaignPlan(
        specs, args.out, per_experiment_dirs=len(experiments) > 1, write_tlog=args.tlog
    )
    progress = Progress(len(specs), f"{PROG}: flying {len(specs)} runs", enabled=not args.quiet)

    def done(summaries: list[RunSummary], n: int) -> None:
        if not args.quiet:
            for s in summaries:
                print(s.line(), flush=True)
        progress.advance(n)

    controller_model = None
    if args.model is not None:  # read before any flight: a bad file costs no work
        from fahex_analysis.replay.identify_model import full_model
        from fahex_analysis.vehicle import load_vehicle_config

        controller_model = full_model(load_vehicle_config(args.model))
    start = time.monotonic()
    with writing(args.out), tempfile.TemporaryDirectory() as tmp:  # each log written atomically
        config_path = args.config
        if args.plant is not None:  # workers read one file: the controllers' config + the plant
            from fahex_analysis.replay.identify_model import plant_toml

            config_path = Path(tmp) / "plant.toml"
            config_path.write_text(plant_toml(args.config, args.plant) + "\n", encoding="utf-8")
        summaries = fly_campaign(
            plan,
            jobs=args.jobs,
            config_path=config_path,
            on_batch_done=done,
            controller_model=controller_model,
        )
    diverged = [s.stem for s in summaries if s.diverged]
    sim_s = sum(s.duration_s for s in summaries)
    wall = time.monotonic() - start
    print(
        f"{PROG}: {len(summaries)} runs, {sim_s:.0f} simulated s in {wall:.1f} s "
        f"({sim_s / max(wall, 1e-9):.0f}× real time), logs in {args.out}"
        + (f"; DIVERGED: {', '.join(diverged)}" if diverged else ""),
        file=sys.stderr,
    )
    return 1 if diverged else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-sim`` (``calibrate …``, ``refly …``: their own cli modules)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args[:1] == ["calibrate"]:
        from fahex_analysis.cli.calibrate import main as calibrate_main

        return calibrate_main(args[1:])
    if args[:1] == ["refly"]:
        from fahex_analysis.cli.refly import main as refly_main

        return refly_main(args[1:])
    return run_command(PROG, build_parser(), _body, args)


if __name__ == "__main__":
    sys.exit(main())
