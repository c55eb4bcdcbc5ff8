"""Which σ the simulator applies, and the watchdog (no rclpy).

* A σ of the wrong length or with non-finite values is refused.
* A σ *labelled* ``sigma@<stamp>`` comes from a controller answering a state; an
  *unlabelled* σ (published by hand) is applied only while no controller's labelled stream
  is active (none within ``max(command_timeout_s, 2 periods)``): stray or hostile σ cannot
  override a running controller; with ``controller_only`` (``sigma_source: controller``) an
  unlabelled σ is never applied, not even before the controller's first.
* Each |σ_i| is clipped to ``sigma_limit`` (counted) so the plant stays integrable whatever
  is published.
* Watchdog (real time): no accepted σ for ``command_timeout_s`` ⇒ σ = 0, once per episode.
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.io import topics

#: Why a σ can be refused or changed (counters on /diagnostics).
SIGMA_REASONS = ('sigma_dropped_wrong_length', 'sigma_dropped_nonfinite',
                 'sigma_dropped_unlabelled', 'sigma_dropped_other_state', 'sigma_clipped')


class SigmaGate:
    """State of the σ intake: the last labelled σ, the last accepted σ, the watchdog."""

    def __init__(self, k: int, period: float, timeout: float, limit: float,
                 controller_only: bool = False):
        self.k, self.period, self.timeout, self.limit = k, period, timeout, limit
        self.controller_only = controller_only
        self.last_labelled: float | None = None     # steady s
        self.last_accepted: float | None = None
        self.watchdog_active = False

    def check(self, sigma: np.ndarray, label: str | None, now: float):
        """None, or (reason, detail) why σ is refused; ``now`` steady s."""
        if sigma.size != self.k:
            return ('sigma_dropped_wrong_length',
                    f'σ has {sigma.size} values, expected k = {self.k}')
        if not np.all(np.isfinite(sigma)):
            return ('sigma_dropped_nonfinite', f'σ = {sigma} is not finite')
        if topics.answered_stamp(label or '') is not None:
            self.last_labelled = now
        elif self.controller_only:
            return ('sigma_dropped_unlabelled', 'unlabelled σ: this simulator applies a '
                    "controller's σ only (sigma_source: controller)")
        elif self.last_labelled is not None and \
                now - self.last_labelled < max(self.timeout, 2 * self.period):
            return ('sigma_dropped_unlabelled', 'unlabelled σ while a controller publishes σ')
        return None

    def accept(self, now: float) -> bool:
        """An accepted σ at ``now``; True if it releases the watchdog."""
        self.last_accepted = now
        released, self.watchdog_active = self.watchdog_active, False
        return released

    def expired(self, now: float) -> bool:
        """True once when the last σ is older than the timeout (σ must go to 0)."""
        if self.timeout <= 0 or self.last_accepted is None or self.watchdog_active:
            return False
        self.watchdog_active = now - self.last_accepted > self.timeout
        return self.watchdog_active

    def clip(self, sigma: np.ndarray) -> tuple[np.ndarray, bool]:
        """(σ with each |σ_i| ≤ limit, whether it was clipped); limit 0: no clipping."""
        if self.limit > 0 and np.max(np.abs(sigma)) > self.limit:
            return np.clip(sigma, -self.limit, self.limit), True
        return sigma, False
