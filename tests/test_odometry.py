"""The drive's velocity feedback (systems/sensors/odometry.py) against the
roll-mode kinematics: rolling wheel speeds give back the body velocity, with
or without a wheel believed locked (whose encoder reads zero)."""

import itertools

import numpy as np
import pytest

from systems.model.mecanum_model import NUM_WHEELS, MecanumModel
from systems.model.parameters import YoubotParameters
from systems.sensors.odometry import WheelOdometry


@pytest.fixture(scope="module")
def model():
    return MecanumModel(YoubotParameters())


def _velocity(odometry, speeds, locked=None):
    context = odometry.CreateDefaultContext()
    odometry.GetInputPort("wheel_speeds").FixValue(context, speeds)
    if locked is not None:
        odometry.GetInputPort("wheel_locked").FixValue(context, locked)
    return odometry.GetOutputPort("body_velocity").Eval(context)


def test_rolling_wheels_give_back_the_body_velocity(model):
    odometry = WheelOdometry(model)
    rng = np.random.default_rng(3)
    for v in rng.uniform(-1.0, 1.0, size=(20, 3)):
        speeds = model.wheel_speeds_from_body_velocity(v)
        np.testing.assert_allclose(_velocity(odometry, speeds), v, atol=1e-12)
        # the input left unconnected reads as no wheel locked
        np.testing.assert_allclose(
            _velocity(odometry, speeds, np.zeros(NUM_WHEELS)), v, atol=1e-12
        )


@pytest.mark.parametrize("wheel", range(NUM_WHEELS))
def test_a_wheel_believed_locked_is_left_out(model, wheel):
    """A locked wheel reads zero while its contact slides: the other three
    still give the body velocity exactly (any three of the four rows are
    independent); with all four it would be wrong."""
    odometry = WheelOdometry(model)
    v = np.array([0.3, -0.2, 0.5])
    speeds = model.wheel_speeds_from_body_velocity(v)
    speeds[wheel] = 0.0
    locked = np.zeros(NUM_WHEELS)
    locked[wheel] = 1.0
    np.testing.assert_allclose(_velocity(odometry, speeds, locked), v, atol=1e-12)
    assert np.linalg.norm(_velocity(odometry, speeds) - v) > 0.05


def test_two_wheels_believed_locked_give_the_least_norm_velocity(model):
    """With two left out, the velocity that the other two's speeds measure,
    of least norm (their two rows fix a plane of body velocities)."""
    odometry = WheelOdometry(model)
    rows = model.H / model.params.wheel_radius_m
    v = np.array([0.25, 0.1, -0.4])
    for pair in itertools.combinations(range(NUM_WHEELS), 2):
        kept = [i for i in range(NUM_WHEELS) if i not in pair]
        speeds = model.wheel_speeds_from_body_velocity(v)
        speeds[list(pair)] = 0.0
        locked = np.zeros(NUM_WHEELS)
        locked[list(pair)] = 1.0
        out = _velocity(odometry, speeds, locked)
        np.testing.assert_allclose(rows[kept] @ out, speeds[kept], atol=1e-12)
        # least norm: no component in the null space of the kept rows
        null = np.linalg.svd(rows[kept])[2][-1]
        assert abs(null @ out) < 1e-12
