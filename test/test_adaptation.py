"""Model error and online identification: the plant differs from the controller's model.

Physical facts of the planar circle (27) on 12-s offline runs; the tracking window is
t ≥ 9 s where the target is within 0.97 m (the tip has converged and left the reach limit).
"""
import json

import numpy as np
import pytest

from soft_arm_control.core.adaptation import Adaptation, zero_sum_basis
from soft_arm_control.studies import experiment
from soft_arm_sim.arm.arm_model import ArmModel, plant_params
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.arm.synergies import Synergy, actuation_gain
from soft_arm_sim.config.experiments import load_experiment

DURATION = 12.0
COMBINED = {'arm.stiffness': [0.06], 'arm.damping': [0.0035], 'arm.link_mass': 0.06,
            'actuation.gain': [1.1, 0.9]}          # K +20 %, D −30 %, mass +20 %, g ±10 %


def window_error(log, t0: float = 9.0) -> np.ndarray:
    """|x_d − x| from ``t0`` s on where the target is in reach (m)."""
    sel = (log.t >= t0) & (np.linalg.norm(log.xd, axis=1) <= 0.97)
    assert sel.sum() > 500 and not log.diverged
    return np.linalg.norm(log.xd - log.x, axis=1)[sel]


def circle(compensated: bool, plant: dict | None = None):
    params = load_experiment('planar_circle', {'adaptation.enabled': compensated}, plant)
    return experiment.closed_loop(params, DURATION)


@pytest.fixture(scope='module')
def plain_exact():
    return circle(False)[0]


def test_exact_model_compensation_changes_nothing_measurable(plain_exact):
    log, law = circle(True)
    assert law.samples > 1000 and len(law.history) > 100    # it did identify ...
    # ... and found nothing the rows can resolve: the model in force explains the held-out
    # data to their own accuracy (adaptation.residual_floor), so nothing was applied
    assert law.refits == 0 and law.estimates()['rejected_explained'] > 0
    est = law.values()
    np.testing.assert_allclose(est['stiffness'], 0.05, rtol=1e-4)
    np.testing.assert_allclose(est['gain'], 1.0, atol=1e-5)
    a, b = window_error(plain_exact), window_error(log)
    assert abs(np.median(a) - np.median(b)) < 2e-5 and np.median(b) < 1e-3
    assert np.max(np.abs(log.x - plain_exact.x)) < 5e-4
    assert abs(log.metrics()['rms_error_m'] / plain_exact.metrics()['rms_error_m'] - 1) < 0.002


def test_mismatched_plant_tracks_below_1mm_and_identifies_it():
    plain, _ = circle(False, COMBINED)
    err = window_error(plain)
    assert np.median(err) > 0.05                     # the paper's law: centimetres off
    log, law = circle(True, COMBINED)
    err = window_error(log, 11.0)        # validated steps of ≤ 10 %: converged by 11 s
    assert np.median(err) < 1e-3 and np.max(err) < 2e-3
    est = law.values()
    np.testing.assert_allclose(est['stiffness'], 0.06, rtol=1e-3)
    np.testing.assert_allclose(est['damping'], 0.0035, rtol=1e-2)
    np.testing.assert_allclose(est['gain'], [1.1, 0.9], rtol=1e-3)
    assert np.mean(est['link_scale']) == pytest.approx(1.2, rel=1e-2)
    # the estimates are published as a flat dict and recorded per refit
    flat = law.estimates()
    assert flat['stiffness_rel_mean'] == pytest.approx(1.2, rel=1e-3)
    assert flat['gain_0'] == pytest.approx(1.1, rel=1e-3) and flat['refits'] > 10
    times = [t for t, applied, _ in law.history if applied]
    # the first validated estimate at 156 ms, on the ControllerLoop and on a loop of its own
    # alike (the start-up's candidate has two held-out periods; docs/robustness.md)
    assert times[0] <= 0.2


def test_stiffness_error_alone_converges_below_1mm():
    log, law = circle(True, {'arm.stiffness': [0.04]})       # K −20 %: the plain law diverges
    assert np.median(window_error(log, 11.0)) < 1e-3
    np.testing.assert_allclose(law.values()['stiffness'], 0.04, rtol=1e-3)


def test_unexcited_parameters_keep_their_prior():
    """A constant target: once at rest, q̇ = q̈ = 0 carry no information about D or the
    inertia; the estimates stay near nominal and the tip is no worse than the plain law's."""
    over = {'trajectory.type': 'point', 'trajectory.point': [0.6, 0.5]}
    p = load_experiment('planar_circle', over)
    log, law = experiment.closed_loop(p, 10.0)
    plain = experiment.run({**p, 'adaptation.enabled': False}, 10.0)
    est = law.values()
    assert np.all(np.abs(est['damping'] / 0.005 - 1) < 0.05)
    assert np.all(np.abs(est['link_scale'] - 1) < 0.05)
    e, e0 = (float(np.linalg.norm(lg.xd[-1] - lg.x[-1])) for lg in (log, plain))
    assert e < max(1.05 * e0, 1e-4)


