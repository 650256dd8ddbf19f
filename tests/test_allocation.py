"""The traction-aware allocation: friction margin, motor bounds, scaling."""

import itertools
import math

import numpy as np
import pytest

from systems.control.allocation import TractionAllocator
from systems.control.navigation_controller import (
    ControllerConfig,
    GainSet,
    NavigationFunctionController,
)
from systems.control.navigation_function import CircularObstacle, Workspace
from systems.model.mecanum_model import MecanumModel, lock_bits
from systems.model.motor import MotorCurve
from systems.model.parameters import YoubotParameters

P = YoubotParameters()
MODEL = MecanumModel(P)
MOTOR = MotorCurve(P)
MARGIN = 0.1
RADIUS = (1 - MARGIN) * P.mu_static * P.normal_force_N
WORKSPACE = Workspace(
    (0.0, 0.0),
    2.5,
    (CircularObstacle((-0.6, 1.2), 0.1), CircularObstacle((0.4, 0.1), 0.2)),
)
GOAL = (-0.5, -1.5, -math.pi / 6)
#: Task rows the controller uses: all three, the position, a push and yaw.
TASKS = {
    "full": np.eye(3),
    "position": np.eye(3)[:2],
    "push_yaw": np.array([[1, -1, 0], [0, 0, math.sqrt(2)]]) / math.sqrt(2),
}


def predicted_forces(tau, v, locked=0):
    q_dot = MODEL.rolling_velocities(v)
    F_tau, F_bias = MODEL.roll_force_map(locked)
    return F_tau @ tau + F_bias @ MODEL.bias(q_dot, np.zeros(4))


def magnitudes(f):
    return np.hypot(f[0::2], f[1::2])


def test_roll_force_map_at_rest_is_the_checked_value():
    # docs/model.md: at rest tau = (1, 1, 1, 1) N m gives f_e = 25.476 N on
    # every wheel and no rolling-direction force.
    f = predicted_forces(np.ones(4), np.zeros(3))
    np.testing.assert_allclose(f[0::2], 25.476, atol=1e-3)
    np.testing.assert_allclose(f[1::2], 0.0, atol=1e-9)


def random_problem(rng, healthy, task):
    v = rng.uniform(-1, 1, 3) * [0.8, 0.8, 2.0]
    a_star = rng.normal(size=3) * rng.choice([0.3, 3.0, 30.0])
    T = TASKS[task]
    q_dot = MODEL.rolling_velocities(v)
    speeds = q_dot[3:7]
    e = np.zeros(4)
    e[healthy] = rng.choice([1.0, rng.uniform(0.2, 1.0)], size=len(healthy))
    lower, upper = e * MOTOR.lower(speeds), e * MOTOR.upper(speeds)
    F_tau, F_bias = MODEL.roll_force_map(0)
    f0 = F_bias @ MODEL.bias(q_dot, np.zeros(4))
    C = T @ MODEL.A_m
    return (
        v,
        C,
        T @ MODEL.M_m @ a_star,
        T @ MODEL.reduced_bias(v),
        F_tau,
        f0,
        lower,
        upper,
    )


@pytest.mark.parametrize(
    "healthy, task",
    [((0, 1, 2, 3), "full"), ((1, 2, 3), "full"), ((0, 2, 3), "full")]
    + [(p, "position") for p in [(2, 3), (0, 1), (1, 3)]]
    + [((0, 3), "push_yaw")],
)
def test_allocation_never_predicts_a_force_outside_the_friction_margin(
    rng, healthy, task
):
    allocator = TractionAllocator(MODEL, MARGIN)
    scaled = 0
    for _ in range(150):
        v, C, d1, d0, F_tau, f0, lower, upper = random_problem(rng, list(healthy), task)
        if np.any(magnitudes(f0) > RADIUS * 0.99):
            continue  # the floor cannot take even zero torque here
        result = allocator.allocate(C, d1, d0, F_tau, f0, lower, upper)
        tau = result.torques
        assert np.all(magnitudes(F_tau @ tau + f0) <= RADIUS * (1 + 1e-6))
        assert np.all(tau >= lower - 1e-9) and np.all(tau <= upper + 1e-9)
        assert 0.0 <= result.scale <= 1.0
        if result.scale < 1.0:
            scaled += 1
        reach = np.abs(C[:, list(healthy)]).sum(axis=1) * P.torque_limit_Nm
        hold = allocator.allocate(C, 0 * d1, d0, F_tau, f0, lower, upper).torques
        if np.abs((C @ hold - d0) / reach).max() < 1e-4:
            # The velocity terms alone can be compensated: then the command
            # is scaled, not clipped, the generalized force is the demand's
            # scaled part plus the velocity terms (to the solver's
            # tolerance, relative to what the wheels can give).
            error = (C @ tau - result.scale * d1 - d0) / reach
            assert np.abs(error).max() < 2e-3
    assert scaled > 10  # the property was exercised with infeasible demands


