"""``fahex-report``: logs → the paper's tables, figures and metrics; reproducibility check for CI.

Examples::

    fahex-report logs/exp2/*.mcap --out reports/exp2      # one experiment
    fahex-report logs --out reports/all --jobs 2          # every log below logs/ (a campaign)
    fahex-report logs --scheduler tcp://head:8786         # per-log work on a Dask cluster
    fahex-report logs --write-expected data/expected/ci.json --no-report
    fahex-report logs --check data/expected/ci.json       # exit 1 and a diff table on drift
    fahex-ingest logs --out tables && fahex-report tables # saved FlightLog folders: same numbers
    fahex-report --compare LOG REFLOWN.mcap --out cmp    # two runs, metric by metric

A log is a file, a ROS 2 bag folder or a saved FlightLog folder (fahex-ingest's DIR/<run>, with
provenance.json); a folder of saved runs is searched like a folder of logs. Each output asks only
for the tables it uses: the tracking metrics need pose and a reference (the controller's, else the
setpoint); the replay-based outputs (--residuals, windows detected by replay, the replay figures)
also need state, imu, esc and setpoint. A log lacking those gets its metrics, and each output it
cannot give is named with the reason (console, metrics.json "skipped_outputs", index.html "Not
computed"). A run that cannot be analysed at all (broken log, no pose or reference, empty window)
is skipped with a one-line message and listed in metrics.json. ``--strict`` is the old
all-or-nothing behaviour (CI): every run must have pose, imu, esc, state and setpoint, and any run
that fails exits 2.

The files of one run sit in one folder and share a stem (``run01.mcap`` + ``run01.tlog``).
Same-named logs in different folders are different flights, never merged: ``fahex-report monday
tuesday`` with identical names analyses both days, and a run whose identity is already taken
becomes the next run number of its case (a warning names both files). An exact copy of a log
(same content) is counted once.

Every option and file is checked before any work (a malformed --check file, an --out that
is a file or a foreign folder fail in a second). A run that exits non-zero writes nothing: with
--check, the numbers are compared before the report is written, and on drift (exit 1) neither
the report nor --write-expected is replaced — the previous ones stay, the diff is printed. An
--check file recorded by another tool version is compared anyway, with a warning; another
schema, a duplicate key or a value of the wrong type is refused. Two runs on one --out: the
second is refused (lock file .<out>.lock beside it).

Exit codes: 0 success, 1 the check found numbers outside tolerance, 2 bad input or options
(or every run failed, or any with --strict), 3 an internal error (a bug; --debug: traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import fahex_analysis
from fahex_analysis.atomic import check_output_file, output_lock, writing
from fahex_analysis.cli.common import add_log_options, printable, run_command
from fahex_analysis.cli.validate import (
    check_config_file,
    check_finite,
    check_inputs,
    check_jobs,
    expand_logs,
    usable_cache_dir,
)
from fahex_analysis.errors import CheckError
from fahex_analysis.progress import Progress

if TYPE_CHECKING:  # the stages (pandas, scipy.stats, matplotlib) load when used, not for --help
    from concurrent.futures import Executor

    from fahex_analysis.ingest.topics import TopicMap
    from fahex_analysis.report.pipeline import LogAnalysis, LogFailure, SkippedOutput

PROG = "fahex-report"


def build_parser() -> argparse.ArgumentParser:
    doc = __doc__ or ""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Ingest (cached), analyse and report flight logs: LaTeX tables, figures, "
        "metrics.json/csv, report.tex/.pdf, index.html.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=doc.split("Examples::", 1)[1] if "Examples::" in doc else None,
    )
    add = parser.add_argument
    add("logs", nargs="+", type=Path, help="log files, or folders searched for logs recursively")
    # Not ./report: that is the report stage's source folder in a checkout of this repository.
    add(
        "--out",
        type=Path,
        default=Path("fahex-report"),
        help="report folder (default ./fahex-report)",
    )
    add(
        "--jobs",
        type=int,
        default=1,
        help="worker processes for the per-log work and for saving figures (default 1)",
    )
    add(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the per-log work on a Dask distributed cluster (tcp://host:8786; needs the "
        "optional 'dask' extra; logs and cache on paths the workers see); overrides --jobs",
    )
    add_log_options(parser)
    add(
        "--residuals",
        action="store_true",
        help="replay every run's flown controller and put its residuals in metrics.json",
    )
    add("--no-report", action="store_true", help="compute metrics only (with --check/--write-…)")
    add("--no-pdf", action="store_true", help="do not run pdflatex even when it is installed")
    add("--write-expected", type=Path, default=None, help="record the metrics as expected values")
    add(
        "--check",
        type=Path,
        default=None,
        help="compare the metrics with an expected file (validated before any work; one "
        "recorded by another tool version is compared with a warning)",
    )
    add("--rtol", type=float, default=1e-6, help="relative tolerance of --check (default 1e-6)")
    add("--atol", type=float, default=1e-9, help="absolute tolerance of --check (default 1e-9)")
    add(
        "--match-logs-by",
        choices=("content", "name"),
        default="content",
        help="--check refuses other logs than recorded, compared by content hash (default) or "
        "by file name (CI re-flying a seeded campaign, where last bits may differ per CPU)",
    )
    add(
        "--strict",
        action="store_true",
        help="all or nothing (CI): every run must have pose, imu, esc, state and setpoint, and "
        "exit 2 when any run cannot be analysed, instead of skipping it with a message",
    )
    add("--quiet", action="store_true", help="no progress bar")
    add("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def _validate(args: argparse.Namespace) -> tuple[list[Path], dict[str, Any] | None, bool]:
    """Check every option and file before any work: (logs, expected document, use the cache)."""
    from fahex_analysis.report.expected import read_expected, version_note
    from fahex_analysis.report.outputs import check_report_target

    check_jobs(args.jobs)
    if args.topic_map is not None:
        check_config_file(args.topic_map, "--topic-map")
    check_finite("--rtol", args.rtol, low=0.0)
    check_finite("--atol", args.atol, low=0.0)
    logs = expand_logs(check_inputs(args.logs))
    expected = None
    if args.check is not None:
        expected = read_expected(args.check)
        note = version_note(expected, fahex_analysis.__version__)
        if note is not None:
            print(f"{PROG}: warning: {args.check}: {note}", file=sys.stderr)
    if args.write_expected is not None:
        check_output_file(args.write_expected, "expected-metrics file")
    if not args.no_report:
        check_report_target(args.out)
    use_cache = not args.no_cache
    if use_cache:
        warning = usable_cache_dir(args.cache_dir)
        if warning is not None:
            print(f"{PROG}: warning: {warning}", file=sys.stderr)
            use_cache = False
    return logs, expected, use_cache


def _print_skipped(items: Sequence[SkippedOutput]) -> None:
    """One stderr line per output the inputs did not allow: run, output, reason."""
    for item in items:
        text = f"{item.run}: {item.output} not computed: {item.reason}"
        print(f"{PROG}: {printable(text)}", file=sys.stderr)


def _body(args: argparse.Namespace) -> int:
    start = time.monotonic()
    logs, expected, use_cache = _validate(args)
    # Held from before the analysis until the swap, so a second run on the same --out is refused
    # at once instead of both claiming to have written it.
    lock = contextlib.nullcontext() if args.no_report else output_lock(args.out.absolute(), PROG)
    with lock:
        return _run(args, logs, expected, use_cache, start)


def _run(
    args: argparse.Namespace,
    logs: list[Path],
    expected: dict[str, Any] | None,
    use_cache: bool,
    start: float,
) -> int:
    from fahex_analysis.executor import open_executor
    from fahex_analysis.ingest.topics import load_topic_map

    topic_map = load_topic_map(args.topic_map)  # a bad map fails before any log is read
    # The workers' figure inputs are spooled here as they arrive and read back for the drawn
    # runs only, so this process's memory does not grow with the number of logs.
    with (
        tempfile.TemporaryDirectory(prefix="fahex-report-figures-") as spool,
        open_executor(args.jobs, args.scheduler) as executor,
    ):
        return _report(args, logs, expected, use_cache, start, topic_map, executor, Path(spool))


def _report(
    args: argparse.Namespace,
    logs: list[Path],
    expected: dict[str, Any] | None,
    use_cache: bool,
    start: float,
    topic_map: TopicMap,
    executor: Executor | None,
    spool: Path,
) -> int:
    from fahex_analysis.flightlog import REQUIRED_TABLES
    from fahex_analysis.report.expected import check_expected, format_diff_table, write_expected
    from fahex_analysis.report.outputs import ReportOptions
    from fahex_analysis.report.pipeline import analyse_logs, build_report

    progress = Progress(len(logs), f"{PROG}: analysing", enabled=not args.quiet)

    def done(_: LogAnalysis | LogFailure) -> None:
        progress.advance(1)

    analyses, failures = analyse_logs(
        logs,
        jobs=args.jobs,
        cache_dir=args.cache_dir,
        use_cache=use_cache,
        residuals=args.residuals,
        on_done=done,
        topic_map=topic_map,
        required=REQUIRED_TABLES if args.strict else (),
        executor=executor,
        # With the cache, the drawn runs' figure inputs are made once they are known
        # (build_report); without it, each worker makes its run's (a log is read once).
        figures=not args.no_report and not use_cache,
        spool=spool,
    )
    for failure in failures:
        print(f"{PROG}: skipped: {printable(failure.message)}", file=sys.stderr)
    if failures and not analyses:  # each skipped log has said why, above
        which = "the only run was" if len(failures) == 1 else f"all {len(failures)} runs were"
        raise CheckError(f"nothing to report: {which} skipped")
    if failures and args.strict:
        total = len(failures) + len(analyses)
        raise CheckError(f"{len(failures)} of {total} runs failed (--strict)")
    skipped = [{"files": [str(p) for p in f.paths], "problem": f.message} for f in failures]
    numbers = build_report(analyses, None)
    _print_skipped(numbers.skipped)

    if args.check is not None and expected is not None:
        # Checked before anything is written: a drifting run (exit 1) leaves the previous report
        # and expected file in place, so CI never publishes numbers it has just rejected.
        result = check_expected(
            numbers.metrics_df,
            args.check,
            log_hashes=numbers.log_hashes,
            rtol=args.rtol,
            atol=args.atol,
            match_logs_by=args.match_logs_by,
            document=expected,
        )
        if not result.ok:
            print(format_diff_table(result, limit=50))
            print(f"{PROG}: check FAILED: {result.summary()}", file=sys.stderr)
            print(f"{PROG}: nothing written; the previous outputs are unchanged", file=sys.stderr)
            return 1
        print(f"{PROG}: check passed: {result.summary()}")

    def record_expected() -> None:
        if args.write_expected is None:
            return
        with writing(args.write_expected, "cannot write the expected-metrics file"):
            write_expected(
                numbers.metrics_df,
                args.write_expected,
                tool_version=fahex_analysis.__version__,
                log_hashes=numbers.log_hashes,
            )
        print(f"{PROG}: wrote {len(numbers.metrics_df)} expected numbers to {args.write_expected}")

    build = numbers
    if args.no_report:
        record_expected()
    else:
        build = build_report(
            analyses,
            args.out,
            options=ReportOptions(build_pdf=not args.no_pdf, figure_jobs=args.jobs),
            cache_dir=args.cache_dir,
            use_cache=use_cache,
            extra_provenance={"skipped_runs": skipped} if skipped else None,
            before_swap=record_expected,
            topic_map=topic_map,
            failures=failures,
            numbers=numbers,  # computed once, above
            executor=executor,
        )
        _print_skipped(build.skipped[len(numbers.skipped) :])  # the figures'
    for warning in build.warnings[:20]:
        print(f"{PROG}: warning: {printable(warning)}", file=sys.stderr)
    if len(build.warnings) > 20:
        print(f"{PROG}: … {len(build.warnings) - 20} more warnings", file=sys.stderr)
    n_cases = len({a.run.case for a in analyses})
    where = f", report in {build.paths.root}" if build.paths is not None else ""
    print(
        f"{PROG}: {len(analyses)} runs in {n_cases} cases, {len(build.metrics_df)} numbers"
        + (f", {len(failures)} runs skipped" if failures else "")
        + (f", {len(build.skipped)} outputs not computed" if build.skipped else "")
        + f"{where} ({time.monotonic() - start:.1f} s)"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-report`` (``--compare FLOWN REFLOWN``: see ``cli/refly.py``)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if "--compare" in args[: args.index("--") if "--" in args else len(args)]:
        from fahex_analysis.cli.refly import compare_main

        return compare_main(args)
    return run_command(PROG, build_parser(), _body, args)


if __name__ == "__main__":
    sys.exit(main())
