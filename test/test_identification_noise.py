"""The identification that cannot make things worse: noisy sensors, validation, excitation,
the supervisor's API. Planar circle (27), offline; the tip from the *true* plant state."""
import numpy as np
import pytest

from soft_arm_control.core.adaptation import Adaptation
from soft_arm_control.core.gate import WAIT, EstimateGate
from soft_arm_control.studies import experiment
from soft_arm_sim.arm.arm_model import ArmModel, plant_params
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.config.experiments import load_experiment


def run(noise, duration, enabled=True, plant=None, over=None, seed=3):
    """(true tip error |x_d − h(q)| per state, the law) of a closed loop whose plant's
    sensors add seeded white noise (``sensing.noise_q`` rad, ``sensing.noise_v`` rad/s),
    the law reading the raw noisy state (no estimator: the identification's own guards are
    tested); the offline log keeps the true state."""
    sensing = {'sensing.noise_q': noise[0], 'sensing.noise_v': noise[1], 'sensing.seed': seed}
    params = load_experiment('planar_circle', {'adaptation.enabled': enabled,
                                               'estimator.enabled': 'false', **(over or {})},
                             {**(plant or {}), **sensing})
    log, law = experiment.closed_loop(params, duration)
    assert not log.diverged, log.message
    arm = ArmModel(plant_params(params))
    tip = np.array([arm.tip(q) for q in log.q])
    return np.linalg.norm(log.xd - tip, axis=1), law


def late(err, t0=6.0):
    return float(np.median(err[int(t0 * 1000):]))


def test_noise_on_an_exact_plant_is_no_worse_than_the_plain_law():
    """1e-4 rad / 1e-2 rad/s: the shipped identification applies nothing that hurts."""
    plain, _ = run((1e-4, 1e-2), 9.0, enabled=False)
    err, law = run((1e-4, 1e-2), 9.0)
    assert late(err) <= 1.1 * late(plain) and late(err) < 5e-3
    est = law.estimates()
    assert est['rejected_validation'] + est['rejected_unexcited'] > 0     # it did refuse
    # the noise is measured from the data, and validation is on half-second windows
    # (10-ms ones are noise and closed-loop bias: seed 1 applied a harmful estimate at 25 s)
    assert est['noise_v'] == pytest.approx(1e-2, rel=0.1) and law.held.window == 0.5


@pytest.mark.xfail(strict=True, reason='target not met (2026-12-18): under 1e-3 rad/s the '
                   'validation refuses every candidate within 9 s, the tip is the plain '
                   "law's (docs/robustness.md, 'Under sensor noise')")
def test_noise_with_a_wrong_model_does_not_diverge_and_beats_the_plain_law():
    """K +20 %, link mass +20 %, 1e-5 rad / 1e-3 rad/s: the paper's law is 0.4 m off."""
    plant = {'arm.stiffness': [0.06], 'arm.link_mass': 0.06}
    plain, _ = run((1e-5, 1e-3), 9.0, enabled=False, plant=plant)
    err, law = run((1e-5, 1e-3), 9.0, plant=plant)
    assert late(plain) > 0.1 and late(err) < 0.5 * late(plain)
    assert law.values()['stiffness'].mean() == pytest.approx(0.06, rel=0.05)


def test_a_static_hold_freezes_the_identification():
    """A point target held: after the start the motion dies out and no estimate moves the
    model (each refused for lack of excitation or of a held-out improvement)."""
    p = load_experiment('planar_circle', {'trajectory.type': 'point',
                                          'trajectory.point': [0.6, 0.5]})
    log, law = experiment.closed_loop(p, 8.0)
    applied_late = [t for t, ok, _ in law.history if ok and t > 4.0]
    assert applied_late == []
    refused = [t for t, ok, _ in law.history if not ok and t > 4.0]
    est = law.estimates()
    assert refused and est['rejected_unexcited'] + est['rejected_validation'] >= len(refused)


def test_supervisor_freeze_unfreeze_revert_health():
    p = load_experiment('planar_circle', None, {'arm.stiffness': [0.06]})
    pp = plant_params(p)
    plant, law = Plant(ArmModel(pp), pp), Adaptation(ArmModel(p), p)
    from soft_arm_control.core.targets import Trajectory
    from soft_arm_sim.arm.synergies import Synergy
    traj, S = Trajectory(2, p), Synergy(ArmModel(pp), pp).S

    def loop(i0, i1):
        for i in range(i0, i1):
            cmd = law.command(i * 1e-3, plant.q, plant.v, *traj.at_state(i * 1_000_000))
            plant.step(S @ cmd.sigma)
    h = law.health()
    assert set(h) == {'frozen', 'freeze_reason', 'validation_ratio', 'last_jump', 'excitation',
                      'alarm'}
    assert h['alarm'] is False
    law.freeze('test')
    loop(0, 1500)
    assert law.refits == 0 and law.estimates()['rejected_frozen'] > 0
    assert law.health()['frozen'] and law.health()['freeze_reason'] == 'test'
    law.unfreeze()
    loop(1500, 4000)
    assert law.refits > 0 and law.values()['stiffness'].mean() > 0.052    # K +20 % seen
    assert 0.0 < law.health()["last_jump"] <= 0.1 + 1e-12                 # adaptation.max_step
    law.revert()
    np.testing.assert_array_equal(law.values()['stiffness'], np.full(20, 0.05))
    np.testing.assert_array_equal(np.diag(law.arm.K), np.full(20, 0.05))  # the law's model
    assert law.samples == 0


