"""The stopping-distance safety filter (systems.control.safety_filter):
analytic facts and a straight drive at an obstacle in the roll-mode plant."""

import dataclasses
import math

import numpy as np
import pytest

from systems.control.navigation_controller import (
    ControllerConfig,
    NavigationFunctionController,
)
from systems.control.navigation_function import CircularObstacle, Workspace
from systems.control.safety_filter import SafetyFilterConfig
from systems.model.mecanum_model import ROLL, MecanumModel, lock_bits
from systems.model.parameters import YoubotParameters

#: The obstacle's edge is 1.3 m ahead of the start's centre; robot radius
#: 0.35 m, so 0.95 m of clearance at the start.
OBSTACLE = CircularObstacle((1.5, 0.0), 0.2)
START = (-0.0, 0.0, 0.0)
GOAL = (-3.0, 2.0, 0.0)  # behind the robot: the demand ignores the goal too

#: Fault beliefs (0-based faulty wheels, locked wheels) with every direction
#: brakeable: healthy, a lost wheel, a locked wheel, an adjacent pair.
BRAKEABLE = {
    "healthy": ((), ()),
    "lost_2": ((1,), ()),
    "locked_2": ((), (1,)),
    "adjacent_1_2": ((0, 1), ()),
}


def _controller(filtered=True, obstacles=(OBSTACLE,), **config):
    model = MecanumModel(YoubotParameters())
    workspace = Workspace(center=(0.0, 0.0), radius=5.0, obstacles=obstacles)
    cfg = dataclasses.replace(ControllerConfig(), safety_filter=filtered, **config)
    return model, NavigationFunctionController(model, workspace, GOAL, cfg)


def _drive_at(controller, model, faulty, locked, speed=0.8, duration=4.0):
    """Integrates the roll-mode plant (1 ms steps, the controller's 5 ms
    zero-order hold) under a demand that drives the centre of mass along
    world +x at `speed` (velocity gain 10 /s, heading held where it is
    controlled), through the controller's own traction allocation and
    safety filter. Returns (least clearance [m], final approach speed
    towards the obstacle [m/s], largest friction ratio, filter active
    share)."""
    setup = controller._setup(faulty, None, locked)
    mode = model.mode((ROLL,) * 4, lock_bits([i in locked for i in range(4)]))
    pose = np.array(START, dtype=float)
    q_dot = np.zeros(11)
    k = setup.T.shape[0]
    radius = model.params.robot_radius_m
    limit = model.params.mu_static * model.params.normal_force_N
    clearance, ratio, active, steps = math.inf, 0.0, 0, 0
    tau = np.zeros(4)
    dt, hold = 1e-3, 5
    for step in range(int(duration / dt)):
        v = q_dot[:3]
        if step % hold == 0:
            c, s = math.cos(pose[2]), math.sin(pose[2])
            desired = np.array([c * speed, -s * speed, 0.0])
            accel = 10.0 * (desired - v)
            if setup.on_lock is not None:
                accel = setup.on_lock @ accel[:2]
            demand = setup.demand_map @ np.concatenate(
                (accel, v, (v[2] * v[1], v[2] * v[0]))
            )
            ux, uy, w = v.tolist()
            tau = controller._traction_allocation(
                setup, demand[:k], demand[k:], pose, v.copy(), ux, uy, w
            )
            tau = tau * setup.e  # delivered (zero on the faulty wheels)
            active += controller._safety_sample[0] > 0.5
            steps += 1
        out = model.response(mode, q_dot, tau)
        forces = out[11:19].reshape(4, 2)
        ratio = max(ratio, float(np.hypot(forces[:, 0], forces[:, 1]).max() / limit))
        q_dot = q_dot + dt * out[:11]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + dt * np.array(
            [c * q_dot[0] - s * q_dot[1], s * q_dot[0] + c * q_dot[1], q_dot[2]]
        )
        gap = math.hypot(pose[0] - OBSTACLE.center[0], pose[1] - OBSTACLE.center[1])
        clearance = min(clearance, gap - OBSTACLE.radius - radius)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    towards = np.array(OBSTACLE.center) - pose[:2]
    towards /= np.linalg.norm(towards)
    world = np.array([c * q_dot[0] - s * q_dot[1], s * q_dot[0] + c * q_dot[1]])
    return clearance, float(world @ towards), ratio, active / steps


@pytest.mark.parametrize("belief", list(BRAKEABLE))
def test_straight_drive_at_an_obstacle_stops_before_contact(belief):
    faulty, locked = BRAKEABLE[belief]
    model, controller = _controller()
    clearance, speed, ratio, active = _drive_at(controller, model, faulty, locked)
    margin = controller._config.safety.margin_m
    assert clearance > 0.0
    # It stops at about the margin (the barrier's rest clearance), not far
    # short of it, no longer approaching (it stops, or with a locked wheel
    # pivots past), within the friction limit (no slip: roll mode holds).
    assert clearance > 0.5 * margin
    assert clearance < margin + 0.25
    assert speed < 0.02
    assert ratio < 1.0
    assert active > 0.0
    # Without the filter the same drive collides.
    model, unfiltered = _controller(filtered=False)
    assert _drive_at(unfiltered, model, faulty, locked)[0] < 0.0


