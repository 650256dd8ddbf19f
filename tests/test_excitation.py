"""Active diagnosis: the excitation law, the bank's predictions of it, the
planner's choice of motion, and the closed loop that asks its wheels."""

import dataclasses
import math

import numpy as np
import pytest

from diagrams.analysis.scenario import summarize_scenario
from diagrams.closed_loop import simulate_scenario
from diagrams.diagnosis import DiagnosisConfig, run_diagnosis
from diagrams.scenario import FaultConfig, load_scenario
from systems.control.excitation import (
    DIRECTION_NAMES,
    DIRECTIONS,
    PLAN,
    PLAN_SIZE,
    ExcitationConfig,
    ExcitationLaw,
)
from systems.control.navigation_function import CircularObstacle, Workspace
from systems.diagnosis.excitation_planner import ExcitationPlanner
from systems.diagnosis.hypothesis_bank import (
    BANK_HYPOTHESES,
    EFFECTIVENESS,
    VELOCITY,
    BankConfig,
    HypothesisBank,
)
from systems.model.angles import wrap_angle
from systems.model.mecanum_model import MecanumModel

MODEL = MecanumModel()
LAW = ExcitationLaw(MODEL, ExcitationConfig())
PERIOD = 1 / 30


def _plan(direction, v0=(0.0, 0.0, 0.0), e=(1.0, 1.0, 1.0, 1.0), start=0.0):
    plan = PLAN(np.zeros(PLAN_SIZE))
    plan.active, plan.start, plan.duration = 1.0, start, LAW.duration(v0)
    plan.v0_x, plan.v0_y, plan.v0_w = v0
    plan.direction = direction
    plan.e1, plan.e2, plan.e3, plan.e4 = e
    return plan


@pytest.mark.parametrize("direction", range(len(DIRECTIONS)))
def test_reference_starts_at_v0_peaks_along_its_direction_and_ends_at_rest(direction):
    c = LAW.config
    v0 = np.array([0.3, -0.2, 0.4])
    brake = LAW.brake_time(v0)
    duration = LAW.duration(v0)
    v_start, _ = LAW.reference(direction, v0, brake, 0.0)
    np.testing.assert_allclose(v_start, v0)
    v_end, a_end = LAW.reference(direction, v0, brake, duration)
    np.testing.assert_allclose(v_end, 0.0, atol=1e-12)
    np.testing.assert_allclose(a_end, 0.0, atol=1e-12)
    # From rest, the cruise runs at the configured speed along the direction
    # (the turn at the configured yaw rate).
    cruise = c.ramp_s + 0.5 * c.cruise_distance_m / c.speed_mps
    v, _ = LAW.reference(direction, np.zeros(3), c.brake_s, cruise)
    d = np.array(DIRECTIONS[direction][1])
    peak = c.yaw_rate_radps if d[2] else c.speed_mps
    np.testing.assert_allclose(v, peak * d, atol=1e-12)


def test_reference_acceleration_is_the_derivative_of_the_reference(rng):
    v0 = rng.normal(scale=0.3, size=3)
    brake = LAW.brake_time(v0)
    h = 1e-6
    for direction in range(len(DIRECTIONS)):
        for t in rng.uniform(0.0, LAW.duration(v0), size=5):
            _, a = LAW.reference(direction, v0, brake, t)
            ahead, _ = LAW.reference(direction, v0, brake, t + h)
            behind, _ = LAW.reference(direction, v0, brake, t - h)
            np.testing.assert_allclose(a, (ahead - behind) / (2 * h), atol=1e-5)


def test_law_torques_deliver_the_demanded_acceleration_in_the_nominal_model(rng):
    # M_m v_dot = A_m tau - B_m(v): the four-wheel law gives
    # a_ref + K (v_ref - v) exactly (below the torque limit).
    K = LAW.config.velocity_gain_per_s
    for direction in range(len(DIRECTIONS)):
        plan = _plan(direction)
        for t in (0.1, 0.3, 0.5, 0.7):
            v = rng.normal(scale=0.05, size=3)
            tau = LAW.torques(plan, t, v)
            assert np.abs(tau).max() < MODEL.params.torque_limit_Nm
            v_ref, a_ref = LAW.reference(
                direction, np.zeros(3), LAW.brake_time(np.zeros(3)), t
            )
            a = MODEL.M_m_inv @ (MODEL.A_m @ tau - MODEL.reduced_bias(v))
            np.testing.assert_allclose(a, a_ref + K * (v_ref - v), atol=1e-9)


