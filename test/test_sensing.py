"""The plant's sensors (soft_arm_sim.plant.sensing): the measurement of state k is a function
of (seed, k) and the true states only; its statistics, quantisation, bias and delay; exact
sensing is the true state; the offline runner feeds the law the measurement and logs the
truth; the bag analysis takes the tip error from the ground truth."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from soft_arm_control.analysis import analyze
from soft_arm_control.analysis.runlog_bag import runlog_to_bag
from soft_arm_control.analysis.runlog_bag import LOG_EPOCH_NS
from soft_arm_control.studies.experiment import run
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.arm.arm_model import PLANT_KEY, ArmModel, plant_params
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.plant.sensing import Sensors
from soft_arm_sim.plant.sim_loop import plant_loop
from soft_arm_sim.io import topics as T
from soft_arm_sim.io.cdr import JointStateEncoder
from bag_helpers import rewrite_bag


N = 20
NOISY = {'sensing.noise_q': 1e-3, 'sensing.noise_v': 1e-2, 'sensing.seed': 7}


def true_states(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``count`` arbitrary true states (q rad, q̇ rad/s), one row each."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.5, 0.5, (count, N)), rng.uniform(-2.0, 2.0, (count, N))


def measure_all(params: dict, q: np.ndarray, v: np.ndarray, asks=None) -> tuple:
    """The measured stream of states 0 … len(q)−1; ``asks[k]``: how often state k is
    measured (a republished state), the last answer kept."""
    s = Sensors(N, params)
    out_q, out_v = np.empty_like(q), np.empty_like(v)
    for k in range(len(q)):
        for _ in range(1 if asks is None else asks[k]):
            out_q[k], out_v[k] = s.measure(k, q[k], v[k])
    return out_q, out_v


def test_same_seed_same_noise_other_seed_other_noise():
    q, v = true_states(50)
    a, b = measure_all(NOISY, q, v), measure_all(NOISY, q, v)
    other = measure_all({**NOISY, 'sensing.seed': 8}, q, v)
    for x, y, z in zip(a, b, other):
        np.testing.assert_array_equal(x, y)
        assert np.all(x != z)
    assert np.max(np.abs(a[0] - q)) > 1e-4 and np.max(np.abs(a[1] - v)) > 1e-3   # noise is on


def test_a_state_measured_again_reads_the_same():
    """However often each state is asked for (a lockstep simulator republishes one), the
    stream is the same, and so is the noise of state k whatever came before it."""
    q, v = true_states(60)
    once = measure_all({**NOISY, 'sensing.delay': 3}, q, v)
    asks = np.random.default_rng(1).integers(1, 4, len(q))
    again = measure_all({**NOISY, 'sensing.delay': 3}, q, v, asks)
    for x, y in zip(once, again):
        np.testing.assert_array_equal(x, y)
    s = Sensors(N, NOISY)
    late = s.noise(41)
    for j in (3, 41, 9):
        s.noise(j)
    np.testing.assert_array_equal(s.noise(41)[0], late[0])
    with pytest.raises(ValueError, match='in order'):
        s.measure(10, q[0], v[0]), s.measure(9, q[0], v[0])


def test_noise_statistics():
    """White, zero mean, the stds asked for, q and q̇ noise uncorrelated (4000 states × 20
    joints: the 1-σ error of a mean is σ/283, of a std 0.35 %)."""
    count, sq, sv = 4000, 2e-3, 5e-2
    q, v = np.zeros((count, N)), np.zeros((count, N))
    mq, mv = measure_all({'sensing.noise_q': sq, 'sensing.noise_v': sv, 'sensing.seed': 3}, q, v)
    for m, s in ((mq, sq), (mv, sv)):
        assert abs(m.mean()) < 5 * s / np.sqrt(m.size)
        assert m.std() == pytest.approx(s, rel=0.02)
        assert np.all(np.abs(m.mean(axis=0)) < 5 * s / np.sqrt(count))        # every joint
        lag1 = np.mean(m[1:] * m[:-1]) / s ** 2                               # white over k
        assert abs(lag1) < 5 / np.sqrt(m.size)
    assert abs(np.mean(mq * mv) / (sq * sv)) < 5 / np.sqrt(mq.size)
    # one draw per state, q's noise first: switching the velocity noise off leaves q's alone
    alone, _ = measure_all({'sensing.noise_q': sq, 'sensing.seed': 3}, q[:20], v[:20])
    np.testing.assert_array_equal(alone, mq[:20])


def test_bias_and_quantisation_are_exact():
    q, v = true_states(40)
    bias = np.linspace(-0.01, 0.01, N)
    mq, mv = measure_all({'sensing.bias_q': list(bias)}, q, v)
    np.testing.assert_array_equal(mq, q + bias)
    np.testing.assert_array_equal(mv, v)
    delta = 2 * np.pi / 4096                                        # a 12-bit encoder
    mq, mv = measure_all({'sensing.quantum_q': delta, 'sensing.bias_q': [0.003]}, q, v)
    steps = mq / delta
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)
    assert np.all(np.abs(mq - (q + 0.003)) <= delta / 2 + 1e-15)
    assert len(np.unique(np.round(steps))) > 100                    # not all one level
    np.testing.assert_array_equal(mv, v)


@pytest.mark.parametrize('delay', [1, 5])
def test_delay_is_exact(delay):
    """With delay d state k reads true state k − d (state 0 before that), and with noise
    the delayed stream is the undelayed one shifted by d: the noise belongs to the state
    sampled."""
    q, v = true_states(30)
    mq, mv = measure_all({'sensing.delay': delay}, q, v)
    np.testing.assert_array_equal(mq[delay:], q[:-delay])
    np.testing.assert_array_equal(mv[delay:], v[:-delay])
    np.testing.assert_array_equal(mq[:delay], np.repeat(q[:1], delay, axis=0))
    noisy0 = measure_all(NOISY, q, v)
    noisy = measure_all({**NOISY, 'sensing.delay': delay}, q, v)
    for a, b in zip(noisy, noisy0):
        np.testing.assert_array_equal(a[delay:], b[:-delay])


def test_exact_sensing_is_the_true_state():
    q, v = (a[0] for a in true_states(1))
    s = Sensors(N, {'sensing.seed': 5})                      # a seed alone adds nothing
    assert s.exact
    got = s.measure(0, q, v)
    assert got[0] is q and got[1] is v
    assert not Sensors(N, {'sensing.delay': 1}).exact
    loop = plant_loop(load_experiment('planar_circle'))
    assert loop.sensors.exact and loop.measured()[0] is loop.plant.q


def test_bad_values_name_the_key():
    with pytest.raises(ConfigError, match=r'sensing.bias_q has 3 values: must have 1 or n = 20'):
        Sensors(N, {'sensing.bias_q': [0.0, 0.1, 0.2]})
    with pytest.raises(ConfigError, match=r'sensing.noise_q = -1.*\[0.0, 1.0\]'):
        Sensors(N, {'sensing.noise_q': -1.0})
    with pytest.raises(ConfigError, match=r'sensing.delay .*whole number'):
        Sensors(N, {'sensing.delay': 1.5})
    with pytest.raises(ConfigError, match='unknown parameter.*sensing.noise'):
        Sensors(N, {'sensing.noise': 1.0})
    assert plant_params({PLANT_KEY: {'sensing.noise_q': 1e-4}})['sensing.noise_q'] == 1e-4


@pytest.fixture(scope='module')
def noisy_offline():
    """0.6 s of the planar circle, the law on measured states (noise, bias, delay)."""
    params = load_experiment('planar_circle', {'adaptation.enabled': False},
                  plant={**NOISY, 'sensing.noise_q': 1e-4, 'sensing.bias_q': [1e-4],
                         'sensing.delay': 1})
    return run(params, 0.6)


def test_offline_runner_feeds_the_measurement_and_logs_the_truth(noisy_offline):
    log = noisy_offline
    exact = run(load_experiment('planar_circle', {'adaptation.enabled': False}), 0.6)
    same = run(load_experiment('planar_circle', {'adaptation.enabled': False},
                    plant={'sensing.seed': 9, 'sensing.bias_q': [0.0]}), 0.6)
    for name in ('q', 'x', 'sigma'):                         # exact sensing: bit for bit
        np.testing.assert_array_equal(getattr(same, name), getattr(exact, name))
    assert np.max(np.abs(log.sigma - exact.sigma)) > 1e-6    # the law saw the noise
    arm = ArmModel(log.params)
    tips = np.array([arm.tip(q) for q in log.q])
    np.testing.assert_allclose(log.x, tips, rtol=0, atol=1e-12)  # the log: true q, true tip
    # the plant is the same deterministic system: the logged q integrates from the log's σ
    loop = plant_loop(plant_params(log.params))
    for i in range(len(log) - 1):
        loop.command(log.sigma[i])
        loop.next_state()
    np.testing.assert_allclose(loop.plant.q, log.q[-1], rtol=0, atol=1e-12)


def _ground_truth_messages(log, arm) -> list:
    """``joint_states/ground_truth`` of every state of ``log`` (1 µs after its state)."""
    enc = JointStateEncoder(arm.joint_names, T.BASE_FRAME)
    stamps = np.round(log.t * 1e9).astype(np.int64)
    return [(T.GROUND_TRUTH, int(LOG_EPOCH_NS + s + 1000),
             bytes(enc.encode(int(s // 10**9), int(s % 10**9), q, v, np.zeros(arm.n))))
            for s, q, v in zip(stamps, log.q, log.v)]


def test_the_analysis_takes_the_tip_from_the_ground_truth(noisy_offline, tmp_path):
    """A bag whose joint_states carry the measured (noisy, biased, late) state and whose
    ground truth carries the true one gives the run's true tip error; without the ground
    truth the same bag would give another."""
    log = noisy_offline
    pp = plant_params(log.params)
    arm = ArmModel(pp)
    measured = measure_all(pp, log.q, log.v)
    noisy = dataclasses.replace(log, q=measured[0], v=measured[1])
    blind = runlog_to_bag(noisy, tmp_path / 'measured', tip=False)
    truth = _ground_truth_messages(log, arm)
    bag = rewrite_bag(blind, tmp_path / 'with_truth', extra=truth)
    rebuilt, metrics = analyze.analyze_bag(bag, log.params)
    np.testing.assert_allclose(rebuilt.x, log.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rebuilt.q, log.q, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(rebuilt.v, log.v[:1])
    assert metrics['rms_error_m'] == pytest.approx(log.metrics()['rms_error_m'], rel=1e-9)
    assert metrics['loop']['ground_truth_missing'] == 0
    wrong, _ = analyze.analyze_bag(blind, log.params)          # the measured state's tip
    assert np.max(np.abs(wrong.x - log.x)) > 1e-4
    # a state whose ground truth is lost is left out, never measured in its place
    gone = rewrite_bag(blind, tmp_path / 'one_lost', extra=truth[:100] + truth[101:])
    part, met = analyze.analyze_bag(gone, log.params)
    assert len(part) == len(log) - 1 and met['loop']['ground_truth_missing'] == 1
    keep = np.r_[0:100, 101:len(log)]
    np.testing.assert_allclose(part.x, log.x[keep], rtol=0, atol=1e-12)


def test_the_command_line_takes_noise_in_e_notation(tmp_path):
    """``soft-arm-experiment NAME --plant-set sensing.noise_q=1e-4``: 1e-4 is a number (as
    rcl reads it; YAML 1.1 alone would read the string '1e-4')."""
    import json

    from soft_arm_control.studies.experiment import main
    assert main(['planar_circle', '--out', str(tmp_path), '--duration', '0.05', '--no-figures',
                 '--plant-set', 'sensing.noise_q=1e-4', '--plant-set', 'sensing.noise_v=1E-2',
                 '--set', 'adaptation.enabled=false']) == 0
    plant = json.loads((tmp_path / 'metrics.json').read_text())['plant_set']
    assert plant == {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2}


def test_a_non_finite_state_is_skipped_in_either_topic(noisy_offline, tmp_path):
    """A NaN in one joint_states and in another ground-truth message: both skipped and
    counted, the rest analysed (q̇ of the first state taken from the finite rows)."""
    log = noisy_offline
    arm = ArmModel(plant_params(log.params))
    truth = _ground_truth_messages(log, arm)
    bad = dataclasses.replace(log, q=log.q.copy())
    bad.q[50, 3] = np.nan
    bag = runlog_to_bag(bad, tmp_path / 'nan', tip=False)
    nan_truth = _ground_truth_messages(dataclasses.replace(log, q=np.where(
        np.arange(len(log))[:, None] == 70, np.nan, log.q)), arm)
    bag = rewrite_bag(bag, tmp_path / 'nan_truth', extra=truth[:70] + nan_truth[70:71] + truth[71:])
    rebuilt, metrics = analyze.analyze_bag(bag, log.params)
    skipped = metrics['loop']['skipped']
    assert skipped[T.JOINT_STATES] == {'nonfinite': 1} and skipped[T.GROUND_TRUTH] == {'nonfinite': 1}
    # state 50 has no joint_states (a state lost), state 70 no ground truth (left out)
    assert len(rebuilt) == len(log) - 2 and metrics['loop']['ground_truth_missing'] == 1
    keep = np.r_[0:50, 51:70, 71:len(log)]
    np.testing.assert_allclose(rebuilt.x, log.x[keep], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rebuilt.v, log.v[:1])


def test_the_simulator_publishes_the_measured_state_and_the_truth(harness):
    """joint_states carries the measurement, joint_states/ground_truth the true state with
    the same stamp; a state republished (no σ in time) is measured the same."""
    from sensor_msgs.msg import JointState

    from soft_arm_sim.ros.simulator_node import SimulatorNode
    from ros_harness import sigma_msg
    params = {'sensing.noise_q': 1e-3, 'sensing.noise_v': 1e-2, 'sensing.seed': 4}
    states = harness.collect(JointState, T.JOINT_STATES)
    truth = harness.collect(JointState, T.GROUND_TRUTH)
    sim = harness.add(SimulatorNode, lockstep=True, marker_rate_hz=0.0, command_timeout_s=0.05,
                      wait_for_subscribers=1, **params)
    pub = harness.publisher(JointState, T.SIGMA)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: len(states) >= 3 and len(truth) >= 3, 30.0)
    assert sim.count['states_republished'] >= 2
    pub.publish(sigma_msg([0.02, -0.01]))
    stamp = lambda m: m.header.stamp.sec * 10**9 + m.header.stamp.nanosec   # noqa: E731
    assert harness.spin_until(lambda: any(stamp(m) == 1_000_000 for _, m in truth) and
                              any(stamp(m) == 1_000_000 for _, m in states), 30.0)
    sensors = Sensors(N, params)
    for k in (0, 1):
        got = [m for _, m in states if stamp(m) == k * 1_000_000]
        true = [m for _, m in truth if stamp(m) == k * 1_000_000]
        assert len(got) == len(true) and (k == 1 or len(got) >= 3)
        q, v = np.array(true[0].position), np.array(true[0].velocity)
        mq, mv = sensors.measure(k, q, v)
        for m, t in zip(got, true):                       # every copy of state k the same
            np.testing.assert_array_equal(m.position, mq)
            np.testing.assert_array_equal(m.velocity, mv)
            np.testing.assert_array_equal(m.effort, t.effort)
            np.testing.assert_array_equal(t.position, q)
    assert np.max(np.abs(np.array(got[0].position) - q)) > 1e-4     # the noise is on the wire
