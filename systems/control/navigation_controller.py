"""Fault-tolerant Navigation-Function controller (thesis 4.4, (4.12)-(4.16)).

The law is built on the reduced roll-mode dynamics of `systems.mecanum_model`
(M_m v_dot = A_m tau - B_m(v)) and the navigation function phi of
`systems.navigation_function`. With the kinematics q_dot = J_I(theta) V:

    u_d     = -k_NF J_I^T grad phi                            (4.14)
    u_d_dot = -k_NF (dJ_I^T/dt grad phi + J_I^T Hess phi q_dot)  (4.15)
    e_v     = V - u_d                                         (4.16)
    V_dot*  = u_d_dot - J_I^T grad phi - K e_v
    tau_h   = A_h^+ (M_m V_dot* + B_m(V))                     (4.12)-(4.13)

where A_h holds the columns of A_m of the wheels believed healthy. With the
Lyapunov function L = phi + |e_v|^2 / 2 this gives
L_dot = -k_NF |J_I^T grad phi|^2 - K |e_v|^2 in roll mode. (The thesis's
(4.13) writes the middle term as "+ u_d"; -J_I^T grad phi = u_d / k_NF is
the term that cancels the cross term of L_dot.) Beyond the thesis, u_d is
scaled down to a speed limit (`max_speed_mps`, with u_d_dot scaled
consistently): the slipping plant cannot brake from any speed in time.

Beyond the thesis, u_d is also scaled down so that the wheel speeds it asks
for, H u_d / r, stay below a share of the motors' no-load speed, and the
descent term of V_dot* is cut where it would drive a wheel past that cap
(`_descent_within_wheel_cap`: a barrier on each wheel's speed).

Two faulty wheels leave two torques for three degrees of freedom: the
controller tracks position only (phi without the heading term) and lets the
heading go. For the "adjacent" pairs the two remaining wheels can push in
any body direction and the position rows are tracked directly. For the
diagonal pairs (1&4, 2&3) both remaining wheels push along one body
direction d: the controller then steers like a hovercraft. From u_d it forms
the world acceleration it needs, a = du_d/dt + K_s (u_d - v) with a low
velocity gain K_s (`steer_velocity_gain`, 1/s: the axle damping alone
brakes the velocity across d with a 1.8 s time constant, and a gain well
above it lets a push-while-turning spin sustain itself), turns d (either
way along it) smoothly onto a with a turn rate within what the wheel-speed
cap leaves, and pushes along d with the component of a along d. The turn
fades out within a few centimetres of the goal (`steer_gate_m`), so the
robot comes to rest there instead of turning after the direction of a
vanishing demand. The push is clipped to the coast barriers (certified
law with `approach_coast_time_s` T > 0): for each obstacle and the wall,
h = d - T max(v_n, 0) (d the clearance, v_n the approach speed towards
it, the motion the pair may be unable to brake coasting about T v_n) is
kept by dh/dt >= -h / T, so the steering never pushes the robot's coast
into an obstacle while it turns after the demand.

A belief that leaves fewer than two degrees of freedom (three faulty
wheels, or a locked wheel and another faulty one) has nothing to navigate
with: the wheels believed healthy brake the body to rest (a diagonal pair
by its steering, with u_d = 0), rather than command nothing and let a
wrong belief coast the robot on.

A wheel whose rotor is locked (``wheel_locked``) rolls only if the body
velocity keeps it still, H_i v = 0: two degrees of freedom are left, the
centre of mass stays fully actuated (the robot translates along the locked
wheel's rolling direction and pivots about its contact), and the
controller tracks position on that constraint, like a two-fault case.
A wheel with effectiveness e in (0, 1) (``wheel_effectiveness``) counts as
healthy with e times its torque.

The certified law (`navigation: certified`) keeps that structure and
changes the velocity demand only:

    w       = (gamma_d / k) grad psi = grad gamma_d - (gamma_d / k) grad ln beta,
    u_d     = -(rate / 2) J_I^T w  (+ a saddle push, below)
    u_d_dot = -(rate / 2) (dJ_I^T/dt w + J_I^T (dw/dq) q_dot)
    V_dot*  = u_d_dot - J_I^T grad phi - K e_v,     grad phi = c w,

with psi = k ln(gamma_d) - ln(beta), c = beta (gamma_d^k + beta)^(-1-1/k)
> 0 and rate = `arrival_rate_per_s` (`two_fault_arrival_rate_per_s`
with two degrees of freedom left). k is the world's and goal's certified
exponent (navigation_function.certified_k: the smallest k of a ladder for
which a dense check finds no minimum of psi but the goal), the same in
every fault state; the gain schedule keeps its K. w is evaluated without
any power of gamma_d (no floating-point plateau for large k): it equals
2 (q - q_g) at the goal (so u_d ~ -rate (q - q_g) there: exponential
arrival, no creep), approaches grad gamma_d away from the obstacles, and
vanishes only at the goal and at psi's saddles. The same Lyapunov function
L = phi + |e_v|^2 / 2 gives, in roll mode,

    L_dot = grad phi . J_I (u_d + e_v) + e_v . (V_dot - u_d_dot)
          = c w . J_I u_d - K |e_v|^2 = -(rate / 2) c |w|^2 - K |e_v|^2 <= 0

(J_I is a rotation; the speed caps scale u_d by s in (0, 1] with u_d_dot
scaled consistently, which multiplies the first term by s). L decreases
until w = 0 and e_v = 0; w = 0 is the goal or a saddle of psi (no other
minimum, by the certification), whose stable manifold has measure zero.
A robot that starts on it (or slows near a saddle) is pushed off: where
|w| < `saddle_field_m` farther than `saddle_goal_distance_m` from the goal,
and the symmetric part of dw/dp (at a critical point (gamma_d / k) Hess psi)
has a negative eigenvalue with eigenvector v, u_d gains the world velocity
-sign(w . v) v `saddle_speed_mps` (1 - |w| / saddle_field_m). Its product
with w is <= 0, so the push adds c w . push <= 0 to L_dot: it never makes
L rise (its own rate is left out of u_d_dot, a bounded error the velocity
loop absorbs).

Away from the goal the demand is far above the speed limit (|w| ~ 2 |q -
q_g|), and for a large k the field turns away from an obstacle only within
a few centimetres of it (the repulsion (gamma_d / k) grad ln beta matters
only where the obstacle's factor is below about |q - q_g| rho / k): a robot
aimed at an obstacle would arrive there at the speed limit, too fast to stop
within that layer. The approach brake (`approach_deceleration_mps2` a)
scales u_d's translation by the largest s in (0, 1] with s n_j . J_I u_d <=
sqrt(2 a d_j) for each obstacle and the wall (n_j the unit direction towards
it, d_j the clearance), with s's rate in u_d_dot. It also keeps the coast
in the free space (`approach_coast_time_s` T): the segment from the robot
along s T J_I u_d meets no inflated obstacle and stays inside the inflated
wall. A robot that loses two wheels at speed coasts about that far (a
diagonal pair cannot brake along its free direction until it has turned;
the axle damping alone stops that motion within |v| x 1.8 s). The turn is
not scaled (it moves the robot's disc nowhere). s > 0 in the free space,
so it adds no equilibrium, and it multiplies the translation's share of
the first term of L_dot, as the speed caps do. The diagonal pairs'
steering, the locked wheel's constraint map and the speed caps act on this
u_d exactly as on the thesis's.

The demand is a generalized force on task rows T, C tau = s T M_m a* +
T B_m(v), allocated either as in the thesis (the least-squares torques,
scaled as a whole to the torque limit: `allocation: thesis`) or within the
floor's friction and the motors' speed-dependent torque
(`allocation: traction`, systems.control.allocation).
"""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.control.allocation import TractionAllocator
from systems.control.excitation import PLAN, PLAN_SIZE, ExcitationLaw
from systems.control.navigation_function import (
    NavigationFunction,
    Workspace,
    certified_k,
)
from systems.control.safety_filter import SafetyFilter, SafetyFilterConfig
from systems.model.angles import rotation_2d, wrap_angle
from systems.model.mecanum_model import MecanumModel, lock_bits
from systems.model.motor import MotorCurve
from systems.model.validation import check, check_fields

