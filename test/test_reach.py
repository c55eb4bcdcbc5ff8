"""Reachability study on a tiny grid: physical facts of the planar arm from rest."""
import csv

import numpy as np
import pytest


from soft_arm_control.studies import reach, reach_report
from soft_arm_sim.config.experiments import load_experiment


@pytest.fixture(scope='module')
def params():
    return load_experiment('planar_circle')


CRIT = reach.Criterion(horizon=8.0, hold=0.5)


def test_grid_is_the_half_disc():
    pts = reach.half_disc_grid(0.1)
    assert len(pts) >= 100
    assert np.all(pts[:, 1] >= 0) and np.all(np.hypot(*pts.T) <= 1.0 + 1e-9)
    assert any(np.allclose(p, [0.5, 0.5]) for p in pts)
    assert len(reach.half_disc_grid(0.125)) >= 100


def test_tiny_study(params, tmp_path):
    points = np.array([[0.5, 0.5], [0.5, 0.0]])
    outcomes, paths = reach.study(params, points, ['identity', 'ramp'], CRIT, jobs=2,
                                  progress=None)
    got = {(o.x, o.y, o.synergy): o for o in outcomes}
    base = got[(0.5, 0.5, 'identity')]
    # the fully actuated baseline reaches (0.5, 0.5) from rest: the ideal (26) error from
    # |e(0)| = 0.71 m with K_p = 1, K_d = √2 falls below 1 cm after ≈ 6.5 s
    assert base.reached and 5.0 < base.time_to_1cm_s < 8.0 and base.final_error_m < 0.01
    assert np.linalg.norm(paths[outcomes.index(base)][-1] - [0.5, 0.5]) < 0.01
    # on the x axis the error points along the straight (singular) arm: σ = 0 by symmetry,
    # the arm never moves, the run stalls and the target is not reached
    for syn in ('identity', 'ramp'):
        axis = got[(0.5, 0.0, syn)]
        assert not axis.reached and axis.stalled and axis.max_abs_sigma < 1e-9
        assert axis.final_error_m == pytest.approx(0.5, abs=1e-9)
    reach_report.write_csv(tmp_path / 'reach.csv', outcomes, CRIT, 'planar_circle')
    lines = (tmp_path / 'reach.csv').read_text().splitlines()
    assert lines[0].startswith('#') and 'reached =' in lines[0]
    rows = list(csv.DictReader(line for line in lines if not line.startswith('#')))
    assert len(rows) == 4 and set(rows[0]) >= set(reach_report.CSV_FIELDS)
    table = reach_report.fraction_table(outcomes)
    assert '| identity | 1 | 2 | 0.50 |' in table
    assert reach_report.read_csv(tmp_path / 'reach.csv') == outcomes
    np.savez(tmp_path / 'reach.npz', **{f'path_{i}': p for i, p in enumerate(paths)})
    assert reach_report.replot(tmp_path) == table
    assert (tmp_path / 'reach.png').stat().st_size > 10_000


def test_sigma_bound_rejects_a_large_command(params):
    """A bound on |σ| below the run's own peak turns a reached run into not reached (the
    bound is a verdict on the run, it does not change the run)."""
    free, _ = reach.run_target(params, (0.5, 0.5), 'identity', CRIT)
    bound = reach.Criterion(horizon=8.0, hold=0.5, sigma_max=0.5 * free.max_abs_sigma)
    capped, _ = reach.run_target(params, (0.5, 0.5), 'identity', bound)
    assert free.reached and not capped.reached
    assert capped.max_abs_sigma == pytest.approx(free.max_abs_sigma, rel=1e-12)


def test_cli_rejects_bad_arguments(tmp_path):
    assert reach.main(['--spacing', '-1', '--out', str(tmp_path)]) == 2
    assert reach.main(['--set', 'gains.kp=[-1]', '--synergies', 'identity', '--spacing', '2',
                       '--out', str(tmp_path), '--jobs', '1', '--horizon', '0.01']) == 2