def largest_exact_scale(C, d1, d0, F_tau, f0, lower, upper, free):
    """The largest s in [0, 1] at which the minimum-norm torques that track
    s d1 + d0 exactly keep every limit, by bisection on the limits
    themselves (the limits hold on an interval of s: they are convex)."""

    def torques(s):
        tau = np.zeros(4)
        tau[list(free)] = np.linalg.pinv(C[:, list(free)]) @ (s * d1 + d0)
        return tau

    def fits(s):
        tau = torques(s)
        inside = np.all(tau >= lower - 1e-9) and np.all(tau <= upper + 1e-9)
        f = F_tau @ tau + f0
        box = np.abs(f[0::2]) <= RADIUS * math.sqrt(0.99) + 1e-9
        return inside and np.all(box) and np.all(np.abs(f[1::2]) <= RADIUS * 0.1)

    grid = [s for s in np.linspace(0.0, 1.0, 2001) if fits(s)]
    if not grid:
        return None
    lo, hi = grid[-1], min(1.0, grid[-1] + 1.0 / 2000)
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


@pytest.mark.parametrize("healthy", [(1, 2, 3), (0, 1, 3), (0, 2, 3)])
def test_a_large_demand_on_three_wheels_is_scaled_no_further_than_needed(rng, healthy):
    # Three wheels on three task rows: tracking the demand exactly leaves
    # one torque per scale, so the best answer is the largest scale whose
    # torques keep every limit. Large demands (a high velocity gain far from
    # its target velocity) at speed; OSQP alone stopped at a fraction of it.
    allocator = TractionAllocator(MODEL, MARGIN)
    checked = 0
    while checked < 40:
        v = rng.uniform(-1, 1, 3) * [0.6, 0.6, 1.0]
        a_star = rng.normal(size=3) * rng.choice([10.0, 30.0, 100.0])
        q_dot = MODEL.rolling_velocities(v)
        speeds = q_dot[3:7]
        e = np.zeros(4)
        e[list(healthy)] = 1.0
        lower, upper = e * MOTOR.lower(speeds), e * MOTOR.upper(speeds)
        F_tau, F_bias = MODEL.roll_force_map(0)
        f0 = F_bias @ MODEL.bias(q_dot, np.zeros(4))
        C, d1, d0 = MODEL.A_m, MODEL.M_m @ a_star, MODEL.reduced_bias(v)
        best = largest_exact_scale(C, d1, d0, F_tau, f0, lower, upper, healthy)
        if best is None or best >= 1.0:
            continue
        checked += 1
        result = allocator.allocate(C, d1, d0, F_tau, f0, lower, upper)
        assert result.scale >= best * (1 - 1e-4) - 1e-9, (result.scale, best)
        reach = np.abs(C[:, list(healthy)]).sum(axis=1) * P.torque_limit_Nm
        error = (C @ result.torques - result.scale * d1 - d0) / reach
        assert np.abs(error).max() < 2e-3


def test_a_feasible_demand_is_tracked_exactly_without_a_solve():
    allocator = TractionAllocator(MODEL, MARGIN)
    v = np.array([0.2, -0.1, 0.3])
    C = MODEL.A_m
    d1 = MODEL.M_m @ np.array([0.3, 0.2, -0.4])
    d0 = MODEL.reduced_bias(v)
    q_dot = MODEL.rolling_velocities(v)
    F_tau, F_bias = MODEL.roll_force_map(0)
    f0 = F_bias @ MODEL.bias(q_dot, np.zeros(4))
    speeds = q_dot[3:7]
    result = allocator.allocate(
        C, d1, d0, F_tau, f0, MOTOR.lower(speeds), MOTOR.upper(speeds)
    )
    assert not result.solved and result.scale == 1.0
    np.testing.assert_allclose(result.torques, np.linalg.pinv(C) @ (d1 + d0))


