"""Free-rolling against locked wheels, against hand-derived expectations.

Wheel 1 (front-left, p_1 = (a, b), roller axis e_1 = (1, -1)/sqrt(2),
rolling direction n_1 = (1, 1)/sqrt(2)). With D_r = 0:

- lost (free-rolling): no torque, no damping, all contacts roll: the robot
  coasts at constant velocity and wheel 1 turns at H_1 v / r;
- locked while moving forward at u: the wheel stops, its contact slides
  along e_1 (s_1 = e_1 . c_1 = u / sqrt(2) > 0) under Coulomb friction
  -mu_k F_N e_1 until s_1 = 0, then rolls with H_1 v = 0;
- locked at rest and pushed gently by the other wheels: it rolls on the
  constraint H_1 v = 0, whose multiplier follows from the reduced
  roll-mode model M_m v_dot = A_m tau + lambda H_1^T / r.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from systems.model.faults import WheelFault
from systems.model.mecanum_model import MecanumModel
from systems.model.parameters import YoubotParameters
from systems.plant.actuators import WheelFaultInjector
from systems.plant.slip_plant import MecanumSlipPlant

P0 = dataclasses.replace(YoubotParameters(), wheel_damping_Nms=0.0)
MODEL = MecanumModel(P0)
A_, B_ = P0.half_wheelbase_m, P0.half_track_m
R_, RR = P0.wheel_radius_m, P0.roller_radius_m
MU_FN = P0.mu_static * P0.normal_force_N
E1 = np.array([1.0, -1.0]) / math.sqrt(2.0)
N1 = np.array([1.0, 1.0]) / math.sqrt(2.0)
H1 = np.array([1.0, -1.0, -(A_ + B_)])  # phi_dot_1 = H1 . v / r


def run(kind, torques, v0, duration, lock_time=0.0, log_period=1e-3):
    builder = DiagramBuilder()
    plant = builder.AddSystem(MecanumSlipPlant(P0))
    injector = builder.AddSystem(WheelFaultInjector([WheelFault(1, kind)], lock_time))
    source = builder.AddSystem(ConstantVectorSource(torques))
    builder.Connect(source.get_output_port(), injector.GetInputPort("torque_command"))
    builder.Connect(
        injector.GetOutputPort("torque_command"), plant.GetInputPort("applied_torque")
    )
    if injector.has_locks:
        builder.Connect(
            injector.GetOutputPort("wheel_locked"), plant.GetInputPort("wheel_locked")
        )
    logs = {
        name: LogVectorOutput(plant.GetOutputPort(name), builder, log_period)
        for name in ("body_velocity", "wheel_speeds", "contact_forces", "wheel_modes")
    }
    sim = Simulator(builder.Build())
    sim.get_mutable_integrator().set_target_accuracy(1e-8)
    context = sim.get_mutable_context()
    context.SetAccuracy(1e-8)
    plant.SetRollingVelocity(plant.GetMyMutableContextFromRoot(context), v0)
    sim.AdvanceTo(duration)
    out = {name: log.FindLog(context).data().T for name, log in logs.items()}
    out["time"] = logs["body_velocity"].FindLog(context).sample_times()
    return out


def sliding_acceleration(v):
    """Body acceleration with wheel 1 still and sliding (s_1 > 0) and the
    other wheels rolling, from Lagrange's equations in the coordinates v:
    q_dot = N' v with wheels 2-4 at H_i v / r, wheel 1 at 0, each roller at
    the speed that keeps t_i = 0 (docs/model.md), under the Coulomb force
    -mu_k F_N e_1 at p_1 and the body-frame Coriolis terms."""
    psi = np.deg2rad(P0.roller_angles_deg)
    p = np.array(P0.wheel_positions_m)
    H = np.array(
        [[1, -1, -(A_ + B_)], [1, 1, A_ + B_], [1, 1, -(A_ + B_)], [1, -1, A_ + B_]]
    )
    N = np.zeros((11, 3))
    N[:3] = np.eye(3)
    for i in range(4):
        wheel = H[i] / R_ if i > 0 else np.zeros(3)
        N[3 + i] = wheel
        n = np.array([-math.sin(psi[i]), math.cos(psi[i])])
        # n . c_i with c_i = (ux - w p_iy, uy + w p_ix)
        n_dot_c = np.array([n[0], n[1], -n[0] * p[i, 1] + n[1] * p[i, 0]])
        N[7 + i] = -(n_dot_c + R_ * math.sin(psi[i]) * wheel) / RR
    m = P0.total_mass_kg
    M = np.diag(
        [m, m, P0.yaw_inertia_kgm2]
        + [P0.wheel_inertia_kgm2] * 4
        + [P0.roller_inertia_kgm2] * 4
    )
    coriolis = np.array([m * v[2] * v[1], -m * v[2] * v[0], 0.0])
    # The friction force -mu F_N e_1 at p_1: its generalized force on v.
    F = -MU_FN * E1
    friction = np.array([F[0], F[1], A_ * F[1] - B_ * F[0]])
    return np.linalg.solve(N.T @ M @ N, coriolis + friction)


def test_a_free_rolling_wheel_lets_the_robot_coast():
    v0 = np.array([0.3, 0.0, 0.0])
    out = run("loss", np.zeros(4), v0, 1.0)
    np.testing.assert_allclose(
        out["body_velocity"], np.tile(v0, (len(out["time"]), 1)), atol=1e-9
    )
    np.testing.assert_allclose(out["wheel_speeds"][:, 0], 0.3 / R_, rtol=1e-9)
    assert np.all(out["wheel_modes"] == 0)


def test_a_wheel_that_locks_while_moving_slides_then_rolls_on_its_constraint():
    v0 = np.array([0.3, 0.0, 0.0])
    t_lock = 0.05
    out = run("locked", np.zeros(4), v0, 1.5, lock_time=t_lock)
    t, v = out["time"], out["body_velocity"]
    after = t > t_lock + 1e-6
    # The rotor seizes: wheel 1 stops, the body keeps its velocity (the
    # impulse only stops the wheel and spins its rollers up).
    assert np.abs(out["wheel_speeds"][after, 0]).max() < 1e-12
    k = np.argmax(after)
    np.testing.assert_allclose(v[k], v0, atol=2e-3)  # one 1 ms log step later
    # Sliding along +e_1 (s_1 = 0.3 / sqrt 2 > 0) under -mu_k F_N.
    assert out["wheel_modes"][k, 0] == 1
    np.testing.assert_allclose(out["contact_forces"][k, 0], -MU_FN, rtol=1e-3)
    np.testing.assert_array_equal(out["wheel_modes"][k, 1:], 0)
    # The body's deceleration, against Lagrange's equations.
    a_plant = (v[k + 5] - v[k]) / (t[k + 5] - t[k])
    a_hand = sliding_acceleration(v[k + 2])
    np.testing.assert_allclose(a_plant, a_hand, rtol=2e-2, atol=1e-3)
    # Then the contact grips: every wheel rolls, H_1 v = 0 (wheel 1 still).
    assert np.all(out["wheel_modes"][-1] == 0)
    assert abs(H1 @ v[-1]) < 1e-6
    # The slide took (u / sqrt 2) / |ds_1/dt|, about the hand estimate.
    slide = t[(out["wheel_modes"][:, 0] != 0)]
    s_rate = E1 @ a_hand[:2] + (A_ * E1[1] - B_ * E1[0]) * a_hand[2]
    assert slide[-1] - slide[0] == pytest.approx(
        0.3 / math.sqrt(2) / abs(s_rate), rel=0.1
    )


def test_a_locked_wheel_pushed_gently_rolls_on_its_constraint():
    tau = np.array([0.0, 0.3, 0.3, 0.3])
    out = run("locked", tau, np.zeros(3), 0.2)
    assert np.all(out["wheel_modes"] == 0)
    assert np.abs(out["wheel_speeds"][:, 0]).max() < 1e-12
    v = out["body_velocity"]
    # Hand: M_m v_dot = A_m tau + lambda h with h = H_1 / r and h . v_dot = 0.
    h = H1 / R_
    Minv = np.linalg.inv(MODEL.M_m)
    Q = MODEL.A_m @ tau
    lam = -(h @ Minv @ Q) / (h @ Minv @ h)
    a_hand = Minv @ (Q + lam * h)
    t = out["time"]
    a_plant = (v[20] - v[0]) / (t[20] - t[0])  # 20 ms from rest
    np.testing.assert_allclose(a_plant, a_hand, rtol=1e-2, atol=1e-4)
    # Only translation along n_1 and turns about the wheel's contact point
    # keep wheel 1 still.
    np.testing.assert_allclose(v @ H1, 0.0, atol=1e-9)
    assert a_hand @ H1 == pytest.approx(0.0, abs=1e-12)