def test_plain_law_is_one_switch_away():
    p = load_experiment('planar_circle', {'adaptation.enabled': False})
    law = Adaptation(ArmModel(p), p)
    q, v = np.full(20, 0.05), np.zeros(20)
    for k in range(200):
        assert law.update(k * 1e-3, q, v, np.ones(2)) is False
    assert law.samples == 0 and law.estimates()['enabled'] == 0.0
    direct = law.controller.command(q, v, np.array([0.7, 0.3]))
    assert np.array_equal(law.command(0.2, q, v, np.array([0.7, 0.3])).sigma, direct.sigma)


def test_bad_adaptation_config_names_the_key():
    p = load_experiment('planar_circle')
    for over, key in (({'adaptation.estimate': ['stiffness', 'mass']}, 'adaptation.estimate'),
                      ({'adaptation.bounds': [1.5, 2.0]}, 'adaptation.bounds'),
                      ({'adaptation.refit_s': 0.0}, 'adaptation.refit_s'),
                      ({'adaptation.enabeld': True}, 'adaptation.enabeld')):
        with pytest.raises(ConfigError, match=key.replace('.', r'\.')):
            Adaptation(ArmModel(p), {**p, **over})


def test_gain_gauge_basis():
    for k in (2, 3):
        N = zero_sum_basis(k)
        assert N.shape == (k, k - 1)
        np.testing.assert_allclose(N.sum(axis=0), 0.0, atol=1e-12)
        np.testing.assert_allclose(N.T @ N, np.eye(k - 1), atol=1e-12)


