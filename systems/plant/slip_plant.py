"""The hybrid roll/slip plant of the youBot base as a Drake LeafSystem."""

from __future__ import annotations

import itertools
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    EventStatus,
    LeafSystem,
    UnrestrictedUpdateEvent,
    ValueProducer,
    WitnessFunctionDirection,
)
from pydrake.systems.primitives import MatrixGain

from systems.model.mecanum_model import (
    NUM_VELOCITIES,
    NUM_WHEELS,
    RESPONSE_SIZE,
    ROLL,
    ROLL_ROWS,
    SLIP_NEGATIVE,
    SLIP_POSITIVE,
    SLIP_ROWS,
    WHEELS,
    MecanumModel,
    lock_bits,
    locked_wheels,
)
from systems.model.parameters import YoubotParameters

#: Continuous state layout: pose (x, y, theta), wheel angles (4), then the
#: 11 generalized velocities (ux, uy, w, phi_dot_1..4, phi_dot_r1..4).
NUM_POSITIONS = 7
POSE = slice(0, 3)
WHEEL_ANGLES = slice(3, 7)
VELOCITIES = slice(7, 18)
NUM_STATES = NUM_POSITIONS + NUM_VELOCITIES

#: Discrete state layout: the four wheel modes, then the switch counters.
_MODES = slice(0, 4)
_SWITCH_COUNT, _WINDOW_START, _WINDOW_COUNT, _MODE_INDEX = 4, 5, 6, 7

#: Layout of the cached solution: state derivative, contact forces, slip
#: velocities. The velocities' derivative, the forces and the slip
#: velocities are MecanumModel.response, in its order.
_XDOT = slice(0, NUM_STATES)
_RESPONSE = slice(VELOCITIES.start, VELOCITIES.start + RESPONSE_SIZE)
_FORCES = slice(NUM_STATES, NUM_STATES + 8)
_SLIP = slice(NUM_STATES + 8, NUM_STATES + 12)
_SOLUTION_SIZE = NUM_STATES + 12


#: What the per-step lock check returns at almost every step (Drake then
#: leaves the state as it is).
_DID_NOTHING = EventStatus.DidNothing()


class ZenoError(RuntimeError):
    """Raised when mode switches pile up faster than the configured bound."""


