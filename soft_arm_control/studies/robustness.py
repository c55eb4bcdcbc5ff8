"""Tracking under model error: the paper's law against the compensated one.

``soft-arm-robustness NAME --out DIR [--duration 60] [--levels 4] [--ray ADDRESS]``

The plant of experiment ``NAME`` differs from the controller's model (``params['plant']``,
as ``soft-arm-experiment --plant-set``) by one kind of error at a time — stiffness K,
damping D (every joint, relative), link mass, synergy column gains g = (1+e, 1−e, 1+e, …)
(an actuation calibration error, τ = S diag(g) σ) — at ``--levels`` levels spread
symmetrically over ±``--max`` of each kind, then all four together at the same fractions,
and the exact model, on every plant engine of ``--engines`` (``sim.engine``: the PRB
integrator, MuJoCo, the PyElastica rod; default ``prb``). Every case runs with the plain
law (``adaptation.enabled: false``) and the compensated one (online identification,
:mod:`soft_arm_control.core.adaptation`), in parallel through
:mod:`soft_arm_control.studies.sweep` (``--jobs`` local processes, or Ray).

Per run: steady error = median (and max) tip error where the target radius is
≤ 0.97 m and t ≥ ``--steady-from`` (:func:`steady_error`), RMS over the whole run,
divergence (and when). Outputs in ``--out``: ``robustness.csv``, ``robustness.md`` (the
table, printed too) and ``robustness.png`` (steady error against model error, one panel
per kind).
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.arm.arm_model import PLANT_KEY
from soft_arm_sim.config.params import ConfigError, parse_overrides
from soft_arm_sim.plant.engines import ENGINES

from soft_arm_control.studies import experiment, sweep
from soft_arm_sim.config.experiments import load_experiment

#: kind: (plant key, default largest relative error)
KINDS = {'stiffness': ('arm.stiffness', 0.4), 'damping': ('arm.damping', 0.5),
         'mass': ('arm.link_mass', 0.4), 'gain': ('actuation.gain', 0.2)}
LAWS = ('plain', 'compensated')
STEADY_RADIUS_M = 0.97


def steady_error(log, t_from: float = 20.0, r_max: float = STEADY_RADIUS_M):
    """(median, max) of |x_d − x| (m) over the samples with |x_d| ≤ r_max and t ≥ t_from;
    (None, None) if there are none (a short or diverged run). (The tables' definition;
    :mod:`soft_arm_control.core.metrics` may offer an official steady metric.)"""
    err = np.linalg.norm(log.xd - log.x, axis=1)
    sel = (log.t >= t_from - 1e-9) & (np.linalg.norm(log.xd, axis=1) <= r_max)
    if log.diverged or not np.any(sel):
        return None, None
    return float(np.median(err[sel])), float(np.max(err[sel]))


def plant_overrides(params: dict, kind: str, e: float, maxima: dict | None = None) -> dict:
    """The plant's parameters for a relative error ``e`` of ``kind``; 'combined': every
    kind at the fraction ``e`` of its largest error (``maxima``, default :data:`KINDS`)."""
    if kind == 'exact':
        return {}
    if kind == 'combined':
        out: dict = {}
        for k, (_, largest) in KINDS.items():
            out.update(plant_overrides(params, k, e * (maxima or {}).get(k, largest)))
        return out
    key = KINDS[kind][0]
    if kind == 'gain':
        k = 2 if params.get('arm.type', 'planar') == 'planar' else 3
        return {key: [1.0 + e * (-1) ** j for j in range(k)]}
    nominal = params[key]
    if isinstance(nominal, list):
        return {key: [float(v) * (1.0 + e) for v in nominal]}
    return {key: float(nominal) * (1.0 + e)}


@dataclass
class Case:
    """One plant: ``kind`` (exact, a :data:`KINDS` key or combined), its relative
    ``error`` (combined: the fraction of every kind's largest) and the plant overrides."""

    kind: str
    error: float
    plant: dict
    engine: str = 'prb'


def cases(params: dict, levels: int, maxima: dict | None = None, kinds=tuple(KINDS),
          combined: bool = True, engines=('prb',)) -> list[Case]:
    """Exact model, then ``levels`` errors per kind: ±(1/h, 2/h, …, 1) × its largest
    error (h = levels/2; ``maxima`` overrides :data:`KINDS`' defaults); the whole list
    once per plant engine of ``engines`` (``sim.engine`` among the plant overrides)."""
    half = max(levels // 2, 1)
    fr = sorted([s * (i + 1) / half for i in range(half) for s in (-1.0, 1.0)][:levels])
    out = [Case('exact', 0.0, {})]
    for kind in kinds:
        largest = (maxima or {}).get(kind, KINDS[kind][1])
        out += [Case(kind, f * largest, plant_overrides(params, kind, f * largest))
                for f in fr]
    if combined:
        out += [Case('combined', f, plant_overrides(params, 'combined', f, maxima)) for f in fr]
    return [Case(c.kind, c.error, c.plant if e == 'prb' else {**c.plant, 'sim.engine': e}, e)
            for e in engines for c in out]


@dataclass
class Result:
    """One case × law. Errors in m, times in s."""

    kind: str
    error: float
    law: str
    diverged: bool
    end_s: float
    steady_median_m: float | None
    steady_max_m: float | None
    rms_m: float
    wall_s: float
    stiffness_rel: float = 1.0      # mean identified K / nominal (compensated)
    link_scale: float = 1.0         # mean identified link density scale
    message: str = ''
    engine: str = 'prb'             # sim.engine of the plant


def run_case(shared, task) -> Result:
    """Run one (Case, law) of ``shared = (params, duration, steady_from)``."""
    params, duration, steady_from = shared
    case, law = task
    p = {**params, 'adaptation.enabled': law == 'compensated', PLANT_KEY: case.plant,
         'supervisor.enabled': law == 'compensated'}      # plain: the paper's law as published
    t0 = time.perf_counter()
    log, adapt = experiment.closed_loop(p, duration)
    med, mx = steady_error(log, steady_from)
    est = adapt.values()
    return Result(case.kind, case.error, law, bool(log.diverged), float(log.t[-1]), med, mx,
                  float(np.sqrt(np.mean(np.sum((log.xd - log.x) ** 2, axis=1)))),
                  time.perf_counter() - t0, float(np.mean(est['stiffness'] / adapt.k0)),
                  float(np.mean(est['link_scale'])), log.message, case.engine)


def study(params: dict, case_list: list[Case], laws=LAWS, duration: float = 60.0,
          steady_from: float = 20.0, jobs: int = 2, engine: str | None = None,
          progress=sys.stderr, label: str = '') -> list[Result]:
    """Every case × law through :func:`sweep.run_tasks`; results in task order."""
    tasks = [(c, law) for c in case_list for law in laws]
    return sweep.run_tasks(run_case, tasks, (params, duration, steady_from), jobs, engine,
                           progress, label)


def fmt_mm(v) -> str:
    return '—' if v is None else f'{1e3 * v:.3g}'


def table(results: list[Result]) -> str:
    """Markdown: one row per case, steady median / max, RMS (and its ratio to the exact
    model's run of the same law), divergence, for each law."""
    laws = list(dict.fromkeys(r.law for r in results))
    exact = {(r.engine, r.law): r.rms_m for r in results if r.kind == 'exact'}
    several = len({r.engine for r in results}) > 1
    head = '| model error | ' + ' | '.join(
        f'{law}: steady median mm | max mm | RMS mm (/exact) | diverged' for law in laws) + ' |'
    rows = [head, '|---|' + '---|---|---|---|' * len(laws)]
    keyed = {(r.engine, r.kind, round(r.error, 9), r.law): r for r in results}
    for engine, kind, err in dict.fromkeys((r.engine, r.kind, round(r.error, 9))
                                           for r in results):
        cells = []
        for law in laws:
            r = keyed.get((engine, kind, err, law))
            if r is None:
                cells.append('| | | ')
                continue
            ratio = f' ({r.rms_m / exact[engine, law]:.3f})' if exact.get((engine, law)) else ''
            div = f'at {r.end_s:.1f} s' if r.diverged else 'no'
            cells.append(f'{fmt_mm(r.steady_median_m)} | {fmt_mm(r.steady_max_m)} | '
                         f'{1e3 * r.rms_m:.4g}{ratio} | {div}')
        label = ('exact' if kind == 'exact' else f'{kind} {100 * err:+.0f} %')
        label = f'{engine}: {label}' if several else label
        rows.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(rows)


def write_csv(path: Path, results: list[Result], header: str) -> None:
    with open(path, 'w', newline='') as fh:
        fh.write(f'# {header}\n# units: error relative (combined: fraction of each '
                 "kind's largest); *_m in m; *_s in s\n")
        w = csv.DictWriter(fh, fieldnames=list(asdict(results[0])))
        w.writeheader()
        for r in results:
            w.writerow(asdict(r))


def figure(results: list[Result], path: Path) -> Path:
    """Steady median error against model error, one panel per kind; × = diverged."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    kinds = [k for k in dict.fromkeys(r.kind for r in results) if k != 'exact']
    fig, axs = plt.subplots(1, max(len(kinds), 1), figsize=(3.4 * max(len(kinds), 1), 3.4),
                            squeeze=False, sharey=True)
    engines = list(dict.fromkeys(r.engine for r in results))
    lines = [(e, law, colour, style) for e, style in zip(engines, ('o-', 's--', '^:'))
             for law, colour in zip(LAWS, ('tab:red', 'tab:blue'))]
    for ax, kind in zip(axs.flat, kinds):
        for engine, law, colour, style in lines:
            rs = sorted([r for r in results if r.law == law and r.kind in (kind, 'exact')
                         and r.engine == engine], key=lambda r: r.error)
            name = f'{engine} {law}' if len(engines) > 1 else law
            ok = [(100 * r.error, 1e3 * r.steady_median_m) for r in rs
                  if r.steady_median_m is not None]
            if ok:
                ax.semilogy(*zip(*ok), style, color=colour, ms=4, label=name)
            bad = [100 * r.error for r in rs if r.steady_median_m is None]
            if bad:
                ax.plot(bad, [2e3] * len(bad), 'x', color=colour, ms=7, label=f'{name}: diverged')
        ax.axhline(1.0, color='0.5', lw=0.8, ls='--')
        ax.set_xlabel(f'{kind} error (%)' if kind != 'combined'
                      else 'combined (% of each largest)')
        ax.grid(alpha=0.3, which='both')
        ax.set_title(kind, fontsize=10)
    axs.flat[0].set_ylabel('steady error, median (mm)')
    axs.flat[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def parse_max(text: str) -> dict:
    """``'stiffness=0.4,mass=0.3'`` → {kind: largest relative error}."""
    out = {}
    for item in filter(None, (s.strip() for s in text.split(','))):
        kind, _, value = item.partition('=')
        if kind not in KINDS or not value:
            raise ConfigError(f'--max {item!r}: expected KIND=VALUE, KIND one of '
                              + ', '.join(KINDS))
        out[kind] = float(value)
    return out


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(prog='soft-arm-robustness', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('name', help='experiment: a config/<name>.yaml or a path')
    ap.add_argument('--out', type=Path, required=True, help='output folder')
    ap.add_argument('--duration', type=float, default=60.0, help='run length, s')
    ap.add_argument('--steady-from', type=float, help='steady window start, s '
                    '(default: 20, or half the run if shorter)')
    ap.add_argument('--levels', type=int, default=4, help='error levels per kind')
    ap.add_argument('--kinds', default=','.join(KINDS), help='comma-separated error kinds')
    ap.add_argument('--no-combined', action='store_true', help='skip the combined errors')
    ap.add_argument('--max', default='', metavar='KIND=E,…',
                    help='largest relative error per kind (default ' + ', '.join(
                        f'{k} {v[1]:g}' for k, v in KINDS.items()) + ')')
    ap.add_argument('--laws', default=','.join(LAWS), help='plain and/or compensated')
    ap.add_argument('--engines', default='prb', help='plant engines (sim.engine), comma-separated: '
                    + ', '.join(ENGINES))
    ap.add_argument('--jobs', type=int, default=2, help='worker processes (Ray local: CPUs)')
    ap.add_argument('--ray', metavar='ADDRESS', help="run on Ray: 'local', 'auto' or a "
                    'cluster address')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a parameter of the experiment (repeatable)')
    args = ap.parse_args(argv)
    kinds = [k.strip() for k in args.kinds.split(',') if k.strip()]
    laws = [x.strip() for x in args.laws.split(',') if x.strip()]
    engines = [x.strip() for x in args.engines.split(',') if x.strip()]
    steady_from = args.steady_from if args.steady_from is not None else \
        min(20.0, 0.5 * args.duration)
    try:
        if any(k not in KINDS for k in kinds) or any(x not in LAWS for x in laws) or \
                args.levels < 1 or args.jobs < 1 or args.duration <= 0 or not engines or \
                any(e not in ENGINES for e in engines):
            raise ConfigError(f'--kinds from {", ".join(KINDS)}, --laws from '
                              f'{", ".join(LAWS)}, --engines from {", ".join(ENGINES)}; '
                              '--levels, --jobs >= 1, --duration > 0')
        params = load_experiment(args.name, parse_overrides(args.set))
        case_list = cases(params, args.levels, parse_max(args.max), kinds, not args.no_combined,
                          engines)
    except ConfigError as exc:
        print(f'soft-arm-robustness: configuration error: {exc}', file=sys.stderr)
        return 2
    header = (f'robustness of {args.name} on {"/".join(engines)}: {len(case_list)} plants x '
              f'{len(laws)} laws, '
              f'{args.duration:g}-s runs; steady = median |x_d - x| where |x_d| <= '
              f'{STEADY_RADIUS_M} m, t >= {steady_from:g} s')
    print(f'soft-arm-robustness: {header}; {args.jobs} jobs'
          + (f', Ray {args.ray}' if args.ray else ''), file=sys.stderr)
    t0 = time.perf_counter()
    results = study(params, case_list, laws, args.duration, steady_from, args.jobs, args.ray)
    wall = time.perf_counter() - t0
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(args.out / 'robustness.csv', results, header)
    figure(results, args.out / 'robustness.png')
    text = table(results)
    tail = (f'{len(results)} runs in {wall:.1f} s ({len(results) / wall:.2f} runs/s, '
            f'{args.jobs} jobs{", Ray " + args.ray if args.ray else ""})')
    (args.out / 'robustness.md').write_text(f'{header}\n\n{text}\n\n{tail}\n')
    print(text)
    print(tail)
    return 0


if __name__ == '__main__':
    sys.exit(main())
