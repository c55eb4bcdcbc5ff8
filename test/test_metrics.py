"""The model-free yardstick: the ideal error (26) and the tracking metrics."""
import numpy as np

import pytest
from scipy.optimize import brentq

from soft_arm_control.core.metrics import (ideal_error, reachable_mask, target_jumps,
                                           tracking_metrics)

KP, KD = np.eye(2), 2 * np.eye(2)          # critically damped: e(t) = e0 (1 + t) e^-t


def circle_run(N=40000, dt=1e-3, e0=0.1):
    """A target on a circle of radius 0.49 m about (0.5, 0): beyond 0.975 m from the base
    for |t mod 2π| < 0.287 s. The tip: the ideal error (26) from e(0) = (e0, 0), plus a
    known residual: 0.2 mm at reachable samples, 0.5 mm at one of them, 30 mm where the
    target is beyond R − w = 0.975 m and 20 mm within 0.095 s of that."""
    t = np.arange(N) * dt
    xd = np.c_[0.5 + 0.49 * np.cos(t), np.zeros(N)]
    vd = np.c_[-0.49 * np.sin(t), np.zeros(N)]
    r = np.linalg.norm(xd, axis=1)
    ideal = ideal_error(t, np.array([e0, 0.0]), vd[0], KP, KD)
    near = np.zeros(N, dtype=bool)
    for k in np.flatnonzero(r > 0.975):
        near[max(0, k - 95):k + 96] = True
    res = np.where(r > 0.975, 0.03, np.where(near, 0.02, 2e-4))
    spike = 30000
    assert not near[spike]
    res[spike] = 5e-4
    x = xd - ideal - res[:, None] * np.array([0.0, 1.0])
    return t, x, xd, vd, r, near


def test_ideal_error_solves_26():
    t = np.arange(3000) * 1e-3
    Kp, Kd = np.eye(2), np.sqrt(2) * np.eye(2)
    e = ideal_error(t, np.array([0.3, -0.1]), np.array([0.0, 0.2]), Kp, Kd)
    de = np.gradient(e, t, axis=0)
    dde = np.gradient(de, t, axis=0)
    resid = dde + de @ Kd.T + e @ Kp.T
    assert np.abs(resid[5:-5]).max() < 1e-5


def test_ideal_restarts_at_target_steps_only():
    t = np.arange(4000) * 1e-3
    xd = np.where(t[:, None] < 2.0, [0.5, 0.5], [0.2, 0.7])
    jumps = target_jumps(t, xd, np.zeros_like(xd))
    assert np.count_nonzero(np.linalg.norm(jumps, axis=1)) == 1
    assert np.allclose(jumps[2000], [-0.3, 0.2])
    smooth = np.c_[np.sin(t), np.cos(t)]
    assert not np.any(target_jumps(t, smooth, np.c_[np.cos(t), -np.sin(t)]))


def test_tracking_metrics_of_a_perfect_run():
    t = np.arange(8000) * 1e-3
    xd = np.tile([0.5, 0.5], (8000, 1))
    Kp, Kd = np.eye(2), 2 * np.eye(2)
    x = xd - ideal_error(t, np.array([0.1, 0.0]), np.zeros(2), Kp, Kd)
    m = tracking_metrics(t, x, xd, np.zeros(2), Kp, Kd, 1.0, vd=np.zeros_like(xd))
    assert m['rms_deviation_from_ideal_m'] < 1e-12
    assert abs(m['rms_error_m'] - m['ideal_rms_error_m']) < 1e-12
    assert 3.8 < m['convergence_time_s'] < 4.0          # 0.1 (1 + t) e^-t = 0.01
    assert m['out_of_reach_fraction'] == 0.0
    assert m['steady_error_median_m'] is None           # (26) is at 10 µm only at 11.8 s
    m = tracking_metrics(t, x, xd, np.zeros(2), Kp, Kd, 1.0, vd=np.zeros_like(xd),
                         ideal_tol_m=1e-3)
    assert 6.6 < m['steady_start_s'] < 6.7 and m['steady_error_max_m'] < 1e-3


def test_steady_error_where_reachable_once_26_has_decayed():
    t, x, xd, vd, r, near = circle_run()
    m = tracking_metrics(t, x, xd, vd[0] - 0.0, KP, KD, 1.0, vd=vd, reachable_m=0.975,
                         ideal_tol_m=1e-5, reach_margin_s=0.1)
    # the window opens where 0.1 (1 + t) e^-t = 1e-5 (and no unreachable sample is near)
    t_settle = brentq(lambda s: 0.1 * (1 + s) * np.exp(-s) - 1e-5, 1.0, 30.0)
    assert t_settle <= m['steady_start_s'] < t_settle + 0.3
    assert m['steady_error_median_m'] == pytest.approx(2e-4, abs=1e-5)
    assert m['steady_error_p95_m'] == pytest.approx(2e-4, abs=1e-5)
    assert m['steady_error_max_m'] == pytest.approx(5e-4, abs=1e-5)
    assert m['reachable_fraction'] == pytest.approx(np.mean(~near), abs=3e-3)
    assert m['out_of_reach_fraction'] == 0.0                   # never beyond the 1 m arm
    late = tracking_metrics(t, x, xd, vd[0], KP, KD, 1.0, vd=vd, reachable_m=0.975,
                            steady_start_s=35.0, reach_margin_s=0.1)
    assert late['steady_start_s'] >= 35.0
    assert late['steady_error_max_m'] == pytest.approx(2e-4, abs=1e-5)   # the spike is at 30 s
    k = 5000                                                   # 5 s: (26) still at 4 mm
    never = tracking_metrics(t[:k], x[:k], xd[:k], vd[0], KP, KD, 1.0, vd=vd[:k])
    assert never['steady_error_median_m'] is None and never['steady_start_s'] is None


def test_convergence_time_ignores_out_of_reach_windows_and_blends():
    """|e| < 1 cm from 0.1 (1 + t) e^-t = 0.01 on, except beyond R − w and near it (30 mm,
    20 mm): the convergence time is that instant, not the last out-of-reach stretch."""
    t, x, xd, vd, r, near = circle_run()
    m = tracking_metrics(t, x, xd, vd[0], KP, KD, 1.0, vd=vd, reachable_m=0.975,
                         reach_margin_s=0.1)
    t_1cm = brentq(lambda s: 0.1 * (1 + s) * np.exp(-s) - 0.01, 1.0, 10.0)
    assert m['convergence_time_s'] == pytest.approx(t_1cm, abs=2e-3)
    assert m['max_error_after_convergence_m'] < 0.01
    naive = tracking_metrics(t, x, xd, vd[0], KP, KD, 1.0, vd=vd)     # reachable: r ≤ 1 m
    assert naive['convergence_time_s'] > 37.0                          # the last blend


def test_reachable_mask_margin():
    t = np.arange(10) * 0.1
    xd = np.zeros((10, 2))
    xd[5, 0] = 2.0
    assert list(reachable_mask(t, xd, 1.0)) == [True] * 5 + [False] + [True] * 4
    assert list(reachable_mask(t, xd, 1.0, 0.15)) == [True] * 4 + [False] * 3 + [True] * 3
