"""Diagnostic runs: motion controller -> faults -> plant -> measured pose
(noisy ground truth, or the ceiling camera's marker estimate) -> residual
generator, decision tables and hypothesis bank, and the supervisor that
asks for a second motion.

The plant may differ from the model the diagnosis uses (`plant_robot`: a
heavier or more damped robot); the diagnosis always runs on the nominal
`robot`.
"""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from diagrams.builders import (
    Actuation,
    add_actuation,
    add_camera,
    add_hypothesis_bank,
    add_plant,
    add_pose_measurement,
    collect_logs,
    export_outputs,
    exported_outputs,
    read_logs,
)
from diagrams.scenario import CameraLoopConfig, FaultConfig, WheelFaultConfig
from diagrams.simulation import SimulationConfig, make_simulator
from systems.control.diagnostic_motion import DiagnosticMotionController
from systems.diagnosis import fault_isolation as fi
from systems.diagnosis.hypothesis_bank import BankConfig, HypothesisBank
from systems.diagnosis.residuals import ResidualConfig, ResidualGenerator
from systems.model.faults import HYPOTHESES, OUTCOMES, PENDING
from systems.model.mecanum_model import MecanumModel
from systems.model.motions import DIRECTIONS, YAW, MotionConfig
from systems.model.parameters import YoubotParameters
from systems.model.validation import check
from systems.plant.slip_plant import MecanumSlipPlant
from systems.sensors.pose_sensor import PoseNoiseConfig

STRATEGIES = ("tables", "bank")
#: The output-name prefix of each strategy's isolator in the diagram.
PREFIXES = {"tables": "table", "bank": "bank"}
#: The outputs of each isolator that the diagram exports (with its prefix).
ISOLATOR_OUTPUTS = ("outcome", "fault_state", "ambiguity", "decided", "motion_request")
#: The fault kinds of the actuator fault: "loss" (no torque, the thesis's),
#: "partial" (`effectiveness` times the torque) and "locked" (the rotor is
#: stuck: the wheel cannot turn and slides when forced).
FAULT_KINDS = ("loss", "partial", "locked")


#: The first motions of a diagnosis, in the order the runs take them.
FIRST_DIRECTIONS = tuple(DIRECTIONS)


@dataclasses.dataclass
class DiagnosisConfig:
    #: The diagnoser's (nominal) parameters.
    robot: YoubotParameters = dataclasses.field(default_factory=YoubotParameters)
    #: The simulated robot's parameters; None: the same as `robot`.
    plant_robot: YoubotParameters | None = None
    motion: MotionConfig = dataclasses.field(default_factory=MotionConfig)
    #: Pose measurements: `noise` on the true pose, or with camera.enabled
    #: the marker estimate from the rendered ceiling camera (`noise` unused).
    noise: PoseNoiseConfig = dataclasses.field(default_factory=PoseNoiseConfig)
    camera: CameraLoopConfig = dataclasses.field(default_factory=CameraLoopConfig)
    residuals: ResidualConfig = dataclasses.field(default_factory=ResidualConfig)
    bank: BankConfig = dataclasses.field(default_factory=BankConfig)
    simulation: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    actuator_time_constant_s: float = 0.005
    #: The injected fault (see FAULT_KINDS) and, for "partial", the fraction
    #: of its torque a faulty wheel still delivers.
    fault_kind: str = "loss"
    effectiveness: float = 0.5
    #: Start pose (x, y [m], heading [rad]) and body velocity (ux, uy [m/s],
    #: w [rad/s], rolling) of the robot.
    start_pose: tuple = (0.0, 0.0, 0.0)
    start_velocity: tuple = (0.0, 0.0, 0.0)

    def validate(self) -> "DiagnosisConfig":
        if self.fault_kind not in FAULT_KINDS:
            raise ValueError(
                f"fault_kind = {self.fault_kind!r} is invalid: must be one of "
                f"{', '.join(FAULT_KINDS)}"
            )
        if self.fault_kind == "partial":
            check("effectiveness", self.effectiveness, "in (0, 1)", lambda v: 0 < v < 1)
        for name in ("start_pose", "start_velocity"):
            value = getattr(self, name)
            if len(value) != 3:
                raise ValueError(f"{name} must have 3 entries; got {value}")
            for v in value:
                check(name, v, "finite", lambda x: True)
        if self.plant_robot is not None:
            try:
                self.plant_robot.validate()
            except ValueError as e:
                raise ValueError(f"plant_robot.{e}") from None
        self.motion.validate()
        self.residuals.validate()
        self.bank.validate()
        self.simulation.validate()
        return self

    @property
    def simulated_robot(self) -> YoubotParameters:
        """The robot the plant simulates: `plant_robot`, else `robot`."""
        return self.plant_robot or self.robot

    @property
    def injected_effectiveness(self) -> float:
        """What a faulty wheel delivers of its torque."""
        return self.effectiveness if self.fault_kind == "partial" else 0.0

    def fault_config(self, faulty_wheels) -> FaultConfig:
        """The injected faults of one run: `faulty_wheels` fail at t = 0
        with this configuration's kind."""
        return FaultConfig(
            wheels=list(faulty_wheels),
            time_s=0.0,
            kinds=[
                WheelFaultConfig(w, self.fault_kind, self.effectiveness)
                for w in faulty_wheels
                if self.fault_kind != "loss"
            ],
        )


