"""The shortest stop the floor allows: how fast a base moving at a body
velocity can shed its linear speed with the wheels it can still brake.

Each braking wheel's contact force acts along its roller axis e_i (the
rollers spin freely, docs/model.md), at most mu F_N in magnitude (the
wheel torque that gives it, mu F_N r cos(psi), 1.32 N m with the default
youBot, is far inside the motors' braking range, the current limit of 5 N m:
the floor, not the motors, is the limit). A lost wheel (no torque) gives
no force. The largest deceleration along the motion, with no force across
it and the yaw moment free, is a linear program over the wheel forces:

    max  F . (-u)   s.t.  F . u_perp = 0,  |f_i| <= mu F_N,
    F = sum_i f_i e_i  (i braking),

u the unit direction of (ux, uy). The mass it decelerates is the total
mass plus the wheels' spin inertia reflected to that direction
(sum_i I_w (d phi_i / d s)^2 over all four wheels, they all roll).
`min_stopping_time_s` = m_eff |v| / F_max: a lower bound for any brake
that keeps the wheels within the floor's grip (the direction held, the
small rotation during the stop neglected). Used to check the driver's
safe state (`systems.bridge.converters.CommandReceiver`).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from systems.model.mecanum_model import MecanumModel


def max_braking_force_N(model: MecanumModel, direction, braking) -> float:
    """The largest force [N] against unit body-frame `direction` (2) that
    the wheels `braking` (0-based indices) can give with no force across it."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    perp = np.array([-u[1], u[0]])
    axes = model.roller_axes[list(braking)]
    limit = model.stick_force_limit
    result = linprog(
        c=axes @ u,  # minimise F . u = maximise F . (-u)
        A_eq=(axes @ perp)[None, :],
        b_eq=[0.0],
        bounds=[(-limit, limit)] * len(braking),
        method="highs",
    )
    if not result.success:
        raise RuntimeError(f"max_braking_force_N: {result.message}")
    return float(-result.fun)


def effective_mass_kg(model: MecanumModel, direction) -> float:
    """Total mass plus the four wheels' spin inertia reflected to a motion
    along unit body-frame `direction`."""
    u = np.asarray(direction, dtype=float)
    u = u / np.linalg.norm(u)
    wheel_rates = model.wheel_speeds_from_body_velocity([u[0], u[1], 0.0])
    p = model.params
    return float(p.total_mass_kg + p.wheel_inertia_kgm2 * np.sum(wheel_rates**2))


def min_stopping_time_s(model: MecanumModel, body_velocity, braking) -> float:
    """The shortest time [s] in which wheels `braking` (0-based) can bring
    the linear speed of `body_velocity` (ux, uy[, w]) to zero (see the
    module doc)."""
    v = np.asarray(body_velocity, dtype=float)[:2]
    speed = float(np.linalg.norm(v))
    if speed == 0.0:
        return 0.0
    force = max_braking_force_N(model, v / speed, braking)
    return effective_mass_kg(model, v / speed) * speed / force
