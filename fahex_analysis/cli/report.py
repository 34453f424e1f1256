"""``fahex-report``: logs → the paper's tables, figures and metrics; reproducibility check for CI.

Examples::

    fahex-report logs/exp2/*.mcap --out reports/exp2      # one experiment
    fahex-report logs --out reports/all --jobs 2          # every log below logs/ (a campaign)
    fahex-report logs --write-expected data/expected/ci.json --no-report
    fahex-report logs --check data/expected/ci.json       # exit 1 and a diff table on drift

A run that cannot be analysed (broken log, missing signal, empty window) is skipped with a
one-line message and listed in metrics.json; ``--strict`` makes that fatal.

Exit codes: 0 success, 1 the check found numbers outside tolerance, 2 bad input or options
(or every run failed, or any with --strict).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import fahex_analysis
from fahex_analysis.cli.common import run_command
from fahex_analysis.errors import CheckError, ConfigError
from fahex_analysis.flightlog import LOG_SUFFIXES
from fahex_analysis.progress import Progress
from fahex_analysis.report.expected import check_expected, format_diff_table, write_expected
from fahex_analysis.report.outputs import ReportOptions
from fahex_analysis.report.pipeline import (
    LogAnalysis,
    LogFailure,
    analyse_logs,
    build_report,
)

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
    add("--jobs", type=int, default=1, help="worker processes for the per-log work (default 1)")
    add("--no-cache", action="store_true", help="re-ingest every log, ignore the Parquet cache")
    add(
        "--cache-dir",
        type=Path,
        default=None,
        help="ingest cache (default $XDG_CACHE_HOME/fahex-analysis/ingest or ~/.cache/…)",
    )
    add(
        "--residuals",
        action="store_true",
        help="replay every run's flown controller and put its residuals in metrics.json",
    )
    add("--no-report", action="store_true", help="compute metrics only (with --check/--write-…)")
    add("--no-pdf", action="store_true", help="do not run pdflatex even when it is installed")
    add("--write-expected", type=Path, default=None, help="record the metrics as expected values")
    add("--check", type=Path, default=None, help="compare the metrics with an expected file")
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
        help="fail (exit 2) when any run cannot be analysed, instead of skipping it with a message",
    )
    add("--quiet", action="store_true", help="no progress bar")
    add("--debug", action="store_true", help="show tracebacks of errors")
    return parser


def expand_logs(paths: Sequence[Path]) -> list[Path]:
    """Files as given; folders (other than ROS 2 bag folders) searched recursively, sorted."""
    out: list[Path] = []
    for path in paths:
        if not path.exists():
            raise ConfigError(f"{path}: no such file or folder")
        if path.is_dir() and not (path / "metadata.yaml").exists():
            found = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix in LOG_SUFFIXES)
            if not found:
                raise ConfigError(f"{path}: no logs ({', '.join(LOG_SUFFIXES)}) in this folder")
            out.extend(found)
        else:
            out.append(path)
    return out


def _body(args: argparse.Namespace) -> int:
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be ≥ 1, got {args.jobs}")
    start = time.monotonic()
    logs = expand_logs(args.logs)
    progress = Progress(len(logs), f"{PROG}: analysing", enabled=not args.quiet)

    def done(_: LogAnalysis | LogFailure) -> None:
        progress.advance(1)

    analyses, failures = analyse_logs(
        logs,
        jobs=args.jobs,
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        residuals=args.residuals,
        on_done=done,
    )
    for failure in failures:
        print(f"{PROG}: skipped: {failure.message}", file=sys.stderr)
    if failures and (args.strict or not analyses):
        what = "all logs failed" if not analyses else "--strict"
        raise CheckError(f"{len(failures)} of {len(failures) + len(analyses)} runs failed ({what})")
    options = ReportOptions(build_pdf=not args.no_pdf)
    out = None if args.no_report else args.out
    skipped = [{"files": [str(p) for p in f.paths], "problem": f.message} for f in failures]
    build = build_report(
        analyses,
        out,
        options=options,
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        extra_provenance={"skipped_runs": skipped} if skipped else None,
    )
    for warning in build.warnings[:20]:
        print(f"{PROG}: warning: {warning}", file=sys.stderr)
    if len(build.warnings) > 20:
        print(f"{PROG}: … {len(build.warnings) - 20} more warnings", file=sys.stderr)
    status = 0
    if args.write_expected is not None:
        write_expected(
            build.metrics_df,
            args.write_expected,
            tool_version=fahex_analysis.__version__,
            log_hashes=build.log_hashes,
        )
        print(f"{PROG}: wrote {len(build.metrics_df)} expected numbers to {args.write_expected}")
    if args.check is not None:
        result = check_expected(
            build.metrics_df,
            args.check,
            log_hashes=build.log_hashes,
            rtol=args.rtol,
            atol=args.atol,
            match_logs_by=args.match_logs_by,
        )
        if result.ok:
            print(f"{PROG}: check passed: {result.summary()}")
        else:
            print(format_diff_table(result, limit=50))
            print(f"{PROG}: check FAILED: {result.summary()}", file=sys.stderr)
            status = 1
    n_cases = len({a.run.case for a in analyses})
    where = f", report in {build.paths.root}" if build.paths is not None else ""
    print(
        f"{PROG}: {len(analyses)} runs in {n_cases} cases, {len(build.metrics_df)} numbers"
        + (f", {len(failures)} runs skipped" if failures else "")
        + f"{where} ({time.monotonic() - start:.1f} s)"
    )
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``fahex-report``."""
    return run_command(PROG, build_parser(), _body, argv)


if __name__ == "__main__":
    sys.exit(main())
