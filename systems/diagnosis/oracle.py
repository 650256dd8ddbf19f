"""The fault-state oracle: the injected truth, reported after a delay."""

import math

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from systems.model.faults import (
    as_wheel_faults,
    effectiveness_vector,
    locked_mask,
    unusable_mask,
)

#: The oracle's outputs.
_REPORTED = ("fault_state", "wheel_effectiveness", "wheel_locked")


def _reported(faults) -> dict:
    """Per output of the oracle: (reported, healthy) values."""
    return {
        "fault_state": (unusable_mask(faults), np.zeros(4)),
        "wheel_effectiveness": (effectiveness_vector(faults), np.ones(4)),
        "wheel_locked": (locked_mask(faults), np.zeros(4)),
    }


class FaultOracle(Diagram):
    """Stand-in for the fault isolator: reports the injected faults after a
    configurable diagnosis delay.

    .. pydrake_system::

        name: FaultOracle
        input_ports:
        - fault_time (with fault_time_s None)
        output_ports:
        - fault_state
        - wheel_effectiveness
        - wheel_locked

    - ``fault_state`` (4): 1 for each wheel that gives no usable torque (a
      "loss" or "locked" fault), else 0: the port the fault isolators
      provide. A "partial" wheel is not faulty here: it is a weaker one.
    - ``wheel_effectiveness`` (4): the share of the commanded torque each
      wheel delivers (1 healthy, e partial, 0 loss or locked): what an
      effectiveness estimator would provide.
    - ``wheel_locked`` (4): 1 for each wheel whose rotor is locked.

    All three are 1 / 1 / 0 (healthy) before the report time and the
    reported values from it on (t >= fault_time_s + delay_s). `faults`:
    WheelFault instances or wheel numbers (each a "loss"). A fault time
    known when the diagram is built is served by Drake's TrajectorySource
    over zero-order holds (C++: the controller reads the three at every
    sample). With `fault_time_s` None the fault time is known only at run
    time: it comes in on ``fault_time`` (1) [s] (+inf before the faults;
    the WheelFaultInjector's output of that name).
    """

    def __init__(
        self, faults=(), fault_time_s: float | None = 0.0, delay_s: float = 0.0
    ):
        super().__init__()
        if fault_time_s is not None and not (
            math.isfinite(fault_time_s) and fault_time_s >= 0
        ):
            raise ValueError(f"oracle fault_time_s must be >= 0; got {fault_time_s}")
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise ValueError(f"oracle delay_s must be >= 0; got {delay_s}")
        faults = as_wheel_faults(faults)
        builder = DiagramBuilder()
        if fault_time_s is None:
            report = builder.AddNamedSystem("report", _DelayedReport(faults, delay_s))
            builder.ExportInput(report.GetInputPort("fault_time"), "fault_time")
            for name in _REPORTED:
                builder.ExportOutput(report.GetOutputPort(name), name)
            builder.BuildInto(self)
            return
        report_time = fault_time_s + delay_s
        for name, (reported, healthy) in _reported(faults).items():
            # A zero-order hold is right-continuous (the reported value at
            # the report time itself) and holds its last value beyond its
            # end.
            if report_time > 0.0:
                breaks = [0.0, report_time, report_time + 1.0]
                samples = np.column_stack([healthy, reported, reported])
            else:
                breaks, samples = [0.0, 1.0], np.column_stack([reported, reported])
            source = builder.AddNamedSystem(
                name,
                TrajectorySource(PiecewisePolynomial.ZeroOrderHold(breaks, samples)),
            )
            builder.ExportOutput(source.get_output_port(), name)
        builder.BuildInto(self)


class _DelayedReport(LeafSystem):
    """The oracle's outputs for a fault time read from its ``fault_time``
    input: the reported values from t >= fault_time + delay_s on."""

    def __init__(self, faults, delay_s: float):
        super().__init__()
        self._delay = delay_s
        self._fault_time = self.DeclareVectorInputPort("fault_time", 1)
        prerequisites = {self.time_ticket(), self._fault_time.ticket()}
        for name, values in _reported(faults).items():
            self.DeclareVectorOutputPort(
                name,
                4,
                lambda context, output, values=values: self._calc(
                    context, output, *values
                ),
                prerequisites_of_calc=prerequisites,
            )

    def _calc(self, context, output, reported, healthy):
        due = self._fault_time.Eval(context)[0] + self._delay
        output.SetFromVector(reported if context.get_time() >= due else healthy)
