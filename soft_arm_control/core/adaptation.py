"""Online identification of the arm's dynamics feeding the synergy controller.

The law (22)/(28) cancels B, C q̇, G, K q and D q̇ with the controller's model; a plant
that differs by 10 % in K diverges (README, "Robust exactness"). Eq. (1) with the applied
torque of eq. (20) and an actuation error τ = S diag(g) σ is *linear* in the unknowns:

    Σ_l ρ_l Y_l(q, q̇, q̈) π_l + diag(q) k + diag(q̇) d = S diag(g) σ,

Y_l π_l the torques of link l with its nominal dynamic parameters π_l (Pinocchio's
joint-torque regressor), ρ_l its density scale, k, d the per-joint stiffness and damping,
g the synergy column gains. A sample every ``adaptation.sample_every`` periods: σ is held
over a period, so eq. (1) averaged over it (midpoint rule for the slow terms, the exact
means q̈ → (q̇₁−q̇₀)/Δ, q̇ → (q₁−q₀)/Δ for the inertial and damping terms: the internal modes
relax within a period) gives n equations. Unknowns relative to the nominal model:
x = (k/k₀, d/d₀, ρ, e), g = 1 + N e. Gauge: one factor on every force leaves the motion
under a given σ unchanged, so only the gains' ratios are identifiable: Σ_j g_j = k.

Estimator: regularised (MAP) least squares with the nominal model as the prior (weight
``prior_Nm``) and exponential forgetting (``memory_s``), in information form, solved every
``refit_s`` (every ``startup_refit_s``, a sample every period, for the first
``startup_s``) and clipped to ``bounds``; an unexcited parameter keeps (close to) its
nominal value, and a refit is applied only if it explains the data at least as well as the
nominal model: the controller's :class:`ArmModel` is updated in place and the
:class:`SynergyController` rebuilt on it with S diag(ĝ).
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.linalg import blas, cho_factor, cho_solve

from soft_arm_sim.core.arm_model import ArmModel
from soft_arm_sim.core.params import ConfigError, Param, resolve

from soft_arm_control.core.controller import Command, SynergyController

GROUPS = ('stiffness', 'damping', 'links', 'gain')
UNCHANGED = 1e-9          # an estimate closer than this (relative) to the current one is not applied

ADAPTATION_PARAMS = [
    Param('adaptation.enabled', True, 'identify K, D, link inertia and synergy gains online '
          'and feed them to the law; false: the paper\'s law on the nominal model'),
    Param('adaptation.estimate', list(GROUPS), 'parameter groups identified: any of '
          + ', '.join(GROUPS)),
    Param('adaptation.links', 'per_link', 'link inertia: one density scale per link or one '
          'for the whole arm', choices=('per_link', 'uniform')),
    Param('adaptation.startup_s', 1.0, 'start-up: for this long a regression sample every '
          'control period and a refit every startup_refit_s, s', lo=0.0),
    Param('adaptation.startup_refit_s', 0.01, 'refit period during the start-up (and the '
          'first refit), s', lo=1e-4),
    Param('adaptation.sample_every', 10, 'after the start-up: one regression sample every '
          'this many control periods', lo=1, hi=10000),
    Param('adaptation.refit_s', 0.05, 'after the start-up: refit (and controller update) '
          'period, s', lo=1e-3),
    Param('adaptation.memory_s', 60.0, 'forgetting time constant of the data, s', lo=0.1),
    Param('adaptation.prior_Nm', 2e-4, 'weight of the prior (the nominal model): moving one '
          'parameter by 100 % costs as much as this torque residual in one joint of one '
          'sample, N·m', lo=0.0, hi=1e3),
    Param('adaptation.bounds', [0.2, 5.0], 'allowed range of every estimate relative to '
          'nominal [low, high]', length=2, lo=1e-3, hi=1e3),
]


def zero_sum_basis(k: int) -> np.ndarray:
    """k×(k−1) orthonormal basis of the vectors with Σ = 0 (the gain gauge)."""
    Q, _ = np.linalg.qr(np.vstack([np.ones(k), np.eye(k)[:-1]]).T)
    return Q[:, 1:]


class Adaptation:
    """The law with online identification: ``command(t, q, v, x_d, ẋ_d, ẍ_d)`` per state.

    ``update(t, q, v, sigma)`` feeds one state (time t s, q rad, q̇ rad/s) and the σ held
    over the period that ended at it; :meth:`command` does that with its own previous σ
    and returns the :class:`Command` of :attr:`controller`. :meth:`estimates` is the
    current identification (a flat dict, for diagnostics and logs). With
    ``adaptation.enabled: false`` this is the plain :class:`SynergyController`."""

    def __init__(self, arm: ArmModel, params: dict | None = None):
        p = resolve(ADAPTATION_PARAMS, params)
        self.params = dict(params or {})
        self.enabled = p['adaptation.enabled']
        self.arm = arm
        self.controller = SynergyController(arm, params)
        self.k = arm.m
        groups = p['adaptation.estimate']
        bad = [g for g in groups if g not in GROUPS]
        if bad:
            raise ConfigError(f'adaptation.estimate: unknown group(s) {bad}; allowed: '
                              + ', '.join(GROUPS))
        self.groups = tuple(g for g in GROUPS if g in groups)
        self.every = p['adaptation.sample_every']
        self.refit_s = p['adaptation.refit_s']
        self.startup, self.startup_refit = p['adaptation.startup_s'], p['adaptation.startup_refit_s']
        self.memory = p['adaptation.memory_s']
        self.gamma = p['adaptation.prior_Nm'] ** 2
        self.lo, self.hi = p['adaptation.bounds']
        if not self.lo < 1.0 < self.hi:
            raise ConfigError(f'adaptation.bounds = {[self.lo, self.hi]}: must be [low < 1, '
                              'high > 1]')
        self.uniform = p['adaptation.links'] == 'uniform'
        if self.enabled and (np.count_nonzero(arm.K - np.diag(np.diag(arm.K))) or
                             np.count_nonzero(arm.D - np.diag(np.diag(arm.D)))):
            raise ConfigError('adaptation.enabled: identification needs a diagonal '
                              'arm.stiffness and arm.damping (n values)')
        self.k0 = np.diag(arm.K).copy()
        self.D_nom = np.diag(arm.D).copy()
        self.d0 = np.where(self.D_nom > 0, self.D_nom, 1.0)     # D_i = 0: absolute N·m·s/rad
        self._S0 = self.controller.synergy.matrix(arm.jacobian(np.zeros(arm.n))) \
            if not self.controller.synergy.state_dependent else None
        self._N = zero_sum_basis(self.k)
        n, L = arm.n, arm.n_links
        self._Pi = np.zeros((10 * (arm.model.njoints - 1), L))   # block l: π_l (regressor → link)
        for l, j in enumerate(arm.link_joints):
            self._Pi[10 * (j - 1):10 * j, l] = arm.link_params[l]
        if self.uniform:
            self._Pi = self._Pi.sum(axis=1, keepdims=True)
        self._diag = np.arange(n)
        sizes = {'stiffness': n, 'damping': n, 'links': 1 if self.uniform else L,
                 'gain': self.k - 1}
        self.slices, i = {}, 0
        for g in self.groups:
            self.slices[g] = slice(i, i + sizes[g])
            i += sizes[g]
        self.P = i
        self.x0 = np.ones(i)
        if 'gain' in self.slices:
            self.x0[self.slices['gain']] = 0.0
        self._lo, self._hi = np.full(i, self.lo), np.full(i, self.hi)
        if 'damping' in self.slices:
            self.x0[self.slices['damping']] = self.D_nom / self.d0
            self._lo[self.slices['damping']][self.D_nom == 0] = 0.0
        self.x = self.x0.copy()
        self.Phi, self.r, self.c = np.zeros((i, i)), np.zeros(i), 0.0
        self._A = np.zeros((n, i))             # one sample's rows, reused
        self.samples = self.refits = self.rejected = 0
        self.history: list[tuple[float, bool, np.ndarray]] = []
        self._prev = None                      # (t, q, v) of the previous state
        self._t_sample = 0.0
        self._count = 0
        self._next_refit = self.startup_refit
        self._sigma = np.zeros(self.k)         # σ commanded at the previous state

    # -- per state -----------------------------------------------------------------
    def command(self, t: float, q: np.ndarray, v: np.ndarray, xd: np.ndarray,
                vd: np.ndarray | None = None, ad: np.ndarray | None = None) -> Command:
        """The law's command, then :meth:`observe` (a node publishes σ in between, so the
        identification's work never delays σ; a new model applies from the next state)."""
        cmd = self.controller.command(q, v, xd, vd, ad)
        self.observe(t, q, v, cmd.sigma)
        return cmd

    def observe(self, t: float, q: np.ndarray, v: np.ndarray, sigma: np.ndarray) -> bool:
        """:meth:`update` with the σ commanded at the previous state, then keep ``sigma``
        (the one just commanded for this state)."""
        changed = self.update(t, q, v, self._sigma)
        self._sigma = sigma
        return changed

    def update(self, t: float, q: np.ndarray, v: np.ndarray, sigma: np.ndarray) -> bool:
        """Feed one state; True when the controller's model was just updated."""
        if not self.enabled:
            return False
        prev = self._prev
        early = t < self.startup
        self._count += 1
        if prev is not None and (early or self._count >= self.every) and t > prev[0]:
            self._count = 0
            self._add_sample(prev, t, q, v, sigma)
        self._prev = (t, q.copy(), v.copy())
        if t + 1e-12 >= self._next_refit:
            self._next_refit = t + (self.startup_refit if early else self.refit_s)
            return self.refit(t)
        return False

    def _row_block(self, prev, t, q, v, sigma):
        """(A n×P, b n) of the sample over the period [t₀, t] (see the module doc)."""
        t0, q0, v0 = prev
        arm, dt, sl, A = self.arm, t - t0, self.slices, self._A
        qm, vm, a = 0.5 * (q0 + q), 0.5 * (v0 + v), (v - v0) / dt
        vmean = (q - q0) / dt                  # ∫q̇ dt / Δ: exact, unlike (q̇₀ + q̇₁)/2
        S = self._S0 if self._S0 is not None else arm.jacobian(q0).T     # nominal S(q₀)
        b = S @ sigma
        if 'stiffness' in sl:
            A[self._diag, self._diag + sl['stiffness'].start] = self.k0 * qm
        else:
            b = b - self.k0 * qm
        if 'damping' in sl:
            A[self._diag, self._diag + sl['damping'].start] = self.d0 * vmean
        else:
            b = b - self.D_nom * vmean
        if 'links' in sl:
            Y = pin.computeJointTorqueRegressor(arm.model, arm.data, qm, vm, a)
            A[:, sl['links']] = Y @ self._Pi               # Y_l π_l (uniform: Σ_l)
        else:
            b = b - pin.rnea(arm.model, arm.data, qm, vm, a)
        if 'gain' in sl:
            A[:, sl['gain']] = -(S * sigma) @ self._N
        return A, b

    def _add_sample(self, prev, t, q, v, sigma) -> None:
        A, b = self._row_block(prev, t, q, v, sigma)
        lam = math.exp(-(t - self._t_sample) / self.memory) if self.samples else 1.0
        self._t_sample = t
        self.Phi = blas.dsyrk(1.0, A, beta=lam, c=self.Phi, trans=1, lower=0, overwrite_c=1)
        self.r *= lam
        self.r += A.T @ b
        self.c = lam * self.c + float(b @ b)
        self.samples += 1

    # -- refit ---------------------------------------------------------------------
    def information(self) -> np.ndarray:
        """Φ = Σ λ AᵀA (P×P, symmetric; the data's information about x)."""
        return np.triu(self.Phi) + np.triu(self.Phi, 1).T

    def misfit(self, x: np.ndarray, Phi: np.ndarray | None = None) -> float:
        """Σ (forgetting-weighted) |A x − b|² over the data, N²·m²."""
        Phi = self.information() if Phi is None else Phi
        return float(x @ Phi @ x - 2.0 * x @ self.r + self.c)

    def solve(self, Phi: np.ndarray | None = None) -> np.ndarray:
        """The MAP estimate from the data so far, clipped to ``adaptation.bounds``."""
        Phi = self.information() if Phi is None else Phi
        H = Phi + self.gamma * np.eye(self.P)
        s = 1.0 / np.sqrt(np.diag(H))
        x = s * cho_solve(cho_factor(H * s[:, None] * s[None, :]),
                          s * (self.r + self.gamma * self.x0))
        for g, sl in self.slices.items():
            if g == 'gain':
                e = x[sl]
                gain = np.clip(1.0 + self._N @ e, self.lo, self.hi)
                x[sl] = self._N.T @ (gain - 1.0)
            else:
                x[sl] = np.clip(x[sl], self._lo[sl], self._hi[sl])
        return x

    def refit(self, t: float = math.nan) -> bool:
        """Solve; apply the estimate unless it explains the data worse than the nominal
        model (possible only where ``adaptation.bounds`` clipped it) or it is unchanged.
        The result is appended to :attr:`history` as (t, applied, x)."""
        if self.samples == 0:
            return False
        Phi = self.information()
        x = self.solve(Phi)
        ok = bool(np.all(np.isfinite(x)) and self.misfit(x, Phi) <= self.misfit(self.x0, Phi)
                  and np.all(self.values(x)['gain'] > 0.0))
        changed = ok and float(np.max(np.abs(x - self.x))) > UNCHANGED
        self.history.append((t, changed, x))
        if not ok:
            self.rejected += 1
        if not changed:
            return False
        self.x = x
        self.apply(x)
        self.refits += 1
        return True

    def values(self, x: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Physical values of an estimate: stiffness (n, N·m/rad), damping (n, N·m·s/rad),
        link_scale (N_links), gain (k)."""
        x = self.x if x is None else x
        out = {'stiffness': self.k0.copy(), 'damping': self.D_nom.copy(),
               'link_scale': np.ones(self.arm.n_links), 'gain': np.ones(self.k)}
        sl = self.slices
        if 'stiffness' in sl:
            out['stiffness'] = self.k0 * x[sl['stiffness']]
        if 'damping' in sl:
            out['damping'] = self.d0 * x[sl['damping']]
        if 'links' in sl:
            out['link_scale'] = np.broadcast_to(x[sl['links']], (self.arm.n_links,)).copy()
        if 'gain' in sl:
            out['gain'] = 1.0 + self._N @ x[sl['gain']]
        return out

    def apply(self, x: np.ndarray) -> None:
        """Put the estimate into the controller's model and rebuild the controller."""
        val = self.values(x)
        if np.any(val['gain'] <= 0.0):
            raise ValueError(f'synergy gains {val["gain"]} are not positive')
        self.arm.set_dynamics(val['stiffness'], val['damping'], val['link_scale'])
        ctrl = SynergyController(self.arm, self.params)
        ctrl.synergy.set_gain(val['gain'])
        self.controller = ctrl

    def estimates(self) -> dict[str, float]:
        """Flat summary for diagnostics: mean / min / max of each group relative to
        nominal, the gains, sample and refit counts."""
        val = self.values()
        out: dict[str, float] = {'enabled': float(self.enabled), 'samples': float(self.samples),
                                 'refits': float(self.refits), 'rejected': float(self.rejected)}
        for name, rel in (('stiffness', val['stiffness'] / self.k0),
                          ('damping', val['damping'] / self.d0),   # absolute where D = 0
                          ('link_scale', val['link_scale'])):
            out.update({f'{name}_rel_mean': float(np.mean(rel)),
                        f'{name}_rel_min': float(np.min(rel)),
                        f'{name}_rel_max': float(np.max(rel))})
        out.update({f'gain_{j}': float(g) for j, g in enumerate(val['gain'])})
        return out
