"""The scenario matrix: every shipped experiment off the rehearsed path, offline and in the
lockstep stack. Safe before exact: no run may diverge.

``soft-arm-scenarios --out DIR [--duration 60] [--modes offline,lockstep] [--ray ADDRESS]``

Cases: each experiment of :data:`EXPERIMENTS` × each condition of :data:`CONDITIONS` —
the exact model; the plant's K and link mass both +20 % and both −20 % (a model error);
sensor noise on every joint (``sensing.noise_q`` 1e-4 rad, ``sensing.noise_v`` 1e-2 rad/s,
white, seeded) — × each mode: ``offline`` (:func:`~soft_arm_control.studies.experiment.closed_loop`,
on the sweep engine: local processes or Ray) and ``lockstep`` (the four ROS nodes,
:func:`~soft_arm_control.bringup.bringup.launch`, the bag analysed; one at a time). The
controller is the shipped one (identification and supervisor on).

Per run: diverged (and why), the steady median error (:meth:`RunLog.metrics`), for a
``steps`` trajectory the error at the end of every hold (max over holds), the largest |σ|,
and the supervisor's final level. The table goes to ``DIR/scenarios.md`` (printed) and
``DIR/scenarios.csv``.
"""
from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.config.params import ConfigError

from soft_arm_control.studies import experiment, sweep
from soft_arm_sim.config.experiments import load_experiment

EXPERIMENTS = ('planar_circle', 'planar_step', 'spatial_circle', 'spatial_circle_fast')
#: condition: relative plant errors {plant key: factor} and plant-side sensing settings
CONDITIONS = {
    'exact': {},
    'K+20% m+20%': {'arm.stiffness': 1.2, 'arm.link_mass': 1.2},
    'K-20% m-20%': {'arm.stiffness': 0.8, 'arm.link_mass': 0.8},
    'noise': {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2, 'sensing.seed': 1},
}
MODES = ('offline', 'lockstep')


@dataclass
class Outcome:
    """One run of the matrix (errors in m; None where not defined)."""
    experiment: str
    condition: str
    mode: str
    diverged: bool
    message: str
    steady_median_m: float | None
    hold_end_max_m: float | None
    final_error_m: float | None
    max_abs_sigma: float | None
    supervisor: str


def plant_of(params: dict, condition: str) -> dict:
    """The plant overrides of ``condition`` for an experiment's ``params`` (factors applied
    to the model's own values; sensing values as they are)."""
    out = {}
    for key, value in CONDITIONS[condition].items():
        if key.startswith('sensing.'):
            out[key] = value
        else:
            out[key] = (np.asarray(params[key], dtype=float) * value).tolist() \
                if isinstance(params[key], list) else float(params[key]) * value
    return out


def hold_end_errors(params: dict, t: np.ndarray, err: np.ndarray) -> list[float]:
    """|x_d − x| (m) at the last state of every hold of a ``steps`` trajectory."""
    if params.get('trajectory.type') != 'steps':
        return []
    ends = list(params['trajectory.times'][1:]) + [t[-1] + 1e-9]
    out = []
    for end in ends:
        i = int(np.searchsorted(t, end - 1e-9)) - 1
        if 0 <= i < len(t):
            out.append(float(err[i]))
    return out


def summarise(name: str, condition: str, mode: str, params: dict, log, metrics: dict,
              supervisor: str) -> Outcome:
    err = np.linalg.norm(log.xd - log.x, axis=1)
    holds = hold_end_errors(params, log.t, err)
    return Outcome(name, condition, mode, bool(metrics.get('diverged')),
                   str(metrics.get('message') or metrics.get('failure') or ''),
                   metrics.get('steady_error_median_m'), max(holds) if holds else None,
                   float(err[-1]) if len(err) else None, metrics.get('max_abs_sigma'),
                   supervisor)


def run_offline(duration: float, task) -> Outcome:
    """One offline case (a module-level function: the sweep pickles it)."""
    name, condition = task
    params = load_experiment(name)
    params = load_experiment(name, plant=plant_of(params, condition))
    log, _ = experiment.closed_loop(params, duration)
    sv = log.supervisor
    return summarise(name, condition, 'offline', params, log, log.metrics(),
                     f'{sv["supervisor.state"]} ({sv["supervisor.reason"]})')


