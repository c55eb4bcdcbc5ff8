"""Online identification of the arm's dynamics feeding the synergy controller.

The law (22)/(28) cancels B, C q̇, G, K q and D q̇ with the controller's model; a plant
that differs by 10 % in K diverges (README, "Robust exactness"). Eq. (1) with the applied
torque of eq. (20) and an actuation error τ = S diag(g) σ is *linear* in the unknowns —
per-joint stiffness and damping κ, d, one density scale ρ_l per link (its nominal dynamic
parameters π_l scaled) and the synergy column gains g. Unknowns relative to the nominal
model: x = (κ/k₀, d/d₀, ρ, e), g = 1 + N e (only the gains' ratios are identifiable:
one factor on every force leaves the motion under a given σ unchanged; Σ_j g_j = m,
the synergy count).

Rows: eq. (1) integrated over windows of held periods, the momentum form
(:mod:`~soft_arm_control.core.momentum`): no acceleration, no measured signal
differentiated, a one-period-shifted instrument against the velocity noise. A node (window
boundary, one sample) every period for the first ``startup_s``, then every
``sample_every`` periods; windows up to ``window_s``.

Estimator: :class:`~soft_arm_control.core.regression.ForgettingRegression` (the nominal
model as prior, weight ``prior_Nm``; forgetting ``memory_s``), solved every ``refit_s``
(``startup_refit_s`` during the start-up), clipped to ``bounds``. A solved estimate is
applied at the next refit only if :class:`~soft_arm_control.core.gate.EstimateGate`
passes it: excited, better than the model in force on the samples after its fit (windows
of 0.5 s when :class:`~soft_arm_control.core.noise_meter.VelocityNoise` finds the
velocities noisy), its step bounded, and the model in force not already exact to the rows'
accuracy. The σ held over each period is found from the state's effort
(:mod:`~soft_arm_control.core.applied_sigma`). Supervisor: :meth:`Adaptation.freeze`,
:meth:`~Adaptation.unfreeze`, :meth:`~Adaptation.revert`, :meth:`~Adaptation.health`.
Design and figures: docs/robustness.md.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.config.params import ConfigError, resolve

from soft_arm_control.core.adaptation_params import ADAPTATION_PARAMS
from soft_arm_control.core.applied_sigma import AppliedSigma
from soft_arm_control.core.controller import Command, SynergyController
from soft_arm_control.core.gate import WAIT, EstimateGate, HeldOut
from soft_arm_control.core.identified_params import (GROUPS, Columns, ParameterLayout,
                                                     zero_sum_basis)
from soft_arm_control.core.link_inertia import centroidal_params, set_link_inertia
from soft_arm_control.core.momentum import MomentumRows
from soft_arm_control.core.noise_meter import VelocityNoise
from soft_arm_control.core.regression import ForgettingRegression

__all__ = ['ADAPTATION_PARAMS', 'Adaptation', 'zero_sum_basis']
PUT_OFF_MAX = 10          # busy states in a row whose work waits; the next one works anyway
UNCHANGED = 1e-9          # an estimate closer than this (relative) to the current one is not applied


class Adaptation:
    """The law with online identification: ``command(t, q, v, x_d, ẋ_d, ẍ_d)`` per state.

    ``update(t, q, v, sigma)`` feeds one state (time t s, q rad, q̇ rad/s) and the σ held
    over the period that ended at it; :meth:`command` finds that σ among its own recent
    ones (:class:`AppliedSigma`, from the state's ``effort``; its previous σ without one)
    and returns the :class:`Command` of :attr:`controller`. :meth:`estimates` is the
    current identification (a flat dict, for diagnostics and logs). With
    ``adaptation.enabled: false`` this is the plain :class:`SynergyController`."""

    def __init__(self, arm: ArmModel, params: dict | None = None, history: int | None = None):
        p = resolve(ADAPTATION_PARAMS, params)
        self.params = dict(params or {})
        self.enabled = p['adaptation.enabled']
        self.arm = arm
        self.controller = SynergyController(arm, params)
        self.m = arm.m                         # synergy count
        groups = p['adaptation.estimate']
        bad = [g for g in groups if g not in GROUPS]
        if bad:
            raise ConfigError(f'adaptation.estimate: unknown group(s) {bad}; allowed: '
                              + ', '.join(GROUPS))
        self.groups = tuple(g for g in GROUPS if g in groups)
        self.every = p['adaptation.sample_every']
        self.refit_s = p['adaptation.refit_s']
        self.startup, self.startup_refit = p['adaptation.startup_s'], p['adaptation.startup_refit_s']
        self.gamma = p['adaptation.prior_Nm'] ** 2
        self.lo, self.hi = p['adaptation.bounds']
        self.period = 1.0 / resolve(SIM_PARAMS, params)['sim.publish_rate_hz']
        if not self.lo < 1.0 < self.hi:
            raise ConfigError(f'adaptation.bounds = {[self.lo, self.hi]}: must be [low < 1, '
                              'high > 1]')
        uniform = p['adaptation.links'] == 'uniform'
        if self.enabled and (np.count_nonzero(arm.K - np.diag(np.diag(arm.K))) or
                             np.count_nonzero(arm.D - np.diag(np.diag(arm.D)))):
            raise ConfigError('adaptation.enabled: identification needs a diagonal '
                              'arm.stiffness and arm.damping (n values)')
        bounds = (self.lo, self.hi)
        self.layout = lay = ParameterLayout(arm, self.groups, uniform, bounds)
        full = ParameterLayout(arm, tuple(g for g in GROUPS if g != 'inertia' or g in
                                          self.groups), uniform, bounds)   # rows: every group
        self.k0, self.D_nom, self.d0, self._N = lay.k0, lay.D_nom, lay.d0, lay.N
        self.slices, self.n_x, self.x0 = lay.slices, lay.n_x, lay.x0
        self._select = Columns(full, self.groups)
        S0 = self.controller.synergy.matrix(arm.jacobian(np.zeros(arm.n))) \
            if not self.controller.synergy.state_dependent else None
        self._centroidal = centroidal_params(arm)
        self.rows = MomentumRows(arm, full, full.regressor_columns(arm),
                                 p['adaptation.window_s'], S0, self.period)
        self.x = self.x0.copy()
        self.ls = ForgettingRegression(self.n_x, p['adaptation.memory_s'], self.gamma, self.x0,
                                       p['adaptation.prior_rel'])
        self.ls_start = ForgettingRegression(self.n_x, p['adaptation.startup_memory_s'],
                                             self.gamma, self.x0)     # the start-up's samples
        self.window = p['adaptation.window_s']
        self.held = HeldOut(p['adaptation.validation_window_s'])
        self.noise = VelocityNoise()
        self._held_s = (p['adaptation.validation_window_s'],
                        p['adaptation.noisy_validation_window_s'])
        self._noise_v = p['adaptation.noise_v_threshold']
        self.gate = EstimateGate(self.x0, self.gamma, p['adaptation.max_step'],
                                 p['adaptation.validation_ratio'], p['adaptation.validation_z'],
                                 p['adaptation.min_excitation'], p['adaptation.validation_s'],
                                 p['adaptation.residual_floor'])
        self.refits = 0
        # evidence() -> bool, if set: False holds every estimate (a state estimator's
        # innovations show the model in force consistent: core/estimation.couple)
        self.evidence = None
        self.gate.count['rejected_consistent'] = 0
        self.history: deque = deque(maxlen=history)   # (t, applied, candidate); None: all
        self._prev = None                      # (t, q, v) of the previous state
        self._count = 0
        self._next_refit = self.startup_refit
        self.applied = AppliedSigma(state_dependent=self.controller.synergy.state_dependent)
        self.gaps = 0                          # state pairs not one period apart: no sample
        self._pending = None                   # an estimate, applied at the next state
        self.yielded = 0                       # states whose work was put off (busy)
        self._put_off = 0                      # ... in a row
        self._open = False                     # a ring of nodes is open (no gap since)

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
        sample); True when the controller's model was just updated. Every state integrates
        its period (cheap); a node state closes a window (:class:`MomentumRows`, the
        sample; its regressors staged over the next states, :meth:`MomentumRows.node`);
        besides that a state does at most one of: a refit (decide on the last candidate,
        solve the next), applying the estimate of the state before (:meth:`take`) — no
        state carries all of a refit's work. A busy state puts the node and refit work off."""
        if not self.enabled:
            return False
        prev, self._prev = self._prev, (t, q.copy(), v.copy())
        early = t < self.startup
        self._count += 1
        apart = prev is None or abs(t - prev[0] - self.period) > 1e-3 * self.period
        self.noise.push(self._prev[2], restart=apart)
        done = []
        if apart or sigma is None:
            if prev is not None:
                self.gaps += 1                 # σ over the period unknown: no window spans it
            done = self.rows.reset()           # ... the node in progress precedes it
            self._open, self.held.acc = False, None
        else:
            self.rows.period(prev, q, sigma)
        if busy and self._put_off < PUT_OFF_MAX:
            self._put_off += 1
            self.yielded += 1
            self._deliver(done)
            return False
        self._put_off = 0
        done += self.rows.advance()                 # a node's work, staged over states
        if not self._open or early or self._count >= self.every:
            self._count = 0
            before = prev if self._open else None
            self._open = True
            done += self.rows.node(t, q, v, before, (t, early), staged=not early)
        self._deliver(done)
        if self._pending is not None:
            x, self._pending = self._pending, None
            return self.take(x)
        if t + 1e-12 >= self._next_refit and not self.rows.working:   # after its window
            self._next_refit = t + (self.startup_refit if early else self.refit_s)
            self._pending = self.estimate(t)
        return False

    def _deliver(self, done: list) -> None:
        """The samples of the nodes finished (:meth:`MomentumRows.advance`)."""
        for (sample, short), (t_node, early_node) in done:
            if sample is not None:
                self._add_sample(sample, short, t_node, early_node)

    def _add_sample(self, sample, short, t, early) -> None:
        """A window's sample: a start-up one as it is (averaged over its T: short windows,
        the inertia from the start's accelerations) into :attr:`ls_start`, whose
        ``startup_memory_s`` forgets it soon (its velocity noise is amplified by 1/T); a
        later one weighted as a full window (the integral over ``window_s``: every sample
        with the same velocity noise) into :attr:`ls`. The sub-windows since the last node
        (``short``: data no fit has seen), joined into disjoint held-out windows of
        ``validation_window_s`` (each node's during the start-up), score the candidate
        (:class:`EstimateGate`)."""
        A, Z, b, T = self._select(sample)
        if not early and T < self.window:
            w = T / self.window
            A, Z, b = w * A, w * Z, w * b
        ZA = (self.ls_start if early else self.ls).add(A, Z, b, t)
        self.gate.gained(ZA)
        held = self.held.add(self._select(short), close=early)
        if held is not None:
            self.gate.observe(*held, self.x)

    @property
    def samples(self) -> int:
        return self.ls.samples + self.ls_start.samples

    # -- refit ---------------------------------------------------------------------
    def solve(self) -> np.ndarray:
        """The MAP estimate from the data so far, clipped to ``adaptation.bounds``."""
        return self.layout.clip(self.ls.solve(self.ls.samples and self.ls._t or 0.0,
                                              self.ls_start))

    def estimate(self, t: float = math.nan) -> np.ndarray | None:
        """Decide on the candidate in validation (:meth:`EstimateGate.decide`: the estimate
        to apply, None, or :data:`~soft_arm_control.core.gate.WAIT` for more evidence);
        once decided, solve the next candidate. A decision is appended to
        :attr:`history` as (t, applied, candidate)."""
        if self.samples == 0:
            return None
        self.held.window = self._held_s[self.noise.sigma() > self._noise_v]
        cand = self.gate.candidate
        x = self.gate.decide(t)
        if x is WAIT:
            return None
        if x is not None and self.evidence is not None and not self.evidence():
            self.gate.count['rejected_consistent'] += 1
            x = None
        if cand is not None:
            self.history.append((t, x is not None, cand))
        x_hat = self.solve()
        valid = bool(np.all(np.isfinite(x_hat)) and np.all(self.values(x_hat)['gain'] > 0.0))
        self.gate.propose(x_hat, self.x if x is None else x, valid, t)
        return x

    def take(self, x: np.ndarray) -> bool:
        """Make ``x`` the estimate in force (:meth:`apply`)."""
        self.gate.applied(self.x, x)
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
        if 'inertia' in self.groups:
            set_link_inertia(self.arm, val['link_scale'], val['inertia_scale'], self._centroidal)
        if rebuild:
            self.controller = SynergyController(self.arm, self.params)
        else:
            self.controller.model_changed()
        self.controller.synergy.set_gain(val['gain'])

    # -- supervisor ----------------------------------------------------------------
    def freeze(self, reason: str = 'supervisor') -> None:
        """Apply no estimate until :meth:`unfreeze` (data are still collected and
        candidates solved, each refused as ``rejected_frozen``)."""
        self.gate.frozen, self.gate.reason = True, str(reason)

    def unfreeze(self) -> None:
        """Apply estimates again; the pending candidate is dropped (validated afresh)."""
        self.gate.frozen, self.gate.reason, self.gate.candidate = False, '', None

    def revert(self) -> None:
        """Back to the nominal model at once; the data and the candidate are dropped (the
        identification starts afresh; a freeze stays as it is)."""
        self._pending, self.gate.candidate = None, None
        self.ls.reset()
        self.ls_start.reset()
        self.take(self.x0.copy())

    def health(self) -> dict:
        """The supervisor's view, O(1): ``frozen``, ``freeze_reason``, ``validation_ratio``
        (held-out residual of the last candidate / the model in force's), ``last_jump``
        (largest change of the last applied estimate, relative), ``excitation`` (of the last
        candidate: information / prior weight in the direction of its change)."""
        return self.gate.health()

    def estimates(self) -> dict[str, float]:
        """Flat summary for diagnostics: mean / min / max of each group relative to
        nominal, the gains, sample, refit and refusal counts."""
        return {'enabled': float(self.enabled), 'samples': float(self.samples),
                'refits': float(self.refits), 'gaps': float(self.gaps),
                'yielded': float(self.yielded), 'frozen': float(self.gate.frozen),
                'noise_v': self.noise.sigma(),
                **{k: float(v) for k, v in self.gate.count.items()},
                **{f'sigma_{k}': float(v) for k, v in self.applied.count.items()},
                **self.layout.summary(self.x)}
