"""``soft-arm-launch NAME``: the whole stack of experiment NAME as separate OS processes.

What ``launch/soft_arm.launch.py`` does on a full ROS 2 install, for machines without the
``launch`` package::

    soft-arm-launch planar_circle --duration 10            # real time, recorded
    soft-arm-launch planar_circle --duration 10 --lockstep # σ per state, as fast as it goes
    soft-arm-launch planar_circle --set gains.kp=[2.0] --no-record

The experiment's parameter files (``config/NAME.yaml`` and its ``arm_file``, arm first)
are given to simulator, controller and trajectory with ``--params-file``; ``--set``
overrides go to all three as ``-p <node>:key:=value`` (node-qualified: a global ``-p``
loses to the files' node sections). The trajectory runs with
``sync_to_state`` (targets stamped on the simulation time axis, x_d(t_k) as the offline
runner), so targets and states share the time axis also in real time, driven by the
simulator's ``/clock`` (100 Hz of sim time), with ``STACK_TARGETS``
(``trajectory.sample_period_s`` = 10 ms): a target every 10 ms, 20 ms ahead, carried to
each state by the controller (a tenth of the target traffic, and the trajectory never
wakes for a state). The offline runner with the same override gives the same σ. The simulator gets ``duration_s`` and
ends the run itself after exactly duration × ``sim.publish_rate_hz`` states, and waits
for ``wait_for_subscribers`` joint_states subscriptions (controller, recorder) and the
trajectory's /clock subscription before its first state. The controller subscribes only
once the recorder listens to its topics, the trajectory only once the controller and the
recorder listen to its targets (``wait_for_nodes``): DDS discovery between two processes
can take seconds, and so the simulator's wait covers the discovery of the whole stack and
all four processes start at once. ``FASTRTPS_DEFAULT_PROFILES_FILE`` is set to
``config/fastdds_discovery.xml`` (unless set already): discovery in ≈ 1.5 s, not up to 5.
The nodes run on SCHED_FIFO (``SCHED_PRIORITY``; where that is not permitted they warn
and run normally; ``--no-realtime`` turns it off). Lockstep adds
``use_sim_time``
(simulator, controller, trajectory), ``lockstep`` (simulator) and ``sync_target``
(controller). The recorder writes ``BAG_DIR/RUN`` (provenance: the
files, the overrides, the experiment name).

Logs of the nodes are streamed with a ``[node]`` prefix. The nodes are stopped with
SIGINT, then SIGTERM, then SIGKILL (``STOP_TIMEOUTS_S``). Exit status: 0, or 1 if a node
failed (a non-zero exit not caused by our SIGINT, or it had to be killed), 2 for a
configuration error (found here, or a node exited with 2). At the end the bag path and, if :mod:`soft_arm_control.analysis.analyze`
is available, the run's tracking metrics are printed.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from soft_arm_sim.core.params import ConfigError, config_dir, experiment_files, load_param_files, \
    parse_overrides

NODES = {   # name → module run with ``python -m``
    'recorder': 'soft_arm_sim.ros.recorder_node',
    'controller': 'soft_arm_control.ros.controller_node',
    'trajectory': 'soft_arm_control.ros.trajectory_node',
    'simulator': 'soft_arm_sim.ros.simulator_node',
}
SIM_TIME_NODES = ('simulator', 'controller', 'trajectory')
STOP_TIMEOUTS_S = (5.0, 3.0)        # wait after SIGINT, then after SIGTERM, before SIGKILL
STARTUP_MARGIN_S = 60.0             # wall time allowed on top of the run for start-up
LOCKSTEP_SLOWDOWN = 20.0            # lockstep may run this many times slower than real time
# the stack samples the target every 10 ms of sim time (the controller carries each sample
# to the states with its feed-forward): a tenth of the target traffic. Offline, the same
# override gives the same σ stream (experiment.run with these params).
STACK_TARGETS = {'trajectory.sample_period_s': 0.01}
# SCHED_FIFO priorities: the loop, then the trajectory, then the recorder (on the normal
# scheduler its receive times, the bag's log times, lag behind the loop); a node that may
# not use SCHED_FIFO warns and runs normally. Real time, 20-s runs: states answered
# before the next one 98.1-98.9 % -> 99.8 % (PM QoS on; the p99 latency 1.1-1.7 -> 0.8 ms).
SCHED_PRIORITY = {'simulator': 20, 'controller': 20, 'trajectory': 10, 'recorder': 5}
# ... and the simulator holds a PM QoS request of 0 µs CPU wake-up latency while it runs
# (realtime.hold_cpu_latency): idle CPUs poll instead of halting. 20-s runs: 95-97 % ->
# 99.6-99.7 % answered in time, state -> sigma latency median 0.67 -> 0.53 ms.
CPU_LATENCY_US = {'simulator': 0}
DDS_PROFILE = 'fastdds_discovery.xml'  # config/: faster Fast DDS discovery (set unless given)
CLEAN_EXIT = {0, -signal.SIGINT, 128 + signal.SIGINT}


def ros_value(value) -> str:
    """A Python value as a ``-p key:=value`` literal (YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        return value or "''"                   # -p key:= (empty) does not parse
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


def stack_params(duration: float, lockstep: bool, record: bool,
                 realtime: bool = True) -> dict[str, dict]:
    """The parameters the stack sets on simulator, controller and trajectory (on top of
    the experiment's files): also used by ``launch/soft_arm.launch.py``. ``realtime``:
    the SCHED_FIFO priorities of :data:`SCHED_PRIORITY` and the PM QoS request of
    :data:`CPU_LATENCY_US`."""
    subscribers = 1 + int(record)                      # controller, recorder
    params = {
        'simulator': {'use_sim_time': lockstep, 'lockstep': lockstep, 'duration_s': duration,
                      'wait_for_subscribers': subscribers,
                      'wait_for_clock_subscribers': 1,             # the trajectory
                      'wait_for_sigma_publishers': 1},             # the controller
        'controller': {'use_sim_time': lockstep, 'sync_target': lockstep,
                       'wait_for_nodes': ['recorder'] if record else ['']},
        'trajectory': {'use_sim_time': lockstep, 'sync_to_state': True,
                       'sync_topic': '/clock', **STACK_TARGETS,
                       'wait_for_nodes': ['controller'] + (['recorder'] if record else [])},
    }
    for node in params:
        params[node]['sched_priority'] = SCHED_PRIORITY[node] if realtime else 0
        params[node]['cpu_latency_us'] = CPU_LATENCY_US.get(node, -1) if realtime else -1
    return params


def node_commands(name: str, duration: float, lockstep: bool = False, record: bool = True,
                  bag_dir: str = 'bags', run_name: str = '', storage: str = 'mcap',
                  overrides: dict | None = None, realtime: bool = True) -> dict[str, list[str]]:
    """``{node: argv}`` of the stack of experiment ``name`` (ConfigError if it is broken)."""
    files = [str(f) for f in experiment_files(name)]
    overrides = dict(overrides or {})
    base = {n: [sys.executable, '-m', NODES[n], '--ros-args'] for n in NODES}
    cmds = {}
    node_params = stack_params(duration, lockstep, record, realtime)
    for n, params in node_params.items():
        # node-qualified (-p node:key:=v): a global -p loses to the files' node sections
        cmds[n] = base[n] + [a for f in files for a in ('--params-file', f)] + \
            [a for k, v in {**overrides, **params, **{k: overrides[k] for k in STACK_TARGETS
                                                      if k in overrides}}.items()
             for a in ('-p', f'{n}:{k}:={ros_value(v)}')]     # --set may change STACK_TARGETS
    if record:
        rec = {'bag_dir': bag_dir, 'run_name': run_name, 'storage': storage,
               'sched_priority': SCHED_PRIORITY['recorder'] if realtime else 0,
               'experiment': Path(str(name)).stem, 'config_files': files,
               'overrides': [f'{k}={json.dumps(v)}' for k, v in overrides.items()] or ['']}
        cmds['recorder'] = base['recorder'] + \
            [a for k, v in rec.items() for a in ('-p', f'{k}:={ros_value(v)}')]
    return {n: cmds[n] for n in NODES if n in cmds}       # start order: recorder first


def _stream(name: str, pipe, out) -> None:
    for line in pipe:
        out.write(f'[{name}] {line}')
        out.flush()


class Stack:
    """The node processes; :meth:`stop` ends them SIGINT → SIGTERM → SIGKILL."""

    def __init__(self, commands: dict[str, list[str]], env: dict, out):
        self.procs: dict[str, subprocess.Popen] = {}
        self.escalated: set[str] = set()
        self.cpu: dict[str, float] = {}
        self._threads = []
        # all at once: the nodes wait for each other over DDS (wait_for_subscribers,
        # wait_for_nodes), so no start order or settling time is needed
        for name, cmd in commands.items():
            self._start(name, cmd, env, out)

    def _start(self, name, cmd, env, out) -> None:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, bufsize=1,
                                start_new_session=True)   # our Ctrl-C is not theirs
        self.procs[name] = proc
        t = threading.Thread(target=_stream, args=(name, proc.stdout, out),
                             daemon=True)
        t.start()
        self._threads.append(t)

    def sample_cpu(self) -> None:
        """user + sys CPU seconds of each live node from /proc (Linux; kept per node, so a
        node's last value is at most one sample old when it exits)."""
        tick = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
        for n, p in self.procs.items():
            try:
                with open(f'/proc/{p.pid}/stat', encoding='ascii') as fh:
                    f = fh.read().rsplit(')', 1)[1].split()
                self.cpu[n] = (int(f[11]) + int(f[12])) / tick
            except (OSError, IndexError, ValueError):
                pass

    def exited(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, names=None) -> None:
        names = [n for n in (list(self.procs) if names is None else names)
                 if n in self.procs and self.procs[n].poll() is None]
        for sig, timeout in ((signal.SIGINT, STOP_TIMEOUTS_S[0]),
                             (signal.SIGTERM, STOP_TIMEOUTS_S[1]), (signal.SIGKILL, 10.0)):
            alive = [n for n in names if self.procs[n].poll() is None]
            if not alive:
                break
            if sig != signal.SIGINT:
                self.escalated.update(alive)
            for n in alive:
                self.procs[n].send_signal(sig)
            deadline = time.monotonic() + timeout
            for n in alive:
                try:
                    self.procs[n].wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for t in self._threads:
            t.join(timeout=1.0)


