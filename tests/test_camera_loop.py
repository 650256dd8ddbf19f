"""The camera loop: the thesis's experimental loop (figure 5-27) with
the rendered ceiling camera closing the loop, and the section 5.5
diagnosis experiments on camera poses only."""

import dataclasses
import json
import math
import os

import numpy as np
import pytest

from diagrams.analysis.scenario import camera_estimate_errors, summarize_scenario
from diagrams.cli import main
from diagrams.closed_loop import make_closed_loop, simulate_scenario
from diagrams.diagnosis import DiagnosisConfig, run_diagnosis
from diagrams.scenario import CameraLoopConfig, load_scenario
from diagrams.viz.figures import CAMERA_FIGURES, SCENARIO_FIGURES
from systems.control.navigation_controller import ControllerConfig, camera_gain_preset
from systems.plant.slip_plant import MecanumSlipPlant
from vision.estimator import DetectionFaults
from vision.imaging import ImagingModel
from vision.scene import PlanarPoseToGeometryPose

DEG = math.pi / 180.0


def camera_scenario(name, duration_s, **detection_faults):
    scenario = load_scenario(name)
    scenario.camera.enabled = True
    scenario.camera.detection_faults = DetectionFaults(**detection_faults)
    scenario.duration_s = duration_s
    return scenario.validate()


def summary_of(scenario) -> dict:
    run = simulate_scenario(scenario)
    return summarize_scenario(run.scenario, run.logs)


def check_goal(summary):
    assert summary["reached_goal"], summary
    assert not summary["collided"], summary
    assert summary["max_abs_torque_Nm"] <= 5.0
    assert summary["max_friction_ratio"] <= 1 + 1e-6


def test_nothing_downstream_of_the_camera_reads_the_ground_truth():
    scenario = camera_scenario("scenario2", 1.0)
    scenario.diagnosis = "bank"
    loop = make_closed_loop(scenario)
    connections = loop.diagram.connection_map().items()
    readers = {
        reader
        for (reader, _), (source, _) in connections
        if isinstance(source, MecanumSlipPlant)
    }
    # Inside the loop the plant's outputs go to the renderer's pose input, to
    # the camera's imaging (the motion blur during the exposure) and its
    # wheel speeds to the motors (physics: the back-EMF) only (the diagram
    # exports them for the logs) ...
    motor_feedback = {r for r in readers if r.get_name() == "wheel_speeds_selector"}
    assert len(motor_feedback) == 1
    # (The selectors of the true state that only the exported outputs read,
    # and the fault injector: the world's, it times a fault by the true
    # pose.)
    logged_only = {
        r
        for r in readers
        if r.get_name().endswith("_selector")
        and all(
            reader is loop.actuation.injector
            for (reader, _), (source, _) in connections
            if source is r
        )
    }
    assert {r.get_name() for r in logged_only} == {
        "pose_selector",
        "wheel_angles_selector",
        "body_velocity_selector",
    }
    assert {type(r) for r in readers - motor_feedback - logged_only} == {
        PlanarPoseToGeometryPose,
        ImagingModel,
    }
    (selector,) = motor_feedback
    fed = {reader for (reader, _), (source, _) in connections if source is selector}
    assert fed == {loop.actuation.actuators}
    # ... and only the imaged frame leaves the imaging, into the estimator.
    imaging = loop.camera.imaging
    frame_readers = {
        reader for (reader, _), (source, _) in connections if source is imaging
    }
    assert frame_readers == {loop.camera.estimator}
    # ... and the controller's gains are the camera preset.
    assert scenario.controller_config() == camera_gain_preset()
    assert camera_gain_preset().nominal.K < ControllerConfig().nominal.K


def test_camera_settings_from_the_scenario_file(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "name: s\nstart: [0.5, 0.5, 0.0]\n"
        "camera: {enabled: true, sensor: {frame_rate_hz: 60.0, width: 480, "
        "height: 400}}\n"
    )
    loop = make_closed_loop(load_scenario(path))
    assert loop.camera.estimator.period_s == pytest.approx(1.0 / 60.0)
    info = loop.camera.scene.camera_config.camera_info()
    assert (info.width(), info.height()) == (480, 400)
    path.write_text("name: s\ncamera: {enabled: true, sensor: {fov_y_deg: 200.0}}\n")
    with pytest.raises(ValueError, match="camera: CameraConfig.fov_y_deg"):
        load_scenario(path)


