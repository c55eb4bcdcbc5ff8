"""How late a real-time state is being answered, from its stamp and the wall clock.

The simulator stamps state k with k·period and publishes it at its deadline, so
wall − stamp is a constant offset plus the delivery delay. The offset is tracked as a
floor that follows the smallest delay seen and rises slowly (``rise`` per state) so that a
simulator resync (its schedule moved later after an overrun) is followed within seconds.
A controller that is behind — a state answered well after the floor — can then put work
that may wait (identification, :mod:`~soft_arm_control.core.adaptation`) off, so that the
σ of the next states are not late too.
"""
from __future__ import annotations


class Lateness:
    """``late(stamp_ns, wall_ns)`` → s behind the floor of (wall − stamp).

    Parameters
    ----------
    rise_ns : int
        How fast the floor rises when no smaller delay is seen, ns per state.
    """

    def __init__(self, rise_ns: int = 2_000):
        self.rise = rise_ns
        self.floor: int | None = None

    def late(self, stamp_ns: int, wall_ns: int) -> float:
        d = wall_ns - stamp_ns
        self.floor = d if self.floor is None else min(self.floor + self.rise, d)
        return (d - self.floor) * 1e-9
