"""The robot and the drive as two processes on UDP multicast, inside a
private network namespace that the test makes (`unshare -rn`: its own
loopback, a multicast route on it, ttl=0): nothing leaves the namespace.

Scenario 1 (no fault: four wheels brake). A first drive runs 3 s and ends (it sends MODE_STOP: the robot brakes); a
second drive starts (the robot takes the restarted sender), is SIGKILLed
mid-run, the base cruising (0.76-0.83 m/s in 6 runs): the robot's watchdog
brakes it to rest within 0.3 s of its last command (simulated time;
measured 0.27-0.29 s: 50 ms of watchdog, then the four wheels at the
floor's limit); then SIGTERM ends the robot, which writes its summary. Messages really crossed: the robot never publishes commands
itself, so each command it counted came from a drive process (DrakeLcm
falls back to memq silently when a udpm URL fails: then it counts none)."""

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import textwrap

import numpy as np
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
        $run drive scenario1 --out drive1 --duration 3 $opts > drive1.log 2>&1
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
        sleep 0.4  # mid-run: the base speeding up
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
    # ... while the base moved
    from diagrams.analysis.logs import Logs

    logs = Logs.load(tmp_path / "robot" / "logs.npz")
    at_kill = np.searchsorted(logs.time, last["last_command_s"])
    speed = np.linalg.norm(logs["body_velocity"][at_kill, :2])
    print(f"speed when drive 2 was killed: {speed:.2f} m/s")
    assert speed > 0.1, speed
    print("robot link", commands, "watchdog stops", stops, "drive link", poses)


