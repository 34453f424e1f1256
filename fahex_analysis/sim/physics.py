"""Rigid-body and rotor dynamics of the true vehicle, batched over runs, integrated with RK4.

State per run: position p and velocity v (world), attitude q (w, x, y, z; body→world), body rate
ω, rotor speeds Ω. Forces: rotor thrust/torque with the *plant's* coefficients (not the
controllers' model), gravity, quadratic body drag against the relative wind, and an external
disturbance wrench (load, plate). The rotor command is held over a step; motors follow it with a
first-order lag. The quaternion is renormalised after every step.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from fahex_analysis.control.law import matvec, rotor_input
from fahex_analysis.quaternion import cross3, quat_multiply, quat_rotate, quat_rotate_inverse
from fahex_analysis.vehicle import G, PlantModel

Array = NDArray[np.float64]
E3 = np.array([0.0, 0.0, 1.0])


class RigidState(NamedTuple):
    """Batched true state: p, v (B, 3) world; q (B, 4); w (B, 3) body; rotor (B, 6) rad/s."""

    p: Array
    v: Array
    q: Array
    w: Array
    rotor: Array


class Forcing(NamedTuple):
    """Inputs held over one physics step."""

    w_cmd: Array  # (B, 6) commanded rotor speeds [rad/s], already within limits
    wind: Array  # (B, 3) world wind velocity [m/s]
    drag: Array  # (B, 3) body quadratic drag coefficients [N/(m/s)²]
    drag_arm: Array  # (B, 3) body point where the extra (plate) drag acts [m]; zeros = CoM
    plate_drag: Array  # (B, 3) extra drag acting at drag_arm [N/(m/s)²]
    force_world: Array  # (B, 3) external force [N], world
    force_arm: Array  # (B, 3) body point where force_world acts [m]


def external_wrench(state: RigidState, forcing: Forcing) -> tuple[Array, Array]:
    """Aerodynamic + external force and torque in body axes at the CoM [N, N·m]."""
    v_rel = quat_rotate_inverse(state.q, state.v - forcing.wind)
    drag = -forcing.drag * v_rel * np.abs(v_rel)
    plate = -forcing.plate_drag * v_rel * np.abs(v_rel)
    f_ext = quat_rotate_inverse(state.q, forcing.force_world)
    force = drag + plate + f_ext
    torque = cross3(forcing.drag_arm, plate) + cross3(forcing.force_arm, f_ext)
    return force, torque


class Dynamics:
    """The plant's equations of motion (constant matrices precomputed)."""

    def __init__(self, plant: PlantModel) -> None:
        self.plant = plant
        self.mass = plant.mass_kg
        self.inertia = np.diag(plant.inertia_kg_m2)
        self.inertia_inv = 1.0 / self.inertia
        self.f1_t = plant.f1.T.copy()  # (6, 3), row-vector layout for the compiled kernel
        self.f2_t = plant.f2.T.copy()
        self.tau = plant.motor_time_constant_s

    def specific_force(self, rotor: Array, f_ext_body: Array) -> Array:
        """What an ideal accelerometer at the CoM reads [m/s², body]: (F1 u + f_ext) / m."""
        return (matvec(self.plant.f1, rotor_input(rotor)) + f_ext_body) / self.mass

    def derivative(self, s: RigidState, forcing: Forcing) -> tuple[RigidState, Array]:
        """Time derivative of the state, and the specific force in body axes [m/s²]."""
        f_ext, tau_ext = external_wrench(s, forcing)
        specific_force = self.specific_force(s.rotor, f_ext)
        acc = quat_rotate(s.q, specific_force) - G * E3
        jw = self.inertia * s.w
        torque = matvec(self.plant.f2, rotor_input(s.rotor)) + tau_ext
        w_dot = (torque - cross3(s.w, jw)) * self.inertia_inv
        q_dot = 0.5 * quat_multiply(s.q, np.concatenate((np.zeros_like(s.w[:, :1]), s.w), -1))
        rotor_dot = (forcing.w_cmd - s.rotor) / self.tau
        return RigidState(s.v, acc, q_dot, w_dot, rotor_dot), specific_force

    def rk4_step(self, s: RigidState, forcing: Forcing, dt: float) -> RigidState:
        """One classical Runge-Kutta step of length dt [s]; quaternion renormalised."""

        def add(a: RigidState, k: RigidState, h: float) -> RigidState:
            return RigidState(*(x + h * dx for x, dx in zip(a, k, strict=True)))

        k1, _ = self.derivative(s, forcing)
        k2, _ = self.derivative(add(s, k1, 0.5 * dt), forcing)
        k3, _ = self.derivative(add(s, k2, 0.5 * dt), forcing)
        k4, _ = self.derivative(add(s, k3, dt), forcing)
        new = RigidState(
            *(
                x + (dt / 6.0) * (a + 2.0 * b + 2.0 * c + d)
                for x, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
            )
        )
        q = new.q / np.linalg.norm(new.q, axis=-1, keepdims=True)
        rotor = np.clip(new.rotor, self.plant.speed_min_rad_s, self.plant.speed_max_rad_s)
        return RigidState(new.p, new.v, q, new.w, rotor)

    def hover_rotor_speeds(self) -> Array:
        """Rotor speeds that hold the true vehicle level and still [rad/s]; (6,)."""
        f_b = np.vstack((self.plant.f1, self.plant.f2))
        u = np.linalg.solve(f_b, np.array([0.0, 0.0, self.mass * G, 0.0, 0.0, 0.0]))
        return np.sqrt(np.maximum(u, 0.0))
