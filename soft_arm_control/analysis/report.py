"""Reports of analysed bags: metrics.json, series.csv, figures, summary.md, the CLI."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from soft_arm_control.analysis import analyze, identification
from soft_arm_control.analysis.analyze import analyze_bag
from soft_arm_control.core.runlog import RunLog
from soft_arm_control.studies import experiment
from soft_arm_sim.config.experiments import load_experiment


def write_series(log: RunLog, path) -> Path:
    """CSV time series: t (s), x_*, xd_* (m), error (m), sigma_* (N or N·m), cond."""
    m, k = log.x.shape[1], log.sigma.shape[1]
    axes = 'xyz'[:m]
    cols = (['t'] + [f'x_{a}' for a in axes] + [f'xd_{a}' for a in axes] + ['error']
            + [f'sigma_{j + 1}' for j in range(k)] + ['cond'])
    data = np.column_stack([log.t, log.x, log.xd, np.linalg.norm(log.xd - log.x, axis=1),
                            log.sigma, log.cond])
    np.savetxt(path, data, delimiter=',', header=','.join(cols), comments='', fmt='%.9g')
    return Path(path)


SUMMARY_COLUMNS = (('rms_error_m', 'RMS (m)', '.4f'), ('ideal_rms_error_m', 'ideal RMS (m)', '.4f'),
                   ('rms_deviation_from_ideal_m', 'RMS dev. from ideal (m)', '.4f'),
                   ('convergence_time_s', 't < 1 cm (s)', '.2f'),
                   ('steady_error_median_m', 'steady median (m)', '.2e'),
                   ('steady_error_p95_m', 'steady p95 (m)', '.2e'),
                   ('out_of_reach_fraction', 'out of reach', '.3f'),
                   ('duration_s', 'duration (s)', '.1f'), ('synergy', 'synergy', 's'))
LOOP_COLUMNS = (('latency_median_ms', 'σ latency median (ms)', '.3f'),
                ('latency_p99_ms', 'p99 (ms)', '.3f'), ('missed_cycles', 'missed cycles', 'd'),
                ('watchdog_events', 'watchdog', 'd'), ('dropped_inputs_total', 'dropped', 'd'),
                ('states_lost', 'states lost', 'd'), ('skipped_total', 'skipped', 'd'))


def failure_line(results: dict[str, dict]) -> str:
    """``**FAILED** name: why; …`` of the runs whose metrics have a ``failure`` (diverged,
    stopped early), one line; '' if none failed."""
    bad = [f'{name}: {met["failure"]}' for name, met in results.items() if met.get('failure')]
    return f'**FAILED** ({len(bad)} of {len(results)}) ' + '; '.join(bad) + '\n\n' if bad else ''


def summary_table(results: dict[str, dict]) -> str:
    """Markdown table, one row per bag (name → metrics of :func:`analyze_bag`), after the
    :func:`failure_line` if a run failed."""
    def cell(v, fmt):
        if v is None:
            return '–'
        return format(v, fmt) if fmt != 'd' or isinstance(v, int) else str(v)
    head = ['bag'] + [c[1] for c in SUMMARY_COLUMNS + LOOP_COLUMNS]
    rows = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for name, met in results.items():
        vals = [cell(met.get(k), f) for k, _, f in SUMMARY_COLUMNS]
        vals += [cell(met['loop'].get(k), f) for k, _, f in LOOP_COLUMNS]
        rows.append(f'| {name} | ' + ' | '.join(vals) + ' |')
    return failure_line(results) + '\n'.join(rows) + '\n'


def report(bags: list, out: Path, figures: bool = True,
           params: dict | None = None) -> dict[str, dict]:
    """Analyse ``bags`` into ``out`` (one bag: directly; several: ``out/<bag name>/`` each,
    plus a comparison table and overlay figure in ``out``)."""
    out = Path(out)
    results, logs = {}, {}
    for bag in bags:
        bag = Path(bag)
        label = (bag.parent.name if bag.name == 'run.npz' else
                 bag.stem if bag.is_file() else bag.name)
        name = _unique(label, results)
        where = out if len(bags) == 1 else out / name
        where.mkdir(parents=True, exist_ok=True)
        log, met = analyze_bag(bag, params)
        series = identification.series(getattr(log, 'identification', []))
        if series:
            identification.write_csv(series, where / 'identification.csv')
            met['identification'] = {k: float(v[-1]) for k, v in series.items()}
            if figures:
                identification.figure(series, where / 'identification.png',
                                      f'{name}: online identification (controller diagnostics)')
        (where / 'metrics.json').write_text(json.dumps(met, indent=2, default=str) + '\n')
        write_series(log, where / 'series.csv')
        if figures:
            from soft_arm_control.analysis.figures import all_figures, loop_figure
            all_figures(log, where)
            if np.isfinite(getattr(log, 'loop_latency_ms', np.array([np.nan]))).any():
                loop_figure(log, where / 'loop.png', f'{name}: state → σ at the recorder')
        results[name], logs[name] = met, log
    (out / 'summary.md').write_text(summary_table(results))
    if figures and len(bags) > 1:
        from soft_arm_control.analysis.figures import comparison_figure
        comparison_figure(logs, out / 'comparison_error.png', 'tracking error of the bags')
    return results


def _unique(name: str, taken: dict) -> str:
    base, i = name, 1
    while name in taken:
        i += 1
        name = f'{base}_{i}'
    return name


def main(argv=None) -> int:
    """``soft-arm-analyze`` (see :mod:`.analyze`)."""
    ap = argparse.ArgumentParser(prog='soft-arm-analyze', description=analyze.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bags', nargs='+', type=Path,
                    help='bag directories, .mcap/.db3 files, or offline run.npz files')
    ap.add_argument('--out', type=Path, required=True, help='output folder')
    ap.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    ap.add_argument('--experiment', help='take the parameters from this experiment config '
                    'instead of the bag provenance (bags recorded without it)')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='with --experiment: override a parameter (repeatable)')
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        params = (load_experiment(args.experiment, experiment.parse_overrides(args.set))
                  if args.experiment else None)
        results = report(args.bags, args.out, not args.no_figures, params)
    except (OSError, ValueError) as exc:
        print(f'soft-arm-analyze: {exc}', file=sys.stderr)
        return 2 if isinstance(exc, experiment.ConfigError) else 1
    print(summary_table(results))
    for name, met in results.items():
        print(f'{name}: analysis {met["analysis_wall_s"]:.2f} s wall '
              f'({met["analysis_cpu_s"]:.2f} s CPU)')
    print(f'total with outputs {time.perf_counter() - t0:.2f} s wall; written to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
