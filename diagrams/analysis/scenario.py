"""The summary of a closed-loop run, from its scenario and its logs."""

import math

import numpy as np

from diagrams.analysis.contact import (
    max_friction_ratio,
    slip_events,
    slip_time_fraction,
    time_fraction,
)
from diagrams.analysis.logs import Logs
from diagrams.scenario import ScenarioConfig
from systems.control.excitation import DIRECTION_NAMES, PLAN, REASONS
from systems.model.angles import wrap_angle
from systems.model.faults import HYPOTHESES, OUTCOMES, PENDING, goal_progress
from systems.model.motor import MotorCurve
from vision.estimator import frame_time_summary

#: "At rest": |(u_x, u_y)| below this [m/s] and |omega| below
#: REST_YAW_RATE_RADPS [rad/s] (`at_rest`; scenario.stop_at_rest_s ends a
#: run on it).
REST_SPEED_MPS = 0.01
REST_YAW_RATE_RADPS = 0.05
#: "Stalled": at rest away from the goal without moving further than this
#: [m] from where the rest began (scenario.stop_at_stall_s ends a run on it;
#: a robot creeping slower than REST_SPEED_MPS still moves on).
STALL_DRIFT_M = 0.01

#: The summary keys of the run's end and of the faults' strike, with their
#: types (a study's rows hold them, the nested ones with dotted names):
#: "float?" may be null.
RUN_END_AND_STRIKE_KEYS = {
    "ended": (
        "str",
        'why the run ended: "duration" (its duration_s), "at_rest" (at the '
        'goal and at rest for stop_at_rest_s), "stalled" (at rest away from '
        'the goal for stop_at_stall_s) or "interrupted" (Ctrl-C); a '
        'study row also "timeout" (stopped by its timeout_s of wall time)',
    ),
    "stop_at_rest_s": ("float?", "the scenario's stop_at_rest_s [s]"),
    "stop_at_stall_s": ("float?", "the scenario's stop_at_stall_s [s]"),
    "faults.time_s": ("float?", "the scenario's faults.time_s [s]"),
    "faults.progress": ("float?", "the scenario's faults.progress"),
    "faults.strike_time_s": (
        "float?",
        "when the faults struck [s]; null without faults, or when they did "
        "not strike within the run",
    ),
    "faults.strike_x_m": ("float?", "x of the robot when they struck [m]"),
    "faults.strike_y_m": ("float?", "y of the robot when they struck [m]"),
    "faults.strike_progress": (
        "float?",
        "the share of its start-to-goal distance the robot had covered "
        "when they struck: 1 - |p - goal| / |start - goal|",
    ),
}


def at_rest(body_velocity):
    """Whether a body velocity (u_x, u_y, omega) (3,), or each of (n, 3),
    is at rest (`REST_SPEED_MPS`, `REST_YAW_RATE_RADPS`)."""
    v = np.asarray(body_velocity)
    return (np.hypot(v[..., 0], v[..., 1]) < REST_SPEED_MPS) & (
        np.abs(v[..., 2]) < REST_YAW_RATE_RADPS
    )


def within_goal_tolerance(scenario: ScenarioConfig, pose):
    """Whether a pose (3,), or each of (n, 3), is within the scenario's goal
    tolerances (position, and heading when controlled)."""
    position, heading = _pose_errors(scenario, np.asarray(pose))
    inside = position <= scenario.position_tolerance_m
    if scenario.control_heading:
        inside &= heading <= scenario.heading_tolerance_rad
    return inside


