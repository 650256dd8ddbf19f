"""Each `mecanum-ftc diagnose` option with a valid value: the written
diagnosis.json holds it, and the runs change as the physics says they
must. The command runs in this process on a short matrix (the runs of a
few fault sets and first directions, each with the seed it has in the full
matrix), so that an option costs a second or two."""

import json
import math

import numpy as np
import pytest

import diagrams.diagnosis as diagnosis
from diagrams.cli import main

G = 9.81


@pytest.fixture
def diagnose(monkeypatch, tmp_path, capsys):
    """diagnose(*options, keep=((faulty, first direction), ...)): runs the
    command on the matrix runs of `keep` only; returns (diagnosis.json,
    the DiagnosisRun objects, in matrix order)."""
    full = diagnosis.matrix_calls
    done = []

    def recorded(function):
        def run(*args):
            result = function(*args)
            done.append(result)
            return result

        return run

    def command(*options, keep=(((), "1a"),)):
        keep = {(tuple(faulty), direction) for faulty, direction in keep}

        def short(*args, **kwargs):
            return [
                (recorded(function), call)
                for function, call in full(*args, **kwargs)
                if (tuple(call[0]), call[1]) in keep
            ]

        monkeypatch.setattr(diagnosis, "matrix_calls", short)
        out = tmp_path / f"d{len(list(tmp_path.iterdir()))}"
        done.clear()
        argv = ["diagnose", *options, "--workers", "1", "--quiet", "--out", str(out)]
        assert main(argv) == 0
        capsys.readouterr()
        return json.loads((out / "diagnosis.json").read_text()), list(done)

    return command


def _runs(report, strategy="bank"):
    return report[strategy]["runs"]


def test_strategy_bank_or_tables_runs_that_one_only(diagnose):
    for strategy in ("tables", "bank"):
        report, runs = diagnose("--strategy", strategy)
        assert {"tables", "bank"} & set(report) == {strategy}
        assert len(runs) == 1 and len(_runs(report, strategy)) == 1


def test_noise_sets_the_pose_measurement_sigma_and_rate(diagnose):
    # Motion 1a of a fault-free run neither turns nor moves sideways: the
    # heading and y errors of the measured pose are the noise alone, its
    # standard deviation the sigma asked (100 samples: within 25 %).
    report, (run,) = diagnose("--strategy", "bank", "--noise", "0.01", "3", "30")
    noise = report["config"]["noise"]
    assert noise["position_sigma_m"] == 0.01
    assert noise["heading_sigma_rad"] == pytest.approx(math.radians(3.0))
    assert noise["rate_hz"] == 30.0
    error = run.signals["measured_pose"] - run.signals["pose"]
    assert np.std(error[:, 1]) == pytest.approx(0.01, rel=0.25)
    assert np.std(error[:, 2]) == pytest.approx(math.radians(3.0), rel=0.25)
    # No noise: the heading is measured exactly.
    _, (exact,) = diagnose("--strategy", "bank", "--noise", "0", "0", "30")
    error = exact.signals["measured_pose"] - exact.signals["pose"]
    assert np.max(np.abs(error[:, 2])) < 1e-12
    # At 5 Hz the measurement is held between samples: over the run's T
    # seconds it takes floor(5 T) + 1 values.
    _, (slow,) = diagnose("--strategy", "bank", "--noise", "0.01", "3", "5")
    values = len(np.unique(slow.signals["measured_pose"][:, 2]))
    assert values == math.floor(5.0 * slow.time[-1] + 1e-9) + 1


def test_seed_gives_run_k_the_noise_of_seed_plus_k(diagnose):
    report, (run,) = diagnose("--strategy", "bank")
    again, (same,) = diagnose("--strategy", "bank")
    other, (seeded,) = diagnose("--strategy", "bank", "--seed", "7")
    assert report["config"]["noise"]["seed"] == 0
    assert other["config"]["noise"]["seed"] == 7
    heading_noise = [
        r.signals["measured_pose"][:, 2] - r.signals["pose"][:, 2]
        for r in (run, same, seeded)
    ]
    np.testing.assert_array_equal(heading_noise[0], heading_noise[1])
    assert not np.allclose(heading_noise[0], heading_noise[2])
    assert _runs(report) == _runs(again) != _runs(other)


