"""The base of every soft_arm node and its one stop path (rclpy).

* :class:`SoftArmNode` — ``exit_code``, ``done`` (a future :func:`run_node` spins until),
  :meth:`~SoftArmNode.finish`; scheduling parameters (:data:`~soft_arm_sim.ros.realtime.SCHED_PARAMS`).
* :func:`run_node` — the Jazzy ``main()`` pattern of ros2/demos, written once, with one
  stop path for every node: SIGINT or SIGTERM (once or several times) ask the node to
  finish; its spin ends, ``on_stop()`` runs with the context still valid (a last
  publication), the node is destroyed, the context shut down — never a traceback.
* :class:`Dropped` — per-reason counters of rejected input with a throttled warning.
* :func:`after_discovery` — start something once named nodes listen.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from collections import Counter
from typing import Iterable

import rclpy
import rclpy.logging
import rclpy.task
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from soft_arm_sim.config.param_files import no_own_section, params_files_in
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.ros.executors import default_executor
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import steady_clock
from soft_arm_sim.blas import one_blas_thread
from soft_arm_sim.ros.realtime import SCHED_PARAMS, freeze_startup_objects, hold_cpu_latency, \
    set_cpu_affinity, set_fifo_priority


class Dropped:
    """Per-reason counts of rejected messages, warning at most once per ``period_s``
    (wall time) per reason: ``drop('wrong_length', 'σ has 3 values, expected 2')``.
    Reasons in ``expected`` are part of the protocol (e.g. a lockstep simulator republishing
    a state): counted, logged at debug level only."""

    def __init__(self, node: Node, period_s: float = 1.0, expected: tuple = ()):
        self.node = node
        self.period_s = period_s
        self.expected = frozenset(expected)
        self.counts: Counter[str] = Counter()
        self._last: dict[str, float] = {}

    def drop(self, reason: str, detail: str) -> None:
        self.counts[reason] += 1
        if reason in self.expected:
            self.node.get_logger().debug(f'{reason}: {detail}')
            return
        now = time.monotonic()
        if now - self._last.get(reason, -1e300) >= self.period_s:
            self._last[reason] = now
            self.node.get_logger().warning(
                f'dropped message ({reason}, {self.counts[reason]} so far): {detail}')

    def __getitem__(self, reason: str) -> int:
        return self.counts[reason]


def after_discovery(node: Node, topics: Iterable[str], subscribers: Iterable[str], then,
                    timeout_s: float = 10.0, period_s: float = 0.02,
                    publishers: Iterable = ()) -> None:
    """Call ``then()`` once each node named in ``subscribers`` is discovered subscribing
    to every topic of ``topics`` (so the node's publishers there have matched it); at
    once if there are none ('' entries are ignored); after ``timeout_s`` with a warning
    naming what is still missing (e.g. a recorder told to record other topics). Polled on
    a steady timer every ``period_s``.

    Used so that nothing is published before the recorder listens: DDS discovery between
    two processes can take seconds, and a volatile topic published meanwhile is lost to
    the late reader. ``publishers``: the node's publishers there, which must also have
    matched as many subscriptions (the graph can list a subscriber before its endpoint has
    matched the publisher: a message published in between is lost too)."""
    topics, subscribers, publishers = list(topics), [n for n in subscribers if n], \
        list(publishers)

    def missing() -> list[str]:
        found = {t: {info.node_name for info in node.get_subscriptions_info_by_topic(t)}
                 for t in topics}
        late = [f'{n} on {t}' for n in subscribers for t in topics if n not in found[t]]
        return late + [f'{len(subscribers)} matched on {pub.topic_name}' for pub in publishers
                       if pub.get_subscription_count() < len(subscribers)]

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


class SoftArmNode(Node):
    """Base of the soft_arm nodes: ``exit_code`` (None while running) and ``done``, a
    future that :func:`run_node` spins until; :meth:`finish` completes it;
    ``sched_priority`` (:data:`SCHED_PARAMS`)."""

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self.exit_code: int | None = None
        self.done = rclpy.task.Future()
        sched = declare_params(self, SCHED_PARAMS)
        self.sched_priority, self.cpu_latency_us, self.cpu_affinity = \
            sched['sched_priority'], sched['cpu_latency_us'], sched['cpu_affinity']

    def say(self, severity: str, text: str, every_s: float = 2.0) -> None:
        """Log ``text`` at ``severity`` ('error', 'warning', 'info'), one text at most
        every ``every_s`` (wall): the core's messages (its ``log`` callback)."""
        now = time.monotonic()
        said = self.__dict__.setdefault('_said', {})          # text → when, s
        if now - said.get(text, -1e9) < every_s:
            return
        said[text] = now
        logger = self.get_logger()          # rclpy: one severity per call site
        if severity == 'error':
            logger.error(text)
        elif severity == 'warning':
            logger.warning(text)
        else:
            logger.info(text)

    def on_signal(self, name: str) -> None:
        """SIGINT/SIGTERM ``name``: finish (a node may first drain, like the recorder)."""
        self.get_logger().info(f'{name}: stopping')
        self.finish(0)

    def finish(self, code: int) -> None:
        """Stop the node's main loop with exit status ``code`` (0 ok)."""
        if self.exit_code is None:
            self.exit_code = code
        if not self.done.done():
            self.done.set_result(code)


def _stop_on_signal(node) -> None:
    """SIGINT/SIGTERM finish ``node``: its spin ends with the context still up, so that
    ``on_stop`` can publish; a repeated signal is logged and changes nothing (the stop is
    already under way and bounded)."""
    def handler(signum, _frame):
        name = signal.Signals(signum).name
        if node.exit_code is not None:
            node.get_logger().info(f'{name}: already stopping')
            return
        node.on_signal(name)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def run_node(node_cls, args=None, executor_cls=None) -> int:
    """``main()`` of a node: init, construct (ConfigError ⇒ one line, exit 2), spin until
    the node finishes or a signal asks it to, ``on_stop()``, destroy, shut down; return
    the node's exit code."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = pm_qos = None
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            node = node_cls()
        except ConfigError as exc:
            rclpy.logging.get_logger(getattr(node_cls, 'NODE_NAME', node_cls.__name__)).error(
                f'configuration error: {exc}')
            return 2
        _stop_on_signal(node)
        files = params_files_in(sys.argv if args is None else args)
        if (warning := no_own_section(files, node.get_fully_qualified_name())) is not None:
            node.get_logger().warning(warning)
        if (why := one_blas_thread()) is not None:
            node.get_logger().warning(why)
        freeze_startup_objects()
        executor = (executor_cls or default_executor())()
        executor.add_node(node)
        set_fifo_priority(node, getattr(node, 'sched_priority', 0))
        set_cpu_affinity(node, getattr(node, 'cpu_affinity', [-1]))
        pm_qos = hold_cpu_latency(node, getattr(node, 'cpu_latency_us', -1))
        while not node.done.done() and node.context.ok():
            # a finite timeout: the EventsExecutor of rclpy 7.1 hangs without callbacks
            # in spin_until_future_complete(future) with no timeout
            executor.spin_until_future_complete(node.done, timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):     # the stop path is not interrupted
            signal.signal(sig, signal.SIG_IGN)
        if node is not None:
            if hasattr(node, 'on_stop'):
                node.on_stop()
            node.destroy_node()
        if pm_qos is not None:
            os.close(pm_qos)
        rclpy.try_shutdown()
        # SIGTERM back as it was: a caller running a node in-process (a test) would else
        # leave it ignored, and processes it spawns inherit that (multiprocessing's terminate
        # hangs). SIGINT stays ignored unless the caller had its own handler: a late second
        # Ctrl-C must not raise at the very end of a node process.
        signal.signal(signal.SIGTERM, previous[signal.SIGTERM])
        if previous[signal.SIGINT] is not signal.default_int_handler:
            signal.signal(signal.SIGINT, previous[signal.SIGINT])
    code = getattr(node, 'exit_code', None)
    return 0 if code is None else int(code)
