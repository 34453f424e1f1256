"""Residuals of the flown controller's replay against its logged commands, and why they diverge.

Statistics: per-rotor RMSE and max |Δw| [rad/s] over the ticks with a logged command.
Divergence: the first tick k* where any |Δw| exceeds the threshold (default 1e-3 rad/s).
Attribution ("which input changed there"): each input group g (state, imu, esc, noise, and the
reference when it was logged, or the setpoints when the reference is regenerated from them by the
reference model; with a logged reference setpoints do not act) is a hypothesis "the log's g differs
from what the flight code saw, from tick k* on". The replay is linearised in g around the log by
finite differences on a short slice of ticks (warm-up first, so INDI's filters have forgotten the
slice start), for two shapes of the change: one sample (an impulse at k*) and a step from k*. The
unclipped input residual Δu over ``WINDOW_TICKS`` ticks from k* is fitted by least squares for each
hypothesis; the score is the share of |Δu|² it explains. INDI's filters give each group its own
time signature (gyro → derivative, accelerometer/ESC → value, state → that tick only), so a
one-group change is identified by its fit. Groups that fit equally well (within ``FIT_TIE``) are
told apart by how unusual the needed change is: the norm of δ in units of the group's typical
tick-to-tick change (robust std). A divergence no hypothesis explains to at least ``MIN_EXPLAINED``
(e.g. a parameter or model mismatch) is reported with ``input_group=None``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, TypedDict

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control import ControllerInputs, evaluate_log
from fahex_analysis.control.reference import Reference, ReferenceState, reference_step
from fahex_analysis.errors import ConfigError
from fahex_analysis.replay.engine import ControllerReplay, ReplayResult
from fahex_analysis.replay.inputs import InputGroup

Array = NDArray[np.float64]
DEFAULT_THRESHOLD_RAD_S = 1e-3
MIN_EXPLAINED = 0.9


@dataclass(frozen=True)
class Divergence:
    """The first tick where the replay leaves the logged command, and the input blamed."""

    tick: int  # index into the replay's ticks
    t: float  # tick time [s]
    rotor: int  # 1..6, the rotor with the largest |Δw| there
    abs_dw_rad_s: float  # that |Δw|
    input_group: InputGroup | None  # the group whose change explains it, None if none does
    change: Literal["impulse", "step"] | None  # one changed sample, or a change from k* on
    explained: dict[str, float]  # group → share of the residual its best fit explains


class DivergenceSummary(TypedDict):
    """``Divergence`` as JSON (summary.json, metrics.json ``replay``)."""

    tick: int
    t: float
    rotor: int
    abs_dw_rad_s: float
    input_group: InputGroup | None
    change: Literal["impulse", "step"] | None
    explained: dict[str, float]


class ResidualSummary(TypedDict):
    """``ResidualReport`` as JSON: what fahex-replay and the report store of a replay."""

    controller: str
    n_ticks: int
    rmse_rad_s: list[float]
    max_rad_s: list[float]
    threshold_rad_s: float
    n_over_threshold: int
    first_divergence: DivergenceSummary | None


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

    def summary(self) -> ResidualSummary:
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
                "change": div.change,
                "explained": div.explained,
            },
        }


_GROUP_FIELDS: dict[str, tuple[str, ...]] = {
    "state": ("p", "v", "q", "w"),
    "imu": ("acc", "gyro"),
    "esc": ("w_meas",),
    "noise": ("noise",),
    "reference": Reference._fields,
    "setpoint": ("p_cmd", "q_cmd"),
}
WINDOW_TICKS = 10
WARMUP_S = 0.2
FIT_TIE = 0.02
Mode = Literal["impulse", "step"]


@dataclass(frozen=True)
class _Slice:
    """Inputs and reference on ticks [lo, hi) of a replay."""

    inputs: ControllerInputs
    reference: Reference


def _group_matrix(sl: _Slice, group: str) -> Array:
    owner = sl.reference if group == "reference" else sl.inputs
    return np.concatenate([getattr(owner, f) for f in _GROUP_FIELDS[group]], axis=1)


def _with_group(sl: _Slice, group: str, matrix: Array) -> _Slice:
    parts: dict[str, Array] = {}
    col = 0
    owner = sl.reference if group == "reference" else sl.inputs
    for f in _GROUP_FIELDS[group]:
        width = getattr(owner, f).shape[1]
        parts[f] = matrix[:, col : col + width]
        col += width
    if group == "reference":
        return _Slice(sl.inputs, sl.reference._replace(**parts))
    return _Slice(sl.inputs._replace(**parts), sl.reference)


def _regenerated(sl: _Slice, rep: ControllerReplay, rel: int) -> _Slice:
    """The slice with its reference rerun by the reference model from tick ``rel`` on.

    The model's state at ``rel`` is its output there (p, v, q, ω of the reference), so the rerun
    continues the whole-log run exactly; setpoints act from that tick on.
    """
    ref = sl.reference
    state = ReferenceState(ref.p_ref[rel], ref.v_ref[rel], ref.q_ref[rel], ref.w_ref[rel])
    cols: list[list[Array]] = [[] for _ in Reference._fields]
    params, dt = rep.params.reference, rep.params.dt
    for k in range(rel, len(ref.p_ref)):  # the model is sequential; ≤ WINDOW_TICKS steps
        out, state = reference_step(state, sl.inputs.p_cmd[k], sl.inputs.q_cmd[k], params, dt)
        for col, value in zip(cols, out, strict=True):
            col.append(value)
    tail = Reference(*(np.stack(c) for c in cols))
    joined = Reference(*(np.concatenate((a[:rel], b)) for a, b in zip(ref, tail, strict=True)))
    return _Slice(sl.inputs, joined)


def _command(sl: _Slice, rep: ControllerReplay, use_u: bool) -> Array:
    """Recomputed u (linear in most inputs: the better space to fit in) or w_cmd; (T, 6)."""
    out = evaluate_log(sl.inputs, rep.params, rep.model, sl.reference)
    return np.asarray(out.u if use_u else out.w_cmd)


def _robust_step_std(values: Array, *, piecewise_constant: bool = False) -> Array:
    """Robust std of tick-to-tick changes per column (MAD × 1.4826), floored; (d,).

    ``piecewise_constant`` (setpoints, MAD 0): the median size of the actual changes instead,
    1 for a column that never changes — a setpoint change is a jump, not noise.
    """
    d = np.diff(values, axis=0)
    if len(d) == 0:
        return np.full(values.shape[1], 1e-9)
    mad = np.median(np.abs(d - np.median(d, axis=0)), axis=0) * 1.4826
    if piecewise_constant:
        for c in range(d.shape[1]):
            moved = np.abs(d[:, c])[np.abs(d[:, c]) > 1e-12]
            mad[c] = float(np.median(moved)) if len(moved) else 1.0
    return np.asarray(np.maximum(mad, 1e-9))


def attribute(
    result: ReplayResult, rep: ControllerReplay, k: int
) -> tuple[dict[str, float], str | None, Mode | None]:
    """Fit each group's change at tick k to the residual; (group → share explained, best, mode)."""
    use_u = result.logged_u is not None
    logged = result.logged_u if use_u else result.logged_w_cmd
    if logged is None:
        raise ConfigError(f"{result.label}: no logged controller commands to compare with")
    recomputed = rep.output.u if use_u else rep.output.w_cmd
    rate = rep.params.rate_hz
    lo = max(0, k - int(np.ceil(WARMUP_S * rate)))
    hi = min(len(result.t), k + WINDOW_TICKS)
    rel = k - lo
    reference = result.reference if result.reference is not None else rep.output.reference
    sl = _Slice(
        ControllerInputs(*(np.array(a[lo:hi]) for a in result.inputs)),
        Reference(*(np.array(a[lo:hi]) for a in reference)),
    )
    r = np.nan_to_num((recomputed[k:hi] - logged[k:hi]).reshape(-1))
    r_norm2 = float(r @ r)
    scores = {g: 0.0 for g in _GROUP_FIELDS}
    if r_norm2 == 0.0:
        return scores, None, None
    base_out = _command(sl, rep, use_u)
    whole = _Slice(result.inputs, reference)
    # A regenerated reference is not an input: its setpoints are. A logged one is, and then
    # the setpoints do not act at all.
    regenerated = result.reference is None
    groups = [g for g in _GROUP_FIELDS if g != ("reference" if regenerated else "setpoint")]
    candidates: list[tuple[float, float, str, Mode]] = []  # (explained, jump, group, mode)
    for group in groups:
        base = _group_matrix(sl, group)
        sigma = _robust_step_std(
            _group_matrix(whole, group), piecewise_constant=group == "setpoint"
        )
        for mode in ("impulse", "step"):
            cols = []
            for c in range(base.shape[1]):
                eps = 1e-6 * max(1.0, float(np.max(np.abs(base[:, c]))))
                pert = base.copy()
                if mode == "impulse":
                    pert[rel, c] += eps
                else:
                    pert[rel:, c] += eps
                changed = _with_group(sl, group, pert)
                if group == "setpoint":
                    changed = _regenerated(changed, rep, rel)
                out = _command(changed, rep, use_u)
                cols.append(((out - base_out)[rel:] / eps).reshape(-1))
            jac = np.stack(cols, axis=1)
            delta, *_ = np.linalg.lstsq(jac, r, rcond=None)
            fit = r - jac @ delta
            explained = max(0.0, 1.0 - float(fit @ fit) / r_norm2)
            jump = float(np.linalg.norm(delta / sigma))
            candidates.append((explained, jump, group, mode))
            scores[group] = max(scores[group], explained)
    best = max(c[0] for c in candidates)
    if best < MIN_EXPLAINED:
        return scores, None, None
    tied = [c for c in candidates if c[0] >= best - FIT_TIE]
    _, _, group, mode = min(tied, key=lambda c: c[1])
    return scores, group, mode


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
        scores, group, mode = attribute(result, rep, k)
        if k == 0:
            # Never in agreement: parameters or model differ, not one input at one tick.
            group, mode = None, None
        divergence = Divergence(
            tick=k,
            t=float(result.t[k]),
            rotor=rotor + 1,
            abs_dw_rad_s=float(abs(diff[k, rotor])),
            input_group=group,  # type: ignore[arg-type]
            change=mode,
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
