"""Actuator faults and the wheel actuators (current loops and motors)."""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import (
    Diagram,
    DiagramBuilder,
    EventStatus,
    LeafSystem,
)
from pydrake.systems.primitives import (
    AffineSystem,
    FirstOrderLowPassFilter,
    MatrixGain,
    Multiplexer,
    Saturation,
)

from systems.model.faults import (
    as_wheel_faults,
    effectiveness_vector,
    goal_progress,
    locked_mask,
)
from systems.model.motor import MotorCurve
from systems.model.parameters import YoubotParameters
from systems.plant.slip_plant import add_state_selector

#: Period of the injector's fault event: longer than any simulation, so it
#: fires once, at the fault time.
_NEVER_AGAIN_S = 1e9


@dataclasses.dataclass(frozen=True)
class ProgressTrigger:
    """Fail once the robot has covered `share` (in (0, 1)) of its
    start-to-goal distance, ``systems.model.faults.goal_progress`` of its
    pose reaching `share`: checked every `period_s` from t = 0 (the
    controller's samples), so a fault strikes at most one period after the
    robot got there. `start` and `goal`: (x, y, ...) [m], apart."""

    share: float
    start: tuple[float, ...]
    goal: tuple[float, ...]
    period_s: float

    def __post_init__(self):
        if not (math.isfinite(self.share) and 0.0 < self.share < 1.0):
            raise ValueError(f"progress share must be in (0, 1); got {self.share}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"progress period_s must be > 0; got {self.period_s}")
        if not math.hypot(self.goal[0] - self.start[0], self.goal[1] - self.start[1]):
            raise ValueError("progress: the start and the goal coincide")


class WheelFaultInjector(LeafSystem):
    """Actuator faults per wheel (systems.model.faults): a "loss" wheel
    receives zero torque (it rolls freely), a "partial" wheel
    `effectiveness` times its command, a "locked" wheel zero torque and its
    rotor is reported stuck on ``wheel_locked`` (the plant then holds it).

    The faults strike at `fault_time_s`, or (`progress`, a ProgressTrigger,
    with `fault_time_s` None) at the first check at which the robot's
    ``pose`` has covered the trigger's share of its start-to-goal distance:
    a strike time known only at run time.

    .. pydrake_system::

        name: WheelFaultInjector
        input_ports:
        - torque_command
        - pose
        output_ports:
        - torque_command
        - wheel_locked
        - fault_time

    - ``pose`` (3): the true pose, read at the strike (where it struck) and,
      with `progress`, at every check; unconnected (time-timed faults
      only), the strike's position is NaN.
    - ``fault_time`` (1) [s]: when the faults struck; +inf before.

    `faults`: WheelFault instances, or wheel numbers 1..4 (each a "loss").
    `strike(context)` gives (t, x, y) of the strike (inf, NaN, NaN before).
    """

    def __init__(
        self,
        faults=(),
        fault_time_s: float | None = 0.0,
        progress: ProgressTrigger | None = None,
    ):
        super().__init__()
        if (fault_time_s is None) == (progress is None):
            raise ValueError(
                "give exactly one of fault_time_s and progress; got "
                f"fault_time_s={fault_time_s}, progress={progress}"
            )
        if fault_time_s is not None and not (
            math.isfinite(fault_time_s) and fault_time_s >= 0
        ):
            raise ValueError(f"fault_time_s must be >= 0; got {fault_time_s}")
        self.faults = as_wheel_faults(faults)
        self._share = effectiveness_vector(self.faults)
        self._locked = locked_mask(self.faults)
        self._time = fault_time_s
        self._progress = progress
        self._in = self.DeclareVectorInputPort("torque_command", 4)
        self._pose = self.DeclareVectorInputPort("pose", 3)
        at_start = fault_time_s == 0.0
        # The share each wheel delivers, in discrete state: set to the
        # faults' at the strike by an event, so that the torque output
        # depends on its input and this state only and is not recomputed at
        # every derivative evaluation of the plant.
        self._active_share = self.DeclareDiscreteState(
            self._share if at_start else np.ones(4)
        )
        # (t, x, y) of the strike.
        self._strike = self.DeclareDiscreteState(
            np.array([0.0 if at_start else math.inf, math.nan, math.nan])
        )
        if progress is not None:
            self.DeclarePeriodicDiscreteUpdateEvent(
                progress.period_s, 0.0, self._check_progress
            )
        elif at_start:
            self.DeclareInitializationDiscreteUpdateEvent(self._on_fault)
        else:
            # A one-off event: a periodic one whose period no simulation
            # reaches.
            self.DeclarePeriodicDiscreteUpdateEvent(
                _NEVER_AGAIN_S, fault_time_s, self._on_fault
            )
        self.DeclareVectorOutputPort(
            "torque_command",
            4,
            self._calc,
            prerequisites_of_calc={
                self._in.ticket(),
                self.discrete_state_ticket(self._active_share),
            },
        )
        self.DeclareVectorOutputPort(
            "wheel_locked",
            4,
            self._calc_locked,
            prerequisites_of_calc={
                self.time_ticket()
                if progress is None
                else self.discrete_state_ticket(self._strike)
            },
        )
        self.DeclareVectorOutputPort(
            "fault_time",
            1,
            self._calc_fault_time,
            prerequisites_of_calc={self.discrete_state_ticket(self._strike)},
        )

    @property
    def has_locks(self) -> bool:
        return bool(self._locked.any())

    def strike(self, context) -> np.ndarray:
        """(t [s], x [m], y [m]) where the faults struck, in this system's
        `context`; (inf, NaN, NaN) before."""
        return context.get_discrete_state(self._strike).value().copy()

    def _on_fault(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._active_share).SetFromVector(self._share)
        strike = discrete_state.get_mutable_vector(self._strike)
        strike.SetAtIndex(0, context.get_time())
        if self._pose.HasValue(context):
            pose = self._pose.Eval(context)
            strike.SetAtIndex(1, pose[0])
            strike.SetAtIndex(2, pose[1])

    def _check_progress(self, context, discrete_state):
        if context.get_discrete_state(self._strike).GetAtIndex(0) < math.inf:
            return EventStatus.DidNothing()
        pose = self._pose.Eval(context)
        trigger = self._progress
        if goal_progress(trigger.start, trigger.goal, pose[0], pose[1]) < (
            trigger.share
        ):
            return EventStatus.DidNothing()
        self._on_fault(context, discrete_state)
        return EventStatus.Succeeded()

    def _calc(self, context, output):
        share = context.get_discrete_state(self._active_share).value()
        output.SetFromVector(self._in.Eval(context) * share)

    def _calc_locked(self, context, output):
        # From the strike on, that instant included: the step that the
        # fault event ends is followed by the plant's per-step lock check at
        # exactly the fault time, which must see the lock. A strike timed by
        # progress is set by a discrete update, which Drake handles after
        # the plant's unrestricted one at the same instant: the plant holds
        # the rotor from the next step's start, at most one controller
        # period later (the wheel gets no torque in between).
        if self._progress is None:
            on = context.get_time() >= self._time
        else:
            on = context.get_discrete_state(self._strike).GetAtIndex(0) < math.inf
        output.SetFromVector(self._locked if on else np.zeros(4))

    def _calc_fault_time(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._strike).GetAtIndex(0))


