"""Re-fly a logged run in the twin: the log's own schedule as a :class:`Scenario`, closed-loop.

The core half of ``fahex-sim refly`` (docs/simulator.md#re-flying-a-log). The caller reads the
log (the CLI does it through the ingest stage; the core imports no stage) and hands over plain
arrays: the setpoint table (piecewise-constant targets, stamps on the log's clock) and the events.
From them :func:`schedule_from_log` builds the scenario the twin flies:

- the setpoints as logged, the twin's clock starting ``SETTLE_S`` before ``experiment_start``
  (or at the first setpoint when that is later), so the vehicle settles as in a twin run;
- the events in [start, ``experiment_end``], shifted onto the twin's clock; ``gust_on`` /
  ``gust_off`` are dropped, because in the twin the gust arises from the fan jet and the path the
  vehicle flies (``sim/disturbance.py``), and the re-flown log gets its own;
- the exp2 load applied between the log's ``load_on`` and ``load_off``.

:func:`refly` flies it with the flown (or the other) controller at the flown rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from fahex_analysis.errors import ConfigError, LogFormatError
from fahex_analysis.flightlog import CONTROLLERS, RunId
from fahex_analysis.sim.params import SimParams
from fahex_analysis.sim.records import SimResult
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import SETTLE_S, RunSpec, Scenario, run_seed
from fahex_analysis.vehicle import VehicleConfig

Array = NDArray[np.float64]

# Events the twin derives from what it flies (the path through the fan jet), not from the log.
DERIVED_EVENTS = ("gust_on", "gust_off")
TAIL_S = 0.5  # the twin flies on after experiment_end, as build_scenario does
MAX_REFLY_S = 1800.0  # memory grows with the flight (≈ 0.3 MB per simulated second)


@dataclass(frozen=True)
class ReflySpec(RunSpec):
    """A RunSpec flown at the logged controller rate instead of the one its condition implies."""

    flown_rate_hz: float = 500.0

    @property
    def rate_hz(self) -> float:
        return self.flown_rate_hz


class LoggedSchedule(NamedTuple):
    """The scenario rebuilt from a log and how its clock maps onto the log's."""

    scenario: Scenario
    t_offset_s: float  # log time = twin time + t_offset_s
    notes: tuple[str, ...]  # what was not taken over as logged, one sentence each


def _first(events: Sequence[tuple[float, str, str]], name: str, after: float) -> float | None:
    times = [t for t, n, _ in events if n == name and t >= after]
    return min(times) if times else None