def launch(name: str, duration: float | None = None, lockstep: bool = False,
           record: bool = True, bag_dir: str = 'bags', run_name: str = '',
           storage: str = 'mcap', overrides: dict | None = None,
           domain_id: int | None = None, analyze: bool = True, out=None,
           realtime: bool = True) -> LaunchResult:
    """Run experiment ``name`` as a process stack (see the module docstring).

    ``duration`` (s of simulation time; None: the experiment's ``experiment.duration_s``;
    0: until Ctrl-C)."""
    out = out or sys.stdout
    files = experiment_files(name)
    if duration is None:
        duration = float(load_param_files(files, 'experiment').get('experiment.duration_s',
                                                                   60.0))
    if duration < 0:
        raise ConfigError(f'--duration must be >= 0 s, got {duration}')
    run_name = run_name or datetime.now().strftime(f'{Path(str(name)).stem}_%Y%m%d_%H%M%S')
    bag = Path(bag_dir) / run_name if record else None
    if bag is not None and bag.exists():
        raise ConfigError(f'--run-name: bag {bag} exists already')
    commands = node_commands(name, duration, lockstep, record, bag_dir, run_name, storage,
                             overrides, realtime)
    env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    xml = config_dir() / DDS_PROFILE
    if xml.is_file():
        env.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', str(xml))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    limit = duration * (LOCKSTEP_SLOWDOWN if lockstep else 1.0) + STARTUP_MARGIN_S
    cpu0 = _children_cpu()
    t0 = time.monotonic()
    stack = Stack(commands, env, out)
    interrupted = False
    try:
        while True:
            done = stack.exited()
            if 'simulator' in done or any(c != 0 for c in done.values()):
                break
            if duration and time.monotonic() - t0 > limit:
                out.write(f'[launch] the run took longer than {limit:.0f} s: stopping\n')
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
    if duration and not interrupted and 'simulator' not in early:
        failed = sorted(set(failed) | {'simulator'})     # it never finished its run
    config_error = any(codes[n] == 2 for n in failed)      # a node rejected its parameters
    result = LaunchResult(code=(2 if config_error else 1) if failed else 0, returncodes=codes, failed=failed, bag=bag,
                          wall_s=wall, cpu_s=_children_cpu() - cpu0,
                          node_cpu_s=dict(stack.cpu))
    out.write(f'[launch] return codes: {codes}' + (f'; FAILED: {failed}' if failed else '')
              + '\n')
    if stack.cpu:
        out.write('[launch] CPU per node (user + sys, s): '
                  + ', '.join(f'{n} {c:.1f}' for n, c in stack.cpu.items()) + '\n')
    if bag is not None:
        out.write(f'[launch] bag: {bag}\n')
        if analyze and (bag / 'metadata.yaml').exists():
            result.metrics = _analyze(bag, out)
    return result


