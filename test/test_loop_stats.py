"""The simulator's loop bookkeeping (σ paired with its state by its stamp), its σ intake
(the gate) and the deadline loop that takes σ itself, without ROS."""
import threading
import time
from collections import deque

import pytest

from soft_arm_sim.plant.loop_stats import RECENT, LoopStats
from soft_arm_sim.ros.pacing import DeadlineLoop
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.io.topics import answered_stamp, sigma_label, sigma_names

MS = 1_000_000


def sigma_bytes(values, stamp_ns: int = 0, names=None) -> bytes:
    """A ``sigma`` message's CDR bytes (JointState, σ in effort)."""
    names = sigma_names(len(values)) if names is None else names
    enc = JointStateEncoder(names, '', (0, 0, len(values)))
    return enc.encode(*divmod(stamp_ns, 1_000_000_000), (), (), values)


def test_old_bags_sigma_label_round_trip_and_foreign_labels():
    assert answered_stamp(sigma_label(12 * MS)) == 12 * MS
    for label in ('sigma', '', 'sigma@', 'sigma@-3', 'sigma@1.5', 'tick@5', 'sigma@x'):
        assert answered_stamp(label) is None


def test_pairing_by_stamp_in_time_late_extra_unpaired():
    st = LoopStats()
    st.published(0, 10.000)
    assert st.pair(0, 10.0004)                               # σ_0 in time
    st.published(1 * MS, 10.001)
    st.published(2 * MS, 10.002)                             # σ_1 missed its period
    assert not st.pair(1 * MS, 10.0023)                      # late: answers state 1
    assert st.pair(2 * MS, 10.0026)                          # σ_2 still in time
    assert not st.pair(2 * MS, 10.0027)                      # a second σ_2: extra
    assert not st.pair(None, 10.0028)                        # of no state: unpaired
    assert not st.pair(None, 10.0028)
    assert not st.pair(7 * MS, 10.0029)                      # a state never published
    fig = st.figures()
    assert (fig['states_answered_in_time'], fig['sigma_late'], fig['sigma_extra'],
            fig['sigma_unpaired']) == (2, 1, 1, 3)
    # latencies from each σ's own state: 0.4, 1.3 (late), 0.6, 0.7 ms
    assert sorted(st.latency) == pytest.approx([0.4e-3, 0.6e-3, 0.7e-3, 1.3e-3], abs=1e-9)


def test_a_lost_sigma_shifts_nothing():
    st = LoopStats()
    for k in range(100):
        st.published(k * MS, k * 1e-3)
        if k != 3:                                           # σ_3 never arrives
            assert st.pair(k * MS, k * 1e-3 + 5e-4)
    assert st.figures()['states_answered_in_time'] == 99


def test_lockstep_first_sigma_after_publication():
    st = LoopStats()
    st.published(0, 1.0)
    assert st.first_after_publication(1.0002)
    assert not st.first_after_publication(1.0003)
    assert st.figures()['sigma_extra'] == 1 and st.figures()['latency_median_ms'] == \
        pytest.approx(0.2, abs=1e-9)


class FakeSub:
    """A queue with the OwnSubscription interface (wait, take)."""

    def __init__(self):
        self.q = deque()
        self.cv = threading.Condition()

    def put(self, msg):
        with self.cv:
            self.q.append(msg)
            self.cv.notify()

    def wait(self, timeout_s):
        with self.cv:
            return bool(self.q) or self.cv.wait_for(lambda: bool(self.q), timeout_s)

    def take(self):
        with self.cv:
            out, self.q = list(self.q), deque()
        return [(m, 0) for m in out]


@pytest.mark.timing
def test_deadline_loop_hands_messages_before_the_next_tick_and_resyncs():
    sub, log, resyncs = FakeSub(), [], []
    n_ticks = 40

    def tick():
        log.append(('tick', time.monotonic()))
        if len(log) == 5:
            sub.put('sigma')                                 # arrives mid-period
        if sum(e[0] == 'tick' for e in log) == 20:
            time.sleep(0.05)                                 # 5 periods behind
        if sum(e[0] == 'tick' for e in log) >= n_ticks:
            loop.stop()
        return True
    loop = DeadlineLoop(0.01, tick, sub, lambda m: log.append((m, time.monotonic())),
                        lambda: resyncs.append(1))
    loop.start()
    loop.thread.join(5.0)
    assert not loop.thread.is_alive()
    kinds = [e[0] for e in log]
    i = kinds.index('sigma')
    assert kinds[i - 1] == 'tick' and kinds[i + 1] == 'tick'  # taken between two ticks
    assert kinds.count('tick') == n_ticks and resyncs == [1]  # behind once: one resync
    ticks = [t for kind, t in log if kind == 'tick']
    assert ticks[-1] - ticks[0] > (n_ticks - 1) * 0.01 - 0.002  # paced, never early


