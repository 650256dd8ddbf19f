"""The command line as a user meets it: one-line errors that change nothing
on disk, result folders that never cost a user's files, Ctrl-C that keeps
what was simulated, a quiet --quiet, --version, help on every option and
the live Meshcat view."""

import argparse
import contextlib
import hashlib
import importlib.util
import io
import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

import diagrams.report
from diagrams.analysis.logs import Logs
from diagrams.builders import collect_logs, log_final_sample, read_logs
from diagrams.cli import build_parser, main
from diagrams.plant_diagram import simulate_plant
from diagrams.profiles import slip_demo_profile
from diagrams.scenario import load_scenario
from diagrams.viz.live import LiveMeshcatView
from diagrams.viz.replay import quiet_meshcat

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def snapshot(root):
    """Every path under `root` (hidden ones too) with its kind and content
    hash: what a failed command must leave as it was."""
    state = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs:
            state[os.path.relpath(os.path.join(folder, name), root)] = "dir"
        for name in files:
            path = os.path.join(folder, name)
            with open(path, "rb") as f:
                state[os.path.relpath(path, root)] = hashlib.sha256(
                    f.read()
                ).hexdigest()
    return state


def run_main(argv, capsys):
    """main(argv) in process: (exit status, stdout, stderr lines)."""
    try:
        status = main(argv)
    except SystemExit as e:  # argparse's errors
        status = e.code
    out, err = capsys.readouterr()
    return status, out, [line for line in err.splitlines() if line.strip()]


def unwritable_parent(tmp_path):
    """A folder nothing can be created in. Root writes through permission
    bits, so for root a read-only kernel file system stands in."""
    if os.geteuid() == 0:
        return "/sys"
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o555)
    return str(ro)


