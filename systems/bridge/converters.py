"""LCM message <-> vector port converters of the robot link, and the
watchdogs (see README "Running on a robot").

Messages (systems/bridge/lcmtypes/*.lcm, generated into `mecanum_lcm`):

- ``wheel_command_t`` drive -> robot: 4 wheel torques [N m] (optionally 4
  wheel velocities [rad/s]) and a control mode.
- ``wheel_status_t`` robot -> drive: wheel angles, velocities, applied
  torques, a status word.
- ``pose_t`` pose source -> drive: x, y, theta, a quality (0: invalid) and
  the source's name.

Wheel order everywhere: 1 front-left, 2 front-right, 3 rear-left, 4 rear-right.

Every message carries ``utime`` (the sender's clock [us]) and a ``sequence``
(+1 per message, from 1; it restarts with the sender). A receiver polls its
`LcmSubscriberSystem`'s message every ``poll_s``: a message whose (utime,
sequence) differs from the last one is new, whatever the order (so a sender
that restarts is taken at once). Ages are measured on the receiver's own
clock (the time it first saw the message), never against the sender's.

Malformed or foreign messages (wrong fingerprint, truncated: the
`TolerantSerializer`, or non-finite numbers: the receivers) are counted and
ignored; they never raise.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem
from pydrake.systems.lcm import SerializerInterface

from systems.bridge.mecanum_lcm import pose_t, wheel_command_t, wheel_status_t
from systems.model.motor import MotorCurve
from systems.model.parameters import YoubotParameters

#: Channel names.
COMMAND_CHANNEL = "MECANUM_WHEEL_COMMAND"
STATUS_CHANNEL = "MECANUM_WHEEL_STATUS"
POSE_CHANNEL = "MECANUM_POSE"

#: Robot side: commands older than this put the driver in its safe state [s].
COMMAND_TIMEOUT_S = 0.050
#: Drive side: a pose older than this makes the drive command zero torque [s].
POSE_TIMEOUT_S = 0.150
#: How often the receivers look for a new message [s].
POLL_S = 0.002


class TolerantSerializer(SerializerInterface):
    """`PySerializer` that counts (``rejected``) and ignores what does not
    decode as `lcm_type` (a foreign type's fingerprint, a truncated
    buffer): the subscriber then keeps its previous message, which the
    receivers do not take as new. (LcmSubscriberSystem decodes in its update
    event the newest bytes received since the previous one: of several
    messages that arrive between two updates only the newest is seen.)"""

    def __init__(self, lcm_type):
        SerializerInterface.__init__(self)
        self._lcm_type = lcm_type
        self.rejected = 0

    def __repr__(self):
        return f"TolerantSerializer({self._lcm_type.__name__})"

    def CreateDefaultValue(self):
        return AbstractValue.Make(self._lcm_type())

    def Deserialize(self, buffer, abstract_value):
        buffer = bytes(buffer)
        try:
            message = self._lcm_type.decode(buffer)
            # LCM's encoding is canonical: a whole message encodes back to
            # the same bytes (lcm's decode accepts a short string silently).
            whole = message.encode() == buffer
        except Exception:  # anything that is not our message: count, ignore
            whole = False
        if not whole:
            self.rejected += 1
            return
        abstract_value.set_value(message)

    def Serialize(self, abstract_value):
        return abstract_value.get_value().encode()


def clock_us(context, wall_clock: bool) -> int:
    """The sender's clock [us]: the wall clock (processes on one machine, or
    synchronized ones) or the simulation time (lockstep tests)."""
    t = time.time() if wall_clock else context.get_time()
    return int(round(t * 1e6))


@dataclasses.dataclass
class LinkStats:
    """What one receiver saw: per new message its receipt time on the
    receiver's clock [s], the message's utime [s] and sequence; plus the
    messages rejected (malformed or foreign)."""

    receipt_s: list = dataclasses.field(default_factory=list)
    sent_s: list = dataclasses.field(default_factory=list)
    sequence: list = dataclasses.field(default_factory=list)
    invalid: int = 0

    def summary(self, rejected: int = 0) -> dict:
        """Counts, latency (receipt - utime, clocks as configured) [s],
        largest gap between receipts [s] and drops (sequence jumps; a
        restart of the sender is not a drop)."""
        n = len(self.receipt_s)
        out = {"messages": n, "rejected": int(rejected) + self.invalid}
        if n == 0:
            return out
        receipt, sent = np.array(self.receipt_s), np.array(self.sent_s)
        latency = receipt - sent
        seq = np.array(self.sequence)
        jumps = np.diff(seq)
        # A jump back, or far ahead (a MODE_STOP's own sequence), is a
        # restart of the sender, not lost messages.
        restart = (jumps < 1) | (jumps > 1000)
        out.update(
            latency_mean_s=float(latency.mean()),
            latency_p95_s=float(np.percentile(latency, 95)),
            latency_max_s=float(latency.max()),
            max_gap_s=float(np.diff(receipt).max()) if n > 1 else 0.0,
            drops=int(np.sum(jumps[(jumps > 1) & ~restart] - 1)),
            restarts=int(np.sum(restart)),
            rate_hz=float((n - 1) / (receipt[-1] - receipt[0]))
            if n > 1 and receipt[-1] > receipt[0]
            else 0.0,
        )
        return out


class _Receiver(LeafSystem):
    """Polls an LcmSubscriberSystem's ``message`` every `poll_s` and keeps
    the newest valid payload and the (receiver) time it was first seen.

    State: [have, utime, sequence, receipt time, payload...]."""

    _HAVE, _UTIME, _SEQ, _RECEIPT = range(4)

    def __init__(self, lcm_type, payload_size: int, poll_s: float, wall_clock: bool):
        super().__init__()
        self._lcm_type = lcm_type
        self._wall_clock = wall_clock
        self._message = self.DeclareAbstractInputPort(
            "message", AbstractValue.Make(lcm_type())
        )
        initial = np.zeros(4 + payload_size)
        initial[self._RECEIPT] = -np.inf
        self._xd = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(poll_s, 0.0, self._poll)
        self.DeclareInitializationDiscreteUpdateEvent(self._poll)
        self.stats = LinkStats()

    # subclasses: the payload of a message (None: invalid)
    def _payload(self, message) -> np.ndarray | None:
        raise NotImplementedError

    def _poll(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value()
        message = self._message.Eval(context)
        key = (float(message.utime), float(message.sequence))
        if message.sequence == 0 or key == (x[self._UTIME], x[self._SEQ]):
            return EventStatus.DidNothing()
        x = x.copy()
        x[self._UTIME], x[self._SEQ] = key
        payload = self._payload(message)
        if payload is None or not np.all(np.isfinite(payload)):
            self.stats.invalid += 1
        else:
            now = context.get_time()
            x[self._HAVE] = 1.0
            x[self._RECEIPT] = now
            x[4:] = payload
            self.stats.receipt_s.append(time.time() if self._wall_clock else now)
            self.stats.sent_s.append(message.utime * 1e-6)
            self.stats.sequence.append(int(message.sequence))
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)
        return EventStatus.Succeeded()

    def _state(self, context) -> np.ndarray:
        return context.get_discrete_state(self._xd).get_value()

    def age_s(self, context) -> float:
        """Time since the newest valid message was first seen (inf: none)."""
        return context.get_time() - self._state(context)[self._RECEIPT]

    def last_receipt_s(self, context) -> float:
        return float(self._state(context)[self._RECEIPT])


# ------------------------------------------------------------------ robot side
class CommandReceiver(_Receiver):
    """The robot driver's command input and watchdog.

    .. pydrake_system::

        name: CommandReceiver
        input_ports:
        - message
        - wheel_speeds
        output_ports:
        - torque_command
        - safe_state
        - status

    ``torque_command`` (4) is the newest command's torques while it is at
    most `timeout_s` old (MODE_TORQUE; MODE_ZERO: zero; MODE_VELOCITY: the
    velocity loop to its wheel velocities). Otherwise, and before the
    first command, the driver's safe state: a wheel-velocity loop to zero,
    ``-gain * wheel_speed``, limited to ``brake_torque_Nm`` (below the
    floor's grip) and to the motor curve at the wheel's speed.
    ``safe_state`` is 1 then. ``status`` is the status word of
    `wheel_status_t` (STATUS_*)."""

    def __init__(
        self,
        params: YoubotParameters | None = None,
        timeout_s: float = COMMAND_TIMEOUT_S,
        poll_s: float = POLL_S,
        gain_Nms: float = 2.0,
        brake_torque_Nm: float = 1.45,
        rest_speed_radps: float = 0.05,
        wall_clock: bool = False,
    ):
        super().__init__(wheel_command_t, 9, poll_s, wall_clock)
        self._motor = MotorCurve(params)
        self.timeout_s = timeout_s
        self._gain = gain_Nms
        self._brake = min(brake_torque_Nm, self._motor.current_limit)
        self._rest = rest_speed_radps
        self._speeds = self.DeclareVectorInputPort("wheel_speeds", 4)
        self.DeclareVectorOutputPort("torque_command", 4, self._calc_torque)
        self.DeclareVectorOutputPort(
            "safe_state", 1, lambda c, o: o.SetAtIndex(0, float(self.in_safe_state(c)))
        )
        self.DeclareVectorOutputPort(
            "status", 1, lambda c, o: o.SetAtIndex(0, float(self.status(c)))
        )

    def _payload(self, message):
        mode = int(message.control_mode)
        if mode not in (0, 1, 2, 3):
            return None
        return np.concatenate(
            [[mode], message.torque_Nm, message.velocity_radps]
        ).astype(float)

    def in_safe_state(self, context) -> bool:
        x = self._state(context)
        if x[self._HAVE] < 0.5 or self.age_s(context) > self.timeout_s:
            return True
        return int(x[4]) == wheel_command_t.MODE_STOP

    def status(self, context) -> int:
        word = 0
        if self._state(context)[self._HAVE] < 0.5:
            word |= wheel_status_t.STATUS_NO_COMMAND
        if self.in_safe_state(context):
            word |= wheel_status_t.STATUS_WATCHDOG
            if np.all(np.abs(self._speeds.Eval(context)) < self._rest):
                word |= wheel_status_t.STATUS_AT_REST
        return word

    def _velocity_loop(self, speeds, target):
        torque = np.clip(self._gain * (target - speeds), -self._brake, self._brake)
        return self._motor.clip(torque, speeds)

    def _calc_torque(self, context, output):
        speeds = self._speeds.Eval(context)
        x = self._state(context)
        if self.in_safe_state(context):
            output.SetFromVector(self._velocity_loop(speeds, np.zeros(4)))
            return
        mode = int(x[4])
        if mode == wheel_command_t.MODE_ZERO:
            output.SetFromVector(np.zeros(4))
        elif mode == wheel_command_t.MODE_VELOCITY:
            output.SetFromVector(self._velocity_loop(speeds, x[9:13]))
        else:
            output.SetFromVector(x[5:9])


class WheelStatusEncoder(LeafSystem):
    """Robot side: wheel angles, speeds, applied torques and the status word
    as a `wheel_status_t` (sequence: the publish period's count)."""

    def __init__(self, period_s: float, offset_s: float = 0.0, wall_clock=False):
        super().__init__()
        self._period, self._offset, self._wall = period_s, offset_s, wall_clock
        self._ports = [
            self.DeclareVectorInputPort(name, size)
            for name, size in (
                ("wheel_angles", 4),
                ("wheel_speeds", 4),
                ("applied_torque", 4),
                ("status", 1),
            )
        ]
        self.DeclareAbstractOutputPort(
            "message", lambda: AbstractValue.Make(wheel_status_t()), self._calc
        )

    def _calc(self, context, output):
        m = wheel_status_t()
        m.utime = clock_us(context, self._wall)
        m.sequence = _count(context.get_time(), self._period, self._offset)
        angles, speeds, torque, status = (p.Eval(context) for p in self._ports)
        m.position_rad = [float(v) for v in angles]
        m.velocity_radps = [float(v) for v in speeds]
        m.applied_torque_Nm = [float(v) for v in torque]
        m.status = int(status[0])
        output.set_value(m)


class PoseEncoder(LeafSystem):
    """Robot side (the pose source): a sampled pose (a sensor of period
    `period_s`, published `offset_s` after each sample) as a `pose_t`
    stamped with the sample's time."""

    def __init__(
        self,
        period_s: float,
        offset_s: float,
        source: str = "noisy_pose",
        wall_clock: bool = False,
    ):
        super().__init__()
        self._period, self._offset, self._wall = period_s, offset_s, wall_clock
        self._source = source
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self.DeclareAbstractOutputPort(
            "message", lambda: AbstractValue.Make(pose_t()), self._calc
        )

    def _calc(self, context, output):
        m = pose_t()
        m.sequence = _count(context.get_time(), self._period, self._offset)
        m.utime = clock_us(context, self._wall) - int(round(self._offset * 1e6))
        m.x, m.y, m.theta = (float(v) for v in self._pose.Eval(context))
        m.quality = 1.0
        m.source = self._source
        output.set_value(m)


def _count(t: float, period_s: float, offset_s: float) -> int:
    """1 + the number of whole periods since the first publish."""
    return 1 + int(math.floor((t - offset_s) / period_s + 1e-6))


# ------------------------------------------------------------------ drive side
class PoseReceiver(_Receiver):
    """Drive side: the newest pose measurement.

    .. pydrake_system::

        name: PoseReceiver
        input_ports:
        - message
        output_ports:
        - pose
        - valid
        - timestamp
        - pose_ok

    ``pose`` (x, y, theta), ``valid`` (1: a valid measurement is held),
    ``timestamp`` (the drive's time it arrived [s]: the velocity filter's
    and bank's sample time), ``pose_ok`` (1 while the newest pose is valid
    and at most `timeout_s` old)."""

    def __init__(
        self,
        initial_pose=(0.0, 0.0, 0.0),
        timeout_s: float = POSE_TIMEOUT_S,
        poll_s: float = POLL_S,
        wall_clock: bool = False,
    ):
        super().__init__(pose_t, 4, poll_s, wall_clock)
        self.timeout_s = timeout_s
        self._initial = np.asarray(initial_pose, dtype=float)
        self.DeclareVectorOutputPort("pose", 3, self._calc_pose)
        self.DeclareVectorOutputPort(
            "valid", 1, lambda c, o: o.SetAtIndex(0, self._valid(c))
        )
        self.DeclareVectorOutputPort(
            "timestamp",
            1,
            lambda c, o: o.SetAtIndex(0, self.last_receipt_s(c)),
        )
        self.DeclareVectorOutputPort(
            "pose_ok", 1, lambda c, o: o.SetAtIndex(0, float(self.pose_ok(c)))
        )

    def _payload(self, message):
        quality = float(message.quality)
        if not math.isfinite(quality):
            return None
        return np.array([message.x, message.y, message.theta, quality], dtype=float)

    def _valid(self, context) -> float:
        x = self._state(context)
        return float(x[self._HAVE] > 0.5 and x[7] > 0.0)

    def pose_ok(self, context) -> bool:
        return self._valid(context) > 0.5 and self.age_s(context) <= self.timeout_s

    def _calc_pose(self, context, output):
        x = self._state(context)
        output.SetFromVector(x[4:7] if x[self._HAVE] > 0.5 else self._initial)


class WheelStatusReceiver(_Receiver):
    """Drive side: the newest wheel status: ``wheel_angles``,
    ``wheel_speeds``, ``applied_torque`` (4 each) and ``status`` (1)."""

    def __init__(self, poll_s: float = POLL_S, wall_clock: bool = False):
        super().__init__(wheel_status_t, 13, poll_s, wall_clock)
        for i, name in enumerate(("wheel_angles", "wheel_speeds", "applied_torque")):
            self.DeclareVectorOutputPort(
                name,
                4,
                lambda c, o, i=i: o.SetFromVector(
                    self._state(c)[4 + 4 * i : 8 + 4 * i]
                ),
            )
        self.DeclareVectorOutputPort(
            "status", 1, lambda c, o: o.SetAtIndex(0, self._state(c)[16])
        )

    def _payload(self, message):
        return np.concatenate(
            [
                message.position_rad,
                message.velocity_radps,
                message.applied_torque_Nm,
                [message.status],
            ]
        ).astype(float)


class CommandEncoder(LeafSystem):
    """Drive side: the controller's ``torque_command`` as a
    `wheel_command_t` (MODE_TORQUE) while ``pose_ok``; otherwise zero
    torque, MODE_ZERO (flagged: ``holding`` is 1). ``torque_sent`` is the
    torque the message asks for (what the diagnosis must integrate: the
    controller's torque while holding never reaches the wheels). Sequence:
    the publish period's count."""

    def __init__(self, period_s: float, offset_s: float = 0.0, wall_clock=False):
        super().__init__()
        self._period, self._offset, self._wall = period_s, offset_s, wall_clock
        self._torque = self.DeclareVectorInputPort("torque_command", 4)
        self._ok = self.DeclareVectorInputPort("pose_ok", 1)
        self.DeclareAbstractOutputPort(
            "message", lambda: AbstractValue.Make(wheel_command_t()), self._calc
        )
        self.DeclareVectorOutputPort(
            "holding", 1, lambda c, o: o.SetAtIndex(0, float(not self._pose_ok(c)))
        )
        self.DeclareVectorOutputPort("torque_sent", 4, self._calc_sent)

    def _pose_ok(self, context) -> bool:
        return self._ok.Eval(context)[0] > 0.5

    def _calc_sent(self, context, output):
        if self._pose_ok(context):
            output.SetFromVector(self._torque.Eval(context))
        else:
            output.SetZero()

    def _calc(self, context, output):
        m = wheel_command_t()
        m.utime = clock_us(context, self._wall)
        m.sequence = _count(context.get_time(), self._period, self._offset)
        if self._pose_ok(context):
            m.control_mode = wheel_command_t.MODE_TORQUE
            m.torque_Nm = [float(v) for v in self._torque.Eval(context)]
        else:
            m.control_mode = wheel_command_t.MODE_ZERO
            m.torque_Nm = [0.0] * 4
        m.velocity_radps = [0.0] * 4
        output.set_value(m)


def stop_message(sequence: int = 1) -> wheel_command_t:
    """MODE_STOP: what the drive sends when it stops (Ctrl-C): brake now,
    without waiting for the watchdog."""
    m = wheel_command_t()
    m.utime = int(round(time.time() * 1e6))
    m.sequence = sequence
    m.control_mode = wheel_command_t.MODE_STOP
    m.torque_Nm = [0.0] * 4
    m.velocity_radps = [0.0] * 4
    return m