def test_deceleration_table_healthy_forward_is_the_friction_bound():
    # Braking along the body x axis, all four wheels at the friction box's
    # axis limit (at mu_static_min) along their rollers, 45 degrees off x:
    # 4 R cos(beta) (mu_min / mu) / sqrt(2) / (M_T mass_factor_max).
    model, controller = _controller()
    setup = controller._setup((), None, ())
    table = controller._safety.deceleration_table(setup.bits, setup.upper)
    cfg = SafetyFilterConfig()
    p = model.params
    expected = (
        4
        * controller.allocator.axis_limit
        * (cfg.mu_static_min / p.mu_static)
        / math.sqrt(2)
        / (p.total_mass_kg * cfg.mass_factor_max)
    )
    np.testing.assert_allclose(table[0], expected, rtol=0.01)
    assert table[0] <= expected * (1 + 1e-9)


def test_diagonal_pair_has_an_unbrakeable_direction():
    # Wheels 1 and 4 lost: 2 and 3 push along one body direction only; across
    # it the table falls to the documented floor.
    model, controller = _controller()
    setup = controller._setup((0, 3), None, ())
    table = controller._safety.deceleration_table(setup.bits, setup.upper)
    assert min(table) == SafetyFilterConfig().min_deceleration_mps2


def test_filter_is_inactive_far_from_obstacles_and_the_fast_path_stays():
    # Far from every barrier the torques are the unfiltered allocation's,
    # to the bit, whether the limits make it solve its program (a velocity
    # far from the demand) or not (at rest near the goal: the fast path).
    _, filtered = _controller()
    _, unfiltered = _controller(filtered=False)
    fast = 0
    for pose, velocity in (
        ((-2.0, -1.0, 0.3), (0.3, 0.1, 0.05)),
        ((-2.98, 2.0, 0.0), (0.01, 0.0, 0.0)),
    ):
        for faulty, locked in BRAKEABLE.values():
            before = filtered.allocator.num_solves, unfiltered.allocator.num_solves
            a = filtered.compute_torques(pose, velocity, faulty, None, locked)
            b = unfiltered.compute_torques(pose, velocity, faulty, None, locked)
            np.testing.assert_array_equal(a, b)
            assert filtered._safety_sample[0] == 0.0
            assert filtered._safety_sample[1] > 1.0
            solved = filtered.allocator.num_solves - before[0]
            assert solved == unfiltered.allocator.num_solves - before[1]
            fast += solved == 0
    assert fast > 0
    assert filtered.allocator.num_solves == unfiltered.allocator.num_solves


@pytest.mark.parametrize(
    "belief", [*BRAKEABLE.values(), ((0,), ()), ((), (3,)), ((2, 3), ()), ((0, 2), ())]
)
def test_program_stays_feasible_near_an_obstacle(belief):
    # Heading at the obstacle at 0.6 m/s, 0.15 m of clearance: the stopping
    # distance needs braking now; the allocation meets every barrier row.
    faulty, locked = belief
    model, controller = _controller()
    setup = controller._setup(faulty, None, locked)
    velocity = np.array([0.6, 0.0, 0.0])
    if setup.on_lock is not None:
        velocity = setup.on_lock @ velocity[:2]
    pose = np.array([0.8, 0.0, 0.0])
    safety = controller._safety
    rows = safety.barriers(
        safety.deceleration_table(setup.bits, setup.upper), pose, velocity
    )
    assert rows.U is not None and rows.h_min < 0.2
    k = setup.T.shape[0]
    accel = np.zeros(3)
    demand = setup.demand_map @ np.concatenate(
        (accel, velocity, (velocity[2] * velocity[1], velocity[2] * velocity[0]))
    )
    ux, uy, w = velocity.tolist()
    tau = controller._traction_allocation(
        setup, demand[:k], demand[k:], pose, velocity, ux, uy, w
    )
    assert np.isfinite(tau).all()
    assert controller._safety_sample[0] == 1.0
    # The delivered force brakes: its component along the approach is < 0.
    F_tau, _ = model.roll_force_map(setup.bits)
    force = model.A.T[:2] @ (F_tau @ (tau * setup.e))
    assert force[0] < 0.0


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="controller.safety.margin_m"):
        dataclasses.replace(
            ControllerConfig(), safety=SafetyFilterConfig(margin_m=-1.0)
        ).validate()
    with pytest.raises(ValueError, match="controller.safety_filter"):
        dataclasses.replace(ControllerConfig(), safety_filter="yes").validate()


@pytest.mark.parametrize("pair", [(0, 3), (1, 2)])
def test_diagonal_pair_falls_back_to_the_least_violation(pair):
    # A diagonal pair heading across its push direction cannot brake along
    # the approach: the program's slack gives the least violation, within
    # the torque and friction limits (the documented fallback).
    model, controller = _controller()
    setup = controller._setup(pair, None, ())
    d = controller._push_direction(setup.healthy)
    across = np.array([-d[1], d[0]])
    theta = -math.atan2(across[1], across[0])  # body `across` along world +x
    pose = np.array([0.8, 0.0, theta])
    velocity = np.array([0.6 * across[0], 0.6 * across[1], 0.0])
    k = setup.T.shape[0]
    demand = setup.demand_map @ np.concatenate((np.zeros(3), velocity, (0.0, 0.0)))
    tau = controller._traction_allocation(
        setup, demand[:k], demand[k:], pose, velocity, *velocity.tolist()
    )
    assert np.isfinite(tau).all()
    assert np.all(np.abs(tau) <= model.params.torque_limit_Nm + 1e-9)
    assert controller._safety_sample[0] == 1.0
