"""ROS 2 launch file of the soft_arm stack (full ROS 2 Jazzy install; see bringup.py).

    ros2 launch soft_arm soft_arm.launch.py experiment:=planar_circle lockstep:=false record:=true

Starts simulator, controller and trajectory with the experiment's parameter files from the
package share folder (the ``arm_file`` it names first, then ``config/<experiment>.yaml``)
and the parameters of :func:`soft_arm_control.stack.bringup.stack_params` (the trajectory synced to
/clock, a target every 10 ms; the discovery waits; with ``lockstep:=true``
``use_sim_time``, ``lockstep`` and ``sync_target``), and the recorder (bag in
``bag_dir``).
``duration:=S`` (s of simulation time, 0 = forever) ends the run: the launch shuts down
when the simulator exits. Same stack as ``soft-arm-launch`` on machines without launch.
"""
import os

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, \
    RegisterEventHandler, SetEnvironmentVariable
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from soft_arm_control.stack.bringup import DDS_PROFILE, SCHED_PRIORITY, stack_params

PACKAGE = 'soft_arm'


def _truthy(text: str) -> bool:
    return text.strip().lower() in ('1', 'true', 'yes', 'on')


def _stack(context, *args, **kwargs):
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    name = LaunchConfiguration('experiment').perform(context)
    lockstep = _truthy(LaunchConfiguration('lockstep').perform(context))
    record = _truthy(LaunchConfiguration('record').perform(context))
    duration = float(LaunchConfiguration('duration').perform(context))
    experiment = os.path.join(config, name if name.endswith('.yaml') else name + '.yaml')
    with open(experiment, encoding='utf-8') as fh:
        shared = (yaml.safe_load(fh) or {}).get('/**', {}).get('ros__parameters', {})
    files = ([os.path.join(config, shared['arm_file'])] if shared.get('arm_file') else []) \
        + [experiment]
    params = stack_params(duration, lockstep, record)      # what soft-arm-launch sets
    simulator = Node(package=PACKAGE, executable='simulator', name='simulator',
                     output='screen', parameters=files + [params['simulator']])
    nodes = [
        simulator,
        Node(package=PACKAGE, executable='controller', name='controller', output='screen',
             parameters=files + [params['controller']]),
        Node(package=PACKAGE, executable='trajectory', name='trajectory', output='screen',
             parameters=files + [params['trajectory']]),
        RegisterEventHandler(OnProcessExit(
            target_action=simulator,
            on_exit=[EmitEvent(event=Shutdown(reason='simulator finished'))])),
    ]
    if record:
        nodes.insert(0, Node(
            package=PACKAGE, executable='recorder', name='recorder', output='screen',
            parameters=[{'bag_dir': LaunchConfiguration('bag_dir').perform(context),
                         'storage': LaunchConfiguration('storage').perform(context),
                         'experiment': name, 'config_files': files,
                         'sched_priority': SCHED_PRIORITY['recorder']}]))
    profile = os.path.join(config, DDS_PROFILE)       # faster discovery, as soft-arm-launch
    if 'FASTRTPS_DEFAULT_PROFILES_FILE' not in os.environ and os.path.isfile(profile):
        nodes.insert(0, SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE', profile))
    return nodes


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('experiment', default_value='planar_circle',
                              description='config/<experiment>.yaml of the package share'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='one σ per state instead of real time'),
        DeclareLaunchArgument('record', default_value='true',
                              description='start the recorder'),
        DeclareLaunchArgument('duration', default_value='0.0',
                              description='s of simulation time; 0: until Ctrl-C'),
        DeclareLaunchArgument('bag_dir', default_value='bags',
                              description='folder of the recorded bags'),
        DeclareLaunchArgument('storage', default_value='mcap',
                              description='mcap | sqlite3'),
        OpaqueFunction(function=_stack),
    ])