# (id, files to create {name: text}, argv ({tmp} is the test's folder),
#  words the one-line error must hold)
OUT = ["--out", "{tmp}/out"]
BAD_INPUTS = [
    (
        "yaml-syntax",
        {"bad.yaml": "name: [unclosed\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "YAML syntax error at line 2, column 1", "line 1, column 7"],
    ),
    (
        "yaml-tab",
        {"bad.yaml": "name: x\n\tduration_s: 3\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "YAML syntax error at line 2"],
    ),
    (
        "string-for-number",
        {"bad.yaml": "name: x\nduration_s: sixty\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "duration_s = 'sixty'", "must be a number"],
    ),
    (
        "nested-string-for-number",
        {"bad.yaml": "name: x\nrobot: {total_mass_kg: heavy}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "robot.total_mass_kg = 'heavy'", "must be a number"],
    ),
    (
        "unknown-key",
        {"bad.yaml": "name: x\nduration: 3\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "duration is an unknown field", "duration_s"],
    ),
    (
        "unknown-nested-key",
        {"bad.yaml": "workspace: {obstacles: [{centre: [1, 1]}]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["workspace.obstacles[0].centre is an unknown field", "center, radius"],
    ),
    (
        "list-item-type",
        {"bad.yaml": "faults: {wheels: [1, two]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["faults.wheels[1] = 'two'", "must be an integer"],
    ),
    (
        "scalar-for-list",
        {"bad.yaml": "start: 5\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["start = 5", "must be a list of numbers"],
    ),
    (
        "bool-for-number",
        {"bad.yaml": "log_period_s: true\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["log_period_s = True", "must be a number"],
    ),
    (
        "wheel-out-of-range",
        {"bad.yaml": "faults: {wheels: [5]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "faults.wheels", "in 1..4", "[5]"],
    ),
    (
        "wheel-repeated",
        {"bad.yaml": "faults: {wheels: [2, 2]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["faults.wheels", "distinct"],
    ),
    (
        "nan-in-yaml",
        {"bad.yaml": "duration_s: .nan\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["duration_s = nan", "must be finite and > 0"],
    ),
    (
        "negative-obstacle-radius",
        {"bad.yaml": "workspace: {obstacles: [{center: [1, 1], radius: -0.2}]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["workspace.obstacles[0].radius = -0.2", "> 0 m"],
    ),
    (
        "start-in-obstacle",
        {
            "bad.yaml": "start: [1, 1, 0]\n"
            "workspace: {obstacles: [{center: [1, 1], radius: 0.2}]}\n"
        },
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "workspace: start", "obstacle 1"],
    ),
    (
        "robot-parameter-range",
        {"bad.yaml": "robot: {mu_static: -1}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "robot.mu_static = -1.0", "must be > 0"],
    ),
    (
        "camera-range",
        {"bad.yaml": "camera: {sensor: {fov_y_deg: 200}}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "fov_y_deg = 200.0", "[1, 150]"],
    ),
    (
        "simulator-accuracy",
        {"bad.yaml": "simulation: {simulator_config: {accuracy: 2}}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["simulation.simulator_config.accuracy = 2.0", "in (0, 1)"],
    ),
    (
        "two-wheels-heading",
        {"bad.yaml": "faults: {wheels: [2, 3]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "control_heading: false"],
    ),
    (
        "scenario-name",
        {},
        ["simulate", "scenario9", *OUT],
        ["no scenario file 'scenario9'", "scenario1, scenario2, scenario3"],
    ),
    (
        "scenario-is-a-folder",
        {"folder.yaml/x": ""},
        ["simulate", "{tmp}/folder.yaml", *OUT],
        ["folder.yaml", "a folder, not a file"],
    ),
    (
        "duration-inf",
        {},
        ["simulate", "lab", "--duration", "inf", *OUT],
        ["--duration", "inf", "must be finite and > 0"],
    ),
    (
        "duration-nan",
        {},
        ["simulate", "lab", "--duration", "nan", *OUT],
        ["--duration", "must be finite and > 0"],
    ),
    (
        "duration-negative",
        {},
        ["simulate", "lab", "--duration", "-1", *OUT],
        ["--duration", "-1 is invalid: must be > 0"],
    ),
    (
        "duration-text",
        {},
        ["plant", "--duration", "ten", *OUT],
        ["--duration", "'ten'", "must be a number > 0"],
    ),
    (
        "diagnosis-choice",
        {},
        ["simulate", "lab", "--diagnosis", "psychic", *OUT],
        ["--diagnosis", "'psychic'", "oracle", "bank"],
    ),
    (
        "false-alarm-runs-negative",
        {},
        ["diagnose", "--false-alarm-runs", "-3", *OUT],
        ["--false-alarm-runs", "-3", ">= 0"],
    ),
    (
        "noise-rate-zero",
        {},
        ["diagnose", "--noise", "0.002", "0.3", "0", *OUT],
        ["--noise", "RATE_HZ = 0", "> 0 Hz"],
    ),
    (
        "noise-sigma-negative",
        {},
        ["diagnose", "--noise", "-0.002", "0.3", "30", *OUT],
        ["--noise", "SIGMA_M = -0.002", ">= 0 m"],
    ),
    (
        "noise-text",
        {},
        ["diagnose", "--noise", "0.002", "x", "30", *OUT],
        ["--noise", "SIGMA_DEG = 'x'", "must be a number"],
    ),
    (
        "noise-count",
        {},
        ["diagnose", "--noise", "0.002", "0.3", *OUT],
        ["--noise", "expected 3 arguments"],
    ),
    (
        "seed-negative",
        {},
        ["diagnose", "--seed", "-1", *OUT],
        ["--seed", ">= 0"],
    ),
    (
        "seed-not-integer",
        {},
        ["diagnose", "--seed", "1.5", *OUT],
        ["--seed", "'1.5'", "must be an integer"],
    ),
    (
        "speed-too-fast",
        {},
        ["diagnose", "--speed", "0.7", *OUT],
        ["--speed", "0.7 is invalid", "in (0, 0.5] m/s"],
    ),
    (
        "speed-zero",
        {},
        ["diagnose", "--speed", "0", *OUT],
        ["--speed", "0 is invalid", "in (0, 0.5] m/s"],
    ),
    (
        "effectiveness-range",
        {},
        ["diagnose", "--fault-kind", "partial", "--effectiveness", "1.2", *OUT],
        ["--effectiveness", "1.2 is invalid", "in (0, 1)"],
    ),
    (
        "effectiveness-without-partial",
        {},
        ["diagnose", "--effectiveness", "0.5", *OUT],
        ["--effectiveness needs --fault-kind partial"],
    ),
    (
        "fault-kind-choice",
        {},
        ["diagnose", "--fault-kind", "stuck", *OUT],
        ["--fault-kind", "'stuck'", "loss", "partial"],
    ),
    (
        "start-heading-range",
        {},
        ["diagnose", "--start-heading", "190", *OUT],
        ["--start-heading", "190 is invalid", "in [-180, 180] degrees"],
    ),
    (
        "start-velocity-yaw-rate",
        {},
        ["diagnose", "--start-velocity", "0", "0", "2", *OUT],
        ["--start-velocity", "W = 2 is invalid", "in [-1.0, 1.0] rad/s"],
    ),
    (
        "start-velocity-text",
        {},
        ["diagnose", "--start-velocity", "0", "fast", "0", *OUT],
        ["--start-velocity", "UY = 'fast'", "must be a number"],
    ),
    (
        "plant-params-missing",
        {},
        ["diagnose", "--plant-params", "{tmp}/nothing.yaml", *OUT],
        ["--plant-params", "nothing.yaml", "no such file"],
    ),
    (
        "plant-params-range",
        {"p.yaml": "total_mass_kg: -3\n"},
        ["diagnose", "--plant-params", "{tmp}/p.yaml", *OUT],
        ["--plant-params", "p.yaml", "total_mass_kg = -3.0", "> 0"],
    ),
    (
        "diagnose-workers-zero",
        {},
        ["diagnose", "--workers", "0", *OUT],
        ["--workers", ">= 1", "got 0"],
    ),
    (
        "diagnose-scheduler-scheme",
        {},
        ["diagnose", "--scheduler", "localhost:8786", *OUT],
        ["--scheduler", "tcp://HOST:PORT", "'localhost:8786'"],
    ),
    (
        "repeats-zero",
        {},
        ["bench", "--repeats", "0"],
        ["--repeats", ">= 1"],
    ),
    (
        "fault-matrix-kind",
        {},
        ["fault-matrix", "--kinds", "loss,stuck", *OUT],
        ["--kinds", "'stuck' is invalid", "loss, partial, locked"],
    ),
    (
        "fault-matrix-out-not-empty",
        {"full/precious.txt": "keep me\n"},
        ["fault-matrix", "--kinds", "loss", "--out", "{tmp}/full"],
        ["--out", "full", "not empty", "--overwrite"],
    ),
    (
        "scenario-locked-heading",
        {"bad.yaml": "faults: {wheels: [1], kinds: [{wheel: 1, kind: locked}]}\n"},
        ["simulate", "{tmp}/bad.yaml", *OUT],
        ["bad.yaml", "one locked wheel", "control_heading: false"],
    ),
    (
        "params-missing",
        {},
        ["plant", "--params", "{tmp}/nothing.yaml", *OUT],
        ["--params", "nothing.yaml", "no such file"],
    ),
    (
        "params-unknown-key",
        {"p.yaml": "total_mass: 20\n"},
        ["plant", "--params", "{tmp}/p.yaml", *OUT],
        ["--params", "p.yaml", "total_mass is an unknown field", "total_mass_kg"],
    ),
    (
        "params-range",
        {"p.yaml": "wheel_radius_m: -0.05\n"},
        ["plant", "--params", "{tmp}/p.yaml", *OUT],
        ["--params", "p.yaml", "wheel_radius_m = -0.05", "> 0"],
    ),
    (
        "out-is-a-file",
        {"afile": "a user's file\n"},
        ["simulate", "lab", "--out", "{tmp}/afile"],
        ["--out", "afile", "is a file, not a folder"],
    ),
    (
        "out-under-a-file",
        {"afile": "a user's file\n"},
        ["diagnose", "--out", "{tmp}/afile/sub"],
        ["--out", "afile", "is a file, not a folder"],
    ),
    (
        "out-not-empty",
        {"full/precious.txt": "keep me\n"},
        ["simulate", "lab", "--out", "{tmp}/full"],
        ["--out", "full", "not empty", "--overwrite"],
    ),
    (
        "out-unwritable",
        {},
        ["plant", "--out", "{unwritable}/results"],
        ["--out", "results", "cannot write in"],
    ),
    (
        "out-missing",
        {},
        ["simulate", "lab"],
        ["required", "--out"],
    ),
    (
        "report-no-folder",
        {},
        ["report", "{tmp}/nothing"],
        ["no result folder", "nothing"],
    ),
    (
        "report-not-a-run",
        {"empty/notes.txt": "x\n"},
        ["report", "{tmp}/empty"],
        ["holds no run", "scenario.yaml", "logs.npz"],
    ),
    (
        "unknown-command",
        {},
        ["frobnicate"],
        ["invalid choice", "'frobnicate'", "simulate"],
    ),
]


@pytest.mark.parametrize(
    "files, argv, words",
    [case[1:] for case in BAD_INPUTS],
    ids=[c[0] for c in BAD_INPUTS],
)
def test_a_bad_input_is_one_line_exit_2_and_changes_nothing(
    tmp_path, capsys, files, argv, words
):
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    subs = {"tmp": str(tmp_path), "unwritable": unwritable_parent(tmp_path)}
    argv = [a.format(**subs) for a in argv]
    before = snapshot(tmp_path)
    status, out, err = run_main([*argv, "--quiet"], capsys)
    assert status == 2, (status, err)
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for word in words:
        assert word in err[0], (word, err[0])
    assert snapshot(tmp_path) == before
    assert out == ""


def test_the_table_covers_the_bad_input_cases():
    assert len(BAD_INPUTS) >= 20
    ids = {case[0] for case in BAD_INPUTS}
    assert {"yaml-syntax", "string-for-number", "duration-inf"} <= ids
    assert "false-alarm-runs-negative" in ids


def test_debug_adds_the_traceback(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nduration_s: sixty\n")
    argv = ["simulate", str(bad), "--out", str(tmp_path / "o"), "--debug"]
    status, _, err = run_main(argv, capsys)
    assert status == 2
    assert err[0].startswith("Traceback")
    assert err[-1].endswith("duration_s = 'sixty' is invalid: must be a number")
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------ result folders
def make_user_folder(path):
    (path / "keep").mkdir(parents=True)
    (path / "precious.txt").write_text("a user's notes\n")
    (path / "keep" / "a.txt").write_text("more of them\n")


def test_an_existing_folder_survives_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "results"
    make_user_folder(out)
    before = snapshot(tmp_path)
    argv = ["simulate", "lab", "--duration", "0.3", "--quiet", "--out", str(out)]
    status, _, err = run_main(argv, capsys)
    assert status == 2 and len(err) == 1 and "--overwrite" in err[0]
    assert snapshot(tmp_path) == before
    assert (out / "precious.txt").read_text() == "a user's notes\n"
    assert (out / "keep" / "a.txt").read_text() == "more of them\n"

    status, out_text, err = run_main([*argv, "--overwrite"], capsys)
    assert status == 0, err
    assert os.listdir(tmp_path) == ["results"]  # no temporary folder beside it
    names = set(os.listdir(out))
    assert {"summary.json", "logs.npz", "scenario.yaml", "replay.html"} <= names
    assert "precious.txt" not in names and "keep" not in names
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is False
    assert summary["sim_time_s"] == pytest.approx(0.3)
    assert json.loads(out_text)["out"] == str(out)
    # `report DIR` writes into DIR alone, through files beside their names.
    (out / "summary.json").unlink()
    status, _, err = run_main(["report", str(out)], capsys)
    assert status == 0, err
    assert json.loads((out / "summary.json").read_text()) == summary
    assert os.listdir(tmp_path) == ["results"]
    assert set(os.listdir(out)) == names


@pytest.mark.parametrize("failure", [RuntimeError, KeyboardInterrupt])
def test_a_failure_while_writing_keeps_the_old_folder(
    tmp_path, capsys, monkeypatch, failure
):
    out = tmp_path / "results"
    make_user_folder(out)
    before = snapshot(tmp_path)
    real = diagrams.report.write_scenario_run

    def write_then_fail(out_dir, scenario, logs):
        real(out_dir, scenario, logs)  # a complete folder, then the failure
        raise failure("failed while writing")

    monkeypatch.setattr(diagrams.report, "write_scenario_run", write_then_fail)
    argv = ["simulate", "lab", "--duration", "0.2", "--quiet", "--overwrite"]
    argv += ["--out", str(out)]
    if failure is KeyboardInterrupt:
        status, _, err = run_main(argv, capsys)
        assert status == 130 and err == [
            "mecanum-ftc simulate: interrupted; nothing written"
        ]
    else:
        with pytest.raises(RuntimeError, match="failed while writing"):
            main(argv)
    assert snapshot(tmp_path) == before


# ------------------------------------------------------------- interrupts
#: A test seam for the Ctrl-C tests, loaded by the command's interpreter as
#: its sitecustomize (from the folder that MECANUM_TEST_HOLD names): the
#: simulation holds after its STEPS-th integrator step (touching "stepping")
#: until the SIGINT handler has raised the stop request, and the writing of
#: the result is held once its temporary folder exists (touching "writing")
#: until a second SIGINT: the signals arrive where the test means them on
#: any machine.
HOLD_HOOK = """
import contextlib, os, pathlib, time
import diagrams.interrupt, diagrams.output

HOLD = pathlib.Path(os.environ["MECANUM_TEST_HOLD"])
STEPS = 400  # integrator steps: a few simulated seconds of scenario1
_read = diagrams.interrupt.StopRequest.__call__
_output_directory = diagrams.output.output_directory
_calls = [0]

def _held_stop(self):
    _calls[0] += 1
    if _calls[0] == STEPS:
        (HOLD / "stepping").touch()
        deadline = time.monotonic() + 120.0
        while not _read(self) and time.monotonic() < deadline:
            time.sleep(0.01)
    return _read(self)

@contextlib.contextmanager
def _held_output_directory(*args, **kwargs):
    with _output_directory(*args, **kwargs) as tmp:  # its temporary folder made
        (HOLD / "writing").touch()
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            time.sleep(0.01)
        yield tmp

diagrams.interrupt.StopRequest.__call__ = _held_stop
if os.path.exists(HOLD / "hold_writing"):
    diagrams.output.output_directory = _held_output_directory
"""


def wait_for_file(path, command, timeout=120.0):
    """Waits until the command's hook touched `path`."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert command.process.poll() is None, command.stderr[-2000:]
        assert time.monotonic() < deadline, command.stderr[-2000:]
        time.sleep(0.01)


class Command:
    """The command as a user starts it (its own process group, progress
    shown); a thread collects its stderr as it comes."""

    def __init__(self, args, cwd=ROOT, hold=None):
        env = None
        if hold is not None:
            env = dict(os.environ, MECANUM_TEST_HOLD=str(hold))
            path = [str(hold), ROOT, os.environ.get("PYTHONPATH", "")]
            env["PYTHONPATH"] = os.pathsep.join(p for p in path if p)
            (hold / "sitecustomize.py").write_text(HOLD_HOOK)
        self.hold = hold
        self.process = subprocess.Popen(
            [sys.executable, "-m", "diagrams", *args],
            cwd=cwd,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.chunks = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for chunk in iter(lambda: self.process.stderr.read(64), ""):
            self.chunks.append(chunk)

    @property
    def stderr(self) -> str:
        return "".join(self.chunks)

    def interrupt(self, group: bool = False):
        """SIGINT to the command, or (`group`) to its whole process group,
        its workers included, as Ctrl-C in a terminal sends it."""
        if group:
            os.killpg(self.process.pid, signal.SIGINT)
        else:
            self.process.send_signal(signal.SIGINT)

    def finish(self, timeout=120.0):
        """Waits for the exit; returns (status, stdout), stderr complete."""
        status = self.process.wait(timeout)
        stdout = self.process.stdout.read()
        self._reader.join(timeout)
        return status, stdout

    def wait_for_progress(self, pattern, at_least, timeout=120.0):
        """Waits until the progress bar shows `pattern`'s number >=
        `at_least`; returns that number."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [float(v) for v in re.findall(pattern, self.stderr)]
            if found and found[-1] >= at_least:
                return found[-1]
            assert self.process.poll() is None, self.stderr
            time.sleep(0.05)
        self.process.kill()
        raise AssertionError("no progress: " + self.stderr[-2000:])


def test_ctrl_c_stops_the_simulation_and_writes_what_exists(tmp_path):
    out, hold = tmp_path / "s1", tmp_path / "hold"
    hold.mkdir()
    command = Command(["simulate", "scenario1", "--out", str(out)], hold=hold)
    wait_for_file(hold / "stepping", command)  # held at its 400th step
    command.interrupt()
    status, stdout = command.finish()
    assert status == 130, command.stderr[-2000:]
    assert "interrupted: stopping at the current time" in command.stderr
    assert "Traceback" not in command.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    # Stopped where it was held, short of the end; the progress bar (two
    # decimals) never showed more than the time reached.
    assert 0.0 < summary["sim_time_s"] < 60.0
    seen = [float(v) for v in re.findall(r"([\d.]+)/60\.00 sim s", command.stderr)]
    assert seen and seen[-1] <= summary["sim_time_s"] + 0.005
    assert json.loads(stdout)["interrupted"] is True
    # The logs cover the simulated time: from 0 to the time reached, every
    # log period, nothing missing.
    logs = Logs.load(out / "logs.npz")
    assert logs.time[0] == 0.0
    assert logs.time[-1] == pytest.approx(summary["sim_time_s"], abs=1e-12)
    period = load_scenario("scenario1").log_period_s
    assert np.all(np.diff(logs.time) <= period + 1e-9)
    assert logs["pose"].shape[0] == logs.time.size
    for name in ("workspace.png", "pose.png", "replay.html", "scenario.yaml"):
        assert (out / name).exists(), name
    assert sorted(os.listdir(tmp_path)) == ["hold", "s1"]


def test_a_second_ctrl_c_quits_at_once_and_writes_nothing(tmp_path):
    hold = tmp_path / "hold"
    hold.mkdir()
    (hold / "hold_writing").touch()
    out = tmp_path / "s1"
    command = Command(["simulate", "scenario1", "--out", str(out)], hold=hold)
    wait_for_file(hold / "stepping", command)
    command.interrupt()
    # The first Ctrl-C stopped the simulation: it is about to write.
    wait_for_file(hold / "writing", command)
    assert "interrupted: stopping at the current time" in command.stderr
    writing = [p for p in os.listdir(tmp_path) if p != "hold"]
    assert len(writing) == 1 and not os.path.exists(out)  # its temporary folder
    command.interrupt()
    status, _ = command.finish(60.0)
    assert status == 130, command.stderr[-2000:]
    assert command.stderr.endswith(
        "mecanum-ftc simulate: interrupted; nothing written\n"
    )
    assert "Traceback" not in command.stderr
    assert os.listdir(tmp_path) == ["hold"]


@pytest.mark.parametrize("workers", ["1", "2"])
def test_ctrl_c_stops_diagnose_and_writes_the_runs_done(tmp_path, workers):
    # 44 matrix runs and 200 fault-free ones: over ten seconds on a machine
    # five times this one's speed, so the Ctrl-C after two runs surely
    # lands before the last one.
    out = tmp_path / "d"
    command = Command(
        ["diagnose", "--strategy", "tables", "--false-alarm-runs", "200"]
        + ["--workers", workers, "--out", str(out)]
    )
    command.wait_for_progress(r"\| (\d+)/244 ", 2)
    # To the whole group, as a terminal sends it: the workers of the local
    # cluster must not die of it, the command cancels the rest.
    command.interrupt(group=True)
    status, _ = command.finish()
    assert status == 130, command.stderr[-2000:]
    assert "interrupted: cancelling the runs not finished" in command.stderr
    assert "Traceback" not in command.stderr
    report = json.loads((out / "diagnosis.json").read_text())
    assert report["interrupted"] is True
    runs = report["tables"]["runs"]
    done = len(runs) + len(report.get("false_alarm_runs", []))
    assert 2 <= done < 244 and len(runs) >= 1
    assert report["tables"]["summary"]["runs"] == len(runs)
    assert (out / "tables.md").exists()
    assert os.listdir(tmp_path) == ["d"]


def test_ctrl_c_cancels_the_fault_cases_not_finished(tmp_path):
    # The 12 single faults of the three kinds (a scenario 1 run each): the
    # Ctrl-C after the first surely lands before the last.
    out = tmp_path / "m"
    command = Command(["fault-matrix", "--no-pairs", "--out", str(out)])
    command.wait_for_progress(r"single_(\d)_\w+ +yes", 1)  # a row: a case ended
    command.interrupt(group=True)
    status, _ = command.finish()
    assert status == 130, command.stderr[-2000:]
    assert "interrupted: cancelling the cases not finished" in command.stderr
    assert "Traceback" not in command.stderr
    report = json.loads((out / "fault_matrix.json").read_text())
    assert report["interrupted"] is True
    assert 1 <= len(report["cases"]) < 12
    assert sorted(os.listdir(out / "cases")) == sorted(report["cases"])


def test_diagnose_gives_the_same_report_on_workers_and_in_process(
    tmp_path, diagnosis_report
):
    in_process, _ = diagnosis_report  # --workers 1
    out = tmp_path / "2"
    args = ["diagnose", "--false-alarm-runs", "1", "--workers", "2", "--quiet"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*args, "--out", str(out)]) == 0
    on_workers = (out / "diagnosis.json").read_text()
    assert on_workers == (in_process / "diagnosis.json").read_text()


def test_a_stopped_run_ends_its_logs_at_the_time_reached():
    calls = []

    def stop():  # a Ctrl-C after 40 integrator steps
        calls.append(1)
        return len(calls) > 40

    run = simulate_plant(slip_demo_profile(), 5.0, log_period=0.05, stop=stop)
    assert run.logs.records["interrupted"] is True
    end = run.time[-1]
    assert 0 < end < 5.0
    # Periodic samples up to the stop, then (unless the stop fell on one)
    # the one at the time reached.
    np.testing.assert_allclose(run.time[:-1], 0.05 * np.arange(run.time.size - 1))
    assert 0 < end - run.time[-2] <= 0.05 + 1e-12
    done = simulate_plant(slip_demo_profile(), 0.2, log_period=0.05)
    assert done.logs.records["interrupted"] is False


def test_the_final_sample_is_logged_once_at_the_time_reached():
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource([1.0, 2.0]))
    loggers = collect_logs(builder, {"x": source.get_output_port()}, 0.1)
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.25)
    log_final_sample(simulator, loggers)
    log_final_sample(simulator, loggers)  # no second sample at 0.25
    logs = read_logs(loggers, simulator.get_context())
    np.testing.assert_allclose(logs.time, [0.0, 0.1, 0.2, 0.25])
    np.testing.assert_array_equal(logs["x"][-1], [1.0, 2.0])


# ------------------------------------------- quiet, version, help, live view
def test_quiet_is_quiet_and_meshcat_prints_its_url_only_when_asked(tmp_path):
    base = [sys.executable, "-m", "diagrams", "simulate", "lab", "--quiet"]
    base += ["--duration", "0.3"]
    quiet = subprocess.run(
        [*base, "--out", str(tmp_path / "a")], cwd=ROOT, capture_output=True, text=True
    )
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stderr == ""  # no "Meshcat listening" line
    assert json.loads(quiet.stdout)["scenario"] == "lab"
    live = subprocess.run(
        [*base, "--meshcat", "--out", str(tmp_path / "b")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert live.returncode == 0, live.stderr
    lines = live.stderr.splitlines()
    assert len(lines) == 1 and re.match(r"live view: http://\S+:\d+ ", lines[0])
    # Paced to real time so that it can be watched. Drake paces before each
    # step, so the run may end up to one step (max_step_size) before the
    # wall clock reaches the simulated time.
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    step = load_scenario("lab").simulation.simulator_config.max_step_size
    assert summary["wall_time_s"] >= 0.3 - step


def test_version_and_help_on_every_option(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert re.fullmatch(
        r"mecanum-ftc \S+ \(drake 1\.51\.1\)\n", capsys.readouterr().out
    )
    parser = build_parser()
    commands = next(
        a for a in parser._actions if isinstance(a, argparse._SubParsersAction)
    )
    assert set(commands.choices) == {
        "plant",
        "simulate",
        "report",
        "diagnose",
        "fault-matrix",
        "bench",
        "study",
        "robot",
        "drive",
    }
    for name, sub in commands.choices.items():
        for action in sub._actions:
            assert action.help and action.help != argparse.SUPPRESS, (
                name,
                action.dest,
            )
        assert sub.format_help()


def test_the_robustness_table_script_has_a_help(capsys):
    from diagrams import robustness

    with pytest.raises(SystemExit) as exit_:
        robustness.main(["--help"])
    assert exit_.value.code == 0
    assert "yaw inertia +10 %" in " ".join(capsys.readouterr().out.split())


def test_the_instruction_count_script_names_its_workloads(capsys):
    spec = importlib.util.spec_from_file_location(
        "count_instructions", os.path.join(ROOT, "scripts", "count_instructions.py")
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with pytest.raises(SystemExit) as exit_:
        script.main(["closed_loop", "camera"])
    assert exit_.value.code == 2
    error = capsys.readouterr().err.splitlines()[-1]
    assert "'camera'" in error
    assert "must be one of closed_loop, plant" in error


def test_instructions_per_simulated_second_are_the_slope_of_two_counts(monkeypatch):
    # The set-up's count drops out of the difference: with counts
    # 5e9 + 2e8 d for a run of d simulated seconds the figure is 200 M/s.
    from diagrams import bench

    monkeypatch.setattr(bench.shutil, "which", lambda name: "/usr/bin/" + name)
    counted = []

    def count(name, duration_s):
        counted.append((name, duration_s))
        return int(5e9 + 2e8 * duration_s)

    monkeypatch.setattr(bench, "count_instructions", count)
    figures = bench.instructions_per_simulated_s()
    assert set(figures) == {"closed_loop", "plant"}
    for name, figure in figures.items():
        assert figure["million_instructions_per_simulated_s"] == 200.0
        assert [(name, d) for d in figure["durations_s"]] == [
            c for c in counted if c[0] == name
        ]
        short, long = figure["durations_s"]
        assert long > short


def test_without_valgrind_bench_says_so_and_the_script_fails_clearly(
    monkeypatch, capsys
):
    from diagrams import bench

    monkeypatch.setattr(bench.shutil, "which", lambda name: None)
    assert bench.instructions_per_simulated_s() == {
        "unavailable": "valgrind is not installed (Debian: apt-get install valgrind)"
    }
    spec = importlib.util.spec_from_file_location(
        "count_instructions", os.path.join(ROOT, "scripts", "count_instructions.py")
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    with pytest.raises(SystemExit) as exit_:
        script.main(["plant"])
    assert exit_.value.code == 2
    assert "valgrind is not installed" in capsys.readouterr().err


def test_the_instruction_count_workload_runs_as_its_child_process():
    # What callgrind runs, without callgrind: a short plant workload.
    done = subprocess.run(
        [sys.executable, "-m", "diagrams.bench", "--workload", "plant", "0.2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_the_drake_probe_takes_its_fixed_rk3_steps():
    from diagrams.bench import drake_probe

    wall_s, simulator = drake_probe(steps=5)
    assert wall_s >= 0.0  # its value is the host's: `bench` reports it
    integrator = simulator.get_integrator()
    assert integrator.get_num_steps_taken() == 5
    assert simulator.get_context().get_time() == pytest.approx(5 * 0.005)
    # x' = 200 (1 - x) from x = 0 in fixed steps h = 5 ms: the error 1 - x
    # shrinks by RK3's amplification 1 + z + z^2/2 + z^3/6 = 1/3 at
    # z = -200 h = -1 each step, exactly.
    x = simulator.get_context().get_continuous_state_vector().CopyToVector()
    np.testing.assert_allclose(1.0 - x, np.full(4, 3.0**-5), rtol=1e-12)


def test_the_live_view_moves_the_robot_of_the_replay_scene():
    scenario = load_scenario("lab")
    meshcat = quiet_meshcat()
    builder = DiagramBuilder()
    # Values a float64 holds exactly, to find them in Meshcat's message.
    x, y = 0.375, -0.8125
    pose = builder.AddSystem(ConstantVectorSource([x, y, 0.5]))
    angles = builder.AddSystem(ConstantVectorSource([0.0, 0.1, 0.2, 0.3]))
    view = builder.AddSystem(
        LiveMeshcatView(
            meshcat, scenario.workspace.build(), scenario.robot, scenario.goal
        )
    )
    builder.Connect(pose.get_output_port(), view.GetInputPort("pose"))
    builder.Connect(angles.get_output_port(), view.GetInputPort("wheel_angles"))
    diagram = builder.Build()
    for path in ("robot/body", "robot/wheel3/spoke", "workspace/wall", "goal"):
        assert meshcat.HasPath(path), path
    assert meshcat._GetPackedTransform("robot") == b""
    diagram.ForcedPublish(diagram.CreateDefaultContext())
    packed = meshcat._GetPackedTransform("robot")
    # msgpack writes doubles big-endian.
    assert struct.pack(">d", x) in packed and struct.pack(">d", y) in packed


def test_the_floor_script_makes_the_numerics_free_and_keeps_the_steps():
    from diagrams.closed_loop import simulate_scenario

    spec = importlib.util.spec_from_file_location(
        "drake_floor", os.path.join(ROOT, "scripts", "drake_floor.py")
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    scenario = load_scenario("scenario1")
    scenario.duration_s = 0.5
    with script.numerics_free():
        free = simulate_scenario(scenario)
    # Nothing is computed: the robot rests at its start, no torque is asked.
    np.testing.assert_array_equal(
        free.logs["pose"], [scenario.start] * len(free.logs.time)
    )
    assert not free.logs["torque_command"].any()
    # Still one integrator step (at least) per controller sample.
    period = scenario.controller_config().period_s
    assert free.logs.records["integrator_steps"] >= scenario.duration_s / period
    # And restored after the block: the robot drives off.
    shipped = simulate_scenario(scenario)
    assert np.abs(shipped.logs["pose"][-1] - scenario.start).max() > 1e-4


def test_ctrl_c_stops_a_study_in_this_process_and_resume_finishes_it(tmp_path):
    out = tmp_path / "q"
    command = Command(["study", "quick", "--workers", "1", "--out", str(out)])
    command.wait_for_progress(r"\| (\d+)/20 ", 2)
    command.interrupt(group=True)
    status, stdout = command.finish()
    assert status == 130, command.stderr[-2000:]
    assert "interrupted: cancelling the runs in flight" in command.stderr
    assert "Dask" not in command.stderr  # no cluster was started
    assert "Traceback" not in command.stderr
    counts = json.loads(stdout)["this_execution"]
    assert counts["interrupted"] is True
    # The run cut short is no row (not a "timeout" one): every row on disk
    # is a finished run.
    from diagrams.study.runner import read_rows

    rows = read_rows(out)
    assert 2 <= len(rows) == counts["ok"] + counts["failed"] < 20
    assert {row["status"] for row in rows} == {"ok"}
    status, stdout = Command(
        ["study", "quick", "--workers", "1", "--resume", "--quiet", "--out", str(out)]
    ).finish()
    assert status == 0
    assert json.loads(stdout)["this_execution"]["skipped"] == len(rows)
    assert [row["sample"] for row in read_rows(out)] == list(range(20))
