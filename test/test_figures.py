"""Figures of a short offline run (planar) and of a synthetic spatial run."""
import matplotlib.image as mpimg
import numpy as np
import pytest

from soft_arm_control.studies import experiment
from soft_arm_control.analysis.figures import (all_figures, comparison_figure, ideal_run_error,
                                      sigma_unit, snapshot_indices)
from soft_arm_control.core.metrics import rms
from soft_arm_control.core.runlog import RunLog
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import find_config
from soft_arm_sim.config.param_files import load_param_files
from soft_arm_sim.config.experiments import load_experiment


@pytest.fixture(scope='module')
def planar_log():
    return experiment.run(load_experiment('planar_circle'), 1.0)


def _png_ok(path):
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    # not a blank canvas: a plot has many distinct colours
    assert len(np.unique(img.reshape(-1, img.shape[2])[::50], axis=0)) > 20


def test_planar_figures(planar_log, tmp_path):
    paths = all_figures(planar_log, tmp_path)
    assert [p.name for p in paths] == ['snapshots.png', 'time_series.png', 'error.png']
    for p in paths:
        _png_ok(p)
    comp = comparison_figure({'a': planar_log, 'b': planar_log}, tmp_path / 'cmp.png')
    _png_ok(comp)


def test_ideal_error_is_the_metrics_yardstick(planar_log):
    e = ideal_run_error(planar_log)
    # starts at the run's own error and is the curve RunLog.metrics() measures against
    np.testing.assert_allclose(e[0], planar_log.xd[0] - planar_log.x[0], atol=1e-12)
    assert rms(e) == pytest.approx(planar_log.metrics()['ideal_rms_error_m'], rel=1e-12)
    # (26) with K_p = I, K_d = √2 I decays: after 1 s the error is smaller than at 0
    assert np.linalg.norm(e[-1]) < np.linalg.norm(e[0])


def test_sigma_units_and_snapshots(planar_log):
    assert sigma_unit({'synergy.family': 'jacobian'}) == 'N'
    assert sigma_unit({'synergy.family': 'cosine'}) == 'N·m'
    idx = snapshot_indices(planar_log, 12)
    assert idx[0] == 0 and idx[-1] == len(planar_log) - 1 and len(idx) == 12


def test_spatial_snapshots(tmp_path):
    params = load_param_files([find_config('arm_spatial')], 'any')
    arm = ArmModel(params)
    N = 50
    t = np.arange(N) * 0.02
    q = np.outer(np.sin(t), np.resize([0.05, -0.03], arm.n))
    x = np.array([arm.tip(qi) for qi in q])
    xd = x + 0.01
    log = RunLog(t=t, q=q, v=np.zeros_like(q), x=x, xd=xd, vd=np.zeros_like(x),
                 sigma=np.ones((N, 3)), tau=0.1 * q, cond=np.ones(N),
                 clamped=np.zeros(N, dtype=bool), params=params)
    for p in all_figures(log, tmp_path):
        _png_ok(p)


def test_ideal_error_restarts_at_target_steps(tmp_path):
    params = load_experiment('planar_step', {'trajectory.times': [0.0, 0.4, 0.6, 0.8]})
    log = experiment.run(params, 1.0)
    e = ideal_run_error(log)
    assert rms(e) == pytest.approx(log.metrics()['ideal_rms_error_m'], rel=1e-12)
    # at the step at 0.4 s the ideal error jumps by the target's jump (≈ 0.5 m)
    k = int(round(0.4 / (log.t[1] - log.t[0])))
    jump = np.linalg.norm(log.xd[k] - log.xd[k - 1])
    assert jump > 0.4 and np.linalg.norm(e[k] - e[k - 1]) == pytest.approx(jump, rel=0.01)
    _png_ok(all_figures(log, tmp_path)[2])


def test_error_figure_draws_the_steady_band(tmp_path):
    """A synthetic planar run: (26) from 0.1 m plus a 0.2-mm residual; the error figure's
    legend carries the steady band with the metrics' figures."""
    import matplotlib.pyplot as plt
    from soft_arm_control.analysis.figures import _steady_band
    from soft_arm_control.core.metrics import ideal_error
    params = {**load_experiment('planar_circle'), 'gains.kd': [2.0]}
    arm = ArmModel(params)
    N = 20000
    t = np.arange(N) * 1e-3
    xd = np.tile([0.5, 0.5], (N, 1))
    e = ideal_error(t, np.array([0.1, 0.0]), np.zeros(2), np.eye(2), 2 * np.eye(2))
    x = xd - e - [0.0, 2e-4]
    q = np.zeros((N, arm.n))
    log = RunLog(t=t, q=q, v=q, x=x, xd=xd, vd=np.zeros_like(x), sigma=np.zeros((N, 2)),
                 tau=q, cond=np.ones(N), clamped=np.zeros(N, dtype=bool), params=params)
    m = log.metrics(arm)
    assert m['steady_error_median_m'] == pytest.approx(2e-4, abs=1e-5)
    fig, ax = plt.subplots()
    _steady_band(ax, log, log.metric_inputs(arm))
    labels = [c.get_label() for c in ax.collections]
    plt.close(fig)
    assert any(f'median {1e3 * m["steady_error_median_m"]:.3g}' in lab for lab in labels)
    _png_ok(all_figures(log, tmp_path)[2])
