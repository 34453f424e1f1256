"""fahex-replay: run GEO and/or INDI open-loop on a log; commands, residuals, disturbance wrench.

Writes ``DIR/commands.parquet`` (t, controller, w_cmd_*, u_*, nu_*), ``DIR/wrench.parquet``
(docs/control.md#disturbance-wrench: Δ with the model's c_f: t, fx, fy, fz [N], mx, my, mz
[N·m], body axes),
``DIR/wrench_calibrated.parquet`` (same columns, F1 and F2 scaled by the c_f ratio found at the
hover baseline, i.e. the external wrench; absent when the log has no hover baseline),
``DIR/summary.json`` and, with ``--plot``, ``DIR/residual.png``. Two files rather than one with
a flag column, so that reading either gives one row per tick. summary.json's ``wrench`` entry
names both files, the calibration scale and which one ``detected_windows`` used (the calibrated
one when it exists). ``--mcap`` writes the recomputed controller signals as MCAP on
``/replay/<controller>/controller`` (with ``both``: one file per controller, ``OUT-geo.mcap``…).

LOG is a log file, a ROS 2 bag folder, or a saved FlightLog folder (``fahex-ingest --out DIR``
writes ``DIR/<run>/``): the same run gives the same outputs either way. The replay reads the
tables the controllers read (state, imu, esc, setpoint; the controller table when logged); a log
lacking any of them is refused with one line naming them all. ``--topic-map FILE`` renames
topics as for fahex-ingest (it does not apply to a saved folder, whose tables are built already).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from fahex_analysis.atomic import check_output_dir, check_output_file, writing
from fahex_analysis.cli.common import add_log_options, output_path, printable, run_command
from fahex_analysis.cli.validate import (
    check_config_file,
    check_finite,
    check_input,
    usable_cache_dir,
)
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONTROLLER_COLUMNS, FlightLog

if TYPE_CHECKING:  # the stages load in _body (scipy, numba, pandas), not for --help
    import pandas as pd

    from fahex_analysis.replay.disturbance import DisturbanceWrench
    from fahex_analysis.replay.engine import ControllerReplay, ReplayResult
    from fahex_analysis.replay.residuals import ResidualReport

PROG = "fahex-replay"


def _atomic(path: Path, write: Callable[[Path], None]) -> None:
    """Write via a temporary file in the same folder, then rename into place.

    OSError (disk full, read-only, ``ulimit -f``) becomes one OutputError line; the previous
    file stays.
    """
    path = output_path(path.parent, path.name)  # a plain name, not a link out of the folder
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        try:
            write(Path(tmp))
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def controller_table(result: ReplayResult, rep: ControllerReplay) -> pd.DataFrame:
    """The recomputed signals as the declared ``controller`` table (``schema.table_frame``)."""
    import numpy as np

    from fahex_analysis.schema import table_frame

    out = rep.output
    data: dict[str, object] = {"t": result.t, "controller": rep.controller}
    data["rate_hz"] = np.full(len(result.t), rep.params.rate_hz)
    ref = np.concatenate(tuple(out.reference), axis=1)
    blocks = np.concatenate((ref, out.nu, out.u, out.w_cmd), axis=1)
    for j, name in enumerate(CONTROLLER_COLUMNS[3 : 3 + blocks.shape[1]]):
        data[name] = np.ascontiguousarray(blocks[:, j])
    data["saturated"] = np.asarray(out.saturated, dtype=bool)
    for prefix, block in (("noise", result.inputs.noise), ("y_dot0", out.y_dot0), ("u0", out.u0)):
        for j in range(6):
            data[f"{prefix}_{j + 1}"] = np.ascontiguousarray(block[:, j])
    return table_frame("controller", data)


def _mcap_paths(out: Path, kinds: Sequence[str]) -> dict[str, Path]:
    if len(kinds) == 1:
        return {kinds[0]: out}
    return {k: out.with_name(f"{out.stem}-{k}{out.suffix or '.mcap'}") for k in kinds}


def _write_mcap(result: ReplayResult, log: FlightLog, out: Path) -> list[Path]:
    from fahex_analysis.logformat.mcap_writer import write_run_mcap

    start_ns = int(log.provenance.metadata.get("time_origin_ns", 0) or 0)
    paths = _mcap_paths(out, [c.controller for c in result.controllers])
    for rep in result.controllers:
        path = paths[rep.controller]
        with writing(path):  # write_run_mcap is atomic: the previous file stays on failure
            path.parent.mkdir(parents=True, exist_ok=True)
            write_run_mcap(
                path,
                {"controller": controller_table(result, rep)},
                run=log.run,
                metadata={"source": "fahex-replay"},
                start_ns=start_ns,
                topic_map={"controller": f"/replay/{rep.controller}/controller"},
            )
    return list(paths.values())


def _plot(result: ReplayResult, log: FlightLog, path: Path) -> None:
    from fahex_analysis.report.figures import figure_replay_residual

    rep = result.get(result.flown) if result.flown else result.controllers[0]
    fig = figure_replay_residual(
        log.controller, rep.to_pandas(result.t), title=f"{result.label}: {rep.controller} replay"
    )
    _atomic(path, lambda p: fig.savefig(p, format="png", dpi=150))


# A flight controller's attitude loop runs at tens of Hz to a few kHz (this vehicle's at 500 Hz);
# far above the logged sensor rates a replay only interpolates, and memory grows with the rate
# (~3 KB per tick: 1e9 Hz asked for 33 GiB).
RATE_RANGE_HZ = (1.0, 2000.0)


def _validate(args: argparse.Namespace) -> None:
    """Check the options and files before the log is read."""
    check_input(args.log)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    if not args.no_cache:
        warning = usable_cache_dir(args.cache_dir)
        if warning is not None:
            print(f"{PROG}: warning: {printable(warning)}", file=sys.stderr)
            args.no_cache = True
    if args.rate is not None:
        low, high = RATE_RANGE_HZ
        check_finite("--rate", args.rate, low=low, high=high, unit="Hz")
    if args.cf_scale is not None:
        check_finite("--cf-scale", args.cf_scale, low=0.0, low_open=True, high=100.0)
    if args.model is not None:
        check_config_file(args.model, "--model")
        if args.cf_scale is not None:
            raise ConfigError("--model and --cf-scale exclude each other: the model is used as is")
    check_output_dir(args.out)
    if args.mcap is not None:
        kinds = ["geo", "indi"] if args.controller == "both" else [args.controller]
        for path in _mcap_paths(args.mcap, kinds).values():
            check_output_file(path, "--mcap file")


def _body(args: argparse.Namespace) -> int:
    _validate(args)
    import numpy as np

    from fahex_analysis.ingest.load import load_flightlog
    from fahex_analysis.ingest.topics import load_topic_map
    from fahex_analysis.replay.disturbance import (
        detect_windows,
        disturbance_wrench,
        filter_delay_s,
    )
    from fahex_analysis.replay.engine import replay
    from fahex_analysis.replay.residuals import residual_report

    # Only what the controllers read is required, and replay checks it itself, naming every
    # missing table in one line (a log without pose replays; ingest would have refused it).
    log = load_flightlog(
        args.log,
        topic_map=load_topic_map(args.topic_map),
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        required=(),
    )
    model = None
    if args.model is not None:
        from fahex_analysis.replay.identify_model import full_model
        from fahex_analysis.vehicle import load_vehicle_config

        model = full_model(load_vehicle_config(args.model))
    result = replay(
        log,
        args.controller,
        model=model,
        cf_scale=args.cf_scale,
        rate_hz=args.rate,
        injected_noise=not args.no_injected_noise,
    )
    out: Path = args.out
    with writing(out):
        out.mkdir(parents=True, exist_ok=True)
    commands = result.to_pandas()
    _atomic(out / "commands.parquet", lambda p: commands.to_parquet(p, index=False))
    wrench = disturbance_wrench(result)
    _atomic(out / "wrench.parquet", lambda p: wrench.to_pandas().to_parquet(p, index=False))
    calibrated_path = out / "wrench_calibrated.parquet"
    calibration_error: str | None = None
    calibrated: DisturbanceWrench | None
    try:
        calibrated = disturbance_wrench(result, calibrate=True)
    except ConfigError as exc:  # no hover at the start: Δ stays the model's
        calibrated, calibration_error = None, str(exc)
        calibrated_path.unlink(missing_ok=True)  # never leave a stale one from an earlier run
    if calibrated is not None:
        frame = calibrated.to_pandas()
        _atomic(calibrated_path, lambda p: frame.to_parquet(p, index=False))

    reports: list[ResidualReport] = []
    if result.logged_w_cmd is not None:
        reports = [residual_report(result, c.controller) for c in result.controllers]
    experiment = log.run.experiment if log.run else ""
    kind = {"exp2": "load", "exp3": "gust"}.get(experiment, "disturbance")
    windows = detect_windows(
        calibrated if calibrated is not None else wrench,
        kind,  # type: ignore[arg-type]
        filter_delay_s=filter_delay_s(result.controllers[0].params),
    )
    first = result.controllers[0].params
    summary = {
        "log": result.label,
        "run": log.run.stem if log.run else None,
        "flown_controller": result.flown,
        "ticks": len(result.t),
        "ticks_logged": result.ticks_logged,
        "options": {
            "controller": args.controller,
            "cf_scale": first.model.cf_scale,
            "model": None if args.model is None else str(args.model),
            "rate_hz": first.rate_hz,
            "injected_noise": not args.no_injected_noise,
            "reference": result.controllers[0].reference_source,
        },
        "wrench": {
            "raw": "wrench.parquet",
            "calibrated": calibrated_path.name if calibrated is not None else None,
            "effectiveness_scale": None if calibrated is None else calibrated.effectiveness_scale,
            "calibration_error": calibration_error,
            "detection_input": "calibrated" if calibrated is not None else "raw",
            "detection_kind": kind,
        },
        "residuals": {r.controller: r.summary() for r in reports},
        "detected_windows": [w.summary() for w in windows],
    }
    text = json.dumps(summary, indent=2, allow_nan=False, default=float)

    def write_summary(p: Path) -> None:
        p.write_text(text + "\n")

    _atomic(out / "summary.json", write_summary)
    if args.plot and result.logged_w_cmd is not None:
        _plot(result, log, out / "residual.png")
    written = _write_mcap(result, log, args.mcap) if args.mcap else []

    print(printable(f"{result.label}: {len(result.t)} ticks, flown {result.flown or 'unknown'}"))
    for r in reports:
        if result.flown is not None and r.controller != result.flown:
            # The other controller is a counterfactual: differing from the log is the point.
            rms = float(np.sqrt(np.mean(np.square(r.rmse_rad_s))))
            print(
                f"  {r.controller} (counterfactual): differs from the flown commands by "
                f"{rms:.3g} rad/s RMS, {max(r.max_rad_s):.3g} rad/s at most"
            )
            continue
        div = r.divergence
        where = (
            "no divergence"
            if div is None
            else f"first divergence at t={div.t:.3f} s (rotor {div.rotor}, "
            f"{div.abs_dw_rad_s:.3g} rad/s, input: {div.input_group or 'unexplained'})"
        )
        print(f"  {r.controller}: max |Δw| {max(r.max_rad_s):.3g} rad/s, {where}")
    for w in windows:
        print(f"  {w.kind} window {w.t_start:.3f}–{w.t_end:.3f} s, {w.force_n:.2f} N lateral")
    for p in written:
        print(printable(f"  wrote {p}"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of fahex-replay."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument(
        "log",
        type=Path,
        help="log of one run: a file (MCAP, ROS bag, tlog, …), a ROS 2 bag folder, or a saved "
        "FlightLog folder (fahex-ingest's DIR/<run>)",
    )
    add_log_options(parser)
    parser.add_argument(
        "--controller",
        choices=("geo", "indi", "both"),
        default="both",
        help="controller(s) to recompute (default both: the flown one and its counterfactual)",
    )
    parser.add_argument(
        "--cf-scale",
        type=float,
        default=None,
        help="scale of c_f in the controllers' model (default: the run's, from metadata/name)",
    )
    parser.add_argument(
        "--model",
        type=Path,
        default=None,
        metavar="VEHICLE.toml",
        help="counterfactual: the controllers use this vehicle's whole model (its [plant]: "
        "per-rotor c_f, CoM; e.g. fahex-identify's output) instead of the nominal one",
    )
    parser.add_argument(
        "--rate",
        type=float,
        default=None,
        help="controller rate [Hz], 1 to 2000 (a flight controller's attitude loop); inputs "
        "resampled, reference regenerated (default: logged)",
    )
    parser.add_argument(
        "--no-injected-noise",
        action="store_true",
        help="recompute without the feedback noise logged in experiment 5",
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--mcap",
        type=Path,
        default=None,
        help="also write the recomputed controller signals as MCAP (OUT-<controller>.mcap "
        "with --controller both), to open beside the original in Foxglove/PlotJuggler",
    )
    parser.add_argument("--plot", action="store_true", help="write residual.png")
    parser.add_argument(
        "--allow-missing",
        action="store_true",
        help="no longer needed (only the tables replay reads are required); accepted for old "
        "scripts",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of fahex-replay."""
    return run_command(PROG, build_parser(), _body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
