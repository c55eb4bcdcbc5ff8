"""The state estimator's parameters (:mod:`.estimator`; documented in docs/parameters.md)."""
from __future__ import annotations

from soft_arm_sim.config.params import Param

from soft_arm_control.core.innovation import INNOVATION_PARAMS
from soft_arm_control.core.scale_filter import SCALE_PARAMS

ESTIMATOR_PARAMS = [
    Param('estimator.enabled', 'auto', 'feed the controller the estimated state: auto (when '
          'the sensing is not exact full state), true, false', choices=('auto', 'true', 'false')),
    Param('estimator.host', 'controller', "where the stack runs the filter: 'controller' (in "
          "the controller's process, before the law: one model, no extra hop) or 'node' (the "
          "estimator node; the controller reads its joint_states/estimated)",
          choices=('controller', 'node')),
    Param('estimator.identify', True, 'run the online identification on the estimated '
          'state, its estimates applied only while the innovations show a model error '
          '(core/innovation.py); false: it is off while the estimator is in the loop'),
    Param('estimator.accel_noise', 0.003, 'process noise: white joint acceleration the model '
          'misses, rad/s²/√Hz (per joint)', lo=0.0, hi=1e4),
    Param('estimator.initial_std_q', 0.01, 'std of the initial joint angles (at rest, '
          'sim.initial_q of the model), rad', lo=1e-9, hi=10.0),
    Param('estimator.initial_std_v', 0.01, 'std of the initial joint velocities, rad/s',
          lo=1e-9, hi=100.0),
    Param('estimator.jacobian_every', 10, 'relinearise F every this many control periods',
          lo=1, hi=100000),
    Param('estimator.history', 50, 'states kept to apply late samples at their stamps',
          lo=1, hi=100000),
] + INNOVATION_PARAMS + SCALE_PARAMS
