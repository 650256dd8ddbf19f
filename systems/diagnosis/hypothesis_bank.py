"""Model-based fault isolation and estimation by a bank of hypotheses.

For each of 21 hypotheses an extended Kalman filter runs the reduced
roll-mode model of `systems.model.mecanum_model` on the measured poses,

    M_m(mu) v_dot = A_m sat(e * tau) - delta D_m v - mu C(v) + H_L^T lambda,

with tau the commanded torques, e the effectiveness of each wheel (the
fraction of its commanded torque it delivers: 1 healthy, 0 lost), sat the
motors' speed-dependent bounds at the hypothesis's wheel speeds
(`systems.model.motor`; a motor at its voltage limit is not a weak wheel), D_m v
the axle damping and C(v) the Coriolis terms of B_m, and
M_m(mu) = M_m + (mu - 1) diag(M_T, M_T, I_T). A hypothesis estimates the
effectiveness of the wheels it holds faulty (the others are 1) and, like
every hypothesis, a mass-and-yaw-inertia scale mu and an axle-damping scale
delta: the model error of a heavier or more damped robot is estimated, not
mistaken for a fault. The filters' innovation log-likelihoods, summed with
a forgetting factor (a sliding window), are marginal likelihoods: a
hypothesis pays for each parameter it frees.

The hypotheses (`BANK_HYPOTHESES`): no fault, the four single faults and
the six pairs with their effectiveness free (a lost or weakened wheel), and
the same ten fault sets with the rotors locked. A locked wheel delivers no
torque to the body and rolls only while the body keeps it still: the rows
H_L of its wheel speeds are held at zero by the reaction lambda (H_L v_dot =
-beta H_L v, the constraint's drift pulled back at `lock_recovery_rate`, which
also stands in for the short slide of a wheel that seizes while the robot
moves). A locked hypothesis frees no effectiveness: it is as cheap as "no
fault" and beats a free effectiveness when the robot is held. A rotor may
seize at any time: a locked hypothesis that lags the leader by more than
`lock_onset_margin` restarts from the leader's motion (pose and velocity)
at that lag, keeping its own estimates of the model error (mass and
damping scale: the leader's explain the data under its hypothesis, and a
leader that has not seen a fault yet explains a lost wheel by a heavier
robot).

A hypothesis concludes the set of its wheels whose estimated effectiveness
is below `faulty_below` (a hypothesis whose wheels all look healthy
concludes "no fault"); a locked hypothesis concludes its set. Conclusions are compared by the best likelihood of
the hypotheses that reach them; one that leads every other by
`decision_margin` is the diagnosis. During diagnostic motions the bank
decides at each motion's decision point: healthy, isolated, or, when no
conclusion leads, a request for the next motion and after the last one
"inconclusive" with the conclusions left. During free motion (no motion
index) it watches on and reports a fault set once one leads, and a larger
one if that leads later for `growth_hold_s` (the second wheel of a pair may
show only once the controller stops using the first); with an excitation
planner in the loop (its ``excitation`` input), the set is revised only on
the evidence at the end of an excitation (`systems.diagnosis.excitation_planner`),
and a fault's suspected onset restarts the fault hypotheses from "no fault"
`onset_lookback_s` before, replayed over the samples since
(`_restart_at_onset`). The isolated wheels are reported locked
when a locked hypothesis of that set is within `ambiguity_margin` of the
set's best (the conservative reading: a controller that treats a lost
wheel as locked still moves, one that pushes against a locked wheel makes
it slide); a pair only when its locked hypothesis leads the same pair lost
by `pair_lock_margin` (two locked wheels leave the controller one degree
of freedom, and a lost diagonal pair pushed along its diagonal looks
locked).
"""

import dataclasses
import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem

from systems.model.angles import wrap_angle
from systems.model.faults import (
    HEALTHY,
    HYPOTHESES,
    INCONCLUSIVE,
    ISOLATED,
    PENDING,
    fault_mask,
)
from systems.model.mecanum_model import NUM_WHEELS, MecanumModel, lock_bits
from systems.model.motor import MotorCurve
from systems.model.validation import check_fields

#: Filter state: pose (3), body velocity (3), wheel effectiveness (4),
#: mass scale, damping scale.
POSE, VELOCITY, EFFECTIVENESS = slice(0, 3), slice(3, 6), slice(6, 10)
MASS, DAMPING = 10, 11
NUM_STATES = 12

#: The bank's hypotheses, in the order of its ``log_likelihoods`` output:
#: (fault set, rotors locked) for each fault set of `HYPOTHESES`, then each
#: faulty one of them locked.
BANK_HYPOTHESES = tuple((h, False) for h in HYPOTHESES) + tuple(
    (h, True) for h in HYPOTHESES if h
)


def hypothesis_name(hypothesis) -> str:
    """ "none", "1", "1&2", "1 locked", ...: a `BANK_HYPOTHESES` entry."""
    wheels, locked = hypothesis
    name = "&".join(str(w) for w in wheels) or "none"
    return f"{name} locked" if locked else name