#: Torque allocations: the thesis's least squares, or traction-aware.
ALLOCATIONS = ("traction", "thesis")
#: Navigation laws: the thesis's (4.14) with the scheduled k, or the
#: certified law (a k per world and goal, the log-form descent field).
NAVIGATIONS = ("thesis", "certified")
#: A wheel believed to deliver less than this share of its command counts
#: as lost (its torque is not worth using).
_MIN_EFFECTIVENESS = 0.05


@dataclasses.dataclass
class GainSet:
    """Navigation-function exponent k, gradient gain k_NF and velocity gain K."""

    #: Exponent k of the navigation function (larger: flatter far from the
    #: goal).
    k: float
    #: Gradient gain k_NF: the desired velocity is u_d = -k_NF J^T grad phi
    #: (phi is dimensionless: [m^2/s] on the position, [rad^2/s] on the
    #: heading).
    k_nf: float
    #: Velocity gain K of the torque loop [1/s].
    K: float

    def validate(self, name: str) -> "GainSet":
        check_fields(self, f"{name}.", ("k", "k_nf", "K"))
        return self


def _nominal():
    return GainSet(k=2.0, k_nf=2.5, K=50.0)


def _one_fault():
    return GainSet(k=1.2, k_nf=9.0, K=190.0)


def _two_faults():
    return GainSet(k=2.0, k_nf=2.0, K=10.0)


@dataclasses.dataclass
class ControllerConfig:
    """Gain schedule (by the number of wheels believed faulty) and timing.

    The one-fault gains are the thesis's; the nominal and two-fault gains
    differ from it (`thesis_gain_preset()` holds the thesis's three sets and
    its docstring says why). The two-fault gains serve every case with two
    degrees of freedom left (two faulty wheels, or one locked wheel).
    `heading_kp` and `heading_kd` [1/s^2, 1/s] steer the diagonal two-fault
    case."""

    #: Gains while no wheel is believed faulty.
    nominal: GainSet = dataclasses.field(default_factory=_nominal)
    #: Gains with one wheel believed faulty.
    one_fault: GainSet = dataclasses.field(default_factory=_one_fault)
    #: Gains with two wheels believed faulty (position control only).
    two_faults: GainSet = dataclasses.field(default_factory=_two_faults)
    #: Controller sample period [s] (zero-order hold on the torque command).
    period_s: float = 0.005
    #: Speed limit on the desired velocity u_d [m/s] (the youBot's top
    #: speed is about 0.8 m/s): keeps the robot able to brake while slipping.
    max_speed_mps: float = 0.8
    #: The speed limit with two degrees of freedom left (two faulty wheels,
    #: or a locked one) [m/s]: two wheels brake along few directions (a
    #: diagonal pair along one, the others after a turn). It applies once
    #: the pair is believed; the robot covers the diagnosis's delay at the
    #: speed it had (docs/active_diagnosis.md).
    two_fault_max_speed_mps: float = 0.4
    #: Cap on the wheel speeds that u_d asks for, as a share of the motors'
    #: no-load speed (the rest is headroom for the velocity error and for
    #: the torque, which falls to zero at the no-load speed).
    max_wheel_speed_fraction: float = 0.7
    #: Heading loop of the diagonal two-fault case: stiffness [1/s^2]
    #: (critically damped at 2 rad/s with heading_kd: a turn well within the
    #: traction limits).
    heading_kp: float = 4.0
    #: Heading loop of the diagonal two-fault case: damping [1/s].
    heading_kd: float = 4.0
    #: The diagonal pair's turn is weighted by r^4 / (1 + r^4), r = (distance
    #: to the goal) / steer_gate_m [m]: full far away, 0.17 at 2 cm, off at
    #: the goal (no turning after the direction of a vanishing demand).
    steer_gate_m: float = 0.03
    #: The diagonal pair may always turn this fast [rad/s], even when the
    #: wheel-speed cap leaves less.
    min_turn_rate_radps: float = 0.3
    #: Velocity gain of the diagonal pair [1/s] (see the module docstring).
    steer_velocity_gain: float = 1.0
    #: Torque allocation: "traction" (within friction and motor limits) or
    #: "thesis" (least squares, scaled to the torque limit).
    allocation: str = "traction"
    #: Traction allocation: predicted contact forces stay within
    #: (1 - friction_margin) mu_s F_N.
    friction_margin: float = 0.1
    #: Navigation law: "certified" (the default: k chosen per world and goal
    #: so that phi has no minimum but the goal, u_d along the log form's
    #: descent field, saddles left, approach brake; module docstring) or
    #: "thesis" (u_d = -k_NF J^T grad phi with the gain schedule's k, which
    #: stalls at phi's other minima; reproduces the thesis).
    navigation: str = "certified"
    #: Certified law: u_d = -(arrival_rate / 2) J^T w, i.e. -arrival_rate
    #: (q - q_g) near the goal [1/s] (then capped by the speed limits).
    arrival_rate_per_s: float = 2.0
    #: Certified law: the arrival rate with two degrees of freedom left (two
    #: faulty wheels, or a locked one) [1/s]. The diagonal pairs' steering
    #: cannot turn after a faster demand: at 2/s scenario 3 ends in a spin
    #: 2 cm from its goal; at 1/s it arrives.
    two_fault_arrival_rate_per_s: float = 1.0
    #: Certified law: where the position part of w is below this [m] (the
    #: demand below arrival_rate * saddle_field_m / 2) farther than
    #: saddle_goal_distance_m from the goal and psi curves down, the robot is
    #: pushed off the saddle along the negative eigen-direction.
    saddle_field_m: float = 0.1
    #: Certified law: no saddle escape this close to the goal [m].
    saddle_goal_distance_m: float = 0.05
    #: Certified law: the escape push's speed on the saddle [m/s] (fading
    #: linearly to 0 where |w| reaches saddle_field_m).
    saddle_speed_mps: float = 0.1
    #: Certified law: the approach brake's deceleration [m/s^2]. u_d's
    #: translation (as one scale s in (0, 1]) is slowed so that its approach
    #: speed to each obstacle and to the wall is at most sqrt(2 a d), d the
    #: clearance: the robot can stop before contact, although the field of a
    #: large k turns away from an obstacle only within a few centimetres of
    #: it (module docstring). Below the healthy robot's least braking (1.83
    #: m/s^2, docs/safety_filter.md); 0 turns the brake off.
    approach_deceleration_mps2: float = 1.0
    #: Certified law: the approach brake's coasting time [s]. u_d's
    #: translation is also slowed so that the straight coast of T times it
    #: stays in the free space (an exponential coast of time constant T
    #: covers that distance): a diagonal pair that fails while the robot
    #: moves along its free direction cannot brake (the axle damping alone
    #: slows that motion until a turn brings the push axis round; its
    #: translational time constants are 1.76 s and 1.79 s, so at 1.8 s the
    #: segment covers the whole coast of a robot that no wheel brakes, and
    #: the pair's coast barriers use the same T). 0 turns it off.
    approach_coast_time_s: float = 1.8
    #: Traction allocation: the stopping-distance safety filter
    #: (systems.control.safety_filter, docs/safety_filter.md) on or off (off
    #: by default until the studies have measured it).
    safety_filter: bool = False
    #: The safety filter's parameters.
    safety: SafetyFilterConfig = dataclasses.field(default_factory=SafetyFilterConfig)

    def validate(self) -> "ControllerConfig":
        self.nominal.validate("controller.nominal")
        self.one_fault.validate("controller.one_fault")
        self.two_faults.validate("controller.two_faults")
        check_fields(
            self,
            "controller.",
            (
                "period_s",
                "max_speed_mps",
                "two_fault_max_speed_mps",
                "max_wheel_speed_fraction",
                "heading_kp",
                "heading_kd",
                "steer_gate_m",
                "steer_velocity_gain",
                "min_turn_rate_radps",
                "arrival_rate_per_s",
                "two_fault_arrival_rate_per_s",
                "saddle_field_m",
                "saddle_goal_distance_m",
            ),
        )
        check(
            "controller.saddle_speed_mps",
            self.saddle_speed_mps,
            ">= 0 m/s",
            lambda v: v >= 0,
        )
        check(
            "controller.approach_deceleration_mps2",
            self.approach_deceleration_mps2,
            ">= 0 m/s^2",
            lambda v: v >= 0,
        )
        check(
            "controller.approach_coast_time_s",
            self.approach_coast_time_s,
            ">= 0 s",
            lambda v: v >= 0,
        )
        check(
            "controller.friction_margin",
            self.friction_margin,
            "in [0, 1)",
            lambda v: 0 <= v < 1,
        )
        if not isinstance(self.safety_filter, bool):
            raise ValueError(
                f"controller.safety_filter = {self.safety_filter!r} is invalid: "
                "must be true or false"
            )
        self.safety.validate("controller.safety")
        if self.allocation not in ALLOCATIONS:
            raise ValueError(
                f"controller.allocation = {self.allocation!r} is invalid: must be "
                f"one of {', '.join(ALLOCATIONS)}"
            )
        if self.navigation not in NAVIGATIONS:
            raise ValueError(
                f"controller.navigation = {self.navigation!r} is invalid: must be "
                f"one of {', '.join(NAVIGATIONS)}"
            )
        return self


