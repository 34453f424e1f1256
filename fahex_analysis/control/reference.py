"""The shared reference model: setpoints → feasible (p, v, a) and (q, ω, ω̇) references.

Integrated once per controller tick with semi-implicit Euler. At tick k the model outputs its
current state plus the acceleration it applies over the coming tick (after the rate limits, so
the logged a_ref / ω̇_ref are exactly what moves the reference), then advances.
Initial state: at rest on the first setpoint.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.params import ReferenceParams
from fahex_analysis.quaternion import quat_conjugate, quat_exp, quat_log, quat_multiply

Array = NDArray[np.float64]


class ReferenceState(NamedTuple):
    """Reference-model state; each (..., 3) except q_ref (..., 4)."""

    p_ref: Array
    v_ref: Array
    q_ref: Array
    w_ref: Array


class Reference(NamedTuple):
    """Reference-model outputs at a tick (world p/v/a; body ω, ω̇ of the reference frame)."""

    p_ref: Array
    v_ref: Array
    a_ref: Array
    q_ref: Array
    w_ref: Array
    dw_ref: Array


def reference_at_rest(p_cmd: Array, q_cmd: Array) -> ReferenceState:
    """The reference at rest on a setpoint."""
    q = np.where(q_cmd[..., :1] < 0.0, -q_cmd, q_cmd)
    return ReferenceState(
        p_ref=np.array(p_cmd, dtype=float),
        v_ref=np.zeros_like(p_cmd, dtype=float),
        q_ref=np.array(q, dtype=float),
        w_ref=np.zeros((*np.shape(q_cmd)[:-1], 3)),
    )


def _clip_norm(x: Array, limit: float) -> Array:
    norm = np.linalg.norm(x, axis=-1, keepdims=True)
    return x * np.minimum(1.0, limit / np.maximum(norm, 1e-300))


def reference_step(
    state: ReferenceState, p_cmd: Array, q_cmd: Array, params: ReferenceParams, dt: float
) -> tuple[Reference, ReferenceState]:
    """One tick of the reference model; returns (outputs at this tick, next state)."""
    # Position, per axis: second order with velocity and acceleration limits.
    a = params.w_p**2 * (p_cmd - state.p_ref) - 2.0 * params.zeta_p * params.w_p * state.v_ref
    a = np.clip(a, -params.a_max, params.a_max)
    v_next = np.clip(state.v_ref + a * dt, -params.v_max, params.v_max)
    a_eff = (v_next - state.v_ref) / dt
    p_next = state.p_ref + v_next * dt

    # Attitude: rotation vector to the setpoint in the reference's body frame.
    r = quat_log(quat_multiply(quat_conjugate(state.q_ref), q_cmd))
    dw = params.w_q**2 * r - 2.0 * params.zeta_q * params.w_q * state.w_ref
    dw = _clip_norm(dw, params.accel_max)
    w_next = _clip_norm(state.w_ref + dw * dt, params.rate_max)
    dw_eff = (w_next - state.w_ref) / dt
    q_next = quat_multiply(state.q_ref, quat_exp(w_next * dt))
    q_next = q_next / np.linalg.norm(q_next, axis=-1, keepdims=True)

    out = Reference(state.p_ref, state.v_ref, a_eff, state.q_ref, state.w_ref, dw_eff)
    return out, ReferenceState(p_next, v_next, q_next, w_next)


def reference_series(p_cmd: Array, q_cmd: Array, params: ReferenceParams, dt: float) -> Reference:
    """Run the reference model over per-tick setpoints (T, 3) and (T, 4); outputs (T, ...)."""
    n = len(p_cmd)
    state = reference_at_rest(p_cmd[0], q_cmd[0])
    cols: list[list[Array]] = [[] for _ in range(6)]
    for k in range(n):
        out, state = reference_step(state, p_cmd[k], q_cmd[k], params, dt)
        for col, value in zip(cols, out, strict=True):
            col.append(value)
    return Reference(*(np.stack(c) for c in cols))
