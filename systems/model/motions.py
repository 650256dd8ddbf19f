"""The diagnostic motions (thesis section 3.3): their body-frame directions,
the second motion orthogonal to each first one, and the speed profile that
the motion controller drives and the diagnosis predicts."""

import dataclasses

from systems.model.validation import check_fields

DIRECTIONS = {"1a": (1.0, 0.0), "1b": (-1.0, 0.0), "2a": (0.0, 1.0), "2b": (0.0, -1.0)}
#: The kind motion: a turn on the spot, asked by the hypothesis bank when it
#: has isolated a set but cannot tell a locked one from a lost one (a lost
#: diagonal pair pushed along its diagonal looks locked; a turn needs every
#: wheel to roll). Its wheels turn as fast as a translation's.
YAW = "3a"
#: The motion orthogonal to each direction (the thesis's second motion).
ORTHOGONAL = {"1a": "2a", "1b": "2b", "2a": "1a", "2b": "1b"}


@dataclasses.dataclass
class MotionConfig:
    """One diagnostic motion: a smooth ramp to the cruise speed, a cruise
    over a set distance, a ramp back to rest, and a rest.

    The cruise is set by its distance, not its duration: a fault's pose
    signature is, to first order, the velocity error that the ramp leaves
    (proportional to the speed) integrated over the time to the end of the
    motion, so it is proportional to ramp_s * speed + cruise distance and
    changes little with the speed."""

    #: Cruise speed [m/s].
    speed_mps: float = 0.2
    #: Duration of the smooth acceleration (and of the deceleration) [s].
    ramp_s: float = 0.25
    #: Distance covered at cruise speed [m] (0.6 s at 0.2 m/s).
    cruise_distance_m: float = 0.12
    #: Rest after the motion, before the next one may start [s].
    rest_s: float = 0.5

    def validate(self) -> "MotionConfig":
        check_fields(self, "motion.", ("speed_mps", "ramp_s", "cruise_distance_m"))
        check_fields(self, "motion.", ("rest_s",), ">= 0", lambda v: v >= 0)
        return self

    @property
    def cruise_s(self) -> float:
        return self.cruise_distance_m / self.speed_mps

    @property
    def moving_s(self) -> float:
        """From the start to the end of the ramp down (rest excluded)."""
        return 2 * self.ramp_s + self.cruise_s

    @property
    def duration_s(self) -> float:
        """From rest to rest, the rest period included."""
        return self.moving_s + self.rest_s

    @property
    def peak_acceleration_mps2(self) -> float:
        """The smoothstep ramp's largest acceleration, 1.5 speed / ramp_s."""
        return 1.5 * self.speed_mps / self.ramp_s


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
