"""The closed loop split at the robot's driver, over LCM (README "Running on
a robot").

- `make_drive_loop` (the ``drive`` process): the controller (with the
  gains for pose feedback, `ScenarioConfig.controller_config`), the
  hypothesis bank (or the oracle), a pose filter and the wheel odometry, as
  in `diagrams.closed_loop.make_closed_loop`; the plant and the pose source
  are replaced by subscribers (``MECANUM_POSE``, ``MECANUM_WHEEL_STATUS``),
  the torque command goes out on ``MECANUM_WHEEL_COMMAND``. The controller
  reads the filtered pose and the body velocity of the encoders
  (`systems.sensors.odometry`, without the wheels the diagnosis believes
  locked); the bank reads the pose samples. It exports the closed loop's
  port names (``pose`` and ``body_velocity`` are that feedback;
  ``contact_forces``, ``slip_velocities`` and ``wheel_modes``, which no
  encoder measures, are zeros) and ``pose_ok``, ``command_holding``,
  ``robot_status``.
- `make_robot` (the ``robot`` process, the simulated base as hardware): the
  plant, the motors and the scenario's faults, a noisy pose source; it
  publishes the pose and the wheel status and takes the wheel commands
  through the driver's watchdog (`systems.bridge.converters.CommandReceiver`).
- `run_lockstep`: both in one process on one ``DrakeLcm("memq://")``, advanced
  alternately (the tests').
- `run_robot`, `run_drive`: one side each, paced to real time (the
  commands').
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import Diagram, DiagramBuilder, EventStatus
from pydrake.systems.lcm import (
    LcmInterfaceSystem,
    LcmPublisherSystem,
    LcmSubscriberSystem,
)
from pydrake.systems.primitives import ConstantVectorSource

from diagrams.analysis.logs import Logs
from diagrams.analysis.scenario import REST_SPEED_MPS, RestClock
from diagrams.builders import (
    PLANT_OUTPUTS,
    PoseMeasurement,
    add_actuation,
    add_excitation_planner,
    add_fault_oracle,
    add_hypothesis_bank,
    add_navigation_controller,
    add_plant,
    add_pose_measurement,
    add_wheel_odometry,
    collect_logs,
    diagnosis_outputs,
    export_outputs,
    exported_outputs,
    log_final_sample,
    read_logs,
)
from diagrams.scenario import ScenarioConfig
from diagrams.simulation import make_simulator
from systems.bridge.converters import (
    COMMAND_CHANNEL,
    POSE_CHANNEL,
    STATUS_CHANNEL,
    CommandEncoder,
    CommandReceiver,
    PoseEncoder,
    PoseReceiver,
    TolerantSerializer,
    WheelStatusEncoder,
    WheelStatusReceiver,
    stop_message,
)
from systems.bridge.mecanum_lcm import pose_t, wheel_command_t, wheel_status_t
from systems.diagnosis.hypothesis_bank import HypothesisBank
from systems.model.mecanum_model import MecanumModel
from systems.plant.slip_plant import MecanumSlipPlant, add_state_selector
from systems.sensors.pose_sensor import PoseNoiseConfig
from vision.velocity_filter import PoseVelocityEstimator, VelocityFilterConfig

#: The robot's wheel status rate [Hz].
STATUS_RATE_HZ = 100.0
#: Publish offset after the sample a message carries (Drake publishes at t
#: before the updates at t): the pose after the sensor's sample, the command
#: after the controller's [s].
PUBLISH_OFFSET_S = 0.001
#: The plant's outputs that no encoder measures (zeros in the drive's logs).
_UNMEASURED = ("contact_forces", "slip_velocities", "wheel_modes")


def _subscriber(builder, lcm, channel, lcm_type, name):
    serializer = TolerantSerializer(lcm_type)
    sub = builder.AddNamedSystem(
        name, LcmSubscriberSystem(channel, serializer, lcm, 0.0)
    )
    return sub, serializer


def _publisher(builder, lcm, channel, lcm_type, name, period_s, offset_s):
    return builder.AddNamedSystem(
        name,
        LcmPublisherSystem(
            channel=channel,
            serializer=TolerantSerializer(lcm_type),
            lcm=lcm,
            publish_period=period_s,
            publish_offset=offset_s,
        ),
    )


# ------------------------------------------------------------------- drive
@dataclasses.dataclass
class DriveLoop:
    """What `make_drive_loop` built: the diagram (no inputs; see the module
    doc for its outputs), the robot model, its parts, and the serializers
    (their ``rejected`` counts) by channel."""

    diagram: Diagram
    model: MecanumModel
    controller: object
    fault_state_source: object
    pose_receiver: PoseReceiver
    status_receiver: WheelStatusReceiver
    encoder: CommandEncoder
    serializers: dict

    def link_stats(self) -> dict:
        return {
            POSE_CHANNEL: self.pose_receiver.stats.summary(
                self.serializers[POSE_CHANNEL].rejected
            ),
            STATUS_CHANNEL: self.status_receiver.stats.summary(
                self.serializers[STATUS_CHANNEL].rejected
            ),
        }


def pose_noise(scenario: ScenarioConfig) -> PoseNoiseConfig:
    """The pose source's noise (the one-process simulation's sensor)."""
    del scenario
    return PoseNoiseConfig()


def drive_velocity_filter_config(noise: PoseNoiseConfig) -> VelocityFilterConfig:
    """The drive's velocity filter on poses with `noise` (and the one-process
    simulation's that models the drive's feedback)."""
    return VelocityFilterConfig(
        period_s=1.0 / noise.rate_hz,
        position_noise_m=max(noise.position_sigma_m, 1e-4),
        heading_noise_rad=max(noise.heading_sigma_rad, 1e-4),
    )


def make_drive_loop(
    scenario: ScenarioConfig, lcm, wall_clock: bool = False
) -> DriveLoop:
    """The drive's diagram on `lcm` (a DrakeLcm); see the module doc."""
    scenario.validate()
    builder = DiagramBuilder()
    lcm_system = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    model = MecanumModel(scenario.robot)
    controller = add_navigation_controller(builder, scenario, model, pose_feedback=True)
    noise = pose_noise(scenario)
    pose_sub, pose_ser = _subscriber(
        builder, lcm_system, POSE_CHANNEL, pose_t, "pose_sub"
    )
    status_sub, status_ser = _subscriber(
        builder, lcm_system, STATUS_CHANNEL, wheel_status_t, "status_sub"
    )
    pose_rx = builder.AddNamedSystem(
        "pose_receiver", PoseReceiver(scenario.start, wall_clock=wall_clock)
    )
    status_rx = builder.AddNamedSystem(
        "status_receiver", WheelStatusReceiver(wall_clock=wall_clock)
    )
    builder.Connect(pose_sub.get_output_port(), pose_rx.GetInputPort("message"))
    builder.Connect(status_sub.get_output_port(), status_rx.GetInputPort("message"))
    period = 1.0 / noise.rate_hz
    vfilter = builder.AddNamedSystem(
        "velocity_filter",
        PoseVelocityEstimator(drive_velocity_filter_config(noise)),
    )
    for name in ("pose", "valid", "timestamp"):
        builder.Connect(pose_rx.GetOutputPort(name), vfilter.GetInputPort(name))
    # The velocity from the encoders, the pose from the pose source.
    odometry = add_wheel_odometry(
        builder, model, status_rx.GetOutputPort("wheel_speeds")
    )
    builder.Connect(vfilter.GetOutputPort("pose"), controller.GetInputPort("pose"))
    builder.Connect(
        odometry.GetOutputPort("body_velocity"),
        controller.GetInputPort("body_velocity"),
    )
    torque = controller.GetOutputPort("torque_command")
    control_period = controller.period_s
    encoder = builder.AddNamedSystem(
        "command_encoder",
        CommandEncoder(control_period, PUBLISH_OFFSET_S, wall_clock=wall_clock),
    )
    builder.Connect(torque, encoder.GetInputPort("torque_command"))
    builder.Connect(pose_rx.GetOutputPort("pose_ok"), encoder.GetInputPort("pose_ok"))
    if scenario.diagnosis == "bank":
        measurement = PoseMeasurement(
            pose_rx.GetOutputPort("pose"),
            pose_rx.GetOutputPort("valid"),
            period,
            (max(noise.position_sigma_m, 1e-4), max(noise.heading_sigma_rad, 1e-4)),
        )
        source = add_hypothesis_bank(
            builder,
            model,
            measurement,
            # what the wheels were asked for: zero while holding
            encoder.GetOutputPort("torque_sent"),
            command_period_s=controller.period_s,
            command_lag_s=scenario.actuator_time_constant_s,
        )
        planner = add_excitation_planner(builder, scenario, source, controller)
        beliefs = {
            "fault_state": "unusable_wheels",
            "wheel_effectiveness": "believed_effectiveness",
            "wheel_locked": "wheel_locked",
        }
    else:
        source = add_fault_oracle(builder, scenario.faults)
        beliefs = {n: n for n in ("fault_state", "wheel_effectiveness", "wheel_locked")}
    for controller_input, source_output in beliefs.items():
        builder.Connect(
            source.GetOutputPort(source_output),
            controller.GetInputPort(controller_input),
        )
    builder.Connect(
        source.GetOutputPort("wheel_locked"), odometry.GetInputPort("wheel_locked")
    )
    publisher = _publisher(
        builder,
        lcm_system,
        COMMAND_CHANNEL,
        wheel_command_t,
        "command_pub",
        control_period,
        PUBLISH_OFFSET_S,
    )
    builder.Connect(encoder.GetOutputPort("message"), publisher.get_input_port())
    outputs = {
        "pose": vfilter.GetOutputPort("pose"),
        "body_velocity": odometry.GetOutputPort("body_velocity"),
        "wheel_speeds": status_rx.GetOutputPort("wheel_speeds"),
        "wheel_angles": status_rx.GetOutputPort("wheel_angles"),
    }
    sizes = MecanumSlipPlant(scenario.robot)
    for name in _UNMEASURED:
        size = sizes.GetOutputPort(name).size()
        outputs[name] = builder.AddNamedSystem(
            f"unmeasured_{name}", ConstantVectorSource(np.zeros(size))
        ).get_output_port()
    outputs["applied_torque"] = status_rx.GetOutputPort("applied_torque")
    outputs["torque_command"] = torque
    outputs["safety"] = controller.GetOutputPort("safety")
    outputs["fault_state"] = source.GetOutputPort("fault_state")
    if isinstance(source, HypothesisBank):
        outputs.update(diagnosis_outputs(source, planner))
    outputs["measured_pose"] = pose_rx.GetOutputPort("pose")
    outputs["pose_ok"] = pose_rx.GetOutputPort("pose_ok")
    outputs["command_holding"] = encoder.GetOutputPort("holding")
    outputs["robot_status"] = status_rx.GetOutputPort("status")
    export_outputs(builder, outputs)
    diagram = builder.Build()
    diagram.set_name(f"{scenario.name}_drive")
    return DriveLoop(
        diagram,
        model,
        controller,
        source,
        pose_rx,
        status_rx,
        encoder,
        {POSE_CHANNEL: pose_ser, STATUS_CHANNEL: status_ser},
    )


