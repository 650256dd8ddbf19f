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
from systems.hypothesis_bank import HYPOTHESES, BankConfig, HypothesisBank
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
        default_factory=lambda: MotionConfig(speed_mps=0.2, ramp_s=0.25,
                                             cruise_s=0.6, rest_s=0.5))
    noise: PoseNoiseConfig = dataclasses.field(default_factory=PoseNoiseConfig)
    residuals: ResidualConfig = dataclasses.field(default_factory=ResidualConfig)
    bank: BankConfig = dataclasses.field(default_factory=BankConfig)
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
    bank_config = dataclasses.replace(
        config.bank, position_sigma_m=max(config.noise.position_sigma_m, 1e-4),
        heading_sigma_rad=max(config.noise.heading_sigma_rad, 1e-4))
    bank = builder.AddNamedSystem("hypothesis_bank", HypothesisBank(
        plant.model, sensor.period_s, bank_config))
    builder.Connect(sensor.get_output_port(), bank.GetInputPort("measured_pose"))
    builder.Connect(motion.GetOutputPort("wheel_torques"),
                    bank.GetInputPort("commanded_torques"))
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
        "detected": LogVectorOutput(residuals.GetOutputPort("detected"),
                                    builder, period),
        "motion_index": LogVectorOutput(motion.GetOutputPort("motion_index"),
                                        builder, period),
        "log_likelihoods": LogVectorOutput(
            bank.GetOutputPort("log_likelihoods"), builder, period),
    }
    return builder.Build(), plant, residuals, bank, loggers


def run_diagnosis(faulty_wheels, first_direction: str,
                  config: DiagnosisConfig | None = None,
                  start_pose=(0.0, 0.0, 0.0),
                  strategy: str = "tables") -> DiagnosisRun:
    """One diagnosis: motion 1 in `first_direction`, then the orthogonal
    motion 2 only if the isolator asks for it.

    `strategy` "tables": the thesis's Table 3-3 on the residual flags at the
    end of each motion's ramp-cruise-ramp. "bank": the hypothesis bank's
    leader, once it leads every other hypothesis by the decision margin."""
    if strategy not in ("tables", "bank"):
        raise ValueError(f"strategy must be 'tables' or 'bank'; got "
                         f"{strategy!r}")
    config = config or DiagnosisConfig()
    directions = (first_direction, fi.second_motion(first_direction))
    diagram, plant, residuals, bank, loggers = build_diagnosis_diagram(
        config, directions, faulty_wheels)
    simulator = make_simulator(diagram, config.integration)
    context = simulator.get_mutable_context()
    plant.SetPose(plant.GetMyMutableContextFromRoot(context), start_pose)
    residual_context = residuals.GetMyContextFromRoot(context)
    bank_context = bank.GetMyContextFromRoot(context)
    motion = config.motion
    decide_at = (2 * motion.ramp_s + motion.cruise_s, 
                 motion.duration_s + 2 * motion.ramp_s + motion.cruise_s)
    true_set = frozenset(int(w) for w in faulty_wheels)
    margin = config.bank.decision_margin

    def bank_decision():
        best, lead = bank.leader(bank_context)
        return (tuple(frozenset(best) for _ in [0]) if lead > margin
                else None)

    flags, candidates, used, isolation = [], None, 0, None
    for k in range(2):
        used = k + 1
        if strategy == "tables":
            simulator.AdvanceTo(decide_at[k])
            f = residuals.GetOutputPort("flags").Eval(residual_context).copy()
            flags.append(f.tolist())
            if k == 0:
                candidates = fi.table_candidates(directions[0], f)
            else:
                candidates = fi.resolve(candidates, directions[1], f)
            if len(candidates) <= 1:
                break
        else:
            # decide as soon as the bank does, within this motion
            start = simulator.get_context().get_time()
            step = 1.0 / config.noise.rate_hz
            t = start
            while t < decide_at[k] - 1e-9:
                t = min(t + step, decide_at[k])
                simulator.AdvanceTo(t)
                decision = bank_decision()
                if decision is not None:
                    break
            flags.append(residuals.GetOutputPort("flags").Eval(
                residual_context).tolist())
            if decision is not None:
                candidates = () if not decision[0] else decision
                isolation = t
                break
            ambiguous = bank.GetOutputPort("ambiguity").Eval(bank_context)
            candidates = tuple(frozenset(h) for h, a in zip(HYPOTHESES,
                                                          ambiguous) if a)
    if strategy == "tables":
        isolation = decide_at[used - 1] if candidates else None
    elif len(candidates) == 1 and isolation is None:
        isolation = decide_at[used - 1]   # single member of the ambiguity set
    elif len(candidates) != 1:
        isolation = None
    signals, t = {}, None
    for name, logger in loggers.items():
        log = logger.FindLog(context)
        t = log.sample_times() if t is None else t
        signals[name] = log.data().T.copy()
    detection = _detection_time(strategy, signals, t, residuals,
                                residual_context, margin)
    return DiagnosisRun(true_set, directions[:used], tuple(candidates), used,
                        detection, isolation, t, signals, flags)


def _detection_time(strategy, signals, t, residuals, residual_context,
                    margin):
    """First time the residual generator detected a fault (tables) or the
    no-fault hypothesis fell behind the leader by the decision margin
    (bank)."""
    if strategy == "tables":
        first = np.flatnonzero(signals["detected"][:, 0] != 0)
    else:
        L = signals["log_likelihoods"]
        first = np.flatnonzero(L.max(axis=1) - L[:, 0] > margin)
    return float(t[first[0]]) if first.size else None


def false_alarm_run(config: DiagnosisConfig, duration_s: float = 10.0,
                    seed: int = 0) -> dict:
    """A fault-free run of back-to-back diagnostic motions (all four
    directions in turn) with noisy poses: does anything raise an alarm?"""
    config = dataclasses.replace(
        config, noise=dataclasses.replace(config.noise, seed=seed))
    n = math.ceil(duration_s / config.motion.duration_s)
    directions = [("1a", "2a", "1b", "2b")[k % 4] for k in range(n)]
    diagram, plant, residuals, bank, loggers = build_diagnosis_diagram(
        config, directions, ())
    simulator = make_simulator(diagram, config.integration)
    simulator.AdvanceTo(duration_s)
    context = simulator.get_context()
    flags = loggers["detected"].FindLog(context).data()
    L = loggers["log_likelihoods"].FindLog(context).data()
    fault_state = bank.GetOutputPort("fault_state").Eval(
        bank.GetMyContextFromRoot(context))
    return {
        "seed": seed,
        "table_alarm": bool(np.any(flags != 0)),
        "bank_alarm": bool(np.any(L.max(axis=0) - L[0]
                                  > config.bank.decision_margin)
                           or np.any(fault_state != 0)),
        "max_abs_body_residuals": np.abs(loggers["body_residuals"].FindLog(
            context).data()).max(axis=1).tolist(),
    }


def run_matrix(strategy: str, config: DiagnosisConfig | None = None,
               seed: int = 0, directions=("1a", "1b", "2a", "2b"),
               progress=None):
    """Every fault set (and the fault-free case) from every first
    direction; the pose noise seed differs per run."""
    config = config or DiagnosisConfig()
    runs = []
    k = 0
    for direction in directions:
        for faulty in HYPOTHESES:
            cfg = dataclasses.replace(config, noise=dataclasses.replace(
                config.noise, seed=seed + k))
            runs.append(run_diagnosis(faulty, direction, cfg,
                                      strategy=strategy))
            k += 1
            if progress is not None:
                progress.update(1)
    return runs
