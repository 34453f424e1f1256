"""Simulator speed: simulated seconds per wall second on one core, at 500 Hz control.

Baseline (same process): one run per loop (no batching). Then batches of 10 and 30 runs sharing
the 1 kHz loop, which is how ``fahex-sim`` flies a campaign (runs of one experiment, controller
and rate share a batch). Target: ≥ 20× real time per core.

    python benchmarks/bench_sim.py [--seconds 10] [--profile]

``--profile`` prints where one batch-1 GEO run spends its time instead (cProfile; the compiled
loop ``sim.kernel.fly`` shows as one call).
"""

from __future__ import annotations

import argparse
import time

from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import load_vehicle_config


def _rate(controller: str, batch: int, scale: float) -> tuple[float, float]:
    config, sim = load_vehicle_config(), load_sim_params()
    specs = [
        make_spec("exp4", controller, "500hz", r, duration_scale=scale) for r in range(1, batch + 1)
    ]
    start = time.perf_counter()
    results = simulate_batch(specs, config, sim)
    wall = time.perf_counter() - start
    simulated = sum(r.summary.duration_s for r in results)
    return simulated / wall, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    parser.add_argument("--profile", action="store_true", help="profile one batch-1 GEO run")
    args = parser.parse_args()
    scale = max(0.05, (args.seconds - 2.5) / 12.0)  # exp4: 2 s settle + 12 s × scale + 0.5 s
    _rate("indi", 1, 0.05)  # compile the numba kernel (cached on disk after the first time)
    if args.profile:
        import cProfile
        import pstats

        with cProfile.Profile() as prof:
            _rate("geo", 1, scale)
        pstats.Stats(prof).sort_stats("tottime").print_stats(20)
        return
    print(
        f"{'controller':<10} {'batch':>5} {'wall s':>8} {'× real time/core':>17} {'vs batch 1':>10}"
    )
    for controller in ("geo", "indi"):
        base, wall = _rate(controller, 1, scale)
        print(f"{controller:<10} {1:>5} {wall:>8.2f} {base:>17.1f} {1.0:>10.2f}")
        for batch in (10, 30):
            rate, wall = _rate(controller, batch, scale)
            print(f"{controller:<10} {batch:>5} {wall:>8.2f} {rate:>17.1f} {rate / base:>10.2f}")


if __name__ == "__main__":
    main()
