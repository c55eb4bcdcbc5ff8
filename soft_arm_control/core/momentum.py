"""Eq. (1) integrated over windows — the momentum form of the identification (no ROS).

Lagrange's form of eq. (1), ṗ − ∂T/∂q + G + K q + D q̇ = S diag(g) σ with the momentum
p = B(q) q̇, integrated over a window [t_a, t_b] of held periods:

    p(t_b) − p(t_a) + ∫ (G − ∂T/∂q) dt + K ∫ q dt + D (q(t_b) − q(t_a)) = ∫ S diag(g) σ dt.

No acceleration appears and no measured signal is differentiated: q̇ enters only through
p at the two ends and through the slow term ∂T/∂q (∂T/∂q = Ḃq̇ − C q̇, so
G − ∂T/∂q = (C q̇ + G) − Ḃ q̇), which is integrated by the trapezoid rule between
*nodes* (window boundaries, every ``adaptation.sample_every`` periods); K ∫q dt by the
trapezoid rule over every period, D through q(t_b) − q(t_a) exactly, ∫ S σ dt exactly (σ is
held). Each group is linear in its unknowns (:mod:`~soft_arm_control.core.identified_params`);
the link terms are Pinocchio's joint-torque regressor times the nominal π_l. A sample is
the window ending at a node and starting at the oldest node within ``window_s``, divided
by its length (window-averaged torques, N·m).

Errors in variables: white noise ε on the measured q̇ at a window's ends enters the
momentum columns as B ε; least squares would read its variance as information and shrink
the link densities (towards 0 at rest). The *instrument* row Z is the same row with each
end's momentum taken at the state one period before the node (independent noise, the
same signal to O(Δ)): the estimator solves Zᵀ A x = Zᵀ b, which noise does not bias —
in open loop. In closed loop the measurement at a window's start drives the σ held over
its first period, so the true motion after it (in the shifted instrument's end) is
correlated with that start's noise: E[Zᵀ E_A] ≠ 0, a bias that grows as 1/T² (see
docs/robustness.md, "Under sensor noise", for what it does and what was tried).
"""
from __future__ import annotations

from collections import deque

import numpy as np
import pinocchio as pin

FD_STEP = 1e-7            # rad: |ε q̇|∞ of the one-sided difference for Ḃ q̇