class RestClock:
    """When a run has rested long enough to end, fed its pose and body
    velocity sample by sample (`update`): within the scenario's goal
    tolerances and at rest (`within_goal_tolerance`, `at_rest`) for
    `at_goal_s` gives "at_rest"; at rest outside them, within
    `STALL_DRIFT_M` of where that rest began, for `stalled_s` gives
    "stalled". A hold of None or 0 is off; None otherwise."""

    def __init__(self, scenario: ScenarioConfig, at_goal_s=None, stalled_s=None):
        self._scenario = scenario
        self._holds = {True: at_goal_s or math.inf, False: stalled_s or math.inf}
        self._since = math.inf
        self._where = (math.nan, math.nan, False)

    def update(self, t: float, pose, body_velocity) -> str | None:
        if not at_rest(body_velocity):
            self._since = math.inf
            return None
        at_goal = bool(within_goal_tolerance(self._scenario, pose))
        x, y, was_at_goal = self._where
        if (
            self._since == math.inf
            or at_goal != was_at_goal
            or (not at_goal and math.hypot(pose[0] - x, pose[1] - y) > STALL_DRIFT_M)
        ):
            self._since, self._where = t, (pose[0], pose[1], at_goal)
        if t - self._since < self._holds[at_goal]:
            return None
        return "at_rest" if at_goal else "stalled"

    def hold_s(self, ended: str) -> float:
        """The hold after which `update` said `ended`."""
        return self._holds[ended == "at_rest"]


def _pose_errors(scenario: ScenarioConfig, pose):
    goal = scenario.goal
    position = np.hypot(pose[..., 0] - goal[0], pose[..., 1] - goal[1])
    heading = np.abs(wrap_angle(pose[..., 2] - goal[2]))
    return position, heading


def goal_errors(scenario: ScenarioConfig, logs: Logs):
    """Position error [m] and wrapped heading error [rad] per sample."""
    return _pose_errors(scenario, logs["pose"])


def fault_strike(scenario: ScenarioConfig, logs: Logs) -> dict | None:
    """When and where the faults struck: {"time_s", "x_m", "y_m",
    "progress"} (progress: `systems.model.faults.goal_progress`), from the
    fault injector's record; None without faults, or when they did not
    strike within the run. (Logs written before the record: the fixed
    fault time and the logged pose there.)"""
    if not scenario.faults.wheels:
        return None
    strike = logs.records.get("fault_strike")
    if strike is None:
        t = scenario.faults.fixed_time_s()
        if t is None or t > logs.time[-1]:
            return None
        x, y = logs["pose"][np.searchsorted(logs.time, t), :2]
    else:
        t, x, y = (float(v) for v in strike)
        if not math.isfinite(t):
            return None
    progress = (
        goal_progress(scenario.start, scenario.goal, x, y)
        if scenario.start[:2] != scenario.goal[:2]
        else math.nan
    )
    return {
        "time_s": float(t),
        "x_m": float(x),
        "y_m": float(y),
        "progress": float(progress),
    }


def fault_strike_time(scenario: ScenarioConfig, logs: Logs) -> float | None:
    """When the faults struck [s] (`fault_strike`); None if they did not."""
    strike = fault_strike(scenario, logs)
    return None if strike is None else strike["time_s"]


def fault_position(scenario: ScenarioConfig, logs: Logs):
    """(x, y) [m] where the robot was when its wheels failed; None without
    a fault, or when it did not strike within the run."""
    strike = fault_strike(scenario, logs)
    return None if strike is None else np.array([strike["x_m"], strike["y_m"]])


def run_end(logs: Logs) -> str:
    """Why the run ended (the "ended" of `RUN_END_AND_STRIKE_KEYS`)."""
    if "ended" in logs.records:
        return str(logs.records["ended"])
    return "interrupted" if logs.records.get("interrupted") else "duration"


def time_to_goal(scenario: ScenarioConfig, logs: Logs) -> float | None:
    """When the robot entered the goal tolerances for good (position, and
    heading when controlled) [s]; None if it is not inside them at the end
    of the log."""
    return _first_time_staying(logs.time, within_goal_tolerance(scenario, logs["pose"]))


def _first_time_staying(time, condition) -> float | None:
    """First sample time from which `condition` holds to the end (None if it
    does not hold at the end)."""
    if not condition[-1]:
        return None
    outside = np.flatnonzero(~condition)
    return float(time[0 if outside.size == 0 else outside[-1] + 1])


