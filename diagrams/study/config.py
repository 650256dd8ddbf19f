"""Study files: a base scenario and distributions over what varies.

A study file is YAML loaded into `StudyConfig` with `pydrake.common.yaml`.
Sample i depends only on (study seed, i): `sample_scenario(study, i)` draws
it from `numpy.random.default_rng([seed, i])`, so any run can be re-run
alone (`mecanum-ftc study FILE --sample i`).

Every number is drawn from a `Real` (fixed, uniform, normal or choice); a
`Real` in the file replaces the default's, whichever form either has.
A drawn start or goal that is infeasible (outside the free space, or closer
to each other than `min_start_goal_distance_m`) is drawn again, at most
`max_tries` times.
"""

# No `from __future__ import annotations`: pydrake.common.yaml needs the
# field types at run time.
import copy
import dataclasses
import importlib.resources
import math
import os

import numpy as np

from diagrams.scenario import (
    FaultConfig,
    ObstacleConfig,
    ScenarioConfig,
    WheelFaultConfig,
    find_config_file,
    load_scenario,
)
from systems.model.faults import FAULT_KINDS, LOCKED, PARTIAL
from systems.model.validation import check, load_yaml_typed

#: The shipped study files (package data of `diagrams`).
STUDY_DIR = importlib.resources.files("diagrams") / "studies"

DIAGNOSIS_SOURCES = ("oracle", "bank")
#: The forms of a `Real`.
REAL_FORMS = ("fixed", "uniform", "normal", "choice")


@dataclasses.dataclass
class Real:
    """One real number per sample: exactly one of the four forms.

    - ``fixed: v``
    - ``uniform: [low, high]``
    - ``normal: [mean, std]``
    - ``choice: [v1, v2, ...]`` (equally likely)
    """

    fixed: float | None = None
    uniform: list[float] | None = None
    normal: list[float] | None = None
    choice: list[float] | None = None

    def validate(self, name: str) -> "Real":
        forms = [f for f in REAL_FORMS if getattr(self, f) is not None]
        if len(forms) != 1:
            raise ValueError(
                f"{name}: give exactly one of fixed, uniform, normal, choice; "
                f"got {', '.join(forms) or 'none'}"
            )
        if self.uniform is not None:
            lo_hi = self.uniform
            if (
                len(lo_hi) != 2
                or not all(math.isfinite(v) for v in lo_hi)
                or (lo_hi[0] > lo_hi[1])
            ):
                raise ValueError(
                    f"{name}.uniform must be [low, high] (finite, "
                    f"low <= high); got {lo_hi}"
                )
        if self.normal is not None:
            m_s = self.normal
            if len(m_s) != 2 or not all(math.isfinite(v) for v in m_s) or (m_s[1] < 0):
                raise ValueError(
                    f"{name}.normal must be [mean, std] (finite, std >= 0); got {m_s}"
                )
        if self.choice is not None and (
            not self.choice or not all(math.isfinite(v) for v in self.choice)
        ):
            raise ValueError(
                f"{name}.choice must be a non-empty list of "
                f"finite numbers; got {self.choice}"
            )
        if self.fixed is not None:
            check(name + ".fixed", self.fixed, "finite", math.isfinite)
        return self

    def support(self) -> tuple[float, float]:
        """The smallest and largest value a draw can take (a normal's is
        unbounded)."""
        if self.fixed is not None:
            return float(self.fixed), float(self.fixed)
        if self.uniform is not None:
            return float(self.uniform[0]), float(self.uniform[1])
        if self.normal is not None:
            return -math.inf, math.inf
        return float(min(self.choice)), float(max(self.choice))

    def draw(self, rng: np.random.Generator) -> float:
        if self.fixed is not None:
            return float(self.fixed)
        if self.uniform is not None:
            return float(rng.uniform(*self.uniform))
        if self.normal is not None:
            return float(rng.normal(*self.normal))
        return float(self.choice[rng.integers(len(self.choice))])


def _fixed(value=None):
    return lambda: Real(fixed=value) if value is not None else None


@dataclasses.dataclass
class PoseDistribution:
    """x, y [m] and heading theta [rad]; unset: the base scenario's value."""

    x: Real | None = None
    y: Real | None = None
    theta: Real | None = None

    def validate(self, name: str):
        for f in ("x", "y", "theta"):
            if getattr(self, f) is not None:
                getattr(self, f).validate(f"{name}.{f}")

    def draw(self, rng, base) -> list:
        return [
            base[k] if d is None else d.draw(rng)
            for k, d in enumerate((self.x, self.y, self.theta))
        ]


