"""Shared plumbing of the soft_arm nodes (rclpy only, no physics).

* :func:`declare_params` — every :class:`~soft_arm_sim.core.params.Param` spec as a ROS
  parameter (description with unit and allowed range, dynamic typing so that YAML ints
  and floats both work), read back and validated by :func:`~soft_arm_sim.core.params.resolve`.
* :data:`STATE_QOS`, :data:`LATCHED_QOS` — the QoS profiles of the topic contract.
* :class:`Dropped` — per-reason counters of rejected input with a throttled warning.
* :func:`run_node` — the Jazzy ``main()`` pattern of ros2/demos, written once.
* :class:`PollingExecutor`, :func:`take_all` — batched takes for nodes that need no
  per-message wake-up (the recorder); :class:`OwnSubscription` — one that a node's own
  thread waits on (the simulator's real-time loop).
* :func:`set_fifo_priority`, :func:`hold_cpu_latency` — SCHED_FIFO and the PM QoS CPU
  wake-up latency request of a real-time node (``sched_priority``, ``cpu_latency_us``).
"""
from __future__ import annotations

import array
import gc
import os
import signal
import struct
import time
from collections import Counter
from typing import Any, Iterable, Iterator

import numpy as np
import rclpy
import rclpy.executors
import rclpy.logging
import rclpy.task
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from soft_arm_sim.core.params import ConfigError, Param, resolve

# State-rate topics (joint_states, tip, sigma, target, tick): reliable and deep enough that
# a recorder never loses a message at 1 kHz.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Published once, kept for late joiners (robot_description).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Parameters every node accepts and ignores (used by the offline loader).
IGNORED_PARAMS = [Param('base_files', [''], 'parameter files an experiment file is layered on (loader only)')]


def steady_clock() -> Clock:
    """A steady (monotonic wall) clock, for timers that must not follow sim time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def _to_python(value: Any) -> Any:
    """ROS parameter value (arrays may come back as array.array) → plain Python."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    return list(value)


def as_array(x) -> array.array:
    """float64 vector → array.array('d'), the fast path of sequence<double> fields."""
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(x, dtype=float).tobytes())
    return out


def declare_params(node: Node, specs: Iterable[Param]) -> dict[str, Any]:
    """Declare ``specs`` (and the loader-only keys of IGNORED_PARAMS) on ``node``; return the validated values.

    Raises :class:`ConfigError` naming the key for a value out of range, and for an
    override (``--params-file``/``-p``) in one of the specs' namespaces that no spec
    declares (a typo must not be silently ignored).
    """
    specs = list(specs)
    values: dict[str, Any] = {}
    for spec in specs + IGNORED_PARAMS:
        if node.has_parameter(spec.key):
            continue
        desc = ParameterDescriptor(description=f'{spec.doc} ({spec.allowed()})',
                                   dynamic_typing=True)
        default = list(spec.default) if isinstance(spec.default, (list, tuple)) else spec.default
        node.declare_parameter(spec.key, default, desc)
    for spec in specs:
        values[spec.key] = _to_python(node.get_parameter(spec.key).value)
    spaces = {s.key.split('.')[0] for s in specs if '.' in s.key}
    declared = {s.key for s in specs} | {s.key for s in IGNORED_PARAMS}
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    for key, param in overrides.items():
        if key not in declared and key.split('.')[0] in spaces:
            values[key] = _to_python(param.value if isinstance(param, Parameter) else param)
    return resolve(specs, values)


