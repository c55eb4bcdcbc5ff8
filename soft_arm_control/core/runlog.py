"""A run as arrays — what the offline runner logs and what the bag analysis rebuilds.

Both producers fill the same :class:`RunLog`; metrics and figures take only a RunLog,
so an offline run and a recorded bag are measured by the same code.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel, plant_params
from soft_arm_sim.config.params import resolve

from soft_arm_control.core.controller import CONTROL_PARAMS, gain_matrix, reach_limits
from soft_arm_control.core.metrics import METRICS_PARAMS, finite_or_none, tracking_metrics

ARRAYS = ('t', 'q', 'v', 'x', 'xd', 'vd', 'sigma', 'tau', 'cond', 'clamped')


@dataclass
class RunLog:
    """Samples at the control instants. t (s); q (rad), v (rad/s): len×n; x tip, xd
    target (unclamped), vd target velocity: len×m (m, m/s); sigma: len×k; tau: len×n
    (N·m); cond of J B⁻¹ S; clamped flag. ``params``: the merged parameters of the run;
    ``diverged`` with its ``message``; ``failure``: why else the run failed (a recorded
    run that stopped early), '' if it did not."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    x: np.ndarray
    xd: np.ndarray
    vd: np.ndarray
    sigma: np.ndarray
    tau: np.ndarray
    cond: np.ndarray
    clamped: np.ndarray
    params: dict = field(default_factory=dict)
    diverged: bool = False
    message: str = ''
    failure: str = ''

    def __len__(self) -> int:
        return len(self.t)

    def arm(self) -> ArmModel:
        """The plant's model (the tip is where the simulated arm's kinematics put it)."""
        return ArmModel(plant_params(self.params))

    def settings(self, specs) -> dict:
        """The run's values of ``specs`` (defaults where the run's parameters lack them;
        keys the specs do not know, e.g. of an older version, are left out)."""
        known = {s.key for s in specs}
        return resolve(specs, {k: v for k, v in self.params.items() if k in known})

    def metric_inputs(self, arm: ArmModel | None = None) -> dict:
        """Keyword arguments of :func:`tracking_metrics` for this run (after t, x, x_d)."""
        arm = arm or self.arm()
        c, w = self.settings(CONTROL_PARAMS), self.settings(METRICS_PARAMS)
        R, blend = reach_limits(c, arm.length)
        return {'edot0': self.vd[0] - arm.jacobian(self.q[0]) @ self.v[0],
                'Kp': gain_matrix(c['gains.kp'], arm.m, 'gains.kp'),
                'Kd': gain_matrix(c['gains.kd'], arm.m, 'gains.kd'),
                'reach_m': arm.length, 'vd': self.vd, 'reachable_m': R - blend,
                'ideal_tol_m': w['metrics.ideal_tol_m'],
                'steady_start_s': w['metrics.steady_start_s'],
                'reach_margin_s': w['metrics.reach_margin_s']}

    def metrics(self, arm: ArmModel | None = None) -> dict:
        """Tracking metrics (see :func:`tracking_metrics`) plus loop facts of the run."""
        out = tracking_metrics(self.t, self.x, self.xd, **self.metric_inputs(arm))
        dt = np.diff(self.t)
        out.update({
            'control_rate_hz': float(1.0 / np.median(dt)) if len(dt) else None,
            'diverged': bool(self.diverged),
            'failure': f'diverged: {self.message}' if self.diverged else self.failure or None,
            'synergy': self.params.get('synergy.family', 'jacobian'),
            'max_abs_sigma': float(np.max(np.abs(self.sigma))),
            'max_abs_tau_Nm': float(max(self.tau.max(), -self.tau.min())),   # no |τ| copy
            'clamped_fraction': float(np.mean(self.clamped)),
            'median_cond_JBinvS': finite_or_none(float(np.median(self.cond))),
        })
        if self.message:
            out['message'] = self.message
        return out

    def save(self, path) -> None:
        np.savez_compressed(path, **{k: getattr(self, k) for k in ARRAYS},
                            params=json.dumps(self.params), diverged=self.diverged,
                            message=self.message)

    @classmethod
    def load(cls, path) -> 'RunLog':
        z = np.load(path, allow_pickle=False)
        return cls(**{k: z[k] for k in ARRAYS}, params=json.loads(str(z['params'])),
                   diverged=bool(z['diverged']), message=str(z['message']))
