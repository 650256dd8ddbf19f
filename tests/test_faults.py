import dataclasses
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from systems.diagnosis.oracle import FaultOracle
from systems.model.faults import WheelFault, fault_mask
from systems.model.motor import MotorCurve
from systems.model.parameters import YoubotParameters
from systems.plant.actuators import WheelActuators, WheelFaultInjector

# The youBot's motor data (youbot_driver config/youbot-base.cfg, Maxon
# EC 45 flat 24 V): omega_0 = U / (k_t G), stall torque G k_t U / R.
U, K_T, G, R = 24.0, 0.0335, 9405 / 364, 0.942
NO_LOAD = U / (K_T * G)  # 27.73 rad/s at the wheel
STALL = G * K_T * U / R  # 22.05 N m at the wheel
LIMIT = 5.0


def test_no_load_speed_and_stall_torque_from_the_motor_data():
    p = YoubotParameters()
    assert p.motor_no_load_speed_radps == pytest.approx(NO_LOAD)
    assert NO_LOAD == pytest.approx(27.73, abs=0.01)
    assert p.motor_stall_torque_Nm == pytest.approx(STALL)
    # 5 N m at the wheel is 5.78 A of motor current.
    assert LIMIT / (K_T * G) == pytest.approx(5.78, abs=0.01)


@pytest.mark.parametrize(
    "speed, upper, lower",
    [
        # at rest: the current limit both ways
        (0.0, LIMIT, -LIMIT),
        # half the no-load speed: the voltage limit is STALL / 2 = 11 N m,
        # above the current limit
        (0.5 * NO_LOAD, LIMIT, -LIMIT),
        # 90 %: the back-EMF leaves STALL * 0.1 = 2.2 N m driving; braking
        # the current limit
        (0.9 * NO_LOAD, 0.1 * STALL, -LIMIT),
        # no-load speed: no driving torque at all, full braking
        (NO_LOAD, 0.0, -LIMIT),
        (1.2 * NO_LOAD, 0.0, -LIMIT),
        # the mirror image backwards
        (-0.9 * NO_LOAD, LIMIT, -0.1 * STALL),
        (-NO_LOAD, LIMIT, 0.0),
    ],
)
def test_available_torque_falls_with_speed(speed, upper, lower):
    curve = MotorCurve()
    assert curve.upper(speed) == pytest.approx(upper, abs=1e-12)
    assert curve.lower(speed) == pytest.approx(lower, abs=1e-12)


def test_a_motor_whose_stall_torque_is_the_current_limit_falls_from_rest():
    # R chosen so that G k_t U / R = 5 N m: linear from rest to no-load.
    p = dataclasses.replace(YoubotParameters(), motor_resistance_ohm=G * K_T * U / 5.0)
    curve = MotorCurve(p)
    np.testing.assert_allclose(
        curve.upper([0.0, 0.5 * NO_LOAD, NO_LOAD]), [5.0, 2.5, 0.0], atol=1e-12
    )
    np.testing.assert_allclose(
        curve.lower([0.0, 0.5 * NO_LOAD, NO_LOAD]), [-5.0, -5.0, -5.0], atol=1e-12
    )


def test_injector_applies_each_fault_kind_from_the_fault_time():
    faults = [WheelFault(1), WheelFault(2, "partial", 0.25), WheelFault(4, "locked")]
    builder = DiagramBuilder()
    injector = builder.AddSystem(WheelFaultInjector(faults, fault_time_s=5.0))
    source = builder.AddSystem(ConstantVectorSource([1.0, 2.0, 3.0, 4.0]))
    builder.Connect(source.get_output_port(), injector.GetInputPort("torque_command"))
    sim = Simulator(builder.Build())
    context = injector.GetMyContextFromRoot(sim.get_context())
    out = injector.GetOutputPort("torque_command")
    locked = injector.GetOutputPort("wheel_locked")
    sim.AdvanceTo(4.999)
    np.testing.assert_array_equal(out.Eval(context), [1, 2, 3, 4])
    np.testing.assert_array_equal(locked.Eval(context), 0)
    sim.AdvanceTo(5.0 + 1e-9)  # (events at t are handled when leaving t)
    np.testing.assert_array_equal(out.Eval(context), [0, 0.5, 3, 0])
    np.testing.assert_array_equal(locked.Eval(context), [0, 0, 0, 1])
    sim.AdvanceTo(100.0)  # the fault stays
    np.testing.assert_array_equal(out.Eval(context), [0, 0.5, 3, 0])


