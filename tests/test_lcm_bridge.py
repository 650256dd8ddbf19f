"""The LCM bridge (systems/bridge, diagrams/hardware.py): generated types are
current, malformed and foreign messages are counted and ignored, the robot
and the drive close the loop over one in-process DrakeLcm("memq://") in
lockstep, the robot's watchdog brakes the base. Nothing here leaves the
process (memq); the two-process test is tests/test_lcm_two_process.py."""

import filecmp
import math

import numpy as np
import pytest

from diagrams.closed_loop import simulate_scenario
from diagrams.hardware import run_lockstep
from diagrams.scenario import load_scenario
from systems.bridge import generate
from systems.bridge.converters import (
    COMMAND_CHANNEL,
    POSE_CHANNEL,
    TolerantSerializer,
)
from systems.bridge.mecanum_lcm import (
    pose_t,
    wheel_command_t,
    wheel_status_t,
)
from systems.control.navigation_controller import ControllerConfig


@pytest.fixture(autouse=True)
def _no_network(monkeypatch):
    """Drake may open no network here (memq:// needs none)."""
    monkeypatch.setenv("DRAKE_ALLOW_NETWORK", "none")


def test_generated_types_are_current(tmp_path):
    """The committed mecanum_lcm is what lcm-gen makes of the .lcm files
    (`make lcm-types` regenerates it)."""
    fresh = generate.generate(tmp_path)
    committed = generate.HERE / generate.PACKAGE
    names = sorted(p.name for p in fresh.glob("*.py"))
    assert names == sorted(p.name for p in committed.glob("*.py"))
    match, mismatch, errors = filecmp.cmpfiles(fresh, committed, names, shallow=False)
    assert not mismatch and not errors, f"regenerate (make lcm-types): {mismatch}"


def test_messages_round_trip():
    m = wheel_command_t()
    m.utime, m.sequence, m.control_mode = 12, 3, wheel_command_t.MODE_TORQUE
    m.torque_Nm = [1.0, -2.0, 3.0, -4.0]
    back = wheel_command_t.decode(m.encode())
    assert list(back.torque_Nm) == [1.0, -2.0, 3.0, -4.0] and back.sequence == 3


def test_serializer_counts_and_ignores_foreign_and_truncated():
    from pydrake.common.value import AbstractValue

    serializer = TolerantSerializer(pose_t)
    good = pose_t()
    good.sequence, good.x, good.source = 1, 0.25, "test"
    value = AbstractValue.Make(pose_t())
    serializer.Deserialize(good.encode(), value)
    assert value.get_value().x == 0.25
    foreign = wheel_status_t()
    for buffer in (foreign.encode(), b"", b"\x00" * 3, good.encode()[:-4]):
        serializer.Deserialize(buffer, value)
    assert serializer.rejected == 4
    assert value.get_value().x == 0.25  # the previous message is kept


@pytest.fixture(scope="module")
def scenario2():
    return load_scenario("scenario2")


def test_malformed_messages_are_counted_and_ignored(scenario2):
    """Garbage, a foreign type, a NaN torque and an unknown mode on the
    command channel, garbage on the pose channel: counted, ignored, the
    loop goes on."""

    # (A subscriber keeps the newest message of those that arrive between
    # two of its updates: one per step here.)
    def tamper(lcm, t):
        k = round(t * 1000)
        if k == 500:
            lcm.Publish(COMMAND_CHANNEL, b"\x01\x02garbage")
        if k == 510:  # between two poses (30 Hz)
            lcm.Publish(POSE_CHANNEL, b"\xff" * 40)
        if k == 520:
            lcm.Publish(COMMAND_CHANNEL, pose_t().encode())
        if k in (702, 902):  # between two of the drive's commands
            m = wheel_command_t()
            m.utime, m.sequence = k, 10_000 + k
            m.control_mode = 0 if k == 702 else 7
            m.torque_Nm = [math.nan if k == 702 else 1.0] + [0.0] * 3
            lcm.Publish(COMMAND_CHANNEL, m.encode())

    run = run_lockstep(scenario2, duration_s=1.5, tamper=tamper)
    link = run.robot.link_stats()[COMMAND_CHANNEL]
    assert run.robot.serializer.rejected == 2
    assert run.robot.receiver.stats.invalid == 2
    assert link["rejected"] == 4
    assert run.drive.serializers[POSE_CHANNEL].rejected == 1
    assert np.all(np.isfinite(run.robot_logs["torque_command"]))
    # The loop kept going: the base moved on.
    assert np.linalg.norm(run.robot_logs["pose"][-1][:2] - scenario2.start[:2]) > 0.05
    assert not run.watchdog_stops


