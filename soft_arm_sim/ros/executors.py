"""Taking messages without an executor's per-message wake-up (rclpy).

* :func:`take_all` — every queued message with its DDS receive time.
* :class:`OwnSubscription` — a subscription that the owner's own thread waits on (the
  simulator's real-time loop).
* :class:`PollingExecutor` — batched takes every period (the recorder).
* :func:`default_executor` — rclpy's EventsExecutor where it exists.
"""
from __future__ import annotations

import time
from typing import Any, Iterator

import rclpy.executors
from rclpy.node import Node
from rclpy.qos import QoSProfile

from soft_arm_sim.ros import rclpy_private

def default_executor():
    """rclpy's EventsExecutor (Jazzy, experimental; less overhead per message than the
    SingleThreadedExecutor, docs/realtime.md), else the SingleThreadedExecutor."""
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
    the loop thread holds while it integrates and publishes (docs/realtime.md). The subscription is taken out of the node's list (rclpy
    keeps no other record of it), so every executor, the EventsExecutor included, skips
    it; :meth:`destroy` (call before the node is destroyed) releases it. ``raw``: take the
    CDR ``bytes`` (the simulator decodes σ itself)."""

    def __init__(self, node: Node, msg_type, topic: str, qos: QoSProfile, raw: bool = False):
        self.sub = node.create_subscription(msg_type, topic, lambda _m: None, qos, raw=raw)
        rclpy_private.detach_from_executors(node, self.sub)
        self._node = node
        self._wait_set = rclpy_private.wait_set(node)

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

    Why: at 1 kHz a process pays its wake-up per message, not the take (the figures:
    docs/realtime.md). A node whose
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
