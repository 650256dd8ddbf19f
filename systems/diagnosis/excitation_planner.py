"""Active diagnosis: the closed loop asks its wheels the question when the
hypothesis bank's evidence is not there.

In the closed loop the bank learns only what the navigation excites: a fault
that strikes as the robot slows down, or a robot at rest, leaves the
hypotheses tied. The planner watches the bank and, when

- ``unisolated``: a fault has been detected but not isolated for
  `ExcitationConfig.isolation_bound_s` (moving or at rest); it ends early
  once the bank has isolated a set (or decided otherwise);
- ``revision``: after an isolation, another fault set leads every other
  conclusion by the decision margin (a fault's onset at speed can make a
  wrong set lead for a moment, long enough to be isolated; a single fault's
  model error can pass for a pair). The bank then revises its set only on
  the evidence at the end of the excitation, not on a hold during
  navigation;
- ``ambiguous``: another conclusion has led the isolated set, by less than
  the decision margin, for `isolation_bound_s` (a wheel isolated by
  mistake is no longer driven, so nothing shows it healthy);
- ``kind``: the isolated set's kind, locked or lost, is unresolved
  (`HypothesisBank.kind_unresolved`);
- ``health_check`` (optional): the robot is at rest at its goal and has not
  been checked,

it starts an excitation (`systems.control.excitation`): a short body motion
that the controller drives instead of its navigation law, then resumes. It
drives every wheel: those that the controller uses with their believed
effectiveness, the others as healthy (a wheel no longer driven has shown
nothing since it was isolated). Revisions, ambiguities and kinds are asked
only `onset_settle_s` after the bank first detected a fault: the onset's
transient leaves the leads unreliable for a moment.
The motion is the one among `DIRECTIONS` whose predicted poses under the
competing hypotheses diverge most: each hypothesis's model (the bank's
filters, `HypothesisBank.rollout`) is run under the excitation law from its
current estimate, and a direction scores the least, over pairs of
competitors, of the expected log-likelihood ratio of the pose measurements
that separate them, sum_t |p_i(t) - p_j(t)|^2_R^-1 / 2 with R the bank's
measurement noise. A direction is admissible when every competitor's
predicted path keeps `clearance_m` beyond the robot's radius to every
obstacle and the wall (or, where the robot already is closer, does not get
closer). The reference's wheel speeds are within the controller's cap by
construction (checked when the planner is built), and the start velocity
is only braked. Without an admissible direction no excitation starts (the
planner asks again at the next sample).

Every request is in the ``excitation`` output (the plan, logged by the
closed loop): when, why, which motion; the bank's scores before and after
are in its logged ``conclusion_log_likelihoods``.
"""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.control.excitation import (
    DIRECTIONS,
    PLAN,
    PLAN_SIZE,
    REASONS,
    ExcitationLaw,
)
from systems.control.navigation_function import Workspace
from systems.diagnosis.hypothesis_bank import (
    BANK_HYPOTHESES,
    NUM_STATES,
    POSE,
    VELOCITY,
    HypothesisBank,
)
from systems.model.angles import wrap_angle
from systems.model.faults import INCONCLUSIVE, ISOLATED, PENDING

UNISOLATED, REVISION, AMBIGUOUS, KIND, HEALTH_CHECK = (
    REASONS.index(r) + 1 for r in REASONS
)


@dataclasses.dataclass
class _Evidence:
    """The bank's outputs at one sample, and the question they leave."""

    #: The filters' states (21, 12) and windowed log-likelihoods (21).
    X: np.ndarray
    L: np.ndarray
    outcome: int
    #: A reason code of `REASONS` (1-based), or None.
    question: int | None
    #: Indices into `BANK_HYPOTHESES` of the hypotheses to separate.
    competitors: list
    #: The controller's beliefs: effectiveness and unusable wheels (4).
    effectiveness: np.ndarray
    unusable: np.ndarray


#: Body speed [m/s] and yaw rate [rad/s] below which the robot is at rest.
_REST_SPEED_MPS, _REST_YAW_RATE_RADPS = 0.01, 0.05


