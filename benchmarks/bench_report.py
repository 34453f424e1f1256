"""Benchmark ``fahex-report`` on a simulated campaign: cold and cached, with a stage breakdown.

    python benchmarks/bench_report.py --runs 3 --work /tmp/bench-report --jobs 2
    python benchmarks/bench_report.py --campaign /tmp/camp3 --jobs 2 --modes cached
    python benchmarks/bench_report.py --campaign /tmp/camp3 --python /tmp/venv-before/bin/python

Simulates ``--runs`` runs per case at ``--duration-scale`` into ``--work`` (or takes an existing
``--campaign`` folder), then runs the report once per mode, each in a fresh process (so peak RSS
is that report's): ``cold`` with an empty ingest cache, ``cached`` with the cache the cold run
left (a cold run is made first when needed). ``--python`` runs the report with another
interpreter, e.g. a virtualenv holding an older checkout, to compare before and after.

The breakdown wraps the pipeline's stage functions by module attribute (so it also measures a
checkout that has no timing hooks) and counts exclusive wall time, summed over the worker
processes: read (ingest or cache lookup, Parquet reads wherever they happen), metrics, replay,
series (figure data), figure draw and save per figure, LaTeX (pdflatex), other (the rest of
the main process: tables, JSON, HTML, process pool). Peak RSS is the largest of the report
process and its workers.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# --- inside the measured process ----------------------------------------------------------------


class _Stages:
    """Exclusive wall time per stage label in this process, written to ``<folder>/<pid>.json``."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.totals: dict[str, float] = {}
        self.stack: list[list[float]] = []  # [start, time spent in nested stages]
        # A forked child (the figure savers) inherits the parent's totals: it reports only
        # what it adds to them.
        self.pid, self.inherited = os.getpid(), dict[str, float]()

    def forked(self) -> None:
        if os.getpid() != self.pid:
            self.pid, self.inherited = os.getpid(), dict(self.totals)

    def wrap(self, owner: Any, name: str, label: str | Callable[..., str]) -> None:
        real = getattr(owner, name)

        @functools.wraps(real)
        def timed(*args: Any, **kwargs: Any) -> Any:
            frame = [time.perf_counter(), 0.0]
            self.stack.append(frame)
            try:
                return real(*args, **kwargs)
            finally:
                self.stack.pop()
                spent = time.perf_counter() - frame[0]
                key = label(*args, **kwargs) if callable(label) else label
                self.totals[key] = self.totals.get(key, 0.0) + spent - frame[1]
                if self.stack:
                    self.stack[-1][1] += spent

        setattr(owner, name, timed)

    def flush(self) -> None:
        self.forked()
        own = {k: v - self.inherited.get(k, 0.0) for k, v in self.totals.items()}
        (self.folder / f"{os.getpid()}.json").write_text(json.dumps(own))


def _install(stages: _Stages) -> None:
    import pandas as pd

    from fahex_analysis.report import figures, outputs, pipeline

    stages.wrap(pd, "read_parquet", "read")
    import pyarrow.parquet as pq

    stages.wrap(pq.ParquetFile, "read", "read")  # the cache's reader since issue 14
    stages.wrap(pipeline, "load_flightlog", "read")
    for name in ("error_signals", "run_metrics"):
        stages.wrap(pipeline, name, "metrics")
    for name in ("replay", "disturbance_wrench", "detect_windows", "residual_report"):
        stages.wrap(pipeline, name, "replay")
    stages.wrap(pipeline, "run_series_from_flightlog", "series")
    for name in ("figure_exp1", "figure_exp2", "figure_exp3", "figure_exp4"):
        stages.wrap(figures, name, f"draw {name}")
    for name in ("figure_replay_residual", "figure_disturbance"):
        stages.wrap(pipeline, name, f"draw {name}")
    stages.wrap(figures, "save_figure", lambda fig, directory, stem, **kw: f"save {stem}")
    stages.wrap(outputs, "build_pdf", "latex")
    real_star = pipeline._analyse_star

    @functools.wraps(real_star)
    def star(*args: Any, **kwargs: Any) -> Any:
        try:
            return real_star(*args, **kwargs)
        finally:
            stages.flush()  # workers exit without atexit: flush after every run

    pipeline._analyse_star = star  # type: ignore[assignment]
    # The drawn runs' figure inputs are made on the same workers after the metrics.
    real_drawn = getattr(pipeline, "_drawn_inputs", None)
    if real_drawn is not None:

        @functools.wraps(real_drawn)
        def drawn(*args: Any, **kwargs: Any) -> Any:
            try:
                return real_drawn(*args, **kwargs)
            finally:
                stages.flush()

        pipeline._drawn_inputs = drawn  # type: ignore[assignment]
    # With --figure-jobs > 1 the figures are drawn and saved in forked children (_save_one),
    # which also exit without atexit: flush their save times after every figure. An older
    # checkout (measured with --python) saves them in this process: nothing to wrap.
    if not hasattr(outputs, "_save_one"):
        return
    real_save_one = outputs._save_one

    @functools.wraps(real_save_one)
    def save_one(*args: Any, **kwargs: Any) -> Any:
        stages.forked()
        try:
            return real_save_one(*args, **kwargs)
        finally:
            stages.flush()

    outputs._save_one = save_one  # type: ignore[assignment]


