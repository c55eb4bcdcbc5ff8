"""The model's stiffness and inertia scales from the estimator's innovations (no ROS).

``estimator.scale_identify`` (on by default with the estimator in the loop;
docs/estimation.md). A two-stage (Friedland) bias filter beside the EKF of :mod:`.estimator`: the unknowns are
two relative scales of the model in force, θ = (δκ, δμ) — K → (1 + δκ) K and every link's
inertia → (1 + δμ) × — whose effect on the joint acceleration of eq. (1) is
a_κ = −B⁻¹ K q and a_μ = −B⁻¹ (τ − K q − D q̇) (the inertial forces B q̈ + C q̇ + G scaled).
Over a period of the filter's linearisation ẋ = A x + b_θ θ their discrete effect is
Γ = A⁻¹ (F − I) b_θ (F = the filter's own transition). The sensitivity of the filter's
estimate to θ, U (2n × 2), runs with it: U⁻ = F U + Γ at a prediction, U = U⁻ − G H U⁻ at an
update (G H U⁻ = Wᵀ L⁻¹ H U⁻ with the update's factor, :class:`~.kalman.Covariance`); the
innovations ν ≈ H U⁻ θ + e, e ~ N(0, S), give θ by weighted least squares with forgetting
(``estimator.scale_memory_s``): Λ = Σ λ (L⁻¹HU⁻)ᵀ(L⁻¹HU⁻), r = Σ λ (L⁻¹HU⁻)ᵀ L⁻¹ν.

The data start ``estimator.scale_after_s`` after the estimator's start (its transient
from an uncertain initial state makes the innovations large too, for a while). Every
``estimator.scale_apply_s`` an estimate whose z-score exceeds ``estimator.scale_z``
is put into the shared model (``ArmModel.set_dynamics``: the controller's law follows it
through ``on_change``, the estimator through ``model_changed``), the estimate is moved
by U θ, and the data start afresh.
"""
from __future__ import annotations

import math

import numpy as np

from soft_arm_sim.config.params import Param

SCALE_PARAMS = [
    Param('estimator.scale_identify', True, 'identify a stiffness and an inertia scale of '
          'the model from the estimator\'s innovations and apply them to the shared model '
          '(core/scale_filter.py; the estimator node, with a model of its own, does not)'),
    Param('estimator.scale_after_s', 1.0, 'the scale filter collects data from this long '
          'after the estimator started (its start-up transient, e.g. from a wrong initial '
          'state, is no model error), s', lo=0.0, hi=1e6),
    Param('estimator.scale_memory_s', 2.0, 'forgetting time of the scale filter\'s data, s',
          lo=1e-3, hi=1e6),
    Param('estimator.scale_apply_s', 0.05, 'the scale estimate is considered this often, s',
          lo=1e-3, hi=1e6),
    Param('estimator.scale_z', 5.0, 'apply a scale estimate this many standard errors away '
          'from the model in force', lo=0.0, hi=100.0),
    Param('estimator.scale_max_step', 0.1, 'largest relative change of a scale per '
          'application', lo=1e-6, hi=10.0),
]


