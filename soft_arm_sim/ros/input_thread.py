"""A node's hot inputs taken by one thread of its own, outside every executor (rclpy).

:class:`InputThread` holds subscriptions that no executor serves
(:func:`~soft_arm_sim.ros.rclpy_private.detach_from_executors`). Its thread waits on them
(GIL released) and, whenever one has something queued, hands every queued message to its
handler in the order the messages were received (DDS receive times), taking the
subscriptions in the reverse of the order they were added so that a target sample is never
handed on without its velocity and acceleration (:meth:`InputThread._dispatch`). Everything the handlers touch is owned by this one thread; the node's executor
keeps its timers, services and parameters.

Why: the EventsExecutor dispatches each message through its own queue and a Python
callback; a thread that takes what is queued when it wakes pays one wake-up for a state
and the targets that came with it (docs/realtime.md).
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable

from rclpy.node import Node
from rclpy.qos import QoSProfile

from soft_arm_sim.ros import rclpy_private
from soft_arm_sim.ros.executors import take_all


class InputThread:
    """Subscriptions served by one thread (see the module docstring).

    ``add`` may be called from any thread before or after :meth:`start` (a subscription
    made once a listener is discovered): it goes through a mailbox that the thread empties
    when it wakes (at the latest every ``idle_s``). ``stop()`` ends the thread; ``destroy()``
    releases the subscriptions (before the node is destroyed)."""

    def __init__(self, node: Node, name: str = 'inputs', idle_s: float = 0.05):
        self.node, self.idle_s = node, idle_s
        self.subs: list = []
        self.handlers: list[tuple[Callable, bool]] = []
        self._new: deque = deque()                    # mailbox: (subscription, handler, newest_only)
        self._stop = threading.Event()
        self._ws, self._ws_size = None, 0
        self.thread = threading.Thread(target=self._run, daemon=True, name=name)

    def add(self, msg_type, topic: str, qos: QoSProfile, handler: Callable,
            raw: bool = False, newest_only: bool = False) -> None:
        """Subscribe ``topic``; ``handler(message)`` (CDR bytes if ``raw``) on this thread.
        ``newest_only``: of the messages queued at a wake-up only the newest is handled,
        ``handler(message, skipped)`` with the number of older ones left unhandled (a
        controller behind answers the current state, not a backlog of stale ones)."""
        sub = self.node.create_subscription(msg_type, topic, lambda _m: None, qos, raw=raw)
        rclpy_private.detach_from_executors(self.node, sub)
        self._new.append((sub, handler, newest_only))

    def start(self) -> None:
        self.thread.start()

    def _adopt(self) -> None:
        while self._new:
            sub, handler, newest_only = self._new.popleft()
            self.subs.append(sub)
            self.handlers.append((handler, newest_only))
        if self._ws is None or self._ws_size != len(self.subs):
            if self._ws is not None:
                self._ws.destroy_when_not_in_use()
            self._ws, self._ws_size = rclpy_private.wait_set(self.node, max(1, len(self.subs))), \
                len(self.subs)

    def _run(self) -> None:
        timeout_ns = int(self.idle_s * 1e9)
        try:
            while not self._stop.is_set():
                if self._new or self._ws is None:
                    self._adopt()
                ws = self._ws
                ws.clear_entities()
                for sub in self.subs:
                    ws.add_subscription(sub.handle)
                ws.wait(timeout_ns)
                self._dispatch()
        except Exception as exc:           # noqa: BLE001
            if self._stop.is_set() or not self.node.context.ok():
                return                     # the context shut down under us: the stop path
            self.node.get_logger().error(f'{self.thread.name} thread failed: {exc!r}')
            finish = getattr(self.node, 'finish', None)
            if finish is not None:         # a node that cannot take input ends, exit 1
                finish(1)
            raise

    def _dispatch(self) -> None:
        """Take every queued message and hand them on in the order they were received.
        The subscriptions are taken in the reverse of the order they were added: a message
        taken from a later one (a target's position) means that the earlier ones published
        before it by the same node (its velocity and acceleration) have arrived and are
        taken in the same pass, so a sample is never handed on incomplete."""
        batch = []
        for i in range(len(self.subs) - 1, -1, -1):
            handler, newest_only = self.handlers[i]
            got = list(take_all(self.subs[i]))
            if newest_only and got:
                msg, stamp = got[-1]
                batch.append((stamp, i, handler, (msg, len(got) - 1)))
                continue
            batch.extend((stamp, i, handler, (msg,)) for msg, stamp in got)
        batch.sort(key=lambda item: (item[0], item[1]))
        for _, _, handler, args in batch:
            handler(*args)

    def stop(self, timeout_s: float = 1.0) -> None:
        """End the thread (it wakes at the latest after ``idle_s``) and wait for it."""
        self._stop.set()
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout=timeout_s)

    def destroy(self) -> None:
        self.stop()
        if self._ws is not None:
            self._ws.destroy_when_not_in_use()
        for sub in self.subs + [s for s, *_ in self._new]:
            sub.destroy()
