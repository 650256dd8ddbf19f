"""Tests for systems.navigation_function (thesis section 4.3, eqs. 4.3-4.7).

Every expectation is independent of the code under test: finite differences of
value(), closed forms worked out by hand, a separate plain-Python reference formula,
the thesis geometry, and the facts recorded in /work/shared/NOTES.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from systems.control.navigation_function import (
    K_LADDER,
    CircularObstacle,
    NavigationFunction,
    Workspace,
    certified_k,
    spurious_minima,
)
from systems.model.angles import wrap_angle

# Thesis section 5.3 geometry.
WS_RADIUS = 2.5
OBSTACLES = (((-0.6, 1.2), 0.1), ((0.4, 0.1), 0.2))
ROBOT_RADIUS = 0.35
GOAL = (-0.5, -1.5, -math.pi / 6)
START = (0.5, 1.0, 0.0)


def thesis_workspace() -> Workspace:
    return Workspace(
        center=(0.0, 0.0),
        radius=WS_RADIUS,
        obstacles=tuple(CircularObstacle(c, r) for c, r in OBSTACLES),
    )


def thesis_nf(k=2.0, heading_weight=1.0) -> NavigationFunction:
    return NavigationFunction(
        thesis_workspace(), GOAL, ROBOT_RADIUS, k=k, heading_weight=heading_weight
    )


def reference_beta(x, y):
    """beta of eqs. 4.5-4.7 written out directly for the thesis geometry."""
    b = (WS_RADIUS - ROBOT_RADIUS) ** 2 - (x * x + y * y)
    for (cx, cy), r in OBSTACLES:
        b *= (x - cx) ** 2 + (y - cy) ** 2 - (r + ROBOT_RADIUS) ** 2
    return b


def reference_phi(q, k, w):
    """Eq. 4.3 with the wrapped heading error, written independently."""
    x, y, th = q
    e = math.atan2(math.sin(th - GOAL[2]), math.cos(th - GOAL[2]))
    g = (x - GOAL[0]) ** 2 + (y - GOAL[1]) ** 2 + w * e * e
    return g / (g**k + reference_beta(x, y)) ** (1.0 / k)


def random_free_points(n, seed, margin=0.02):
    """Uniform random poses whose robot disc clears everything by `margin` m,
    decided by direct geometry (not by the class under test)."""
    rng = np.random.default_rng(seed)
    pts = []
    while len(pts) < n:
        x, y = rng.uniform(-WS_RADIUS, WS_RADIUS, 2)
        th = rng.uniform(-math.pi, math.pi)
        if math.hypot(x, y) > WS_RADIUS - ROBOT_RADIUS - margin:
            continue
        if any(
            math.hypot(x - cx, y - cy) < r + ROBOT_RADIUS + margin
            for (cx, cy), r in OBSTACLES
        ):
            continue
        # Stay away from the heading-error discontinuity at e = +-pi.
        if abs(wrap_angle(th - GOAL[2])) > math.pi - 0.05:
            continue
        pts.append(np.array([x, y, th]))
    return pts


# ----------------------------------------------------------------- finite differences
def central_gradient(f, q, step):
    g = np.empty(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = step
        g[i] = (f(q + e) - f(q - e)) / (2.0 * step)
    return g


def central_hessian(f, q, step):
    H = np.empty((3, 3))
    f0 = f(q)
    for i in range(3):
        ei = np.zeros(3)
        ei[i] = step
        H[i, i] = (f(q + ei) - 2.0 * f0 + f(q - ei)) / step**2
        for j in range(i + 1, 3):
            ej = np.zeros(3)
            ej[j] = step
            H[i, j] = H[j, i] = (
                f(q + ei + ej) - f(q + ei - ej) - f(q - ei + ej) + f(q - ei - ej)
            ) / (4.0 * step**2)
    return H


def richardson(central, f, q, h):
    """Central differences at h, h/2, h/4 extrapolated to O(h^6)."""
    a, b, c = central(f, q, h), central(f, q, h / 2.0), central(f, q, h / 4.0)
    r1, r2 = (4.0 * b - a) / 3.0, (4.0 * c - b) / 3.0
    return (16.0 * r2 - r1) / 15.0


def finite_difference(central, f, q, h0):
    """Richardson estimates for steps h0, h0/2, ..., h0/16; return the one that agrees
    best with the next smaller step.  A fixed step cannot serve every point: near a
    boundary phi's derivatives grow like 1/clearance (truncation error), while on the
    plateau phi ~ 1 with a Hessian ~1e-3, so rounding in phi dominates small steps."""
    steps = [h0 / 2.0**i for i in range(5)]
    est = [richardson(central, f, q, h) for h in steps]
    disagreement = [np.linalg.norm(est[i] - est[i + 1]) for i in range(len(est) - 1)]
    return est[int(np.argmin(disagreement))]


def rel_err(a, b):
    return np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12)


@pytest.mark.parametrize("heading_weight", [1.0, 0.0])
@pytest.mark.parametrize("k", [1.2, 2.0, 3.0])
def test_derivatives_match_central_differences(k, heading_weight):
    nf = thesis_nf(k=k, heading_weight=heading_weight)
    worst_g = worst_h = 0.0
    for q in random_free_points(30, seed=int(10 * k) + int(heading_weight)):
        phi, g, H = nf.value_gradient_hessian(q)
        assert phi == pytest.approx(nf.value(q), rel=1e-14, abs=1e-15)
        h0 = min(2e-2, nf.clearance(q) / 2.0)
        worst_g = max(
            worst_g, rel_err(g, finite_difference(central_gradient, nf.value, q, h0))
        )
        worst_h = max(
            worst_h, rel_err(H, finite_difference(central_hessian, nf.value, q, h0))
        )
        np.testing.assert_array_equal(H, H.T)
    assert worst_g < 1e-6
    assert worst_h < 1e-6


def test_value_matches_independent_reference_formula():
    for k in (1.2, 2.0, 3.0):
        for w in (0.0, 1.0, 0.3):
            nf = thesis_nf(k=k, heading_weight=w)
            for q in random_free_points(10, seed=7):
                assert nf.value(q) == pytest.approx(reference_phi(q, k, w), rel=1e-12)


def test_gradient_and_hessian_methods_agree_with_combined_call():
    nf = thesis_nf()
    q = np.array([1.0, -0.3, 2.0])
    _, g, H = nf.value_gradient_hessian(q)
    np.testing.assert_array_equal(nf.gradient(q), g)
    np.testing.assert_array_equal(nf.hessian(q), H)
    g_out, H_out = np.full(3, np.nan), np.full((3, 3), np.nan)
    phi2, g2, H2 = nf.value_gradient_hessian(q, grad_out=g_out, hess_out=H_out)
    assert g2 is g_out and H2 is H_out
    np.testing.assert_array_equal(g2, g)
    np.testing.assert_array_equal(H2, H)
    # Plain lists and tuples are accepted as poses too.
    assert nf.value(list(q)) == nf.value(tuple(q)) == nf.value(q)


def test_position_only_mode_ignores_heading():
    nf = thesis_nf(heading_weight=0.0)
    for q in random_free_points(10, seed=3):
        phi, g, H = nf.value_gradient_hessian(q)
        assert g[2] == 0.0
        assert H[2, 0] == H[2, 1] == H[2, 2] == H[0, 2] == H[1, 2] == 0.0
        q2 = q.copy()
        q2[2] += 1.234
        assert nf.value(q2) == nf.value(q)


# ----------------------------------------------------------------- closed forms
def test_closed_form_empty_workspace_goal_at_centre():
    # No obstacles, goal at the centre, heading ignored, k = 2:
    # phi(r) = r^2 / (r^4 + R^2 - r^2)^(1/2) with R = 2 - 0.5 = 1.5.
    # At r = 1: s = 1 + 2.25 - 1 = 2.25, phi = 1/1.5 = 2/3, and
    # dphi/dr = 2r s^-1/2 - (r^2/2) s^-3/2 (4r^3 - 2r) = 4/3 - 8/27 = 28/27.
    ws = Workspace((0.0, 0.0), 2.0, ())
    nf = NavigationFunction(ws, (0.0, 0.0, 0.0), 0.5, k=2.0, heading_weight=0.0)
    for ang in np.linspace(0.0, 2.0 * math.pi, 7):
        q = np.array([math.cos(ang), math.sin(ang), 0.3])
        phi, g, _ = nf.value_gradient_hessian(q)
        assert phi == pytest.approx(2.0 / 3.0, rel=1e-14)
        np.testing.assert_allclose(
            g, 28.0 / 27.0 * np.array([math.cos(ang), math.sin(ang), 0.0]), atol=1e-14
        )
    # On the inflated wall r = R: beta = 0, phi = R^2 / R^2 = 1.
    assert nf.value((1.5, 0.0, 0.0)) == pytest.approx(1.0, abs=1e-15)


def test_closed_form_pure_rotation():
    # Empty workspace, robot at the goal position, heading error e = 1 rad, k = 2, w = 1:
    # gamma = 1, beta = R^2 = 2.25, s = 3.25,
    # dphi/dtheta = 2e s^-1/2 - (gamma/2) s^-3/2 (2 gamma 2e) = 2/sqrt(3.25) - 2/3.25^1.5.
    ws = Workspace((0.0, 0.0), 2.0, ())
    nf = NavigationFunction(ws, (0.0, 0.0, 0.5), 0.5, k=2.0, heading_weight=1.0)
    phi, g, _ = nf.value_gradient_hessian((0.0, 0.0, 1.5))
    assert phi == pytest.approx(1.0 / math.sqrt(3.25), rel=1e-14)
    np.testing.assert_allclose(
        g, [0.0, 0.0, 2.0 / math.sqrt(3.25) - 2.0 / 3.25**1.5], atol=1e-14
    )


# ----------------------------------------------------------------- navigation properties
@pytest.mark.parametrize("k", [1.2, 2.0, 3.0])
@pytest.mark.parametrize("w", [1.0, 0.0])
def test_goal_is_zero_with_zero_gradient(k, w):
    nf = thesis_nf(k=k, heading_weight=w)
    phi, g, H = nf.value_gradient_hessian(GOAL)
    assert phi == 0.0
    np.testing.assert_array_equal(g, np.zeros(3))
    # At the goal gamma = 0, so Hess phi = beta(p_g)^(-1/k) Hess gamma = 2 beta^(-1/k) diag(1,1,w).
    b = reference_beta(GOAL[0], GOAL[1])
    np.testing.assert_allclose(
        H, 2.0 * b ** (-1.0 / k) * np.diag([1.0, 1.0, w]), rtol=1e-13
    )
    # The heading goal is reached modulo 2 pi.
    assert nf.value((GOAL[0], GOAL[1], GOAL[2] + 2.0 * math.pi)) == pytest.approx(
        0.0, abs=1e-28
    )


@pytest.mark.parametrize("k", [1.2, 2.0, 3.0])
def test_phi_tends_to_one_on_every_inflated_boundary(k):
    nf = thesis_nf(k=k)
    eps = 1e-9
    angles = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    boundary_points = []
    for (cx, cy), r in OBSTACLES:
        rho = r + ROBOT_RADIUS + eps  # just outside the inflated obstacle
        boundary_points += [
            (cx + rho * math.cos(a), cy + rho * math.sin(a)) for a in angles
        ]
    rho = WS_RADIUS - ROBOT_RADIUS - eps  # just inside the inflated wall
    boundary_points += [(rho * math.cos(a), rho * math.sin(a)) for a in angles]
    for x, y in boundary_points:
        for th in (-2.0, 0.0, 3.0):
            assert nf.is_free((x, y, th))
            phi = nf.value((x, y, th))
            assert 1.0 - 1e-6 < phi <= 1.0 + 1e-12


@pytest.mark.parametrize("k", [1.2, 2.0, 3.0])
def test_phi_in_unit_interval_on_random_free_points(k):
    nf = thesis_nf(k=k)
    for q in random_free_points(200, seed=11, margin=1e-3):
        assert 0.0 < nf.value(q) < 1.0


def test_phi_rises_towards_obstacle():
    # Along the ray from obstacle 2's centre through the start, phi grows as the
    # inflated boundary (distance 0.55 from the centre) is approached.
    nf = thesis_nf()
    c = np.array(OBSTACLES[1][0])
    u = (np.array(START[:2]) - c) / np.linalg.norm(np.array(START[:2]) - c)
    vals = [nf.value((*(c + d * u), 0.0)) for d in (0.9, 0.7, 0.6, 0.56, 0.551)]
    assert all(a < b for a, b in zip(vals, vals[1:]))


# ----------------------------------------------------------------- wrapped heading
def test_wrap_angle():
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi)
    assert wrap_angle(-1.5 * math.pi) == pytest.approx(0.5 * math.pi)
    assert wrap_angle(7.0 * math.pi + 0.1) == pytest.approx(-math.pi + 0.1)


def test_heading_gradient_points_the_short_way_across_pi():
    ws = Workspace((0.0, 0.0), 2.5, ())
    goal = (0.0, 0.0, -math.pi + 0.1)  # just above -pi
    nf = NavigationFunction(ws, goal, 0.35)
    q = (0.0, 0.0, math.pi - 0.1)  # just below +pi: the short way is +0.2 rad
    # Gradient descent (theta_dot = -dphi/dtheta) must increase theta through +pi.
    assert nf.gradient(q)[2] < 0.0
    # Same phi as an error of -0.2 rad taken without any wrapping.
    assert nf.value(q) == pytest.approx(nf.value((0.0, 0.0, goal[2] - 0.2)), rel=1e-12)
    # And the mirror image: from just above -pi to a goal just below +pi.
    nf2 = NavigationFunction(ws, (0.0, 0.0, math.pi - 0.1), 0.35)
    assert nf2.gradient((0.0, 0.0, -math.pi + 0.1))[2] > 0.0
    # A small gradient-descent flow in theta reaches the goal heading modulo 2 pi,
    # passing through +pi (never going down through 0).
    th = math.pi - 0.1
    for _ in range(4000):
        th -= 0.01 * nf.gradient((0.0, 0.0, th))[2] * 20.0
        assert th > math.pi - 0.1 - 1e-12
    assert abs(wrap_angle(th - goal[2])) < 1e-3


# ----------------------------------------------------------------- geometry helpers
def test_clearance_and_is_free():
    nf = thesis_nf()
    # Start: obstacle 2 is nearest, |(0.5,1)-(0.4,0.1)| - 0.2 - 0.35 = sqrt(0.82) - 0.55.
    assert nf.clearance(START) == pytest.approx(math.sqrt(0.82) - 0.55, abs=1e-15)
    assert nf.clearance(START[:2]) == nf.clearance(START)
    # Goal: the wall is nearest, 2.5 - |(-0.5,-1.5)| - 0.35.
    assert nf.clearance(GOAL) == pytest.approx(2.15 - math.sqrt(2.5), abs=1e-15)
    assert nf.is_free(START) and nf.is_free(GOAL)
    # Inside obstacle 1 (at its centre): -(0.1 + 0.35).
    assert nf.clearance((-0.6, 1.2)) == pytest.approx(-0.45)
    assert not nf.is_free((-0.6, 1.2, 0.0))
    # Touching obstacle 2 within the robot radius, and outside the wall.
    assert not nf.is_free((0.4 + 0.5, 0.1, 0.0))
    assert nf.clearance((3.0, 0.0)) == pytest.approx(-0.85)
    assert not nf.is_free((3.0, 0.0, 0.0))


def test_check_start_accepts_thesis_start():
    nf = thesis_nf()
    assert nf.check_start(np.array(START)) == START


# ----------------------------------------------------------------- validation errors
@pytest.mark.parametrize("k", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_k(k):
    with pytest.raises(ValueError, match=r"^k must be"):
        NavigationFunction(thesis_workspace(), GOAL, ROBOT_RADIUS, k=k)


def test_bad_scalar_parameters():
    ws = thesis_workspace()
    with pytest.raises(ValueError, match=r"robot_radius must be >= 0"):
        NavigationFunction(ws, GOAL, -0.1)
    with pytest.raises(ValueError, match=r"heading_weight must be >= 0"):
        NavigationFunction(ws, GOAL, ROBOT_RADIUS, heading_weight=-1.0)
    with pytest.raises(
        ValueError, match=r"robot_radius=3 m must be < workspace radius"
    ):
        NavigationFunction(Workspace((0, 0), 2.5, ()), (0, 0, 0), 3.0)
    with pytest.raises(ValueError, match=r"obstacle radius must be > 0"):
        CircularObstacle((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match=r"obstacle radius must be > 0"):
        CircularObstacle((0.0, 0.0), -0.2)
    with pytest.raises(ValueError, match=r"workspace radius must be > 0"):
        Workspace((0.0, 0.0), 0.0, ())
    with pytest.raises(ValueError, match=r"obstacle center"):
        CircularObstacle((0.0, 0.0, 1.0), 0.2)
    with pytest.raises(ValueError, match=r"workspace center"):
        Workspace((float("nan"), 0.0), 1.0, ())


def test_goal_too_close_to_obstacle_message():
    # 0.15 m from obstacle 1's centre = 0.05 m from its surface.
    with pytest.raises(ValueError) as info:
        NavigationFunction(thesis_workspace(), (-0.45, 1.2, 0.0), ROBOT_RADIUS)
    assert str(info.value) == (
        "goal (x=-0.45, y=1.2) is 0.05 m from obstacle 1 (centre (-0.6, 1.2), radius 0.1): "
        "must be at least robot_radius=0.35 m clear"
    )


@pytest.mark.parametrize(
    "pose, pattern",
    [
        ((0.4, 0.1, 0.0), r"inside obstacle 2"),
        ((0.4, 0.1 + 0.2 + 0.3, 0.0), r"0\.3 m from obstacle 2"),
        ((3.0, 0.0, 0.0), r"outside the workspace wall .* by 0\.5 m"),
        ((0.0, -2.3, 0.0), r"0\.2 m from the workspace wall"),
    ],
)
def test_goal_and_start_outside_free_space(pose, pattern):
    with pytest.raises(ValueError, match=r"^goal \(x=.*" + pattern):
        NavigationFunction(thesis_workspace(), pose, ROBOT_RADIUS)
    nf = thesis_nf()
    with pytest.raises(ValueError, match=r"^start \(x=.*" + pattern):
        nf.check_start(pose)


def test_bad_pose_shapes_and_values():
    ws = thesis_workspace()
    with pytest.raises(ValueError, match=r"goal must be a pose \(x, y, theta\)"):
        NavigationFunction(ws, (0.0, 0.0), ROBOT_RADIUS)
    nf = thesis_nf()
    with pytest.raises(ValueError, match=r"start theta must be finite"):
        nf.check_start((0.5, 1.0, float("nan")))
    with pytest.raises(ValueError, match=r"start must be a pose"):
        nf.check_start((0.5, 1.0, 0.0, 1.0))


def test_obstacle_geometry_errors():
    with pytest.raises(
        ValueError, match=r"obstacle 1 .* overlaps or lies outside the workspace wall"
    ):
        Workspace((0.0, 0.0), 2.5, (CircularObstacle((2.4, 0.0), 0.2),))
    with pytest.raises(
        ValueError, match=r"obstacle 2 .* lies outside the workspace wall"
    ):
        Workspace(
            (0.0, 0.0),
            2.5,
            (CircularObstacle((0.0, 0.0), 0.2), CircularObstacle((5.0, 0.0), 0.2)),
        )
    with pytest.raises(ValueError, match=r"obstacle 1 .* and obstacle 2 .* overlap"):
        Workspace(
            (0.0, 0.0),
            2.5,
            (CircularObstacle((0.0, 0.0), 0.3), CircularObstacle((0.5, 0.0), 0.3)),
        )
    with pytest.raises(
        ValueError, match=r"workspace obstacles must be CircularObstacle"
    ):
        Workspace((0.0, 0.0), 2.5, (((0.0, 0.0), 0.3),))


def test_passages_narrower_than_the_robot():
    # Gap of 0.5 m between two obstacles, robot diameter 0.7 m: inflated discs overlap.
    ws = Workspace(
        (0.0, 0.0),
        2.5,
        (CircularObstacle((-0.5, 0.0), 0.25), CircularObstacle((0.5, 0.0), 0.25)),
    )
    with pytest.raises(ValueError, match=r"obstacles 1 and 2 are 0\.5 m apart"):
        NavigationFunction(ws, (0.0, -1.5, 0.0), ROBOT_RADIUS)
    # Obstacle 0.3 m from the wall.
    ws2 = Workspace((0.0, 0.0), 2.5, (CircularObstacle((2.0, 0.0), 0.2),))
    with pytest.raises(
        ValueError, match=r"obstacle 1 .* is 0\.3 m from the workspace wall"
    ):
        NavigationFunction(ws2, (0.0, -1.5, 0.0), ROBOT_RADIUS)
    # Accepted on request.
    nf = NavigationFunction(
        ws, (0.0, -1.5, 0.0), ROBOT_RADIUS, allow_blocked_passages=True
    )
    assert nf.value((0.0, -1.5, 0.0)) == 0.0


def test_workspace_is_frozen_and_normalised():
    ws = Workspace([0, 0], 2, [CircularObstacle([1, 0], 0.5)])
    assert ws.center == (0.0, 0.0) and isinstance(ws.obstacles, tuple)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ws.radius = 3.0  # type: ignore[misc]


# ----------------------------------------------------------------- NOTES.md cross-check
def test_notes_start_plateau_matches_full_heading_weight():
    """NOTES.md: at the start (0.5, 1, 0), k = 2: phi = 0.984, |grad phi| = 0.032, and
    |grad phi| is 0.26 at k = 1.2, 2e-3 at k = 3, 7e-8 at k = 8.  These match
    heading_weight = 1 (gamma_d = ||q - q_g||^2 with wrapped heading, i.e. eq. 4.4 over
    all three coordinates) and the norm of the full 3-vector gradient."""
    nf = thesis_nf(k=2.0, heading_weight=1.0)
    phi, g, _ = nf.value_gradient_hessian(START)
    assert round(phi, 3) == 0.984
    assert round(float(np.linalg.norm(g)), 3) == 0.032
    assert round(float(np.linalg.norm(thesis_nf(k=1.2).gradient(START))), 2) == 0.26
    assert 1.5e-3 <= np.linalg.norm(thesis_nf(k=3.0).gradient(START)) < 2.5e-3
    assert 6.5e-8 <= np.linalg.norm(thesis_nf(k=8.0).gradient(START)) < 7.5e-8
    # Position-only gamma_d does not reproduce the note (phi 0.983, |grad| 0.033 at k=2,
    # 9e-8 at k=8).
    nf0 = thesis_nf(k=2.0, heading_weight=0.0)
    assert round(nf0.value(START), 3) != 0.984
    assert round(float(np.linalg.norm(nf0.gradient(START))), 3) != 0.032
    assert (
        not 6.5e-8
        <= np.linalg.norm(thesis_nf(k=8.0, heading_weight=0.0).gradient(START))
        < 7.5e-8
    )


def test_notes_kinematic_flow_reaches_goal_without_approaching_obstacles():
    """NOTES.md: kinematic flow q_dot = -k_NF grad phi (k = 2, k_NF = 2) from the start
    reaches 1 cm of the goal after about 30 s and is never closer to an obstacle than at
    the start (0.356 m clearance with a 0.35 m robot radius)."""
    nf = thesis_nf(k=2.0)
    q = np.array(START, dtype=float)
    c0 = nf.clearance(q)
    assert c0 == pytest.approx(0.356, abs=5e-4)
    dt, t, t_reach = 0.01, 0.0, None
    min_clear = c0
    while t < 60.0:
        # Classical RK4 on q_dot = -2 grad phi.
        k1 = -2.0 * nf.gradient(q)
        k2 = -2.0 * nf.gradient(q + 0.5 * dt * k1)
        k3 = -2.0 * nf.gradient(q + 0.5 * dt * k2)
        k4 = -2.0 * nf.gradient(q + dt * k3)
        q = q + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
        min_clear = min(min_clear, nf.clearance(q))
        if t_reach is None and math.hypot(q[0] - GOAL[0], q[1] - GOAL[1]) < 0.01:
            t_reach = t
            break
    assert t_reach is not None and 20.0 < t_reach < 40.0
    assert min_clear >= c0 - 1e-9


# ----------------------------------------------------------------- log form, k
@pytest.mark.parametrize("heading_weight", [1.0, 0.0])
@pytest.mark.parametrize("k", [2.0, 8.0, 40.0])
def test_descent_field_is_scaled_gradient_of_psi(k, heading_weight):
    # w = (gamma_d / k) grad psi and its Jacobian, against central differences of
    # psi (finite even where phi's own gradient underflows, k = 40).
    nf = thesis_nf(k=k, heading_weight=heading_weight)
    for q in random_free_points(15, seed=7):
        t = nf.descent_terms(q)
        w = np.array(t[1:4])
        gamma = float(np.sum((q[:2] - GOAL[:2]) ** 2))
        gamma += heading_weight * wrap_angle(q[2] - GOAL[2]) ** 2
        grad_psi = finite_difference(central_gradient, nf.psi, q, 1e-3)
        assert rel_err(w, gamma / k * grad_psi) < 1e-6

        def field(p, i):
            return nf.descent_terms(p)[1 + i]

        D = np.array([[t[4], t[5], t[6]], [t[7], t[8], t[9]], [0.0, 0.0, t[10]]])
        D_fd = np.array(
            [
                finite_difference(central_gradient, lambda p, i=i: field(p, i), q, 1e-3)
                for i in range(3)
            ]
        )
        assert rel_err(D, D_fd) < 1e-6


@pytest.mark.parametrize("k", [1.2, 2.0, 4.0])
def test_phi_gradient_is_c_times_the_descent_field(k):
    nf = thesis_nf(k=k)
    for q in random_free_points(15, seed=8):
        t = nf.descent_terms(q)
        assert t[0] > 0.0
        assert rel_err(t[0] * np.array(t[1:4]), nf.gradient(q)) < 1e-10


def test_descent_field_at_the_goal_is_twice_the_offset():
    nf = thesis_nf(k=6.0)
    t = nf.descent_terms(GOAL)
    assert t[1:4] == (0.0, 0.0, 0.0)
    assert nf.psi(GOAL) == -math.inf
    # Near the goal w -> 2 (q - q_g): the obstacles' term carries gamma_d.
    q = np.array(GOAL) + [1e-4, -2e-4, 3e-4]
    w = np.array(nf.descent_terms(q)[1:4])
    assert rel_err(w, 2.0 * (q - GOAL)) < 1e-3


def _descend(nf, start):
    """Where plain descent along w (steps of at most 1 cm, shorter where |w| is
    small; independent of spurious_minima's flow) ends."""
    q = np.array(start, dtype=float)
    for _ in range(4000):
        w = np.array(nf.descent_terms(q)[1:3])
        step = 0.01 * w / max(np.hypot(*w), 1e-12) * min(1.0, np.hypot(*w))
        q[:2] -= step
    return q


# An obstacle between the goal and two small ones flanking the space behind it: at
# k = 2 psi has a minimum behind it, on the symmetry axis.
TRAP = Workspace(
    (0.0, 0.0),
    2.5,
    (
        CircularObstacle((0.5, 0.0), 0.6),
        CircularObstacle((-0.3, 1.55), 0.2),
        CircularObstacle((-0.3, -1.55), 0.2),
    ),
)
TRAP_GOAL = (1.8, 0.0, 0.0)


def test_k_two_has_a_spurious_minimum_that_the_certified_k_removes():
    low = NavigationFunction(TRAP, TRAP_GOAL, ROBOT_RADIUS, k=2.0, heading_weight=0)
    found = spurious_minima(low)
    assert len(found) == 1
    x, y = found[0]
    assert x < -1.0 and abs(y) < 1e-9
    t = low.descent_terms((x, y, 0.0))
    assert np.hypot(t[1], t[2]) < 1e-6  # a critical point
    H = finite_difference(central_hessian, low.psi, np.array([x, y, 0.0]), 1e-3)
    assert np.linalg.eigvalsh(H[:2, :2]).min() > 0.0  # a minimum
    # An independent descent from beside it ends there too.
    q = _descend(low, (x + 0.1, y + 0.1, 0.0))
    assert np.hypot(q[0] - x, q[1] - y) < 0.02

    k = certified_k(TRAP, TRAP_GOAL, ROBOT_RADIUS)
    assert k > 2.0 and k in K_LADDER
    nf = NavigationFunction(TRAP, TRAP_GOAL, ROBOT_RADIUS, k=k, heading_weight=0.0)
    assert spurious_minima(nf) == []
    # From the old trap the descent now reaches the goal.
    q = _descend(nf, (x + 0.1, y + 0.1, 0.0))
    assert np.hypot(q[0] - TRAP_GOAL[0], q[1] - TRAP_GOAL[1]) < 0.02


def test_certified_k_of_an_empty_disc_is_the_smallest():
    ws = Workspace((0.0, 0.0), 2.5, ())
    assert certified_k(ws, (0.5, 0.5), ROBOT_RADIUS) == K_LADDER[0]
    # Cached per world and goal: the same object back.
    assert certified_k(ws, (0.5, 0.5), ROBOT_RADIUS) == K_LADDER[0]


def test_certified_k_without_a_passing_k_is_a_clear_error():
    with pytest.raises(ValueError, match="navigation: no k in"):
        certified_k(TRAP, TRAP_GOAL[:2], ROBOT_RADIUS, ladder=(1.0, 2.0))