def test_law_does_not_drive_an_unused_wheel_and_divides_by_the_effectiveness():
    v = np.array([0.05, 0.0, 0.0])
    full = LAW.torques(_plan(0, e=(1.0, 1.0, 1.0, 1.0)), 0.2, v)
    without = LAW.torques(_plan(0, e=(1.0, 0.0, 1.0, 1.0)), 0.2, v)
    assert without[1] == 0.0 and full[1] != 0.0
    weak = LAW.torques(_plan(0, e=(1.0, 1.0, 0.5, 1.0)), 0.2, v)
    # Delivered torques (e * tau) equal the healthy robot's.
    np.testing.assert_allclose(weak * [1.0, 1.0, 0.5, 1.0], full, atol=1e-12)


def test_rollout_of_any_hypotheses_matches_the_whole_bank(rng):
    # The bank's models predict the same for a hypothesis whether it is
    # rolled out with all 21 or picked out of them (the lock groups of any
    # stack of hypotheses).
    bank = HypothesisBank(MODEL, PERIOD)
    n = len(BANK_HYPOTHESES)
    X = np.zeros((n, 12))
    X[:, VELOCITY] = rng.normal(scale=0.1, size=(n, 3))
    X[:, EFFECTIVENESS] = rng.uniform(0.2, 1.0, size=(n, 4))
    X[:, 10] = X[:, 11] = 1.0
    tau = rng.normal(scale=0.3, size=4)
    every = bank.rollout(X, np.arange(n), lambda k, Xk: np.tile(tau, (len(Xk), 1)), 5)
    pick = np.array([0, 3, 12, 15, 20, 12])
    some = bank.rollout(X[pick], pick, lambda k, Xk: np.tile(tau, (len(Xk), 1)), 5)
    np.testing.assert_allclose(some, every[:, pick], atol=1e-12)


def _planner(workspace=None, goal=(1.5, 0.0, 0.0)):
    bank = HypothesisBank(MODEL, PERIOD)
    workspace = workspace or Workspace((0.0, 0.0), 2.5)
    return ExcitationPlanner(
        bank, LAW, workspace, MODEL.params.robot_radius_m, goal, 20.0
    ), bank


def _at(pose, hypotheses):
    X = np.zeros((len(hypotheses), 12))
    X[:, :3] = pose
    X[:, EFFECTIVENESS] = 1.0
    for row, k in enumerate(hypotheses):
        wheels, locked = BANK_HYPOTHESES[k]
        for w in wheels:
            X[row, EFFECTIVENESS.start + w - 1] = 0.0
    X[:, 10] = X[:, 11] = 1.0
    return X


def test_a_lost_wheel_is_asked_about_along_directions_that_drive_it():
    # "none" against "wheel 1 lost": along the diagonal where wheel 1 does
    # not roll (H_1 d = 0, d = (1, 1) / sqrt 2) its torque is nil and the
    # two predictions agree; every other direction tells them apart.
    planner, _ = _planner()
    hypotheses = np.array(
        [BANK_HYPOTHESES.index(((), False)), BANK_HYPOTHESES.index(((1,), False))]
    )
    X = _at((0.0, 0.0, 0.0), hypotheses)
    scores = planner.scores(X, hypotheses, np.zeros(3), np.ones(4))
    blind = [DIRECTION_NAMES.index("+x+y"), DIRECTION_NAMES.index("-x-y")]
    assert scores[blind].max() < 1e-3 * scores.max()
    others = np.delete(scores, blind)
    assert others.min() > 12.0  # each beyond the bank's decision margin


