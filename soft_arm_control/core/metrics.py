"""Tracking metrics of a run, shared by the offline runner and the bag analysis.

The model-free yardstick is the ideal closed loop (26), ë + K_d ė + K_p e = 0,
e = x_d − x, integrated exactly (matrix exponential) from the run's own initial error
e(0) and error rate ė(0): the closer a run's error is to it, the more exact the
implementation.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

CONVERGENCE_TOL_M = 0.01   # "acquired": |e| < 1 cm


def target_jumps(t: np.ndarray, xd: np.ndarray, vd: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Jumps of the target not explained by its velocity (len(t)×m, m; 0 where smooth).

    Sample k holds x_d(t_k) − x_d(t_{k−1}) − ½(ẋ_d(t_{k−1}) + ẋ_d(t_k))Δt when that exceeds
    ``tol`` (a step target); a smooth target leaves O(Δt³) residues below it."""
    t, xd, vd = (np.asarray(a, dtype=float) for a in (t, xd, vd))
    out = np.zeros_like(xd)
    if len(t) > 1:
        r = np.diff(xd, axis=0) - 0.5 * (vd[1:] + vd[:-1]) * np.diff(t)[:, None]
        big = np.linalg.norm(r, axis=1) > tol
        out[1:][big] = r[big]
    return out


def ideal_error(t: np.ndarray, e0: np.ndarray, edot0: np.ndarray, Kp: np.ndarray,
                Kd: np.ndarray, jumps: np.ndarray | None = None) -> np.ndarray:
    """e(t) of eq. (26) at the times ``t`` (s, increasing), len(t)×m, m.

    ``jumps`` (see :func:`target_jumps`) are added to e where the target steps: (26) holds
    between the steps and restarts from the jumped error at each one."""
    t = np.asarray(t, dtype=float)
    m = len(e0)
    A = np.block([[np.zeros((m, m)), np.eye(m)], [-Kp, -Kd]])
    z = np.concatenate([e0, edot0])
    out = np.empty((len(t), m))
    cache: dict[float, np.ndarray] = {}
    prev = t[0]
    for i, ti in enumerate(t):
        dt = round(float(ti - prev), 12)
        if dt:
            if dt not in cache:
                cache[dt] = expm(A * dt)
            z = cache[dt] @ z
        if jumps is not None:
            z[:m] += jumps[i]
        out[i] = z[:m]
        prev = ti
    return out


def rms(err: np.ndarray) -> float:
    """Root mean square of the error norm over the samples, m."""
    return float(np.sqrt(np.mean(np.sum(np.asarray(err) ** 2, axis=1))))


def tracking_metrics(t: np.ndarray, x: np.ndarray, xd: np.ndarray, edot0: np.ndarray,
                     Kp: np.ndarray, Kd: np.ndarray, reach_m: float,
                     tol: float = CONVERGENCE_TOL_M, vd: np.ndarray | None = None) -> dict:
    """The tracking metrics of one run (names as in ``metrics.json``).

    ``t`` (s), ``x`` tip and ``xd`` target (len(t)×m, m) sampled uniformly; ``edot0``
    = ẋ_d(0) − ẋ(0) (m/s); ``reach_m`` the arm length: a target farther from the base
    is out of reach. ``convergence_time_s`` is the first time after which |e| < ``tol``
    at every sample where the target is reachable (None if never).
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(xd) - np.asarray(x)
    err = np.linalg.norm(e, axis=1)
    e_ideal = ideal_error(t, e[0], np.asarray(edot0, dtype=float), Kp, Kd,
                          target_jumps(t, xd, vd) if vd is not None else None)
    reachable = np.linalg.norm(xd, axis=1) <= reach_m
    bad = np.flatnonzero((err >= tol) & reachable)
    if bad.size == 0:
        k = 0
    elif bad[-1] + 1 < len(t):
        k = bad[-1] + 1
    else:
        k = None
    after = err[k:][reachable[k:]] if k is not None else np.array([])
    return {
        'rms_error_m': rms(e),
        'ideal_rms_error_m': rms(e_ideal),
        'rms_deviation_from_ideal_m': rms(e - e_ideal),
        'max_deviation_from_ideal_m': float(np.max(np.linalg.norm(e - e_ideal, axis=1))),
        'convergence_time_s': None if k is None else float(t[k] - t[0]),
        'max_error_after_convergence_m': float(after.max()) if after.size else None,
        'out_of_reach_fraction': float(1.0 - reachable.mean()),
        'final_error_m': float(err[-1]),
        'duration_s': float(t[-1] - t[0]) + (float(t[1] - t[0]) if len(t) > 1 else 0.0),
    }


def error_norms(x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """|x_d − x| per sample, m."""
    return np.linalg.norm(np.asarray(xd) - np.asarray(x), axis=1)


def finite_or_none(value):
    """JSON-friendly number: inf/NaN become None."""
    if value is None:
        return None
    return float(value) if math.isfinite(value) else None
