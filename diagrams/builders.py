"""The parts the project's diagrams are made of.

Each `add_*(builder, ...)` adds one part to a `DiagramBuilder` and returns
what it added (the convention of manipulation's `station.py`): the plant,
the one actuation chain (fault injector and wheel actuators, shared by the
closed loop and the diagnosis diagram), the one pose measurement (noisy
ground truth or the ceiling camera), the fault-state sources and the
loggers. `diagrams.closed_loop` and `diagrams.diagnosis` assemble them into
named diagrams with exported ports.
"""

import dataclasses
from collections.abc import Mapping

from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    InputPort,
    OutputPort,
)
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from diagrams.analysis.logs import Logs
from diagrams.scenario import (
    CameraLoopConfig,
    FaultConfig,
    ScenarioConfig,
    WorkspaceConfig,
)
from systems.control.excitation import ExcitationLaw
from systems.control.navigation_controller import NavigationFunctionController
from systems.diagnosis.command_integral import CommandIntegral
from systems.diagnosis.excitation_planner import ExcitationPlanner
from systems.diagnosis.hypothesis_bank import BankConfig, HypothesisBank
from systems.diagnosis.oracle import FaultOracle
from systems.model.mecanum_model import MecanumModel
from systems.model.parameters import YoubotParameters
from systems.plant.actuators import (
    ProgressTrigger,
    WheelActuators,
    WheelFaultInjector,
    add_wheel_actuation,
)
from systems.plant.slip_plant import MecanumSlipPlant
from systems.sensors.odometry import WheelOdometry
from systems.sensors.pose_sensor import NoisyPoseSensor, PoseNoiseConfig
from vision.camera_loop import MarkerCameraHandles, add_marker_camera
from vision.estimator import MEASUREMENT_SIGMAS

#: The plant's outputs that the closed loop, simulated or on hardware, exports
#: (the true state; on hardware what the robot reports).
PLANT_OUTPUTS = (
    "pose",
    "body_velocity",
    "wheel_speeds",
    "wheel_angles",
    "contact_forces",
    "slip_velocities",
    "wheel_modes",
)


def add_plant(builder: DiagramBuilder, params: YoubotParameters) -> MecanumSlipPlant:
    """The slip plant, named "plant"."""
    return builder.AddNamedSystem("plant", MecanumSlipPlant(params))


@dataclasses.dataclass
class Actuation:
    """What :func:`add_actuation` added: ``torque_command`` ->
    WheelFaultInjector -> WheelActuators -> the plant's ``applied_torque``,
    the plant's wheel speeds into the motors (their torque falls with speed)
    and, when a fault locks a wheel, the injector's ``wheel_locked`` into the
    plant."""

    injector: WheelFaultInjector
    actuators: WheelActuators

    @property
    def torque_command(self) -> InputPort:
        """Where the controller's ``torque_command`` goes in."""
        return self.injector.GetInputPort("torque_command")

    @property
    def applied_torque(self) -> OutputPort:
        """The torque the motors apply to the wheels (the plant's input)."""
        return self.actuators.GetOutputPort("applied_torque")


def add_actuation(
    builder: DiagramBuilder,
    plant: MecanumSlipPlant,
    faults: FaultConfig,
    time_constant_s: float,
    motion=None,
) -> Actuation:
    """The actuator faults of `faults` (their kinds: loss, partial, locked)
    and the wheel actuators (current loop of time constant
    `time_constant_s`, then the motor curve of the plant's parameters),
    driving `plant`. Faults timed by `faults.progress` need `motion`: (start,
    goal, check period [s]), the run's start and goal poses and the
    controller's sample period."""
    progress = None
    if faults.progress is not None:
        if motion is None:
            raise ValueError(
                "faults.progress: this diagram has no start and goal to "
                "measure progress by; give faults.time_s"
            )
        start, goal, period_s = motion
        progress = ProgressTrigger(faults.progress, tuple(start), tuple(goal), period_s)
    injector, actuators = add_wheel_actuation(
        builder,
        plant,
        faults.wheel_faults(),
        faults.fixed_time_s(),
        time_constant_s,
        progress,
    )
    return Actuation(injector, actuators)


