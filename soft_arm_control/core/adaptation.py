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

Estimator: :class:`~soft_arm_control.core.regression.ForgettingLeastSquares` (the nominal
model as prior, weight ``prior_Nm``; forgetting ``memory_s``), solved every ``refit_s``
(``startup_refit_s`` and a sample every period for the first ``startup_s``), clipped to
``bounds`` and applied only if it explains the data at least as well as the nominal model;
the σ held over each period is found from the state's effort
(:mod:`~soft_arm_control.core.applied_sigma`). Design and figures: docs/robustness.md.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from soft_arm_sim.core.arm_model import ArmModel
from soft_arm_sim.core.integrator import SIM_PARAMS
from soft_arm_sim.core.params import ConfigError, Param, resolve

from soft_arm_control.core.applied_sigma import AppliedSigma
from soft_arm_control.core.controller import Command, SynergyController
from soft_arm_control.core.identified_params import GROUPS, ParameterLayout, zero_sum_basis
from soft_arm_control.core.regression import ForgettingLeastSquares

__all__ = ['ADAPTATION_PARAMS', 'Adaptation', 'zero_sum_basis']
PUT_OFF_MAX = 10          # busy states in a row whose work waits; the next one works anyway
UNCHANGED = 1e-9          # an estimate closer than this (relative) to the current one is not applied

