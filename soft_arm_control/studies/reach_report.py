"""Reachability study, the outputs: the reached-fraction table, ``reach.csv`` and the
Fig. 4 style figure ``reach.png`` (see :mod:`soft_arm_control.studies.reach`)."""
from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

CSV_FIELDS = ('x', 'y', 'synergy', 'reached', 'time_to_1cm_s', 'final_error_m', 'diverged',
              'max_abs_sigma', 'stalled')


@dataclass
class Outcome:
    """One target × synergy: positions m, times s, σ in its family's unit."""

    x: float
    y: float
    synergy: str
    reached: bool
    time_to_1cm_s: float | None
    final_error_m: float
    diverged: bool
    max_abs_sigma: float
    stalled: bool = False


def fraction_table(outcomes: list[Outcome], baseline: str = 'identity') -> str:
    """Markdown table: reached count and fraction per synergy, and relative to the fully
    actuated baseline (reached by this synergy / reached by the baseline)."""
    names = list(dict.fromkeys(o.synergy for o in outcomes))
    count = {s: sum(o.reached for o in outcomes if o.synergy == s) for s in names}
    total = {s: sum(1 for o in outcomes if o.synergy == s) for s in names}
    rows = ['| synergy | reached | targets | fraction | diverged | stalled '
            '| relative to baseline |',
            '|---|---|---|---|---|---|---|']
    for s in names:
        div = sum(o.diverged for o in outcomes if o.synergy == s)
        stall = sum(o.stalled for o in outcomes if o.synergy == s)
        rel = (f'{count[s] / count[baseline]:.2f}' if baseline in count and count[baseline]
               else 'n/a')
        rows.append(f'| {s} | {count[s]} | {total[s]} | {count[s] / total[s]:.2f} | {div} '
                    f'| {stall} | '
                    f'{rel} |')
    return '\n'.join(rows)


def write_csv(path: Path, outcomes: list[Outcome], crit, experiment_name: str) -> None:
    """``reach.csv``: one row per outcome, headed by the experiment and ``crit.describe()``."""
    with open(path, 'w', newline='') as f:
        f.write(f'# reachability study, experiment {experiment_name}; {crit.describe()}\n')
        f.write('# units: x, y, final_error_m in m; time_to_1cm_s in s (empty: never); '
                'max_abs_sigma in N (jacobian/identity) or N*m (ramp/cosine)\n')
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        w.writeheader()
        for o in outcomes:
            row = asdict(o)
            row['time_to_1cm_s'] = '' if o.time_to_1cm_s is None else repr(o.time_to_1cm_s)
            w.writerow(row)


def reach_figure(outcomes: list[Outcome], paths: list[np.ndarray], path: Path,
                 radius: float = 1.0) -> Path:
    """Fig. 4 style: one panel per synergy; ○ reached (with its tip path), × not reached."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = list(dict.fromkeys(o.synergy for o in outcomes))
    cols = min(2, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axs = plt.subplots(rows, cols, figsize=(6.2 * cols, 3.8 * rows), squeeze=False)
    th = np.linspace(0, np.pi, 200)
    for ax, name in zip(axs.flat, names):
        sel = [(o, p) for o, p in zip(outcomes, paths) if o.synergy == name]
        for o, p in sel:
            if o.reached:
                ax.plot(p[:, 0], p[:, 1], color='tab:blue', lw=0.4, alpha=0.5)
        ok = np.array([[o.x, o.y] for o, _ in sel if o.reached]).reshape(-1, 2)
        ax.plot(ok[:, 0], ok[:, 1], 'o', mfc='none', color='tab:blue', ms=5,
                label=f'reached ({len(ok)})')
        for what, colour, pick in (('not reached', 'tab:red', lambda o: not o.diverged
                                    and not o.stalled),
                                   ('diverged', 'tab:orange', lambda o: o.diverged),
                                   ('stalled at rest', '0.5', lambda o: o.stalled)):
            no = np.array([[o.x, o.y] for o, _ in sel if not o.reached and pick(o)])
            if len(no):
                ax.plot(no[:, 0], no[:, 1], 'x', color=colour, ms=5, label=f'{what} ({len(no)})')
        ax.plot(radius * np.cos(th), radius * np.sin(th), 'k-', lw=0.8)
        ax.plot([0, radius], [0, 0], color='0.4', lw=2.0, label='arm at rest')
        ax.set_aspect('equal')
        ax.set_xlim(-1.1 * radius, 1.1 * radius)
        ax.set_ylim(-0.42 * radius, 1.1 * radius)
        ax.set_xlabel('x (m)')
        ax.set_ylabel('y (m)')
        ax.set_title(f'{name}: {len(ok)}/{len(sel)} reached', fontsize=10)
        ax.legend(loc='lower left', fontsize=7, ncol=3, columnspacing=0.8, handletextpad=0.3)
        ax.grid(alpha=0.3)
    for ax in list(axs.flat)[len(names):]:
        ax.set_visible(False)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def read_csv(path: Path) -> list[Outcome]:
    """Outcomes back from a ``reach.csv`` (comment lines skipped)."""
    with open(path, newline='') as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith('#')))
    flag = {'True': True, 'False': False}
    return [Outcome(float(r['x']), float(r['y']), r['synergy'], flag[r['reached']],
                    float(r['time_to_1cm_s']) if r['time_to_1cm_s'] else None,
                    float(r['final_error_m']), flag[r['diverged']], float(r['max_abs_sigma']),
                    flag[r.get('stalled', 'False')]) for r in rows]


def replot(folder: Path, radius: float = 1.0) -> str:
    """Redraw ``reach.png`` of a finished study from its reach.csv / reach.npz; the table."""
    outcomes = read_csv(folder / 'reach.csv')
    z = np.load(folder / 'reach.npz')
    reach_figure(outcomes, [z[f'path_{i}'] for i in range(len(outcomes))],
                 folder / 'reach.png', radius)
    return fraction_table(outcomes)
