"""A loop thread on absolute deadlines that takes its input itself (no rclpy import).

The simulator's real-time loop: ``tick()`` runs every ``period`` s on the steady clock
(absolute deadlines, no drift; more than a period behind ⇒ resync, no burst of ticks).
Between deadlines the thread waits on a subscription (an
:class:`~soft_arm_sim.ros.executors.OwnSubscription`: ``wait(timeout_s)`` with the GIL
released, ``take()``) and hands each message to ``on_message`` the moment it is queued —
no executor thread, so no hand-off of the GIL between receiving σ and applying it. It does
not spin before a deadline (:attr:`DeadlineLoop.FINAL_SPIN_S` = 0): the timed wait
overshoots the deadline a little, which only gives σ that much longer, while a spin at
SCHED_FIFO takes a core from the controller (docs/realtime.md).
"""
from __future__ import annotations

import threading
import time
from typing import Callable


class DeadlineLoop:
    """``tick() -> bool`` (False: not started yet, retried every ``idle_s``) at deadlines
    ``period`` s apart from the first True; ``on_resync()`` after falling behind. An error
    in the thread once ``alive()`` is False (the ROS context shut down under it) ends the
    loop quietly."""

    FINAL_SPIN_S = 0.0        # s spun (taking) before each deadline instead of waiting

    def __init__(self, period: float, tick: Callable[[], bool], sub,
                 on_message: Callable[[object], None], on_resync: Callable[[], None],
                 name: str = 'deadline_loop', idle_s: float = 0.005,
                 alive: Callable[[], bool] = lambda: True):
        self.period, self.idle_s = period, idle_s
        self._tick, self._sub, self._on_message, self._on_resync = tick, sub, on_message, \
            on_resync
        self._alive = alive
        self._stop = threading.Event()
        self.deadline: float | None = None           # the next one, steady s
        self.thread = threading.Thread(target=self.run, daemon=True, name=name)

    def start(self) -> None:
        self.thread.start()

    def stop(self, timeout_s: float = 1.0) -> None:
        """Ask the thread to end and wait for it (not from the thread itself)."""
        self._stop.set()
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout=timeout_s)

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def run(self) -> None:
        try:
            while not self._stop.is_set():
                self.take_until(self.deadline)
                if not self._tick():
                    self.deadline = None
                    continue
                now = time.monotonic()
                self.deadline = (self.deadline or now) + self.period
                if now - self.deadline > self.period:      # behind: resync, no burst
                    self.deadline = now
                    self._on_resync()
        except Exception:                  # noqa: BLE001 - shut down under our feet
            if not self._stop.is_set() and self._alive():
                raise

    def take_until(self, deadline: float | None) -> None:
        """Hand on every message that arrives before ``deadline`` (steady s; None: wait
        at most ``idle_s``)."""
        sub = self._sub
        if deadline is None:
            if sub.wait(self.idle_s):
                self.take()
            return
        while (left := deadline - time.monotonic()) > self.FINAL_SPIN_S:
            if sub.wait(left - self.FINAL_SPIN_S):
                self.take()
        while time.monotonic() < deadline:
            self.take()
        self.take()

    def take(self) -> None:
        for msg, _ in self._sub.take():
            self._on_message(msg)