def gate_with_candidate(x_force, x_cand, **kw):
    g = EstimateGate(np.zeros(2), 1e-8, kw.get('step', 10.0), 1.0, 3.0, 0.0, 1.0)
    g.propose(x_cand, x_force, True, 0.0)
    return g


def test_gate_applies_only_what_predicts_held_out_data_better():
    rng = np.random.default_rng(1)
    truth, force = np.array([1.0, 2.0]), np.array([0.5, 2.5])

    def held_out(g, n=20):
        for _ in range(n):
            A = rng.standard_normal((5, 2))
            b = A @ truth + 1e-3 * rng.standard_normal(5)
            g.observe(A, A, b, force)
    good = gate_with_candidate(force, truth + 0.01)
    held_out(good)
    assert good.decide(0.5) is not None and good.last_ratio < 0.01
    bad = gate_with_candidate(force, np.array([-1.0, 4.0]))
    held_out(bad)
    assert bad.decide(0.5) is None and bad.count['rejected_validation'] == 1
    early = gate_with_candidate(force, truth)
    held_out(early, 1)
    assert early.decide(0.5) is WAIT                 # one held-out sample decides nothing
    cut = gate_with_candidate(force, force + np.array([0.5, -0.2]), step=0.1)
    np.testing.assert_allclose(cut.candidate, force + np.array([0.1, -0.04]))
    assert cut.count['step_limited'] == 1


def test_momentum_rows_hold_on_the_plant_without_acceleration():
    """The plant's own motion under a held σ satisfies the window-integrated eq. (1) with
    its true parameters (x = nominal) to the quadrature's accuracy."""
    p = load_experiment('planar_circle')
    law, arm = Adaptation(ArmModel(p), p), ArmModel(p)
    plant = Plant(arm, p)
    S = law.controller.synergy.S
    rng = np.random.default_rng(0)
    res, scale = [], []
    orig = law._add_sample

    def check(sample, short, t, early):
        A, _, b, _ = law._select(sample)
        res.append(float(np.linalg.norm(A @ law.x0 - b)))
        scale.append(float(np.linalg.norm(b)))
        orig(sample, short, t, early)
    law._add_sample = check
    sigma = np.zeros(2)
    for i in range(3000):
        if i % 200 == 0:
            sigma = 0.05 * rng.standard_normal(2)
        law.observe(i * 1e-3, plant.q, plant.v, sigma)
        plant.step(S @ sigma)
    assert len(res) > 200
    assert np.max(np.array(res) / np.array(scale)) < 2e-3


def test_gate_refuses_what_the_rows_cannot_resolve():
    """The model in force explains the held-out data to 1e-6 (relative): the rows'
    quadrature, not a model error. A candidate that explains that residual better is not
    applied (``adaptation.residual_floor``); one that removes a 1 % residual is."""
    rng = np.random.default_rng(2)
    truth = np.array([1.0, 2.0])

    def decided(rel_error, floor):
        g = EstimateGate(np.zeros(2), 1e-8, 10.0, 1.0, 3.0, 0.0, 1.0, floor)
        force = truth * (1.0 + rel_error)
        g.propose(truth, force, True, 0.0)
        for _ in range(20):
            A = rng.standard_normal((5, 2))
            g.observe(A, A, A @ truth, force)
        return g.decide(0.5), g
    x, g = decided(1e-6, 3e-5)
    assert x is None and g.count['rejected_explained'] == 1
    x, g = decided(1e-6, 0.0)                         # no floor: applied (the code before)
    assert x is not None
    x, g = decided(1e-2, 3e-5)
    assert x is not None and g.count['rejected_explained'] == 0


def test_velocity_noise_is_measured_from_the_data():
    """σ̂_v from the second differences: the noise of noisy velocities, next to nothing on
    a smooth motion, and a step of q̈ (a σ step) does not count."""
    from soft_arm_control.core.noise_meter import VelocityNoise
    rng = np.random.default_rng(4)
    t = np.arange(400) * 1e-3
    smooth = np.outer(np.sin(2.0 * t) + (t > 0.2) * (t - 0.2), np.ones(20))   # q̈ steps at 0.2 s
    clean, noisy = VelocityNoise(), VelocityNoise()
    for v in smooth:
        clean.push(v)
        noisy.push(v + 1e-3 * rng.standard_normal(20))
    assert clean.sigma() < 1e-5
    assert noisy.sigma() == pytest.approx(1e-3, rel=0.2)
    assert VelocityNoise().sigma() == 0.0


def test_the_exact_spatial_arm_is_the_paper_law():
    """On an exact model the rows' own residual (~5e-6, quadrature) is all there is to
    explain: no estimate is applied and the run is the paper's law to the bit (the code
    before applied five small wrong ones between 2.7 and 3 s)."""
    p = load_experiment('spatial_circle_fast')
    log, law = experiment.closed_loop(p, 3.0)
    plain = experiment.run({**p, 'adaptation.enabled': False}, 3.0)
    assert len(law.history) > 10 and law.refits == 0
    assert law.estimates()['rejected_explained'] > 0
    assert np.array_equal(log.sigma, plain.sigma)
