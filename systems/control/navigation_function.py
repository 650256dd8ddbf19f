"""Navigation function for a disc robot in a circular sphere world (thesis section 4.3).

The potential is the Rimon-Koditschek navigation function of eq. (4.3)

    phi(q) = gamma_d(q) / (gamma_d(q)**k + beta(q))**(1/k),        k > 0,

over the configuration ``q = (x, y, theta)`` with goal ``q_g = (x_g, y_g, theta_g)``.

Attractive term (eq. 4.4), with a *wrapped* heading error::

    gamma_d = ||p - p_g||**2 + heading_weight * e_theta**2,
    e_theta = wrap(theta - theta_g)  in (-pi, pi],

where ``p = (x, y)``.  Wrapping makes a goal heading across +-pi be reached the short
way round (theta = 3.1 towards theta_g = -3.1 turns by +0.08 rad, not by -6.2 rad).
The heading error is discontinuous only at e_theta = +-pi, where both directions are
equally short.  ``heading_weight = 0`` is the position-only mode (used with two faulty
wheels): phi, its gradient and its Hessian then do not depend on theta at all.

Repulsive term (eqs. 4.5-4.7), a product of one factor per boundary::

    beta   = beta_W * prod_j beta_j,
    beta_W = (rho_0 - rho_robot)**2 - ||p - p_0||**2            (workspace wall),
    beta_j = ||p - p_j||**2 - (rho_j + rho_robot)**2            (obstacle j),

for a circular workspace (centre p_0, radius rho_0) and circular obstacles (centre
p_j, radius rho_j), all inflated by the robot radius rho_robot so that the robot can be
treated as a point.  beta depends on the position only, so **theta enters phi only via
gamma_d**: d(phi)/d(theta) is proportional to heading_weight * e_theta.

On the free space (every factor of beta positive) 0 <= phi < 1, phi = 0 only at the
goal, and phi -> 1 on every inflated obstacle boundary and on the inflated wall
(there beta = 0, so phi = gamma_d / gamma_d = 1).  Outside the free space the formula
is meaningless; the evaluation methods do not check for it (they are meant for a
control loop) beyond returning nan where gamma_d**k + beta <= 0; use
:meth:`NavigationFunction.is_free` / :meth:`clearance` for that.

Derivatives are analytic.  The gradient and Hessian of beta come from the product rule
applied factor by factor (P <- P f, G <- G f + P g, H <- H f + G g' + g G' + P h), which
is exact even where one factor vanishes.  They are then chained through
phi = gamma_d * s**(-1/k) with s = gamma_d**k + beta, written so that no negative power
of gamma_d appears (phi is well defined and smooth at the goal for any k > 0).

Obstacles are numbered from 1 in error messages, as in the thesis (obstacle 1,
obstacle 2); the Python tuple ``Workspace.obstacles`` is of course indexed from 0.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from systems.model.angles import wrap_angle

__all__ = [
    "CircularObstacle",
    "Workspace",
    "NavigationFunction",
    "K_LADDER",
    "certified_k",
    "spurious_minima",
]

#: The exponents :func:`certified_k` tries, smallest first.
K_LADDER = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0)


def _finite(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _point2(value, name: str) -> tuple[float, float]:
    try:
        seq = tuple(value)
    except TypeError:
        raise ValueError(f"{name} must be a pair (x, y), got {value!r}") from None
    if len(seq) != 2:
        raise ValueError(
            f"{name} must be a pair (x, y), got {len(seq)} values: {value!r}"
        )
    return (_finite(seq[0], f"{name}[0] (x)"), _finite(seq[1], f"{name}[1] (y)"))


def _pose3(value, name: str) -> tuple[float, float, float]:
    try:
        seq = tuple(np.asarray(value, dtype=float).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a pose (x, y, theta), got {value!r}"
        ) from None
    if len(seq) != 3:
        raise ValueError(
            f"{name} must be a pose (x, y, theta) of 3 values, got {len(seq)}: {value!r}"
        )
    return (
        _finite(seq[0], f"{name} x"),
        _finite(seq[1], f"{name} y"),
        _finite(seq[2], f"{name} theta"),
    )


def _fmt_pt(p: Sequence[float]) -> str:
    return f"({p[0]:g}, {p[1]:g})"


@dataclass(frozen=True)
class CircularObstacle:
    """A static disc obstacle: ``center`` (x, y) in m, ``radius`` > 0 in m."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point2(self.center, "obstacle center"))
        r = _finite(self.radius, "obstacle radius")
        if r <= 0.0:
            raise ValueError(f"obstacle radius must be > 0 m, got {r}")
        object.__setattr__(self, "radius", r)


