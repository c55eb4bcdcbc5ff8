"""Which σ the plant held over a control period, from the ``effort`` of the state that ends it.

Identification (:mod:`~soft_arm_control.core.adaptation`) pairs each period [t₀, t₁] with
the σ held over it. In lockstep and offline that is the σ answered to the state at t₀; in
real time a σ that misses its period leaves the previous one held (the simulator integrates
each period under one σ, :class:`~soft_arm_sim.plant.sim_loop.SimLoop`). The simulator
publishes, as the ``effort`` of the state at t₁, the torque it was commanded over the period
through the synergy, τ = S σ (eq. (20), S without the plant's hidden actuation error): the
σ held is the recent σ whose S σ equals it. No match (a watchdog zero, a hand σ, a reset, a
plant with another S): no sample — counted, never guessed.
"""
from __future__ import annotations

from collections import deque

import numpy as np

EXACT = 1e-9        # relative |effort − S σ|∞ of the σ held (same S, same arithmetic)
NEAR = 1e-2         # state-dependent S (J(q)ᵀ at the state the σ arrived in): nearest within this


class AppliedSigma:
    """The last ``depth`` σ commanded, each with S σ; :meth:`held` finds the one held.

    Parameters
    ----------
    depth : int
        How many σ back a period's σ may be (a σ late by more is not paired).
    state_dependent : bool
        The synergy is S(q) (``identity``): S σ is recomputed by the simulator at the state
        the σ arrived in, so the nearest within :data:`NEAR` is taken; otherwise only an
        exact match pairs.
    """

    def __init__(self, depth: int = 32, state_dependent: bool = False):
        self.recent: deque = deque(maxlen=depth)      # (σ, S σ), newest last
        self.near = state_dependent                   # S(q): the nearest, else exact only
        self.count = {'paired': 0, 'paired_late': 0, 'unpaired': 0}

    def push(self, sigma: np.ndarray, tau: np.ndarray) -> None:
        """σ just commanded (k,) and its S σ (n,), N·m."""
        self.recent.append((sigma, tau))

    def latest(self) -> np.ndarray | None:
        return self.recent[-1][0] if self.recent else None

    def held(self, effort: np.ndarray) -> np.ndarray | None:
        """The σ whose S σ is ``effort`` (n, N·m): exactly (newest first), else — for a
        state-dependent S only — the nearest within :data:`NEAR` (relative, ∞-norm); None
        if none is."""
        if not self.recent or effort.shape != self.recent[-1][1].shape:
            self.count['unpaired'] += 1
            return None
        raw = effort.tobytes()
        for age, (sigma, tau) in enumerate(reversed(self.recent)):    # bit for bit: fast
            if tau.tobytes() == raw:
                self.count['paired_late' if age else 'paired'] += 1
                return sigma
        if not self.near:
            self.count['unpaired'] += 1
            return None
        scale = max(float(np.max(np.abs(effort))), 1e-300)
        best, best_r = None, NEAR
        for age, (sigma, tau) in enumerate(reversed(self.recent)):
            r = float(np.max(np.abs(effort - tau))) / scale
            if r <= EXACT:
                self.count['paired_late' if age else 'paired'] += 1
                return sigma
            if r < best_r:
                best, best_r, best_age = sigma, r, age
        if best is None:
            self.count['unpaired'] += 1
            return None
        self.count['paired_late' if best_age else 'paired'] += 1
        return best
