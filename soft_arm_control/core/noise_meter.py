"""The measured velocities' noise, from the data alone (no ROS).

The held-out validation of :mod:`~soft_arm_control.core.gate` scores candidates on short
windows (``adaptation.validation_window_s``, 10 ms). Under sensor noise their momentum ends
carry B ε / T of noise (ε the velocity noise, T the window), and in closed loop that
noise is correlated with the σ held inside the window (the law reads it): the score is
then biased by far more than the model error it is meant to resolve (docs/robustness.md,
"Under sensor noise"). :class:`VelocityNoise` tells the identification when to validate
on long windows instead (``adaptation.noisy_validation_window_s``).

Estimate: the second difference of the measured velocity, e_k = q̇_k − 2 q̇_{k−1} + q̇_{k−2},
is 6 σ_v² of white noise in variance and Δ² q⃛ of signal (10⁻⁶ · q⃛: nothing on an arm
moving at its speeds); σ̂_v² = median over the last ``states`` states of mean_j e_j² / 6
(the median: a step of σ, whose jump in q̈ shows in one e_k, does not count); 0 before
``least`` differences (the start from rest jumps in q̈ at every one of its first states:
the start-up is validated as without noise).
"""
from __future__ import annotations

import numpy as np


class VelocityNoise:
    """σ̂_v (rad/s) of an n-joint measured velocity, over the last ``states`` states
    (at least ``least``)."""

    def __init__(self, states: int = 200, least: int = 20):
        self._ms = np.zeros(states)               # mean_j e_j² of each recent state
        self._least = least
        self._count = 0
        self._v1 = self._v2 = None

    def push(self, v: np.ndarray, restart: bool = False) -> None:
        """The measured q̇ (rad/s) of the next state; ``restart``: it does not follow the
        last one (a gap: no difference spans it; the estimate so far is kept)."""
        if restart:
            self._v1 = self._v2 = None
        if self._v2 is not None:
            e = v - 2.0 * self._v1 + self._v2
            self._ms[self._count % self._ms.size] = float(e @ e) / e.size
            self._count += 1
        self._v2, self._v1 = self._v1, v

    def sigma(self) -> float:
        """σ̂_v, rad/s (0 before ``least`` differences)."""
        k = min(self._count, self._ms.size)
        return float(np.sqrt(np.median(self._ms[:k]) / 6.0)) if k >= self._least else 0.0
