"""Figures of a run in the paper's style (matplotlib, Agg backend; no rclpy).

Every plot takes :class:`~soft_arm_control.core.runlog.RunLog` objects only, so an offline run
and a recorded bag (rebuilt by :mod:`soft_arm_control.analysis.analyze`) are drawn by the same code.

* :func:`snapshots_figure` — Fig. 5/7: the arm at ~12 instants, each link coloured by the
  magnitude of its joint torque |τ| (N·m), the target path (dashed) and the tip path;
  planar arms in 2-D equal-aspect axes, spatial arms in a 3-D view.
* :func:`time_series_figure` — Fig. 6: σ(t), q(t) and x(t) against x_d(t).
* :func:`error_figure` — |e(t)| (log scale) with the ideal error of (26) from the run's
  own e(0), ė(0), the 1 cm line, shading where the target is not reachable (beyond
  R − w, :mod:`soft_arm_control.core.metrics`) and the steady error band (median to max
  over the steady window).
* :func:`comparison_figure` — error curves of several runs overlaid, labelled by name.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from soft_arm_sim.arm.arm_model import ArmModel  # noqa: E402

from soft_arm_control.core.metrics import (  # noqa: E402
    CONVERGENCE_TOL_M, error_norms, ideal_error, reachable_mask, target_jumps, tracking_metrics)
from soft_arm_control.core.runlog import RunLog  # noqa: E402

MAX_PLOT_POINTS = 6000      # time series are decimated to at most this many samples
TORQUE_CMAP = 'viridis'
FORCE_FAMILIES = ('identity', 'jacobian')   # σ is a tip force (N); else a peak torque (N·m)


def sigma_unit(params: dict) -> str:
    """Unit of σ for the run's synergy family: N (Jacobian families) or N·m."""
    return 'N' if params.get('synergy.family', 'jacobian') in FORCE_FAMILIES else 'N·m'


def ideal_run_error(log: RunLog, arm: ArmModel | None = None) -> np.ndarray:
    """e(t) of eq. (26) from the run's own e(0) = x_d(0) − x(0) and
    ė(0) = ẋ_d(0) − J(q(0)) q̇(0), restarted at target steps — the same inputs as
    :meth:`RunLog.metrics`; len×m, m."""
    k = log.metric_inputs(arm)
    return ideal_error(log.t, log.xd[0] - log.x[0], k['edot0'], k['Kp'], k['Kd'],
                       target_jumps(log.t, log.xd, log.vd))


def _stride(n: int) -> int:
    return max(1, int(np.ceil(n / MAX_PLOT_POINTS)))


def _joint_torque_per_link(arm: ArmModel, tau: np.ndarray) -> np.ndarray:
    """|τ| per link (N·m): the joint torque of a planar link, the norm of a spatial
    segment's two joint torques."""
    per = np.abs(tau) if arm.type == 'planar' else np.hypot(tau[0::2], tau[1::2])
    return per[:arm.n_links]


def snapshot_indices(log: RunLog, count: int = 12) -> np.ndarray:
    """Sample indices of ``count`` instants spread over the run (first and last included)."""
    return np.unique(np.linspace(0, len(log) - 1, min(count, len(log))).round().astype(int))