def motor_summary(scenario: ScenarioConfig, logs: Logs) -> dict:
    """Wheel speeds and torques against the motor curve of the simulated
    robot: the largest wheel speed (and the no-load speed it must stay
    under), the time share with a wheel on its speed-dependent (back-EMF)
    limit (`time_fraction`), and the largest excess of an applied torque over what the motor
    can give at that speed (<= 0: never above)."""
    curve = MotorCurve(scenario.simulated_robot)
    speeds = logs["wheel_speeds"]
    tau = logs["applied_torque"]
    excess = np.maximum(tau - curve.upper(speeds), curve.lower(speeds) - tau)
    return {
        "max_wheel_speed_radps": float(np.abs(speeds).max()),
        "motor_no_load_speed_radps": curve.no_load_speed,
        "motor_limited_fraction": time_fraction(
            logs.time, curve.at_limit(tau, speeds).any(axis=1)
        ),
        "max_torque_above_available_Nm": float(excess.max()),
    }


def rest_summary(scenario: ScenarioConfig, logs: Logs) -> dict:
    """When the goal position is reached (and kept), when the robot is at
    rest (`REST_SPEED_MPS`, `REST_YAW_RATE_RADPS`) and stays so, and the
    time between the two (None where it does not happen by the end)."""
    position, _ = goal_errors(scenario, logs)
    reached = _first_time_staying(logs.time, position <= scenario.position_tolerance_m)
    rest = _first_time_staying(logs.time, at_rest(logs["body_velocity"]))
    settle = None
    if reached is not None and rest is not None:
        settle = max(0.0, rest - reached)
    return {
        "time_to_goal_position_s": reached,
        "rest_time_s": rest,
        "settle_after_goal_s": settle,
    }


def summarize_scenario(scenario: ScenarioConfig, logs: Logs) -> dict:
    """summary.json of a run: goal, clearance, torques, friction, slip,
    motors (wheel speeds against the motor curve), rest after the goal,
    faults (with their kinds, and when and where they struck), how the run
    ended, allocation, the navigation law and its fault-free k, diagnosis
    (and the camera's accuracy when it closed the loop): the keys of `RUN_END_AND_STRIKE_KEYS` among them.
    Every figure is over the logs, i.e. the simulated time actually run
    (`sim_time_s`, less than duration_s when the run ended at rest).
    `wall_time_s` and `realtime_factor` are the run's wall-clock record."""
    sc = scenario
    position, heading = goal_errors(sc, logs)
    goal_time = time_to_goal(sc, logs)
    nf = sc.navigation_function(0)
    clearance = np.array([nf.clearance(p[:2]) for p in logs["pose"]])
    modes = logs["wheel_modes"]
    sim_time = float(logs.time[-1])
    wall_time = logs.records["wall_time_s"]
    return {
        "scenario": sc.name,
        "description": sc.description,
        "sim_time_s": sim_time,
        "ended": run_end(logs),
        "stop_at_rest_s": sc.stop_at_rest_s,
        "stop_at_stall_s": sc.stop_at_stall_s,
        "wall_time_s": wall_time,
        "realtime_factor": sim_time / wall_time,
        "reached_goal": goal_time is not None,
        "time_to_goal_s": goal_time,
        "final_position_error_m": float(position[-1]),
        "final_heading_error_rad": float(heading[-1]),
        # Where the robot ended (the study report maps the failed runs').
        "final_x_m": float(logs["pose"][-1, 0]),
        "final_y_m": float(logs["pose"][-1, 1]),
        "heading_controlled": sc.control_heading,
        "min_clearance_m": float(clearance.min()),
        "collided": bool(clearance.min() < 0),
        "max_abs_torque_Nm": float(np.abs(logs["applied_torque"]).max()),
        "max_friction_ratio": max_friction_ratio(
            logs["contact_forces"], sc.simulated_robot.friction_limit_N
        ),
        "slip_events": slip_events(modes),
        "mode_switches": logs.records["mode_switches"],
        "slip_time_fraction": slip_time_fraction(logs.time, modes),
        **motor_summary(sc, logs),
        **rest_summary(sc, logs),
        "faults": {
            "wheels": list(sc.faults.wheels),
            "kinds": [
                {"wheel": f.wheel, "kind": f.kind, "effectiveness": f.effectiveness}
                for f in sc.faults.wheel_faults()
            ],
            "time_s": sc.faults.time_s,
            "progress": sc.faults.progress,
            "oracle_delay_s": sc.faults.oracle_delay_s,
            **_strike_keys(fault_strike(sc, logs)),
        },
        "allocation": sc.controller_config().allocation,
        "navigation": sc.controller_config().navigation,
        "navigation_k": nf.k,
        **safety_summary(logs),
        "diagnosis": diagnosis_summary(sc, logs),
        **(camera_summary(logs) if "camera_pose" in logs else {}),
    }


