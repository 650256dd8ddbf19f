"""The fault vocabulary shared by the plant, the control and the diagnosis.

Public APIs number wheels 1..4 (1 front-left, 2 front-right, 3 rear-left,
4 rear-right), as the thesis and the scenario files do; a 0/1 mask over the
wheels is indexed 0..3 in that order.
"""

import dataclasses
import itertools
import math

import numpy as np

#: The hypotheses: tuples of faulty wheel numbers (1-based).
HYPOTHESES = (
    ((),)
    + tuple((w,) for w in range(1, 5))
    + tuple(itertools.combinations(range(1, 5), 2))
)


#: The outcomes of a diagnosis, as the isolators' ``outcome`` port codes
#: them: still running; no fault; a fault set isolated; or inconclusive,
#: with the candidate sets left (never to be read as healthy).
PENDING, HEALTHY, ISOLATED, INCONCLUSIVE = 0, 1, 2, 3
OUTCOMES = {
    PENDING: "pending",
    HEALTHY: "healthy",
    ISOLATED: "isolated",
    INCONCLUSIVE: "inconclusive",
}


def fault_mask(wheels) -> np.ndarray:
    """0/1 vector over wheels 1..4 from a list of wheel numbers (1-based)."""
    mask = np.zeros(4)
    for w in wheels:
        if int(w) != w or not 1 <= w <= 4:
            raise ValueError(f"faulty wheel numbers must be in 1..4; got {w}")
        mask[int(w) - 1] = 1.0
    return mask


#: Fault kinds of a wheel actuator:
#: - "loss": the wheel receives no torque and rolls freely (the thesis's fault);
#: - "partial": the wheel delivers `effectiveness` times the commanded torque;
#: - "locked": the rotor is stuck: the wheel cannot turn and slides on the
#:   floor when forced (the plant holds it with a constraint of its own).
LOSS, PARTIAL, LOCKED = "loss", "partial", "locked"
FAULT_KINDS = (LOSS, PARTIAL, LOCKED)


@dataclasses.dataclass(frozen=True)
class WheelFault:
    """One faulty wheel: its number (1..4), kind and, for "partial", the
    effectiveness e in (0, 1)."""

    wheel: int
    kind: str = LOSS
    effectiveness: float = 0.0

    def __post_init__(self):
        fault_mask([self.wheel])  # checks the wheel number
        if self.kind not in FAULT_KINDS:
            raise ValueError(
                f"wheel {self.wheel}: fault kind must be one of "
                f"{', '.join(FAULT_KINDS)}; got {self.kind!r}"
            )
        if self.kind == PARTIAL and not 0.0 < self.effectiveness < 1.0:
            raise ValueError(
                f"wheel {self.wheel}: partial fault effectiveness = "
                f"{self.effectiveness!r} is invalid: must be in (0, 1)"
            )

    @property
    def delivered_share(self) -> float:
        """The share of the commanded torque the wheel delivers."""
        return self.effectiveness if self.kind == PARTIAL else 0.0


def as_wheel_faults(faults) -> tuple[WheelFault, ...]:
    """WheelFault tuple from WheelFaults or plain wheel numbers (1..4, each a
    "loss"); a wheel may appear once."""
    out = tuple(f if isinstance(f, WheelFault) else WheelFault(int(f)) for f in faults)
    wheels = [f.wheel for f in out]
    if len(set(wheels)) != len(wheels):
        raise ValueError(f"a wheel may fail only once; got wheels {wheels}")
    return out


def effectiveness_vector(faults) -> np.ndarray:
    """Per wheel (0..3) the share of the commanded torque it delivers: 1
    healthy, e partial, 0 loss or locked."""
    e = np.ones(4)
    for f in as_wheel_faults(faults):
        e[f.wheel - 1] = f.delivered_share
    return e


def locked_mask(faults) -> np.ndarray:
    """0/1 over wheels 0..3: 1 where the rotor is locked."""
    return fault_mask([f.wheel for f in as_wheel_faults(faults) if f.kind == LOCKED])


def unusable_mask(faults) -> np.ndarray:
    """0/1 over wheels 0..3: 1 where the wheel gives no usable torque (loss or
    locked): the "faulty" wheels of the thesis's fault-tolerant control."""
    return fault_mask(
        [f.wheel for f in as_wheel_faults(faults) if f.kind in (LOSS, LOCKED)]
    )


def goal_progress(start, goal, x: float, y: float) -> float:
    """The share of its start-to-goal distance the robot at (x, y) has
    covered: 1 - |p - goal| / |start - goal| (start and goal: (x, y, ...)
    [m]). 0 at the start, 1 at the goal, negative farther from the goal than
    the start was; a detour round an obstacle can lower it again."""
    distance = math.hypot(goal[0] - start[0], goal[1] - start[1])
    return 1.0 - math.hypot(goal[0] - x, goal[1] - y) / distance