class Dropped:
    """Per-reason counts of rejected messages, warning at most once per ``period_s``
    (wall time) per reason: ``drop('wrong_length', 'σ has 3 values, expected 2')``."""

    def __init__(self, node: Node, period_s: float = 1.0):
        self.node = node
        self.period_s = period_s
        self.counts: Counter[str] = Counter()
        self._last: dict[str, float] = {}

    def drop(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        now = time.monotonic()
        if now - self._last.get(reason, -1e300) >= self.period_s:
            self._last[reason] = now
            self.node.get_logger().warning(
                f'dropped message ({reason}, {self.counts[reason]} so far): {detail}')

    def __getitem__(self, reason: str) -> int:
        return self.counts[reason]


def after_discovery(node: Node, topics: Iterable[str], subscribers: Iterable[str], then,
                    timeout_s: float = 10.0, period_s: float = 0.02) -> None:
    """Call ``then()`` once each node named in ``subscribers`` is discovered subscribing
    to every topic of ``topics`` (so the node's publishers there have matched it); at
    once if there are none ('' entries are ignored); after ``timeout_s`` with a warning
    naming what is still missing (e.g. a recorder told to record other topics). Polled on
    a steady timer every ``period_s``.

    Used so that nothing is published before the recorder listens: DDS discovery between
    two processes can take seconds, and a volatile topic published meanwhile is lost to
    the late reader."""
    topics, subscribers = list(topics), [n for n in subscribers if n]

    def missing() -> list[str]:
        found = {t: {info.node_name for info in node.get_subscriptions_info_by_topic(t)}
                 for t in topics}
        return [f'{n} on {t}' for n in subscribers for t in topics if n not in found[t]]

    if not subscribers or not missing():
        then()
        return
    deadline = time.monotonic() + timeout_s

    def poll() -> None:
        late = missing()
        if late and time.monotonic() < deadline:
            return
        timer.cancel()
        node.destroy_timer(timer)
        if late:
            node.get_logger().warning(f'no subscription by {", ".join(late)} after '
                                      f'{timeout_s:g} s: starting without it')
        else:
            node.get_logger().info(f'{", ".join(subscribers)} discovered on '
                                   f'{", ".join(topics)}')
        then()
    timer = node.create_timer(period_s, poll, clock=steady_clock())


#: Every soft_arm node: its scheduling (applied by :func:`run_node`).
SCHED_PARAMS = [Param('sched_priority', 0, 'SCHED_FIFO priority of every thread of the node '
                      'process (needs root, CAP_SYS_NICE or an rtprio limit; else a warning '
                      'and the normal scheduler); 0: the normal scheduler', lo=0, hi=99),
                Param('cpu_latency_us', -1, 'while the node runs, ask the kernel (PM QoS, '
                      '/dev/cpu_dma_latency) for CPU wake-up latency at most this, µs: idle '
                      'CPUs then poll instead of sleeping (needs root; else a warning); '
                      '-1: no request', lo=-1, hi=10**6)]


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


class SoftArmNode(Node):
    """Base of the soft_arm nodes: ``exit_code`` (None while running) and ``done``, a
    future that :func:`run_node` spins until; :meth:`finish` completes it;
    ``sched_priority`` (:data:`SCHED_PARAMS`)."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.exit_code: int | None = None
        self.done = rclpy.task.Future()
        sched = declare_params(self, SCHED_PARAMS)
        self.sched_priority, self.cpu_latency_us = sched['sched_priority'], \
            sched['cpu_latency_us']

    def finish(self, code: int) -> None:
        """Stop the node's main loop with exit status ``code`` (0 ok)."""
        if self.exit_code is None:
            self.exit_code = code
        if not self.done.done():
            self.done.set_result(code)


def default_executor():
    """rclpy's EventsExecutor (Jazzy, experimental; ≈ 2× less overhead per message than
    the SingleThreadedExecutor in lockstep), else the SingleThreadedExecutor."""
    try:
        from rclpy.experimental import EventsExecutor
        return EventsExecutor
    except ImportError:  # pragma: no cover - older rclpy
        return rclpy.executors.SingleThreadedExecutor


def take_all(sub) -> Iterator[tuple[Any, int]]:
    """Every message queued on subscription ``sub`` now: ``(message, receive time)``, the
    receive time from DDS (ns since the epoch; ``time.time_ns()`` if the RMW gives none).
    Raw subscriptions yield the CDR ``bytes``."""
    take, msg_type, raw = sub.handle.take_message, sub.msg_type, sub.raw
    while (taken := take(msg_type, raw)) is not None:
        msg, info = taken
        yield msg, info.get('received_timestamp') or time.time_ns()


class OwnSubscription:
    """A subscription that no executor serves: the owner's thread waits on it (GIL
    released) with :meth:`wait` and takes with :meth:`take`.

    Why: a real-time loop thread that applies σ itself answers a state the moment σ is
    in the DDS queue; a σ delivered by the executor thread first waits for the GIL, which
    the loop thread holds while it integrates and publishes (measured: 4–5 % of states
    late by a few tens of µs). The subscription is taken out of the node's list (rclpy
    keeps no other record of it), so every executor, the EventsExecutor included, skips
    it; :meth:`destroy` (call before the node is destroyed) releases it."""

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        self.sub = node.create_subscription(msg_type, topic, lambda _m: None, qos)
        node._subscriptions.remove(self.sub)        # noqa: SLF001 - no executor serves it
        self._node = node
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)

    def wait(self, timeout_s: float) -> bool:
        """Block (GIL released) until a message is queued or ``timeout_s`` has passed;
        True if one is queued."""
        ws = self._wait_set
        ws.clear_entities()
        ws.add_subscription(self.sub.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        return ws.is_ready('subscription', 0)

    def take(self) -> Iterator[tuple[Any, int]]:
        """Every queued message, as :func:`take_all`."""
        return take_all(self.sub)

    def destroy(self) -> None:
        self._wait_set.destroy_when_not_in_use()
        self.sub.destroy()


class PollingExecutor:
    """Calls ``node.poll()`` every ``node.POLL_PERIOD_S`` s (monotonic) instead of waking on
    each message; the node takes its queues with :func:`take_all` and runs its periodic
    work there (rclpy timers and callbacks of the node are not run).

    Why: at 1 kHz a process pays its wake-up per message, not the take. Measured here
    (2 cores, one 20-joint JointState per ms): 337 µs CPU per message with the
    SingleThreadedExecutor, 86 with the EventsExecutor, 14 taken in batches. A node whose
    output may lag by a period (a recorder, whose log time is the DDS receive time) should
    poll. The subscription queues must hold a period of messages.
    """

    def __init__(self):
        self.node = None

    def add_node(self, node) -> None:
        self.node = node

    def spin_until_future_complete(self, future, timeout_sec: float) -> None:
        node, period = self.node, self.node.POLL_PERIOD_S
        end = time.monotonic() + timeout_sec
        while not future.done() and node.context.ok():
            node.poll()
            now = time.monotonic()
            if now >= end:
                return
            time.sleep(min(period, end - now))


def _stop_on_signal(node) -> None:
    """SIGINT/SIGTERM finish ``node`` (its loop ends with the context still up, so its
    ``on_stop`` can publish); a second signal interrupts at once."""
    def handler(signum, _frame):
        if node.exit_code is not None:
            raise KeyboardInterrupt
        node.get_logger().info(f'{signal.Signals(signum).name}: stopping')
        node.finish(0)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def freeze_startup_objects() -> None:
    """Collect once, then move every object alive (modules, the model, the node) out of
    the cyclic garbage collector's reach (``gc.freeze``). Why: a full collection of a
    node's ~60 000 start-up objects takes 10–16 ms on this machine (idle), and one in
    the 1-kHz loop showed up as a 31-state burst of late σ; afterwards a full collection
    scans only what the loop itself keeps."""
    gc.collect()
    gc.freeze()


def run_node(node_cls, args=None, executor_cls=None) -> int:
    """``main()`` of a node: init, construct (ConfigError ⇒ exit 2), spin until the node
    finishes or Ctrl-C / external shutdown, destroy, shut down; return the exit code.

    A node class with ``STOP_ON_SIGNAL = True`` gets SIGINT/SIGTERM as a request to finish
    (:func:`_stop_on_signal`, reaction within the 1-s spin timeout) instead of rclpy's
    shutdown of the context, and its ``on_stop()`` runs before it is destroyed."""
    graceful = getattr(node_cls, 'STOP_ON_SIGNAL', False)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO if graceful else None)
    node = pm_qos = None
    try:
        try:
            node = node_cls()
        except ConfigError as exc:
            rclpy.logging.get_logger(getattr(node_cls, 'NODE_NAME', node_cls.__name__)).error(
                f'configuration error: {exc}')
            return 2
        if graceful:
            _stop_on_signal(node)
        freeze_startup_objects()
        executor = (executor_cls or default_executor())()
        executor.add_node(node)
        set_fifo_priority(node, getattr(node, 'sched_priority', 0))
        pm_qos = hold_cpu_latency(node, getattr(node, 'cpu_latency_us', -1))
        done = getattr(node, 'done', rclpy.task.Future())
        while not done.done():
            # a finite timeout: the EventsExecutor of rclpy 7.1 hangs without callbacks
            # in spin_until_future_complete(future) with no timeout
            executor.spin_until_future_complete(done, timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            if graceful and hasattr(node, 'on_stop'):
                node.on_stop()
            node.destroy_node()
        if pm_qos is not None:
            os.close(pm_qos)
        rclpy.try_shutdown()
    code = getattr(node, 'exit_code', None)
    return 0 if code is None else int(code)
