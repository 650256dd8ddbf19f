"""Diagnostic excitations in the closed loop: short body motions that the
diagnosis asks of the navigation controller when its evidence is not there.

An excitation is a plan (`PLAN`, the planner's ``excitation`` output and the
controller's ``excitation`` input), fixed when it starts:

- a body direction d (one of `DIRECTIONS`: the four body axes, the two
  wheel diagonals and the yaw, each way), driven with the speed profile of
  a diagnostic motion (`systems.model.motions.speed_profile`: smoothstep up,
  cruise, smoothstep down) scaled to `ExcitationConfig.speed_mps` along a
  translation or `yaw_rate_radps` about the yaw;
- the body velocity v0 the robot had when it started, braked away with a
  smoothstep over `brake_s` (or longer, within `brake_acceleration_mps2`):
  the reference is v_ref(t) = v0 (1 - S(t / T_b)) + d p(t);
- the effectiveness e the controller believes each wheel has (0: a wheel it
  does not use).

The controller drives it at torque level with the believed-healthy wheels,

    tau_h = A_m,h^+ (M_m (a_ref + K (v_ref - v)) + B_m(v)) / e_h,

clipped to the torque limit: the feedforward of the nominal roll-mode model
(as the diagnostic motions, so that a fault shows as the pose error it
leaves) and a weak velocity loop K that keeps a faulty robot near its
reference. The hypothesis bank predicts each hypothesis's response to the
same law (`HypothesisBank.rollout`), which is how the planner chooses the
direction that separates the competing hypotheses most.
"""

import dataclasses
import math

import numpy as np
from pydrake.common.containers import namedview

from systems.model.mecanum_model import NUM_WHEELS, MecanumModel
from systems.model.motions import MotionConfig, speed_profile
from systems.model.validation import check_fields

#: The candidate directions: (name, body direction (ux, uy, w) per unit of
#: the profile, translation or yaw).
_DIAGONAL = 1.0 / math.sqrt(2.0)
DIRECTIONS = (
    ("+x", (1.0, 0.0, 0.0)),
    ("-x", (-1.0, 0.0, 0.0)),
    ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)),
    ("+x+y", (_DIAGONAL, _DIAGONAL, 0.0)),
    ("-x-y", (-_DIAGONAL, -_DIAGONAL, 0.0)),
    ("+x-y", (_DIAGONAL, -_DIAGONAL, 0.0)),
    ("-x+y", (-_DIAGONAL, _DIAGONAL, 0.0)),
    ("+yaw", (0.0, 0.0, 1.0)),
    ("-yaw", (0.0, 0.0, -1.0)),
)
DIRECTION_NAMES = tuple(name for name, _ in DIRECTIONS)

#: Why an excitation was asked for (the plan's ``reason`` code, 1-based).
REASONS = ("unisolated", "revision", "ambiguous", "kind", "health_check")

#: The plan: whether it runs, its start [s] and duration [s], the start
#: velocity v0 (3), the direction index (into `DIRECTIONS`), the wheels'
#: believed effectiveness (4, 0 = unused), the reason (1-based into
#: `REASONS`) and the number of excitations so far (this one included).
PLAN = namedview(
    "ExcitationPlan",
    [
        "active",
        "start",
        "duration",
        "v0_x",
        "v0_y",
        "v0_w",
        "direction",
        "e1",
        "e2",
        "e3",
        "e4",
        "reason",
        "count",
    ],
)
PLAN_SIZE = len(PLAN.get_fields())


