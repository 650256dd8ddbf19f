"""Simulator set-up shared by every diagram of the project: Drake's
`SimulatorConfig` (applied with `ApplySimulatorConfig`) plus the one setting
it does not hold, the context accuracy that witness isolation uses."""

import dataclasses
import math

from pydrake.systems.analysis import (
    ApplySimulatorConfig,
    GetIntegrationSchemes,
    Simulator,
    SimulatorConfig,
    SimulatorStatus,
)
from pydrake.systems.framework import EventStatus
from tqdm import tqdm

from systems.model.validation import check


def default_simulator_config() -> SimulatorConfig:
    """RK3 with error control at target accuracy 1e-2 and a 0.1 s largest
    step (Drake's defaults but the accuracy: the integrator's error control
    is absolute, and the roller speeds, hundreds of rad/s while a wheel
    slips, dominate it; at 1e-2 the body states still come out with an
    energy balance to about 1e-5)."""
    return SimulatorConfig(integration_scheme="runge_kutta3", accuracy=1e-2)


@dataclasses.dataclass
class SimulationConfig:
    """Integration settings (loadable from YAML as part of a scenario).

    The integrator's error control (`simulator_config.accuracy`) and the
    witness isolation (`witness_accuracy`) are set apart: Drake isolates a
    witness zero to 0.01 * (context accuracy) seconds, and the friction bound
    |F_i| <= mu_s F_N is only as tight as that isolation, while the
    integrator's target accuracy sets the step size in between. (In drake
    1.51.1 `context.SetAccuracy` sets only the witness isolation; the step
    size follows the integrator's target accuracy.)
    """

    #: Drake's integrator and simulator settings.
    simulator_config: SimulatorConfig = dataclasses.field(
        default_factory=default_simulator_config
    )
    #: Context accuracy (dimensionless): witness zeros are isolated to
    #: within 0.01 * this, in seconds.
    witness_accuracy: float = 1e-4
    #: End the steps just short of each predicted witness zero
    #: (error-controlled integration only): the same isolation accuracy in
    #: about a fifth of the integrations.
    witness_lookahead: bool = True

    # Drake's SimulatorConfig does not pickle: its fields do (a config
    # crosses to Dask workers inside scenario and diagnosis configs).
    def __getstate__(self):
        c = self.simulator_config
        fields = {f.name: getattr(c, f.name) for f in SimulatorConfig.__fields__}
        return self.__dict__ | {"simulator_config": fields}

    def __setstate__(self, state):
        self.__dict__.update(
            state, simulator_config=SimulatorConfig(**state["simulator_config"])
        )

    def validate(self) -> "SimulationConfig":
        c = self.simulator_config
        check(
            "simulation.simulator_config.accuracy",
            c.accuracy,
            "in (0, 1)",
            lambda v: 0 < v < 1,
        )
        check(
            "simulation.simulator_config.max_step_size",
            c.max_step_size,
            "> 0 s",
            lambda v: v > 0,
        )
        check(
            "simulation.witness_accuracy",
            self.witness_accuracy,
            "in (0, 1)",
            lambda v: 0 < v < 1,
        )
        schemes = GetIntegrationSchemes()
        if c.integration_scheme not in schemes:
            raise ValueError(
                "simulation.simulator_config.integration_scheme = "
                f"{c.integration_scheme!r} is invalid: must be one of "
                f"{', '.join(schemes)}"
            )
        return self


