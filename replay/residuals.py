"""Residuals of the flown controller's replay against its logged commands, and why they diverge.

Statistics: per-rotor RMSE and max |Δw| [rad/s] over the ticks with a logged command.
Divergence: the first tick k* where any |Δw| exceeds the threshold (default 1e-3 rad/s).
Attribution ("which input changed there"): for each input group g (state, imu, esc, setpoint,
reference, noise) the replay is recomputed with g at tick k* held at its value of tick k−1, as
if g's newest sample had not arrived. If the log's sample of g at k* is not what the flight
code saw (a corrupted, re-stamped or re-estimated sample), holding g removes most of the
residual at k*; holding a group that is correct only adds its ordinary tick-to-tick change.
The score is the share of the residual norm at k* that holding g explains,
``1 − |r_g(k*)| / |r(k*)|``; the group with the highest score is named when it explains at least
half, otherwise the divergence is reported as unexplained (e.g. a parameter or model mismatch,
which no single input explains).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control import evaluate_log
from fahex_analysis.errors import ConfigError
from fahex_analysis.replay.engine import ControllerReplay, ReplayResult, held_inputs, held_reference
from fahex_analysis.replay.inputs import INPUT_GROUPS, InputGroup

Array = NDArray[np.float64]
DEFAULT_THRESHOLD_RAD_S = 1e-3
MIN_EXPLAINED = 0.5


@dataclass(frozen=True)
class Divergence:
    """The first tick where the replay leaves the logged command, and the input blamed."""

    tick: int  # index into the replay's ticks
    t: float  # tick time [s]
    rotor: int  # 1..6, the rotor with the largest |Δw| there
    abs_dw_rad_s: float  # that |Δw|
    input_group: InputGroup | None  # the group whose hold explains it, None if none does
    explained: dict[str, float]  # group → share of |Δw(k*)| explained by holding it


@dataclass(frozen=True)
class ResidualReport:
    """Replay vs log for one controller: per-rotor statistics [rad/s] and the first divergence."""

    controller: str
    n_ticks: int  # ticks with a logged command
    rmse_rad_s: tuple[float, ...]  # (6,)
    max_rad_s: tuple[float, ...]  # (6,)
    threshold_rad_s: float
    n_over_threshold: int  # ticks where any rotor exceeds the threshold
    divergence: Divergence | None

    def summary(self) -> dict[str, object]:
        """A JSON-ready dict."""
        div = self.divergence
        return {
            "controller": self.controller,
            "n_ticks": self.n_ticks,
            "rmse_rad_s": list(self.rmse_rad_s),
            "max_rad_s": list(self.max_rad_s),
            "threshold_rad_s": self.threshold_rad_s,
            "n_over_threshold": self.n_over_threshold,
            "first_divergence": None
            if div is None
            else {
                "tick": div.tick,
                "t": div.t,
                "rotor": div.rotor,
                "abs_dw_rad_s": div.abs_dw_rad_s,
                "input_group": div.input_group,
                "explained": div.explained,
            },
        }


def _w_cmd_with(result: ReplayResult, rep: ControllerReplay, group: InputGroup, k: int) -> Array:
    """Recomputed w_cmd at tick k with ``group`` held at tick k−1; (6,)."""
    if group == "reference":
        if result.reference is None:
            return np.asarray(rep.output.w_cmd[k])  # the reference model has no log input
        out = evaluate_log(result.inputs, rep.params, rep.model, held_reference(result.reference, k))
        return np.asarray(out.w_cmd[k])
    inputs = held_inputs(result.ticks, group, k)
    out = evaluate_log(inputs, rep.params, rep.model, result.reference)
    return np.asarray(out.w_cmd[k])


def attribute(result: ReplayResult, rep: ControllerReplay, k: int) -> dict[str, float]:
    """Share of the residual norm at tick k explained by holding each input group; group → [0, 1]."""
    if result.logged_w_cmd is None:
        raise ConfigError(f"{result.label}: no logged controller commands to compare with")
    logged = result.logged_w_cmd[k]
    base = float(np.linalg.norm(rep.output.w_cmd[k] - logged))
    scores: dict[str, float] = {}
    if k < 1 or base == 0.0:
        return {g: 0.0 for g in INPUT_GROUPS}
    for group in INPUT_GROUPS:
        held = float(np.linalg.norm(_w_cmd_with(result, rep, group, k) - logged))
        scores[group] = max(0.0, 1.0 - held / base)
    return scores


def residual_report(
    result: ReplayResult,
    controller: str | None = None,
    *,
    threshold_rad_s: float = DEFAULT_THRESHOLD_RAD_S,
) -> ResidualReport:
    """Residual statistics of ``controller`` (default: the flown one) against the logged w_cmd."""
    if not threshold_rad_s > 0:
        raise ConfigError(f"residual threshold must be positive, got {threshold_rad_s} rad/s")
    name = controller if controller is not None else result.flown
    if name is None:
        raise ConfigError(f"{result.label}: the log does not say which controller flew")
    if result.logged_w_cmd is None:
        raise ConfigError(f"{result.label}: no logged controller commands to compare with")
    rep = result.get(name)
    diff = rep.output.w_cmd - result.logged_w_cmd
    valid = np.all(np.isfinite(diff), axis=1)
    n = int(np.count_nonzero(valid))
    if n == 0:
        raise ConfigError(f"{result.label}: no tick has both a logged and a recomputed command")
    d = np.abs(diff[valid])
    rmse = tuple(float(x) for x in np.sqrt(np.mean(d * d, axis=0)))
    peak = tuple(float(x) for x in d.max(axis=0))
    over = np.flatnonzero(valid & np.any(np.abs(np.nan_to_num(diff)) > threshold_rad_s, axis=1))
    divergence = None
    if len(over):
        k = int(over[0])
        rotor = int(np.argmax(np.abs(diff[k])))
        scores = attribute(result, rep, k)
        best = max(INPUT_GROUPS, key=lambda g: scores[g])
        divergence = Divergence(
            tick=k,
            t=float(result.t[k]),
            rotor=rotor + 1,
            abs_dw_rad_s=float(abs(diff[k, rotor])),
            input_group=best if scores[best] >= MIN_EXPLAINED else None,
            explained=scores,
        )
    return ResidualReport(
        controller=name,
        n_ticks=n,
        rmse_rad_s=rmse,
        max_rad_s=peak,
        threshold_rad_s=threshold_rad_s,
        n_over_threshold=len(over),
        divergence=divergence,
    )
