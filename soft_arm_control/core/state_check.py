"""Validation of incoming states and targets as pure functions returning a reason.

In the manner of ros2_controllers' ``validate_trajectory_msg``: each check returns None
for an acceptable input, else ``(reason, detail)`` — ``reason`` a counter name, ``detail``
one line for the throttled warning. The controller node drops and counts what fails.
"""
from __future__ import annotations

import math

import numpy as np

from soft_arm_sim.config.params import Param

#: Target frames the controller accepts ('' is taken as the base frame).
FRAMES = ('', 'base')
#: Every reason a check below can give (the counters on /diagnostics).
REASONS = ('states_rejected_names', 'states_rejected_length', 'states_rejected_nonfinite',
           'states_rejected_malformed', 'states_duplicate', 'states_rejected_stamp',
           'states_rejected_bounds', 'states_rejected_jump', 'states_skipped_behind',
           'targets_rejected_frame', 'targets_rejected_nonfinite')


class JointOrder:
    """Index arrays mapping a message's joint order to the model's (cached per order)."""

    def __init__(self, names):
        self.names = tuple(names)
        self._perm: dict[tuple, np.ndarray | None] = {self.names: None}

    def matches(self, names) -> bool:
        """Whether ``names`` are the model's joints, in any order."""
        key = tuple(names)
        if key in self._perm:
            return True
        if len(key) != len(self.names) or set(key) != set(self.names):
            return False
        pos = {name: i for i, name in enumerate(key)}
        self._perm[key] = np.array([pos[name] for name in self.names])
        return True

    def permutation(self, names) -> np.ndarray | None:
        """The index array from the message's order to the model's (None: the model's order);
        ``names`` must :meth:`match <matches>`."""
        return self._perm[tuple(names)]


def stamp_order(stamp: int, last_stamp: int | None) -> str:
    """The one rule of state stamps (ns) against the last accepted one: ``first``, ``next``
    (later), ``repeated`` (the same: a republished state, dropped) or ``back`` (earlier: a
    restarted simulator, whose new time line is followed once :class:`Plausibility`
    accepts it)."""
    if last_stamp is None:
        return 'first'
    return 'next' if stamp > last_stamp else 'repeated' if stamp == last_stamp else 'back'


def check_state(order: JointOrder, names, q, v, stamp: int, last_stamp: int | None):
    """None, or why the state (joint names, q rad, q̇ rad/s, stamp ns) is rejected:
    other joints, wrong lengths, non-finite values, the stamp of the last one again (a
    republished state; going back is :class:`Plausibility`'s)."""
    n = len(order.names)
    if not order.matches(names):
        return ('states_rejected_names',
                f'joint names {list(names)[:3]}… are not the model\'s {n} joints')
    if len(q) != n or len(v) != n:
        return ('states_rejected_length', f'{len(q)} positions, {len(v)} velocities: '
                f'expected {n}')
    if not math.isfinite(q.sum() + v.sum()):          # NaN or ±inf anywhere
        return ('states_rejected_nonfinite', 'non-finite position or velocity')
    if stamp_order(stamp, last_stamp) == 'repeated':
        return ('states_duplicate', f'stamp {stamp} ns repeated (received already)')
    return None


def check_vector(frame: str, vec: np.ndarray, what: str):
    """None, or why a target / feed-forward vector is rejected (frame, finiteness)."""
    if frame not in FRAMES:
        return ('targets_rejected_frame', f'{what} in frame {frame!r}: must be "" or "base"')
    if not math.isfinite(vec.sum()):                 # NaN or ±inf anywhere
        return ('targets_rejected_nonfinite', f'{what} {vec} is not finite')
    return None


class Plausibility:
    """Whether a state could come from the plant that sent the previous one.

    A state is implausible when a joint is beyond the simulator's divergence bounds
    (``sim.max_abs_q`` rad, ``sim.max_abs_v`` rad/s), or when it follows the last accepted
    state by Δt (one period, or more after lost states) but its positions moved unlike its
    velocities, |Δq − Δt (q̇₀ + q̇₁)/2| > ``jump_rad`` per period (the trapezoid rule; the
    plant's own states stay within ≈ 10⁻⁶ rad at 1 kHz). A real discontinuity — a reset of the simulator, or a
    restarted one whose stamps start again — is accepted once two consecutive states agree
    with each other (the second one period after the first, plausible from it), or once the
    same state comes again (the lockstep simulator republishes an unanswered state): a
    single spoofed state is dropped, a new time line is followed.
    """

    PARAMS = [Param('state_jump_rad', 0.01, 'a state one period after the last whose positions '
                    'moved more than this unlike its velocities is refused (until two agree), '
                    'rad', lo=1e-9, hi=100.0)]

    @classmethod
    def from_params(cls, p: dict) -> 'Plausibility':
        """From the node's parameters: ``sim.publish_rate_hz``, the simulator's divergence
        bounds ``sim.max_abs_q``/``sim.max_abs_v`` and ``state_jump_rad``."""
        return cls(int(round(1e9 / p['sim.publish_rate_hz'])), p['sim.max_abs_q'],
                   p['sim.max_abs_v'], p['state_jump_rad'])

    def __init__(self, period_ns: int, max_abs_q: float, max_abs_v: float, jump_rad: float):
        self.period_ns, self.max_q, self.max_v, self.jump = period_ns, max_abs_q, max_abs_v, \
            jump_rad
        self.last: tuple | None = None          # (stamp, q, v) accepted
        self.candidate: tuple | None = None     # the last refused one

    def _follows(self, prev, stamp: int, q, v) -> bool:
        s0, q0, v0 = prev
        gap = (stamp - s0) / self.period_ns         # periods; > 1: states were lost
        if gap < 1.0 - 1e-9:
            return False
        dt = (stamp - s0) * 1e-9
        return float(np.abs(q - q0 - 0.5 * dt * (v0 + v)).max()) <= self.jump * gap

    def check(self, stamp: int, q: np.ndarray, v: np.ndarray):
        """None (and the state becomes the last accepted), or (reason, detail)."""
        if np.abs(q).max() > self.max_q or np.abs(v).max() > self.max_v:
            return ('states_rejected_bounds', f'|q| ≤ {self.max_q:g} rad, |q̇| ≤ '
                    f'{self.max_v:g} rad/s violated (the simulator would have stopped)')
        state = (stamp, q, v)
        c = self.candidate
        if self.last is None or self._follows(self.last, stamp, q, v) or c is not None and (
                stamp - c[0] == self.period_ns and self._follows(c, stamp, q, v)
                or stamp == c[0] and np.array_equal(q, c[1]) and np.array_equal(v, c[2])):
            self.last, self.candidate = state, None
            return None
        self.candidate = state
        if stamp_order(stamp, self.last[0]) != 'next':
            return ('states_rejected_stamp', f'stamp {stamp} ns is not after the last '
                    f'state\'s {self.last[0]} ns')
        return ('states_rejected_jump', f'positions jumped by more than {self.jump:g} rad '
                'in one period (unlike their velocities)')