def test_a_turn_tells_a_locked_diagonal_pair_from_a_lost_one():
    planner, _ = _planner()
    hypotheses = np.array(
        [BANK_HYPOTHESES.index(((1, 4), True)), BANK_HYPOTHESES.index(((1, 4), False))]
    )
    X = _at((0.0, 0.0, 0.0), hypotheses)
    scores = planner.scores(X, hypotheses, np.zeros(3), np.array([0.0, 1.0, 1.0, 0.0]))
    turns = [DIRECTION_NAMES.index("+yaw"), DIRECTION_NAMES.index("-yaw")]
    # Along the diagonal the healthy pair drives, both keep wheels 1 and 4
    # still: only the turn separates them.
    along = [DIRECTION_NAMES.index("+x-y"), DIRECTION_NAMES.index("-x+y")]
    assert scores[turns].min() > 100 * max(scores[along].max(), 1e-9)


def test_no_excitation_drives_the_robot_towards_a_close_obstacle():
    # An obstacle 0.1 m beyond the robot's radius ahead (+x): the motions
    # that close in on it beyond the clearance are not admissible.
    r = MODEL.params.robot_radius_m
    obstacle = CircularObstacle((r + 0.1 + 0.3, 0.0), 0.3)
    planner, _ = _planner(Workspace((0.0, 0.0), 2.5, (obstacle,)))
    hypotheses = np.array(
        [BANK_HYPOTHESES.index(((), False)), BANK_HYPOTHESES.index(((2,), False))]
    )
    X = _at((0.0, 0.0, 0.0), hypotheses)
    scores = planner.scores(X, hypotheses, np.zeros(3), np.ones(4))
    assert scores[DIRECTION_NAMES.index("+x")] == -math.inf
    assert scores[DIRECTION_NAMES.index("-x")] > 0


def test_an_excitation_faster_than_the_wheel_speed_cap_is_refused():
    bank = HypothesisBank(MODEL, PERIOD)
    fast = ExcitationLaw(MODEL, ExcitationConfig(speed_mps=1.5))
    with pytest.raises(ValueError, match="excitation.speed_mps"):
        ExcitationPlanner(bank, fast, Workspace((0.0, 0.0), 2.5), 0.35, (1, 0, 0), 19.4)


@pytest.mark.parametrize(
    "field, value",
    [
        ("speed_mps", 0.0),
        ("max_requests", 0),
        ("clearance_m", -0.1),
        ("max_requests", 1.5),
    ],
)
def test_excitation_config_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=f"excitation.{field}"):
        ExcitationConfig(**{field: value}).validate()


# ------------------------------------------------------------ closed loop
def _scenario(**overrides):
    scenario = load_scenario("scenario1")
    scenario.diagnosis = "bank"
    scenario.controller = dataclasses.replace(
        scenario.controller_config(), navigation="certified"
    )
    scenario.stop_at_rest_s = 1.0
    scenario.duration_s = 30.0
    for key, value in overrides.items():
        setattr(scenario, key, value)
    return scenario


def test_a_run_that_asks_nothing_is_the_run_without_excitations():
    # Fault-free: no question arises, and the loop with the planner drives
    # exactly as the loop without it.
    scenario = _scenario(duration_s=6.0, stop_at_rest_s=None)
    asked = simulate_scenario(scenario)
    plain = simulate_scenario(
        _scenario(
            duration_s=6.0,
            stop_at_rest_s=None,
            excitation=ExcitationConfig(enabled=False),
        )
    )
    diagnosis = summarize_scenario(scenario, asked.logs)["diagnosis"]
    assert diagnosis["excitation_count"] == 0
    assert diagnosis["outcome"] == "healthy"
    np.testing.assert_array_equal(
        asked.logs["torque_command"], plain.logs["torque_command"]
    )