def test_plain_wheel_numbers_are_loss_faults():
    injector = WheelFaultInjector([1, 3], fault_time_s=0.0)
    context = injector.CreateDefaultContext()
    injector.GetInputPort("torque_command").FixValue(context, [1.0, 2.0, 3.0, 4.0])
    out = injector.GetOutputPort("torque_command").Eval(context)
    np.testing.assert_array_equal(out, [0, 2, 0, 4])
    assert not injector.has_locks


def test_a_partial_fault_delivers_its_fraction_of_the_torque():
    faults = [WheelFault(2, "partial", 0.25), WheelFault(4, "partial", 0.25)]
    injector = WheelFaultInjector(faults, fault_time_s=1.0)
    simulator = Simulator(injector)
    context = simulator.get_mutable_context()
    injector.GetInputPort("torque_command").FixValue(context, [1.0, -2.0, 3.0, -4.0])
    out = injector.GetOutputPort("torque_command")
    np.testing.assert_array_equal(out.Eval(context), [1.0, -2.0, 3.0, -4.0])
    simulator.AdvanceTo(0.999)
    np.testing.assert_array_equal(out.Eval(context), [1.0, -2.0, 3.0, -4.0])
    simulator.AdvanceTo(1.001)  # past the fault event at 1 s
    np.testing.assert_array_equal(out.Eval(context), [1.0, -0.5, 3.0, -1.0])
    for bad in (1.0, 0.0, -0.1, float("nan")):
        with pytest.raises(ValueError, match="effectiveness"):
            WheelFault(1, "partial", bad)


def test_oracle_reports_after_its_delay():
    faults = [WheelFault(2), WheelFault(3, "partial", 0.5), WheelFault(4, "locked")]
    oracle = FaultOracle(faults, fault_time_s=1.0, delay_s=0.5)
    context = oracle.CreateDefaultContext()

    def outputs():
        return [
            oracle.GetOutputPort(name).Eval(context)
            for name in ("fault_state", "wheel_effectiveness", "wheel_locked")
        ]

    context.SetTime(1.49)
    state, e, locked = outputs()
    np.testing.assert_array_equal(state, 0)
    np.testing.assert_array_equal(e, 1)
    np.testing.assert_array_equal(locked, 0)
    context.SetTime(1.5)
    state, e, locked = outputs()
    np.testing.assert_array_equal(state, [0, 1, 0, 1])
    np.testing.assert_array_equal(e, [1, 0, 0.5, 0])
    np.testing.assert_array_equal(locked, [0, 0, 0, 1])


def actuator_response(command, speeds, duration=0.02, time_constant=0.01):
    builder = DiagramBuilder()
    actuators = builder.AddSystem(WheelActuators(YoubotParameters(), time_constant))
    source = builder.AddSystem(ConstantVectorSource(command))
    speed = builder.AddSystem(ConstantVectorSource(speeds))
    builder.Connect(source.get_output_port(), actuators.GetInputPort("torque_command"))
    builder.Connect(speed.get_output_port(), actuators.GetInputPort("wheel_speeds"))
    sim = Simulator(builder.Build())
    sim.get_mutable_integrator().set_target_accuracy(1e-8)
    sim.AdvanceTo(duration)
    return actuators.GetOutputPort("applied_torque").Eval(
        actuators.GetMyContextFromRoot(sim.get_context())
    )


def test_actuator_step_response_is_first_order_then_the_current_limit():
    tau = actuator_response([1.0, -2.0, 8.0, -9.0], np.zeros(4))
    lagged = np.array([1.0, -2.0, 8.0, -9.0]) * (1 - math.exp(-2.0))
    np.testing.assert_allclose(tau, np.clip(lagged, -LIMIT, LIMIT), rtol=1e-5)


def test_actuators_give_what_the_motor_gives_at_the_wheel_speed():
    # Full command at four speeds: driving at 90 % and 100 % of no-load
    # speed, braking against 90 %, and driving backwards at 95 %.
    speeds = [0.9 * NO_LOAD, NO_LOAD, 0.9 * NO_LOAD, -0.95 * NO_LOAD]
    tau = actuator_response([5.0, 5.0, -5.0, -5.0], speeds, duration=0.2)
    np.testing.assert_allclose(
        tau, [0.1 * STALL, 0.0, -LIMIT, -0.05 * STALL], rtol=1e-6, atol=1e-9
    )


@pytest.mark.parametrize("wheels", [[0], [5], [1.5]])
def test_bad_wheel_numbers_are_rejected(wheels):
    with pytest.raises(ValueError, match="1..4"):
        fault_mask(wheels)


def test_bad_fault_kinds_are_rejected():
    with pytest.raises(ValueError, match="loss, partial, locked"):
        WheelFault(1, "stuck")
    with pytest.raises(ValueError, match="effectiveness"):
        WheelFault(1, "partial", 1.0)