ADAPTATION_PARAMS = [
    Param('adaptation.enabled', True, 'identify K, D, link inertia and synergy gains online '
          'and feed them to the law; false: the paper\'s law on the nominal model'),
    Param('adaptation.estimate', list(GROUPS), 'parameter groups identified: any of '
          + ', '.join(GROUPS)),
    Param('adaptation.links', 'per_link', 'link inertia: one density scale per link or one '
          'for the whole arm', choices=('per_link', 'uniform')),
    Param('adaptation.startup_s', 0.003, 'start-up: for this long a regression sample every '
          'control period and a refit every startup_refit_s, s', lo=0.0),
    Param('adaptation.startup_refit_s', 0.002, 'refit period during the start-up (and the '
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


class Adaptation:
    """The law with online identification: ``command(t, q, v, x_d, ẋ_d, ẍ_d)`` per state.

    ``update(t, q, v, sigma)`` feeds one state (time t s, q rad, q̇ rad/s) and the σ held
    over the period that ended at it; :meth:`command` finds that σ among its own recent
    ones (:class:`AppliedSigma`, from the state's ``effort``; its previous σ without one)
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
        self.period = 1.0 / resolve(SIM_PARAMS, params)['sim.publish_rate_hz']
        if not self.lo < 1.0 < self.hi:
            raise ConfigError(f'adaptation.bounds = {[self.lo, self.hi]}: must be [low < 1, '
                              'high > 1]')
        self.uniform = p['adaptation.links'] == 'uniform'
        if self.enabled and (np.count_nonzero(arm.K - np.diag(np.diag(arm.K))) or
                             np.count_nonzero(arm.D - np.diag(np.diag(arm.D)))):
            raise ConfigError('adaptation.enabled: identification needs a diagonal '
                              'arm.stiffness and arm.damping (n values)')
        self.layout = lay = ParameterLayout(arm, self.groups, self.uniform, (self.lo, self.hi))
        self.k0, self.D_nom, self.d0, self._N = lay.k0, lay.D_nom, lay.d0, lay.N
        self.slices, self.P, self.x0, i = lay.slices, lay.P, lay.x0, lay.P
        self._S0 = self.controller.synergy.matrix(arm.jacobian(np.zeros(arm.n))) \
            if not self.controller.synergy.state_dependent else None
        n, L = arm.n, arm.n_links
        self._Pi = np.zeros((10 * (arm.model.njoints - 1), L))   # block l: π_l (regressor → link)
        for l, j in enumerate(arm.link_joints):
            self._Pi[10 * (j - 1):10 * j, l] = arm.link_params[l]
        if self.uniform:
            self._Pi = self._Pi.sum(axis=1, keepdims=True)
        self._diag = np.arange(n)
        self.x = self.x0.copy()
        self.ls = ForgettingLeastSquares(i, self.memory, self.gamma, self.x0)
        self._A = np.zeros((n, i))             # one sample's rows, reused
        self.refits = self.rejected = 0
        self.history: list[tuple[float, bool, np.ndarray]] = []
        self._prev = None                      # (t, q, v) of the previous state
        self._count = 0
        self._next_refit = self.startup_refit
        self.applied = AppliedSigma(state_dependent=self.controller.synergy.state_dependent)
        self.gaps = 0                          # state pairs not one period apart: no sample
        self._pending = None                   # an estimate, applied at the next state
        self.yielded = 0                       # states whose work was put off (busy)
        self._put_off = 0                      # ... in a row

    # -- per state -----------------------------------------------------------------
    def command(self, t: float, q: np.ndarray, v: np.ndarray, xd: np.ndarray,
                vd: np.ndarray | None = None, ad: np.ndarray | None = None,
                effort: np.ndarray | None = None) -> Command:
        """The law's command, then :meth:`observe` (a node publishes σ in between, so the
        identification's work never delays σ; a new model applies from the next state)."""
        cmd = self.controller.command(q, v, xd, vd, ad)
        self.observe(t, q, v, cmd.sigma, effort)
        return cmd

    def observe(self, t: float, q: np.ndarray, v: np.ndarray, sigma: np.ndarray,
                effort: np.ndarray | None = None, busy: bool = False) -> bool:
        """:meth:`update` with the σ held over the period that ended at this state — the
        recent σ whose S σ is ``effort`` (N·m, the state's τ commanded; None: the previous
        σ) — then keep ``sigma``, the one just commanded for this state. ``busy`` (a
        real-time controller behind its states): this state's work waits for a later one
        (at most :data:`PUT_OFF_MAX` states in a row, so the identification always
        progresses)."""
        if not self.enabled:
            return False
        if effort is None or not self.applied.recent:
            held = self.applied.latest()
        else:
            held = self.applied.held(effort)
        changed = self.update(t, q, v, held, busy)
        syn = self.controller.synergy
        self.applied.push(sigma, syn.nominal(self.arm.jacobian(q) if syn.state_dependent
                                             else None) @ sigma)
        return changed

    def update(self, t: float, q: np.ndarray, v: np.ndarray, sigma: np.ndarray | None,
               busy: bool = False) -> bool:
        """Feed one state and the σ held since the previous one (None: not known, no
        sample); True when the controller's model was just updated. Besides its sample, a
        state does at most one of: an estimate (:meth:`estimate`), applying the estimate of
        the state before (:meth:`take`) — no state carries all of a refit's work."""
        if not self.enabled:
            return False
        prev, self._prev = self._prev, (t, q.copy(), v.copy())
        early = t < self.startup
        self._count += 1
        if busy and self._put_off < PUT_OFF_MAX:
            self._put_off += 1
            self.yielded += 1
            return False
        self._put_off = 0
        if prev is not None and sigma is not None and (early or self._count >= self.every):
            if abs(t - prev[0] - self.period) <= 1e-3 * self.period:
                self._count = 0
                self._add_sample(prev, t, q, v, sigma)
            else:
                self.gaps += 1                 # a state missed: σ over the gap unknown
        if self._pending is not None:
            x, self._pending = self._pending, None
            return self.take(x)
        if t + 1e-12 >= self._next_refit:
            self._next_refit = t + (self.startup_refit if early else self.refit_s)
            self._pending = self.estimate(t)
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
        self.ls.add(*self._row_block(prev, t, q, v, sigma), t)

    @property
    def samples(self) -> int:
        return self.ls.samples

    # -- refit ---------------------------------------------------------------------
    def solve(self) -> np.ndarray:
        """The MAP estimate from the data so far, clipped to ``adaptation.bounds``."""
        return self.layout.clip(self.ls.solve())

    def refit(self, t: float = math.nan) -> bool:
        """:meth:`estimate` and :meth:`take` at once; True if the model changed."""
        x = self.estimate(t)
        return x is not None and self.take(x)

    def estimate(self, t: float = math.nan) -> np.ndarray | None:
        """Solve; the estimate to apply, or None if it explains the data worse than the
        nominal model (possible only where ``adaptation.bounds`` clipped it) or it is
        unchanged. The result is appended to :attr:`history` as (t, to apply, x)."""
        if self.samples == 0:
            return None
        x = self.solve()
        ok = bool(np.all(np.isfinite(x)) and self.ls.misfit(x) <= self.ls.misfit(self.x0)
                  and np.all(self.values(x)['gain'] > 0.0))
        changed = ok and float(np.max(np.abs(x - self.x))) > UNCHANGED
        self.history.append((t, changed, x))
        if not ok:
            self.rejected += 1
        return x if changed else None

    def take(self, x: np.ndarray) -> bool:
        """Make ``x`` the estimate in force (:meth:`apply`)."""
        self.x = x
        self.apply(x)
        self.refits += 1
        return True

    def values(self, x: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Physical values of an estimate (:meth:`ParameterLayout.values`), default the
        one in force."""
        return self.layout.values(self.x if x is None else x)

    def apply(self, x: np.ndarray, rebuild: bool = False) -> None:
        """Put the estimate into the controller's model (in place); ``rebuild``: build the
        controller anew from :attr:`params` (after a change of them)."""
        val = self.values(x)
        if np.any(val['gain'] <= 0.0):
            raise ValueError(f'synergy gains {val["gain"]} are not positive')
        self.arm.set_dynamics(val['stiffness'], val['damping'], val['link_scale'])
        if rebuild:
            self.controller = SynergyController(self.arm, self.params)
        else:
            self.controller.model_changed()
        self.controller.synergy.set_gain(val['gain'])

    def estimates(self) -> dict[str, float]:
        """Flat summary for diagnostics: mean / min / max of each group relative to
        nominal, the gains, sample and refit counts."""
        val = self.values()
        out: dict[str, float] = {'enabled': float(self.enabled), 'samples': float(self.samples),
                                 'refits': float(self.refits), 'rejected': float(self.rejected),
                                 'gaps': float(self.gaps), 'yielded': float(self.yielded),
                                 **{f'sigma_{k}': float(v) for k, v in self.applied.count.items()}}
        for name, rel in (('stiffness', val['stiffness'] / self.k0),
                          ('damping', val['damping'] / self.d0),   # absolute where D = 0
                          ('link_scale', val['link_scale'])):
            out.update({f'{name}_rel_mean': float(np.mean(rel)),
                        f'{name}_rel_min': float(np.min(rel)),
                        f'{name}_rel_max': float(np.max(rel))})
        out.update({f'gain_{j}': float(g) for j, g in enumerate(val['gain'])})
        return out
