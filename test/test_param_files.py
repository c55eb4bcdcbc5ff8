"""Parameter files as rcl reads them: section matching (``/**``, ``/**/name``, ``/*/name``,
``/ns/name``, ``name``), the precedence over several files, checked against real rclpy
nodes; the shipped files work in a namespace; the layered config gives every node the
parameters it had before the layering."""
import json
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node

from soft_arm_sim.config.params import ConfigError, config_dir, read_param_file
from soft_arm_sim.config.param_files import experiment_files, has_own_section, load_param_files, \
    section_matches, sections_for

DATA = Path(__file__).resolve().parent / 'data'
EXPERIMENTS = ('planar_circle', 'planar_step', 'spatial_circle', 'spatial_circle_fast')
STACK = ('simulator', 'controller', 'trajectory')


@pytest.mark.parametrize('section,fqn,expected', [
    ('**', '/ctl', True), ('**', '/a/b/ctl', True),
    ('**/ctl', '/ctl', True), ('**/ctl', '/ns/ctl', True), ('**/ctl', '/a/b/ctl', True),
    ('**/ctl', '/ctl2', False), ('**/ctl', '/ctl/x', False),
    ('*/ctl', '/ctl', False), ('*/ctl', '/ns/ctl', True), ('*/ctl', '/a/b/ctl', False),
    ('ctl', '/ctl', True), ('/ctl', '/ctl', True), ('ctl', '/ns/ctl', False),
    ('ns/ctl', '/ns/ctl', True), ('ns/**', '/ns/a/ctl', True), ('ns/**', '/other/ctl', False),
    ('ns/**/ctl', '/ns/ctl', True), ('*', '/ctl', True), ('*', '/ns/ctl', False),
    ('**/*', '/ns/ctl', True),
])
def test_section_matching_follows_rcl(section, fqn, expected):
    assert section_matches(section, fqn) is expected


def test_a_section_name_rcl_rejects_is_an_error():
    with pytest.raises(ConfigError, match=r"'c\*'"):
        section_matches('**/c*', '/ctl')


FILE_A = """
/**:
  ros__parameters: {a: 1, b: 1, c: 1, d: 1}
/**/ctl:
  ros__parameters: {b: 2, e: 2}
/*/ctl:
  ros__parameters: {f: 3}
ctl:
  ros__parameters: {g: 4}
/ns/ctl:
  ros__parameters: {h: 5}
"""
FILE_B = """
/**/ctl:
  ros__parameters: {c: 7}
/**:
  ros__parameters: {b: 8, e: 8, g: 8}
"""


@pytest.mark.parametrize('name,namespace', [('ctl', '/'), ('ctl', '/ns'), ('ctl', '/a/b'),
                                            ('ctl2', '/'), ('other', '/ns')])
def test_offline_loader_gives_what_an_rclpy_node_gets(tmp_path, ros_domain, name, namespace):
    """Two files, every kind of section: a real node's parameters equal the loader's
    (rcl applies each section key at its first appearance over all files)."""
    files = []
    for i, text in enumerate((FILE_A, FILE_B)):
        files.append(tmp_path / f'{i}.yaml')
        files[-1].write_text(text)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=['--ros-args'] + [a for f in files
                                                   for a in ('--params-file', str(f))])
    try:
        node = Node(name, namespace=namespace, context=ctx,
                    automatically_declare_parameters_from_overrides=True)
        fqn = node.get_fully_qualified_name()
        got = {k: p.value for k, p in node.get_parameters_by_prefix('').items()
               if k in 'abcdefgh'}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert got == load_param_files(files, fqn)
    if fqn == '/ctl':      # the node's own sections beat a later file's /**
        assert got == {'a': 1, 'b': 2, 'c': 7, 'd': 1, 'e': 2, 'g': 4}
    assert has_own_section(files, fqn) is (name == 'ctl')