def make_simulator(
    diagram, config: SimulationConfig | None = None, context=None
) -> Simulator:
    """A Simulator for `diagram` set up by `config` (default:
    `SimulationConfig()`)."""
    config = (config or SimulationConfig()).validate()
    simulator = Simulator(diagram) if context is None else Simulator(diagram, context)
    # ApplySimulatorConfig replaces the integrator and leaves the new one's
    # initial step target unset; keep the one Drake's Simulator starts with
    # (1e-4 s), so that runs do not depend on how the integrator was set up
    # (a fixed-step integrator has no such target).
    initial_step = simulator.get_integrator().get_initial_step_size_target()
    ApplySimulatorConfig(config.simulator_config, simulator)
    if not simulator.get_integrator().get_fixed_step_mode():
        simulator.get_mutable_integrator().request_initial_step_size_target(
            initial_step
        )
    simulator.get_mutable_context().SetAccuracy(config.witness_accuracy)
    if config.witness_lookahead:
        lookahead = WitnessLookahead.for_simulator(simulator)
        if lookahead is not None:
            simulator.set_monitor(lookahead)
    return simulator


class WitnessLookahead:
    """A Simulator monitor that ends the steps just short of each predicted
    witness zero, so that Drake's isolation finds the zero at once.

    Drake's simulator isolates a witness zero by bisecting the step that
    overshot it, down to 0.01 * (context accuracy) seconds, and accepts the
    first half that does not overshoot: each time the next full step
    overshoots again, and a mode change costs about 60 integrations (the
    slip demonstration: 14,000 integrations for 192 mode changes). This
    monitor reads the smooth witnesses of the systems that list them (a
    method ``smooth_witness_values(context) -> (key,
    values)``, the values of one key continuous in time: see
    :meth:`MecanumSlipPlant.smooth_witness_values`), predicts each one's
    zero from its last two values (the secant), and caps the integrator's
    next step: to end half an isolation window short of the nearest zero,
    or, within a window of it, to a step of 1.9 windows that Drake's first
    bisection closes. A wrong prediction costs steps, never accuracy: the
    zero is still isolated by Drake, to the same window. A capped step
    leaves the integrator's error-controlled step size as it was (Drake's
    "artificially limited" step), so the steps after the event are as
    long as before it. The witnesses are read after every step that
    Drake's isolation cut short, and otherwise once a quarter of the
    predicted time to the nearest zero has passed (in a closed loop that
    rolls, about once a second: the monitor then costs next to nothing).
    """

    #: The cap, in isolation windows, once the zero is predicted within one.
    FINAL_STEP_WINDOWS = 1.9
    #: The witnesses are read again after this fraction of the predicted
    #: time to the nearest zero (every step once nothing approaches zero).
    LOOK_AGAIN_FRACTION = 0.25

    def __init__(self, simulator: Simulator, systems):
        self._integrator = simulator.get_mutable_integrator()
        self._max_step = self._step = self._integrator.get_maximum_step_size()
        # Drake's isolation window under error control (Simulator::
        # GetCurrentWitnessTimeIsolation; the characteristic time is 1 s).
        self._window = 0.01 * simulator.get_context().get_accuracy()
        self._systems = list(systems)
        self._previous = [None] * len(self._systems)
        self._next_look = -math.inf
        self._steps = 0

    @classmethod
    def for_simulator(cls, simulator: Simulator) -> "WitnessLookahead | None":
        """The lookahead over every system of the simulator's diagram that
        lists smooth witnesses, or None if there are none or the integrator
        runs at a fixed step (where the cap would set the step itself)."""
        if simulator.get_integrator().get_fixed_step_mode():
            return None
        systems = [
            system
            for system in _leaf_systems(simulator.get_system())
            if hasattr(system, "smooth_witness_values")
        ]
        return cls(simulator, systems) if systems else None

    def __call__(self, root_context):
        t = root_context.get_time()
        # Drake counts each isolation pass as a step: more than one since
        # the last call means a witness was isolated (every mode change is,
        # and so is a witness jump that its secant could not see coming).
        steps = self._integrator.get_num_steps_taken()
        isolated = steps != self._steps + 1
        self._steps = steps
        if t < self._next_look and not isolated:
            return None
        horizon = math.inf
        for k, system in enumerate(self._systems):
            key, values = system.smooth_witness_values(
                system.GetMyContextFromRoot(root_context)
            )
            previous = self._previous[k]
            self._previous[k] = (key, t, values)
            if previous is None or previous[0] != key or not t > previous[1]:
                continue
            span = t - previous[1]
            for w, w_previous in zip(values, previous[2]):
                if 0.0 < w < w_previous:
                    horizon = min(horizon, w * span / (w_previous - w))
        # A zero predicted far ahead is looked at again a quarter of the
        # way there (the steps in between cannot reach it unless a witness
        # turns sharply, which costs Drake's plain isolation, never
        # accuracy).
        self._next_look = (
            t + self.LOOK_AGAIN_FRACTION * horizon if horizon < math.inf else t
        )
        window = self._window
        if horizon < window:
            step = self.FINAL_STEP_WINDOWS * window
        else:
            step = min(horizon - 0.5 * window, self._max_step)
        if step != self._step:
            self._integrator.set_maximum_step_size(step)
            self._step = step
        return None


