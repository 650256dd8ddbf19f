"""The simulator set-up: Drake's SimulatorConfig plus the witness accuracy."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource

from diagrams.profiles import slip_demo_profile
from diagrams.scenario import load_scenario
from diagrams.simulation import SimulationConfig, make_simulator
from systems.plant.slip_plant import MecanumSlipPlant


def _slip_demo():
    """The plant under the slip demonstration (witness-triggered switches),
    its state logged at every step."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MecanumSlipPlant())
    source = builder.AddSystem(TrajectorySource(slip_demo_profile(1)))
    builder.Connect(source.get_output_port(), plant.GetInputPort("applied_torque"))
    log = LogVectorOutput(plant.GetOutputPort("state"), builder)
    return builder.Build(), plant, log


def test_simulator_config_gives_the_run_of_the_plain_simulator_set_up():
    """make_simulator (ApplySimulatorConfig, then the witness accuracy)
    steps exactly like a default Simulator given the same accuracy, step
    limit and context accuracy by hand: same steps, same mode switches,
    same states bit for bit (without the lookahead, which Drake lacks)."""
    config = SimulationConfig(witness_lookahead=False)
    runs = []
    for by_hand in (False, True):
        diagram, plant, log = _slip_demo()
        if by_hand:
            simulator = Simulator(diagram)
            integrator = simulator.get_mutable_integrator()
            integrator.set_target_accuracy(config.simulator_config.accuracy)
            integrator.set_maximum_step_size(config.simulator_config.max_step_size)
            simulator.get_mutable_context().SetAccuracy(config.witness_accuracy)
        else:
            simulator = make_simulator(diagram, config)
        simulator.AdvanceTo(1.2)
        context = simulator.get_context()
        data = log.FindLog(context)
        runs.append(
            (
                data.sample_times(),
                data.data(),
                plant.num_mode_switches(plant.GetMyContextFromRoot(context)),
            )
        )
    (t0, x0, n0), (t1, x1, n1) = runs
    assert n0 == n1 > 0
    np.testing.assert_array_equal(t0, t1)
    np.testing.assert_array_equal(x0, x1)


def _mode_changes(config, duration_s=4.0):
    """(times, modes) of the slip demo's mode changes, and the integrations."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MecanumSlipPlant())
    source = builder.AddSystem(TrajectorySource(slip_demo_profile(1)))
    builder.Connect(source.get_output_port(), plant.GetInputPort("applied_torque"))
    log = LogVectorOutput(plant.GetOutputPort("wheel_modes"), builder)
    simulator = make_simulator(builder.Build(), config)
    simulator.AdvanceTo(duration_s)
    data = log.FindLog(simulator.get_context())
    changed = np.flatnonzero(np.any(np.diff(data.data(), axis=1) != 0, axis=0)) + 1
    return (
        data.sample_times()[changed],
        data.data()[:, changed].T,
        simulator.get_integrator().get_num_steps_taken(),
    )


def test_the_witness_lookahead_finds_the_same_mode_changes_as_accurately_in_fewer_steps():
    """With and without the lookahead: the same sequence of wheel modes, each
    change as close to a tight reference run's (integrator and isolation
    accuracy 1000x and 100x finer, no lookahead) as Drake's plain isolation
    puts it, in under a third of the integrations."""
    tight = SimulationConfig(
        simulator_config=SimulatorConfig(
            integration_scheme="runge_kutta3", accuracy=1e-5
        ),
        witness_accuracy=1e-6,
        witness_lookahead=False,
    )
    t_ref, modes_ref, _ = _mode_changes(tight)
    t_plain, modes_plain, steps_plain = _mode_changes(
        SimulationConfig(witness_lookahead=False)
    )
    t_ahead, modes_ahead, steps_ahead = _mode_changes(SimulationConfig())
    assert len(t_ref) >= 20
    np.testing.assert_array_equal(modes_plain, modes_ref)
    np.testing.assert_array_equal(modes_ahead, modes_ref)
    plain_error = np.max(np.abs(t_plain - t_ref))
    ahead_error = np.max(np.abs(t_ahead - t_ref))
    assert ahead_error <= 1.1 * plain_error
    assert steps_ahead < steps_plain / 3


def test_the_witness_lookahead_leaves_fixed_step_integration_alone():
    config = SimulationConfig(
        simulator_config=SimulatorConfig(
            integration_scheme="runge_kutta2",
            max_step_size=1e-3,
            use_error_control=False,
        )
    )
    simulator = make_simulator(_slip_demo()[0], config)
    assert simulator.get_monitor() is None
    simulator.AdvanceTo(0.01)
    assert simulator.get_integrator().get_largest_step_size_taken() == pytest.approx(
        1e-3
    )
    assert make_simulator(_slip_demo()[0], SimulationConfig()).get_monitor() is not None


def test_the_scenario_file_sets_the_simulator(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "name: s\nsimulation:\n  simulator_config: {accuracy: 0.001}\n"
        "  witness_accuracy: 1.0e-5\n"
    )
    simulation = load_scenario(path).simulation
    assert simulation.simulator_config.accuracy == 0.001
    # Fields the file leaves out keep the project's defaults.
    assert simulation.simulator_config.integration_scheme == "runge_kutta3"
    assert simulation.simulator_config.max_step_size == 0.1
    simulator = make_simulator(_slip_demo()[0], simulation)
    assert simulator.get_integrator().get_target_accuracy() == 0.001
    assert simulator.get_context().get_accuracy() == 1e-5
    for text, field in (
        ("  witness_accuracy: 2.0\n", "simulation.witness_accuracy"),
        ("  simulator_config: {max_step_size: 0.0}\n", "max_step_size"),
        ("  simulator_config: {integration_scheme: euler}\n", "integration_scheme"),
    ):
        path.write_text("name: s\nsimulation:\n" + text)
        with pytest.raises(ValueError, match=field):
            load_scenario(path)


def test_the_witness_lookahead_leaves_a_rolling_closed_loop_as_it_steps():
    """No wheel approaches its friction limit in scenario 1: the lookahead
    caps no step (same step count and states as without it)."""
    from diagrams.closed_loop import simulate_scenario

    runs = []
    for lookahead in (False, True):
        scenario = load_scenario("scenario1")
        scenario.duration_s = 5.0
        scenario.simulation.witness_lookahead = lookahead
        runs.append(simulate_scenario(scenario, progress=False))
    plain, ahead = runs
    assert (
        ahead.logs.records["integrator_steps"]
        == (plain.logs.records["integrator_steps"])
    )
    np.testing.assert_array_equal(ahead.logs["pose"], plain.logs["pose"])