@dataclass(frozen=True)
class Workspace:
    """A circular workspace (``center``, ``radius`` > 0) holding disc obstacles.

    Every obstacle must lie strictly inside the wall and the obstacles must not overlap
    one another (the sphere-world assumption of the navigation function).  Clearance
    for the robot itself is checked by :class:`NavigationFunction`.
    """

    center: tuple[float, float]
    radius: float
    obstacles: tuple[CircularObstacle, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        c = _point2(self.center, "workspace center")
        r = _finite(self.radius, "workspace radius")
        if r <= 0.0:
            raise ValueError(f"workspace radius must be > 0 m, got {r}")
        obstacles = tuple(self.obstacles)
        for j, ob in enumerate(obstacles, start=1):
            if not isinstance(ob, CircularObstacle):
                raise ValueError(
                    f"workspace obstacles must be CircularObstacle, obstacle {j} is {ob!r}"
                )
            reach = math.hypot(ob.center[0] - c[0], ob.center[1] - c[1]) + ob.radius
            if reach >= r:
                raise ValueError(
                    f"obstacle {j} (centre {_fmt_pt(ob.center)}, radius {ob.radius:g}) "
                    f"overlaps or lies outside the workspace wall (centre {_fmt_pt(c)}, "
                    f"radius {r:g}): its far edge is {reach:g} m from the workspace "
                    f"centre, must be < {r:g} m"
                )
        for i in range(len(obstacles)):
            for j in range(i + 1, len(obstacles)):
                a, b = obstacles[i], obstacles[j]
                d = math.hypot(a.center[0] - b.center[0], a.center[1] - b.center[1])
                if d <= a.radius + b.radius:
                    raise ValueError(
                        f"obstacle {i + 1} (centre {_fmt_pt(a.center)}, radius "
                        f"{a.radius:g}) and obstacle {j + 1} (centre {_fmt_pt(b.center)}, "
                        f"radius {b.radius:g}) overlap: centres {d:g} m apart, must be "
                        f"> {a.radius + b.radius:g} m"
                    )
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "obstacles", obstacles)


