"""The arm's physical limits, applied to what the law sends out (no rclpy).

Two places, both pure:

* the commanded task acceleration (:meth:`Limits.acceleration`): the PD of (22),
  a = ẍ_d + K_d(ẋ_d − ẋ) + K_p e, written as a velocity loop,
  a = ẍ_d + K_d(v_ref − ẋ) with v_ref = ẋ_d + K_d⁻¹K_p e, so that a limit on the tip speed
  is a limit on v_ref (|v_ref| ≤ ``limits.tip_speed_max``: a far target is approached at
  that speed at most, the gains shaping the rest), then |a| ≤ ``limits.tip_accel_max``
  (the vector scaled, its direction kept). Below both limits a is the law's own, so the
  ideal (26) holds unchanged; the held-period law (:mod:`.hold`) passes its discrete
  gains K̃_p, K̃_d.
* σ itself (:meth:`Limits.sigma`): |σ_i| ≤ ``limits.sigma_max`` and |(S σ)_j| ≤
  ``limits.tau_max`` by one common factor (the direction of the synergy force kept;
  clipping components would turn it).

0 disables a limit.
"""
from __future__ import annotations

import math

import numpy as np

from soft_arm_sim.config.params import Param

LIMIT_PARAMS = [
    Param('limits.sigma_max', 0.0, '|σ_i| limit in σ units (N·m or N), by a common factor; '
          '0: no limit', lo=0.0),
    Param('limits.tau_max', 0.0, '|τ_j| = |(S σ)_j| limit per joint, N·m, by a common factor '
          'on σ; 0: no limit', lo=0.0),
    Param('limits.tip_speed_max', 0.0, 'tip speed the feedback may ask for, |ẋ_d + '
          'K_d⁻¹K_p e| ≤ this, m/s; 0: no limit', lo=0.0),
    Param('limits.tip_accel_max', 0.0, 'commanded tip acceleration |ẍ_d + K_d(ẋ_d − ẋ) + '
          'K_p e| ≤ this, m/s²; 0: no limit', lo=0.0),
]


def _scale_to(vec: np.ndarray, limit: float) -> tuple[np.ndarray, bool]:
    """``vec`` scaled to Euclidean norm ``limit`` if longer (limit 0: unchanged)."""
    if limit > 0.0:
        r = math.sqrt(float(vec @ vec))
        if r > limit:
            return vec * (limit / r), True
    return vec, False


class Limits:
    """``limits.*`` of the controller: see the module docstring."""

    def __init__(self, p: dict):
        self.sigma_max, self.tau_max = p['limits.sigma_max'], p['limits.tau_max']
        self.v_max, self.a_max = p['limits.tip_speed_max'], p['limits.tip_accel_max']
        self._ratio = None            # (K_d, K_p, ‖K_d⁻¹K_p‖₂) of the last call

    def acceleration(self, Kp: np.ndarray, Kd: np.ndarray, e: np.ndarray, vd: np.ndarray,
                      xdot: np.ndarray, ad: np.ndarray) -> tuple[np.ndarray, bool]:
        """(a m/s², limited): ẍ_d + K_d(ẋ_d − ẋ) + K_p e for the error e = x_d − x (m), tip
        velocity ẋ and target ẋ_d (m/s), ẍ_d (m/s²); under a limit
        ẍ_d + K_d(sat(ẋ_d + K_d⁻¹K_p e) − ẋ), then |a| ≤ a_max (module docstring)."""
        a = ad + Kd @ (vd - xdot) + Kp @ e
        limited = False
        if self.v_max > 0.0 and not self._slow(vd, Kd, Kp, e):
            v_ref = vd + np.linalg.solve(Kd, Kp @ e)
            v_lim, limited = _scale_to(v_ref, self.v_max)
            if limited:
                a = ad + Kd @ (v_lim - xdot)
        a, hit = _scale_to(a, self.a_max)
        return a, limited or hit

    def _slow(self, vd, Kd, Kp, e) -> bool:
        """Cheap sufficient test |ẋ_d| + |K_d⁻¹K_p e| ≤ v_max without a solve (the
        common case: K_d⁻¹K_p is a multiple of I for the shipped gains)."""
        if self._ratio is None or self._ratio[0] is not Kd or self._ratio[1] is not Kp:
            self._ratio = (Kd, Kp, float(np.linalg.norm(np.linalg.solve(Kd, Kp), 2)))
        return math.sqrt(float(vd @ vd)) + self._ratio[2] * math.sqrt(float(e @ e)) <= self.v_max

    def sigma(self, sigma: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, bool]:
        """(σ, saturated): σ scaled by one factor so that |σ_i| ≤ σ_max and |(Sσ)_j| ≤ τ_max."""
        f = 1.0
        if self.sigma_max > 0.0:
            peak = float(np.max(np.abs(sigma)))
            if peak > self.sigma_max:
                f = self.sigma_max / peak
        if self.tau_max > 0.0:
            peak = float(np.max(np.abs(S @ sigma)))
            if peak * f > self.tau_max:
                f = self.tau_max / peak
        return (sigma * f, True) if f < 1.0 else (sigma, False)
