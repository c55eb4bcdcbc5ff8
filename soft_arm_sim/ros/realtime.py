"""Real-time set-up of a node process: SCHED_FIFO, the CPUs it runs on and the PM QoS CPU
wake-up latency request (``sched_priority``, ``cpu_affinity``, ``cpu_latency_us``), one BLAS
thread, and freezing the start-up objects."""
from __future__ import annotations

import gc
import os
import struct

from rclpy.node import Node

from soft_arm_sim.config.params import Param

#: Every soft_arm node: its scheduling (applied by :func:`run_node`).
SCHED_PARAMS = [Param('sched_priority', 0, 'SCHED_FIFO priority of every thread of the node '
                      'process (needs root, CAP_SYS_NICE or an rtprio limit; else a warning '
                      'and the normal scheduler); 0: the normal scheduler', lo=0, hi=99),
                Param('cpu_latency_us', -1, 'while the node runs, ask the kernel (PM QoS, '
                      '/dev/cpu_dma_latency) for CPU wake-up latency at most this, µs: idle '
                      'CPUs then poll instead of sleeping (needs root; else a warning); '
                      '-1: no request', lo=-1, hi=10**6),
                Param('cpu_affinity', [-1], 'CPUs every thread of the node process may run '
                      'on (sched_setaffinity; threads started later inherit them); [-1]: '
                      'any', lo=-1, hi=4095)]


def set_cpu_affinity(node: Node, cpus) -> bool:
    """Pin every thread of this process to ``cpus`` (a list of CPU ids; [-1] or empty:
    no pinning); warn and return False when that is not possible (a CPU this process may
    not use). Why (docs/realtime.md): the simulator and the controller on a core each stop
    the kernel from migrating either loop, with its DDS threads, onto the other's core."""
    cpus = sorted({int(c) for c in cpus if int(c) >= 0})
    if not cpus:
        return False
    try:
        for tid in os.listdir('/proc/self/task'):
            os.sched_setaffinity(int(tid), cpus)
    except (OSError, AttributeError) as exc:
        node.get_logger().warning(f'cpu_affinity {cpus}: not applied ({exc})')
        return False
    node.get_logger().info(f'CPU affinity {cpus}')
    return True


def set_fifo_priority(node: Node, priority: int) -> bool:
    """Put every thread of this process (threads started later inherit it) on SCHED_FIFO
    at ``priority``; warn and return False where that is not permitted.

    Why: on 2 cores four processes and their DDS threads compete, and a controller or
    simulator preempted for a millisecond misses its state. Measured (20-s real-time
    planar circle, alternating runs, the PM QoS request on): states answered before the
    next one 98.9 / 98.1 % with the normal scheduler (latency median 0.42 ms, p99
    1.1–1.7 ms), 99.8 / 99.8 % with simulator and controller at 20, the trajectory at 10
    and the recorder at 5 (median 0.50–0.55 ms, p99 0.78–0.85 ms): FIFO cuts the tail.
    Simulator 30 / controller 20 or 20 / 30 were no better. The kernel still reserves 5 %
    for the rest (sched_rt_runtime_us)."""
    if not priority:
        return False
    try:
        for tid in os.listdir('/proc/self/task'):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        node.get_logger().warning(f'sched_priority {priority}: SCHED_FIFO not permitted '
                                  f'({exc}): the normal scheduler')
        return False
    node.get_logger().info(f'SCHED_FIFO priority {priority}')
    return True


PM_QOS_DEVICE = '/dev/cpu_dma_latency'


def hold_cpu_latency(node: Node, latency_us: int) -> int | None:
    """Hold a PM QoS request for CPU wake-up latency ≤ ``latency_us`` µs until the returned
    file descriptor is closed (at the latest when the process ends); warn and return None
    where that is not permitted. The knob cyclictest uses.

    Why: an idle vCPU of this VM halts (cpuidle ``haltpoll``: it polls 50 µs, then halts)
    and every DDS message that wakes a thread on it pays the hypervisor's wake-up. With 0
    µs the idle CPUs poll instead. Measured (20-s real-time planar circle, alternating
    runs): states answered in time 96.6 / 95.1 % → 99.7 / 99.6 %, the state → σ latency
    median 0.66 / 0.67 → 0.52 / 0.55 ms, p99 1.31 / 1.32 → 0.82 / 0.85 ms. The cost: the
    idle CPUs spin (the host sees them busy; the nodes' own CPU time does not change)."""
    if latency_us < 0:
        return None
    try:
        fd = os.open(PM_QOS_DEVICE, os.O_WRONLY)
        os.write(fd, struct.pack('i', latency_us))
    except OSError as exc:
        node.get_logger().warning(f'cpu_latency_us {latency_us}: no PM QoS request ({exc})')
        return None
    node.get_logger().info(f'PM QoS: CPU wake-up latency ≤ {latency_us} µs while running')
    return fd


def freeze_startup_objects() -> None:
    """Collect once, then move every object alive (modules, the model, the node) out of
    the cyclic garbage collector's reach (``gc.freeze``). Why: a full collection of a
    node's ~60 000 start-up objects takes 10–16 ms on this machine (idle), and one in
    the 1-kHz loop showed up as a 31-state burst of late σ; afterwards a full collection
    scans only what the loop itself keeps."""
    gc.collect()
    gc.freeze()


