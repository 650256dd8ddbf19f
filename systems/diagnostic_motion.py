"""Diagnostic motions (the thesis's `control_for_fault_detection` node).

A diagnostic motion is a straight motion from rest in one body direction:

- ``1a`` forward (+x), ``1b`` backward (-x), ``2a`` left (+y), ``2b`` right (-y).

It is driven at torque level by the nominal roll-mode model (feedforward
tau = A_m^+ (M_m v_ref_dot + B_m(v_ref))): a per-wheel speed loop would hide
a faulty wheel, because three wheels that track their speeds fix the body
velocity through the kinematics and the free wheel follows (docs/model.md).
The reference accelerates smoothly to the cruise speed, cruises, and
decelerates back to rest.
"""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.mecanum_model import MecanumModel

DIRECTIONS = {"1a": (1.0, 0.0), "1b": (-1.0, 0.0),
              "2a": (0.0, 1.0), "2b": (0.0, -1.0)}
#: The motion orthogonal to each direction (the thesis's second motion).
ORTHOGONAL = {"1a": "2a", "1b": "2b", "2a": "1a", "2b": "1b"}


@dataclasses.dataclass
class MotionConfig:
    """One diagnostic motion's speed profile."""
    #: Cruise speed [m/s].
    speed_mps: float = 0.2
    #: Duration of the smooth acceleration (and of the deceleration) [s].
    ramp_s: float = 1.0
    #: Duration at cruise speed [s].
    cruise_s: float = 2.0
    #: Rest after the motion, before the next one may start [s].
    rest_s: float = 1.0

    def validate(self) -> "MotionConfig":
        for field in ("speed_mps", "ramp_s", "cruise_s"):
            value = getattr(self, field)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"motion.{field} = {value!r} is invalid: "
                                 "must be > 0")
        if not (math.isfinite(self.rest_s) and self.rest_s >= 0):
            raise ValueError(f"motion.rest_s = {self.rest_s!r} is invalid: "
                             "must be >= 0")
        return self

    @property
    def duration_s(self) -> float:
        """From rest to rest, the rest period included."""
        return 2 * self.ramp_s + self.cruise_s + self.rest_s


def speed_profile(config: MotionConfig, t: float):
    """Reference speed and acceleration at time t into the motion: a
    smoothstep (C1) ramp up, cruise, ramp down, rest."""
    T, v = config.ramp_s, config.speed_mps
    if t <= 0.0:
        return 0.0, 0.0
    if t < T:
        s = t / T
        return v * s * s * (3 - 2 * s), v * 6 * s * (1 - s) / T
    t -= T
    if t < config.cruise_s:
        return v, 0.0
    t -= config.cruise_s
    if t < T:
        s = t / T
        return v * (1 - s * s * (3 - 2 * s)), -v * 6 * s * (1 - s) / T
    return 0.0, 0.0


class DiagnosticMotionController(LeafSystem):
    """Runs a sequence of diagnostic motions, at torque level.

    .. pydrake_system::

        name: DiagnosticMotionController
        input_ports:
        - motion_request
        output_ports:
        - wheel_torques
        - commanded_wheel_speeds
        - motion_index

    - ``motion_request`` (1, optional): index into the motion list of the
      next motion wanted after the current one (the supervisor's request);
      unconnected, the motions run back to back.
    - ``wheel_torques`` (4): the feedforward torques of the active motion.
    - ``commanded_wheel_speeds`` (4): H v_ref / r of the active motion, what
      the residual generator integrates.
    - ``motion_index`` (1): number of the active motion (0, 1, ...); after
      the last motion, -1.
    """

    def __init__(self, model: MecanumModel, directions, config=None,
                 start_time_s: float = 0.0):
        super().__init__()
        self._model = model
        self._config = (config or MotionConfig()).validate()
        for d in directions:
            if d not in DIRECTIONS:
                raise ValueError(f"diagnostic direction {d!r} is not one of "
                                 f"{', '.join(DIRECTIONS)}")
        self._directions = [np.array(DIRECTIONS[d] + (0.0,))
                            for d in directions]
        self._start = start_time_s
        self._allocation = np.linalg.pinv(model.A_m)
        self.DeclareVectorOutputPort("wheel_torques", 4, self._calc_torques)
        self.DeclareVectorOutputPort("commanded_wheel_speeds", 4,
                                     self._calc_speeds)
        self.DeclareVectorOutputPort("motion_index", 1, self._calc_index)

    def _phase(self, t):
        """(motion number or -1, time into that motion)."""
        local = t - self._start
        if local < 0:
            return -1, 0.0
        k = int(local // self._config.duration_s)
        if k >= len(self._directions):
            return -1, 0.0
        return k, local - k * self._config.duration_s

    def reference(self, t):
        """Body velocity reference and its derivative (3 each) at time t."""
        k, local = self._phase(t)
        if k < 0:
            return np.zeros(3), np.zeros(3)
        v, a = speed_profile(self._config, local)
        return v * self._directions[k], a * self._directions[k]

    def _calc_torques(self, context, output):
        v, a = self.reference(context.get_time())
        model = self._model
        output.SetFromVector(self._allocation @ (
            model.M_m @ a + model.reduced_bias(v)))

    def _calc_speeds(self, context, output):
        v, _ = self.reference(context.get_time())
        output.SetFromVector(self._model.wheel_speeds_from_body_velocity(v))

    def _calc_index(self, context, output):
        output.SetFromVector([self._phase(context.get_time())[0]])
