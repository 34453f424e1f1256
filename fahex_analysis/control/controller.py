"""GEO and INDI as pure steps and as whole-log evaluations.

``controller_step(inputs, state, params, model)`` is what the simulator calls at every tick
(leading axis = runs in a batch); ``evaluate_log(inputs, params, model)`` computes the same
outputs over a whole log at once (leading axis = ticks): the algebra is vectorised over time and
INDI's filters run as linear recursions (``lfilter``). ``tests/test_controller_equivalence.py``
proves both give the same commands.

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
from fahex_analysis.control.law import (
    ModelArrays,
    allocate,
    geo_input,
    indi_input,
    measured_acceleration,
    pseudo_controls,
    rotor_input,
)
from fahex_analysis.control.params import ControllerParams
from fahex_analysis.control.reference import (
    Reference,
    ReferenceState,
    reference_at_rest,
    reference_series,
    reference_step,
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


def _feedback(inputs: ControllerInputs, params: ControllerParams) -> tuple[Array, Array, Array]:
    """(angular rate for the error controller, accelerometer, gyro) with the noise applied."""
    if not params.apply_injected_noise:
        return inputs.w, inputs.acc, inputs.gyro
    gyro_noise = inputs.noise[..., 3:]
    if params.kind == "indi":
        return inputs.w + gyro_noise, inputs.acc + inputs.noise[..., :3], inputs.gyro + gyro_noise
    return inputs.w + gyro_noise, inputs.acc, inputs.gyro


def initial_state(inputs: ControllerInputs, params: ControllerParams) -> ControllerState:
    """State before the first tick: reference at rest on the first setpoint, filters at rest on
    the first (noise-applied) samples. The replay applies the same rule."""
    filt = design_filter(params)
    _, acc, gyro = _feedback(inputs, params)
    return ControllerState(
        reference=reference_at_rest(inputs.p_cmd, inputs.q_cmd),
        acc_filter=filt.initial_state(acc),
        gyro_filter=filt.initial_state(gyro),
        esc_filter=filt.initial_state(inputs.w_meas),
    )


def controller_step(
    inputs: ControllerInputs,
    state: ControllerState | None,
    params: ControllerParams,
    model: ModelArrays,
    filt: DiscreteFilter | None = None,
) -> tuple[ControllerOutput, ControllerState]:
    """One controller tick: (inputs, state, params) → (outputs, new state).

    ``state=None`` starts the controller (see ``initial_state``). ``filt`` may be passed to avoid
    re-designing the filter every tick (it must equal ``design_filter(params)``).
    """
    if state is None:
        state = initial_state(inputs, params)
    if filt is None:
        filt = design_filter(params)
    ref, ref_next = reference_step(
        state.reference, inputs.p_cmd, inputs.q_cmd, params.reference, params.dt
    )
    w_fb, acc, gyro = _feedback(inputs, params)
    nu = pseudo_controls(inputs.p, inputs.v, inputs.q, w_fb, ref, params.gains)
    if params.kind == "geo":
        u = geo_input(inputs.q, w_fb, nu, model)
        zeros = np.zeros_like(u)
        w_cmd, saturated = allocate(u, model)
        new_state = ControllerState(ref_next, state.acc_filter, state.gyro_filter, state.esc_filter)
        return ControllerOutput(ref, nu, u, w_cmd, saturated, zeros, zeros), new_state

    acc_x = filt.step(state.acc_filter, acc)
    gyro_x = filt.step(state.gyro_filter, gyro)
    esc_x = filt.step(state.esc_filter, inputs.w_meas)
    u0 = rotor_input(esc_x[..., 0])
    p_ddot0 = measured_acceleration(inputs.q, acc_x[..., 0])
    w_dot0 = gyro_x[..., 1]
    u = indi_input(inputs.q, nu, u0, p_ddot0, w_dot0, model)
    w_cmd, saturated = allocate(u, model)
    y_dot0 = np.concatenate((p_ddot0, w_dot0), axis=-1)
    new_state = ControllerState(ref_next, acc_x, gyro_x, esc_x)
    return ControllerOutput(ref, nu, u, w_cmd, saturated, y_dot0, u0), new_state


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
    if reference is None:
        reference = reference_series(inputs.p_cmd, inputs.q_cmd, params.reference, params.dt)
    w_fb, acc, gyro = _feedback(inputs, params)
    nu = pseudo_controls(inputs.p, inputs.v, inputs.q, w_fb, reference, params.gains)
    if params.kind == "geo":
        u = geo_input(inputs.q, w_fb, nu, model)
        zeros = np.zeros_like(u)
        w_cmd, saturated = allocate(u, model)
        return ControllerOutput(reference, nu, u, w_cmd, saturated, zeros, zeros)

    filt = design_filter(params)
    acc_f, _ = filt.filter_series(acc)
    _, w_dot0 = filt.filter_series(gyro)
    w_f, _ = filt.filter_series(inputs.w_meas)
    u0 = rotor_input(w_f)
    p_ddot0 = measured_acceleration(inputs.q, acc_f)
    u = indi_input(inputs.q, nu, u0, p_ddot0, w_dot0, model)
    w_cmd, saturated = allocate(u, model)
    y_dot0 = np.concatenate((p_ddot0, w_dot0), axis=-1)
    return ControllerOutput(reference, nu, u, w_cmd, saturated, y_dot0, u0)
