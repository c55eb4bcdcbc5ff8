"""``soft-arm-launch NAME``: the whole stack of experiment NAME as separate OS processes.

What ``launch/soft_arm.launch.py`` does on a full ROS 2 install, for machines without the
``launch`` package; both run the nodes of :func:`~soft_arm_control.bringup.description.describe`::

    soft-arm-launch planar_circle --duration 10            # real time, recorded
    soft-arm-launch planar_circle --duration 10 --lockstep # σ per state, as fast as it goes
    soft-arm-launch planar_circle --set gains.kp=[2.0] --no-record
    soft-arm-launch planar_circle --set simulator:arm.stiffness=[0.06]  # the plant only

The experiment's parameter files (its ``base_files``, then ``config/NAME.yaml``) are given
to simulator, controller and trajectory with ``--params-file``; ``--set key=value`` goes
to all three, ``--set node:key=value`` to one, as ``-p <node>:key:=value`` (node-qualified:
a global ``-p`` loses to the files' node sections). The trajectory runs with
``sync_to_state`` (targets stamped on the simulation time axis, x_d(t_k) as the offline
runner), so targets and states share the time axis also in real time, driven by the
simulator's ``/clock`` (100 Hz of sim time), with ``STACK_TARGETS``
(``trajectory.sample_period_s`` = 10 ms): a target every 10 ms, 20 ms ahead, carried to
each state by the controller (a tenth of the target traffic, and the trajectory never
wakes for a state). The offline runner with the same override gives the same σ. The
simulator gets ``duration_s`` and ends the run itself after exactly duration ×
``sim.publish_rate_hz`` states, and waits for ``wait_for_subscribers`` joint_states
subscriptions (controller, recorder) and the trajectory's /clock subscription before its
first state. The controller subscribes only once the recorder listens to its topics, the
trajectory only once the controller and the recorder listen to its targets
(``wait_for_nodes``): DDS discovery between two processes can take seconds, and so the
simulator's wait covers the discovery of the whole stack and all four processes start at
once. ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set to ``config/fastdds_discovery.xml`` (unless
set already): discovery in ≈ 1.5 s, not up to 5. The nodes run on SCHED_FIFO
(``SCHED_PRIORITY``; where that is not permitted they warn and run normally;
``--no-realtime`` turns it off). Lockstep adds ``use_sim_time`` (simulator, controller,
trajectory), ``lockstep`` (simulator) and ``sync_target`` (controller). The recorder
writes ``BAG_DIR/RUN`` (provenance: the files, the overrides, the experiment name).

Logs of the nodes are streamed with a ``[node]`` prefix. The nodes are stopped with
SIGINT, then SIGTERM, then SIGKILL (``STOP_TIMEOUTS_S``). Exit status: 0; 1 if a node
failed (a non-zero exit not caused by our SIGINT, or it had to be killed; the recorder
too; :func:`~soft_arm_control.bringup.exits.exit_meaning` words it), the analysis of the
bag failed or says the run failed (diverged, stopped early; not after a Ctrl-C), with one
line saying which; 2 for a configuration error (found here, or a node exited with 2). At
the end the bag path and, if :mod:`soft_arm_control.analysis.analyze` is available, the
run's tracking metrics are printed (a failed run's reason first).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from soft_arm_sim.config.params import ConfigError, parse_overrides
from soft_arm_control.bringup.description import NodeSpec, describe
from soft_arm_control.bringup.exits import exit_meaning
from soft_arm_control.bringup.processes import CLEAN_EXIT, Stack, children_cpu

STARTUP_MARGIN_S = 60.0             # wall time allowed on top of the run for start-up
LOCKSTEP_SLOWDOWN = 20.0            # lockstep may run this many times slower than real time


def ros_value(value) -> str:
    """A Python value as a ``-p key:=value`` literal (YAML; a string that YAML would read
    as something else, e.g. ``2024``, ``true`` or empty, is quoted)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        try:
            plain = value != '' and yaml.safe_load(value) == value
        except yaml.YAMLError:
            plain = False
        return value if plain else json.dumps(value)
    return json.dumps(value)


@dataclass
class LaunchResult:
    """Outcome of :func:`launch`: exit ``code``, per-node return codes, the bag (or None),
    the wall time of the run and the user+sys CPU time of the node processes, s."""
    code: int
    returncodes: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    bag: Path | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0
    node_cpu_s: dict = field(default_factory=dict)
    metrics: dict | None = None


def command(spec: NodeSpec) -> list[str]:
    """The argv that runs ``spec``: its files in order, then its parameters node-qualified
    (``-p name:key:=value``: after every file section, so they win)."""
    return [sys.executable, '-m', spec.module, '--ros-args'] + \
        [a for f in spec.params_files for a in ('--params-file', f)] + \
        [a for k, v in spec.params.items() for a in ('-p', f'{spec.name}:{k}:={ros_value(v)}')] + \
        [a for src, dst in spec.remaps for a in ('-r', f'{src}:={dst}')]