def _children_cpu() -> float:
    import resource
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _analyze(bag: Path, out) -> dict | None:
    """Tracking metrics of the bag via soft_arm_control.analysis.analyze, if it is installed."""
    try:
        from soft_arm_control.analysis.analyze import analyze_bag
    except ImportError:
        return None
    try:
        _, metrics = analyze_bag(bag)
    except Exception as exc:  # noqa: BLE001 - the run happened; say why there are no figures
        out.write(f'[launch] analysis failed: {type(exc).__name__}: {exc}\n')
        return None
    keys = ('rms_error_m', 'ideal_rms_error_m', 'final_error_m', 'converged_after_s',
            'control_rate_hz', 'clamped_fraction', 'diverged')
    shown = {k: metrics[k] for k in keys if k in metrics}
    loop = metrics.get('loop') or {}
    shown.update({f'loop.{k}': loop[k] for k in ('states', 'missed_cycles',
                                                 'latency_median_ms', 'latency_p99_ms',
                                                 'sim_in_time_fraction')
                  if k in loop})
    out.write('[launch] metrics: ' + json.dumps(shown, default=str) + '\n')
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
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='parameter override for every node (YAML value), repeatable')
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
                        realtime=not a.no_realtime)
    except ConfigError as exc:
        print(f'soft-arm-launch: configuration error: {exc}', file=sys.stderr)
        return 2
    return result.code


if __name__ == '__main__':
    sys.exit(main())
