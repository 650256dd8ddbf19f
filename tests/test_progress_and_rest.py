"""Faults timed by the motion (faults.progress) and runs that end at rest
at the goal (stop_at_rest_s), checked against the logged poses and
velocities."""

import math

import numpy as np
import pytest
from pydrake.systems.framework import EventStatus

from diagrams.analysis.scenario import (
    REST_SPEED_MPS,
    REST_YAW_RATE_RADPS,
    RUN_END_AND_STRIKE_KEYS,
    STALL_DRIFT_M,
    summarize_scenario,
)
from diagrams.closed_loop import simulate_scenario
from diagrams.scenario import load_scenario
from diagrams.simulation import compose_monitors
from diagrams.study.config import (
    FaultDistribution,
    Real,
    StudyConfig,
    sample_scenario,
)
from diagrams.study.report import fault_after_arrival, summarize_study
from systems.control.navigation_controller import ControllerConfig


def _progress(scenario, xy):
    """1 - |p - goal| / |start - goal| per row of `xy`."""
    start, goal = np.asarray(scenario.start[:2]), np.asarray(scenario.goal[:2])
    return 1.0 - np.linalg.norm(xy - goal, axis=1) / np.linalg.norm(start - goal)


def _progress_scenario(share, delay_s=0.0):
    sc = load_scenario("scenario2")
    sc.faults.time_s = None
    sc.faults.progress = share
    sc.faults.oracle_delay_s = delay_s
    period = sc.controller_config().period_s
    sc.log_period_s = period  # a log sample at every check
    sc.duration_s = 20.0
    return sc.validate(), period


def test_a_fault_timed_by_progress_strikes_within_one_controller_period():
    share, delay = 0.3, 0.25
    sc, period = _progress_scenario(share, delay)
    run = simulate_scenario(sc)
    summary = summarize_scenario(sc, run.logs)
    faults = summary["faults"]
    t = run.logs.time
    struck = faults["strike_time_s"]
    assert struck is not None and 0.0 < struck < t[-1]
    k = int(np.argmin(np.abs(t - struck)))
    assert t[k] == pytest.approx(struck, abs=1e-9)
    assert t[k] - t[k - 1] == pytest.approx(period)
    covered = _progress(sc, run.logs["pose"][:, :2])
    # At the strike the robot has covered the share; one period earlier it
    # had not, nor at any sample before.
    assert covered[k] >= share
    assert np.all(covered[:k] < share)
    # Where it struck: the logged pose at that time.
    np.testing.assert_allclose(
        [faults["strike_x_m"], faults["strike_y_m"]], run.logs["pose"][k, :2]
    )
    assert faults["strike_progress"] == pytest.approx(covered[k])
    # The oracle reports the fault `delay` after the strike (the first log
    # sample at or after it), and not before.
    isolated = summary["diagnosis"]["isolation_time_s"]
    assert struck + delay - 1e-9 <= isolated <= struck + delay + period + 1e-9
    assert summary["diagnosis"]["isolated_wheels"] == [1]
    # The lost wheel gets no torque from then on (the current loop decays
    # from the strike: its time constant is far below the second here).
    later = t >= struck + 1.0
    assert np.abs(run.logs["applied_torque"][later, 0]).max() < 1e-6
    assert np.abs(run.logs["applied_torque"][:k, 0]).max() > 0.1
    # The declared keys and types of the run's end and the strike.
    for key, (kind, _) in RUN_END_AND_STRIKE_KEYS.items():
        value = summary
        for part in key.split("."):
            value = value[part]
        types = {"str": (str,), "float?": (float, type(None))}[kind]
        assert isinstance(value, types), (key, value)


def test_faults_take_a_time_or_a_progress_not_both():
    sc = load_scenario("scenario2")
    sc.faults.progress = 0.5
    with pytest.raises(ValueError, match=r"faults: give one of time_s .* progress"):
        sc.validate()
    sc.faults.time_s = None
    for bad in (0.0, 1.0, -0.2, math.nan):
        sc.faults.progress = bad
        with pytest.raises(ValueError, match=r"faults.progress must be in \(0, 1\)"):
            sc.validate()
    study = StudyConfig(
        faults=FaultDistribution(time_s=Real(fixed=1.0), progress=Real(fixed=0.5))
    )
    with pytest.raises(ValueError, match="give one of time_s"):
        study.validate()
    study.faults = FaultDistribution(progress=Real(uniform=[0.0, 0.5]))
    with pytest.raises(ValueError, match=r"progress must draw within \(0, 1\)"):
        study.validate()


