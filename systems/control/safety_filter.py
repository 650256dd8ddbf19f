"""Stopping-distance control barrier functions for the traction allocation.

For each obstacle j (a disc inflated by the robot radius) and for the
workspace wall, with d_j the robot disc's clearance, n_j the unit world
direction towards the obstacle (outwards for the wall), v_n = n_j . v the
approach speed (world velocity v of the centre of mass) and v_+ = max(v_n, 0):

    h_j = d_j - m - L v_+ - v_+^2 / (2 a_j),

m the margin, L the feedback latency (camera latency, controller period
and actuator lag) and a_j the deceleration along -n_j that the current
fault belief can surely deliver (`deceleration_table`). h_j >= 0 implies
d_j >= m > 0. The condition dh_j/dt >= -alpha h_j is, with
dn_j/dt . v = -|v_t|^2 / rho_j (obstacle, rho_j the centre distance) or
+|v_t|^2 / rho_j (wall), and c = L + v_+ / a_j > 0,

    n_j . a_w <= (alpha h_j - v_n) / c - v . dn_j/dt,

a bound on the world acceleration a_w = (sum of contact forces) / M_T
along n_j: in the roll mode a linear row over the torques, added to the
allocation's program (systems.control.allocation). A bound that asks for
braking (negative) is met with the largest mass of the robustness range, a
positive one with the nominal mass: the row holds for any mass in between.

a_j comes from the same roll-mode force map and friction box as the
allocation: per fault belief (lock mask and torque bounds) a small linear
program per body direction u maximizes the deceleration -u . sum(F) /
M_T over the torques at rest, within the allocator's friction box scaled by
mu_static_min / mu_static (the lower friction bound) and the current limit
(braking torque: the back-EMF helps, the current limit binds), divided by
mass_factor_max. The table holds, per direction bin, the least of the bin
and its neighbours (the body direction of n_j turns with the robot).
Directions the belief cannot brake along (a diagonal pair: only one body
direction is actuated) get the floor `min_deceleration_mps2`: there the
barrier still slows the robot down early, but its guarantee does not hold
(docs/safety_filter.md).
"""

import dataclasses
import math

import numpy as np
from scipy.optimize import linprog

from systems.model.validation import check, check_fields

#: Body directions of the deceleration table.
_DIRECTIONS = 72


@dataclasses.dataclass
class SafetyFilterConfig:
    """Parameters of the stopping-distance barriers (docs/safety_filter.md)."""

    #: Clearance the barrier keeps at rest [m] (at most half the goal's).
    margin_m: float = 0.03
    #: Class-K gain alpha of dh/dt >= -alpha h [1/s].
    decay_rate: float = 5.0
    #: Lower bound of the floor's static friction (the nominal is the
    #: robot's mu_static): the deceleration is computed with it.
    mu_static_min: float = 0.5
    #: Largest mass factor (payload) the guarantee covers.
    mass_factor_max: float = 1.2
    #: Deceleration assumed along directions the fault belief cannot brake
    #: along [m/s^2] (no guarantee there).
    min_deceleration_mps2: float = 0.3
    #: Extra feedback latency [s], beyond those the closed loop adds itself
    #: (camera.latency_s with the camera, the controller period and the
    #: actuator lag).
    latency_s: float = 0.0

    def validate(self, name: str = "controller.safety") -> "SafetyFilterConfig":
        check_fields(
            self,
            f"{name}.",
            ("decay_rate", "mu_static_min", "min_deceleration_mps2"),
        )
        check(f"{name}.margin_m", self.margin_m, ">= 0", lambda v: v >= 0)
        check(f"{name}.latency_s", self.latency_s, ">= 0", lambda v: v >= 0)
        check(f"{name}.mass_factor_max", self.mass_factor_max, ">= 1", lambda v: v >= 1)
        return self


class Barriers:
    """Rows of one sample: body directions U (k x 2), force bounds (k),
    the least barrier value h_min [m]."""

    __slots__ = ("U", "bounds", "h_min")

    def __init__(self, U, bounds, h_min):
        self.U = U
        self.bounds = bounds
        self.h_min = h_min


