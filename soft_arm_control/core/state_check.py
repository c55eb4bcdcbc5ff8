"""Validation of incoming states and targets as pure functions returning a reason.

In the manner of ros2_controllers' ``validate_trajectory_msg``: each check returns None
for an acceptable input, else ``(reason, detail)`` — ``reason`` a counter name, ``detail``
one line for the throttled warning. The controller node drops and counts what fails.
"""
from __future__ import annotations

import numpy as np

#: Target frames the controller accepts ('' is taken as the base frame).
FRAMES = ('', 'base')
#: Every reason a check below can give (the counters on /diagnostics).
REASONS = ('states_rejected_names', 'states_rejected_length', 'states_rejected_nonfinite',
           'states_rejected_malformed', 'states_duplicate', 'states_rejected_stamp',
           'targets_rejected_frame', 'targets_rejected_nonfinite')


class JointOrder:
    """Index arrays mapping a message's joint order to the model's (cached per order)."""

    def __init__(self, names):
        self.names = tuple(names)
        self._perm: dict[tuple, np.ndarray | None] = {self.names: None}

    def permutation(self, names) -> np.ndarray | None | bool:
        """None: the model's order; an index array; False: not the model's joint set."""
        key = tuple(names)
        if key not in self._perm:
            if len(key) != len(self.names) or set(key) != set(self.names):
                return False
            pos = {name: i for i, name in enumerate(key)}
            self._perm[key] = np.array([pos[name] for name in self.names])
        return self._perm[key]


def check_state(order: JointOrder, names, q, v, stamp: int, last_stamp: int | None):
    """None, or why the state (joint names, q rad, q̇ rad/s, stamp ns) is rejected:
    other joints, wrong lengths, non-finite values, a stamp that repeats or goes back."""
    n = len(order.names)
    if order.permutation(names) is False:
        return ('states_rejected_names',
                f'joint names {list(names)[:3]}… are not the model\'s {n} joints')
    if len(q) != n or len(v) != n:
        return ('states_rejected_length', f'{len(q)} positions, {len(v)} velocities: '
                f'expected {n}')
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
        return ('states_rejected_nonfinite', 'non-finite position or velocity')
    if last_stamp is not None and stamp == last_stamp:
        return ('states_duplicate', f'stamp {stamp} ns repeated (received already)')
    if last_stamp is not None and stamp < last_stamp:
        return ('states_rejected_stamp', f'stamp {stamp} ns is before the last state\'s '
                f'{last_stamp} ns')
    return None


def check_vector(frame: str, vec: np.ndarray, what: str):
    """None, or why a target / feed-forward vector is rejected (frame, finiteness)."""
    if frame not in FRAMES:
        return ('targets_rejected_frame', f'{what} in frame {frame!r}: must be "" or "base"')
    if not np.all(np.isfinite(vec)):
        return ('targets_rejected_nonfinite', f'{what} {vec} is not finite')
    return None
