"""The hybrid slip plant against analytic expectations.

Every simulated run in this file also passes through `check_friction_bound`:
|F_i| <= mu_s F_N (1 + 1e-6) at every logged sample.
"""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.plant_diagram import simulate_plant
from diagrams.profiles import (
    FORWARD,
    STRAFE_LEFT,
    TURN_LEFT,
    slip_demo_profile,
    torque_profile,
)
from systems.model.angles import rotation_body_to_world
from systems.model.mecanum_model import MecanumModel
from systems.model.parameters import YoubotParameters
from systems.plant.slip_plant import MecanumSlipPlant, ZenoError, add_state_selector

P = YoubotParameters()
P0 = dataclasses.replace(P, wheel_damping_Nms=0.0)  # the thesis: no D_r
MU_FN = P.mu_static * P.normal_force_N


def check_friction_bound(run):
    f = run["contact_forces"]
    ratio = np.hypot(f[:, ::2], f[:, 1::2]) / MU_FN
    assert ratio.max() <= 1 + 1e-6, ratio.max()
    return ratio


def ramp(direction, peak, duration):
    return torque_profile([0.0, duration], [0 * direction, peak * direction])


def slip_onset_time(run):
    """Time of the switch to slipping: the simulator logs the state where the
    witness triggered (still rolling), then the step after the event."""
    slipping = np.any(run["wheel_modes"] != 0, axis=1)
    assert slipping.any(), "no wheel ever slipped"
    return run.time[np.argmax(slipping) - 1]


def test_no_slip_kinematics_under_random_smooth_torques(rng):
    # Sums of sines small enough to keep every wheel rolling.
    t = np.linspace(0.0, 6.0, 121)
    freqs = rng.uniform(0.2, 1.5, size=(3, 4))
    phases = rng.uniform(0, 2 * np.pi, size=(3, 4))
    torques = sum(
        0.15 * np.sin(2 * np.pi * f * t[:, None] + ph) for f, ph in zip(freqs, phases)
    )
    run = simulate_plant(
        torque_profile(t, torques),
        6.0,
        P,
        initial_body_velocity=(0.1, -0.05, 0.2),
        initial_pose=(0.3, -0.2, 0.5),
        log_period=1e-3,
    )
    check_friction_bound(run)
    assert np.all(run["wheel_modes"] == 0)
    assert run.mode_switches == 0
    J_V = MecanumModel(P).J_V
    v = run["body_velocity"]
    phi_dot = run["wheel_speeds"]
    assert np.abs(v - phi_dot @ J_V.T).max() < 1e-9
    # The pose is the integral of J_I(theta) J_V phi_dot (trapezoid on the
    # 1 ms log; theta from the same integral).
    pose = np.empty_like(run["pose"])
    pose[0] = run["pose"][0]
    for k in range(1, len(run.time)):
        dt = run.time[k] - run.time[k - 1]
        theta_mid = pose[k - 1, 2] + 0.5 * dt * (J_V @ phi_dot[k - 1])[2]
        rate = 0.5 * (J_V @ phi_dot[k - 1] + J_V @ phi_dot[k])
        pose[k] = pose[k - 1] + dt * rotation_body_to_world(theta_mid) @ rate
    assert np.abs(pose - run["pose"]).max() < 1e-5


def test_unit_torques_from_rest():
    # MODEL.md: 2.8366 m/s^2 forward, f_e = 25.476 N per wheel, nothing else.
    run = simulate_plant(
        torque_profile([0, 0.2], [FORWARD, FORWARD]), 0.2, P0, log_period=0.01
    )
    check_friction_bound(run)
    assert np.all(run["wheel_modes"] == 0)
    v = run["body_velocity"]
    np.testing.assert_allclose(v[:, 0], 2.8366 * run.time, atol=1e-4)
    assert np.abs(v[:, 1:]).max() < 1e-12
    np.testing.assert_allclose(run["contact_forces"][:, ::2], 25.476, atol=1e-3)
    np.testing.assert_allclose(run["pose"][:, 1:], 0.0, atol=1e-12)