class NavigationFunction:
    """phi(q) = gamma_d / (gamma_d**k + beta)**(1/k) for a disc robot (thesis eq. 4.3).

    Args:
        workspace: the circular workspace and its obstacles.
        goal: goal configuration (x_g, y_g, theta_g); must be in the free space.
        robot_radius: equivalent robot radius rho_robot >= 0 (m); obstacles and wall are
            inflated by it.
        k: gain k > 0 of eq. (4.3).
        heading_weight: weight >= 0 of the squared wrapped heading error in gamma_d;
            0 selects position-only navigation (theta derivatives are zero).
        allow_blocked_passages: by default every gap (obstacle-obstacle and
            obstacle-wall) must exceed the robot diameter, so that the inflated
            obstacles are disjoint and lie inside the inflated wall (the sphere-world
            assumption behind phi's single minimum; with overlapping inflated discs
            beta is also positive in their lens, outside the free space).  Pass True to
            accept such geometry anyway.

    Raises:
        ValueError: naming the offending field and its allowed range.
    """

    def __init__(
        self,
        workspace: Workspace,
        goal: Sequence[float],
        robot_radius: float,
        k: float = 2.0,
        heading_weight: float = 1.0,
        *,
        allow_blocked_passages: bool = False,
    ) -> None:
        if not isinstance(workspace, Workspace):
            raise ValueError(f"workspace must be a Workspace, got {workspace!r}")
        kk = _finite(k, "k")
        if kk <= 0.0:
            raise ValueError(f"k must be > 0, got {kk}")
        rr = _finite(robot_radius, "robot_radius")
        if rr < 0.0:
            raise ValueError(f"robot_radius must be >= 0 m, got {rr}")
        hw = _finite(heading_weight, "heading_weight")
        if hw < 0.0:
            raise ValueError(f"heading_weight must be >= 0, got {hw}")
        if rr >= workspace.radius:
            raise ValueError(
                f"robot_radius={rr:g} m must be < workspace radius={workspace.radius:g} m"
            )

        self._workspace = workspace
        self._k = kk
        self._inv_k = 1.0 / kk
        self._robot_radius = rr
        self._heading_weight = hw

        # Factor data: centres, squared inflated radii, sign (+1 obstacle, -1 wall).
        wx, wy = workspace.center
        self._wall = (wx, wy, (workspace.radius - rr) ** 2)
        self._obs = tuple(
            (ob.center[0], ob.center[1], (ob.radius + rr) ** 2)
            for ob in workspace.obstacles
        )

        if not allow_blocked_passages:
            self._check_passages()

        g = _pose3(goal, "goal")
        self._check_free(g[0], g[1], "goal")
        self._goal = g

    # ------------------------------------------------------------------ properties
    @property
    def workspace(self) -> Workspace:
        return self._workspace

    @property
    def goal(self) -> tuple[float, float, float]:
        return self._goal

    @property
    def robot_radius(self) -> float:
        return self._robot_radius

    @property
    def k(self) -> float:
        return self._k

    @property
    def heading_weight(self) -> float:
        return self._heading_weight

    # ------------------------------------------------------------------ validation
    def _check_passages(self) -> None:
        ws, rr = self._workspace, self._robot_radius
        obs = ws.obstacles
        for j, ob in enumerate(obs, start=1):
            gap = (
                ws.radius
                - math.hypot(ob.center[0] - ws.center[0], ob.center[1] - ws.center[1])
                - ob.radius
            )
            if gap <= 2.0 * rr:
                raise ValueError(
                    f"obstacle {j} (centre {_fmt_pt(ob.center)}, radius {ob.radius:g}) is "
                    f"{gap:g} m from the workspace wall: the gap must exceed the robot "
                    f"diameter 2*robot_radius={2.0 * rr:g} m (inflated obstacle and wall "
                    f"overlap; pass allow_blocked_passages=True to accept)"
                )
        for i in range(len(obs)):
            for j in range(i + 1, len(obs)):
                a, b = obs[i], obs[j]
                gap = (
                    math.hypot(a.center[0] - b.center[0], a.center[1] - b.center[1])
                    - a.radius
                    - b.radius
                )
                if gap <= 2.0 * rr:
                    raise ValueError(
                        f"obstacles {i + 1} and {j + 1} are {gap:g} m apart: the gap must "
                        f"exceed the robot diameter 2*robot_radius={2.0 * rr:g} m "
                        f"(inflated obstacles overlap; pass allow_blocked_passages=True "
                        f"to accept)"
                    )

    def _check_free(self, x: float, y: float, name: str) -> None:
        ws, rr = self._workspace, self._robot_radius
        where = f"{name} (x={x:g}, y={y:g})"
        wall = f"the workspace wall (centre {_fmt_pt(ws.center)}, radius {ws.radius:g})"
        d_wall = ws.radius - math.hypot(x - ws.center[0], y - ws.center[1])
        if d_wall <= 0.0:
            raise ValueError(
                f"{where} is outside {wall} by {-d_wall:g} m: must be at least "
                f"robot_radius={rr:g} m inside"
            )
        if d_wall <= rr:
            raise ValueError(
                f"{where} is {d_wall:g} m from {wall}: must be at least "
                f"robot_radius={rr:g} m clear"
            )
        for j, ob in enumerate(ws.obstacles, start=1):
            d = math.hypot(x - ob.center[0], y - ob.center[1]) - ob.radius
            what = f"obstacle {j} (centre {_fmt_pt(ob.center)}, radius {ob.radius:g})"
            if d <= 0.0:
                raise ValueError(
                    f"{where} is inside {what} ({-d:g} m deep): must be at least "
                    f"robot_radius={rr:g} m clear"
                )
            if d <= rr:
                raise ValueError(
                    f"{where} is {d:g} m from {what}: must be at least "
                    f"robot_radius={rr:g} m clear"
                )

    def check_start(self, q: Sequence[float]) -> tuple[float, float, float]:
        """Validate a start pose (x, y, theta): finite and in the free space.

        Returns the pose as a tuple of floats; raises ValueError otherwise.
        """
        s = _pose3(q, "start")
        self._check_free(s[0], s[1], "start")
        return s

    # ------------------------------------------------------------------ geometry
    def clearance(self, p: Sequence[float]) -> float:
        """Smallest distance (m) between the robot disc centred at p and any obstacle or
        the wall; negative means collision.  p is (x, y) or (x, y, theta)."""
        x, y = float(p[0]), float(p[1])
        ws, rr = self._workspace, self._robot_radius
        c = ws.radius - math.hypot(x - ws.center[0], y - ws.center[1]) - rr
        for ob in ws.obstacles:
            c = min(c, math.hypot(x - ob.center[0], y - ob.center[1]) - ob.radius - rr)
        return c

    def is_free(self, q: Sequence[float]) -> bool:
        """True if the robot disc at q = (x, y[, theta]) touches nothing (clearance > 0)."""
        return self.clearance(q) > 0.0

    # ------------------------------------------------------------------ evaluation
    def _gamma(self, q) -> tuple[float, float, float, float]:
        dx = float(q[0]) - self._goal[0]
        dy = float(q[1]) - self._goal[1]
        if self._heading_weight != 0.0:
            e = wrap_angle(float(q[2]) - self._goal[2])
        else:
            e = 0.0
        return dx * dx + dy * dy + self._heading_weight * e * e, dx, dy, e

    def _beta(self, x: float, y: float) -> float:
        wx, wy, w2 = self._wall
        ax, ay = x - wx, y - wy
        b = w2 - ax * ax - ay * ay
        for cx, cy, r2 in self._obs:
            ax, ay = x - cx, y - cy
            b *= ax * ax + ay * ay - r2
        return b

    def value(self, q: Sequence[float]) -> float:
        """phi(q) for q = (x, y, theta)."""
        gamma = self._gamma(q)[0]
        beta = self._beta(float(q[0]), float(q[1]))
        s = gamma**self._k + beta
        if not s > 0.0:  # only possible outside the free space; avoid complex powers
            return math.nan
        return gamma / s**self._inv_k

    def gradient(self, q: Sequence[float]) -> np.ndarray:
        """d(phi)/dq, shape (3,)."""
        return self.value_gradient_hessian(q)[1]

    def hessian(self, q: Sequence[float]) -> np.ndarray:
        """d2(phi)/dq2, shape (3, 3), symmetric."""
        return self.value_gradient_hessian(q)[2]

    def value_gradient_hessian(
        self,
        q: Sequence[float],
        grad_out: np.ndarray | None = None,
        hess_out: np.ndarray | None = None,
    ) -> tuple[float, np.ndarray, np.ndarray]:
        """phi, its gradient (3,) and Hessian (3, 3) at q, sharing all intermediates.

        ``grad_out`` / ``hess_out`` (float arrays of shape (3,) and (3, 3)) may be given
        to avoid allocating; they are filled and returned.
        """
        phi, g0, g1, g2, h00, h01, h02, h11, h12, h22 = self.derivative_terms(q)
        grad = grad_out if grad_out is not None else np.empty(3)
        grad[0], grad[1], grad[2] = g0, g1, g2
        hess = hess_out if hess_out is not None else np.empty((3, 3))
        hess[0, 0] = h00
        hess[1, 1] = h11
        hess[2, 2] = h22
        hess[0, 1] = hess[1, 0] = h01
        hess[0, 2] = hess[2, 0] = h02
        hess[1, 2] = hess[2, 1] = h12
        return phi, grad, hess

    def derivative_terms(self, q: Sequence[float]) -> tuple[float, ...]:
        """:meth:`value_gradient_hessian` on Python floats, for a control loop:
        (phi, phi_x, phi_y, phi_theta, then the Hessian's upper triangle
        h_xx, h_xy, h_xtheta, h_yy, h_ytheta, h_thetatheta)."""
        x = float(q[0])
        y = float(q[1])
        gamma, dx, dy, e = self._gamma(q)
        hw = self._heading_weight

        # beta and its position gradient/Hessian by the product rule over factors.
        wx, wy, w2 = self._wall
        ax, ay = x - wx, y - wy
        P = w2 - ax * ax - ay * ay  # wall factor: grad -2a, Hessian -2 I
        Gx = -2.0 * ax
        Gy = -2.0 * ay
        Hxx = -2.0
        Hxy = 0.0
        Hyy = -2.0
        for cx, cy, r2 in self._obs:
            ax, ay = x - cx, y - cy
            f = ax * ax + ay * ay - r2  # obstacle factor: grad 2a, Hessian 2 I
            gx = 2.0 * ax
            gy = 2.0 * ay
            two_p = 2.0 * P
            Hxx = Hxx * f + 2.0 * Gx * gx + two_p
            Hxy = Hxy * f + Gx * gy + Gy * gx
            Hyy = Hyy * f + 2.0 * Gy * gy + two_p
            Gx = Gx * f + P * gx
            Gy = Gy * f + P * gy
            P *= f
        beta = P

        k = self._k
        inv_k = self._inv_k
        if gamma > 0.0:
            gk1 = gamma ** (k - 1.0)
            gk = gk1 * gamma
        else:
            gk1 = 0.0  # every term it multiplies also carries grad(gamma) = 0
            gk = 0.0
        s = gk + beta
        if not s > 0.0:  # only possible outside the free space; avoid complex powers
            s = math.nan
        sinv = s ** (-inv_k)
        phi = gamma * sinv
        u = sinv / s  # s**(-1/k - 1)
        v = u / s  # s**(-1/k - 2)

        # grad(gamma) = (g0, g1, g2); Hess(gamma) = diag(2, 2, 2 hw).
        g0 = 2.0 * dx
        g1 = 2.0 * dy
        g2 = 2.0 * hw * e
        # grad(s) = k gamma**(k-1) grad(gamma) + grad(beta); beta has no theta part.
        kg = k * gk1
        d0 = kg * g0 + Gx
        d1 = kg * g1 + Gy
        d2 = kg * g2

        # grad(phi) = s**(-1/k) grad(gamma) - (gamma/k) s**(-1/k-1) grad(s)
        c_s = gamma * inv_k * u
        phi_x = sinv * g0 - c_s * d0
        phi_y = sinv * g1 - c_s * d1
        phi_theta = sinv * g2 - c_s * d2

        # Hess(phi) = A Hg - B (g d' + d g') + C d d' - D g g' - c_s Hb
        A = sinv - gk * u
        B = inv_k * u
        C = inv_k * (inv_k + 1.0) * gamma * v
        D = (k - 1.0) * gk1 * u
        h00 = 2.0 * A - 2.0 * B * g0 * d0 + C * d0 * d0 - D * g0 * g0 - c_s * Hxx
        h11 = 2.0 * A - 2.0 * B * g1 * d1 + C * d1 * d1 - D * g1 * g1 - c_s * Hyy
        h22 = 2.0 * hw * A - 2.0 * B * g2 * d2 + C * d2 * d2 - D * g2 * g2
        h01 = -B * (g0 * d1 + d0 * g1) + C * d0 * d1 - D * g0 * g1 - c_s * Hxy
        h02 = -B * (g0 * d2 + d0 * g2) + C * d0 * d2 - D * g0 * g2
        h12 = -B * (g1 * d2 + d1 * g2) + C * d1 * d2 - D * g1 * g2
        return phi, phi_x, phi_y, phi_theta, h00, h01, h02, h11, h12, h22

    # ------------------------------------------------------------------ log form
    def psi(self, q: Sequence[float]) -> float:
        """psi(q) = k ln(gamma_d) - ln(beta): phi = (e**psi / (1 + e**psi))**(1/k) is
        a monotone function of it, so the two share their critical points and the
        direction of their gradients (-inf at the goal, nan outside the free space)."""
        gamma = self._gamma(q)[0]
        beta = self._beta(float(q[0]), float(q[1]))
        if not beta > 0.0:
            return math.nan
        if gamma <= 0.0:
            return -math.inf
        return self._k * math.log(gamma) - math.log(beta)

    def descent_terms(self, q: Sequence[float]) -> tuple[float, ...]:
        """The log-form descent field of the certified law, on Python floats:

            w = (gamma_d / k) grad psi = grad gamma_d - (gamma_d / k) grad ln beta,

        smooth on the free space, = 2 (q - q_g) at the goal (with the heading
        weight on theta), zero exactly at the goal and at psi's other critical
        points; no power of gamma_d is formed, so nothing underflows for large k.
        Also c = beta (gamma_d**k + beta)**(-1 - 1/k) > 0, with grad phi = c w
        (evaluated in logs).  Returns (c, w_x, w_y, w_theta, then the Jacobian dw/dq
        D_xx, D_xy, D_xtheta, D_yx, D_yy, D_ytheta, D_thetatheta); D is not symmetric
        away from critical points, D_thetax = D_thetay = 0 (beta has no theta)."""
        x = float(q[0])
        y = float(q[1])
        gamma, dx, dy, e = self._gamma(q)
        hw = self._heading_weight
        inv_k = self._inv_k
        # ln beta and its gradient b and Hessian Hl as sums over the factors:
        # grad ln f = g / f, Hess ln f = Hf / f - g g' / f**2.
        wx, wy, w2 = self._wall
        ax, ay = x - wx, y - wy
        f = w2 - ax * ax - ay * ay
        if not f > 0.0:
            return (math.nan,) * 11
        lb = math.log(f)
        gx, gy = -2.0 * ax / f, -2.0 * ay / f
        bx, by = gx, gy
        lxx = -2.0 / f - gx * gx
        lxy = -gx * gy
        lyy = -2.0 / f - gy * gy
        for cx, cy, r2 in self._obs:
            ax, ay = x - cx, y - cy
            f = ax * ax + ay * ay - r2
            if not f > 0.0:
                return (math.nan,) * 11
            lb += math.log(f)
            gx, gy = 2.0 * ax / f, 2.0 * ay / f
            bx += gx
            by += gy
            lxx += 2.0 / f - gx * gx
            lxy -= gx * gy
            lyy += 2.0 / f - gy * gy
        if gamma > 0.0:
            # c = exp(lb - (1 + 1/k) ln(gamma**k + beta)), the sum by logaddexp.
            kl = self._k * math.log(gamma)
            big, small = (kl, lb) if kl > lb else (lb, kl)
            ls = big + math.log1p(math.exp(small - big))
            c = math.exp(lb - (1.0 + inv_k) * ls)
        else:
            c = math.exp(-inv_k * lb)
        g0, g1, g2 = 2.0 * dx, 2.0 * dy, 2.0 * hw * e
        t = gamma * inv_k
        w0 = g0 - t * bx
        w1 = g1 - t * by
        # D = Hess gamma - (1/k) (b grad(gamma)' + gamma Hess ln beta).
        bkx, bky = inv_k * bx, inv_k * by
        return (
            c,
            w0,
            w1,
            g2,
            2.0 - bkx * g0 - t * lxx,
            -bkx * g1 - t * lxy,
            -bkx * g2,
            -bky * g0 - t * lxy,
            2.0 - bky * g1 - t * lyy,
            -bky * g2,
            2.0 * hw,
        )

    def __repr__(self) -> str:
        return (
            f"NavigationFunction(goal={self._goal}, robot_radius={self._robot_radius}, "
            f"k={self._k}, heading_weight={self._heading_weight}, "
            f"obstacles={len(self._workspace.obstacles)})"
        )


