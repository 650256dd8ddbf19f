"""The thesis's scenarios and the fault matrix, closed loop."""

import dataclasses
import json
import math
import os

import numpy as np
import pytest

from diagrams.analysis.logs import Logs
from diagrams.analysis.scenario import motor_summary, rest_summary, summarize_scenario
from diagrams.cli import main
from diagrams.closed_loop import simulate_scenario
from diagrams.fault_matrix import (
    MAX_SETTLE_S,
    MAX_SLIP_TIME_FRACTION,
    check_case,
    default_cases,
)
from diagrams.scenario import ScenarioConfig, WheelFaultConfig, load_scenario
from diagrams.viz.figures import SCENARIO_FIGURES
from systems.control.navigation_controller import ControllerConfig
from systems.model.motor import MotorCurve

SUMMARY_KEYS = {
    "scenario",
    "sim_time_s",
    "wall_time_s",
    "realtime_factor",
    "reached_goal",
    "time_to_goal_s",
    "final_position_error_m",
    "final_heading_error_rad",
    "min_clearance_m",
    "collided",
    "max_abs_torque_Nm",
    "max_friction_ratio",
    "slip_events",
    "slip_time_fraction",
    "max_wheel_speed_radps",
    "motor_limited_fraction",
    "faults",
}


def simulate(scenario) -> dict:
    run = simulate_scenario(scenario)
    return summarize_scenario(run.scenario, run.logs)


def check_acceptance(summary, torque_limit=5.0):
    assert summary["reached_goal"], summary
    assert not summary["collided"], summary
    assert summary["max_abs_torque_Nm"] <= torque_limit
    assert summary["max_friction_ratio"] <= 1 + 1e-6
    # What a youBot can do: wheels within their motors, rolling.
    assert summary["max_wheel_speed_radps"] <= summary["motor_no_load_speed_radps"]
    assert summary["max_torque_above_available_Nm"] <= 1e-9
    assert summary["slip_time_fraction"] <= MAX_SLIP_TIME_FRACTION, summary


def with_navigation(name, navigation, **controller):
    scenario = load_scenario(name)
    scenario.controller = dataclasses.replace(
        scenario.controller_config(), navigation=navigation, **controller
    )
    return scenario.validate()


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "lab"])
def test_shipped_scenarios_reach_their_goals(name):
    # The default law (certified), against the thesis's law in the same
    # scenario: no slower than it by more than 30 %, or by more than the
    # certified law's exponential arrival takes from the speed limit to the
    # goal tolerance, ln(v_max / (rate tol)) / rate (1.5 s: lab's short run,
    # where the thesis's law brakes late and hard; docs/navigation.md,
    # "Fault states"). Faster in scenarios 1-3: the thesis's law creeps
    # over phi's plateau. That is the law's own time, without the coast
    # bound; the coast bound (a robot that loses its braking wheels coasts
    # on the axle damping, 1.8 s) costs at most another 30 % (lab: its
    # goal is 0.21 m from the inflated wall of a 1.5 m workspace).
    summary = simulate(load_scenario(name))
    assert SUMMARY_KEYS <= set(summary)
    check_acceptance(summary)
    assert summary["navigation"] == "certified"
    assert summary["navigation_k"] == load_scenario(name).navigation_function(2).k
    assert summary["final_position_error_m"] <= 0.02
    if name != "scenario3":
        assert summary["final_heading_error_rad"] <= 0.035
    thesis = simulate(with_navigation(name, "thesis"))["time_to_goal_s"]
    scenario = load_scenario(name)
    config = scenario.controller_config()
    rate = config.arrival_rate_per_s
    tail = (
        math.log(config.max_speed_mps / (rate * scenario.position_tolerance_m)) / rate
    )
    free = simulate(with_navigation(name, "certified", approach_coast_time_s=0.0))
    assert free["time_to_goal_s"] <= max(1.3 * thesis, thesis + tail)
    assert summary["time_to_goal_s"] <= 1.3 * free["time_to_goal_s"]