def test_a_study_draws_the_progress_per_sample():
    study = StudyConfig(
        base="scenario2",
        faults=FaultDistribution(progress=Real(uniform=[0.2, 0.6])),
    ).validate()
    base = load_scenario("scenario2")
    shares = []
    for i in range(5):
        sc, drawn = sample_scenario(study, base, i)
        sc.validate()
        assert sc.faults.time_s is None and drawn["fault_time_s"] is None
        assert sc.faults.progress == drawn["fault_progress"]
        assert 0.2 <= sc.faults.progress <= 0.6
        assert sc.stop_at_rest_s == 2.0  # the studies' default
        shares.append(sc.faults.progress)
    assert len(set(shares)) == 5


def _rest_scenario(stop_at_rest_s, **changes):
    sc = load_scenario("scenario2")
    # The thesis's law creeps into its goal: it never meets a 1e-9 m
    # tolerance (the certified law's exponential arrival does).
    sc.controller = ControllerConfig(navigation="thesis")
    sc.duration_s = 20.0
    sc.stop_at_rest_s = stop_at_rest_s
    sc.log_period_s = sc.controller_config().period_s
    for k, v in changes.items():
        setattr(sc, k, v)
    return sc.validate()


def _settled(sc, logs):
    """Per log sample: within the goal tolerances and at rest."""
    pose, v = logs["pose"], logs["body_velocity"]
    position = np.hypot(pose[:, 0] - sc.goal[0], pose[:, 1] - sc.goal[1])
    heading = np.abs(np.angle(np.exp(1j * (pose[:, 2] - sc.goal[2]))))
    return (
        (position <= sc.position_tolerance_m)
        & (heading <= sc.heading_tolerance_rad)
        & (np.hypot(v[:, 0], v[:, 1]) < REST_SPEED_MPS)
        & (np.abs(v[:, 2]) < REST_YAW_RATE_RADPS)
    )


def test_a_run_ends_once_at_rest_at_its_goal_and_a_restless_one_runs_its_duration():
    hold = 1.0
    stopped = simulate_scenario(_rest_scenario(hold))
    summary = summarize_scenario(stopped.scenario, stopped.logs)
    t = stopped.logs.time
    assert summary["ended"] == "at_rest"
    assert summary["sim_time_s"] == t[-1] < stopped.scenario.duration_s
    assert not stopped.logs.records["interrupted"]
    settled = _settled(stopped.scenario, stopped.logs)
    # Within tolerance and slow over the last `hold` seconds, and not
    # settled at most two controller periods before that: it ended as soon
    # as due.
    period = stopped.scenario.controller_config().period_s
    last_unsettled = t[~settled][-1]
    assert hold < t[-1] - last_unsettled <= hold + 2 * period + 1e-9
    # With a goal tolerance it cannot meet, the same robot never rests at
    # its goal: the run lasts its duration, through the same motion.
    restless = simulate_scenario(_rest_scenario(hold, position_tolerance_m=1e-9))
    summary = summarize_scenario(restless.scenario, restless.logs)
    assert summary["ended"] == "duration"
    assert restless.logs.time[-1] == restless.scenario.duration_s
    n = t.size - 1  # the stopped run's last sample is a forced one
    for name in ("pose", "body_velocity", "applied_torque"):
        np.testing.assert_array_equal(
            restless.logs[name][:n], stopped.logs[name][:n], err_msg=name
        )
    # A run that a stop request ends first is "interrupted".
    calls = iter(range(100))
    interrupted = simulate_scenario(
        _rest_scenario(hold), stop=lambda: next(calls) == 99
    )
    assert summarize_scenario(interrupted.scenario, interrupted.logs)["ended"] == (
        "interrupted"
    )


def test_composed_monitors_run_in_order_and_the_first_ending_one_wins():
    calls = []

    def passes(context):
        calls.append("passes")
        return None

    def ends(context):
        calls.append("ends")
        return EventStatus.ReachedTermination(None, "done")

    def never_reached(context):
        calls.append("never")
        return None

    status = compose_monitors(passes, None, ends, never_reached)(None)
    assert status.severity() == EventStatus.Severity.kReachedTermination
    assert calls == ["passes", "ends"]


def test_the_study_summary_sums_the_simulated_time_and_times_faults_by_their_strike():
    rows = [
        {"status": "ok", "diagnosis": "oracle", "sim_time_s": 12.5, "ended": "at_rest"},
        {
            "status": "ok",
            "diagnosis": "oracle",
            "sim_time_s": 60.0,
            "ended": "duration",
        },
        {"status": "timeout"},
    ]
    summary = summarize_study(rows)
    assert summary["sim_time_s"]["total"] == 72.5
    assert summary["ended"] == {"at_rest": 1, "duration": 1}
    faulty = {"fault_set": "1", "time_to_goal_s": 8.0, "fault_time_s": None}
    assert not fault_after_arrival({**faulty, "faults.strike_time_s": 3.0})
    assert fault_after_arrival({**faulty, "faults.strike_time_s": 9.0})
    # Never struck in a run that reached its goal (it ended at rest first).
    assert fault_after_arrival({**faulty, "faults.strike_time_s": None})


