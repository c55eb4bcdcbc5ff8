"""Target trajectories x_d(t) with feed-forward ẋ_d(t), ẍ_d(t), in the base frame (m, s).

``trajectory.type``:

* ``harmonic`` — x_d = c + a_s sin(ωt) + a_c cos(ωt). The paper's (27) is
  c = (0.75, 0.2), a_s = (0.25, 0), a_c = (0, 0.2), ω = 1 rad/s; (29) is
  c = (0.7, 0, 0), a_s = (0, 0, 0.3), a_c = (0, 0.3, 0), ω = 1 rad/s.
* ``point`` — a fixed target ``trajectory.point``.
* ``steps`` — piecewise constant: ``trajectory.points`` (flat, m per point) held from
  ``trajectory.times`` (s, increasing, first 0).
* ``waypoints`` — a C² cubic spline through ``trajectory.points`` at ``trajectory.times``
  with zero end velocities, held at the last point afterwards (a trajectory in YAML).
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from soft_arm_sim.config.params import ConfigError, Param, resolve

from soft_arm_control.core.target_sync import JUMP_M, between

TRAJECTORY_PARAMS = [
    Param('trajectory.type', 'harmonic', 'trajectory kind',
          choices=('harmonic', 'point', 'steps', 'waypoints')),
    Param('trajectory.center', [0.75, 0.2], 'harmonic: centre c, m', lo=-100.0, hi=100.0),
    Param('trajectory.sin_amplitude', [0.25, 0.0], 'harmonic: a_s, m', lo=-100.0, hi=100.0),
    Param('trajectory.cos_amplitude', [0.0, 0.2], 'harmonic: a_c, m', lo=-100.0, hi=100.0),
    Param('trajectory.omega', 1.0, 'harmonic: ω, rad/s', lo=0.0, hi=1e4),
    Param('trajectory.point', [0.5, 0.5], 'point: the target, m', lo=-100.0, hi=100.0),
    Param('trajectory.times', [0.0], 'steps/waypoints: times, s', lo=0.0),
    Param('trajectory.points', [0.5, 0.5], 'steps/waypoints: points, m (flat, m values each)',
          lo=-100.0, hi=100.0),
    Param('trajectory.sample_period_s', 0.0, 'targets sampled every Δ s (t_0 + jΔ) and carried '
          'to each state by quintic Hermite interpolation of position, velocity and acceleration '
          '(the trajectory node publishes only the samples); 0: x_d at every state', lo=0.0, hi=3600.0),
]


class Trajectory:
    """``sample(t) -> (x_d, ẋ_d, ẍ_d)`` for a task of dimension m."""

    def __init__(self, m: int, params: dict | None = None):
        p = resolve(TRAJECTORY_PARAMS, params)
        self.m = m
        self.kind = p['trajectory.type']
        self.params = p
        self.period_ns = int(round(p['trajectory.sample_period_s'] * 1e9))

        def vec(key):
            v = np.asarray(p[key], dtype=float)
            if v.size != m:
                raise ConfigError(f'{key} has {v.size} values: the task has m = {m}')
            return v

        if self.kind == 'harmonic':
            self.c, self.a_s, self.a_c = (vec(k) for k in (
                'trajectory.center', 'trajectory.sin_amplitude', 'trajectory.cos_amplitude'))
            self.w = p['trajectory.omega']
        elif self.kind == 'point':
            self.c = vec('trajectory.point')
        else:
            times = np.asarray(p['trajectory.times'], dtype=float)
            pts = np.asarray(p['trajectory.points'], dtype=float)
            if pts.size != m * times.size:
                raise ConfigError(f'trajectory.points has {pts.size} values: must have m × '
                                  f'len(trajectory.times) = {m} × {times.size}')
            if times[0] != 0.0 or np.any(np.diff(times) <= 0):
                raise ConfigError('trajectory.times must start at 0 and increase strictly')
            self.times, self.points = times, pts.reshape(times.size, m)
            if self.kind == 'waypoints':
                if times.size < 2:
                    raise ConfigError('trajectory.times: waypoints need at least 2 points')
                self.spline = CubicSpline(times, self.points, bc_type='clamped')

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_d m, ẋ_d m/s, ẍ_d m/s²) at time t (s)."""
        z = np.zeros(self.m)
        if self.kind == 'harmonic':
            s, c, w = np.sin(self.w * t), np.cos(self.w * t), self.w
            return (self.c + self.a_s * s + self.a_c * c,
                    w * (self.a_s * c - self.a_c * s),
                    -w * w * (self.a_s * s + self.a_c * c))
        if self.kind == 'point':
            return self.c.copy(), z, z.copy()
        if self.kind == 'steps':
            i = int(np.searchsorted(self.times, t, side='right')) - 1
            return self.points[max(i, 0)].copy(), z, z.copy()
        if t >= self.times[-1]:
            return self.points[-1].copy(), z, z.copy()
        return self.spline(t), self.spline(t, 1), self.spline(t, 2)

    def grid_point(self, t_ns: int, t0_ns: int = 0) -> int:
        """The latest sample stamp t_0 + jΔ ≤ t (ns); t itself when Δ = 0 or t < t_0."""
        if not self.period_ns or t_ns < t0_ns:
            return t_ns
        return t0_ns + (t_ns - t0_ns) // self.period_ns * self.period_ns

    def at_state(self, t_ns: int, t0_ns: int = 0, jump_m: float = JUMP_M
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The target of the state at t (ns) as the ROS stack forms it from the samples
        t_0 + jΔ: :func:`~soft_arm_control.core.target_sync.between` the two that bracket t
        (quintic Hermite interpolation, or a step: the controller's arithmetic, so the
        offline runner and a lockstep stack agree to rounding); ``jump_m``:
        ``target_jump_m``, m."""
        g = self.grid_point(t_ns, t0_ns)
        if g == t_ns:
            return self.sample((t_ns - t0_ns) * 1e-9)
        g1 = g + self.period_ns
        return between(t_ns * 1e-9, g * 1e-9, self.sample((g - t0_ns) * 1e-9),
                       g1 * 1e-9, self.sample((g1 - t0_ns) * 1e-9), jump_m)[:3]

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        """x_d at every time of ``t`` (len(t)×m), m."""
        return np.array([self.sample(float(ti))[0] for ti in t])

