"""``soft-arm-bench-robustness``: the model-error targets, measured and printed.

``--targets``: the planar circle with K ±20 %, D ±50 %, link mass ±20 %, synergy gains
±10 % and all combined, and ``spatial_circle_fast`` with K ±20 % and link mass ±20 %, each
with the plain and the compensated law, 60-s offline runs. Targets: no divergence, steady
error (median where |x_d| ≤ 0.97 m, t ≥ 20 s) ≤ 1 mm, the planar RMS within 3 % of the
exact-model run; with the exact model the compensated figures equal the plain ones.

``--tick``: the controller tick (σ from a state; with the compensation its identification
sample every ``adaptation.sample_every`` ticks and its refits included) on the states of a
closed loop on a mismatched plant (K +20 %), n = 20 and n = 40: median, mean, p99, the
plain and the compensated law timed alternately on each state. Targets: median ≤ 60 µs
(n = 20), ≤ 120 µs (n = 40).

``--throughput``: ``--runs`` (≥ 100) 20-s runs of the robustness sweep of the planar
circle on ``--jobs`` local processes, then the same tasks through a local Ray instance
(started first; its start-up time is printed apart). Targets: local ≤ 5 min, Ray
≥ 80 % of the local throughput. Timings depend on the machine's load.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel

from soft_arm_control.core.adaptation import Adaptation
from soft_arm_control.core.controller import SynergyController
from soft_arm_control.core.targets import Trajectory
from soft_arm_control.studies import experiment, robustness, sweep
from soft_arm_control.studies.robustness import Case, plant_overrides
from soft_arm_sim.config.experiments import load_experiment

PLANAR = {'stiffness': 0.2, 'damping': 0.5, 'mass': 0.2, 'gain': 0.1}
SPATIAL = {'stiffness': 0.2, 'mass': 0.2}


def target_cases(params: dict, largest: dict, combined: bool) -> list[Case]:
    out = [Case('exact', 0.0, {})]
    for kind, e in largest.items():
        out += [Case(kind, s * e, plant_overrides(params, kind, s * e)) for s in (-1, 1)]
    if combined:
        out += [Case('combined', s, plant_overrides(params, 'combined', s, largest))
                for s in (-1.0, 1.0)]
    return out


def verdicts(results, rms_check: bool) -> list[str]:
    """One line per compensated run: the figures and PASS / MISS against the targets."""
    exact = {r.law: r for r in results if r.kind == 'exact'}
    lines = []
    for r in results:
        if r.law != 'compensated':
            continue
        ok = not r.diverged and r.steady_median_m is not None and r.steady_median_m <= 1e-3
        ratio = r.rms_m / exact['plain'].rms_m
        if rms_check:
            ok = ok and abs(ratio - 1) <= 0.03
        if r.kind == 'exact':
            p = exact['plain']
            ok = ok and abs(r.steady_median_m - p.steady_median_m) <= 0.05 * p.steady_median_m
        label = 'exact' if r.kind == 'exact' else f'{r.kind} {100 * r.error:+.0f} %'
        lines.append(f'{label:18s} steady {robustness.fmt_mm(r.steady_median_m):>6s} mm, RMS '
                     f'{1e3 * r.rms_m:7.3f} mm ({ratio:.4f} of exact), diverged '
                     f'{r.diverged!s:5s} -> {"PASS" if ok else "MISS"}')
    return lines


def print_targets(jobs: int, engine: str | None) -> None:
    for name, largest, combined, rms_check in (('planar_circle', PLANAR, True, True),
                                               ('spatial_circle_fast', SPATIAL, False, False)):
        params = load_experiment(name)
        results = robustness.study(params, target_cases(params, largest, combined),
                                   duration=60.0, steady_from=20.0, jobs=jobs, engine=engine,
                                   label=f'{name} ')
        print(f'\n## {name}: 60-s runs, steady = median where |x_d| <= 0.97 m, t >= 20 s\n')
        print(robustness.table(results))
        print('\ncompensated against the targets:')
        print('\n'.join(verdicts(results, rms_check)))


def tick_times(name: str, duration: float, plant: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick wall times (µs) of the plain law and of the compensated one on the states
    of a compensated closed loop of ``duration`` s, timed alternately on each state (the
    same machine load for both). The compensated law sees the states and σ of the loop,
    so its identification and refits are the loop's own."""
    params = load_experiment(name, {'adaptation.enabled': True}, plant)
    log = experiment.run(params, duration)
    plain = SynergyController(ArmModel(params), params)
    law = Adaptation(ArmModel(params), params)
    traj = Trajectory(plain.arm.m, params)
    period_ns = int(round((log.t[1] - log.t[0]) * 1e9))
    out = np.empty((len(log.t), 2))
    clock = time.perf_counter
    for i, t in enumerate(log.t):
        q, v = log.q[i], log.v[i]
        xd, vd, ad = traj.at_state(i * period_ns)
        for j in ((0, 1) if i % 2 else (1, 0)):
            t0 = clock()
            if j:
                cmd = law.command(t, q, v, xd, vd, ad)
            else:
                plain.command(q, v, xd, vd, ad)
            out[i, j] = clock() - t0
        assert np.array_equal(cmd.sigma, log.sigma[i]), 'the replay left the loop'
    return out[:, 0] * 1e6, out[:, 1] * 1e6