def run_noise_seed(duration: float, task) -> tuple:
    """(seed, law, diverged, steady median m) of the planar circle under the noise
    condition with sensor seed ``seed``; law 'shipped' (identification and supervisor on)
    or 'paper' (neither)."""
    seed, law = task
    noise = {**CONDITIONS['noise'], 'sensing.seed': seed}
    over = {} if law == 'shipped' else {'adaptation.enabled': False, 'supervisor.enabled': False}
    log, _ = experiment.closed_loop(load_experiment('planar_circle', over, noise), duration)
    return seed, law, bool(log.diverged), log.metrics().get('steady_error_median_m')


def run_lockstep(name: str, condition: str, duration: float, bag_dir: Path,
                 domain_id: int | None = None) -> Outcome:
    """One case through the lockstep stack (the bag analysed)."""
    from soft_arm_control.analysis.analyze import analyze_bag
    from soft_arm_control.bringup.bringup import launch
    params = load_experiment(name)
    overrides = {f'simulator:{k}': v for k, v in plant_of(params, condition).items()}
    run = f'{name}_{condition}'.replace(' ', '_').replace('%', 'pc').replace(',', '')
    Path(bag_dir).mkdir(parents=True, exist_ok=True)
    with open(Path(bag_dir) / f'{run}.log', 'w', encoding='utf-8') as log_file:  # the nodes' logs
        res = launch(name, duration, lockstep=True, bag_dir=str(bag_dir), run_name=run,
                     overrides=overrides, domain_id=domain_id, analyze=False, out=log_file)
    log, metrics = analyze_bag(res.bag)
    ctrl = (metrics.get('loop') or {}).get('diagnostics', {}).get('controller', {})
    sup = f'{ctrl.get("supervisor.state", "?")} ({ctrl.get("supervisor.reason", "?")})'
    if res.code != 0:
        metrics = {**metrics, 'diverged': True,
                   'message': metrics.get('message') or f'stack exit {res.code}: {res.failed}'}
    return summarise(name, condition, 'lockstep', log.params, log, metrics, sup)


def busy_loops(count: int) -> list:
    """``count`` CPU-bound processes at normal priority (stop them with ``.terminate()``)."""
    import multiprocessing as mp
    procs = [mp.get_context('spawn').Process(target=_spin, daemon=True) for _ in range(count)]
    for proc in procs:
        proc.start()
    return procs


def _spin() -> None:
    while True:
        pass


def hand_target(duration: float, target=(0.5, 0.6), bag_dir: Path = Path('bags'),
                run_name: str = 'hand_target', domain_id: int | None = None, busy: int = 0,
                out=None, overrides: dict | None = None):
    """The real-time stack without a trajectory node, one target by hand as
    ``ros2 topic pub --once -w 2 /target`` sends it (once the controller and the recorder
    listen), ``busy`` busy loops beside it; ``overrides`` as ``soft-arm-launch --set``
    (``node:key`` → value). Returns (LaunchResult, RunLog, metrics, error of the tip to the
    target over time, m)."""
    import io
    import threading

    import rclpy
    from geometry_msgs.msg import PointStamped

    from soft_arm_control.analysis.analyze import analyze_bag
    from soft_arm_control.bringup.bringup import launch
    from soft_arm_sim.io import topics
    from soft_arm_sim.ros.qos import STATE_QOS
    result: dict = {}
    out = out or io.StringIO()
    hogs = busy_loops(busy)
    run = threading.Thread(target=lambda: result.update(res=launch(
        'planar_circle', duration, bag_dir=str(bag_dir), run_name=run_name,
        domain_id=domain_id, analyze=False, out=out, trajectory=False, overrides=overrides)))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    node = rclpy.create_node('hand_target', context=ctx)
    pub = node.create_publisher(PointStamped, topics.TARGET, STATE_QOS)
    try:
        run.start()
        while run.is_alive() and pub.get_subscription_count() < 2:
            run.join(0.05)
        msg = PointStamped()
        msg.header.frame_id = topics.BASE_FRAME
        msg.point.x, msg.point.y = (float(c) for c in target)
        pub.publish(msg)
        run.join()
    finally:
        for hog in hogs:
            hog.terminate()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    res = result['res']
    log, metrics = analyze_bag(res.bag)
    return res, log, metrics, np.linalg.norm(log.x - np.asarray(target), axis=1)


def table(rows: list[Outcome]) -> str:
    """The matrix as a markdown table (mm)."""
    mm = (lambda v: '—' if v is None else f'{1e3 * v:.3f}')
    lines = ['| experiment | condition | mode | diverged | steady median mm | hold end max mm '
             '| final mm | max abs σ | supervisor |', '|' + '---|' * 9]
    for r in rows:
        lines.append(f'| {r.experiment} | {r.condition} | {r.mode} | '
                     f'{"**yes** " + r.message[:60] if r.diverged else "no"} | '
                     f'{mm(r.steady_median_m)} | {mm(r.hold_end_max_m)} | {mm(r.final_error_m)} | '
                     f'{"—" if r.max_abs_sigma is None else f"{r.max_abs_sigma:.3g}"} | '
                     f'{r.supervisor} |')
    return '\n'.join(lines)