# ---------------------------------------------------------------------- certification
def _field(k, centers, r2, wall, goal, px, py):
    """The position part of :meth:`NavigationFunction.descent_terms`' w at the points
    (px, py) (arrays), and the clearance to the inflated boundaries (<= 0: not
    free)."""
    wx, wy, w2 = wall
    ax, ay = px - wx, py - wy
    f = w2 - ax * ax - ay * ay
    bx, by = -2.0 * ax / f, -2.0 * ay / f
    clear = math.sqrt(w2) - np.hypot(ax, ay)
    for (cx, cy), rr in zip(centers, r2, strict=True):
        ax, ay = px - cx, py - cy
        f = ax * ax + ay * ay - rr
        clear = np.minimum(clear, np.hypot(ax, ay) - math.sqrt(rr))
        bx += 2.0 * ax / f
        by += 2.0 * ay / f
    dx, dy = px - goal[0], py - goal[1]
    t = (dx * dx + dy * dy) / k
    return 2.0 * dx - t * bx, 2.0 * dy - t * by, clear


def spurious_minima(nf: NavigationFunction, spacing_m: float = 0.05, steps: int = 800):
    """Local minima of psi (position only) other than the goal, found by a dense check:
    the descent flow p <- p - h w / |w| (step h <= spacing/2 and <= half the
    clearance, halved where it would leave the free space) from every point of a square grid of `spacing_m` over the
    free space; every end point farther than 2 spacings from the goal is refined by
    Newton steps on w and kept if its Hessian of psi is positive definite (a minimum;
    saddles, whose basins are thin, are not).  Returns a list of (x, y)."""
    ws, rr = nf.workspace, nf.robot_radius
    wall = (ws.center[0], ws.center[1], (ws.radius - rr) ** 2)
    centers = [ob.center for ob in ws.obstacles]
    r2 = [(ob.radius + rr) ** 2 for ob in ws.obstacles]
    goal, k = nf.goal, nf.k
    reach = ws.radius - rr
    axis = np.arange(-reach, reach + spacing_m, spacing_m)
    px, py = np.meshgrid(axis + ws.center[0], axis + ws.center[1])
    px, py = px.ravel(), py.ravel()
    with np.errstate(all="ignore"):
        keep = _field(k, centers, r2, wall, goal, px, py)[2] > 0.0
        px, py = px[keep], py[keep]
        h = np.full(px.shape, 0.5 * spacing_m)
        for _ in range(steps):
            wx, wy, clear = _field(k, centers, r2, wall, goal, px, py)
            norm = np.hypot(wx, wy)
            # At most half the clearance: the flow cannot jump a thin passage.
            length = np.minimum(np.minimum(h, norm), 0.5 * clear)
            scale = length / np.maximum(norm, 1e-300)
            nx, ny = px - scale * wx, py - scale * wy
            ok = _field(k, centers, r2, wall, goal, nx, ny)[2] > 0.0
            px = np.where(ok, nx, px)
            py = np.where(ok, ny, py)
            h = np.where(ok, h, 0.5 * h)
    far = np.hypot(px - goal[0], py - goal[1]) > 2.0 * spacing_m
    found = []
    for x, y in zip(px[far], py[far]):
        q = np.array((x, y, goal[2]))
        for _ in range(30):  # Newton on w = 0
            t = nf.descent_terms(q)
            w = np.array(t[1:3])
            D = np.array(((t[4], t[5]), (t[7], t[8])))
            try:
                step = np.linalg.solve(D, w)
            except np.linalg.LinAlgError:
                break
            if not nf.is_free(q - np.append(step, 0.0)):
                break
            q[:2] -= step
            if np.hypot(*step) < 1e-12:
                break
        t = nf.descent_terms(q)
        if not nf.is_free(q) or np.hypot(t[1], t[2]) > 1e-6:
            # Not converged: where the flow ended is a minimum of psi on the grid's
            # scale anyway (the flow stops only near a minimum).
            q = np.array((x, y, goal[2]))
            t = nf.descent_terms(q)
        D = np.array(((t[4], t[5]), (t[7], t[8])))
        # At a critical point D = (gamma/k) Hess psi: symmetric, same inertia.
        if np.linalg.eigvalsh(0.5 * (D + D.T)).min() > 0.0:
            if all(math.hypot(q[0] - a, q[1] - b) > spacing_m for a, b in found):
                found.append((float(q[0]), float(q[1])))
    return found


