"""Scenario files: YAML loaded into dataclasses with pydrake.common.yaml."""

# No `from __future__ import annotations`: pydrake.common.yaml needs the
# field types at run time.
import dataclasses
import importlib.resources
import math
import os

from diagrams.simulation import SimulationConfig
from systems.control.excitation import ExcitationConfig
from systems.control.navigation_controller import (
    ControllerConfig,
    camera_gain_preset,
    navigation_functions,
)
from systems.control.navigation_function import (
    CircularObstacle,
    NavigationFunction,
    Workspace,
)
from systems.model.faults import WheelFault
from systems.model.parameters import YoubotParameters
from systems.model.validation import check, load_yaml_typed
from vision.estimator import DetectionFaults
from vision.imaging import ImagingConfig
from vision.scene import CameraConfig

#: The shipped scenario files (package data of `diagrams`).
SCENARIO_DIR = importlib.resources.files("diagrams") / "scenarios"


@dataclasses.dataclass
class ObstacleConfig:
    """A circular obstacle."""

    #: Centre (x, y) in the world [m].
    center: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    #: Radius [m].
    radius: float = 0.1


@dataclasses.dataclass
class WorkspaceConfig:
    """The workspace: a disc bounded by a wall, with circular obstacles."""

    #: Centre (x, y) of the wall's disc in the world [m].
    center: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0])
    #: Radius of the wall [m].
    radius: float = 2.5
    #: The obstacles, each {center: [x, y], radius} [m].
    obstacles: list[ObstacleConfig] = dataclasses.field(default_factory=list)
    #: Accept gaps narrower than the robot (between obstacles or an obstacle
    #: and the wall): the navigation function then treats them as closed.
    allow_blocked_passages: bool = False

    def build(self) -> Workspace:
        return Workspace(
            tuple(self.center),
            self.radius,
            tuple(CircularObstacle(tuple(o.center), o.radius) for o in self.obstacles),
        )


@dataclasses.dataclass
class WheelFaultConfig:
    """The kind of one faulty wheel's fault (systems.model.faults)."""

    #: The wheel (1..4), one of faults.wheels.
    wheel: int = 1
    #: "loss" (no torque, rolls freely), "partial" (delivers effectiveness
    #: times its command) or "locked" (rotor stuck: cannot turn, slides).
    kind: str = "loss"
    #: Share of the command a "partial" wheel delivers, in (0, 1).
    effectiveness: float = 0.5


@dataclasses.dataclass
class FaultConfig:
    """The injected actuator faults: which wheels, their kinds, when."""

    #: Faulty wheels (1..4 = front-left, front-right, rear-left, rear-right).
    wheels: list[int] = dataclasses.field(default_factory=list)
    #: The kind per faulty wheel; a listed wheel without an entry is a
    #: "loss" (the thesis's fault). E.g. [{wheel: 1, kind: partial,
    #: effectiveness: 0.5}].
    kinds: list[WheelFaultConfig] = dataclasses.field(default_factory=list)
    #: When the faults appear [s] (unset, and no progress: 0).
    time_s: float | None = None
    #: Or the faults appear by the motion: once the robot has covered this
    #: share, in (0, 1), of its start-to-goal distance, i.e. when
    #: 1 - |p - goal| / |start - goal| (p its position) first reaches it,
    #: checked at every controller sample (so at most one controller period
    #: late). Unset: time_s. Give at most one of time_s and progress.
    progress: float | None = None
    #: The oracle reports the fault to the controller this much later [s].
    oracle_delay_s: float = 0.0

    def fixed_time_s(self) -> float | None:
        """When the faults appear when that is known before the run:
        `time_s`, 0 when neither it nor `progress` is set, None for faults
        timed by `progress` (their time is found in the run)."""
        if self.progress is not None:
            return None
        return 0.0 if self.time_s is None else self.time_s

    def wheel_faults(self) -> tuple[WheelFault, ...]:
        """The faults as systems.model.faults.WheelFault, in `wheels` order."""
        kinds = {k.wheel: k for k in self.kinds}
        faults = []
        for w in self.wheels:
            kind = kinds[w].kind if w in kinds else "loss"
            e = kinds[w].effectiveness if kind == "partial" else 0.0
            faults.append(WheelFault(w, kind, e))
        return tuple(faults)

    def degrees_of_freedom_lost(self) -> int:
        """Wheels giving no usable torque ("loss", "locked"); a locked wheel
        also removes a direction of motion, so it counts twice."""
        n = 0
        for f in self.wheel_faults():
            n += {"loss": 1, "partial": 0, "locked": 2}[f.kind]
        return n