def print_tick(duration: float) -> None:
    print(f'\n## controller tick on the states of a compensated loop, K +20 %, {duration:g} s '
          '(µs; plain and compensated timed alternately)\n')
    print('| experiment | n | law | median | mean | p99 | target (median) |')
    print('|---|---|---|---|---|---|---|')
    for name, n, k, target in (('planar_circle', 20, 0.06, 60),
                               ('spatial_circle_fast', 40, 6.0, 120)):
        for law, ts in zip(('plain', 'compensated'), tick_times(name, duration,
                                                                {'arm.stiffness': [k]})):
            verdict = ('PASS' if np.median(ts) <= target else 'MISS') \
                if law == 'compensated' else ''
            print(f'| {name} | {n} | {law} | {np.median(ts):.1f} | {ts.mean():.1f} | '
                  f'{np.percentile(ts, 99):.0f} | ≤ {target} {verdict} |')


def print_throughput(runs: int, jobs: int) -> None:
    params = load_experiment('planar_circle')
    levels = max(2, int(np.ceil((runs / 2 - 1) / 5)))
    case_list = robustness.cases(params, levels)
    n = 2 * len(case_list)
    print(f'\n## throughput: {n} runs of 20 s (robustness sweep, {levels} levels), {jobs} jobs\n')
    t0 = time.perf_counter()
    robustness.study(params, case_list, duration=20.0, steady_from=10.0, jobs=jobs,
                     label='local ')
    local = time.perf_counter() - t0
    t0 = time.perf_counter()
    sweep.ray_init('local', jobs)
    init = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        robustness.study(params, case_list, duration=20.0, steady_from=10.0, jobs=jobs,
                         engine='local', label='ray   ')
        ray = time.perf_counter() - t0
    finally:
        sweep.ray_shutdown()
    print(f'local processes: {local:.1f} s ({60 * n / local:.1f} runs/min) -> '
          f'{"PASS" if local <= 300 and n >= 100 else "MISS"} (≥ 100 runs in ≤ 300 s)')
    print(f'local Ray:       {ray:.1f} s ({60 * n / ray:.1f} runs/min) after {init:.1f} s '
          f'start-up; {local / ray:.2f} of local throughput -> '
          f'{"PASS" if local / ray >= 0.8 else "MISS"} (≥ 0.80); with start-up '
          f'{local / (ray + init):.2f}')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='soft-arm-bench-robustness', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--targets', action='store_true', help='the model-error targets')
    ap.add_argument('--tick', action='store_true', help='controller tick timing')
    ap.add_argument('--throughput', action='store_true', help='local vs Ray sweep speed')
    ap.add_argument('--tick-duration', type=float, default=5.0, help='closed loop, s')
    ap.add_argument('--runs', type=int, default=100, help='throughput: at least this many')
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--ray', metavar='ADDRESS', help='--targets on Ray')
    args = ap.parse_args(argv)
    if not (args.targets or args.tick or args.throughput):
        args.targets = args.tick = args.throughput = True
    if args.tick:
        print_tick(args.tick_duration)
    if args.targets:
        print_targets(args.jobs, args.ray)
    if args.throughput:
        print_throughput(args.runs, args.jobs)
    return 0


if __name__ == '__main__':
    sys.exit(main())
