"""The state estimator's core (soft_arm_control.core.estimator) against a simulated plant:
it converges from a wrong initial state, it applies a late sample at its stamp (and lives
without a missing one), the sparse sensors' noise is a function of (seed, state), the
offline runner feeds it to the law and measures the tip from the plant only."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.plant.sensing import Sensors

from soft_arm_control.core.estimation import wants_estimator
from soft_arm_control.core.estimator import StateEstimator
from soft_arm_control.studies.experiment import run

SPARSE = {'sensing.suite': 'tip_imu', 'sensing.seed': 5}
NOISY = {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2, 'sensing.seed': 5}


@pytest.fixture(scope='module')
def params():
    return load_experiment('planar_circle')


def truth_and_readings(params, sensing, n_states):
    """The true states (q, q̇) of the planar arm bending under a constant τ from rest, the
    τ held over each period, and the sensors' readings of each state."""
    arm = ArmModel(params)
    plant, sensors = Plant(arm, params), Sensors(arm.n, sensing, arm, 1e-3)
    tau = 0.004 * np.cos(np.linspace(0.0, 3.0, arm.n))             # N·m, a bend
    states, readings = [], []
    for k in range(n_states):
        states.append((plant.q.copy(), plant.v.copy()))
        readings.append(sensors.readings(k, plant.q, plant.v))
        plant.step(tau)
    return states, tau, readings


def estimate(params, sensing, states, tau, readings, x0=None, deliver=None):
    """Run the filter over the states; ``deliver(k, readings) -> [(at_state, reading)]``
    decides when each reading reaches it (default: at its own state). Returns the
    estimates (q̂, q̂̇) per state and the filter."""
    est = StateEstimator(ArmModel(params), params, sensing, x0)
    later: dict[int, list] = {}
    out = []
    for k in range(len(states)):
        for r in readings[k]:
            for at, rr in (deliver(k, r) if deliver else [(k, r)]):
                later.setdefault(at, []).append(rr)
        for r in later.pop(k, []):
            est.add(r)
        out.append(est.step(k * 1_000_000, np.zeros(est.n) if k == 0 else tau))
    return out, est


def rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


@pytest.mark.parametrize('sensing', [NOISY, SPARSE], ids=['joints', 'tip_imu'])
def test_converges_from_a_wrong_initial_state(params, sensing):
    """Started 0.02 rad off on every joint (the tip ≈ 0.2 m off) and 0.05 rad/s, with
    that uncertainty: within 1.5 s the estimate is within a few measurement noises of the
    truth, with the joints and with the tip and IMUs alone."""
    states, tau, readings = truth_and_readings(params, sensing, 1500)
    n = states[0][0].size
    x0 = np.r_[np.full(n, 0.02), np.full(n, 0.05)]
    p = {**params, 'estimator.initial_std_q': 0.02, 'estimator.initial_std_v': 0.05}
    out, _ = estimate(p, sensing, states, tau, readings, x0)
    first = rms(x0[:n] - states[0][0])                        # the prior's error
    last = rms(np.array([o[0] for o in out[-200:]]) - np.array([s[0] for s in states[-200:]]))
    last_v = rms(np.array([o[1] for o in out[-200:]]) - np.array([s[1] for s in states[-200:]]))
    assert first > 0.01                                         # rad: it did start off
    assert last < 1e-4 and last_v < 5e-3                        # rad, rad/s
    assert np.max(np.abs(states[-1][0])) > 0.01                 # the arm bent meanwhile


