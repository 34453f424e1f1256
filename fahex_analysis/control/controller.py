"""GEO and INDI as pure steps and as whole-log evaluations.

``controller_step(inputs, state, params, model)`` is what the simulator calls at every tick
(leading axis = runs in a batch); ``evaluate_log(inputs, params, model)`` computes the same
outputs over a whole log at once (leading axis = ticks): the algebra is vectorised over time and
INDI's filters run as linear recursions (``lfilter``). ``tests/test_controller_equivalence.py``
proves both give the same commands. Both run the same compiled per-sample law
(``control/kernels.py``): the simulator a tick of the whole batch per call, the replay all ticks
of a log in one call.

Injected noise (experiment 5) is part of the inputs, so a replay reproduces the flown command;
``params.apply_injected_noise = False`` recomputes it without. INDI gets the accelerometer noise
on its specific-force feedback and the gyro noise on its angular-rate feedback (error controller
and ω̇0); GEO gets the gyro noise on its angular-rate feedback only.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.filters import DiscreteFilter
from fahex_analysis.control.law import ModelArrays
from fahex_analysis.control.params import ControllerParams
from fahex_analysis.control.reference import (
    Reference,
    ReferenceState,
    reference_series,
)

Array = NDArray[np.float64]


class ControllerInputs(NamedTuple):
    """Inputs at a tick (or per tick): leading shape (...,) then the trailing size noted."""

    p: Array  # EKF position, world [m] (..., 3)
    v: Array  # EKF velocity, world [m/s] (..., 3)
    q: Array  # EKF attitude (w, x, y, z) (..., 4)
    w: Array  # EKF angular rate, body [rad/s] (..., 3)
    acc: Array  # IMU specific force, body [m/s²] (..., 3)
    gyro: Array  # IMU angular rate, body [rad/s] (..., 3)
    w_meas: Array  # ESC rotor speeds [rad/s] (..., 6)
    p_cmd: Array  # position setpoint, world [m] (..., 3)
    q_cmd: Array  # attitude setpoint (w, x, y, z) (..., 4)
    noise: Array  # injected feedback noise [accel xyz, gyro xyz] (..., 6)


class ControllerState(NamedTuple):
    """Controller memory between ticks: the reference model and INDI's filter states."""

    reference: ReferenceState
    acc_filter: Array  # (..., 3, 2)
    gyro_filter: Array  # (..., 3, 2)
    esc_filter: Array  # (..., 6, 2)


class ControllerOutput(NamedTuple):
    """Everything a tick produces (the ControllerState message of the logs)."""

    reference: Reference
    nu: Array  # (..., 6)
    u: Array  # unclipped w|w| (..., 6)
    w_cmd: Array  # rad/s after limits (..., 6)
    saturated: NDArray[np.bool_]  # (...,)
    y_dot0: Array  # INDI filtered [p̈0; ω̇0] (..., 6); zeros for GEO
    u0: Array  # INDI filtered measured input (..., 6); zeros for GEO


def design_filter(params: ControllerParams) -> DiscreteFilter:
    """INDI's filter discretised for the controller's own sample time."""
    return DiscreteFilter.design(params.filter.w_c, params.filter.zeta_c, params.dt)


def initial_state(inputs: ControllerInputs, params: ControllerParams) -> ControllerState:
    """State before the first tick: reference at rest on the first setpoint, filters at rest on
    the first (noise-applied) samples. The replay applies the same rule; the simulator calls the
    same kernel (``kernels.start_rows``) inside its compiled loop."""
    from fahex_analysis.control import kernels

    lead = _lead(tuple(inputs))
    st = np.empty((int(np.prod(lead, dtype=np.int64)), kernels.N_ST))
    kernels.start_rows(_pack(tuple(inputs), lead), control_vector(params), st)
    return unpack_state(st, lead)


def control_vector(params: ControllerParams, filt: DiscreteFilter | None = None) -> Array:
    """The parameters packed for the compiled kernels (``kernels.PRM`` layout); (23,)."""
    if filt is None:
        filt = design_filter(params)
    g, r = params.gains, params.reference
    return np.array(
        [
            g.k_p, g.k_v, g.k_q, g.k_w,
            r.w_p, r.zeta_p, r.v_max, r.a_max, r.w_q, r.zeta_q, r.rate_max, r.accel_max,
            params.dt, *filt.ad.ravel(), *filt.bd,
            params.model.speed_min_rad_s, params.model.speed_max_rad_s,
            1.0 if params.kind == "indi" else 0.0, 1.0 if params.apply_injected_noise else 0.0,
        ],
        dtype=np.float64,
    )  # fmt: skip


def model_rows(model: ModelArrays) -> tuple[Array, Array, Array]:
    """(mass (M,), inertia (M, 3, 3), F_B⁻¹ (M, 6, 6)) for the kernels; M = 1 or the batch."""
    return (
        np.ascontiguousarray(np.reshape(model.mass, -1), dtype=np.float64),
        np.ascontiguousarray(np.reshape(model.inertia, (-1, 3, 3)), dtype=np.float64),
        np.ascontiguousarray(np.reshape(model.f_b_inv, (-1, 6, 6)), dtype=np.float64),
    )