def safety_summary(logs: Logs) -> dict:
    """The safety filter's share of samples where it changed the command
    and the least barrier value [m] (None without the filter)."""
    if "safety" not in logs:
        return {"safety_filter_active_fraction": None, "min_barrier_m": None}
    safety = logs["safety"]
    values = safety[:, 1]
    finite = np.isfinite(values)
    if not finite.any():
        return {"safety_filter_active_fraction": None, "min_barrier_m": None}
    return {
        "safety_filter_active_fraction": float((safety[:, 0] > 0.5).mean()),
        "min_barrier_m": float(values[finite].min()),
    }


def _strike_keys(strike: dict | None) -> dict:
    keys = ("time_s", "x_m", "y_m", "progress")
    return {f"strike_{k}": None if strike is None else strike[k] for k in keys}


def diagnosis_summary(scenario: ScenarioConfig, logs: Logs) -> dict:
    """Where the controller's fault state came from, the wheels it holds at
    the end (1..4), when it first held any and since when it has held
    those (after a revision); with the bank, its outcome
    at the end (`diagnosis_outcome`), its confidence that the isolated set
    is locked, and the excitations it asked for (`excitation_records`)."""
    fault_state = logs["fault_state"] > 0.5
    raised = np.flatnonzero(fault_state.any(axis=1))
    # Since when the final set has been held (a revised diagnosis held
    # another one before).
    other = np.flatnonzero((fault_state != fault_state[-1]).any(axis=1))
    held = other[-1] + 1 if other.size else 0
    summary = {
        "source": scenario.diagnosis,
        "isolated_wheels": [int(i) + 1 for i in np.flatnonzero(fault_state[-1])],
        "isolation_time_s": float(logs.time[raised[0]]) if raised.size else None,
        "final_isolation_time_s": float(logs.time[held])
        if fault_state[-1].any()
        else None,
    }
    if "outcome" in logs:
        confidence = float(logs["locked_confidence"][-1, 0])
        records = excitation_records(logs)
        summary.update(
            outcome=diagnosis_outcome(logs),
            locked_confidence=confidence if math.isfinite(confidence) else None,
            excitation_count=len(records),
            excitation_time_s=float(sum(r["duration_s"] for r in records)),
            excitations=records,
        )
    return summary


def diagnosis_outcome(logs: Logs) -> str:
    """The bank's outcome at the end of a closed-loop run: "isolated",
    "inconclusive" (so decided, or a detection left open: never rounded to
    healthy), or "healthy" (no fault ever detected, or a detection that an
    excitation answered)."""
    outcome = int(logs["outcome"][-1, 0])
    if outcome == PENDING:
        return "inconclusive" if logs["detected"][-1, 0] > 0.5 else "healthy"
    return OUTCOMES[outcome]


def _conclusion_lead(row) -> float:
    """The best conclusion's log-likelihood lead over the next one."""
    finite = np.sort(row[np.isfinite(row)])
    return float(finite[-1] - finite[-2]) if finite.size > 1 else math.inf