def test_a_late_tip_sample_is_applied_at_its_stamp(params):
    """Every tip sample (every 5 ms) reaches the filter 3 states (3 ms) after it was
    taken, stamped when taken: it is put at its state and the filter re-run from there.
    At the states where the on-time filter has no newer tip sample either (k mod 5 = 3,
    4) the estimate is the on-time one to 1e-12 rad — not the one of a filter that lost
    the samples, nor of one that took them as new."""
    states, tau, readings = truth_and_readings(params, SPARSE, 600)
    on_time, _ = estimate(params, SPARSE, states, tau, readings)

    def late(k, r):
        return [(k + 3, r)] if r.kind == 'tip' else [(k, r)]

    def lost(k, r):
        return [] if r.kind == 'tip' else [(k, r)]

    def restamped(k, r):
        return [(k + 3, r._replace(k=k + 3, stamp=(k + 3) * 1_000_000))] \
            if r.kind == 'tip' else [(k, r)]

    got, est = estimate(params, SPARSE, states, tau, readings, deliver=late)
    assert est.count['late'] == 120 and est.count['replayed_states'] == 2 * 120   # j+1, j+2
    same = [k for k in range(400, 600) if k % 5 in (3, 4)]
    for k in same:
        np.testing.assert_allclose(got[k][0], on_time[k][0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got[k][1], on_time[k][1], rtol=0, atol=1e-10)
    for other in (lost, restamped):
        q = estimate(params, SPARSE, states, tau, readings, deliver=other)[0]
        assert max(np.max(np.abs(q[k][0] - on_time[k][0])) for k in same) > 1e-7


def test_a_missing_or_too_old_tip_sample(params):
    """Tip samples lost (every other one) or older than the history: the filter predicts
    through the gap, counts the old ones as dropped, and still tracks (1e-4 rad)."""
    states, tau, readings = truth_and_readings(params, SPARSE, 800)

    def gappy(k, r):
        if r.kind != 'tip':
            return [(k, r)]
        return [] if k % 10 else [(k, r)] if k < 400 else [(k + 80, r)]   # 80 > history

    out, est = estimate(params, SPARSE, states, tau, readings, deliver=gappy)
    assert est.count['dropped_old'] > 0 and est.count['late'] == 0
    err = rms(np.array([o[0] for o in out[-100:]]) - np.array([s[0] for s in states[-100:]]))
    assert err < 1e-4


def test_sparse_sensor_noise_is_a_function_of_seed_and_state(params):
    """The same (seed, state) gives the same samples, asked in any order or twice; another
    seed other noise; the tip and IMU noise have their configured size."""
    arm = ArmModel(params)
    q, v = np.full(arm.n, 0.03), np.full(arm.n, 0.1)
    a, b = Sensors(arm.n, SPARSE, arm, 1e-3), Sensors(arm.n, SPARSE, arm, 1e-3)
    c = Sensors(arm.n, {**SPARSE, 'sensing.seed': 6}, arm, 1e-3)
    ra = [a.readings(k, q, v) for k in range(0, 40)]
    rb = [(b.readings(k, q, v), b.readings(k, q, v))[1] for k in range(0, 40)]  # each twice
    for x, y in zip(ra, rb):
        assert [r.kind for r in x] == [r.kind for r in y]
        for r, s in zip(x, y):
            np.testing.assert_array_equal(r.a, s.a)
    rc = [c.readings(k, q, v) for k in range(0, 40)]
    assert not np.array_equal(ra[10][-1].a, rc[10][-1].a)
    tips = np.array([r.a for rr in ra for r in rr if r.kind == 'tip'])
    assert len(tips) == 8 and 3e-5 < np.std(tips - arm.tip(q)) < 3e-4   # 1e-4 m


def test_wants_the_estimator_unless_exact_full_state():
    assert not wants_estimator({}, {})
    assert wants_estimator({}, {'sensing.noise_v': 1e-3})
    assert wants_estimator({}, {'sensing.suite': 'tip_imu'})
    assert not wants_estimator({'estimator.enabled': False}, {'sensing.noise_v': 1e-3})
    assert wants_estimator({'estimator.enabled': True}, {})
    with pytest.raises(ConfigError, match='estimator.enabled'):
        wants_estimator({'estimator.enabled': 'false'}, {'sensing.velocity': 'none'})


def test_offline_runner_feeds_the_estimate_and_measures_the_plants_tip(params):
    """planar_circle_sparse, 0.3 s: the law reads q̂ (the runner logs it), the run's tip
    x is h(q) of the true q only — never of the estimate — and metrics carry the errors."""
    p = load_experiment('planar_circle_sparse', {'adaptation.enabled': False})
    log = run(p, 0.3)
    arm = ArmModel(p)
    true_tips = np.array([arm.tip(q) for q in log.q])
    est_tips = np.array([arm.tip(q) for q in log.estimate['qe']])
    np.testing.assert_allclose(log.x, true_tips, rtol=0, atol=1e-15)
    assert np.max(np.linalg.norm(est_tips - true_tips, axis=1)) > 1e-7   # they differ
    assert log.estimation['q_rms'] < 1e-3 and log.estimation['nis_tip_dim'] == 2


def test_a_tip_latency_beyond_the_history_is_refused(params):
    with pytest.raises(ConfigError, match='estimator.history'):
        StateEstimator(ArmModel(params), {**params, 'estimator.history': 10},
                       {**SPARSE, 'sensing.tip_latency': 10})


def test_the_runners_report_has_the_estimation_errors_and_figure(tmp_path):
    from soft_arm_control.studies.experiment import run_and_report
    metrics = run_and_report('planar_circle_noisy', tmp_path, None, 0.2)
    est = metrics['estimation']
    assert est['states'] == 200 and est['nis_joints_dim'] == 40
    assert 0 < est['v_rms'] < 1e-2                 # rad/s: better than the sensor's 1e-2
    assert (tmp_path / 'estimation.png').stat().st_size > 10_000
    exact = run_and_report('planar_circle', tmp_path / 'exact', None, 0.05, figures=False)
    assert exact['estimation'] is None             # exact full state: no estimator


def test_the_identification_runs_on_the_estimate_unless_told_not_to():
    """Offline the identification runs on the estimate (its estimates gated by the
    innovations, test_innovation.py) unless estimator.identify is false; exact sensing
    changes nothing. Hosted by the controller (the stack's default) the same rule; the
    estimator node is another process, without the gate: the controller's identification
    is off beside it."""
    from soft_arm_control.bringup.description import describe
    from soft_arm_control.core.estimation import controller_params
    p = load_experiment('planar_circle')
    assert p['adaptation.enabled'] is True
    noisy = {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2}
    assert controller_params(p, noisy)['adaptation.enabled'] is True
    assert controller_params({**p, 'estimator.identify': False}, noisy)[
        'adaptation.enabled'] is False
    assert controller_params(p, {})['adaptation.enabled']
    for host in ('node', 'controller'):
        specs = {s.name: s for s in describe('planar_circle', overrides={
            'simulator:sensing.noise_q': 1e-4, 'estimator:estimator.host': host})}
        ctrl = specs['controller'].params
        if host == 'node':
            assert 'estimator' in specs and ctrl['adaptation.enabled'] is False
        else:      # the controller hosts the filter and applies the rule to its parameters
            assert 'estimator' not in specs and ctrl['sensing.noise_q'] == 1e-4
            assert controller_params({**p, **ctrl}, ctrl)['adaptation.enabled'] is True
    exact = {s.name: s for s in describe('planar_circle')}
    assert 'estimator' not in exact and 'adaptation.enabled' not in exact['controller'].params