@dataclasses.dataclass
class CameraLoopConfig:
    """The experimental loop of thesis figure 5-27: pose feedback from the
    ceiling camera and its ArUco marker instead of the ground truth."""

    #: Close the loop through the camera (`simulate --camera` sets it).
    enabled: bool = False
    #: Delay from the image to the pose estimate [s].
    latency_s: float = 0.0
    #: The ceiling camera (default: 640 x 640 px, 74 degrees, 4 m above the
    #: origin, 30 Hz).
    sensor: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    #: Lost frames (drop_probability, seed) and occlusions ([t0, t1] [s]).
    detection_faults: DetectionFaults = dataclasses.field(
        default_factory=DetectionFaults
    )
    #: What the camera does to the rendered frames and the calibration the
    #: estimator gets: the "lab" preset unless set, e.g. `imaging: {preset:
    #: ideal}` or `imaging: {blur_sigma_px: 1.2}`.
    imaging: ImagingConfig = dataclasses.field(default_factory=ImagingConfig)

    def validate(self, name: str) -> "CameraLoopConfig":
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(
                f"{name}: camera.latency_s must be >= 0; got {self.latency_s}"
            )
        try:
            self.sensor.validate()
            self.detection_faults.validate()
            self.imaging.validate()
        except ValueError as e:
            raise ValueError(f"{name}: camera: {e}") from e
        return self


