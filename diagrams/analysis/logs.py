"""The logs of a run: the signals sampled over time, and the run's records.

`logs.npz` holds both. Each signal is stored under its name, time-major
((samples, width), sampled at ``time``), its columns in `SIGNALS`; each
record under ``record_<name>`` (`RECORDS`).
Records are what a log of signals cannot give back:

- ``mode_switches``: the plant's count of roll/slip switches (several can
  happen between two log samples);
- ``wall_time_s``: the wall-clock time of the simulation;
- ``camera_frame_times_s`` (frames, 3): wall-clock render, detect and
  estimate times of each camera frame;
- for a plant run, ``work`` (actuator, damping, contact [J]),
  ``initial_kinetic_energy`` and ``final_kinetic_energy`` [J] and
  ``integrator_steps``.

The wall-clock records are measurements of that run, kept with it: a
summary recomputed from the folder reports the same numbers.
"""

import dataclasses

import numpy as np

from systems.control.excitation import PLAN
from systems.diagnosis.hypothesis_bank import BANK_HYPOTHESES, hypothesis_name
from systems.model.faults import HYPOTHESES
from systems.model.files import atomic_path

_RECORD = "record_"

#: The units of the fields of an excitation plan (`PLAN`), in its order.
_PLAN_UNITS = tuple(
    zip(
        PLAN.get_fields(),
        ("0/1", "s", "s", "m/s", "m/s", "rad/s", "index", "-", "-", "-", "-")
        + ("index", "-"),
    )
)


@dataclasses.dataclass(frozen=True)
class Signal:
    """What a logged signal holds: one ``name [unit]`` per column, what it
    is, and which runs log it (``runs``: "scenario" for `simulate`,
    "plant" for `plant`; ``only``: the condition of a scenario run under
    which it is logged, None for always)."""

    columns: tuple[str, ...]
    description: str
    runs: tuple[str, ...] = ("scenario", "plant")
    only: str | None = None


def _per_wheel(quantity: str, unit: str) -> tuple[str, ...]:
    return tuple(f"{quantity} {i} [{unit}]" for i in range(1, 5))


def _per_hypothesis(
    unit: str, hypotheses=tuple((h, False) for h in HYPOTHESES)
) -> tuple[str, ...]:
    """Column names over (fault set, locked) hypotheses (default: the fault
    sets of `HYPOTHESES`)."""
    return tuple(f"{hypothesis_name(h)} [{unit}]" for h in hypotheses)


