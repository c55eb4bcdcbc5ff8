"""Which σ the simulator applies, and the watchdog (no rclpy).

* A σ (``sigma``, sensor_msgs/JointState, σ in ``effort``, read from its CDR bytes) that
  does not decode, of the wrong length, with non-finite values or whose ``name`` is not
  the synergy names (:func:`~soft_arm_sim.io.topics.sigma_names`) is refused.
* A σ *of a state* (``header.stamp`` > 0, or 0 while state 0 may still be answered:
  :meth:`~soft_arm_sim.plant.loop_stats.LoopStats.answers_state`) comes from a controller
  answering the state of that stamp; a σ *of no state* (stamp 0 once state 0 is past: a
  σ by hand) is applied only while no controller's stream is active (no σ of a state
  after state 0 within ``max(command_timeout_s, 2 periods)``): stray or hostile σ cannot
  override a running controller; with ``controller_only`` (``sigma_source: controller``)
  a σ of no state is never applied, not even before the controller's first.
* Each |σ_i| is clipped to ``sigma_limit`` (counted) so the plant stays integrable whatever
  is published.
* Watchdog (real time): no accepted σ for ``command_timeout_s`` ⇒ σ = 0, once per episode.
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.io import topics
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder

#: Why a σ can be refused or changed (counters on /diagnostics).
SIGMA_REASONS = ('sigma_dropped_malformed', 'sigma_dropped_wrong_length',
                 'sigma_dropped_nonfinite', 'sigma_dropped_names', 'sigma_dropped_unlabelled',
                 'sigma_dropped_other_state', 'sigma_clipped')


class SigmaGate:
    """State of the σ intake: the last σ of a state, the last accepted σ, the watchdog."""

    def __init__(self, k: int, period: float, timeout: float, limit: float,
                 controller_only: bool = False):
        self.k, self.period, self.timeout, self.limit = k, period, timeout, limit
        self.controller_only = controller_only
        self.names = tuple(topics.sigma_names(k))
        self.decoder = JointStateDecoder(topics.SIGMA)
        self.last_of_state: float | None = None     # steady s
        self.last_accepted: float | None = None
        self.watchdog_active = False

    def check(self, raw: bytes, now: float, answers_state) -> tuple:
        """``(σ, stamp, refusal)`` of a ``sigma`` message's bytes at ``now`` (steady s): σ
        (N·m or N), the stamp (ns) of the state it answers or None (of no state:
        ``answers_state(stamp)`` is False), and None or (reason, detail) why it is refused."""
        try:
            names, _, _, stamp, sigma = self.decoder.decode(raw)
        except ValueError as exc:
            return None, None, ('sigma_dropped_malformed', str(exc))
        stamp = stamp if answers_state(stamp) else None
        return sigma, stamp, self._refusal(sigma, names, stamp, now)

    def _refusal(self, sigma: np.ndarray, names: tuple, stamp: int | None, now: float):
        if sigma.size != self.k:
            return ('sigma_dropped_wrong_length',
                    f'σ has {sigma.size} values, expected k = {self.k}')
        if not np.all(np.isfinite(sigma)):
            return ('sigma_dropped_nonfinite', f'σ = {sigma} is not finite')
        if names != self.names:
            return ('sigma_dropped_names', f'σ names {list(names)}, expected {list(self.names)}')
        if stamp is not None:                    # state 0's σ may be by hand: no mark
            self.last_of_state = now if stamp > 0 else self.last_of_state
        elif self.controller_only:
            return ('sigma_dropped_unlabelled', 'σ of no state (stamp 0): this simulator '
                    "applies a controller's σ only (sigma_source: controller)")
        elif self.last_of_state is not None and \
                now - self.last_of_state < max(self.timeout, 2 * self.period):
            return ('sigma_dropped_unlabelled', 'σ of no state while a controller publishes σ')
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
