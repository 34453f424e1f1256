"""Identification study: draw N seeded plants, fly them in the twin, identify, score.

Prints, per parameter, the error against the plant's truth (max |error|, relative or in mm/ms)
and the 95 % interval's coverage over the plants, and which logs were used. The lead's run:
``python benchmarks/identify_study.py --plants 20``; a quick check:
``python benchmarks/identify_study.py --plants 2 --duration-scale 0.2``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_identify import drawn_plant

from fahex_analysis.flightlog import FlightLog, Provenance
from fahex_analysis.replay.identify import identify
from fahex_analysis.replay.identify_model import PARAMETER_NAMES
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import VehicleConfig, load_vehicle_config

TOLERANCE = {"cf": 0.02, "ctau_over_cf": 0.05, "com": 0.0015, "inertia": 0.10,
             "motor_time_constant": 0.10, "latency": 0.001, "command_dead_time": 0.001,
             "drag": 0.05}  # fmt: skip


def truth_of(truth: VehicleConfig, nominal: VehicleConfig) -> dict[str, float]:
    """Every parameter's true value for a plant flown with the default sensors."""
    p = truth.plant
    out = {f"cf_{i + 1}": nominal.cf * s for i, s in enumerate(p.cf_scale)}
    out["ctau_over_cf"] = nominal.ctau_over_cf_m * p.ctau_scale
    out.update(zip(("com_x", "com_y", "com_z"), p.com_offset_m, strict=True))
    j = np.asarray(nominal.inertia_kg_m2) * np.asarray(p.inertia_scale)
    out.update(zip(("inertia_xx", "inertia_yy", "inertia_zz"), j, strict=True))
    out.update(zip(("drag_x", "drag_y", "drag_z"), p.drag_coefficient, strict=True))
    sim = load_sim_params()
    out["motor_time_constant"] = truth.motor_time_constant_s
    out["latency_esc"] = sim.esc_delay_ms * 1e-3
    out["latency_pose"] = sim.vicon_latency_ms * 1e-3
    # The twin's command acts from the physics step after its tick (the step's forcing is built
    # before the controller runs) and the speed is reported esc_delay_ms late.
    out["command_dead_time"] = sim.esc_delay_ms * 1e-3 + 1.0 / sim.physics_rate_hz
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", type=int, default=20)
    parser.add_argument("--duration-scale", type=float, default=1.0)
    parser.add_argument("--experiments", default="exp1:nominal,exp3:nominal")
    parser.add_argument("--known-inertia", action="store_true")
    parser.add_argument("--verbose", action="store_true", help="every plant's table")
    args = parser.parse_args()
    nominal = load_vehicle_config()
    flights = [e.split(":") for e in args.experiments.split(",")]
    errors: dict[str, list[float]] = {n: [] for n in PARAMETER_NAMES}
    covered: dict[str, list[bool]] = {n: [] for n in PARAMETER_NAMES}
    start = time.monotonic()
    for seed in range(args.plants):
        truth = drawn_plant(1000 + seed)
        logs = []
        for exp, cond in flights:
            spec = make_spec(
                exp, "geo", cond, 1, base_seed=seed, duration_scale=args.duration_scale
            )
            r = simulate_batch([spec], truth, load_sim_params())[0]
            logs.append(FlightLog(dict(r.tables), spec.run, Provenance(metadata=dict(r.metadata))))
        given = nominal
        if args.known_inertia:
            j = np.asarray(nominal.inertia_kg_m2) * np.asarray(truth.plant.inertia_scale)
            given = dataclasses.replace(nominal, inertia_kg_m2=tuple(j))
        res = identify(logs, given, known_inertia=args.known_inertia)
        true = truth_of(truth, nominal)
        for p in res.parameters:
            if not p.identifiable:
                continue
            absolute = p.name.startswith(("com", "latency", "command"))
            err = p.value - true[p.name]
            errors[p.name].append(err if absolute else err / true[p.name])
            covered[p.name].append(p.covers(true[p.name]))
        print(f"plant {seed}: {len(logs)} logs, {time.monotonic() - start:.0f} s", flush=True)
        if args.verbose:
            table = res.to_pandas()[["name", "value", "low", "high", "identifiable"]]
            table.insert(2, "truth", table["name"].map(true))
            print(table.to_string(index=False), flush=True)
    print(f"\nlogs per plant: {args.experiments}; {args.plants} plants")
    print(
        f"{'parameter':20s} {'identified':>10s} {'max |err|':>12s} {'tolerance':>10s} "
        f"{'coverage':>9s}"
    )
    for name in PARAMETER_NAMES:
        e, c = errors[name], covered[name]
        key = next(k for k in TOLERANCE if name.startswith(k))
        absolute = name.startswith(("com", "latency", "command"))
        if not e:
            print(f"{name:20s} {'0/' + str(args.plants):>10s}")
            continue
        worst = max(abs(x) for x in e)
        shown = f"{worst * 1e3:.3f} mm/ms" if absolute else f"{100 * worst:.3f} %"
        tol = f"{TOLERANCE[key] * 1e3:g}" if absolute else f"{100 * TOLERANCE[key]:g} %"
        print(f"{name:20s} {len(e):>7d}/{args.plants:<2d} {shown:>12s} {tol:>10s} "
              f"{100 * np.mean(c):8.0f}%")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