#: Every signal a run logs, by its key in logs.npz (time-major, one row per
#: sample of ``time`` [s]). Wheels 1..4 = front-left, front-right,
#: rear-left, rear-right.
SIGNALS = {
    "pose": Signal(
        ("x [m]", "y [m]", "theta [rad]"), "true pose of the body in the world"
    ),
    "body_velocity": Signal(
        ("u_x [m/s]", "u_y [m/s]", "omega [rad/s]"),
        "true body velocity, in the body frame",
    ),
    "wheel_speeds": Signal(_per_wheel("phi_dot", "rad/s"), "wheel spin speeds"),
    "wheel_angles": Signal(
        _per_wheel("phi", "rad"), "wheel spin angles", runs=("scenario",)
    ),
    "contact_forces": Signal(
        tuple(f"{c}{i} [N]" for i in range(1, 5) for c in ("f_e", "f_n")),
        "floor force on each wheel along its roller axis (f_e) and its "
        "rolling direction (f_n); |F| <= mu_s F_N",
    ),
    "slip_velocities": Signal(
        _per_wheel("s", "m/s"), "contact-point velocity along each roller axis"
    ),
    "wheel_modes": Signal(
        _per_wheel("mode", "-"),
        "0 rolling, +1 / -1 slipping along +e_i / -e_i",
    ),
    "applied_torque": Signal(
        _per_wheel("tau", "N m"),
        "torque the motors apply (after a fault, the current loop and the "
        "motor's speed-dependent limit)",
    ),
    "torque_command": Signal(
        _per_wheel("tau_cmd", "N m"),
        "the controller's torque command, before any fault",
        runs=("scenario",),
    ),
    "safety": Signal(
        ("active [0/1]", "h_min [m]"),
        "the safety filter (docs/safety_filter.md): 1 when it changed the "
        "command, and the least stopping-distance barrier value (NaN "
        "without the filter)",
        runs=("scenario",),
    ),
    "fault_state": Signal(
        _per_wheel("faulty", "0/1"),
        "the diagnosis: 1 for each wheel the oracle holds unusable (lost or "
        "locked) or the hypothesis bank has isolated (a partial fault "
        "included; the controller keeps using a wheel the bank estimates "
        "usable)",
        runs=("scenario",),
    ),
    "log_likelihoods": Signal(
        _per_hypothesis("-", BANK_HYPOTHESES),
        "the hypothesis bank's windowed log-likelihood per hypothesis (each "
        "fault set with its effectiveness free, then each faulty set locked)",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "conclusion_log_likelihoods": Signal(
        _per_hypothesis("-"),
        "what the bank's decisions compare: per fault set, the best windowed "
        "log-likelihood of the hypotheses that conclude it (-inf when none "
        "does)",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "ambiguity": Signal(
        _per_hypothesis("0/1"),
        "1 for each fault set that the bank concludes within its ambiguity "
        "margin of the best conclusion",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "outcome": Signal(
        ("outcome [-]",),
        "the bank's outcome: 0 pending, 1 healthy, 2 isolated, 3 inconclusive "
        "(systems.model.faults.OUTCOMES)",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "detected": Signal(
        ("detected [0/1]",),
        "1 once a faulty conclusion has led no fault by the bank's decision "
        "margin (cleared when an excitation answers no fault)",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "locked_confidence": Signal(
        ("P(locked) [-]",),
        "the bank's probability that the isolated set is locked rather than "
        "lost or weakened (NaN before an isolation)",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "excitation": Signal(
        tuple(f"{name} [{unit}]" for name, unit in _PLAN_UNITS),
        "the diagnostic excitation planner's current plan "
        "(systems.control.excitation.PLAN; docs/active_diagnosis.md): "
        "active while it runs, its fields kept between excitations; not "
        "logged with excitation.enabled false",
        runs=("scenario",),
        only="diagnosis: bank",
    ),
    "camera_pose": Signal(
        ("x [m]", "y [m]", "theta [rad]"),
        "the marker estimator's pose of the latest image (held between images)",
        runs=("scenario",),
        only="camera.enabled",
    ),
    "camera_valid": Signal(
        ("valid [0/1]",),
        "1 when the latest image gave a pose (not dropped, occluded or lost)",
        runs=("scenario",),
        only="camera.enabled",
    ),
    "camera_timestamp": Signal(
        ("t_image [s]",),
        "time of the latest image (-inf before the first)",
        runs=("scenario",),
        only="camera.enabled",
    ),
    "power": Signal(
        ("actuator [W]", "damping [W]", "contact [W]"),
        "actuator power sum tau_i phi_dot_i, axle damping power and contact "
        "(slip) power; their integral is the kinetic energy change",
        runs=("plant",),
    ),
}

#: The records (``record_<name>`` in logs.npz): (unit, runs, what it is).
RECORDS = {
    "mode_switches": ("count", ("scenario", "plant"), "roll/slip switches"),
    "wall_time_s": ("s", ("scenario", "plant"), "wall-clock time of the run"),
    "interrupted": (
        "bool",
        ("scenario", "plant"),
        "Ctrl-C stopped the run early; the logs end at the time reached",
    ),
    "ended": (
        "str",
        ("scenario",),
        'why the run ended: "duration", "at_rest" (stop_at_rest_s), "stalled" '
        '(stop_at_stall_s) or "interrupted"',
    ),
    "fault_strike": (
        "s, m, m",
        ("scenario",),
        "(3,): time, x and y where the faults struck (inf, NaN, NaN if they did not)",
    ),
    "camera_frame_times_s": (
        "s",
        ("scenario",),
        "(frames, 3): render, detect and estimate time of each camera frame "
        "(camera.enabled)",
    ),
    "work": (
        "J",
        ("plant",),
        "(3,): actuator, damping and contact work (the integral of power)",
    ),
    "initial_kinetic_energy": ("J", ("plant",), "kinetic energy at the start"),
    "final_kinetic_energy": ("J", ("plant",), "kinetic energy at the end"),
    "integrator_steps": (
        "count",
        ("scenario", "plant"),
        "integrator steps taken (witness isolation passes included)",
    ),
}


@dataclasses.dataclass
class Logs:
    """Sample times (n,), signals {name: (n, width)} and records {name:
    number or array}."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    records: dict = dataclasses.field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def save(self, path):
        """Writes `path` (.npz, compressed) all or nothing."""
        arrays = {"time": self.time, **self.signals}
        arrays.update({_RECORD + k: np.asarray(v) for k, v in self.records.items()})
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **arrays)

    @classmethod
    def load(cls, path) -> "Logs":
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        records = {
            k[len(_RECORD) :]: _scalar(arrays.pop(k))
            for k in list(arrays)
            if k.startswith(_RECORD)
        }
        return cls(arrays.pop("time"), arrays, records)


class LoggedRun:
    """What every simulated run offers over its `logs` (a `Logs` attribute):
    the sample times and the signals by name."""

    logs: Logs

    @property
    def time(self) -> np.ndarray:
        return self.logs.time

    def __getitem__(self, name) -> np.ndarray:
        return self.logs[name]


def _scalar(value: np.ndarray):
    """0-d arrays back to Python numbers."""
    return value.item() if value.ndim == 0 else value


def run_status(logs: Logs) -> dict:
    """{"interrupted": whether Ctrl-C stopped the run before its end (then
    ``sim_time_s`` is the time it reached)}."""
    return {"interrupted": bool(logs.records.get("interrupted", False))}