def schedule_from_log(
    setpoint_t: ArrayLike,
    setpoint_p: ArrayLike,
    setpoint_q_wxyz: ArrayLike,
    events: Sequence[tuple[float, str, str]],
    *,
    experiment: str,
    source: str,
    settle_s: float = SETTLE_S,
) -> LoggedSchedule:
    """The Scenario of a logged run from its setpoint table and events (log clock, s).

    ``setpoint_t`` (K,), ``setpoint_p`` (K, 3) [m], ``setpoint_q_wxyz`` (K, 4); ``events``
    (t [s], name, detail). ``source`` names the log in errors (LogFormatError: no setpoints, no
    experiment_start/experiment_end, an exp2 log without load_on, a flight over MAX_REFLY_S).
    """
    t = np.asarray(setpoint_t, dtype=np.float64).reshape(-1)
    p = np.asarray(setpoint_p, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(setpoint_q_wxyz, dtype=np.float64).reshape(-1, 4)
    if not (len(t) == len(p) == len(q)):
        raise ValueError(f"setpoint arrays differ in length: {len(t)}, {len(p)}, {len(q)}")
    notes: list[str] = []
    norm = np.linalg.norm(q, axis=1)
    good = np.isfinite(t) & np.all(np.isfinite(p), axis=1) & np.isfinite(norm) & (norm > 1e-9)
    if not good.any():
        raise LogFormatError(
            source,
            "no usable setpoints (the setpoint table is empty or not finite): the twin re-flies "
            "the log's own setpoint schedule; record the setpoint topic, or map it with "
            "--topic-map",
        )
    if not good.all():
        notes.append(f"{int((~good).sum())} setpoint rows not finite or zero quaternion: skipped")
    order = np.argsort(t[good], kind="stable")
    t, p, q = t[good][order], p[good][order], (q[good] / norm[good, None])[order]

    timed = [(float(et), str(n), str(d)) for et, n, d in events if math.isfinite(float(et))]
    timed.sort(key=lambda e: e[0])  # stable: ties keep the log's order
    t_start = _first(timed, "experiment_start", -math.inf)
    t_end = None if t_start is None else _first(timed, "experiment_end", t_start)
    if t_start is None or t_end is None or not t_end > t_start:
        raise LogFormatError(
            source,
            "no experiment_start/experiment_end events (or end not after start): the twin "
            "needs them to know when the experiment ran; record the events topic",
        )
    # The twin starts hovering at the setpoint active then and settles as in a twin run.
    t0 = min(max(t_start - settle_s, float(t[0])), t_start)
    duration = t_end - t0 + TAIL_S
    if duration > MAX_REFLY_S:
        raise LogFormatError(
            source,
            f"experiment lasts {duration:.0f} s; the twin re-flies at most {MAX_REFLY_S:.0f} s",
        )
    i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
    keep = np.arange(len(t)) >= i0
    keep &= t <= t0 + duration
    keep[i0] = True
    new_t = t[keep] - t0
    new_t[0] = 0.0  # the setpoint active at the twin's start holds from its first step
    if t[i0] > t0:
        notes.append(f"first setpoint at {t[i0]:.3f} s, after the twin's start: held from start")

    derived = [e for e in timed if e[1] in DERIVED_EVENTS]
    if derived:
        notes.append(
            f"{len(derived)} logged gust events replaced by the twin's own (fan jet and path)"
        )
    kept = [(et - t0, n, d) for et, n, d in timed if n not in DERIVED_EVENTS and t0 <= et <= t_end]
    load_on = _first(timed, "load_on", t0)
    load_off = None if load_on is None else _first(timed, "load_off", load_on)
    if experiment == "exp2" and load_on is None:
        raise LogFormatError(
            source,
            "exp2 log without a load_on event: the twin cannot know when the load was applied; "
            "record the events topic",
        )
    if load_on is not None:
        if sum(1 for _, n, _ in timed if n == "load_on") > 1:
            notes.append("several load_on events: the twin applies the first load window only")
        if load_off is None:
            notes.append("load_on without load_off: the load stays until the end")
            load_off = t0 + duration
    scenario = Scenario(
        duration_s=duration,
        setpoint_t=new_t,
        setpoint_p=p[keep].copy(),
        setpoint_q=q[keep].copy(),
        events=kept,
        load_on_s=None if load_on is None else load_on - t0,
        load_off_s=None if load_off is None else load_off - t0,
    )
    return LoggedSchedule(scenario, t0, tuple(notes))


def refly_seed(flown: RunId, base_seed: int | None, logged_seed: str | None) -> int:
    """The re-flight's seed: from ``base_seed`` as the twin derives it, else the logged one.

    Derived from the *flown* run's identity, so re-flying with the other controller keeps the
    same random streams (common random numbers); without either, campaign seed 0.
    """
    if base_seed is not None:
        return run_seed(base_seed, flown)
    if logged_seed is not None and logged_seed.strip().isdigit():
        value = int(logged_seed)
        if 0 <= value < 2**31:
            return value
    return run_seed(0, flown)


def check_rate(rate_hz: float, sim: SimParams, source: str) -> float:
    """``rate_hz`` when the twin's physics step divides it; LogFormatError naming the log."""
    try:
        sim.divisor(rate_hz)
    except (ConfigError, ZeroDivisionError, OverflowError, ValueError) as exc:
        raise LogFormatError(source, f"logged controller rate {rate_hz!r} Hz: {exc}") from exc
    return float(rate_hz)


def refly(
    schedule: LoggedSchedule,
    flown: RunId,
    config: VehicleConfig,
    sim: SimParams,
    *,
    controllers: Sequence[str],
    seed: int,
    rate_hz: float,
) -> list[SimResult]:
    """Fly ``schedule`` closed-loop with each of ``controllers``; one SimResult per controller.

    Each re-flown run keeps ``flown``'s experiment, condition and run number (so the condition's
    model error, noise level and gust apply) with its own controller, at ``rate_hz`` [Hz], with
    the random streams of ``seed``. Its metadata says what it re-flies (``refly_of``) and the
    clock offset (``refly_time_offset_s``: log time − twin time).
    """
    results: list[SimResult] = []
    for controller in controllers:
        if controller not in CONTROLLERS:
            raise ConfigError(f"unknown controller '{controller}'; expected geo or indi")
        run = RunId(flown.experiment, controller, flown.condition, flown.run)
        spec = ReflySpec(run=run, seed=seed, flown_rate_hz=rate_hz)
        (result,) = simulate_batch([spec], config, sim, scenario=schedule.scenario)
        metadata = dict(result.metadata)
        metadata.update(
            source="fahex-sim refly",
            refly_of=flown.stem,
            refly_time_offset_s=repr(schedule.t_offset_s),
        )
        results.append(replace(result, metadata=metadata))
    return results


def refly_file_name(flown: RunId, controller: str) -> str:
    """``<flown stem>.refly-<controller>.mcap``: the identities' names only, never log text."""
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller '{controller}'; expected geo or indi")
    return f"{flown.stem}.refly-{controller}.mcap"
