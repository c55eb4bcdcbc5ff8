"""The safety supervisor: watches the closed loop and degrades the controller in steps.

Safe before exact. A bad target, a bad estimate of the identification, a bad measurement or
a late period must never drive the arm away. Each state, after the law's command
(:meth:`Supervisor.check`), the supervisor compares the loop with what the law promises:

* ``tracking`` — the task error e = x_c − x (x_c the clamped target) against the ideal (26)
  ë + K_d ė + K_p e = 0 propagated exactly (Φ = exp(A Δ) per period) from the error at the
  last reset (the first state, a target step, a level change, and every state where the
  law does not promise (26): a limited command, or singularity damping): further apart
  than ``supervisor.error_margin_m`` for ``supervisor.error_time_s``, that deviation grown
  by ``supervisor.error_growth`` over that time and the error |e| itself larger than at
  its start (a
  runaway; a wrong model that the identification is correcting, or the paper's law off by
  a bounded error, is no runaway: there |e| approaches a bounded offset while the ideal
  decays away from it);
* ``saturation`` — σ at its limit (``limits.*``) for ``supervisor.saturated_time_s``;
* ``identification`` — the identification reports an alarm (its ``health()``: the model in
  force explains new data far worse than the nominal one) while the loop is off (26) by
  more than the margin (an alarm that does not hurt the tracking changes nothing);
* ``late`` — real time: the controller is behind (states came faster than it answers:
  it skips the older ones queued and answers the newest) at more than
  ``supervisor.late_fraction`` of the states, averaged over
  ``supervisor.late_time_s``: a law fed stale states, and a damping fed stale velocities,
  can drive the arm away; at once to ``hold`` without its damping (below);
* ``bounds`` — a joint beyond ``supervisor.bounds_fraction`` of the simulator's divergence
  bounds (``sim.max_abs_q``, ``sim.max_abs_v``) or faster than
  ``supervisor.max_joint_speed_rad_s``, or a non-finite σ: at once to the last level.

The levels, each entered once at most per episode and counted:

0. ``normal``;
1. ``frozen`` — the identification keeps its estimate in force and applies no new one;
2. ``nominal`` — the nominal model back in force (the paper's law);
3. ``hold`` — the law is set aside: σ holds the last safe pose q_s (the last state with no
   condition) statically and damps every motion the synergies can reach,
   σ = σ_s − c d̄ S⁺ q̇ with S σ_s the least-squares fit of the model's K q_s + G(q_s),
   S⁺ = (SᵀS)⁻¹Sᵀ at q_s, d̄ the model's mean joint damping, c =
   ``supervisor.hold_damping``. A constant torque and damping on an elastic arm are passive
   (the energy ½q̇ᵀBq̇ + ½qᵀKq + U_g − qᵀSσ_s only decreases): this cannot diverge, whatever
   the model's error. Once the tip moved slower than ``supervisor.calm_speed_m_s`` for
   ``supervisor.recover_s``, the supervisor returns to ``nominal`` and the targets apply
   again (at most ``supervisor.max_recoveries`` times; then the hold stays). Entered for
   ``late``, the hold is static (c = 0: σ = σ_s), which no delay can destabilise.

Without identification, levels 1 and 2 are skipped. Pure: no rclpy.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from soft_arm_sim.config.params import Param

LEVELS = ('normal', 'frozen', 'nominal', 'hold')
CONDITIONS = ('tracking', 'saturation', 'identification', 'late', 'bounds')

SUPERVISOR_PARAMS = [
    Param('supervisor.enabled', True, 'watch the loop and degrade in steps (frozen '
          'identification, nominal model, hold); false: the law alone'),
    Param('supervisor.error_margin_m', 0.05, 'tracking: |e − e_ideal(26)| above this, m',
          lo=1e-6, hi=10.0),
    Param('supervisor.error_time_s', 0.5, 'tracking: ... for this long, s', lo=0.0, hi=60.0),
    Param('supervisor.error_growth', 1.5, 'tracking: ... and grown by this factor over that '
          'time while |e| grew (a bounded or settling error is no runaway)', lo=1.0, hi=1e6),
    Param('supervisor.saturated_time_s', 0.5, 'saturation: σ limited for this long, s',
          lo=0.0, hi=60.0),
    Param('supervisor.bounds_fraction', 0.8, 'bounds: a joint beyond this fraction of '
          'sim.max_abs_q or sim.max_abs_v', lo=0.01, hi=1.0),
    Param('supervisor.max_joint_speed_rad_s', 20.0, 'bounds: ... or faster than this, rad/s '
          '(the shipped runs stay below 0.5)', lo=1e-3, hi=1e6),
    Param('supervisor.recover_s', 2.0, 'hold: back to nominal after the tip was calm this '
          'long, s', lo=0.0, hi=3600.0),
    Param('supervisor.calm_speed_m_s', 0.01, 'hold: the tip is calm below this speed, m/s',
          lo=0.0, hi=100.0),
    Param('supervisor.max_recoveries', 3, 'hold: returns to nominal at most this many times',
          lo=0, hi=1000000),
    Param('supervisor.late_fraction', 0.5, 'late: the controller behind (older states '
          'skipped to answer the newest, real time) at more than this fraction of the '
          'states ...', lo=0.0, hi=1.0),
    Param('supervisor.late_time_s', 0.5, 'late: ... averaged over this time, s', lo=1e-3,
          hi=60.0),
    Param('supervisor.hold_damping', 10.0, 'hold: damping c of the synergy directions, '
          'relative to the model\'s mean joint damping', lo=0.0, hi=1e6),
]


class Supervisor:
    """See the module docstring. ``p``: the controller's parameters (resolved), ``Kp``,
    ``Kd`` the task gains (m×m), ``identifies``: whether levels 1 and 2 mean anything."""

    def __init__(self, p: dict, Kp: np.ndarray, Kd: np.ndarray, identifies: bool):
        self.enabled = p['supervisor.enabled']
        self.calm_speed, self.max_recoveries = p['supervisor.calm_speed_m_s'], \
            p['supervisor.max_recoveries']
        self.hold_damping = p['supervisor.hold_damping']
        self.margin, self.err_time = p['supervisor.error_margin_m'], p['supervisor.error_time_s']
        self.growth = p['supervisor.error_growth']
        self.sat_time, self.recover = p['supervisor.saturated_time_s'], p['supervisor.recover_s']
        self.late_fraction = p['supervisor.late_fraction']
        self.late_rate = (1.0 / p['sim.publish_rate_hz']) / p['supervisor.late_time_s']
        self.late_mean = 0.0                         # moving mean of the late flags
        f = p['supervisor.bounds_fraction']
        self.max_q = f * p['sim.max_abs_q']
        self.max_v = min(f * p['sim.max_abs_v'], p['supervisor.max_joint_speed_rad_s'])
        self.period = 1.0 / p['sim.publish_rate_hz']
        self.identifies = identifies
        self.set_gains(Kp, Kd)
        self.level, self.reason = 0, ''
        self.entered = {name: 0 for name in LEVELS[1:]}
        self.triggered = {c: 0 for c in CONDITIONS}
        self.recoveries = 0
        self.safe_x: np.ndarray | None = None        # the last tip with no condition
        self.safe_q: np.ndarray | None = None        # ... and the joint angles there
        self.hold_x: np.ndarray | None = None        # level 3: the tip held
        self._hold = None                            # level 3: (σ_s, c d̄ S⁺)
        self._z = None                               # the ideal (e, ė) of (26)
        self._since = {'tracking': None, 'saturation': None}
        self._calm_since: float | None = None
        self.max_deviation = 0.0                     # max |e − e_ideal| seen, m

    def set_gains(self, Kp: np.ndarray, Kd: np.ndarray) -> None:
        """The ideal's exact transition over one period for these gains (a reset follows)."""
        m = len(Kp)
        A = np.block([[np.zeros((m, m)), np.eye(m)], [-Kp, -Kd]])
        self._Phi = expm(A * self.period)
        self._z = None

    def reset(self) -> None:
        """Start the ideal (26) again from the next state's error (a target step, ...)."""
        self._z = None
        self._since = {'tracking': None, 'saturation': None}

    def hold(self, arm, synergy, q: np.ndarray) -> None:
        """Prepare the hold of the pose ``q`` (rad) with the model ``arm`` and its synergy."""
        S = synergy.matrix(arm.jacobian(q))
        static = arm.K @ q + arm.gravity(q)
        sigma_s = np.linalg.lstsq(S, static, rcond=None)[0]
        d = float(np.mean(np.diag(arm.D)))
        self._hold = (sigma_s, self.hold_damping * d * np.linalg.pinv(S))

    def hold_sigma(self, v: np.ndarray) -> np.ndarray:
        """Level 3: σ = σ_s − c d̄ S⁺ q̇ for the joint velocities ``v`` (rad/s) (σ = 0, the
        arm's own passive rest, if :meth:`hold` was not prepared)."""
        if self._hold is None:
            return np.zeros(len(self.hold_x)) if self.hold_x is not None else np.zeros(0)
        sigma_s, damp = self._hold
        return sigma_s if self.reason == 'late' else sigma_s - damp @ v

    def check(self, t: float, q: np.ndarray, v: np.ndarray, cmd, alarm: bool = False,
              correcting: bool = False, late: bool = False) -> int | None:
        """One state (t s, q rad, q̇ rad/s) and the law's command for it (``alarm``: the
        identification's; ``correcting``: it applied a validated estimate since the last
        state, so a deviation growing meanwhile is the model error it is removing, not a
        runaway: the tracking window starts again; ``late``: the controller skipped older
        states to answer this one, real time). Returns the level entered now (None:
        unchanged); the caller applies it (:class:`~soft_arm_control.core.control_loop.ControllerLoop`)."""
        if correcting:
            self._since['tracking'] = None
        if not self.enabled:
            return None
        e = cmd.x_target - cmd.x
        if self._z is None or cmd.limited or cmd.damping > 0.0:   # (26) not promised there
            self._z = np.concatenate([e, cmd.v_target - cmd.xdot])
            dev = 0.0
        else:
            self._z = self._Phi @ self._z
            d = e - self._z[:len(e)]
            dev = math.sqrt(float(d @ d))
            if dev > self.max_deviation:
                self.max_deviation = dev
        if not cmd.finite or np.abs(q).max() > self.max_q or np.abs(v).max() > self.max_v:
            return self._go(3, 'bounds', cmd.x, q) if self.level < 3 else None
        self.late_mean += (float(late) - self.late_mean) * self.late_rate
        if self.late_mean > self.late_fraction and self.level < 3:
            self.late_mean = 0.0
            return self._go(3, 'late', cmd.x, q)
        found = self._growing(dev, float(np.linalg.norm(e)), t) or \
            self._timed('saturation', cmd.saturated, t, self.sat_time) or \
            ('identification' if alarm and dev > self.margin and self.level == 0 else None)
        if self.level == 3:
            calm = math.sqrt(float(cmd.xdot @ cmd.xdot)) <= self.calm_speed
            if not calm or self.recoveries >= self.max_recoveries:
                self._calm_since = None
            elif self._calm_since is None:
                self._calm_since = t
            elif t - self._calm_since >= self.recover:
                self.level, self.reason, self.hold_x = 2, 'recovered', None
                self.recoveries += 1
                self.reset()
                return 2
            return None
        if found is None and dev <= self.margin and not cmd.saturated:
            self.safe_x, self.safe_q = cmd.x.copy(), q.copy()
        if found is not None:
            nxt = self.level + 1 if self.identifies else 3
            return self._go(min(nxt, 3), found, cmd.x, q)
        return None

    def _growing(self, dev: float, err: float, t: float) -> str | None:
        """'tracking' once the deviation ``dev`` (m) from (26) has stayed above the margin
        for ``error_time_s``, grown by ``error_growth`` over that window and the error
        ``err`` = |e| (m) larger than at its start (a loop running away); a large but steady or
        shrinking deviation, or one that grows only because the ideal decays while |e|
        settles on a bounded offset — a wrong model being identified, the paper's law off
        by a bounded error — starts the next window instead."""
        since = self._since['tracking']
        if dev <= self.margin:
            self._since['tracking'] = None
        elif since is None:
            self._since['tracking'] = (t, dev, err)
        elif t - since[0] >= self.err_time:
            if dev >= self.growth * since[1] and err > since[2]:
                return 'tracking'
            self._since['tracking'] = (t, dev, err)
        return None

    def _timed(self, name: str, active: bool, t: float, limit: float) -> str | None:
        if not active:
            self._since[name] = None
            return None
        if self._since[name] is None:
            self._since[name] = t
        return name if t - self._since[name] >= limit else None

    def _go(self, level: int, why: str, x: np.ndarray, q: np.ndarray) -> int | None:
        self.triggered[why] += 1
        if level <= self.level:
            return None
        self.level, self.reason = level, why
        self.entered[LEVELS[level]] += 1
        if level == 3:
            self.hold_x = (self.safe_x if self.safe_x is not None else x).copy()
            self.hold_q = (self.safe_q if self.safe_q is not None else q).copy()
            self._calm_since = None
        self.reset()
        return level

    def values(self) -> dict:
        """Counters for /diagnostics: the level, its name and reason, entries per level,
        conditions met, recoveries, the largest deviation from (26) seen (m)."""
        return {'supervisor.level': self.level, 'supervisor.state': LEVELS[self.level],
                'supervisor.reason': self.reason or 'none',
                **{f'supervisor.entered_{k}': v for k, v in self.entered.items()},
                **{f'supervisor.{k}_conditions': v for k, v in self.triggered.items()},
                'supervisor.recoveries': self.recoveries,
                'supervisor.max_deviation_m': self.max_deviation}