def snapshots_figure(log: RunLog, path: Path, count: int = 12, title: str | None = None,
                     arm: ArmModel | None = None) -> Path:
    """Fig. 5/7 style: arm snapshots coloured by |τ| per joint, target and tip paths."""
    arm = arm or log.arm()
    idx = snapshot_indices(log, count)
    pts = [arm.points(log.q[i]) for i in idx]
    mags = np.array([_joint_torque_per_link(arm, log.tau[i]) for i in idx])
    vmax = float(mags.max()) if mags.size and mags.max() > 0 else 1.0
    norm = plt.Normalize(0.0, vmax)
    s = _stride(len(log))
    spatial = arm.type != 'planar'
    fig = plt.figure(figsize=(7.5, 6.0))
    if spatial:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection
        ax = fig.add_subplot(projection='3d')
        for p, mag in zip(pts, mags):
            segs = np.stack([p[:-1], p[1:]], axis=1)
            ax.add_collection3d(Line3DCollection(segs, cmap=TORQUE_CMAP, norm=norm,
                                                 array=mag, linewidths=2.5))
        ax.plot(*log.xd[::s].T, 'k--', lw=1.0, label='target $x_d$')
        ax.plot(*log.x[::s].T, color='tab:red', lw=0.8, label='tip $x$')
        ax.scatter(*log.x[idx].T, color='tab:red', s=8)
        allp = np.vstack(pts + [log.xd, log.x])
        c, r = (allp.max(0) + allp.min(0)) / 2, (allp.max(0) - allp.min(0)).max() / 2 + 0.05
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_zlabel('z (m)')
    else:
        ax = fig.add_subplot()
        for p, mag in zip(pts, mags):
            segs = np.stack([p[:-1, :2], p[1:, :2]], axis=1)
            ax.add_collection(LineCollection(segs, cmap=TORQUE_CMAP, norm=norm, array=mag,
                                             linewidths=2.5))
        ax.plot(*log.xd[::s].T, 'k--', lw=1.0, label='target $x_d$')
        ax.plot(*log.x[::s].T, color='tab:red', lw=0.8, label='tip $x$')
        ax.plot(*log.x[idx].T, 'o', color='tab:red', ms=3)
        th = np.linspace(0, np.pi, 200)
        ax.plot(arm.length * np.cos(th), arm.length * np.sin(th), ':', color='0.6', lw=0.8,
                label=f'reach {arm.length:g} m')
        ax.plot(0, 0, 'ks', ms=5)
        ax.set_aspect('equal')
        ax.autoscale_view()
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.grid(alpha=0.3)
    sm = plt.cm.ScalarMappable(norm=norm, cmap=TORQUE_CMAP)
    fig.colorbar(sm, ax=ax, shrink=0.8, label='|τ| (N·m)')
    ax.legend(loc='best', fontsize=8)
    step = (log.t[idx[-1]] - log.t[idx[0]]) / max(len(idx) - 1, 1)
    ax.set_title(title or f'{_name(log)}: arm at {len(idx)} instants, t = {log.t[idx[0]]:.3g}'
                 f' … {log.t[idx[-1]]:.3g} s, every {step:.3g} s', fontsize=9)
    return _save(fig, path)


def time_series_figure(log: RunLog, path: Path, title: str | None = None) -> Path:
    """Fig. 6 style: σ(t) per synergy input, q(t) of every joint, x and x_d per component."""
    s = _stride(len(log))
    t = log.t[::s]
    fig, axs = plt.subplots(3, 1, figsize=(9.5, 9), sharex=True)
    for j in range(log.sigma.shape[1]):
        axs[0].plot(t, log.sigma[::s, j], lw=0.9, label=f'σ$_{j + 1}$')
    axs[0].set_ylabel(f'σ ({sigma_unit(log.params)})')
    axs[0].legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axs[1].plot(t, log.q[::s], lw=0.6)
    axs[1].set_ylabel('q (rad), all joints')
    colours = plt.rcParams['axes.prop_cycle'].by_key()['color']
    for j, name in enumerate('xyz'[:log.x.shape[1]]):
        c = colours[j % len(colours)]
        axs[2].plot(t, log.x[::s, j], color=c, lw=1.0, label=f'${name}$ tip')
        axs[2].plot(t, log.xd[::s, j], '--', color=c, lw=1.0, label=f'${name}_d$ target')
    axs[2].set_ylabel('position (m)')
    axs[2].set_xlabel('t (s)')
    axs[2].legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8)
    for ax in axs:
        ax.grid(alpha=0.3)
    axs[0].set_title(title or f'{_name(log)}: synergy input, joints, tip vs target', fontsize=9)
    return _save(fig, path)


def _shade_unreachable(ax, log: RunLog, inputs: dict) -> None:
    out = ~reachable_mask(log.t, log.xd, inputs['reachable_m'], inputs['reach_margin_s'])
    if out.any():
        ax.fill_between(log.t, 0, 1, where=out, transform=ax.get_xaxis_transform(),
                        color='tab:orange', alpha=0.15, lw=0,
                        label=f'target not reachable (> {inputs["reachable_m"]:.3g} m)')


def _steady_band(ax, log: RunLog, inputs: dict) -> None:
    """The steady error band: median to max of |e| over the steady window, drawn from the
    window's first to its last sample, with its figures in the legend."""
    met = tracking_metrics(log.t, log.x, log.xd, **inputs)
    if met['steady_error_median_m'] is None:
        return
    t0 = log.t[0] + met['steady_start_s']
    med, p95, top = (met[f'steady_error_{k}_m'] for k in ('median', 'p95', 'max'))
    ax.fill_between([t0, log.t[-1]], med, top, color='tab:green', alpha=0.25, lw=0,
                    label=f'steady (t ≥ {met["steady_start_s"]:.3g} s, reachable): median '
                          f'{1e3 * med:.3g}, p95 {1e3 * p95:.3g}, max {1e3 * top:.3g} mm')
    ax.hlines(med, t0, log.t[-1], color='tab:green', lw=1.0)