def test_start_heading_turns_the_motion_with_the_robot(diagnose):
    # The motions are in the body frame on an isotropic floor: starting at
    # 90 degrees the same motion is the first one turned by 90 degrees.
    _, (ahead,) = diagnose("--strategy", "bank")
    report, (turned,) = diagnose("--strategy", "bank", "--start-heading", "90")
    assert report["config"]["start_pose"] == pytest.approx([0, 0, math.pi / 2])
    assert turned.signals["pose"][0, 2] == pytest.approx(math.pi / 2)
    rotate = np.array([[0.0, -1.0], [1.0, 0.0]])
    np.testing.assert_allclose(
        turned.signals["pose"][:, :2],
        ahead.signals["pose"][:, :2] @ rotate.T,
        atol=1e-6,
    )
    assert ahead.signals["pose"][-1, 0] > 0.1  # it did move


def test_start_velocity_is_the_body_velocity_at_time_zero(diagnose):
    # ux, uy in the body frame, turned by the start heading into the world
    # frame; over the first 1/30 s the velocity is still close to it.
    report, (run,) = diagnose(
        "--strategy",
        "bank",
        "--start-velocity",
        "0",
        "0.3",
        "0.5",
        "--start-heading",
        "90",
    )
    assert report["config"]["start_velocity"] == [0.0, 0.3, 0.5]
    pose, t = run.signals["pose"], run.time
    velocity = (pose[1] - pose[0]) / (t[1] - t[0])
    np.testing.assert_allclose(velocity, [-0.3, 0.0, 0.5], atol=0.01)
    _, (rest,) = diagnose("--strategy", "bank", "--start-heading", "90")
    pose, t = rest.signals["pose"], rest.time
    np.testing.assert_allclose((pose[1] - pose[0]) / (t[1] - t[0]), 0.0, atol=0.01)


def test_plant_params_change_the_simulated_robot_only(diagnose, tmp_path):
    # On a floor with mu_s = 0.05 the wheels can push the robot at
    # mu_s g = 0.49 m/s^2 at most, less than the 1.5 v / ramp_s = 1.2 m/s^2
    # that the motion's ramp (0.2 m/s in 0.25 s) asks: every wheel slips.
    # With the nominal mu_s = 0.6 (5.9 m/s^2) none does.
    params = tmp_path / "slippery.yaml"
    params.write_text("mu_static: 0.05\n")
    report, (slippery,) = diagnose("--strategy", "bank", "--plant-params", str(params))
    assert 0.05 * G < 1.5 * 0.2 / 0.25 < 0.6 * G
    assert report["config"]["plant_robot"]["mu_static"] == 0.05
    assert report["config"]["plant_robot"]["total_mass_kg"] == 25.403  # the rest kept
    assert np.all(np.abs(slippery.signals["wheel_modes"]).max(axis=0) > 0)
    nominal_report, (nominal,) = diagnose("--strategy", "bank")
    assert nominal_report["config"]["plant_robot"] is None
    assert np.all(nominal.signals["wheel_modes"] == 0)
    # The diagnosis keeps the nominal model: the slipping robot is no
    # longer healthy to it.
    assert _runs(nominal_report)[0]["outcome"] == "healthy"
    assert _runs(report)[0]["outcome"] != "healthy"


@pytest.mark.parametrize("effectiveness", [0.3, 0.7])
def test_a_partial_fault_of_the_effectiveness_asked_is_estimated(
    diagnose, effectiveness
):
    # Wheel 2 delivers the fraction asked of its torque; the bank's estimate
    # of that fraction is within 0.05 of it, the other wheels near 1.
    report, (run,) = diagnose(
        "--strategy",
        "bank",
        "--fault-kind",
        "partial",
        "--effectiveness",
        str(effectiveness),
        keep=(((2,), "1a"),),
    )
    assert report["config"]["fault_kind"] == "partial"
    assert report["config"]["effectiveness"] == effectiveness
    (record,) = _runs(report)
    assert record["true_effectiveness"] == effectiveness
    assert record["outcome"] == "isolated" and record["isolated_set"] == [2]
    estimate = record["effectiveness"]
    assert estimate[1] == pytest.approx(effectiveness, abs=0.05)
    np.testing.assert_allclose(np.delete(estimate, 1), 1.0, atol=0.05)
    assert run.true_effectiveness == effectiveness


def test_a_locked_wheel_is_believed_locked_a_lost_one_not(diagnose):
    keep = (((2,), "1a"),)
    report, _ = diagnose("--strategy", "bank", "--fault-kind", "locked", keep=keep)
    assert report["config"]["fault_kind"] == "locked"
    (record,) = _runs(report)
    assert record["fault_kind"] == "locked" and record["believed_locked"] == [2]
    loss, _ = diagnose("--strategy", "bank", keep=keep)
    assert loss["config"]["fault_kind"] == "loss"
    assert _runs(loss)[0]["believed_locked"] == []
