"""Benchmark replay: vectorised ``evaluate_log`` vs tick-by-tick ``controller_step``.

Builds a 60 s / 500 Hz synthetic log (``random_run_tables``), rebuilds its inputs as the replay
does, then times both controllers each way in one process and prints the ratio.
Run: ``python benchmarks/bench_replay.py [--seconds 60]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fahex_analysis.control import ControllerParams, ModelArrays, controller_step
from fahex_analysis.control.controller import ControllerInputs, design_filter
from fahex_analysis.flightlog import FlightLog
from fahex_analysis.logformat.samples import random_run_tables
from fahex_analysis.replay.engine import replay


def _stepwise(result_inputs: ControllerInputs, params: ControllerParams) -> float:
    """Seconds to run controller_step over every tick (the simulator's way, reference included)."""
    model = ModelArrays.from_model(params.model)
    filt = design_filter(params)
    n = len(result_inputs.p)
    t0 = time.perf_counter()
    state = None
    for k in range(n):
        tick = ControllerInputs(*(a[k] for a in result_inputs))
        _, state = controller_step(tick, state, params, model, filt)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    """Print the time of each way for GEO and INDI and their ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    tables = random_run_tables(np.random.default_rng(0), args.seconds, sim=False)
    log = FlightLog(tables=tables)
    for kind in ("geo", "indi"):
        best = float("inf")
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            result = replay(log, kind)
            best = min(best, time.perf_counter() - t0)
        rep = result.get(kind)
        stepwise = _stepwise(result.inputs, rep.params)
        print(
            f"{kind}: {len(result.t)} ticks, replay (incl. as-of inputs) {best * 1e3:.1f} ms, "
            f"tick-by-tick {stepwise:.2f} s, ratio {stepwise / best:.0f}x"
        )
    both = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        replay(log, "both")
        both = min(both, time.perf_counter() - t0)
    print(f"both controllers in one replay: {both * 1e3:.1f} ms (target < 100 ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
