"""Bare-rclpy floors for the stack's loop figures (used by ``soft-arm-bench-stack``).

* :func:`rclpy_floor` — the round trip of a JointState to an echo process and back.
* :func:`responder_cpu` — the CPU a bare rclpy process uses per state to take a
  JointState and publish an answer (the controller's own floor, without any law).
* :func:`paced_floor` — the real-time loop without any physics: a 1-kHz paced
  JointState to a responder that busy-waits ``compute_s`` (the controller's arithmetic)
  and answers with a 2-value Float64MultiArray, a third process taking both topics every
  10 ms (the recorder), on SCHED_FIFO and with the PM QoS request, like the stack. Its
  fraction of states answered before the next one bounds what the stack can reach on
  this machine with rclpy.
"""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np

_ECHO = r'''
import os, sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from soft_arm_sim.ros.executors import default_executor
from soft_arm_sim.ros.qos import STATE_QOS
compute_s, prio, mode = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
rclpy.init()
n = Node('bench_echo')
if mode == 'echo':
    pub = n.create_publisher(JointState, 'bench/pong', STATE_QOS)
    n.create_subscription(JointState, 'bench/ping', pub.publish, STATE_QOS)
elif mode == 'answer':
    pub = n.create_publisher(Float64MultiArray, 'bench/pong', STATE_QOS)
    out = Float64MultiArray(data=[0.0, 0.0])
    def answer(raw):
        end = time.perf_counter() + compute_s
        while time.perf_counter() < end:
            pass
        pub.publish(out)
    n.create_subscription(JointState, 'bench/ping', answer, STATE_QOS, raw=True)
else:                                      # listen: the recorder's pattern, takes every 10 ms
    from soft_arm_sim.ros.executors import take_all
    subs = [n.create_subscription(t, topic, lambda m: None, STATE_QOS, raw=True)
            for t, topic in ((JointState, 'bench/ping'), (Float64MultiArray, 'bench/pong'))]
if prio:
    for tid in os.listdir('/proc/self/task'):
        os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
try:
    if mode == 'listen':
        while rclpy.ok():
            for s in subs:
                for _ in take_all(s):
                    pass
            time.sleep(0.01)
    else:
        ex = default_executor()()
        ex.add_node(n)
        while rclpy.ok():
            ex.spin_once(timeout_sec=1.0)
except (KeyboardInterrupt, Exception):
    pass
'''


def _helper(compute_s: float, prio: int, mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-c', _ECHO, str(compute_s), str(prio), mode])


def _wait_matched(node, pub, topic, timeout_s=30.0) -> None:
    import rclpy
    deadline = time.monotonic() + timeout_s
    while (pub.get_subscription_count() < 1 or node.count_publishers(topic) < 1) \
            and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)


