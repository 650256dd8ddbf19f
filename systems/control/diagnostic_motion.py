"""Diagnostic motions (the thesis's `control_for_fault_detection` node).

A diagnostic motion is a straight motion in one body direction:

- ``1a`` forward (+x), ``1b`` backward (-x), ``2a`` left (+y), ``2b`` right (-y).

It is driven at torque level by the nominal roll-mode model (feedforward
tau = A_m^+ (M_m v_ref_dot + B_m(v_ref))): a per-wheel speed loop would hide
a faulty wheel, because three wheels that track their speeds fix the body
velocity through the kinematics and the free wheel follows (docs/model.md).
The reference accelerates smoothly to the cruise speed, cruises, and
decelerates back to rest (`systems.model.motions.speed_profile`).

The thesis starts every motion from rest. When the robot is still moving
as a motion starts, its velocity v0 is measured (odometry from the wheel
encoders, v0 = J_V phi_dot, at the start instant) and the nominal model's
coasting response to it is added to the reference the residuals integrate:
the torques stay those of the profile (braking v0 through wheels that may
have failed would add a fault-dependent term), and the nominal robot under
them moves at v_ref + delta(t), with

    M_m delta_dot = -(B_m(v_ref + delta) - B_m(v_ref)),   delta(0) = v0

(the axle damping and the Coriolis coupling of v0 with the motion).
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.model.mecanum_model import MecanumModel
from systems.model.motions import DIRECTIONS, YAW, MotionConfig, speed_profile

__all__ = ["DiagnosticMotionController", "MotionConfig", "speed_profile"]

#: Update period of the sequence and of the coasting response [s].
_PERIOD_S = 0.01


class DiagnosticMotionController(LeafSystem):
    """Runs diagnostic motions at torque level, each after the isolator asks.

    .. pydrake_system::

        name: DiagnosticMotionController
        input_ports:
        - motion_request (optional)
        - measured_wheel_speeds (optional)
        output_ports:
        - torque_command
        - commanded_wheel_speeds
        - motion_index

    The first motion starts at `start_time_s`. When a motion (rest included)
    is over, the next one in `directions` starts only if
    ``motion_request`` (1) is above 0.5 (the fault isolator's request for a
    further motion); unconnected, the motions run back to back. The turn
    (`systems.model.motions.YAW`, when in `directions`) runs only when the
    request is 2 (the bank's question locked or lost), whatever motion it
    follows. Then the controller stops (``motion_index`` -1, zero torque):
    after the last motion it holds still whatever the diagnosis says.

    - ``measured_wheel_speeds`` (4, rad/s): the wheel encoders, read at the
      start of each motion for the start velocity v0 (unconnected: the
      robot is taken to start at rest, as in the thesis).
    - ``torque_command`` (4): the feedforward torques of the active motion.
    - ``commanded_wheel_speeds`` (4): H (v_ref + delta) / r of the active
      motion (delta: the coasting response to v0, module docstring), what
      the residual generator integrates.
    - ``motion_index`` (1): number of the active motion (0, 1, ...), -1
      before the first and after the last.
    """

    def __init__(
        self, model: MecanumModel, directions, config=None, start_time_s: float = 0.0
    ):
        super().__init__()
        self._model = model
        self._config = (config or MotionConfig()).validate()
        for d in directions:
            if d not in DIRECTIONS and d != YAW:
                raise ValueError(
                    f"diagnostic direction {d!r} is not one of "
                    f"{', '.join(DIRECTIONS)}, {YAW}"
                )
        if not directions:
            raise ValueError("directions must name at least one motion")
        # The turn: yaw rate per unit of speed that turns the wheels as fast.
        turn = np.array([0.0, 0.0, 1.0 / np.abs(model.H[:, 2]).max()])
        self._directions = [
            turn if d == YAW else np.array(DIRECTIONS[d] + (0.0,)) for d in directions
        ]
        #: Where the turn is in `directions` (None: not there).
        self._turn = list(directions).index(YAW) if YAW in directions else None
        self._request = self.DeclareVectorInputPort("motion_request", 1)
        self._wheel_speeds = self.DeclareVectorInputPort("measured_wheel_speeds", 4)
        # Two discrete-state groups: the sequence (active motion, -1: none;
        # its start time; whether the sequence is over) and delta (3).
        self._sequence = self.DeclareDiscreteState([-1.0, start_time_s, 0.0])
        self._coast = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(_PERIOD_S, 0.0, self._advance)
        self.DeclareInitializationDiscreteUpdateEvent(self._advance)
        ticket = {self.xd_ticket(), self.time_ticket()}
        self.DeclareVectorOutputPort(
            "torque_command", 4, self._calc_torques, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "commanded_wheel_speeds",
            4,
            self._calc_speeds,
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "motion_index",
            1,
            lambda c, o: o.SetFromVector(
                [c.get_discrete_state(self._sequence).value()[0]]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def config(self) -> MotionConfig:
        return self._config

    def _advance(self, context, discrete_state):
        k, start, over = context.get_discrete_state(self._sequence).value()
        delta = context.get_discrete_state(self._coast).value().copy()
        t = context.get_time()
        if over:
            return
        started = False
        if k < 0:
            if t >= start - 1e-9:
                k, start, started = 0, t, True
        elif t - start >= self._config.duration_s - 1e-9:
            request = (
                self._request.Eval(context)[0] if self._request.HasValue(context) else 1
            )
            following = k + 1 if k + 1 < len(self._directions) else None
            if following == self._turn:
                following = None  # the turn runs only when asked for
            if request > 1.5 and self._turn is not None and k != self._turn:
                k, start, started = self._turn, t, True
            elif request > 0.5 and following is not None:
                k, start, started = following, t, True
            else:
                k, over = -1, 1.0
        if started:
            delta = (
                self._model.body_velocity_from_wheel_speeds(
                    self._wheel_speeds.Eval(context)
                )
                if self._wheel_speeds.HasValue(context)
                else np.zeros(3)
            )
        elif k >= 0 and np.any(delta) and t - start > 0.5 * _PERIOD_S:
            # delta holds the value of the previous update: step it to now.
            delta = self._coast_step(int(k), t - start - _PERIOD_S, delta)
        elif k < 0:
            delta = np.zeros(3)
        discrete_state.get_mutable_vector(self._sequence).SetFromVector(
            [k, start, over]
        )
        discrete_state.get_mutable_vector(self._coast).SetFromVector(delta)

    def _coast_step(self, k, t, delta):
        """One RK4 step of the update period of the coasting response, from
        `t` into motion `k`."""
        model = self._model
        h = _PERIOD_S

        def rate(t, delta):
            v = speed_profile(self._config, t)[0] * self._directions[k]
            return model.M_m_inv @ (
                model.reduced_bias(v) - model.reduced_bias(v + delta)
            )

        k1 = rate(t, delta)
        k2 = rate(t + 0.5 * h, delta + 0.5 * h * k1)
        k3 = rate(t + 0.5 * h, delta + 0.5 * h * k2)
        k4 = rate(t + h, delta + h * k3)
        return delta + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def reference(self, context):
        """Body velocity reference of the profile and its derivative (3
        each), and delta (3), the coasting response to the start velocity."""
        k, start, _ = context.get_discrete_state(self._sequence).value()
        delta = context.get_discrete_state(self._coast).value()
        if k < 0:
            return np.zeros(3), np.zeros(3), np.zeros(3)
        v, a = speed_profile(self._config, context.get_time() - start)
        direction = self._directions[int(k)]
        return v * direction, a * direction, delta

    def _calc_torques(self, context, output):
        v, a, _ = self.reference(context)
        model = self._model
        output.SetFromVector(
            model.torque_allocation() @ (model.M_m @ a + model.reduced_bias(v))
        )

    def _calc_speeds(self, context, output):
        v, _, delta = self.reference(context)
        output.SetFromVector(self._model.wheel_speeds_from_body_velocity(v + delta))
