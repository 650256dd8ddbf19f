"""The running integral of a command held between periodic updates, as the
actuators apply it."""

import math

import numpy as np
from pydrake.systems.framework import LeafSystem


class CommandIntegral(LeafSystem):
    """The integral over time of a zero-order-hold command (one that changes
    only at updates every `period_s` from time 0, as the navigation
    controller's ``torque_command``), passed through a first-order lag of
    time constant `lag_s` (the actuators'; 0: none).

    .. pydrake_system::

        name: CommandIntegral
        input_ports:
        - command
        output_ports:
        - integral

    At each of the command's updates it integrates exactly, over the time
    since the previous one, the lag's response to the value held (its input
    just before the update); the output adds the part since the last update,
    so that it is exact at any instant. A sampled reader (the hypothesis
    bank) gets the mean applied command between two of its samples as the
    difference of two integrals over the time between them, however the
    command moved in between: the mean of the two end samples misses each
    step of a command that the sampler sees once or not at all."""

    def __init__(self, size: int, period_s: float, lag_s: float = 0.0):
        super().__init__()
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0 s, got {period_s!r}")
        if not lag_s >= 0.0:
            raise ValueError(f"lag_s must be >= 0 s, got {lag_s!r}")
        self._size = size
        self._lag = lag_s
        self._command = self.DeclareVectorInputPort("command", size)
        # The integral and the lag's output at the last update, and its time.
        self._state = self.DeclareDiscreteState(np.zeros(2 * size + 1))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("integral", size, self._calc_integral)

    def _advance(self, context):
        """(integral, lag output) now, from the last update's under the
        value held since."""
        x = context.get_discrete_state(self._state).value()
        n = self._size
        integral, output, since = x[:n], x[n : 2 * n], x[2 * n]
        held = self._command.Eval(context)
        dt = context.get_time() - since
        if self._lag == 0.0:
            return integral + held * dt, held
        decay = math.exp(-dt / self._lag)
        return (
            integral + held * dt + (output - held) * self._lag * (1.0 - decay),
            held + (output - held) * decay,
        )

    def _update(self, context, discrete_state):
        integral, output = self._advance(context)
        # In place: no new vector per update (200 Hz).
        x = discrete_state.get_mutable_vector(self._state).get_mutable_value()
        n = self._size
        x[:n] = integral
        x[n : 2 * n] = output
        x[2 * n] = context.get_time()

    def _calc_integral(self, context, output):
        output.SetFromVector(self._advance(context)[0])