def compose_monitors(*monitors):
    """One Simulator monitor calling each of `monitors` (None entries are
    skipped) in order after every step; the first that ends the simulation
    (a status from ReachedTermination or Failed) ends it, and the later
    ones are not called for that step."""
    monitors = [m for m in monitors if m is not None]
    if len(monitors) == 1:
        return monitors[0]

    def monitor(context):
        for m in monitors:
            status = m(context)
            if status is not None and status.severity() in _ENDING:
                return status
        return None

    return monitor


_ENDING = (EventStatus.Severity.kReachedTermination, EventStatus.Severity.kFailed)


def add_monitor(simulator: Simulator, monitor):
    """Installs `monitor` after the simulator's present one (the witness
    lookahead of `make_simulator`, if any): both run after every step."""
    simulator.set_monitor(compose_monitors(simulator.get_monitor(), monitor))


def _leaf_systems(system):
    """The leaf systems of `system` (a diagram's, recursively)."""
    if not hasattr(system, "GetSystems"):
        return [system]
    return [leaf for child in system.GetSystems() for leaf in _leaf_systems(child)]


def advance_with_progress(
    simulator: Simulator,
    duration: float,
    description: str = "simulating",
    show: bool = True,
    chunks: int = 200,
    stop=None,
) -> bool:
    """AdvanceTo(duration) in chunks with a tqdm bar over simulated time.

    `stop` (a callable, e.g. `diagrams.interrupt.StopRequest`) is read after
    every integrator step (a Simulator monitor); when it returns True the
    simulation ends there, at the context's time. Returns True when the
    simulation reached `duration`, False when `stop` ended it."""
    start = simulator.get_context().get_time()
    previous_monitor = simulator.get_monitor()
    if stop is not None:
        system = simulator.get_system()

        def stop_requested(context):
            if stop():
                return EventStatus.ReachedTermination(system, "stop requested")
            return None

        simulator.set_monitor(compose_monitors(previous_monitor, stop_requested))
    try:
        if not show:
            return _advance(simulator, duration)
        with tqdm(
            total=round(duration - start, 6),
            desc=description,
            unit="s",
            bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} sim s "
            "[{elapsed}<{remaining}]",
        ) as bar:
            for k in range(1, chunks + 1):
                target = start + (duration - start) * k / chunks
                completed = _advance(simulator, target)
                now = simulator.get_context().get_time()
                bar.n = min(round(now - start, 6), bar.total)
                bar.refresh()
                if not completed:
                    return False
            return True
    finally:
        if stop is not None:
            if previous_monitor is None:
                simulator.clear_monitor()
            else:
                simulator.set_monitor(previous_monitor)


def _advance(simulator: Simulator, time: float) -> bool:
    """AdvanceTo(time); False if a monitor ended it first."""
    status = simulator.AdvanceTo(time)
    return status.reason() != SimulatorStatus.ReturnReason.kReachedTerminationCondition
