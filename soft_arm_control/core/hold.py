"""The held period: what one zero-order-held σ does to the arm over the control period.

The law (22)/(28) asks for the task acceleration a_des at an instant; the loop holds σ
(and so τ = Sσ) constant for the control period Δ while eq. (1) moves on. On the spatial
arm the internal modes (eig B⁻¹D up to ≈ 3.8·10⁵ s⁻¹) relax within a few µs of every
1-ms hold, so the task motion over the hold is not that of the instantaneous law: the
sampled-data controller has to predict the held period and choose σ for it.

:class:`HeldPeriod` predicts the state at the end of the hold with the plant's own step map
(``sim.integrator``, ``sim.step_s`` steps per hold; :mod:`soft_arm_sim.plant.integrator`)
applied to eq. (1) with B, C q̇ + G frozen at the state of the tick (the stiff part, K
and D, is linear and kept exact):

    B q̈ = τ − n₀ − K q − D q̇,  n₀ = C(q,q̇)q̇ + G(q) at t_k.

Each step of that frozen system is linear in (q, q̇, τ), so the end-of-hold velocity is
affine in σ, q̇⁺ = q̂⁺ + P σ: the free motion and the m columns of S are propagated
together (m + 1 right-hand sides, two n×n triangular solves per ROS2 step with the
factor of B + γhD + γ²h²K). The task velocity at the end of the hold is
ẋ⁺ ≈ J q̇⁺ + Δ J̇q̇ (J, J̇q̇ at t_k).

Frozen B and C q̇ + G are not the plant's map: over a 1-ms hold gravity and inertia move
with q enough to leave ≈ 1 % of the task acceleration unpredicted (≈ 1 mm of steady
error on the spatial circle). So after the first solve, σ₀, the free motion is corrected
by what the plant's own map does at σ₀ (:meth:`HeldPeriod.correction`; one ROS2 step:
its second stage with ``aba`` at the stage point, as the plant; several steps: the
plant's steps) and σ is solved again with the same matrix — one Newton step on the
plant's map, its Jacobian in σ frozen.

The discrete-time target is the exact solution of (26) over the hold: from the tick's
error e = x_d − x, ė = ẋ_d − ẋ the ideal error rate at t_k + Δ is ė(Δ) = Φ₂₁ e + Φ₂₂ ė,
Φ = exp([[0, I], [−K_p, −K_d]] Δ), and the target velocity ẋ_d(t_k + Δ) ≈ ẋ_d + Δẍ_d
+ ½Δ²x⃛_d (x⃛_d if the caller has it, else 0). Asking the end-of-hold task velocity to be
ẋ_d(t_k + Δ) − ė(Δ), i.e. the mean task acceleration over the hold to be that of (26):

    (J P / Δ) σ = ẍ_d + ½Δ x⃛_d + K̃_d ė + K̃_p e − J̇q̇ − J (q̂⁺ − q̇) / Δ,

with the exact discrete gains K̃_p = −Φ₂₁/Δ, K̃_d = (I − Φ₂₂)/Δ. As Δ → 0, K̃ → K,
J P / Δ → J B⁻¹ S and J (q̂⁺ − q̇)/Δ → −J B⁻¹(n₀ + Kq + Dq̇): the continuous law
(20)/(25) is the limit, and condition (12) is checked on J P / Δ.

Another engine (``sampling.substeps`` > 1): a plant that is not the 1-ms ROS2 map but the
continuous eq. (1) (MuJoCo at fine steps, a rod) is predicted with ``substeps`` steps per
plant step of the frozen system (linear: one step z⁺ = Φ z + Γ, each further step one
product) and corrected at the middle of the hold (:meth:`HeldPeriod._midpoint`) instead of
by the plant's map. Bandwidth shaping (``sampling.horizon_s`` H > Δ): everything above
with Δ replaced by H — σ for the task velocity at t_k + H, σ held over H in the
prediction, recomputed every period (docs/plants.md).
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import blas, expm, lapack

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import ROS2_GAMMA, Divergence, Plant
from soft_arm_sim.config.params import ConfigError


class HeldPeriod:
    """Prediction of one hold of Δ = ``hold_s`` s: ``steps`` plant steps of ``step_s`` s
    with ``method`` ('ros2' or 'euler'), gains K_p, K_d of (26) (m×m, 1/s², 1/s);
    ``correct``: :meth:`correction` is to be applied."""

    def __init__(self, arm: ArmModel, hold_s: float, step_s: float, method: str,
                 Kp: np.ndarray, Kd: np.ndarray, correct: bool = True, substeps: int = 1):
        steps = int(round(hold_s / step_s))
        if steps < 1 or abs(steps * step_s - hold_s) > 1e-9 * max(hold_s, 1e-3):
            raise ConfigError(f'sampling.hold_s (or sampling.horizon_s) = {hold_s!r} s must be '
                              f'a whole number (≥ 1) of plant steps sim.step_s = {step_s!r} s')
        steps *= substeps
        step_s /= substeps
        self.arm, self.hold, self.h, self.steps, self.method = arm, hold_s, step_s, steps, method
        # see :meth:`correction`: Euler's one step is exactly linear in τ
        self.corrects = correct and not (method == 'euler' and steps == 1)
        self.midpoint = self.corrects and substeps > 1     # the continuous plant: midpoint
        self._stage = None
        self._plant = None
        if steps > 1 and self.corrects and not self.midpoint:    # the plant itself, own data
            self._plant = Plant(ArmModel(arm.params), {'sim.step_s': step_s,
                                                      'sim.integrator': method})
        self.gh = (ROS2_GAMMA if method == 'ros2' else 1.0) * step_s
        self._scale = step_s / hold_s
        self.model_changed()
        k = arm.m                                                    # k = m synergy inputs
        self._R = np.zeros((arm.n, 1 + 2 * k if method == 'ros2' else 1 + k), order='F')
        m = arm.m
        Phi = expm(np.block([[np.zeros((m, m)), np.eye(m)], [-Kp, -Kd]]) * hold_s)
        self.Kp_hold = -Phi[m:, :m] / hold_s                      # K̃_p, 1/s²
        self.Kd_hold = (np.eye(m) - Phi[m:, m:]) / hold_s         # K̃_d, 1/s

    def model_changed(self) -> None:
        """Re-read K, D (and, for the private plant, the link inertias) from the model:
        after :meth:`ArmModel.set_dynamics` (online identification), without a rebuild."""
        arm, gh, step_s = self.arm, self.gh, self.h
        diag = not (np.count_nonzero(arm.K - np.diag(np.diag(arm.K))) or
                    np.count_nonzero(arm.D - np.diag(np.diag(arm.D))))
        if self._plant is not None and diag:
            self._plant.arm.set_dynamics(np.diag(arm.K), np.diag(arm.D))
            for j in arm.link_joints:
                self._plant.arm.model.inertias[j] = arm.model.inertias[j].copy()
            self._plant.model_changed()
        self._shift = gh * gh * arm.K + gh * arm.D                  # W·B − B
        # K, D as vectors (diagonal: elementwise, the usual case) or matrices
        self._K, self._D = ((np.diag(arm.K).copy(), np.diag(arm.D).copy()) if diag
                            else (arm.K, arm.D))
        self._KDg = self._D + gh * self._K                           # D + γhK
        E = step_s * self._D + 2.0 * gh * (step_s - gh) * self._K     # see system()
        self._diag = diag
        self._E2 = 0.5 * E[:, None] if diag else 0.5 * E
        self._c2K = 0.5 * (2.0 * gh - step_s) * self._K

    @staticmethod
    def _mul(A: np.ndarray, X: np.ndarray) -> np.ndarray:
        """A X for A a diagonal (as a vector) or a full matrix, X a vector or n×c."""
        if A.ndim == 2:
            return A @ X
        return A * X if X.ndim == 1 else A[:, None] * X

    def factor(self, M_upper: np.ndarray) -> np.ndarray | None:
        """Cholesky factor of W·B = B + γhD + γ²h²K (B: upper triangle of crba), None if
        not positive definite."""
        c, info = lapack.dpotrf(M_upper + self._shift, lower=0, clean=0)
        return c if info == 0 else None

    def system(self, c: np.ndarray, M_upper: np.ndarray, J: np.ndarray, q: np.ndarray,
               v: np.ndarray, xdot: np.ndarray, n0: np.ndarray, S: np.ndarray) -> np.ndarray:
        """G = (J q̇⁺ − [ẋ, 0]) / Δ, m×(1 + k): the mean of J q̈ over the hold; column 0 for
        σ = 0 (the free motion under −n₀, m/s²), column 1 + j per unit σ_j (column j of S):
        the matrix J P/Δ of the module doc.

        ``c`` from :meth:`factor`; q (rad), q̇ (rad/s), ẋ = J q̇ (m/s), n₀ = C q̇ + G (N·m).
        One step: closed form (one stage for Euler; ROS2's two stages folded into
        q̇⁺ = q̇ + h W⁻¹(1.5 r₁ + 0.5 r₂), r₂ = r₁ + (2γh − h)Kq̇ − (2B + hD + 2γh(h − γh)K) k₁,
        k₁ = W⁻¹ r₁, r₁ = F − Kq − (D + γhK)q̇). Several steps: the loop over the steps."""
        h, mul = self.h, self._mul
        self._stage = None
        if self.steps > 1:
            k = S.shape[1]
            V, mid = self._loop(c, M_upper, q, v, n0, np.column_stack([S, J.T])
                                if self.midpoint else S)
            self._stage = (q, v, V[:, :1 + k], mid, V[:, 1 + k:])
            G = J @ V[:, :1 + k]
            G[:, 0] -= xdot
            return G / self.hold
        k, R = S.shape[1], self._R                      # R: (r₁ free, S, Jᵀ), Fortran order
        R[:, 0] = -(n0 + mul(self._K, q) + mul(self._KDg, v))
        R[:, 1:1 + k] = S
        if self.method == 'euler':
            JV = J @ lapack.dpotrs(c, R)[0]
        else:                                              # Y = W⁻¹Jᵀ in the same solve
            R[:, 1 + k:] = J.T
            X = lapack.dpotrs(c, R)[0]
            kv1 = X[:, :1 + k]
            Z = blas.dsymm(-1.0, M_upper, kv1, beta=2.0, c=R[:, :1 + k], lower=0)
            Z -= self._E2 * kv1 if self._diag else self._E2 @ kv1
            Z[:, 0] += mul(self._c2K, v)                   # Z = 1.5 r₁ + 0.5 r₂
            Y = X[:, 1 + k:]
            JV = Y.T @ Z                                   # J W⁻¹ = Yᵀ (W symmetric)
            self._stage = (q + h * v, v, kv1, Y)
        JV *= self._scale                                  # h/Δ
        return JV

    def _loop(self, c, M_upper, q, v, n0, S) -> tuple[np.ndarray, tuple]:
        """q̇⁺ columns (n×(1 + c)) over ``steps`` steps of the frozen system under the
        forces [−n₀ (from q, q̇), the c columns of S (from rest)], and (Q, V) at the step
        nearest the middle of the hold. Fine sub-steps: the frozen system is linear, so
        one step is z⁺ = Φ z + Γ (z = (q, q̇), one step of the identity's columns) and the
        steps are one (2n×2n)·(2n×(1 + c)) product each."""
        n = len(q)
        Q, V = np.zeros((n, 1 + S.shape[1])), np.zeros((n, 1 + S.shape[1]))
        Q[:, 0], V[:, 0] = q, v
        F = np.column_stack([-n0, S])
        half = self.steps // 2
        if self._plant is None:
            Qi, Vi = np.zeros((n, 2 * n + F.shape[1])), np.zeros((n, 2 * n + F.shape[1]))
            Qi[:, :n] = Vi[:, n:2 * n] = np.eye(n)
            T = np.vstack(self._step(c, M_upper, np.hstack([np.zeros((n, 2 * n)), F]), Qi, Vi))
            Phi, Gam, X = T[:, :2 * n], T[:, 2 * n:], np.vstack([Q, V])
            for i in range(half):
                X = Phi @ X + Gam
            mid = (X[:n], X[n:])
            for i in range(half, self.steps):
                X = Phi @ X + Gam
            return X[n:], mid
        mid = None
        for i in range(self.steps):
            if i == half:
                mid = (Q, V)
            Q, V = self._step(c, M_upper, F, Q, V)
        return V, mid

    def _step(self, c, M_upper, F, Q, V) -> tuple[np.ndarray, np.ndarray]:
        """One step h of ``method`` of the frozen system, columnwise: B q̈ = F − K Q − D V."""
        h, gh, mul = self.h, self.gh, self._mul
        K, D = self._K, self._D
        f1 = F - mul(K, Q) - mul(D, V)
        kv1 = lapack.dpotrs(c, f1 - gh * mul(K, V))[0]
        kq1 = V + gh * kv1
        if self.method == 'euler':
            return Q + h * kq1, V + h * kv1
        rq2 = V + h * kv1 - 2.0 * kq1                      # v_s − 2 kq1
        # B a_s − 2 B kv1 with B a_s = F − K q_s − D v_s (frozen B, n₀)
        r2 = (f1 - h * (mul(K, kq1) + mul(D, kv1))
              - blas.dsymm(2.0, M_upper, kv1, lower=0) - gh * mul(K, rq2))
        kv2 = lapack.dpotrs(c, r2)[0]
        return (Q + h * (1.5 * kq1 + 0.5 * (rq2 + gh * kv2)),
                V + h * (1.5 * kv1 + 0.5 * kv2))

    def correction(self, M_upper: np.ndarray, J: np.ndarray, tau0: np.ndarray,
                   n0: np.ndarray, sigma0: np.ndarray) -> np.ndarray | None:
        """J (q̇⁺(plant) − q̇⁺(frozen)) / Δ under τ₀ = Sσ₀ (N·m; n₀ = C q̇ + G at t_k), m/s²:
        what the frozen prediction of :meth:`system` misses of the plant's own map at σ₀
        (B, C and G moving over the hold). One ROS2 step: its second stage evaluated as the
        plant does it, ``aba`` at (q_s, q̇_s); several steps: the plant's steps themselves
        (a private :class:`Plant`, ``steps`` times the cost of a plant step). None for one
        Euler step, which is exactly linear in τ."""
        if self._stage is None:
            return None
        if self.midpoint:
            return self._midpoint(M_upper, tau0, n0, sigma0)
        if self._plant is not None:
            q, v, V, _, _ = self._stage
            self._plant.reset(q, v)
            try:
                self._plant.advance(tau0, self.hold)
            except Divergence:
                return None
            return J @ (self._plant.v - (V[:, 0] + V[:, 1:] @ sigma0)) / self.hold
        qhv, v, kv1, Y = self._stage                     # q + h q̇, q̇, k₁ columns, W⁻¹Jᵀ
        k1 = kv1[:, 1:] @ sigma0
        k1 += kv1[:, 0]
        h, arm = self.h, self.arm
        qs, vs = qhv + (h * self.gh) * k1, v + h * k1
        f = tau0 - arm.elastic(qs, vs)
        a = pin.aba(arm.model, arm.data, qs, vs, f)                        # leaves data.M
        r = blas.dsymv(1.0, M_upper, a, beta=-1.0, y=f - n0, lower=0)     # B(a_s − a_frozen)
        return Y.T @ ((0.5 * h / self.hold) * r)                            # J h/2 W⁻¹ r / Δ

    def _midpoint(self, M_upper, tau0, n0, sigma0) -> np.ndarray:
        """The correction with fine sub-steps (``sampling.substeps`` > 1, the continuous
        plant): the force the frozen system misses at the middle of the hold,
        δ = B₀ a(q_m, q̇_m) − (τ₀ − n₀ − K q_m − D q̇_m) (a from ``aba``), held over the
        hold, its end-of-hold task effect J R δ / Δ = (R Jᵀ)ᵀ δ / Δ: the velocity response
        R of the linear frozen system to a constant force is symmetric (a function of the
        pencil s(Bs² + Ds + K)⁻¹), so its response to Jᵀ, propagated with S, gives it."""
        _, _, _, (Qm, Vm), RJ = self._stage
        qm = Qm[:, 0] + Qm[:, 1:1 + len(sigma0)] @ sigma0
        vm = Vm[:, 0] + Vm[:, 1:1 + len(sigma0)] @ sigma0
        arm = self.arm
        f = tau0 - arm.elastic(qm, vm)
        a = pin.aba(arm.model, arm.data, qm, vm, f)
        delta = blas.dsymv(1.0, M_upper, a, beta=-1.0, y=f - n0, lower=0)
        return RJ.T @ delta / self.hold

    def rhs(self, a: np.ndarray, jd: np.ndarray | None, jdot_qdot: np.ndarray,
            G0: np.ndarray) -> np.ndarray:
        """The right-hand side of (J P/Δ) σ = …, m/s²: the mean task acceleration of (26)
        over the hold minus what the free motion brings, a + ½Δx⃛_d − J̇q̇ − G₀, with
        a = ẍ_d + K̃_d ė + K̃_p e and the exact discrete gains K̃_p = −Φ₂₁/Δ,
        K̃_d = (I − Φ₂₂)/Δ (→ K_p, K_d as Δ → 0), formed by the caller
        (:meth:`~soft_arm_control.core.limits.Limits.acceleration`)."""
        b = a - jdot_qdot - G0
        return b if jd is None else b + (0.5 * self.hold) * jd


def check_hold(hold_s: float, publish_rate_hz: float) -> float:
    """The hold Δ (s): ``sampling.hold_s``, or the control period 1/``sim.publish_rate_hz``
    when it is −1 (auto); 0 is the continuous law."""
    if hold_s == -1.0:
        return 1.0 / publish_rate_hz
    if hold_s < 0.0 or not math.isfinite(hold_s):
        raise ConfigError(f'sampling.hold_s = {hold_s!r} is out of range: must be -1 (auto: '
                          f'1/sim.publish_rate_hz), 0 (continuous law) or in (0, 1] s')
    return hold_s


def check_horizon(horizon_s: float, hold_s: float) -> float:
    """The horizon H (s) the held-period law inverts over: ``sampling.horizon_s``, or the
    hold Δ when it is −1; at least Δ (with a hold, Δ > 0)."""
    if horizon_s == -1.0 or hold_s == 0.0:
        return hold_s
    if not hold_s - 1e-12 <= horizon_s <= 1.0:
        raise ConfigError(f'sampling.horizon_s = {horizon_s!r} is out of range: must be -1 '
                          f'(the hold) or in [{hold_s!r}, 1] s (at least the hold)')
    return horizon_s