@dataclasses.dataclass
class ScenarioConfig:
    """A scenario file (see the README's table of its fields)."""

    #: Names the run (figure titles, the diagram, summary.json).
    name: str = "scenario"
    #: Free text, copied into summary.json.
    description: str = ""
    #: Simulated time (`simulate --duration` overrides it).
    duration_s: float = 60.0
    #: Start pose [x, y, theta] in the world [m, m, rad]; the robot starts
    #: at rest.
    start: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: Goal pose [x, y, theta] [m, m, rad].
    goal: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    #: False: only the goal position is controlled (two faulty wheels).
    control_heading: bool = True
    #: Goal tolerance on the position for "reached".
    position_tolerance_m: float = 0.02
    #: Goal tolerance on the heading for "reached" (default 2 degrees).
    heading_tolerance_rad: float = math.radians(2.0)
    #: Wall and obstacles.
    workspace: WorkspaceConfig = dataclasses.field(default_factory=WorkspaceConfig)
    #: The youBot's parameters as the controller and the diagnosis model them
    #: (the fields of the example parameter file).
    robot: YoubotParameters = dataclasses.field(default_factory=YoubotParameters)
    #: The simulated robot when it differs from that model (model error: a
    #: payload, a worn floor, stiffer axles); unset: `robot`.
    plant_robot: YoubotParameters | None = None
    #: The injected actuator faults: from time_s on (or once the robot has
    #: covered the share `progress` of its way), each faulty wheel gets no
    #: torque (loss), a share of it (partial) or is locked (kinds).
    faults: FaultConfig = dataclasses.field(default_factory=FaultConfig)
    #: The gain schedule; unset: `ControllerConfig()` with ground-truth
    #: feedback, `camera_gain_preset()` (lower velocity gain K) when the
    #: feedback is filtered from 30 Hz poses (camera.enabled, the drive's
    #: pose link). See `controller_config()`.
    controller: ControllerConfig | None = None
    #: Where the controller's fault_state comes from: "oracle" (the injected
    #: truth after faults.oracle_delay_s) or "bank" (the hypothesis bank on
    #: the measured poses).
    diagnosis: str = "oracle"
    #: With the bank: the diagnostic excitations the loop asks for when the
    #: bank's evidence is missing (systems.diagnosis.excitation_planner).
    excitation: ExcitationConfig = dataclasses.field(default_factory=ExcitationConfig)
    #: Pose feedback from the ceiling camera (off: the true pose).
    camera: CameraLoopConfig = dataclasses.field(default_factory=CameraLoopConfig)
    #: Time constant of the wheel actuators' torque response [s].
    actuator_time_constant_s: float = 0.005
    #: Integrator, simulator and witness-isolation settings.
    simulation: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    #: Log period of the recorded signals [s].
    log_period_s: float = 0.01
    #: End the run once the robot is at its goal (within
    #: position_tolerance_m, and heading_tolerance_rad when the heading is
    #: controlled) and at rest (body speed |(u_x, u_y)| < 0.01 m/s and
    #: |omega| < 0.05 rad/s) and has stayed so this long [s]; 0 or unset:
    #: run the whole duration_s.
    stop_at_rest_s: float | None = None
    #: End the run once the robot has stalled away from its goal: at rest
    #: (as for stop_at_rest_s) outside the goal tolerances, within
    #: 1 cm (diagrams.analysis.scenario.STALL_DRIFT_M) of where that rest
    #: began, for this long [s]; 0 or
    #: unset: a stalled robot waits out duration_s.
    stop_at_stall_s: float | None = None

    def stops_at_rest(self) -> bool:
        """Whether the run ends at rest, at the goal (stop_at_rest_s set and
        > 0) or stalled (stop_at_stall_s set and > 0)."""
        return bool(self.stop_at_rest_s) or bool(self.stop_at_stall_s)

    def validate(self) -> "ScenarioConfig":
        def positive(field, value):
            check(f"{self.name}: {field}", value, "> 0", lambda v: v > 0)

        positive("duration_s", self.duration_s)
        positive("position_tolerance_m", self.position_tolerance_m)
        positive("heading_tolerance_rad", self.heading_tolerance_rad)
        positive("actuator_time_constant_s", self.actuator_time_constant_s)
        positive("log_period_s", self.log_period_s)
        for field in ("start", "goal"):
            value = getattr(self, field)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ValueError(
                    f"{self.name}: {field} must be [x, y, theta] (finite); got {value}"
                )
        wheels = self.faults.wheels
        if (
            len(set(wheels)) != len(wheels)
            or len(wheels) > 2
            or any(w not in (1, 2, 3, 4) for w in wheels)
        ):
            raise ValueError(
                f"{self.name}: faults.wheels must be at most two "
                f"distinct wheel numbers in 1..4; got {wheels}"
            )
        time_s, progress = self.faults.time_s, self.faults.progress
        if time_s is not None and progress is not None:
            raise ValueError(
                f"{self.name}: faults: give one of time_s (>= 0 s) and progress "
                f"(in (0, 1)), not both; got time_s={time_s}, progress={progress}"
            )
        if time_s is not None and not (math.isfinite(time_s) and time_s >= 0):
            raise ValueError(f"{self.name}: faults.time_s must be >= 0; got {time_s}")
        if progress is not None and not (
            math.isfinite(progress) and 0.0 < progress < 1.0
        ):
            raise ValueError(
                f"{self.name}: faults.progress must be in (0, 1); got {progress}"
            )
        if progress is not None and self.start[:2] == self.goal[:2]:
            raise ValueError(
                f"{self.name}: faults.progress needs a goal apart from the start"
            )
        for field in ("stop_at_rest_s", "stop_at_stall_s"):
            hold = getattr(self, field)
            if hold is not None and not (math.isfinite(hold) and hold >= 0):
                raise ValueError(
                    f"{self.name}: {field} must be >= 0 s (0 or unset: off); got {hold}"
                )
        for k in self.faults.kinds:
            if k.wheel not in wheels:
                raise ValueError(
                    f"{self.name}: faults.kinds names wheel {k.wheel}, which is "
                    f"not in faults.wheels {wheels}"
                )
        try:
            self.faults.wheel_faults()
        except ValueError as e:
            raise ValueError(f"{self.name}: faults.kinds: {e}") from e
        lost = self.faults.degrees_of_freedom_lost()
        if lost > 2:
            raise ValueError(
                f"{self.name}: faults {[f.kind for f in self.faults.wheel_faults()]} "
                "leave fewer than two degrees of freedom (a locked wheel "
                "counts as two): at most two lost wheels, or one locked"
            )
        if lost == 2 and self.control_heading:
            raise ValueError(
                f"{self.name}: two faulty wheels (or one locked wheel) leave "
                "two degrees of freedom for three: set "
                "control_heading: false"
            )
        self.excitation.validate()
        if self.diagnosis not in ("oracle", "bank"):
            raise ValueError(
                f"{self.name}: diagnosis must be 'oracle' or "
                f"'bank'; got {self.diagnosis!r}"
            )
        self.camera.validate(self.name)
        try:
            self.robot.validate()
        except ValueError as e:
            raise ValueError(f"{self.name}: robot.{e}") from None
        if self.plant_robot is not None:
            try:
                self.plant_robot.validate()
            except ValueError as e:
                raise ValueError(f"{self.name}: plant_robot.{e}") from None
        self.controller_config().validate()
        self.simulation.validate()
        for j, obstacle in enumerate(self.workspace.obstacles):
            check(
                f"{self.name}: workspace.obstacles[{j}].radius",
                obstacle.radius,
                "> 0 m",
                lambda v: v > 0,
            )
        try:
            # The geometry: obstacles inside the wall and apart, the goal
            # and the start clear of them, for every fault count.
            for n_faults in range(3):
                self.navigation_function(n_faults).check_start(self.start)
        except ValueError as e:
            raise ValueError(f"{self.name}: workspace: {e}") from None
        return self

    @property
    def simulated_robot(self) -> YoubotParameters:
        """The robot the plant simulates: `plant_robot`, else `robot`."""
        return self.plant_robot or self.robot

    def controller_config(self, pose_feedback: bool | None = None) -> ControllerConfig:
        """The controller's gains: the scenario's own, or the default for its
        feedback: ground truth, or (`pose_feedback`; None: camera.enabled)
        pose and velocity filtered from 30 Hz pose samples, the camera's or
        a pose link's (`camera_gain_preset`)."""
        if self.controller is not None:
            return self.controller
        if pose_feedback is None:
            pose_feedback = self.camera.enabled
        return camera_gain_preset() if pose_feedback else ControllerConfig()

    def navigation_function(self, n_faults: int = 0) -> NavigationFunction:
        """The controller's navigation function with `n_faults` faulty
        wheels (the one the analysis measures clearance and plots with)."""
        return navigation_functions(
            self.workspace.build(),
            self.goal,
            self.robot.robot_radius_m,
            self.controller_config(),
            control_heading=self.control_heading,
            allow_blocked_passages=self.workspace.allow_blocked_passages,
        )[n_faults]


def find_config_file(path, shipped_dir, what: str) -> str:
    """`path` when it exists, else the shipped file of that name in
    `shipped_dir` (with or without ".yaml"); FileNotFoundError listing the
    shipped names otherwise."""
    path = os.fspath(path)
    if os.path.exists(path):
        return path
    shipped = shipped_dir / (path if path.endswith(".yaml") else path + ".yaml")
    if not shipped.is_file():
        names = sorted(
            f.name[:-5] for f in shipped_dir.iterdir() if f.name.endswith(".yaml")
        )
        raise FileNotFoundError(
            f"no {what} file {path!r} (shipped: {', '.join(names)})"
        )
    return str(shipped)


def load_scenario(path) -> ScenarioConfig:
    """Loads a scenario file, or a shipped one by name ('scenario1', ...)."""
    path = find_config_file(path, SCENARIO_DIR, "scenario")
    scenario = load_yaml_typed(ScenarioConfig, filename=path)
    try:
        return scenario.validate()
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None
