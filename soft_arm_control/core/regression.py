"""Instrumental-variable least squares with exponential forgetting and a prior (no ROS).

The estimator of :mod:`~soft_arm_control.core.adaptation`: samples (A, Z, b) arrive at
times t — rows A, their instrument Z (the same rows with independently measured noise,
:mod:`~soft_arm_control.core.momentum`), right-hand side b; with λ = exp(−age / memory)
the data are kept as Φ = Σ λ ZᵀA and r = Σ λ Zᵀb, and the estimate is the MAP solution
with the prior x₀ of weight γ: (Φ + γI) x = r + γ x₀. With Z = A this is regularised least
squares; with an instrument whose noise is independent of A's, E[ZᵀA] is the noise-free
information, so noise on the regressors does not bias the estimate (errors in variables).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas, lapack


class ForgettingRegression:
    """Φ, r of ``n_x`` unknowns with ``memory_s`` of forgetting and prior ``x0`` of weight
    ``gamma`` (the square of a residual, N²·m² for torques)."""

    def __init__(self, n_x: int, memory_s: float, gamma: float, x0: np.ndarray,
                 prior_rel: float = math.inf):
        self.n_x, self.memory, self.gamma, self.x0 = n_x, memory_s, gamma, x0
        self.prior_rel = prior_rel
        self.samples = 0
        self.reset()

    def reset(self) -> None:
        """Forget every sample (the prior alone)."""
        self.Phi, self.r = np.zeros((self.n_x, self.n_x)), np.zeros(self.n_x)
        self.AA, self.rA = np.zeros((self.n_x, self.n_x)), np.zeros(self.n_x)
        self.c, self.w = 0.0, 0.0
        self.samples, self._t = 0, 0.0
        self.noise = 0.0                     # mean squared residual per row at the last solve

    def add(self, A: np.ndarray, Z: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
        """One sample at time t (s); older data decay. Returns its ZᵀA (n_x × n_x)."""
        lam = math.exp(-(t - self._t) / self.memory) if self.samples else 1.0
        self._t = t
        ZA = Z.T @ A
        self.Phi *= lam
        self.Phi += ZA
        self.r *= lam
        self.r += Z.T @ b
        self.AA = blas.dsyrk(1.0, A, beta=lam, c=self.AA, trans=1, lower=0, overwrite_c=1)
        self.rA *= lam
        self.rA += A.T @ b
        self.c = lam * self.c + float(b @ b)
        self.w = lam * self.w + b.size
        self.samples += 1
        return ZA

    def misfit(self, x: np.ndarray) -> float:
        """Σ λ |A x − b|² over the data (N²·m²)."""
        return float(x @ blas.dsymv(1.0, self.AA, x, lower=0) - 2.0 * x @ self.rA + self.c)

    def information(self) -> np.ndarray:
        """The symmetric part of Φ (n_x × n_x; the data's information about x)."""
        return 0.5 * (self.Phi + self.Phi.T)

    def solve(self, t: float | None = None, extra: 'ForgettingRegression | None' = None
              ) -> np.ndarray:
        """The MAP estimate (NaN if singular); ``extra``: another estimator's data added,
        decayed by its own memory to time t (s). The prior's weight is γ plus the data's
        own noise: the mean squared residual per row of a first solve over
        ``prior_rel``² (the nominal model trusted to ± prior_rel a priori), so directions
        the data determine no better than their noise stay at the prior."""
        Phi, r = self.Phi, self.r
        if extra is not None and extra.samples:
            lam = math.exp(-max(t - extra._t, 0.0) / extra.memory)
            Phi, r = Phi + lam * extra.Phi, r + lam * extra.r
        x = self._solve(Phi, r, self.gamma)
        if self.samples and self.w > 0 and math.isfinite(self.prior_rel):
            self.noise = max(self.misfit(x), 0.0) / self.w if np.all(np.isfinite(x)) else 0.0
            x = self._solve(Phi, r, self.gamma + self.noise / self.prior_rel ** 2)
        return x

    def _solve(self, Phi, r, gamma) -> np.ndarray:
        H = Phi + gamma * np.eye(self.n_x)
        s = 1.0 / np.sqrt(np.maximum(np.abs(np.diag(H)), 1e-300))    # Jacobi scaling
        _, _, x, info = lapack.dgesv(H * np.outer(s, s), s * (r + gamma * self.x0))
        if info != 0 or not np.all(np.isfinite(x)):
            return np.full(self.n_x, np.nan)
        return s * x
