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

from soft_arm_sim.core.arm_model import PLANT_KEY, ArmModel, plant_params
from soft_arm_sim.core.integrator import Divergence, Plant
from soft_arm_sim.core.params import ConfigError, Param, experiment_params, parse_overrides, resolve
from soft_arm_sim.core.sensing import Sensors
from soft_arm_sim.core.synergies import Synergy, actuation_gain

from soft_arm_control.core.adaptation import Adaptation
from soft_arm_control.core.runlog import RunLog
from soft_arm_control.core.targets import Trajectory

EXPERIMENT_PARAMS = [Param('experiment.duration_s', 60.0, 'run length, s', lo=0.0, hi=1e6),
                     Param('experiment.name', '', 'experiment name (set by the loader)')]


KINEMATIC_KEYS = ('arm.type', 'arm.n_links', 'arm.link_length', 'arm.joint_order')


def load(name: str, overrides: dict | None = None, plant: dict | None = None) -> dict:
    """Merged, namespaced parameters of every component of experiment ``name``;
    ``plant``: overrides of the simulated arm only (kept under ``params['plant']``)."""
    merged: dict = {}
    for node in ('experiment', 'trajectory', 'simulator', 'controller'):
        merged.update(experiment_params(name, node, overrides))
    merged['experiment.name'] = str(name)
    if plant:
        merged[PLANT_KEY] = dict(plant)
        plant_params(merged)                       # an unknown namespace fails here
    return merged


def run(params: dict, duration: float | None = None, stop=None) -> RunLog:
    """Run the closed loop; a diverging plant or controller stops the run and says so.

    ``stop(i, t, x, xd) -> bool``, if given, is asked after each control tick i (time t s,
    tip x and target x_d, m); True ends the run there (e.g. a reached target)."""
    return closed_loop(params, duration, stop)[0]


def closed_loop(params: dict, duration: float | None = None, stop=None,
                tick_s: list | None = None) -> tuple[RunLog, Adaptation]:
    """:func:`run`, also returning the control law (its estimates and their history);
    ``tick_s``, if given, receives the wall time of every control-law call, s."""
    pp = plant_params(params)
    arm = ArmModel(pp)                                  # the plant's arm
    plant = Plant(arm, pp)
    actuation = Synergy(arm, pp)                        # τ = S diag(g) σ as the plant applies it
    actuation.set_gain(actuation_gain(pp, arm.m))
    law = Adaptation(ArmModel(params), params)
    sensors = Sensors(arm.n, pp)                        # the law reads q, q̇ measured
    own_tip = not sensors.exact or any(pp.get(k) != params.get(k) for k in KINEMATIC_KEYS)
    traj = Trajectory(arm.m, params)
    if duration is None:
        duration = resolve(EXPERIMENT_PARAMS, params)['experiment.duration_s']
    period = 1.0 / plant.publish_rate_hz
    substeps = int(round(period / plant.h))
    if abs(substeps * plant.h - period) > 1e-9:
        raise ConfigError(f'sim.publish_rate_hz: the control period {period} s must be a whole '
                          f'number of plant steps sim.step_s = {plant.h} s')
    N = int(round(duration / period))
    period_ns = int(round(period * 1e9))       # state stamps k·period, as the simulator
    n, m = arm.n, arm.m
    log = {k: np.zeros((N, d)) for k, d in (('q', n), ('v', n), ('x', m), ('xd', m), ('vd', m),
                                            ('sigma', m), ('tau', n))}
    cond, clamped, t = np.zeros(N), np.zeros(N, dtype=bool), np.arange(N) * period
    diverged, message, i = False, '', 0
    effort = None                         # S σ held over the last period, as joint_states
    try:
        for i in range(N):
            xd, vd, ad = traj.at_state(i * period_ns)
            qm, vm = sensors.measure(i, plant.q, plant.v)
            if tick_s is None:
                cmd = law.command(t[i], qm, vm, xd, vd, ad, effort)
            else:
                t0 = time.perf_counter()
                cmd = law.command(t[i], qm, vm, xd, vd, ad, effort)
                tick_s.append(time.perf_counter() - t0)
            if not cmd.finite:
                raise Divergence(f'controller produced a non-finite σ at t = {t[i]:.4f} s')
            x = arm.tip(plant.q) if own_tip else cmd.x
            J = arm.jacobian(plant.q) if actuation.state_dependent else None
            tau = actuation.matrix(J) @ cmd.sigma
            effort = actuation.nominal(J) @ cmd.sigma
            log['q'][i], log['v'][i], log['x'][i] = plant.q, plant.v, x
            log['xd'][i], log['vd'][i], log['sigma'][i], log['tau'][i] = xd, vd, cmd.sigma, tau
            cond[i], clamped[i] = cmd.cond, cmd.clamped
            if stop is not None and stop(i, t[i], x, xd):
                i += 1
                break
            for _ in range(substeps):
                plant.step(tau)
        else:
            i = N
    except Divergence as exc:
        diverged, message = True, str(exc)
    keep = slice(0, max(i, 1))
    return RunLog(t=t[keep], cond=cond[keep], clamped=clamped[keep], params=dict(params),
                  diverged=diverged, message=message,
                  **{k: v[keep] for k, v in log.items()}), law


def run_and_report(name: str, out: Path, overrides: dict | None = None,
                   duration: float | None = None, figures: bool = True,
                   plant: dict | None = None) -> dict:
    """Run experiment ``name``, write metrics.json, run.npz, adaptation.csv and figures
    into ``out``."""
    params = load(name, overrides, plant)
    t0 = time.perf_counter()
    log, law = closed_loop(params, duration)
    wall = time.perf_counter() - t0
    metrics = log.metrics()
    metrics.update({'experiment': str(name), 'wall_time_s': wall,
                    'integrator': params.get('sim.integrator', 'ros2'),
                    'plant_set': params.get(PLANT_KEY, {}), 'adaptation': law.estimates()})
    out.mkdir(parents=True, exist_ok=True)
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    log.save(out / 'run.npz')
    write_history(law, out / 'adaptation.csv')
    if figures:
        from soft_arm_control.analysis.figures import all_figures
        all_figures(log, out)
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
            args.urdf.write_text(ArmModel(load(args.name, parse_overrides(args.set))).urdf)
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
