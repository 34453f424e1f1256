"""``fahex-ingest LOG… --out DIR``: logs → tidy tables (Parquet) with a summary of what was found.

Files in one folder that share a stem (``exp2_indi_nominal_run01.mcap`` + ``.tlog``) are one run
and are merged (one ROS log at most, plus flight-controller logs); same-named files in other
folders are other runs. Each run is written to ``DIR/<run-stem>/<table>.parquet`` +
``provenance.json``, where the stem is the run identity (``fahex_run`` metadata, file name or
manifest; see ``docs/logs.md``) or, without one, the file's stem; a folder name that would leave
``DIR`` is refused. Two logs of one call that would write the same folder are refused, naming both;
neither is written. Every table the log gives is written; the ones a full analysis reads (pose,
imu, esc, state, setpoint) that it lacks are named in the summary (``missing: …``) and in
provenance.json (``missing_tables``), and the run still succeeds. A run fails (exit 2) only when
nothing readable was found: no table at all. ``--strict`` refuses a run lacking any of those five
tables (the old default); ``--allow-missing`` is accepted and changes nothing (the default now).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple, TextIO

from fahex_analysis.atomic import check_output_dir, swap_in, writing
from fahex_analysis.cli.common import (
    EXIT_INTERNAL_ERROR,
    add_log_options,
    internal_error,
    output_path,
    pipe_closed,
    printable,
)
from fahex_analysis.cli.validate import (
    check_config_file,
    check_inputs,
    check_jobs,
    expand_logs,
    usable_cache_dir,
)
from fahex_analysis.errors import FahexError, MissingSignalError
from fahex_analysis.flightlog import REQUIRED_TABLES, FlightLog
from fahex_analysis.identity import log_stem
from fahex_analysis.progress import Progress

if TYPE_CHECKING:  # the ingest stage loads when a log is read, not for --help
    import numpy as np

PROG = "fahex-ingest"


class RunJob(NamedTuple):
    """One run to ingest: its files (primary first as given) and options."""

    stem: str  # the group's label, ``<folder>/<file stem>`` (unique in one call)
    paths: tuple[Path, ...]
    out: Path
    topic_map: Path | None
    cache_dir: Path | None
    use_cache: bool
    strict: bool  # refuse a run lacking any of REQUIRED_TABLES
    owner_pid: int = 0  # the fahex-ingest process, named in staging folders (0: this process)


class RunResult(NamedTuple):
    """What a worker sends back: the summary text and staged folder, or the one-line error."""

    stem: str  # the job's label
    summary: str | None
    error: str | None
    target: Path | None = None  # where the run goes: DIR/<run-stem>
    staged: Path | None = None  # the finished folder beside it, moved in once all runs are done
    files: tuple[Path, ...] = ()


def _rate_hz(t: np.ndarray) -> float:
    import numpy as np

    if t.size < 2:
        return float("nan")
    dt = np.diff(np.unique(t))
    return float(1.0 / np.median(dt)) if dt.size else float("nan")


def summarize(flightlog: FlightLog, stem: str) -> str:
    """Human-readable summary: run, topics, per-table counts/rates/gaps, clocks, warnings."""
    import numpy as np

    prov = flightlog.provenance
    lines = [f"{stem}: run {flightlog.run.stem if flightlog.run else 'unknown'}"]
    for source in prov.sources:
        lines.append(f"  source {source.path} ({source.format}, {source.size} bytes)")
    if prov.message_counts:
        topics = ", ".join(f"{k} {v}" for k, v in sorted(prov.message_counts.items()))
        lines.append(f"  topics: {topics}")
    for name in sorted(flightlog.tables):
        frame = flightlog.columns(name)  # numpy columns: no DataFrame for a summary
        t = np.asarray(frame["t"], np.float64)
        if name == "esc" and "rotor" in frame:
            rotor = np.asarray(frame["rotor"], np.float64)
            rotors = sorted(int(r) for r in np.unique(rotor[np.isfinite(rotor)]))
            first = t[rotor == rotors[0]] if rotors else t
            rate, extra = _rate_hz(first), f", rotors {rotors[0]}..{rotors[-1]}" if rotors else ""
        else:
            rate, extra = _rate_hz(t), ""
        span = float(t.max() - t.min()) if t.size else 0.0
        gaps = prov.repairs.get(f"{name}.gaps", 0)
        lines.append(
            f"  {name:<11} {len(frame):>8} rows  {rate:8.1f} Hz  {span:8.2f} s  gaps {gaps}{extra}"
        )
    missing = [t for t in REQUIRED_TABLES if t not in flightlog.tables]
    if missing:
        lines.append(
            f"  missing: {', '.join(missing)} (not in the log; the tables above are written)"
        )
    for key, rec in sorted(prov.clock_offsets.items()):
        if "latency_s" in rec:
            lines.append(
                f"  clock {key}: {rec['latency_s'] * 1e3:.2f} ± {rec['latency_std_s'] * 1e3:.2f} ms"
            )
        else:
            method = prov.metadata.get(f"clock.{key}", "?")
            lines.append(
                f"  clock {key}: {method}, offset ±{rec['offset_std_s'] * 1e3:.3f} ms, "
                f"drift {rec['drift_ppm']:.2f} ppm"
            )
    lines.extend(f"  warning: {w}" for w in prov.warnings)
    # Each line quotes the log (topics, warnings, paths): no control character reaches the tty.
    return "\n".join(printable(line) for line in lines)


def ingest_run(job: RunJob, *, catch: bool = True) -> RunResult:
    """Ingest one run and write it (runs in a worker process with ``--jobs``).

    User errors come back as a one-line ``RunResult.error``; with ``catch=False`` they propagate.
    """
    from concurrent.futures import ThreadPoolExecutor

    from fahex_analysis.ingest.errtext import lost_data_note
    from fahex_analysis.ingest.load import load_flightlog, save_flightlog
    from fahex_analysis.ingest.topics import load_topic_map

    try:
        flightlog = load_flightlog(
            list(job.paths),
            topic_map=load_topic_map(job.topic_map),
            cache_dir=job.cache_dir,
            use_cache=job.use_cache,
            required=REQUIRED_TABLES if job.strict else (),
        )
        if not len(flightlog.tables):
            prov = flightlog.provenance
            if not any(prov.message_counts.values()):
                # Nothing readable at all (every chunk damaged, or an empty recording): an error.
                raise MissingSignalError(
                    job.paths[0],
                    REQUIRED_TABLES[0],
                    prov.message_counts,
                    cause=lost_data_note(prov.repairs),
                )
            # A readable log holding none of the signals ingest knows (another robot's log, or
            # topics a --topic-map would name): written as provenance only, with the reason.
            prov.warn(nothing_built(prov.message_counts))
        stem = flightlog.run.stem if flightlog.run is not None else log_stem(job.paths[0])
        target = output_path(job.out, stem)
        # Staged beside the target under the name atomic.clean_stale knows; moved in by ``main``
        # once every run is known, so two logs with one identity never overwrite each other.
        with writing(job.out):  # disk full, read-only … → one line naming the path
            job.out.mkdir(parents=True, exist_ok=True)
            pid = job.owner_pid or os.getpid()
            staged = Path(tempfile.mkdtemp(prefix=f".{stem}.tmp-{pid}-", dir=job.out))
            # The summary only reads the tables: it is made while pyarrow writes them.
            with ThreadPoolExecutor(max_workers=1, thread_name_prefix="summary") as pool:
                summary = pool.submit(summarize, flightlog, stem)
                save_flightlog(flightlog, staged)
                text = summary.result()
    except FahexError as exc:
        if not catch:
            raise
        text = str(exc)
        # LogFormatError / MissingSignalError already start with the file; others get the run.
        if not any(text.startswith(str(p)) for p in job.paths):
            text = f"{job.paths[0]}: {text}"
        return RunResult(job.stem, None, text)
    return RunResult(job.stem, text, None, target, staged, job.paths)


def nothing_built(counts: dict[str, int]) -> str:
    """The warning of a run from which no table could be built, naming the topics it has."""
    topics = ", ".join(sorted(counts)[:8]) + (" …" if len(counts) > 8 else "")
    return (
        "no table could be built: none of its signals is one ingest reads "
        f"(topics/messages present: {topics or 'none'}); a --topic-map naming its topics "
        "may help (docs/logs.md#topics)"
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of fahex-ingest."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument(
        "logs",
        nargs="+",
        type=Path,
        metavar="LOG",
        help="log files, ROS 2 bag folders, saved FlightLog folders, or folders searched "
        "for them recursively; files sharing a folder and a stem form one run",
    )
    parser.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="DIR",
        help="output folder: DIR/<run-stem>/<table>.parquet + provenance.json",
    )
    add_log_options(parser)
    parser.add_argument(
        "--jobs", type=int, default=1, metavar="N", help="ingest N runs in parallel (processes)"
    )
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="ingest on a Dask distributed cluster (tcp://host:8786; needs the optional 'dask' "
        "extra; logs and DIR on paths the workers see); overrides --jobs",
    )
    parser.add_argument(
        "--strict",
        action="store_true",
        help="refuse (exit 2) a run lacking any table a full analysis reads: pose, imu, esc, "
        "state, "
        "setpoint (default: write what the log has and name what it lacks)",
    )
    parser.add_argument(
        "--allow-missing",
        action="store_true",
        help="no longer needed (the default); accepted so that old scripts keep working",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    return parser


def _run_all(
    jobs: list[RunJob], n_jobs: int, err: TextIO, debug: bool, scheduler: str | None = None
) -> list[RunResult]:
    """Every job through ``executor.per_log``: here, ``n_jobs`` processes, or a Dask cluster."""
    from fahex_analysis.executor import open_executor, per_log

    show = len(jobs) > 1 or n_jobs > 1 or scheduler is not None
    progress = Progress(len(jobs), f"{PROG}: ingesting", enabled=show, stream=err)
    results: list[RunResult] = []
    if debug:  # here, stopping at the first error with its traceback
        for job in jobs:
            results.append(ingest_run(job, catch=False))
            progress.advance()
        return results
    with open_executor(min(n_jobs, len(jobs)), scheduler) as executor:
        for result in per_log(ingest_run, jobs, executor):  # in the order of ``jobs``
            results.append(result)
            progress.advance()
    return results


def _move_in(results: list[RunResult]) -> list[RunResult]:
    """Move each staged run to its folder; runs that would share one are refused, all of them.

    Two logs of one call with the same identity (or, without one, the same file stem) would
    overwrite each other: neither is written, and each error names the other's files.
    """
    claims: dict[Path, list[RunResult]] = {}
    for result in results:
        if result.error is None and result.target is not None:
            claims.setdefault(result.target, []).append(result)
    out: list[RunResult] = []
    for result in results:
        rivals = claims.get(result.target, []) if result.target is not None else []
        if result.error is not None or result.staged is None or result.target is None:
            out.append(result)
        elif len(rivals) > 1:
            shutil.rmtree(result.staged, ignore_errors=True)
            others = " and ".join(", ".join(map(str, r.files)) for r in rivals if r is not result)
            out.append(
                RunResult(
                    result.stem,
                    None,
                    f"{', '.join(map(str, result.files))}: same run {result.target.name} as "
                    f"{others}; neither is written (rename one, fix its metadata, or ingest "
                    "them into different --out folders)",
                )
            )
        else:
            swap_in(result.staged, result.target)
            out.append(result)
    return out


def _remove_staging(out: Path, pid: int) -> None:
    """Remove this process's staged runs that were not moved in (an error or interrupt)."""
    if out.is_dir():
        for leftover in out.glob(f".*.tmp-{pid}-*"):
            shutil.rmtree(leftover, ignore_errors=True)


