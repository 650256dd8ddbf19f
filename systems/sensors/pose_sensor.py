"""The pose measurement of the diagnosis: a noisy, sampled pose sensor."""

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from systems.model.validation import check_fields


@dataclasses.dataclass
class PoseNoiseConfig:
    """Pose measurement: sampled at `rate_hz` with Gaussian noise."""

    rate_hz: float = 30.0
    position_sigma_m: float = 0.002
    heading_sigma_rad: float = math.radians(0.3)
    seed: int = 0

    def validate(self) -> "PoseNoiseConfig":
        check_fields(self, "noise.", ("rate_hz",))
        check_fields(
            self,
            "noise.",
            ("position_sigma_m", "heading_sigma_rad"),
            ">= 0",
            lambda v: v >= 0,
        )
        return self


class NoisyPoseSensor(LeafSystem):
    """Samples the true pose at a fixed rate and adds Gaussian noise
    (deterministic: the noise of sample k comes from the seed and k).

    .. pydrake_system::

        name: NoisyPoseSensor
        input_ports:
        - true_pose
        output_ports:
        - measured_pose
    """

    def __init__(self, config: PoseNoiseConfig | None = None):
        super().__init__()
        self._config = (config or PoseNoiseConfig()).validate()
        c = self._config
        self._sigma = np.array(
            [c.position_sigma_m, c.position_sigma_m, c.heading_sigma_rad]
        )
        self._in = self.DeclareVectorInputPort("true_pose", 3)
        # measured pose (3) and the sample counter
        self._state = self.DeclareDiscreteState(4)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / c.rate_hz, 0.0, self._sample)
        self.DeclareInitializationDiscreteUpdateEvent(self._sample)
        self.DeclareVectorOutputPort(
            "measured_pose",
            3,
            lambda ctx, out: out.SetFromVector(
                ctx.get_discrete_state(self._state).value()[:3]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    @property
    def period_s(self) -> float:
        return 1.0 / self._config.rate_hz

    def _sample(self, context, discrete_state):
        k = int(context.get_discrete_state(self._state).value()[3])
        noise = (
            np.random.default_rng([self._config.seed, k]).standard_normal(3)
            * self._sigma
        )
        measured = self._in.Eval(context) + noise
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([measured, [k + 1]])
        )


class PoseLinkDelay(LeafSystem):
    """A sampled pose as a receiver sees it after a link of constant
    `latency_s`: each sample of a sensor of period `period_s` (taken at
    k period_s) is released at k period_s + latency_s, stamped with its
    release time, as `systems.bridge.converters.PoseReceiver` stamps a pose
    with its receipt time (so a consumer that takes the stamp as the
    measurement's time sees it `latency_s` late). 0 < latency_s < period_s.

    .. pydrake_system::

        name: PoseLinkDelay
        input_ports:
        - measured_pose
        output_ports:
        - pose
        - valid
        - timestamp

    ``pose`` (the newest released sample; `initial_pose` before the
    first), ``valid`` (1 once a sample was released), ``timestamp`` (its
    release time [s]; -inf before)."""

    def __init__(self, period_s: float, latency_s: float, initial_pose=(0, 0, 0)):
        super().__init__()
        if not (math.isfinite(latency_s) and 0.0 < latency_s < period_s):
            raise ValueError(
                f"PoseLinkDelay.latency_s = {latency_s!r} is invalid: must be in "
                f"(0, {period_s:g}) s (less than one sample period)"
            )
        self.period_s, self.latency_s = period_s, latency_s
        self._in = self.DeclareVectorInputPort("measured_pose", 3)
        # pose (3), valid, timestamp
        initial = np.concatenate([np.asarray(initial_pose, float), [0.0, -np.inf]])
        self._state = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, latency_s, self._release)
        for name, part in (("pose", slice(0, 3)), ("valid", slice(3, 4))):
            self.DeclareVectorOutputPort(
                name,
                part.stop - part.start,
                lambda ctx, out, part=part: out.SetFromVector(
                    ctx.get_discrete_state(self._state).value()[part]
                ),
                prerequisites_of_calc={self.xd_ticket()},
            )
        self.DeclareVectorOutputPort(
            "timestamp",
            1,
            lambda ctx, out: out.SetAtIndex(
                0, ctx.get_discrete_state(self._state).value()[4]
            ),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def _release(self, context, discrete_state):
        x = np.concatenate([self._in.Eval(context), [1.0, context.get_time()]])
        discrete_state.get_mutable_vector(self._state).SetFromVector(x)