@pytest.mark.parametrize("stop_s", [3.0, 8.0])
def test_watchdog_brakes_to_rest_when_the_drive_stops(scenario2, stop_s):
    """The drive stops sending at `stop_s` (the base is moving): within 50 ms
    the driver brakes, at rest (< 0.01 m/s) close to the floor's limit: no
    sooner than the shortest stop the healthy wheels' grip allows
    (`systems.model.braking.min_stopping_time_s`) after the 50 ms, and
    within 15 % of it. At 3 s (four wheels, 0.16 m/s) that is within the
    issue's 0.3 s; at 8 s, after wheel 1 is lost, the one-fault controller
    drives at 0.82 m/s, nearly sideways: three wheels need at least 0.42 s
    there, so 0.3 s is physically impossible (README, "Watchdogs")."""
    from systems.model.braking import min_stopping_time_s
    from systems.model.mecanum_model import MecanumModel

    if stop_s == 8.0:
        # The thesis's law: the certified law has arrived by 8 s.
        scenario2.controller = ControllerConfig(navigation="thesis")

    run = run_lockstep(scenario2, duration_s=stop_s + 0.8, drive_stops_at_s=stop_s)
    logs = run.robot_logs
    (stop,) = run.watchdog_stops
    assert stop_s - 0.01 <= stop["last_command_s"] <= stop_s
    assert stop["safe_s"] - stop["last_command_s"] <= 0.05 + 0.003
    assert stop["at_rest_s"] is not None
    at_brake = logs["body_velocity"][np.searchsorted(logs.time, stop["safe_s"])]
    assert math.hypot(at_brake[0], at_brake[1]) > 0.05
    braking = [i for i in range(4) if not (stop_s > 5.0 and i == 0)]
    physics = min_stopping_time_s(
        MecanumModel(scenario2.simulated_robot), at_brake, braking
    )
    took = stop["at_rest_s"] - stop["safe_s"]
    print(
        f"watchdog stop {stop}: braked from "
        f"{math.hypot(at_brake[0], at_brake[1]):.2f} m/s in {took:.3f} s, "
        f"the floor's limit {physics:.3f} s"
    )
    # The limit holds the direction of motion and neglects the rotation
    # during the stop: a stop that turns the base a little beats it by a few
    # per cent (measured 8 % at 0.86 m/s with four wheels).
    assert 0.9 * physics - 0.01 <= took <= 1.15 * physics + 0.01
    if physics + 0.05 <= 0.3:
        # Where the floor allows the 0.3 s, the driver keeps it.
        assert stop["at_rest_s"] - stop["last_command_s"] <= 0.3
    # and stays at rest
    after = logs["body_velocity"][logs.time > stop["at_rest_s"] + 0.05]
    assert np.all(np.hypot(after[:, 0], after[:, 1]) < 0.01)


def test_a_stop_message_brakes_at_once(scenario2):
    """MODE_STOP (what the drive sends when it ends or is stopped): the
    driver brakes on receipt, not 50 ms later."""
    from systems.bridge.converters import stop_message

    def tamper(lcm, t):
        if round(t * 1000) == 3000:
            lcm.Publish(COMMAND_CHANNEL, stop_message().encode())

    run = run_lockstep(scenario2, duration_s=3.5, drive_stops_at_s=3.0, tamper=tamper)
    (stop,) = run.watchdog_stops
    assert stop["safe_s"] - stop["last_command_s"] <= 0.003
    assert 3.0 <= stop["last_command_s"] <= 3.003
    assert stop["at_rest_s"] - stop["last_command_s"] <= 0.25


def test_lockstep_closed_loop_matches_the_one_process_simulation(scenario2):
    """Scenario 2 (wheel 1 lost at 5 s) over memq: the bank isolates wheel 1,
    the base reaches the goal, the path is within 5 cm of the one-process
    simulation (whose bank reads the same 30 Hz noisy pose)."""
    duration = 20.0
    run = run_lockstep(scenario2, duration_s=duration)
    scenario2.duration_s = duration
    ref = simulate_scenario(scenario2)
    path = run.robot_logs["pose"][:, :2]
    ref_path = ref.logs["pose"][:, :2]
    deviation = max(np.min(np.linalg.norm(ref_path - p, axis=1)) for p in path)
    print("lockstep path deviation [m]", deviation)
    assert deviation < 0.05
    goal = np.asarray(scenario2.goal[:2])
    assert np.linalg.norm(path[-1] - goal) < 0.02
    fault = run.drive_logs["fault_state"]
    isolated = run.drive_logs.time[np.argmax(fault[:, 0] > 0.5)]
    assert np.all(fault[-1] == [1, 0, 0, 0])
    assert 5.0 <= isolated < 8.0
    print("isolated wheel 1 at", isolated)
    link = run.drive.link_stats()[POSE_CHANNEL]
    assert link["drops"] == 0 and link["latency_max_s"] < 0.005
    assert not run.drive_logs["command_holding"][run.drive_logs.time > 0.1].any()