@dataclasses.dataclass
class FaultDistribution:
    """The faulty wheels and how and when they fail.

    A sample with two lost wheels, or one locked wheel, controls position
    only (two degrees of freedom are left).
    """

    #: The candidate fault sets (lists of wheel numbers 1..4; ``[]`` is the
    #: fault-free robot), equally likely; unset: the base scenario's.
    sets: list[list[int]] | None = None
    #: Fault kinds (loss, partial, locked), equally likely per sample; every
    #: faulty wheel of the sample fails with the drawn kind. A locked wheel
    #: takes two degrees of freedom, so a sample with two faulty wheels
    #: draws from the other kinds.
    kinds: list[str] = dataclasses.field(default_factory=lambda: ["loss"])
    #: When the wheels fail [s]; unset (and no progress): the base
    #: scenario's timing.
    time_s: Real | None = None
    #: Or when the robot has covered this share, within (0, 1), of its
    #: start-to-goal distance (the scenario's faults.progress), drawn per
    #: sample; give at most one of time_s and progress.
    progress: Real | None = None
    #: Effectiveness e of a partial fault (the wheel gives e times its
    #: command): fixed, uniform or choice within (0, 1).
    effectiveness: Real = dataclasses.field(default_factory=lambda: Real(fixed=0.5))

    def validate(self, name: str):
        for s in self.sets or ():
            if (
                len(set(s)) != len(s)
                or len(s) > 2
                or any(w not in (1, 2, 3, 4) for w in s)
            ):
                raise ValueError(
                    f"{name}.sets: each set must hold at most two "
                    f"distinct wheel numbers in 1..4; got {s}"
                )
        if self.sets is not None and not self.sets:
            raise ValueError(
                f"{name}.sets must not be empty (use [[]] for fault-free runs)"
            )
        for k in self.kinds:
            if k not in FAULT_KINDS:
                raise ValueError(
                    f"{name}.kinds: {k!r} is not one of {', '.join(FAULT_KINDS)}"
                )
        if not self.kinds:
            raise ValueError(f"{name}.kinds must not be empty")
        if set(self.kinds) == {LOCKED} and any(len(s) == 2 for s in self.sets or ()):
            raise ValueError(
                f"{name}.kinds: only 'locked' with a two-wheel set in sets: a "
                "locked wheel takes two degrees of freedom, two would leave "
                "none; add loss or partial to kinds"
            )
        if self.time_s is not None and self.progress is not None:
            raise ValueError(
                f"{name}: give one of time_s (>= 0 s) and progress (within "
                "(0, 1)), not both"
            )
        if self.time_s is not None:
            self.time_s.validate(f"{name}.time_s")
        if self.progress is not None:
            self.progress.validate(f"{name}.progress")
            low, high = self.progress.support()
            if not (0.0 < low and high < 1.0):
                raise ValueError(
                    f"{name}.progress must draw within (0, 1) (fixed, uniform "
                    f"or choice; a normal is unbounded); got values in "
                    f"[{low}, {high}]"
                )
        self.effectiveness.validate(f"{name}.effectiveness")
        low, high = self.effectiveness.support()
        if PARTIAL in self.kinds and not (0.0 < low and high < 1.0):
            raise ValueError(
                f"{name}.effectiveness must draw within (0, 1) (fixed, uniform "
                f"or choice; a normal is unbounded); got values in [{low}, {high}]"
            )


@dataclasses.dataclass
class RobotDistribution:
    """The simulated robot's parameters, as factors or values; the controller
    and the diagnosis keep the base scenario's (nominal) model."""

    mu_static: Real | None = None
    #: Factor on the total mass and the yaw inertia (a payload).
    mass_factor: Real | None = None
    #: Axle damping D_r [N m s/rad].
    axle_damping: Real | None = None

    def validate(self, name: str):
        for f in ("mu_static", "mass_factor", "axle_damping"):
            if getattr(self, f) is not None:
                getattr(self, f).validate(f"{name}.{f}")


