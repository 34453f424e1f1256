"""Benchmark start-up, whole process: each command's ``--help``; fahex-ingest vs AnyReader.

Each number is one child process, from spawn to exit: wall time, CPU time (user + system) and peak
RSS from that child's own rusage (``os.wait4``). Side by side in one run:

- ``fahex-sim|ingest|replay|report --help``: median of ``--repeat`` runs, in ms;
- ``fahex-ingest LOG --no-cache --out DIR`` against a ten-line script that opens LOG with
  rosbags' ``AnyReader`` and deserializes every message (what reading the log "the library way"
  costs), median of ``--ingest-repeat`` runs each, interleaved, with the ratio of the medians.

The logs are flown by the project's simulator into a temporary folder: a 38 s exp1 log
(``fahex-sim exp1 --runs 1 --controllers geo --conditions nominal``) and, with ``--long``, a
~10-minute one (exp1 with every hold scaled by ``--long-scale``, flown through the library because
the CLI caps the scale at 10; slow: the simulator runs at about real time). ``--log FILE`` (may be
repeated) measures existing logs instead of simulating. CPU time is printed beside wall time: on
a shared machine the wall clock also counts waiting for a core, the CPU time does not.
Run: ``python benchmarks/bench_startup.py [--repeat 5] [--ingest-repeat 3] [--long] [--log FILE]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

COMMANDS = ("fahex-sim", "fahex-ingest", "fahex-replay", "fahex-report", "fahex-identify")
HELP_BUDGET_MS = 500.0
SHORT_TARGET, LONG_TARGET = 3.0, 8.0  # issue 9: fahex-ingest this many times faster than AnyReader

ANYREADER_SCRIPT = """\
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader
n = 0
with AnyReader([Path(sys.argv[1])]) as reader:
    for connection, _t, raw in reader.messages():
        reader.deserialize(raw, connection.msgtype)
        n += 1