def add_wheel_odometry(
    builder: DiagramBuilder, model: MecanumModel, wheel_speeds: OutputPort
) -> WheelOdometry:
    """The drive's velocity feedback, named "odometry": the body velocity of
    the measured `wheel_speeds` (connect its wheel_locked input to the
    diagnosis's belief)."""
    odometry = builder.AddNamedSystem("odometry", WheelOdometry(model))
    builder.Connect(wheel_speeds, odometry.GetInputPort("wheel_speeds"))
    return odometry


def add_navigation_controller(
    builder: DiagramBuilder,
    scenario: ScenarioConfig,
    model: MecanumModel,
    pose_feedback: bool | None = None,
) -> NavigationFunctionController:
    """The scenario's Navigation-Function controller, named "controller",
    with the gains of its feedback (`ScenarioConfig.controller_config`);
    raises ValueError if the scenario's start is not a valid start."""
    controller = builder.AddNamedSystem(
        "controller",
        NavigationFunctionController(
            model,
            scenario.workspace.build(),
            scenario.goal,
            scenario.controller_config(pose_feedback),
            control_heading=scenario.control_heading,
            allow_blocked_passages=scenario.workspace.allow_blocked_passages,
            # The safety filter's latency: the camera's and the actuators' lag.
            feedback_latency_s=scenario.actuator_time_constant_s
            + (scenario.camera.latency_s if scenario.camera.enabled else 0.0),
            excitation_law=ExcitationLaw(model, scenario.excitation)
            if scenario.diagnosis == "bank" and scenario.excitation.enabled
            else None,
        ),
    )
    controller.check_start(scenario.start)
    return controller


#: The hypothesis bank's outputs that a closed loop logs: its evidence (for
#: the diagnosis figure: why and when it decided, while it could not) and
#: its outcome.
BANK_LOGGED_OUTPUTS = (
    "log_likelihoods",
    "conclusion_log_likelihoods",
    "ambiguity",
    "outcome",
    "detected",
    "locked_confidence",
)


def diagnosis_outputs(bank: HypothesisBank, planner) -> dict:
    """{name: port} of what a closed loop logs of its bank
    (`BANK_LOGGED_OUTPUTS`) and of its excitation planner (its plan, as
    ``excitation``; None: no planner)."""
    outputs = {name: bank.GetOutputPort(name) for name in BANK_LOGGED_OUTPUTS}
    if planner is not None:
        outputs["excitation"] = planner.GetOutputPort("excitation")
    return outputs


def add_excitation_planner(
    builder: DiagramBuilder,
    scenario: ScenarioConfig,
    bank: HypothesisBank,
    controller: NavigationFunctionController,
) -> ExcitationPlanner | None:
    """The diagnostic excitations between `bank` and `controller` (named
    "excitation_planner"), when the controller drives them
    (`add_navigation_controller`: the bank diagnoses and
    `scenario.excitation` is enabled); else None."""
    law = controller.excitation_law
    if law is None:
        return None
    planner = builder.AddNamedSystem(
        "excitation_planner",
        ExcitationPlanner(
            bank,
            law,
            scenario.workspace.build(),
            scenario.robot.robot_radius_m,
            scenario.goal,
            controller.wheel_speed_cap_radps,
            scenario.position_tolerance_m,
            scenario.heading_tolerance_rad if scenario.control_heading else None,
        ),
    )
    for name in (
        "filter_means",
        "log_likelihoods",
        "outcome",
        "detected",
        "fault_state",
        "unusable_wheels",
        "believed_effectiveness",
    ):
        builder.Connect(bank.GetOutputPort(name), planner.GetInputPort(name))
    builder.Connect(
        planner.GetOutputPort("excitation"), controller.GetInputPort("excitation")
    )
    builder.Connect(
        planner.GetOutputPort("excitation_state"), bank.GetInputPort("excitation")
    )
    return planner