# ------------------------------------------------------------------- robot
@dataclasses.dataclass
class Robot:
    """What `make_robot` built: the diagram (no inputs; outputs: the plant's
    `PLANT_OUTPUTS`, ``applied_torque``,
    ``torque_command`` (the driver's: received or braking), ``fault_state``
    (the injected truth), ``safe_state``, ``measured_pose``), the plant, the
    actuation, the command receiver and its serializer."""

    diagram: Diagram
    plant: MecanumSlipPlant
    actuation: object
    receiver: CommandReceiver
    serializer: TolerantSerializer

    def set_start(self, root_context, pose):
        self.plant.SetPose(self.plant.GetMyMutableContextFromRoot(root_context), pose)

    def link_stats(self) -> dict:
        return {COMMAND_CHANNEL: self.receiver.stats.summary(self.serializer.rejected)}


def make_robot(scenario: ScenarioConfig, lcm, wall_clock: bool = False) -> Robot:
    """The simulated base as hardware on `lcm`; see the module doc."""
    scenario.validate()
    builder = DiagramBuilder()
    lcm_system = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))
    plant = add_plant(builder, scenario.simulated_robot)
    actuation = add_actuation(
        builder,
        plant,
        scenario.faults,
        scenario.actuator_time_constant_s,
        motion=(scenario.start, scenario.goal, scenario.controller_config().period_s),
    )
    sub, serializer = _subscriber(
        builder, lcm_system, COMMAND_CHANNEL, wheel_command_t, "command_sub"
    )
    receiver = builder.AddNamedSystem(
        "command_receiver",
        CommandReceiver(scenario.simulated_robot, wall_clock=wall_clock),
    )
    builder.Connect(sub.get_output_port(), receiver.GetInputPort("message"))
    builder.Connect(
        plant.GetOutputPort("wheel_speeds"), receiver.GetInputPort("wheel_speeds")
    )
    builder.Connect(receiver.GetOutputPort("torque_command"), actuation.torque_command)
    measurement = add_pose_measurement(
        builder, add_state_selector(builder, plant, "pose"), pose_noise(scenario)
    )
    pose_encoder = builder.AddNamedSystem(
        "pose_encoder",
        PoseEncoder(measurement.period_s, PUBLISH_OFFSET_S, wall_clock=wall_clock),
    )
    builder.Connect(measurement.pose, pose_encoder.GetInputPort("pose"))
    pose_pub = _publisher(
        builder,
        lcm_system,
        POSE_CHANNEL,
        pose_t,
        "pose_pub",
        measurement.period_s,
        PUBLISH_OFFSET_S,
    )
    builder.Connect(pose_encoder.GetOutputPort("message"), pose_pub.get_input_port())
    status_encoder = builder.AddNamedSystem(
        "status_encoder",
        WheelStatusEncoder(1.0 / STATUS_RATE_HZ, wall_clock=wall_clock),
    )
    for name in ("wheel_angles", "wheel_speeds"):
        builder.Connect(plant.GetOutputPort(name), status_encoder.GetInputPort(name))
    builder.Connect(
        actuation.applied_torque, status_encoder.GetInputPort("applied_torque")
    )
    builder.Connect(
        receiver.GetOutputPort("status"), status_encoder.GetInputPort("status")
    )
    status_pub = _publisher(
        builder,
        lcm_system,
        STATUS_CHANNEL,
        wheel_status_t,
        "status_pub",
        1.0 / STATUS_RATE_HZ,
        0.0,
    )
    builder.Connect(
        status_encoder.GetOutputPort("message"), status_pub.get_input_port()
    )
    oracle = add_fault_oracle(builder, scenario.faults, actuation)
    outputs = {
        name: add_state_selector(builder, plant, name)
        if name in MecanumSlipPlant.state_indices
        else plant.GetOutputPort(name)
        for name in PLANT_OUTPUTS
    }
    outputs["applied_torque"] = actuation.applied_torque
    outputs["torque_command"] = receiver.GetOutputPort("torque_command")
    outputs["fault_state"] = oracle.GetOutputPort("fault_state")
    outputs["safe_state"] = receiver.GetOutputPort("safe_state")
    outputs["measured_pose"] = measurement.pose
    export_outputs(builder, outputs)
    diagram = builder.Build()
    diagram.set_name(f"{scenario.name}_robot")
    return Robot(diagram, plant, actuation, receiver, serializer)


