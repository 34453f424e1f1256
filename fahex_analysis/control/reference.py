"""The shared reference model: setpoints → feasible (p, v, a) and (q, ω, ω̇) references.

Integrated once per controller tick with semi-implicit Euler. At tick k the model outputs its
current state plus the acceleration it applies over the coming tick (after the rate limits, so
the logged a_ref / ω̇_ref are exactly what moves the reference), then advances.
Initial state: at rest on the first setpoint. The step itself is the compiled per-sample kernel
``control/kernels.py::_reference_row`` (the one the controller tick runs).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.params import ReferenceParams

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


def _setpoint_rows(p_cmd: Array, q_cmd: Array, lead: tuple[int, ...]) -> Array:
    """Setpoints placed where the kernels' packed inputs hold them: (N, 38)."""
    from fahex_analysis.control import kernels

    inp = np.zeros((*lead, kernels.N_IN))
    inp[..., 25:28] = p_cmd
    inp[..., 28:32] = q_cmd
    return inp.reshape(-1, kernels.N_IN)


def _reference_vector(params: ReferenceParams, dt: float) -> Array:
    """The kernels' parameter vector with only the reference entries (and dt) set."""
    from fahex_analysis.control import kernels

    prm = np.zeros(kernels.N_PRM)
    prm[4:12] = (
        *(params.w_p, params.zeta_p, params.v_max, params.a_max),
        *(params.w_q, params.zeta_q, params.rate_max, params.accel_max),
    )
    prm[12] = dt
    return prm


def _split(out: Array, lead: tuple[int, ...]) -> Reference:
    o = out.reshape(*lead, 19)
    return Reference(
        o[..., 0:3], o[..., 3:6], o[..., 6:9], o[..., 9:13], o[..., 13:16], o[..., 16:19]
    )


def reference_step(
    state: ReferenceState, p_cmd: Array, q_cmd: Array, params: ReferenceParams, dt: float
) -> tuple[Reference, ReferenceState]:
    """One tick of the reference model; returns (outputs at this tick, next state).

    Computed by the compiled ``kernels.reference_rows`` (the controller tick uses the same
    per-sample kernel).
    """
    from fahex_analysis.control import kernels

    lead = np.broadcast_shapes(*(np.shape(a)[:-1] for a in (*state, p_cmd, q_cmd)))
    st = np.concatenate(
        [np.broadcast_to(a, (*lead, np.shape(a)[-1])) for a in state], axis=-1, dtype=np.float64
    ).reshape(-1, 13)
    out = np.empty((st.shape[0], kernels.N_REF))
    kernels.reference_rows(
        st, _setpoint_rows(p_cmd, q_cmd, lead), _reference_vector(params, dt), out
    )
    x = st.reshape(*lead, 13)
    nxt = ReferenceState(x[..., 0:3], x[..., 3:6], x[..., 6:10], x[..., 10:13])
    return _split(out, lead), nxt


def reference_series(p_cmd: Array, q_cmd: Array, params: ReferenceParams, dt: float) -> Reference:
    """Run the reference model over per-tick setpoints (T, 3) and (T, 4); outputs (T, ...)."""
    from fahex_analysis.control import kernels

    lead = np.broadcast_shapes(np.shape(p_cmd)[:-1], np.shape(q_cmd)[:-1])
    n = lead[0]
    start = reference_at_rest(np.asarray(p_cmd)[0], np.asarray(q_cmd)[0])
    st = np.concatenate(
        [np.broadcast_to(a, (*lead[1:], np.shape(a)[-1])) for a in start], axis=-1, dtype=np.float64
    ).reshape(-1, 13)
    inp = _setpoint_rows(p_cmd, q_cmd, lead).reshape(n, st.shape[0], kernels.N_IN)
    out = np.empty((n, st.shape[0], kernels.N_REF))
    kernels.reference_series_rows(st, inp, _reference_vector(params, dt), out)
    return _split(out, lead)