def rclpy_floor(count: int = 2000, joints: int = 40) -> tuple[float, float]:
    """(median, p99) round trip, ms, of a JointState with ``joints`` joints to an echo
    process and back (rclpy SingleThreadedExecutor here, the normal scheduler)."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from soft_arm_sim.ros.qos import STATE_QOS
    echo = _helper(0.0, 0, 'echo')
    rclpy.init()
    node = Node('bench_ping')
    got = []
    node.create_subscription(JointState, 'bench/pong', lambda m: got.append(time.perf_counter()),
                             STATE_QOS)
    pub = node.create_publisher(JointState, 'bench/ping', STATE_QOS)
    msg = JointState(name=[f'j{i}' for i in range(joints)], position=[0.0] * joints,
                     velocity=[0.0] * joints, effort=[0.0] * joints)
    rtt = []
    try:
        _wait_matched(node, pub, 'bench/pong')
        for _ in range(count):
            n0, t0 = len(got), time.perf_counter()
            pub.publish(msg)
            while len(got) == n0 and time.perf_counter() - t0 < 1.0:
                rclpy.spin_once(node, timeout_sec=0.1)
            if len(got) > n0:
                rtt.append((got[-1] - t0) * 1e3)
    finally:
        echo.terminate()
        echo.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown()
    return float(np.median(rtt)), float(np.percentile(rtt, 99))


def paced_floor(count: int = 20000, period: float = 1e-3, compute_s: float = 150e-6,
                joints: int = 20, prio: int = 20) -> dict:
    """The loop of the stack without physics (module docstring): ``in_time`` (fraction of
    the ``count`` states answered before the next), latency median / p99 (ms)."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from soft_arm_sim.ros.pacing import DeadlineLoop
    from soft_arm_sim.ros.executors import OwnSubscription
    from soft_arm_sim.ros.qos import STATE_QOS
    from soft_arm_sim.ros.realtime import hold_cpu_latency
    helpers = [_helper(compute_s, prio, 'answer'), _helper(0.0, min(prio, 5), 'listen')]
    rclpy.init()
    node = Node('bench_loop')
    pub = node.create_publisher(JointState, 'bench/ping', STATE_QOS)
    pong = OwnSubscription(node, Float64MultiArray, 'bench/pong', STATE_QOS)
    msg = JointState(name=[f'joint_{i}' for i in range(joints)], position=[0.0] * joints,
                     velocity=[0.0] * joints, effort=[0.0] * joints)
    sent, got, pm_qos = [], [], None

    def tick() -> bool:
        if len(sent) < count:
            sent.append(time.monotonic())
            pub.publish(msg)
        elif time.monotonic() - sent[-1] > 0.1:         # the last answers are in
            loop.stop()
        return True
    loop = DeadlineLoop(period, tick, pong, lambda _m: got.append(time.monotonic()),
                        lambda: None, name='bench_loop')
    try:
        _wait_matched(node, pub, 'bench/pong')
        while pub.get_subscription_count() < 2:
            time.sleep(0.05)
        if prio:                                      # as the stack: SCHED_FIFO, PM QoS
            for tid in os.listdir('/proc/self/task'):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))
            pm_qos = hold_cpu_latency(node, 0)
        loop.start()
        loop.thread.join()
    finally:
        if pm_qos is not None:
            os.close(pm_qos)
        for h in helpers:
            h.terminate()
            h.wait(timeout=10)
        pong.destroy()
        node.destroy_node()
        rclpy.try_shutdown()
    n = min(len(sent), len(got))                 # answered in order, none lost (reliable)
    sent_s, got_s = np.asarray(sent), np.asarray(got[:n])
    ms = (got_s - sent_s[:n]) * 1e3
    in_time = int(np.sum(got_s[:-1] < sent_s[1:n])) + (n == len(sent))
    return {'in_time': in_time / len(sent), 'answered': n, 'sent': len(sent),
            'latency_median_ms': float(np.median(ms)), 'latency_p99_ms': float(np.percentile(ms, 99))}


def _cpu_s(pid: int) -> float:
    """user + sys CPU time of process ``pid``, s (Linux /proc)."""
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def responder_cpu(count: int = 10000, joints: int = 20, period: float = 1e-3) -> float:
    """CPU per state, ms, of a bare rclpy responder (the :func:`paced_floor` answerer with
    no busy work, the stack's executor) answering ``count`` ``joints``-joint JointStates
    sent every ``period`` s: what any rclpy controller pays per state before its law."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from soft_arm_sim.ros.qos import STATE_QOS
    helper = _helper(0.0, 0, 'answer')
    rclpy.init()
    node = Node('bench_cpu')
    pub = node.create_publisher(JointState, 'bench/ping', STATE_QOS)
    got = []
    node.create_subscription(Float64MultiArray, 'bench/pong', lambda _m: got.append(1),
                             STATE_QOS, raw=True)
    msg = JointState(name=[f'joint_{i}' for i in range(joints)], position=[0.0] * joints,
                     velocity=[0.0] * joints, effort=[0.0] * joints)
    try:
        _wait_matched(node, pub, 'bench/pong')
        c0 = _cpu_s(helper.pid)
        for _ in range(count):
            pub.publish(msg)
            end = time.monotonic() + period
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=max(0.0, end - time.monotonic()))
        cpu = _cpu_s(helper.pid) - c0
    finally:
        helper.terminate()
        helper.wait(timeout=10)
        node.destroy_node()
        rclpy.try_shutdown()
    return 1e3 * cpu / count