def excitation_records(logs: Logs) -> list[dict]:
    """Each excitation the planner started (from the logged plan): its
    start and duration [s] (as it ran: an unisolated one ends early once
    the bank isolates), reason, direction, and the bank's leading
    conclusion with its lead over the next one just before it started and
    as it ended."""
    if "excitation" not in logs:
        return []
    plan = logs["excitation"]
    fields = PLAN.get_fields()
    count = plan[:, fields.index("count")]
    active = plan[:, fields.index("active")] > 0.5
    starts = np.flatnonzero(np.diff(count, prepend=0.0) > 0.5)
    records = []
    likelihoods = logs["conclusion_log_likelihoods"]
    for i in starts:
        # The plan as it ended (the planner keeps its fields once inactive).
        ended = i + int(np.argmax(~active[i:])) if (~active[i:]).any() else i
        p = PLAN(plan[ended])
        end = p.start + p.duration
        before = max(i - 1, 0)
        after = min(int(np.searchsorted(logs.time, end)), len(logs.time) - 1)
        records.append(
            {
                "start_s": float(p.start),
                "duration_s": float(p.duration),
                "reason": REASONS[int(p.reason) - 1],
                "direction": DIRECTION_NAMES[int(p.direction)],
                "leader_before": _conclusion_name(likelihoods[before]),
                "lead_before": _conclusion_lead(likelihoods[before]),
                "leader_after": _conclusion_name(likelihoods[after]),
                "lead_after": _conclusion_lead(likelihoods[after]),
            }
        )
    return records


def _conclusion_name(row) -> str:
    wheels = HYPOTHESES[int(np.argmax(np.where(np.isfinite(row), row, -np.inf)))]
    return "&".join(str(w) for w in wheels) or "none"


def camera_estimate_errors(logs: Logs) -> dict:
    """Per image reported by the marker estimator (each logged image time
    stamp once, in order): ``time`` [s] (image time), ``valid`` (bool),
    ``error`` (n, 3): estimate minus the true pose interpolated at the image
    time (x, y [m], heading [rad] wrapped to (-pi, pi]), NaN where not
    valid. The log sample at t = 0, before the first image is released
    (time stamp -inf), is not an image."""
    stamps = logs["camera_timestamp"][:, 0]
    seen = np.flatnonzero(np.isfinite(stamps))
    _, first = np.unique(stamps[seen], return_index=True)
    rows = seen[first]
    time = stamps[rows]
    valid = logs["camera_valid"][rows, 0] > 0.5
    true = logs["pose"]
    truth = np.stack(
        [
            np.interp(time, logs.time, true[:, 0]),
            np.interp(time, logs.time, true[:, 1]),
            np.interp(time, logs.time, np.unwrap(true[:, 2])),
        ],
        axis=1,
    )
    error = logs["camera_pose"][rows] - truth
    error[:, 2] = wrap_angle(error[:, 2])
    error[~valid] = np.nan
    return {"time": time, "valid": valid, "error": error}


def camera_summary(logs: Logs) -> dict:
    """Estimate errors of the valid images, the detection rate, and the
    median wall-clock time per frame (the run's record)."""
    errors = camera_estimate_errors(logs)
    valid = errors["valid"]
    error = errors["error"][valid]
    position = np.hypot(error[:, 0], error[:, 1])
    angle = np.abs(error[:, 2])
    timing = frame_time_summary(logs.records["camera_frame_times_s"])

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if x.size else None

    def largest(x):
        return float(x.max()) if x.size else None

    # No valid image (the marker never seen): no error to report, None.
    return {
        "pose_error_rms_m": rms(position),
        "pose_error_max_m": largest(position),
        "heading_error_rms_rad": rms(angle),
        "heading_error_max_rad": largest(angle),
        "marker_detection_rate": float(valid.mean()) if valid.size else 0.0,
        "camera_frame_ms_median": timing.get("total_ms_median"),
    }
