"""Synergy matrices S ∈ R^{n×k}, eq. (8): the applied torque is τ = S σ, eq. (20).

Families (``synergy.family``):

* ``identity`` — the fully actuated baseline τ = Jᵀ(q) f, eq. (6): S(q) = J(q)ᵀ, σ = f.
* ``jacobian`` — S = J(q̄)ᵀ, the Jacobian transpose at a fixed pose q̄ (Sec. V);
  ``synergy.q_bar`` is repeated cyclically over the joints (e.g. [π/40, −π/360]).
* ``ramp`` — smooth patterns along the arm: constant and linear ramp (1, 1 − 2s), s ∈ [0, 1]
  the position of the joint along the arm (base 0, tip 1); more columns add (1 − 2s)², ….
* ``cosine`` — low-order cosines cos(jπs), j = 0 … k−1, along the arm.
* ``matrix`` — an explicit n×k matrix ``synergy.matrix`` (row-major) from YAML.

For the spatial arm the smooth families assign pattern j to joint axis (j mod 2) of every
segment (first axis of the segment for even columns, second for odd ones) so that both
bending planes are actuated. Every column is scaled to max |S_ij| = 1: a unit synergy
input is a unit peak torque (N·m) — the convention of the paper's Fig. 3. The Jacobian
families are not rescaled (σ is then a force, N). k must equal the task dimension m.

Actuation error. A real actuator delivers its synergy with a calibration error (tendon
tension, pressure gain): τ = S diag(g) σ. ``actuation.gain`` is that g for the *plant*
(the simulated arm; the controller keeps g = 1 unless it identifies it), and
:meth:`Synergy.set_gain` applies a g to a Synergy: :attr:`Synergy.S` and
:meth:`Synergy.matrix` then return S diag(g).
"""
from __future__ import annotations

import math

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError, Param, per_item, resolve

FAMILIES = ('identity', 'jacobian', 'ramp', 'cosine', 'matrix')

SYNERGY_PARAMS = [
    Param('synergy.family', 'jacobian', 'synergy family', choices=FAMILIES),
    Param('synergy.q_bar', [math.pi / 40], 'jacobian: pose q̄, rad, repeated cyclically over joints',
          lo=-math.pi, hi=math.pi),
    Param('synergy.matrix', [0.0], 'matrix: S row-major (n·k values), N·m per unit σ'),
]

ACTUATION_PARAMS = [
    Param('actuation.gain', [1.0], 'gain g_j of synergy column j actually delivered, '
          'τ = S diag(g) σ (plant only): 1 value (all columns) or k', lo=0.0, hi=10.0),
    Param('actuation.late_fraction', 0.0, 'fraction of the control periods whose σ arrives '
          'after the deadline, on purpose (plant only): the previous σ is held over the '
          'period (soft_arm_sim/plant/late_sigma.py)', lo=0.0, hi=1.0),
    Param('actuation.late_seed', 0, 'seed of which periods are late (depends on (seed, k) '
          'only)', lo=0, hi=2 ** 63 - 1),
]


def actuation_gain(params: dict | None, k: int) -> np.ndarray:
    """g (k,) of ``actuation.gain``; ConfigError naming the key for a wrong length."""
    return per_item(resolve(ACTUATION_PARAMS, params)['actuation.gain'], k, 'actuation.gain', 'k')


