"""Is the estimator's model consistent with the sensors? Its innovations say (no ROS).

The update at state k gives ε_k = ν_kᵀ S_k⁻¹ ν_k, the normalised innovation squared (NIS),
χ² with d_k degrees of freedom (the sample's dimension) when the filter's model and noise
levels are right: E[ε_k] = d_k. A model error (K, inertias, an actuation gain) makes the
predictions miss by more than P says, and the mean NIS per dimension,
ρ = Σ λ ε_k / Σ λ d_k (exponential weights λ over ``estimator.nis_window_s``), rises above
1 — planar circle, σ_q 1e-4 rad, σ_v 1e-2 rad/s: 0.998 on the exact model, 31 with the
plant's K and link mass +20 % (docs/estimation.md).

:class:`InnovationMonitor` keeps ρ and uses it twice:

* **covariance matching** (Mehra's adaptive filter): the process noise Q is scaled by a
  factor 1 ≤ s ≤ ``estimator.adaptive_q`` whose logarithm integrates, with time constant
  ``estimator.adapt_s``, log(ρ / (1 + margin)) above the band [1, 1 + margin] and log ρ
  below it (a Q too large makes ρ < 1: s comes back down) — with a model error the filter
  trusts its model less and follows the sensors (q̂ 10× closer to the plant with K and
  mass +20 %), so the states that the identification fits are the plant's, not the wrong
  model's; on a consistent model s stays 1 (bit for bit the fixed-Q filter). Off by
  default (``estimator.adaptive_q`` = 1): a state transient (a wrong initial estimate)
  raises s as much as a model error, and the estimate is noisier until it decays;
* **the identification's evidence** (:meth:`consistent`): while ρ ≤ 1 + ``estimator.nis_margin``
  and s ≤ 1 + margin the sensors show no model error beyond their noise, and the
  identification applies no estimate (:func:`~soft_arm_control.core.estimation.couple`):
  fitted to the estimate, which follows the model it is fitting, a candidate can then
  only move the model by what the noise suggests.
"""
from __future__ import annotations

import math

from soft_arm_sim.config.params import Param

INNOVATION_PARAMS = [
    Param('estimator.nis_window_s', 0.2, 'averaging time of the normalised innovation '
          'squared (exponential weights), s', lo=1e-3, hi=1e4),
    Param('estimator.nis_margin', 0.1, 'the model is consistent with the sensors while the '
          'mean NIS per dimension is at most 1 + this (the identification then applies no '
          'estimate; above it the process noise is raised)', lo=0.0, hi=1e3),
    Param('estimator.adaptive_q', 1.0, 'largest factor on the process noise when the '
          'innovations exceed their covariance (1: a fixed Q, the default: a state '
          'transient raises it too; docs/estimation.md)', lo=1.0, hi=1e12),
    Param('estimator.adapt_s', 1.0, 'time constant of the process-noise factor, s',
          lo=1e-3, hi=1e4),
]


class InnovationMonitor:
    """ρ (the mean NIS per dimension) and the process-noise factor s, per update.

    ``p``: the resolved ``estimator.*`` parameters; ``period``: the control period, s."""

    def __init__(self, p: dict, period: float):
        self.lam = math.exp(-period / p['estimator.nis_window_s'])
        self.margin = p['estimator.nis_margin']
        self.log_max = math.log(p['estimator.adaptive_q'])
        self.gain = period / p['estimator.adapt_s']
        self.reset()

    def reset(self) -> None:
        """Back to a consistent filter, s = 1."""
        self.num, self.den = 0.0, 0.0          # Σ λ ε, Σ λ d
        self.log_s = 0.0
        self.scale = 1.0

    @property
    def ratio(self) -> float:
        """ρ, the weighted mean NIS per dimension (1 before any sample)."""
        return self.num / self.den if self.den > 0.0 else 1.0

    def add(self, nis: float, dim: int) -> None:
        """The NIS of one state's update (``dim`` its dimension; 0: no sample) and one
        period of the process-noise factor."""
        lam = self.lam
        self.num = lam * self.num + nis
        self.den = lam * self.den + dim
        if self.log_max > 0.0 and self.den > 0.0:
            rho = max(self.ratio, 1e-12)
            drive = math.log(rho / (1.0 + self.margin)) if rho > 1.0 + self.margin else \
                min(math.log(rho), 0.0)                   # dead band [1, 1 + margin]
            if drive:
                self.log_s = min(max(self.log_s + self.gain * drive, 0.0), self.log_max)
                self.scale = math.exp(self.log_s)

    def consistent(self) -> bool:
        """True while the innovations show no model error beyond the sensors' noise."""
        return self.ratio <= 1.0 + self.margin and self.scale <= 1.0 + self.margin

    def values(self) -> dict:
        """For /diagnostics: ρ, s, consistent (0/1)."""
        return {'nis_ratio': self.ratio, 'q_scale': self.scale,
                'consistent': float(self.consistent())}