def closed_form_slip_torque(params):
    """Equal torques tau on every wheel, all rolling, D_r = 0:
    M_eff a = 4 tau / r, f_e = (tau - I_w a / r) / (r cos 45)."""
    r, i_w = params.wheel_radius_m, params.wheel_inertia_kgm2
    m_eff = params.total_mass_kg + 4 * i_w / r**2
    per_tau = (1 - 4 * i_w / (r**2 * m_eff)) / (r * math.cos(math.pi / 4))
    return params.mu_static * params.normal_force_N / per_tau


def test_equal_torques_start_to_slip_at_the_traction_limit():
    tau_star = closed_form_slip_torque(P0)
    assert tau_star == pytest.approx(1.467, rel=1e-3)
    run = simulate_plant(ramp(FORWARD, 2.0, 2.0), 2.0, P0)
    check_friction_bound(run)
    t_slip = slip_onset_time(run)
    torque_at_slip = 2.0 * t_slip / 2.0  # the ramp reaches 2 N m at 2 s
    assert torque_at_slip == pytest.approx(tau_star, rel=1e-4)
    # All four wheels start together, spinning faster than the ground: s < 0.
    assert np.all(run["wheel_modes"][-1] == -1)


def test_forward_acceleration_saturates_at_mu_g_over_sqrt2():
    run = simulate_plant(
        torque_profile([0, 1.0], [3 * FORWARD, 3 * FORWARD]), 1.0, P, log_period=0.01
    )
    check_friction_bound(run)
    assert np.all(run["wheel_modes"][1:] == -1)
    ux = run["body_velocity"][:, 0]
    slope = np.polyfit(run.time[10:], ux[10:], 1)[0]
    expected = P.mu_static * P.gravity_mps2 / math.sqrt(2)
    assert expected == pytest.approx(4.16, abs=0.005)
    assert slope == pytest.approx(expected, rel=0.01)
    assert np.abs(run["body_velocity"][:, 1:]).max() < 1e-9


def test_kinetic_friction_below_static_sets_the_sliding_force_not_the_onset():
    # mu_k = 0.4 < mu_s = 0.6. Rolling, the traction limit is mu_s F_N: the
    # wheels start to slip at the torque they do with mu_k = mu_s. Slipping,
    # each wheel's friction force is mu_k F_N, along its roller's normal
    # (45 degrees off the body axes for all four driven forward): the body
    # accelerates at 4 mu_k F_N cos 45 / M = mu_k g / sqrt(2), and the
    # contacts dissipate mu_k F_N sum |slip_i|.
    ramped = simulate_plant(
        ramp(FORWARD, 2.0, 2.0), 2.0, dataclasses.replace(P0, mu_kinetic=0.4)
    )
    check_friction_bound(ramped)
    assert slip_onset_time(ramped) == pytest.approx(
        closed_form_slip_torque(P0), rel=1e-4
    )
    run = simulate_plant(
        torque_profile([0, 1.0], [3 * FORWARD, 3 * FORWARD]),
        1.0,
        dataclasses.replace(P, mu_kinetic=0.4),
        log_period=1e-3,
    )
    assert np.all(run["wheel_modes"][1:] == -1)
    # (The plant scales both limits by its friction margin, 1 - 1e-4.)
    mu_k_fn = 0.4 * P.normal_force_N * (1 - 1e-4)
    f = run["contact_forces"][1:]
    np.testing.assert_allclose(np.hypot(f[:, ::2], f[:, 1::2]), mu_k_fn, rtol=1e-9)
    later = run.time > 0.1
    slope = np.polyfit(run.time[later], run["body_velocity"][later, 0], 1)[0]
    expected = 0.4 * P.gravity_mps2 / math.sqrt(2)
    assert expected == pytest.approx(2.77, abs=0.005)
    assert slope == pytest.approx(expected, rel=0.01)
    rate = -mu_k_fn * np.abs(run["slip_velocities"]).sum(axis=1)
    integral = np.sum(0.5 * (rate[1:] + rate[:-1]) * np.diff(run.time))
    assert run.work[2] == pytest.approx(integral, rel=1e-3)


