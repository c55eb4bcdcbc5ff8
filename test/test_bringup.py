"""soft-arm-launch end to end: four real node processes, a real bag, read back."""
import json
import py_compile
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from soft_arm_sim.config.param_files import experiment_files
from soft_arm_sim.io import bag_reader, provenance
from soft_arm_control.bringup.bringup import node_commands
from soft_arm_control.bringup.description import STACK_TARGETS
from soft_arm_sim.io.topics import JOINT_STATES, SIGMA, TIP
from soft_arm_sim.config.experiments import load_experiment

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')

ROOT = Path(__file__).resolve().parent.parent
RATE_HZ = 1000.0          # sim.publish_rate_hz of planar_circle
analyze = pytest.importorskip('soft_arm_control.analysis.analyze', reason='helper C analysis missing')


def launch(tmp_path, run, *args, timeout=240, experiment='planar_circle'):
    proc = subprocess.run([sys.executable, '-m', 'soft_arm_control.bringup.bringup', experiment,
                           '--bag-dir', str(tmp_path), '--run-name', run, *args],
                          capture_output=True, text=True, timeout=timeout)
    return proc, tmp_path / run


def stamps_ns(bag, topic):
    return np.array([sec * 10**9 + ns for sec, ns in
                     (struct.unpack_from('<iI', raw, 4) for *_, raw in
                      bag_reader.iter_raw(bag, [topic]))])


def test_launch_file_compiles():
    py_compile.compile(str(ROOT / 'launch' / 'soft_arm.launch.py'), doraise=True)


def test_commands_layer_base_files_then_experiment():
    cmds = node_commands('planar_circle', 2.0, lockstep=True, overrides={'gains.kp': [2.0]})
    assert list(cmds) == ['recorder', 'controller', 'trajectory', 'simulator']
    sim = cmds['simulator']
    files = [sim[i + 1] for i, a in enumerate(sim) if a == '--params-file']
    assert [Path(f).name for f in files] == ['defaults.yaml', 'arm_planar.yaml', 'planar_circle.yaml']
    for flag in ('lockstep:=true', 'wait_for_subscribers:=2', 'duration_s:=2.0',
                 'gains.kp:=[2.0]', 'use_sim_time:=true'):
        assert f'simulator:{flag}' in sim          # node-qualified: beats the files' sections
    assert 'controller:sync_target:=true' in cmds['controller']
    assert 'controller:sched_priority:=20' in cmds['controller']     # SCHED_FIFO by default
    assert 'trajectory:sched_priority:=10' in cmds['trajectory']
    assert 'simulator:cpu_latency_us:=0' in sim and 'controller:cpu_latency_us:=-1' in \
        cmds['controller']                                          # PM QoS: the simulator
    plain = node_commands('planar_circle', 2.0, realtime=False)
    assert 'simulator:sched_priority:=0' in plain['simulator']
    assert 'simulator:cpu_latency_us:=-1' in plain['simulator']
    assert 'controller:gains.kp:=[2.0]' in cmds['controller']
    assert 'trajectory:sync_to_state:=true' in cmds['trajectory']
    assert 'trajectory:sync_topic:=/clock' in cmds['trajectory']


def real_time_run(tmp_path, duration: float):
    """A real-time soft-arm-launch run, checked for what holds at any load."""
    proc, bag = launch(tmp_path, 'rt', '--duration', str(duration))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert f'bag: {bag}' in proc.stdout and '[simulator]' in proc.stdout
    # SCHED_FIFO applied, or a warning that it is not permitted here: never silent
    assert sum('SCHED_FIFO' in line for line in proc.stdout.splitlines()) >= 4
    assert sum('PM QoS' in line for line in proc.stdout.splitlines()) == 1   # simulator
    topics = bag_reader.bag_info(bag)['topics']
    for topic in (JOINT_STATES, SIGMA, 'target', '/diagnostics', 'robot_description'):
        assert topics[topic][1] > 0, topic
    assert TIP not in topics          # not recorded by default: the analysis computes h(q)
    n = topics[JOINT_STATES][1]
    assert provenance.read_metadata(bag)['experiment'] == 'planar_circle'
    log, metrics = analyze.analyze_bag(bag)
    assert not metrics['diverged']
    # every state published (the simulator's final /diagnostics) is in the bag or counted
    # as lost: in the gaps of the stamps, or before the first / after the last recorded one
    published, k = metrics['loop']['sim_states_published'], np.round(log.t * RATE_HZ)
    head, tail = int(k[0]), published - 1 - int(k[-1])
    assert len(k) + metrics['loop']['states_lost'] + head + tail == published
    assert 0.0 < metrics['loop']['sim_in_time_fraction'] <= 1.0
    return n, log


def test_real_time_run(tmp_path, ros_domain):
    real_time_run(tmp_path, 1.0)


