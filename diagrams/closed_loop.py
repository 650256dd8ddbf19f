"""The closed loop of the thesis's simulations (section 5.3) as one named
Diagram:

    NavigationFunctionController -> WheelFaultInjector -> WheelActuators
        -> MecanumSlipPlant -> (pose, body_velocity) -> controller,

with the plant's wheel speeds into the motors (their torque falls with
speed) and, for a locked wheel, the injector's wheel_locked into the plant;
the pose feedback from the ground truth or the ceiling camera; and the
controller's fault_state from a FaultOracle (the injected truth after a
delay, with each wheel's effectiveness and lock) or the hypothesis bank
(scenario.diagnosis).
"""

import dataclasses
import time

from pydrake.systems.framework import Context, Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import ZeroOrderHold

from diagrams.analysis.logs import LoggedRun, Logs
from diagrams.analysis.scenario import RestClock
from diagrams.builders import (
    PLANT_OUTPUTS,
    Actuation,
    PoseMeasurement,
    add_actuation,
    add_camera,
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
from diagrams.simulation import add_monitor, advance_with_progress, make_simulator
from systems.control.navigation_controller import NavigationFunctionController
from systems.diagnosis.hypothesis_bank import HypothesisBank
from systems.diagnosis.oracle import FaultOracle
from systems.model.mecanum_model import NUM_WHEELS, MecanumModel
from systems.plant.slip_plant import MecanumSlipPlant, add_state_selector
from systems.sensors.odometry import WheelOdometry
from systems.sensors.pose_sensor import PoseLinkDelay
from vision.camera_loop import MarkerCameraHandles
from vision.velocity_filter import PoseVelocityEstimator


@dataclasses.dataclass
class ClosedLoop:
    """What :func:`make_closed_loop` built.

    ``diagram`` (named after the scenario) has no inputs; its outputs are
    the plant's `PLANT_OUTPUTS` (ground truth), ``applied_torque`` (the
    actuators'), ``torque_command`` (the controller's, before any fault),
    ``fault_state`` (the diagnosis: the oracle's unusable wheels, or the
    bank's isolated set, a partial fault included), with the hypothesis bank
    its ``log_likelihoods``, ``conclusion_log_likelihoods`` and
    ``ambiguity``, and with the camera ``camera_pose``, ``camera_valid``,
    ``camera_timestamp`` (the marker estimator's). ``model`` is the robot
    model of the controller and the diagnosis (scenario.robot; the plant may
    simulate another, scenario.plant_robot). The other fields are its
    subsystems, for setting initial conditions."""

    diagram: Diagram
    model: MecanumModel
    plant: MecanumSlipPlant
    controller: NavigationFunctionController
    actuation: Actuation
    fault_state_source: FaultOracle | HypothesisBank
    camera: MarkerCameraHandles | None

    def set_start(self, root_context: Context, pose):
        """Puts the plant at rest at `pose` in `root_context` (the context of
        the diagram, or of one that holds it)."""
        self.plant.SetPose(self.plant.GetMyMutableContextFromRoot(root_context), pose)


def make_closed_loop(
    scenario: ScenarioConfig,
    hardware: bool = False,
    lcm=None,
    pose_link_latency_s: float | None = None,
):
    """The scenario's closed loop (see the module doc). With `hardware` the
    drive's side of it on `lcm` (a DrakeLcm): the same controller, bank and
    exported port names, the plant and pose source replaced by LCM
    subscribers and the torque command published
    (`diagrams.hardware.make_drive_loop`, a DriveLoop).

    `pose_link_latency_s` (in (0, 1/30) s; no camera): the drive's feedback
    in one process, the one-process simulation to compare the drive with.
    The controller (with the gains for pose feedback) reads, instead of the
    true pose, the robot's noisy 30 Hz pose (`diagrams.hardware.pose_noise`,
    the same samples) released that long after each sample and stamped with
    its release time (`PoseLinkDelay`, as the drive's `PoseReceiver` stamps
    a receipt), through the drive's pose filter, and the body velocity of
    the wheel speeds sampled at the robot's status rate (the drive's
    `WheelOdometry`); the bank reads the released samples."""
    if hardware:
        from diagrams.hardware import make_drive_loop

        if lcm is None:
            raise ValueError("make_closed_loop(hardware=True) needs lcm=DrakeLcm(url)")
        return make_drive_loop(scenario, lcm)
    scenario.validate()
    builder = DiagramBuilder()
    plant = add_plant(builder, scenario.simulated_robot)
    # The controller and the diagnosis use the nominal model, not the plant's.
    model = MecanumModel(scenario.robot)
    controller = add_navigation_controller(
        builder,
        scenario,
        model,
        pose_feedback=scenario.camera.enabled or pose_link_latency_s is not None,
    )
    actuation = add_actuation(
        builder,
        plant,
        scenario.faults,
        scenario.actuator_time_constant_s,
        motion=(scenario.start, scenario.goal, scenario.controller_config().period_s),
    )
    builder.Connect(
        controller.GetOutputPort("torque_command"), actuation.torque_command
    )
    camera = None
    link = None
    if pose_link_latency_s is not None:
        if scenario.camera.enabled:
            raise ValueError("pose_link_latency_s: only without the camera")
        link = _add_pose_link(builder, scenario, plant, model, pose_link_latency_s)
        feedback = link.feedback
    elif scenario.camera.enabled:
        camera = add_camera(
            builder,
            plant.GetOutputPort("pose"),
            scenario.camera,
            scenario.start,
            scenario.workspace,
            velocity_port=plant.GetOutputPort("body_velocity"),
        )
        feedback = {
            name: camera.velocity_filter.GetOutputPort(name)
            for name in ("pose", "body_velocity")
        }
    else:
        # The ground truth, read at every controller sample.
        feedback = {
            name: add_state_selector(builder, plant, name)
            for name in ("pose", "body_velocity")
        }
    for name, port in feedback.items():
        builder.Connect(port, controller.GetInputPort(name))
    if scenario.diagnosis == "bank":
        source = add_hypothesis_bank(
            builder,
            model,
            link.measurement
            if link is not None
            else add_pose_measurement(
                builder, add_state_selector(builder, plant, "pose"), camera=camera
            ),
            controller.GetOutputPort("torque_command"),
            command_period_s=controller.period_s,
            command_lag_s=scenario.actuator_time_constant_s,
        )
        planner = add_excitation_planner(builder, scenario, source, controller)
        # The controller keeps using an isolated wheel the bank estimates
        # usable, with its estimated effectiveness.
        beliefs = {
            "fault_state": "unusable_wheels",
            "wheel_effectiveness": "believed_effectiveness",
            "wheel_locked": "wheel_locked",
        }
    else:
        # The oracle knows how much torque each wheel delivers and which
        # rotors are stuck.
        source = add_fault_oracle(builder, scenario.faults, actuation)
        beliefs = {
            name: name
            for name in ("fault_state", "wheel_effectiveness", "wheel_locked")
        }
    for controller_input, source_output in beliefs.items():
        builder.Connect(
            source.GetOutputPort(source_output),
            controller.GetInputPort(controller_input),
        )
    if link is not None:
        builder.Connect(
            source.GetOutputPort("wheel_locked"),
            link.odometry.GetInputPort("wheel_locked"),
        )
    # The true state through C++ selectors where it is a part of the plant's
    # state (logged at every sample).
    outputs = {
        name: add_state_selector(builder, plant, name)
        if name in MecanumSlipPlant.state_indices
        else plant.GetOutputPort(name)
        for name in PLANT_OUTPUTS
    }
    outputs["applied_torque"] = actuation.applied_torque
    outputs["torque_command"] = controller.GetOutputPort("torque_command")
    outputs["safety"] = controller.GetOutputPort("safety")
    outputs["fault_state"] = source.GetOutputPort("fault_state")
    if isinstance(source, HypothesisBank):
        outputs.update(diagnosis_outputs(source, planner))
    if camera is not None:
        for name in ("pose", "valid", "timestamp"):
            outputs[f"camera_{name}"] = camera.estimator.GetOutputPort(name)
    export_outputs(builder, outputs)
    diagram = builder.Build()
    diagram.set_name(scenario.name)
    return ClosedLoop(diagram, model, plant, controller, actuation, source, camera)


@dataclasses.dataclass
class _PoseLink:
    feedback: dict  # the controller's pose and body_velocity
    measurement: PoseMeasurement  # the bank's
    odometry: WheelOdometry  # its wheel_locked: the diagnosis's belief


def _add_pose_link(builder, scenario, plant, model, latency_s: float) -> _PoseLink:
    """Noisy pose -> PoseLinkDelay -> the drive's pose filter, and the
    wheel speeds sampled at the robot's status rate -> the drive's odometry
    (see `make_closed_loop`'s pose_link_latency_s)."""
    from diagrams.hardware import (
        STATUS_RATE_HZ,
        drive_velocity_filter_config,
        pose_noise,
    )

    noise = pose_noise(scenario)
    sensor = add_pose_measurement(
        builder, add_state_selector(builder, plant, "pose"), noise
    )
    delay = builder.AddNamedSystem(
        "pose_link", PoseLinkDelay(sensor.period_s, latency_s, scenario.start)
    )
    builder.Connect(sensor.pose, delay.GetInputPort("measured_pose"))
    vfilter = builder.AddNamedSystem(
        "velocity_filter", PoseVelocityEstimator(drive_velocity_filter_config(noise))
    )
    for name in ("pose", "valid", "timestamp"):
        builder.Connect(delay.GetOutputPort(name), vfilter.GetInputPort(name))
    status = builder.AddNamedSystem(
        "wheel_status", ZeroOrderHold(1.0 / STATUS_RATE_HZ, NUM_WHEELS)
    )
    builder.Connect(plant.GetOutputPort("wheel_speeds"), status.get_input_port())
    odometry = add_wheel_odometry(builder, model, status.get_output_port())
    return _PoseLink(
        {
            "pose": vfilter.GetOutputPort("pose"),
            "body_velocity": odometry.GetOutputPort("body_velocity"),
        },
        PoseMeasurement(
            delay.GetOutputPort("pose"),
            delay.GetOutputPort("valid"),
            sensor.period_s,
            sensor.sigmas,
        ),
        odometry,
    )


@dataclasses.dataclass
class ScenarioRun(LoggedRun):
    """A simulated scenario: its logs (every output of the closed loop, and
    the run's records) and the closed loop that made them."""

    scenario: ScenarioConfig
    logs: Logs
    loop: ClosedLoop

    @property
    def wall_time_s(self) -> float:
        return self.logs.records["wall_time_s"]

    @property
    def mode_switches(self) -> int:
        return self.logs.records["mode_switches"]


def simulate_scenario(
    scenario: ScenarioConfig,
    progress: bool = False,
    stop=None,
    meshcat=None,
    pose_link_latency_s: float | None = None,
) -> ScenarioRun:
    """Simulates the scenario's closed loop for its duration, logging every
    output every `scenario.log_period_s`.

    `stop` (a callable read after every step, see `advance_with_progress`)
    may end the run early: the logs then end with a sample at the time
    reached and the record ``interrupted`` is True. `meshcat` (a Meshcat)
    shows the run live (`diagrams.viz.live.LiveMeshcatView`).
    `pose_link_latency_s`: see `make_closed_loop`."""
    loop = make_closed_loop(scenario, pose_link_latency_s=pose_link_latency_s)
    builder = DiagramBuilder()
    builder.AddSystem(loop.diagram)
    outputs = exported_outputs(loop.diagram)
    loggers = collect_logs(builder, outputs, scenario.log_period_s)
    if meshcat is not None:
        _add_live_view(builder, meshcat, scenario, outputs)
    simulator = make_simulator(builder.Build(), scenario.simulation)
    context = simulator.get_mutable_context()
    loop.set_start(context, scenario.start)
    rest = None
    if scenario.stops_at_rest():
        rest = AtRestMonitor(scenario, loop.plant, simulator.get_system())
        add_monitor(simulator, rest)
    start = time.perf_counter()
    completed = advance_with_progress(
        simulator, scenario.duration_s, scenario.name, show=progress, stop=stop
    )
    wall = time.perf_counter() - start
    if not completed:
        log_final_sample(simulator, loggers)
    if completed:
        ended = "duration"
    else:
        ended = rest.ended if rest is not None and rest.ended else "interrupted"
    injector = loop.actuation.injector
    records = {
        "mode_switches": loop.plant.num_mode_switches(
            loop.plant.GetMyContextFromRoot(context)
        ),
        "wall_time_s": wall,
        "interrupted": ended == "interrupted",
        "ended": ended,
        "fault_strike": injector.strike(injector.GetMyContextFromRoot(context)),
        "integrator_steps": simulator.get_integrator().get_num_steps_taken(),
    }
    if loop.camera is not None:
        records["camera_frame_times_s"] = loop.camera.estimator.frame_times_s()
    return ScenarioRun(scenario, read_logs(loggers, context, **records), loop)


class AtRestMonitor:
    """A Simulator monitor that ends the run once the robot has rested long
    enough (`diagrams.analysis.scenario.RestClock` with the scenario's
    stop_at_rest_s and stop_at_stall_s), read from the plant's state after
    every step. ``ended`` ("at_rest" or "stalled") is None while it has not
    ended the run. (A monitor, not a system: its clock keeps where and when
    the rest began, and is made anew per simulation.)"""

    def __init__(self, scenario: ScenarioConfig, plant: MecanumSlipPlant, system):
        self._clock = RestClock(
            scenario, scenario.stop_at_rest_s, scenario.stop_at_stall_s
        )
        self._plant = plant
        self._system = system
        self._pose = MecanumSlipPlant.state_indices["pose"]
        self._velocity = MecanumSlipPlant.state_indices["body_velocity"]
        self.ended = None

    def __call__(self, root_context):
        state = (
            self._plant.GetMyContextFromRoot(root_context)
            .get_continuous_state_vector()
            .CopyToVector()
        )
        ended = self._clock.update(
            root_context.get_time(), state[self._pose], state[self._velocity]
        )
        if ended is None:
            return None
        self.ended = ended
        where = "at the goal" if ended == "at_rest" else "away from the goal"
        return EventStatus.ReachedTermination(
            self._system, f"at rest {where} for {self._clock.hold_s(ended):g} s"
        )


def _add_live_view(builder, meshcat, scenario: ScenarioConfig, outputs):
    from diagrams.viz.live import LiveMeshcatView
    from diagrams.viz.replay import camera_overlay

    camera = scenario.camera.sensor if scenario.camera.enabled else None
    view = builder.AddNamedSystem(
        "live_view",
        LiveMeshcatView(
            meshcat,
            scenario.workspace.build(),
            scenario.robot,
            scenario.goal,
            extra=None
            if camera is None
            else lambda m: camera_overlay(camera)(m, None, None),
        ),
    )
    for name in ("pose", "wheel_angles"):
        builder.Connect(outputs[name], view.GetInputPort(name))