def test_the_health_check_at_the_goal_asks_once_and_finds_the_robot_healthy():
    scenario = _scenario(
        excitation=ExcitationConfig(health_check_at_goal=True), stop_at_rest_s=3.0
    )
    logs = simulate_scenario(scenario).logs
    summary = summarize_scenario(scenario, logs)
    (check,) = summary["diagnosis"]["excitations"]
    assert check["reason"] == "health_check"
    # Asked at rest at the goal (the arrival is declared after it).
    k = np.searchsorted(logs.time, check["start_s"])
    pose, goal = logs["pose"][k], np.asarray(scenario.goal)
    assert np.hypot(*(pose[:2] - goal[:2])) < scenario.position_tolerance_m
    assert abs(wrap_angle(pose[2] - goal[2])) < scenario.heading_tolerance_rad
    assert check["start_s"] < summary["time_to_goal_s"]
    assert summary["diagnosis"]["outcome"] == "healthy"
    assert summary["reached_goal"] and not summary["collided"]


@pytest.mark.parametrize("lookback_s", [0.3, 0.0])
def test_a_wrong_isolation_at_a_faults_onset_is_revised_by_an_excitation(
    monkeypatch, lookback_s
):
    # Wheel 2 lost 13 % of the way, at 0.6 m/s. With the bank's onset
    # restart replayed from its look-back (the default), wheel 2 is isolated
    # first. Restarted from the leader's state instead (no look-back), wheel
    # 4 explains the onset best for a moment and is isolated; the loop asks,
    # and ends believing the truth, at its goal.
    import functools

    import diagrams.builders

    monkeypatch.setattr(
        diagrams.builders,
        "BankConfig",
        functools.partial(BankConfig, onset_lookback_s=lookback_s),
    )
    scenario = _scenario(
        start=[-0.7818, -1.5256, 2.5100],
        goal=[-0.1414, 1.7117, 0.7097],
        faults=FaultConfig(wheels=[2], progress=0.1306),
    )
    summary = summarize_scenario(scenario, simulate_scenario(scenario).logs)
    diagnosis = summary["diagnosis"]
    assert diagnosis["isolated_wheels"] == [2]
    assert diagnosis["outcome"] == "isolated"
    revised = diagnosis["final_isolation_time_s"] > diagnosis["isolation_time_s"]
    assert revised == (not lookback_s)
    if revised:
        reasons = [e["reason"] for e in diagnosis["excitations"]]
        assert "revision" in reasons or "ambiguous" in reasons
    assert summary["reached_goal"] and not summary["collided"]


# -------------------------------------------------------------- open loop
@pytest.mark.parametrize("kind, believed", [("locked", [1, 4]), ("loss", [])])
def test_the_turn_tells_a_locked_diagonal_pair_from_a_lost_one(kind, believed):
    run = run_diagnosis((1, 4), "1a", DiagnosisConfig(fault_kind=kind), strategy="bank")
    assert run.isolated_set == frozenset({1, 4})
    assert [int(w) + 1 for w in np.flatnonzero(run.believed_locked)] == believed


def test_an_unisolated_excitation_ends_once_the_bank_isolates():
    # Scenario 2 with the bank and the drive's feedback (the one-process
    # mirror of tests/test_lcm_two_process.py, 5 ms of pose latency): wheel
    # 1's loss is detected at 5.67 s and isolated 0.33 s later, on the very
    # sample the planner, reading the bank's outcome of the sample before,
    # starts the excitation the detection asked for. It ends at the next
    # sample, the question answered (it used to run its whole second, a
    # turn, and one sample of timing decided whether the robot turned), and
    # the record says how long it ran.
    scenario = load_scenario("scenario2")
    scenario.diagnosis = "bank"
    scenario.stop_at_rest_s = 1.0
    scenario.duration_s = 25.0
    logs = simulate_scenario(scenario, pose_link_latency_s=0.005).logs
    summary = summarize_scenario(scenario, logs)
    isolated = summary["diagnosis"]["isolation_time_s"]
    (record,) = summary["diagnosis"]["excitations"]
    period = 1.0 / 30.0
    assert record["reason"] == "unisolated"
    assert abs(record["start_s"] - isolated) < period
    assert record["duration_s"] == pytest.approx(period)
    assert summary["diagnosis"]["excitation_time_s"] < 2 * period
    assert summary["reached_goal"] and summary["diagnosis"]["isolated_wheels"] == [1]
