"""σ that comes late, on purpose (plant-side fault injection, no rclpy).

``actuation.late_fraction`` (:data:`~soft_arm_sim.arm.synergies.ACTUATION_PARAMS`) of the
control periods, drawn from ``actuation.late_seed`` and
the state index k only (the same offline, in lockstep and in real time), the σ answering
state k is taken to arrive after the period's deadline: the plant holds the previous σ over
period k (as a real actuator does when its command is late) and applies σ_k from the next
period on, unless the next σ arrives in time. The state k + 1 then reports, as always, the
τ actually held (``effort``), so the controller's identification pairs the period with what
was held. This is what the real-time simulator does with a σ that is really late; the
injection makes it reproducible (issue "Real-time headroom": late σ handled by design).
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.arm.synergies import ACTUATION_PARAMS
from soft_arm_sim.config.params import resolve

class LateSigma:
    """Which periods' σ come late: :meth:`late` (k) is a pure function of (seed, k)."""

    def __init__(self, params: dict | None = None):
        p = resolve(ACTUATION_PARAMS, params)
        self.fraction, self.seed = p['actuation.late_fraction'], p['actuation.late_seed']
        self.count = 0                                # periods held late so far

    def late(self, k: int) -> bool:
        if self.fraction <= 0.0:
            return False
        u = np.random.default_rng([self.seed, k, 0x1A7E]).random()
        return bool(u < self.fraction)


__all__ = ['LateSigma']