def test_simulate_command_with_the_camera(tmp_path, capsys):
    out = tmp_path / "lab"
    assert (
        main(
            [
                "simulate",
                "lab",
                "--camera",
                "--diagnosis",
                "bank",
                "--out",
                str(out),
                "--duration",
                "1.5",
                "--quiet",
            ]
        )
        == 0
    )
    assert set(SCENARIO_FIGURES) | set(CAMERA_FIGURES) <= set(os.listdir(out))
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "pose_error_rms_m",
        "pose_error_max_m",
        "heading_error_rms_rad",
        "marker_detection_rate",
        "camera_frame_ms_median",
    ):
        assert math.isfinite(summary[key]), key
    # Every image of the 1.5 s found (the log sample before the first image
    # is not an image).
    assert summary["marker_detection_rate"] == 1.0
    assert summary["diagnosis"]["source"] == "bank"
    assert json.loads(capsys.readouterr().out)["marker_detection_rate"] == 1.0


def test_scenario1_estimation_accuracy_and_goal():
    # The goal is reached at about 23 s; the thesis's 60 s add nothing.
    summary = summary_of(camera_scenario("scenario1", 30.0))
    assert summary["pose_error_rms_m"] <= 0.003
    assert summary["heading_error_rms_rad"] <= 0.5 * DEG
    assert summary["pose_error_max_m"] <= 0.010
    assert summary["heading_error_max_rad"] <= 2.0 * DEG
    assert summary["marker_detection_rate"] >= 0.99
    check_goal(summary)


def test_lab_run_reaches_the_goal():
    summary = summary_of(camera_scenario("lab", 8.0))
    check_goal(summary)


def test_scenario2_is_diagnosed_online_from_camera_poses():
    scenario = camera_scenario("scenario2", 22.0)
    scenario.diagnosis = "bank"
    run = simulate_scenario(scenario)
    summary = summarize_scenario(run.scenario, run.logs)
    assert summary["diagnosis"]["isolated_wheels"] == [1]
    assert summary["diagnosis"]["isolation_time_s"] >= scenario.faults.time_s
    check_goal(summary)


def test_scenario3_reaches_the_goal_position():
    summary = summary_of(camera_scenario("scenario3", 25.0))
    assert not summary["heading_controlled"]
    check_goal(summary)


def test_dropped_frames_and_an_occlusion():
    scenario = camera_scenario(
        "scenario1", 30.0, drop_probability=0.1, occlusions=[[3.0, 3.5]], seed=3
    )
    # The thesis's law (camera gains); the certified law: the next test.
    scenario.controller = dataclasses.replace(
        scenario.controller_config(), navigation="thesis"
    )
    scenario.diagnosis = "bank"
    run = simulate_scenario(scenario)
    summary = summarize_scenario(run.scenario, run.logs)
    valid = run["camera_valid"][:, 0] > 0.5
    occluded = (run["camera_timestamp"][:, 0] >= 3.0) & (
        run["camera_timestamp"][:, 0] < 3.5
    )
    assert not valid[occluded].any()
    assert 0.8 <= summary["marker_detection_rate"] <= 0.93
    assert summary["diagnosis"]["isolated_wheels"] == []  # no false alarm
    assert not run["fault_state"].any()
    check_goal(summary)


def test_an_occlusion_at_speed_is_not_read_as_a_fault():
    # The same occlusion with the certified law: the robot drives blind
    # through it at up to 1.1 m/s, and two wheels reach the motors' voltage
    # limit (their commands are not delivered). The bank models that limit
    # (HypothesisBank.delivered_torques), so no wheel looks weak: no fault
    # is detected, not even for a moment. (Without it the bank isolated
    # wheel 1, or with the onset restart wheels 2 and 3, for good.)
    scenario = camera_scenario(
        "scenario1", 30.0, drop_probability=0.1, occlusions=[[3.0, 3.5]], seed=3
    )
    scenario.diagnosis = "bank"
    run = simulate_scenario(scenario)
    summary = summarize_scenario(run.scenario, run.logs)
    occluded = (run.logs.time >= 3.0) & (run.logs.time < 3.6)
    shortfall = np.abs(run["torque_command"] - run["applied_torque"])[occluded]
    assert shortfall.max() > 0.5  # a motor at its limit
    diagnosis = summary["diagnosis"]
    assert diagnosis["isolated_wheels"] == []
    assert diagnosis["outcome"] == "healthy"
    assert not run["fault_state"].any() and not run["detected"].any()
    check_goal(summary)


