"""Identification study: draw N seeded plants, fly them in the twin, identify, score.

The plants are drawn within the config's declared bounds (``sim/plant_draw.py``: c_f per rotor,
c_τ/c_f, CoM offset, inertia per axis, rotor time constant, ESC and motion-capture delays,
vibration). Prints, per parameter, how often it was identified, the error against the plant's
truth (max |error|, relative or in mm/ms), the median 95 % half-width and the interval's coverage
over the plants, and the RMS of error / (half-width / 1.96): ≈ 1 when the intervals are
calibrated, < 1 when they are wider than the errors need. A plant GEO cannot fly (at the
bounds' edges some diverge: a crash is no identification case) is redrawn and listed. The lead's
run: ``python benchmarks/identify_study.py --plants 20 [--known-inertia]``; a quick check:
``python benchmarks/identify_study.py --plants 4 --duration-scale 0.3``. ``--records FILE``
writes one CSV row per plant and parameter; ``--experiments exp1:nominal`` flies one log.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import time
from pathlib import Path

import numpy as np

from fahex_analysis.flightlog import FlightLog, Provenance
from fahex_analysis.replay.identify import identify
from fahex_analysis.replay.identify_model import PARAMETER_NAMES, Identification
from fahex_analysis.replay.identify_stats import Z95
from fahex_analysis.sim.plant_draw import DrawnPlant, draw_plant
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import VehicleConfig, load_vehicle_config

TOLERANCE = {"cf": 0.02, "ctau_over_cf": 0.05, "com": 0.0015, "inertia": 0.10,
             "motor_time_constant": 0.10, "latency": 0.001, "command_dead_time": 0.001,
             "drag": 0.05}  # fmt: skip
ABSOLUTE = ("com", "latency", "command")  # errors in m / s, the others relative


def truth_of(drawn: DrawnPlant, nominal: VehicleConfig) -> dict[str, float]:
    """Every parameter's true value for a drawn plant and its drawn sensors."""
    truth, sim = drawn.config, drawn.sim
    p = truth.plant
    out = {f"cf_{i + 1}": nominal.cf * s for i, s in enumerate(p.cf_scale)}
    out["ctau_over_cf"] = nominal.ctau_over_cf_m * p.ctau_scale
    out.update(zip(("com_x", "com_y", "com_z"), p.com_offset_m, strict=True))
    j = np.asarray(nominal.inertia_kg_m2) * np.asarray(p.inertia_scale)
    out.update(zip(("inertia_xx", "inertia_yy", "inertia_zz"), j, strict=True))
    out.update(zip(("drag_x", "drag_y", "drag_z"), p.drag_coefficient, strict=True))
    out["motor_time_constant"] = truth.motor_time_constant_s
    out["latency_esc"] = sim.esc_delay_ms * 1e-3
    out["latency_pose"] = sim.vicon_latency_ms * 1e-3
    # The twin's command acts from the physics step after its tick (the step's forcing is built
    # before the controller runs) and the speed is reported esc_delay_ms late.
    out["command_dead_time"] = sim.esc_delay_ms * 1e-3 + 1.0 / sim.physics_rate_hz
    return out


def fly_and_identify(
    seed: int,
    flights: list[list[str]],
    scale: float,
    known_inertia: bool,
    config_path: Path | None = None,
) -> tuple[Identification, dict[str, float]] | str:
    """Plant ``seed``'s logs flown in the twin (GEO), identified against the nominal config;
    the stems of the diverged flights instead when GEO could not fly that plant."""
    nominal = load_vehicle_config(config_path)
    drawn = draw_plant(1000 + seed, config_path)
    logs, diverged = [], []
    for exp, cond in flights:
        spec = make_spec(exp, "geo", cond, 1, base_seed=seed, duration_scale=scale)
        r = simulate_batch([spec], drawn.config, drawn.sim)[0]
        logs.append(FlightLog(dict(r.tables), spec.run, Provenance(metadata=dict(r.metadata))))
        if r.summary.diverged:
            diverged.append(exp)
    if diverged:  # a crash is no identification case: the plant is outside what GEO flies
        return ", ".join(diverged)
    given = nominal
    if known_inertia:
        j = np.asarray(nominal.inertia_kg_m2) * np.asarray(drawn.config.plant.inertia_scale)
        given = dataclasses.replace(nominal, inertia_kg_m2=tuple(j))
    return identify(logs, given, known_inertia=known_inertia), truth_of(drawn, nominal)