class SafetyFilter:
    """The barriers of a workspace for the allocator `allocator`
    (systems.control.allocation.TractionAllocator)."""

    def __init__(
        self,
        allocator,
        workspace,
        robot_radius_m: float,
        config: SafetyFilterConfig,
        latency_s: float,
        goal=None,
    ):
        self.config = config.validate()
        p = allocator.model.params
        check(
            "controller.safety.mu_static_min",
            config.mu_static_min,
            f"in (0, mu_static = {p.mu_static:g}]",
            lambda v: 0 < v <= p.mu_static,
        )
        self._allocator = allocator
        self._mass = p.total_mass_kg
        self._mass_max = p.total_mass_kg * config.mass_factor_max
        self._latency = latency_s + config.latency_s
        rr = robot_radius_m
        self._obstacles = [
            (float(o.center[0]), float(o.center[1]), float(o.radius) + rr)
            for o in workspace.obstacles
        ]
        self._wall = (
            float(workspace.center[0]),
            float(workspace.center[1]),
            float(workspace.radius) - rr,
        )
        self.num_barriers = len(self._obstacles) + 1
        #: (centre x, y, inflated radius, +1 obstacle / -1 wall).
        self._geometry = [(cx, cy, radius, 1.0) for cx, cy, radius in self._obstacles]
        self._geometry.append(self._wall + (-1.0,))
        #: The margin, at most half the goal's clearance (so that the robot
        #: at rest at its goal is inside the safe set).
        self.margin_m = config.margin_m
        if goal is not None:
            gx, gy = float(goal[0]), float(goal[1])
            wx, wy, wr = self._wall
            clear = wr - math.hypot(gx - wx, gy - wy)
            for cx, cy, radius in self._obstacles:
                clear = min(clear, math.hypot(gx - cx, gy - cy) - radius)
            self.margin_m = min(self.margin_m, 0.5 * max(clear, 0.0))
        # Upper bound on any acceleration: every wheel at the friction
        # radius, all along one direction.
        self._accel_bound = 4.0 * allocator.friction_radius / p.total_mass_kg
        self._tables = {}

    # ------------------------------------------------------ deceleration
    def deceleration_table(self, locked: int, upper) -> np.ndarray:
        """(72): the deceleration [m/s^2] surely available along body
        direction k * 5 degrees with the wheels of lock mask `locked` held
        and torque bounds [-upper, upper] (the module docstring). Cached."""
        key = (locked, np.asarray(upper, dtype=float).tobytes())
        table = self._tables.get(key)
        if table is not None:
            return table
        alloc = self._allocator
        F_tau, _ = alloc.model.roll_force_map(locked)
        S = alloc.model.A.T[:2]  # contact forces -> their sum in R
        SF = S @ F_tau
        ratio = self.config.mu_static_min / alloc.model.params.mu_static
        G = alloc._G @ F_tau
        h = alloc._h * ratio
        bounds = [(-float(u), float(u)) for u in upper]
        raw = np.zeros(_DIRECTIONS)
        for k in range(_DIRECTIONS):
            angle = 2 * math.pi * k / _DIRECTIONS
            u = np.array([math.cos(angle), math.sin(angle)])
            # max -u . SF tau  <=>  min (u SF) tau
            result = linprog(u @ SF, A_ub=G, b_ub=h, bounds=bounds, method="highs")
            if result.status == 0:
                raw[k] = max(0.0, -result.fun) / self._mass_max
        safe = np.minimum(np.minimum(raw, np.roll(raw, 1)), np.roll(raw, -1))
        table = np.maximum(safe, self.config.min_deceleration_mps2)
        self._tables[key] = table = table.tolist()  # read per sample
        return table

    # ------------------------------------------------------------ rows
    def barriers(self, table, pose, velocity) -> "Barriers":
        """The rows (module docstring) at measured pose (x, y, theta) and
        body velocity (ux, uy, w); U is None when no row can bind (every
        bound beyond any acceleration the wheels can give)."""
        x, y, theta = float(pose[0]), float(pose[1]), float(pose[2])
        c, s = math.cos(theta), math.sin(theta)
        ux, uy = float(velocity[0]), float(velocity[1])
        vx, vy = c * ux - s * uy, s * ux + c * uy
        speed2 = vx * vx + vy * vy
        cfg = self.config
        L, alpha, margin = self._latency, cfg.decay_rate, self.margin_m
        rows, bounds = [], []
        h_min = math.inf
        n_dirs = _DIRECTIONS
        per_radian = n_dirs / (2 * math.pi)
        for cx, cy, radius, sign in self._geometry:
            dx, dy = cx - x, cy - y
            rho = math.hypot(dx, dy)
            if rho < 1e-9:
                continue
            # n towards the obstacle; for the wall, outwards.
            nx, ny = sign * dx / rho, sign * dy / rho
            d = (rho - radius) if sign > 0 else (radius - rho)
            v_n = nx * vx + ny * vy
            # Body direction of -n: the braking direction.
            bx, by = -(c * nx + s * ny), -(-s * nx + c * ny)
            a = table[round(math.atan2(by, bx) * per_radian) % n_dirs]
            v_plus = v_n if v_n > 0.0 else 0.0
            h = d - margin - L * v_plus - v_plus * v_plus / (2.0 * a)
            if h < h_min:
                h_min = h
            coefficient = L + v_plus / a
            if coefficient < 1e-9:
                continue
            curvature = -sign * (speed2 - v_n * v_n) / rho  # v . dn/dt
            bound = (alpha * h - v_n) / coefficient - curvature
            if bound >= self._accel_bound:
                continue
            rows.append((-bx, -by))  # n in the body frame
            bounds.append(bound * (self._mass_max if bound < 0.0 else self._mass))
        if not rows:
            return Barriers(None, None, h_min)
        return Barriers(np.array(rows), np.array(bounds), h_min)