@pytest.mark.timing
def test_pm_qos_request_is_held_until_closed():
    import os
    import struct

    import rclpy.logging

    from soft_arm_sim.ros.realtime import PM_QOS_DEVICE, hold_cpu_latency

    class Stub:
        def get_logger(self):
            return rclpy.logging.get_logger('test_pm_qos')

    assert hold_cpu_latency(Stub(), -1) is None
    fd = hold_cpu_latency(Stub(), 7)
    if fd is None:
        pytest.skip(f'{PM_QOS_DEVICE} not writable here')

    def current() -> int:
        with open(PM_QOS_DEVICE, 'rb') as f:
            return struct.unpack('i', f.read(4))[0]
    try:
        assert current() <= 7
    finally:
        os.close(fd)
    assert current() > 7, 'request not released'


def test_stamp_zero_answers_state_zero_only_while_it_may_be_answered():
    real, lock = LoopStats(), LoopStats(1)
    for st in (real, lock):
        assert not st.answers_state(0)                       # nothing published: by hand
        st.published(0, 1.0)
        assert st.answers_state(0) and st.answers_state(5 * MS)
        st.published(1 * MS, 1.001)
    assert real.answers_state(0) and not lock.answers_state(0)   # a late σ_0 is paired
    for k in range(2, RECENT + 1):
        real.published(k * MS, 1.0 + k * 1e-3)
    assert not real.answers_state(0) and real.answers_state(MS)   # past the window


def test_sigma_gate_decodes_checks_and_refuses_a_hand_sigma_beside_a_controller():
    import numpy as np
    from soft_arm_sim.plant.sigma_gate import SigmaGate
    of_state = lambda ns: ns > 0                              # noqa: E731 - state 0 is past
    anyone = SigmaGate(2, 1e-3, 0.1, 1e4)
    sigma, stamp, bad = anyone.check(sigma_bytes([0.5, -0.25], 3 * MS), 0.0, of_state)
    assert bad is None and stamp == 3 * MS and sigma.tolist() == [0.5, -0.25]
    reasons = [anyone.check(raw, 0.0, of_state)[2][0] for raw in (
        sigma_bytes([1.0, 2.0, 3.0], MS), sigma_bytes([np.nan, 0.0], MS),
        sigma_bytes([1.0, 2.0], MS, names=['a', 'b']), b'\x00\x01\x00\x00\xff')]
    assert reasons == ['sigma_dropped_wrong_length', 'sigma_dropped_nonfinite',
                       'sigma_dropped_names', 'sigma_dropped_malformed']
    fresh = SigmaGate(2, 1e-3, 0.1, 1e4)
    assert fresh.check(sigma_bytes([1.0, 1.0]), 0.0, of_state)[1:] == (None, None)  # by hand
    assert fresh.check(sigma_bytes([1.0, 1.0], MS), 0.01, of_state)[2] is None       # controller
    assert fresh.check(sigma_bytes([1.0, 1.0]), 0.02, of_state)[2][0] == 'sigma_dropped_unlabelled'
    assert fresh.check(sigma_bytes([1.0, 1.0]), 0.2, of_state)[2] is None    # controller gone
    stack = SigmaGate(2, 1e-3, 0.1, 1e4, controller_only=True)
    for now in (0.0, 10.0):                                   # before any σ of a state, after
        assert stack.check(sigma_bytes([1.0, 1.0]), now, of_state)[2][0] == \
            'sigma_dropped_unlabelled'
    assert stack.check(sigma_bytes([1.0, 1.0]), 0.0, lambda ns: True)[1:] == (0, None)  # σ_0


def test_lateness_follows_the_floor_of_wall_minus_stamp():
    from soft_arm_control.core.lateness import Lateness
    lat = Lateness(rise_ns=2_000)
    wall0 = 5_000 * MS
    assert lat.late(0, wall0 + 400_000) == 0.0                   # the first sets the floor
    assert lat.late(1 * MS, wall0 + 1 * MS + 300_000) == 0.0     # a faster one lowers it
    assert lat.late(2 * MS, wall0 + 2 * MS + 1_300_000) == pytest.approx(1e-3 - 2e-6)
    for k in range(3, 3000):                                     # the schedule moved 5 ms
        late = lat.late(k * MS, wall0 + k * MS + 5_300_000)
    assert late == 0.0                                           # followed within 2.5 s
