"""Offline closed loop — the ROS stack's loop without ROS (no rclpy import).

``soft-arm-experiment NAME --out DIR`` runs experiment ``config/NAME.yaml`` the way the
nodes do: the controller computes σ once per published state (``sim.publish_rate_hz``),
the simulator holds τ = Sσ (zero-order hold) over ``sim.step_s`` plant steps. It writes
``DIR/metrics.json``, ``DIR/run.npz`` (the :class:`RunLog`) and the figures.

Model error: ``--plant-set KEY=VALUE`` (repeatable) gives the *simulated arm* a value
while the controller keeps its model, e.g. ``--plant-set arm.stiffness=[0.06]`` (K +20 %)
or ``--plant-set actuation.gain=[1.1,0.9]`` (the plant applies τ = S diag(g) σ). The tip
is the plant's. With ``adaptation.enabled`` (the shipped experiments) the controller
identifies the plant online (:mod:`soft_arm_control.core.adaptation`); its estimates go
into ``metrics.json`` (``adaptation``) and ``DIR/adaptation.csv`` (one row per refit).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.arm.arm_model import JOINT_KEYS, PLANT_KEY, ArmModel, plant_params
from soft_arm_sim.plant.engines import without_engine
from soft_arm_sim.plant.integrator import Divergence
from soft_arm_sim.plant.sim_loop import plant_loop
from soft_arm_sim.config.experiments import EXPERIMENT_PARAMS, KINEMATIC_KEYS, load_experiment
from soft_arm_sim.config.params import ConfigError, parse_overrides, resolve

from soft_arm_control.core.adaptation import Adaptation
from soft_arm_control.core.control_loop import ControllerLoop
from soft_arm_control.core.estimation import controller_params, couple, \
    estimation_errors, estimator_for
from soft_arm_control.core.runlog import RunLog
from soft_arm_control.core.targets import Trajectory

def run(params: dict, duration: float | None = None, stop=None) -> RunLog:
    """Run the closed loop; a diverging plant or controller stops the run and says so.

    ``stop(i, t, x, xd) -> bool``, if given, is asked after each control tick i (time t s,
    tip x and target x_d, m); True ends the run there (e.g. a reached target)."""
    return closed_loop(params, duration, stop)[0]


def closed_loop(params: dict, duration: float | None = None, stop=None,
                tick_s: list | None = None) -> tuple[RunLog, Adaptation]:
    """:func:`run`, also returning the control law (its estimates and their history);
    ``tick_s``, if given, receives the wall time of every control-law call, s.

    The stack's route without ROS: the simulator's :class:`SimLoop` (τ = S σ held over
    each period, the effort it reports) and the controller's :class:`ControllerLoop`
    (validation, target sync, the law under the supervisor, the identification), fed the
    samples the trajectory node would publish (every ``trajectory.sample_period_s``, or
    one per state)."""
    pp = plant_params(params)
    sim = plant_loop({k: v for k, v in pp.items() if k not in ('max_steps', 'duration_s')})
    plant, arm = sim.plant, sim.arm                     # the plant's arm, τ = S diag(g) σ
    loop = ControllerLoop(ArmModel(params), controller_params(without_engine(params), pp))
    if set(arm.joint_names) != set(loop.arm.joint_names):       # (their order may differ)
        raise ConfigError(f'the plant has {arm.n} joints, the controller\'s model '
                          f'{loop.arm.n}: the keys that set the joints ({", ".join(JOINT_KEYS)}) '
                          'go to both (--set), not to the plant only')
    est = estimator_for(loop.arm, params, pp)           # None: the law reads the sensors
    couple(est, loop.law)                               # its innovations gate the refits
    own_tip = plant.own_tip or not sim.sensors.exact or \
        any(pp.get(k) != params.get(k) for k in KINEMATIC_KEYS) or \
        loop.law.controller.output is not None         # the law's x is another output
    traj = Trajectory(arm.m, params)
    if duration is None:
        duration = resolve(EXPERIMENT_PARAMS, params)['experiment.duration_s']
    N = int(round(duration / sim.period))
    n, m = arm.n, arm.m
    log = {k: np.zeros((N, d)) for k, d in (('q', n), ('v', n), ('x', m), ('xd', m), ('vd', m),
                                            ('sigma', m), ('tau', n), ('qe', n), ('ve', n))}
    cond, clamped, t = np.zeros(N), np.zeros(N, dtype=bool), np.arange(N) * sim.period
    diverged, message, i = False, '', 0
    names, fed = tuple(arm.joint_names), -1             # the newest target sample fed, ns
    got: list = []
    try:
        for i in range(N):
            stamp = sim.stamp_ns(i)
            fed = feed_targets(loop, traj, stamp, fed)
            q, v = plant.q.copy(), plant.v.copy()                  # true, logged
            if est is None:
                qm, vm = sim.measured()                            # what the law reads
            else:
                for reading in sim.readings():
                    est.add(reading)
                qm, vm = est.step(stamp, sim.tau_held)             # ... or the estimate
                log['qe'][i], log['ve'][i] = qm, vm
            bad = loop.on_state(names, qm.copy(), vm.copy(), stamp, sim.tau_held, got.append)
            if bad is not None:
                raise Divergence(f'controller refused the state at t = {t[i]:.4f} s: {bad[1]}')
            ans = got.pop()
            cmd = ans.command
            if tick_s is not None:
                tick_s.append(ans.compute_s)
            if not cmd.finite:
                raise Divergence(f'controller produced a non-finite σ at t = {t[i]:.4f} s')
            x = sim.tip() if own_tip else cmd.x                    # the plant's own tip
            sim.command(cmd.sigma)
            log['q'][i], log['v'][i], log['x'][i] = q, v, x
            log['xd'][i], log['sigma'][i], log['tau'][i] = ans.xd, cmd.sigma, sim.tau
            log['vd'][i] = 0.0 if ans.vd is None else ans.vd
            cond[i], clamped[i] = cmd.cond, cmd.clamped
            if stop is not None and stop(i, t[i], x, ans.xd):
                i += 1
                break
            sim.next_state()
        else:
            i = N
    except Divergence as exc:
        diverged, message = True, str(exc)
    keep = slice(0, max(i, 1))
    estimate = {k: log.pop(k)[keep] for k in ('qe', 've')}
    run_log = RunLog(t=t[keep], cond=cond[keep], clamped=clamped[keep], params=dict(params),
                     diverged=diverged, message=message, **{k: v[keep] for k, v in log.items()})
    run_log.supervisor = loop.supervisor.values()
    run_log.counts = {**loop.count, 'plant_late_periods': sim.late.count}
    run_log.estimate = None if est is None else estimate          # q̂, q̂̇ per state
    run_log.estimation = None if est is None else {
        **estimation_errors(run_log, estimate['qe'], estimate['ve'], loop.arm),
        **est.values()}
    return run_log, loop.law


def feed_targets(loop: ControllerLoop, traj: Trajectory, stamp: int, fed: int) -> int:
    """Give ``loop`` the target samples the trajectory node has published by state
    ``stamp`` (ns): the sample at the stamp itself, or every grid sample jΔ up to one
    period past it (t_0 = 0, as the stack's trajectory). Returns the newest stamp fed."""
    period = traj.period_ns
    due = [stamp] if not period else range(0 if fed < 0 else fed + period,
                                           traj.grid_point(stamp) + period + 1, period)
    for s in due:
        x, v, a = traj.sample(s * 1e-9)
        for kind, vec in (('v', v), ('a', a), ('x', x)):
            loop.on_target(kind, s, 'base', vec, 'target', None)
        fed = s
    return fed


def run_and_report(name: str, out: Path, overrides: dict | None = None,
                   duration: float | None = None, figures: bool = True,
                   plant: dict | None = None) -> dict:
    """Run experiment ``name``, write metrics.json, run.npz, adaptation.csv and figures
    into ``out``."""
    params = load_experiment(name, overrides, plant)
    t0 = time.perf_counter()
    log, law = closed_loop(params, duration)
    wall = time.perf_counter() - t0
    metrics = log.metrics()
    metrics.update({'experiment': str(name), 'wall_time_s': wall,
                    'integrator': params.get('sim.integrator', 'ros2'),
                    'engine': plant_params(params).get('sim.engine', 'prb'),
                    'plant_set': params.get(PLANT_KEY, {}), 'adaptation': law.estimates(),
                    'supervisor': log.supervisor, 'estimation': log.estimation})
    out.mkdir(parents=True, exist_ok=True)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    log.save(out / 'run.npz')
    write_history(law, out / 'adaptation.csv')
    if figures:
        from soft_arm_control.analysis.figures import all_figures
        all_figures(log, out)
        if log.estimate is not None:
            from soft_arm_control.analysis.estimation_figure import estimation_figure
            estimation_figure(log, log.estimate['qe'], log.estimate['ve'], ArmModel(params),
                              out / 'estimation.png')
    return metrics


def write_history(law: Adaptation, path: Path) -> None:
    """The law's refits as CSV: t (s), applied (0/1), then every value of its estimate."""
    names = [f'{k}_{i}' for k, v in law.values().items() for i in range(len(v))]
    with open(path, 'w', encoding='utf-8') as fh:
        fh.write('# online identification (soft_arm_control.core.adaptation): stiffness '
                 'N*m/rad, damping N*m*s/rad, link_scale and gain relative\n')
        fh.write(','.join(['t_s', 'applied'] + names) + '\n')
        for t, applied, x in law.history:
            vals = np.concatenate(list(law.values(x).values()))
            fh.write(','.join([f'{t:.6f}', str(int(applied))] + [f'{v:.9g}' for v in vals])
                     + '\n')


def main(argv=None) -> int:
    one_blas_thread_or_say()                 # small matrices: one BLAS thread
    ap = argparse.ArgumentParser(prog='soft-arm-experiment', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('name', help='experiment: a config/<name>.yaml or a path')
    ap.add_argument('--out', type=Path, required=True, help='output folder')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a parameter, e.g. synergy.family=identity (repeatable)')
    ap.add_argument('--plant-set', action='append', default=[], metavar='KEY=VALUE',
                    help='give the simulated arm only a value (model error), e.g. '
                    'arm.stiffness=[0.06] or actuation.gain=[1.1,0.9] (repeatable)')
    ap.add_argument('--duration', type=float, help='override experiment.duration_s, s')
    ap.add_argument('--no-figures', action='store_true')
    ap.add_argument('--urdf', type=Path, metavar='PATH',
                    help='also write the URDF of the experiment\'s arm (robot_description)')
    args = ap.parse_args(argv)
    try:
        if args.urdf:
            args.urdf.parent.mkdir(parents=True, exist_ok=True)
            args.urdf.write_text(ArmModel(load_experiment(args.name, parse_overrides(args.set))).urdf)
        metrics = run_and_report(args.name, args.out, parse_overrides(args.set), args.duration,
                                 not args.no_figures, parse_overrides(args.plant_set))
    except ConfigError as exc:
        print(f'soft-arm-experiment: configuration error: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(metrics, indent=2))
    if metrics['diverged']:
        print(f'soft-arm-experiment: run diverged: {metrics.get("message")}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