def add_camera(
    builder: DiagramBuilder,
    true_pose: OutputPort,
    camera: CameraLoopConfig,
    initial_pose,
    workspace: WorkspaceConfig | None = None,
    velocity_filter: bool = True,
    velocity_port: OutputPort | None = None,
) -> MarkerCameraHandles:
    """Scene, ceiling camera, imaging, marker pose estimator (and velocity
    filter) after `true_pose` (the plant's pose), set up by `camera`:
    nothing downstream reads the ground truth. `velocity_port` (the plant's
    true body velocity) blurs the frames over the exposure. `workspace` adds
    its wall and obstacles to the rendered scene; `initial_pose` seeds the
    estimator."""
    return add_marker_camera(
        builder,
        true_pose,
        camera.sensor,
        imaging=camera.imaging,
        velocity_output_port=velocity_port,
        latency_s=camera.latency_s,
        faults=camera.detection_faults,
        initial_pose=tuple(initial_pose),
        velocity_filter=velocity_filter,
        wall_radius_m=None if workspace is None else workspace.radius,
        obstacles=()
        if workspace is None
        else tuple((o.center[0], o.center[1], o.radius) for o in workspace.obstacles),
    )


@dataclasses.dataclass
class PoseMeasurement:
    """The measured pose a diagnosis reads: its port, the validity port (None:
    always valid), the sample period [s] and the noise (position [m],
    heading [rad]) that its consumers should assume."""

    pose: OutputPort
    valid: OutputPort | None
    period_s: float
    sigmas: tuple[float, float]

    def connect_to(self, builder: DiagramBuilder, system):
        """Feeds `system`'s "measured_pose" (and "valid") inputs."""
        builder.Connect(self.pose, system.GetInputPort("measured_pose"))
        if self.valid is not None:
            builder.Connect(self.valid, system.GetInputPort("valid"))

    def bank_config(self, base: BankConfig | None = None) -> BankConfig:
        """`base` with this measurement's noise."""
        return dataclasses.replace(
            base or BankConfig(),
            position_sigma_m=self.sigmas[0],
            heading_sigma_rad=self.sigmas[1],
        )


def add_pose_measurement(
    builder: DiagramBuilder,
    true_pose: OutputPort,
    noise: PoseNoiseConfig | None = None,
    camera: MarkerCameraHandles | None = None,
) -> PoseMeasurement:
    """The marker estimator of `camera` (already in `builder`), or without
    one a NoisyPoseSensor with `noise` added after `true_pose`."""
    if camera is not None:
        estimator = camera.estimator
        return PoseMeasurement(
            estimator.GetOutputPort("pose"),
            estimator.GetOutputPort("valid"),
            estimator.period_s,
            MEASUREMENT_SIGMAS,
        )
    noise = noise or PoseNoiseConfig()
    sensor = builder.AddNamedSystem("pose_sensor", NoisyPoseSensor(noise))
    builder.Connect(true_pose, sensor.GetInputPort("true_pose"))
    # A noise-free sensor still needs positive sigmas in the filters.
    return PoseMeasurement(
        sensor.GetOutputPort("measured_pose"),
        None,
        sensor.period_s,
        (max(noise.position_sigma_m, 1e-4), max(noise.heading_sigma_rad, 1e-4)),
    )


def add_fault_oracle(
    builder: DiagramBuilder, faults: FaultConfig, actuation: Actuation | None = None
) -> FaultOracle:
    """The injected faults (the faulty set, each wheel's effectiveness and
    lock), reported `faults.oracle_delay_s` after they strike: after the
    fixed time, or, for faults timed by the motion (`faults.progress`), after
    the strike time that `actuation`'s injector outputs (required then)."""
    oracle = builder.AddNamedSystem(
        "fault_oracle",
        FaultOracle(
            faults.wheel_faults(), faults.fixed_time_s(), faults.oracle_delay_s
        ),
    )
    if faults.fixed_time_s() is None:
        if actuation is None:
            raise ValueError(
                "add_fault_oracle: faults timed by progress need the actuation "
                "whose injector times them"
            )
        builder.Connect(
            actuation.injector.GetOutputPort("fault_time"),
            oracle.GetInputPort("fault_time"),
        )
    return oracle