def test_sections_for_lists_the_matching_sections_in_file_order(tmp_path):
    (tmp_path / 'a.yaml').write_text(FILE_A)
    assert sections_for(tmp_path / 'a.yaml', '/ns/ctl') == ['**', '**/ctl', '*/ctl', 'ns/ctl']
    tree = read_param_file(tmp_path / 'a.yaml')
    assert sections_for(tree, '/ctl') == ['**', '**/ctl', 'ctl']
    assert sections_for(tree, '/x') == ['**']


@pytest.mark.parametrize('name', EXPERIMENTS)
def test_shipped_files_give_a_namespaced_node_its_sections(name):
    files = experiment_files(name)
    for node in STACK:
        assert has_own_section(files, f'/arm1/{node}') and has_own_section(files, node)
        assert load_param_files(files, f'/arm1/{node}') == load_param_files(files, node)
        assert load_param_files(files, f'/a/b/{node}') == load_param_files(files, node)
    assert not has_own_section(files, '/arm1/renamed')


@pytest.mark.parametrize('name', EXPERIMENTS)
def test_layered_files_give_every_node_what_it_had_before(name):
    """Frozen before the layering: each node's parameters from arm file + experiment file.
    Now every node also gets the rates and the integrator (sim.step_s, sim.publish_rate_hz,
    sim.integrator: the controller predicts the held period with them) from /**, and the
    controller the online identification (adaptation.*, added after the layering)."""
    before = json.loads((DATA / 'params_before_layering.json').read_text())[name]
    files = experiment_files(name)
    assert [f.name for f in files][:1] == ['defaults.yaml'] and files[-1].stem == name
    rates = {k: before['simulator'][k] for k in ('sim.step_s', 'sim.publish_rate_hz',
                                                 'sim.integrator')}
    # since: the hold derived from the control period (-1), the plant-map correction,
    # its sub-steps and horizon (1 and -1: the plant's own one-period map)
    since = {'controller': {'sampling.hold_s': -1.0,
                            'sampling.correct': name.startswith('spatial'),
                            'sampling.substeps': 1, 'sampling.horizon_s': -1.0}}
    for node, expected in before.items():
        got = load_param_files(files, node)
        assert got.pop('base_files') == [f.name for f in files[:-1]]
        added = {k: v for k, v in got.items()       # added since: the identification,
                 if k.startswith(('adaptation.', 'supervisor.', 'limits.'))}   # safety
        assert bool(added) is (node == 'controller') and added.get('adaptation.enabled', True)
        expected = {k: v for k, v in expected.items() if not k.startswith('limits.')}
        assert got == {**expected, **rates, **since.get(node, {}), **added}, node


def test_base_files_hold_no_experiment_and_every_experiment_names_its_base():
    """defaults.yaml and the arm files state the shared values once; an experiment file
    states what differs (no simulator section: the plant is shared)."""
    for path in config_dir().glob('*.yaml'):
        sections = read_param_file(path)
        if '**/experiment' in sections:
            assert sections['**'].get('base_files'), path
            assert '**/simulator' not in sections, path
        assert all(k == '**' or k.startswith('**/') for k in sections), path


def test_addressed_nodes_are_the_node_names_of_the_sections():
    from soft_arm_sim.config.param_files import addressed_nodes
    assert addressed_nodes(experiment_files('planar_circle')) == \
        ['controller', 'estimator', 'experiment', 'recorder', 'simulator', 'trajectory']
    assert addressed_nodes([{'**': {}, 'ns/ctl': {}, '*/x': {}, 'ns/**': {}}]) == ['ctl', 'x']


def test_a_node_without_a_section_of_its_own_gets_a_warning():
    from soft_arm_sim.config.param_files import no_own_section, params_files_in
    files = [str(f) for f in experiment_files('planar_step')]
    argv = ['simulator', '--ros-args', '-r', '__ns:=/arm1'] + \
        [a for f in files for a in ('--params-file', f)] + ['-p', 'x:=1']
    assert params_files_in(argv) == files
    assert no_own_section(files, '/arm1/controller') is None
    assert no_own_section([], '/ctl') is None               # no files: nothing to warn about
    text = no_own_section(files, '/arm1/ctl')
    assert text.startswith('no section for /arm1/ctl in ') and '/**/ctl' in text