print(n)
"""


class Sample(NamedTuple):
    """One child process: wall and CPU seconds, peak RSS [MB], exit code, its stdout."""

    wall_s: float
    cpu_s: float
    rss_mb: float
    returncode: int
    stdout: str


def run_child(cmd: list[str], scratch: Path) -> Sample:
    """Run ``cmd`` to completion; its own rusage (not the sum of all children) via wait4."""
    out_path = scratch / "child.stdout"
    with out_path.open("wb") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.DEVNULL)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here: tell Popen
    return Sample(
        wall,
        usage.ru_utime + usage.ru_stime,
        usage.ru_maxrss / 1024.0,  # KiB on Linux
        proc.returncode,
        out_path.read_text(errors="replace"),
    )


def command(name: str) -> list[str]:
    """The installed console script, else ``python -m fahex_analysis.cli.<name>``."""
    beside = Path(sys.executable).with_name(name)
    if beside.is_file():
        return [str(beside)]
    found = shutil.which(name)
    return [found] if found else [sys.executable, "-m", f"fahex_analysis.cli.{name[6:]}"]


def _median(samples: list[Sample]) -> Sample:
    """Median wall and CPU time, largest RSS, first failing exit code."""
    return Sample(
        statistics.median(s.wall_s for s in samples),
        statistics.median(s.cpu_s for s in samples),
        max(s.rss_mb for s in samples),
        next((s.returncode for s in samples if s.returncode), 0),
        samples[0].stdout,
    )


def bench_help(repeat: int, scratch: Path) -> dict[str, Sample]:
    """``--help`` of every command, ``repeat`` times each (after one warm-up for the OS cache)."""
    out = {}
    for name in COMMANDS:
        cmd = [*command(name), "--help"]
        run_child(cmd, scratch)
        out[name] = _median([run_child(cmd, scratch) for _ in range(repeat)])
    return out


def bench_ingest(log: Path, repeat: int, scratch: Path) -> tuple[Sample, Sample, int]:
    """(AnyReader script, fahex-ingest --no-cache, messages), medians of interleaved runs."""
    script = scratch / "anyreader_all.py"
    script.write_text(ANYREADER_SCRIPT)
    ingest = command("fahex-ingest")
    ours: list[Sample] = []
    theirs: list[Sample] = []
    for i in range(repeat):
        theirs.append(run_child([sys.executable, str(script), str(log)], scratch))
        out = scratch / f"ingest-{i}"
        ours.append(run_child([*ingest, str(log), "--no-cache", "--out", str(out)], scratch))
        shutil.rmtree(out, ignore_errors=True)
    lines = theirs[0].stdout.split()
    return _median(theirs), _median(ours), int(lines[-1]) if lines else 0


def simulate_short(folder: Path) -> Path:
    """The 38 s exp1 log, flown by ``fahex-sim``."""
    cmd = [*command("fahex-sim"), "exp1", "--runs", "1", "--controllers", "geo"]
    cmd += ["--conditions", "nominal", "--out", str(folder), "--quiet"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return folder / "exp1_geo_nominal_run01.mcap"


def simulate_long(folder: Path, scale: float) -> Path:
    """An exp1 log with every hold scaled by ``scale`` (15.6: ~10 minutes), via the library."""
    from fahex_analysis.sim.campaign import CampaignPlan, fly_campaign
    from fahex_analysis.sim.scenario import make_spec

    spec = make_spec("exp1", "geo", "nominal", 1)
    # make_spec (and the CLI) refuse scales above 10; the simulator itself has no limit.
    spec = dataclasses.replace(spec, duration_scale=scale)
    plan = CampaignPlan((spec,), folder, per_experiment_dirs=False)
    fly_campaign(plan)
    return plan.log_path(spec)


def _print_ingest(label: str, log: Path, repeat: int, target: float | None, scratch: Path) -> None:
    theirs, ours, messages = bench_ingest(log, repeat, scratch)
    size_mb = log.stat().st_size / 1e6
    print(f"\n{label}: {log.name}, {messages} messages, {size_mb:.1f} MB (median of {repeat})")
    print(f"  {'':<38} {'wall s':>8} {'cpu s':>8} {'peak RSS MB':>12}")
    for name, s in (
        ("AnyReader, deserialize every message", theirs),
        ("fahex-ingest --no-cache", ours),
    ):
        failed = f"  (exit {s.returncode})" if s.returncode else ""
        print(f"  {name:<38} {s.wall_s:>8.2f} {s.cpu_s:>8.2f} {s.rss_mb:>12.0f}{failed}")
    if ours.returncode or theirs.returncode:
        print("  no ratio: a run failed (run the command by hand to see why)")
        return
    wall, cpu = theirs.wall_s / ours.wall_s, theirs.cpu_s / ours.cpu_s
    goal = f"  (target ≥ {target:.0f}×: {'met' if wall >= target else 'NOT met'})" if target else ""
    print(f"  ratio AnyReader / fahex-ingest: {wall:.2f}× wall, {cpu:.2f}× cpu{goal}")


def compile_bytecode() -> None:
    """Write the project's .pyc files, as installing a package does.

    An editable install (and ``PYTHONDONTWRITEBYTECODE=1``) leaves modules to be compiled from
    source at every start; that is not what a user's installed command pays.
    """
    import compileall

    import fahex_analysis

    root = Path(fahex_analysis.__file__).resolve().parent.parent
    for folder in ("fahex_analysis", "ingest", "replay", "metrics", "report"):
        if (root / folder).is_dir():
            compileall.compile_dir(root / folder, quiet=1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per --help (median)")
    parser.add_argument("--ingest-repeat", type=int, default=3, help="runs per ingest (median)")
    parser.add_argument("--long", action="store_true", help="also fly and measure a ~10 min log")
    parser.add_argument("--long-scale", type=float, default=15.6, help="exp1 duration scale")
    parser.add_argument(
        "--log", type=Path, action="append", default=[], help="measure this log (no simulation)"
    )
    parser.add_argument("--no-help", action="store_true", help="skip the --help measurements")
    args = parser.parse_args(argv)

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, load average {load}")
    compile_bytecode()
    with tempfile.TemporaryDirectory(prefix="bench_startup-") as tmp:
        scratch = Path(tmp)
        if not args.no_help:
            print(
                f"\n--help, whole process (median of {args.repeat}; budget {HELP_BUDGET_MS:.0f} ms)"
            )
            for name, s in bench_help(args.repeat, scratch).items():
                ok = "ok" if s.wall_s * 1e3 <= HELP_BUDGET_MS and not s.returncode else "OVER"
                print(
                    f"  {name:<14} {s.wall_s * 1e3:7.0f} ms wall {s.cpu_s * 1e3:7.0f} ms cpu "
                    f"{s.rss_mb:6.0f} MB  {ok}"
                )
        logs: list[tuple[str, Path, float | None]] = [(f"log {p}", p, None) for p in args.log]
        if not args.log:
            t0 = time.perf_counter()
            short = simulate_short(scratch / "short")
            print(f"\n(simulated the 38 s exp1 log in {time.perf_counter() - t0:.0f} s)")
            logs.append(("38 s exp1 simulator log", short, SHORT_TARGET))
            if args.long:
                t0 = time.perf_counter()
                long_log = simulate_long(scratch / "long", args.long_scale)
                print(f"(simulated the long exp1 log in {time.perf_counter() - t0:.0f} s)")
                logs.append(("~10 min exp1 simulator log", long_log, LONG_TARGET))
        for label, log, target in logs:
            _print_ingest(label, log, args.ingest_repeat, target, scratch)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