@dataclasses.dataclass
class StudyConfig:
    name: str = "study"
    description: str = ""
    #: The base scenario: a YAML file (relative to the study file) or a
    #: shipped name.
    base: str = "scenario1"
    seed: int = 0
    samples: int = 20
    #: Simulated seconds per run; unset: the base scenario's duration_s.
    duration_s: float | None = None
    #: Wall-time limit of one run [s]: past it the run is recorded as
    #: timed out.
    timeout_s: float = 600.0
    #: Each run ends once the robot has been at its goal and at rest this
    #: long [s] (the scenario's stop_at_rest_s); 0 or null: every run lasts
    #: its duration.
    stop_at_rest_s: float | None = 2.0
    #: Each run ends once the robot has stalled away from its goal (at rest,
    #: within 1 cm of where it came to rest) this long [s] (the scenario's
    #: stop_at_stall_s); 0 or null: a stalled run lasts its duration.
    stop_at_stall_s: float | None = 5.0
    start: PoseDistribution = dataclasses.field(default_factory=PoseDistribution)
    goal: PoseDistribution = dataclasses.field(default_factory=PoseDistribution)
    #: Closest allowed start-goal distance [m] of a drawn pair.
    min_start_goal_distance_m: float = 0.5
    #: Draws of a start/goal pair before the sample counts as infeasible.
    max_tries: int = 100
    #: Obstacle layouts (lists of obstacles in the base scenario's wall),
    #: equally likely, the row's obstacle_layout their index; unset: the
    #: base scenario's (obstacle_layout -1). Each must be admissible
    #: (`check_layouts`, when the study loads).
    obstacle_layouts: list[list[ObstacleConfig]] | None = None
    faults: FaultDistribution = dataclasses.field(default_factory=FaultDistribution)
    #: Fault-state sources, equally likely (oracle, bank).
    diagnosis: list[str] = dataclasses.field(default_factory=lambda: ["oracle"])
    #: Camera in the loop, drawn per sample from this list.
    camera: list[bool] = dataclasses.field(default_factory=lambda: [False])
    robot: RobotDistribution = dataclasses.field(default_factory=RobotDistribution)

    def validate(self, name: str = "") -> "StudyConfig":
        name = name or self.name
        check(
            f"{name}: samples",
            self.samples,
            "an integer >= 1",
            lambda v: int(v) == v and v >= 1,
        )
        check(
            f"{name}: max_tries",
            self.max_tries,
            "an integer >= 1",
            lambda v: int(v) == v and v >= 1,
        )
        check(
            f"{name}: timeout_s",
            self.timeout_s,
            "> 0",
            lambda v: math.isfinite(v) and v > 0,
        )
        check(
            f"{name}: min_start_goal_distance_m",
            self.min_start_goal_distance_m,
            ">= 0",
            lambda v: math.isfinite(v) and v >= 0,
        )
        for field in ("stop_at_rest_s", "stop_at_stall_s"):
            if getattr(self, field) is not None:
                check(
                    f"{name}: {field}",
                    getattr(self, field),
                    ">= 0 s (0 or null: off)",
                    lambda v: math.isfinite(v) and v >= 0,
                )
        if self.duration_s is not None:
            check(
                f"{name}: duration_s",
                self.duration_s,
                "> 0",
                lambda v: math.isfinite(v) and v > 0,
            )
        self.start.validate(f"{name}: start")
        self.goal.validate(f"{name}: goal")
        self.faults.validate(f"{name}: faults")
        self.robot.validate(f"{name}: robot")
        for d in self.diagnosis:
            if d not in DIAGNOSIS_SOURCES:
                raise ValueError(
                    f"{name}: diagnosis: {d!r} is not one of "
                    f"{', '.join(DIAGNOSIS_SOURCES)}"
                )
        if not self.diagnosis or not self.camera:
            raise ValueError(
                f"{name}: diagnosis and camera must list at least one choice"
            )
        if self.obstacle_layouts is not None and not self.obstacle_layouts:
            raise ValueError(
                f"{name}: obstacle_layouts must not be empty "
                "(use [[]] for no obstacles)"
            )
        return self


def load_study(path) -> tuple[StudyConfig, ScenarioConfig]:
    """Loads a study file (or a shipped one by name: 'robustness', 'quick')
    and its base scenario."""
    path = find_config_file(path, STUDY_DIR, "study")
    study = load_yaml_typed(StudyConfig, filename=path)
    from pydrake.common.yaml import yaml_load_data

    with open(path, encoding="utf-8") as f:
        _forms_from_file(study, yaml_load_data(f.read()))
    study.validate(path)
    base = study.base
    beside = os.path.join(os.path.dirname(os.path.abspath(path)), base)
    scenario = load_scenario(beside if os.path.exists(beside) else base)
    check_layouts(study, scenario, path)
    return study, scenario


#: The `obstacle_layout` of a sample drawn without `obstacle_layouts`: the
#: base scenario's obstacles.
BASE_LAYOUT = -1


