"""The rule for the target at a state's stamp (soft_arm_control.core.target_sync)."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_control.core.target_sync import HOW, TargetStream, extrapolate, hermite5, \
    targets_at
from soft_arm_control.core.targets import Trajectory


def poly(c, t):
    """(p, p', p'') of the polynomial with coefficient rows c (degree ascending, m cols)."""
    P = np.polynomial.polynomial
    return tuple(np.array([P.polyval(t, P.polyder(c[:, j], d)) for j in range(c.shape[1])])
                 for d in range(3))


@pytest.mark.parametrize('degree', [0, 1, 2, 3, 4, 5])
def test_hermite5_is_exact_on_polynomials_up_to_degree_5(rng, degree):
    c = rng.normal(size=(degree + 1, 2))
    t0, t1 = 3.21, 3.23
    for t in np.linspace(t0, t1, 7):
        got = hermite5(t, t0, *poly(c, t0), t1, *poly(c, t1))
        for g, e in zip(got, poly(c, t)):
            np.testing.assert_allclose(g, e, rtol=1e-9, atol=1e-9)


def test_hermite5_is_not_exact_on_degree_6(rng):
    c = np.zeros((7, 1))
    c[6] = 1.0
    t0, t1, t = 0.0, 1.0, 0.5
    x, _, _ = hermite5(t, t0, *poly(c, t0), t1, *poly(c, t1))
    assert abs(x[0] - 0.5 ** 6) > 1e-3                 # the test can fail


def test_interpolation_is_c2_across_samples():
    """Left and right of a sample the interpolants meet in value, slope and curvature
    (they both match the sample's x, v, a)."""
    traj = Trajectory(2, {'trajectory.sample_period_s': 0.01})
    left = hermite5(0.02, 0.01, *traj.sample(0.01), 0.02, *traj.sample(0.02))
    right = hermite5(0.02, 0.02, *traj.sample(0.02), 0.03, *traj.sample(0.03))
    for a, b in zip(left, right):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_sampled_circle_equals_the_circle():
    """(27) sampled every 10 ms and interpolated is (27) to 1e-9 m at every state."""
    dense = Trajectory(2, {})
    sampled = Trajectory(2, {'trajectory.sample_period_s': 0.01})
    for k in range(0, 3000, 7):
        t_ns = k * 1_000_000
        for a, b in zip(sampled.at_state(t_ns), dense.sample(t_ns * 1e-9)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def stream_with(samples, **kw):
    s = TargetStream(extrapolation_ns=50_000_000, **kw)
    for t, (x, v, a) in samples.items():
        s.add('v', t, v)
        s.add('a', t, a)
        s.add('x', t, x)
    return s


def test_stream_policies():
    traj = Trajectory(2, {})
    samples = {t: traj.sample(t * 1e-9) for t in (0, 10_000_000, 20_000_000)}
    s = stream_with(samples)
    assert s.at(0)[3] == 'exact'
    x, v, a, how = s.at(15_000_000)
    assert how == 'interpolated'
    np.testing.assert_allclose(x, traj.sample(0.015)[0], atol=1e-12)
    x, v, a, how = s.at(30_000_000)
    assert how == 'extrapolated'
    np.testing.assert_allclose((x, v, a), extrapolate(*samples[20_000_000], 0.01))
    x, v, a, how = s.at(100_000_000)
    assert how == 'stale' and v is None and np.array_equal(x, samples[20_000_000][0])
    assert TargetStream(50_000_000).at(5)[3] == 'none'


def test_manual_target_applies_at_once_whatever_its_stamp():
    traj = Trajectory(2, {})
    s = stream_with({t: traj.sample(t * 1e-9) for t in (0, 10_000_000)})
    s.add('x', 1_700_000_000_000_000_000, np.array([0.5, 0.5]))      # a wall-clock stamp
    x, v, a, how = s.at(5_000_000)
    assert how == 'manual' and v is None and np.array_equal(x, [0.5, 0.5])
    assert s.settled(5_000_000)
    s2 = stream_with({})
    s2.add('x', 0, np.array([0.4, 0.1]))                   # ros2 topic pub: stamp 0
    assert s2.at(123_000_000)[3] == 'manual'


def test_settled_waits_for_a_complete_sample_at_or_after_the_state():
    traj = Trajectory(2, {})
    x, v, a = traj.sample(0.01)
    s = stream_with({0: traj.sample(0.0)})
    assert s.settled(0) and not s.settled(5_000_000)
    s.add('v', 10_000_000, v)
    s.add('a', 10_000_000, a)
    assert not s.settled(5_000_000)                        # x not in yet
    s.add('x', 10_000_000, x)
    assert s.settled(5_000_000) and s.at(5_000_000)[3] == 'interpolated'


def test_batch_rule_equals_the_stream(rng):
    """targets_at (bag analysis) gives what TargetStream.at (the node) gives."""
    traj = Trajectory(2, {})
    stamps_s = np.sort(rng.choice(np.arange(0, 400) * 10_000_000, 30, replace=False))
    X, V, A = (np.array([traj.sample(t * 1e-9)[i] for t in stamps_s]) for i in range(3))
    states = np.sort(rng.integers(0, 4_200_000_000, 300))
    xd, vd, how = targets_at(states, stamps_s, X, V, A, 50_000_000)
    s = stream_with({int(t): (X[i], V[i], A[i]) for i, t in enumerate(stamps_s)}, buffer=1000)
    for k, t in enumerate(states):
        x, v, _, h = s.at(int(t))
        assert HOW[how[k]] == h
        if h != 'none':
            np.testing.assert_allclose(xd[k], x, rtol=0, atol=1e-15)
            np.testing.assert_allclose(vd[k], 0.0 if v is None else v, rtol=0, atol=1e-15)


def test_plausibility_drops_a_spoofed_state_and_follows_a_reset():
    from soft_arm_control.core.state_check import Plausibility
    P, n = 1_000_000, 4
    chk = Plausibility(P, 6.3, 1000.0, 0.01)
    q, v = np.full(n, 0.1), np.full(n, 0.2)
    assert chk.check(0, q, v) is None
    q1 = q + 1e-3 * v
    assert chk.check(P, q1, v) is None
    assert chk.check(2 * P, np.full(n, 1e6), v)[0] == 'states_rejected_bounds'
    assert chk.check(2 * P, q1 + 0.3, v)[0] == 'states_rejected_jump'      # spoofed
    q2 = q1 + 1e-3 * v
    assert chk.check(2 * P, q2, v) is None                                 # the real one
    assert chk.check(P, q1, v)[0] == 'states_rejected_stamp'               # replayed past
    rest = np.zeros(n)                                                     # a reset
    assert chk.check(3 * P, rest, 0 * v)[0] == 'states_rejected_jump'
    assert chk.check(3 * P, rest, 0 * v) is None                           # republished
    assert chk.check(4 * P, rest, 0 * v) is None
    # after lost states the trapezoid rule still holds: a spoofed state ahead is refused
    assert chk.check(9 * P, rest + 0.3, 0 * v)[0] == 'states_rejected_jump'
    assert chk.check(5 * P, rest, 0 * v) is None                           # the real next
    assert chk.check(8 * P, rest + 3e-3 * v, v) is None                   # 2 lost, moving


def test_smooth_samples_are_continuous_and_a_step_is_not():
    """The circle (27) sampled every 10 ms passes the smoothness test by 5 orders of
    magnitude; a 1-mm step, a velocity jump and a 0.42-m step do not."""
    from soft_arm_control.core.target_sync import continuous
    traj = Trajectory(2, {})
    for t in np.arange(0.0, 7.0, 0.37):
        assert continuous(0.01, *traj.sample(t), *traj.sample(t + 0.01), 1e-9)
    z = np.zeros(2)
    x = np.array([0.6, 0.4])
    assert not continuous(0.01, x, z, z, x + 1e-3, z, z)
    assert not continuous(0.01, x, z, z, x, np.array([0.0, 1.0]), z)
    assert not continuous(0.01, x, z, z, np.array([0.3, 0.7]), z, z)
    assert continuous(0.01, x, z, z, x, z, z)


def test_a_step_is_never_interpolated_by_any_consumer():
    """planar_step's samples around its first step (10 s): the stream, the offline runner
    (Trajectory.at_state) and the analysis (targets_at) all hold the old point until the
    step's sample, then the new one: the dense trajectory's targets, no feed-forward."""
    params = {'trajectory.type': 'steps', 'trajectory.times': [0.0, 10.0],
              'trajectory.points': [0.6, 0.4, 0.3, 0.7], 'trajectory.sample_period_s': 0.01}
    traj, dense = Trajectory(2, params), Trajectory(2, {**params, 'trajectory.sample_period_s': 0.0})
    grid = np.arange(995, 1003) * 10_000_000
    X, V, A = (np.array([traj.sample(t * 1e-9)[i] for t in grid]) for i in range(3))
    s = stream_with({int(t): (X[i], V[i], A[i]) for i, t in enumerate(grid)}, buffer=1000)
    states = np.arange(9_960, 10_010) * 1_000_000
    xd, vd, how = targets_at(states, grid, X, V, A, 50_000_000)
    for k, t in enumerate(states):
        want = dense.sample(t * 1e-9)
        x, v, a, h = s.at(int(t))
        assert h == ('step' if 9_990_000_000 < t < 10_000_000_000 else
                     'exact' if t % 10_000_000 == 0 else 'interpolated')
        assert HOW[how[k]] == h
        for got in (x, xd[k], traj.at_state(int(t))[0]):
            np.testing.assert_array_equal(got, want[0])
        assert not np.any(v) and not np.any(vd[k]) and not np.any(a)