class WheelActuators(Diagram):
    """Motor current loops and the motors' speed-dependent torque limit.

    The applied torque follows the command with a first-order lag (the
    current loop, tau_dot = (u - tau) / T), then the motor's torque interval
    at the wheel's current speed bounds it (systems.model.motor.MotorCurve:
    the current limit, and the back-EMF limit that falls to zero at the
    no-load speed):

        applied = clip(tau, lower(phi_dot), upper(phi_dot)).

    The bound comes last, so the plant never receives a torque the motor
    cannot give at the speed it has now (a bound before the lag would let the
    lagging torque overshoot a limit that falls while the wheel speeds up).
    The torque stays continuous in time: it is a continuous (piecewise
    linear) function of the lag state and the wheel speed, both continuous
    states (a witness isolating a friction-limit crossing needs that).

    Built from Drake primitives (C++: it is evaluated at every derivative
    evaluation of the plant). With lower <= 0 <= upper,
    clip(tau, lower, upper) = tau - relu(tau - upper) + relu(lower - tau).
    The applied torque feeds through from ``wheel_speeds``; the plant's
    ``wheel_speeds`` output depends on its state only, so closing the loop
    makes no algebraic loop.

    .. pydrake_system::

        name: WheelActuators
        input_ports:
        - torque_command
        - wheel_speeds
        output_ports:
        - applied_torque
    """

    def __init__(
        self, params: YoubotParameters | None = None, time_constant_s: float = 0.005
    ):
        super().__init__()
        if not time_constant_s > 0:
            raise ValueError(
                f"actuator time_constant_s must be > 0; got {time_constant_s}"
            )
        curve = MotorCurve(params)
        self.motor = curve
        n = 4
        eye, zero = np.eye(n), np.zeros((n, n))
        builder = DiagramBuilder()
        lag = builder.AddNamedSystem("lag", FirstOrderLowPassFilter(time_constant_s, n))
        # [upper; -lower] = clip(tau_s -+ slope phi_dot, 0, current limit).
        no_state = (
            np.zeros((0, 0)),
            np.zeros((0, n)),
            np.zeros(0),
            np.zeros((2 * n, 0)),
        )
        envelope = builder.AddNamedSystem(
            "voltage_limit",
            AffineSystem(
                *no_state,
                np.vstack([-curve.slope * eye, curve.slope * eye]),
                np.full(2 * n, curve.stall_torque),
            ),
        )
        limits = builder.AddNamedSystem(
            "current_limit",
            Saturation(np.zeros(2 * n), np.full(2 * n, curve.current_limit)),
        )
        builder.Connect(envelope.get_output_port(), limits.get_input_port())
        # excess = [tau - upper; -lower - tau], then relu.
        stack = builder.AddNamedSystem("stack", Multiplexer([n, 2 * n]))
        builder.Connect(lag.get_output_port(), stack.get_input_port(0))
        builder.Connect(limits.get_output_port(), stack.get_input_port(1))
        excess = builder.AddNamedSystem(
            "excess",
            MatrixGain(np.block([[eye, -eye, zero], [-eye, zero, -eye]])),
        )
        builder.Connect(stack.get_output_port(), excess.get_input_port())
        relu = builder.AddNamedSystem(
            "relu", Saturation(np.zeros(2 * n), np.full(2 * n, np.inf))
        )
        builder.Connect(excess.get_output_port(), relu.get_input_port())
        stack2 = builder.AddNamedSystem("stack_clipped", Multiplexer([n, 2 * n]))
        builder.Connect(lag.get_output_port(), stack2.get_input_port(0))
        builder.Connect(relu.get_output_port(), stack2.get_input_port(1))
        clipped = builder.AddNamedSystem(
            "clipped", MatrixGain(np.hstack([eye, -eye, eye]))
        )
        builder.Connect(stack2.get_output_port(), clipped.get_input_port())
        builder.ExportInput(lag.get_input_port(), "torque_command")
        builder.ExportInput(envelope.get_input_port(), "wheel_speeds")
        builder.ExportOutput(clipped.get_output_port(), "applied_torque")
        builder.BuildInto(self)