def test_blurred_and_dropped_frames_are_never_acted_on():
    """Three times the lab blur (ArUco reads a moving marker in a fifth of
    the frames; the estimator tracks it) and 10 % dropped frames: a lost
    frame is reported invalid and the estimate holds, every valid frame is
    accurate, and the robot still reaches the lab goal."""
    scenario = camera_scenario("lab", 5.0, drop_probability=0.1, seed=1)
    scenario.camera.imaging = scenario.camera.imaging.scaled(blur=3.0)
    run = simulate_scenario(scenario.validate())
    summary = summarize_scenario(run.scenario, run.logs)
    errors = camera_estimate_errors(run.logs)
    valid = errors["valid"]
    assert 0.8 < valid.mean() < 0.95  # frames are lost
    position = np.hypot(errors["error"][valid, 0], errors["error"][valid, 1])
    assert position.max() <= 0.008
    assert np.abs(errors["error"][valid, 2]).max() <= 1.0 * DEG
    # An invalid frame changes nothing downstream: the estimate holds.
    pose = run["camera_pose"]
    invalid = run["camera_valid"][1:, 0] < 0.5
    np.testing.assert_array_equal(pose[1:][invalid], pose[:-1][invalid])
    check_goal(summary)


@pytest.mark.parametrize(
    "wheels, heading_deg, fault_class, motions",
    [
        ((1,), 61.0, "one", 1),  # figure 5-30
        ((2, 4), 45.0, "two", 1),  # figure 5-31
        ((1, 2), 58.0, "any", 2),  # figures 5-32, 5-33: needs the left motion
        ((), 30.0, "any", 1),  # and no false alarm without a fault
    ],
)
def test_thesis_section_5_5_experiments_on_camera_poses(
    wheels, heading_deg, fault_class, motions
):
    config = DiagnosisConfig(camera=CameraLoopConfig(enabled=True))
    run = run_diagnosis(
        wheels,
        "1a",
        config,
        start_pose=(0.3, -0.2, math.radians(heading_deg)),
        strategy="tables",
        fault_class=fault_class,
    )
    assert run.correct, (run.outcome, run.candidates, run.signs)
    assert run.motions_used == motions
    # The residuals saw camera estimates, not the truth (which they track
    # to within the distance moved in one 33 ms frame).
    error = np.hypot(*(run.signals["measured_pose"] - run.signals["pose"])[:, :2].T)
    speed, frame = config.motion.speed_mps, 1.0 / 30.0
    assert 0.0 < error.max() <= speed * frame + 0.001


def test_diagnosis_through_dropped_frames_and_an_occlusion():
    # While the marker is lost the estimator holds its last pose; compared
    # with the moving nominal pose that would raise a residual flag.
    config = DiagnosisConfig(
        camera=CameraLoopConfig(
            enabled=True,
            detection_faults=DetectionFaults(
                drop_probability=0.1, occlusions=[[0.5, 0.9]], seed=2
            ),
        )
    )
    for wheels in ((), (1,)):
        run = run_diagnosis(wheels, "1a", config, start_pose=(0.3, -0.2, 1.0))
        assert run.correct, (wheels, run.outcome, run.candidates, run.signs)
        if not wheels:
            assert not np.any(run.signals["flags"]) and not np.any(
                run.signals["detected"]
            )


def test_a_run_whose_marker_was_never_seen_summarizes_without_errors():
    # Every image invalid (the marker out of view from the start): the
    # summary says so, with no estimate error, instead of failing the run.
    from diagrams.analysis.logs import Logs
    from diagrams.analysis.scenario import camera_summary

    t = np.arange(0.0, 1.0, 0.1)
    logs = Logs(
        t,
        {
            "pose": np.zeros((t.size, 3)),
            "camera_pose": np.zeros((t.size, 3)),
            "camera_valid": np.zeros((t.size, 1)),
            "camera_timestamp": np.concatenate([[-np.inf], t[:-1]])[:, None],
        },
        {"camera_frame_times_s": np.full((t.size, 3), 1e-3)},
    )
    summary = camera_summary(logs)
    assert summary["marker_detection_rate"] == 0.0
    assert (
        summary["pose_error_rms_m"] is None and summary["heading_error_max_rad"] is None
    )
