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
    # No speed limits, the thesis's allocation: the identities below are
    # those of the thesis's law.
    config = config or ControllerConfig()
    config.max_speed_mps = 1e9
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
    ctrl = controller(config=ControllerConfig(two_faults=gains), control_heading=False)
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
            max_speed_mps=1e9, max_wheel_speed_fraction=1e9, allocation="thesis"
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
        max_speed_mps=1e9, max_wheel_speed_fraction=1e9, allocation="thesis"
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
