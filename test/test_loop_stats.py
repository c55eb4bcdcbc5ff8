"""The simulator's loop bookkeeping (σ paired with its state by the stamp in its label)
and the deadline loop that takes σ itself, without ROS."""
import threading
import time
from collections import deque

import pytest

from soft_arm_sim.core.loop_stats import LoopStats
from soft_arm_sim.ros.pacing import DeadlineLoop
from soft_arm_sim.io.topics import answered_stamp, sigma_label

MS = 1_000_000


def test_sigma_label_round_trip_and_foreign_labels():
    assert answered_stamp(sigma_label(12 * MS)) == 12 * MS
    for label in ('sigma', '', 'sigma@', 'sigma@-3', 'sigma@1.5', 'tick@5', 'sigma@x'):
        assert answered_stamp(label) is None


def test_pairing_by_stamp_in_time_late_extra_unpaired():
    st = LoopStats()
    st.published(0, 10.000)
    assert st.pair(sigma_label(0), 10.0004)                  # σ_0 in time
    st.published(1 * MS, 10.001)
    st.published(2 * MS, 10.002)                             # σ_1 missed its period
    assert not st.pair(sigma_label(1 * MS), 10.0023)         # late: answers state 1
    assert st.pair(sigma_label(2 * MS), 10.0026)             # σ_2 still in time
    assert not st.pair(sigma_label(2 * MS), 10.0027)         # a second σ_2: extra
    assert not st.pair('sigma', 10.0028)                     # no stamp: unpaired
    assert not st.pair(None, 10.0028)
    assert not st.pair(sigma_label(7 * MS), 10.0029)         # a state never published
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
            assert st.pair(sigma_label(k * MS), k * 1e-3 + 5e-4)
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


def test_sigma_gate_controller_only_refuses_unlabelled_sigma_from_the_start():
    import numpy as np
    from soft_arm_sim.core.sigma_gate import SigmaGate
    anyone = SigmaGate(2, 1e-3, 0.1, 1e4)
    assert anyone.check(np.ones(2), None, 0.0) is None              # by hand, no controller
    assert anyone.check(np.ones(2), sigma_label(0), 0.01) is None
    assert anyone.check(np.ones(2), None, 0.02)[0] == 'sigma_dropped_unlabelled'
    stack = SigmaGate(2, 1e-3, 0.1, 1e4, controller_only=True)
    assert stack.check(np.ones(2), None, 0.0)[0] == 'sigma_dropped_unlabelled'   # before any
    assert stack.check(np.ones(2), sigma_label(0), 0.01) is None
    assert stack.check(np.ones(2), None, 10.0)[0] == 'sigma_dropped_unlabelled'  # and after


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
