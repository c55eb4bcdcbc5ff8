"""Which target applies to a state: x_d, ẋ_d, ẍ_d at the state's stamp from a stream of samples.

The trajectory node publishes samples (x_d, ẋ_d, ẍ_d) of the target on the simulation
time axis, every ``trajectory.sample_period_s`` (or at every state). A state stamped t is
answered with the target *at t*, by one rule used by the controller node
(:class:`TargetStream`), the offline runner
(:meth:`~soft_arm_control.core.targets.Trajectory.at_state`) and the bag analysis
(:func:`targets_at`):

* ``exact`` — a sample stamped t: used as it is.
* ``interpolated`` — samples at s₀ < t < s₁ (s₁ − s₀ ≤ ``max_gap_ns``) that belong to
  one smooth trajectory (:func:`continuous`): the quintic Hermite polynomial through both
  samples' position, velocity and acceleration (:func:`hermite5`) — exact for
  trajectories that are polynomials of degree ≤ 5, C² across samples, error
  O(Δ⁶ x_d⁽⁶⁾) (≈ 10⁻¹⁵ m for (27) at Δ = 10 ms).
* ``step`` — samples at s₀ < t < s₁ that do *not* belong to one smooth trajectory (a step,
  a teleport, a target set by hand between streamed ones): never interpolated, which
  would differentiate through the jump (a 0.42-m step over 10 ms is 10⁴ m/s² of
  feed-forward); s₀ is carried to t (:func:`extrapolate`) and s₁ applies from its stamp
  on, as a dense stream of the same trajectory would give. The law then moves the tip
  there along its own transient (26), within the controller's limits.
* ``extrapolated`` — only s₀ < t (the next sample is not in yet) and t − s₀ ≤
  ``extrapolation_ns``: the sample carried along its own second-order Taylor expansion
  (:func:`extrapolate`; error ≈ x⃛_d (t − s₀)³/6).
* ``stale`` — the latest sample is older than that: its position with zero feed-forward
  (the stream stopped; counted, the node warns).
* ``manual`` — a target published with no feed-forward (by hand, e.g. ``ros2 topic pub``):
  applied as it is from its arrival on, whatever its stamp, until a streamed sample
  arrives after it.
* ``none`` — no target yet (the controller holds the tip where it is).

Stamps are integer nanoseconds of simulation time.
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from soft_arm_sim.config.params import Param

#: How a target was formed, in the order of :data:`HOW`; the node counts each.
HOW = ('exact', 'interpolated', 'extrapolated', 'stale', 'manual', 'none', 'step')

#: The rule's parameters (the controller node declares them; the offline runner and the
#: analysis read them from the experiment's parameters).
TARGET_PARAMS = [
    Param('target_extrapolation_s', 0.05, 'a state up to this far past the latest target '
          'sample (s) gets the sample carried to it with its feed-forward; older: stale',
          lo=0.0, hi=10.0, dynamic=True),
    Param('target_jump_m', 1e-4, 'two target samples whose positions and velocities '
          'disagree by more than this with one smooth trajectory between them (m) are a '
          'step: never interpolated (see soft_arm_control/core/target_sync.py)', lo=0.0,
          hi=10.0, dynamic=True),
]
JUMP_M = TARGET_PARAMS[1].default


def continuous(h, x0, v0, a0, x1, v1, a1, jump_m: float = JUMP_M):
    """Whether two samples h s apart (x m, v m/s, a m/s²) can be one smooth trajectory.

    The residuals of the corrected trapezoid rules, exact for a cubic x(t),
    r_x = x₁ − x₀ − h(v₀ + v₁)/2 + h²(a₁ − a₀)/12 (error h⁵ x⁽⁵⁾/720) and
    r_v = h (v₁ − v₀ − h(a₀ + a₁)/2) (error h⁴ x⁽⁴⁾/12), m, are at most ``jump_m`` in every
    component (≈ 2·10⁻¹⁰ m for (27) at h = 10 ms). Broadcasts over rows (vectors in the
    last axis; h a column); returns a bool or a bool per row.
    """
    rx = x1 - x0 - 0.5 * h * (v0 + v1) + (h * h / 12.0) * (a1 - a0)
    rv = h * (v1 - v0 - 0.5 * h * (a0 + a1))
    if rx.ndim == 1:                                 # one pair: the controller's per state
        return bool(np.abs(rx).max() <= jump_m and np.abs(rv).max() <= jump_m)
    return np.max(np.maximum(np.abs(rx), np.abs(rv)), axis=-1) <= jump_m


def between(t: float, t0: float, s0, t1: float, s1, jump_m: float = JUMP_M):
    """(x_d, ẋ_d, ẍ_d, how) at t s strictly between two complete samples ``s0`` at t0 and
    ``s1`` at t1 (each (x, v, a)): ``interpolated`` if :func:`continuous`, else ``step``
    (s0 carried to t). The one rule of the node, the offline runner and the analysis."""
    if continuous(t1 - t0, *s0, *s1, jump_m):
        return (*hermite5(t, t0, *s0, t1, *s1), 'interpolated')
    return (*extrapolate(*s0, t - t0), 'step')


def hermite5(t, t0, x0, v0, a0, t1, x1, v1, a1):
    """Quintic Hermite interpolation between two samples (x m, v m/s, a m/s² at t0, t1 s).

    Works on scalars or broadcast arrays (t, t0, t1 columns for many states). Returns
    (x, v, a) at t; exact for polynomials of degree ≤ 5 and C² at the samples.
    """
    h = t1 - t0
    xva = quintic_weights((t - t0) / h, h) @ quintic(h, x0, v0, a0, x1, v1, a1)
    return xva[..., 0, :], xva[..., 1, :], xva[..., 2, :]


def quintic(h, x0, v0, a0, x1, v1, a1) -> np.ndarray:
    """The coefficients c₀ … c₅ (stacked on axis −2) of x(s) = Σ cᵢ sⁱ, s = (t − t0)/h, the
    quintic through both samples' x, v, a (h s; vectors m, m/s, m/s², or rows of them with h
    a column)."""
    d, hv0, hv1, h2a0, h2a1 = x1 - x0, h * v0, h * v1, h * h * a0, h * h * a1
    return np.stack([x0 + 0.0 * d, hv0, 0.5 * h2a0,
                     10.0 * d - 6.0 * hv0 - 4.0 * hv1 - 1.5 * h2a0 + 0.5 * h2a1,
                     -15.0 * d + 8.0 * hv0 + 7.0 * hv1 + 1.5 * h2a0 - h2a1,
                     6.0 * d - 3.0 * hv0 - 3.0 * hv1 - 0.5 * h2a0 + 0.5 * h2a1], axis=-2)


def quintic_weights(s, h) -> np.ndarray:
    """The 3 × 6 weights (on the last two axes) that take :func:`quintic`'s coefficients to
    (x, ẋ, ẍ) at s ∈ [0, 1] of a span of h s (scalars, or columns for many states)."""
    if np.ndim(s) == 0 and np.ndim(h) == 0:         # one state (the controller): floats
        s, h = float(s), float(h)
        s2 = s * s
        s3 = s2 * s
        g, g2 = 1.0 / h, 1.0 / (h * h)
        return np.array([[1.0, s, s2, s3, s3 * s, s3 * s2],
                         [0.0, g, 2.0 * s * g, 3.0 * s2 * g, 4.0 * s3 * g, 5.0 * s3 * s * g],
                         [0.0, 0.0, 2.0 * g2, 6.0 * s * g2, 12.0 * s2 * g2, 20.0 * s3 * g2]])
    s, h = np.asarray(s, dtype=float), np.asarray(h, dtype=float)
    s, h = np.broadcast_arrays(s, h)
    one, zero = np.ones_like(s), np.zeros_like(s)
    s2 = s * s
    s3 = s2 * s
    g, g2 = 1.0 / h, 1.0 / (h * h)
    w = np.stack([np.stack([one, s, s2, s3, s3 * s, s3 * s2], axis=-1),
                  np.stack([zero, g * one, 2.0 * s * g, 3.0 * s2 * g, 4.0 * s3 * g,
                            5.0 * s3 * s * g], axis=-1),
                  np.stack([zero, zero, 2.0 * g2 * one, 6.0 * s * g2, 12.0 * s2 * g2,
                            20.0 * s3 * g2], axis=-1)], axis=-2)
    return w.reshape(w.shape[:-3] + (3, 6)) if w.ndim > 2 else w


def extrapolate(xd, vd, ad, dt):
    """(x_d, ẋ_d, ẍ_d) carried by dt s along their second-order Taylor expansion (m, m/s,
    m/s²; dt a scalar or a column). Without feed-forward the target is returned as it is."""
    if vd is None and ad is None:
        return xd, vd, ad
    v = np.zeros_like(xd) if vd is None else vd
    a = np.zeros_like(xd) if ad is None else ad
    return xd + v * dt + 0.5 * a * dt * dt, v + a * dt, a


class Segment:
    """The target between two complete samples at ``lo`` < ``hi`` (ns), formed once for all
    the states between them (:func:`between`'s rule): ``smooth`` (:func:`continuous`) —
    the quintic of :func:`hermite5` as a coefficient matrix, x(s) = Σ cᵢ sⁱ with
    s = (t − lo)/(hi − lo), evaluated with x, ẋ, ẍ in one product — or a ``step`` (the
    earlier sample carried to t). ``key`` = (lo, hi, jump_m)."""

    __slots__ = ('key', 'lo', 'h', 'smooth', 'C', 'first')

    def __init__(self, lo: int, e0: dict, hi: int, e1: dict, jump_m: float):
        self.key, self.lo = (lo, hi, jump_m), lo
        h = self.h = hi * 1e-9 - lo * 1e-9            # as between() and targets_at form it
        x0, v0, a0, x1, v1, a1 = e0['x'], e0['v'], e0['a'], e1['x'], e1['v'], e1['a']
        self.first = (x0, v0, a0)
        self.smooth = continuous(h, x0, v0, a0, x1, v1, a1, jump_m)
        if self.smooth:
            self.C = quintic(h, x0, v0, a0, x1, v1, a1)

    def at(self, stamp: int):
        """(x_d, ẋ_d, ẍ_d, how) at ``stamp`` ns, lo < stamp < hi."""
        if not self.smooth:
            return (*extrapolate(*self.first, (stamp - self.lo) * 1e-9), 'step')
        x, v, a = quintic_weights((stamp * 1e-9 - self.lo * 1e-9) / self.h, self.h) @ self.C
        return x, v, a, 'interpolated'


class TargetStream:
    """The target samples a controller has received, and the target at a state's stamp.

    Parameters
    ----------
    extrapolation_ns : int
        ``target_extrapolation_s`` in ns: how far past the latest sample a state may lie
        and still get the sample carried to it (else ``stale``).
    max_gap_ns : int
        Two samples further apart than this are not interpolated between (the later one
        starts a new segment, e.g. a step of a ``steps`` trajectory published late).
    buffer : int
        Samples kept (older ones are dropped once a later state needs them no more).
    jump_m : float
        ``target_jump_m``: the tolerance of :func:`continuous`, m.
    """

    def __init__(self, extrapolation_ns: int, max_gap_ns: int | None = None,
                 buffer: int = 100, jump_m: float = JUMP_M):
        self.extrapolation_ns = int(extrapolation_ns)
        self.jump_m = float(jump_m)
        self.max_gap_ns = int(max_gap_ns if max_gap_ns is not None else 10 * extrapolation_ns)
        self.buffer = int(buffer)
        self.samples: OrderedDict[int, dict] = OrderedDict()   # stamp → {'x','v','a'}
        self.manual: np.ndarray | None = None
        self._newest_x: int | None = None
        self._segment: Segment | None = None          # the pair of samples of the last state
        #: what formed the last target (a key: equal for two states ⇒ one smooth piece)
        self.source: tuple = ('none',)

    # -- input -------------------------------------------------------------------------
    def add(self, kind: str, stamp: int, vec: np.ndarray) -> None:
        """One received vector: ``kind`` 'x' (target), 'v' (velocity) or 'a'
        (acceleration), stamped ``stamp`` ns. The trajectory publishes v and a before x."""
        entry = self.samples.get(stamp)
        if entry is None:
            entry = self.samples[stamp] = {}
            if len(self.samples) > 1 and stamp < next(reversed(self.samples)):
                self.samples = OrderedDict(sorted(self.samples.items()))
            while len(self.samples) > self.buffer:
                self.samples.popitem(last=False)
        entry[kind] = vec
        if kind == 'x':
            self._newest_x = stamp
            self.manual = None if self.complete(entry) else vec
        elif self.manual is not None and self._newest_x == stamp and self.complete(entry):
            self.manual = None                       # its feed-forward came after all

    @staticmethod
    def complete(entry: dict) -> bool:
        return len(entry) == 3

    def settled(self, stamp: int) -> bool:
        """Whether the target at ``stamp`` can no longer change (lockstep): a complete
        sample at or after it has arrived, or a manual target is in force. Each topic
        is delivered in order, so a later sample means every earlier one is in."""
        if self.manual is not None:
            return True
        return any(s >= stamp and self.complete(e) for s, e in reversed(self.samples.items()))

    # -- the rule ----------------------------------------------------------------------
    def at(self, stamp: int):
        """(x_d, ẋ_d, ẍ_d, how) at ``stamp`` ns; ẋ_d, ẍ_d None when there is no
        feed-forward; x_d None when ``how`` is 'none'."""
        return self._at(stamp)

    def _at(self, stamp: int):
        if self.manual is not None:
            self.source = ('manual', id(self.manual))
            return self.manual, None, None, 'manual'
        lo = hi = None
        for s, e in reversed(self.samples.items()):
            if not self.complete(e):
                continue
            if s > stamp:
                hi = s
            else:
                lo = s
                break
        if lo is None:
            self.source = ('none',)
            return None, None, None, 'none'
        e0 = self.samples[lo]
        if lo == stamp:
            self._prune(lo)
            self.source = ('exact', lo)
            return e0['x'], e0['v'], e0['a'], 'exact'
        if hi is not None and hi - lo <= self.max_gap_ns:
            seg = self._segment
            if seg is None or seg.key != (lo, hi, self.jump_m):
                seg = self._segment = Segment(lo, e0, hi, self.samples[hi], self.jump_m)
            self._prune(lo)
            self.source = seg.key
            return seg.at(stamp)
        if stamp - lo <= self.extrapolation_ns:
            x, v, a = extrapolate(e0['x'], e0['v'], e0['a'], (stamp - lo) * 1e-9)
            self.source = ('extrapolated', lo)
            return x, v, a, 'extrapolated'
        self.source = ('stale', lo)
        return e0['x'], None, None, 'stale'

    def _prune(self, lo: int) -> None:
        """Drop samples before ``lo``: state stamps only grow."""
        while self.samples and next(iter(self.samples)) < lo:
            self.samples.popitem(last=False)


def targets_at(stamps: np.ndarray, sample_stamps: np.ndarray, X: np.ndarray,
               V: np.ndarray, A: np.ndarray, extrapolation_ns: int,
               max_gap_ns: int | None = None, jump_m: float = JUMP_M):
    """:meth:`TargetStream.at` for every state at once, from complete samples (bag analysis).

    ``stamps`` (N,) and ``sample_stamps`` (M,, increasing) ns; X, V, A (M, m). Returns
    (xd, vd, how) with xd, vd (N, m) (NaN where 'none') and how (N,) indices into
    :data:`HOW`.
    """
    stamps = np.asarray(stamps, dtype=np.int64)
    ss = np.asarray(sample_stamps, dtype=np.int64)
    max_gap = 10 * extrapolation_ns if max_gap_ns is None else max_gap_ns
    N, m = stamps.size, X.shape[1] if X.ndim == 2 else 0
    xd, vd = np.full((N, m), np.nan), np.full((N, m), np.nan)
    how = np.full(N, HOW.index('none'))
    if ss.size == 0:
        return xd, vd, how
    i = np.searchsorted(ss, stamps, side='right') - 1          # latest sample ≤ stamp
    has = i >= 0
    i0 = np.clip(i, 0, ss.size - 1)
    i1 = np.clip(i + 1, 0, ss.size - 1)
    dt = (stamps - ss[i0]) * 1e-9
    exact = has & (ss[i0] == stamps)
    bracket = has & ~exact & (i + 1 < ss.size) & (ss[i1] - ss[i0] <= max_gap)
    smooth = continuous(((ss[i1] - ss[i0]) * 1e-9)[:, None], X[i0], V[i0], A[i0], X[i1],
                        V[i1], A[i1], jump_m) if ss.size else np.zeros(N, bool)
    inter, step = bracket & smooth, bracket & ~smooth
    extra = has & ~exact & ~bracket & (stamps - ss[i0] <= extrapolation_ns)
    stale = has & ~exact & ~bracket & ~extra
    xd[exact], vd[exact] = X[i0[exact]], V[i0[exact]]
    if inter.any():
        k0, k1 = i0[inter], i1[inter]
        col = (lambda a: a[:, None])
        x, v, _ = hermite5(col(stamps[inter] * 1e-9), col(ss[k0] * 1e-9), X[k0], V[k0], A[k0],
                           col(ss[k1] * 1e-9), X[k1], V[k1], A[k1])
        xd[inter], vd[inter] = x, v
    for carried in (extra, step):
        if carried.any():
            k = i0[carried]
            x, v, _ = extrapolate(X[k], V[k], A[k], dt[carried][:, None])
            xd[carried], vd[carried] = x, v
    xd[stale], vd[stale] = X[i0[stale]], 0.0
    for name, mask in (('exact', exact), ('interpolated', inter), ('extrapolated', extra),
                       ('stale', stale), ('step', step)):
        how[mask] = HOW.index(name)
    return xd, vd, how