def _run_in_namespace(tmp_path, body: str, timeout_s: float = 900):
    """`body` (bash) inside `unshare -rn` with lo up and a multicast route on
    it, in `tmp_path`; $run is `python -m diagrams`, $opts the URL and
    --quiet. Returns (stdout, stderr, the processes' logs)."""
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
            """
    ) + textwrap.dedent(body)
    (tmp_path / "run.sh").write_text(script)
    process = subprocess.Popen(
        ["unshare", "-rn", "bash", str(tmp_path / "run.sh")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        stdout, stderr = process.communicate()
    logs = {
        p.stem: p.read_text()[-2000:] for p in tmp_path.glob("*.log") if p.is_file()
    }
    return stdout, stderr, logs


#: The pace of the slow two-process tests: a quarter of real time. The
#: robot and the drive in lockstep take about 0.36 s of CPU per simulated
#: second on the (shared, 2-core) development machine, about 0.2 s each:
#: a machine 5x slower needs about 1 s per simulated second, which real
#: time would not leave; at 0.25 it keeps 4x headroom. Both sides keep the
#: same pace, so the link's latency in simulated time is 0.25 x its wall
#: latency and the watchdogs' timeouts hold in simulated time (see README,
#: "Running on a robot": a side that falls behind its pace).
PACE = float(os.environ.get("MECANUM_FTC_LCM_PACE", "0.25"))


def _scenario2_bank(tmp_path):
    """Scenario 2 with the hypothesis bank, ending at rest at the goal."""
    from diagrams.scenario import load_scenario

    text = (
        pathlib.Path(ROOT) / "diagrams" / "scenarios" / "scenario2.yaml"
    ).read_text()
    path = tmp_path / "scenario2_bank.yaml"
    path.write_text(text + "diagnosis: bank\nstop_at_rest_s: 1.0\nduration_s: 25.0\n")
    return path, load_scenario(str(path))


def test_scenario2_as_two_processes_matches_the_one_process_simulation(tmp_path):
    """Done-when item 1: scenario 2 (wheel 1 lost at 5 s), a `robot` and a
    `drive` (hypothesis bank) process on udpm in the private namespace,
    paced at PACE. The robot's clock starts with the first command, so its
    fault strikes 5 s into the drive's run. The base reaches the goal, the
    bank isolates wheel 1, and the path is compared with the one-process
    simulation of the drive's feedback with the measured loop delay
    (`simulate_scenario(..., pose_link_latency_s=PACE x (the pose's mean
    latency + the command's))`: the controller reads the same noisy 30 Hz
    pose, stamped that late, through the same pose filter, and the wheel
    odometry; the bank the same samples).

    Measured (3 runs, loop delay 5.7-6.2 ms simulated): wheel 1 isolated
    at 5.97-6.01 s, the one-process run at 6.01 s, the path within 0.1-0.4
    cm of it before the fault and 0.1-0.5 cm over the run. (With the
    excitation that the detection asked for running its whole second when
    the bank isolated on its first sample, the one-process run turned and
    the two-process run, isolated a sample earlier, did not: 9.9 cm. Before
    the drive took its velocity from the encoders, the filtered velocity's
    noise made the loop's path turn on a millisecond: 8-13 cm, an xfail.
    One run with the encoders, before the bank stepped under the torque
    sent, lost 8 cm to a false alarm: the drive had held for its first
    80 ms while the bank integrated the controller's torque;
    tests/test_lcm_bridge.py::test_a_hold_is_not_taken_for_a_fault.)"""
    problem = _namespace_problem()
    if problem is not None:
        pytest.skip(f"no private network namespace for udpm: {problem}")
    path, scenario = _scenario2_bank(tmp_path)
    stdout, stderr, logs = _run_in_namespace(
        tmp_path,
        f"""\
        pace="--realtime-rate {PACE}"
        $run robot {path} --out robot --duration 600 $pace $opts > robot.log 2>&1 &
        robot=$!
        $run drive {path} --out drive $pace $opts > drive.log 2>&1
        echo "drive exit $?"
        kill -TERM $robot
        wait $robot
        echo "robot exit $?"
        """,
    )
    context = f"{stdout}\n{stderr}\n{logs}"
    assert "drive exit 0" in stdout and "robot exit 0" in stdout, context
    drive = json.loads((tmp_path / "drive" / "summary.json").read_text())
    robot = json.loads((tmp_path / "robot" / "summary.json").read_text())
    commands = robot["link"]["MECANUM_WHEEL_COMMAND"]
    poses = drive["link"]["MECANUM_POSE"]
    print("pacing: drive", drive["pacing"], "robot", robot["pacing"])
    print("pose link", poses, "command link", commands)
    assert commands["messages"] > 1000, context  # crossed from the drive
    # (at rest by its filtered, noisy measurement, or the 25 s)
    assert drive["ended"] in ("at_rest", "duration"), context
    # Kept its pace (else the comparison below would measure the machine).
    assert drive["pacing"]["max_lag_s"] < 0.05, drive["pacing"]
    assert robot["pacing"]["max_lag_s"] < 0.05, robot["pacing"]
    assert not robot["watchdog_stops"][:-1], robot["watchdog_stops"]
    # The loop's delay: pose (robot sample -> drive) plus command (drive ->
    # robot), wall latencies of one machine's clock, times the pace. (Each
    # alone depends on how the two simulated clocks are offset, which the
    # robot's start on the first command leaves at a few ms; their sum does
    # not.) The one-process run puts it all on the pose.
    loop_latency = PACE * (poses["latency_mean_s"] + commands["latency_mean_s"])
    analyse_scenario2(tmp_path, scenario, loop_latency)


def analyse_scenario2(tmp_path, scenario, latency_s: float):
    from diagrams.analysis.logs import Logs
    from diagrams.closed_loop import simulate_scenario

    robot = Logs.load(tmp_path / "robot" / "logs.npz")
    drive = Logs.load(tmp_path / "drive" / "logs.npz")
    goal = np.asarray(scenario.goal[:2])
    path = robot["pose"][:, :2]
    assert np.linalg.norm(path[-1] - goal) < 0.03
    fault = drive["fault_state"]
    assert np.all(fault[-1] == [1, 0, 0, 0])
    isolated = drive.time[np.argmax(fault[:, 0] > 0.5)]
    assert 5.0 <= isolated < 8.0
    ref = simulate_scenario(scenario, pose_link_latency_s=max(latency_s, 1e-4))
    ref_path = ref.logs["pose"][:, :2]
    # Spatial distance to the reference path, before and after the fault
    # (the robot's time is the drive's from the first command).
    gap = np.array([np.min(np.linalg.norm(ref_path - p, axis=1)) for p in path])
    before = gap[robot.time < 5.0].max()
    after = gap.max()
    print(
        f"pose latency {latency_s * 1e3:.2f} ms (simulated); isolated wheel 1 at "
        f"{isolated:.2f} s (one process: "
        f"{ref.logs.time[np.argmax(ref.logs['fault_state'][:, 0] > 0.5)]:.2f} s); "
        f"path deviation before the fault {before * 100:.1f} cm, "
        f"over the run {after * 100:.1f} cm"
    )
    assert before < 0.05
    assert after < 0.05


def test_the_drive_survives_the_robot_restarting(tmp_path):
    """The robot process is SIGKILLed mid-run and a new one started; the
    drive keeps running: while the pose is stale it commands zero torque
    and flags it (`pose_ok` 0, `command_holding` 1), and it commands again
    as soon as the new robot publishes (a new base, at the scenario's
    start: the drive drives it on)."""
    problem = _namespace_problem()
    if problem is not None:
        pytest.skip(f"no private network namespace for udpm: {problem}")
    stdout, stderr, logs = _run_in_namespace(
        tmp_path,
        f"""\
        pace="--realtime-rate {PACE}"
        $run robot scenario1 --out robot1 --duration 600 $pace $opts > robot1.log 2>&1 &
        robot=$!
        $run drive scenario1 --out drive --duration 8 $pace --lcm-url {URL} \\
            > drive.log 2>&1 &
        drive=$!
        for i in $(seq 300); do
            grep -q commanding drive.log && break
            sleep 0.5
        done
        sleep 8  # 2 s simulated
        kill -KILL $robot
        wait $robot
        echo "robot1 exit $?"
        sleep 4  # 1 s simulated without a robot
        $run robot scenario1 --out robot2 --duration 600 $pace $opts > robot2.log 2>&1 &
        robot=$!
        wait $drive
        echo "drive exit $?"
        kill -TERM $robot
        wait $robot
        echo "robot2 exit $?"
        """,
    )
    context = f"{stdout}\n{stderr}\n{logs}"
    assert "drive exit 0" in stdout and "robot2 exit 0" in stdout, context
    from diagrams.analysis.logs import Logs

    drive = Logs.load(tmp_path / "drive" / "logs.npz")
    ok = drive["pose_ok"][:, 0] > 0.5
    holding = drive["command_holding"][:, 0] > 0.5
    assert np.array_equal(holding, ~ok)
    t = drive.time
    # ok, then stale (the robot killed), then ok again (the new robot)
    first_ok = np.argmax(ok)
    lost = first_ok + np.argmax(~ok[first_ok:])
    back = lost + np.argmax(ok[lost:])
    assert ok[first_ok] and not ok[lost] and ok[back], context
    gap = t[back] - t[lost]
    print(f"pose stale from {t[lost]:.2f} s to {t[back]:.2f} s ({gap:.2f} s)")
    assert gap > 0.5
    assert ok[back:].mean() > 0.95
    summary = json.loads((tmp_path / "drive" / "summary.json").read_text())
    assert summary["link"]["MECANUM_POSE"]["restarts"] >= 1
    robot2 = json.loads((tmp_path / "robot2" / "summary.json").read_text())
    assert robot2["link"]["MECANUM_WHEEL_COMMAND"]["messages"] > 200, context
    # the new base moved under the drive's commands
    r2 = Logs.load(tmp_path / "robot2" / "logs.npz")
    assert np.linalg.norm(r2["pose"][-1][:2] - r2["pose"][0][:2]) > 0.05