class MecanumSlipPlant(LeafSystem):
    """Kinematic model with slip of the 4-mecanum-wheel youBot base.

    .. pydrake_system::

        name: MecanumSlipPlant
        input_ports:
        - applied_torque
        - wheel_locked (optional)
        output_ports:
        - pose
        - body_velocity
        - wheel_speeds
        - wheel_angles
        - contact_forces
        - slip_velocities
        - wheel_modes
        - power
        - state

    Ports (wheel order 1..4 = front-left, front-right, rear-left, rear-right):

    - ``applied_torque`` (4, N m): motor torques, clipped to +-torque_limit_Nm
      (the actuators cannot deliver more). NaN or inf raises ValueError.
      The torque of a locked wheel has no effect.
    - ``wheel_locked`` (4, optional): 1 where the wheel's rotor is stuck.
      The input is read as every step starts (a per-step event); when an
      entry is above 0.5 there the wheel locks for good: its speed drops to
      zero (an inelastic impulse on the wheel and its rollers,
      :meth:`MecanumModel.lock_projection`), the constraint phi_dot_i = 0
      holds from then on, and its contact rolls or slides with the same
      roll/slip modes and witnesses as any other. The input is a step in
      time, so its source must end a step where it rises: the
      WheelFaultInjector's fault is a timed event, and the wheel locks at
      exactly that instant (a witness could not isolate it: the step ends
      at the rise, where every bisected part of the step sees no lock).
    - ``pose`` (3): x [m], y [m], theta [rad] of the body frame in the world.
    - ``body_velocity`` (3): ux, uy [m/s], w [rad/s] in the body frame.
    - ``wheel_speeds`` (4, rad/s), ``wheel_angles`` (4, rad).
    - ``contact_forces`` (8, N): f_e1, f_n1, ..., f_e4, f_n4, the force of the
      floor on the robot at each contact along the roller axis e_i and the
      rolling direction n_i.
    - ``slip_velocities`` (4, m/s): s_i, the contact point's velocity along
      each roller axis (0 while rolling).
    - ``wheel_modes`` (4): 0 rolling, +1 / -1 slipping in the positive /
      negative roller-axis direction (of the contact, locked wheels too).
    - ``power`` (3, W): actuator power sum tau_i phi_dot_i, axle damping
      power -D_r sum phi_dot_i^2 and contact power f . (A q_dot) (the slip
      dissipation, <= 0). Their integral equals the kinetic energy change.
    - ``state`` (18): the continuous state, see below.

    Continuous state (18): x, y, theta, the wheel angles phi_1..4, and the
    generalized velocities q_dot = (ux, uy, w, phi_dot_1..4, phi_dot_r1..4).
    The wheel modes live in discrete state and change only in unrestricted
    update events: at initialization, and when a witness function triggers
    (rolling -> slipping when |F_i| reaches mu_s F_N; slipping -> rolling
    when s_i crosses zero). Both Coulomb limits are scaled by
    (1 - friction_margin), 1e-4 by default, which absorbs the witness
    isolation overshoot: logged forces stay within mu_s F_N. Each event picks modes that are consistent for
    all four wheels at once (:meth:`MecanumModel.select_mode`) and projects
    the velocities onto the constraints of the wheels that roll.

    Use :meth:`SetRollingVelocity` to start from a consistent velocity.
    Simulate with an error-controlled integrator and an accuracy set in the
    context (witness isolation needs it): see ``diagrams.plant_diagram``.
    """

    def __init__(
        self,
        params: YoubotParameters | None = None,
        *,
        slip_speed_tolerance: float = 1e-4,
        friction_margin: float = 1e-4,
        zeno_window_s: float = 0.01,
        zeno_max_switches: int = 200,
    ):
        super().__init__()
        if not slip_speed_tolerance > 0:
            raise ValueError(
                f"slip_speed_tolerance must be > 0 m/s; got {slip_speed_tolerance}"
            )
        if not zeno_window_s > 0 or zeno_max_switches < 1:
            raise ValueError(
                "zeno_window_s must be > 0 and zeno_max_switches "
                f">= 1; got {zeno_window_s}, {zeno_max_switches}"
            )
        self.model = MecanumModel(params, friction_margin=friction_margin)
        self.params = self.model.params
        self._slip_speed_tolerance = slip_speed_tolerance
        self._zeno_window = zeno_window_s
        self._zeno_max = zeno_max_switches
        self._stick_limit = self.model.stick_force_limit
        self._torque_limit = self.params.torque_limit_Nm
        self._scratch = np.zeros(_SOLUTION_SIZE)
        # The last solution the cache computed, and what it was computed
        # from (_solve_inputs: the state's and the torque's bytes, the mode).
        self._solved = np.zeros(_SOLUTION_SIZE)
        self._solved_key = (b"", -1.0, b"")

        self._xc = self.DeclareContinuousState(NUM_STATES)
        self._xd = self.DeclareDiscreteState(
            np.array(
                [0, 0, 0, 0, 0, 0, 0, self.model.mode((0, 0, 0, 0)).index], dtype=float
            )
        )
        self._tau_port = self.DeclareVectorInputPort("applied_torque", 4)
        self._locked_port = self.DeclareVectorInputPort("wheel_locked", 4)

        # One solve per context feeds the witnesses, the force and power
        # outputs and the derivatives (which solve into a scratch array
        # instead where nothing else has asked for the solution yet).
        self._solution = self.DeclareCacheEntry(
            description="state derivative (18), contact forces (8), slip "
            "velocities (4)",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(np.zeros(_SOLUTION_SIZE)),
                calc=self._calc_solution,
            ),
            prerequisites_of_calc={
                self.all_state_ticket(),
                self.all_input_ports_ticket(),
            },
        )

        xc_only = {self.xc_ticket()}
        self.DeclareVectorOutputPort(
            "pose",
            3,
            lambda c, out: out.SetFromVector(self._x(c)[POSE]),
            prerequisites_of_calc=xc_only,
        )
        self.DeclareVectorOutputPort(
            "body_velocity",
            3,
            lambda c, out: out.SetFromVector(self._x(c)[7:10]),
            prerequisites_of_calc=xc_only,
        )
        self.DeclareVectorOutputPort(
            "wheel_speeds",
            4,
            lambda c, out: out.SetFromVector(self._x(c)[10:14]),
            prerequisites_of_calc=xc_only,
        )
        self.DeclareVectorOutputPort(
            "wheel_angles",
            4,
            lambda c, out: out.SetFromVector(self._x(c)[WHEEL_ANGLES]),
            prerequisites_of_calc=xc_only,
        )
        self.DeclareVectorOutputPort(
            "contact_forces",
            8,
            lambda c, out: out.SetFromVector(self._solution.Eval(c)[_FORCES]),
            prerequisites_of_calc={self._solution.ticket()},
        )
        self.DeclareVectorOutputPort(
            "slip_velocities",
            4,
            lambda c, out: out.SetFromVector(
                self.model.slip_velocities(self._x(c)[VELOCITIES])
            ),
            prerequisites_of_calc=xc_only,
        )
        self.DeclareVectorOutputPort(
            "wheel_modes",
            4,
            lambda c, out: out.SetFromVector(
                c.get_discrete_state_vector().value()[_MODES]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "power",
            3,
            self._calc_power,
            prerequisites_of_calc={self._solution.ticket()},
        )
        self.DeclareStateOutputPort("state", self._xc)

        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        # The witnesses read the cached solution (one solve per context).
        # The rolling wheels share one witness, their smallest friction
        # margin (Drake calls each witness twice a step). Every margin is
        # > 0 at a step's start (each event selects the modes strictly
        # inside the cones, and the applied torque has no jump at a step's
        # start: the actuators' lag makes it continuous, and a jump of a
        # trajectory input falls inside a step), so the smallest changes
        # sign exactly when the first one does.
        wheel_sets = [
            wheels
            for n in range(1, NUM_WHEELS + 1)
            for wheels in itertools.combinations(range(NUM_WHEELS), n)
        ]
        self._roll_witness_of_wheels = {
            wheels: self.MakeWitnessFunction(
                f"wheels {', '.join(str(i + 1) for i in wheels)}: friction "
                "reaches mu_s F_N",
                WitnessFunctionDirection.kPositiveThenNonPositive,
                self._smallest_friction_margin(wheels),
                UnrestrictedUpdateEvent(self._on_mode_event),
            )
            for wheels in wheel_sets
        }
        # Per slip direction sigma: sigma s_i, positive while slipping.
        self._slip_witnesses = {
            sigma: [
                self.MakeWitnessFunction(
                    f"wheel {i + 1}: slip velocity crosses zero",
                    WitnessFunctionDirection.kPositiveThenNonPositive,
                    self._witness_value(i, sigma),
                    UnrestrictedUpdateEvent(self._on_mode_event),
                )
                for i in range(NUM_WHEELS)
            ]
            for sigma in (SLIP_NEGATIVE, SLIP_POSITIVE)
        }
        # A rotor locks at a step of the wheel_locked input, not at a zero
        # of a smooth function: its source ends a step there (a timed
        # event), and the lock is carried out as the next step starts.
        self.DeclarePerStepUnrestrictedUpdateEvent(self._on_step)
        # The active witnesses of each mode, listed once (the simulator asks
        # at every step).
        self._witnesses_of_mode = {}
        self._contact_witnesses_of_mode = {}

    #: Where the pose, the wheel angles, the body velocity and the wheel
    #: speeds sit in the ``state`` output (18).
    state_indices = {
        "pose": np.arange(POSE.start, POSE.stop),
        "wheel_angles": np.arange(WHEEL_ANGLES.start, WHEEL_ANGLES.stop),
        "body_velocity": np.arange(VELOCITIES.start, VELOCITIES.start + 3),
        "wheel_speeds": np.arange(VELOCITIES.start + 3, VELOCITIES.start + 7),
    }

    # ------------------------------------------------------------ helpers
    @staticmethod
    def _x(context) -> np.ndarray:
        """The continuous state, a read-only view (the leaf's BasicVector)."""
        return context.get_continuous_state_vector().value()

    @staticmethod
    def _x_copy(context) -> np.ndarray:
        return context.get_continuous_state_vector().CopyToVector()

    @staticmethod
    def _modes(context) -> np.ndarray:
        return context.get_discrete_state_vector().value()[_MODES]

    def _torques(self, context) -> np.ndarray:
        """The applied_torque input, checked finite and clipped to the limit."""
        tau = self._tau_port.Eval(context)
        t0, t1, t2, t3 = tau.tolist()
        if not math.isfinite(t0 + t1 + t2 + t3):
            raise ValueError(
                f"MecanumSlipPlant: input port 'applied_torque' is not finite "
                f"at t = {context.get_time():.6g} s: {tau}"
            )
        if max(abs(t0), abs(t1), abs(t2), abs(t3)) > self._torque_limit:
            tau = np.clip(tau, -self._torque_limit, self._torque_limit)
        return tau

    def _mode_dynamics(self, context):
        index = context.get_discrete_state_vector().GetAtIndex(_MODE_INDEX)
        return self.model.mode_by_index(int(index))

    def _commanded_locks(self, context) -> int:
        """Lock bits of the wheel_locked input (0 when unconnected)."""
        if not self._locked_port.HasValue(context):
            return 0
        return lock_bits(self._locked_port.Eval(context))

    # ------------------------------------------------------------ dynamics
    def _calc_solution(self, context, value):
        x, index, tau = self._solve_inputs(context)
        solution = value.get_mutable_value()
        self._solve(x, index, tau, solution)
        self._solved[:] = solution
        self._solved_key = (x.tobytes(), index, tau.tobytes())

    def _solve_inputs(self, context):
        """What a solution depends on: the continuous state (a read-only
        view), the mode index and the applied torque (checked, clipped)."""
        return (
            context.get_continuous_state_vector().value(),
            context.get_discrete_state_vector().GetAtIndex(_MODE_INDEX),
            self._torques(context),
        )

    def _solve(self, x, index, tau, out):
        """The solution (layout above) from its inputs, into `out`."""
        q_dot = x[VELOCITIES]
        self.model.response(
            self.model.mode_by_index(int(index)), q_dot, tau, out[_RESPONSE]
        )
        _, _, theta, _, _, _, _, ux, uy, w = x[:10].tolist()
        c, s = math.cos(theta), math.sin(theta)
        out[0] = c * ux - s * uy
        out[1] = s * ux + c * uy
        out[2] = w
        out[WHEEL_ANGLES] = q_dot[WHEELS]

    def DoCalcTimeDerivatives(self, context, derivatives):
        if not self._solution.is_out_of_date(context):
            derivatives.SetFromVector(self._solution.Eval(context)[_XDOT])
            return
        x, index, tau = self._solve_inputs(context)
        state, mode, torque = self._solved_key
        if x.tobytes() == state and index == mode and tau.tobytes() == torque:
            # As a step starts, Drake notes a change of the time (and so of
            # the applied torque: its primitives' outputs depend on time)
            # that changes no value: the first stage is where the witnesses
            # solved at the end of the last step (one solve in four in a
            # closed loop).
            derivatives.SetFromVector(self._solved[_XDOT])
        else:
            # The integrator's stages are contexts that nothing else reads
            # (the witnesses are evaluated at the step's ends): solving into
            # a scratch array skips the cache's round trip.
            self._solve(x, index, tau, self._scratch)
            derivatives.SetFromVector(self._scratch[_XDOT])

    def _calc_power(self, context, out):
        q_dot = self._x(context)[VELOCITIES]
        phi_dot = q_dot[WHEELS]
        solution = self._solution.Eval(context)
        out.SetFromVector(
            [
                float(self._torques(context) @ phi_dot),
                -self.params.wheel_damping_Nms * float(phi_dot @ phi_dot),
                float(solution[_FORCES] @ (self.model.A @ q_dot)),
            ]
        )

    # ------------------------------------------------------------ witnesses
    def DoGetWitnessFunctions(self, context):
        index = int(context.get_discrete_state_vector().GetAtIndex(_MODE_INDEX))
        witnesses = self._witnesses_of_mode.get(index)
        if witnesses is None:
            mode = self.model.mode_by_index(index)
            rolling = tuple(i for i, m in enumerate(mode.modes) if m == ROLL)
            witnesses = [self._roll_witness_of_wheels[rolling]] if rolling else []
            witnesses += [
                self._slip_witnesses[m][i]
                for i, m in enumerate(mode.modes)
                if m != ROLL
            ]
            self._witnesses_of_mode[index] = witnesses
        return witnesses

    def smooth_witness_values(self, context) -> tuple[int, list[float]]:
        """The active contact witnesses at `context` (the rolling wheels'
        friction margins and the slipping wheels' signed slips, wheel by
        wheel), keyed by the wheel mode: values of one key form a smooth function
        of time between mode changes (see
        :class:`diagrams.simulation.WitnessLookahead`)."""
        index = int(context.get_discrete_state_vector().GetAtIndex(_MODE_INDEX))
        witnesses = self._contact_witnesses_of_mode.get(index)
        if witnesses is None:
            witnesses = [
                self._contact_witness(i, m)
                for i, m in enumerate(self.model.mode_by_index(index).modes)
            ]
            self._contact_witnesses_of_mode[index] = witnesses
        solution = self._solution.Eval(context)
        return index, [witness(solution) for witness in witnesses]

    def _contact_witness(self, i, m):
        """Wheel i's witness in wheel mode m, a function of the solution:
        rolling, mu_s F_N - |F_i| (with the margin); slipping in direction
        sigma = m, sigma s_i."""
        if m == ROLL:
            limit = self._stick_limit
            e = _FORCES.start + int(SLIP_ROWS[i])
            n = _FORCES.start + int(ROLL_ROWS[i])
            return lambda f: limit - math.hypot(f[e], f[n])
        k = _SLIP.start + i
        if m > 0:
            return lambda f: f[k]
        return lambda f: -f[k]

    def _smallest_friction_margin(self, wheels):
        """The rolling wheels' witness: the smallest of their margins."""
        solution = self._solution
        margins = [self._contact_witness(i, ROLL) for i in wheels]

        def smallest(context):
            f = solution.Eval(context)
            return min([margin(f) for margin in margins])

        return smallest

    def _witness_value(self, i, m):
        """The witness function's value: wheel i's contact witness in mode
        m at the context's (cached) solution."""
        solution, witness = self._solution, self._contact_witness(i, m)
        return lambda context: witness(solution.Eval(context))

    # ------------------------------------------------------------ events
    def _initialize(self, context, state):
        self._switch_modes(context, state, count=False)
        return EventStatus.Succeeded()

    def _on_step(self, context, state):
        """Locks the wheels whose rotor the input reports stuck and the mode
        does not hold yet (at every step's start; nothing to do at almost
        all of them)."""
        port = self._locked_port
        if not port.HasValue(context):
            return _DID_NOTHING
        held = self._mode_dynamics(context).lock_bits
        if not lock_bits(port.Eval(context)) & ~held:
            return _DID_NOTHING
        self._switch_modes(context, state, count=True)
        return EventStatus.Succeeded()

    def _on_mode_event(self, context, event, state):
        self._switch_modes(context, state, count=True)
        return EventStatus.Succeeded()

    def _switch_modes(self, context, state, count: bool):
        x = self._x_copy(context)
        previous = self._modes(context)
        held = self._mode_dynamics(context).lock_bits
        locks = held | self._commanded_locks(context)
        if locks != held:
            x[VELOCITIES] = self.model.lock_projection(
                x[VELOCITIES], locked_wheels(locks & ~held)
            )
        selection = self.model.select_mode(
            x[VELOCITIES],
            self._torques(context),
            previous,
            self._slip_speed_tolerance,
            locks,
        )
        if not selection.consistent:
            raise RuntimeError(
                f"MecanumSlipPlant: no consistent wheel mode at t = "
                f"{context.get_time():.9f} s from modes {previous}: slip "
                f"velocities {self.model.slip_velocities(x[VELOCITIES])}, "
                f"torques {self._torques(context)}."
            )
        mode = selection.mode
        x[VELOCITIES] = mode.velocity_projection @ x[VELOCITIES]
        state.get_mutable_continuous_state().SetFromVector(x)
        xd = context.get_discrete_state_vector().CopyToVector()
        xd[_MODES] = mode.modes
        xd[_MODE_INDEX] = mode.index
        if count:
            changes = int(np.sum(xd[_MODES] != previous)) + bin(locks ^ held).count("1")
            t = context.get_time()
            xd[_SWITCH_COUNT] += changes
            if t - xd[_WINDOW_START] > self._zeno_window:
                xd[_WINDOW_START], xd[_WINDOW_COUNT] = t, 0
            xd[_WINDOW_COUNT] += max(changes, 1)
            if xd[_WINDOW_COUNT] > self._zeno_max:
                raise ZenoError(
                    f"MecanumSlipPlant: {int(xd[_WINDOW_COUNT])} mode switches "
                    f"within {self._zeno_window} s at t = {t:.6f} s (Zeno "
                    f"cascade). Modes {previous} -> {mode.modes}, slip "
                    f"velocities {self.model.slip_velocities(x[VELOCITIES])}, "
                    f"torques {self._torques(context)}. Raise "
                    "zeno_max_switches or smooth the torque input."
                )
        state.get_mutable_discrete_state().set_value(xd)

    # ------------------------------------------------------------ set-up
    def SetRollingVelocity(self, context, body_velocity):
        """Sets q_dot = N v: every wheel rolling at body velocity v."""
        x = self._x_copy(context)
        x[VELOCITIES] = self.model.rolling_velocities(body_velocity)
        context.SetContinuousState(x)

    def SetPose(self, context, pose):
        x = self._x_copy(context)
        x[POSE] = pose
        context.SetContinuousState(x)

    def num_mode_switches(self, context) -> int:
        """Total wheel mode changes since the start of the simulation."""
        return int(context.get_discrete_state_vector().value()[_SWITCH_COUNT])


def add_state_selector(builder, plant: MecanumSlipPlant, output: str):
    """What the plant's output port `output` (a key of
    ``MecanumSlipPlant.state_indices``) gives, from its ``state`` port
    through a ``MatrixGain`` named "<output>_selector" in `builder` (added
    once, then reused): both C++, for what is read at every step or every
    derivative evaluation, or logged (the plant's own ports are Python
    callbacks). Returns the selector's output port."""
    name = f"{output}_selector"
    state = plant.GetOutputPort("state")
    if builder.HasSubsystemNamed(name):
        selector = builder.GetSubsystemByName(name)
        source = builder.connection_map().get(
            (selector, selector.get_input_port().get_index())
        )
        if source is None or source[0] is not plant:
            raise ValueError(
                f"add_state_selector: the builder's {name!r} does not read this "
                "plant's state (one plant per builder)"
            )
        return selector.get_output_port()
    indices = MecanumSlipPlant.state_indices[output]
    rows = np.zeros((len(indices), state.size()))
    rows[np.arange(len(indices)), indices] = 1.0
    selector = builder.AddNamedSystem(name, MatrixGain(rows))
    builder.Connect(state, selector.get_input_port())
    return selector.get_output_port()
