"""The body velocity from the wheel encoders (the drive's velocity feedback).

A base's driver reports its wheel speeds from the motors' encoders at a
high rate (`wheel_status_t` here at 100 Hz). While the wheels roll, they
give the body velocity by the roll-mode kinematics, v = N_W^+ phi_dot,
least squares over the wheels (N_W the rows of `MecanumModel.N` for the
wheel speeds; with all four, `MecanumModel.J_V`). Differentiated 30 Hz
poses cannot: with 2 mm and 0.3 degrees of pose
noise a Kalman filter's velocity has a standard deviation near 0.09 m/s
(`vision.velocity_filter`), and a velocity loop on it saturates the motors
back and forth (README, "Running on a robot").

A wheel believed locked (the ``wheel_locked`` input, the diagnosis's
belief) reads zero while its contact slides: it is left out, and the other
three still span the body velocity (any three rows of N_W are independent).
What this does not see: a wheel that slips, or is locked before the
diagnosis believes it, makes the estimate that of the rolling wheels.
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.model.mecanum_model import NUM_WHEELS, MecanumModel


class WheelOdometry(LeafSystem):
    """Body velocity (ux, uy, w) from measured wheel speeds.

    .. pydrake_system::

        name: WheelOdometry
        input_ports:
        - wheel_speeds
        - wheel_locked (optional)
        output_ports:
        - body_velocity
    """

    def __init__(self, model: MecanumModel):
        super().__init__()
        rows = model.H / model.params.wheel_radius_m  # phi_dot = rows v
        # One least-squares map per set of wheels believed locked. Up to one
        # left out, the others give v exactly; with two, the least-norm v
        # of the other two (the controller then has one degree of freedom).
        self._maps = {}
        for bits in range(1 << NUM_WHEELS):
            kept = [i for i in range(NUM_WHEELS) if not bits >> i & 1]
            inverse = np.zeros((3, NUM_WHEELS))
            if kept:
                inverse[:, kept] = np.linalg.pinv(rows[kept])
            self._maps[bits] = inverse
        self._speeds = self.DeclareVectorInputPort("wheel_speeds", NUM_WHEELS)
        self._locked = self.DeclareVectorInputPort("wheel_locked", NUM_WHEELS)
        self.DeclareVectorOutputPort("body_velocity", 3, self._calc)

    def _calc(self, context, output):
        bits = 0
        if self._locked.HasValue(context):
            for i, flag in enumerate(self._locked.Eval(context)):
                if flag > 0.5:
                    bits |= 1 << i
        output.SetFromVector(self._maps[bits] @ self._speeds.Eval(context))
