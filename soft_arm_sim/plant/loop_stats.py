"""Which σ answered which state, and when: the simulator's loop bookkeeping (no rclpy).

The controller stamps σ with the stamp of the state it answers (``header.stamp`` of
``sigma``), so a σ is paired with its state exactly: a
late σ (one for an earlier state) or a lost one shifts nothing. A state is *answered in
time* when its σ is in before the state's period is over — before the simulator starts
the next state. Latency is from the state's publication to its σ's arrival (steady
clock, s), late σ included. In lockstep the simulator waits for the σ anyway and pairs
the first σ after a publication with it.
"""
from __future__ import annotations

from collections import deque

import numpy as np

KEEP = 20000          # latencies and lateness kept for the figures (20 s at 1 kHz)
RECENT = 64           # publication times kept for pairing late σ


class LoopStats:
    """Publication times of the recent states, the σ that answered them, the counts."""

    def __init__(self, recent: int = RECENT):
        self.recent = recent             # states a σ may still answer (lockstep: 1)
        self.answered = True             # the latest state has its σ
        self.pub_wall = 0.0              # steady time the latest state was published, s
        self.latest_stamp = -1           # its stamp, ns
        self.published_at: dict[int, float] = {}     # stamp ns → steady time (RECENT)
        self.latency = deque(maxlen=KEEP)            # publication → σ, s
        self.lateness = deque(maxlen=KEEP)           # real time: publication − schedule, s
        self.count = {'states_answered_in_time': 0, 'sigma_extra': 0, 'sigma_late': 0,
                      'sigma_unpaired': 0}

    def published(self, stamp_ns: int, wall: float, lateness: float | None = None) -> None:
        """State ``stamp_ns`` went out at steady time ``wall`` (s), ``lateness`` s after
        its schedule (real time)."""
        self.answered = False
        self.pub_wall, self.latest_stamp = wall, stamp_ns
        self.published_at[stamp_ns] = wall
        if len(self.published_at) > self.recent:
            del self.published_at[next(iter(self.published_at))]
        if lateness is not None:
            self.lateness.append(lateness)

    def answers_state(self, stamp_ns: int) -> bool:
        """True if a σ stamped ``stamp_ns`` answers a state: any stamp > 0, and 0 while
        state 0 is one of the ``recent`` states (real time: the first :data:`RECENT`, so a
        late σ of state 0 is paired; lockstep: the current one); a σ stamped 0 after that
        is a σ of no state (by hand: the stamp a hand-written message gets)."""
        return stamp_ns > 0 or stamp_ns in self.published_at

    def first_after_publication(self, now: float) -> bool:
        """Lockstep: a σ at ``now``; True if it is the first since the latest state went
        out (it answers that state), False for an extra one (counted, to be ignored)."""
        if self.answered:
            self.count['sigma_extra'] += 1
            return False
        self.answered = True
        self.latency.append(now - self.pub_wall)
        self.count['states_answered_in_time'] += 1
        return True

    def pair(self, stamp: int | None, now: float) -> bool:
        """Real time: a σ answering the state stamped ``stamp`` (ns; None: of no state) at
        ``now``; True if it answers the latest state (in time). A σ of an earlier state
        counts as late, a second one as extra, one with no known stamp as unpaired."""
        published = self.published_at.get(stamp) if stamp is not None else None
        if published is None:
            self.count['sigma_unpaired'] += 1
            return False
        self.latency.append(now - published)
        if stamp != self.latest_stamp:
            self.count['sigma_late'] += 1
            return False
        if self.answered:
            self.count['sigma_extra'] += 1
            return False
        self.answered = True
        self.count['states_answered_in_time'] += 1
        return True

    def figures(self) -> dict:
        """The counts and latency / lateness median and p99, ms."""
        vals = dict(self.count)
        for name, data in (('latency', self.latency), ('late', self.lateness)):
            ms = np.asarray(data) * 1e3
            if ms.size or name == 'latency':
                vals[f'{name}_median_ms'] = float(np.median(ms)) if ms.size else float('nan')
                vals[f'{name}_p99_ms'] = float(np.percentile(ms, 99)) if ms.size else float('nan')
        return vals
