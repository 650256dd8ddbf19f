"""Model-based fault isolation by a bank of hypotheses.

For each of the 11 hypotheses (no fault, four single faults, six pairs) an
extended Kalman filter runs the reduced roll-mode model of
`systems.mecanum_model` (M_m v_dot = A_m tau_h - B_m(v), with the faulty
wheels' commanded torques set to zero) on the measured poses. The filters'
innovation log-likelihoods, summed with a forgetting factor (a sliding
window), say which hypothesis explains the motion: this works during any
motion, diagnostic or Navigation-Function driven. Where two hypotheses
explain the motion equally well (the motion so far does not excite their
difference), the bank says "ambiguous" and names the set.
"""

import dataclasses
import itertools
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.mecanum_model import MecanumModel
from systems.validation import check_fields

#: The hypotheses: tuples of faulty wheel numbers (1-based).
HYPOTHESES = ((),) + tuple((w,) for w in range(1, 5)) + tuple(
    itertools.combinations(range(1, 5), 2))


@dataclasses.dataclass
class BankConfig:
    """Tuning of the hypothesis bank."""
    #: Process noise on the body accelerations [m/s^2, m/s^2, rad/s^2]
    #: (model mismatch: actuator lag, unmodelled slip).
    acceleration_sigma: float = 0.005
    yaw_acceleration_sigma: float = 0.02
    #: Forgetting factor per sample of the summed log-likelihoods.
    forgetting: float = 0.995
    #: Log-likelihood margin over every other hypothesis for a decision.
    decision_margin: float = 12.0
    #: Margin within which hypotheses are reported as ambiguous.
    ambiguity_margin: float = 4.0
    #: With a motion_index input: ask for a further motion when nothing is
    #: decided this long into a motion [s].
    motion_decision_s: float = 1.1
    #: Measurement noise assumed by the filters [m, rad].
    position_sigma_m: float = 0.002
    heading_sigma_rad: float = math.radians(0.3)

    def validate(self) -> "BankConfig":
        check_fields(self, "bank.", ("acceleration_sigma",
                                     "yaw_acceleration_sigma",
                                     "decision_margin", "ambiguity_margin",
                                     "motion_decision_s", "position_sigma_m",
                                     "heading_sigma_rad"))
        check_fields(self, "bank.", ("forgetting",), "in (0, 1]",
                     lambda v: 0 < v <= 1)
        return self


class _Filter:
    """EKF of one hypothesis on the state (x, y, theta, ux, uy, w)."""

    def __init__(self, bank, healthy):
        self.bank = bank
        self.healthy = healthy

    def predict(self, s, P, tau, dt):
        model = self.bank.model
        force = model.A_m @ (tau * self.healthy)
        k1 = _rate(model, s, force)
        k2 = _rate(model, s + 0.5 * dt * k1, force)
        s_new = s + dt * k2
        th, ux, uy = s[2], s[3], s[4]
        c, si = math.cos(th), math.sin(th)
        A = np.zeros((6, 6))
        A[0, 2], A[0, 3], A[0, 4] = -si * ux - c * uy, c, -si
        A[1, 2], A[1, 3], A[1, 4] = c * ux - si * uy, si, c
        A[2, 5] = 1.0
        A[3:, 3:] = -model.M_m_inv @ model.reduced_bias_jacobian(s[3:])
        F = np.eye(6) + dt * A
        return s_new, F @ P @ F.T + self.bank.Q * dt


def _rate(model: MecanumModel, state, force) -> np.ndarray:
    """d/dt (x, y, theta, ux, uy, w) in roll mode under generalized force
    A_m tau."""
    c, si = math.cos(state[2]), math.sin(state[2])
    v = state[3:]
    out = np.empty(6)
    out[0] = c * v[0] - si * v[1]
    out[1] = si * v[0] + c * v[1]
    out[2] = v[2]
    out[3:] = model.M_m_inv @ (force - model.reduced_bias(v))
    return out


