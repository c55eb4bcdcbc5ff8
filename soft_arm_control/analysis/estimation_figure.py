"""The estimator's errors against the truth over a run (estimation.png; docs/estimation.md).

Top: RMS over the joints of q̂ − q (rad) and q̂̇ − q̇ (rad/s); bottom: the estimated tip's
error |h(q̂) − x| beside the tracking error |x_d − x| (mm), x always the true tip.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from soft_arm_control.analysis.figures import _save, plt
from soft_arm_control.core.runlog import RunLog


def estimation_figure(log: RunLog, q_hat: np.ndarray, v_hat: np.ndarray, arm, path: Path,
                      every: int = 10) -> Path:
    """estimation.png of ``log`` with its estimates q̂, q̂̇ (len×n), every ``every``-th
    state for the tip."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = log.t
    a1.semilogy(t, np.sqrt(np.mean((q_hat - log.q) ** 2, axis=1)), lw=0.6, label='q̂ − q (rad)')
    a1.semilogy(t, np.sqrt(np.mean((v_hat - log.v) ** 2, axis=1)), lw=0.6,
                label='q̂̇ − q̇ (rad/s)')
    a1.set_ylabel('RMS over the joints')
    a1.legend(fontsize=8)
    rows = slice(0, len(t), every)
    tips = np.array([arm.tip(q) for q in q_hat[rows]])
    a2.semilogy(t[rows], 1e3 * np.linalg.norm(tips - log.x[rows], axis=1), lw=0.6,
                label='|h(q̂) − x| estimated tip')
    a2.semilogy(t[rows], 1e3 * np.linalg.norm(log.xd[rows] - log.x[rows], axis=1), lw=0.6,
                label='|x_d − x| tracking')
    a2.set_ylabel('mm')
    a2.set_xlabel('t (s)')
    a2.legend(fontsize=8)
    a1.set_title('state estimation (x: the true tip)', fontsize=9)
    return _save(fig, path)