def test_real_time_identification_finds_the_plant(tmp_path, ros_domain):
    """Real time, the simulated arm 20 % stiffer than the controller's model: the estimates
    on the bag's /diagnostics converge to the plant's (6 s: under load fewer refits are
    applied per second of a run), the σ held are paired by the effort."""
    from soft_arm_control.analysis import identification
    proc, bag = launch(tmp_path, 'rt_k', '--duration', '6', '--set',
                       'simulator:arm.stiffness=[0.06]')
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    log, metrics = analyze.analyze_bag(bag)
    assert not metrics['diverged']
    ident = identification.series(log.identification)
    assert len(ident['t']) >= 2 and ident['samples'][-1] > 30
    assert ident['stiffness_rel_mean'][-1] == pytest.approx(1.2, rel=0.02)
    assert ident['sigma_unpaired'][-1] < 0.05 * len(log.t)
    from soft_arm_control.analysis import report        # soft-arm-analyze: CSV, figure, json
    report.report([bag], tmp_path / 'an')
    met = json.loads((tmp_path / 'an' / 'metrics.json').read_text())
    assert met['identification']['stiffness_rel_mean'] == ident['stiffness_rel_mean'][-1]
    assert (tmp_path / 'an' / 'identification.png').stat().st_size > 0


@pytest.mark.timing
def test_real_time_run_keeps_its_rate_and_converges(tmp_path, ros_domain):
    duration = 3.0
    n, log = real_time_run(tmp_path, duration)
    assert abs(n - RATE_HZ * duration) <= 0.02 * RATE_HZ * duration, n
    err = np.linalg.norm(log.x - log.xd, axis=1)
    start = err[log.t < 0.1].max()     # the first target arrives just after state 0
    assert start > 0.3                                   # from rest at (1, 0): ≈ 0.47 m
    assert err[log.t > log.t[-1] - 0.5].mean() < 0.5 * start    # converging


def test_lockstep_run_answers_every_state(tmp_path, ros_domain):
    duration = 1.0
    proc, bag = launch(tmp_path, 'ls', '--duration', str(duration), '--lockstep',
                       '--storage', 'sqlite3')
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    states = np.unique(stamps_ns(bag, JOINT_STATES))
    assert len(states) == int(RATE_HZ * duration)
    np.testing.assert_array_equal(states, np.arange(len(states)) * 10**6)
    log, metrics = analyze.analyze_bag(bag)
    assert metrics['loop']['states_answered'] == metrics['loop']['states']
    assert metrics['diverged'] is False and metrics['failure'] is None     # a run that worked
    assert metrics['loop']['diagnostics']['simulator']['states_planned'] == len(states)
    # the lockstep stack is the offline closed loop (experiment.run), state for state
    from soft_arm_control.studies import experiment
    offline = experiment.run({**load_experiment('planar_circle'), **STACK_TARGETS}, duration)
    assert len(log.t) == len(offline.t)
    np.testing.assert_allclose(log.x, offline.x, atol=1e-6)

    # ... and its bag analysis equals the offline runner's metrics (one implementation)
    ref = offline.metrics()
    for key in ('rms_error_m', 'ideal_rms_error_m', 'rms_deviation_from_ideal_m',
                'final_error_m', 'out_of_reach_fraction', 'max_abs_sigma', 'duration_s'):
        assert metrics[key] == pytest.approx(ref[key], rel=1e-6, abs=1e-12), key