class HypothesisBank(LeafSystem):
    """Fault isolation by a bank of 11 hypothesis filters.

    .. pydrake_system::

        name: HypothesisBank
        input_ports:
        - measured_pose
        - commanded_torques
        - motion_index
        - valid
        output_ports:
        - fault_state
        - log_likelihoods
        - ambiguity
        - request_motion
        - decided

    - ``commanded_torques`` (4): what the controller asks of the wheels
      (before any fault).
    - ``valid`` (1, optional): 0 when the pose measurement is stale (the
      camera lost the marker): the filters then only predict.
    - ``motion_index`` (1, optional): the diagnostic motion running; with
      it, ``request_motion`` rises when a motion has run
      `motion_decision_s` without a decision (not even "no fault").
    - ``fault_state`` (4): the isolated fault set (1 per faulty wheel), once
      a hypothesis has led every other by `decision_margin`; latched
      (faults are permanent, thesis assumption 3).
    - ``log_likelihoods`` (11): the windowed log-likelihoods, in the order
      of `HYPOTHESES`.
    - ``ambiguity`` (11): 1 for each hypothesis within `ambiguity_margin`
      of the best.
    - ``decided`` (1): 1 once a fault set has been isolated, or once "no
      fault" leads every other hypothesis by the margin during a motion.
    """

    def __init__(self, model: MecanumModel, period_s: float,
                 config: BankConfig | None = None):
        super().__init__()
        self._config = (config or BankConfig()).validate()
        c = self._config
        self.model = model
        self._period = period_s
        self.Q = np.diag([1e-10, 1e-10, 1e-10, c.acceleration_sigma ** 2,
                          c.acceleration_sigma ** 2,
                          c.yaw_acceleration_sigma ** 2])
        self.R = np.diag([c.position_sigma_m ** 2, c.position_sigma_m ** 2,
                          c.heading_sigma_rad ** 2])
        self._filters = [_Filter(self, np.array(
            [0.0 if (i + 1) in h else 1.0 for i in range(4)]))
            for h in HYPOTHESES]
        n = len(HYPOTHESES)
        self._n = n
        self._pose = self.DeclareVectorInputPort("measured_pose", 3)
        self._tau = self.DeclareVectorInputPort("commanded_torques", 4)
        self._motion = self.DeclareVectorInputPort("motion_index", 1)
        self._valid = self.DeclareVectorInputPort("valid", 1)
        # Layout: per hypothesis state (6) and covariance (36), then the
        # log-likelihoods (n), the decision (4), decided flag, motion index,
        # initialized flag, the torques read at the last two updates (8),
        # the motion's start time, request flag, decision time.
        self._size = n * 42
        self._state = self.DeclareDiscreteState(self._size + n + 18)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        ticket = {self.xd_ticket()}
        L = slice(self._size, self._size + n)
        D = slice(self._size + n, self._size + n + 4)
        self._L, self._D = L, D
        self._DECIDED = self._size + n + 4
        self._MOTION = self._size + n + 5
        self._INIT = self._size + n + 6
        self._TAU = slice(self._size + n + 7, self._size + n + 15)
        self._START = self._size + n + 15
        self._REQUEST = self._size + n + 16
        self._WHEN = self._size + n + 17
        self.DeclareVectorOutputPort(
            "fault_state", 4, lambda ctx, o: o.SetFromVector(
                self._xd(ctx)[D]), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "log_likelihoods", n, lambda ctx, o: o.SetFromVector(
                self._xd(ctx)[L]), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort("ambiguity", n, self._calc_ambiguity,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "request_motion", 1, lambda ctx, o: o.SetFromVector(
                [self._xd(ctx)[self._REQUEST]]), prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            "decided", 1, lambda ctx, o: o.SetFromVector(
                [self._xd(ctx)[self._DECIDED]]), prerequisites_of_calc=ticket)

    def decision_time(self, context) -> float:
        """When the bank decided (nan: not yet)."""
        return float(self._xd(context)[self._WHEN])

    def _xd(self, context):
        return context.get_discrete_state(self._state).value()

    def _calc_ambiguity(self, context, output):
        L = self._xd(context)[self._L]
        output.SetFromVector((L >= L.max() - self._config.ambiguity_margin)
                             .astype(float))

    def _restart(self, s, pose):
        P0 = np.diag([4e-6, 4e-6, 3e-5, 1e-6, 1e-6, 1e-6]).ravel()
        for k in range(self._n):
            base = 42 * k
            s[base:base + 6] = np.concatenate([pose, np.zeros(3)])
            s[base + 6:base + 42] = P0
        s[self._L] = 0.0

    def _update(self, context, discrete_state):
        s = self._xd(context).copy()
        pose = self._pose.Eval(context)
        t = context.get_time()
        motion = (int(self._motion.Eval(context)[0])
                  if self._motion.HasValue(context) else -1)
        if motion != s[self._MOTION]:
            s[self._MOTION], s[self._START] = motion, t
        if s[self._INIT] == 0:
            self._restart(s, pose)
            s[self._INIT] = 1.0
            s[self._WHEN] = math.nan
            tau_now = self._tau.Eval(context)
            s[self._TAU] = np.concatenate([tau_now, tau_now])
            discrete_state.get_mutable_vector(self._state).SetFromVector(s)
            return
        # The pose read now was measured one period ago, as was the one
        # before it: the filters step between those two instants, under the
        # torque commanded then (the mean of the last two torques read).
        previous = s[self._TAU].copy()
        tau = 0.5 * (previous[:4] + previous[4:])
        c = self._config
        L = s[self._L]
        H = np.hstack([np.eye(3), np.zeros((3, 3))])
        measured = (not self._valid.HasValue(context)
                    or self._valid.Eval(context)[0] > 0.5)
        for k, flt in enumerate(self._filters):
            base = 42 * k
            x = s[base:base + 6]
            P = s[base + 6:base + 42].reshape(6, 6)
            x, P = flt.predict(x, P, tau, self._period)
            if not measured:
                s[base:base + 6] = x
                s[base + 6:base + 42] = P.ravel()
                continue
            nu = pose - x[:3]
            nu[2] = math.remainder(nu[2], 2 * math.pi)
            S = P[:3, :3] + self.R
            S_inv = np.linalg.inv(S)
            K = P[:, :3] @ S_inv
            x = x + K @ nu
            P = (np.eye(6) - K @ H) @ P
            L[k] = c.forgetting * L[k] - 0.5 * (
                nu @ S_inv @ nu + math.log(np.linalg.det(S)))
            s[base:base + 6] = x
            s[base + 6:base + 42] = 0.5 * (P + P.T).ravel()
        L -= L.max()     # keep them bounded; only differences matter
        s[self._L] = L
        s[self._TAU] = np.concatenate([self._tau.Eval(context), previous[:4]])
        order = np.argsort(L)[::-1]
        if s[self._DECIDED] == 0 and L[order[0]] - L[order[1]] > c.decision_margin:
            best = HYPOTHESES[order[0]]
            # "no fault" ends a diagnostic motion's diagnosis; during free
            # motion the bank keeps watching.
            if best or motion >= 0:
                s[self._D] = [1.0 if (i + 1) in best else 0.0 for i in range(4)]
                s[self._DECIDED], s[self._WHEN] = 1.0, t
                s[self._REQUEST] = 0.0
        if (s[self._DECIDED] == 0 and motion >= 0
                and t - s[self._START] >= c.motion_decision_s):
            s[self._REQUEST] = 1.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(s)
