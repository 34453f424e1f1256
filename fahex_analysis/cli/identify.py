"""fahex-identify: identify the vehicle (c_f per rotor, CoM, inertia, rotor lag) from its logs.

Writes VEHICLE.toml, a vehicle config every command reads (``fahex-replay --model``,
``fahex-sim --plant``, ``--config``) with an ``[identification]`` block (value, 95 % interval,
nominal, identifiable and why per parameter), and with ``--report DIR`` a report folder:
``identification.csv``, ``identification.tex`` (standalone LaTeX) and ``index.html`` with the
identified vs nominal model and GEO's hover bias. Several logs give one joint fit
(docs/identification.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from fahex_analysis.atomic import check_output_file, writing
from fahex_analysis.cli.common import add_log_options, printable, run_command
from fahex_analysis.cli.validate import check_config_file, check_inputs, usable_cache_dir

PROG = "fahex-identify"


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of fahex-identify."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("logs", type=Path, nargs="+", help="logs (files, bag folders, saved runs)")
    add_log_options(parser)
    parser.add_argument("--out", type=Path, required=True, help="vehicle TOML to write")
    parser.add_argument(
        "--report",
        type=Path,
        default=None,
        help="report folder (identification.csv, .tex, index.html)",
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="nominal vehicle TOML (default: the shipped one)"
    )
    parser.add_argument(
        "--known-inertia",
        action="store_true",
        help="the config's inertia is the vehicle's: identify c_tau/c_f instead (confounded)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    return parser


def _body(args: argparse.Namespace) -> int:
    check_inputs(args.logs)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    if args.config is not None:
        check_config_file(args.config, "--config")
    if not args.no_cache:
        warning = usable_cache_dir(args.cache_dir)
        if warning is not None:
            print(f"{PROG}: warning: {printable(warning)}", file=sys.stderr)
            args.no_cache = True
    check_output_file(args.out, "--out file")
    if args.report is not None:
        from fahex_analysis.report.outputs import check_report_target

        check_report_target(args.report)
    from fahex_analysis.ingest.load import load_flightlog
    from fahex_analysis.ingest.topics import load_topic_map
    from fahex_analysis.replay.identify import identify
    from fahex_analysis.replay.identify_model import vehicle_toml
    from fahex_analysis.vehicle import load_vehicle_config

    config = load_vehicle_config(args.config)
    topic_map = load_topic_map(args.topic_map)
    logs = [
        load_flightlog(
            path, topic_map=topic_map, cache_dir=args.cache_dir, use_cache=not args.no_cache,
            required=(),
        )
        for path in args.logs
    ]  # fmt: skip

    def say(message: str) -> None:
        if not args.quiet:
            print(printable(f"{PROG}: {message}"), file=sys.stderr)

    result = identify(logs, config, known_inertia=args.known_inertia, progress=say)
    text = vehicle_toml(config, result, [str(p) for p in args.logs])
    with writing(args.out):
        args.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.out.with_name(f".{args.out.name}.tmp")
        tmp.write_text(text + "\n", encoding="utf-8")
        tmp.replace(args.out)
    if args.report is not None:
        from fahex_analysis.report.identification import write_identification_report

        write_identification_report(result, config, args.report)
    for p in result.parameters:
        shown = (
            f"{p.value:.5g} [{p.low:.5g}, {p.high:.5g}] {p.unit}"
            if p.identifiable
            else f"{p.value:.5g} {p.unit} (nominal; not identifiable)"
        )
        print(f"{p.name:20s} {shown}")
    print(
        f"residual RMS: force {result.residual_rms_force_n:.3g} N, torque "
        f"{result.residual_rms_torque_nm:.3g} N·m, rotor {result.residual_rms_rotor_rad_s:.3g} "
        f"rad/s; {result.samples} samples, {result.excluded_s:.1f} s excluded (known loads)"
    )
    print(printable(f"wrote {args.out}"))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of fahex-identify."""
    return run_command(PROG, build_parser(), _body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
