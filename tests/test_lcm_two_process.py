"""The robot and the drive as two processes on UDP multicast, inside a
private network namespace that the test makes (`unshare -rn`: its own
loopback, a multicast route on it, ttl=0): nothing leaves the namespace.

Scenario 1 (no fault: four wheels brake). A first drive runs 5 s and ends (it sends MODE_STOP: the robot brakes); a
second drive starts (the robot takes the restarted sender), is SIGKILLed
mid-run: the robot's watchdog brakes the base to rest within 0.3 s of its
last command (simulated time); then SIGTERM ends the robot, which writes
its summary. Messages really crossed: the robot never publishes commands
itself, so each command it counted came from a drive process (DrakeLcm
falls back to memq silently when a udpm URL fails: then it counts none)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
URL = "udpm://239.255.76.67:7667?ttl=0"


def _namespace_problem() -> str | None:
    """Why a private network namespace cannot be made here (None: it can)."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} not found"
    probe = subprocess.run(
        [
            "unshare",
            "-rn",
            "sh",
            "-c",
            "ip link set lo up && ip route add 224.0.0.0/4 dev lo",
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    if probe.returncode != 0:
        return "unshare -rn (a user and network namespace) failed: " + (
            probe.stderr.strip() or f"exit {probe.returncode}"
        )
    return None


def test_robot_and_drive_processes_over_udpm_in_a_private_namespace(tmp_path):
    problem = _namespace_problem()
    if problem is not None:
        pytest.skip(f"no private network namespace for udpm: {problem}")
    py = sys.executable
    script = textwrap.dedent(
        f"""\
        set -uf  # no globbing: the URL has a "?"
        ip link set lo up
        ip route add 224.0.0.0/4 dev lo
        unset DRAKE_ALLOW_NETWORK
        export PYTHONPATH={ROOT}
        cd {tmp_path}
        run="{py} -m diagrams"
        opts="--lcm-url {URL} --quiet"
        $run robot scenario1 --out robot --duration 600 $opts > robot.log 2>&1 &
        robot=$!
        $run drive scenario1 --out drive1 --duration 5 $opts > drive1.log 2>&1
        echo "drive1 exit $?"
        $run report drive1 > report.log 2>&1
        echo "report exit $?"
        $run drive scenario1 --out drive2 --duration 600 --lcm-url {URL} \
            > drive2.log 2>&1 &
        drive=$!
        for i in $(seq 300); do
            grep -q commanding drive2.log && break
            sleep 0.5
        done
        sleep 4  # mid-run
        kill -KILL $drive
        wait $drive
        echo "drive2 exit $?"
        sleep 3
        kill -TERM $robot
        wait $robot
        echo "robot exit $?"
        """
    )
    (tmp_path / "run.sh").write_text(script)
    # Its own process group: a timeout ends the script and both processes.
    process = subprocess.Popen(
        ["unshare", "-rn", "bash", str(tmp_path / "run.sh")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = process.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
    done = subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)
    logs = {
        name: (tmp_path / f"{name}.log").read_text()[-2000:]
        for name in ("robot", "drive1", "drive2")
        if (tmp_path / f"{name}.log").exists()
    }
    context = f"{done.stdout}\n{done.stderr}\n{logs}"
    assert "drive1 exit 0" in done.stdout, context
    assert "robot exit 0" in done.stdout, context
    assert "report exit 0" in done.stdout, context  # `report DIR` works
    robot = json.loads((tmp_path / "robot" / "summary.json").read_text())
    drive = json.loads((tmp_path / "drive1" / "summary.json").read_text())
    assert (tmp_path / "drive1" / "logs.npz").exists()
    assert robot["ended"] == "stopped"
    commands = robot["link"]["MECANUM_WHEEL_COMMAND"]
    # Commands came from the drive processes (200 Hz for seconds).
    assert commands["messages"] > 200, context
    assert commands["restarts"] >= 1  # drive 2 after drive 1
    poses = drive["link"]["MECANUM_POSE"]  # kept by `report`
    assert poses["messages"] > 30, context
    stops = robot["watchdog_stops"]
    assert stops, context
    last = stops[-1]  # drive 2 killed
    assert last["at_rest_s"] is not None, stops
    assert last["at_rest_s"] - last["last_command_s"] <= 0.3, stops
    print("robot link", commands, "watchdog stops", stops, "drive link", poses)
