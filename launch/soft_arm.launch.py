"""ROS 2 launch file of the soft_arm stack (full ROS 2 Jazzy install).

    ros2 launch soft_arm soft_arm.launch.py experiment:=planar_circle duration:=10
    ros2 launch soft_arm soft_arm.launch.py lockstep:=true duration:=5 record:=false
    ros2 launch soft_arm soft_arm.launch.py set:='gains.kp=[2.0];simulator:arm.stiffness=[0.06]'

The same stack as ``soft-arm-launch`` (one description,
:func:`soft_arm_control.bringup.description.describe`): each node gets the experiment's
parameter files from the package share folder (its ``base_files``, then
``config/<experiment>.yaml``), then the stack's parameters as a dict, which launch_ros
writes under the node's own name (name and namespace are given), so that it beats every
section of the files as ``-p node:key:=value`` does. Arguments as ``soft-arm-launch``:
``duration`` (s of simulation time; empty: the experiment's ``experiment.duration_s``;
0: until Ctrl-C), ``lockstep``, ``record``, ``trajectory`` (false: targets by hand),
``run_name``, ``bag_dir``, ``storage``, ``realtime`` (SCHED_FIFO and the PM QoS request), ``set`` (``;``-separated ``key=value`` for every node or
``node:key=value`` for one), and ``namespace`` of every node.

The launch ends when the simulator exits: with 0 when it finished its run, with an error
(``ros2 launch`` exits 1, launch logs ``Caught exception in launch ...: simulator failed
(exit 3: the plant diverged)``) when any node exits non-zero — the simulator's divergence
(3), a configuration error (2), a crash — by the rule of
:func:`soft_arm_control.bringup.exits.node_exit`.
"""
import functools
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch_ros.actions import Node
from soft_arm_control.bringup.description import describe
from soft_arm_control.bringup.exits import node_exit
from soft_arm_sim.config.params import parse_overrides

PACKAGE = 'soft_arm'
ARGUMENTS = (   # name, default, description
    ('experiment', 'planar_circle', 'config/<experiment>.yaml of the package share'),
    ('duration', '', "s of simulation time; '': the experiment's; 0: until Ctrl-C"),
    ('lockstep', 'false', 'one σ per state instead of real time'),
    ('record', 'true', 'start the recorder'),
    ('trajectory', 'true', 'start the trajectory node (false: targets by hand)'),
    ('run_name', '', 'bag folder name (default <experiment>_<date>_<time>)'),
    ('bag_dir', 'bags', 'folder of the recorded bags'),
    ('storage', 'mcap', 'mcap | sqlite3'),
    ('realtime', 'true', 'SCHED_FIFO priorities and the PM QoS request'),
    ('set', '', "overrides 'key=value;node:key=value' (YAML values)"),
    ('namespace', '', 'namespace of every node'),
)


def _truthy(text: str) -> bool:
    return text.strip().lower() in ('1', 'true', 'yes', 'on')


class NodeFailed(RuntimeError):
    """A node exited non-zero: raised from its on_exit, it makes launch return 1."""


def _on_exit(name: str, event, context):
    """A node's on_exit: :func:`node_exit` of its return code."""
    verdict = node_exit(name, event.returncode)
    if verdict.failed:
        raise NodeFailed(verdict.message)
    return [Shutdown(reason=verdict.message)] if verdict.shutdown else None


def _stack(context, *args, **kwargs):
    arg = context.launch_configurations
    duration = arg['duration'].strip()
    specs = describe(
        arg['experiment'], lockstep=_truthy(arg['lockstep']),
        duration=float(duration) if duration else None, record=_truthy(arg['record']),
        realtime=_truthy(arg['realtime']), run_name=arg['run_name'],
        overrides=parse_overrides([s for s in arg['set'].split(';') if s.strip()]),
        bag_dir=arg['bag_dir'], storage=arg['storage'], trajectory=_truthy(arg['trajectory']),
        config=os.path.join(get_package_share_directory(PACKAGE), 'config'))
    return [Node(package=PACKAGE, executable=spec.executable, name=spec.name,
                 namespace=arg['namespace'], output='screen',
                 parameters=[*spec.params_files, spec.params], additional_env=spec.env,
                 remappings=list(spec.remaps),
                 on_exit=functools.partial(_on_exit, spec.name))
            for spec in specs]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=doc)
         for name, default, doc in ARGUMENTS] + [OpaqueFunction(function=_stack)])
