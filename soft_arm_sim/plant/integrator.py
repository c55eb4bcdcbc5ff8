"""Fixed-step plant integrators for eq. (1), implicit in K and D.

The state is y = (q, q̇), ẏ = F(y) = (q̇, B⁻¹(τ − Cq̇ − G − Kq − Dq̇)), with τ held
constant over the step (zero-order hold). The stiff part is linear: the elastic and
damping forces. At rest the spatial arm has eig(B⁻¹D) up to ≈ 3.8·10⁵ s⁻¹, so explicit
schemes would need steps under ≈ 7 µs; both schemes here treat
A = [[0, I], [−B⁻¹K, −B⁻¹D]] (B frozen at the step start) implicitly through
W = I − γhA, which reduces to one n×n SPD solve with B + γhD + γ²h²K:

* ``ros2`` — the two-stage Rosenbrock-W method ROS2 of Verwer et al. (1999),
  γ = 1 + 1/√2: second order for any approximation of the Jacobian, L-stable.
* ``euler`` — linearly implicit Euler (γ = 1, one stage): first order, L-stable.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import blas, lapack

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import Param, resolve

ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)      # γ of ROS2 (Verwer et al. 1999)

SIM_PARAMS = [
    Param('sim.integrator', 'ros2', 'plant integrator', choices=('ros2', 'euler')),
    Param('sim.step_s', 0.001, 'plant integration step, s', lo=1e-6, hi=0.1),
    Param('sim.publish_rate_hz', 1000.0, 'joint_states rate = control rate, Hz', lo=0.1, hi=1e5),
    Param('sim.initial_q', [0.0], 'initial joint angles, rad: 1 value (all joints) or n', lo=-math.pi,
          hi=math.pi),
    Param('sim.max_abs_q', 6.283185307179586, 'divergence: any |q_i| above this, rad', lo=0.1),
    Param('sim.max_abs_v', 1000.0, 'divergence: any |q̇_i| above this, rad/s', lo=1.0),
]


class Divergence(RuntimeError):
    """The plant state left its bounds or became non-finite; integration stopped."""


class Plant:
    """Integrates eq. (1) with a fixed step; ``step(tau)`` advances by ``h`` seconds."""

    #: the tip is not h(q) of the PRB-equivalent q (a rod's end): log and publish :meth:`tip`
    own_tip = False

    def __init__(self, arm: ArmModel, params: dict | None = None):
        p = resolve(SIM_PARAMS, params)
        self.arm = arm
        self.h = p['sim.step_s']
        self.publish_rate_hz = p['sim.publish_rate_hz']
        self.method = p['sim.integrator']
        self.max_q = p['sim.max_abs_q']
        self.max_v = p['sim.max_abs_v']
        q0 = np.asarray(p['sim.initial_q'], dtype=float)
        if q0.size not in (1, arm.n):
            from soft_arm_sim.config.params import ConfigError
            raise ConfigError(f'sim.initial_q has {q0.size} values: must have 1 or {arm.n}')
        self.q0 = np.full(arm.n, q0[0]) if q0.size == 1 else q0
        self.gamma = ROS2_GAMMA if self.method == 'ros2' else 1.0
        self._set_h(self.h)
        self.reset()

    def model_changed(self) -> None:
        """Re-read K and D after :meth:`ArmModel.set_dynamics` of the plant's arm."""
        self._set_h(self.h)

    def _set_h(self, h: float) -> None:
        g = self.gamma * h
        self._Wk = g * g * self.arm.K + g * self.arm.D   # added to B in W·B
        self._gK = g * self.arm.K

    def reset(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Back to (q, q̇) (default: the configured initial pose at rest), t = 0."""
        self.q = (self.q0 if q is None else np.asarray(q, dtype=float)).copy()
        self.v = np.zeros(self.arm.n) if v is None else np.asarray(v, dtype=float).copy()
        self.t = 0.0
        self.steps = 0

    def tip(self) -> np.ndarray:
        """The plant's tip now, m: h(q), eq. (2) (an engine with a tip of its own says so)."""
        return self.arm.tip(self.q)

    def _elastic(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.arm.elastic(q, v)

    def step(self, tau: np.ndarray) -> None:
        """Advance (q, q̇) by one step h under the constant torque ``tau`` (N·m)."""
        arm, model, data, h = self.arm, self.arm.model, self.arm.data, self.h
        q, v = self.q, self.v
        B = pin.crba(model, data, q)                       # upper triangle is filled
        f1 = tau - pin.nonLinearEffects(model, data, q, v) - self._elastic(q, v)   # = B·a1
        c, info = lapack.dpotrf(B + self._Wk, lower=0, clean=0, overwrite_a=1)   # W·B, upper
        if info != 0:
            raise Divergence(f'W = B + γhD + γ²h²K not positive definite at t = {self.t:.4f} s')
        kv1 = lapack.dpotrs(c, f1 - self._gK @ v)[0]
        kq1 = v + self.gamma * h * kv1
        if self.method == 'euler':
            self.q = q + h * kq1
            self.v = v + h * kv1
        else:
            qs, vs = q + h * kq1, v + h * kv1
            a_s = pin.aba(model, data, qs, vs, tau - self._elastic(qs, vs))
            rq2 = vs - 2.0 * kq1
            Ba = blas.dsymv(1.0, B, a_s - 2.0 * kv1, lower=0)    # B(a_s − 2 kv1); aba leaves data.M
            kv2 = lapack.dpotrs(c, Ba - self._gK @ rq2)[0]
            kq2 = rq2 + self.gamma * h * kv2
            self.q = q + h * (1.5 * kq1 + 0.5 * kq2)
            self.v = v + h * (1.5 * kv1 + 0.5 * kv2)
        self.t += h
        self.steps += 1
        self.check()

    def check(self) -> None:
        """Raise :class:`Divergence` if the state is non-finite or out of bounds."""
        qq, vv = float(self.q @ self.q), float(self.v @ self.v)
        if qq <= self.max_q ** 2 and vv <= self.max_v ** 2:     # ⇒ every |q_i|, |q̇_i| in bounds
            return                                              # (NaN fails the test)
        qmax = np.max(np.abs(self.q))
        vmax = np.max(np.abs(self.v))
        if not (qmax <= self.max_q and vmax <= self.max_v):   # also catches NaN
            raise Divergence(f'plant diverged at t = {self.t:.4f} s: max|q| = {qmax:.3g} rad, '
                             f'max|q̇| = {vmax:.3g} rad/s (limits {self.max_q:.3g}, {self.max_v:.3g})')

    def advance(self, tau: np.ndarray, duration: float) -> None:
        """Hold ``tau`` for ``duration`` seconds (a whole number of steps)."""
        n = int(round(duration / self.h))
        if abs(n * self.h - duration) > 1e-9 * max(1.0, duration):
            raise ValueError(f'duration {duration} s is not a multiple of sim.step_s = {self.h} s')
        for _ in range(n):
            self.step(tau)