def environment(specs: list[NodeSpec], domain_id: int | None = None) -> dict[str, str]:
    """The environment of the node processes: ours, each spec's ``env`` (the same for every
    node), unbuffered uncoloured logs, DDS on localhost unless set, ``domain_id``."""
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    for spec in specs:
        env.update(spec.env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


def node_commands(name: str, duration: float | None = None, lockstep: bool = False,
                  record: bool = True, bag_dir: str = 'bags', run_name: str = '',
                  storage: str = 'mcap', overrides: dict | None = None,
                  realtime: bool = True, trajectory: bool = True) -> dict[str, list[str]]:
    """``{node: argv}`` of the stack of experiment ``name`` in start order (ConfigError if
    it is broken): :func:`command` of each node of
    :func:`~soft_arm_control.bringup.description.describe`."""
    return {spec.name: command(spec) for spec in describe(
        name, lockstep=lockstep, duration=duration, record=record, realtime=realtime,
        run_name=run_name, overrides=overrides, bag_dir=bag_dir, storage=storage,
        trajectory=trajectory)}


def launch(name: str, duration: float | None = None, lockstep: bool = False,
           record: bool = True, bag_dir: str = 'bags', run_name: str = '',
           storage: str = 'mcap', overrides: dict | None = None,
           domain_id: int | None = None, analyze: bool = True, out=None,
           realtime: bool = True, trajectory: bool = True) -> LaunchResult:
    """Run experiment ``name`` as a process stack (see the module docstring).

    ``duration`` (s of simulation time; None: the experiment's ``experiment.duration_s``;
    0: until Ctrl-C)."""
    out = out or sys.stdout
    specs = describe(name, lockstep=lockstep, duration=duration, record=record,
                     realtime=realtime, run_name=run_name, overrides=overrides,
                     bag_dir=bag_dir, storage=storage, trajectory=trajectory)
    sim = next(s for s in specs if s.name == 'simulator')
    duration = sim.params['duration_s']
    rec = next((s for s in specs if s.name == 'recorder'), None)
    bag = Path(bag_dir) / rec.params['run_name'] if rec else None
    if bag is not None and bag.exists():
        raise ConfigError(f'--run-name: bag {bag} exists already')
    env = environment(specs, domain_id)
    limit = duration * (LOCKSTEP_SLOWDOWN if lockstep else 1.0) + STARTUP_MARGIN_S
    cpu0 = children_cpu()
    t0 = time.monotonic()
    stack = Stack({s.name: command(s) for s in specs}, env, out)
    interrupted = late = False
    try:
        while True:
            done = stack.exited()
            if 'simulator' in done or any(c != 0 for c in done.values()):
                break
            if duration and time.monotonic() - t0 > limit:
                out.write(f'[launch] the run took longer than {limit:.0f} s: stopping\n')
                late = True
                break
            stack.sample_cpu()
            time.sleep(0.05)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        wall = time.monotonic() - t0
        early = stack.exited()
        stack.stop([n for n in stack.procs if n != 'recorder'])
        stack.stop(['recorder'])                 # last: it records the others' final words
    codes = {n: p.returncode for n, p in stack.procs.items()}
    failed = sorted(n for n, c in codes.items()
                    if n in stack.escalated or (c not in CLEAN_EXIT if n not in early
                                                else c != 0))
    why = [f'{n} ({"killed" if n in stack.escalated else exit_meaning(codes[n])})' for n in failed]
    if duration and not interrupted and 'simulator' not in early and not failed:
        failed, why = ['simulator'], ['simulator (did not finish its run'
                                      + (f' in {limit:.0f} s)' if late else ')')]
    config_error = any(codes[n] == 2 for n in failed)      # a node rejected its parameters
    result = LaunchResult(code=(2 if config_error else 1) if failed else 0, returncodes=codes,
                          failed=failed, bag=bag, wall_s=wall, cpu_s=children_cpu() - cpu0,
                          node_cpu_s=dict(stack.cpu))
    out.write(f'[launch] return codes: {codes}\n')
    if stack.cpu:
        out.write('[launch] CPU per node (user + sys, s): '
                  + ', '.join(f'{n} {c:.1f}' for n, c in stack.cpu.items()) + '\n')
    if bag is not None:
        out.write(f'[launch] bag: {bag}\n')
        readable = not interrupted or (bag / 'metadata.yaml').exists()
        result.metrics = check_bag(bag, analyze, why, out, codes.get('simulator')) \
            if readable else None
        if (result.metrics or {}).get('failure') and not why and not interrupted:
            why.append(f'the bag: {result.metrics["failure"]}')   # the nodes did not say so
    if why:
        result.code = result.code or 1
        out.write('[launch] FAILED: ' + '; '.join(why) + '\n')
    return result


# what soft-arm-launch prints of the metrics (keys absent from a run are skipped), a failed
# run's reason first: (key of the metrics dict, or loop.<key> of its 'loop' dict; label)
SHOWN_METRICS = (
    ('failure', 'FAILED:'), ('diverged', 'diverged'),
    ('rms_error_m', 'RMS tip error, m'), ('ideal_rms_error_m', 'ideal (26) RMS, m'),
    ('steady_error_median_m', 'steady error median, m'), ('steady_error_p95_m', 'p95, m'),
    ('steady_error_max_m', 'max, m'), ('convergence_time_s', 'below 1 cm after, s'),
    ('final_error_m', 'final error, m'), ('control_rate_hz', 'control rate, Hz'),
    ('clamped_fraction', 'clamped fraction'),
    ('loop.states', 'states'), ('loop.missed_cycles', 'missed cycles'),
    ('loop.latency_median_ms', 'state→σ latency median, ms'),
    ('loop.latency_p99_ms', 'p99, ms'), ('loop.sim_in_time_fraction', 'in time (simulator)'),
    ('loop.states_lost', 'states lost'), ('loop.skipped_total', 'messages skipped'))


def metrics_line(metrics: dict) -> str:
    """``label value, …`` of :data:`SHOWN_METRICS` present in ``metrics``."""
    shown = []
    for key, label in SHOWN_METRICS:
        where, _, sub = key.rpartition('.')
        src = (metrics.get(where) or {}) if where else metrics
        if isinstance(src, dict) and src.get(sub) is not None:
            v = src[sub]
            shown.append(f'{label} {v:.6g}' if isinstance(v, float) else f'{label} {v}')
    return ', '.join(shown)


def check_bag(bag: Path, analyze: bool, why: list[str], out,
              sim_code: int | None = None) -> dict | None:
    """The run's metrics (None without analysis: not asked, or
    :mod:`soft_arm_control.analysis.analyze` not installed), printed; appends to ``why``
    what is wrong (no metadata.yaml, the analysis raised). ``sim_code``: the simulator's
    exit status — 3 (diverged) makes the metrics say so even if its last /diagnostics did
    not reach the bag."""
    if not (bag / 'metadata.yaml').exists():
        why.append(f'the bag {bag} has no metadata.yaml')
        return None
    try:
        from soft_arm_control.analysis.analyze import analyze_bag
    except ImportError:
        return None
    if not analyze:
        return None
    try:
        _, metrics = analyze_bag(bag)
    except Exception as exc:  # noqa: BLE001 - the run happened: say why there are no metrics
        why.append(f'analysis of {bag}: {type(exc).__name__}: {exc}')
        return None
    if sim_code == 3 and not metrics.get('diverged'):
        metrics.update(diverged=True, failure=metrics.get('failure') or 'diverged: the '
                       'simulator exited 3 (its final /diagnostics are not in the bag)')
    out.write('[launch] metrics: ' + metrics_line(metrics) + '\n')
    return metrics


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='soft-arm-launch', description=__doc__.split('\n')[0])
    ap.add_argument('name', help='experiment: config/NAME.yaml or a path')
    ap.add_argument('--duration', type=float, default=None,
                    help='s of simulation time (default: experiment.duration_s; 0: until Ctrl-C)')
    ap.add_argument('--lockstep', action='store_true', help='one σ per state, no wall clock')
    ap.add_argument('--run-name', default='', help='bag folder name (default NAME_date_time)')
    ap.add_argument('--bag-dir', default='bags', help='where the bag folder goes')
    ap.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    ap.add_argument('--no-record', action='store_true', help='do not start the recorder')
    ap.add_argument('--no-trajectory', action='store_true', help='no trajectory node: the '
                    'controller holds the tip until a target comes by hand (ros2 topic pub)')
    ap.add_argument('--set', action='append', default=[], metavar='[NODE:]KEY=VALUE',
                    help='parameter override (YAML value) for every node, or NODE:KEY=VALUE '
                    'for one (simulator, controller, trajectory); repeatable')
    ap.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID of the stack')
    ap.add_argument('--no-realtime', action='store_true',
                    help='run every node on the normal scheduler (no SCHED_FIFO priorities)')
    return ap


def main(argv=None) -> int:
    """Console script ``soft-arm-launch``."""
    a = parser().parse_args(argv)
    try:
        result = launch(a.name, a.duration, a.lockstep, not a.no_record, a.bag_dir,
                        a.run_name, a.storage, parse_overrides(a.set), a.domain_id,
                        realtime=not a.no_realtime, trajectory=not a.no_trajectory)
    except ConfigError as exc:
        print(f'soft-arm-launch: configuration error: {exc}', file=sys.stderr)
        return 2
    return result.code


if __name__ == '__main__':
    sys.exit(main())