class WatchdogStops:
    """A Simulator monitor of the robot: each time the driver enters its safe
    state after having had commands, a stop {last_command_s (receipt of the
    newest command), safe_s, at_rest_s (body speed below 0.01 m/s; None if
    never)}, in simulated time. Read after every step."""

    def __init__(self, robot: Robot, system):
        self._robot, self._system = robot, system
        self._velocity = MecanumSlipPlant.state_indices["body_velocity"]
        self.stops: list[dict] = []
        self._open = None
        self.stop_requested = None  # a callable: end the run at rest

    def speed(self, root_context) -> float:
        x = (
            self._robot.plant.GetMyContextFromRoot(root_context)
            .get_continuous_state_vector()
            .CopyToVector()
        )
        v = x[self._velocity]
        return float(math.hypot(v[0], v[1]))

    def __call__(self, root_context):
        receiver = self._robot.receiver
        ctx = receiver.GetMyContextFromRoot(root_context)
        t = root_context.get_time()
        last = receiver.last_receipt_s(ctx)
        safe = receiver.in_safe_state(ctx) and math.isfinite(last)
        if safe and self._open is None:
            self._open = {"last_command_s": last, "safe_s": t, "at_rest_s": None}
            self.stops.append(self._open)
        if self._open is not None:
            if self._open["at_rest_s"] is None and self.speed(root_context) < (
                REST_SPEED_MPS
            ):
                self._open["at_rest_s"] = t
            if not safe:
                self._open = None
        return None

    def at_rest(self, root_context) -> bool:
        return self.speed(root_context) < REST_SPEED_MPS