@dataclasses.dataclass
class DiagnosisRun:
    true_set: frozenset
    #: The true effectiveness of the faulty wheels (1 for a fault-free run).
    true_effectiveness: float
    directions: tuple
    #: "healthy", "isolated", "inconclusive" (or "pending": the run ended
    #: first, which counts as inconclusive).
    outcome: str
    #: The candidate sets left (one when isolated, () when healthy).
    candidates: tuple
    motions_used: int
    detection_delay_s: float | None
    isolation_time_s: float | None
    time: np.ndarray
    signals: dict
    #: Per motion used: the body residuals at its end (3), and the sign sets
    #: the table design reads them as (3 lists of signs).
    readings: list
    signs: list
    #: The tables' zero bands and sign thresholds (3 each) by direction.
    thresholds: dict
    #: The bank's effectiveness estimate (4) and its sigma (4), or None.
    effectiveness: np.ndarray | None = None
    effectiveness_sigma: np.ndarray | None = None
    #: The injected kind, and the wheels the bank believes locked (0/1 over
    #: wheels 1..4), or None.
    fault_kind: str = "loss"
    believed_locked: np.ndarray | None = None

    @property
    def isolated_set(self):
        return self.candidates[0] if self.outcome == "isolated" else None

    @property
    def isolated(self):
        """The faulty candidate sets (no fault left out)."""
        return tuple(c for c in self.candidates if c)

    @property
    def correct(self) -> bool:
        if not self.true_set:
            return self.outcome == "healthy"
        return self.outcome == "isolated" and self.candidates[0] == self.true_set

    @property
    def reported_healthy(self) -> bool:
        return self.outcome == "healthy"

    @property
    def effectiveness_error(self) -> float | None:
        """Largest |e_est - e| over the truly faulty wheels (None without an
        estimate or a fault)."""
        if self.effectiveness is None or not self.true_set:
            return None
        wheels = [w - 1 for w in self.true_set]
        return float(np.abs(self.effectiveness[wheels] - self.true_effectiveness).max())

    @property
    def kind_correct(self) -> bool | None:
        """Whether the bank's locked belief matches the truth on a correctly
        isolated run (None without a belief, a fault or a correct set)."""
        if self.believed_locked is None or not self.true_set or not self.correct:
            return None
        return bool(self.believed_locked.any()) == (self.fault_kind == "locked")