def _validate(args: argparse.Namespace) -> None:
    """Check the options and files before any work; the cache is dropped with a warning."""
    check_jobs(args.jobs)
    # Folders are searched as fahex-report searches them, so ``fahex-ingest logs`` takes the
    # logs that ``fahex-report logs`` analyses (README: same metrics.csv from the tables).
    args.logs = expand_logs(check_inputs(args.logs))
    check_output_dir(args.out)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    if not args.no_cache:
        warning = usable_cache_dir(args.cache_dir)
        if warning is not None:
            print(f"{PROG}: warning: {printable(warning)}", file=sys.stderr)
            args.no_cache = True


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns 0, or 2 when any log could not be ingested."""
    args = build_parser().parse_args(argv)
    try:
        _validate(args)  # every option and file, before any log is read
    except FahexError as exc:
        print(f"{PROG}: {printable(str(exc))}", file=sys.stderr)
        return 2
    from fahex_analysis.ingest.load import group_by_run

    jobs = [
        RunJob(
            stem,
            tuple(paths),
            args.out,
            args.topic_map,
            args.cache_dir,
            not args.no_cache,
            args.strict,
            os.getpid(),
        )
        for stem, paths in group_by_run(args.logs).items()
    ]
    try:
        from fahex_analysis.ingest.topics import load_topic_map

        load_topic_map(args.topic_map)  # fail once, before any worker starts
        # --debug runs in this process and stops at the first error, with its traceback.
        staged = _run_all(jobs, args.jobs, sys.stderr, args.debug, args.scheduler)
        with writing(args.out):
            results = _move_in(staged)
    except FahexError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"{PROG}: {printable(str(exc))}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return pipe_closed()
    except Exception as exc:  # a bug, not bad input: said so, traceback with --debug
        if args.debug:
            raise
        print(internal_error(PROG, exc), file=sys.stderr)
        return EXIT_INTERNAL_ERROR
    finally:
        _remove_staging(args.out, os.getpid())
    failed = False
    for result in results:
        if result.error is not None:
            failed = True
            print(f"{PROG}: {printable(result.error)}", file=sys.stderr)
        elif result.summary is not None:
            print(result.summary)
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