# ----------------------------------------------------------------- running
@dataclasses.dataclass
class LockstepRun:
    robot_logs: Logs
    drive_logs: Logs
    robot: Robot
    drive: DriveLoop
    watchdog_stops: list


def run_lockstep(
    scenario: ScenarioConfig,
    duration_s: float | None = None,
    step_s: float = 0.001,
    drive_stops_at_s: float | None = None,
    tamper=None,
) -> LockstepRun:
    """The robot and the drive in one process on one DrakeLcm("memq://"),
    advanced alternately by `step_s` (robot first) in simulated time; the
    drive stops (publishes nothing more) at `drive_stops_at_s`. `tamper`
    (lcm, t) is called after every step (to inject messages). Ends at the
    duration or once the base has been at rest at the goal for the
    scenario's stop_at_rest_s (default 1 s)."""
    duration = scenario.duration_s if duration_s is None else duration_s
    lcm = DrakeLcm("memq://")
    robot = make_robot(scenario, lcm)
    drive = make_drive_loop(scenario, lcm)
    sims = []
    loggers = []
    for diagram in (robot.diagram, drive.diagram):
        builder = DiagramBuilder()
        builder.AddSystem(diagram)
        loggers.append(
            collect_logs(builder, exported_outputs(diagram), scenario.log_period_s)
        )
        sims.append(make_simulator(builder.Build(), scenario.simulation))
    rsim, dsim = sims
    for sim in sims:
        sim.set_target_realtime_rate(0.0)
    robot.set_start(rsim.get_mutable_context(), scenario.start)
    stops = WatchdogStops(robot, rsim.get_system())
    rsim.set_monitor(stops)
    for sim in sims:
        sim.Initialize()
    clock = RestClock(scenario, at_goal_s=scenario.stop_at_rest_s or 1.0)
    t = 0.0
    n = int(round(duration / step_s))
    for k in range(1, n + 1):
        t = k * step_s
        rsim.AdvanceTo(t)
        if drive_stops_at_s is None or t <= drive_stops_at_s:
            dsim.AdvanceTo(t)
        if tamper is not None:
            tamper(lcm, t)
        rctx = rsim.get_context()
        pose = robot.plant.GetOutputPort("pose").Eval(
            robot.plant.GetMyContextFromRoot(rctx)
        )
        velocity = robot.plant.GetOutputPort("body_velocity").Eval(
            robot.plant.GetMyContextFromRoot(rctx)
        )
        if clock.update(t, pose, velocity) == "at_rest":
            break
    for sim, logger in zip(sims, loggers):
        log_final_sample(sim, logger)
    robot_logs = read_logs(
        loggers[0], rsim.get_context(), link=robot.link_stats(), ended="lockstep"
    )
    drive_logs = read_logs(
        loggers[1], dsim.get_context(), link=drive.link_stats(), ended="lockstep"
    )
    return LockstepRun(robot_logs, drive_logs, robot, drive, stops.stops)