@dataclasses.dataclass
class DiagnosisDiagram:
    """What :func:`make_diagnosis_diagram` built.

    ``diagram`` (named "diagnosis") has no inputs. Its outputs: ``pose`` and
    ``wheel_modes`` (the plant's truth), ``measured_pose``, the residual
    generator's ``residuals``, ``body_residuals``, ``flags``, ``detected``,
    the motion controller's ``motion_index``, the hypothesis bank's
    ``log_likelihoods``, ``conclusion_log_likelihoods``, ``bank_detected``,
    ``wheel_effectiveness`` and ``effectiveness_sigma``, and for each
    isolator (prefix ``table_`` for the decision tables, ``bank_`` for the
    bank; `PREFIXES`) its `ISOLATOR_OUTPUTS` (``outcome``, ``fault_state``,
    ``ambiguity``, ``decided``, ``motion_request``). Both isolators always
    run on the same residuals and poses; the `strategy` isolator's request
    decides whether the second motion runs. `model` is the diagnosis's
    nominal model (the plant may simulate another robot); `period_s` is the
    pose measurement's sample period."""

    diagram: Diagram
    model: MecanumModel
    plant: MecanumSlipPlant
    motion: DiagnosticMotionController
    actuation: Actuation
    residuals: ResidualGenerator
    tables: fi.TableIsolator
    bank: HypothesisBank
    period_s: float

    @property
    def design(self) -> fi.TableDesign:
        """The decision tables' zero bands, sign thresholds, decision point."""
        return self.tables.design

    def isolator(self, strategy: str) -> fi.TableIsolator | HypothesisBank:
        """The isolator of `strategy` ("tables" or "bank")."""
        return {"tables": self.tables, "bank": self.bank}[strategy]

    def set_start(self, root_context: Context, pose, velocity=(0.0, 0.0, 0.0)):
        """Puts the plant at `pose`, rolling at body `velocity`, in
        `root_context`."""
        context = self.plant.GetMyMutableContextFromRoot(root_context)
        self.plant.SetPose(context, pose)
        self.plant.SetRollingVelocity(context, velocity)


