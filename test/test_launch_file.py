"""launch/soft_arm.launch.py and soft-arm-launch start the same stack: the same nodes with the
same effective parameters (files and overrides, as rcl merges them), priorities and
environment, in real time and in lockstep.

The ``launch``/``launch_ros`` packages are not needed: small fakes in ``sys.modules`` record
what the launch file builds, its OpaqueFunction is evaluated on a fake context, and each
Node's ``parameters`` are read as launch_ros passes them (files as ``--params-file``, a
dict as a file whose section is the node's fully-qualified name when name and namespace
are given, else ``/**``).
"""
import importlib.util
import os
import re
import sys
import types
from pathlib import Path

import pytest
import yaml

from soft_arm_control.bringup.bringup import environment, node_commands
from soft_arm_control.bringup.description import ESTIMATED, ESTIMATOR_REMAP, NODES, blas_env
from soft_arm_sim.config.param_files import load_param_files

ROOT = Path(__file__).resolve().parent.parent


class Recorded:
    """A fake launch entity: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def fake_modules(monkeypatch):
    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)
    module('launch', LaunchDescription=lambda entities: list(entities))
    module('launch.actions', DeclareLaunchArgument=type('DeclareLaunchArgument', (Recorded,), {}),
           OpaqueFunction=type('OpaqueFunction', (Recorded,), {}),
           Shutdown=type('Shutdown', (Recorded,), {}))
    module('launch_ros')
    module('launch_ros.actions', Node=type('Node', (Recorded,), {}))
    module('ament_index_python')
    module('ament_index_python.packages', get_package_share_directory=lambda pkg: str(ROOT))


def launch_file_nodes(monkeypatch, **arguments) -> dict:
    """``{name: Node kwargs}`` that the launch file builds for ``arguments``."""
    fake_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location('soft_arm_launch_file',
                                                  ROOT / 'launch' / 'soft_arm.launch.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    entities = mod.generate_launch_description()
    config = {e.args[0] if e.args else e.kwargs['name']: e.kwargs['default_value']
              for e in entities if type(e).__name__ == 'DeclareLaunchArgument'}
    unknown = set(arguments) - set(config)
    assert not unknown, f'the launch file declares no {unknown}'
    config.update(arguments)
    opaque = [e for e in entities if type(e).__name__ == 'OpaqueFunction']
    assert len(opaque) == 1
    context = types.SimpleNamespace(launch_configurations=config)
    nodes = opaque[0].kwargs['function'](context)
    return {n.kwargs['name']: n.kwargs for n in nodes}


def launch_ros_params(kwargs: dict) -> tuple[str, dict]:
    """(node fqn, effective parameters) of a launch_ros Node as rcl merges them."""
    ns = kwargs.get('namespace')
    fqn = ('/' + ns.strip('/') + '/' if ns and ns.strip('/') else '/') + kwargs['name']
    dict_section = fqn if ns is not None else '**'      # launch_ros' rule for dicts
    sources = [p if isinstance(p, str) else {dict_section: p} for p in kwargs['parameters']]
    return fqn, load_param_files(sources, fqn)


def bringup_params(argv: list[str]) -> tuple[list[str], dict]:
    """(files, effective parameters) of a soft-arm-launch node command line."""
    files, cli = [], {}
    for flag, value in zip(argv, argv[1:]):
        if flag == '--params-file':
            files.append(value)
        elif flag == '-p':
            node, key, text = re.fullmatch(r'(?:([\w/]+):)?([\w.]+):=(.*)', value).groups()
            cli.setdefault(node or '**', {})[key] = yaml.safe_load(text)
    name = argv[argv.index('-m') + 1]
    node = next(n for n, (_, module) in NODES.items() if module == name)
    return files, load_param_files(files + [cli], node), node


CASES = [
    dict(),                                             # both tools' defaults
    dict(lockstep=False, realtime=True, record=True),
    dict(lockstep=True, realtime=True, record=True),
    dict(lockstep=True, realtime=False, record=False, duration=5.0),
    dict(lockstep=False, realtime=True, record=True, trajectory=False),
    dict(lockstep=False, realtime=False, record=True,
         overrides={'gains.kp': [2.0], 'simulator:arm.stiffness': [0.06],
                    'trajectory.sample_period_s': 0.02}),
]


def as_launch_arguments(case: dict) -> dict:
    args = {k: str(case[k]).lower() for k in ('lockstep', 'realtime', 'record', 'trajectory')
            if k in case}
    if 'duration' in case:
        args['duration'] = str(case['duration'])
    if 'overrides' in case:
        args['set'] = ';'.join(f'{k}={yaml.safe_dump(v, default_flow_style=True).strip()}'
                               for k, v in case['overrides'].items())
    return args


@pytest.mark.parametrize('case', CASES, ids=lambda c: '-'.join(
    f'{k}' for k, v in c.items() if v is True) or ('plain' if c else 'defaults'))
def test_launch_file_and_soft_arm_launch_give_the_same_node_parameters(monkeypatch, case):
    launched = launch_file_nodes(monkeypatch, run_name='same', **as_launch_arguments(case))
    cmds = node_commands('planar_circle', run_name='same', **case)
    assert list(launched) == list(cmds)           # the same nodes, in the same start order
    for name, argv in cmds.items():
        files, params, node = bringup_params(argv)
        fqn, launch_params = launch_ros_params(launched[name])
        assert node == name and fqn == f'/{name}'
        assert [p for p in launched[name]['parameters'] if isinstance(p, str)] == files
        assert launch_params == params, name
        assert launched[name]['executable'] == NODES[name][0]
    sim = bringup_params(cmds['simulator'])[1]
    ctrl = bringup_params(cmds['controller'])[1]
    lockstep = case.get('lockstep', False)
    if case.get('trajectory', True) is False:             # targets by hand
        assert 'trajectory' not in cmds and sim['wait_for_clock_subscribers'] == 0
        return
    traj = bringup_params(cmds['trajectory'])[1]
    assert sim['lockstep'] is lockstep and ctrl['sync_target'] is lockstep
    assert sim['sched_priority'] == (20 if case.get('realtime', True) else 0)
    # the stack's target grid wins over the experiment file's trajectory section (0.0) ...
    assert traj['trajectory.sample_period_s'] == \
        case.get('overrides', {}).get('trajectory.sample_period_s', 0.01)
    # ... the duration is the experiment's unless given; qualified overrides reach one node
    assert sim['duration_s'] == case.get('duration', 60.0)
    if 'overrides' in case:
        assert sim['arm.stiffness'] == [0.06] and ctrl['arm.stiffness'] == [0.05]
        assert sim['gains.kp'] == ctrl['gains.kp'] == [2.0]


def test_the_launch_files_nodes_have_the_same_environment(monkeypatch):
    monkeypatch.delenv('FASTRTPS_DEFAULT_PROFILES_FILE', raising=False)
    launched = launch_file_nodes(monkeypatch)
    profile = str(ROOT / 'config' / 'fastdds_discovery.xml')
    env = environment([])
    for kwargs in launched.values():
        assert kwargs['additional_env'] == {'FASTRTPS_DEFAULT_PROFILES_FILE': profile,
                                            'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT',
                                            **blas_env(os.environ)}
    from soft_arm_control.bringup.description import describe
    assert environment(describe('planar_circle'))['FASTRTPS_DEFAULT_PROFILES_FILE'] == profile
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/mine.xml')   # a user's: kept
    assert all(k['additional_env'] == blas_env(os.environ)
               for k in launch_file_nodes(monkeypatch).values())


def test_launch_file_in_a_namespace_gives_the_same_parameters(monkeypatch):
    root = launch_file_nodes(monkeypatch, run_name='r')
    arm1 = launch_file_nodes(monkeypatch, run_name='r', namespace='arm1')
    for name in root:
        fqn, params = launch_ros_params(arm1[name])
        assert fqn == f'/arm1/{name}'
        assert params == launch_ros_params(root[name])[1]
    assert launch_ros_params(arm1['trajectory'])[1]['trajectory.type'] == 'harmonic'


def test_the_launch_files_executables_are_console_scripts():
    scripts = dict(re.findall(r"'(\w+) = ([\w.]+):main'", (ROOT / 'setup.py').read_text()))
    for executable, module in NODES.values():
        assert scripts[executable] == module


@pytest.mark.parametrize('name, code, failed, shutdown, says', [
    ('simulator', 0, False, True, 'simulator finished'),
    ('simulator', 3, True, True, 'simulator failed (exit 3: the plant diverged)'),
    ('controller', 2, True, True, 'controller failed (exit 2: configuration error)'),
    ('recorder', 1, True, True, 'recorder failed (exit 1)'),
    ('trajectory', -9, True, True, 'trajectory failed (killed by SIGKILL)'),
    ('simulator', None, True, True, 'simulator failed (exit status unknown)'),
    ('controller', 0, False, False, ''),          # stopping because the launch is
])
def test_node_exit_decides_error_or_clean_end(name, code, failed, shutdown, says):
    from soft_arm_control.bringup.exits import node_exit
    assert node_exit(name, code) == (failed, shutdown, says)


def test_the_launch_file_fails_on_a_non_zero_exit_of_any_node(monkeypatch):
    """Each node's on_exit applies node_exit: it raises on a failure (launch then returns
    1), ends the launch on the simulator's 0, and does nothing on another node's 0."""
    launched = launch_file_nodes(monkeypatch)
    assert set(launched) == set(NODES) - {ESTIMATED}        # exact sensing: no estimator
    for name, kwargs in launched.items():
        on_exit = kwargs['on_exit']
        for code in (3, 2, 1, -15):
            with pytest.raises(RuntimeError, match=rf'^{name} failed \((exit {code}|killed)'):
                on_exit(types.SimpleNamespace(returncode=code), None)
        done = on_exit(types.SimpleNamespace(returncode=0), None)
        if name == 'simulator':
            assert [type(a).__name__ for a in done] == ['Shutdown']
            assert done[0].kwargs == {'reason': 'simulator finished'}
        else:
            assert done is None


@pytest.mark.parametrize('experiment, sets', [
    ('planar_circle_sparse', {}),
    ('planar_circle', {'simulator:sensing.noise_v': 0.01}),
    ('planar_circle_sparse', {'estimator:estimator.host': 'node'}),
])
def test_the_estimator_comes_in_when_sensing_is_not_exact_full_state(monkeypatch, experiment,
                                                                     sets):
    """Sparse or noisy sensing: both tools give the estimator the simulator's sensor
    datasheet — in the controller's process (``estimator.host: controller``, the default:
    no other node, no remap) or as the estimator node after the controller, whose output
    the controller reads through the remap; the other nodes' topics stay."""
    args = {'experiment': experiment, 'lockstep': 'true', 'run_name': 'same'}
    if sets:
        args['set'] = ';'.join(f'{k}={v}' for k, v in sets.items())
    launched = launch_file_nodes(monkeypatch, **args)
    cmds = node_commands(experiment, run_name='same', lockstep=True, overrides=sets)
    node = sets.get('estimator:estimator.host') == 'node'
    host = ESTIMATED if node else 'controller'
    assert list(launched) == list(cmds) == ['recorder', 'controller'] + [ESTIMATED] * node + [
        'trajectory', 'simulator']
    for name, argv in cmds.items():
        remaps = [tuple(v.split(':=')) for f, v in zip(argv, argv[1:]) if f == '-r']
        assert remaps == list(launched[name].get('remappings', [])), name
        assert remaps == (list(ESTIMATOR_REMAP) if name == 'controller' and node else []), name
        assert launch_ros_params(launched[name])[1] == bringup_params(argv)[1], name
    est, sim = bringup_params(cmds[host])[1], bringup_params(cmds['simulator'])[1]
    sheet = {k: v for k, v in sim.items() if k.startswith('sensing.')}
    assert sheet and all(est[k] == v for k, v in sheet.items())
    assert est['estimator.accel_noise'] == load_param_files(
        [cmds[host][cmds[host].index('--params-file') + 1]], ESTIMATED)['estimator.accel_noise']
    if node:
        assert est['sync'] is True and est['wait_for_nodes'] == ['controller']
    else:
        assert est['sync_target'] is True and est['estimator.enabled'] == 'true'


def test_exact_sensing_or_estimator_off_starts_no_estimator():
    assert ESTIMATED not in node_commands('planar_circle')
    assert ESTIMATED not in node_commands('planar_circle', overrides={
        'simulator:sensing.noise_v': 0.01, 'estimator:estimator.enabled': 'false'})