def study_layouts(study: StudyConfig, base: ScenarioConfig) -> dict:
    """The study's obstacle layouts by their `obstacle_layout` number (a
    sample's drawn column): {k: obstacles} for each of `obstacle_layouts`,
    or {BASE_LAYOUT: the base scenario's obstacles} without them. Every
    layout sits in the base scenario's wall."""
    if study.obstacle_layouts is None:
        return {BASE_LAYOUT: list(base.workspace.obstacles)}
    return dict(enumerate(study.obstacle_layouts))


def layout_scenario(base: ScenarioConfig, obstacles) -> ScenarioConfig:
    """The base scenario with `obstacles`, fault-free, started and aimed at
    the free point farthest from every obstacle and the wall (on a 5 cm
    grid), validated: ValueError when the layout is not admissible
    (obstacles outside the wall or overlapping, and, unless the base's
    workspace.allow_blocked_passages, a gap narrower than the robot)."""
    sc = copy.deepcopy(base)
    sc.workspace.obstacles = copy.deepcopy(list(obstacles))
    sc.faults = FaultConfig()
    ws, radius = sc.workspace, sc.robot.robot_radius_m
    cx, cy = ws.center
    steps = np.arange(-ws.radius, ws.radius + 1e-9, 0.05)
    best = max(
        (
            (_clearance(ws, (cx + x, cy + y), radius), cx + x, cy + y)
            for x in steps
            for y in steps
        ),
    )
    if best[0] <= 0:
        raise ValueError(
            f"no room for the robot (radius {radius:g} m) between the "
            "obstacles and the wall"
        )
    sc.start = sc.goal = [float(best[1]), float(best[2]), 0.0]
    return sc.validate()


def check_layouts(study: StudyConfig, base: ScenarioConfig, name: str = ""):
    """ValueError (one line, naming the layout) unless every obstacle
    layout of the study is admissible in the base scenario
    (`layout_scenario`)."""
    if study.obstacle_layouts is None:
        return
    for k, obstacles in study_layouts(study, base).items():
        try:
            layout_scenario(base, obstacles)
        except ValueError as e:
            message = str(e).split(": workspace: ", 1)[-1]
            raise ValueError(
                f"{name or study.name}: obstacle_layouts[{k}] is not admissible: "
                f"{message}"
            ) from None


def _forms_from_file(value, tree):
    """A `Real` the file gives replaces its default, form and all: YAML
    loading merges the file's keys into the default (``effectiveness:
    {uniform: ...}`` over ``fixed: 0.5`` would hold both), so each form the
    file's mapping does not name is cleared. Walks `value` (the loaded
    study) along `tree` (the file's YAML data)."""
    if isinstance(value, Real):
        if isinstance(tree, dict) and set(tree) & set(REAL_FORMS):
            for form in REAL_FORMS:
                if form not in tree:
                    setattr(value, form, None)
    elif dataclasses.is_dataclass(value) and isinstance(tree, dict):
        for key, sub in tree.items():
            if hasattr(value, key):
                _forms_from_file(getattr(value, key), sub)
    elif isinstance(value, list) and isinstance(tree, list):
        for item, sub in zip(value, tree):
            _forms_from_file(item, sub)


class InfeasibleSample(ValueError):
    """No feasible start/goal pair within `max_tries` draws; `drawn` holds
    the sample's other drawn parameters (its layout, faults ...)."""

    def __init__(self, message: str, drawn: dict | None = None):
        super().__init__(message)
        self.drawn = dict(drawn or {})


def _choose(rng, values):
    return values[int(rng.integers(len(values)))]


def _possible_kinds(kinds, wheels, index) -> list[str]:
    """The kinds a sample with faulty `wheels` can take: not "locked" for two
    wheels (two locks, or a lock and a loss, leave fewer than two degrees of
    freedom)."""
    if len(wheels) < 2:
        return list(kinds)
    possible = [k for k in kinds if k != LOCKED]
    if not possible:
        raise ValueError(
            f"sample {index}: faults.kinds [locked] with two faulty wheels "
            f"{wheels}: a locked wheel takes two degrees of freedom; add loss "
            "or partial to kinds"
        )
    return possible


