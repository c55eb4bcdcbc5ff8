"""The parameters of the online identification (:mod:`~soft_arm_control.core.adaptation`):
the schedule, the estimator and the gate (:mod:`~soft_arm_control.core.gate`); units in
each doc, design in docs/robustness.md."""
from __future__ import annotations

from soft_arm_sim.config.params import Param

from soft_arm_control.core.gate import GATE_PARAMS
from soft_arm_control.core.identified_params import DEFAULT_GROUPS, GROUPS

ADAPTATION_PARAMS = [
    Param('adaptation.enabled', True, 'identify K, D, link inertia and synergy gains online '
          'and feed them to the law; false: the paper\'s law on the nominal model'),
    Param('adaptation.estimate', list(DEFAULT_GROUPS), 'parameter groups identified: any of '
          + ', '.join(GROUPS) + ' (inertia: each link\'s inertia about its centre of mass '
          'scaled on its own, core/link_inertia.py)'),
    Param('adaptation.links', 'per_link', 'link inertia: one density scale per link or one '
          'for the whole arm', choices=('per_link', 'uniform')),
    Param('adaptation.startup_s', 0.005, 'start-up: for this long a node (sample) every '
          'control period and a refit every startup_refit_s, s', lo=0.0),
    Param('adaptation.startup_refit_s', 0.002, 'refit period during the start-up (and the '
          'first refit), s', lo=1e-4),
    Param('adaptation.sample_every', 10, 'after the start-up: a node (window boundary, one '
          'regression sample) every this many control periods', lo=1, hi=10000),
    Param('adaptation.window_s', 0.5, 'longest window of eq. (1) integrated into one '
          'sample, s', lo=1e-3, hi=100.0),
    Param('adaptation.refit_s', 0.05, 'after the start-up: refit (and controller update) '
          'period, s', lo=1e-3),
    Param('adaptation.noise_v_threshold', 1e-4, 'measured velocity noise (from the data, '
          'core/noise_meter.py) above which held-out windows are noisy_validation_window_s '
          'long, rad/s', lo=0.0, hi=100.0),
    Param('adaptation.noisy_validation_window_s', 0.5, 'length of each held-out window when '
          'the measured velocities are noisy (their momentum noise over 10 ms hides any '
          'model error), s', lo=1e-4, hi=100.0),
    Param('adaptation.memory_s', 60.0, 'forgetting time constant of the data, s', lo=0.1),
    Param('adaptation.startup_memory_s', 1.0, 'forgetting time constant of the start-up\'s '
          'short-window samples, s', lo=1e-3),
    Param('adaptation.prior_Nm', 2e-4, 'weight of the prior (the nominal model): moving one '
          'parameter by 100 % costs as much as this window-averaged torque residual in one '
          'joint of one sample, N·m', lo=0.0, hi=1e3),
    Param('adaptation.prior_rel', 0.1, 'a priori spread of the nominal model (relative): '
          'the prior also weighs the data\'s own noise (mean squared residual) over its '
          'square', lo=1e-6, hi=1e6),
    Param('adaptation.bounds', [0.2, 5.0], 'allowed range of every estimate relative to '
          'nominal [low, high]', length=2, lo=1e-3, hi=1e3),
] + GATE_PARAMS