class ScaleFilter:
    """θ = (δκ, δμ) of the shared ``arm``; ``p``: the resolved ``estimator.*``; ``period``
    s; ``n`` joints."""

    def __init__(self, arm, p: dict, period: float, n: int):
        self.arm, self.n = arm, n
        self.lam = math.exp(-period / p['estimator.scale_memory_s'])
        self.every = max(1, int(round(p['estimator.scale_apply_s'] / period)))
        self.z, self.max_step = p['estimator.scale_z'], p['estimator.scale_max_step']
        self.mu = 1.0                                  # the link scale in force (relative)
        self.kappa = 1.0                               # the stiffness factor applied so far
        self.on_change = None                          # callable: the law's model_changed
        self.applied = 0
        self.wait = int(round(p['estimator.scale_after_s'] / period))
        self.states = 0                                # since the estimator's start
        self.reset()

    def reset(self) -> None:
        self.U = np.zeros((2 * self.n, 2))
        self.Gamma = np.zeros((2 * self.n, 2))
        self.Lam, self.r = np.zeros((2, 2)), np.zeros(2)
        self.count = 0

    def relinearised(self, Minv: np.ndarray, x, tau, zoh_of) -> None:
        """Γ at a new linearisation (B⁻¹ of the filter, x its state, τ held; ``zoh_of(b)``
        = A⁻¹ (F − I) b, :func:`zoh`)."""
        n, arm = self.n, self.arm
        q, v = x[:n], x[n:]
        Kq = arm.K @ q
        b = np.zeros((2 * n, 2))
        b[n:, 0] = -Minv @ Kq
        b[n:, 1] = -Minv @ (tau - Kq - arm.D @ v)
        self.Gamma = zoh_of(b)

    def restart(self) -> None:
        """The estimator started again: wait ``scale_after_s`` again."""
        self.states = 0
        self.reset()

    def predicted(self, F: np.ndarray, periods: int) -> None:
        if self.states < self.wait:
            return
        for _ in range(periods):
            self.U = F @ self.U + self.Gamma

    def updated(self, H, Y_of, W: np.ndarray, e: np.ndarray) -> None:
        """The update's factor: ``Y_of(M)`` = L⁻¹ M, ``W`` = L⁻¹ H P, ``e`` = L⁻¹ ν."""
        HU = self.U[H] if H.ndim == 1 else H @ self.U
        Y = Y_of(HU)
        self.Lam = self.lam * self.Lam + Y.T @ Y
        self.r = self.lam * self.r + Y.T @ e
        self.U = self.U - W.T @ Y

    def after(self, H, cov, x: np.ndarray, model_changed) -> np.ndarray:
        """After the estimator's update (``H`` of its samples, None: none; ``cov`` its
        :class:`~.kalman.Covariance`): the data, and a scale applied (then
        ``model_changed()``, the estimator's). Returns the estimate x (moved by U θ)."""
        self.states += 1
        if self.states <= self.wait:
            return x
        if H is not None:
            self.updated(H, cov.whiten, *cov.last[1:])
        applied = self.applied
        x = self.step(x)
        if self.applied != applied:
            model_changed()
        return x

    def step(self, x: np.ndarray) -> np.ndarray:
        """Once per state: every ``scale_apply_s`` apply a significant θ (the state
        ``x`` moved by U θ, returned)."""
        self.count += 1
        if self.count % self.every:
            return x
        Lam = self.Lam + 1e-12 * np.eye(2)
        try:
            cov = np.linalg.inv(Lam)
        except np.linalg.LinAlgError:
            return x
        theta = cov @ self.r
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        if not np.all(np.isfinite(theta)) or not np.any(np.abs(theta) > self.z * sd):
            return x
        big = float(np.max(np.abs(theta)))
        if big > self.max_step:
            theta = theta * (self.max_step / big)
        arm = self.arm
        self.mu *= 1.0 + theta[1]
        self.kappa *= 1.0 + theta[0]
        arm.set_dynamics(stiffness=np.diag(arm.K) * (1.0 + theta[0]), link_scale=self.mu)
        if self.on_change is not None:
            self.on_change()
        self.applied += 1
        x = x + self.U @ theta
        self.reset()
        return x

    def values(self) -> dict:
        return {'scale_applied': float(self.applied), 'scale_mu': self.mu,
                'scale_kappa': self.kappa}


def zoh(A, R, R1, M, k1, h: float, method: str, substeps: int):
    """b ↦ A⁻¹ (R − I) b for the filter's transition R = R1^substeps (R1 the stability
    function at z = hA; M = (I − γz)⁻¹, k1 = M z of ROS2; Euler: M = R1). M commutes with
    z, so for one step R1 − I = z Ψ: Euler Ψ = M, ROS2 Ψ = 2M + ½ M (z − 2I) M and
    A⁻¹ (R1 − I) b = h Ψ b — matrix-vector products, no solve; several steps: a solve."""
    if substeps > 1:
        return lambda b: np.linalg.solve(A, (R - np.eye(len(R))) @ b)
    if method == 'euler':
        return lambda b: h * (M @ b)
    return lambda b: h * (2.0 * (M @ b) + 0.5 * (M @ (k1 @ b)) - M @ (M @ b))
