"""When the law reads the state estimator, and how well it estimated (no rclpy).

:func:`wants_estimator` is the one rule (the offline runner, the stack's description):
the estimator goes before the law when the plant's sensing is not exact full state, or
when ``estimator.enabled`` says so; :func:`estimator_for` builds it on the controller's
model; :func:`estimation_errors` measures it against the truth (metrics.json
``estimation``). docs/estimation.md.
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.config.params import ConfigError, resolve
from soft_arm_sim.plant.sensing import SENSING_PARAMS

from soft_arm_control.core.estimator import StateEstimator
from soft_arm_control.core.estimator_params import ESTIMATOR_PARAMS


def wants_estimator(params: dict, sensing: dict) -> bool:
    """Whether the controller reads the estimate: ``estimator.enabled`` (a YAML bool is
    taken as 'true' / 'false'), 'auto': the plant's ``sensing`` is not exact full state.
    ConfigError when the sensing gives no q̇ and the estimator is off."""
    value = params.get('estimator.enabled', 'auto')
    value = {True: 'true', False: 'false'}.get(value, value) if isinstance(value, bool) else value
    p = resolve(ESTIMATOR_PARAMS, {**params, 'estimator.enabled': value})
    s = resolve(SENSING_PARAMS, sensing)
    full = s['sensing.suite'] == 'joints' and s['sensing.velocity'] == 'measured'
    exact = full and not (s['sensing.noise_q'] or s['sensing.noise_v'] or s['sensing.delay']
                          or s['sensing.quantum_q'] or any(s['sensing.bias_q']))
    if p['estimator.enabled'] == 'false' and not full:
        raise ConfigError('estimator.enabled = false: the sensing (sensing.suite / '
                          'sensing.velocity) gives no full state; the law needs the estimator')
    return p['estimator.enabled'] == 'true' or (p['estimator.enabled'] == 'auto' and not exact)


def controller_params(params: dict, plant: dict) -> dict:
    """The controller's parameters with the estimator in the loop: the identification as
    configured, off when ``estimator.identify`` is false (default true: the
    identification runs on the estimate, its estimates applied only on the innovations'
    evidence, :func:`couple`). ``plant``: the plant's parameters."""
    sensing = {k: v for k, v in plant.items() if k.startswith('sensing.')}
    if wants_estimator(params, sensing) and not resolve(
            [s for s in ESTIMATOR_PARAMS if s.key == 'estimator.identify'],
            {k: v for k, v in params.items() if k == 'estimator.identify'})['estimator.identify']:
        return {**params, 'adaptation.enabled': False}
    return params


def estimator_for(arm, params: dict, plant: dict) -> 'StateEstimator | None':
    """The estimator the offline runner puts before the law (None: the law reads the
    sensors): on the controller's ``arm`` and ``params``, the plant's ``sensing.*`` as its
    datasheet (``plant``: the plant's parameters)."""
    sensing = {k: v for k, v in plant.items() if k.startswith('sensing.')}
    return StateEstimator(arm, params, sensing) if wants_estimator(params, sensing) else None


def couple(est: 'StateEstimator | None', law) -> None:
    """Let the identification ``law`` (:class:`~soft_arm_control.core.adaptation.Adaptation`)
    apply an estimate only while ``est``'s innovations show a model error
    (:meth:`StateEstimator.consistent` false): on a consistent model the estimate follows
    the model the identification fits, and a candidate can only fit the noise
    (docs/estimation.md); and let the law follow the scales ``est`` applies to the shared
    model (:mod:`.scale_filter`). No estimator: nothing changes."""
    if est is not None and getattr(law, 'enabled', False):
        law.evidence = lambda: not est.consistent()
    if est is not None and est.scales is not None:      # the law follows the scales
        est.scales.on_change = law.controller.model_changed


def estimation_errors(log, q_hat: np.ndarray, v_hat: np.ndarray, arm, after_s: float = 5.0
                      ) -> dict:
    """RMS of q̂ − q (rad) and q̂̇ − q̇ (rad/s) against the logged truth, over the whole
    run and from ``after_s`` on, and of the estimated tip h(q̂) − x (m) from then on."""
    late = log.t >= after_s
    out = {}
    for name, e in (('q', q_hat - log.q), ('v', v_hat - log.v)):
        out[f'{name}_rms'] = float(np.sqrt(np.mean(e ** 2)))
        out[f'{name}_rms_after_{after_s:g}s'] = float(np.sqrt(np.mean(e[late] ** 2))) \
            if late.any() else None
    if late.any():
        tips = np.array([arm.tip(q) for q in q_hat[late][::10]])
        err = np.linalg.norm(tips - log.x[late][::10], axis=1)
        out[f'tip_rms_after_{after_s:g}s_m'] = float(np.sqrt(np.mean(err ** 2)))
    return out