def test_drive_holds_zero_torque_while_the_pose_is_stale_or_invalid():
    """CommandEncoder after PoseReceiver: the controller's torque while the
    newest pose is valid and at most 150 ms old, else zero torque
    (MODE_ZERO, ``holding``); ``torque_sent`` (the bank's torque) is what
    the message asks for; a restarted pose source is taken at once."""
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem
    from pydrake.systems.primitives import ConstantVectorSource

    from systems.bridge.converters import CommandEncoder, PoseReceiver

    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    lcm_system = builder.AddSystem(LcmInterfaceSystem(lcm))
    sub = builder.AddSystem(
        LcmSubscriberSystem(POSE_CHANNEL, TolerantSerializer(pose_t), lcm_system, 0.0)
    )
    rx = builder.AddSystem(PoseReceiver())
    encoder = builder.AddSystem(CommandEncoder(0.005))
    torque = builder.AddSystem(ConstantVectorSource([1.0, 2.0, 3.0, 4.0]))
    builder.Connect(sub.get_output_port(), rx.GetInputPort("message"))
    builder.Connect(rx.GetOutputPort("pose_ok"), encoder.GetInputPort("pose_ok"))
    builder.Connect(torque.get_output_port(), encoder.GetInputPort("torque_command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    ctx = encoder.GetMyContextFromRoot(sim.get_context())

    def pose(seq, quality):
        m = pose_t()
        m.utime, m.sequence, m.x, m.quality = seq, seq, 0.1 * seq, quality
        lcm.Publish(POSE_CHANNEL, m.encode())

    def command():
        message = encoder.GetOutputPort("message").Eval(ctx)
        sent = encoder.GetOutputPort("torque_sent").Eval(ctx)
        assert list(sent) == list(message.torque_Nm)
        return message

    assert command().control_mode == wheel_command_t.MODE_ZERO  # no pose yet
    pose(1, 1.0)
    sim.AdvanceTo(0.1)
    assert command().control_mode == wheel_command_t.MODE_TORQUE
    assert list(command().torque_Nm) == [1.0, 2.0, 3.0, 4.0]
    sim.AdvanceTo(0.16)  # the pose came at about 0.002 s
    assert command().control_mode == wheel_command_t.MODE_ZERO
    assert list(command().torque_Nm) == [0.0] * 4
    assert encoder.GetOutputPort("holding").Eval(ctx)[0] == 1.0
    pose(2, 1.0)
    sim.AdvanceTo(0.2)
    assert command().control_mode == wheel_command_t.MODE_TORQUE
    pose(3, 0.0)  # invalid
    sim.AdvanceTo(0.21)
    assert command().control_mode == wheel_command_t.MODE_ZERO
    # The pose source restarts (its sequence from 1 again, another utime):
    # taken at once.
    m = pose_t()
    m.utime, m.sequence, m.quality = 999, 1, 1.0
    lcm.Publish(POSE_CHANNEL, m.encode())
    sim.AdvanceTo(0.22)
    assert command().control_mode == wheel_command_t.MODE_TORQUE


def test_make_closed_loop_hardware_keeps_the_port_names(scenario2):
    from pydrake.lcm import DrakeLcm

    from diagrams.builders import exported_outputs
    from diagrams.closed_loop import make_closed_loop

    sim_ports = set(exported_outputs(make_closed_loop(scenario2).diagram))
    drive = make_closed_loop(scenario2, hardware=True, lcm=DrakeLcm("memq://"))
    assert sim_ports <= set(exported_outputs(drive.diagram))


def test_a_hold_is_not_taken_for_a_fault():
    """The pose source loses the base for 0.3 s while it moves (quality 0:
    the drive holds, zero torque, and the base coasts on). The bank steps
    under the torque the commands asked for (zero), not the controller's,
    which goes on asking: it sees no fault and asks for no excitation.
    (Under the controller's torque it saw the coast as wheels that had not
    pushed and asked for an excitation at once.)"""
    scenario = load_scenario("scenario1")
    scenario.diagnosis = "bank"
    start, end = 2.0, 2.3

    def lose_the_base(lcm, t):
        if start <= t < end:
            m = pose_t()
            m.utime, m.sequence, m.quality = int(t * 1e6), 100000 + round(t * 1e3), 0.0
            lcm.Publish(POSE_CHANNEL, m.encode())

    run = run_lockstep(scenario, duration_s=4.0, tamper=lose_the_base)
    logs = run.drive_logs
    held = logs["command_holding"][:, 0] > 0.5
    # (the robot's own samples still arrive: the drive takes each for the
    # millisecond before the next invalid one)
    assert held[(logs.time > start) & (logs.time < end)].mean() > 0.8
    assert not held[logs.time > end + 0.01].any()
    speed = np.linalg.norm(run.robot_logs["body_velocity"][:, :2], axis=1)
    assert speed[np.searchsorted(run.robot_logs.time, end)] > 0.1  # moving
    assert not logs["detected"].any()
    assert not logs["excitation"][:, 0].any()
    assert not logs["fault_state"].any()
