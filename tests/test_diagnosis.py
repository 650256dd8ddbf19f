"""Fault isolation of every fault set from every first direction."""

import itertools

import numpy as np
import pytest

from diagrams.analysis.scenario import summarize_scenario
from diagrams.closed_loop import simulate_scenario
from diagrams.diagnosis import DiagnosisConfig, false_alarm_run
from diagrams.robustness import CASES, run_case
from diagrams.scenario import load_scenario


@pytest.mark.parametrize("strategy", ["tables", "bank"])
def test_every_fault_set_is_isolated_from_every_direction(strategy, diagnosis_report):
    _, report = diagnosis_report
    runs = report[strategy]["runs"]
    assert len(runs) == 44  # 11 fault sets (none included) x 4 first directions
    fault_sets = [(), *itertools.combinations(range(1, 5), 1)]
    fault_sets += itertools.combinations(range(1, 5), 2)
    assert {(tuple(r["true_set"]), r["first_direction"]) for r in runs} == {
        (f, d) for f in fault_sets for d in ("1a", "1b", "2a", "2b")
    }
    wrong = [
        (r["true_set"], r["motions"], r["isolated_set"])
        for r in runs
        if not r["correct"]
    ]
    assert not wrong
    summary = report[strategy]["summary"]
    assert summary["accuracy"] == 1.0
    assert summary["max_motions"] <= 2
    assert summary["false_alarms"] == 0
    assert summary["detection_delay_p95_s"] <= 0.5
    assert summary["isolation_time_p95_s"] <= 3.0


def test_a_few_fault_free_runs_raise_no_alarm():
    for seed, direction in zip(range(4), ("1a", "1b", "2a", "2b")):
        result = false_alarm_run(DiagnosisConfig(), seed, direction)
        assert not result["table_alarm"] and not result["bank_alarm"], result
        assert result["table_outcome"] == result["bank_outcome"] == "healthy"


@pytest.mark.slow
def test_no_false_alarm_in_100_fault_free_runs():
    alarms = [
        false_alarm_run(DiagnosisConfig(), 500 + k, ("1a", "1b", "2a", "2b")[k % 4])
        for k in range(100)
    ]
    assert not any(a["table_alarm"] or a["bank_alarm"] for a in alarms)


@pytest.mark.parametrize("wheel", [1, 2, 3, 4])
def test_bank_diagnoses_a_fault_during_navigation_and_the_robot_arrives(wheel):
    # The thesis's scenario 2 with a real diagnosis instead of the oracle.
    # The right set within 2 s of the fault (the active diagnosis's bound),
    # first or after a revision: wheel 2 is first taken for the diagonal
    # pair 1&4 (5.47 s) and revised by an excitation at 6.87 s; wheels 1,
    # 3 and 4 are isolated right first (6.07-6.17 s). (A wrong first set
    # is revised in 290 of the robustness study's 914 faulty runs.)
    scenario = load_scenario("scenario2")
    scenario.faults.wheels = [wheel]
    scenario.diagnosis = "bank"
    run = simulate_scenario(scenario)
    fault_state = run["fault_state"]
    expected = np.eye(4)[wheel - 1]
    np.testing.assert_array_equal(fault_state[-1], expected)
    first = np.flatnonzero(fault_state.any(axis=1))[0]
    assert run.time[first] >= scenario.faults.time_s  # no early, wrong call
    right = np.flatnonzero(np.all(fault_state == expected, axis=1))[0]
    assert np.all(fault_state[right:] == expected)  # kept once right
    assert run.time[right] <= scenario.faults.time_s + 2.0
    summary = summarize_scenario(run.scenario, run.logs)
    assert summary["reached_goal"] and not summary["collided"]


def test_diagnose_writes_both_strategies_report_by_default(diagnosis_report):
    out, report = diagnosis_report
    assert report["interrupted"] is False
    for strategy in ("tables", "bank"):  # --strategy both, the default
        summary = report[strategy]["summary"]
        assert summary["accuracy"] == 1.0
        assert summary["inconclusive"] == summary["faulty_runs_reported_healthy"] == 0
        assert len(report[strategy]["runs"]) == 44
        outcomes = {r["outcome"] for r in report[strategy]["runs"]}
        assert outcomes == {"healthy", "isolated"}
    # Only the bank estimates the effectiveness.
    assert all("effectiveness" in r for r in report["bank"]["runs"])
    assert not any("effectiveness" in r for r in report["tables"]["runs"])
    assert len(report["false_alarm_runs"]) == 1
    tables = (out / "tables.md").read_text()
    assert "Table 3-2" in tables and "Table 3-3" in tables
    assert (out / "fig3-8_wheel3_1a.png").exists()


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_the_diagnosis_holds_beyond_its_tuning_point(case):
    # Every case of the robustness table, both strategies, 100 false-alarm runs.
    for strategy, summary in run_case(case, false_alarm_runs=100).items():
        assert summary["accuracy"] == 1.0, (strategy, summary)
        assert summary["false_alarms"] == 0, (strategy, summary)
        assert summary["faulty_runs_reported_healthy"] == 0, (strategy, summary)
        if case == "shipped":
            assert summary["detection_delay_p95_s"] <= 0.5
            assert summary["isolation_time_p95_s"] <= 3.0
        if strategy == "bank" and case.startswith("partial"):
            assert summary["effectiveness_error_p95"] <= 0.1