def add_hypothesis_bank(
    builder: DiagramBuilder,
    model: MecanumModel,
    measurement: PoseMeasurement,
    torque_command: OutputPort,
    config: BankConfig | None = None,
    motion_index: OutputPort | None = None,
    wheel_speeds: OutputPort | None = None,
    command_period_s: float | None = None,
    command_lag_s: float = 0.0,
) -> HypothesisBank:
    """The hypothesis bank on `measurement` (with its noise) and the
    commanded `torque_command` (before any fault); `motion_index` (a
    diagnostic motion controller's) makes it decide at each motion's
    decision point and ask for a further motion; `wheel_speeds` (the wheel
    encoders) give its filters the start velocity (unconnected: rest);
    `command_period_s` (the period of a zero-order-hold `torque_command`,
    the navigation controller's) gives it the command's running integral
    through the actuators' lag `command_lag_s` (a `CommandIntegral` named
    "torque_integral"), so that its filters step under the mean torque
    applied between two pose samples."""
    bank = builder.AddNamedSystem(
        "hypothesis_bank",
        HypothesisBank(model, measurement.period_s, measurement.bank_config(config)),
    )
    measurement.connect_to(builder, bank)
    builder.Connect(torque_command, bank.GetInputPort("torque_command"))
    if command_period_s is not None:
        integral = builder.AddNamedSystem(
            "torque_integral", CommandIntegral(4, command_period_s, command_lag_s)
        )
        builder.Connect(torque_command, integral.get_input_port())
        builder.Connect(
            integral.get_output_port(), bank.GetInputPort("torque_integral")
        )
    if motion_index is not None:
        builder.Connect(motion_index, bank.GetInputPort("motion_index"))
    if wheel_speeds is not None:
        builder.Connect(wheel_speeds, bank.GetInputPort("measured_wheel_speeds"))
    return bank


def export_outputs(builder: DiagramBuilder, ports: Mapping[str, OutputPort]):
    """Exports each port under its key."""
    for name, port in ports.items():
        builder.ExportOutput(port, name)


def exported_outputs(diagram: Diagram) -> dict[str, OutputPort]:
    """The diagram's output ports by name."""
    return {
        diagram.get_output_port(i).get_name(): diagram.get_output_port(i)
        for i in range(diagram.num_output_ports())
    }


@dataclasses.dataclass(frozen=True)
class PortLogs:
    """What :func:`collect_logs` added: one ``VectorLogSink`` behind a
    ``Multiplexer`` of the logged ports, and where each port's entries sit
    in its samples. (A logger per port costs a publish event per port and
    sample, and the simulator asks each for its next event time at every
    step: 4 % of a closed loop's instructions, of the 12 % its logging
    adds.)"""

    logger: VectorLogSink
    columns: dict[str, slice]


def collect_logs(
    builder: DiagramBuilder,
    ports: Mapping[str, OutputPort],
    period_s: float | None,
) -> PortLogs:
    """Logs the vector `ports` (by name): every `period_s` seconds, or with
    None at every integrator step (and so at every mode switch)."""
    columns, start = {}, 0
    for name, port in ports.items():
        columns[name] = slice(start, start + port.size())
        start += port.size()
    stack = builder.AddSystem(Multiplexer([port.size() for port in ports.values()]))
    for i, port in enumerate(ports.values()):
        builder.Connect(port, stack.get_input_port(i))
    kwargs = {} if period_s is None else {"publish_period": period_s}
    return PortLogs(
        LogVectorOutput(stack.get_output_port(), builder, **kwargs), columns
    )


def log_final_sample(simulator, logs: PortLogs):
    """Adds a sample at the simulator's current time (unless the log holds
    one there already): the end of a run stopped between two log periods."""
    root = simulator.get_context()
    times = logs.logger.FindLog(root).sample_times()
    if times.size == 0 or times[-1] < root.get_time():
        logs.logger.ForcedPublish(logs.logger.GetMyContextFromRoot(root))


def read_logs(logs: PortLogs, root_context: Context, **records) -> Logs:
    """The logged signals (time-major) of a simulation, with `records`."""
    log = logs.logger.FindLog(root_context)
    data = log.data()
    signals = {name: data[rows].T.copy() for name, rows in logs.columns.items()}
    return Logs(log.sample_times(), signals, dict(records))