def test_the_documented_rest_thresholds_are_the_summarys():
    from diagrams import docs
    from diagrams.scenario import ScenarioConfig

    doc = docs.field_docs(ScenarioConfig)["stop_at_rest_s"]
    assert f"< {REST_SPEED_MPS:g} m/s" in doc
    assert f"< {REST_YAW_RATE_RADPS:g} rad/s" in doc
    readme = docs.README.read_text()
    assert f"< {REST_SPEED_MPS:g} m/s and |omega| < {REST_YAW_RATE_RADPS:g}" in readme


def test_a_run_that_stalls_away_from_its_goal_ends_stalled_through_the_same_motion():
    # A goal tolerance the robot cannot meet: it comes to rest just short of
    # the goal, which is a stall as far as the run's end is concerned.
    hold = 1.0
    unmeetable = {"position_tolerance_m": 1e-9}
    stalled = simulate_scenario(
        _rest_scenario(None, stop_at_stall_s=hold, **unmeetable)
    )
    summary = summarize_scenario(stalled.scenario, stalled.logs)
    t, pose = stalled.logs.time, stalled.logs["pose"]
    assert summary["ended"] == "stalled"
    assert summary["stop_at_stall_s"] == hold
    assert t[-1] < stalled.scenario.duration_s
    assert not stalled.logs.records["interrupted"]
    v = stalled.logs["body_velocity"]
    resting = (np.hypot(v[:, 0], v[:, 1]) < REST_SPEED_MPS) & (
        np.abs(v[:, 2]) < REST_YAW_RATE_RADPS
    )
    period = stalled.scenario.controller_config().period_s
    began = t[~resting][-1]  # the last moving sample
    assert hold < t[-1] - began <= hold + 2 * period + 1e-9
    rest = t > began
    drift = np.hypot(*(pose[rest, :2] - pose[rest][0, :2]).T)
    assert drift.max() <= STALL_DRIFT_M
    # Away from the goal by the tolerance's measure, yet a goal at rest
    # ends the run only through stop_at_rest_s, which is off.
    assert summary["final_position_error_m"] > 1e-9
    # The stall hold ends a run the same motion would otherwise wait out.
    full = simulate_scenario(_rest_scenario(None, **unmeetable))
    assert summarize_scenario(full.scenario, full.logs)["ended"] == "duration"
    n = t.size - 1  # the stalled run's last sample is a forced one
    np.testing.assert_array_equal(full.logs["pose"][:n], pose[:n])


def _monitor_verdicts(scenario, samples):
    """What an AtRestMonitor says at each (t, pose, body velocity) of
    `samples`, set as a bare plant's state."""
    from diagrams.closed_loop import AtRestMonitor
    from systems.plant.slip_plant import MecanumSlipPlant

    plant = MecanumSlipPlant(scenario.robot)
    context = plant.CreateDefaultContext()
    monitor = AtRestMonitor(scenario, plant, plant)
    pose_at = MecanumSlipPlant.state_indices["pose"]
    velocity_at = MecanumSlipPlant.state_indices["body_velocity"]
    verdicts = []
    for t, pose, velocity in samples:
        state = context.get_mutable_continuous_state_vector().CopyToVector()
        state[pose_at], state[velocity_at] = pose, velocity
        context.SetContinuousState(state)
        context.SetTime(t)
        status = monitor(context)
        verdicts.append(None if status is None else monitor.ended)
    return verdicts


def test_a_robot_creeping_slower_than_rest_speed_is_not_stalled_but_one_at_a_standstill_is():
    sc = _rest_scenario(None, stop_at_stall_s=2.0)
    far = np.array(sc.goal) + [1.0, 0.0, 0.0]
    creep = 0.5 * REST_SPEED_MPS  # "at rest" by speed, yet it moves on
    dt = 0.01
    times = np.arange(0.0, 10.0, dt)
    creeping = [(t, far + [creep * t, 0, 0], [creep, 0, 0]) for t in times]
    # 5 mm/s covers STALL_DRIFT_M in 2 s: the count starts again each time.
    assert creep * 2.0 >= STALL_DRIFT_M
    assert set(_monitor_verdicts(sc, creeping)) == {None}
    still = [(t, far, [0.0, 0.0, 0.0]) for t in times]
    verdicts = _monitor_verdicts(sc, still)
    first = verdicts.index("stalled")
    assert times[first] == pytest.approx(2.0)
    assert set(verdicts[:first]) == {None}
    # At the goal the stall hold does not apply, and stop_at_rest_s is off.
    at_goal = [(t, np.array(sc.goal), [0.0, 0.0, 0.0]) for t in times]
    assert set(_monitor_verdicts(sc, at_goal)) == {None}
    sc.stop_at_rest_s = 3.0
    verdicts = _monitor_verdicts(sc, at_goal)
    assert times[verdicts.index("at_rest")] == pytest.approx(3.0)
