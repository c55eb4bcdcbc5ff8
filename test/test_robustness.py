"""soft-arm-robustness: the model-error cases, the steady error, a tiny sweep run locally
and through a local Ray instance (the distributed engine of every sweep)."""
import csv

import numpy as np
import pytest

from soft_arm_control.core.runlog import RunLog
from soft_arm_control.studies import robustness, sweep
from soft_arm_sim.config.experiments import load_experiment


@pytest.fixture(scope='module')
def params():
    return load_experiment('planar_circle')


def test_cases_cover_each_kind_and_the_combination(params):
    cs = robustness.cases(params, 4)
    assert len(cs) == 1 + 4 * 4 + 4 and cs[0].kind == 'exact' and cs[0].plant == {}
    k = {(c.kind, round(c.error, 6)): c.plant for c in cs}
    assert k[('stiffness', -0.4)] == {'arm.stiffness': [pytest.approx(0.03)]}
    assert k[('damping', 0.25)] == {'arm.damping': [pytest.approx(0.00625)]}
    assert k[('mass', 0.2)] == {'arm.link_mass': pytest.approx(0.06)}
    assert k[('gain', -0.1)] == {'actuation.gain': [pytest.approx(0.9), pytest.approx(1.1)]}
    both = k[('combined', 1.0)]
    assert both['arm.stiffness'] == [pytest.approx(0.07)] and \
        both['actuation.gain'] == [pytest.approx(1.2), pytest.approx(0.8)]
    small = robustness.cases(params, 2, {'stiffness': 0.1}, ['stiffness'], combined=False)
    assert [round(c.error, 6) for c in small] == [0.0, -0.1, 0.1]


def test_engine_axis_repeats_every_case_on_each_plant_engine(params, tmp_path):
    cs = robustness.cases(params, 2, {'stiffness': 0.1}, ['stiffness'], combined=False,
                          engines=('prb', 'mujoco'))
    assert [(c.engine, round(c.error, 6)) for c in cs] == \
        [('prb', 0.0), ('prb', -0.1), ('prb', 0.1), ('mujoco', 0.0), ('mujoco', -0.1),
         ('mujoco', 0.1)]
    assert cs[0].plant == {} and cs[3].plant == {'sim.engine': 'mujoco'}
    assert cs[5].plant == {'arm.stiffness': [pytest.approx(0.055)], 'sim.engine': 'mujoco'}
    r = robustness.run_case((params, 0.05, 0.0), (cs[4], 'plain'))
    assert r.engine == 'mujoco' and not r.diverged and r.end_s > 0.04
    assert robustness.main(['planar_circle', '--out', str(tmp_path), '--engines', 'ode']) == 2


def test_steady_error_uses_the_reachable_late_samples():
    t = np.arange(0, 30, 0.01)
    xd = np.column_stack([np.where(t < 25, 0.5, 1.2), np.zeros_like(t)])  # out of reach late
    x = xd.copy()
    x[:, 1] = np.where(t < 20, 0.1, 0.002)
    z = np.zeros((len(t), 2))
    log = RunLog(t=t, q=z, v=z, x=x, xd=xd, vd=z, sigma=z, tau=z, cond=t, clamped=t > 25)
    med, mx = robustness.steady_error(log, 20.0)
    assert med == pytest.approx(0.002) and mx == pytest.approx(0.002)
    assert robustness.steady_error(log, 40.0) == (None, None)


def test_tiny_sweep_local_and_on_ray_agree(params, tmp_path):
    """K −40 %: the plain law diverges within 2 s, the compensated one does not; a local
    Ray instance gives the same results as the process pool."""
    cs = robustness.cases(params, 2, {'stiffness': 0.4}, ['stiffness'], combined=False)[:2]
    local = robustness.study(params, cs, duration=2.0, steady_from=1.0, jobs=2,
                             progress=None)
    got = {(r.kind, r.law): r for r in local}
    assert got[('stiffness', 'plain')].diverged and got[('stiffness', 'plain')].end_s < 2.0
    assert not got[('stiffness', 'compensated')].diverged
    assert got[('stiffness', 'compensated')].stiffness_rel == pytest.approx(0.6, rel=1e-2)
    try:
        on_ray = robustness.study(params, cs, duration=2.0, steady_from=1.0, jobs=2,
                                  engine='local', progress=None)
    finally:
        sweep.ray_shutdown()
    for a, b in zip(local, on_ray):
        assert (a.kind, a.law, a.diverged, a.end_s, a.steady_median_m, a.rms_m) == \
            (b.kind, b.law, b.diverged, b.end_s, b.steady_median_m, b.rms_m)
    text = robustness.table(local)
    assert '| exact |' in text and 'at 1.' in text
    robustness.write_csv(tmp_path / 'r.csv', local, 'tiny')
    rows = list(csv.DictReader(ln for ln in open(tmp_path / 'r.csv') if not ln.startswith('#')))
    assert len(rows) == 4 and rows[0]['law'] == 'plain'
    assert robustness.figure(local, tmp_path / 'r.png').stat().st_size > 10_000


def test_cli(tmp_path):
    out = tmp_path / 'rob'
    assert robustness.main(['planar_circle', '--out', str(out), '--duration', '0.3',
                            '--levels', '2', '--kinds', 'gain', '--no-combined',
                            '--jobs', '1']) == 0
    assert '| gain -20 % |' in (out / 'robustness.md').read_text()
    assert (out / 'robustness.png').is_file() and (out / 'robustness.csv').is_file()
    assert robustness.main(['planar_circle', '--out', str(out), '--kinds', 'colour']) == 2
    assert robustness.main(['planar_circle', '--out', str(out), '--max', 'mass']) == 2


def test_sweep_runs_in_task_order_with_a_progress_bar(capsys):
    import sys
    got = sweep.run_tasks(_square, [3, 1, 2], shared=10, jobs=2, progress=sys.stderr)
    assert got == [19, 11, 14]
    assert '3/3 100%' in capsys.readouterr().err
    assert sweep.run_tasks(_square, [4], shared=0, jobs=1, progress=None) == [16]


def _square(shared, x):
    return shared + x * x