@pytest.mark.parametrize("name", ["scenario1", "scenario2", "scenario3", "lab"])
def test_shipped_scenarios_reach_their_goals_with_the_thesis_law(name):
    summary = simulate(with_navigation(name, "thesis"))
    check_acceptance(summary)
    assert summary["navigation"] == "thesis"
    assert summary["final_position_error_m"] <= 0.02
    if name != "scenario3":
        assert summary["final_heading_error_rad"] <= 0.035
    if name == "scenario1":
        # Within 20 % of the 23.8 s of the thesis's allocation (which slips).
        assert summary["time_to_goal_s"] == pytest.approx(23.8, rel=0.2)


def test_two_faulty_wheels_keep_to_their_speed_limit():
    # Scenario 3 (wheels 2 and 3 lost from the start): the demand keeps to
    # two_fault_max_speed_mps, well under the full limit; the body speed
    # follows it within the velocity loop's error.
    scenario = load_scenario("scenario3")
    config = scenario.controller_config()
    assert config.two_fault_max_speed_mps < config.max_speed_mps
    logs = simulate_scenario(scenario).logs
    speed = np.hypot(logs["body_velocity"][:, 0], logs["body_velocity"][:, 1])
    assert speed.max() <= config.two_fault_max_speed_mps + 0.05
    assert speed.max() >= 0.8 * config.two_fault_max_speed_mps  # it does drive


def test_the_thesis_allocation_slips_in_scenario1():
    # The thesis reports slip in scenario 1; its allocation (least squares,
    # friction ignored) with its navigation law reproduces it, the
    # traction-aware one does not.
    scenario = load_scenario("scenario1")
    scenario.controller = ControllerConfig(allocation="thesis", navigation="thesis")
    summary = simulate(scenario.validate())
    assert summary["reached_goal"]
    assert summary["slip_events"] > 0


@pytest.mark.parametrize("kind", ["locked", "partial"])
def test_scenario2_with_a_locked_or_weak_wheel_1_reaches_its_goal(kind):
    scenario = load_scenario("scenario2")
    scenario.faults.kinds = [WheelFaultConfig(1, kind, 0.5)]
    scenario.control_heading = kind != "locked"  # a lock leaves two DOF
    summary = simulate(scenario.validate())
    assert summary["faults"]["kinds"][0]["kind"] == kind
    check_acceptance(summary)
    assert summary["settle_after_goal_s"] <= MAX_SETTLE_S


# The loss faults and the pairs always; the partial and locked single faults
# as a slow study (wheel 1's are scenario 2's tests above).
MATRIX = [
    pytest.param(
        c,
        id=c.name,
        marks=[pytest.mark.slow]
        if c.name.startswith("single") and "loss" not in c.name
        else [],
    )
    for c in default_cases()
]


@pytest.mark.parametrize("case", MATRIX)
def test_fault_matrix_case(case):
    summary = simulate(case.scenario)
    checks = check_case(summary)
    assert all(checks.values()), (checks, summary)


def test_fault_matrix_command_writes_its_report_and_fails_a_failing_case(
    tmp_path, capsys, monkeypatch
):
    import diagrams.fault_matrix as fault_matrix

    def short_cases(kinds, pairs=True):
        case = fault_matrix.single_fault_case(1, kinds[0])
        case.scenario.duration_s = 2.0  # too short to reach the goal
        return [case]

    monkeypatch.setattr(fault_matrix, "default_cases", short_cases)
    out = tmp_path / "matrix"
    argv = ["fault-matrix", "--out", str(out), "--kinds", "loss", "--no-pairs"]
    assert main(argv) == 1
    report = json.loads((out / "fault_matrix.json").read_text())
    case = report["cases"]["single_1_loss"]
    assert not report["passed"] and not case["passed"]
    assert not case["checks"]["goal_reached"]
    folder = out / "cases" / "single_1_loss"
    assert {"scenario.yaml", "logs.npz", "summary.json", "fault_case.png"} <= set(
        os.listdir(folder)
    )
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed["passed"] is False and printed["cases"] == {"single_1_loss": False}
    assert "single_1_loss" in captured.err and "FAIL" in captured.err
    table = (out / "table.txt").read_text()
    assert "single_1_loss" in table and "FAIL" in table
    # `report` remakes the summaries, the report and the table from the
    # cases' scenarios and logs alone.
    written = {
        name: (out / name).read_text() for name in ("fault_matrix.json", "table.txt")
    }
    (folder / "summary.json").unlink()
    (folder / "fault_case.png").unlink()
    (out / "fault_matrix.json").unlink()
    assert main(["report", str(out), "--quiet"]) == 0
    for name, text in written.items():
        assert (out / name).read_text() == text
    assert (folder / "fault_case.png").is_file()
    # The existing folder is kept without --overwrite; a bad kind is one line.
    capsys.readouterr()
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main([*argv[:3], "--kinds", "loss,stuck", "--overwrite"])
    assert exit_.value.code == 2
    assert "'stuck' is invalid: must be one of loss, partial, locked" in (
        capsys.readouterr().err
    )