@dataclasses.dataclass
class BankConfig:
    """Tuning of the hypothesis bank."""

    #: Process noise on the body accelerations [m/s^2, m/s^2, rad/s^2]
    #: (model mismatch: actuator lag, unmodelled slip).
    acceleration_sigma: float = 0.005
    yaw_acceleration_sigma: float = 0.02
    #: Forgetting factor per sample of the summed log-likelihoods.
    forgetting: float = 0.995
    #: Log-likelihood margin over every other conclusion for a decision.
    decision_margin: float = 12.0
    #: Margin within which conclusions are reported as candidates.
    ambiguity_margin: float = 4.0
    #: With a motion_index input: seconds into each motion at which the
    #: bank decides. The diagram builders set it from the motion (the end
    #: of its ramp down).
    motion_decision_s: float = 1.1
    #: Free motion: how long a larger fault set must lead before it replaces
    #: the isolated one [s].
    growth_hold_s: float = 1.0
    #: Diagnostic motions available: no decision at the decision point of
    #: the last one is "inconclusive".
    max_motions: int = 2
    #: Measurement noise assumed by the filters [m, rad]. The diagram
    #: builders set it from the pose measurement that feeds the bank
    #: (`diagrams.builders.PoseMeasurement.bank_config`).
    position_sigma_m: float = 0.002
    heading_sigma_rad: float = math.radians(0.3)
    #: A wheel counts as faulty when its estimated effectiveness is below
    #: this (between the smallest fault to isolate, 0.5, and 1).
    faulty_below: float = 0.75
    #: An isolated wheel estimated below this is unusable for the
    #: controller (``unusable_wheels``); above it, used with its estimate.
    usable_above: float = 0.3
    #: ... and only when the estimate less this many standard deviations
    #: is above `usable_floor`: a lost wheel whose estimate has not come
    #: down yet is not driven, a weak one that is surely not lost is (a
    #: wheel estimated at 0.31 with a small spread keeps the third degree of
    #: freedom, the heading, controlled).
    usable_sigmas: float = 2.0
    usable_floor: float = 0.15
    #: Prior of the effectiveness of a wheel that a hypothesis holds faulty.
    effectiveness_prior: float = 0.5
    effectiveness_prior_sigma: float = 0.35
    #: Random walk of a faulty wheel's effectiveness [1/sqrt(s)]: lets a
    #: fault that appears during free motion pull the estimate down.
    effectiveness_drift: float = 0.02
    #: Rate [1/s] at which a locked hypothesis pulls its locked wheels'
    #: speeds back to zero (the constraint's drift; a seizing wheel's slide).
    lock_recovery_rate: float = 20.0
    #: Log-likelihood a locked hypothesis pays for a lock onset at an
    #: unknown time: one lagging the leader by more restarts from it. Above
    #: `decision_margin`, so that a leader can lead the restarted ones.
    lock_onset_margin: float = 24.0
    #: With an excitation planner, in free motion before a decision: when a
    #: faulty conclusion first leads "no fault" by this, every fault
    #: hypothesis restarts from the leader's state at the leader's
    #: likelihood (its faulty wheels back at the prior; `_restart_at_onset`).
    #: The race between the fault sets starts at the onset, not seconds
    #: before it. None: never.
    onset_restart_margin: float | None = 4.0
    #: ... restarting them from the state "no fault" had this long before
    #: [s] (when it still tracked the robot), replayed over the poses and
    #: torques since: each fault set is scored on the onset's transient
    #: itself, against "no fault". 0: from the leader's state now.
    onset_lookback_s: float = 0.3
    #: Lead a locked pair needs over the same pair lost to be believed. A
    #: lost diagonal pair's remaining wheels push the robot along the
    #: diagonal that keeps the lost ones (nearly) still, as if locked: its
    #: locked hypothesis leads by up to about a decision margin, an
    #: adjacent locked pair's by a hundred.
    pair_lock_margin: float = 36.0
    #: An isolated set's kind is unresolved while its locked hypothesis
    #: neither trails the lost or weakened ones by this nor leads them by it
    #: (a pair: by pair_lock_margin): `kind_unresolved`.
    kind_margin: float = 12.0
    #: With diagnostic motions: ask for the turn (motion_request 2) when a
    #: set is isolated with its kind unresolved (the diagram builder sets it
    #: when the motion controller has the turn).
    kind_motion: bool = False
    #: Prior standard deviation of the mass-and-yaw-inertia scale and of the
    #: axle-damping scale (both 1 nominal): the model error tolerated.
    mass_scale_sigma: float = 0.05
    damping_scale_sigma: float = 1.0
    #: Standard deviation of the body velocity the filters start from [m/s,
    #: rad/s]: odometry (the wheel encoders, ``measured_wheel_speeds``) when
    #: connected, else rest.
    initial_speed_sigma: float = 0.002
    initial_yaw_rate_sigma: float = 0.005

    def validate(self) -> "BankConfig":
        check_fields(
            self,
            "bank.",
            (
                "acceleration_sigma",
                "yaw_acceleration_sigma",
                "decision_margin",
                "ambiguity_margin",
                "motion_decision_s",
                "position_sigma_m",
                "heading_sigma_rad",
                "effectiveness_prior_sigma",
                "mass_scale_sigma",
                "damping_scale_sigma",
                "initial_speed_sigma",
                "initial_yaw_rate_sigma",
                "lock_recovery_rate",
                "lock_onset_margin",
                "pair_lock_margin",
                "kind_margin",
                "growth_hold_s",
            ),
        )
        check_fields(self, "bank.", ("onset_lookback_s",), ">= 0", lambda v: v >= 0)
        check_fields(self, "bank.", ("forgetting",), "in (0, 1]", lambda v: 0 < v <= 1)
        check_fields(
            self,
            "bank.",
            ("faulty_below", "effectiveness_prior", "usable_above", "usable_floor"),
            "in (0, 1)",
            lambda v: 0 < v < 1,
        )
        check_fields(
            self,
            "bank.",
            ("effectiveness_drift", "usable_sigmas"),
            ">= 0",
            lambda v: v >= 0,
        )
        check_fields(
            self,
            "bank.",
            ("max_motions",),
            "an integer >= 1",
            lambda v: v >= 1 and v == int(v),
        )
        if self.onset_restart_margin is not None:
            check_fields(
                self,
                "bank.",
                ("onset_restart_margin",),
                "> 0 (or null)",
                lambda v: v > 0,
            )
        if self.lock_onset_margin <= self.decision_margin:
            raise ValueError(
                f"bank.lock_onset_margin = {self.lock_onset_margin!r} is invalid: "
                f"must exceed bank.decision_margin ({self.decision_margin!r}), or "
                "the restarted locked hypotheses tie every decision"
            )
        return self


_Status = namedview(
    "BankStatus",
    [
        "initialized",
        "motion",
        "motion_start",
        "evaluated",
        "used_motions",
        "outcome",
        "decision_time",
        "motion_request",
        "detected",
        "growing_set",
        "growing_since",
        "excitation_active",
        "locked_lead",
        "suspected",
    ],
)

#: Resolution of ``believed_effectiveness``.
_BELIEF_STEP = 0.05

#: A look-back sample (`HypothesisBank._remember`): the state and covariance
#: of "no fault", then the torques (4), the pose (3) and whether measured.
_STATE_END = NUM_STATES + NUM_STATES**2
_ENTRY = _STATE_END + 4 + 3 + 1

#: Bounds of the parameters (clipped after each update).
_LOWER = np.array([0.0] * 4 + [0.5, 0.0])
_UPPER = np.array([1.0] * 4 + [2.0, 5.0])