class Pacing:
    """How far a paced run's simulated time fell behind the wall clock
    (times the real-time rate), checked after every step: ``max_lag_s``
    [s of simulated time]. Drake's Simulator only sleeps when ahead: a
    process slower than its pace falls behind and never catches up."""

    def __init__(self, realtime_rate: float):
        self.rate = realtime_rate
        self.start = None
        self.max_lag_s = 0.0

    def __call__(self, root_context):
        now = time.perf_counter()
        if self.start is None:
            self.start = now - root_context.get_time() / max(self.rate, 1e-12)
        lag = (now - self.start) * self.rate - root_context.get_time()
        self.max_lag_s = max(self.max_lag_s, lag)

    def summary(self) -> dict:
        return {"realtime_rate": self.rate, "max_lag_s": float(self.max_lag_s)}


def _stop_monitor(stop, system, extra=None):
    def monitor(root_context):
        if extra is not None:
            extra(root_context)
        if stop is not None and stop():
            return EventStatus.ReachedTermination(system, "stop requested")
        return None

    return monitor


@dataclasses.dataclass
class ProcessRun:
    """One side's run (`run_robot`, `run_drive`): its logs, records
    included (``link``: the link statistics; the robot's
    ``watchdog_stops``)."""

    logs: Logs
    ended: str
    extra: dict