def thesis_gain_preset() -> ControllerConfig:
    """The thesis's controller (section 5.3): its allocation (least squares,
    scaled to the torque limit) and gains, nominal (k, k_NF, K) = (2, 2, 50),
    one faulty wheel (1.2, 9, 190), two faulty wheels (1.3, 120, 5).

    Measured in this plant:
    - the nominal set reaches scenario 1's goal (29.5 s), but its largest
      friction load is 91 % of mu_s F_N (at the start), so no wheel ever
      slips. The thesis reports slip in scenario 1. k_NF = 2.5 reproduces it
      with the thesis's allocation (at the start transient, not at t = 16 s
      as in the thesis) and is the default;
    - the one-fault set works (every single fault at t = 5 s reaches the
      goal pose) and is the default;
    - the two-fault set (k_NF = 120, K = 5) asks for far more speed than the
      robot can brake from while slipping. Before the wheel-speed cap on u_d
      it drove scenario 3 into the wall; now it reaches the goal position
      (14.1 s) with wheels slipping 7 % of the time (235 slip events). The
      default (2, 2, 10) does not slip.
    """
    return ControllerConfig(
        nominal=GainSet(2.0, 2.0, 50.0),
        one_fault=GainSet(1.2, 9.0, 190.0),
        two_faults=GainSet(1.3, 120.0, 5.0),
        allocation="thesis",
        navigation="thesis",
    )


def camera_gain_preset() -> ControllerConfig:
    """The default gains for pose feedback from 30 Hz pose samples: the
    ceiling camera's, or a pose source's over the drive's link
    (`diagrams.hardware`, whose velocity comes from the wheel encoders).

    The exponents k and gradient gains k_NF are the defaults'; the velocity
    gain K is 10 in every fault state. The velocity error comes from a filter
    of 30 Hz camera poses, which lags the true velocity by tens of
    milliseconds, and K sets the bandwidth of that loop. Measured in the
    camera loop (vision/, 640 px at 30 Hz):
    - nominal K = 50 oscillates: the lab run chatters in slip and misses its
      goal; K = 15 settles scenario 1 but limit-cycles at the lab goal (about
      300 slip events in 20 s); K = 10 reaches both (0 and 4 slip events);
    - one fault: K = 190 is far beyond what the camera can close; with
      K = 10 (k_NF = 9) scenario 2 reaches its goal in 14.7 s, 5 slip events;
      K = 20 doubles the slip events;
    - two faults: the default (2, 2, 10) already has K = 10.
    """
    default = ControllerConfig()
    return dataclasses.replace(
        default,
        nominal=dataclasses.replace(default.nominal, K=10.0),
        one_fault=dataclasses.replace(default.one_fault, K=10.0),
        two_faults=dataclasses.replace(default.two_faults, K=10.0),
    )


def _gain_schedule(config: ControllerConfig) -> tuple[GainSet, GainSet, GainSet]:
    """The gains by the number of wheels believed faulty (0, 1, 2)."""
    return (config.nominal, config.one_fault, config.two_faults)


@dataclasses.dataclass(slots=True)
class _FaultSetup:
    """What the law needs of one fault belief, computed once per belief."""

    #: Believed effectiveness (0 where faulty) and 1 / e (0 where faulty).
    e: np.ndarray
    inverse_e: np.ndarray
    #: Lock bits of the wheels believed locked.
    bits: int
    #: The gains and navigation function of the gain schedule's entry, and
    #: the certified law's rate / 2.
    gains: GainSet
    nf: NavigationFunction
    half_rate: float
    #: The speed limit [m/s] (`two_fault_max_speed_mps` with two degrees of
    #: freedom left).
    max_speed: float
    #: The wheels believed healthy (0-based).
    healthy: list
    #: The locked-wheel velocity map (3 x 2) or None.
    on_lock: np.ndarray | None
    #: A diagonal pair that steers (`_steer`), and whether the heading is
    #: free (two faults, no lock).
    steer: bool
    free_heading: bool
    #: The task's name (the allocator's cache key), T and C = T A_m.
    task: tuple
    T: np.ndarray
    C: np.ndarray
    #: (2k x 8): (accel, V, w uy, w ux) -> (d1 = T M_m accel, d0 = T B_m(V)).
    demand_map: np.ndarray
    #: The delivered-torque interval below the motors' knee speed.
    lower: np.ndarray
    upper: np.ndarray


@dataclasses.dataclass(frozen=True)
class _RestSetup:
    """A belief that leaves fewer than two degrees of freedom (three faulty
    wheels, or a locked wheel and another faulty one): nothing to navigate
    with, and the wheels believed healthy brake the body to rest, the
    velocity loop M_m v_dot = -K M_m v on their least-squares torques. Zero
    torque would let the robot coast on, into whatever lies ahead, when the
    belief is wrong (a lost pair believed locked); if it is right the
    locked wheels hold the body nearly still and the brake asks little."""

    #: (4 x 3): the believed-healthy wheels' commands per generalized force
    #: (least squares of their columns of A_m scaled by e, in the metric of
    #: M_m^-1; 0 elsewhere).
    allocation: np.ndarray
    #: The velocity loop's gain K [1/s].
    gain: float
    #: When the wheels left are a diagonal pair (the other two believed
    #: locked): the setup of that pair with the others lost, whose
    #: hovercraft steering brakes to rest instead (`_stop_acceleration`):
    #: the pair cannot brake the motion across its push axis without
    #: turning the axis onto it.
    steer: "_FaultSetup | None" = None


def navigation_functions(
    workspace: Workspace,
    goal,
    robot_radius_m: float,
    config: ControllerConfig,
    *,
    control_heading: bool = True,
    allow_blocked_passages: bool = False,
) -> tuple[NavigationFunction, NavigationFunction, NavigationFunction]:
    """The controller's navigation function for 0, 1 and 2 faulty wheels:
    the exponent k of that fault count's gains (`navigation: thesis`) or the
    world's and goal's certified k for all (`navigation: certified`,
    systems.control.navigation_function.certified_k); two faults (and
    `control_heading` False) track position only."""
    k_world = None
    if config.navigation == "certified":
        k_world = certified_k(
            workspace,
            goal,
            robot_radius_m,
            allow_blocked_passages=allow_blocked_passages,
        )
    return tuple(
        NavigationFunction(
            workspace,
            goal,
            robot_radius_m,
            k=gains.k if k_world is None else k_world,
            heading_weight=1.0 if (control_heading and n_faults < 2) else 0.0,
            allow_blocked_passages=allow_blocked_passages,
        )
        for n_faults, gains in enumerate(_gain_schedule(config))
    )


