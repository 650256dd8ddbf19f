"""The hypothesis bank: its model's Jacobian, effectiveness estimates, model
error and its inconclusive outcome."""

import numpy as np
import pytest

from diagrams.diagnosis import DiagnosisConfig, run_diagnosis
from systems.control.navigation_controller import ControllerConfig
from systems.diagnosis.hypothesis_bank import (
    BANK_HYPOTHESES,
    NUM_STATES,
    BankConfig,
    HypothesisBank,
)
from systems.model.faults import HYPOTHESES, fault_mask
from systems.model.mecanum_model import MecanumModel
from systems.model.parameters import YoubotParameters
from systems.sensors.pose_sensor import PoseNoiseConfig

MODEL = MecanumModel()


@pytest.mark.parametrize("speed, torque", [(0.3, 1.0), (1.0, 4.0)])
def test_filter_jacobian_matches_finite_differences(rng, speed, torque):
    # Every hypothesis, the locked ones (constrained dynamics) included; at
    # 1 m/s and 4 N m commands some wheels sit on the motor's falling bound.
    bank = HypothesisBank(MODEL, 1 / 30)
    n = len(BANK_HYPOTHESES)
    X = np.concatenate(
        [
            rng.normal(size=(n, 3)),
            rng.normal(scale=speed, size=(n, 3)),
            rng.uniform(0, 1, size=(n, 4)),
            rng.uniform(0.8, 1.2, size=(n, 1)),
            rng.uniform(0.5, 2.0, size=(n, 1)),
        ],
        axis=1,
    )
    tau = rng.normal(scale=torque, size=4)
    if speed > 0.5:
        delivered = bank.delivered_torques(X, tau)[0]
        assert (delivered != X[:, 6:10] * tau).any()  # the bound binds
    J = bank.jacobian(X, tau)
    h = 1e-6
    for j in range(NUM_STATES):
        dX = np.zeros_like(X)
        dX[:, j] = h
        numeric = (bank._rate(X + dX, tau) - bank._rate(X - dX, tau)) / (2 * h)
        np.testing.assert_allclose(J[:, :, j], numeric, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("wheels, direction", [((2,), "1a"), ((1, 3), "2b")])
def test_partial_fault_is_isolated_with_its_effectiveness(wheels, direction):
    config = DiagnosisConfig(fault_kind="partial", effectiveness=0.5)
    run = run_diagnosis(wheels, direction, config, strategy="bank")
    assert run.outcome == "isolated" and run.correct, run.candidates
    faulty = [w - 1 for w in wheels]
    healthy = [i for i in range(4) if i not in faulty]
    assert run.effectiveness_error <= 0.1
    # A confidence that covers the error, and healthy wheels fixed at 1.
    assert np.all(run.effectiveness_sigma[faulty] > 0)
    assert np.all(
        np.abs(run.effectiveness[faulty] - 0.5) <= 3 * run.effectiveness_sigma[faulty]
    )
    np.testing.assert_array_equal(run.effectiveness[healthy], 1.0)
    np.testing.assert_array_equal(run.effectiveness_sigma[healthy], 0.0)


@pytest.mark.parametrize(
    "plant",
    [
        YoubotParameters(total_mass_kg=25.403 * 1.1, yaw_inertia_kgm2=6.107 * 1.1),
        YoubotParameters(wheel_damping_Nms=0.02),
    ],
    ids=["mass+10%", "damping x2"],
)
@pytest.mark.parametrize("strategy", ["tables", "bank"])
def test_model_error_is_not_a_fault(plant, strategy):
    config = DiagnosisConfig(plant_robot=plant)
    for direction, wheels in (("1a", ()), ("2b", ()), ("1b", (1, 2))):
        run = run_diagnosis(wheels, direction, config, strategy=strategy)
        assert run.correct, (direction, wheels, run.outcome, run.candidates)


@pytest.mark.parametrize("wheels, direction", [((1, 3), "1a"), ((), "2b")])
def test_the_logged_conclusion_evidence_is_what_the_bank_decided_on(wheels, direction):
    # What diagnosis.png plots: at the decision, the concluded set leads
    # every other conclusion by the decision margin.
    run = run_diagnosis(wheels, direction, DiagnosisConfig(), strategy="bank")
    assert run.correct, (run.outcome, run.candidates)
    L = run.signals["conclusion_log_likelihoods"]
    k = HYPOTHESES.index(tuple(sorted(wheels)))
    lead = L[:, k] - np.delete(L, k, axis=1).max(axis=1)
    decided = np.flatnonzero(run.signals["bank_outcome"][:, 0] != 0)[0]
    margin = BankConfig().decision_margin
    assert lead[decided] > margin
    # Every conclusion's entry is one of the hypotheses' log-likelihoods,
    # or -inf for a set that no hypothesis concludes.
    H = run.signals["log_likelihoods"]
    reached = np.isclose(L[:, :, None], H[:, None, :]).any(axis=2)
    assert np.all(reached | (L == -np.inf))


def test_one_motion_cannot_tell_the_front_pair_from_the_rear_pair():
    # In 1a wheels 1&2 and 3&4 give the same motion (Table 3-3's (0, 0)
    # cell): with a single motion allowed the bank says so.
    config = DiagnosisConfig(bank=BankConfig(max_motions=1))
    run = run_diagnosis((1, 2), "1a", config, strategy="bank")
    assert run.outcome == "inconclusive" and not run.correct
    assert set(run.candidates) == {frozenset({1, 2}), frozenset({3, 4})}
    # Conservatively no wheel of either pair is trusted.
    np.testing.assert_array_equal(run.signals["bank_fault_state"][-1], 1.0)


def test_a_robot_that_starts_turning_is_diagnosed_from_odometry():
    config = DiagnosisConfig(start_velocity=(0.0, 0.0, 0.05))
    for strategy in ("tables", "bank"):
        for wheels in ((), (3,)):
            run = run_diagnosis(wheels, "1a", config, strategy=strategy)
            assert run.correct, (strategy, wheels, run.outcome, run.candidates)


def test_the_reference_coasts_from_the_measured_start_velocity():
    # Noise-free poses of a robot that starts sliding and turning: the
    # motion controller's reference (the nominal model coasting from the
    # encoders' velocity) follows the plant, which turns by degrees.
    config = DiagnosisConfig(
        noise=PoseNoiseConfig(position_sigma_m=0.0, heading_sigma_rad=0.0),
        start_velocity=(0.05, -0.03, 0.05),
    )
    run = run_diagnosis((), "2a", config, strategy="tables")
    motion = run.signals["motion_index"][:, 0] == 0
    heading = run.signals["pose"][motion, 2]
    assert heading.max() - heading.min() > np.radians(3.0)
    residuals = run.signals["body_residuals"][motion]
    assert np.abs(residuals[:, :2]).max() < 2e-3
    assert np.abs(residuals[:, 2]).max() < np.radians(0.05)


@pytest.mark.parametrize("wheels, direction", [((3,), "1b"), ((2, 4), "2a")])
def test_a_locked_wheel_is_isolated_and_recognised_as_locked(wheels, direction):
    config = DiagnosisConfig(fault_kind="locked")
    run = run_diagnosis(wheels, direction, config, strategy="bank")
    assert run.outcome == "isolated" and run.correct, run.candidates
    np.testing.assert_array_equal(run.believed_locked, fault_mask(wheels))
    # A locked wheel delivers nothing to the body.
    np.testing.assert_array_equal(run.effectiveness[[w - 1 for w in wheels]], 0.0)


def test_a_lost_wheel_is_not_taken_for_a_locked_one():
    run = run_diagnosis((3,), "1b", DiagnosisConfig(), strategy="bank")
    assert run.correct and run.kind_correct
    np.testing.assert_array_equal(run.believed_locked, 0.0)


def test_a_lost_diagonal_pair_looks_locked_and_is_not_believed_so():
    # The other pair's equal push (what a translation commands) accelerates
    # the robot along the diagonal that keeps the lost pair nearly still,
    # under 1 % of the pushing wheels' speed: the poses barely tell "lost"
    # from "locked". A controller that believed the pair locked would keep
    # one degree of freedom, so a pair needs `pair_lock_margin`.
    a = MODEL.roll_mode_acceleration(np.zeros(3), np.array([0.0, 1.0, 1.0, 0.0]))
    speeds = np.abs(MODEL.H @ a)
    assert speeds[[0, 3]].max() < 0.01 * speeds[[1, 2]].min()
    run = run_diagnosis((1, 4), "1a", DiagnosisConfig(), strategy="bank")
    assert run.correct
    L = run.signals["log_likelihoods"]
    lead = (
        L[:, BANK_HYPOTHESES.index(((1, 4), True))]
        - L[:, BANK_HYPOTHESES.index(((1, 4), False))]
    )
    # At the translation's decision point its kind is unresolved, and the
    # bank asks for the turn, in which a lost pair rolls: lost, surely.
    decided = np.searchsorted(run.time, run.isolation_time_s)
    config = BankConfig()
    assert -config.ambiguity_margin < lead[decided] < config.pair_lock_margin
    turning = run.signals["motion_index"][:, 0] == 2
    assert turning.any()
    assert lead[-1] < -config.kind_margin
    np.testing.assert_array_equal(run.believed_locked, 0.0)


def test_the_bank_delivers_what_the_motors_can_give():
    # A command beyond the motor's voltage-limited torque at the wheel's
    # speed delivers the bound (the plant's actuators, systems.model.motor):
    # the bank does not read a motor at its limit as a weak wheel.
    from systems.model.motor import MotorCurve

    bank = HypothesisBank(MODEL, 1 / 30)
    motor = MotorCurve(MODEL.params)
    n = len(BANK_HYPOTHESES)
    X = np.zeros((n, NUM_STATES))
    X[:, 3] = 1.2  # 1.2 m/s forward: the wheels at 24 of 27.7 rad/s
    X[:, 6:10], X[:, 10:] = 1.0, 1.0
    speeds = MODEL.H @ X[0, 3:6] / MODEL.params.wheel_radius_m
    tau = np.sign(speeds) * 4.0  # driving, beyond the bound at that speed
    delivered, by_effectiveness, _ = bank.delivered_torques(X, tau)
    np.testing.assert_allclose(delivered[0], motor.clip(tau, speeds))
    assert np.all(np.abs(delivered[0]) < 4.0)
    np.testing.assert_array_equal(by_effectiveness[0], 0.0)
    # Well within the bound, effectiveness times the command.
    small = 0.1 * np.sign(speeds)
    np.testing.assert_allclose(bank.delivered_torques(X, small)[0][0], small)


def test_locked_hypotheses_keep_their_wheels_still():
    # The constrained dynamics: from any state a locked hypothesis's
    # acceleration pulls its locked wheels' speeds back to zero at the
    # recovery rate, H_L a = -beta H_L v, whatever the torques.
    rng = np.random.default_rng(3)
    bank = HypothesisBank(MODEL, 1 / 30)
    n = len(BANK_HYPOTHESES)
    X = np.zeros((n, NUM_STATES))
    X[:, 3:6] = rng.normal(scale=0.2, size=(n, 3))
    X[:, 6:10] = 1.0
    X[:, 10:] = 1.0
    a = bank.accelerations(X, rng.normal(size=4))[0]
    beta = bank.config.lock_recovery_rate
    for k, (wheels, locked) in enumerate(BANK_HYPOTHESES):
        if locked:
            rows = MODEL.H[[w - 1 for w in wheels]]
            np.testing.assert_allclose(
                rows @ a[k], -beta * rows @ X[k, 3:6], atol=1e-12
            )


def _scenario2_with_the_bank(kind, effectiveness=0.5):
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import WheelFaultConfig, load_scenario

    scenario = load_scenario("scenario2")  # wheel 1 fails at 5 s
    scenario.diagnosis = "bank"
    scenario.duration_s = 12.0
    scenario.faults.kinds = [WheelFaultConfig(1, kind, effectiveness)]
    scenario.control_heading = kind != "locked"
    return simulate_scenario(scenario).logs


def test_a_rotor_that_seizes_while_moving_is_isolated_as_locked():
    # Before 5 s the locked hypotheses are wrong; restarted from the leader
    # when they lag, one of them takes the seizure (and its slide) from the
    # moment it happens.
    logs = _scenario2_with_the_bank("locked")
    t = logs.time
    isolated = np.flatnonzero(logs["fault_state"].any(axis=1))
    assert 5.0 < t[isolated[0]] < 6.0
    assert np.all(logs["fault_state"][isolated] == [1, 0, 0, 0])
    # Believed locked, not lost: the controller moves so as to keep the
    # wheel still, and no wheel slides once the seizure's slide is over
    # (pushing as if it rolled freely slid the wheels at up to 0.9 m/s).
    settled = t > t[isolated[0]] + 0.5
    assert np.abs(logs["slip_velocities"][settled]).max() < 0.01


def test_the_controller_keeps_using_a_wheel_the_bank_estimates_usable():
    logs = _scenario2_with_the_bank("partial")
    t = logs.time
    isolated = np.flatnonzero(logs["fault_state"][:, 0] > 0.5)
    assert isolated.size and t[isolated[0]] < 12.0
    # Isolated (the diagnosis), yet still commanded by the controller.
    after = logs["torque_command"][isolated, 0]
    assert np.abs(after).max() > 0.1


def test_a_weakened_pair_keeps_the_heading_controlled():
    # Wheels 2 and 4 deliver 0.32 of their torque from 3 s (above
    # usable_above, 0.3): isolated, they stay usable with their estimate,
    # so three degrees of freedom are left and the robot arrives with its
    # goal heading. (With "usable" meaning surely above 0.3, an estimate of
    # 0.32 never was: the heading was dropped and the run ended 2.6 rad off.)
    from diagrams.analysis.scenario import summarize_scenario
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import WheelFaultConfig, load_scenario

    scenario = load_scenario("scenario1")
    scenario.diagnosis = "bank"
    scenario.duration_s, scenario.stop_at_rest_s = 30.0, 1.0
    scenario.faults.wheels, scenario.faults.time_s = [2, 4], 3.0
    scenario.faults.kinds = [
        WheelFaultConfig(w, "partial", 0.32) for w in scenario.faults.wheels
    ]
    logs = simulate_scenario(scenario).logs
    summary = summarize_scenario(scenario, logs)
    assert summary["diagnosis"]["isolated_wheels"] == [2, 4]
    assert summary["reached_goal"] and not summary["collided"]
    assert summary["final_heading_error_rad"] < scenario.heading_tolerance_rad
    # Still driven after the isolation.
    isolated = logs["fault_state"][:, 1] > 0.5
    assert np.abs(logs["torque_command"][isolated][:, [1, 3]]).max() > 0.1


def test_a_robot_resting_at_its_goal_is_not_taken_for_a_locked_one():
    # Scenario 1, fault-free, the bank in the loop: the robot rests at its
    # goal for the last 35 s. The restarted locked hypotheses predict a
    # still robot more sharply than "no fault" and the forgetting draws
    # every hypothesis towards the leader. Measured with an onset price of
    # 16: with a covariance that kept the pull-back a locked hypothesis led
    # "no fault" after 40 s; without it, it still came within 10 of it.
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import load_scenario

    scenario = load_scenario("scenario1")
    scenario.diagnosis = "bank"
    logs = simulate_scenario(scenario).logs
    L = logs["log_likelihoods"]
    locked = [k for k, (_, is_locked) in enumerate(BANK_HYPOTHESES) if is_locked]
    resting = logs.time > 30.0
    lead = L[np.ix_(resting, locked)].max(axis=1) - L[resting, 0]
    assert lead.max() < -BankConfig().decision_margin
    assert not logs["fault_state"].any()


def test_a_single_fault_does_not_grow_into_a_pair_at_its_onset():
    # Sample 940 of the robustness study with its faults at a time uniform
    # in 2-20 s (as it was shipped before they were timed by progress) and
    # runs of their whole duration: wheel 2 fails at 4.45 s while the robot
    # drives; the bank isolates {2} at 4.97 s, and for a tenth of a second
    # after that the pair 2&3 explains the transient best. Grown at once
    # (no hold), the set became {2, 3}.
    from diagrams.study.config import Real, load_study
    from diagrams.study.runner import run_sample

    study, base = load_study("robustness")
    # The study as shipped ran the thesis's navigation law (the default then).
    base.controller = ControllerConfig(navigation="thesis")
    study.faults.progress = None
    study.faults.time_s = Real(uniform=[2.0, 20.0])
    study.stop_at_rest_s = None
    study.stop_at_stall_s = None
    row = run_sample(study, base, 940)
    assert row["fault_set"] == "2" and row["status"] == "ok"
    assert row["diagnosis.isolated_wheels"] == "2"
    # (1.12 s after the onset: the fault hypotheses restart at the
    # suspected onset, bank.onset_restart_margin, and race from there.)
    assert row["diagnosis.isolation_time_s"] < row["fault_time_s"] + 1.5


@pytest.mark.parametrize("restart", [True, False])
def test_a_pair_lost_at_speed_is_isolated_right_first(monkeypatch, restart):
    # Robustness samples 3 and 369: wheels 1&3 and 1&4 fail early in the
    # motion, the robot at speed. Restarted at the suspected onset, every
    # fault hypothesis races from there and the pair is the first set
    # isolated. Without the restart the hypotheses holding 1 and 3 (or 4)
    # had seen them healthy for the whole run and lagged: another set led
    # by the margin first and was isolated, to be revised by an excitation.
    import functools

    import diagrams.builders
    from diagrams.study.config import load_study
    from diagrams.study.runner import run_sample

    if not restart:
        monkeypatch.setattr(
            diagrams.builders,
            "BankConfig",
            functools.partial(BankConfig, onset_restart_margin=None),
        )
    study, base = load_study("robustness")
    right_first = []
    for sample, pair in ((3, "1,3"), (369, "1,4")):
        row = run_sample(study, base, sample)
        assert row["status"] == "ok" and row["fault_set"] == pair.replace(",", "+")
        right_first.append(
            row["diagnosis.isolated_wheels"] == pair
            and row["diagnosis.final_isolation_time_s"]
            == row["diagnosis.isolation_time_s"]
        )
    # (Without it, sample 3 ended believing 2&3, sample 369 was revised.)
    assert right_first == ([True, True] if restart else [False, False])


def _growth_of_a_diagonal_pair(duration_s=12.0, excitation=False):
    """Scenario 2 with wheels 2 and 3 lost at 5 s, the bank in the loop (with
    its excitation planner or without): the (time, fault set) of each change
    of the isolated set."""
    from diagrams.closed_loop import simulate_scenario
    from diagrams.scenario import load_scenario

    scenario = load_scenario("scenario2")
    # The thesis's law: the certified law's faster start shows both losses
    # at once (the bank isolates the pair directly, nothing grows).
    scenario.controller = ControllerConfig(navigation="thesis")
    scenario.diagnosis = "bank"
    scenario.excitation.enabled = excitation
    scenario.duration_s = duration_s
    scenario.faults.wheels = [2, 3]
    scenario.control_heading = False  # two wheels left: position only
    logs = simulate_scenario(scenario).logs
    state = logs["fault_state"]
    changed = np.flatnonzero(np.any(np.diff(state, axis=0) != 0, axis=1)) + 1
    return [(logs.time[k], tuple(np.flatnonzero(state[k]) + 1)) for k in changed]


def test_a_single_fault_grows_into_the_pair_once_the_pair_has_led_for_the_hold(
    monkeypatch,
):
    # Without excitations: wheels 2 and 3 fail together while the robot
    # drives. Wheel 2's loss shows first and is isolated; the controller then
    # drives on wheels 1, 3, 4, and wheel 3's loss shows: the pair leads, and
    # once it has led for growth_hold_s the set grows to {2, 3} (and only
    # grows).
    (t_one, one), (t_pair, pair) = _growth_of_a_diagonal_pair()
    assert one == (2,) and pair == (2, 3)
    assert 5.0 < t_one < 6.0
    hold = BankConfig().growth_hold_s
    assert t_pair - t_one >= hold - 1e-9
    # A longer hold delays the growth by at least the difference: the hold,
    # not the dynamics alone, times it.
    import diagrams.builders

    monkeypatch.setattr(
        diagrams.builders, "BankConfig", lambda: BankConfig(growth_hold_s=hold + 2.0)
    )
    (t_one_later, one), (t_pair_later, pair) = _growth_of_a_diagonal_pair()
    assert one == (2,) and pair == (2, 3)
    assert t_one_later == pytest.approx(t_one)
    assert t_pair_later - t_pair >= 2.0 - 0.05


def test_with_excitations_the_pair_is_isolated_on_the_evidence_of_one():
    # The same run with the excitation planner: the set changes only at the
    # end of an excitation (or at the first free-motion isolation), and ends
    # at the truth.
    changes = _growth_of_a_diagonal_pair(excitation=True)
    assert changes[-1][1] == (2, 3)
    assert all(pair == (2, 3) for _, pair in changes[1:]) or len(changes) <= 3


def test_a_restarted_hypothesis_keeps_its_own_model_error_estimates():
    # Robustness sample 458 before the fix: within half a second of the pair
    # 1&4 failing at 0.6 m/s, "no fault" explained the missing torque by a
    # robot 1.6 times as heavy and undamped; the fault hypotheses restarted
    # from it inherited that (to 0.5 % of spread) and made up for the weight
    # with wheels 1 and 4 at 30 % effectiveness, which the controller then
    # drove. A restart takes the leader's motion only.
    bank = HypothesisBank(MODEL, 1.0 / 30.0, BankConfig())
    rng = np.random.default_rng(5)
    X, P = bank._initial(np.array([0.3, -0.2, 0.4]), np.array([0.5, 0.1, 0.2]))
    n = len(BANK_HYPOTHESES)
    X[:, 10] = rng.uniform(0.9, 1.1, n)
    X[:, 11] = rng.uniform(0.5, 1.5, n)
    for k in range(n):
        A = rng.normal(size=(NUM_STATES, NUM_STATES)) * bank._free[k]
        P[k] = A @ A.T * 1e-3
    leader = 0
    X[leader, 10:], X[leader, 3:6] = (1.6, 0.0), (0.7, -0.1, 0.3)
    before_X, before_P = X.copy(), P.copy()
    free = np.array([7, 8])  # 1&4 and 2&3 lost
    locked = np.array([17])  # 1&4 locked
    bank._restart_from(X, P, leader, free=free, locked=locked)
    restarted = np.concatenate([free, locked])
    np.testing.assert_array_equal(X[restarted, :6], np.tile(X[leader, :6], (3, 1)))
    np.testing.assert_array_equal(X[restarted, 10:], before_X[restarted, 10:])
    np.testing.assert_array_equal(P[restarted, 10:, 10:], before_P[restarted, 10:, 10:])
    np.testing.assert_array_equal(
        P[restarted, :6, :6], np.tile(P[leader, :6, :6], (3, 1, 1))
    )
    assert not P[restarted, 10:, :10].any() and not P[restarted, :10, 10:].any()
    # Free effectiveness back at the prior, locked wheels locked, the others
    # untouched; every covariance still symmetric positive semi-definite.
    np.testing.assert_array_equal(X[7, 6:10], [0.5, 1.0, 1.0, 0.5])
    np.testing.assert_array_equal(X[17, 6:10], [0.0, 1.0, 1.0, 0.0])
    others = np.setdiff1d(np.arange(n), restarted)
    np.testing.assert_array_equal(X[others], before_X[others])
    for k in restarted:
        np.testing.assert_allclose(P[k], P[k].T)
        assert np.linalg.eigvalsh(P[k]).min() > -1e-15


def _onset_race(lookback_s, seed, suspected_after=6):
    """A bank fed the poses of its own "no fault" model pushed from 0.3 m/s
    (2 mm, 0.3 degree noise) whose wheels 2 and 4 stop delivering at 2 s,
    stepped as `HypothesisBank._update` steps it, up to `suspected_after`
    samples after the fault: the bank, the true state then, the filters (X,
    P, L, penalties) and the look-back."""
    period = 1.0 / 30.0
    bank = HypothesisBank(MODEL, period, BankConfig(onset_lookback_s=lookback_s))
    rng = np.random.default_rng(seed)
    # The command of a steady push: 0.5 m/s^2 sideways and 0.5 rad/s^2 of
    # yaw from 0.3 m/s.
    v_start = np.array([0.0, 0.3, 0.0])
    push = MODEL.M_m @ np.array([0.0, 0.5, 0.5]) + MODEL.reduced_bias(v_start)
    tau = np.linalg.lstsq(MODEL.A_m, push, rcond=None)[0]
    onset = round(2.0 / period)
    truth = bank._initial(np.zeros(3), v_start)[0][:1]
    X, P = bank._initial(np.zeros(3), v_start)
    L, penalties = np.zeros(len(BANK_HYPOTHESES)), np.zeros(len(BANK_HYPOTHESES))
    history = np.zeros(bank._history_size)
    noise = np.array([0.002, 0.002, np.radians(0.3)])
    for k in range(onset + suspected_after + 1):
        delivered = tau * (np.array([1.0, 0.0, 1.0, 0.0]) if k >= onset else 1.0)
        half = truth + 0.5 * period * bank._rate(truth, delivered, [0])
        truth = truth + period * bank._rate(half, delivered, [0])
        pose = truth[0, :3] + rng.normal(scale=noise)
        X, P, L = bank._step(X, P, L, penalties, tau, pose, True)
        history = bank._remember(history, X, P, tau, pose, True)
        L -= L.max()
        bank._restart_lagging_locks(X, P, L, penalties)
        bank._restart_lagging_faults(X, P, L, penalties)
        if k == onset + suspected_after:
            return bank, truth[0], X, P, L, penalties, history


def test_the_look_back_replays_no_fault_into_its_own_state():
    # The look-back holds "no fault" as it was and every sample since: a
    # replay from there ends where "no fault" is now (the samples are the
    # ones it saw, in order, none missing).
    bank, _, X, P, _, _, history = _onset_race(0.3, seed=1)
    assert history[0] == round(0.3 * 30) + 1
    X_replay, P_replay, L_replay = bank._replay(
        X, P, history, bank._fault_index, bank._locked_index
    )
    np.testing.assert_allclose(X_replay[0], X[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(P_replay[0], P[0], rtol=0, atol=1e-15)


@pytest.mark.parametrize("lookback_s", [0.3, 0.0])
def test_the_onset_restart_does_not_inherit_the_leaders_motion(lookback_s):
    # Robustness sample 216 before the look-back: when the onset was
    # suspected (0.23 s after wheels 2 and 4 failed at 0.8 m/s) the leader
    # was a lock restarted a sample before, its velocity pulled onto its
    # constraint (0.33 m/s against the robot's 0.72 m/s), and every fault set
    # restarted from it: the first set isolated was wrong and two
    # excitations were needed. From the look-back, the restart is the same
    # whichever hypothesis leads and whatever its motion: every fault set is
    # replayed from "no fault" as it was, and scored against it.
    bank, _, X, P, L, penalties, history = _onset_race(lookback_s, seed=2)
    rng = np.random.default_rng(7)
    restarted = np.concatenate([bank._fault_index, bank._locked_index])
    runs = []
    for perturbed in (False, True):
        X_run, P_run, L_run = X.copy(), P.copy(), L.copy()
        if perturbed:  # another leader, off the robot's motion
            X_run[restarted, 3:6] += rng.normal(scale=0.3, size=(len(restarted), 3))
            L_run[restarted] = rng.uniform(-20.0, 5.0, len(restarted))
        bank._restart_at_onset(X_run, P_run, L_run, penalties.copy(), history)
        runs.append((X_run[restarted, :10], L_run[restarted] - L_run[0]))
    (X_a, L_a), (X_b, L_b) = runs
    if lookback_s:
        np.testing.assert_array_equal(X_a, X_b)
        np.testing.assert_array_equal(L_a, L_b)
    else:  # from the leader's state now: its motion and likelihood
        assert np.abs(X_a[:, 3:6] - X_b[:, 3:6]).max() > 0.1
        assert not np.allclose(L_a, L_b)


def test_a_pair_lost_at_cruise_speed_is_isolated_right_at_its_onset():
    # Robustness sample 216 itself: wheels 2 and 4 fail at 0.8 m/s. The
    # pair is the first set isolated, within half a second, and kept (it
    # was {2} first, revised to 2&4 2.97 s after the fault, without the
    # look-back).
    from diagrams.study.config import load_study
    from diagrams.study.runner import run_sample

    study, base = load_study("robustness")
    row = run_sample(study, base, 216)
    assert row["status"] == "ok" and row["fault_set"] == "2+4"
    assert row["diagnosis.isolated_wheels"] == "2,4"
    assert row["diagnosis.final_isolation_time_s"] == row["diagnosis.isolation_time_s"]
    assert row["diagnosis.isolation_time_s"] - row["faults.strike_time_s"] < 0.5
