"""The state estimator's errors from a bag, as the offline runner measures them (no rclpy).

A stack run with the estimator in the loop records ``joint_states/estimated`` (q̂, q̂̇,
the stamp of the state it estimates) and ``joint_states/ground_truth`` (the plant's q,
q̇). :func:`bag_estimation` pairs them by stamp and hands them to the one rule the
offline runner uses (:func:`~soft_arm_control.core.estimation.estimation_errors`: q and q̇
RMS over the run and after 5 s, the RMS of the estimated tip h(q̂) against the true tip).
The true tip is the run's x — the ground truth's (or the plant's own ``tip/ground_truth``),
never a measured or estimated state. metrics.json ``estimation``, with the estimator's
last /diagnostics values (its counters and NIS) as the offline runner adds them.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from soft_arm_sim.io import topics as T

from soft_arm_control.core.estimation import estimation_errors


def bag_estimation(data: dict, stamps: np.ndarray, x: np.ndarray, arm,
                   diagnostics: dict | None = None) -> dict | None:
    """Estimation errors of a bag's columns (:func:`~.bag_read.read_bag`): ``stamps`` (ns)
    and ``x`` (m) the run's states and true tips; ``arm`` the model whose h(q̂) is the
    estimated tip. None without ``joint_states/estimated`` and the ground truth's
    velocities. States without an estimate are left out (counted: ``states_unestimated``).
    The filter's counters: the estimator node's /diagnostics, or the controller's
    ``estimator.*`` when it hosts the filter."""
    est, truth = data.get(T.ESTIMATED), data.get(T.GROUND_TRUTH)
    if not est or not truth or 'velocity' not in truth:
        return None
    e_st, e_first = np.unique(est['stamp_ns'], return_index=True)
    t_st, t_first = np.unique(truth['stamp_ns'], return_index=True)
    common = np.intersect1d(np.intersect1d(e_st, t_st), stamps)
    if not len(common):
        return None
    ei = e_first[np.searchsorted(e_st, common)]
    ti = t_first[np.searchsorted(t_st, common)]
    log = SimpleNamespace(t=common * 1e-9, q=truth['position'][ti], v=truth['velocity'][ti],
                          x=x[np.searchsorted(stamps, common)])
    out = estimation_errors(log, est['position'][ei], est['velocity'][ei], arm)
    out['states_unestimated'] = int(len(stamps) - len(common))
    diag = diagnostics or {}
    own = {k[len('estimator.'):]: v for k, v in diag.get('controller', {}).items()
           if k.startswith('estimator.')}                 # hosted by the controller
    for key, value in {**own, **diag.get('estimator', {})}.items():
        try:
            out.setdefault(key, float(value))
        except (TypeError, ValueError):
            continue
    return out
