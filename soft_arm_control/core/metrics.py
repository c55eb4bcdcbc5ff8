"""Tracking metrics of a run, shared by the offline runner and the bag analysis.

The model-free yardstick is the ideal closed loop (26), ë + K_d ė + K_p e = 0,
e = x_d − x, integrated exactly (matrix exponential) from the run's own initial error
e(0) and error rate ė(0): the closer a run's error is to it, the more exact the
implementation.

What the paper claims — where the target is reachable the error obeys (26) and goes to
zero — is measured where it applies:

* **Reachable** samples: the target's distance from the base is at most R − w, the radius
  up to which the controller tracks the target unmodified (R = ``reach.clamp_ratio`` ×
  arm length, w = ``reach.blend_m``; beyond it the target is saturated and flagged, see
  :mod:`soft_arm_control.core.controller`), and no sample within ``metrics.reach_margin_s``
  (before or after) is beyond it.
* The **steady window**: reachable samples at t ≥ ``metrics.steady_start_s`` where the
  ideal error (26) of the run has decayed below ``metrics.ideal_tol_m`` and stays below it
  until the target next jumps (a step restarts (26)). There the ideal contributes at most
  ``ideal_tol_m``; what remains is the implementation's error. ``steady_error_median_m``,
  ``_p95_m``, ``_max_m`` are |e| over that window (None when the run has none, e.g. the
  paper's spatial gains settle only after ≈ 100 s).
* The **convergence time** ``convergence_time_s``: the first time after which |e| < 1 cm
  at every reachable sample (the out-of-reach stretches and their blends do not count).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from soft_arm_sim.config.params import Param

CONVERGENCE_TOL_M = 0.01   # "acquired": |e| < 1 cm

METRICS_PARAMS = [
    Param('metrics.ideal_tol_m', 1e-5, 'steady window: where the ideal error (26) stays '
          'below this, m', lo=0.0, hi=1.0),
    Param('metrics.steady_start_s', 0.0, 'steady window: not before this time from the '
          'run\'s start, s', lo=0.0),
    Param('metrics.reach_margin_s', 0.1, 'reachable: no sample beyond R − w within this '
          'time before or after, s', lo=0.0, hi=3600.0),
]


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


def reachable_mask(t: np.ndarray, xd: np.ndarray, radius_m: float,
                   margin_s: float = 0.0) -> np.ndarray:
    """True where |x_d| ≤ ``radius_m`` (m) and at every sample within ``margin_s`` (s)."""
    t = np.asarray(t, dtype=float)
    out = np.flatnonzero(np.linalg.norm(xd, axis=1) > radius_m)
    ok = np.ones(len(t), dtype=bool)
    if out.size and margin_s > 0:
        eps = 1e-6                                      # s: stamps rounded differently
        lo = np.searchsorted(t, t[out] - margin_s - eps, side='left')
        hi = np.searchsorted(t, t[out] + margin_s + eps, side='right')
        cover = np.zeros(len(t) + 1, dtype=int)        # interval union by difference array
        np.add.at(cover, lo, 1)
        np.add.at(cover, hi, -1)
        ok = np.cumsum(cover[:-1]) == 0
    ok[out] = False
    return ok


def settled_mask(ideal_norm: np.ndarray, jumps: np.ndarray | None, tol: float) -> np.ndarray:
    """True where |e_ideal| stays below ``tol`` (m) until the next target jump."""
    starts = [0] + ([] if jumps is None else
                    [int(i) for i in np.flatnonzero(np.linalg.norm(jumps, axis=1))])
    ends = starts[1:] + [len(ideal_norm)]
    out = np.zeros(len(ideal_norm), dtype=bool)
    for a, b in zip(starts, ends):
        if b > a:                                       # max over the rest of the segment
            out[a:b] = np.maximum.accumulate(ideal_norm[a:b][::-1])[::-1] < tol
    return out


def convergence_index(err: np.ndarray, reachable: np.ndarray, tol: float) -> int | None:
    """First index after which err < ``tol`` at every reachable sample, of which there
    must be one at least (None: never)."""
    bad = np.flatnonzero((err >= tol) & reachable)
    k = int(bad[-1]) + 1 if bad.size else 0
    return k if reachable[k:].any() else None


def tracking_metrics(t: np.ndarray, x: np.ndarray, xd: np.ndarray, edot0: np.ndarray,
                     Kp: np.ndarray, Kd: np.ndarray, reach_m: float,
                     tol: float = CONVERGENCE_TOL_M, vd: np.ndarray | None = None,
                     reachable_m: float | None = None, ideal_tol_m: float = 1e-5,
                     steady_start_s: float = 0.0, reach_margin_s: float = 0.0) -> dict:
    """The tracking metrics of one run (names as in ``metrics.json``; see the module doc).

    ``t`` (s), ``x`` tip and ``xd`` target (len(t)×m, m) sampled uniformly; ``edot0``
    = ẋ_d(0) − ẋ(0) (m/s); ``reach_m`` the arm length (``out_of_reach_fraction``: targets
    farther from the base); ``reachable_m`` the radius R − w up to which the target is
    tracked unmodified (default ``reach_m``); ``ideal_tol_m``, ``steady_start_s`` (s from
    t[0]) and ``reach_margin_s`` define the steady window and the reachable samples.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(xd) - np.asarray(x)
    err = np.linalg.norm(e, axis=1)
    jumps = target_jumps(t, xd, vd) if vd is not None else None
    e_ideal = ideal_error(t, e[0], np.asarray(edot0, dtype=float), Kp, Kd, jumps)
    reachable = reachable_mask(t, xd, reach_m if reachable_m is None else reachable_m,
                               reach_margin_s)
    steady = (reachable & (t - t[0] >= steady_start_s - 1e-12)
              & settled_mask(np.linalg.norm(e_ideal, axis=1), jumps, ideal_tol_m))
    k = convergence_index(err, reachable, tol)
    after = err[k:][reachable[k:]] if k is not None else np.array([])
    win = err[steady]

    def stat(fn):
        return float(fn(win)) if win.size else None
    return {
        'rms_error_m': rms(e),
        'ideal_rms_error_m': rms(e_ideal),
        'rms_deviation_from_ideal_m': rms(e - e_ideal),
        'max_deviation_from_ideal_m': float(np.max(np.linalg.norm(e - e_ideal, axis=1))),
        'convergence_time_s': None if k is None else float(t[k] - t[0]),
        'max_error_after_convergence_m': float(after.max()) if after.size else None,
        'steady_error_median_m': stat(np.median),
        'steady_error_p95_m': stat(lambda w: np.percentile(w, 95)),
        'steady_error_max_m': stat(np.max),
        'steady_start_s': float(t[steady][0] - t[0]) if win.size else None,
        'steady_fraction': float(steady.mean()),
        'reachable_fraction': float(reachable.mean()),
        'out_of_reach_fraction': float(np.mean(np.linalg.norm(xd, axis=1) > reach_m)),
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
