"""The control law: error controller → ν, GEO and INDI inversions, allocation with limits.

What flies (simulator) and what replays (``controller.evaluate_log``) is the compiled law of
``control/kernels.py``. The numpy functions here are its readable reference formulation, kept
independent of the kernels on purpose: ``tests/test_sim_speed_paths.py`` and
``tests/test_controllers.py`` check the kernels against them (wrapping the kernels here would make
those checks compare the kernels with themselves). ``ModelArrays`` is shared by both.
Conventions (docs/conventions.md): world z up, body x fwd / y left / z up, q = (w, x, y, z) with
R(q) body→world, errors are desired minus current, body-frame attitude error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.params import Gains
from fahex_analysis.control.reference import Reference
from fahex_analysis.quaternion import (
    cross3,
    matrix_from_quaternion,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_rotate_inverse,
)
from fahex_analysis.vehicle import ControlModel, G

Array = NDArray[np.float64]
E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ModelArrays:
    """A controller model as arrays ready for the hot loop (optionally one per batch row)."""

    mass: Array  # () or (B, 1)
    inertia: Array  # (3, 3) or (B, 3, 3)
    f_b: Array  # (6, 6) or (B, 6, 6)
    f_b_inv: Array  # (6, 6) or (B, 6, 6)
    speed_min: float
    speed_max: float

    @classmethod
    def from_model(cls, model: ControlModel) -> ModelArrays:
        """Arrays of one model (shared by every row)."""
        f_b = model.f_b
        return cls(
            mass=np.asarray(model.mass_kg),
            inertia=model.inertia_kg_m2,
            f_b=f_b,
            f_b_inv=np.asarray(np.linalg.inv(f_b), dtype=np.float64),
            speed_min=model.speed_min_rad_s,
            speed_max=model.speed_max_rad_s,
        )

    @classmethod
    def stack(cls, models: list[ControlModel]) -> ModelArrays:
        """Arrays of one model per batch row (e.g. runs with different c_f scaling)."""
        f_b = np.stack([m.f_b for m in models])
        return cls(
            mass=np.array([[m.mass_kg] for m in models]),
            inertia=np.stack([m.inertia_kg_m2 for m in models]),
            f_b=f_b,
            f_b_inv=np.asarray(np.linalg.inv(f_b), dtype=np.float64),
            speed_min=models[0].speed_min_rad_s,
            speed_max=models[0].speed_max_rad_s,
        )


def matvec(m: Array, x: Array) -> Array:
    """m @ x over the last axes, broadcasting; (..., r, c) × (..., c) → (..., r).

    ``np.einsum`` rather than ``np.matmul``: BLAS picks kernels by batch size, so matmul's last
    bits would depend on how many runs share a simulator batch (tests/test_sim.py checks that a
    run does not depend on its batch); einsum's loop is the same for every row, and over a whole
    log it is ~6× faster than a broadcast product-and-sum.
    """
    return np.einsum("...ij,...j->...i", m, x)


def attitude_error(q: Array, q_ref: Array) -> Array:
    """e_R = 2 vec(q⁻¹ ⊗ q_ref), shortest rotation, body frame [rad]; (..., 3)."""
    e_q = quat_multiply(quat_conjugate(q), q_ref)
    sign = np.where(e_q[..., :1] < 0.0, -1.0, 1.0)
    return 2.0 * sign * e_q[..., 1:]


def pseudo_controls(p: Array, v: Array, q: Array, w: Array, ref: Reference, gains: Gains) -> Array:
    """ν = [ν_p (world, m/s²); ν_att (body, rad/s²)]; (..., 6)."""
    nu_p = ref.a_ref + gains.k_p * (ref.p_ref - p) + gains.k_v * (ref.v_ref - v)
    e_q = quat_multiply(quat_conjugate(q), ref.q_ref)
    sign = np.where(e_q[..., :1] < 0.0, -1.0, 1.0)
    e_r = 2.0 * sign * e_q[..., 1:]
    # R(q)ᵀ R(q_ref) = R(q⁻¹ ⊗ q_ref): the reference's rates seen in the current body frame.
    rel = matrix_from_quaternion(e_q)
    w_ref_body = matvec(rel, ref.w_ref)
    dw_ref_body = matvec(rel, ref.dw_ref)
    nu_att = gains.k_q * e_r + gains.k_w * (w_ref_body - w) + dw_ref_body
    return np.concatenate((nu_p, nu_att), axis=-1)


def geo_input(q: Array, w: Array, nu: Array, model: ModelArrays) -> Array:
    """GEO: u = F_B⁻¹ [Rᵀ m (ν_p + g e3); J ν_att + ω × J ω]; (..., 6)."""
    force = model.mass * quat_rotate_inverse(q, nu[..., :3] + G * E3)
    jw = matvec(model.inertia, w)
    torque = matvec(model.inertia, nu[..., 3:]) + cross3(w, jw)
    return matvec(model.f_b_inv, np.concatenate((force, torque), axis=-1))


def indi_input(
    q: Array, nu: Array, u0: Array, p_ddot0: Array, w_dot0: Array, model: ModelArrays
) -> Array:
    """INDI: u = u0 + F_B⁻¹ [Rᵀ m (ν_p − p̈0); J (ν_att − ω̇0)]; (..., 6)."""
    force = model.mass * quat_rotate_inverse(q, nu[..., :3] - p_ddot0)
    torque = matvec(model.inertia, nu[..., 3:] - w_dot0)
    return u0 + matvec(model.f_b_inv, np.concatenate((force, torque), axis=-1))


def measured_acceleration(q: Array, specific_force_body: Array) -> Array:
    """p̈0 = R(q) a_f − g e3 (world, m/s²) from filtered specific force."""
    return quat_rotate(q, specific_force_body) - G * E3


def allocate(u: Array, model: ModelArrays) -> tuple[Array, NDArray[np.bool_]]:
    """w_cmd = sign(u)√|u| clipped to the speed limits [rad/s], and whether any rotor saturated."""
    w = np.sign(u) * np.sqrt(np.abs(u))
    w_cmd = np.clip(w, model.speed_min, model.speed_max)
    saturated = np.any(w_cmd != w, axis=-1)
    return w_cmd, saturated


def rotor_input(speed: Array) -> Array:
    """u = w|w| from rotor speeds [rad/s]."""
    return speed * np.abs(speed)
