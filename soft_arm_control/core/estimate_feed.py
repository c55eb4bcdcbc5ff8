"""Sensor messages in, one estimate per state out: the estimator's host logic (no rclpy).

:class:`EstimateFeed` is what a process hosting the
:class:`~soft_arm_control.core.estimator.StateEstimator` does with the sensor stream, shared
by the ``estimator`` node and the controller node (which hosts the filter itself by
default, ``estimator.host: controller``: one process and one DDS hop less in the loop,
and one model — the identification's — for the law and the filter; docs/estimation.md):

* every sample (the joints of a state, a tip sample, an IMU sample) is handed to the filter
  once: a sample seen again (a republished state's) is recognised by (kind, stamp, link);
* a state is queued with its effort (τ held over the period it ends) and estimated
  in stamp order — with ``sync`` (lockstep) only once every sample the sensors' schedule
  promises for it is in, so the estimate does not depend on message timing; in real time at
  once, a sample that comes after its state being applied by its stamp (the filter re-runs);
* :meth:`ready` yields the estimates due, ``(stamp, q̂, q̂̇, effort)``.

Inputs return None or ``(reason, detail)`` as the controller's loop does: the caller
counts and warns.
"""
from __future__ import annotations

from collections import deque
from typing import Iterator

import numpy as np

from soft_arm_sim.plant.sparse_sensing import Reading, SparseSensors

from soft_arm_control.core.estimator import StateEstimator

class EstimateFeed:
    """See the module docstring. ``arm``: the model the filter predicts with (the
    controller's: the identification's updates are seen at once); ``params``: the
    estimator's and ``sim.*`` parameters; ``sensing``: the sensors' datasheet
    (``sensing.*``); ``sync``: lockstep; ``buffer``: states kept while waiting."""

    def __init__(self, arm, params: dict, sensing: dict, sync: bool = False,
                 buffer: int = 100):
        self.arm, self.sync, self.buffer = arm, sync, buffer
        self.est = StateEstimator(arm, params, sensing)
        self.period_ns = self.est.period_ns
        self.joints = sensing.get('sensing.suite', 'joints') == 'joints'
        self.velocity = sensing.get('sensing.velocity', 'measured') == 'measured'
        self.sparse = None if self.joints else \
            SparseSensors(arm, {**params, **sensing}, self.period_ns * 1e-9)
        self.links = [] if self.sparse is None else self.sparse.links
        self.seen: set = set()                    # (kind, stamp, link) of the samples fused
        self.states: deque = deque()              # (stamp, effort) waiting, in order
        self.last_stamp: int | None = None        # of the last estimate

    def _k(self, stamp: int) -> int:
        return int(round(stamp / self.period_ns))

    def _add(self, reading: Reading) -> None:
        key = (reading.kind, reading.stamp, reading.link)
        if key not in self.seen:                  # a republished state's sample: once
            self.seen.add(key)
            self.est.add(reading)

    # -- inputs ----------------------------------------------------------------------
    def on_state(self, names, q: np.ndarray, v: np.ndarray, stamp: int,
                 effort: np.ndarray | None):
        """One state message (joint ``names``, q rad, q̇ rad/s — what the joint sensors
        give, empty for the sparse suite — ``stamp`` ns, ``effort`` N·m or None); None or
        why it is refused. 'states_duplicate': the state of the last estimate again."""
        if stamp == self.last_stamp or any(s == stamp for s, _ in self.states):
            return 'states_duplicate', f'state {stamp} ns again: estimated once'
        if tuple(names) != tuple(self.arm.joint_names) or \
                (effort is not None and effort.size not in (0, self.arm.n)):
            return 'states_rejected_names', 'joint names or effort do not match the model'
        if self.joints:
            if q.size != self.arm.n or (self.velocity and v.size != self.arm.n):
                return 'states_rejected_length', (f'{q.size} angles, {v.size} velocities: '
                                                  'the sensing datasheet says otherwise')
            self._add(Reading('joints', self._k(stamp), stamp, q,
                              v if self.velocity else None))
        self.states.append((stamp, effort if effort is not None and effort.size else None))
        if len(self.states) > self.buffer:
            self.states.popleft()
            return 'states_overflow', 'a state waited too long for its samples'
        return None

    def on_tip(self, stamp: int, x: np.ndarray) -> None:
        """A tip sample (m; stamped when it was taken, ns)."""
        self._add(Reading('tip', self._k(stamp), stamp, np.asarray(x)[:self.arm.m]))

    def on_imu(self, link: int, stamp: int, quat: np.ndarray, rate: np.ndarray) -> None:
        """An IMU sample of ``link``: orientation (x, y, z, w), angular rate (rad/s)."""
        self._add(Reading('imu', self._k(stamp), stamp, quat, rate, link))

    # -- outputs ---------------------------------------------------------------------
    def complete(self, stamp: int) -> bool:
        """Every sample state ``stamp`` expects is in (the sensors' schedule)."""
        if self.sparse is None:
            return True                           # the joints came with the state
        tip, imu = self.sparse.schedule(self._k(stamp))
        if tip is not None and ('tip', int(round(tip * self.period_ns)), -1) not in self.seen:
            return False
        return not imu or all(('imu', stamp, l) in self.seen for l in self.links)

    def ready(self) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]]:
        """The estimates due, in stamp order: (stamp ns, q̂ rad, q̂̇ rad/s, effort)."""
        while self.states and (not self.sync or self.complete(self.states[0][0])):
            stamp, effort = self.states.popleft()
            q, v = self.est.step(stamp, effort)
            self.last_stamp = stamp
            if len(self.seen) > 20 * self.est.history.maxlen:       # forget the old keys
                old = stamp - self.est.history.maxlen * self.period_ns
                self.seen = {key for key in self.seen if key[1] >= old}
            yield stamp, q, v, effort

    def values(self) -> dict:
        """The filter's statistics (/diagnostics)."""
        return self.est.values()
