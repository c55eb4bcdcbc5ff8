"""The model-free yardstick: the ideal error (26) and the tracking metrics."""
import numpy as np

from soft_arm_control.core.metrics import ideal_error, target_jumps, tracking_metrics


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
    assert 3.8 < m['convergence_time_s'] < 4.0          # 0.1 (1 + t) e^-t = 0.01 and m['out_of_reach_fraction'] == 0.0
