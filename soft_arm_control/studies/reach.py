"""Reachability study (the paper's Fig. 4): which constant targets each synergy reaches.

``soft-arm-reach [--spacing 0.125] [--synergies identity,jacobian,ramp,cosine] --out DIR``

For every point of a square grid (``--spacing`` m) over the half-disc x₂ ≥ 0 of radius
``--radius`` (the 1 m arm) and every synergy family, the offline closed loop
(:func:`soft_arm_control.studies.experiment.run`, the same loop the ROS stack runs) of experiment
``--experiment`` (default ``planar_circle``) starts from its rest pose with the constant
target ``trajectory.type=point``, ``trajectory.point=[x, y]``.

Reached criterion (also written into the CSV header): the target is *reached* iff
  1. the run did not diverge (plant out of bounds or non-finite σ), and
  2. the tip error |x_d − x| enters < ``--tol`` (1 cm) at some time T ≤ ``--horizon``
     (20 s) and stays < 1 cm for ``--hold`` (2 s) after T (T = ``time_to_1cm_s``: the
     start of the final in-tolerance stretch, the same definition as
     ``convergence_time_s`` of :meth:`RunLog.metrics` for targets within reach), and
  3. max |σ_i| over the run ≤ ``--sigma-max`` (if given; σ in N for the Jacobian
     families, N·m for the smooth patterns).
A run stops early once the verdict is known: after ``--hold`` s within tolerance, or at
the first sample after the horizon outside tolerance (via ``experiment.run``'s stop hook),
so a run lasts at most horizon + hold. A run that *stalls* — the tip moved less than
1 µm during the last ``--stall`` (1 s) while ≥ 1 cm from the target — is stopped as not
reached (``stalled`` column): the loop sits at an equilibrium. This happens for targets on
the x axis: from the straight rest pose (a kinematic singularity) the error lies along the
arm, the direction the tip cannot move, and the damped least-squares command is σ = 0
exactly, by symmetry; the arm never leaves the rest pose.

Runs go through :mod:`soft_arm_control.studies.sweep`: ``--jobs`` local processes, or a
Ray instance / cluster with ``--ray ADDRESS``. Outputs in ``--out``: ``reach.csv`` (x, y, synergy, reached, time_to_1cm_s,
final_error_m, diverged, max_abs_sigma, stalled), ``reach.npz`` (the decimated tip paths),
``reach.png`` (one panel per synergy: ○ reached with its tip path, × not reached, the
arm's reach circle) and the table of reached fractions, printed and in ``reach.md``.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.config.params import ConfigError, parse_overrides

from soft_arm_control.core.metrics import CONVERGENCE_TOL_M, error_norms
from soft_arm_control.studies import experiment, reach_report, sweep
from soft_arm_control.studies.reach_report import Outcome
from soft_arm_sim.config.experiments import load_experiment

DEFAULT_SYNERGIES = ('identity', 'jacobian', 'ramp', 'cosine')
SYNERGY_OVERRIDES = {'jacobian': {'synergy.q_bar': [math.pi / 40]}}  # q̄ = π/40 on every joint
PATH_DT_S = 0.05          # tip paths are kept every 50 ms for the figure
STALL_MOVE_M = 1e-6       # a tip moving less than this during the stall window is stalled


@dataclass
class Criterion:
    """The reached test: tolerance (m), horizon (s), hold (s), |σ| bound (0: none),
    stall window (s; 0: never stop a stalled run early)."""

    tol: float = CONVERGENCE_TOL_M
    horizon: float = 20.0
    hold: float = 2.0
    sigma_max: float = 0.0
    stall: float = 1.0

    def describe(self) -> str:
        s = (f'reached = no divergence and |x_d - x| < {self.tol:g} m from a time '
             f'T <= {self.horizon:g} s on, for at least {self.hold:g} s')
        s += f' and max|sigma| <= {self.sigma_max:g}' if self.sigma_max > 0 else ''
        if self.stall > 0:
            s += (f'; stalled (tip moved < {STALL_MOVE_M:g} m in {self.stall:g} s while '
                  f'>= {self.tol:g} m off) = not reached')
        return s


class EarlyStop:
    """``stop(i, t, x, xd)`` hook for :func:`experiment.run`: True once the verdict of
    :class:`Criterion` is known (held within tolerance, or outside it past the horizon)."""

    def __init__(self, crit: Criterion):
        self.crit = crit
        self.inside_since: float | None = None
        self.still_since, self.still_x = 0.0, None
        self.stalled = False

    def __call__(self, i: int, t: float, x: np.ndarray, xd: np.ndarray) -> bool:
        if self.still_x is None or np.max(np.abs(x - self.still_x)) > STALL_MOVE_M:
            self.still_since, self.still_x = t, np.array(x, dtype=float)
        if float(np.linalg.norm(xd - x)) < self.crit.tol:
            if self.inside_since is None:
                self.inside_since = t
            return t - self.inside_since >= self.crit.hold - 1e-9
        self.inside_since = None
        if self.crit.stall > 0 and t - self.still_since >= self.crit.stall - 1e-9:
            self.stalled = True
        return self.stalled or t >= self.crit.horizon


def verdict(log, crit: Criterion) -> tuple[bool, float | None]:
    """(reached, T) of a run by :class:`Criterion`; T = start of the final stretch with
    error < tol (None if the run ends outside it)."""
    err = error_norms(log.x, log.xd)
    bad = np.flatnonzero(err >= crit.tol)
    k = 0 if bad.size == 0 else bad[-1] + 1
    if log.diverged or k >= len(err):
        return False, None
    T = float(log.t[k] - log.t[0])
    held = float(log.t[-1] - log.t[k]) >= crit.hold - 1e-9
    sigma_ok = crit.sigma_max <= 0 or float(np.max(np.abs(log.sigma))) <= crit.sigma_max
    return bool(T <= crit.horizon + 1e-9 and held and sigma_ok), T


def run_target(params: dict, point, synergy: str, crit: Criterion):
    """Run one constant target; returns (Outcome, tip path every PATH_DT_S s)."""
    p = dict(params)
    p.update({'synergy.family': synergy, 'trajectory.type': 'point',
              'trajectory.point': [float(point[0]), float(point[1])]})
    p.update(SYNERGY_OVERRIDES.get(synergy, {}))
    stop = EarlyStop(crit)
    log = experiment.run(p, crit.horizon + crit.hold + 0.01, stop=stop)
    reached, T = verdict(log, crit)
    err = error_norms(log.x, log.xd)
    period = float(log.t[1] - log.t[0]) if len(log) > 1 else PATH_DT_S
    path = log.x[::max(1, int(round(PATH_DT_S / period))), :2]
    return Outcome(float(point[0]), float(point[1]), synergy, reached, T, float(err[-1]),
                   bool(log.diverged), float(np.max(np.abs(log.sigma))), stop.stalled), path


def half_disc_grid(spacing: float, radius: float = 1.0) -> np.ndarray:
    """Points of a square grid (spacing m, through the origin) with y ≥ 0 and
    distance from the base ≤ radius; K×2, m."""
    k = int(math.floor(radius / spacing + 1e-9))
    g = np.arange(-k, k + 1) * spacing
    X, Y = np.meshgrid(g, g[g >= -1e-12])
    pts = np.column_stack([X.ravel(), Y.ravel()])
    return pts[np.hypot(pts[:, 0], pts[:, 1]) <= radius + 1e-9]


def _work(shared, task):
    params, crit = shared
    point, synergy = task
    return run_target(params, point, synergy, crit)


def study(params: dict, points: np.ndarray, synergies, crit: Criterion, jobs: int = 2,
          progress=sys.stderr, engine: str | None = None
          ) -> tuple[list[Outcome], list[np.ndarray]]:
    """Every target × synergy, in parallel (:func:`~soft_arm_control.studies.sweep.run_tasks`:
    ``jobs`` local processes, or Ray with ``engine``); results in task order."""
    tasks = [(tuple(p), s) for s in synergies for p in points]
    results = sweep.run_tasks(_work, tasks, (params, crit), jobs, engine, progress)
    return [r[0] for r in results], [r[1] for r in results]


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(prog='soft-arm-reach', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--experiment', default='planar_circle', help='base experiment config')
    ap.add_argument('--out', type=Path, default=Path('out/reach'), help='output folder')
    ap.add_argument('--spacing', type=float, default=0.125,
                    help='grid spacing, m (0.125: 107 targets; 0.1: 169)')
    ap.add_argument('--radius', type=float, default=1.0, help='half-disc radius, m')
    ap.add_argument('--synergies', default=','.join(DEFAULT_SYNERGIES),
                    help='comma-separated synergy families')
    ap.add_argument('--horizon', type=float, default=20.0, help='time to reach 1 cm, s')
    ap.add_argument('--hold', type=float, default=2.0, help='time to stay within 1 cm, s')
    ap.add_argument('--tol', type=float, default=CONVERGENCE_TOL_M, help='tolerance, m')
    ap.add_argument('--sigma-max', type=float, default=0.0, help='bound on max|σ| (0: none)')
    ap.add_argument('--stall', type=float, default=1.0,
                    help='stop a run whose tip stands still this long off target, s (0: off)')
    ap.add_argument('--jobs', type=int, default=2, help='worker processes (Ray: CPUs of a local '
                    'instance)')
    ap.add_argument('--ray', metavar='ADDRESS', help="run on Ray: 'local' (a new instance "
                    "here), 'auto' or host:port / ray://host:port of a cluster")
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a parameter of the experiment (repeatable)')
    ap.add_argument('--replot', action='store_true',
                    help='only redraw reach.png from the reach.csv / reach.npz in --out')
    args = ap.parse_args(argv)
    if args.replot:
        print(reach_report.replot(args.out, args.radius))
        return 0
    if args.spacing <= 0 or args.horizon <= 0 or args.hold < 0 or args.jobs < 1:
        print('soft-arm-reach: --spacing, --horizon must be > 0, --hold >= 0, --jobs >= 1',
              file=sys.stderr)
        return 2
    try:
        params = load_experiment(args.experiment, parse_overrides(args.set))
    except ConfigError as exc:
        print(f'soft-arm-reach: configuration error: {exc}', file=sys.stderr)
        return 2
    synergies = [s.strip() for s in args.synergies.split(',') if s.strip()]
    crit = Criterion(args.tol, args.horizon, args.hold, args.sigma_max, args.stall)
    points = half_disc_grid(args.spacing, args.radius)
    print(f'soft-arm-reach: {len(points)} targets x {len(synergies)} synergies, '
          f'{args.jobs} jobs; {crit.describe()}', file=sys.stderr)
    t0 = time.perf_counter()
    try:
        outcomes, paths = study(params, points, synergies, crit, args.jobs, engine=args.ray)
    except ConfigError as exc:
        print(f'soft-arm-reach: configuration error: {exc}', file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    reach_report.write_csv(args.out / 'reach.csv', outcomes, crit, args.experiment)
    np.savez_compressed(args.out / 'reach.npz', **{f'path_{i}': p for i, p in enumerate(paths)})
    reach_report.reach_figure(outcomes, paths, args.out / 'reach.png', args.radius)
    table = reach_report.fraction_table(outcomes)
    (args.out / 'reach.md').write_text(f'{crit.describe()}\n\n{table}\n\nwall time {wall:.1f} s, '
                                       f'{args.jobs} jobs{", Ray " + args.ray if args.ray else ""}\n')
    print(table)
    print(f'wall time {wall:.1f} s ({len(outcomes)} runs, {args.jobs} jobs); '
          f'outputs in {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
