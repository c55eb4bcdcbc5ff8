"""The soft_arm stack as data: its nodes, their parameter files, parameters and environment.

One description, two consumers, so that they cannot drift:

* ``soft-arm-launch`` (:mod:`~soft_arm_control.bringup.bringup`): one OS process per node,
  ``python -m MODULE --ros-args --params-file F… -p NAME:KEY:=VALUE…``;
* ``launch/soft_arm.launch.py``: ``launch_ros.actions.Node(package='soft_arm',
  executable=EXECUTABLE, name=NAME, namespace=…, parameters=[F…, PARAMS],
  additional_env=ENV)`` (launch_ros writes PARAMS under the node's own name, as ``-p NAME:``).

Both give a node its experiment's files (:func:`~soft_arm_sim.config.params.experiment_files`:
the base files, then the experiment), then :attr:`NodeSpec.params` node-qualified, so that
they beat every section of the files (rcl applies a section at its first appearance, and
the node's own name appears last). :attr:`NodeSpec.params` holds, in rising precedence: the
``--set`` overrides (``key=value`` for every node, ``node:key=value`` for one), the stack's
own parameters (:func:`stack_params`), and the ``--set`` values of :data:`STACK_TARGETS`.
rclpy-free.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Mapping

from soft_arm_sim.config.params import ConfigError, config_dir, resolve
from soft_arm_sim.config.param_files import experiment_files, load_param_files, node_overrides

NODES = {   # name → (console script of setup.py, module run with ``python -m``), start order
    'recorder': ('recorder', 'soft_arm_sim.recording.recorder_node'),
    'controller': ('controller', 'soft_arm_control.ros.controller_node'),
    'estimator': ('estimator', 'soft_arm_control.ros.estimator_node'),
    'trajectory': ('trajectory', 'soft_arm_control.ros.trajectory_node'),
    'simulator': ('simulator', 'soft_arm_sim.ros.simulator_node'),
}
CONFIGURED = ('controller', 'trajectory', 'simulator')   # the nodes given the experiment's files
# ... and the state estimator, when the plant's sensing is not exact full state
# (:func:`estimator_params`): in the controller's process (``estimator.host: controller``)
# or as a node of its own, whose output the controller reads through this remap.
ESTIMATED = 'estimator'
ESTIMATOR_REMAP = (('joint_states', 'joint_states/estimated'),)
DATASHEET = ('sensing.', 'sim.initial_q')
# the stack samples the target every 10 ms of sim time (the controller carries each sample
# to the states with its feed-forward): a tenth of the target traffic. Offline, the same
# override gives the same σ stream (experiment.run with these params).
STACK_TARGETS = {'trajectory.sample_period_s': 0.01}
# SCHED_FIFO priorities: the loop, then the trajectory, then the recorder (on the normal
# scheduler its receive times, the bag's log times, lag behind the loop); a node that may
# not use SCHED_FIFO warns and runs normally (measurements: docs/realtime.md).
SCHED_PRIORITY = {'simulator': 20, 'controller': 20, 'estimator': 20, 'trajectory': 10,
                  'recorder': 5}
# In lockstep the loop never idles: a recorder below it starves and the publishers' history
# overflows. There the recorder, which sleeps between its 10-ms takes, runs above the loop.
LOCKSTEP_RECORDER_PRIORITY = 25
# ... and the simulator holds a PM QoS request of 0 µs CPU wake-up latency while it runs
# (realtime.hold_cpu_latency): idle CPUs poll instead of halting (docs/realtime.md).
CPU_LATENCY_US = {'simulator': 0}
# ... and, with two CPUs or more, the simulator and the controller on a CPU each (the last
# two this process may use), the others anywhere: no loop migrates onto the other's core
# (docs/realtime.md).
CPU_PIN = {'simulator': -1, 'controller': -2}
DDS_PROFILE = 'fastdds_discovery.xml'   # config/: faster discovery of processes started together
DDS_PROFILE_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'   # set to it unless set already
# ... and with it: the profile alone decides where DDS listens (127.0.0.1 only). For the
# LOCALHOST range rmw_fastrtps appends transports without an allowlist (0.0.0.0 and the
# host's address); ROS_LOCALHOST_ONLY=1 is that range too (docs/reliability.md).
DDS_RANGE_ENV = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}


@dataclass(frozen=True)
class NodeSpec:
    """One node of the stack: ROS ``name``, console script ``executable``, ``module`` (run
    with ``python -m``), ``params_files`` (``--params-file``, in order), ``params`` (given
    after the files, node-qualified: ``{dotted_key: value}``), ``env`` (set for the node),
    ``remaps`` ((from, to) topic remappings, ``-r from:=to``)."""
    name: str
    executable: str
    module: str
    params_files: tuple[str, ...] = ()
    params: dict[str, Any] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    remaps: tuple[tuple[str, str], ...] = ()


def stack_params(duration: float, lockstep: bool, record: bool,
                 realtime: bool = True, trajectory: bool = True) -> dict[str, dict]:
    """The parameters the stack sets on simulator, controller and trajectory (on top of
    the experiment's files). ``realtime``: the SCHED_FIFO priorities of
    :data:`SCHED_PRIORITY`, the PM QoS request of :data:`CPU_LATENCY_US` and the CPUs of
    :data:`CPU_PIN`;
    ``trajectory`` False: no trajectory node (targets by hand), none to wait for."""
    subscribers = 1 + int(record)                      # controller, recorder
    params = {
        'simulator': {'use_sim_time': lockstep, 'lockstep': lockstep, 'duration_s': duration,
                      'wait_for_subscribers': subscribers,
                      'wait_for_clock_subscribers': int(trajectory),   # the trajectory
                      'wait_for_sigma_publishers': 1,              # the controller
                      'sigma_source': 'controller'},
        'controller': {'use_sim_time': lockstep, 'sync_target': lockstep,
                       'wait_for_nodes': ['recorder'] if record else ['']},
        'estimator': {'use_sim_time': lockstep, 'sync': lockstep,
                      'wait_for_nodes': ['controller']},
        'trajectory': {'use_sim_time': lockstep, 'sync_to_state': True,
                       'sync_topic': '/clock', **STACK_TARGETS,
                       'wait_for_nodes': ['controller'] + (['recorder'] if record else [])},
    }
    cpus = sorted(os.sched_getaffinity(0))
    for node in params:
        params[node]['sched_priority'] = SCHED_PRIORITY[node] if realtime else 0
        params[node]['cpu_latency_us'] = CPU_LATENCY_US.get(node, -1) if realtime else -1
        if realtime and node in CPU_PIN and len(cpus) >= 2:
            params[node]['cpu_affinity'] = [cpus[CPU_PIN[node]]]
    return params


def experiment_duration(files) -> float:
    """``experiment.duration_s`` of the experiment's files, s (60 if none)."""
    return float(load_param_files(files, 'experiment').get('experiment.duration_s', 60.0))


def check_overrides(overrides: Mapping[str, Any] | None) -> None:
    """ConfigError unless every ``node:key`` override names a node of :data:`CONFIGURED`."""
    for key in overrides or {}:
        node, sep, bare = str(key).rpartition(':')
        if sep and (node not in CONFIGURED + (ESTIMATED,) or not bare):
            raise ConfigError(f'override {key}=…: expected key=value or NODE:key=value with '
                              f'NODE one of {", ".join(CONFIGURED + (ESTIMATED,))}')


def dds_env(folder: Path, environ: Mapping[str, str]) -> dict[str, str]:
    """The Fast DDS profile of ``folder`` unless the environment names one, and with it
    :data:`DDS_RANGE_ENV` (``ROS_LOCALHOST_ONLY`` 0 if ``environ`` has it 1): the profile
    keeps discovery and data on 127.0.0.1 by itself, and the LOCALHOST range would add
    sockets on every interface to it. ``{}`` if ``folder`` has no profile."""
    xml = Path(folder) / DDS_PROFILE
    if not xml.is_file() or DDS_PROFILE_ENV in environ:
        return {}
    env = {DDS_PROFILE_ENV: str(xml), **DDS_RANGE_ENV}
    if environ.get('ROS_LOCALHOST_ONLY') == '1':
        env['ROS_LOCALHOST_ONLY'] = '0'
    return env


#: One BLAS thread per node: the nodes' matrices are small (n ≤ 40), and a multi-threaded
#: BLAS spins its worker threads, at the node's SCHED_FIFO priority, against the other
#: real-time nodes (docs/realtime.md).
BLAS_ENV = {k: '1' for k in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS')}


def blas_env(environ: Mapping[str, str]) -> dict[str, str]:
    """:data:`BLAS_ENV` for the keys the environment does not set itself."""
    return {k: v for k, v in BLAS_ENV.items() if k not in environ}


def describe(experiment: str | os.PathLike, *, lockstep: bool = False,
             duration: float | None = None, record: bool = True, realtime: bool = True,
             run_name: str = '', overrides: Mapping[str, Any] | None = None,
             bag_dir: str = 'bags', storage: str = 'mcap', config: str | os.PathLike | None = None,
             environ: Mapping[str, str] | None = None, trajectory: bool = True
             ) -> list[NodeSpec]:
    """The nodes of the stack of ``experiment`` (a name in ``config`` or a path), in start
    order; ConfigError if the experiment or an override is broken.

    ``duration``: s of simulation time (None: the experiment's ``experiment.duration_s``;
    0: until stopped). ``run_name``: the bag folder in ``bag_dir`` (default
    ``<experiment>_<date>_<time>``). ``config``: the folder of the parameter files and
    the DDS profile (default :func:`~soft_arm_sim.config.params.config_dir`). ``environ``:
    the environment the stack starts from (default ``os.environ``). ``trajectory`` False:
    no trajectory node — the controller holds the tip until a target comes by hand.
    """
    folder = Path(config) if config is not None else config_dir()
    files = tuple(str(f) for f in experiment_files(experiment, folder))
    duration = experiment_duration(files) if duration is None else float(duration)
    if duration < 0:
        raise ConfigError(f'duration must be >= 0 s, got {duration}')
    check_overrides(overrides)
    overrides = dict(overrides or {})
    check_same_joints(files, overrides)
    stem = Path(str(experiment)).stem
    run_name = run_name or datetime.now().strftime(f'{stem}_%Y%m%d_%H%M%S')
    environ = os.environ if environ is None else environ
    env = {**dds_env(folder, environ), **blas_env(environ)}
    own = stack_params(duration, lockstep, record, realtime, trajectory)
    specs = []
    if record:
        specs.append(NodeSpec('recorder', *NODES['recorder'], env=env, params={
            'bag_dir': bag_dir, 'run_name': run_name, 'storage': storage,
            'sched_priority': (LOCKSTEP_RECORDER_PRIORITY if lockstep else
                               SCHED_PRIORITY['recorder']) if realtime else 0,
            'experiment': stem, 'config_files': list(files),
            'overrides': [f'{k}={json.dumps(v)}' for k, v in overrides.items()] or ['']}))
    filt = estimator_params(files, overrides)
    hosted = filt is not None and filt['estimator.host'] == 'controller'
    for name in CONFIGURED if trajectory else ('controller', 'simulator'):
        mine = node_overrides(overrides, name)
        params = {**mine, **own[name], **{k: mine[k] for k in STACK_TARGETS if k in mine}}
        remaps = ()
        if name == 'controller' and hosted:           # the filter in the controller's process
            params = {**{k: v for k, v in filt.items() if k != 'estimator.host'}, **params,
                      'estimator.enabled': 'true'}
        elif name == 'controller' and filt is not None:
            # the identification on the estimate applies an estimate only on the filter's
            # innovations (core.estimation.couple), which another process does not share
            params['adaptation.enabled'] = False
            remaps = ESTIMATOR_REMAP
        specs.append(NodeSpec(name, *NODES[name], params_files=files, params=params, env=env,
                              remaps=remaps))
        if name == 'controller' and filt is not None and not hosted:
            specs.append(NodeSpec(ESTIMATED, *NODES[ESTIMATED], params_files=files, env=env,
                                  params={**filt, **own[ESTIMATED]}))
    return specs


def check_same_joints(files, overrides: Mapping[str, Any]) -> None:
    """ConfigError unless the simulator and the controller agree on the keys that set
    the joints (a plant of 100 joints would have every state refused, and a lockstep run
    would wait for a σ that never comes)."""
    from soft_arm_sim.arm.arm_model import ARM_PARAMS, JOINT_KEYS
    specs = [s for s in ARM_PARAMS if s.key in JOINT_KEYS]
    got = {name: resolve(specs, {k: v for k, v in {**load_param_files(files, name),
                                                    **node_overrides(overrides, name)}.items()
                                 if k in JOINT_KEYS})
           for name in ('simulator', 'controller')}
    if got['simulator'] != got['controller']:
        diff = ', '.join(f'{k}: simulator {got["simulator"][k]!r}, controller '
                         f'{got["controller"][k]!r}' for k in JOINT_KEYS
                         if got['simulator'][k] != got['controller'][k])
        raise ConfigError(f'the simulator and the controller must have the same joints ({diff}): '
                          'set these keys for both (--set KEY=VALUE)')


def estimator_params(files, overrides: Mapping[str, Any]) -> dict | None:
    """What the state estimator is given on top of the experiment's files (in its own
    process, the ``estimator`` node, or in the controller's: ``estimator.host``), or None
    when the simulator's sensing is exact full state (or ``estimator.enabled`` says so):
    the simulator's :data:`DATASHEET` keys (its files and ``simulator:`` overrides), the
    ``estimator.*`` keys of its section and its overrides."""
    from soft_arm_control.core.estimation import wants_estimator
    from soft_arm_control.core.estimator_params import ESTIMATOR_PARAMS
    sim = {**load_param_files(files, 'simulator'), **node_overrides(overrides, 'simulator')}
    sheet = {k: v for k, v in sim.items() if k.startswith(DATASHEET)}
    mine = {**load_param_files(files, ESTIMATED), **node_overrides(overrides, ESTIMATED)}
    if not wants_estimator(mine, sheet):
        return None
    return {**sheet, **{k: v for k, v in mine.items()
                        if k.startswith('estimator.') and k != 'estimator.enabled'},
            **{k: v for k, v in resolve(ESTIMATOR_PARAMS, {
                k: v for k, v in mine.items() if k in ('estimator.identify', 'estimator.host')
            }).items() if k in ('estimator.identify', 'estimator.host')}}
