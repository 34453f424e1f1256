"""The five experiments as simulator scenarios: setpoint schedules, events, disturbances.

Timings are the simulator defaults of docs/experiments.md (*assumed*); ``duration_scale`` < 1
shortens every hold for quick CI campaigns. The analysis never relies on these times: it finds
phases from the logged setpoints and events.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import CONDITIONS, CONTROLLERS, EXPERIMENTS, RunId
from fahex_analysis.quaternion import quat_from_euler_zyx

Array = NDArray[np.float64]
HOVER_POINT = (0.0, 0.0, 1.0)
SETTLE_S = 2.0  # hover before experiment_start: the initial offsets decay


@dataclass(frozen=True)
class RunSpec:
    """One simulated run: identity, seed and the quick-campaign scaling."""

    run: RunId
    seed: int
    duration_scale: float = 1.0

    @property
    def cf_scale(self) -> float:
        return 0.5 if self.run.condition == "cf0.5" else 1.0

    @property
    def rate_hz(self) -> float:
        if self.run.experiment == "exp4":
            return float(self.run.condition.removesuffix("hz"))
        return 500.0

    @property
    def noise_level(self) -> float:
        """Injected noise variance in multiples of the IMU's nominal variance (experiment 5)."""
        if self.run.experiment == "exp5":
            return float(self.run.condition.removeprefix("noise"))
        return 0.0

    @property
    def gust(self) -> bool:
        return self.run.has_gust

    @property
    def has_load(self) -> bool:
        return self.run.has_load


def run_seed(base_seed: int, run: RunId) -> int:
    """A stable per-run seed from the campaign seed and the run's name."""
    return (base_seed * 1_000_003 + zlib.crc32(run.stem.encode())) % (2**31)


def make_spec(
    experiment: str,
    controller: str,
    condition: str,
    run: int,
    *,
    base_seed: int = 0,
    duration_scale: float = 1.0,
) -> RunSpec:
    """Validate identifiers and build a RunSpec."""
    if experiment not in EXPERIMENTS:
        raise ConfigError(
            f"unknown experiment '{experiment}'; expected one of {', '.join(EXPERIMENTS)}"
        )
    if controller not in CONTROLLERS:
        raise ConfigError(f"unknown controller '{controller}'; expected geo or indi")
    if condition not in CONDITIONS[experiment]:
        raise ConfigError(
            f"unknown condition '{condition}' for {experiment}; expected one of "
            f"{', '.join(CONDITIONS[experiment])}"
        )
    if run < 1:
        raise ConfigError(f"run index must be ≥ 1, got {run}")
    if not 0.05 <= duration_scale <= 10:
        raise ConfigError(f"duration scale must be in [0.05, 10], got {duration_scale}")
    rid = RunId(experiment, controller, condition, run)
    return RunSpec(run=rid, seed=run_seed(base_seed, rid), duration_scale=duration_scale)


@dataclass(frozen=True)
class Scenario:
    """Setpoint schedule (piecewise constant), events and disturbance timing of one run."""

    duration_s: float
    setpoint_t: Array  # (K,)
    setpoint_p: Array  # (K, 3)
    setpoint_q: Array  # (K, 4)
    events: list[tuple[float, str, str]]  # (t, name, detail), sorted
    load_on_s: float | None = None
    load_off_s: float | None = None


def _q_deg(roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0) -> Array:
    r = math.radians
    return quat_from_euler_zyx(np.array(r(yaw)), np.array(r(pitch)), np.array(r(roll)))


def build_scenario(spec: RunSpec) -> Scenario:
    """The schedule of ``spec``'s experiment, with holds scaled by ``duration_scale``."""
    s = spec.duration_scale
    exp = spec.run.experiment
    hover = np.array(HOVER_POINT)
    level = _q_deg()
    times = [0.0]
    ps = [hover]
    qs = [level]
    start = SETTLE_S * max(s, 0.5)
    events: list[tuple[float, str, str]] = [(start, "experiment_start", exp)]
    load_on = load_off = None
    if exp == "exp1":
        hold = max(3.0 * s, 1.0)  # a step needs ~0.5 s to settle, even in quick campaigns
        steps = [
            ("roll", 8.0), ("roll", 0.0), ("roll", -8.0), ("roll", 0.0),
            ("pitch", 8.0), ("pitch", 0.0), ("pitch", -8.0), ("pitch", 0.0),
            ("yaw", 45.0), ("yaw", 0.0), ("yaw", -45.0), ("yaw", 0.0),
        ]  # fmt: skip
        t = start
        for axis, deg in steps:
            times.append(t)
            ps.append(hover)
            qs.append(_q_deg(**{axis: deg}))
            events.append((t, "step", f"{axis} {deg:+.0f} deg"))
            t += hold
        end = t
    elif exp == "exp2":
        load_on = start + max(3.0 * s, 1.0)
        load_off = load_on + max(8.0 * s, 1.5)
        events += [(load_on, "load_on", "0.5 kg"), (load_off, "load_off", "0.5 kg")]
        end = load_off + 5.0 * s
    elif exp == "exp3":
        leg = max(5.0 * s, 3.5)  # a 2 m leg at v_max = 1 m/s takes ~3 s
        corners = [(2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)]
        t = start
        for x, y in corners:
            times.append(t)
            ps.append(np.array([x, y, HOVER_POINT[2]]))
            qs.append(level)
            events.append((t, "step", f"waypoint {x:.1f} {y:.1f}"))
            t += leg
        end = t
    else:  # exp4, exp5: hover
        end = start + 12.0 * s
    events.append((end, "experiment_end", exp))
    events.sort(key=lambda e: e[0])
    return Scenario(
        duration_s=end + 0.5,
        setpoint_t=np.array(times),
        setpoint_p=np.array(ps),
        setpoint_q=np.array(qs),
        events=events,
        load_on_s=load_on,
        load_off_s=load_off,
    )