class HypothesisBank(LeafSystem):
    """Fault isolation and effectiveness estimation by 21 hypothesis filters.

    .. pydrake_system::

        name: HypothesisBank
        input_ports:
        - measured_pose
        - torque_command
        - torque_integral (optional)
        - motion_index (optional)
        - valid (optional)
        - measured_wheel_speeds (optional)
        output_ports:
        - fault_state
        - wheel_effectiveness
        - effectiveness_sigma
        - log_likelihoods
        - conclusion_log_likelihoods
        - ambiguity
        - wheel_locked
        - unusable_wheels
        - believed_effectiveness
        - motion_request
        - decided
        - outcome
        - detected

    - ``torque_command`` (4): what the controller asks of the wheels
      (before any fault).
    - ``torque_integral`` (4, optional): its running integral through the
      actuators' lag (`systems.diagnosis.command_integral.CommandIntegral`);
      connected, the filters step under the mean torque applied between two
      pose samples instead of the mean of the two commands read (and
      ``torque_command`` is not read).
    - ``valid`` (1, optional): 0 when the pose measurement is stale (the
      camera lost the marker): the filters then only predict.
    - ``measured_wheel_speeds`` (4, optional): the wheel encoders, read
      once when the bank starts for the filters' initial body velocity
      (v = J_V phi_dot); unconnected, the robot is taken to start at rest.
    - ``motion_index`` (1, optional): the diagnostic motion running; with
      it the bank decides at `motion_decision_s` into each motion, and
      raises ``motion_request`` when no conclusion leads there (1), or, with
      `kind_motion`, to 2 when it isolates a set whose kind is unresolved
      (the turn).
    - ``excitation`` (2, optional): an excitation planner's
      (`systems.diagnosis.excitation_planner`): whether an excitation runs
      and whether it is the last. Connected, a free-motion diagnosis is
      revised only at the end of an excitation (to a faulty set that leads
      by the decision margin there), a detection that an excitation answers
      "no fault" is cleared, one left open after the last is inconclusive,
      and the free-effectiveness hypotheses restart at a fault's onset as
      the locked ones do (`_restart_lagging_faults`).
    - ``outcome`` (1): PENDING, HEALTHY, ISOLATED or INCONCLUSIVE
      (`systems.model.faults`). During free motion only PENDING or
      ISOLATED (no motion ends a free-motion diagnosis).
    - ``fault_state`` (4): the isolated fault set (1 per faulty wheel),
      latched (faults are permanent, thesis assumption 3). When
      inconclusive, the conservative reading: every wheel that a candidate
      holds faulty, so that a controller relies on no wheel that may have
      failed (and stops with more than two).
    - ``wheel_effectiveness`` (4), ``effectiveness_sigma`` (4): the leading
      hypothesis's estimate of each wheel's effectiveness in [0, 1] and its
      standard deviation (0 for the wheels it holds healthy, which it fixes
      at 1). Updated at every sample, after a decision too: the torque a
      wheel delivers is its effectiveness times its command.
    - ``wheel_locked`` (4): 1 for each isolated wheel believed locked (see
      the module doc), re-read at every sample.
    - ``unusable_wheels`` (4), ``believed_effectiveness`` (4): what a
      controller that keeps using a weakened wheel reads (the closed loop
      feeds them to its ``fault_state`` and ``wheel_effectiveness``): the
      isolated wheels that are locked, estimated below `usable_above`, or
      not surely (`usable_sigmas` standard deviations) above `usable_floor`;
      the decided estimate of each isolated wheel in steps of 0.05 (1
      elsewhere and before any decision).
    - ``log_likelihoods`` (21): the windowed log-likelihoods, in the order
      of `BANK_HYPOTHESES` (a restarted locked hypothesis's less its onset
      price).
    - ``conclusion_log_likelihoods`` (11): what the decisions compare. Over
      `HYPOTHESES` read as conclusions (the fault sets a hypothesis may
      conclude), the best log-likelihood of the hypotheses that conclude
      that set; -inf for a set that no hypothesis concludes now (so a
      conclusion without a rival leads by +inf, as in the decisions).
    - ``ambiguity`` (11): over `HYPOTHESES`, the conclusions within
      `ambiguity_margin` of the best (frozen at the decision).
    - ``decided`` (1): 1 once the outcome is no longer pending.
    - ``filter_means`` (21 x 12): the filters' states, hypothesis-major.
    - ``locked_confidence`` (1): the probability that the isolated set is
      locked rather than lost or weakened, from its locked hypothesis's
      lead (nan before an isolation).
    - ``detected`` (1): 1 once a faulty conclusion has led "no fault" by
      `decision_margin`.
    """

    def __init__(
        self, model: MecanumModel, period_s: float, config: BankConfig | None = None
    ):
        super().__init__()
        self._config = (config or BankConfig()).validate()
        c = self._config
        self.model = model
        self._period = period_s
        n = len(BANK_HYPOTHESES)
        self._n = n
        #: (n, 4) each: 1 for each wheel whose effectiveness a hypothesis
        #: frees (`_faulty`), for each wheel it holds locked (`_locked`).
        self._faulty = np.array(
            [fault_mask(h) * (not locked) for h, locked in BANK_HYPOTHESES]
        )
        self._locked = np.array(
            [fault_mask(h) * locked for h, locked in BANK_HYPOTHESES]
        )
        self._locked_index = np.flatnonzero(self._locked.any(axis=1))
        self._fault_index = np.flatnonzero(self._faulty.any(axis=1))
        #: Per number of locked wheels (1, 2): the hypotheses' indices and
        #: the rows H_L (g, k, 3) of their locked wheels' speeds.
        self._lock_groups = []
        #: Per number of locked wheels k: the rows H_L (n, k, 3) of every
        #: hypothesis (zero for the others), for `accelerations` of a stack
        #: of any hypotheses.
        self._lock_count = self._locked.sum(axis=1).astype(int)
        self._lock_rows = {}
        for k in (1, 2):
            index = np.flatnonzero(self._lock_count == k)
            rows = np.array([model.H[np.flatnonzero(self._locked[i])] for i in index])
            self._lock_groups.append((index, rows, rows.transpose(0, 2, 1)))
            self._lock_rows[k] = np.zeros((n, k, 3))
            self._lock_rows[k][index] = rows
        #: (n, 12): 1 for each state a hypothesis estimates.
        self._free = np.ones((n, NUM_STATES))
        self._free[:, EFFECTIVENESS] = self._faulty
        self._free_pairs = self._free[:, :, None] * self._free[:, None, :]
        q = np.zeros(NUM_STATES)
        q[VELOCITY] = [
            c.acceleration_sigma**2,
            c.acceleration_sigma**2,
            c.yaw_acceleration_sigma**2,
        ]
        q[EFFECTIVENESS] = c.effectiveness_drift**2
        self._Qdt = (self._free * q * period_s)[:, :, None] * np.eye(NUM_STATES)
        self.R = np.diag(
            [c.position_sigma_m**2, c.position_sigma_m**2, c.heading_sigma_rad**2]
        )
        self._body_inertia = model.M[:3, :3]
        self._D = model.reduced_damping
        self._motor = MotorCurve(model.params)
        #: Wheel speeds [rad/s] from body velocities: v @ _wheel_rates.T.
        self._wheel_rates = model.H / model.params.wheel_radius_m
        self._pose = self.DeclareVectorInputPort("measured_pose", 3)
        self._tau = self.DeclareVectorInputPort("torque_command", 4)
        self._tau_integral = self.DeclareVectorInputPort("torque_integral", 4)
        self._motion = self.DeclareVectorInputPort("motion_index", 1)
        self._valid = self.DeclareVectorInputPort("valid", 1)
        self._wheel_speeds = self.DeclareVectorInputPort("measured_wheel_speeds", 4)
        self._excitation = self.DeclareVectorInputPort("excitation", 2)
        # Discrete-state groups: the filters' means and covariances, their
        # windowed log-likelihoods, the torques read at the last two
        # updates, the status, the candidates, the fault state and the
        # effectiveness estimate (and its sigma).
        self._means = self.DeclareDiscreteState(n * NUM_STATES)
        self._covariances = self.DeclareDiscreteState(n * NUM_STATES**2)
        self._likelihoods = self.DeclareDiscreteState(n)
        self._onset_penalties = self.DeclareDiscreteState(n)
        self._conclusion_likelihoods = self.DeclareDiscreteState(len(HYPOTHESES))
        self._torques = self.DeclareDiscreteState(8)
        #: Samples of the onset's look-back (`_remember`).
        self._lookback = int(round(c.onset_lookback_s / period_s))
        self._history_size = 1 + (self._lookback + 1) * _ENTRY * (self._lookback > 0)
        self._history = self.DeclareDiscreteState(self._history_size)
        status = _Status(np.zeros(len(_Status.get_fields())))
        status.motion, status.outcome, status.decision_time = -1, PENDING, math.nan
        status.locked_lead = math.nan
        self._status = self.DeclareDiscreteState(status[:])
        self._candidates = self.DeclareDiscreteState(len(HYPOTHESES))
        self._fault_state = self.DeclareDiscreteState(NUM_WHEELS)
        self._wheel_locked = self.DeclareDiscreteState(NUM_WHEELS)
        self._unusable = self.DeclareDiscreteState(NUM_WHEELS)
        self._believed_effectiveness = self.DeclareDiscreteState(np.ones(NUM_WHEELS))
        self._effectiveness = self.DeclareDiscreteState(np.ones(4))
        self._effectiveness_sigma = self.DeclareDiscreteState(4)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        for name, group in (
            ("fault_state", self._fault_state),
            ("wheel_effectiveness", self._effectiveness),
            ("effectiveness_sigma", self._effectiveness_sigma),
            ("log_likelihoods", self._likelihoods),
            ("conclusion_log_likelihoods", self._conclusion_likelihoods),
            ("ambiguity", self._candidates),
            ("wheel_locked", self._wheel_locked),
            ("unusable_wheels", self._unusable),
            ("believed_effectiveness", self._believed_effectiveness),
            ("filter_means", self._means),
        ):
            self.DeclareStateOutputPort(name, group)
        ticket = {self.xd_ticket()}
        for name, value in (
            ("motion_request", lambda s: s.motion_request),
            ("decided", lambda s: float(s.outcome != PENDING)),
            ("outcome", lambda s: s.outcome),
            ("detected", lambda s: s.detected),
            ("locked_confidence", lambda s: _confidence(s.locked_lead)),
        ):
            self.DeclareVectorOutputPort(
                name,
                1,
                lambda ctx, o, value=value: o.SetFromVector(
                    [value(_Status(ctx.get_discrete_state(self._status).value()))]
                ),
                prerequisites_of_calc=ticket,
            )

    @property
    def config(self) -> BankConfig:
        return self._config

    @property
    def period_s(self) -> float:
        """The filters' sample period [s] (the pose measurement's)."""
        return self._period

    def decision_time(self, context) -> float:
        """When the bank decided (nan: not yet)."""
        return float(
            _Status(context.get_discrete_state(self._status).value()).decision_time
        )

    # ------------------------------------------------------------ filters
    def _initial(self, pose, velocity):
        c = self._config
        X = np.zeros((self._n, NUM_STATES))
        X[:, POSE] = pose
        X[:, VELOCITY] = velocity
        X[:, EFFECTIVENESS] = np.where(self._faulty, c.effectiveness_prior, 1.0)
        X[:, EFFECTIVENESS] *= 1.0 - self._locked
        X[:, MASS] = X[:, DAMPING] = 1.0
        sigma = np.concatenate(
            [
                [c.position_sigma_m, c.position_sigma_m, c.heading_sigma_rad],
                [c.initial_speed_sigma, c.initial_speed_sigma],
                [c.initial_yaw_rate_sigma],
                [c.effectiveness_prior_sigma] * 4,
                [c.mass_scale_sigma, c.damping_scale_sigma],
            ]
        )
        P = (self._free * sigma**2)[:, :, None] * np.eye(NUM_STATES)
        return X, P

    def delivered_torques(self, X, tau):
        """The torques (n, 4) the wheels of states X deliver under the
        commanded `tau` (4, or (n, 4)): effectiveness times the command,
        within the motor's speed-dependent bounds at each state's wheel
        speeds (as the plant's actuators limit it: a command the motor
        cannot give at that speed is not a weak wheel), and their
        derivatives (n, 4) with respect to the effectiveness and to the
        wheel speed."""
        wanted = X[:, EFFECTIVENESS] * tau
        speeds = X[:, VELOCITY] @ self._wheel_rates.T
        motor = self._motor
        upper, lower = motor.upper(speeds), motor.lower(speeds)
        delivered = np.clip(wanted, lower, upper)
        free = delivered == wanted
        # A bound below the current limit falls with the speed at the
        # motor's slope (both bounds: d upper / d speed = d lower / d speed).
        at_bound = np.where(delivered == upper, upper, lower)
        sloped = (
            ~free & (np.abs(at_bound) > 0.0) & (np.abs(at_bound) < motor.current_limit)
        )
        return (
            delivered,
            np.where(free, tau, 0.0),
            np.where(sloped, -motor.slope, 0.0),
        )

    def accelerations(self, X, tau, hypotheses=None):
        """Body accelerations (n, 3) of states X (n, 12) under the commanded
        torques `tau` (4, or a row (n, 4) for each), and the pieces of their
        Jacobian: M(mu)^-1 (n, 3, 3), the Coriolis terms C(v) (n, 3) and,
        per lock group of `_lock_groups`, the projection Pi (g, 3, 3) of the
        free accelerations onto the constraint and the constraint's
        pull-back gain (g, 3, 3):
        a = Pi M^-1 f - beta M^-1 H_L^T (H_L M^-1 H_L^T)^-1 H_L v,
        and `delivered_torques` (its three arrays).
        X holds the bank's hypotheses in order, or those of the indices
        `hypotheses` (n) into `BANK_HYPOTHESES`."""
        model = self.model
        v = X[:, VELOCITY]
        mu, delta = X[:, MASS], X[:, DAMPING]
        M = model.M_m + (mu - 1.0)[:, None, None] * self._body_inertia
        M_inv = np.linalg.inv(M)
        damping = v @ self._D.T
        coriolis = model.reduced_bias(v) - damping
        delivered = self.delivered_torques(X, tau)
        force = (
            delivered[0] @ model.A_m.T
            - delta[:, None] * damping
            - mu[:, None] * coriolis
        )
        a = np.einsum("kij,kj->ki", M_inv, force)
        beta = self._config.lock_recovery_rate
        projections = []
        for index, H, H_T in self._lock_groups_of(hypotheses):
            MH = M_inv[index] @ H_T
            gain = MH @ np.linalg.inv(H @ MH)  # M^-1 H^T (H M^-1 H^T)^-1
            pull = beta * (gain @ H)
            projection = np.eye(3) - gain @ H
            a[index] = np.einsum("kij,kj->ki", projection, a[index]) - np.einsum(
                "kij,kj->ki", pull, v[index]
            )
            projections.append((index, projection, pull))
        return a, M_inv, coriolis, projections, delivered

    def _lock_groups_of(self, hypotheses):
        """`_lock_groups` for the stack of hypotheses `hypotheses` (None:
        the bank's own)."""
        if hypotheses is None:
            return self._lock_groups
        groups = []
        for k, rows in self._lock_rows.items():
            index = np.flatnonzero(self._lock_count[hypotheses] == k)
            if index.size:
                H = rows[hypotheses[index]]
                groups.append((index, H, H.transpose(0, 2, 1)))
        return groups

    def _rate(self, X, tau, hypotheses=None):
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        v = X[:, VELOCITY]
        out = np.zeros_like(X)
        out[:, 0] = c * v[:, 0] - s * v[:, 1]
        out[:, 1] = s * v[:, 0] + c * v[:, 1]
        out[:, 2] = v[:, 2]
        out[:, VELOCITY] = self.accelerations(X, tau, hypotheses)[0]
        return out

    def rollout(self, X, hypotheses, torques, steps: int):
        """Poses (steps, n, 3) that the models of `hypotheses` (n indices
        into `BANK_HYPOTHESES`) predict from states X (n, 12) over `steps`
        periods, under the torques `torques(k, X)` (n, 4) commanded at the
        start of step k from the predicted states (the filters' prediction,
        without measurements)."""
        dt = self._period
        poses = np.empty((steps,) + X[:, POSE].shape)
        for k in range(steps):
            tau = torques(k, X)
            half = X + 0.5 * dt * self._rate(X, tau, hypotheses)
            X = X + dt * self._rate(half, tau, hypotheses)
            poses[k] = X[:, POSE]
        return poses

    def jacobian(self, X, tau, pull_back=True):
        """d(rate)/dX (n, 12, 12) at states X under torques `tau`; without
        the locked hypotheses' pull-back term when `pull_back` is false
        (the covariance's, see `_predict`)."""
        model = self.model
        n = X.shape[0]
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        ux, uy = X[:, 3], X[:, 4]
        v = X[:, VELOCITY]
        mu, delta = X[:, MASS], X[:, DAMPING]
        a, M_inv, coriolis, projections, delivered = self.accelerations(X, tau)
        J = np.zeros((n, NUM_STATES, NUM_STATES))
        J[:, 0, 2], J[:, 0, 3], J[:, 0, 4] = -s * ux - c * uy, c, -s
        J[:, 1, 2], J[:, 1, 3], J[:, 1, 4] = c * ux - s * uy, s, c
        J[:, 2, 5] = 1.0
        coriolis_jacobian = model.reduced_bias_jacobian(v) - self._D
        J[:, VELOCITY, VELOCITY] = -M_inv @ (
            delta[:, None, None] * self._D + mu[:, None, None] * coriolis_jacobian
        )
        _, by_effectiveness, by_speed = delivered
        J[:, VELOCITY, EFFECTIVENESS] = M_inv @ (
            model.A_m[None] * by_effectiveness[:, None, :]
        )
        J[:, VELOCITY, VELOCITY] += M_inv @ (
            (model.A_m[None] * by_speed[:, None, :]) @ self._wheel_rates
        )
        J[:, VELOCITY, MASS] = np.einsum(
            "kij,kj->ki", M_inv, -(a @ self._body_inertia.T) - coriolis
        )
        J[:, VELOCITY, DAMPING] = -np.einsum("kij,kj->ki", M_inv, v @ self._D.T)
        # Locked hypotheses: a = Pi a_free(a) - pull v, with the mass term
        # above already taken at the constrained a (exact: H_L da = 0).
        for index, projection, pull in projections:
            J[index, VELOCITY] = projection @ J[index, VELOCITY]
            if pull_back:
                J[index, VELOCITY, VELOCITY] -= pull
        return J

    def _step(self, X, P, L, penalties, tau, pose, measured: bool):
        """One sample of every filter: the prediction under the torques
        `tau` and, when `measured`, the update on `pose` with the windowed
        log-likelihoods L (less the onset prices `penalties`, see
        `_restart_lagging_locks`). Returns the new X, P and L (not shifted
        to a maximum of 0)."""
        c = self._config
        X, P = self._predict(X, P, tau)
        if measured:
            nu = pose - X[:, POSE]
            nu[:, 2] = wrap_angle(nu[:, 2])
            S = P[:, :3, :3] + self.R
            S_inv = np.linalg.inv(S)
            K = P[:, :, :3] @ S_inv
            X = X + np.einsum("kij,kj->ki", K, nu)
            P = P - K @ P[:, :3, :]
            P = 0.5 * (P + P.transpose(0, 2, 1))
            # The forgetting acts on the data's log-likelihood, not on a
            # restarted lock's onset price (L = data - penalty).
            L = (
                c.forgetting * L
                - (1.0 - c.forgetting) * penalties
                - 0.5
                * (np.einsum("ki,kij,kj->k", nu, S_inv, nu) + np.log(np.linalg.det(S)))
            )
        X[:, 6:] = np.clip(X[:, 6:], _LOWER, _UPPER)
        return X, P, L

    def _remember(self, history, X, P, tau, pose, measured: bool) -> np.ndarray:
        """The look-back of `onset_lookback_s` with this sample added: the
        number of samples held, then per sample (oldest first) the state and
        covariance of "no fault" after it and its torques, pose and whether
        it was measured."""
        if self._lookback == 0:
            return history
        held = self._lookback + 1
        entries = np.roll(history[1:].reshape(held, _ENTRY), -1, axis=0)
        entries[-1] = np.concatenate([X[0], P[0].ravel(), tau, pose, [measured]])
        return np.concatenate([[min(history[0] + 1, held)], entries.ravel()])

    def _predict(self, X, P, tau):
        """One RK2 step of every hypothesis's model and its covariance."""
        dt = self._period
        X_next = X + dt * self._rate(X + 0.5 * dt * self._rate(X, tau), tau)
        # The covariance follows the lock's constraint but not its pull-back:
        # a seizing wheel's slide leaves the velocity no more certain than a
        # free wheel's. With it, a restarted lock's sharper prediction of a
        # robot at rest alone outscores "no fault" by a decision margin
        # within a minute at the goal (measured on scenario 1).
        F = np.eye(NUM_STATES) + dt * self.jacobian(X, tau, pull_back=False)
        P_next = (F @ P @ F.transpose(0, 2, 1)) * self._free_pairs + self._Qdt
        return X_next, P_next

    # ----------------------------------------------------------- decisions
    def conclusions(self, X):
        """The wheel set each hypothesis concludes (its wheels estimated
        below `faulty_below`, or locked)."""
        weak = X[:, EFFECTIVENESS] < self._config.faulty_below
        return [
            h if locked else tuple(w for w in h if weak[k, w - 1])
            for k, (h, locked) in enumerate(BANK_HYPOTHESES)
        ]

    def locked_lead(self, concluded, L, wheels) -> float:
        """The log-likelihood lead of the locked hypothesis of the set
        `wheels` over the other hypotheses that conclude that set (lost or
        weakened wheels): +inf without a rival, nan without that locked
        hypothesis (for the empty set). From each hypothesis's conclusion
        (`conclusions`) and windowed log-likelihoods `L`."""
        concluding = [k for k, g in enumerate(concluded) if g == tuple(wheels)]
        locked = [k for k in concluding if BANK_HYPOTHESES[k][1]]
        if not locked:
            return math.nan
        rivals = [L[k] for k in concluding if k != locked[0]]
        return L[locked[0]] - max(rivals, default=-math.inf)

    def kind_unresolved(self, wheels, lead) -> bool:
        """Whether the set `wheels` whose locked hypothesis leads by `lead`
        (`locked_lead`) is neither surely lost nor surely locked."""
        c = self._config
        believed = c.pair_lock_margin if len(wheels) > 1 else c.kind_margin
        return math.isfinite(lead) and -c.kind_margin < lead < believed

    def _believed_locked(self, wheels, lead, believed: bool) -> np.ndarray:
        """The locked mask reported with an isolated set `wheels` whose
        locked hypothesis leads by `lead` (`locked_lead`; see the module
        doc): the set when that lead is at least -`ambiguity_margin` for
        one wheel (conservative: a controller that holds a lost wheel still
        keeps two degrees of freedom), `pair_lock_margin` for a pair (two
        locked wheels leave one: believed only on strong evidence). A set
        `believed` locked stays so until its lead falls `kind_margin` below
        that: at rest the forgetting wears the evidence away, not the
        fault."""
        c = self._config
        needed = -c.ambiguity_margin if len(wheels) == 1 else c.pair_lock_margin
        if believed:
            needed -= c.kind_margin
        return fault_mask(wheels) if lead >= needed else np.zeros(NUM_WHEELS)

    @staticmethod
    def _fault_lead(groups) -> float:
        """How far the best faulty conclusion leads "no fault" (`groups`)."""
        healthy = groups.get((), (-math.inf,))[0]
        faulty = max((v[0] for g, v in groups.items() if g), default=-math.inf)
        return faulty - healthy

    @staticmethod
    def groups(concluded, L):
        """{conclusion: (best log-likelihood, index of its best hypothesis)},
        from each hypothesis's conclusion (`conclusions`)."""
        groups = {}
        for k, conclusion in enumerate(concluded):
            if conclusion not in groups or L[k] > groups[conclusion][0]:
                groups[conclusion] = (L[k], k)
        return groups

    def _restart_lagging_locks(self, X, P, L, penalties):
        """A rotor may seize at any time: a locked hypothesis that lags the
        leader (L = 0) by more than `lock_onset_margin` restarts from the
        leader's state (its wheels locked from now on) at that lag, the
        price of an onset time not known: the CUSUM's maximum over onset
        times. The price is kept (`penalties`): a restarted hypothesis
        that fits no better than the leader stays that far behind instead
        of closing in through the forgetting. The restarted filter's
        pull-back then plays the locked wheel's slide."""
        margin = self._config.lock_onset_margin
        lagging = self._locked_index[L[self._locked_index] < -margin]
        if lagging.size == 0:
            return
        self._restart_from(X, P, int(np.argmax(L)), locked=lagging)
        L[lagging] = -margin
        penalties[lagging] = margin

    def _restart_from(self, X, P, leader, free=(), locked=()):
        """Restarts the hypotheses `free` (free effectiveness: their faulty
        wheels' back at the prior) and `locked` (their wheels locked) from
        the motion of hypothesis `leader`: its pose and velocity with their
        covariance. Each keeps its own model-error estimates (mass and
        damping scale, uncorrelated with the rest): the leader's are its
        explanation of the data, and a leader that has not yet seen the
        fault (no fault, or the wrong set) explains a lost wheel's missing
        torque by a heavier, undamped robot (mass 1.6, damping 0 within a
        second of a pair lost at speed), which a restarted set would then
        carry with it and make up for with effectiveness its lost wheels do
        not have."""
        c = self._config
        restarted = np.concatenate([np.asarray(free, int), np.asarray(locked, int)])
        if restarted.size == 0:
            return
        own_mean, own_covariance = X[restarted, MASS:], P[restarted, MASS:, MASS:]
        X[restarted] = X[leader]
        X[restarted, MASS:] = own_mean
        P[restarted] = P[leader] * self._free_pairs[restarted]
        P[restarted, MASS:, :] = 0.0
        P[restarted, :, MASS:] = 0.0
        P[restarted, MASS:, MASS:] = own_covariance
        if len(free):
            X[free, EFFECTIVENESS] = np.where(
                self._faulty[free] > 0, c.effectiveness_prior, 1.0
            )
            P[free, EFFECTIVENESS, :] = 0.0
            P[free, :, EFFECTIVENESS] = 0.0
            diagonal = np.arange(EFFECTIVENESS.start, EFFECTIVENESS.stop)
            P[free[:, None], diagonal, diagonal] = (
                self._faulty[free] * c.effectiveness_prior_sigma**2
            )
        if len(locked):
            X[locked, EFFECTIVENESS] = 1.0 - self._locked[locked]

    def _restart_at_onset(self, X, P, L, penalties, history):
        """A fault's onset suspected (a faulty conclusion leads "no fault"
        by `onset_restart_margin`): every fault hypothesis restarts, free
        effectiveness back at the prior, locked wheels locked, and the fault
        sets race from the onset: a set is isolated on what follows. Before
        it, the hypotheses that hold the right wheels faulty had seen them
        healthy for seconds (an estimate near 1 with a small variance that
        follows the fault only at the drift's pace), and a wrong set, less
        well seen, explained the onset's transient best for long enough to
        be isolated.

        They restart from the state of "no fault" `onset_lookback_s` ago
        (from the look-back `history`, `_remember`), replayed over the
        poses and torques since, at the likelihood of "no fault" plus what
        the replay gives them over it. Restarted from the leader's state now
        (without a look-back, or before one is held), they inherited its
        velocity: by the time a fault is suspected every filter is off the
        robot's motion, and the leader is often a lock restarted a sample
        before, its velocity pulled onto its constraint (robustness sample
        216: 0.33 m/s against the robot's 0.72 m/s), so that the sets raced
        from a motion that none of them could explain."""
        free, locked = self._fault_index, self._locked_index
        restarted = np.concatenate([free, locked])
        held = int(history[0]) if self._lookback else 0
        if held < 2:
            leader = int(np.argmax(L))
            self._restart_from(X, P, leader, free, locked)
            L[restarted], penalties[restarted] = L[leader], 0.0
            return
        X_replay, P_replay, L_replay = self._replay(X, P, history, free, locked)
        X[restarted], P[restarted] = X_replay[restarted], P_replay[restarted]
        L[restarted] = L[0] + L_replay[restarted] - L_replay[0]
        penalties[restarted] = 0.0

    def _replay(self, X, P, history, free, locked):
        """Every filter over the look-back `history` (`_remember`, at least
        two samples held): "no fault" from its state at the oldest sample
        and the hypotheses `free` and `locked` restarted from it
        (`_restart_from`; their model-error estimates from X, P). Returns
        the states, covariances and log-likelihoods (from 0) after the
        newest sample; "no fault"'s state is then its own now."""
        held = int(history[0])
        entries = history[1:].reshape(self._lookback + 1, _ENTRY)[-held:]
        X_replay, P_replay = X.copy(), P.copy()
        X_replay[0] = entries[0, :NUM_STATES]
        P_replay[0] = entries[0, NUM_STATES:_STATE_END].reshape(NUM_STATES, NUM_STATES)
        self._restart_from(X_replay, P_replay, 0, free, locked)
        L_replay = np.zeros(self._n)
        unpriced = np.zeros(self._n)
        for entry in entries[1:]:
            tau, pose = entry[_STATE_END : _STATE_END + 4], entry[_STATE_END + 4 : -1]
            X_replay, P_replay, L_replay = self._step(
                X_replay, P_replay, L_replay, unpriced, tau, pose, entry[-1] > 0.5
            )
        return X_replay, P_replay, L_replay

    def _restart_lagging_faults(self, X, P, L, penalties):
        """In free motion a wheel may fail at any time too: a hypothesis
        with free effectiveness that lags the leader by more than
        `lock_onset_margin` restarts from the leader's state with its
        faulty wheels' effectiveness back at the prior, at that lag (as
        `_restart_lagging_locks`). Without it, a hypothesis whose wheels
        were seen healthy for a while holds their effectiveness near 1 with
        a small variance and follows the fault only at the drift's pace,
        while a wrong set, less well seen, leads for a moment."""
        margin = self._config.lock_onset_margin
        lagging = self._fault_index[L[self._fault_index] < -margin]
        if lagging.size == 0:
            return
        self._restart_from(X, P, int(np.argmax(L)), free=lagging)
        L[lagging] = -margin
        penalties[lagging] = margin

    def _update(self, context, discrete_state):
        def group(index):
            return context.get_discrete_state(index).value().copy()

        def store(index, value):
            discrete_state.get_mutable_vector(index).SetFromVector(value)

        n, c = self._n, self._config
        status = _Status(group(self._status))
        pose = self._pose.Eval(context)
        t = context.get_time()
        motion = (
            int(self._motion.Eval(context)[0]) if self._motion.HasValue(context) else -1
        )
        if motion != status.motion:
            status.motion, status.motion_start, status.evaluated = motion, t, 0.0
        # An excitation planner's (systems.diagnosis.excitation_planner):
        # whether an excitation runs and whether it is the last one.
        asked = self._excitation.HasValue(context)
        ended = final = False
        if asked:
            active, final = (self._excitation.Eval(context) > 0.5).tolist()
            ended = status.excitation_active > 0.5 and not active
            status.excitation_active = float(active)
        # With the command's running integral, the torques read are
        # integrals (their differences over a period are the exact means).
        integrated = self._tau_integral.HasValue(context)
        tau_now = (self._tau_integral if integrated else self._tau).Eval(context)
        if not status.initialized:
            velocity = (
                self.model.body_velocity_from_wheel_speeds(
                    self._wheel_speeds.Eval(context)
                )
                if self._wheel_speeds.HasValue(context)
                else np.zeros(3)
            )
            X, P = self._initial(pose, velocity)
            status.initialized = 1.0
            store(self._means, X.ravel())
            store(self._covariances, P.ravel())
            store(self._torques, np.concatenate([tau_now, tau_now]))
            store(self._status, status[:])
            return
        X = group(self._means).reshape(n, NUM_STATES)
        P = group(self._covariances).reshape(n, NUM_STATES, NUM_STATES)
        L = group(self._likelihoods)
        penalties = group(self._onset_penalties)
        # The pose read now was measured one period ago, as was the one
        # before it: the filters step between those two instants, under the
        # torque commanded then (the difference of the last two integrals
        # read over the period; without them, the mean of the last two
        # torques read).
        previous = group(self._torques)
        if integrated:
            tau = (previous[:4] - previous[4:]) / self._period
        else:
            tau = 0.5 * (previous[:4] + previous[4:])
        measured = (
            not self._valid.HasValue(context) or self._valid.Eval(context)[0] > 0.5
        )
        X, P, L = self._step(X, P, L, penalties, tau, pose, measured)
        history = self._remember(group(self._history), X, P, tau, pose, measured)
        if measured:
            L -= L.max()  # keep them bounded; only differences matter
            self._restart_lagging_locks(X, P, L, penalties)
            if asked and motion < 0:
                self._restart_lagging_faults(X, P, L, penalties)
        concluded = self.conclusions(X)
        groups = self.groups(concluded, L)
        if (
            measured
            and asked
            and motion < 0
            and status.outcome == PENDING
            and c.onset_restart_margin is not None
        ):
            fault_lead = self._fault_lead(groups)
            if status.suspected < 0.5 and fault_lead > c.onset_restart_margin:
                self._restart_at_onset(X, P, L, penalties, history)
                status.suspected = 1.0
                concluded = self.conclusions(X)
                groups = self.groups(concluded, L)
            elif -fault_lead > c.decision_margin:
                status.suspected = 0.0  # no fault after all: watch again
        if measured:
            store(self._onset_penalties, penalties)
        store(self._means, X.ravel())
        store(self._covariances, P.ravel())
        store(self._likelihoods, L)
        store(self._history, history)
        store(self._torques, np.concatenate([tau_now, previous[:4]]))
        store(
            self._conclusion_likelihoods,
            [groups.get(h, (-math.inf,))[0] for h in HYPOTHESES],
        )
        ranked = sorted(groups.items(), key=lambda item: -item[1][0])
        (best, (best_L, best_k)) = ranked[0]
        lead = best_L - ranked[1][1][0] if len(ranked) > 1 else math.inf
        if self._fault_lead(groups) > c.decision_margin:
            status.detected = 1.0
        if status.outcome == PENDING:
            sigma = np.sqrt(np.maximum(P[best_k].diagonal()[EFFECTIVENESS], 0.0))
            store(self._effectiveness, X[best_k, EFFECTIVENESS])
            store(self._effectiveness_sigma, sigma)
            candidates = [
                g for g, v in groups.items() if v[0] >= best_L - c.ambiguity_margin
            ]
            store(self._candidates, _hypothesis_mask(candidates))
            self._decide(status, motion, t, best, lead, candidates, discrete_state)
            if (
                c.kind_motion
                and motion >= 0
                and status.outcome == ISOLATED
                and status.decision_time == t
                and self.kind_unresolved(best, self.locked_lead(concluded, L, best))
            ):
                status.motion_request = 2.0  # the turn: locked or lost?
            if ended and status.outcome == PENDING:
                self._after_excitation(
                    status, t, best, lead, candidates, final, discrete_state
                )
        elif status.outcome == ISOLATED and motion < 0 and status.used_motions == 0:
            if not asked:
                self._grow(status, t, best, lead, context, discrete_state)
            elif ended and lead > c.decision_margin:
                # An excitation asked whether the isolated set is the right
                # one: a faulty set that leads every other by the decision
                # margin at its end replaces it (grown, shrunk or another);
                # "no fault" leading so retracts the isolation (a false
                # alarm, a camera's occlusion read as a fault).
                discrete_state.get_mutable_vector(self._fault_state).SetFromVector(
                    fault_mask(best)
                )
                if not best:
                    status.outcome, status.decision_time = PENDING, math.nan
                    status.detected, status.locked_lead = 0.0, math.nan
                    store(self._wheel_locked, np.zeros(NUM_WHEELS))
                    store(self._unusable, np.zeros(NUM_WHEELS))
                    store(self._believed_effectiveness, np.ones(NUM_WHEELS))
        if status.outcome != PENDING:
            # After the decision: the estimate of the decided conclusion.
            decided = self._decided(context, discrete_state)
            k = groups[decided][1] if decided in groups else best_k
            store(self._effectiveness, X[k, EFFECTIVENESS])
            store(
                self._effectiveness_sigma,
                np.sqrt(np.maximum(P[k].diagonal()[EFFECTIVENESS], 0.0)),
            )
            isolated = fault_mask(decided)
            if status.outcome == ISOLATED:
                status.locked_lead = self.locked_lead(concluded, L, decided)
                was_locked = context.get_discrete_state(self._wheel_locked).value()
                locked = self._believed_locked(
                    decided,
                    status.locked_lead,
                    bool((was_locked @ isolated) == len(decided) > 0),
                )
                # In steps of 0.05: the controller prepares one set-up per
                # belief, so a belief that moves at every sample would cost
                # it a new one each time.
                estimate = np.round(X[k, EFFECTIVENESS] / _BELIEF_STEP) * _BELIEF_STEP
                believed = np.where(isolated > 0, estimate, 1.0)
                believed[locked > 0] = 0.0
                store(self._wheel_locked, locked)
                store(self._believed_effectiveness, believed)
                # Usable only when surely so: a lost wheel whose estimate
                # has not come down yet, driven with 1 / e times its share,
                # would make the whole robot lurch.
                sigma = np.sqrt(np.maximum(P[k].diagonal()[EFFECTIVENESS], 0.0))
                doubtful = estimate - c.usable_sigmas * sigma < c.usable_floor
                isolated *= (believed < c.usable_above) | doubtful | (locked > 0)
            # Inconclusive: no wheel that a candidate holds faulty is relied on.
            store(self._unusable, isolated)
        store(self._status, status[:])

    def _grow(self, status, t, best, lead, context, discrete_state):
        """Free motion after an isolation: a larger set that has led every
        other conclusion by `decision_margin` for `growth_hold_s` replaces
        the isolated one (faults are permanent, so the set only grows; the
        decision time stays the first). The hold rides out the fault's
        onset, when a pair's hypothesis briefly explains the transient by
        a second weak wheel."""
        code = float(lock_bits(fault_mask(best)))
        if not (
            lead > self._config.decision_margin
            and set(best) > set(self._decided(context))
        ):
            status.growing_set = 0.0
            return
        if status.growing_set != code:
            status.growing_set, status.growing_since = code, t
        elif t - status.growing_since >= self._config.growth_hold_s - 1e-9:
            discrete_state.get_mutable_vector(self._fault_state).SetFromVector(
                fault_mask(best)
            )
            status.growing_set = 0.0

    def _after_excitation(
        self, status, t, best, lead, candidates, final, discrete_state
    ):
        """An excitation ended with no fault isolated: "no fault" leading by
        the decision margin clears the detection (the question was asked
        and answered); after the last one, a detection left open is
        inconclusive."""
        c = self._config
        if not best and lead > c.decision_margin:
            status.detected = 0.0
        elif final and status.detected:
            status.outcome, status.decision_time = INCONCLUSIVE, t
            discrete_state.get_mutable_vector(self._fault_state).SetFromVector(
                fault_mask(sorted({w for g in candidates for w in g}))
            )

    def _decided(self, context, discrete_state=None) -> tuple[int, ...]:
        """The isolated fault set (1-based wheels), from the state being
        updated when given, else from the context."""
        state = (
            discrete_state.get_vector(self._fault_state)
            if discrete_state is not None
            else context.get_discrete_state(self._fault_state)
        )
        return tuple(int(w) + 1 for w in np.flatnonzero(state.value()))

    def _decide(self, status, motion, t, best, lead, candidates, discrete_state):
        c = self._config

        def finish(outcome, wheels):
            status.outcome, status.decision_time = outcome, t
            status.motion_request = 0.0
            discrete_state.get_mutable_vector(self._fault_state).SetFromVector(
                fault_mask(wheels)
            )

        if motion < 0:
            if status.used_motions == 0 and best and lead > c.decision_margin:
                finish(ISOLATED, best)  # free motion: only a fault ends it
            return
        if status.evaluated or t - status.motion_start < c.motion_decision_s - 1e-9:
            return
        status.evaluated = 1.0
        status.used_motions = motion + 1
        if lead > c.decision_margin:
            finish(ISOLATED if best else HEALTHY, best)
        elif motion + 1 < c.max_motions:
            status.motion_request = 1.0
        else:
            finish(INCONCLUSIVE, sorted({w for g in candidates for w in g}))


def _confidence(locked_lead: float) -> float:
    """P(locked | locked or not) of the isolated set from its locked
    hypothesis's log-likelihood lead (nan before an isolation)."""
    if math.isnan(locked_lead):
        return math.nan
    return 0.5 * (1.0 + math.tanh(0.5 * locked_lead))  # logistic, overflow-free


def _hypothesis_mask(conclusions) -> np.ndarray:
    wanted = {frozenset(g) for g in conclusions}
    return np.array([1.0 if frozenset(h) in wanted else 0.0 for h in HYPOTHESES])