def aggressive_controller(**config):
    # The thesis's law with a large gradient gain asks for more than the
    # limits give.
    gains = GainSet(k=1.2, k_nf=20.0, K=400.0)
    config.setdefault("navigation", "thesis")
    return NavigationFunctionController(
        MODEL,
        WORKSPACE,
        GOAL,
        ControllerConfig(nominal=gains, one_fault=gains, two_faults=gains, **config),
    )


FAULT_CASES = (
    [((), None, ())]
    + [((i,), None, ()) for i in range(4)]
    + [((), np.array([0.5, 1, 1, 1]), ())]
    + [((), None, (i,)) for i in range(4)]
    + [(p, None, ()) for p in itertools.combinations(range(4), 2)]
)


@pytest.mark.parametrize("navigation", ["thesis", "certified"])
@pytest.mark.parametrize("faulty, effectiveness, locked", FAULT_CASES)
def test_controller_commands_stay_within_friction_and_motor(
    rng, faulty, effectiveness, locked, navigation
):
    ctrl = aggressive_controller(navigation=navigation)
    nf = ctrl.navigation_function(0)
    bits = lock_bits([1.0 if i in locked else 0.0 for i in range(4)])
    e = np.ones(4) if effectiveness is None else effectiveness
    checked = 0
    while checked < 25:
        pose = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi)])
        if not (nf.is_free(pose) and nf.clearance(pose) > 0.05):
            continue
        v = rng.normal(scale=0.4, size=3)
        if locked:
            N = MODEL.locked_velocity_basis(bits)
            v = N @ (N.T @ v)
        tau = ctrl.compute_torques(pose, v, faulty, effectiveness, locked)
        delivered = tau * e
        speeds = MODEL.rolling_velocities(v)[3:7]
        f = predicted_forces(delivered, v, bits)
        if np.any(magnitudes(predicted_forces(np.zeros(4), v, bits)) > RADIUS):
            continue
        checked += 1
        assert np.all(magnitudes(f) <= RADIUS * (1 + 1e-6))
        assert np.all(delivered <= MOTOR.upper(speeds) * e + 1e-9)
        assert np.all(delivered >= MOTOR.lower(speeds) * e - 1e-9)
        assert np.all(tau[list(faulty) + list(locked)] == 0)


def test_a_partial_wheel_is_commanded_1_over_e_of_its_share():
    # Near the goal the thesis's law's demand is feasible both ways.
    pose, v = np.array([-0.4, -1.4, -0.4]), np.array([0.05, 0.02, 0.01])
    ctrl = NavigationFunctionController(
        MODEL, WORKSPACE, GOAL, ControllerConfig(navigation="thesis")
    )
    healthy = ctrl.compute_torques(pose, v)
    weak = ctrl.compute_torques(pose, v, (), np.array([0.5, 1, 1, 1]))
    # The same generalized force: A_m (e * command) is unchanged.
    np.testing.assert_allclose(
        MODEL.A_m @ (weak * [0.5, 1, 1, 1]), MODEL.A_m @ healthy, atol=1e-9
    )
    assert abs(weak[0]) > abs(healthy[0])


@pytest.mark.parametrize("pair", [(0, 3), (1, 2)])
def test_a_diagonal_pair_at_the_goal_brakes_a_spin(pair):
    ctrl = NavigationFunctionController(
        MODEL, WORKSPACE, GOAL, ControllerConfig(), control_heading=False
    )
    for w in (0.5, -0.5):
        v = np.array([0.0, 0.0, w])
        tau = ctrl.compute_torques(np.array(GOAL), v, pair)
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        assert v_dot[2] * w < 0  # the yaw rate decays
        # No push at the goal: the force only balances the velocity terms.
        assert np.hypot(*v_dot[:2]) < 1e-6
