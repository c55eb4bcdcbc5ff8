"""``soft-arm-bench-stack``: figures of the process stack (prints, asserts nothing).

Runs ``soft-arm-launch planar_circle`` in real time and in lockstep (recorder on) for
``--duration`` s and prints per run: the fraction of states answered by a σ before the
next state and the state → σ latency (median / p99, ms) from the simulator's
/diagnostics and from the bag's log times, the RMS tip error, and the CPU of the stack
(user + sys of the node processes / wall: % of one core and of both cores). Then a
bare-rclpy floor: the round-trip latency of a 40-joint JointState between two processes.
Numbers measured on a shared, loaded machine are noisy.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from .bringup import STACK_TARGETS, launch

_ECHO = r'''
import sys, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from soft_arm_sim.ros_util import STATE_QOS
rclpy.init()
n = Node('bench_echo')
pub = n.create_publisher(JointState, 'bench/pong', STATE_QOS)
n.create_subscription(JointState, 'bench/ping', pub.publish, STATE_QOS)
try:
    rclpy.spin(n)
except (KeyboardInterrupt, Exception):
    pass
'''


def rclpy_floor(count: int = 2000, joints: int = 40) -> tuple[float, float]:
    """(median, p99) round trip, ms, of a JointState with ``joints`` joints to an echo
    process and back (rclpy SingleThreadedExecutor on both sides)."""
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from .ros_util import STATE_QOS
    echo = subprocess.Popen([sys.executable, '-c', _ECHO])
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
        deadline = time.monotonic() + 30.0
        while (pub.get_subscription_count() < 1 or node.count_publishers('bench/pong') < 1) \
                and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        time.sleep(0.5)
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


def report(label: str, res, duration: float, offline_rms: float | None = None) -> None:
    m = res.metrics or {}
    loop = m.get('loop') or {}
    states = loop.get('states') or 0
    answered = (states - 1 - loop.get('missed_cycles', 0)) / max(states - 1, 1) if states else None
    in_time = loop.get('states_answered_in_time')
    cores = os.cpu_count() or 1
    cpu = 100.0 * res.cpu_s / max(res.wall_s, 1e-9)
    print(f'{label}: exit {res.code}, {duration:g} s sim in {res.wall_s:.1f} s wall (start-up '
          f'included), bag {res.bag}')
    if res.bag is not None:
        from .bagio import iter_raw
        logs = [t for *_, t, _ in iter_raw(res.bag, ['joint_states'])]
        if logs:
            print(f'  the loop: first → last state in {(max(logs) - min(logs)) * 1e-9:.1f} s wall '
                  '(recorder log times)')
    print(f'  states {states}; answered before the next state: simulator /diagnostics '
          + (f'{100 * in_time / max(states, 1):.1f} %' if in_time is not None else 'n/a')
          + ', bag log times (includes the recorder\'s own lag) '
          + (f'{100 * answered:.1f} %' if answered is not None else 'n/a'))
    print(f'  state→σ latency, simulator /diagnostics: median '
          f'{loop.get("sim_latency_median_ms")} ms, p99 {loop.get("sim_latency_p99_ms")} ms')
    print(f'  state→σ latency, bag log times: median {loop.get("latency_median_ms")} ms, '
          f'p99 {loop.get("latency_p99_ms")} ms')
    print(f'  RMS tip error {m.get("rms_error_m")} m (ideal (26): {m.get("ideal_rms_error_m")} m'
          + (f'; offline runner {offline_rms} m, ratio {m["rms_error_m"] / offline_rms:.6f}'
             if offline_rms and m.get('rms_error_m') is not None else '') + ')')
    print(f'  CPU of the stack: {cpu:.0f} % of one core, {cpu / cores:.0f} % of {cores} cores; '
          'per node (s): ' + ', '.join(f'{n} {c:.1f}' for n, c in res.node_cpu_s.items()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='soft-arm-bench-stack', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=60.0, help='s of simulation time per run')
    ap.add_argument('--bag-dir', default=None, help='bags go here (default: a temp folder)')
    ap.add_argument('--floor-count', type=int, default=2000, help='round trips of the floor')
    ap.add_argument('--no-realtime', action='store_true',
                    help='the stack without SCHED_FIFO priorities (soft-arm-launch --no-realtime)')
    a = ap.parse_args(argv)
    bag_dir = a.bag_dir or tempfile.mkdtemp(prefix='soft_arm_bench_')
    stamp = time.strftime('%Y%m%d_%H%M%S')
    code = 0
    from soft_arm_control import experiment                 # the same config offline
    offline_rms = experiment.run({**experiment.load('planar_circle'), **STACK_TARGETS},
                                 a.duration).metrics()['rms_error_m']
    for label, lockstep in (('real time', False), ('lockstep', True)):
        res = launch('planar_circle', a.duration, lockstep=lockstep, bag_dir=bag_dir,
                     realtime=not a.no_realtime,
                     run_name=f'bench_{"lockstep" if lockstep else "realtime"}_{stamp}',
                     out=open(os.devnull, 'w'))
        report(label, res, a.duration, offline_rms)
        code = code or res.code
    med, p99 = rclpy_floor(a.floor_count)
    print(f'bare rclpy floor, 40-joint JointState round trip between two processes: '
          f'median {med:.3f} ms, p99 {p99:.3f} ms ({a.floor_count} round trips)')
    print('(shared machine: timings are noisy)')
    return code


if __name__ == '__main__':
    sys.exit(main())
