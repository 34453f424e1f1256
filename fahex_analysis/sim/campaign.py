"""Campaigns: which runs to fly, how to batch them, flying them in a process pool, writing logs.

Runs are batched by (experiment, controller, rate) — the rows of one batch share the 1 kHz loop.
Each worker flies a batch and writes its runs' files itself (one MCAP per run, optionally a
MAVLink .tlog of the flight-controller side), so only small summaries cross process boundaries.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from fahex_analysis.flightlog import CONDITIONS, CONTROLLERS, EXPERIMENTS
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.sim.params import SimParams, load_sim_params
from fahex_analysis.sim.records import RunSummary, SimResult
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import RunSpec, make_spec
from fahex_analysis.vehicle import ControlModel, VehicleConfig, load_vehicle_config

MAX_BATCH = 30  # rows per batch: enough to amortise numpy's call overhead, bounded memory


@dataclass(frozen=True)
class CampaignPlan:
    """Runs to fly, in a fixed order, and where their logs go."""

    specs: tuple[RunSpec, ...]
    out_dir: Path
    per_experiment_dirs: bool  # campaign: out/exp1/..., single experiment: out/...
    write_tlog: bool = False

    def log_path(self, spec: RunSpec) -> Path:
        folder = self.out_dir / spec.run.experiment if self.per_experiment_dirs else self.out_dir
        return folder / f"{spec.run.stem}.mcap"


def plan_runs(
    experiments: Sequence[str],
    *,
    runs: int,
    base_seed: int = 0,
    controllers: Sequence[str] = CONTROLLERS,
    conditions: Sequence[str] | None = None,
    duration_scale: float = 1.0,
) -> tuple[RunSpec, ...]:
    """Every (experiment, controller, condition, run) asked for, validated, in a stable order."""
    specs: list[RunSpec] = []
    for exp in experiments:
        conds = CONDITIONS.get(exp, ()) if conditions is None else tuple(conditions)
        for ctrl in controllers:
            for cond in conds:
                for r in range(1, runs + 1):
                    specs.append(
                        make_spec(
                            exp, ctrl, cond, r, base_seed=base_seed, duration_scale=duration_scale
                        )
                    )
    return tuple(specs)


def batches(specs: Sequence[RunSpec], max_batch: int = MAX_BATCH) -> list[list[RunSpec]]:
    """Group runs that can share a loop, largest first (better load balance in a pool)."""
    groups: dict[tuple[str, str, float, float], list[RunSpec]] = {}
    for spec in specs:
        key = (spec.run.experiment, spec.run.controller, spec.rate_hz, spec.duration_scale)
        groups.setdefault(key, []).append(spec)
    out: list[list[RunSpec]] = []
    for group in groups.values():
        for i in range(0, len(group), max_batch):
            out.append(group[i : i + max_batch])
    # Work ∝ rows × steps × (1 + controller share); a stable sort keeps the order deterministic.
    out.sort(key=lambda b: -len(b) * b[0].rate_hz ** 0.3)
    return out


def write_result(result: SimResult, path: Path, *, write_tlog: bool) -> None:
    """Write one flown run's logs (atomically) next to each other."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run_mcap(
        path, result.tables, run=result.spec.run, metadata=result.metadata, start_ns=result.start_ns
    )
    if write_tlog:
        from fahex_analysis.logformat.tlog_writer import write_run_tlog

        # The flight controller's clock: booted 12.5 s before the companion recording started,
        # running 40 ppm fast — what the ingest's clock alignment must undo.
        write_run_tlog(
            path.with_suffix(".tlog"),
            {k: result.tables[k] for k in ("imu", "pose", "esc")},
            start_ns=result.start_ns,
            fc_offset_s=12.5,
            fc_drift_ppm=40.0,
        )


def _fly_and_write(
    batch: list[RunSpec], paths: list[Path], write_tlog: bool,
    config_path: Path | None, controller_model: ControlModel | None = None,
) -> list[RunSummary]:  # fmt: skip
    config = load_vehicle_config(config_path)
    sim = load_sim_params(config_path)
    results = simulate_batch(batch, config, sim, controller_model=controller_model)
    for result, path in zip(results, paths, strict=True):
        write_result(result, path, write_tlog=write_tlog)
    return [r.summary for r in results]


def fly_campaign(
    plan: CampaignPlan,
    *,
    jobs: int = 1,
    config_path: Path | None = None,
    on_batch_done: Callable[[list[RunSummary], int], None] | None = None,
    controller_model: ControlModel | None = None,
) -> list[RunSummary]:
    """Fly and write every run of ``plan``; returns the summaries in the plan's order.

    ``controller_model``: what the controllers believe instead of the nominal model
    (``simulate_batch``).
    """
    work = batches(plan.specs)
    summaries: dict[str, RunSummary] = {}
    if jobs <= 1:
        for batch in work:
            done = _fly_and_write(
                batch,
                [plan.log_path(s) for s in batch],
                plan.write_tlog,
                config_path,
                controller_model,
            )
            summaries.update({s.stem: s for s in done})
            if on_batch_done is not None:
                on_batch_done(done, len(batch))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {
                pool.submit(
                    _fly_and_write,
                    batch,
                    [plan.log_path(s) for s in batch],
                    plan.write_tlog,
                    config_path,
                    controller_model,
                ): batch
                for batch in work
            }
            for fut in as_completed(futures):
                done = fut.result()
                summaries.update({s.stem: s for s in done})
                if on_batch_done is not None:
                    on_batch_done(done, len(futures[fut]))
    return [summaries[s.run.stem] for s in plan.specs]


def simulate_one(
    spec: RunSpec, config: VehicleConfig | None = None, sim: SimParams | None = None
) -> SimResult:
    """Fly a single run in memory (library convenience)."""
    return simulate_batch([spec], config or load_vehicle_config(), sim or load_sim_params())[0]


__all__ = ["EXPERIMENTS", "CampaignPlan", "batches", "fly_campaign", "plan_runs", "simulate_one"]