def _lead(arrays: tuple[Array, ...]) -> tuple[int, ...]:
    return np.broadcast_shapes(*(np.shape(a)[:-1] for a in arrays))


def _pack(arrays: tuple[Array, ...], lead: tuple[int, ...]) -> Array:
    """Arrays (..., k_i) broadcast to the leading shape and joined → (N, Σk) C-contiguous."""
    parts = [np.broadcast_to(a, (*lead, np.shape(a)[-1])) for a in arrays]
    return np.concatenate(parts, axis=-1, dtype=np.float64).reshape(
        -1, sum(np.shape(a)[-1] for a in arrays)
    )


def pack_state(state: ControllerState, lead: tuple[int, ...]) -> Array:
    """ControllerState → (N, 37) (``kernels.ST`` layout)."""
    n = len(lead)
    filters = tuple(np.reshape(f, (*np.shape(f)[:n], -1)) for f in state[1:])
    return _pack((*state.reference, *filters), lead)


def unpack_state(st: Array, lead: tuple[int, ...]) -> ControllerState:
    """(N, 37) → ControllerState with leading shape ``lead``."""
    x = st.reshape(*lead, 37)
    ref = ReferenceState(x[..., 0:3], x[..., 3:6], x[..., 6:10], x[..., 10:13])
    return ControllerState(
        ref,
        x[..., 13:19].reshape(*lead, 3, 2),
        x[..., 19:25].reshape(*lead, 3, 2),
        x[..., 25:37].reshape(*lead, 6, 2),
    )


def unpack_output(out: Array, lead: tuple[int, ...]) -> ControllerOutput:
    """(N, 50) (``kernels.OUT`` layout) → ControllerOutput with leading shape ``lead``."""
    o = out.reshape(*lead, 50)
    ref = Reference(
        o[..., 0:3], o[..., 3:6], o[..., 6:9], o[..., 9:13], o[..., 13:16], o[..., 16:19]
    )
    return ControllerOutput(
        ref, o[..., 19:25], o[..., 25:31], o[..., 31:37], o[..., 37] != 0.0,
        o[..., 38:44], o[..., 44:50],
    )  # fmt: skip


def controller_step(
    inputs: ControllerInputs,
    state: ControllerState | None,
    params: ControllerParams,
    model: ModelArrays,
    filt: DiscreteFilter | None = None,
) -> tuple[ControllerOutput, ControllerState]:
    """One controller tick: (inputs, state, params) → (outputs, new state).

    ``state=None`` starts the controller (see ``initial_state``). ``filt`` may be passed to avoid
    re-designing the filter every tick (it must equal ``design_filter(params)``). The tick is
    one call of the compiled ``kernels.control_rows`` (the simulator calls it on packed arrays).
    """
    from fahex_analysis.control import kernels

    if state is None:
        state = initial_state(inputs, params)
    lead = _lead(tuple(inputs))
    inp = _pack(tuple(inputs), lead)
    st = pack_state(state, lead)
    out = np.empty((inp.shape[0], kernels.N_OUT))
    kernels.control_rows(inp, st, out, control_vector(params, filt), *model_rows(model))
    return unpack_output(out, lead), unpack_state(st, lead)


def evaluate_log(
    inputs: ControllerInputs,
    params: ControllerParams,
    model: ModelArrays,
    reference: Reference | None = None,
) -> ControllerOutput:
    """The controller over a whole log at once; inputs have a leading tick axis (T, ...).

    ``reference`` is the logged reference per tick when available; otherwise the reference model
    is run over the setpoints (sequential: it has rate limits). Equal to stepping tick by tick from
    ``initial_state`` to round-off.
    """
    from fahex_analysis.control import kernels

    if reference is None:
        reference = reference_series(inputs.p_cmd, inputs.q_cmd, params.reference, params.dt)
    lead = _lead((*inputs, *reference))
    inp = _pack(tuple(inputs), lead)
    out = np.empty((inp.shape[0], kernels.N_OUT))
    out[:, : kernels.N_REF] = _pack(tuple(reference), lead)
    prm = control_vector(params)
    filt_rows = np.zeros((inp.shape[0], 12))
    if params.kind == "indi":
        fb = np.empty((inp.shape[0], 9))
        kernels.feedback_rows(inp, prm, fb)
        fb_t = fb.reshape(*lead, 9)
        filt = design_filter(params)
        acc_f, _ = filt.filter_series(fb_t[..., 3:6])
        _, w_dot0 = filt.filter_series(fb_t[..., 6:9])
        w_f, _ = filt.filter_series(np.broadcast_to(inputs.w_meas, (*lead, 6)))
        filt_rows = _pack((acc_f, w_dot0, w_f), lead)
    kernels.law_rows(inp, filt_rows, out, prm, *model_rows(model))
    return unpack_output(out, lead)
