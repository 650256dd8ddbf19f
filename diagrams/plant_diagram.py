"""Diagram builders and runners for the slip plant on its own."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (
    Integrator,
    LogVectorOutput,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from diagrams.simulation import IntegrationConfig, make_simulator
from systems.parameters import YoubotParameters
from systems.slip_plant import MecanumSlipPlant

#: Plant output ports that the runners log.
LOGGED_PORTS = ("pose", "body_velocity", "wheel_speeds", "contact_forces",
                "slip_velocities", "wheel_modes", "power")



@dataclasses.dataclass
class PlantDiagram:
    diagram: object
    plant: MecanumSlipPlant
    loggers: dict
    energy_integrator: Integrator


def build_plant_diagram(torques: PiecewisePolynomial,
                        params: YoubotParameters | None = None,
                        log_period: float | None = None,
                        **plant_options) -> PlantDiagram:
    """Torque trajectory -> MecanumSlipPlant, with loggers on every output.

    `log_period` None logs at every integrator step (and so at every mode
    switch); a number logs periodically. The plant's power output feeds an
    Integrator, whose state is the work done by the actuators, the damping
    and the contacts.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", MecanumSlipPlant(params,
                                                             **plant_options))
    source = builder.AddNamedSystem("torques", TrajectorySource(torques))
    builder.Connect(source.get_output_port(), plant.GetInputPort("wheel_torques"))
    energy = builder.AddNamedSystem("work", Integrator(3))
    builder.Connect(plant.GetOutputPort("power"), energy.get_input_port())
    kwargs = {} if log_period is None else {"publish_period": log_period}
    loggers = {name: LogVectorOutput(plant.GetOutputPort(name), builder,
                                     **kwargs) for name in LOGGED_PORTS}
    loggers["wheel_torques"] = LogVectorOutput(source.get_output_port(),
                                               builder, **kwargs)
    return PlantDiagram(builder.Build(), plant, loggers, energy)


@dataclasses.dataclass
class PlantRun:
    """Logged result of :func:`simulate_plant` (arrays are time-major)."""
    time: np.ndarray
    signals: dict
    work: np.ndarray            # (3,) actuator, damping, contact work [J]
    initial_kinetic_energy: float
    final_kinetic_energy: float
    mode_switches: int
    integrator_steps: int
    wall_time_s: float

    def __getitem__(self, name) -> np.ndarray:
        return self.signals[name]


def simulate_plant(torques: PiecewisePolynomial, duration: float,
                   params: YoubotParameters | None = None, *,
                   initial_body_velocity=(0.0, 0.0, 0.0),
                   initial_pose=(0.0, 0.0, 0.0),
                   integration: IntegrationConfig | None = None,
                   log_period: float | None = None,
                   **plant_options) -> PlantRun:
    """Builds the plant diagram, simulates `duration` seconds, returns logs."""
    if not duration > 0:
        raise ValueError(f"duration must be > 0 s; got {duration}")
    built = build_plant_diagram(torques, params, log_period, **plant_options)
    simulator = make_simulator(built.diagram, integration)
    context = simulator.get_mutable_context()
    plant_context = built.plant.GetMyMutableContextFromRoot(context)
    built.plant.SetPose(plant_context, initial_pose)
    built.plant.SetRollingVelocity(plant_context, initial_body_velocity)
    model = built.plant.model
    ke0 = model.kinetic_energy(plant_context.get_continuous_state_vector()
                               .CopyToVector()[7:])
    start = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    ke1 = model.kinetic_energy(plant_context.get_continuous_state_vector()
                               .CopyToVector()[7:])
    signals = {}
    t = None
    for name, logger in built.loggers.items():
        log = logger.FindLog(context)
        t = log.sample_times() if t is None else t
        signals[name] = log.data().T.copy()
    work = built.energy_integrator.GetMyContextFromRoot(
        context).get_continuous_state_vector().CopyToVector()
    return PlantRun(time=t, signals=signals, work=work,
                    initial_kinetic_energy=ke0, final_kinetic_energy=ke1,
                    mode_switches=built.plant.num_mode_switches(plant_context),
                    integrator_steps=simulator.get_integrator()
                    .get_num_steps_taken(),
                    wall_time_s=wall)