def test_motor_and_rest_summaries_from_the_logs():
    # Synthetic logs: the robot reaches the goal position at t = 2 s and
    # stops at t = 3 s; wheel 1 spins at 0.9 of the no-load speed from 1 s
    # to 2 s with the torque the back-EMF leaves there, then 0.1 N m above.
    scenario = load_scenario("scenario1")
    curve = MotorCurve(scenario.robot)
    time = np.arange(0.0, 5.0 + 1e-9, 0.01)
    n = time.size
    goal = np.asarray(scenario.goal)
    pose = np.tile(goal, (n, 1))
    pose[:, 0] += np.where(time < 2.0, 1.0, 0.0)
    velocity = np.zeros((n, 3))
    velocity[time < 3.0, 0] = 0.5
    speeds = np.zeros((n, 4))
    torque = np.zeros((n, 4))
    busy = (time >= 1.0) & (time < 2.0)
    speeds[busy, 0] = 0.9 * curve.no_load_speed
    # tau_s (1 - 0.9) is below the current limit: the voltage bound.
    available = curve.stall_torque * 0.1
    assert available < curve.current_limit
    torque[busy, 0] = available
    torque[time >= 4.0, 1] = curve.current_limit + 0.1
    logs = Logs(
        time,
        {
            "pose": pose,
            "body_velocity": velocity,
            "wheel_speeds": speeds,
            "applied_torque": torque,
        },
    )
    motors = motor_summary(scenario, logs)
    assert motors["max_wheel_speed_radps"] == pytest.approx(
        0.9
        * scenario.robot.motor_supply_voltage_V
        / (scenario.robot.motor_torque_constant_NmpA * scenario.robot.gear_ratio)
    )
    assert motors["motor_limited_fraction"] == pytest.approx(1.0 / 5.0)
    assert motors["max_torque_above_available_Nm"] == pytest.approx(0.1)
    rest = rest_summary(scenario, logs)
    assert rest["time_to_goal_position_s"] == pytest.approx(2.0)
    assert rest["rest_time_s"] == pytest.approx(3.0)
    assert rest["settle_after_goal_s"] == pytest.approx(1.0)
    # Moving again at the end: not at rest.
    velocity[-1, 2] = 1.0
    assert rest_summary(scenario, logs)["settle_after_goal_s"] is None