def certified_k(
    workspace: Workspace,
    goal: Sequence[float],
    robot_radius: float,
    *,
    allow_blocked_passages: bool = False,
    ladder: Sequence[float] = K_LADDER,
) -> float:
    """The smallest exponent k of `ladder` for which :func:`spurious_minima` finds no
    minimum of psi but the goal (cached per world and goal; the heading does not
    matter: psi's theta part is the convex k ln of a sum with the heading error).
    Raises ValueError when no k of the ladder passes."""
    key = (
        workspace.center,
        workspace.radius,
        tuple((ob.center, ob.radius) for ob in workspace.obstacles),
        (float(goal[0]), float(goal[1])),
        float(robot_radius),
        bool(allow_blocked_passages),
        tuple(float(k) for k in ladder),
    )
    return _certified_k(key)


@functools.lru_cache(maxsize=4096)
def _certified_k(key) -> float:
    center, radius, obstacles, goal, robot_radius, blocked, ladder = key
    ws = Workspace(center, radius, tuple(CircularObstacle(c, r) for c, r in obstacles))
    for k in ladder:
        nf = NavigationFunction(
            ws,
            (goal[0], goal[1], 0.0),
            robot_radius,
            k=k,
            heading_weight=0.0,
            allow_blocked_passages=blocked,
        )
        if not spurious_minima(nf):
            return float(k)
    raise ValueError(
        f"navigation: no k in {list(ladder)} leaves psi free of minima besides the "
        f"goal {_fmt_pt(goal)} in this workspace"
    )
