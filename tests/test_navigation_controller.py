"""The controller's law against its Lyapunov identity and the allocation."""

import itertools
import math

import numpy as np
import pytest

from systems.control.navigation_controller import (
    ControllerConfig,
    GainSet,
    NavigationFunctionController,
)
from systems.control.navigation_function import CircularObstacle, Workspace
from systems.model.angles import wrap_angle
from systems.model.mecanum_model import MecanumModel
from systems.model.parameters import YoubotParameters

WORKSPACE = Workspace(
    (0.0, 0.0),
    2.5,
    (CircularObstacle((-0.6, 1.2), 0.1), CircularObstacle((0.4, 0.1), 0.2)),
)
GOAL = (-0.5, -1.5, -math.pi / 6)
# A large torque limit keeps the law unsaturated for the identities.
MODEL = MecanumModel(YoubotParameters(torque_limit_Nm=1e6))


def controller(config=None, **kwargs):
    # No speed limits, the thesis's allocation and navigation law: the
    # identities below are those of the thesis's law.
    config = config or ControllerConfig(navigation="thesis")
    config.max_speed_mps = config.two_fault_max_speed_mps = 1e9
    config.max_wheel_speed_fraction = 1e9
    config.allocation = "thesis"
    return NavigationFunctionController(MODEL, WORKSPACE, GOAL, config, **kwargs)


def random_states(rng, nf, n=20):
    while n:
        pose = np.array(
            [rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi)]
        )
        if nf.is_free(pose) and nf.clearance(pose) > 0.05:
            n -= 1
            yield pose, rng.normal(scale=0.3, size=3)


