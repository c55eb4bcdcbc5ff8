"""The state estimator's linear algebra, in place and on LAPACK/BLAS (no ROS).

:class:`Covariance` holds the filter's P (2n × 2n) with work buffers of its own, so a
period costs no allocation of a 2n × 2n array:

* prediction P ← F P Fᵀ + s Q, two BLAS products into the buffers;
* update with ν (d), H (d × 2n, or the d indices of x that H selects) and R = diag(r):
  S = H P Hᵀ + R factorised once (Cholesky, S = L Lᵀ), W = L⁻¹ H P by one triangular
  solve, x ← x + Wᵀ L⁻¹ ν, P ← P − Wᵀ W (one symmetric rank-d product: P stays
  symmetric) — the Joseph-free form of the Kalman update P − P Hᵀ S⁻¹ H P with one
  factorisation and no gain formed; νᵀ S⁻¹ ν = |L⁻¹ ν|² per sample kind from
  S⁻¹ ν = L⁻ᵀ L⁻¹ ν.

An update that selects x's components (the joints suite) takes P's rows by index (no
product with the identity); selecting as many as x has means all of them, in order.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

from soft_arm_sim.plant.integrator import Divergence


class Covariance:
    """P (``P0`` copied) and the prediction / update on it."""

    def __init__(self, P0: np.ndarray):
        self.P = np.array(P0, dtype=float)
        self._T = np.empty_like(self.P)

    def copy(self) -> np.ndarray:
        """A copy of P (kept in the history)."""
        return self.P.copy()

    def set(self, P: np.ndarray) -> None:
        """P ← ``P`` (copied into the buffer)."""
        self.P[...] = P

    def predict(self, F: np.ndarray, Q: np.ndarray, q_scale: float = 1.0,
                periods: int = 1) -> None:
        """P ← F P Fᵀ + q_scale Q, ``periods`` times."""
        P, T = self.P, self._T
        for _ in range(periods):
            np.matmul(F, P, out=T)
            np.matmul(T, F.T, out=P)
            if q_scale == 1.0:
                P += Q
            else:
                P += q_scale * Q
        P += P.T                                              # symmetric to rounding
        P *= 0.5

    def update(self, x: np.ndarray, nu: np.ndarray, H: np.ndarray, r: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
        """The Kalman update of ``x`` (a new array) and of P (in place); returns
        (x⁺, S⁻¹ν). ``H``: d × 2n, or the indices of x it selects."""
        P = self.P
        if H.ndim == 1:
            PHt = P if H.size == P.shape[0] else P[:, H]      # all of x, in order
            S = P.copy() if PHt is P else PHt[H]
        else:
            PHt = P @ H.T
            S = H @ PHt
        S.flat[::S.shape[0] + 1] += r                         # + R (diagonal)
        L, info = lapack.dpotrf(S, lower=1, clean=0, overwrite_a=1)
        if info != 0:
            raise Divergence('estimator: innovation covariance not positive definite')
        e, _ = lapack.dtrtrs(L, nu, lower=1)                  # L⁻¹ ν
        W, _ = lapack.dtrtrs(L, PHt.T, lower=1)               # L⁻¹ H P
        x = x + W.T @ e
        P -= W.T @ W                                          # a rank-d syrk: symmetric
        Sinv_nu, _ = lapack.dtrtrs(L, e, lower=1, trans=1)    # L⁻ᵀ L⁻¹ ν
        self.last = (L, W, e)                                 # for a bias filter beside it
        return x, Sinv_nu

    def whiten(self, M: np.ndarray) -> np.ndarray:
        """L⁻¹ M with the last update's factor S = L Lᵀ."""
        return lapack.dtrtrs(self.last[0], M, lower=1)[0]


def white_acceleration(n: int, density2: float, T: float) -> np.ndarray:
    """Q (2n × 2n) of (q, q̇) over a period T (s) of white joint acceleration of
    density² ``density2`` (rad² s⁻³ per joint)."""
    Q = np.zeros((2 * n, 2 * n))
    i = np.arange(n)
    Q[i, i], Q[i, n + i] = density2 * T ** 3 / 3, density2 * T ** 2 / 2
    Q[n + i, i], Q[n + i, n + i] = density2 * T ** 2 / 2, density2 * T
    return Q