def test_lockstep_run_with_sparse_sensors_and_the_estimator(tmp_path, ros_domain):
    """planar_circle_sparse (tip tracker and IMUs, no joint angles) through the stack: the
    estimator in the controller's process (soft-arm-launch's default), the bag analysed — the tip error from the ground truth
    only (joint_states carries no angle at all), equal to the offline runner's."""
    duration = 1.0
    proc, bag = launch(tmp_path, 'sp', '--duration', str(duration), '--lockstep',
                       '--storage', 'sqlite3', '--set', 'adaptation.enabled=false',
                       experiment='planar_circle_sparse')
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '[estimator]' not in proc.stdout and 'state estimator in this process' in proc.stdout
    log, metrics = analyze.analyze_bag(bag)
    assert metrics['loop']['states_answered'] == metrics['loop']['states'] == 1000
    assert metrics['loop']['ground_truth_missing'] == 0
    from soft_arm_control.studies import experiment
    offline = experiment.run(load_experiment('planar_circle_sparse', {
        'adaptation.enabled': False, **STACK_TARGETS}), duration)
    assert offline.estimate is not None
    np.testing.assert_allclose(log.x, offline.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(log.q, offline.q, rtol=0, atol=1e-9)
    assert np.max(np.abs(offline.q[-1])) > 1e-3                   # the arm moved
    est = metrics['estimation']                  # recorded by default, against the truth
    assert est is not None and est['states_unestimated'] == 0, est
    for key in ('q_rms', 'v_rms'):
        assert est[key] == pytest.approx(offline.estimation[key], rel=1e-6), key
    assert est['states'] > 0 and est['nis_tip_dim'] == 2          # its /diagnostics


def test_lockstep_run_without_recorder(tmp_path, ros_domain):
    proc, bag = launch(tmp_path, 'norec', '--duration', '0.5', '--lockstep', '--no-record')
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert '[recorder]' not in proc.stdout and not bag.exists()
    assert "'simulator': 0" in proc.stdout
    cpu = next(line for line in proc.stdout.splitlines() if 'CPU per node' in line)
    assert 'controller' in cpu and 'simulator' in cpu


def test_real_time_simulator_stops_quietly_on_ctrl_c(ros_domain):
    """Ctrl-C shuts the context down under the running loop thread: exit 0, no traceback."""
    files = [a for f in experiment_files('planar_circle') for a in ('--params-file', str(f))]
    proc = subprocess.Popen([sys.executable, '-m', 'soft_arm_sim.ros.simulator_node', '--ros-args',
                             *files, '-p', 'marker_rate_hz:=0.0'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = proc.stdout.readline()                  # constructed: the loop thread runs
    assert 'real time' in first, first
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    out = first + proc.communicate(timeout=20)[0]
    assert proc.returncode == 0 and 'Traceback' not in out, out


def test_set_reaches_every_node_or_the_one_it_names():
    cmds = node_commands('planar_circle', 1.0, overrides={'gains.kp': [2.0],
                                                          'simulator:arm.stiffness': [0.06]})
    assert 'simulator:arm.stiffness:=[0.06]' in cmds['simulator']
    assert not any('arm.stiffness' in a for a in cmds['controller'] + cmds['trajectory'])
    for node in ('simulator', 'controller', 'trajectory'):
        assert f'{node}:gains.kp:=[2.0]' in cmds[node]


def test_set_with_an_unknown_node_is_a_configuration_error(capsys):
    from soft_arm_control.bringup.bringup import main
    assert main(['planar_circle', '--set', 'simulatr:arm.stiffness=[0.06]']) == 2
    assert 'simulatr:arm.stiffness' in capsys.readouterr().err


def test_metrics_line_shows_the_keys_a_run_has():
    from soft_arm_control.bringup.bringup import metrics_line
    line = metrics_line({'rms_error_m': 0.0123456789, 'diverged': False, 'final_error_m': None,
                         'failure': None, 'loop': {'states': 1000, 'latency_p99_ms': 0.8}})
    assert line == 'diverged False, RMS tip error, m 0.0123457, states 1000, p99, ms 0.8'
    assert metrics_line({}) == ''
    failed = metrics_line({'rms_error_m': 0.5, 'diverged': True, 'failure': 'diverged: at t = 2 s'})
    assert failed == 'FAILED: diverged: at t = 2 s, diverged True, RMS tip error, m 0.5'


def test_a_diverging_lockstep_run_fails_and_its_bag_says_why(tmp_path, ros_domain):
    """The plant leaves max_abs_q = 0.1 rad (at t ≈ 2.05 s): the simulator exits 3, the
    launch fails naming it, the metrics say diverged with the simulator's reason first."""
    import io
    from soft_arm_control.bringup.bringup import launch as run
    out = io.StringIO()
    result = run('planar_circle', duration=3.0, lockstep=True, bag_dir=str(tmp_path),
                 run_name='div', overrides={'simulator:sim.max_abs_q': 0.1}, realtime=False,
                 out=out)
    text = out.getvalue()
    assert result.code == 1 and result.returncodes['simulator'] == 3, text[-3000:]
    assert result.failed == ['simulator']
    assert '[launch] FAILED: simulator (exit 3: the plant diverged)' in text
    assert result.metrics['diverged'] is True
    assert result.metrics['failure'].startswith('diverged: plant diverged at t = 2.0'), \
        result.metrics['failure']
    line = next(x for x in text.splitlines() if x.startswith('[launch] metrics: '))
    assert line.startswith('[launch] metrics: FAILED: diverged: plant diverged at t = ')
    assert 2.0 < result.metrics['duration_s'] < 2.1          # the states stop at divergence


def test_a_failed_recorder_fails_the_launch_with_one_line(tmp_path, ros_domain):
    """The recorder cannot create its bag (its folder is under a file): exit 1, and one
    line names the recorder."""
    (tmp_path / 'file').write_text('')
    proc = subprocess.run([sys.executable, '-m', 'soft_arm_control.bringup.bringup',
                           'planar_circle', '--duration', '0.2', '--lockstep', '--no-realtime',
                           '--bag-dir', str(tmp_path / 'file' / 'bags'), '--run-name', 'r'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    failed = [line for line in proc.stdout.splitlines() if 'FAILED' in line]
    assert len(failed) == 1 and 'recorder (exit' in failed[0], proc.stdout[-3000:]


def test_a_failed_analysis_or_a_bag_without_metadata_is_a_failure(tmp_path, monkeypatch):
    import io
    from soft_arm_control.bringup.bringup import check_bag

    def broken(bag):
        raise ValueError('no states')
    monkeypatch.setattr(analyze, 'analyze_bag', broken)
    why, out = [], io.StringIO()
    assert check_bag(tmp_path, True, why, out) is None
    assert why == [f'the bag {tmp_path} has no metadata.yaml']
    (tmp_path / 'metadata.yaml').write_text('')
    why = []
    assert check_bag(tmp_path, True, why, out) is None
    assert why == [f'analysis of {tmp_path}: ValueError: no states'] and not out.getvalue()
    why = []
    assert check_bag(tmp_path, False, why, out) is None and why == []
