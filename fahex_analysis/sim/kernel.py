"""Compiled RK4 step of the plant (numba): the same equations as ``physics.Dynamics``.

The 1 kHz physics loop is the simulator's hot spot; in numpy each derivative costs dozens of
small-array calls (~0.3 ms), compiled it is ~1 µs per run. ``tests/test_sim_physics.py`` checks
this kernel against the numpy reference implementation to round-off.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from fahex_analysis.sim.physics import Dynamics, Forcing, RigidState

Array = NDArray[np.float64]
_G = 9.81


@numba.njit(cache=True, fastmath=False)
def _deriv(
    x: Array, w_cmd: Array, wind: Array, drag: Array, plate_arm: Array, plate: Array,
    force_world: Array, force_arm: Array, mass: float, inertia: Array, f1t: Array, f2t: Array,
    tau: float, out: Array, sf: Array,
) -> None:  # fmt: skip
    # x = [p(3), v(3), q(4), w(3), rotor(6)]
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # R(q) (body→world)
    r00 = 1 - 2 * (qy * qy + qz * qz)
    r01 = 2 * (qx * qy - qw * qz)
    r02 = 2 * (qx * qz + qw * qy)
    r10 = 2 * (qx * qy + qw * qz)
    r11 = 1 - 2 * (qx * qx + qz * qz)
    r12 = 2 * (qy * qz - qw * qx)
    r20 = 2 * (qx * qz - qw * qy)
    r21 = 2 * (qy * qz + qw * qx)
    r22 = 1 - 2 * (qx * qx + qy * qy)
    # relative air velocity and external force in body axes (Rᵀ)
    dvx, dvy, dvz = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]
    vb0 = r00 * dvx + r10 * dvy + r20 * dvz
    vb1 = r01 * dvx + r11 * dvy + r21 * dvz
    vb2 = r02 * dvx + r12 * dvy + r22 * dvz
    fe0 = r00 * force_world[0] + r10 * force_world[1] + r20 * force_world[2]
    fe1 = r01 * force_world[0] + r11 * force_world[1] + r21 * force_world[2]
    fe2 = r02 * force_world[0] + r12 * force_world[1] + r22 * force_world[2]
    pl0 = -plate[0] * vb0 * abs(vb0)
    pl1 = -plate[1] * vb1 * abs(vb1)
    pl2 = -plate[2] * vb2 * abs(vb2)
    f0 = -drag[0] * vb0 * abs(vb0) + pl0 + fe0
    f1 = -drag[1] * vb1 * abs(vb1) + pl1 + fe1
    f2 = -drag[2] * vb2 * abs(vb2) + pl2 + fe2
    t0 = plate_arm[1] * pl2 - plate_arm[2] * pl1 + force_arm[1] * fe2 - force_arm[2] * fe1
    t1 = plate_arm[2] * pl0 - plate_arm[0] * pl2 + force_arm[2] * fe0 - force_arm[0] * fe2
    t2 = plate_arm[0] * pl1 - plate_arm[1] * pl0 + force_arm[0] * fe1 - force_arm[1] * fe0
    for i in range(6):
        om = x[13 + i]
        u = om * abs(om)
        f0 += f1t[i, 0] * u
        f1 += f1t[i, 1] * u
        f2 += f1t[i, 2] * u
        t0 += f2t[i, 0] * u
        t1 += f2t[i, 1] * u
        t2 += f2t[i, 2] * u
        out[13 + i] = (w_cmd[i] - om) / tau
    sf[0] = f0 / mass
    sf[1] = f1 / mass
    sf[2] = f2 / mass
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3] = r00 * sf[0] + r01 * sf[1] + r02 * sf[2]
    out[4] = r10 * sf[0] + r11 * sf[1] + r12 * sf[2]
    out[5] = r20 * sf[0] + r21 * sf[1] + r22 * sf[2] - _G
    wx, wy, wz = x[10], x[11], x[12]
    jx, jy, jz = inertia[0] * wx, inertia[1] * wy, inertia[2] * wz
    out[10] = (t0 - (wy * jz - wz * jy)) / inertia[0]
    out[11] = (t1 - (wz * jx - wx * jz)) / inertia[1]
    out[12] = (t2 - (wx * jy - wy * jx)) / inertia[2]
    # q̇ = ½ q ⊗ (0, ω)
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)


@numba.njit(cache=True, fastmath=False)
def rk4_batch(
    xs: Array, w_cmd: Array, wind: Array, drag: Array, plate_arm: Array, plate: Array,
    force_world: Array, force_arm: Array, mass: float, inertia: Array, f1t: Array, f2t: Array,
    tau: float, w_min: float, w_max: float, dt: float,
) -> None:  # fmt: skip
    """Advance every row of xs (B, 19) by one RK4 step in place."""
    n = xs.shape[1]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    sf = np.empty(3)
    for b in range(xs.shape[0]):
        x = xs[b]
        args = (w_cmd[b], wind[b], drag[b], plate_arm[b], plate[b], force_world[b], force_arm[b])
        _deriv(x, *args, mass, inertia, f1t, f2t, tau, k1, sf)
        for j in range(n):
            tmp[j] = x[j] + 0.5 * dt * k1[j]
        _deriv(tmp, *args, mass, inertia, f1t, f2t, tau, k2, sf)
        for j in range(n):
            tmp[j] = x[j] + 0.5 * dt * k2[j]
        _deriv(tmp, *args, mass, inertia, f1t, f2t, tau, k3, sf)
        for j in range(n):
            tmp[j] = x[j] + dt * k3[j]
        _deriv(tmp, *args, mass, inertia, f1t, f2t, tau, k4, sf)
        for j in range(n):
            x[j] = x[j] + (dt / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        norm = np.sqrt(x[6] ** 2 + x[7] ** 2 + x[8] ** 2 + x[9] ** 2)
        for j in range(6, 10):
            x[j] /= norm
        for j in range(13, 19):
            x[j] = min(max(x[j], w_min), w_max)


def pack(state: RigidState) -> Array:
    """RigidState → (B, 19) array [p, v, q, w, rotor]."""
    return np.ascontiguousarray(np.concatenate(state, axis=-1))


def unpack(xs: Array) -> RigidState:
    """(B, 19) array → RigidState (views)."""
    return RigidState(xs[:, 0:3], xs[:, 3:6], xs[:, 6:10], xs[:, 10:13], xs[:, 13:19])


def step_compiled(dyn: Dynamics, xs: Array, forcing: Forcing, dt: float) -> None:
    """One RK4 step of all rows of xs in place, with the plant of ``dyn``."""
    b = xs.shape[0]

    def rows(a: Array) -> Array:
        if a.ndim == 2 and a.shape[0] == b and a.flags.c_contiguous and a.dtype == np.float64:
            return a
        return np.ascontiguousarray(np.broadcast_to(a, (b, a.shape[-1])), dtype=np.float64)

    rk4_batch(
        xs, rows(forcing.w_cmd), rows(forcing.wind), rows(forcing.drag), rows(forcing.drag_arm),
        rows(forcing.plate_drag), rows(forcing.force_world), rows(forcing.force_arm),
        dyn.mass, np.ascontiguousarray(dyn.inertia), dyn.f1_t, dyn.f2_t, dyn.tau,
        dyn.plant.speed_min_rad_s, dyn.plant.speed_max_rad_s, dt,
    )  # fmt: skip
