"""The controller's online identification as a bag shows it: the ``adaptation.*`` values of
its /diagnostics (about 1 Hz, stamped with simulation time) as series, CSV and a figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: The series kept, relative to the nominal model (gains: absolute, Σ g = k).
KEYS = ('stiffness_rel_mean', 'stiffness_rel_min', 'stiffness_rel_max', 'damping_rel_mean',
        'link_scale_rel_mean', 'link_scale_rel_min', 'link_scale_rel_max', 'samples',
        'refits', 'yielded', 'sigma_paired_late', 'sigma_unpaired', 'gaps')


def series(rows: list) -> dict[str, np.ndarray]:
    """{'t': s, key: values} from the reader's (stamp ns, {key: text}) rows; gains as
    ``gain_<j>``; {} without rows."""
    if not rows:
        return {}
    rows = sorted(rows, key=lambda r: r[0])
    keys = [k for k in KEYS if f'adaptation.{k}' in rows[-1][1]]
    gains = sorted(k[len('adaptation.'):] for k in rows[-1][1] if k.startswith('adaptation.gain_'))
    out = {'t': np.array([r[0] for r in rows]) * 1e-9}
    for k in keys + gains:
        out[k] = np.array([float(r[1].get(f'adaptation.{k}', 'nan')) for r in rows])
    return out


def write_csv(data: dict[str, np.ndarray], path) -> Path:
    """One row per report: t (s), then every series."""
    names = list(data)
    np.savetxt(path, np.column_stack([data[k] for k in names]), delimiter=',',
               header=','.join(names), comments='', fmt='%.9g')
    return Path(path)


def figure(data: dict[str, np.ndarray], path, title: str) -> Path:
    """The estimates relative to the nominal model against time."""
    import matplotlib.pyplot as plt
    from soft_arm_control.analysis.figures import _save
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    t = data['t']
    for name, label in (('stiffness', 'K'), ('link_scale', 'link density')):
        if f'{name}_rel_mean' in data:
            line, = ax.plot(t, data[f'{name}_rel_mean'], label=f'{label} / nominal (mean)')
            if f'{name}_rel_min' in data:
                ax.fill_between(t, data[f'{name}_rel_min'], data[f'{name}_rel_max'],
                                color=line.get_color(), alpha=0.2, lw=0)
    if 'damping_rel_mean' in data:
        ax.plot(t, data['damping_rel_mean'], label='D / nominal (mean)')
    for k in sorted(k for k in data if k.startswith('gain_')):
        ax.plot(t, data[k], ls='--', label=f'synergy gain {int(k[5:]) + 1}')
    ax.set_xlabel('t (s, simulation)')
    ax.set_ylabel('estimate / nominal')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(title, fontsize=9)
    return _save(fig, path)