def test_scenario_validation_names_the_problem(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nfaults: {wheels: [2, 3]}\n")
    with pytest.raises(ValueError, match="control_heading: false"):
        load_scenario(bad)
    bad.write_text("name: bad\nfaults: {wheels: [5]}\n")
    with pytest.raises(ValueError, match="faults.wheels"):
        load_scenario(bad)
    bad.write_text(
        "name: bad\nfaults: {wheels: [1], kinds: [{wheel: 1, kind: locked}]}\n"
    )
    with pytest.raises(ValueError, match="locked wheel.*control_heading: false"):
        load_scenario(bad)
    bad.write_text(
        "name: bad\ncontrol_heading: false\nfaults: {wheels: [1, 2], "
        "kinds: [{wheel: 1, kind: locked}]}\n"
    )
    with pytest.raises(ValueError, match="fewer than two degrees of freedom"):
        load_scenario(bad)
    bad.write_text("name: bad\nfaults: {wheels: [1], kinds: [{wheel: 2}]}\n")
    with pytest.raises(ValueError, match="not in faults.wheels"):
        load_scenario(bad)
    bad.write_text("name: bad\nfaults: {wheels: [1], kinds: [{wheel: 1, kind: x}]}\n")
    with pytest.raises(ValueError, match="loss, partial, locked"):
        load_scenario(bad)
    bad.write_text(
        "name: bad\nfaults: {wheels: [1], kinds: "
        "[{wheel: 1, kind: partial, effectiveness: 1.5}]}\n"
    )
    with pytest.raises(ValueError, match="effectiveness"):
        load_scenario(bad)
    bad.write_text("name: bad\ncontroller: {navigation: rk}\n")
    with pytest.raises(ValueError, match="controller.navigation.*thesis, certified"):
        load_scenario(bad)
    bad.write_text("name: bad\nduration: 3\n")
    with pytest.raises(ValueError, match="duration"):
        load_scenario(bad)
    with pytest.raises(FileNotFoundError, match="scenario1"):
        load_scenario("no-such-scenario")
    scenario = ScenarioConfig(start=[0.4, 0.1, 0.0], goal=[-0.5, -1.5, 0.0])
    scenario.workspace = load_scenario("scenario1").workspace
    with pytest.raises(ValueError, match="obstacle"):
        simulate_scenario(scenario)


def test_simulate_command_writes_every_output(tmp_path, capsys):
    out = tmp_path / "lab"
    assert (
        main(["simulate", "lab", "--out", str(out), "--duration", "3", "--quiet"]) == 0
    )
    names = set(os.listdir(out))
    assert {"summary.json", "replay.html", "logs.npz", "scenario.yaml"} <= names
    assert set(SCENARIO_FIGURES) <= names
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    html = (out / "replay.html").read_text()
    assert "<html" in html.lower() and "ws://" not in html[:2000]
    printed = json.loads(capsys.readouterr().out)
    assert printed["scenario"] == "lab"
    # The time-weighted slip fraction from the logged modes (each sample
    # holds until the next).
    logs = Logs.load(out / "logs.npz")
    slipping = np.any(logs["wheel_modes"] != 0, axis=1)
    held = np.diff(logs.time) * slipping[:-1]
    assert summary["slip_time_fraction"] == pytest.approx(held.sum() / 3.0)


def test_report_recomputes_the_summary_and_figures_from_the_folder(tmp_path, capsys):
    out = tmp_path / "s1"
    args = ["simulate", "scenario1", "--out", str(out), "--duration", "2", "--quiet"]
    assert main(args) == 0
    written = (out / "summary.json").read_text()
    for name in [*SCENARIO_FIGURES, "summary.json", "replay.html"]:
        (out / name).unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "summary.json").read_text() == written
    assert set(SCENARIO_FIGURES) | {"replay.html"} <= set(os.listdir(out))
    capsys.readouterr()
    assert main(["report", str(tmp_path / "nothing")]) == 2
    assert "no result folder" in capsys.readouterr().err


def test_simulate_command_reports_a_bad_scenario(tmp_path, capsys):
    assert main(["simulate", "nope", "--out", str(tmp_path / "x")]) == 2
    assert "no scenario file" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_scenario_with_every_controller_section_round_trips_through_yaml(tmp_path):
    # A study writes its base scenario as YAML and every worker loads it
    # back: a config dataclass whose annotations are strings (from
    # __future__ import annotations) can be neither dumped nor loaded.
    from pydrake.common.yaml import yaml_dump_typed

    sc = load_scenario("scenario1")
    controller = sc.controller_config()
    controller.navigation = "certified"
    controller.safety_filter = True
    controller.safety.margin_m = 0.05
    sc.controller = controller
    path = tmp_path / "with_controller.yaml"
    path.write_text(yaml_dump_typed(sc))
    back = load_scenario(str(path))
    assert back.controller == controller