def _shown(name: str, x: float) -> str:
    return f"{x * 1e3:.3f} mm/ms" if name.startswith(ABSOLUTE) else f"{100 * x:.3f} %"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", type=int, default=20)
    parser.add_argument("--duration-scale", type=float, default=1.0)
    parser.add_argument("--experiments", default="exp1:nominal,exp3:nominal")
    parser.add_argument("--known-inertia", action="store_true")
    parser.add_argument("--verbose", action="store_true", help="every plant's table")
    parser.add_argument("--records", type=Path, help="CSV: one row per plant and parameter")
    parser.add_argument(
        "--config", type=Path, default=None,
        help="vehicle TOML the plants are drawn around and whose controllers fly them (default: "
        "the shipped one; the study of docs/identification.md flew the twin before its "
        "calibration, tests/golden/sim_oracle_vehicle.toml)",
    )  # fmt: skip
    args = parser.parse_args()
    flights = [e.split(":") for e in args.experiments.split(",")]
    errors: dict[str, list[float]] = {n: [] for n in PARAMETER_NAMES}
    halves: dict[str, list[float]] = {n: [] for n in PARAMETER_NAMES}
    covered: dict[str, list[bool]] = {n: [] for n in PARAMETER_NAMES}
    z_scores: dict[str, list[float]] = {n: [] for n in PARAMETER_NAMES}
    rows: list[dict[str, object]] = []
    rejected: list[int] = []
    start, cpu = time.monotonic(), time.process_time()
    seed, accepted = -1, 0
    while accepted < args.plants:
        seed += 1
        flown = fly_and_identify(
            seed, flights, args.duration_scale, args.known_inertia, args.config
        )
        if isinstance(flown, str):
            rejected.append(seed)
            print(f"plant {seed}: GEO diverged ({flown}), redrawn", flush=True)
            continue
        res, true = flown
        accepted += 1
        for p in res.parameters:
            absolute = p.name.startswith(ABSOLUTE)
            scale = 1.0 if absolute else abs(true[p.name])
            rows.append({"plant": seed, "name": p.name, "truth": true[p.name], "value": p.value,
                         "low": p.low, "high": p.high, "identifiable": p.identifiable})  # fmt: skip
            if not p.identifiable:
                continue
            errors[p.name].append((p.value - true[p.name]) / scale)
            halves[p.name].append(p.half_width / scale)
            z_scores[p.name].append((p.value - true[p.name]) / (p.half_width / Z95))
            covered[p.name].append(p.covers(true[p.name]))
        print(f"plant {seed}: {len(flights)} logs, {time.monotonic() - start:.0f} s", flush=True)
        if args.verbose:
            table = res.to_pandas()[["name", "value", "low", "high", "identifiable"]]
            table.insert(2, "truth", table["name"].map(true))
            print(table.to_string(index=False), flush=True)
    if args.records is not None:
        with args.records.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print(f"\nlogs per plant: {args.experiments}; {args.plants} plants (seeds 0–{seed}, "
          f"{len(rejected)} not flyable: {rejected}); known inertia: {args.known_inertia}; "
          f"CPU {time.process_time() - cpu:.0f} s")  # fmt: skip
    print(f"{'parameter':20s} {'identified':>10s} {'max |err|':>13s} {'tolerance':>10s} "
          f"{'median ±95 %':>13s} {'coverage':>9s} {'rms z':>6s}")  # fmt: skip
    for name in PARAMETER_NAMES:
        e, c = errors[name], covered[name]
        if not e:
            print(f"{name:20s} {'0/' + str(args.plants):>10s}")
            continue
        key = name if name in TOLERANCE else next(k for k in TOLERANCE if name.startswith(k))
        tol = f"{TOLERANCE[key] * 1e3:g} mm/ms" if name.startswith(ABSOLUTE) else (
            f"{100 * TOLERANCE[key]:g} %")  # fmt: skip
        rms_z = float(np.sqrt(np.mean(np.square(z_scores[name]))))
        print(f"{name:20s} {len(e):>7d}/{args.plants:<2d} {_shown(name, max(map(abs, e))):>13s} "
              f"{tol:>10s} {_shown(name, float(np.median(halves[name]))):>13s} "
              f"{100 * np.mean(c):8.0f}% {rms_z:6.2f}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