class Synergy:
    """S (n×k) for one family; ``matrix(J)`` is S at the current state."""

    def __init__(self, arm: ArmModel, params: dict | None = None):
        p = resolve(SYNERGY_PARAMS, params)
        self.family = p['synergy.family']
        self.n, self.k = arm.n, arm.m
        self.state_dependent = self.family == 'identity'
        self.S = None
        if arm.bodies_per_link > 1 and not self.state_dependent:
            self._sub_bodies(arm, params)
        elif self.family == 'jacobian':
            pattern = np.asarray(p['synergy.q_bar'], dtype=float)
            self.q_bar = np.resize(pattern, arm.n)
            self.S = arm.jacobian(self.q_bar).T.copy()
        elif self.family in ('ramp', 'cosine'):
            self.S = smooth_patterns(arm, self.family, self.k)
        elif self.family == 'matrix':
            vals = np.asarray(p['synergy.matrix'], dtype=float)
            if vals.size != self.n * self.k:
                raise ConfigError(f'synergy.matrix has {vals.size} values: must have n·k = '
                                  f'{self.n}·{self.k} = {self.n * self.k} (row-major S, n×k)')
            self.S = vals.reshape(self.n, self.k)
        if self.S is not None:
            check_rank(self.S, 'synergy.' + ('matrix' if self.family == 'matrix' else 'family'))
        self._S1 = self.S                 # S with unit gains
        self.gain: np.ndarray | None = None

    def _sub_bodies(self, arm: ArmModel, params: dict | None) -> None:
        """S of the N-link arm with τ_j on every sub-joint of link j (``arm.bodies_per_link``
        b > 1: a moment along the link, as a rod's couples over the link's span); the
        jacobian family's pose q̄ on the first sub-joint of each link, 0 on the others (the
        N-link arm's shape)."""
        coarse = ArmModel({**arm.params, 'arm.bodies_per_link': 1})
        base = Synergy(coarse, params)
        self.S = base.S[arm.coarse_joint].copy()
        if self.family == 'jacobian':
            first = np.zeros(arm.n, dtype=bool)
            first[np.unique(arm.coarse_joint, return_index=True)[1]] = True
            self.q_bar = np.where(first, base.q_bar[arm.coarse_joint], 0.0)

    def set_gain(self, gain: np.ndarray | None) -> None:
        """Column gains g (k,): from now on S diag(g) (None or all ones: S itself)."""
        g = None if gain is None else np.asarray(gain, dtype=float).copy()
        if g is not None and (g.shape != (self.k,) or not np.all(g > 0)):
            raise ValueError(f'synergy gain must be {self.k} positive values, got {gain}')
        self.gain = None if g is None or np.all(g == 1.0) else g
        if self._S1 is not None:
            self.S = self._S1 if self.gain is None else self._S1 * self.gain

    def matrix(self, J: np.ndarray) -> np.ndarray:
        """S (diag(g)) at the current state (J = J(q), used by the ``identity`` family)."""
        if self.S is not None:
            return self.S
        return J.T if self.gain is None else J.T * self.gain

    def nominal(self, J: np.ndarray) -> np.ndarray:
        """S at the current state without the column gains (what eq. (20) commands)."""
        return self._S1 if self._S1 is not None else J.T

    def describe(self) -> str:
        return self.family


def check_rank(S: np.ndarray, key: str) -> None:
    """ConfigError naming ``key`` unless S has full column rank, eq. (8)."""
    sv = np.linalg.svd(S, compute_uv=False)
    if not np.all(np.isfinite(sv)) or sv[-1] <= 1e-10 * max(sv[0], 1e-300):
        raise ConfigError(f'{key}: S ({S.shape[0]}×{S.shape[1]}) is rank deficient '
                          f'(singular values {np.array2string(sv, precision=3)}): eq. (8) '
                          'needs Rank S = k')


def smooth_patterns(arm: ArmModel, family: str, k: int) -> np.ndarray:
    """n×k smooth patterns along the arm (see module doc), columns scaled to max 1."""
    N = arm.n_links
    s = (np.arange(N) + 0.5) / N          # joint position along the arm, 0 base … 1 tip
    axes = 1 if arm.type == 'planar' else 2
    S = np.zeros((arm.n, k))
    for j in range(k):
        order = j // axes
        if family == 'ramp':
            col = (1.0 - 2.0 * s) ** order
        else:
            col = np.cos(order * math.pi * s) if order else np.ones(N)
        S[j % axes::axes, j] = col
        S[:, j] /= np.max(np.abs(S[:, j]))
    return S
