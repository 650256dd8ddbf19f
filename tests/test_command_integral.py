"""The running integral of the controller's held command through the
actuators' lag, against Drake's continuous lag filter and integrator."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import FirstOrderLowPassFilter, Integrator

from systems.diagnosis.command_integral import CommandIntegral

PERIOD = 0.005


class _HeldSteps(LeafSystem):
    """A zero-order-hold command: a new random value every PERIOD."""

    def __init__(self, values):
        super().__init__()
        self._values = values
        self._k = self.DeclareDiscreteState(1)
        self._held = self.DeclareDiscreteState(values.shape[1])
        self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, 0.0, self._update)
        self.DeclareStateOutputPort("command", self._held)

    def _update(self, context, discrete_state):
        k = int(context.get_discrete_state(self._k).value()[0])
        discrete_state.get_mutable_vector(self._k).SetFromVector([k + 1])
        discrete_state.get_mutable_vector(self._held).SetFromVector(
            self._values[min(k, len(self._values) - 1)]
        )


@pytest.mark.parametrize("lag", [0.0, 0.005, 0.02])
def test_the_integral_is_exact_at_any_instant(lag):
    values = np.random.default_rng(3).uniform(-2.0, 2.0, (60, 4))
    builder = DiagramBuilder()
    source = builder.AddSystem(_HeldSteps(values))
    held = builder.AddSystem(CommandIntegral(4, PERIOD, lag))
    integrator = builder.AddSystem(Integrator(4))
    builder.Connect(source.get_output_port(), held.get_input_port())
    if lag > 0.0:
        filter_ = builder.AddSystem(FirstOrderLowPassFilter(lag, 4))
        builder.Connect(source.get_output_port(), filter_.get_input_port())
        builder.Connect(filter_.get_output_port(), integrator.get_input_port())
    else:
        builder.Connect(source.get_output_port(), integrator.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-10)
    context = simulator.get_mutable_context()
    # Instants off the command's grid and on it.
    for t in (0.0123, 0.05, 0.0871, 0.1, 0.2333, 0.29):
        simulator.AdvanceTo(t)
        exact = integrator.get_output_port().Eval(
            integrator.GetMyContextFromRoot(context)
        )
        ours = held.get_output_port().Eval(held.GetMyContextFromRoot(context))
        np.testing.assert_allclose(ours, exact, atol=1e-7, err_msg=f"t = {t}")


def test_its_difference_over_a_period_is_the_mean_command():
    # The bank's use: two integrals read one sampling period apart give the
    # mean command in between, whatever its steps (lag 0: exact).
    values = np.array([[1.0, 0.0, -1.0, 2.0]] * 3 + [[-1.0, 4.0, 0.0, 0.0]] * 20)
    builder = DiagramBuilder()
    source = builder.AddSystem(_HeldSteps(values))
    held = builder.AddSystem(CommandIntegral(4, PERIOD))
    builder.Connect(source.get_output_port(), held.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = held.GetMyContextFromRoot(simulator.get_mutable_context())
    simulator.AdvanceTo(1.0 / 300.0)
    first = held.get_output_port().Eval(context).copy()
    simulator.AdvanceTo(1.0 / 300.0 + 1.0 / 30.0)
    second = held.get_output_port().Eval(context)
    # The command took values[k] on [k PERIOD, (k + 1) PERIOD) from t = 0
    # (the first update at 0 sets values[0]).
    t0, t1 = 1.0 / 300.0, 1.0 / 300.0 + 1.0 / 30.0
    grid = np.arange(0.0, 1.0, PERIOD)
    weights = np.clip(np.minimum(grid + PERIOD, t1) - np.maximum(grid, t0), 0.0, None)
    expected = weights @ values[np.minimum(np.arange(len(grid)), len(values) - 1)]
    np.testing.assert_allclose((second - first), expected, atol=1e-12)


@pytest.mark.parametrize(
    "period, lag, field", [(0.0, 0.0, "period_s"), (0.005, -0.001, "lag_s")]
)
def test_bad_parameters_are_refused_naming_the_field(period, lag, field):
    with pytest.raises(ValueError, match=field):
        CommandIntegral(4, period, lag)