def test_link_scale_equals_a_heavier_arm():
    p = load_experiment('planar_circle')
    arm, heavy = ArmModel(p), ArmModel({**p, 'arm.link_mass': 0.06})
    arm.set_dynamics(np.full(20, 0.06), np.full(20, 0.001), 1.2)
    q, v = np.linspace(-0.3, 0.4, 20), np.linspace(0.5, -0.2, 20)
    np.testing.assert_allclose(arm.mass_matrix(q), heavy.mass_matrix(q), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(arm.nle(q, v), heavy.nle(q, v), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(arm.elastic(q, v), 0.06 * q + 0.001 * v, rtol=1e-14)
    with pytest.raises(ValueError, match='stiffness'):
        arm.set_dynamics(np.zeros(20))


def test_actuation_gain_is_applied_by_the_plant_only():
    p = load_experiment('planar_circle', {'adaptation.enabled': False},
                        {'actuation.gain': [1.1, 0.9]})
    log = experiment.run(p, 0.2)
    arm = ArmModel(p)
    S = Synergy(arm, p).S
    np.testing.assert_allclose(log.tau, log.sigma @ (S * [1.1, 0.9]).T, rtol=1e-12,
                               atol=1e-15)
    assert actuation_gain(p, 2).tolist() == [1.0, 1.0]          # the controller's: nominal
    assert actuation_gain(plant_params(p), 2).tolist() == [1.1, 0.9]
    with pytest.raises(ConfigError, match='actuation.gain'):
        actuation_gain({'actuation.gain': [1.0, 1.0, 1.0]}, 2)


def test_cli_plant_set(tmp_path):
    out = tmp_path / 'run'
    rc = experiment.main(['planar_circle', '--out', str(out), '--no-figures', '--duration',
                          '1.0', '--plant-set', 'arm.stiffness=[0.06]'])
    assert rc == 0
    m = json.loads((out / 'metrics.json').read_text())
    assert m['plant_set'] == {'arm.stiffness': [0.06]} and m['adaptation']['samples'] > 0
    rows = (out / 'adaptation.csv').read_text().splitlines()
    assert rows[1].startswith('t_s,applied,stiffness_0') and len(rows) >= 7
    assert experiment.main(['planar_circle', '--out', str(out), '--plant-set',
                            'gains.kp=[2.0]', '--no-figures']) == 2


def late_sigma_loop(duration: float, with_effort: bool, late_every: int = 4):
    """The planar circle with the plant in :data:`COMBINED` error where every
    ``late_every``-th σ misses its period (the plant holds the previous σ one more period,
    as the real-time simulator does); the law gets the effort S σ held, or not."""
    from soft_arm_control.core.targets import Trajectory
    from soft_arm_sim.plant.integrator import Plant
    params = load_experiment('planar_circle', None, COMBINED)
    pp = plant_params(params)
    arm = ArmModel(pp)
    plant, actuation = Plant(arm, pp), Synergy(arm, pp)
    actuation.set_gain(actuation_gain(pp, arm.m))
    law, traj = Adaptation(ArmModel(params), params), Trajectory(arm.m, params)
    held, effort, err = np.zeros(arm.m), None, []
    for i in range(int(duration * 1000)):
        xd, vd, ad = traj.at_state(i * 1_000_000)
        cmd = law.command(i * 1e-3, plant.q, plant.v, xd, vd, ad,
                          effort if with_effort else None)
        if i % late_every != late_every - 1:      # on time: the new σ is held
            held = cmd.sigma
        plant.step(actuation.S @ held)
        effort = actuation.nominal(None) @ held
        err.append(np.linalg.norm(arm.tip(plant.q) - xd))
    return law, np.array(err)


def test_late_sigma_is_paired_by_the_effort():
    """A σ held one period longer is found by the state's effort (S σ held): the
    identification still converges to the plant, which assuming the previous σ does not."""
    law, err = late_sigma_loop(4.0, True)
    count = law.applied.count
    assert count['paired_late'] > 800 and count['unpaired'] == 0
    est = law.values()
    np.testing.assert_allclose(est['stiffness'], 0.06, rtol=2e-3)
    np.testing.assert_allclose(est['gain'], [1.1, 0.9], rtol=2e-3)
    blind, err_blind = late_sigma_loop(4.0, False)
    assert blind.applied.count['paired'] == 0           # no effort: nothing to pair with
    assert np.max(np.abs(blind.values()['stiffness'] / 0.06 - 1)) > \
        5 * np.max(np.abs(est['stiffness'] / 0.06 - 1))


def test_applied_sigma_pairs_exactly_and_never_guesses():
    from soft_arm_control.core.applied_sigma import AppliedSigma
    S = np.array([[1.0, 0.5], [0.2, -1.0], [0.3, 0.3]])
    sigmas = [np.array([0.1 * i, -0.05 * i]) for i in range(1, 5)]
    fixed, moving = AppliedSigma(depth=3), AppliedSigma(depth=3, state_dependent=True)
    for s in sigmas:
        fixed.push(s, S @ s)
        moving.push(s, S @ s)
    assert fixed.held(S @ sigmas[-1]) is sigmas[-1]                 # in time
    assert fixed.held(S @ sigmas[-2]) is sigmas[-2]                 # one period late
    assert fixed.held(S @ sigmas[0]) is None                        # older than the depth
    assert fixed.held(1.001 * (S @ sigmas[-1])) is None             # close is not enough
    assert fixed.count == {'paired': 1, 'paired_late': 1, 'unpaired': 2}
    assert moving.held(1.001 * (S @ sigmas[-1])) is sigmas[-1]      # S(q) moved: nearest
    assert moving.held(1.5 * (S @ sigmas[-1])) is None


def test_link_inertia_about_the_centre_of_mass_is_a_column_of_its_own():
    """``inertia`` (core/link_inertia.py): π_l(ρ, ι) = ρ(π_l − π_l^c) + ι π_l^c. ρ = ι is
    the density scale of ``links``; ι alone scales I_c (mass and centre kept); the rows
    are linear in (ρ, ι): the link columns of a regressor reproduce Y π(ρ, ι)."""
    import pinocchio as pin
    from soft_arm_control.core.identified_params import ParameterLayout
    from soft_arm_control.core.link_inertia import centroidal_params, set_link_inertia
    from soft_arm_control.core.momentum import LinkMap
    params = load_experiment('planar_circle')
    arm, ref = ArmModel(params), ArmModel(params)
    cen = centroidal_params(arm)
    rng = np.random.default_rng(3)
    rho, iota = rng.uniform(0.5, 2.0, arm.n_links), rng.uniform(0.5, 4.0, arm.n_links)
    set_link_inertia(arm, 1.3, 1.3, cen)
    ref.set_dynamics(link_scale=1.3)
    for j in arm.link_joints:
        assert np.allclose(arm.model.inertias[j].toDynamicParameters(),
                           ref.model.inertias[j].toDynamicParameters(), rtol=1e-12)
    set_link_inertia(arm, 1.0, 3.0, cen)                   # m l²/12 → m l²/4 about the centre
    for j, pi in zip(arm.link_joints, ref.link_params):
        I, I0 = arm.model.inertias[j], pin.Inertia.FromDynamicParameters(pi)
        assert I.mass == pytest.approx(I0.mass) and np.allclose(I.lever, I0.lever)
        assert np.allclose(I.inertia, 3.0 * I0.inertia, rtol=1e-12)
    lay = ParameterLayout(ref, ('stiffness', 'damping', 'links', 'inertia', 'gain'), False,
                          (0.2, 5.0))
    maps = [LinkMap(P) for P in lay.regressor_columns(ref)]
    q, v, a = (rng.uniform(-0.3, 0.3, arm.n) for _ in range(3))
    Y = pin.computeJointTorqueRegressor(ref.model, ref.data, q, v, a)
    set_link_inertia(arm, rho, iota, cen)
    pi = np.concatenate([arm.model.inertias[j].toDynamicParameters() for j in arm.link_joints])
    assert np.allclose(maps[0](Y) @ rho + maps[1](Y) @ iota, Y @ pi, rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match='positive'):
        set_link_inertia(arm, 1.0, 0.0, cen)


def test_rows_with_the_inertia_group_are_exact_at_a_plant_of_another_inertia():
    """A plant whose links carry 3 × I_c (m l²/4 about the centre: the rod of one element
    per link): the momentum rows of the ``inertia`` layout explain its motion at ι = 3 to
    a small part of what the nominal model (ι = 1) leaves (measured 0.44 %; the rows'
    trapezoid rule)."""
    from soft_arm_control.core.link_inertia import centroidal_params, set_link_inertia
    from soft_arm_sim.plant.integrator import Plant
    params = load_experiment('planar_circle', {'adaptation.estimate': [
        'stiffness', 'damping', 'links', 'inertia', 'gain']})
    ad = Adaptation(ArmModel(params), params)
    samples = []
    ad._add_sample = lambda sample, short, t, early: samples.append(ad._select(sample))
    plant_arm = ArmModel(params)
    set_link_inertia(plant_arm, 1.0, 3.0, centroidal_params(plant_arm))
    plant = Plant(plant_arm, params)
    S = ad.controller.synergy.matrix(plant_arm.jacobian(np.zeros(plant_arm.n)))
    t, sigma = 0.0, np.zeros(2)
    for k in range(1500):
        ad.update(t, plant.q, plant.v, sigma if k else None)
        sigma = np.array([0.3 * np.sin(9.0 * t), 0.2 * np.cos(13.0 * t)])
        plant.advance(S @ sigma, 1e-3)
        t += 1e-3
    x_true = ad.x0.copy()
    x_true[ad.slices['inertia']] = 3.0
    late = [s for s in samples if s[3] >= 0.4]
    assert len(late) > 50
    res = [np.linalg.norm(np.concatenate([A @ x - b for A, _, b, _ in late]))
           for x in (x_true, ad.x0)]
    assert res[0] < 0.05 * res[1]


def test_the_windows_running_sums_survive_a_gap_after_their_periodic_resum():
    """Every 1000th node the running sums are re-added from the ring; a node right after a
    gap has a ring of one (nothing to add): the sums stay arrays, and the next gap resets
    them (was: an int 0, and the controller's input thread died at the next gap — a
    real-time run whose controller fell behind, 2026-12-18)."""
    p = load_experiment('planar_circle')
    law = Adaptation(ArmModel(p), p)
    rows, n = law.rows, law.arm.n
    shape = rows.total.shape
    rows.reset()
    rows.nodes = 999                                 # this node is the 1000th
    q, v = np.full(n, 0.05), np.full(n, 0.1)
    assert rows.node(1.0, q, v, None, staged=False) == [((None, None), None)]
    assert rows.total.shape == shape and rows.total_b.shape == (n,)
    rows.reset()                                     # the next gap
    assert not rows.total.any() and not rows.total_b.any()


def test_a_nodes_work_is_staged_over_states_and_gives_the_same_samples():
    """The window's regressors (≈ 0.6 ms at n = 40, more than a period leaves after σ) are
    spread over the node's state and the next ones, one per state; the samples are those of
    the work done at once, and the refit waits for them."""
    p = load_experiment('planar_circle')
    rng = np.random.default_rng(5)
    laws = [Adaptation(ArmModel(p), p) for _ in range(2)]
    n = laws[0].arm.n
    states = [(k * 1e-3, rng.uniform(-0.1, 0.1, n), rng.uniform(-0.2, 0.2, n)) for k in range(4)]
    got = []
    for staged, law in zip((False, True), laws):
        rows, out = law.rows, []
        for i, (t, q, v) in enumerate(states[:2]):
            if i:
                rows.period(states[i - 1], q, np.array([0.1, -0.1]))
            out += rows.node(t, q, v, states[i - 1] if i else None, i, staged=staged)
        assert rows.working == staged
        while rows.working:
            out += rows.advance()
        got.append(out)
    assert [tag for _, tag in got[0]] == [tag for _, tag in got[1]] == [0, 1]
    (first, _), (second, _) = got[1]
    assert first == (None, None)
    for a, b in zip(got[0][1][0], second):               # (sample, short) of node 1
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