@pytest.mark.parametrize("direction, axis", [(STRAFE_LEFT, 1), (TURN_LEFT, 2)])
def test_strafe_and_rotation_are_symmetric(direction, axis):
    runs = [
        simulate_plant(ramp(sign * direction, 3.0, 2.0), 2.0, P0, log_period=0.01)
        for sign in (+1, -1)
    ]
    for run in runs:
        check_friction_bound(run)
        others = [k for k in range(3) if k != axis]
        assert np.abs(run["body_velocity"][:, others]).max() < 1e-9
    np.testing.assert_allclose(
        runs[0]["body_velocity"][:, axis], -runs[1]["body_velocity"][:, axis], atol=1e-9
    )
    t_slip = [slip_onset_time(run) for run in runs]
    assert t_slip[0] == pytest.approx(t_slip[1], abs=1e-6)
    np.testing.assert_array_equal(
        runs[0]["wheel_modes"][-1], -runs[1]["wheel_modes"][-1]
    )


def test_energy_balance_over_slip_and_restick():
    run = simulate_plant(slip_demo_profile(), 5.0, P)
    check_friction_bound(run)
    assert run.mode_switches >= 8
    actuator, damping, contact = run.work
    assert contact < 0  # slip dissipates
    delta_ke = run.final_kinetic_energy - run.initial_kinetic_energy
    assert delta_ke == pytest.approx(
        actuator + damping + contact, rel=1e-4, abs=1e-4 * abs(actuator)
    )


def test_every_wheel_resticks_after_a_burst():
    run = simulate_plant(slip_demo_profile(), 5.0, P, log_period=1e-3)
    check_friction_bound(run)
    modes = run["wheel_modes"]
    assert np.all(modes[(run.time > 0.2) & (run.time < 0.35)] != 0)  # 2.5 N m
    assert np.all(modes[run.time > 4.6] == 0)
    J_V = MecanumModel(P).J_V
    late = run.time > 4.6
    v, phi_dot = run["body_velocity"][late], run["wheel_speeds"][late]
    assert np.abs(v - phi_dot @ J_V.T).max() < 1e-9
    assert np.abs(run["slip_velocities"][late]).max() < 1e-9


def test_torque_limit_and_clipping():
    # 10 N m is clipped to the 5 N m limit: same motion as 5 N m.
    runs = [
        simulate_plant(
            torque_profile([0, 0.5], [tau * FORWARD] * 2), 0.5, P, log_period=0.01
        )
        for tau in (5.0, 10.0)
    ]
    for run in runs:
        check_friction_bound(run)
    np.testing.assert_allclose(
        runs[0]["wheel_speeds"], runs[1]["wheel_speeds"], rtol=1e-9
    )


def test_standstill_stays_at_rest():
    run = simulate_plant(torque_profile([0, 1], np.zeros((2, 4))), 1.0, P)
    assert run.mode_switches == 0
    assert np.abs(run["pose"]).max() == 0.0
    assert np.abs(run["contact_forces"]).max() < 1e-12


def test_initial_mode_is_consistent_when_starting_inside_a_guard():
    # Starting with a 3 N m step the wheels must slip from t = 0 (a witness
    # would never fire: there is no crossing).
    run = simulate_plant(torque_profile([0, 0.1], [3 * FORWARD] * 2), 0.1, P)
    check_friction_bound(run)
    assert np.all(run["wheel_modes"][0] == -1)


def test_spinning_wheel_initial_state_starts_slipping():
    plant = MecanumSlipPlant(P)
    context = plant.CreateDefaultContext()
    plant.GetInputPort("applied_torque").FixValue(context, np.zeros(4))
    x = context.get_continuous_state_vector().CopyToVector()
    x[10] = 20.0  # wheel 1 spins, the robot stands still
    context.SetContinuousState(x)
    sim = Simulator(plant, context)
    context.SetAccuracy(1e-6)
    sim.Initialize()
    modes = plant.GetOutputPort("wheel_modes").Eval(context)
    np.testing.assert_array_equal(modes, [-1, 0, 0, 0])


def test_nan_torque_is_a_clear_error():
    builder = DiagramBuilder()
    plant = builder.AddSystem(MecanumSlipPlant(P))
    source = builder.AddSystem(ConstantVectorSource([0.0, math.nan, 0.0, 0.0]))
    builder.Connect(source.get_output_port(), plant.GetInputPort("applied_torque"))
    sim = Simulator(builder.Build())
    sim.get_mutable_context().SetAccuracy(1e-6)
    with pytest.raises(ValueError, match="applied_torque.*not finite"):
        sim.AdvanceTo(0.1)