class NavigationFunctionController(LeafSystem):
    """Gain-scheduled, fault-tolerant Navigation-Function controller.

    .. pydrake_system::

        name: NavigationFunctionController
        input_ports:
        - pose
        - body_velocity
        - fault_state
        - wheel_effectiveness (optional)
        - wheel_locked (optional)
        - excitation (optional)
        output_ports:
        - torque_command
        - safety

    - ``pose`` (3): measured x, y, theta; ``body_velocity`` (3): ux, uy, w.
    - ``fault_state`` (4): 1 for each wheel believed faulty, i.e. giving no
      usable torque (at most two; a fault isolator's output).
    - ``wheel_effectiveness`` (4, optional): the believed share e of the
      commanded torque each wheel delivers, in [0, 1] (an effectiveness
      estimator's output, or the oracle's truth). Unconnected: 1. A wheel
      with e < 0.05 counts as faulty; 0.05 <= e < 1 as healthy and weaker.
    - ``wheel_locked`` (4, optional): 1 for each wheel believed locked (its
      rotor stuck); such a wheel counts as faulty and constrains the motion.
      Unconnected: none.
    - ``excitation`` (optional, `systems.control.excitation.PLAN`): a
      diagnostic excitation asked by an excitation planner; while one runs,
      the torques are its law's (`excitation_law`) instead of the
      navigation's. Unconnected (or without a law): never.
    - ``torque_command`` (4, N m): zero-order hold of the command computed
      every `period_s`; zero on the wheels believed faulty. With the thesis
      allocation it is scaled down as a whole to the torque limit; with the
      traction allocation each wheel's command is within what its motor can
      give at its speed (divided by its e) and the predicted contact forces
      are within the friction margin.
    - ``safety`` (2): whether the safety filter changed the last command (1)
      and the least barrier value h_min [m] (NaN without the filter:
      the thesis allocation or ``safety_filter: false``).
    """

    def __init__(
        self,
        model: MecanumModel,
        workspace: Workspace,
        goal,
        config: ControllerConfig | None = None,
        *,
        control_heading: bool = True,
        allow_blocked_passages: bool = False,
        feedback_latency_s: float = 0.0,
        excitation_law: ExcitationLaw | None = None,
    ):
        super().__init__()
        self._model = model
        self._excitation_law = excitation_law
        self._config = (config or ControllerConfig()).validate()
        self._limit = model.params.torque_limit_Nm
        self._motor = MotorCurve(model.params)
        self._wheel_speed_map = model.H / model.params.wheel_radius_m
        self._inv_radius = 1.0 / model.params.wheel_radius_m
        self._lever = np.abs(model.H[:, 2]).max()  # a + b
        # Below this wheel speed the current limit is the only bound.
        self._knee = self._motor.no_load_speed * max(
            0.0, 1.0 - self._limit / self._motor.stall_torque
        )
        self._wheel_speed_cap = (
            self._config.max_wheel_speed_fraction * self._motor.no_load_speed
        )
        traction = self._config.allocation == "traction"
        filtered = traction and self._config.safety_filter
        self._allocator = (
            TractionAllocator(
                model,
                self._config.friction_margin,
                barrier_rows=len(workspace.obstacles) + 1 if filtered else 0,
            )
            if traction
            else None
        )
        # The barriers see the feedback's latency plus the zero-order hold.
        self._safety = (
            SafetyFilter(
                self._allocator,
                workspace,
                model.params.robot_radius_m,
                self._config.safety,
                feedback_latency_s + self._config.period_s,
                goal,
            )
            if filtered
            else None
        )
        # (filter active, least barrier value [m]) of the last sample.
        self._safety_sample = (0.0, math.nan)
        self._gains = _gain_schedule(self._config)
        self._certified = self._config.navigation == "certified"
        # The approach brake's barriers (certified law): (centre, inflated
        # radius, +1 for an obstacle, -1 for the wall).
        rr = model.params.robot_radius_m
        self._brake_geometry = (
            tuple(
                (ob.center[0], ob.center[1], ob.radius + rr, 1.0)
                for ob in workspace.obstacles
            )
            + ((workspace.center[0], workspace.center[1], workspace.radius - rr, -1.0),)
            if self._certified
            and (
                self._config.approach_deceleration_mps2 > 0.0
                or self._config.approach_coast_time_s > 0.0
            )
            else ()
        )
        self._nf = navigation_functions(
            workspace,
            goal,
            model.params.robot_radius_m,
            self._config,
            control_heading=control_heading,
            allow_blocked_passages=allow_blocked_passages,
        )
        self._tasks = {}
        # Fault setups by belief, and by the raw fault inputs of _update.
        self._setups = {}
        self._setups_of_inputs = {}
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._velocity = self.DeclareVectorInputPort("body_velocity", 3)
        self._faults = self.DeclareVectorInputPort("fault_state", 4)
        self._effectiveness = self.DeclareVectorInputPort("wheel_effectiveness", 4)
        self._locked = self.DeclareVectorInputPort("wheel_locked", 4)
        self._excitation = self.DeclareVectorInputPort("excitation", PLAN_SIZE)
        self._torques = self.DeclareDiscreteState(4)
        self.DeclarePeriodicDiscreteUpdateEvent(
            self._config.period_s, 0.0, self._update
        )
        self.DeclareStateOutputPort("torque_command", self._torques)
        self._safety_state = self.DeclareDiscreteState(np.array([0.0, math.nan]))
        self.DeclareStateOutputPort("safety", self._safety_state)

    @property
    def allocator(self) -> TractionAllocator | None:
        """The traction allocator (None with the thesis allocation)."""
        return self._allocator

    def navigation_function(self, n_faults: int = 0) -> NavigationFunction:
        return self._nf[n_faults]

    def check_start(self, pose):
        """Raises ValueError if `pose` is not a valid start (see
        NavigationFunction.check_start)."""
        for nf in self._nf:
            nf.check_start(pose)

    @property
    def wheel_speed_cap_radps(self) -> float:
        """The cap on the wheel speeds that its demands ask for [rad/s]."""
        return self._wheel_speed_cap

    @property
    def period_s(self) -> float:
        """The period of its updates: ``torque_command`` is held between
        them [s]."""
        return self._config.period_s

    @property
    def excitation_law(self) -> ExcitationLaw | None:
        """The law of the diagnostic excitations it drives (None: it takes
        none)."""
        return self._excitation_law

    def _update(self, context, discrete_state):
        if self._excitation_law is not None and self._excitation.HasValue(context):
            plan = self._excitation.Eval(context)
            t = context.get_time()
            if plan[0] > 0.5 and t < plan[1] + plan[2]:
                # A diagnostic excitation (systems.control.excitation) instead
                # of the navigation law while it runs.
                tau = self._excitation_law.torques(
                    PLAN(plan), t, self._velocity.Eval(context)
                )
                discrete_state.get_mutable_vector(self._torques).SetFromVector(tau)
                discrete_state.get_mutable_vector(self._safety_state).SetFromVector(
                    (0.0, math.nan)
                )
                return
        faults = self._faults.Eval(context)
        effectiveness = (
            self._effectiveness.Eval(context)
            if self._effectiveness.HasValue(context)
            else None
        )
        locked = self._locked.Eval(context) if self._locked.HasValue(context) else None
        key = (
            faults.tobytes(),
            None if effectiveness is None else effectiveness.tobytes(),
            None if locked is None else locked.tobytes(),
        )
        try:
            setup = self._setups_of_inputs[key]
        except KeyError:
            setup = self._setups_of_inputs[key] = self._setup(
                tuple(int(i) for i in np.flatnonzero(faults > 0.5)),
                effectiveness,
                ()
                if locked is None
                else tuple(int(i) for i in np.flatnonzero(locked > 0.5)),
            )
        self._safety_sample = (0.0, math.nan)
        tau = self._law(setup, self._pose.Eval(context), self._velocity.Eval(context))
        discrete_state.get_mutable_vector(self._torques).SetFromVector(tau)
        discrete_state.get_mutable_vector(self._safety_state).SetFromVector(
            self._safety_sample
        )

    # ------------------------------------------------------------- the law
    def compute_torques(
        self, pose, velocity, faulty=(), effectiveness=None, locked=()
    ) -> np.ndarray:
        """Torque command (4) for a measured pose, body velocity, the
        0-based indices of the wheels believed faulty, the believed
        effectiveness per wheel (4, or None: 1) and the 0-based indices of
        the wheels believed locked."""
        return self._law(
            self._setup(faulty, effectiveness, locked),
            pose,
            np.asarray(velocity, dtype=float),
        )

    def _setup(self, faulty, effectiveness, locked) -> _FaultSetup | _RestSetup:
        """The fault setup of a belief (cached): a _RestSetup when fewer
        than two degrees of freedom are left."""
        key = (
            tuple(faulty),
            None if effectiveness is None else tuple(effectiveness),
            tuple(locked),
        )
        if key not in self._setups:
            self._setups[key] = self._fault_setup(faulty, effectiveness, locked)
        return self._setups[key]

    def _law(self, setup: _FaultSetup | _RestSetup, pose, velocity) -> np.ndarray:
        """(4.12)-(4.16) for one fault setup; on Python floats where the
        numbers are few (each numpy call costs about a microsecond)."""
        if type(setup) is _RestSetup:
            if setup.steer is not None:
                return self._stop(setup.steer, pose, velocity)
            return self._rest_torques(setup, velocity)
        gains = setup.gains
        c, s = math.cos(pose[2]), math.sin(pose[2])
        ux, uy, w = velocity.tolist()
        if self._certified:
            d0, d1, d2, e0, e1, e2, f0, f1, f2 = self._certified_demand(
                setup.nf, setup.half_rate, pose, c, s, ux, uy, w
            )
        else:
            k_nf = gains.k_nf
            _, g0, g1, g2, h00, h01, h02, h11, h12, h22 = setup.nf.derivative_terms(
                pose
            )
            # q_dot = J_I V, and Hess phi q_dot.
            qx, qy = c * ux - s * uy, s * ux + c * uy
            hx = h00 * qx + h01 * qy + h02 * w
            hy = h01 * qx + h11 * qy + h12 * w
            hw = h02 * qx + h12 * qy + h22 * w
            # descent = -J_I^T grad phi; dJ_I^T/dtheta grad phi = (-s g0 + c g1,
            # -c g0 - s g1, 0).
            d0, d1, d2 = -(c * g0 + s * g1), -(-s * g0 + c * g1), -g2
            # u_d = k_nf descent and its rate.
            e0, e1, e2 = k_nf * d0, k_nf * d1, k_nf * d2
            f0 = -k_nf * (w * (-s * g0 + c * g1) + (c * hx + s * hy))
            f1 = -k_nf * (w * (-c * g0 - s * g1) + (-s * hx + c * hy))
            f2 = -k_nf * hw
        on_lock = setup.on_lock
        spin = w if setup.free_heading else 0.0
        if (
            on_lock is None
            and not setup.steer
            and self._within_speed_caps(e0, e1, e2, spin, setup.max_speed)
        ):
            # u_d_dot + descent - K (V - u_d), elementwise as numpy would.
            K = gains.K
            a0 = f0 + d0 - K * (ux - e0)
            a1 = f1 + d1 - K * (uy - e1)
            a2 = f2 + d2 - K * (w - e2)
            push = (d0, d1, d2)
        else:
            descent = np.array((d0, d1, d2))
            u_d, u_d_dot = np.array((e0, e1, e2)), np.array((f0, f1, f2))
            if on_lock is not None:
                # The body velocity with this centre-of-mass velocity that
                # keeps the locked wheel still (a constant linear map).
                u_d, u_d_dot = on_lock @ u_d[:2], on_lock @ u_d_dot[:2]
            u_d, u_d_dot = self._limit_speed(u_d, u_d_dot, spin, setup.max_speed)
            push = descent
            if on_lock is not None:
                accel = on_lock @ (u_d_dot + descent - gains.K * (velocity - u_d))[:2]
                push = on_lock @ descent[:2]
            elif setup.steer:
                accel = self._steer(setup.healthy, pose, velocity, u_d, u_d_dot)
                push = None
            else:
                accel = u_d_dot + descent - gains.K * (velocity - u_d)
            a0, a1, a2 = accel.tolist()
        if push is not None:
            a0, a1, a2 = self._descent_within_wheel_cap(
                a0, a1, a2, push, ux, uy, w, gains.K
            )
        demand = setup.demand_map @ np.array((a0, a1, a2, ux, uy, w, w * uy, w * ux))
        if not math.isfinite(demand.sum()):
            # Outside the free space (a collision) phi is undefined: brake
            # to rest with the velocity loop rather than coast on.
            return self._stop(setup, pose, velocity)
        return self._allocate(setup, demand, pose, velocity, ux, uy, w)

    def _stop(self, setup: _FaultSetup, pose, velocity) -> np.ndarray:
        """The commands of `_stop_acceleration`."""
        a0, a1, a2 = self._stop_acceleration(setup, pose, velocity).tolist()
        ux, uy, w = velocity.tolist()
        demand = setup.demand_map @ np.array((a0, a1, a2, ux, uy, w, w * uy, w * ux))
        return self._allocate(setup, demand, pose, velocity, ux, uy, w)

    def _allocate(self, setup: _FaultSetup, demand, pose, velocity, ux, uy, w):
        """The commands of a demand (d1 = T M_m accel, d0 = T B_m(V))."""
        k = setup.T.shape[0]
        d1, d0 = demand[:k], demand[k:]
        if self._allocator is None:
            return self._thesis_allocation(setup.C, d1 + d0, setup.healthy, setup.e)
        return self._traction_allocation(setup, d1, d0, pose, velocity, ux, uy, w)

    def _rest_torques(self, setup: _RestSetup, velocity) -> np.ndarray:
        """The commands that brake the body to rest with the wheels of a
        `_RestSetup`, scaled as a whole to the torque limit and, with the
        traction allocation, to the friction box of the roll mode without a
        lock (`TractionAllocator.friction_scale`): if the belief is wrong
        (a lost wheel believed locked) every wheel rolls, and a brake beyond
        the box would make the healthy ones slip; if it is right the locked
        wheels hold the body and the brake asks little."""
        model = self._model
        force = model.M_m @ (-setup.gain * velocity) + model.reduced_bias(velocity)
        tau = self._scaled_to_limit(setup.allocation @ force)
        if self._allocator is not None:
            tau *= self._allocator.friction_scale(tau, velocity)
        return tau

    def _scaled_to_limit(self, tau) -> np.ndarray:
        """`tau` scaled as a whole (in place) so that no wheel exceeds the
        torque limit."""
        largest = np.abs(tau).max()
        if largest > self._limit:
            tau *= self._limit / largest
        return tau

    def _stop_acceleration(self, setup: _FaultSetup, pose, velocity) -> np.ndarray:
        """The body acceleration of a velocity loop to rest (u_d = 0) in the
        believed fault state: on the locked wheel's constraint, or the
        diagonal pair's steering towards rest."""
        rest = np.zeros(3)
        if setup.on_lock is not None:
            return setup.on_lock @ (-setup.gains.K * velocity)[:2]
        if setup.steer:
            return self._steer(setup.healthy, pose, velocity, rest, rest)
        return -setup.gains.K * velocity

    def _certified_demand(self, nf: NavigationFunction, rate, pose, c, s, ux, uy, w):
        """The certified law's (descent, u_d, u_d_dot) before the speed caps,
        as 9 floats: u_d = -rate J_I^T w (`rate` half the arrival rate, w the
        log-form descent field,
        NavigationFunction.descent_terms), its rate from dw/dq q_dot,
        descent = -J_I^T grad phi = -c J_I^T w, plus the saddle escape on
        u_d (module docstring)."""
        cc, w0, w1, w2, D00, D01, D02, D10, D11, D12, D22 = nf.descent_terms(pose)
        qx, qy = c * ux - s * uy, s * ux + c * uy
        hx = D00 * qx + D01 * qy + D02 * w
        hy = D10 * qx + D11 * qy + D12 * w
        b0, b1 = c * w0 + s * w1, -s * w0 + c * w1  # J_I^T w
        e0, e1, e2 = -rate * b0, -rate * b1, -rate * w2
        f0 = -rate * (w * b1 + (c * hx + s * hy))
        f1 = -rate * (-w * b0 + (-s * hx + c * hy))
        f2 = -rate * D22 * w
        m2 = w0 * w0 + w1 * w1
        cfg = self._config
        if m2 < cfg.saddle_field_m**2 and cfg.saddle_speed_mps > 0.0:
            goal = nf.goal
            if (pose[0] - goal[0]) ** 2 + (
                pose[1] - goal[1]
            ) ** 2 > cfg.saddle_goal_distance_m**2:
                push = self._saddle_push(w0, w1, D00, 0.5 * (D01 + D10), D11, m2)
                if push is not None:
                    px, py = push
                    e0 += c * px + s * py
                    e1 += -s * px + c * py
        if self._brake_geometry:
            e0, e1, e2, f0, f1, f2 = self._approach_brake(
                pose, c, s, ux, uy, w, e0, e1, e2, f0, f1, f2
            )
        return -cc * b0, -cc * b1, -cc * w2, e0, e1, e2, f0, f1, f2

    def _approach_brake(self, pose, c, s, ux, uy, w, e0, e1, e2, f0, f1, f2):
        """The certified u_d = (e0, e1, e2) and its rate (f0, f1, f2), their
        translation scaled by the approach brake's s in (0, 1]: the largest
        s with

        - an approach speed s (n_j . v_d) <= sqrt(2 a d_j) to every obstacle
          and the wall (n_j the unit world direction towards it, d_j the
          clearance, v_d the world velocity of u_d), and
        - a coast that stays in the free space: the segment from the
          position p along s T v_d (T = approach_coast_time_s, the distance
          an exponential coast of time constant T covers) touches no
          inflated obstacle and leaves the inflated wall's disc nowhere,

        and s's rate along the motion in the rate (the active barrier's:
        d(s u)/dt = s u_dot + s_dot u)."""
        vx, vy = c * e0 - s * e1, s * e0 + c * e1
        x, y = float(pose[0]), float(pose[1])
        cfg = self._config
        a2 = 2.0 * cfg.approach_deceleration_mps2
        coast = cfg.approach_coast_time_s
        scale, active = 1.0, None
        for cx, cy, radius, sign in self._brake_geometry:
            qx, qy = x - cx, y - cy  # from the centre to the robot
            dist = math.hypot(qx, qy)
            d = sign * (dist - radius)
            if not d > 0.0:
                continue  # outside the free space: the demand is NaN anyway
            nx, ny = -sign * qx / dist, -sign * qy / dist  # towards it
            rho = nx * vx + ny * vy
            if a2 > 0.0 and rho > 0.0:
                limit = math.sqrt(a2 * d)
                if rho * scale > limit:
                    scale = limit / rho
                    active = (False, nx, ny, dist, d, rho, sign)
            if coast > 0.0:
                # |q + sigma t|^2 = radius^2 along the coast t = T v_d: the
                # wall's exit (the larger root) or an obstacle's entry (the
                # smaller, when the line meets it ahead).
                tx, ty = coast * vx, coast * vy
                tt = tx * tx + ty * ty
                qt = qx * tx + qy * ty
                disc = qt * qt - tt * (dist * dist - radius * radius)
                if tt > 0.0 and disc > 0.0:
                    root = (-qt - sign * math.sqrt(disc)) / tt
                    if 0.0 < root < scale:
                        scale = root
                        active = (True, qx, qy, tx, ty)
        if active is None:
            return e0, e1, e2, f0, f1, f2
        px, py = c * ux - s * uy, s * ux + c * uy
        # dv_d/dt = R f + w (-v_dy, v_dx).
        adx = c * f0 - s * f1 - w * vy
        ady = s * f0 + c * f1 + w * vx
        if active[0]:
            # g = |q + s t|^2 - radius^2 = 0, m = q + s t: s_dot = -(m . p_dot +
            # s m . t_dot) / (m . t), t_dot = T dv_d/dt.
            _, qx, qy, tx, ty = active
            mx, my = qx + scale * tx, qy + scale * ty
            scale_dot = -(mx * px + my * py + scale * coast * (mx * adx + my * ady)) / (
                mx * tx + my * ty
            )
        else:
            # s = sqrt(2 a d) / rho: s_dot = s (d_dot / (2 d) - rho_dot / rho),
            # d_dot = -n . p_dot, n_dot = -sign (p_dot - n (n . p_dot)) / dist,
            # rho_dot = n_dot . v_d + n . dv_d/dt.
            _, nx, ny, dist, d, rho, sign = active
            n_p = nx * px + ny * py
            ndx = -sign * (px - nx * n_p) / dist
            ndy = -sign * (py - ny * n_p) / dist
            rho_dot = ndx * vx + ndy * vy + nx * adx + ny * ady
            scale_dot = scale * (-n_p / (2.0 * d) - rho_dot / rho)
        # The turn is left as it is: it moves the robot's disc nowhere.
        return (
            scale * e0,
            scale * e1,
            e2,
            scale * f0 + scale_dot * e0,
            scale * f1 + scale_dot * e1,
            f2,
        )

    def _saddle_push(self, w0, w1, a, b, d, m2):
        """The world-frame escape velocity off a saddle of psi, or None where
        the symmetric part [[a, b], [b, d]] of dw/dp has no negative
        eigenvalue: along its eigenvector v, on the side -sign(w . v) (never
        against the descent: w . push <= 0), at saddle_speed_mps fading to 0
        where |w| reaches saddle_field_m."""
        half = 0.5 * (a + d)
        lam = half - math.hypot(0.5 * (a - d), b)
        if not lam < 0.0:
            return None
        # Eigenvector of lam: (b, lam - a) or (lam - d, b), the longer.
        vx, vy = b, lam - a
        ux, uy = lam - d, b
        if ux * ux + uy * uy > vx * vx + vy * vy:
            vx, vy = ux, uy
        norm = math.hypot(vx, vy)
        if norm == 0.0:  # a multiple of the identity: any direction
            vx, vy, norm = 1.0, 0.0, 1.0
        cfg = self._config
        speed = cfg.saddle_speed_mps * (1.0 - math.sqrt(m2) / cfg.saddle_field_m)
        if not speed > 0.0:
            return None
        if w0 * vx + w1 * vy >= 0.0:
            speed = -speed
        return speed * vx / norm, speed * vy / norm

    def _fault_setup(self, faulty, effectiveness, locked) -> _FaultSetup | _RestSetup:
        """The _FaultSetup of a belief, or its _RestSetup when fewer than two
        degrees of freedom are left."""
        e = np.ones(4) if effectiveness is None else np.clip(effectiveness, 0.0, 1.0)
        locked = tuple(sorted(set(locked)))
        faulty = set(faulty) | set(locked)
        faulty |= {i for i in range(4) if e[i] < _MIN_EFFECTIVENESS}
        faulty = tuple(sorted(faulty))
        e = e.copy()
        e[list(faulty)] = 0.0
        n_faults = len(faulty)
        healthy = [i for i in range(4) if i not in faulty]
        if n_faults > 2 or (locked and n_faults > 1):
            # Least squares in the metric of M_m^-1 (M_m = L L^T): the
            # brake's force -K M_m v then does the work -K |A_h^T v|^2_G <= 0
            # on the motion whatever wheels are left.
            allocation = np.zeros((4, 3))
            if healthy:
                L_inv = np.linalg.inv(np.linalg.cholesky(self._model.M_m))
                allocation[healthy] = (
                    np.linalg.pinv(L_inv @ (self._model.A_m[:, healthy] * e[healthy]))
                    @ L_inv
                )
            steer = None
            if len(healthy) == 2 and self._is_diagonal(healthy):
                steer = self._fault_setup(faulty, effectiveness, ())
            return _RestSetup(allocation=allocation, gain=self._gains[2].K, steer=steer)
        bits = lock_bits([1.0 if i in locked else 0.0 for i in range(4)])
        inverse_e = np.zeros(4)
        inverse_e[healthy] = 1.0 / e[healthy]
        schedule = 2 if locked else n_faults
        on_lock = self._locked_map(bits) if bits else None
        steer = on_lock is None and n_faults == 2 and self._is_diagonal(healthy)
        if on_lock is not None:
            task = ("locked", bits)
        elif n_faults < 2:
            task = ("full",)
        elif steer:
            task = ("steer", tuple(healthy))
        else:
            task = ("position",)
        T, C = self._task(task)
        # d1 = T M_m accel; d0 = T B_m(V), B_m(V) = D_r A_m A_m^T V
        # + M_T (-w uy, w ux, 0) (MecanumModel.reduced_bias).
        model, k = self._model, T.shape[0]
        mass = model.params.total_mass_kg
        demand_map = np.zeros((2 * k, 8))
        demand_map[:k, :3] = T @ model.M_m
        demand_map[k:, 3:6] = T @ model.reduced_damping
        demand_map[k:, 6:] = T[:, :2] * [-mass, mass]
        upper = self._limit * e
        return _FaultSetup(
            e=e,
            inverse_e=inverse_e,
            bits=bits,
            gains=self._gains[schedule],
            nf=self._nf[schedule],
            half_rate=0.5
            * (
                self._config.two_fault_arrival_rate_per_s
                if schedule == 2
                else self._config.arrival_rate_per_s
            ),
            max_speed=self._config.two_fault_max_speed_mps
            if schedule == 2
            else self._config.max_speed_mps,
            healthy=healthy,
            on_lock=on_lock,
            steer=steer,
            free_heading=schedule == 2 and on_lock is None,
            task=task,
            T=T,
            C=C,
            demand_map=demand_map,
            lower=-upper,
            upper=upper,
        )

    def _within_speed_caps(self, ux, uy, w, spin, max_speed) -> bool:
        """True when :meth:`_limit_speed` leaves the body velocity (ux, uy,
        w) as it is: within the speed limit `max_speed`, and the wheels
        surely within their cap (:meth:`_surely_under_wheel_speed_cap`)."""
        if math.hypot(ux, uy) > max_speed:
            return False
        return self._surely_under_wheel_speed_cap(ux, uy, w, spin)

    def _rim_bound(self, x, y, yaw) -> float:
        """(|x| + |y| + (a + b) |yaw|) / r: a bound on every wheel's
        |H_i (x, y, yaw)| / r (its speed for a body velocity, its rate for
        an acceleration)."""
        return (abs(x) + abs(y) + self._lever * abs(yaw)) * self._inv_radius

    def _surely_under_wheel_speed_cap(self, ux, uy, w, spin) -> bool:
        """True when every wheel of body velocity (ux, uy, w), turning with
        `spin` besides, is within the wheel-speed cap by the bound
        |H_i v + H_i2 spin| / r <= (|ux| + |uy| + (a + b)(|w| + |spin|)) / r."""
        return self._rim_bound(ux, uy, abs(w) + abs(spin)) <= self._wheel_speed_cap

    def _descent_within_wheel_cap(self, a0, a1, a2, push, ux, uy, w, gain):
        """The body acceleration (a0, a1, a2) with its descent share `push`
        (the -J_I^T grad phi of the law, on the locked wheel's constraint
        where one is) cut to the largest share sigma in [0, 1] that keeps
        the wheel-speed barrier h_i = cap - |s_i| >= 0 of every wheel
        (s_i = H_i V / r) by dh_i/dt >= -K h_i: the descent never drives a
        wheel beyond the cap that u_d keeps; the rest of the acceleration
        (the velocity loop towards u_d, whose wheels are within the cap,
        and u_d's rate) is left whole. Only the descent is unbounded: near an
        obstacle or the goal |grad phi| reaches metres per second squared
        and, with u_d held at the cap, would outrun the loop's K |e_v| (a
        robot pivoting about a locked wheel sped its far wheel past the
        motor's no-load speed).

        sigma < 1 adds (1 - sigma) grad phi . J_I e_v to L_dot (a term of
        either sign, only while a wheel is at its cap), which the velocity
        loop's -K |e_v|^2 dominates once e_v is small."""
        cap = self._wheel_speed_cap
        if self._rim_bound(a0, a1, a2) <= gain * (cap - self._rim_bound(ux, uy, w)):
            return a0, a1, a2  # no wheel's row can bind
        speeds = self._wheel_speed_map @ np.array((ux, uy, w))
        rates = self._wheel_speed_map @ np.array((a0, a1, a2))
        pushes = self._wheel_speed_map @ np.asarray(push)
        sigma = 1.0
        for speed, rate, share in zip(speeds.tolist(), rates.tolist(), pushes.tolist()):
            sign = 1.0 if speed >= 0.0 else -1.0
            room = gain * (cap - abs(speed)) - sign * (rate - share)
            towards = sign * share
            if towards > 0.0 and sigma * towards > room:
                sigma = max(room, 0.0) / towards
        if sigma == 1.0:
            return a0, a1, a2
        cut = 1.0 - sigma
        p0, p1, p2 = np.asarray(push).tolist()
        return a0 - cut * p0, a1 - cut * p1, a2 - cut * p2

    def _limit_speed(self, u_d, u_d_dot, spin: float, max_speed: float):
        """u_d scaled down to the speed limit `max_speed` and then to the
        wheel-speed cap, u_d_dot consistently (d(c u)/dt = c u_dot + c_dot u).

        `spin` [rad/s]: a yaw rate the wheels turn with besides u_d (the
        measured one when the heading is left free), which takes its share of
        the wheel-speed cap; its rate is not in c_dot."""
        speed = math.hypot(u_d[0], u_d[1])
        if speed > max_speed:
            c = max_speed / speed
            c_dot = -c * float(u_d[:2] @ u_d_dot[:2]) / speed**2
            u_d_dot = c * u_d_dot + c_dot * u_d
            u_d = c * u_d
        if self._surely_under_wheel_speed_cap(*u_d.tolist(), spin):
            return u_d, u_d_dot
        r = self._model.params.wheel_radius_m
        H = self._model.H
        wheel = H @ u_d / r  # a_i
        extra = H[:, 2] * (spin / r)  # g_i
        cap = self._wheel_speed_cap
        if (np.abs(wheel + extra) > cap).any():
            # Largest c in [0, 1] with |c a_i + g_i| <= cap for every wheel.
            c, j = 1.0, -1
            for i in range(4):
                a, g = wheel[i], extra[i]
                if abs(a) < 1e-12:
                    continue
                bound = ((cap if a > 0 else -cap) - g) / a
                if bound < c:
                    c, j = max(bound, 0.0), i
            if j >= 0:
                c_dot = -c * float(H[j] @ u_d_dot) / r / wheel[j]
                u_d_dot = c * u_d_dot + c_dot * u_d
                u_d = c * u_d
        return u_d, u_d_dot

    def _locked_map(self, bits) -> np.ndarray:
        """(3 x 2) map from a centre-of-mass velocity (ux, uy) to the body
        velocity on the locked wheels' constraint H_i v = 0."""
        key = ("map", bits)
        if key not in self._tasks:
            N = self._model.locked_velocity_basis(bits)
            self._tasks[key] = N @ np.linalg.inv(N[:2])
        return self._tasks[key]

    def _task(self, task):
        """(T, C = T A_m) of a task: the rows of the generalized force the
        controller asks for."""
        cached = self._tasks.get(task)
        if cached is None:
            kind = task[0]
            if kind == "full":
                T = np.eye(3)
            elif kind == "position":
                T = np.eye(3)[:2]
            elif kind == "locked":
                T = self._model.locked_velocity_basis(task[1]).T
            else:  # "steer": push along d, and the yaw
                d = self._push_direction(list(task[1]))
                T = np.array([[d[0], d[1], 0.0], [0.0, 0.0, 1.0]])
            cached = self._tasks[task] = (T, T @ self._model.A_m)
        return cached

    def _thesis_allocation(self, C, rhs, healthy, e) -> np.ndarray:
        """(4.12)-(4.13): least-squares commands of the healthy wheels (their
        columns scaled by e), scaled as a whole to the torque limit."""
        tau = np.zeros(4)
        tau[healthy] = np.linalg.pinv(C[:, healthy] * e[healthy]) @ rhs
        return self._scaled_to_limit(tau)

    def _traction_allocation(
        self, setup: _FaultSetup, d1, d0, pose, velocity, ux, uy, w
    ):
        """Delivered torques within friction and motor limits, turned into
        commands (divided by each wheel's effectiveness)."""
        motor = self._motor
        e = setup.e
        if self._rim_bound(ux, uy, w) < self._knee:
            # Every wheel (|H_i v| / r <= the left side) is below the speed
            # where the back-EMF limit drops under the current limit.
            lower, upper = setup.lower, setup.upper
        else:
            speeds = self._wheel_speed_map @ velocity  # H v / r: rolling
            # The motor's interval at each wheel's speed (MotorCurve).
            upper = e * np.minimum(
                np.maximum(motor.stall_torque - motor.slope * speeds, 0.0), self._limit
            )
            lower = -e * np.minimum(
                np.maximum(motor.stall_torque + motor.slope * speeds, 0.0), self._limit
            )
        free = tuple(setup.healthy)
        barriers = None
        if self._safety is not None:
            rows = self._safety.barriers(
                self._safety.deceleration_table(setup.bits, setup.upper),
                pose,
                velocity,
            )
            if rows.U is not None:
                barriers = (rows.U, rows.bounds)
        allocation = self._allocator.allocate_rolling(
            (setup.task, free),
            setup.C,
            d1,
            d0,
            velocity,
            lower,
            upper,
            free,
            setup.bits,
            barriers,
        )
        if self._safety is not None:
            self._safety_sample = (float(allocation.filtered), rows.h_min)
        return allocation.torques * setup.inverse_e

    def _is_diagonal(self, healthy) -> bool:
        A_xy = self._model.A_m[:2, healthy]
        return abs(np.linalg.det(A_xy)) < 1e-9 * np.abs(A_xy).max() ** 2

    def _push_direction(self, healthy) -> np.ndarray:
        """The one body direction a diagonal pair can push along (unit)."""
        d = self._model.A_m[:2, healthy[0]]
        return d / np.linalg.norm(d)

    def _steer(self, healthy, pose, velocity, u_d, u_d_dot):
        """Diagonal pair: the body acceleration (along d, w_dot) that pushes
        along the body direction d the two wheels can push with the part of
        the needed acceleration along d, and turns d onto that acceleration."""
        d = self._push_direction(healthy)
        R = rotation_2d(pose[2])
        w = velocity[2]
        # World-frame velocity error -> the world acceleration needed.
        v_world = R @ velocity[:2]
        v_des = R @ u_d[:2]
        a_world = (
            R @ u_d_dot[:2]
            + w * np.array([-v_des[1], v_des[0]])
            + self._config.steer_velocity_gain * (v_des - v_world)
        )
        thrust_axis = R @ d
        magnitude2 = float(a_world @ a_world)
        if magnitude2 > 1e-18:
            # Turn the push axis (either way along it) onto a_world.
            heading_error = wrap_angle(
                math.atan2(a_world[1], a_world[0])
                - math.atan2(thrust_axis[1], thrust_axis[0])
            )
            if abs(heading_error) > math.pi / 2:
                heading_error = wrap_angle(heading_error + math.pi)
        else:
            heading_error = 0.0
        goal = self._nf[2].goal
        r2 = ((pose[0] - goal[0]) ** 2 + (pose[1] - goal[1]) ** 2) / (
            self._config.steer_gate_m**2
        )
        gate = r2 * r2 / (1.0 + r2 * r2)
        # alpha = kd (w_des - w), the turn rate w_des = gate kp / kd err
        # capped to what the wheel-speed cap leaves for turning.
        kp, kd = self._config.heading_kp, self._config.heading_kd
        H = self._model.H
        radius = self._model.params.wheel_radius_m
        translation = np.abs(H[:, :2] @ velocity[:2]).max() / radius
        spare = (self._wheel_speed_cap - translation) * radius / np.abs(H[:, 2]).max()
        w_max = max(spare, self._config.min_turn_rate_radps)
        w_des = min(max(gate * kp / kd * heading_error, -w_max), w_max)
        alpha = kd * (w_des - w)
        # Body-frame rate of the body velocity whose world rate is a_world:
        # v_dot = R^T a_world - w x v.
        a_body = R.T @ a_world - w * np.array([-velocity[1], velocity[0]])
        push = float(d @ a_body)
        rows = self._coast_rows(pose, v_world, w)
        if rows:
            push = self._coast_barrier_push(
                rows,
                thrust_axis,
                push,
                v_world,
                self._config.two_fault_max_speed_mps,
            )
        return np.array([push * d[0], push * d[1], alpha])

    def _coast_rows(self, pose, v_world, w) -> list:
        """The coast barriers of a diagonal pair (certified law with
        `approach_coast_time_s` T > 0; none outside the free space, where
        the stop acts): for each obstacle and the wall, with d its
        clearance, n its unit world direction, v_n = n . v the approach
        speed, h = d - T max(v_n, 0) (the motion along n that the pair may
        be unable to brake coasts about T v_n) and dh/dt >= -h / T, the row
        n . a <= (h / T - v_n) / T - n . (w x v) - dn/dt . v on the world
        acceleration a of the push (dn/dt . v = -|v_t|^2 / rho for an
        obstacle, + for the wall): (nx, ny, bound) each."""
        T = self._config.approach_coast_time_s
        if not self._brake_geometry or T <= 0.0:
            return []
        x, y = float(pose[0]), float(pose[1])
        vx, vy = float(v_world[0]), float(v_world[1])
        rows = []
        for cx, cy, radius, sign in self._brake_geometry:
            qx, qy = x - cx, y - cy
            dist = math.hypot(qx, qy)
            clearance = sign * (dist - radius)
            if not clearance > 0.0:
                return []
            nx, ny = -sign * qx / dist, -sign * qy / dist  # towards it
            v_n = nx * vx + ny * vy
            h = clearance - T * max(v_n, 0.0)
            tangential2 = vx * vx + vy * vy - v_n * v_n
            drift = w * (nx * -vy + ny * vx) - sign * tangential2 / dist
            rows.append((nx, ny, (h / T - v_n) / T - drift))
        return rows

    @staticmethod
    def _coast_barrier_push(rows, axis, push, v_world, free_speed) -> float:
        """The diagonal pair's push (body acceleration along its axis, the
        world direction `axis`) that keeps the coast barrier rows
        (`_coast_rows`): each row is a bound g p <= b on the push p (g the
        axis's share towards its obstacle or the wall), and together they
        leave an interval of pushes. The steering's own `push` clipped to
        it, when that brakes the robot (no more power along `v_world` than
        the steering's push, or none) or the robot is slower than
        `free_speed` (the two-fault speed limit: a pair's push may speed it
        up that far); otherwise, or when no push keeps every row, the push
        scaled by the largest share in [0, 1] that keeps each row it drives
        closer (0 where no share keeps one).

        Cut only, the push could not turn away from an obstacle: robustness
        sample 100 (pair 1&4 lost at 0.67 m/s next to its goal on the
        obstacle's edge) collided with the pair isolated 0.37 s after the
        strike, and with the fault known 0.2 s after it. Grown or reversed
        at any speed, a first version accelerated a pair along the wall to
        0.97 m/s: the push that kept the wall's row also fed its drift, and
        below 0.5 m/s (not the speed limit) scenario 3 ran at 0.51 m/s."""
        ax, ay = float(axis[0]), float(axis[1])
        low, high = -math.inf, math.inf
        feasible = True
        for nx, ny, bound in rows:
            g = nx * ax + ny * ay
            if g > 0.0:
                high = min(high, bound / g)
            elif g < 0.0:
                low = max(low, bound / g)
            elif bound < 0.0:
                feasible = False  # no push keeps it
        if feasible and low <= high:
            kept = min(max(push, low), high)
            along = ax * float(v_world[0]) + ay * float(v_world[1])
            braking = kept * along <= max(push * along, 0.0)
            if braking or math.hypot(v_world[0], v_world[1]) < free_speed:
                return kept
        share = 1.0
        for nx, ny, bound in rows:
            towards = (nx * ax + ny * ay) * push
            if towards > 0.0 and share * towards > bound:
                share = max(bound, 0.0) / towards
        return share * push