def run_matrix(duration: float, modes=MODES, experiments=EXPERIMENTS, conditions=None,
               jobs: int = 2, engine: str | None = None, bag_dir: Path = Path('bags'),
               domain_id: int | None = None) -> list[Outcome]:
    """Every case of the matrix (offline on the sweep engine, lockstep one at a time)."""
    bad = [c for c in conditions or () if c not in CONDITIONS]
    if bad:
        raise ConfigError(f'--conditions: unknown {bad}; allowed: {", ".join(CONDITIONS)}')
    cases = [(e, c) for e in experiments for c in (conditions or CONDITIONS)]
    rows: list[Outcome] = []
    if 'offline' in modes:
        rows += sweep.run_tasks(run_offline, cases, duration, jobs, engine, label='offline ')
    if 'lockstep' in modes:
        for e, c in cases:
            rows.append(run_lockstep(e, c, duration, bag_dir, domain_id))
    return rows


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(prog='soft-arm-scenarios', description=__doc__.split('\n')[0])
    ap.add_argument('--out', type=Path, required=True)
    ap.add_argument('--duration', type=float, default=60.0, help='s per run')
    ap.add_argument('--modes', default=','.join(MODES), help='offline,lockstep')
    ap.add_argument('--experiments', default=','.join(EXPERIMENTS))
    ap.add_argument('--conditions', default=','.join(CONDITIONS))
    ap.add_argument('--jobs', type=int, default=2, help='offline: local processes')
    ap.add_argument('--ray', default=None, metavar='ADDRESS', help="offline on Ray ('local', "
                    "'auto', host:port)")
    ap.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID (lockstep)')
    ap.add_argument('--hand-target', type=float, default=0.0, metavar='S', help='instead: '
                    'a hand target held S s in real time beside two busy loops')
    ap.add_argument('--noise-seeds', type=int, default=0, metavar='N', help='instead: the '
                    'planar circle under the noise condition, seeds 0..N-1, shipped vs paper')
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.noise_seeds:
        tasks = [(k, law) for k in range(a.noise_seeds) for law in ('shipped', 'paper')]
        res = sweep.run_tasks(run_noise_seed, tasks, a.duration, a.jobs, a.ray, label='noise ')
        lines = ['| seed | law | diverged | steady median mm |', '|---|---|---|---|']
        lines += [f'| {k} | {law} | {div} | {"—" if med is None else f"{1e3 * med:.3f}"} |'
                  for k, law, div, med in res]
        (a.out / 'noise_seeds.md').write_text('\n'.join(lines) + '\n')
        print('\n'.join(lines))
        return 1 if any(r[2] for r in res) else 0
    if a.hand_target:
        res, log, metrics, err = hand_target(a.hand_target, bag_dir=a.out / 'bags',
                                             domain_id=a.domain_id, busy=2)
        ctrl = metrics['loop']['diagnostics'].get('controller', {})
        print(f'hand target {a.hand_target:g} s, two busy loops: exit {res.code}, diverged '
              f'{metrics["diverged"]}, final error {err[-1]:.3g} m, max over the last '
              f'10 s {err[log.t > log.t[-1] - 10].max():.3g} m, in time '
              f'{metrics["loop"].get("sim_in_time_fraction")}, supervisor '
              f'{ctrl.get("supervisor.state")} ({ctrl.get("supervisor.reason")})')
        return 0 if res.code == 0 and not metrics['diverged'] and err[-1] <= 1e-3 else 1
    try:
        rows = run_matrix(a.duration, a.modes.split(','), a.experiments.split(','),
                          a.conditions.split(','), jobs=a.jobs, engine=a.ray, bag_dir=a.out / 'bags',
                          domain_id=a.domain_id)
    except ConfigError as exc:
        print(f'soft-arm-scenarios: configuration error: {exc}', file=sys.stderr)
        return 2
    text = table(rows)
    (a.out / 'scenarios.md').write_text(text + '\n')
    with open(a.out / 'scenarios.csv', 'w', newline='', encoding='utf-8') as fh:
        w = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
        w.writeheader()
        w.writerows(asdict(r) for r in rows)
    print(text)
    bad = [r for r in rows if r.diverged]
    print(f'{len(bad)} of {len(rows)} runs diverged', file=sys.stderr)
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