def add_wheel_actuation(
    builder,
    plant,
    faults=(),
    fault_time_s: float | None = 0.0,
    time_constant_s: float = 0.005,
    progress: ProgressTrigger | None = None,
):
    """Adds a WheelFaultInjector ("fault_injector", its faults striking at
    `fault_time_s` or, with `progress`, by the motion) and WheelActuators
    ("actuators") in front of `plant` (a MecanumSlipPlant in `builder`) and
    wires injector -> actuators -> plant, the plant's pose into the
    injector, the plant's wheel speeds into the motors and, when a fault
    locks a wheel, the injector's wheel_locked into the plant. Returns
    (injector, actuators); feed the injector's ``torque_command`` input."""
    injector = builder.AddNamedSystem(
        "fault_injector", WheelFaultInjector(faults, fault_time_s, progress)
    )
    builder.Connect(
        add_state_selector(builder, plant, "pose"), injector.GetInputPort("pose")
    )
    actuators = builder.AddNamedSystem(
        "actuators", WheelActuators(plant.params, time_constant_s)
    )
    builder.Connect(
        injector.GetOutputPort("torque_command"),
        actuators.GetInputPort("torque_command"),
    )
    # Read at every derivative evaluation.
    builder.Connect(
        add_state_selector(builder, plant, "wheel_speeds"),
        actuators.GetInputPort("wheel_speeds"),
    )
    builder.Connect(
        actuators.GetOutputPort("applied_torque"), plant.GetInputPort("applied_torque")
    )
    if injector.has_locks:
        builder.Connect(
            injector.GetOutputPort("wheel_locked"), plant.GetInputPort("wheel_locked")
        )
    return injector, actuators
