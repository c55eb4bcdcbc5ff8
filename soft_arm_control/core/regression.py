"""Regularised least squares with exponential forgetting, in information form (no ROS).

The estimator of :mod:`~soft_arm_control.core.adaptation`: samples (A, b) arrive at times
t; the data term is Σ λ(t) |A x − b|² with λ = exp(−age / memory), kept as Φ = Σ λ AᵀA
(upper triangle), r = Σ λ Aᵀb, c = Σ λ |b|²; the estimate is the MAP solution with the
prior x₀ of weight γ: (Φ + γI) x = r + γ x₀.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import blas, lapack


class ForgettingLeastSquares:
    """Φ, r, c of P unknowns with ``memory_s`` of forgetting and prior ``x0`` of weight
    ``gamma`` (the square of a residual, N²·m² for torques)."""

    def __init__(self, P: int, memory_s: float, gamma: float, x0: np.ndarray):
        self.P, self.memory, self.gamma, self.x0 = P, memory_s, gamma, x0
        self.Phi, self.r, self.c = np.zeros((P, P)), np.zeros(P), 0.0
        self._gammaI = gamma * np.eye(P)
        self.samples = 0
        self._t = 0.0

    def add(self, A: np.ndarray, b: np.ndarray, t: float) -> None:
        """One sample (rows A, right-hand side b) at time t (s); older data decay."""
        lam = math.exp(-(t - self._t) / self.memory) if self.samples else 1.0
        self._t = t
        self.Phi = blas.dsyrk(1.0, A, beta=lam, c=self.Phi, trans=1, lower=0, overwrite_c=1)
        self.r *= lam
        self.r += A.T @ b
        self.c = lam * self.c + float(b @ b)
        self.samples += 1

    def information(self) -> np.ndarray:
        """Φ = Σ λ AᵀA (P×P, symmetric; the data's information about x)."""
        return np.triu(self.Phi) + np.triu(self.Phi, 1).T

    def misfit(self, x: np.ndarray) -> float:
        """Σ λ |A x − b|² over the data."""
        Phix = blas.dsymv(1.0, self.Phi, x, lower=0)          # Φ x from its upper triangle
        return float(x @ Phix - 2.0 * x @ self.r + self.c)

    def solve(self) -> np.ndarray:
        """The MAP estimate (NaN if Φ + γI is not positive definite)."""
        H = self.Phi + self._gammaI                            # upper triangle used
        s = 1.0 / np.sqrt(np.diag(H))                          # Jacobi scaling
        c, info = lapack.dpotrf(H * np.outer(s, s), lower=0, clean=0)
        if info != 0:
            return np.full(self.P, np.nan)
        return s * lapack.dpotrs(c, s * (self.r + self.gamma * self.x0), lower=0)[0]