def sample_scenario(
    study: StudyConfig, base: ScenarioConfig, index: int
) -> tuple[ScenarioConfig, dict]:
    """Sample `index` of the study: its scenario and the drawn parameters
    (a flat dict for the results table). Depends only on (seed, index)."""
    rng = np.random.default_rng([int(study.seed), int(index)])
    sc = copy.deepcopy(base)
    sc.name = f"{study.name}-{index:05d}"
    if study.duration_s is not None:
        sc.duration_s = study.duration_s
    sc.stop_at_rest_s = study.stop_at_rest_s
    sc.stop_at_stall_s = study.stop_at_stall_s
    if study.obstacle_layouts is not None:
        layout = int(rng.integers(len(study.obstacle_layouts)))
        sc.workspace.obstacles = copy.deepcopy(study.obstacle_layouts[layout])
    else:
        layout = -1
    faults = study.faults
    wheels = (
        list(base.faults.wheels)
        if faults.sets is None
        else list(_choose(rng, faults.sets))
    )
    kind = _choose(rng, _possible_kinds(faults.kinds, wheels, index))
    if faults.time_s is not None:
        fault_time, fault_progress = max(0.0, faults.time_s.draw(rng)), None
    elif faults.progress is not None:
        fault_time, fault_progress = None, faults.progress.draw(rng)
    else:
        fault_time, fault_progress = base.faults.time_s, base.faults.progress
    effectiveness = faults.effectiveness.draw(rng)
    sc.faults.wheels = wheels
    sc.faults.time_s = fault_time
    sc.faults.progress = fault_progress
    sc.faults.kinds = [
        WheelFaultConfig(w, kind, effectiveness)
        if kind == PARTIAL
        else WheelFaultConfig(w, kind)
        for w in wheels
    ]
    sc.control_heading = sc.faults.degrees_of_freedom_lost() < 2 and (
        base.control_heading
    )
    sc.diagnosis = _choose(rng, study.diagnosis)
    sc.camera.enabled = bool(_choose(rng, study.camera))
    params = {}
    robot = study.robot
    plant = copy.deepcopy(sc.robot)
    if robot.mu_static is not None:
        plant.mu_static = params["mu_static"] = robot.mu_static.draw(rng)
    if robot.mass_factor is not None:
        f = params["mass_factor"] = robot.mass_factor.draw(rng)
        plant.total_mass_kg *= f
        plant.yaw_inertia_kgm2 *= f
    if robot.axle_damping is not None:
        plant.wheel_damping_Nms = params["axle_damping"] = max(
            0.0, robot.axle_damping.draw(rng)
        )
    if params:
        sc.plant_robot = plant
    drawn = {
        "sample": int(index),
        "obstacle_layout": layout,
        "fault_set": "+".join(str(w) for w in wheels) or "none",
        "fault_kind": kind if wheels else "none",
        "fault_time_s": fault_time,
        "fault_progress": fault_progress,
        "effectiveness": effectiveness if (wheels and kind == "partial") else 1.0,
        "diagnosis": sc.diagnosis,
        "camera": sc.camera.enabled,
        **{k: float(v) for k, v in params.items()},
    }
    # Start and goal last: a feasible pair needs the sample's obstacles.
    start, goal, tries = _draw_start_goal(study, base, sc, rng)
    drawn["draws"] = tries
    if start is None:
        raise InfeasibleSample(
            f"sample {index}: no feasible start/goal pair in {study.max_tries} "
            "draws: widen the start/goal distributions or raise max_tries",
            drawn,
        )
    sc.start, sc.goal = start, goal
    drawn.update(
        start_x=start[0],
        start_y=start[1],
        start_theta=start[2],
        goal_x=goal[0],
        goal_y=goal[1],
        goal_theta=goal[2],
    )
    return sc, drawn


def _draw_start_goal(study, base, sc, rng):
    """A feasible (start, goal) pair and the draws it took; (None, None, n)
    when none of the `max_tries` draws is feasible."""
    ws, radius = sc.workspace, sc.robot.robot_radius_m
    for tries in range(1, study.max_tries + 1):
        start = study.start.draw(rng, base.start)
        goal = study.goal.draw(rng, base.goal)
        far_enough = (
            math.hypot(goal[0] - start[0], goal[1] - start[1])
            >= study.min_start_goal_distance_m
        )
        if far_enough and min(_clearance(ws, p, radius) for p in (start, goal)) > 0:
            return start, goal, tries
    return None, None, study.max_tries


def _clearance(workspace, pose, robot_radius: float) -> float:
    """Distance [m] between the robot disc at `pose` and the nearest wall or
    obstacle of `workspace` (a WorkspaceConfig); negative: a collision."""
    x, y = pose[0], pose[1]
    c = workspace.radius - math.hypot(x - workspace.center[0], y - workspace.center[1])
    for o in workspace.obstacles:
        c = min(c, math.hypot(x - o.center[0], y - o.center[1]) - o.radius)
    return c - robot_radius
