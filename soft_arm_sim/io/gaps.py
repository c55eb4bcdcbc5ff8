"""Losses found in the stamps of a recorded stream (no rclpy), as the recorder counts them.

Stamps are counts: the state k carries k × period, the σ answering it carries that stamp
in its header (in old bags, of :data:`~soft_arm_sim.io.topics.SIGMA_LEGACY_TYPE`, in its
label ``sigma@<ns>``), targets sit on the trajectory's sample grid. A stream's period is
the smallest positive step seen; a step of r periods means r − 1 messages lost (one gap).
A stamp that goes backwards or repeats is counted as ``out_of_order`` (a restart, a
second publisher) and restarts the count there.
"""
from __future__ import annotations

import struct

from soft_arm_sim.io import topics as T

_STAMP = struct.Struct('<iI')


def header_stamp_ns(raw) -> int | None:
    """The header stamp (ns) of a stamped message's CDR bytes (stamp at bytes 4..12)."""
    if len(raw) < 12:
        return None
    sec, nsec = _STAMP.unpack_from(raw, 4)
    return sec * 1_000_000_000 + nsec


def sigma_stamp_ns(raw) -> int | None:
    """Old bags: the state stamp in the first dimension label of a σ of
    :data:`~soft_arm_sim.io.topics.SIGMA_LEGACY_TYPE` (``sigma@<ns>``), else None."""
    if len(raw) < 12 or int.from_bytes(raw[4:8], 'little') < 1:
        return None
    n = int.from_bytes(raw[8:12], 'little')
    if not 2 <= n <= 64 or len(raw) < 11 + n:
        return None
    return T.answered_stamp(bytes(raw[12:11 + n]).decode('ascii', 'replace'))


#: how the recorder finds the stamp of each gridded topic
STAMP_OF = {T.JOINT_STATES: header_stamp_ns, T.GROUND_TRUTH: header_stamp_ns,
            T.TIP: header_stamp_ns,
            T.TARGET: header_stamp_ns, T.TARGET_VELOCITY: header_stamp_ns,
            T.TARGET_ACCELERATION: header_stamp_ns, T.SIGMA: header_stamp_ns}
#: the same for a topic recorded as another type than the contract's (old bags)
LEGACY_STAMP_OF = {(T.SIGMA, T.SIGMA_LEGACY_TYPE): sigma_stamp_ns}


def stamp_of(topic: str, msgtype: str):
    """raw CDR → stamp (ns) or None for a gridded ``topic`` recorded as ``msgtype``; None if
    the topic is not gridded."""
    return LEGACY_STAMP_OF.get((topic, msgtype)) or STAMP_OF.get(topic)


class GapCounter:
    """Counts the messages missing from one stream of gridded stamps (see the module)."""

    def __init__(self):
        self.last: int | None = None
        self.period: int | None = None
        self.received = 0
        self.lost = 0
        self.gaps = 0
        self.longest_gap_ns = 0
        self.out_of_order = 0

    def add(self, stamp_ns: int | None) -> None:
        if stamp_ns is None:
            return
        self.received += 1
        last, self.last = self.last, stamp_ns
        if last is None:
            return
        step = stamp_ns - last
        if step <= 0:
            self.out_of_order += 1
            return
        if self.period is None or step < self.period:   # the first step, or a finer grid
            self.period = step
            return
        r = (step + self.period // 2) // self.period
        if r > 1:
            self.lost += r - 1
            self.gaps += 1
            self.longest_gap_ns = max(self.longest_gap_ns, step - self.period)

    def figures(self) -> dict:
        return {'received': self.received, 'lost': self.lost, 'gaps': self.gaps,
                'longest_gap_s': self.longest_gap_ns * 1e-9, 'out_of_order': self.out_of_order}