def make_diagnosis_diagram(
    config: DiagnosisConfig,
    directions,
    faulty_wheels,
    strategy: str | None = None,
    start_pose=None,
    fault_class: str = "any",
) -> DiagnosisDiagram:
    """Motion controller -> fault injector -> actuators -> plant -> measured
    pose -> residual generator, table isolator and hypothesis bank.

    The measured pose comes from a NoisyPoseSensor, or with
    config.camera.enabled from the marker camera (rendered from the plant's
    pose; `start_pose`, default config.start_pose, seeds its estimator).
    The wheel encoders give the motion controller and the bank the start
    velocity. `strategy` ("tables" or "bank") picks the isolator whose
    ``motion_request`` decides whether the second motion runs (the
    supervisor); None runs the motions back to back. `fault_class` ("one",
    "two", "any") is what the table isolator assumes."""
    config.validate()
    if strategy is not None and strategy not in STRATEGIES:
        raise ValueError(f"strategy must be 'tables' or 'bank'; got {strategy!r}")
    start_pose = config.start_pose if start_pose is None else start_pose
    builder = DiagramBuilder()
    plant = add_plant(builder, config.simulated_robot)
    # The diagnosis uses the nominal model, not the plant's.
    model = MecanumModel(config.robot)
    motion = builder.AddNamedSystem(
        "diagnostic_motion",
        DiagnosticMotionController(model, directions, config.motion),
    )
    actuation = add_actuation(
        builder,
        plant,
        config.fault_config(faulty_wheels),
        config.actuator_time_constant_s,
    )
    builder.Connect(motion.GetOutputPort("torque_command"), actuation.torque_command)
    builder.Connect(
        plant.GetOutputPort("wheel_speeds"),
        motion.GetInputPort("measured_wheel_speeds"),
    )
    camera = None
    if config.camera.enabled:
        camera = add_camera(
            builder,
            plant.GetOutputPort("pose"),
            config.camera,
            start_pose,
            velocity_filter=False,
            velocity_port=plant.GetOutputPort("body_velocity"),
        )
    measurement = add_pose_measurement(
        builder, plant.GetOutputPort("pose"), config.noise, camera
    )
    period = measurement.period_s
    residuals = builder.AddNamedSystem(
        "residuals",
        ResidualGenerator(model, period, measurement.sigmas, config.residuals),
    )
    measurement.connect_to(builder, residuals)
    builder.Connect(
        motion.GetOutputPort("commanded_wheel_speeds"),
        residuals.GetInputPort("commanded_wheel_speeds"),
    )
    builder.Connect(
        motion.GetOutputPort("motion_index"), residuals.GetInputPort("motion_index")
    )
    tables = builder.AddNamedSystem(
        "table_isolator",
        fi.TableIsolator(
            model,
            directions[:2],
            config.motion,
            period,
            measurement.sigmas,
            config.residuals,
            fault_class,
        ),
    )
    builder.Connect(
        residuals.GetOutputPort("body_residuals"),
        tables.GetInputPort("body_residuals"),
    )
    builder.Connect(
        motion.GetOutputPort("motion_index"), tables.GetInputPort("motion_index")
    )
    # The bank decides where the tables do: at the end of the ramp down.
    bank = add_hypothesis_bank(
        builder,
        model,
        measurement,
        motion.GetOutputPort("torque_command"),
        dataclasses.replace(
            config.bank,
            motion_decision_s=tables.design.decision_s,
            kind_motion=YAW in directions,
        ),
        motion_index=motion.GetOutputPort("motion_index"),
        wheel_speeds=plant.GetOutputPort("wheel_speeds"),
    )
    isolators = {"tables": tables, "bank": bank}
    if strategy is not None:
        builder.Connect(
            isolators[strategy].GetOutputPort("motion_request"),
            motion.GetInputPort("motion_request"),
        )
    outputs = {
        "pose": plant.GetOutputPort("pose"),
        "wheel_modes": plant.GetOutputPort("wheel_modes"),
        "measured_pose": measurement.pose,
        "residuals": residuals.GetOutputPort("residuals"),
        "body_residuals": residuals.GetOutputPort("body_residuals"),
        "flags": residuals.GetOutputPort("flags"),
        "detected": residuals.GetOutputPort("detected"),
        "motion_index": motion.GetOutputPort("motion_index"),
        "log_likelihoods": bank.GetOutputPort("log_likelihoods"),
        "conclusion_log_likelihoods": bank.GetOutputPort("conclusion_log_likelihoods"),
        "bank_detected": bank.GetOutputPort("detected"),
        "wheel_effectiveness": bank.GetOutputPort("wheel_effectiveness"),
        "effectiveness_sigma": bank.GetOutputPort("effectiveness_sigma"),
        "bank_wheel_locked": bank.GetOutputPort("wheel_locked"),
    }
    for name, isolator in isolators.items():
        for port in ISOLATOR_OUTPUTS:
            outputs[f"{PREFIXES[name]}_{port}"] = isolator.GetOutputPort(port)
    export_outputs(builder, outputs)
    diagram = builder.Build()
    diagram.set_name("diagnosis")
    return DiagnosisDiagram(
        diagram, model, plant, motion, actuation, residuals, tables, bank, period
    )


#: The outputs of the diagnosis diagram that the runs log.
LOGGED_OUTPUTS = (
    "pose",
    "wheel_modes",
    "measured_pose",
    "residuals",
    "body_residuals",
    "flags",
    "detected",
    "motion_index",
    "log_likelihoods",
    "conclusion_log_likelihoods",
    "bank_detected",
    "wheel_effectiveness",
    "table_outcome",
    "table_fault_state",
    "bank_outcome",
    "bank_fault_state",
)


def _simulate(
    config, directions, faulty_wheels, strategy, start_pose, fault_class
) -> tuple[DiagnosisDiagram, Context, np.ndarray, dict]:
    """Builds and simulates one diagnosis (every motion, and two samples'
    margin for the last decision), logging `LOGGED_OUTPUTS` at the
    measurement rate. Returns the diagram, the root context, the log times
    and the logged signals."""
    start_pose = config.start_pose if start_pose is None else start_pose
    built = make_diagnosis_diagram(
        config, directions, faulty_wheels, strategy, start_pose, fault_class
    )
    builder = DiagramBuilder()
    builder.AddSystem(built.diagram)
    outputs = exported_outputs(built.diagram)
    loggers = collect_logs(
        builder, {name: outputs[name] for name in LOGGED_OUTPUTS}, built.period_s
    )
    simulator = make_simulator(builder.Build(), config.simulation)
    context = simulator.get_mutable_context()
    built.set_start(context, start_pose, config.start_velocity)
    simulator.AdvanceTo(len(directions) * config.motion.duration_s + 0.1)
    logs = read_logs(loggers, context)
    return built, context, logs.time, logs.signals