def error_figure(log: RunLog, path: Path, title: str | None = None,
                 arm: ArmModel | None = None) -> Path:
    """|e(t)| on a log scale against the ideal error of (26), the 1 cm line, shading where
    the target is not reachable, and the steady error band."""
    arm = arm or log.arm()
    inputs = log.metric_inputs(arm)
    s = _stride(len(log))
    err = error_norms(log.x, log.xd)
    ideal = np.linalg.norm(ideal_run_error(log, arm), axis=1)
    floor = 1e-6
    fig, ax = plt.subplots(figsize=(8, 4.5))
    _shade_unreachable(ax, log, inputs)
    ax.semilogy(log.t[::s], np.maximum(err[::s], floor), lw=1.0, label='|e| run')
    ax.semilogy(log.t[::s], np.maximum(ideal[::s], floor), 'k--', lw=1.0,
                label='|e| ideal, eq. (26)')
    _steady_band(ax, log, inputs)
    ax.axhline(CONVERGENCE_TOL_M, color='tab:red', lw=0.8, ls=':', label='1 cm')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('tracking error |x_d − x| (m)')
    ax.set_ylim(bottom=max(floor, 0.3 * min(err.min(), CONVERGENCE_TOL_M)))   # ideal may dip below
    ax.grid(alpha=0.3, which='both')
    ax.legend(loc='upper right', fontsize=8)
    ax.set_title(title or f'{_name(log)}: tracking error', fontsize=9)
    return _save(fig, path)


def comparison_figure(logs: dict[str, RunLog], path: Path, title: str = 'tracking error') -> Path:
    """Error curves |e(t)| of several runs overlaid (log scale), labelled by run name."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    reach = None
    for name, log in logs.items():
        s = _stride(len(log))
        err = np.maximum(error_norms(log.x, log.xd), 1e-6)
        ax.semilogy(log.t[::s], err[::s], lw=1.0, label=name)
        reach = reach or log.arm().length
    ax.axhline(CONVERGENCE_TOL_M, color='tab:red', lw=0.8, ls=':', label='1 cm')
    ax.set_xlabel('t (s)')
    ax.set_ylabel('tracking error |x_d − x| (m)')
    ax.grid(alpha=0.3, which='both')
    ax.legend(loc='upper right', fontsize=8)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def loop_figure(log: RunLog, path: Path, title: str = 'state → σ latency') -> Path:
    """The loop's timing from a bag: the state → σ latency at the recorder (ms; the σ
    log time minus the state's) over time and as a histogram, against the control period
    (a σ later than that missed its state). Needs ``log.loop_latency_ms`` (per state)."""
    lat = np.asarray(log.loop_latency_ms)
    ok = np.isfinite(lat)
    period_ms = 1e3 * float(np.median(np.diff(log.t))) if len(log) > 1 else 1.0
    in_time = float(np.mean(lat[ok] < period_ms)) if ok.any() else float('nan')
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.6), gridspec_kw={'width_ratios': [2, 1]})
    a1.plot(log.t[ok], lat[ok], ',', color='tab:blue', alpha=0.5)   # every state: no aliasing
    for ax in (a1, a2):
        (ax.axhline if ax is a1 else ax.axvline)(period_ms, color='tab:red', lw=0.8, ls=':',
                                                 label=f'period {period_ms:g} ms')
    a1.set_yscale('log')
    a1.set_xlabel('t (s)')
    a1.set_ylabel('state → σ (ms)')
    a1.grid(alpha=0.3, which='both')
    a1.legend(loc='upper right', fontsize=8)
    lo, hi = max(float(np.min(lat[ok])), 1e-3), max(float(np.max(lat[ok])), 1e-3)
    if hi < 1.05 * lo:                                   # one latency (a synthetic bag)
        lo, hi = lo / 1.5, hi * 1.5
    a2.hist(lat[ok], bins=np.logspace(np.log10(lo), np.log10(hi), 60), color='tab:blue')
    a2.set_xscale('log')
    a2.set_yscale('log')
    a2.set_xlabel('state → σ (ms)')
    a2.set_ylabel('states')
    a2.set_title(f'σ within one period of its state: {100 * in_time:.1f} %', fontsize=9)
    a1.set_title(title, fontsize=9)
    return _save(fig, path)


def all_figures(log: RunLog, out: Path, prefix: str = '') -> list[Path]:
    """Every single-run figure into ``out`` (snapshots.png, time_series.png, error.png)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    arm = log.arm()
    return [snapshots_figure(log, out / f'{prefix}snapshots.png', arm=arm),
            time_series_figure(log, out / f'{prefix}time_series.png'),
            error_figure(log, out / f'{prefix}error.png', arm=arm)]


def _name(log: RunLog) -> str:
    name = log.params.get('experiment.name') or 'run'
    return f'{Path(str(name)).stem} ({log.params.get("synergy.family", "jacobian")})'


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
