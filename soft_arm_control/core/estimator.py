"""State estimator: an extended Kalman filter on the PRB model eq. (1) (no rclpy).

The controller's law (22)/(28) needs q and q̇; a real arm measures them with noise, or not
at all (a tip tracker and IMUs, :mod:`soft_arm_sim.plant.sparse_sensing`). This filter
fuses every sensor sample with the model and the σ the plant held:

* **prediction** over each control period with the plant's own step map (the
  :class:`~soft_arm_sim.plant.integrator.Plant` integrator, ``sim.integrator``) on the
  controller's :class:`~soft_arm_sim.arm.arm_model.ArmModel` (the one object the
  identification updates: one model, seen at once), under τ = S σ held over the period —
  the ``effort`` of the state that ends it (:mod:`.applied_sigma`);
* **covariance** P ← F P Fᵀ + Q, F = R(hA) the step map's stability function (ROS2,
  L-stable) at A = ∂(q̇, q̈)/∂(q, q̇) of eq. (1) (Pinocchio's ABA derivatives minus
  B⁻¹K, B⁻¹D), refreshed every ``estimator.jacobian_every`` periods; Q the white joint
  acceleration the model misses (``estimator.accel_noise``, rad s⁻²/√Hz);
* **update** with every sample stamped at the state (:mod:`.observation`), stacked.
  Samples stamped later wait for their state; samples stamped earlier (a late tip) are
  put at their own state, and the filter re-runs from there (the last
  ``estimator.history`` states are kept); older ones are dropped and counted;
* **innovations**: the NIS of each update into :class:`~.innovation.InnovationMonitor` —
  :meth:`StateEstimator.consistent` (the identification's evidence of a model error,
  :func:`~soft_arm_control.core.estimation.couple`) and, optionally, Q's factor.

The algebra (P predicted and updated in place, one factorisation per update) is
:class:`~.kalman.Covariance`.

Why an EKF, not a UKF or an observer: docs/estimation.md (one linearisation per period
costs less than 4n + 1 sigma points, each a plant step, and gives the covariance).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from soft_arm_sim.config.params import ConfigError, resolve
from soft_arm_sim.plant.integrator import SIM_PARAMS, Divergence, Plant
from soft_arm_sim.plant.sensing import SENSING_PARAMS
from soft_arm_sim.plant.sim_loop import substeps_of

from soft_arm_control.core.kalman import Covariance, white_acceleration
from soft_arm_control.core.estimator_params import ESTIMATOR_PARAMS
from soft_arm_control.core.innovation import InnovationMonitor
from soft_arm_control.core.observation import Observations
from soft_arm_control.core.scale_filter import ScaleFilter
from soft_arm_control.core.step_map import SharedModel, periods_apart, transition


class StateEstimator:
    """See the module docstring. ``arm``: the controller's model; ``params``: the
    estimator's and ``sim.*`` parameters; ``sensing``: the sensors' datasheet
    (``sensing.*``); ``x0``: the initial estimate (2n), default the rest pose
    ``sim.initial_q``."""

    def __init__(self, arm, params: dict, sensing: dict, x0: np.ndarray | None = None):
        p = resolve(ESTIMATOR_PARAMS, {k: v for k, v in params.items()
                                       if k != 'estimator.enabled'})
        sim = resolve(SIM_PARAMS, params)
        self.arm, self.n = arm, arm.n
        self.view = SharedModel(arm)
        self.plant = Plant(self.view, params)                  # the step map, own data
        period = 1.0 / sim['sim.publish_rate_hz']
        self.period_ns, self.substeps = period * 1e9, substeps_of(period, sim['sim.step_s'])
        self.h = self.plant.h
        sheet = resolve(SENSING_PARAMS, sensing)
        if sheet['sensing.tip_latency'] >= p['estimator.history']:
            raise ConfigError(f'estimator.history = {p["estimator.history"]} states: must '
                              f'exceed sensing.tip_latency = {sheet["sensing.tip_latency"]} '
                              '(a late tip sample is applied at its state, kept that long)')
        self.obs = Observations(arm, self.view.model, self.view.data, sheet)
        self.qa2 = p['estimator.accel_noise'] ** 2
        self.every = p['estimator.jacobian_every']
        n = self.n
        self.x = np.concatenate([self.plant.q0, np.zeros(n)]) if x0 is None else \
            np.asarray(x0, dtype=float).copy()
        self.P0 = np.diag(np.r_[np.full(n, p['estimator.initial_std_q'] ** 2),
                                np.full(n, p['estimator.initial_std_v'] ** 2)])
        self.cov = Covariance(self.P0)                        # P, updated in place
        self.Q = white_acceleration(self.n, self.qa2, period)
        self.monitor = InnovationMonitor(p, period)          # NIS → Q's factor, consistency
        self._nis = (0.0, 0)                                  # of the last update
        self.scales = ScaleFilter(arm, p, period, n) if p['estimator.scale_identify'] else None
        self.F: np.ndarray | None = None
        self._kd = None                                       # (K, D) the Plant was built on
        self.stamp: int | None = None                         # of the current estimate
        # [stamp, x⁻, P⁻, τ, readings, F, j, Q's factor]: each state's prior and samples
        self.history: deque = deque(maxlen=p['estimator.history'])
        self.pending: dict[int, list] = {}                    # samples of states to come
        self.late: list = []                                  # samples of states gone by
        self.count = {'states': 0, 'readings': 0, 'late': 0, 'dropped_old': 0,
                      'replayed_states': 0}
        self.nis: dict[str, list] = {}                        # kind → [Σ ν²/s, count, dim]
        self.steps = 0

    # -- inputs ----------------------------------------------------------------------
    def add(self, reading) -> None:
        """One sensor sample (:class:`~soft_arm_sim.plant.sparse_sensing.Reading`), in any
        order: applied at the :meth:`step` of its stamp, or, if that state is past, at the
        next step by re-running the filter from it."""
        self.count['readings'] += 1
        if self.stamp is None or reading.stamp > self.stamp:
            self.pending.setdefault(reading.stamp, []).append(reading)
        else:
            self.late.append(reading)

    def step(self, stamp: int, effort: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The estimate at state ``stamp`` (ns): late samples applied, the period(s) since
        the last state predicted under ``effort`` (τ held, N·m; None: zero), the samples
        stamped ``stamp`` applied. Returns (q̂ rad, q̂̇ rad/s), copies."""
        tau = np.zeros(self.n) if effort is None else np.asarray(effort, dtype=float)
        if self.stamp is not None and stamp < self.stamp:
            self._restart()
        if self.late:
            self._replay()
        if self.stamp is None:
            x = self.x
        else:
            periods = periods_apart(stamp, self.stamp, self.period_ns)
            self.F = self._jacobian(self.steps, self.x, tau, self.F)
            x = self._predict(self.x, tau, periods, self.F, self.monitor.scale)
            self.steps += 1
            if self.scales is not None:
                self.scales.predicted(self.F, periods)
        readings = self.pending.pop(stamp, [])
        for s in [s for s in self.pending if s < stamp]:      # between states: never due
            self.count['dropped_old'] += len(self.pending.pop(s))
        self.history.append([stamp, x, self.cov.copy(), tau, readings, self.F, self.steps,
                             self.monitor.scale])
        self.x = self._update(x, readings)
        self.monitor.add(*self._nis)
        if self.scales is not None:                           # the K and inertia scales
            self.x = self.scales.after(self._H if readings else None, self.cov, self.x,
                                       self.model_changed)
        self.stamp = stamp
        self.count['states'] += 1
        return self.x[:self.n].copy(), self.x[self.n:].copy()

    # -- the filter ------------------------------------------------------------------
    def _jacobian(self, j: int, x, tau, F):
        """F for the j-th prediction (from the posterior x under τ): relinearised every
        ``jacobian_every`` predictions, else ``F`` kept — a function of (j, x) only, so a
        re-run after a late sample repeats it exactly."""
        return self._transition(x, tau) if F is None or j % self.every == 0 else F

    @property
    def P(self) -> np.ndarray:
        """The covariance of the current estimate (2n × 2n; the filter's own array)."""
        return self.cov.P

    def _predict(self, x, tau, periods: int, F, q_scale: float = 1.0) -> np.ndarray:
        """The prior state after ``periods`` periods under τ from ``x``; P predicted in
        place."""
        x = self._map(x, tau, periods)
        self.cov.predict(F, self.Q, q_scale, periods)         # q_scale: covariance matching
        return x

    def _map(self, x, tau, periods: int) -> np.ndarray:
        """The plant's step map over ``periods`` periods under τ from ``x``."""
        if self._kd is None or self._kd[0] is not self.arm.K or self._kd[1] is not self.arm.D:
            self.plant.model_changed()                        # the identification moved K, D
            self._kd = (self.arm.K, self.arm.D)
        plant = self.plant
        plant.reset(x[:self.n], x[self.n:])
        for _ in range(periods * self.substeps):
            plant.step(tau)
        return np.concatenate([plant.q, plant.v])

    def _transition(self, x, tau) -> np.ndarray:
        """F over one control period at the posterior ``x`` under τ (:func:`.step_map.transition`)."""
        return transition(self.view, self.plant.method, self.h, self.substeps, x, tau,
                          self.scales)

    def _update(self, x, readings) -> np.ndarray:
        """The posterior from the prior ``x`` and the state's samples (P in place)."""
        self._nis = (0.0, 0)
        if not readings:
            return x
        nu, H, r, kinds = self.obs.stack(readings, x)
        x, Sinv_nu = self.cov.update(x, nu, H, r)
        self._H = H
        total, at = float(nu @ Sinv_nu), 0
        for kind, d in kinds:                                  # normalised innovation, per kind
            s = self.nis.setdefault(kind, [0.0, 0, d])
            s[0] += total if d == nu.size else float(nu[at:at + d] @ Sinv_nu[at:at + d])
            s[1] += 1                                          # (block of νᵀS⁻¹ν)
            at += d
        self._nis = (total, nu.size)
        if not math.isfinite(float(x @ x)):                    # (a NaN, an inf or |x| > 1e154)
            raise Divergence('estimator: non-finite estimate')
        return x

    def _replay(self) -> None:
        """Put the late samples at their states and re-run the filter from the oldest."""
        stamps = {e[0]: i for i, e in enumerate(self.history)}
        first = None
        for r in self.late:
            i = stamps.get(r.stamp)
            if i is None:
                self.count['dropped_old'] += 1
                continue
            self.history[i][4].append(r)
            self.count['late'] += 1
            first = i if first is None else min(first, i)
        self.late = []
        if first is None:
            return
        self.cov.set(self.history[first][2])
        x = self._update(self.history[first][1], self.history[first][4])
        entries = list(self.history)
        F = entries[first][5]
        for before, e in zip(entries[first:], entries[first + 1:]):
            periods = periods_apart(e[0], before[0], self.period_ns)
            F = e[5] = self._jacobian(e[6] - 1, x, e[3], F)
            e[1] = self._predict(x, e[3], periods, F, e[7])
            e[2] = self.cov.copy()
            x = self._update(e[1], e[4])
            self.count['replayed_states'] += 1
        self.x, self.F = x, F

    def _restart(self) -> None:
        """The state stamps went back (a restarted simulator): start again at rest."""
        self.history.clear()
        self.pending.clear()
        self.late = []
        self.stamp = None
        self.x = np.concatenate([self.plant.q0, np.zeros(self.n)])
        self.cov.set(self.P0)
        self.monitor.reset()
        if self.scales is not None:
            self.scales.restart()

    # -- outputs ---------------------------------------------------------------------
    def values(self) -> dict:
        """Statistics for /diagnostics: counters, RMS std of q̂ (rad) and q̂̇ (rad/s), the
        mean normalised innovation squared per sample kind and its dimension (a consistent
        filter: mean ≈ dimension)."""
        n, d = self.n, np.diag(self.P)
        vals = dict(self.count)
        vals['std_q_rad'] = float(np.sqrt(np.mean(d[:n])))
        vals['std_v_rad_s'] = float(np.sqrt(np.mean(d[n:])))
        for kind, (s, c, dim) in self.nis.items():
            vals[f'nis_{kind}'] = s / max(c, 1)
            vals[f'nis_{kind}_dim'] = dim
        vals.update(self.monitor.values())
        if self.scales is not None:
            vals.update(self.scales.values())
        return vals

    def consistent(self) -> bool:
        """Whether the innovations show the model consistent with the sensors
        (:meth:`InnovationMonitor.consistent`): the identification's evidence."""
        return self.monitor.consistent()

    def model_changed(self) -> None:
        """The shared ``arm`` changed (``ArmModel.set_dynamics``, link inertias in
        place): the step map re-reads K, D and F is relinearised at the next state. (A
        change of K, D by ``set_dynamics`` is also found by itself: it replaces the
        arrays.)"""
        self.plant.model_changed()
        self._kd = (self.arm.K, self.arm.D)
        self.F = None
