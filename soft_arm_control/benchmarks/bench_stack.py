"""``soft-arm-bench-stack``: figures of the process stack (prints, asserts nothing).

Runs ``soft-arm-launch planar_circle`` (``--experiment``) in real time and in lockstep (recorder on) for
``--duration`` s and prints per run: the fraction of states answered by a σ before the
next state and the state → σ latency (median / p99, ms) from the simulator's
/diagnostics and from the bag's log times, the RMS tip error, and the CPU of the stack
(user + sys of the node processes / wall: % of one core and of both cores). Then two
bare-rclpy floors (:mod:`~soft_arm_control.benchmarks.bench_floor`): the round-trip latency of a 40-joint
JointState between two processes, and the real-time loop without physics.
Numbers measured on a shared, loaded machine are noisy.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from soft_arm_control.benchmarks.bench_floor import paced_floor, rclpy_floor, responder_cpu
from soft_arm_control.bringup.bringup import launch
from soft_arm_control.bringup.description import STACK_TARGETS
from soft_arm_sim.config.experiments import load_experiment


def report(label: str, res, duration: float, offline_rms: float | None = None) -> float | None:
    m = res.metrics or {}
    loop = m.get('loop') or {}
    states = loop.get('states') or 0
    answered = (states - 1 - loop.get('missed_cycles', 0)) / max(states - 1, 1) if states else None
    in_time = loop.get('sim_in_time_fraction')                   # of one /diagnostics
    cores = os.cpu_count() or 1
    cpu = 100.0 * res.cpu_s / max(res.wall_s, 1e-9)
    print(f'{label}: exit {res.code}, {duration:g} s sim in {res.wall_s:.1f} s wall (start-up '
          f'included), bag {res.bag}')
    if res.bag is not None:
        from soft_arm_sim.io.bag_reader import iter_raw
        logs = [t for *_, t, _ in iter_raw(res.bag, ['joint_states'])]
        if logs:
            print(f'  the loop: first → last state in {(max(logs) - min(logs)) * 1e-9:.1f} s wall '
                  '(recorder log times)')
    print(f'  states {states}; answered before the next state: simulator /diagnostics '
          + (f'{100 * in_time:.1f} %' if in_time is not None else 'n/a')
          + ', bag log times (includes the recorder\'s own lag) '
          + (f'{100 * answered:.1f} %' if answered is not None else 'n/a'))
    print(f'  state→σ latency, simulator /diagnostics: median '
          f'{loop.get("sim_latency_median_ms")} ms, p99 {loop.get("sim_latency_p99_ms")} ms')
    print(f'  state→σ latency, bag log times: median {loop.get("latency_median_ms")} ms, '
          f'p99 {loop.get("latency_p99_ms")} ms')
    print(f'  RMS tip error {m.get("rms_error_m")} m (ideal (26): {m.get("ideal_rms_error_m")} m'
          + (f'; offline runner {offline_rms} m, ratio {m["rms_error_m"] / offline_rms:.6f}'
             if offline_rms and m.get('rms_error_m') is not None else '') + ')')
    print(f'  CPU of the stack: {cpu:.0f} % of one core, {cpu / cores:.0f} % of {cores} cores; '
          'per node (s): ' + ', '.join(f'{n} {c:.1f}' for n, c in res.node_cpu_s.items()))
    return ratios(m, res, states)


def ratios(m: dict, res, states: int) -> float | None:
    """The figures issue "Real-time headroom" sets targets for, measured in this run;
    returns the law's median compute, ms."""
    ctrl = ((m.get('loop') or {}).get('diagnostics') or {}).get('controller') or {}
    law_ms = ctrl.get('median_compute_ms')
    cpu_ms = 1e3 * res.node_cpu_s.get('controller', float('nan')) / max(states, 1)
    stack = sum(res.node_cpu_s.values()) / max(m.get('duration_s') or res.wall_s, 1e-9)
    print(f'  controller CPU per state (start-up included) {cpu_ms:.3f} ms, the law\'s median compute '
          f'{law_ms if law_ms is None else round(law_ms, 3)} ms: ratio '
          + (f'{cpu_ms / law_ms:.2f} (target ≤ 1.5)' if law_ms else 'n/a'))
    print(f'  the stack: {100 * stack:.0f} % of one core per second of simulation (target ≤ 70 %); '
          f'steady median / p95 {m.get("steady_error_median_m")} / '
          f'{m.get("steady_error_p95_m")} m')
    return law_ms


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='soft-arm-bench-stack', description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=60.0, help='s of simulation time per run')
    ap.add_argument('--bag-dir', default=None, help='bags go here (default: a temp folder)')
    ap.add_argument('--floor-count', type=int, default=2000, help='round trips of the floor')
    ap.add_argument('--floor-compute-us', type=float, default=150.0,
                    help="busy work of the real-time floor's responder, µs (the controller's "
                    'median tick)')
    ap.add_argument('--experiment', default='planar_circle',
                    help='experiment to run (e.g. spatial_circle_fast, n = 40)')
    ap.add_argument('--no-realtime', action='store_true',
                    help='the stack without SCHED_FIFO priorities (soft-arm-launch --no-realtime)')
    a = ap.parse_args(argv)
    bag_dir = a.bag_dir or tempfile.mkdtemp(prefix='soft_arm_bench_')
    stamp = time.strftime('%Y%m%d_%H%M%S')
    code, law_ms = 0, None
    from soft_arm_control.studies import experiment         # the same config offline
    offline_rms = experiment.run({**load_experiment(a.experiment), **STACK_TARGETS},
                                 a.duration).metrics()['rms_error_m']
    for label, lockstep in (('real time', False), ('lockstep', True)):
        res = launch(a.experiment, a.duration, lockstep=lockstep, bag_dir=bag_dir,
                     realtime=not a.no_realtime,
                     run_name=f'bench_{"lockstep" if lockstep else "realtime"}_{stamp}',
                     out=open(os.devnull, 'w'))
        got = report(label, res, a.duration, offline_rms)
        law_ms = law_ms if lockstep else got                 # the real-time run's
        code = code or res.code
    med, p99 = rclpy_floor(a.floor_count)
    print(f'bare rclpy floor, 40-joint JointState round trip between two processes: '
          f'median {med:.3f} ms, p99 {p99:.3f} ms ({a.floor_count} round trips)')
    if not a.no_realtime:
        f = paced_floor(int(a.duration * 1000), compute_s=a.floor_compute_us * 1e-6)
        print(f'bare rclpy floor of the real-time loop (1 kHz 20-joint JointState, an answer '
              f'after {a.floor_compute_us:g} µs of busy work, a 10-ms taker of both, SCHED_FIFO,'
              f' no physics): answered before the next state {100 * f["in_time"]:.1f} %, '
              f'latency median {f["latency_median_ms"]:.3f} ms, p99 {f["latency_p99_ms"]:.3f} ms')
    cpu = responder_cpu(min(int(a.duration * 1000), 10000))
    print(f'bare rclpy floor of the controller\'s CPU: a responder taking a 20-joint '
          f'JointState and publishing a 2-float answer, no law, uses {cpu:.3f} ms per state'
          + (f' = {cpu / law_ms:.2f} × the law\'s median compute of the real-time run '
             f'({law_ms:.3f} ms): the target of 1.5 × leaves {1.5 * law_ms - law_ms:.3f} ms '
             'beside the law' if law_ms else ''))
    print('(shared machine: timings are noisy)')
    return code


if __name__ == '__main__':
    sys.exit(main())
