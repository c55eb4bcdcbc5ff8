"""Configuration is data: bad values fail at load with an error naming the key."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import arm_params
from soft_arm_control.core.controller import SynergyController
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError, find_config, read_param_file


@pytest.mark.parametrize('overrides,key', [
    ({'arm.stiffness': [-1.0]}, 'arm.stiffness'),                   # K not positive definite
    ({'arm.stiffness': [1.0, 2.0, 3.0]}, 'arm.stiffness'),          # wrong size
    ({'arm.damping': [0.0, 1.0] + [0.0] * 398}, 'arm.damping'),         # not symmetric
    ({'arm.n_links': 0}, 'arm.n_links'),
    ({'arm.type': 'tentacle'}, 'arm.type'),
    ({'arm.lenght': 1.0}, 'arm.lenght'),                            # typo is not ignored
])
def test_bad_arm_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=key.replace('.', r'\.')):
        ArmModel(arm_params('planar', **overrides))


@pytest.mark.parametrize('overrides,key', [
    ({'synergy.family': 'magic'}, 'synergy.family'),
    ({'synergy.family': 'matrix', 'synergy.matrix': [1.0] * 21}, 'synergy.matrix'),
    ({'synergy.family': 'matrix', 'synergy.matrix': [1.0] * 40}, 'synergy.matrix'),  # rank 1
    ({'gains.kp': [1.0, -1.0]}, 'gains.kp'),
    ({'gains.kd': [1.0, 2.0, 3.0]}, 'gains.kd'),
    ({'singularity.ratio': 2.0}, 'singularity.ratio'),
])
def test_bad_controller_config_names_the_key(overrides, key):
    arm = ArmModel(arm_params('planar'))
    with pytest.raises(ConfigError, match=key.replace('.', r'\.')):
        SynergyController(arm, overrides)


def test_explicit_matrix_synergy_is_used_as_given():
    arm = ArmModel(arm_params('planar'))
    S = np.zeros((20, 2))
    S[:10, 0], S[10:, 1] = 1.0, 1.0
    ctrl = SynergyController(arm, {'synergy.family': 'matrix', 'synergy.matrix': S.ravel().tolist()})
    assert np.array_equal(ctrl.synergy.matrix(None), S)


def test_every_shipped_experiment_loads():
    from soft_arm_sim.config.params import config_dir
    names = [p.stem for p in config_dir().glob('*.yaml') if not p.stem.startswith('arm_')]
    assert 'planar_circle' in names
    for name in names:
        params = load_experiment(name)
        arm = ArmModel(params)
        SynergyController(arm, params)


def test_param_files_are_ros_parameter_files():
    for path in find_config('planar_circle').parent.glob('*.yaml'):
        sections = read_param_file(path)
        assert sections, path


def test_cli_reports_configuration_errors_with_exit_code_2(tmp_path):
    out = subprocess.run([sys.executable, '-m', 'soft_arm_control.studies.experiment', 'planar_circle',
                          '--out', str(tmp_path), '--set', 'gains.kp=[-1.0]', '--no-figures'],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert 'gains.kp' in out.stderr


def _experiment(tmp_path, *args):
    return subprocess.run([sys.executable, '-m', 'soft_arm_control.studies.experiment', *args,
                           '--out', str(tmp_path / 'out'), '--duration', '0.01', '--no-figures'],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('plant_set', ['arm.bodies_per_link=5', 'arm.n_links=10'])
def test_a_plant_with_other_joints_than_the_model_is_a_configuration_error(tmp_path, plant_set):
    """A key that sets the joints given to the plant only: one line, exit 2 (it was
    reported as a run that diverged at t = 0, the controller refusing every state)."""
    out = _experiment(tmp_path, 'planar_circle', '--plant-set', plant_set)
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert out.returncode == 2 and len(lines) == 1, out.stderr
    assert 'joints' in lines[0] and '--set' in lines[0] and 'diverged' not in lines[0]


@pytest.mark.parametrize('override,key', [
    ('gains.kp=["abc"]', 'gains.kp[0]'),          # a string where a number belongs
    ('gains.kd=[nan]', 'gains.kd[0]'),            # YAML reads nan as the string 'nan'
    ('gains.kd=[.inf]', 'gains.kd[0]'),           # YAML's infinity
    ('gains.kd=inf', 'gains.kd'),
    ('gains.kd=[1.0', 'gains.kd'),                # malformed YAML
])
def test_bad_values_are_one_line_naming_the_key_exit_2(tmp_path, override, key):
    out = _experiment(tmp_path, 'planar_circle', '--set', override)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and 'Traceback' not in out.stderr, out.stderr


@pytest.mark.parametrize('text,words', [
    ('/**:\n  ros__parameters:\n    arm_file: arm_planar.yaml\n  bad: [\n',
     ('malformed YAML', 'line 5')),
    ('just text\n', ('not a ROS parameter file',)),
    ('controller:\n  ros__parameters: [1, 2]\n', ('controller.ros__parameters',)),
])
def test_bad_files_are_one_line_naming_the_file_exit_2(tmp_path, text, words):
    path = tmp_path / 'exp.yaml'
    path.write_text(text)
    out = _experiment(tmp_path, str(path))
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], out.stderr
    assert all(w in lines[0] for w in words), lines[0]


def test_string_lists_stay_strings_and_reject_numbers():
    from soft_arm_sim.config.params import Param, check_value
    spec = Param('topics', ['joint_states'], 'topics')
    assert check_value(spec, ['a', 'b']) == ['a', 'b']
    with pytest.raises(ConfigError, match='topics'):
        check_value(spec, ['a', 3])


def test_a_section_for_no_node_of_the_stack_is_refused(tmp_path):
    from soft_arm_sim.config.params import check_sections
    ok, typo = tmp_path / 'ok.yaml', tmp_path / 'typo.yaml'
    ok.write_text('/**:\n  ros__parameters: {}\n/**/controller:\n  ros__parameters: {}\n'
                  '/arm1/simulator:\n  ros__parameters: {}\n')
    typo.write_text('simulatr:\n  ros__parameters:\n    sim:\n      step_s: 0.001\n')
    check_sections([ok])
    with pytest.raises(ConfigError, match=r"typo.yaml: unknown top-level key 'simulatr'"):
        check_sections([ok, typo])
    check_sections([typo], known=('simulatr',))          # a renamed node, when known


def test_the_stack_refuses_a_simulator_with_other_joints_than_the_controller():
    """soft-arm-launch --set simulator:arm.bodies_per_link=5: one line at start-up (a
    lockstep run waited 100 s for a σ that never came); for both nodes it is a run."""
    from soft_arm_control.bringup.description import describe
    with pytest.raises(ConfigError, match=r'same joints \(arm.bodies_per_link: simulator 5, '
                                          r'controller 1\)'):
        describe('planar_circle', overrides={'simulator:arm.bodies_per_link': 5})
    with pytest.raises(ConfigError, match=r'arm.n_links: simulator 20, controller 10'):
        describe('planar_circle', overrides={'controller:arm.n_links': 10})
    assert len(describe('planar_circle', overrides={'arm.bodies_per_link': 2})) == 4