class MomentumRows:
    """Windowed rows (A, Z, b) of eq. (1) for the full parameter layout.

    Parameters
    ----------
    arm : ArmModel
        The controller's model (kinematics; its inertias may change, the regressor does
        not depend on them).
    layout : ParameterLayout
        The layout of *all* groups (rows are built for every unknown; the caller selects).
    Pi : ndarray, shape (10·n_joints, L), or a tuple of two (links, inertia)
        Regressor → link columns (the nominal π_l of each link; summed for ``uniform``).
    window_s : float
        Longest window of a sample, s.
    S0 : ndarray or None
        The nominal synergy matrix if constant (None: J(q)ᵀ of each period's start).
    period : float
        The control period, s (each period of a window lasts it; a gap resets).
    """

    def __init__(self, arm, layout, Pi: np.ndarray, window_s: float, S0: np.ndarray | None,
                 period: float):
        self.arm, self.lay, self.window, self.dt = arm, layout, window_s, period
        self.free = arm.model.copy()                    # the same arm without gravity
        self.free.gravity = pin.Motion.Zero()
        self.fdata = self.free.createData()
        self.S0 = S0
        # the link columns: one map (links), or two (links, then inertia: link_inertia.py)
        self._maps = [LinkMap(P) for P in (Pi if isinstance(Pi, tuple) else (Pi,))]
        n, sl = arm.n, layout.slices
        self.n, self.n_x = n, layout.n_x
        self._stiff, self._damp = sl['stiffness'].start, sl['damping'].start
        last = sl['inertia'] if 'inertia' in sl else sl['links']
        self._links, self._gain = slice(sl['links'].start, last.stop), sl['gain']
        self._diag = np.arange(n)
        self._qsum = np.zeros(n)                       # Σ q over the open sub-window's states
        self._Ssum = np.zeros((n, layout.m))           # Σ S diag(σ) over its periods
        self._periods = 0
        self.ring: deque = deque()                      # nodes: (t, W1, Z1, A inc, b inc, W2, q)
        self.total = np.zeros((n, layout.n_x))            # Σ inc over the ring after its start
        self.total_b = np.zeros(n)
        self._last = (None, None)                       # (t, W1) of the last node
        self.nodes = 0
        self._work = None                               # a node's stages to come, tag

    def reset(self) -> list:
        """A gap: the node in progress is finished (its data precedes the gap; returned as
        :meth:`advance` returns it), then the next node starts a new ring (no window spans
        unknown periods)."""
        done = self._run(self._work) if self._work is not None else []
        self.ring.clear()
        self._qsum[:] = 0.0
        self._Ssum[:] = 0.0
        self._periods = 0
        self.total[:] = 0.0
        self.total_b[:] = 0.0
        self._last = (None, None)
        return done

    def period(self, prev, q: np.ndarray, sigma: np.ndarray) -> None:
        """One held period ending at a state (q rad; σ held; prev = (t₀, q₀, q̇₀)) into the
        open sub-window (its sums; the period is the control period, gaps reset)."""
        S = self.S0 if self.S0 is not None else self.arm.jacobian(prev[1]).T   # nominal S(q₀)
        self._qsum += q
        self._Ssum += S * sigma
        self._periods += 1

    def _increment(self, t: float, q: np.ndarray, W2: np.ndarray, qsum, Ssum) -> tuple:
        """(A, b) of the sub-window closing at this node, N·m·s: K ∫q dt (trapezoid over
        every period), D Δq, the gains' −∫ S diag(σ) N dt, ∫ S σ dt, the links' ∫(G − ∂T/∂q)
        dt (trapezoid between nodes)."""
        tp, q_a, W2p = self.ring[-1][0], self.ring[-1][6], self.ring[-1][5]
        lay, dt, A = self.lay, self.dt, np.zeros((self.n, self.n_x))
        A[self._diag, self._diag + self._stiff] = lay.k0 * dt * (qsum - 0.5 * (q - q_a))
        A[self._diag, self._diag + self._damp] = lay.d0 * (q - q_a)
        A[:, self._gain] = -dt * (Ssum @ lay.N)
        A[:, self._links] = (0.5 * (t - tp)) * (W2p + W2)
        return A, dt * Ssum.sum(axis=1)

    def link_columns(self, Y: np.ndarray) -> np.ndarray:
        """Y @ Pi for a joint-torque regressor Y (rows, 10·n_joints), the maps side by
        side (:class:`LinkMap`)."""
        if len(self._maps) == 1:
            return self._maps[0](Y)
        return np.hstack([m(Y) for m in self._maps])

    def _momentum(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return pin.computeJointTorqueRegressor(self.free, self.fdata, q, 0 * v, v)

    def node(self, t: float, q: np.ndarray, v: np.ndarray, before, tag=None,
             staged: bool = True) -> list:
        """Close the sub-window at this state (t s, q rad, q̇ rad/s); ``before`` = (t, q, q̇)
        of the state one period earlier (the instrument's), or None (instrument 0: no
        bias, less information). Its work — four joint-torque regressors, ≈ 0.6 ms at
        n = 40, more than a control period leaves after σ — is ``staged``: one regressor
        per :meth:`advance`, this state's included, so that no state carries all of it
        (else all at once). A node still in progress is finished first. Returns the nodes
        finished: [(samples, ``tag``)] with samples as :meth:`advance` gives them."""
        done = self._run(self._work) if self._work is not None else []
        self._work = (self._stages(t, q.copy(), v.copy(), before, self._qsum.copy(),
                                   self._Ssum.copy()), tag)
        self._qsum[:] = 0.0
        self._Ssum[:] = 0.0
        self._periods = 0
        return done + (self.advance() if staged else self._run(self._work))

    @property
    def working(self) -> bool:
        """A node's work is in progress (its samples are still to come)."""
        return self._work is not None

    def advance(self) -> list:
        """One stage of the node in progress; [((A, Z, b, T) of the window ending at it,
        the same of the sub-window since the node before (window-averaged, N·m; length T
        s)), tag] once it is finished ((None, None) at the ring's first node), else []."""
        if self._work is None:
            return []
        stages, tag = self._work
        try:
            next(stages)
        except StopIteration as end:
            self._work = None
            return [(end.value, tag)]
        return []

    def _run(self, work) -> list:
        """Finish ``work`` at once."""
        self._work = work
        while self._work is not None:
            done = self.advance()
        return done

    def _stages(self, t, q, v, before, qsum, Ssum):
        """The node's work, a regressor per stage (a generator; its value the samples)."""
        Y1 = self._momentum(q, v)
        yield
        eps = FD_STEP / max(float(np.max(np.abs(v))), 1e-3)
        Yb = (self._momentum(q + eps * v, v) - Y1) / eps                 # Ḃ q̇
        yield
        Yc = pin.computeJointTorqueRegressor(self.arm.model, self.arm.data, q, v, 0 * v)
        reuse = before is not None and self._last[0] == before[0]      # a node just before
        Ys = [Y1, Yc - Yb]
        if before is not None and not reuse:
            yield
            Ys.append(self._momentum(before[1], before[2]))
        W = self.link_columns(np.vstack(Ys))
        n = self.n
        W1, W2 = W[:n], W[n:2 * n]
        Z1 = self._last[1] if reuse else W[2 * n:] if before is not None else np.zeros_like(W1)
        self.nodes += 1
        ring = self.ring
        inc = inc_b = short = None
        if ring:
            inc, inc_b = self._increment(t, q, W2, qsum, Ssum)
            self.total += inc
            self.total_b += inc_b
            tp, W1p, Z1p = ring[-1][:3]
            short = self._sample(inc, inc_b, W1 - W1p, Z1 - Z1p, t - tp)
        ring.append((t, W1, Z1, inc, inc_b, W2, q))
        while len(ring) > 2 and t - ring[1][0] >= self.window - 1e-9:
            ring.popleft()                             # the new start's own increment leaves
            self.total -= ring[0][3]
            self.total_b -= ring[0][4]
        if self.nodes % 1000 == 0:                     # no drift of the running sums
            self.total = sum((r[3] for r in list(ring)[1:]), np.zeros_like(self.total))
            self.total_b = sum((r[4] for r in list(ring)[1:]), np.zeros_like(self.total_b))
        self._last = (t, W1)
        if short is None:
            return None, None
        ta, W1a, Z1a = ring[0][:3]
        return self._sample(self.total, self.total_b, W1 - W1a, Z1 - Z1a, t - ta), short

    def _sample(self, A0, b, dW1, dZ1, T) -> tuple:
        A, Z = A0.copy(), A0.copy()
        A[:, self._links] += dW1
        Z[:, self._links] += dZ1
        return A / T, Z / T, b / T, T


class LinkMap:
    """Y @ Pi for Pi (10·n_joints, L): regressor → link columns, each link column one
    joint's block (the nominal π_l, or the part of it one unknown scales), from Pi's
    non-zero blocks only (rows·J·10 products instead of rows·10·n_joints·L); one column
    (``uniform``) dense."""

    def __init__(self, Pi: np.ndarray):
        self.Pi = Pi
        blocks = Pi.reshape(-1, 10, Pi.shape[1])          # (joints, 10, L): π of each joint
        self._joints = np.flatnonzero(np.any(blocks != 0.0, axis=(1, 2)))
        self._pi = blocks[self._joints].sum(axis=2)        # (J, 10): each joint's one block
        to_col = blocks[self._joints].any(axis=1)         # (J, L): joint j feeds column l
        self._col = np.argmax(to_col, axis=1)             # one column per joint
        self._L = Pi.shape[1]
        if not (np.all(to_col.sum(axis=1) == 1) and
                (self._L == 1 or np.unique(self._col).size == self._col.size)):
            raise ValueError('link columns: each link column of Pi has one joint (or one '
                             'column for all)')
        self._all = self._joints.size == blocks.shape[0]

    def __call__(self, Y: np.ndarray) -> np.ndarray:
        if self._L == 1:                                  # uniform: one dense column
            return Y @ self.Pi
        Y3 = Y.reshape(Y.shape[0], -1, 10)
        per_joint = np.einsum('rjk,jk->rj', Y3 if self._all else Y3[:, self._joints, :],
                              self._pi)
        W = np.zeros((Y.shape[0], self._L))
        W[:, self._col] = per_joint                       # one joint per link column
        return W
