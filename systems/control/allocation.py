"""Traction-aware torque allocation: the wheel torques that give the demanded
generalized force as closely as the floor and the motors allow.

In the roll mode (every contact stuck) the contact forces are affine in the
wheel torques at the current velocity (systems.model.mecanum_model):

    f = F_tau tau + f_0(q_dot),

and the generalized force of the torques on the task rows T (k x 3: all of
(ux, uy, w), the position rows, a push direction and the yaw, or the
velocities a locked wheel allows) is C tau with C = T A_m. The controller
asks for C tau = s d_1 + d_0, where d_1 = T M_m a* is the part that scales
with the commanded acceleration a* and d_0 = T B_m(v) the compensation of the
velocity terms. The allocator solves

    min  w_t |D (C tau - s d_1 - d_0)|^2 + w_s (1 - s)^2 + eps |tau / tau_max|^2
    s.t. every f_i = (f_ei, f_ni) in the friction polygon of wheel i,
         lower_i <= tau_i <= upper_i   (the motor at that wheel's speed),
         0 <= s <= 1,

with D normalizing each task row by the force the wheels can give on it.
The tracking weight w_t is far above w_s: when the demand is feasible the
answer tracks it exactly (s = 1); when it is not, the command is scaled
(s < 1, the direction of the acceleration kept) instead of clipped into
slip.

The friction polygon of a wheel is the box |f_e| <= R cos(beta),
|f_n| <= R sin(beta) with corners on the circle of radius
R = (1 - margin) mu_s F_N: inside the circle by construction. The force
along the rolling direction only accelerates the rollers
(f_n = I_rr phi_ddot_r / r_r, a fraction of a newton), so sin(beta) = 0.1
gives 99.5 % of R along the roller axis, where the load is.

The program (Drake `MathematicalProgram`, OSQP) is built once; each solve
updates its coefficients in place. It is solved only when the unconstrained
answer, the minimum-norm torques that track the demand exactly, breaks a
limit (a solve costs about 100 us, the check a few). OSQP stops at its
tolerance, which on this badly scaled objective can leave s several times
below its optimum; so its answer competes with the exact-tracking line
tau(s) = C_free^+ (s d_1 + d_0) at the largest s that keeps every limit (a
ratio test: tau(s) and the forces are affine in s), and the one with the
lower objective is returned.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.solvers import MathematicalProgram, OsqpSolver, SolverOptions

from systems.model.mecanum_model import NUM_WHEELS, ROLL_ROWS, SLIP_ROWS, MecanumModel

#: sin(beta) of the friction box: the share of the friction radius allowed
#: along the rolling direction (see the module docstring).
_ROLLING_SHARE = 0.1
#: Weights of the tracking error, the scaling and the torque norm.
_W_TRACK, _W_SCALE, _W_TORQUE = 1e5, 1.0, 1e-4
#: Slack on the limits when checking an answer [N, N m].
_CHECK_SLACK = 1e-6
#: The program's friction rows are tightened by this much [N], so that its
#: answer, accurate to OSQP's tolerance (about 1e-5 N here), passes the
#: check (the friction margin itself is newtons).
_SOLVER_BACKOFF_N = 1e-3
#: Weight of a barrier's violation (the slack, per _BARRIER_SCALE_N).
_W_BARRIER, _BARRIER_SCALE_N = 1e8, 100.0


class Allocation:
    """Result of :meth:`TractionAllocator.allocate`: delivered torques (4),
    the demand's scale s in [0, 1], whether the program was solved, and
    whether a barrier row (systems.control.safety_filter) changed the
    answer (the minimum-norm torques broke one)."""

    __slots__ = ("torques", "scale", "solved", "filtered")

    def __init__(self, torques, scale, solved, filtered=False):
        self.torques = torques
        self.scale = scale
        self.solved = solved
        self.filtered = filtered


class TractionAllocator:
    """Wheel torques within friction and motor limits (module docstring).

    `friction_margin` in [0, 1): the predicted contact forces stay within
    (1 - friction_margin) mu_s F_N.
    """

    def __init__(
        self, model: MecanumModel, friction_margin: float = 0.1, barrier_rows: int = 0
    ):
        if not 0.0 <= friction_margin < 1.0:
            raise ValueError(
                f"friction_margin = {friction_margin!r} is invalid: must be in [0, 1)"
            )
        self.model = model
        p = model.params
        radius = (1.0 - friction_margin) * p.mu_static * p.normal_force_N
        #: The friction radius R and the box half-widths along e_i and n_i.
        self.friction_radius = radius
        self.axis_limit = radius * math.sqrt(1.0 - _ROLLING_SHARE**2)
        self.rolling_limit = radius * _ROLLING_SHARE
        self._torque_scale = p.torque_limit_Nm
        # Box rows G f <= h over f = (f_e1, f_n1, ..., f_e4, f_n4): +-f_e, +-f_n.
        G = np.zeros((4 * NUM_WHEELS, 8))
        h = np.empty(4 * NUM_WHEELS)
        for i in range(NUM_WHEELS):
            for k, (row, limit) in enumerate(
                (
                    (SLIP_ROWS[i], self.axis_limit),
                    (ROLL_ROWS[i], self.rolling_limit),
                )
            ):
                G[4 * i + 2 * k, row] = 1.0
                G[4 * i + 2 * k + 1, row] = -1.0
                h[4 * i + 2 * k : 4 * i + 2 * k + 2] = limit
        self._G, self._h = G, h
        #: The program (tau, s), and with barrier_rows > 0 a second one
        #: with the barrier rows (safety filter): B tau - slack <= b,
        #: slack >= 0, the slack heavily penalized (always feasible: the
        #: least violation when the limits cannot meet a barrier). A sample
        #: without barrier rows solves the first: exactly the program
        #: without the filter.
        self.barrier_rows = int(barrier_rows)
        self._programs = [self._program(G.shape[0], 0)]
        if self.barrier_rows:
            self._programs.append(self._program(G.shape[0], self.barrier_rows))
            #: Contact forces f -> their sum in the body frame (2 x 8).
            self._force_sum = model.A.T[:2].copy()
            #: Per lock mask: torques -> that sum (2 x 4).
            self._force_sum_maps = {}
        self._solver = OsqpSolver()
        self._options = SolverOptions()
        self._options.SetOption(OsqpSolver.id(), "verbose", 0)
        self._options.SetOption(OsqpSolver.id(), "polishing", 0)
        self._options.SetOption(OsqpSolver.id(), "eps_abs", 1e-6)
        self._options.SetOption(OsqpSolver.id(), "eps_rel", 1e-6)
        self._pinv = {}
        self._rolling_maps = {}
        # |f_ei| and |f_ni| bounds in f order, with the check's slack (the
        # rows of G f <= h + slack as Python floats).
        self._box = (
            self.axis_limit + _CHECK_SLACK,
            self.rolling_limit + _CHECK_SLACK,
        ) * NUM_WHEELS
        self.num_solves = 0

    @staticmethod
    def _program(friction_rows: int, barrier_rows: int) -> dict:
        """A persistent program over x = (tau, s) (and a slack with
        barrier rows), coefficients set per solve."""
        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(NUM_WHEELS + 1, "x")  # tau, s
        parts = {"prog": prog, "x": x}
        parts["cost"] = prog.AddQuadraticCost(
            np.eye(NUM_WHEELS + 1), np.zeros(NUM_WHEELS + 1), x, is_convex=True
        )
        parts["friction"] = prog.AddLinearConstraint(
            np.zeros((friction_rows, NUM_WHEELS + 1)),
            np.full(friction_rows, -np.inf),
            np.zeros(friction_rows),
            x,
        )
        parts["bounds"] = prog.AddBoundingBoxConstraint(
            np.zeros(NUM_WHEELS + 1), np.ones(NUM_WHEELS + 1), x
        )
        if barrier_rows:
            slack = prog.NewContinuousVariables(1, "slack")
            prog.AddBoundingBoxConstraint(0.0, np.inf, slack)
            prog.AddQuadraticCost(
                np.array([[2.0 * _W_BARRIER / _BARRIER_SCALE_N**2]]),
                np.zeros(1),
                slack,
                is_convex=True,
            )
            parts["barrier"] = prog.AddLinearConstraint(
                np.zeros((barrier_rows, NUM_WHEELS + 2)),
                np.full(barrier_rows, -np.inf),
                np.full(barrier_rows, np.inf),
                np.concatenate([x, slack]),
            )
        return parts

    # ------------------------------------------------------------ checks
    def friction_rows(self, F_tau, f0):
        """(G F_tau, h - G f0): the friction polygon as rows over tau."""
        return self._G @ F_tau, self._h - self._G @ f0

    def within_limits(self, tau, F_tau, f0, lower, upper) -> bool:
        """True when `tau` keeps every predicted force in its polygon and
        every torque within its bounds (on Python floats: a few entries)."""
        slack = _CHECK_SLACK
        for t, low, high in zip(tau.tolist(), lower.tolist(), upper.tolist()):
            if not low - slack <= t <= high + slack:
                return False
        for f_j, box in zip((F_tau @ tau + f0).tolist(), self._box):
            if not abs(f_j) <= box:
                return False
        return True

    def _min_norm(self, C, free, rhs):
        """The minimum-norm torques of the `free` wheels with C tau = rhs."""
        key = (C.tobytes(), free)
        pinv = self._pinv.get(key)
        if pinv is None:
            if len(self._pinv) > 64:
                self._pinv.clear()
            pinv = self._pinv[key] = np.linalg.pinv(C[:, list(free)])
        tau = np.zeros(NUM_WHEELS)
        tau[list(free)] = pinv @ rhs
        return tau

    # ------------------------------------------------------------ allocate
    def allocate(self, C, d1, d0, F_tau, f0, lower, upper) -> Allocation:
        """Torques (4) for the demand C tau = s d1 + d0 (module docstring).

        `lower`, `upper` (4): torque bounds; a wheel with lower = upper = 0
        takes no part. `F_tau` (8 x 4), `f0` (8): the roll-mode contact
        forces f = F_tau tau + f0.
        """
        free = tuple(int(i) for i in np.flatnonzero(upper - lower > 0.0))
        if not free:
            return Allocation(np.zeros(NUM_WHEELS), 0.0, False)
        tau = self._min_norm(C, free, d1 + d0)
        if self.within_limits(tau, F_tau, f0, lower, upper):
            return Allocation(np.clip(tau, lower, upper), 1.0, False)
        return self._solve(C, d1, d0, F_tau, f0, lower, upper, free)

    def allocate_rolling(
        self,
        key,
        C,
        d1,
        d0,
        velocity,
        lower,
        upper,
        free,
        locked: int = 0,
        barriers=None,
    ) -> Allocation:
        """:meth:`allocate` in the roll mode at body velocity `velocity` (3)
        with the wheels of lock bit mask `locked` held: the force map comes
        from the model, cached per lock mask, and the minimum-norm inverse
        per `key` (a hashable name of C and of the tuple `free` of wheels
        that take part). Allocation-light: the controller calls it at every
        sample.

        `barriers` (U, bounds), U (k x 2) body directions: the rows
        U . sum(f) <= bounds on the sum of the contact forces in R (the
        safety filter's; needs an allocator made with barrier_rows >= k)."""
        F_tau, f0 = self.rolling_forces(velocity, locked)
        pinv = self._pinv.get(key)
        if pinv is None:
            # The min-norm inverse over the free wheels, as a 4 x k map
            # (zero rows for the others).
            pinv = np.zeros((NUM_WHEELS, C.shape[0]))
            pinv[list(free)] = np.linalg.pinv(C[:, list(free)])
            self._pinv[key] = pinv
        tau = pinv @ (d1 + d0)
        rows = None
        if barriers is not None:
            U, bounds = barriers
            SF = self._force_sum_maps.get(locked)
            if SF is None:
                SF = self._force_sum_maps[locked] = self._force_sum @ F_tau
            rows = (U @ SF, bounds - U @ (self._force_sum @ f0))
        within = self.within_limits(tau, F_tau, f0, lower, upper)
        if rows is None or _meets(rows, tau):
            if within:
                return Allocation(np.minimum(np.maximum(tau, lower), upper), 1.0, False)
            return self._solve(C, d1, d0, F_tau, f0, lower, upper, free, rows)
        allocation = self._solve(C, d1, d0, F_tau, f0, lower, upper, free, rows)
        allocation.filtered = True
        return allocation

    def rolling_forces(self, velocity, locked: int = 0):
        """(F_tau, f0): the roll-mode contact forces f = F_tau tau + f0 at
        body velocity `velocity` with the wheels of lock mask `locked` held
        (the maps cached per mask)."""
        maps = self._rolling_maps.get(locked)
        if maps is None:
            F_tau, F_bias = self.model.roll_force_map(locked)
            p = self.model.params
            # f_0 = F_bias Q0(N v, 0), Q0 = (m w uy, -m w ux, 0, -D_r phi_dot,
            # 0): the Coriolis part and the damping part (phi_dot = N_w v),
            # one map over (w uy, w ux, ux, uy, w).
            damping = -p.wheel_damping_Nms * F_bias[:, 3:7] @ self.model.N[3:7]
            coriolis = F_bias[:, :2] * [p.total_mass_kg, -p.total_mass_kg]
            maps = (F_tau, np.hstack([coriolis, damping]))
            self._rolling_maps[locked] = maps
        F_tau, F_0 = maps
        ux, uy, w = np.asarray(velocity).tolist()
        return F_tau, F_0 @ np.array([w * uy, w * ux, ux, uy, w])

    def friction_scale(self, tau, velocity) -> float:
        """The largest s in [0, 1] for which the torques s tau keep every
        contact force that the roll mode with no wheel locked predicts at
        body velocity `velocity` in its box (a ratio test over the limits
        that the forces at zero torque keep)."""
        F_tau, f0 = self.rolling_forces(velocity)
        rate = self._G @ (F_tau @ tau)
        room = self._h - self._G @ f0
        rising = (rate > 1e-12) & (room >= 0.0)
        if not rising.any():
            return 1.0
        return min(1.0, float((room[rising] / rate[rising]).min()))

    def _solve(self, C, d1, d0, F_tau, f0, lower, upper, free, rows=None):
        """The program's answer, or the largest scale of the exact-tracking
        line (`_line`) when that costs less: OSQP stops at its tolerance,
        and with the tracking weight far above the scale's its answer can
        scale a large demand several times further down than it needs
        (a robot that coasts instead of braking)."""
        n = NUM_WHEELS
        # Row normalization: the largest force the free wheels can put on
        # each task row at the torque limit.
        reach = np.abs(C[:, list(free)]).sum(axis=1) * self._torque_scale
        # (A row the free wheels cannot act on carries no weight.)
        D2 = np.zeros_like(reach)
        reachable = reach > 1e-9 * reach.max()
        D2[reachable] = 1.0 / reach[reachable] ** 2
        M = np.hstack([C, -d1[:, None]])
        Q = 2.0 * _W_TRACK * (M.T * D2) @ M
        Q[np.arange(n), np.arange(n)] += 2.0 * _W_TORQUE / self._torque_scale**2
        Q[n, n] += 2.0 * _W_SCALE
        b = -2.0 * _W_TRACK * (M.T * D2) @ d0
        b[n] -= 2.0 * _W_SCALE
        program = self._programs[0 if rows is None else 1]
        program["cost"].evaluator().UpdateCoefficients(Q, b)
        G_tau, h = self.friction_rows(F_tau, f0)
        program["friction"].evaluator().UpdateCoefficients(
            np.hstack([G_tau, np.zeros((G_tau.shape[0], 1))]),
            np.full(h.shape, -np.inf),
            h - _SOLVER_BACKOFF_N,
        )
        program["bounds"].evaluator().set_bounds(
            np.append(lower, 0.0), np.append(upper, 1.0)
        )
        if rows is not None:
            self._set_barrier_rows(program["barrier"], rows)
        self.num_solves += 1
        result = self._solver.Solve(program["prog"], None, self._options)
        candidates = []
        if result.is_success():
            x = result.GetSolution(program["x"])
            tau = np.clip(x[:n], lower, upper)
            if self.within_limits(tau, F_tau, f0, lower, upper):
                candidates.append((tau, float(np.clip(x[n], 0.0, 1.0))))
        line = self._line(C, d1, d0, F_tau, f0, lower, upper, free, rows)
        if line is not None:
            candidates.append(line)
        if not candidates:
            return Allocation(np.zeros(NUM_WHEELS), 0.0, True)

        def cost(candidate):
            tau, scale = candidate
            error = C @ tau - scale * d1 - d0
            violation = 0.0
            if rows is not None:
                violation = float(np.maximum(rows[0] @ tau - rows[1], 0.0).max())
            return (
                _W_TRACK * float(error**2 @ D2)
                + _W_SCALE * (1.0 - scale) ** 2
                + _W_TORQUE * float(tau @ tau) / self._torque_scale**2
                + _W_BARRIER * (violation / _BARRIER_SCALE_N) ** 2
            )

        tau, scale = min(candidates, key=cost)
        return Allocation(tau, scale, True)

    def _set_barrier_rows(self, constraint, rows):
        """The program's barrier rows: `rows` (B, b) as B tau - slack <= b,
        the unused rows unbounded."""
        k = self.barrier_rows
        A = np.zeros((k, NUM_WHEELS + 2))
        ub = np.full(k, np.inf)
        B, b = rows
        m = B.shape[0]
        A[:m, :NUM_WHEELS] = B
        A[:m, NUM_WHEELS + 1] = -1.0
        ub[:m] = b - _SOLVER_BACKOFF_N
        constraint.evaluator().UpdateCoefficients(A, np.full(k, -np.inf), ub)

    def _line(self, C, d1, d0, F_tau, f0, lower, upper, free, rows=None):
        """(torques, s) with the largest s in [0, 1] whose minimum-norm
        exact-tracking torques tau(s) = C_free^+ (s d1 + d0) keep every
        limit, or None when no s does. tau(s) and the predicted forces are
        affine in s, so each limit bounds s on one side: a ratio test."""
        base = self._min_norm(C, free, d0)
        rate = self._min_norm(C, free, d1)
        # Rows A s <= B: friction polygon, then upper and lower torque bounds.
        A = np.concatenate([self._G @ (F_tau @ rate), rate, -rate])
        B = np.concatenate(
            [
                self._h - self._G @ (F_tau @ base + f0),
                upper - base,
                base - lower,
            ]
        )
        if rows is not None:
            A = np.concatenate([A, rows[0] @ rate])
            B = np.concatenate([B, rows[1] - rows[0] @ base])
        B = B + _CHECK_SLACK / 2  # the check's slack, half of it
        tiny = 1e-12 * (np.abs(A).max() + 1.0)
        if np.any((np.abs(A) <= tiny) & (B < 0.0)):
            return None  # a limit that no scale changes is broken
        rising, falling = A > tiny, A < -tiny
        high = min(1.0, float((B[rising] / A[rising]).min())) if rising.any() else 1.0
        low = max(0.0, float((B[falling] / A[falling]).max())) if falling.any() else 0.0
        if low > high:
            return None
        tau = np.clip(base + high * rate, lower, upper)
        if not self.within_limits(tau, F_tau, f0, lower, upper):
            return None
        if rows is not None and not _meets(rows, tau):
            return None
        return tau, high


def _meets(rows, tau) -> bool:
    """True when torques `tau` keep the barrier rows (B, b): B tau <= b."""
    B, b = rows
    return bool((B @ tau <= b + _CHECK_SLACK).all())