def test_bad_plant_options_are_clear_errors():
    with pytest.raises(ValueError, match="slip_speed_tolerance"):
        MecanumSlipPlant(P, slip_speed_tolerance=0.0)
    with pytest.raises(ValueError, match="total_mass_kg"):
        MecanumSlipPlant(dataclasses.replace(P, total_mass_kg=-1.0))


def test_zeno_guard_reports_a_switch_cascade():
    with pytest.raises(ZenoError, match="mode switches within"):
        simulate_plant(
            slip_demo_profile(), 5.0, P, zeno_max_switches=3, zeno_window_s=10.0
        )


def test_state_selectors_give_the_plant_outputs_and_belong_to_one_plant():
    """Each C++ selector of the state port gives exactly what the plant's own
    output port gives, in a moving state; asking again returns the same
    selector, and a second plant in the builder is refused, not wired to the
    first plant's selector."""
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", MecanumSlipPlant())
    torque = builder.AddSystem(ConstantVectorSource([1.0, -0.5, 0.8, -0.2]))
    builder.Connect(torque.get_output_port(), plant.GetInputPort("applied_torque"))
    selected = {
        name: add_state_selector(builder, plant, name)
        for name in MecanumSlipPlant.state_indices
    }
    assert add_state_selector(builder, plant, "pose") is selected["pose"]
    other = builder.AddNamedSystem("other_plant", MecanumSlipPlant())
    builder.Connect(torque.get_output_port(), other.GetInputPort("applied_torque"))
    with pytest.raises(ValueError, match="pose_selector"):
        add_state_selector(builder, other, "pose")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    plant_context = plant.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    plant.SetPose(plant_context, [0.3, -0.2, 0.7])
    simulator.AdvanceTo(0.3)
    root = simulator.get_context()
    plant_context = plant.GetMyContextFromRoot(root)
    for name, port in selected.items():
        expected = plant.GetOutputPort(name).Eval(plant_context)
        assert np.any(expected != 0.0), name
        np.testing.assert_array_equal(
            port.Eval(port.get_system().GetMyContextFromRoot(root)), expected
        )


def test_derivatives_reuse_the_last_solution_only_at_its_state_mode_and_torque():
    # As a step starts, Drake notes a change that changes no value; the
    # plant then reuses the solution its witnesses computed there. A
    # different torque, state or mode must solve anew.
    plant = MecanumSlipPlant(P)
    context = plant.CreateDefaultContext()
    torque = plant.GetInputPort("applied_torque")
    torque.FixValue(context, [0.2, -0.1, 0.3, 0.05])
    plant.SetRollingVelocity(context, [0.1, 0.05, 0.2])
    solves = []
    response = plant.model.response
    plant.model.response = lambda *args: solves.append(1) or response(*args)

    reference = MecanumSlipPlant(P)

    def derivatives():
        """The plant's derivatives at `context`, and another plant's there."""
        fresh = reference.CreateDefaultContext()
        fresh.SetTimeStateAndParametersFrom(context)
        reference.GetInputPort("applied_torque").FixValue(fresh, torque.Eval(context))
        reused = plant.EvalTimeDerivatives(context).CopyToVector()
        return reused, reference.EvalTimeDerivatives(fresh).CopyToVector()

    plant.GetOutputPort("contact_forces").Eval(context)  # the cached solution
    assert len(solves) == 1
    context.get_mutable_continuous_state_vector()  # changed, the same values
    reused, fresh = derivatives()
    assert len(solves) == 1
    np.testing.assert_array_equal(reused, fresh)
    for change in (
        lambda: torque.FixValue(context, [0.2, -0.1, 0.3, 0.06]),
        lambda: plant.SetRollingVelocity(context, [0.1, 0.05, 0.21]),
        lambda: context.get_mutable_discrete_state_vector().SetAtIndex(
            7,
            plant.model.mode((1, 0, 0, 0)).index,  # the mode index
        ),
    ):
        plant.GetOutputPort("contact_forces").Eval(context)
        change()
        before = len(solves)
        reused, fresh = derivatives()
        assert len(solves) == before + 1
        np.testing.assert_array_equal(reused, fresh)
