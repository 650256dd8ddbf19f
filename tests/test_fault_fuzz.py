"""Faults struck while the robot moves: the fuzz of scripts/fault_fuzz.py, and
the runs it (and a shared case) once found aborting in Drake's witness
isolation, kept as regression cases.

A rotor lock is a step of the plant's wheel_locked input at the fault time,
where the fault injector's timed event ends a step. Those runs aborted with
``IntegrateContinuousState(): condition 't0 < ti && ti < tf' failed`` (a
SystemExit) while the lock was a witness; each must now run to its end with
the wheel held at zero speed from the fault time on.
"""

import copy
import importlib.util
import math
import os

import numpy as np
import pytest

from diagrams.closed_loop import simulate_scenario
from diagrams.scenario import ObstacleConfig, WheelFaultConfig, load_scenario

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fault_fuzz():
    spec = importlib.util.spec_from_file_location(
        "fault_fuzz", os.path.join(ROOT, "scripts", "fault_fuzz.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


fault_fuzz = _fault_fuzz()

THESIS_WORLD = [(-0.6, 1.2, 0.1), (0.4, 0.1, 0.2)]

#: (world obstacles, start, goal, locked wheel, fault time, diagnosis) of the
#: runs that aborted, at full precision (rounded, they need not abort). The
#: first is the shared locked-wheel-abort case (scenario 1's world); the
#: others are fault-fuzz seed 0, runs 11, 77, 82, 85, 86 and 91.
ABORTED = {
    "shared-locked-wheel-abort": (
        THESIS_WORLD,
        [-1.39353349967582, -0.08699552503501451, -0.2604636270295888],
        [0.4843052205857945, 0.841096170760192, 2.7149094774386695],
        2,
        1.7402668647951411,
        "bank",
    ),
    "fuzz-0-11": (
        fault_fuzz.WORLDS[0],
        [0.192632732643371, -0.43071123892770347, 0.3365719401270857],
        [-0.5817923197923256, -1.9002457156454615, -0.2808098120098692],
        4,
        1.4316323391756478,
        "oracle",
    ),
    "fuzz-0-77": (
        fault_fuzz.WORLDS[1],
        [1.6127650641294973, -1.2634403013364306, 1.0002732464635216],
        [1.3872942963998978, 1.2242674963876885, 1.394896269633648],
        1,
        1.330070533532856,
        "oracle",
    ),
    "fuzz-0-82": (
        fault_fuzz.WORLDS[1],
        [1.411795566204971, -0.10665231665200592, 0.13650550482081147],
        [-1.5337102848015074, -0.7523302098256539, 1.4205918288857466],
        4,
        1.3817574564714057,
        "oracle",
    ),
    "fuzz-0-85": (
        fault_fuzz.WORLDS[0],
        [0.549795097197963, -1.150932972625307, -1.0283024670979657],
        [0.2840949967206159, 1.5357323249019283, 1.6161632396266246],
        3,
        2.921653396974953,
        "oracle",
    ),
    "fuzz-0-86": (
        fault_fuzz.WORLDS[2],
        [-1.0480473138004585, 0.09280536296176045, 2.342647622502371],
        [-0.9599738275951375, 1.4905317871538073, -1.3915889652666278],
        1,
        2.8709019356827308,
        "bank",
    ),
    "fuzz-0-91": (
        fault_fuzz.WORLDS[2],
        [-1.254167809761161, 1.3256555156243137, 1.7371130195045374],
        [-0.6739480348931415, -1.2721034187657896, -2.4042082083333587],
        1,
        1.4814967033085977,
        "oracle",
    ),
}

#: Simulated seconds after the lock (the aborts came at the lock instant).
AFTER_LOCK_S = 0.5


def _locked_wheel_scenario(world, start, goal, wheel, fault_time, diagnosis):
    sc = copy.deepcopy(load_scenario("scenario1"))
    sc.name = "locked-wheel-regression"
    sc.workspace.obstacles = [
        o if isinstance(o, ObstacleConfig) else ObstacleConfig([o[0], o[1]], o[2])
        for o in world
    ]
    sc.start, sc.goal = list(start), list(goal)
    # A locked wheel leaves two degrees of freedom: position control only.
    sc.control_heading = False
    sc.faults.wheels = [wheel]
    sc.faults.kinds = [WheelFaultConfig(wheel, "locked")]
    sc.faults.time_s = fault_time
    sc.diagnosis = diagnosis
    sc.duration_s = fault_time + AFTER_LOCK_S
    return sc.validate()


@pytest.mark.parametrize("case", sorted(ABORTED))
def test_a_wheel_locking_in_motion_is_held_and_the_run_reaches_its_end(case):
    sc = _locked_wheel_scenario(*ABORTED[case])
    run = simulate_scenario(sc)  # aborted here (SystemExit) with a lock witness
    logs = run.logs
    t, dt = logs.time, sc.log_period_s
    assert t[-1] > sc.duration_s - dt - 1e-9
    wheel = sc.faults.wheels[0] - 1
    speeds = logs["wheel_speeds"]
    before, after = t < sc.faults.time_s, t > sc.faults.time_s
    # The wheel turned until the fault (the robot was moving) and is held
    # at zero speed from the fault time on.
    assert abs(speeds[before][-1, wheel]) > 1e-3
    np.testing.assert_allclose(speeds[after, wheel], 0.0, atol=1e-12)
    # The lock is an impulse on the rotor and its rollers only: the body
    # velocity stays continuous, its change over every log period bounded
    # by the largest acceleration friction gives, mu_s g (four contacts of
    # at most mu_s F_N each, F_N = M_T g / 4), in the body frame, plus the
    # w x v term.
    robot = sc.simulated_robot
    v = logs["body_velocity"]
    dv = np.abs(np.diff(v[:, :2], axis=0)).max(axis=1)
    speed = np.hypot(v[:, 0], v[:, 1])
    bound = (
        robot.mu_static * robot.gravity_mps2 + np.abs(v[:-1, 2]) * speed[:-1]
    ) * np.diff(t)
    assert np.all(dv <= bound * (1 + 1e-6) + 1e-9)
    # Coulomb: every contact force within mu_s F_N.
    limit = robot.mu_static * robot.total_mass_kg * robot.gravity_mps2 / 4
    forces = logs["contact_forces"]
    assert np.hypot(forces[:, 0::2], forces[:, 1::2]).max() <= limit * (1 + 1e-9)
    # The locked wheel's contact slides at most at its contact point's
    # speed along the roller axis: |s| <= |v| + |w| |p_i| (its rim stands).
    a, b = robot.wheel_positions_m[wheel]
    slip = np.abs(logs["slip_velocities"][after, wheel])
    reach = speed[after] + np.abs(v[after, 2]) * math.hypot(a, b)
    assert np.all(slip <= reach + 1e-9)


def test_a_handful_of_fuzz_runs_finish():
    summary = fault_fuzz.fuzz(runs=4, seed=1, workers=1)
    assert summary["runs"] == 4
    assert summary["aborts"] == 0 and summary["errors"] == 0, summary["failures"]
    # Collisions and arrivals are counted from each run's clearance and goal.
    assert 0 <= summary["collisions"] <= summary["arrived"] + 4
    assert set(summary["per_run"]) == set(range(4))
    assert summary["collisions"] == sum(
        clearance < 0 for clearance, _ in summary["per_run"].values()
    )


@pytest.mark.slow
def test_the_fault_fuzz_of_500_runs_finds_no_abort():
    summary = fault_fuzz.fuzz(runs=500, seed=0, workers=2)
    assert summary["runs"] == 500
    assert summary["aborts"] == 0 and summary["errors"] == 0, summary["failures"]
    # Every kind of fault was struck.
    assert set(summary["by_kind"]) == {"locked", "loss", "partial"}
