"""ament_python package ``soft_arm``.

On a full ROS 2 Jazzy install ``colcon build`` puts the executables into
``lib/soft_arm`` (see setup.cfg) so that ``ros2 run soft_arm <executable>`` finds them;
with plain pip (``make venv``) the same entry points become console scripts.
Python dependencies are listed in requirements.txt (pip) and package.xml (rosdep).
"""
from glob import glob

from setuptools import find_packages, setup

package_name = 'soft_arm'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(include=['soft_arm_sim', 'soft_arm_sim.*',
                                    'soft_arm_control', 'soft_arm_control.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.xml')),
        ('share/' + package_name + '/launch', glob('launch/*.py')),
    ],
    package_data={'soft_arm_sim': ['config/*.yaml']},
    include_package_data=True,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='soft_arm developers',
    maintainer_email='soft-arm@example.com',
    description='Synergy-space operational-space control of under-actuated soft arms',
    license='Apache-2.0',
    python_requires='>=3.10',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'simulator = soft_arm_sim.ros.simulator_node:main',
            'recorder = soft_arm_sim.recording.recorder_node:main',
            'player = soft_arm_sim.recording.player_node:main',
            'controller = soft_arm_control.ros.controller_node:main',
            'estimator = soft_arm_control.ros.estimator_node:main',
            'trajectory = soft_arm_control.ros.trajectory_node:main',
            'soft-arm-launch = soft_arm_control.bringup.bringup:main',
            'soft-arm-bench-stack = soft_arm_control.benchmarks.bench_stack:main',
            'soft-arm-soak = soft_arm_control.benchmarks.soak:main',
            'soft-arm-experiment = soft_arm_control.studies.experiment:main',
            'soft-arm-analyze = soft_arm_control.analysis.report:main',
            'soft-arm-bag-info = soft_arm_control.analysis.bag_info:main',
            'soft-arm-reach = soft_arm_control.studies.reach:main',
            'soft-arm-robustness = soft_arm_control.studies.robustness:main',
            'soft-arm-bench-robustness = soft_arm_control.benchmarks.bench_robustness:main',
            'soft-arm-benchmark = soft_arm_control.benchmarks.benchmark:main',
            'soft-arm-scenarios = soft_arm_control.studies.scenarios:main',
        ],
    },
)