def J_I(theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def desired_velocity(nf, gains, pose, v, h=1e-6):
    """u_d = -k_NF J_I^T grad phi and, independently of the controller, its
    rate along the motion by central differences."""
    q_dot = J_I(pose[2]) @ v

    def u_d_at(s):
        q = pose + s * q_dot
        return -gains.k_nf * J_I(q[2]).T @ nf.gradient(q)

    return u_d_at(0.0), (u_d_at(h) - u_d_at(-h)) / (2 * h)


@pytest.mark.parametrize("faulty", [(), (0,), (1,), (2,), (3,)])
def test_lyapunov_derivative_in_roll_mode(rng, faulty):
    # L = phi + |V - u_d|^2 / 2 must decrease as
    # -k_NF |J_I^T grad phi|^2 - K |e_v|^2 (roll mode, no saturation).
    ctrl = controller()
    gains = ControllerConfig().nominal if not faulty else ControllerConfig().one_fault
    nf = ctrl.navigation_function(len(faulty))
    for pose, v in random_states(rng, nf):
        tau = ctrl.compute_torques(pose, v, faulty)
        assert np.all(tau[list(faulty)] == 0)
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        grad = nf.gradient(pose)
        u_d, u_d_dot = desired_velocity(nf, gains, pose, v)
        q_dot = J_I(pose[2]) @ v
        e = v - u_d
        L_dot = grad @ q_dot + e @ (v_dot - u_d_dot)
        expected = -gains.k_nf * np.sum((J_I(pose[2]).T @ grad) ** 2) - gains.K * e @ e
        assert L_dot == pytest.approx(expected, rel=1e-5, abs=1e-9)


@pytest.mark.parametrize(
    "pair",
    [p for p in itertools.combinations(range(4), 2) if p not in ((0, 3), (1, 2))],
)
def test_adjacent_pairs_track_the_position_acceleration(rng, pair):
    gains = GainSet(2.0, 2.0, 10.0)
    ctrl = controller(
        config=ControllerConfig(two_faults=gains, navigation="thesis"),
        control_heading=False,
    )
    nf = ctrl.navigation_function(2)
    for pose, v in random_states(rng, nf, 10):
        tau = ctrl.compute_torques(pose, v, pair)
        assert np.all(tau[list(pair)] == 0)
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        assert nf.gradient(pose)[2] == 0.0  # position only
        u_d, u_d_dot = desired_velocity(nf, gains, pose, v)
        wanted = u_d_dot + u_d / gains.k_nf - gains.K * (v - u_d)
        np.testing.assert_allclose(v_dot[:2], wanted[:2], rtol=1e-5, atol=1e-8)


@pytest.mark.parametrize("pair", [(0, 3), (1, 2)])
def test_diagonal_pairs_push_along_one_body_direction(rng, pair):
    ctrl = controller(control_heading=False)
    nf = ctrl.navigation_function(2)
    healthy = [i for i in range(4) if i not in pair]
    d = MODEL.A_m[:2, healthy[0]]
    for pose, v in random_states(rng, nf, 10):
        tau = ctrl.compute_torques(pose, v, pair)
        force = MODEL.A_m[:2] @ tau
        # the planar force is parallel to the wheels' common push direction
        assert abs(force[0] * d[1] - force[1] * d[0]) < 1e-9 * (1 + np.abs(force).max())


def test_saturation_scales_the_whole_command():
    params = YoubotParameters()
    ctrl = NavigationFunctionController(
        MecanumModel(params),
        WORKSPACE,
        GOAL,
        ControllerConfig(
            max_speed_mps=1e9,
            max_wheel_speed_fraction=1e9,
            allocation="thesis",
            navigation="thesis",
        ),
    )
    unsaturated = controller().compute_torques(
        np.array([1.5, 0.5, 0.3]), np.array([2.0, -1.0, 0.5])
    )
    tau = ctrl.compute_torques(np.array([1.5, 0.5, 0.3]), np.array([2.0, -1.0, 0.5]))
    assert np.abs(unsaturated).max() > params.torque_limit_Nm
    assert np.abs(tau).max() == pytest.approx(params.torque_limit_Nm)
    np.testing.assert_allclose(
        tau / np.linalg.norm(tau), unsaturated / np.linalg.norm(unsaturated)
    )


def _desired_velocity_of(ctrl, pose):
    """The u_d that `ctrl` tracks at `pose`, read back from its torques at
    rest: with the thesis's allocation on four healthy wheels (A_m A_m^+ =
    I, unsaturated) the roll-mode acceleration of the torques is the law's
    V_dot* = u_d_dot + descent - K (V - u_d); at V = 0, u_d_dot = 0 (it is
    linear in q_dot) and so u_d = (V_dot* - descent) / K."""
    nf = ctrl.navigation_function(0)
    gains = ControllerConfig().nominal
    descent = -J_I(pose[2]).T @ nf.gradient(pose)
    tau = ctrl.compute_torques(pose, np.zeros(3))
    accel = MODEL.roll_mode_acceleration(np.zeros(3), tau)
    return (accel - descent) / gains.K, gains.k_nf * descent


def _capped(**caps):
    config = ControllerConfig(
        max_speed_mps=1e9,
        max_wheel_speed_fraction=1e9,
        allocation="thesis",
        navigation="thesis",
    )
    for name, value in caps.items():
        setattr(config, name, value)
    return NavigationFunctionController(MODEL, WORKSPACE, GOAL, config)


def test_speed_limit_caps_the_desired_velocity():
    pose = np.array([1.0, -1.0, 0.0])  # steep part of phi
    u_d, u_raw = _desired_velocity_of(_capped(), pose)
    np.testing.assert_allclose(u_d, u_raw, rtol=1e-9)  # no cap: the law's u_d
    assert np.hypot(*u_raw[:2]) > 0.3
    u_d, _ = _desired_velocity_of(_capped(max_speed_mps=0.3), pose)
    # Scaled as a whole (heading rate included) to 0.3 m/s.
    assert np.hypot(*u_d[:2]) == pytest.approx(0.3, rel=1e-9)
    np.testing.assert_allclose(u_d, u_raw * 0.3 / np.hypot(*u_raw[:2]), rtol=1e-9)
    # Below the limit it is left alone.
    u_d, _ = _desired_velocity_of(_capped(max_speed_mps=2.0), pose)
    assert np.hypot(*u_raw[:2]) < 2.0
    np.testing.assert_allclose(u_d, u_raw, rtol=1e-9)


def test_wheel_speed_cap_caps_the_fastest_wheel_of_the_desired_velocity():
    pose = np.array([1.0, -1.0, 0.0])
    _, u_raw = _desired_velocity_of(_capped(), pose)
    no_load = YoubotParameters().motor_no_load_speed_radps
    wheels = MODEL.H @ u_raw / YoubotParameters().wheel_radius_m
    fraction = 0.5 * np.abs(wheels).max() / no_load  # half of what u_raw asks
    u_d, _ = _desired_velocity_of(_capped(max_wheel_speed_fraction=fraction), pose)
    # u_d scaled down until the fastest wheel turns at the cap exactly.
    fastest = np.abs(MODEL.H @ u_d / YoubotParameters().wheel_radius_m).max()
    assert fastest == pytest.approx(fraction * no_load, rel=1e-9)
    np.testing.assert_allclose(u_d, 0.5 * u_raw, rtol=1e-9)


def test_bad_gains_and_start_are_clear_errors():
    with pytest.raises(ValueError, match="controller.one_fault.K"):
        controller(config=ControllerConfig(one_fault=GainSet(1.2, 9.0, -1.0)))
    with pytest.raises(ValueError, match="obstacle"):
        controller().check_start((0.4, 0.2, 0.0))


# ----------------------------------------------------------- certified law
def certified(config=None, workspace=WORKSPACE, goal=GOAL, brake=False, **kwargs):
    """The certified law, uncapped (and without the approach brake unless
    `brake`), with the thesis's allocation."""
    config = config or ControllerConfig()
    config.navigation = "certified"
    config.max_speed_mps = 1e9
    config.max_wheel_speed_fraction = 1e9
    if not brake:
        config.approach_deceleration_mps2 = 0.0
        config.approach_coast_time_s = 0.0
    config.allocation = "thesis"
    return NavigationFunctionController(MODEL, workspace, goal, config, **kwargs)


def certified_velocity(nf, rate, pose, v, h=1e-6):
    """u_d = -(rate / 2) J_I^T (gamma_d / k) grad psi, grad psi by central
    differences of psi (independent of descent_terms), and its rate along
    the motion by central differences of that."""
    q_dot = J_I(pose[2]) @ v

    def u_d_at(s):
        q = pose + s * q_dot
        grad_psi = np.array(
            [(nf.psi(q + d) - nf.psi(q - d)) / (2 * h) for d in h * np.eye(3)]
        )
        gamma = (q[0] - nf.goal[0]) ** 2 + (q[1] - nf.goal[1]) ** 2
        gamma += nf.heading_weight * wrap_angle(q[2] - nf.goal[2]) ** 2
        return -0.5 * rate * J_I(q[2]).T @ (gamma / nf.k * grad_psi)

    return u_d_at(0.0), (u_d_at(1e-4) - u_d_at(-1e-4)) / 2e-4


@pytest.mark.parametrize("faulty", [(), (0,), (2,)])
def test_certified_lyapunov_derivative_in_roll_mode(rng, faulty):
    # L = phi + |V - u_d|^2 / 2 decreases as -(rate/2) c |w|^2 - K |e_v|^2,
    # with grad phi = c w (module docstring).
    config = ControllerConfig(saddle_speed_mps=0.0)
    ctrl = certified(config)
    gains = config.nominal if not faulty else config.one_fault
    nf = ctrl.navigation_function(len(faulty))
    assert nf.k == ctrl.navigation_function(0).k  # one k for every fault state
    for pose, v in random_states(rng, nf):
        tau = ctrl.compute_torques(pose, v, faulty)
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        grad = nf.gradient(pose)
        u_d, u_d_dot = certified_velocity(nf, config.arrival_rate_per_s, pose, v)
        e = v - u_d
        L_dot = grad @ (J_I(pose[2]) @ v) + e @ (v_dot - u_d_dot)
        t = nf.descent_terms(pose)
        w = np.array(t[1:4])
        expected = -0.5 * config.arrival_rate_per_s * t[0] * w @ w - gains.K * e @ e
        assert L_dot == pytest.approx(expected, rel=1e-4, abs=1e-7)


def coast_clearance(nf, p, step):
    """The least clearance along the segment from p to p + step (world
    frame), sampled finely."""
    return min(nf.clearance(p + f * step) for f in np.linspace(0.0, 1.0, 401))


def approach_scale(ctrl, q, u_d):
    """The approach brake's s for the demand u_d (body frame) at q, from the
    world's geometry: the largest s <= 1 with s n_j . v_d <= sqrt(2 a d_j)
    for every obstacle and the wall, and whose coast segment, from q along
    s T v_d, stays in the free space (found by bisection on sampled
    clearances)."""
    a = ctrl._config.approach_deceleration_mps2
    T = ctrl._config.approach_coast_time_s
    nf = ctrl.navigation_function(0)
    ws, rr = nf.workspace, nf.robot_radius
    v_d = (J_I(q[2]) @ u_d)[:2]
    p = np.asarray(q[:2])
    barriers = [(np.subtract(ob.center, p), ob.radius + rr) for ob in ws.obstacles]
    scale = 1.0
    for towards, radius in barriers:
        dist = np.linalg.norm(towards)
        rho = towards @ v_d / dist
        if rho > 0:
            scale = min(scale, math.sqrt(2 * a * (dist - radius)) / rho)
    outwards = p - np.asarray(ws.center)
    dist = np.linalg.norm(outwards)
    rho = outwards @ v_d / dist
    if rho > 0:
        scale = min(scale, math.sqrt(2 * a * (ws.radius - rr - dist)) / rho)
    if T > 0 and coast_clearance(nf, p, scale * T * v_d) < 0:
        low, high = 0.0, scale
        for _ in range(40):
            mid = 0.5 * (low + high)
            low, high = (
                (mid, high)
                if coast_clearance(nf, p, mid * T * v_d) >= 0
                else (low, mid)
            )
        scale = low
    return scale


def braked(u_d, s):
    """The brake scales u_d's translation, not its turn."""
    return np.array((s * u_d[0], s * u_d[1], u_d[2]))


@pytest.mark.parametrize("faulty", [(), (0,)])
def test_certified_lyapunov_derivative_with_the_approach_brake(rng, faulty):
    # The brake scales u_d's translation by s(q) in (0, 1] (u_d_dot
    # consistently): L_dot = -(rate/2) c (s |w_xy|^2 + w_theta^2) - K |e_v|^2.
    # u_d and its rate come from psi by finite differences and s from the
    # world's geometry, not from the controller.
    config = ControllerConfig(saddle_speed_mps=0.0)
    ctrl = certified(config, brake=True)
    gains = config.nominal if not faulty else config.one_fault
    nf = ctrl.navigation_function(len(faulty))
    rate = config.arrival_rate_per_s
    scaled = 0
    for pose, v in random_states(rng, nf, n=40):
        q_dot = J_I(pose[2]) @ v

        def braked_u_d(h, pose=pose, q_dot=q_dot):
            q = pose + h * q_dot
            u = certified_velocity(nf, rate, q, np.zeros(3))[0]
            return braked(u, approach_scale(ctrl, q, u))

        s = approach_scale(ctrl, pose, certified_velocity(nf, rate, pose, v)[0])
        scaled += s < 1.0
        u_d = braked_u_d(0.0)
        u_d_dot = (braked_u_d(1e-5) - braked_u_d(-1e-5)) / 2e-5
        tau = ctrl.compute_torques(pose, v, faulty)
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        e = v - u_d
        L_dot = nf.gradient(pose) @ q_dot + e @ (v_dot - u_d_dot)
        t = nf.descent_terms(pose)
        w = np.array(t[1:4])
        expected = (
            -0.5 * rate * t[0] * (s * w[:2] @ w[:2] + w[2] ** 2) - gains.K * e @ e
        )
        assert L_dot == pytest.approx(expected, rel=1e-4, abs=1e-6)
    assert scaled >= 10  # the brake acts on many of these states


def test_the_coast_of_the_braked_demand_stays_in_the_free_space(rng):
    # Wherever the brake acts, the straight coast of T times the demand's
    # translation keeps a clearance >= 0 (and a faster one would not, where
    # the coast is what binds), read from the controller's own demand.
    config = ControllerConfig(saddle_speed_mps=0.0, approach_deceleration_mps2=0.0)
    ctrl = certified(config, brake=True)
    nf = ctrl.navigation_function(0)
    T = config.approach_coast_time_s
    assert T > 0
    binding = 0
    for pose, v in random_states(rng, nf, n=60):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rate = 0.5 * config.arrival_rate_per_s
        u_d = np.array(ctrl._certified_demand(nf, rate, pose, c, s, *v)[3:6])
        step = T * (J_I(pose[2]) @ u_d)[:2]
        assert coast_clearance(nf, pose[:2], step) >= -1e-9
        free = certified_velocity(nf, config.arrival_rate_per_s, pose, v)[0]
        if np.linalg.norm(u_d[:2]) < 0.999 * np.linalg.norm(free[:2]):
            binding += 1
            assert coast_clearance(nf, pose[:2], 1.01 * step) < 0
    assert binding >= 10


def test_outside_the_free_space_the_controller_brakes():
    # In a collision phi is undefined; the command brakes the robot's
    # velocity (every fault state's loop to rest), it does not coast.
    model = MecanumModel(YoubotParameters())
    ctrl = NavigationFunctionController(model, WORKSPACE, GOAL, ControllerConfig())
    inside = (0.4, 0.1 + 0.2 + 0.1, 0.3)  # 0.25 m into the inflated obstacle
    assert ctrl.navigation_function(0).clearance(inside) < 0
    for faulty in ((), (0,), (0, 1), (0, 3)):
        v = np.array((0.3, -0.2, 0.1))
        tau = ctrl.compute_torques(inside, v, faulty)
        assert np.all(np.isfinite(tau)) and np.abs(tau).max() > 0
        v_dot = model.roll_mode_acceleration(v, tau * (np.isin(range(4), faulty) == 0))
        assert v_dot[:2] @ v[:2] < 0  # the translation slows


# A gate of two obstacles and one below it (the arrival study's layout 6):
# from this start the robot leaves the gate heading straight at the lower
# obstacle, and with the certified k (24) the field turns away from it only
# within 3 cm of it.
GATE_WORLD = Workspace(
    (0.0, 0.0),
    2.5,
    (
        CircularObstacle((-0.65, 0.6), 0.3),
        CircularObstacle((0.7, 0.6), 0.3),
        CircularObstacle((0.0, -1.0), 0.35),
    ),
)
GATE_START = (-0.656, 1.998, -0.471)
GATE_GOAL = (0.259, -1.836, -0.450)


def test_the_approach_brake_stops_a_head_on_approach_in_time():
    # Scenario 1's robot (its torque limit, the default speed caps and the
    # traction allocation) in the reduced roll-mode dynamics.
    model = MecanumModel(YoubotParameters())
    for brake, collides in ((0.0, True), (1.0, False)):
        config = ControllerConfig(
            navigation="certified",
            approach_deceleration_mps2=brake,
            approach_coast_time_s=0.0,
        )
        ctrl = NavigationFunctionController(model, GATE_WORLD, GATE_GOAL, config)
        nf = ctrl.navigation_function(0)
        assert nf.k > 12
        poses, _ = roll_mode_run(ctrl, GATE_START, 12.0)
        clearance = min(nf.clearance(q) for q in poses)
        if collides:
            # At the speed limit the robot cannot brake within 3 cm (it
            # brakes once inside, where phi is undefined).
            assert clearance < -0.02
        else:
            assert clearance > 0.0
            assert np.hypot(*(poses[-1, :2] - GATE_GOAL[:2])) < 0.02


def roll_mode_run(
    ctrl, pose, duration_s, faulty=(), *, velocity=(0, 0, 0), locked=(), lost=()
):
    """The reduced roll-mode dynamics under the controller's zero-order-held
    torques (RK4, 4 steps per period), believing `faulty` and `locked`, from
    the body velocity `velocity`, the wheels `lost` delivering nothing:
    poses and body velocities per period."""
    dt = ctrl._config.period_s / 4
    pose, v = np.array(pose, dtype=float), np.array(velocity, dtype=float)
    delivered = np.isin(range(4), lost) == 0
    poses, velocities = [pose.copy()], [v.copy()]

    def f(x, tau):
        return np.concatenate(
            (J_I(x[2]) @ x[3:], MODEL.roll_mode_acceleration(x[3:], tau))
        )

    for _ in range(round(duration_s / ctrl._config.period_s)):
        tau = ctrl.compute_torques(pose, v, faulty, None, locked) * delivered
        x = np.concatenate((pose, v))
        for _ in range(4):
            k1 = f(x, tau)
            k2 = f(x + dt / 2 * k1, tau)
            k3 = f(x + dt / 2 * k2, tau)
            k4 = f(x + dt * k3, tau)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        pose, v = x[:3], x[3:]
        poses.append(pose.copy())
        velocities.append(v.copy())
    return np.array(poses), np.array(velocities)


def test_certified_lyapunov_function_does_not_increase_along_a_run():
    config = ControllerConfig(saddle_speed_mps=0.0)
    ctrl = certified(config)
    nf = ctrl.navigation_function(0)
    poses, velocities = roll_mode_run(ctrl, (0.5, 1.0, 0.0), 12.0)
    rate = config.arrival_rate_per_s
    L = []
    for q, v in zip(poses, velocities, strict=True):
        t = nf.descent_terms(q)
        c, s = math.cos(q[2]), math.sin(q[2])
        u_d = -0.5 * rate * np.array((c * t[1] + s * t[2], -s * t[1] + c * t[2], t[3]))
        L.append(nf.value(q) + 0.5 * np.sum((v - u_d) ** 2))
    L = np.array(L)
    # Non-increasing up to the zero-order hold's O(period^2) per step.
    assert np.diff(L).max() <= 1e-6 * L[0]
    assert L[-1] < 1e-3 * L[0]
    assert np.hypot(*(poses[-1, :2] - GOAL[:2])) < 0.02
    assert all(nf.clearance(q) > 0 for q in poses)


# One obstacle between the goal and a start on the line through both and the
# wall's centre: by symmetry the descent flow from the start runs into the
# saddle of psi behind the obstacle.
SADDLE_WORLD = Workspace((0.0, 0.0), 2.5, (CircularObstacle((0.0, 0.0), 0.3),))
SADDLE_GOAL = (1.5, 0.0, 0.0)
SADDLE_START = (-1.6, 0.0, 0.0)


def test_a_start_on_the_saddle_line_leaves_the_saddle():
    stuck = certified(
        ControllerConfig(saddle_speed_mps=0.0),
        workspace=SADDLE_WORLD,
        goal=SADDLE_GOAL,
    )
    poses, _ = roll_mode_run(stuck, SADDLE_START, 15.0)
    # Without the push the robot stays on the axis (but for rounding in the
    # allocation) and stops at the saddle: a critical point of psi (w = 0)
    # with a negative curvature across.
    assert np.abs(poses[:, 1]).max() < 1e-3
    nf = stuck.navigation_function(0)
    t = nf.descent_terms(poses[-1])
    assert np.hypot(t[1], t[2]) < 1e-3
    assert t[8] < 0.0  # d w_y / d y
    assert np.hypot(*(poses[-1, :2] - SADDLE_GOAL[:2])) > 1.5

    ctrl = certified(workspace=SADDLE_WORLD, goal=SADDLE_GOAL)
    poses, _ = roll_mode_run(ctrl, SADDLE_START, 25.0)
    assert np.hypot(*(poses[-1, :2] - SADDLE_GOAL[:2])) < 0.02
    assert all(nf.clearance(q) > 0 for q in poses)


def test_the_saddle_push_never_opposes_the_descent(rng):
    ctrl = certified(workspace=SADDLE_WORLD, goal=SADDLE_GOAL)
    for _ in range(200):
        w0, w1 = rng.normal(scale=0.05, size=2)
        a, b, d = rng.normal(size=3)
        push = ctrl._saddle_push(w0, w1, a, b, d, w0 * w0 + w1 * w1)
        lam = np.linalg.eigvalsh([[a, b], [b, d]]).min()
        if lam >= 0:
            assert push is None
            continue
        if push is None:
            continue
        assert w0 * push[0] + w1 * push[1] <= 0.0
        # Along the negative eigen-direction.
        p = np.array(push)
        M = np.array([[a, b], [b, d]])
        np.testing.assert_allclose(M @ p, lam * p, atol=1e-9)


def test_bad_navigation_is_a_clear_error():
    with pytest.raises(ValueError, match="controller.navigation"):
        controller(config=ControllerConfig(navigation="rk"))
    with pytest.raises(ValueError, match="controller.arrival_rate_per_s"):
        controller(config=ControllerConfig(arrival_rate_per_s=0.0))
    with pytest.raises(ValueError, match="controller.saddle_speed_mps"):
        controller(config=ControllerConfig(saddle_speed_mps=-1.0))
    with pytest.raises(ValueError, match="controller.approach_deceleration_mps2"):
        controller(config=ControllerConfig(approach_deceleration_mps2=-1.0))


@pytest.mark.parametrize("faulty, locked", [((0, 1, 2), ()), ((1,), (0,))])
def test_a_belief_without_two_degrees_of_freedom_brakes_to_rest(rng, faulty, locked):
    # Nothing is left to navigate with; the wheels believed healthy brake
    # the body (their generalized force does negative work on the motion)
    # instead of letting it coast on, and ask nothing of a body at rest.
    model = MecanumModel(YoubotParameters())
    ctrl = NavigationFunctionController(model, WORKSPACE, GOAL, ControllerConfig())
    healthy = np.isin(range(4), faulty + locked) == 0
    pose = (-1.0, -0.5, 0.4)
    assert not np.any(ctrl.compute_torques(pose, np.zeros(3), faulty, None, locked))
    for _ in range(20):
        v = rng.uniform(-0.5, 0.5, 3)
        tau = ctrl.compute_torques(pose, v, faulty, None, locked)
        assert np.all(tau[~healthy] == 0.0)
        assert v @ (model.A_m @ tau) < 0.0


@pytest.mark.parametrize("pair", [(0, 3), (1, 2)])
def test_a_diagonal_pair_believed_locked_but_lost_comes_to_rest(pair):
    # Believed locked, the pair leaves one degree of freedom; if it is in
    # fact lost the robot coasts, and the two wheels left can brake the
    # motion across their push axis only by turning the axis onto it: they
    # steer it to rest, at least twice as fast as the axle damping alone
    # (0.4 m/s -> 0.056 m/s in 3.5 s) would.
    model = MecanumModel(YoubotParameters())
    ctrl = NavigationFunctionController(model, WORKSPACE, GOAL, ControllerConfig())
    healthy = [i for i in range(4) if i not in pair]
    d = model.A_m[:2, healthy[0]] / np.linalg.norm(model.A_m[:2, healthy[0]])
    across = 0.4 * np.array((-d[1], d[0], 0.0))  # the pair cannot push along it
    start = (-1.2, -0.4, 0.3)
    poses, velocities = roll_mode_run(
        ctrl, start, 3.5, pair, velocity=across, locked=pair, lost=pair
    )
    speeds = np.hypot(velocities[:, 0], velocities[:, 1])
    _, coasting = roll_mode_run(ctrl, start, 3.5, velocity=across, lost=range(4))
    assert speeds[-1] < 0.5 * np.hypot(*coasting[-1, :2])
    nf = ctrl.navigation_function(2)
    assert all(nf.clearance(q) > 0 for q in poses)


@pytest.mark.parametrize("pair", [(0, 3), (1, 2)])
def test_the_diagonal_pairs_push_keeps_the_coast_barriers(rng, pair):
    # For each obstacle and the wall, h = d - T max(v_n, 0) (d the clearance,
    # v_n the approach speed) and the delivered push p (d . M_m v_dot / d .
    # M_m d for the task rows (d, yaw)) must give dv_n/dt = g p + drift <=
    # (h / T - v_n) / T, g = n . axis, the drift from the turn and from n's
    # rotation: computed here from the geometry and the roll-mode
    # acceleration of the commanded torques. Where some push keeps every row
    # and the nearest such push to the steering's own brakes the robot (or
    # the robot is slower than two_fault_max_speed_mps), the push is
    # that one: it keeps every row, and it is the steering's own wherever
    # that keeps them. Elsewhere it is the steering's own scaled by the
    # largest share in [0, 1] that keeps every row its push drives closer
    # (g p > 0), or 0.
    ctrl = certified(ControllerConfig(), brake=True)
    unclipped = certified(ControllerConfig(), brake=True)
    unclipped._coast_barrier_push = lambda rows, axis, push, *_: push
    nf = ctrl.navigation_function(2)
    T = ctrl._config.approach_coast_time_s
    free_speed = ctrl._config.two_fault_max_speed_mps
    healthy = [i for i in range(4) if i not in pair]
    d = MODEL.A_m[:2, healthy[0]] / np.linalg.norm(MODEL.A_m[:2, healthy[0]])
    m_d = d @ MODEL.M_m[:2, :2] @ d
    ws, rr = nf.workspace, nf.robot_radius
    discs = [(np.asarray(ob.center), ob.radius + rr, 1.0) for ob in ws.obstacles]
    discs.append((np.asarray(ws.center), ws.radius - rr, -1.0))

    def push_of(pose, v, tau):
        v_dot = MODEL.roll_mode_acceleration(v, tau)
        return d @ (MODEL.M_m[:2, :2] @ v_dot[:2]) / m_d

    def rows(pose, v):
        """(g, bound - drift) of each barrier."""
        v_w, axis, w = J_I(pose[2])[:2, :2] @ v[:2], J_I(pose[2])[:2, :2] @ d, v[2]
        out = []
        for center, radius, sign in discs:
            q = np.asarray(pose[:2]) - center
            rho = np.linalg.norm(q)
            n = -sign * q / rho
            v_n = n @ v_w
            h = sign * (rho - radius) - T * max(v_n, 0.0)
            drift = w * (n @ (-v_w[1], v_w[0])) - sign * (v_w @ v_w - v_n**2) / rho
            out.append((n @ axis, (h / T - v_n) / T - drift))
        return out, axis @ v_w, np.linalg.norm(v_w)

    cut = stopped = turned = braked = 0
    for pose, v in random_states(rng, nf, n=300):
        push = push_of(pose, v, ctrl.compute_torques(pose, v, pair))
        free = push_of(pose, v, unclipped.compute_torques(pose, v, pair))
        barriers, along, speed = rows(pose, v)
        # The pushes that keep every row: an interval [low, high].
        low = max((b / g for g, b in barriers if g < 0), default=-np.inf)
        high = min((b / g for g, b in barriers if g > 0), default=np.inf)
        if low <= high and all(b >= 0 for g, b in barriers if g == 0):
            nearest = min(max(free, low), high)
            if nearest * along <= max(free * along, 0.0) or speed < free_speed:
                assert push == pytest.approx(nearest, rel=1e-6, abs=1e-9)
                assert all(g * push <= b + 1e-9 for g, b in barriers)
                turned += push * free < 0.0
                braked += speed >= free_speed and push != free
                continue
        closer = [(g * free, b) for g, b in barriers if g * free > 0]
        # The largest share in [0, 1] with share g p <= b for each, by
        # bisection (0 if even a tiny share breaks one).
        share = 1.0
        if any(gp > b for gp, b in closer):
            low, high = 0.0, 1.0
            for _ in range(50):
                mid = 0.5 * (low + high)
                kept = all(mid * gp <= b for gp, b in closer)
                low, high = (mid, high) if kept else (low, mid)
            share = low
        assert push == pytest.approx(share * free, rel=1e-6, abs=1e-9)
        cut += share < 1.0
        stopped += share < 1e-9
    # (With the shipped limits, per pair: about 38 cut, 22 stopped, 11
    # turned and 45 braked above the speed limit, of 300.)
    assert cut >= 20 and stopped >= 5 and turned >= 5 and braked >= 20


@pytest.mark.parametrize("barrier", [True, False])
def test_diagonal_pairs_lost_at_speed_near_an_obstacle_do_not_collide(
    monkeypatch, barrier
):
    # Robustness sample 100: wheels 1&4 fail 0.45 m from a goal on the
    # inflated obstacle's edge, the robot at 0.66 m/s (the fault known at
    # once: the oracle). Turning the push axis after the demand, the pair
    # pushed towards the obstacle and collided (-0.16 m); with the push cut
    # to the coast barriers it arrives. (Sample 413, the bank's case, no
    # longer needs the barriers since the coast bound covers the axle
    # damping's whole coast, 1.8 s; nor do the seven closest diagonal-pair
    # runs of the study.)
    from diagrams.study.config import load_study
    from diagrams.study.runner import run_sample

    if not barrier:
        monkeypatch.setattr(
            NavigationFunctionController,
            "_coast_rows",
            lambda self, pose, v_world, w: [],
        )
    study, base = load_study("robustness")
    study.diagnosis = ["oracle"]
    row = run_sample(study, base, 100)
    assert row["status"] == "ok" and row["fault_set"] == "1+4"
    assert bool(row["collided"]) is not barrier
    if barrier:
        assert row["reached_goal"]


def test_pivoting_about_a_locked_wheel_keeps_the_far_wheel_within_its_cap():
    # Wheel 2 locks at 6.7 s (the oracle knows at once) on a run of the
    # five-obstacle world: the robot then pivots about it towards the goal.
    # With u_d held at the wheel-speed cap the law's descent -J_I^T grad phi
    # (about 3 m/s^2 near the goal) outran the velocity loop and spun the
    # far wheel (3) to 32 rad/s, beyond the motor's no-load speed. The
    # descent is cut at the wheel-speed barrier: every wheel stays within a
    # few per cent of the cap, and the robot arrives.
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import (
        ObstacleConfig,
        WheelFaultConfig,
        load_scenario,
    )

    scenario = load_scenario("scenario1")
    scenario.start = [1.861, 0.421, -1.912]
    scenario.goal = [-0.193, -1.361, -3.052]
    scenario.control_heading = False
    scenario.workspace.obstacles = [
        ObstacleConfig(center=c, radius=r)
        for c, r in (
            ([0.5, 0.5], 0.12),
            ([-0.5, -0.5], 0.12),
            ([0.6, -0.8], 0.3),
            ([-0.9, 1.0], 0.2),
            ([1.5, 0.0], 0.1),
        )
    ]
    scenario.faults.wheels = [2]
    scenario.faults.kinds = [WheelFaultConfig(wheel=2, kind="locked")]
    scenario.faults.time_s = 6.715
    scenario.diagnosis = "oracle"
    scenario.duration_s = 20.0
    scenario.stop_at_rest_s = 1.0
    run = simulate_scenario(scenario.validate())
    speeds = np.abs(run.logs["wheel_speeds"])
    config = scenario.controller_config()
    cap = config.max_wheel_speed_fraction * scenario.robot.motor_no_load_speed_radps
    assert speeds.max() <= 1.05 * cap
    assert speeds[:, 1][run.logs.time > 7.0].max() < 0.05  # wheel 2 held
    assert np.linalg.norm(run.logs["pose"][-1, :2] - scenario.goal[:2]) < 0.03


def test_the_coast_bound_covers_the_coast_without_any_torque():
    # With no torque at all the axle damping alone slows the body: M_m v_dot
    # = -B_m v, an exponential coast per eigen-direction that covers |v| x
    # its time constant. The coast bound's T must be at least the longest
    # translational one, or a robot that loses its braking wheels coasts
    # past the segment the bound keeps free.
    params = YoubotParameters()
    model = MecanumModel(params)
    rates = np.linalg.eigvals(
        np.linalg.solve(model.M_m[:2, :2], model.reduced_damping[:2, :2])
    )
    assert np.all(np.isreal(rates)) and np.all(rates.real > 0)
    assert ControllerConfig().approach_coast_time_s >= 1.0 / rates.real.min()


def test_the_descent_is_cut_at_the_wheel_speed_barrier(rng, monkeypatch):
    # Near the cap the law's acceleration is V_dot* less a share (1 - sigma)
    # of its descent -J_I^T grad phi, the largest sigma that keeps every
    # wheel's barrier h_i = cap - |s_i| by dh_i/dt >= -K h_i: the cut is
    # along the descent alone, and where it cuts a wheel sits on its
    # barrier exactly. Read back from the torques (thesis allocation, four
    # healthy wheels, unsaturated: the roll-mode acceleration is V_dot*).
    config = ControllerConfig(
        allocation="thesis",
        max_speed_mps=1e9,
        approach_deceleration_mps2=0.0,
        approach_coast_time_s=0.0,
        saddle_speed_mps=0.0,
    )
    ctrl = NavigationFunctionController(MODEL, WORKSPACE, GOAL, config)
    nf = ctrl.navigation_function(0)
    K = config.nominal.K
    r = MODEL.params.wheel_radius_m
    cap = ctrl.wheel_speed_cap_radps

    def accel(pose, v):
        return MODEL.roll_mode_acceleration(v, ctrl.compute_torques(pose, v))

    cut = 0
    for pose, v in random_states(rng, nf, n=40):
        speeds = MODEL.H @ v / r
        v = v * rng.uniform(0.9, 1.1) * cap / np.abs(speeds).max()  # near the cap
        speeds = MODEL.H @ v / r
        a = accel(pose, v)
        with monkeypatch.context() as m:
            m.setattr(
                NavigationFunctionController,
                "_descent_within_wheel_cap",
                lambda self, a0, a1, a2, *rest: (a0, a1, a2),
            )
            a_full = accel(pose, v)
        descent = -J_I(pose[2]).T @ nf.gradient(pose)
        share = (a_full - a) @ descent / (descent @ descent)
        np.testing.assert_allclose(a_full - a, share * descent, atol=1e-6)
        assert -1e-9 <= share <= 1.0 + 1e-9
        # dh_i/dt + K h_i per wheel, and the descent's share of dh_i/dt.
        margin = -np.sign(speeds) * (MODEL.H @ a) / r + K * (cap - np.abs(speeds))
        pushes = -np.sign(speeds) * (MODEL.H @ descent) / r
        if share > 1e-9:
            cut += 1
            # The binding wheel is on its barrier; the descent pushes it.
            j = int(np.argmin(np.where(pushes < 0, margin, np.inf)))
            assert margin[j] == pytest.approx(0.0, abs=1e-6)
        if share < 1.0 - 1e-9:
            # Every wheel the remaining descent drives on keeps its barrier.
            assert np.all(margin[pushes < 0] >= -1e-6)
    assert cut >= 5  # the case is exercised


def test_a_belief_without_two_degrees_of_freedom_brakes_within_the_floor(rng):
    """Robustness sample 301's belief: wheels 2 and 4 believed locked while
    wheel 4 was lost and wheel 2 rolled. If every wheel rolls, the brake's
    torques keep the predicted contact forces in the traction allocation's
    friction box: the least-squares brake scaled as a whole (the same
    direction, so still negative work on the motion), exactly where it
    would leave the box (a step more would), else untouched. (It asked
    wheel 1 for 4.2 N m, which slipped and spun to 25 rad/s.)"""
    model = MecanumModel(YoubotParameters())
    ctrl = NavigationFunctionController(model, WORKSPACE, GOAL, ControllerConfig())
    allocator = ctrl.allocator
    pose = (-1.0, -0.5, 0.4)
    faulty, locked = (1, 3), (1, 3)
    setup = ctrl._setup(faulty, None, locked)
    scaled = 0
    for _ in range(40):
        v = rng.uniform(-0.8, 0.8, 3)
        tau = ctrl.compute_torques(pose, v, faulty, None, locked)
        force = model.M_m @ (-setup.gain * v) + model.reduced_bias(v)
        unscaled = ctrl._scaled_to_limit(setup.allocation @ force)
        F_tau, f0 = allocator.rolling_forces(v)
        G, h = allocator._G, allocator._h
        assert v @ (model.A_m @ tau) < 0.0
        ratio = (tau @ unscaled) / (unscaled @ unscaled)
        np.testing.assert_allclose(tau, ratio * unscaled, atol=1e-12)
        if np.all(G @ (F_tau @ unscaled + f0) <= h + 1e-9):
            np.testing.assert_allclose(tau, unscaled, atol=1e-12)
            continue
        scaled += 1
        assert 0.0 < ratio < 1.0
        assert np.all(G @ (F_tau @ tau + f0) <= h + 1e-9)
        assert np.any(G @ (F_tau @ (1.01 * tau) + f0) > h)
    assert scaled > 5
