"""Actuator faults, the fault-state oracle and the wheel actuators."""

import math

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import FirstOrderLowPassFilter, Saturation


def fault_mask(wheels) -> np.ndarray:
    """0/1 vector over wheels 1..4 from a list of wheel numbers (1-based)."""
    mask = np.zeros(4)
    for w in wheels:
        if int(w) != w or not 1 <= w <= 4:
            raise ValueError(f"faulty wheel numbers must be in 1..4; got {w}")
        mask[int(w) - 1] = 1.0
    return mask


class WheelFaultInjector(LeafSystem):
    """The thesis's actuator fault: from `fault_time_s` on, the configured
    wheels receive zero torque (they still roll freely).

    .. pydrake_system::

        name: WheelFaultInjector
        input_ports:
        - commanded_torques
        output_ports:
        - applied_torques
    """

    def __init__(self, faulty_wheels=(), fault_time_s: float = 0.0):
        super().__init__()
        if not (math.isfinite(fault_time_s) and fault_time_s >= 0):
            raise ValueError(f"fault_time_s must be >= 0; got {fault_time_s}")
        self._healthy = 1.0 - fault_mask(faulty_wheels)
        self._time = fault_time_s
        self._in = self.DeclareVectorInputPort("commanded_torques", 4)
        self.DeclareVectorOutputPort("applied_torques", 4, self._calc)

    def _calc(self, context, output):
        tau = self._in.Eval(context)
        if context.get_time() >= self._time:
            tau = tau * self._healthy
        output.SetFromVector(tau)


class FaultOracle(LeafSystem):
    """Stand-in for the fault isolator: reports the injected fault set after
    a configurable diagnosis delay.

    .. pydrake_system::

        name: FaultOracle
        output_ports:
        - fault_state

    ``fault_state`` (4): 1 for each wheel believed faulty, else 0 (the same
    port the fault isolator provides).
    """

    def __init__(self, faulty_wheels=(), fault_time_s: float = 0.0,
                 delay_s: float = 0.0):
        super().__init__()
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise ValueError(f"oracle delay_s must be >= 0; got {delay_s}")
        self._mask = fault_mask(faulty_wheels)
        self._time = fault_time_s + delay_s
        self.DeclareVectorOutputPort("fault_state", 4, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(self._mask if context.get_time() >= self._time
                             else np.zeros(4))


class WheelActuators(Diagram):
    """Motor current loops: the applied torque follows the (saturated)
    command with a first-order lag, tau_dot = (sat(u) - tau) / T, built from
    Drake's `Saturation` and `FirstOrderLowPassFilter` (it is evaluated at
    every derivative evaluation of the plant).

    The lag makes the torque that reaches the plant continuous in time (a
    sampled controller, a fault or a gain switch would otherwise jump it,
    and a jump can carry a stuck contact past the friction limit between
    two witness evaluations).

    .. pydrake_system::

        name: WheelActuators
        input_ports:
        - torque_command
        output_ports:
        - wheel_torques
    """

    def __init__(self, torque_limit_Nm: float, time_constant_s: float = 0.005):
        super().__init__()
        if not time_constant_s > 0:
            raise ValueError("actuator time_constant_s must be > 0; got "
                             f"{time_constant_s}")
        if not torque_limit_Nm > 0:
            raise ValueError(f"torque_limit_Nm must be > 0; got {torque_limit_Nm}")
        builder = DiagramBuilder()
        limit = np.full(4, float(torque_limit_Nm))
        saturation = builder.AddNamedSystem("saturation", Saturation(-limit, limit))
        lag = builder.AddNamedSystem("lag", FirstOrderLowPassFilter(time_constant_s, 4))
        builder.Connect(saturation.get_output_port(), lag.get_input_port())
        builder.ExportInput(saturation.get_input_port(), "torque_command")
        builder.ExportOutput(lag.get_output_port(), "wheel_torques")
        builder.BuildInto(self)