def run_robot(
    scenario: ScenarioConfig,
    lcm_url: str,
    duration_s: float,
    stop=None,
    realtime_rate: float = 1.0,
    wait_for_command: bool = True,
    announce=None,
) -> ProcessRun:
    """The robot process: `make_robot` on DrakeLcm(`lcm_url`), paced to
    real time, until `duration_s` (simulated) or `stop()` (Ctrl-C,
    SIGTERM): then it brakes the base to rest (the driver's safe state, at
    most 2 s more) before it ends. With `wait_for_command` its simulated
    time (and so the scenario's fault times) starts when the first message
    on the command channel arrives: the scenario's clock is the drive's,
    whenever each process was started."""
    lcm = DrakeLcm(lcm_url)
    robot = make_robot(scenario, lcm, wall_clock=True)
    builder = DiagramBuilder()
    builder.AddSystem(robot.diagram)
    logger = collect_logs(
        builder, exported_outputs(robot.diagram), scenario.log_period_s
    )
    sim = make_simulator(builder.Build(), scenario.simulation)
    sim.set_target_realtime_rate(realtime_rate)
    robot.set_start(sim.get_mutable_context(), scenario.start)
    stops = WatchdogStops(robot, sim.get_system())
    pacing = Pacing(realtime_rate)

    def watch(root_context):
        stops(root_context)
        pacing(root_context)

    sim.set_monitor(_stop_monitor(stop, sim.get_system(), watch))
    if wait_for_command and not _wait_for_command(lcm, stop, announce, lcm_url):
        wait_for_command = None  # stopped while waiting
    start = time.perf_counter()
    sim.Initialize()
    ended = "duration" if wait_for_command is not None else "stopped"
    while ended == "duration" and sim.get_context().get_time() < duration_s - 1e-9:
        status = sim.AdvanceTo(duration_s)
        if status.reason() == status.ReturnReason.kReachedTerminationCondition:
            ended = "stopped"
            break
    if ended == "stopped":
        # The base first: the driver's safe state until at rest.
        robot.receiver.timeout_s = -1.0
        sim.set_monitor(stops)
        t_end = sim.get_context().get_time() + 2.0
        while sim.get_context().get_time() < t_end:
            sim.AdvanceTo(sim.get_context().get_time() + 0.01)
            if stops.at_rest(sim.get_context()):
                break
    log_final_sample(sim, logger)
    logs = read_logs(
        logger,
        sim.get_context(),
        ended=ended,
        interrupted=False,
        wall_time_s=time.perf_counter() - start,
        fault_strike=robot.actuation.injector.strike(
            robot.actuation.injector.GetMyContextFromRoot(sim.get_context())
        ),
        mode_switches=robot.plant.num_mode_switches(
            robot.plant.GetMyContextFromRoot(sim.get_context())
        ),
    )
    extra = {
        "link": robot.link_stats(),
        "watchdog_stops": stops.stops,
        "pacing": pacing.summary(),
    }
    return ProcessRun(logs, ended, extra)