def _thresholds(design: fi.TableDesign) -> dict:
    return {
        d: {
            "zero_band": design.directions[d].zero_band.tolist(),
            "sign_threshold": [
                v if math.isfinite(v) else None
                for v in design.directions[d].sign_threshold.tolist()
            ],
        }
        for d in design.directions
    }


def _result(strategy, built, context, t, signals, faulty_wheels, config, directions):
    """The DiagnosisRun of `strategy`'s isolator in a simulated diagnosis."""
    prefix = PREFIXES[strategy]
    diagram_context = built.diagram.GetMyContextFromRoot(context)

    def output(name):
        return built.diagram.GetOutputPort(f"{prefix}_{name}").Eval(diagram_context)

    code = int(output("outcome")[0])
    outcome = OUTCOMES[code]
    mask = output("ambiguity")
    candidates = tuple(frozenset(h) for h, a in zip(HYPOTHESES, mask) if a)
    if outcome == "healthy":
        candidates = (frozenset(),)
    isolator = built.isolator(strategy)
    when = isolator.decision_time(isolator.GetMyContextFromRoot(context))
    isolation = float(when) if outcome == "isolated" and math.isfinite(when) else None
    used = sorted({int(m) for m in signals["motion_index"][:, 0] if m >= 0})
    if code != PENDING:
        # The motions that ran up to the decision.
        before = signals["motion_index"][t <= when + 1e-9, 0]
        used = sorted({int(m) for m in before if m >= 0})
    readings, signs = [], []
    design = built.design
    for k in used:
        rows = np.flatnonzero(signals["motion_index"][:, 0] == k)
        # The mean of the samples the tables read at the decision point.
        end = np.searchsorted(t, t[rows[0]] + design.decision_s - 1e-9)
        window = signals["body_residuals"][
            max(0, end - design.config.persistence_samples) : end
        ]
        reading = window.mean(axis=0)
        readings.append(reading.tolist())
        signs.append([sorted(s) for s in design.read(directions[k], reading)])
    detected = signals["detected" if strategy == "tables" else "bank_detected"]
    first = np.flatnonzero(detected[:, 0] != 0)
    detection = float(t[first[0]]) if first.size else None
    effectiveness = sigma = locked = None
    if strategy == "bank":
        locked = np.array(
            built.diagram.GetOutputPort("bank_wheel_locked").Eval(diagram_context)
        )
        effectiveness = np.array(
            built.diagram.GetOutputPort("wheel_effectiveness").Eval(diagram_context)
        )
        sigma = np.array(
            built.diagram.GetOutputPort("effectiveness_sigma").Eval(diagram_context)
        )
    true_set = frozenset(int(w) for w in faulty_wheels)
    return DiagnosisRun(
        true_set,
        config.injected_effectiveness if true_set else 1.0,
        tuple(directions[: len(used)]),
        outcome,
        candidates,
        len(used),
        detection,
        isolation,
        t,
        signals,
        readings,
        signs,
        _thresholds(design),
        effectiveness,
        sigma,
        config.fault_kind if true_set else "loss",
        locked,
    )


def run_diagnosis(
    faulty_wheels,
    first_direction: str,
    config: DiagnosisConfig | None = None,
    start_pose=None,
    strategy: str = "tables",
    fault_class: str = "any",
) -> DiagnosisRun:
    """One diagnosis: motion 1 in `first_direction`; the isolator asks for
    the orthogonal motion 2 only when motion 1 leaves candidates open; the
    bank asks for a turn when it has isolated a set but cannot tell whether
    it is locked.

    `strategy` "tables": the thesis's Table 3-3 on the residuals at the end
    of each motion (`TableIsolator`; `fault_class` "one" uses Table 3-2,
    "two" keeps only pairs). "bank": the hypothesis bank at the same
    decision points. `start_pose` None: config.start_pose."""
    config = config or DiagnosisConfig()
    directions = (first_direction, fi.second_motion(first_direction))
    if strategy == "bank":
        directions += (YAW,)  # the turn, when the bank asks locked or lost
    built, context, t, signals = _simulate(
        config, directions, faulty_wheels, strategy, start_pose, fault_class
    )
    return _result(
        strategy, built, context, t, signals, faulty_wheels, config, directions
    )