def _child(argv: list[str]) -> int:
    logs, out, cache, jobs, folder = argv
    stages = _Stages(Path(folder))
    _install(stages)
    from fahex_analysis.cli.report import main

    start, cpu0 = time.perf_counter(), time.process_time()
    args = [logs, "--out", out, "--cache-dir", cache, "--jobs", jobs, "--quiet"]
    status = main(args)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    stages.flush()
    totals: dict[str, float] = {}
    for f in Path(folder).glob("*.json"):
        for key, value in json.loads(f.read_text()).items():
            totals[key] = totals.get(key, 0.0) + value
    main_only = json.loads((Path(folder) / f"{os.getpid()}.json").read_text())
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    import fahex_analysis

    result = {
        "module": fahex_analysis.__file__,
        "status": status,
        "wall_s": wall,
        "cpu_main_s": cpu,
        "cpu_workers_s": children.ru_utime + children.ru_stime,
        "peak_rss_mb": max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, children.ru_maxrss)
        / 1024,
        "stages_s": totals,
        "other_main_s": wall - sum(main_only.values()),
    }
    print("BENCH " + json.dumps(result))
    return 0


# --- the driver ---------------------------------------------------------------------------------


def _run_report(python: str, logs: Path, cache: Path, jobs: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-report-") as tmp:
        stages = Path(tmp) / "stages"
        stages.mkdir()
        cmd = [python, __file__, "--child", str(logs), str(Path(tmp) / "report"), str(cache)]
        proc = subprocess.run(
            [*cmd, str(jobs), str(stages)], capture_output=True, text=True, check=False
        )
    line = next((x for x in proc.stdout.splitlines() if x.startswith("BENCH ")), None)
    if proc.returncode != 0 or line is None:
        raise SystemExit(f"report failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    result: dict[str, Any] = json.loads(line[len("BENCH ") :])
    return result


def _print(mode: str, r: dict[str, Any]) -> None:
    print(
        f"{mode:>6}: wall {r['wall_s']:6.1f} s  cpu {r['cpu_main_s'] + r['cpu_workers_s']:6.1f} s"
        f"  peak RSS {r['peak_rss_mb']:6.0f} MB"
    )
    stages: dict[str, float] = r["stages_s"]
    groups = {"read": 0.0, "metrics": 0.0, "replay": 0.0, "series": 0.0, "latex": 0.0}
    draw = sum(v for k, v in stages.items() if k.startswith("draw "))
    save = sum(v for k, v in stages.items() if k.startswith("save "))
    for key in groups:
        groups[key] = stages.get(key, 0.0)
    parts = "  ".join(f"{k} {v:.1f}" for k, v in groups.items())
    print(
        f"        stages (s, summed over processes): {parts}  figures {draw + save:.1f}"
        f" (draw {draw:.1f}, save {save:.1f})  other(main) {r['other_main_s']:.1f}"
    )
    figs = sorted({k.split(" ", 1)[1] for k in stages if k.startswith("save ")})
    for stem in figs:
        print(f"          save {stem}: {stages['save ' + stem]:.2f} s")
    for key in sorted(k for k in stages if k.startswith("draw ")):
        print(f"          {key}: {stages[key]:.2f} s")


def main(argv: list[str] | None = None) -> int:
    """Entry point: simulate (or take) a campaign, report it cold and cached, print the timings."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return _child(argv[1:])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--campaign", type=Path, help="an existing campaign folder (no simulation)")
    p.add_argument("--runs", type=int, default=1, help="runs per case to simulate (default 1)")
    p.add_argument("--duration-scale", type=float, default=0.2, help="schedule scale (0.2)")
    p.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "bench-report")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--modes", default="cold,cached", help="comma list of cold, cached")
    p.add_argument("--python", default=sys.executable, help="interpreter running the report")
    p.add_argument("--cache", type=Path, default=None, help="ingest cache (default: in --work)")
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = p.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    logs = args.campaign
    if logs is None:
        logs = args.work / "campaign"
        if not logs.exists():
            cmd = ["fahex-sim", "campaign", "--runs", str(args.runs), "--out", str(logs)]
            cmd += ["--duration-scale", str(args.duration_scale), "--jobs", str(args.jobs)]
            subprocess.run([*cmd, "--quiet"], check=True)
    cache = args.cache or args.work / "cache"
    results: dict[str, Any] = {"python": args.python, "campaign": str(logs)}
    for mode in args.modes.split(","):
        if mode == "cold":
            shutil.rmtree(cache, ignore_errors=True)
        elif mode == "cached" and not cache.exists():
            _run_report(args.python, logs, cache, args.jobs)  # fill the cache
        elif mode != "cached":
            raise SystemExit(f"unknown mode {mode!r}")
        results[mode] = _run_report(args.python, logs, cache, args.jobs)
        _print(mode, results[mode])
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