class ExcitationPlanner(LeafSystem):
    """Starts diagnostic excitations when the bank's evidence is missing.

    .. pydrake_system::

        name: ExcitationPlanner
        input_ports:
        - filter_means
        - log_likelihoods
        - outcome
        - detected
        - fault_state
        - unusable_wheels
        - believed_effectiveness
        output_ports:
        - excitation
        - excitation_state

    The inputs are the `HypothesisBank`'s outputs of those names. Outputs:

    - ``excitation`` (`PLAN_SIZE`): the current plan
      (`systems.control.excitation.PLAN`), for the controller; ``active`` 0
      between excitations (the last plan's fields kept).
    - ``excitation_state`` (2): whether an excitation runs, and whether no
      further one will be asked for (the bank's ``excitation`` input).
    """

    def __init__(
        self,
        bank: HypothesisBank,
        law: ExcitationLaw,
        workspace: Workspace,
        robot_radius_m: float,
        goal,
        wheel_speed_cap_radps: float,
        position_tolerance_m: float = 0.02,
        heading_tolerance_rad: float | None = None,
    ):
        super().__init__()
        self._bank = bank
        self._law = law
        self._config = law.config
        self._period = bank.period_s
        self._margin = bank.config.decision_margin
        self._goal = np.asarray(goal, dtype=float)
        self._goal_tolerance = position_tolerance_m
        #: None: the heading is not controlled (not part of "at the goal").
        self._heading_tolerance = heading_tolerance_rad
        peak = law.peak_wheel_speed_radps()
        if peak > wheel_speed_cap_radps:
            raise ValueError(
                f"excitation.speed_mps and excitation.yaw_rate_radps ask the "
                f"wheels for up to {peak:.1f} rad/s: must stay within the "
                f"controller's wheel-speed cap of {wheel_speed_cap_radps:.1f} rad/s "
                "(lower them, or raise controller.max_wheel_speed_fraction)"
            )
        #: The free space's bounds: (centre, radius) of the inflated wall
        #: (inside) and of each inflated obstacle (outside).
        r = robot_radius_m
        self._wall = (np.asarray(workspace.center), workspace.radius - r)
        self._obstacles = [
            (np.asarray(o.center), o.radius + r) for o in workspace.obstacles
        ]
        R = bank.R
        self._R_inv = np.diag(1.0 / np.diag(R))
        self._means = self.DeclareVectorInputPort(
            "filter_means", len(BANK_HYPOTHESES) * NUM_STATES
        )
        self._likelihoods = self.DeclareVectorInputPort(
            "log_likelihoods", len(BANK_HYPOTHESES)
        )
        self._outcome = self.DeclareVectorInputPort("outcome", 1)
        self._detected = self.DeclareVectorInputPort("detected", 1)
        self._fault_state = self.DeclareVectorInputPort("fault_state", 4)
        self._unusable = self.DeclareVectorInputPort("unusable_wheels", 4)
        self._effectiveness = self.DeclareVectorInputPort("believed_effectiveness", 4)
        plan = PLAN(np.zeros(PLAN_SIZE))
        plan.direction = -1
        self._plan = self.DeclareDiscreteState(plan[:])
        # Since when a question has been open (nan: none), when the last
        # excitation ended, whether the goal's health check ran, when the
        # bank first detected a fault (nan: not yet).
        self._clock = self.DeclareDiscreteState(
            np.array([math.nan, -math.inf, 0.0, math.nan])
        )
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareStateOutputPort("excitation", self._plan)
        self.DeclareVectorOutputPort(
            "excitation_state",
            2,
            self._calc_state,
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def law(self) -> ExcitationLaw:
        return self._law

    def _calc_state(self, context, output):
        plan = PLAN(context.get_discrete_state(self._plan).value())
        output.SetFromVector(
            [plan.active, float(plan.count >= self._config.max_requests)]
        )

    # ----------------------------------------------------------- the loop
    def _update(self, context, discrete_state):
        c = self._config
        t = context.get_time()
        plan = PLAN(context.get_discrete_state(self._plan).value().copy())
        since, last_end, checked, detected_at = context.get_discrete_state(
            self._clock
        ).value()
        if plan.active and t >= plan.start + plan.duration - 1e-9:
            plan.active, last_end = 0.0, t
        elif (
            plan.active
            and plan.reason == UNISOLATED
            and self._outcome.Eval(context)[0] != PENDING
        ):
            # The question it asks (which set?) has been answered meanwhile:
            # the planner reads the bank's outcome of the sample before, so
            # an excitation may start on the very sample the bank isolates.
            # It ends now, with the duration it ran.
            plan.active, last_end, plan.duration = 0.0, t, t - plan.start
        if math.isnan(detected_at) and self._detected.Eval(context)[0] > 0.5:
            detected_at = t
        if plan.active or plan.count >= c.max_requests:
            # No question can be asked now.
            discrete_state.get_mutable_vector(self._plan).SetFromVector(plan[:])
            discrete_state.get_mutable_vector(self._clock).SetFromVector(
                [since, last_end, checked, detected_at]
            )
            return
        evidence = self._evidence(context)
        # Since when the evidence has been unresolved (a detection not
        # isolated, an isolated set not leading by the decision margin).
        if evidence.question not in (UNISOLATED, AMBIGUOUS, KIND):
            since = math.nan
        elif math.isnan(since):
            since = t
        if t - last_end >= c.cooldown_s - 1e-9:
            reason = evidence.question
            if (
                reason in (UNISOLATED, AMBIGUOUS, KIND)
                and t - since < c.isolation_bound_s - 1e-9
            ):
                reason = None
            if reason in (REVISION, AMBIGUOUS, KIND) and not (
                t - detected_at >= c.onset_settle_s - 1e-9
            ):
                reason = None  # the onset's transient still settling
            if reason is None and c.health_check_at_goal and not checked:
                if evidence.outcome == PENDING and self._at_rest_at_goal(evidence):
                    reason = HEALTH_CHECK
            if reason is not None and self._start(t, reason, evidence, plan):
                if reason == HEALTH_CHECK:
                    checked = 1.0
        discrete_state.get_mutable_vector(self._plan).SetFromVector(plan[:])
        discrete_state.get_mutable_vector(self._clock).SetFromVector(
            [since, last_end, checked, detected_at]
        )

    def _evidence(self, context) -> "_Evidence":
        """The bank's evidence now, and the question it leaves (a reason, or
        None) with the hypotheses that compete in it."""
        c = self._config
        bank = self._bank
        X = self._means.Eval(context).reshape(len(BANK_HYPOTHESES), NUM_STATES)
        L = self._likelihoods.Eval(context)
        outcome = int(self._outcome.Eval(context)[0])
        evidence = _Evidence(
            X,
            L,
            outcome,
            None,
            [],
            self._effectiveness.Eval(context).copy(),
            self._unusable.Eval(context).copy(),
        )
        detected = self._detected.Eval(context)[0] > 0.5
        if outcome == INCONCLUSIVE or (
            outcome == PENDING and not detected and not c.health_check_at_goal
        ):
            return evidence  # no question (the fault-free run's every sample)
        concluded = bank.conclusions(X)
        groups = bank.groups(concluded, L)
        ranked = sorted(groups.items(), key=lambda item: -item[1][0])
        # The plausible conclusions: a hypothesis restarted at its onset
        # price (the bank's lock_onset_margin) has explained nothing yet.
        plausible = -bank.config.lock_onset_margin + 1e-6
        leading = [k for _, (l, k) in ranked[: c.competitors] if l > plausible]
        evidence.competitors = leading
        best, (best_L, best_k) = ranked[0]
        lead = best_L - ranked[1][1][0] if len(ranked) > 1 else math.inf
        if outcome == PENDING:
            if detected:
                evidence.question = UNISOLATED
            return evidence
        if outcome != ISOLATED:
            return evidence
        decided = tuple(
            int(w) + 1 for w in np.flatnonzero(self._fault_state.Eval(context) > 0.5)
        )
        if best and best != decided and lead > self._margin:
            # The new leader against the isolated set (when a hypothesis
            # still concludes it) and the next ones.
            evidence.question = REVISION
            ranked_k = [best_k] + ([groups[decided][1]] if decided in groups else [])
            evidence.competitors = list(dict.fromkeys(ranked_k + leading))[
                : max(2, c.competitors)
            ]
            return evidence
        if best != decided:
            # Another conclusion leads the isolated set, by less than the
            # decision margin. (The isolated set's own lead over "no fault"
            # may fade without this: once the controller stops driving the
            # isolated wheels, the two predict alike, and the forgetting
            # wears the evidence down. Faults are permanent: no question.)
            evidence.question = AMBIGUOUS
            return evidence
        if bank.kind_unresolved(decided, bank.locked_lead(concluded, L, decided)):
            concluding = [k for k, g in enumerate(concluded) if g == decided]
            locked = [k for k in concluding if BANK_HYPOTHESES[k][1]]
            lost = max(
                (k for k in concluding if not BANK_HYPOTHESES[k][1]), key=lambda k: L[k]
            )
            evidence.question, evidence.competitors = KIND, [locked[0], lost]
        return evidence

    def _at_rest_at_goal(self, evidence) -> bool:
        leader = evidence.X[int(np.argmax(evidence.L))]
        ux, uy, w = leader[VELOCITY]
        return (
            math.hypot(ux, uy) < _REST_SPEED_MPS
            and abs(w) < _REST_YAW_RATE_RADPS
            and math.hypot(*(leader[:2] - self._goal[:2])) < self._goal_tolerance
            and (
                self._heading_tolerance is None
                or abs(wrap_angle(leader[2] - self._goal[2])) < self._heading_tolerance
            )
        )

    # ----------------------------------------------------- the motion
    def _start(self, t, reason, evidence, plan) -> bool:
        """Starts the best admissible excitation separating the evidence's
        competitors into `plan`; False when none is admissible."""
        X, competitors = evidence.X, np.asarray(evidence.competitors)
        if competitors.size < 2:
            return False
        v0 = X[int(np.argmax(evidence.L)), VELOCITY].copy()
        # Every wheel: those the controller uses with their believed
        # effectiveness, the others as healthy (a wheel no longer driven has
        # shown nothing since, while the forgetting wore its evidence away).
        e = np.where(evidence.unusable > 0.5, 1.0, evidence.effectiveness)
        scores = self.scores(X[competitors], competitors, v0, e)
        if not np.isfinite(scores).any():
            return False
        direction = int(np.argmax(scores))
        plan.active, plan.start = 1.0, t
        plan.duration = self._law.duration(v0)
        plan.v0_x, plan.v0_y, plan.v0_w = v0
        plan.direction = direction
        plan.e1, plan.e2, plan.e3, plan.e4 = e
        plan.reason = reason
        plan.count += 1
        return True

    def scores(self, X, hypotheses, v0, e) -> np.ndarray:
        """Per direction of `DIRECTIONS`: the least expected log-likelihood
        ratio between pairs of the hypotheses `hypotheses` (states X, the
        leading one first) over an excitation from body velocity v0 with
        wheel effectiveness e (see the module doc); -inf where a direction
        is not admissible."""
        law = self._law
        m, n = len(DIRECTIONS), len(hypotheses)
        brake = law.brake_time(v0)
        steps = max(1, int(math.ceil(law.duration(v0) / self._period)))
        # Rows: direction-major, one per (direction, hypothesis).
        rows = np.tile(hypotheses, m)
        X0 = np.tile(X, (m, 1))
        references = [
            [law.reference(d, v0, brake, (k + 0.5) * self._period) for d in range(m)]
            for k in range(steps)
        ]

        def torques(k, Xk):
            v_ref = np.repeat([r[0] for r in references[k]], n, axis=0)
            a_ref = np.repeat([r[1] for r in references[k]], n, axis=0)
            return law.torques_for(e, v_ref, a_ref, Xk[:, VELOCITY])

        poses = self._bank.rollout(X0, rows, torques, steps)
        poses = poses.reshape(steps, m, n, 3)
        scores = np.full(m, math.inf)
        for i in range(n):
            for j in range(i + 1, n):
                d = poses[:, :, i] - poses[:, :, j]
                d[..., 2] = wrap_angle(d[..., 2])
                llr = 0.5 * np.einsum("tmi,ij,tmj->m", d, self._R_inv, d)
                scores = np.minimum(scores, llr)
        return np.where(self._admissible(X[:, POSE], poses), scores, -math.inf)

    def _admissible(self, start, poses) -> np.ndarray:
        """Per direction: every hypothesis's path (`poses`) keeps its
        clearance, or does not lose any where it starts within it."""
        need = self._config.clearance_m
        ok = np.ones(poses.shape[1], dtype=bool)
        p = poses[..., :2]
        bounds = [(*self._wall, -1.0)] + [(c, r, 1.0) for c, r in self._obstacles]
        for centre, radius, side in bounds:
            # Signed clearance: beyond the obstacle, or inside the wall.
            path = side * (np.linalg.norm(p - centre, axis=-1) - radius)
            now = side * (np.linalg.norm(start[:, :2] - centre, axis=-1) - radius)
            ok &= path.min(axis=(0, 2)) >= np.minimum(need, now.min()) - 1e-9
        return ok
