"""Diagnostic runs: motion controller -> faults -> plant -> noisy pose ->
residual generator, and the supervisor that asks for a second motion."""

import dataclasses
import math
import time

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from diagrams.simulation import IntegrationConfig, make_simulator
from systems import fault_isolation as fi
from systems.diagnostic_motion import DiagnosticMotionController, MotionConfig
from systems.faults import WheelActuators, WheelFaultInjector
from systems.parameters import YoubotParameters
from systems.residuals import (
    NoisyPoseSensor,
    PoseNoiseConfig,
    ResidualConfig,
    ResidualGenerator,
)
from systems.slip_plant import MecanumSlipPlant


@dataclasses.dataclass
class DiagnosisConfig:
    robot: YoubotParameters = dataclasses.field(default_factory=YoubotParameters)
    motion: MotionConfig = dataclasses.field(
        default_factory=lambda: MotionConfig(speed_mps=0.2, ramp_s=0.3,
                                             cruise_s=0.6, rest_s=0.5))
    noise: PoseNoiseConfig = dataclasses.field(default_factory=PoseNoiseConfig)
    residuals: ResidualConfig = dataclasses.field(default_factory=ResidualConfig)
    integration: IntegrationConfig = dataclasses.field(
        default_factory=IntegrationConfig)
    actuator_time_constant_s: float = 0.005


@dataclasses.dataclass
class DiagnosisRun:
    true_set: frozenset
    directions: tuple
    isolated: tuple            # candidate sets left (one when isolated)
    motions_used: int
    detection_delay_s: float | None
    isolation_time_s: float | None
    time: np.ndarray
    signals: dict
    flags: list                # per motion used: the flags at its decision

    @property
    def isolated_set(self):
        return self.isolated[0] if len(self.isolated) == 1 else None

    @property
    def correct(self) -> bool:
        if not self.true_set:
            return self.isolated == ()
        return len(self.isolated) == 1 and self.isolated[0] == self.true_set


def build_diagnosis_diagram(config: DiagnosisConfig, directions, faulty_wheels):
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", MecanumSlipPlant(config.robot))
    motion = builder.AddNamedSystem("diagnostic_motion",
                                    DiagnosticMotionController(
                                        plant.model, directions, config.motion))
    injector = builder.AddNamedSystem("fault_injector",
                                      WheelFaultInjector(faulty_wheels, 0.0))
    actuators = builder.AddNamedSystem("actuators", WheelActuators(
        config.robot.torque_limit_Nm, config.actuator_time_constant_s))
    sensor = builder.AddNamedSystem("pose_sensor", NoisyPoseSensor(config.noise))
    residuals = builder.AddNamedSystem("residuals", ResidualGenerator(
        plant.model, sensor.period_s, config.residuals))
    builder.Connect(motion.GetOutputPort("wheel_torques"),
                    injector.get_input_port())
    builder.Connect(injector.get_output_port(), actuators.get_input_port())
    builder.Connect(actuators.get_output_port(), plant.get_input_port())
    builder.Connect(plant.GetOutputPort("pose"), sensor.get_input_port())
    builder.Connect(sensor.get_output_port(),
                    residuals.GetInputPort("measured_pose"))
    builder.Connect(motion.GetOutputPort("commanded_wheel_speeds"),
                    residuals.GetInputPort("commanded_wheel_speeds"))
    builder.Connect(motion.GetOutputPort("motion_index"),
                    residuals.GetInputPort("motion_index"))
    period = sensor.period_s
    loggers = {
        "pose": LogVectorOutput(plant.GetOutputPort("pose"), builder, period),
        "measured_pose": LogVectorOutput(sensor.get_output_port(), builder,
                                         period),
        "residuals": LogVectorOutput(residuals.GetOutputPort("residuals"),
                                     builder, period),
        "body_residuals": LogVectorOutput(
            residuals.GetOutputPort("body_residuals"), builder, period),
        "flags": LogVectorOutput(residuals.GetOutputPort("flags"), builder,
                                 period),
        "motion_index": LogVectorOutput(motion.GetOutputPort("motion_index"),
                                        builder, period),
    }
    return builder.Build(), plant, residuals, loggers


def run_diagnosis(faulty_wheels, first_direction: str,
                  config: DiagnosisConfig | None = None,
                  start_pose=(0.0, 0.0, 0.0)) -> DiagnosisRun:
    """One diagnosis: motion 1 in `first_direction`, then the orthogonal
    motion 2 only if the thesis's tables leave two candidates."""
    config = config or DiagnosisConfig()
    directions = (first_direction, fi.second_motion(first_direction))
    diagram, plant, residuals, loggers = build_diagnosis_diagram(
        config, directions, faulty_wheels)
    simulator = make_simulator(diagram, config.integration)
    context = simulator.get_mutable_context()
    plant.SetPose(plant.GetMyMutableContextFromRoot(context), start_pose)
    residual_context = residuals.GetMyContextFromRoot(context)
    motion = config.motion
    decide_at = 2 * motion.ramp_s + motion.cruise_s
    true_set = frozenset(int(w) for w in faulty_wheels)

    simulator.AdvanceTo(decide_at)
    flags1 = residuals.GetOutputPort("flags").Eval(residual_context).copy()
    first_flag = residuals.first_flag_times(residual_context)
    detection = (float(np.nanmin(first_flag))
                 if np.any(np.isfinite(first_flag)) else None)
    candidates = fi.table_candidates(first_direction, flags1)
    flags = [flags1.tolist()]
    used, isolation = 1, decide_at
    if len(candidates) > 1:
        simulator.AdvanceTo(motion.duration_s + decide_at)
        flags2 = residuals.GetOutputPort("flags").Eval(residual_context).copy()
        candidates = fi.resolve(candidates, directions[1], flags2)
        flags.append(flags2.tolist())
        used, isolation = 2, motion.duration_s + decide_at
    if not candidates:
        isolation = None if not true_set else isolation
    signals, t = {}, None
    for name, logger in loggers.items():
        log = logger.FindLog(context)
        t = log.sample_times() if t is None else t
        signals[name] = log.data().T.copy()
    return DiagnosisRun(true_set, directions[:used], tuple(candidates), used,
                        detection, isolation if candidates else None, t,
                        signals, flags)