def _wait_for_command(lcm, stop, announce, url) -> bool:
    """Blocks until a message arrives on the command channel (True) or
    `stop()` (False)."""
    heard = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: heard.append(1))
    if announce is not None:
        announce(f"robot: waiting for a command on {url}")
    while not heard:
        if stop is not None and stop():
            return False
        lcm.HandleSubscriptions(50)
    return True


def run_drive(
    scenario: ScenarioConfig,
    lcm_url: str,
    duration_s: float,
    stop=None,
    realtime_rate: float = 1.0,
    announce=None,
) -> ProcessRun:
    """The drive process: `make_drive_loop` on DrakeLcm(`lcm_url`), paced to
    real time, until `duration_s`, the measured base at rest at the goal
    for the scenario's stop_at_rest_s (if set), or `stop()`; then it sends
    MODE_STOP (brake now) before it ends."""
    lcm = DrakeLcm(lcm_url)
    drive = make_drive_loop(scenario, lcm, wall_clock=True)
    builder = DiagramBuilder()
    builder.AddSystem(drive.diagram)
    outputs = exported_outputs(drive.diagram)
    logger = collect_logs(builder, outputs, scenario.log_period_s)
    sim = make_simulator(builder.Build(), scenario.simulation)
    sim.set_target_realtime_rate(realtime_rate)
    ended = {"why": "duration"}
    clock = RestClock(scenario, at_goal_s=scenario.stop_at_rest_s)

    def at_goal(root_context):
        if not scenario.stop_at_rest_s:
            return False
        ctx = drive.diagram.GetMyContextFromRoot(root_context)
        pose = drive.diagram.GetOutputPort("pose").Eval(ctx)
        velocity = drive.diagram.GetOutputPort("body_velocity").Eval(ctx)
        return clock.update(root_context.get_time(), pose, velocity) == "at_rest"

    pacing = Pacing(realtime_rate)

    def monitor(root_context):
        pacing(root_context)
        if stop is not None and stop():
            ended["why"] = "stopped"
            return EventStatus.ReachedTermination(sim.get_system(), "stop requested")
        if at_goal(root_context):
            ended["why"] = "at_rest"
            return EventStatus.ReachedTermination(
                sim.get_system(), "at rest at the goal"
            )
        return None

    sim.set_monitor(monitor)
    start = time.perf_counter()
    sim.Initialize()
    if announce is not None:
        announce(f"drive: commanding the base on {lcm_url}")
    sim.AdvanceTo(duration_s)
    wall = time.perf_counter() - start
    # The base first: brake now rather than after the robot's watchdog.
    # (several, spread over 40 ms: one lost datagram must not cost the stop)
    for k in range(5):
        lcm.Publish(COMMAND_CHANNEL, stop_message(1_000_000_000 + k).encode())
        time.sleep(0.01)
    log_final_sample(sim, logger)
    logs = read_logs(
        logger,
        sim.get_context(),
        ended=ended["why"],
        interrupted=ended["why"] == "stopped",
        wall_time_s=wall,
        mode_switches=0,
    )
    return ProcessRun(
        logs, ended["why"], {"link": drive.link_stats(), "pacing": pacing.summary()}
    )