def false_alarm_run(
    config: DiagnosisConfig, seed: int = 0, first_direction: str = "1a"
) -> dict:
    """A fault-free diagnosis (both motions, back to back) with its own
    noise seed, read by both strategies: an alarm is any outcome other
    than healthy."""
    config = dataclasses.replace(
        config, noise=dataclasses.replace(config.noise, seed=seed)
    )
    directions = (first_direction, fi.second_motion(first_direction))
    built, context, t, signals = _simulate(config, directions, (), None, None, "any")
    out = {"seed": seed, "first_direction": first_direction}
    for strategy in STRATEGIES:
        run = _result(strategy, built, context, t, signals, (), config, directions)
        prefix = PREFIXES[strategy]
        out[f"{prefix}_outcome"] = run.outcome
        out[f"{prefix}_alarm"] = run.outcome != "healthy"
        out[f"{prefix}_candidates"] = [sorted(c) for c in run.candidates]
    out["max_abs_body_residuals"] = (
        np.abs(signals["body_residuals"]).max(axis=0).tolist()
    )
    return out


def matrix_calls(
    strategy: str,
    config: DiagnosisConfig | None = None,
    seed: int = 0,
    directions=FIRST_DIRECTIONS,
    start_headings=None,
) -> list:
    """The runs of :func:`run_matrix` as (run_diagnosis, args) pairs, for
    `diagrams.parallel.run_calls`."""
    config = config or DiagnosisConfig()
    calls = []
    for direction in directions:
        for faulty in HYPOTHESES:
            k = len(calls)
            cfg = dataclasses.replace(
                config, noise=dataclasses.replace(config.noise, seed=seed + k)
            )
            start = None
            if start_headings is not None:
                start = _with_heading(config, start_headings[k % len(start_headings)])
            calls.append((run_diagnosis, (faulty, direction, cfg, start, strategy)))
    return calls


def false_alarm_calls(
    config: DiagnosisConfig, runs: int, seed: int = 0, start_headings=None
) -> list:
    """`runs` fault-free runs (:func:`false_alarm_run`, seeds seed + 1000 +
    k, the first directions in turn) as (function, args) pairs;
    `start_headings` (rad), if given, holds run k's start heading."""
    n = len(FIRST_DIRECTIONS)
    calls = []
    for k in range(runs):
        cfg = config
        if start_headings is not None:
            start = _with_heading(config, start_headings[k])
            cfg = dataclasses.replace(config, start_pose=start)
        calls.append((false_alarm_run, (cfg, seed + 1000 + k, FIRST_DIRECTIONS[k % n])))
    return calls


def describe_call(call) -> dict:
    """What a call of `matrix_calls` or `false_alarm_calls` runs: strategy,
    fault set and first direction, or the false-alarm run's seed."""
    function, args = call
    if function is run_diagnosis:
        faulty, direction, _, _, strategy = args
        return {"strategy": strategy, "faulty": list(faulty), "direction": direction}
    _, seed, direction = args
    return {"false_alarm_seed": seed, "direction": direction}


def _with_heading(config: DiagnosisConfig, heading: float) -> tuple:
    """The config's start position with `heading` [rad]."""
    return (config.start_pose[0], config.start_pose[1], heading)


def run_matrix(
    strategy: str,
    config: DiagnosisConfig | None = None,
    seed: int = 0,
    directions=FIRST_DIRECTIONS,
    progress=None,
    stop=None,
    start_headings=None,
):
    """Every fault set (and the fault-free case) from every first
    direction, in this process; the pose noise seed differs per run.
    `start_headings` (rad), if given, is cycled through the runs (otherwise
    config.start_pose). `stop` (a callable, read before each run) ends the
    matrix early: the runs done are returned."""
    from diagrams.parallel import run_calls

    calls = matrix_calls(strategy, config, seed, directions, start_headings)
    results = run_calls(calls, workers=1, progress=progress, stop=stop)
    return [run for run in results if run is not None]