@dataclasses.dataclass
class ExcitationConfig:
    """When the closed loop asks its wheels, and how hard."""

    #: Ask for excitations at all (off: the loop behaves as without them).
    enabled: bool = True
    #: A fault detected but not isolated for this long triggers one [s].
    isolation_bound_s: float = 0.3
    #: Revisions, ambiguities and kinds are asked only this long after the
    #: bank first detected a fault [s]: its onset's transient settles. (1 s
    #: before the bank restarted its fault hypotheses at a suspected onset,
    #: `bank.onset_restart_margin`: in the first 200 robustness runs the
    #: final set's delay p95 went 3.29 s -> 2.47 s with the restart, 2.02 s
    #: with it and 0.3 s.)
    onset_settle_s: float = 0.3
    #: Peak speed of a translation [m/s].
    speed_mps: float = 0.15
    #: Peak yaw rate of a turn [rad/s].
    yaw_rate_radps: float = 0.6
    #: Smoothstep ramps of the profile, up and down [s].
    ramp_s: float = 0.25
    #: Distance at cruise speed [m] (the turn cruises as long).
    cruise_distance_m: float = 0.05
    #: The start velocity is braked over this time at least [s].
    brake_s: float = 0.3
    #: ... and no harder than this [m/s^2] (the yaw rate at 3 rad/s^2 per
    #: m/s^2).
    brake_acceleration_mps2: float = 1.0
    #: Velocity loop gain on the reference [1/s].
    velocity_gain_per_s: float = 2.0
    #: Each excitation's hypotheses' predicted paths keep this clearance
    #: beyond the robot's radius to every obstacle and the wall [m].
    clearance_m: float = 0.05
    #: Excitations per run at most (every reason together).
    max_requests: int = 4
    #: Least time between the end of one and the start of the next [s].
    cooldown_s: float = 0.5
    #: Competing hypotheses scored per plan (the leader and the next ones).
    competitors: int = 3
    #: Ask once, at rest at the goal, before arrival is declared.
    health_check_at_goal: bool = False

    def validate(self) -> "ExcitationConfig":
        check_fields(
            self,
            "excitation.",
            (
                "speed_mps",
                "yaw_rate_radps",
                "ramp_s",
                "brake_s",
                "brake_acceleration_mps2",
            ),
        )
        check_fields(
            self,
            "excitation.",
            (
                "isolation_bound_s",
                "onset_settle_s",
                "cruise_distance_m",
                "velocity_gain_per_s",
                "clearance_m",
                "cooldown_s",
            ),
            ">= 0",
            lambda v: v >= 0,
        )
        check_fields(
            self,
            "excitation.",
            ("max_requests", "competitors"),
            "an integer >= 1",
            lambda v: v >= 1 and v == int(v),
        )
        return self

    @property
    def motion(self) -> MotionConfig:
        """The profile as a diagnostic motion without rest."""
        return MotionConfig(
            speed_mps=self.speed_mps,
            ramp_s=self.ramp_s,
            cruise_distance_m=self.cruise_distance_m,
            rest_s=0.0,
        )


class ExcitationLaw:
    """The reference and the torques of a plan (see the module doc), shared
    by the controller that drives it and the bank that predicts it."""

    def __init__(self, model: MecanumModel, config: ExcitationConfig):
        self.model = model
        self.config = config.validate()
        self._motion = config.motion
        self._scales = np.array([[1.0, 1.0, config.yaw_rate_radps / config.speed_mps]])
        self._directions = np.array([d for _, d in DIRECTIONS]) * self._scales
        self._limit = model.params.torque_limit_Nm

    def peak_wheel_speed_radps(self) -> float:
        """The fastest wheel speed of any direction's reference from rest
        [rad/s]: |H d| / r at the profile's peak."""
        H = self.model.H / self.model.params.wheel_radius_m
        return float(np.abs(self._directions @ H.T).max() * self.config.speed_mps)

    def duration(self, v0) -> float:
        """How long a plan starting at body velocity v0 runs [s]."""
        return max(self._motion.moving_s, self.brake_time(v0))

    def brake_time(self, v0) -> float:
        c = self.config
        speed = max(math.hypot(v0[0], v0[1]), abs(v0[2]) / 3.0)
        return max(c.brake_s, 1.5 * speed / c.brake_acceleration_mps2)

    def reference(self, direction: int, v0, brake_s: float, t: float):
        """v_ref and a_ref (3 each) at t into a plan."""
        speed, accel = speed_profile(self._motion, t)
        unit = self._directions[direction]  # per m/s of the profile
        v0 = np.asarray(v0, dtype=float)
        if t < brake_s:
            s = t / brake_s
            keep = 1.0 - s * s * (3 - 2 * s)
            slow = -6 * s * (1 - s) / brake_s
        else:
            keep = slow = 0.0
        return v0 * keep + unit * speed, v0 * slow + unit * accel

    def torques(self, plan, t: float, velocity) -> np.ndarray:
        """The commanded torques (4) of `plan` (a `PLAN` view) at time t for
        the measured body velocity `velocity` (3, or a stack (n, 3) with a
        torque row for each)."""
        e = np.array([plan.e1, plan.e2, plan.e3, plan.e4])
        v0 = (plan.v0_x, plan.v0_y, plan.v0_w)
        v_ref, a_ref = self.reference(
            int(plan.direction), v0, self.brake_time(v0), t - plan.start
        )
        return self.torques_for(e, v_ref, a_ref, velocity)

    def torques_for(self, e, v_ref, a_ref, velocity) -> np.ndarray:
        model = self.model
        healthy = tuple(int(i) for i in np.flatnonzero(e > 0))
        velocity = np.asarray(velocity, dtype=float)
        a = a_ref + self.config.velocity_gain_per_s * (v_ref - velocity)
        force = a @ model.M_m.T + model.reduced_bias(velocity)
        tau = np.zeros(velocity.shape[:-1] + (NUM_WHEELS,))
        tau[..., healthy] = (force @ model.torque_allocation(healthy).T) / e[
            list(healthy)
        ]
        return np.clip(tau, -self._limit, self._limit)
