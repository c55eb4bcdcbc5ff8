"""recorder node: a real recorder process, a real publisher, real bags read back."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import rclpy.executors
import yaml
from rclpy.duration import Duration
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from soft_arm_sim.io import bag_reader, bagio, provenance
from soft_arm_sim.ros.qos import STATE_QOS
from soft_arm_sim.io.topics import JOINT_STATES, TYPES

N_MESSAGES = 300
WAIT_S = 60.0            # bound of every wait for discovery / the recorder (loaded machine)


def start_recorder(tmp_path, run, *params):
    cmd = [sys.executable, '-m', 'soft_arm_sim.recording.recorder_node', '--ros-args',
           '-p', f'bag_dir:={tmp_path}', '-p', f'run_name:={run}',
           '-p', f'topics:=[{JOINT_STATES}]']
    for p in params:
        cmd += ['-p', p]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class Publisher:
    """A JointState publisher in this process (own rclpy context, no signal handlers)."""

    def __init__(self):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('test_publisher', context=self.ctx)
        self.pub = self.node.create_publisher(JointState, JOINT_STATES, STATE_QOS)

    def wait_for_recorder(self, proc):
        deadline = time.monotonic() + WAIT_S
        while self.pub.get_subscription_count() < 1:
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, 'recorder never subscribed'
            time.sleep(0.02)
        time.sleep(0.5)       # matched here ≠ matched there yet: let discovery settle

    def publish(self, k):
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = k // 1000, (k % 1000) * 1_000_000
        msg.name = ['j0', 'j1']
        msg.position = [float(k), -0.5 * k]
        self.pub.publish(msg)

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def publisher(ros_domain):
    pub = Publisher()
    yield pub
    pub.close()


def stop(proc, sig):
    proc.send_signal(sig)
    try:
        out, _ = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f'recorder did not stop on {sig!r}:\n{out}')
    return proc.returncode, out


@pytest.mark.parametrize('storage,sig', [('mcap', signal.SIGINT), ('sqlite3', signal.SIGTERM)])
def test_signal_closes_bag_with_every_message(tmp_path, publisher, storage, sig):
    proc = start_recorder(tmp_path, 'run', f'storage:={storage}', 'segment_s:=0.2')
    try:
        publisher.wait_for_recorder(proc)
        for k in range(N_MESSAGES):
            publisher.publish(k)
            time.sleep(0.002)
        assert publisher.pub.wait_for_all_acked(Duration(seconds=WAIT_S))
    finally:
        code, out = stop(proc, sig)
    assert code == 0, out
    bag = tmp_path / 'run'
    got = [bagio.deserialize(raw, ty) for _, ty, _, raw in bag_reader.iter_raw(bag)]
    assert len(got) == N_MESSAGES, out
    np.testing.assert_array_equal([m.position[0] for m in got], np.arange(N_MESSAGES))
    assert [m.header.stamp.nanosec for m in got[:3]] == [0, 1_000_000, 2_000_000]
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == N_MESSAGES and len(info['files']) >= 2
    assert info['topics_with_message_count'][0]['topic_metadata']['type'] == \
        TYPES[JOINT_STATES]
    # absolute names, as rosbag2 stores them (an independent reader sees them so) …
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        assert {c.topic for c in reader.connections} == {'/' + JOINT_STATES}
    assert set(bag_reader.bag_info(bag)['topics']) == {JOINT_STATES}   # … our reader: contract names
    assert provenance.read_metadata(bag)['recorder_params']['storage'] == storage


def test_sigkill_loses_at_most_the_open_segment(tmp_path, publisher):
    proc = start_recorder(tmp_path, 'killed', 'segment_s:=0.5')
    bag = tmp_path / 'killed'
    k = 0
    try:
        publisher.wait_for_recorder(proc)
        deadline = time.monotonic() + WAIT_S
        closed = []
        while len(closed) < 2:                   # publish until two segments are closed
            assert time.monotonic() < deadline, 'segments never closed'
            publisher.publish(k)
            k += 1
            time.sleep(0.002)
            info = yaml.safe_load((bag / 'metadata.yaml').read_text())
            closed = info['rosbag2_bagfile_information']['files']
        for _ in range(50):                      # the open segment has messages when killed
            publisher.publish(k)
            k += 1
        while not any(bag.glob('killed_*/*')):   # a kill right after a split finds no open
            assert time.monotonic() < deadline, 'no open segment'    # segment yet: wait
            time.sleep(0.002)
        time.sleep(0.05)                         # > poll_period_s: the burst is written
    finally:
        proc.kill()
        proc.communicate(timeout=WAIT_S)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    in_closed = sum(f['message_count'] for f in info['files'])
    assert len(info['files']) >= 2
    with pytest.warns(UserWarning, match='killed_'):      # the open segment is named
        got = [bagio.deserialize(raw, ty).position[0] for _, ty, _, raw in bag_reader.iter_raw(bag)]
    assert len(got) == in_closed and in_closed < k
    np.testing.assert_array_equal(got, np.arange(in_closed))


def test_gaps_in_the_stamps_are_counted_and_reported(tmp_path, publisher):
    """States 100…119 never published: the recorder counts 20 lost in one gap, on
    /diagnostics, in the metadata and in its final line."""
    from diagnostic_msgs.msg import DiagnosticArray
    seen = {}
    publisher.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: seen.update({kv.key: kv.value for st in m.status if st.name == 'recorder'
                               for kv in st.values}), 10)
    proc = start_recorder(tmp_path, 'gaps', 'diagnostics_rate_hz:=20.0')
    try:
        publisher.wait_for_recorder(proc)
        for k in range(300):
            if not 100 <= k < 120:
                publisher.publish(k)
            time.sleep(0.001)
        assert publisher.pub.wait_for_all_acked(Duration(seconds=WAIT_S))
        deadline = time.monotonic() + WAIT_S
        while seen.get('lost_joint_states') != '20':
            assert time.monotonic() < deadline, seen
            _spin(publisher)
    finally:
        code, out = stop(proc, signal.SIGINT)
    assert code == 0, out
    assert seen['gaps_joint_states'] == '1' and seen['messages_written'] == '280'
    status = provenance.read_recorder_status(tmp_path / 'gaps')
    assert status['lost'] == {JOINT_STATES: 20} and status['messages_written'] == 280
    assert status['gaps'][JOINT_STATES]['longest_gap_s'] == pytest.approx(0.020)
    assert f'{tmp_path / "gaps"} (280 messages, 1 segments; missing in the stamps: ' \
           'joint_states 20)' in out


def _spin(publisher):
    ex = rclpy.executors.SingleThreadedExecutor(context=publisher.ctx)
    ex.add_node(publisher.node)
    ex.spin_once(timeout_sec=0.05)
    ex.remove_node(publisher.node)


@pytest.mark.parametrize('run', ['../escape', 'a/b', '/tmp/abs', '..'])
def test_run_name_outside_bag_dir_is_refused(tmp_path, ros_domain, run):
    proc = start_recorder(tmp_path / 'bags', run)
    out, _ = proc.communicate(timeout=WAIT_S * 3)
    assert proc.returncode == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and 'run_name' in lines[0], out
    assert not (tmp_path / 'escape').exists() and not (tmp_path / 'bags').exists()


@pytest.fixture
def small_disk(tmp_path):
    """A 2-MiB tmpfs (root only; else the test is skipped: the writer's failure path is
    covered by injected errors in test_bagio)."""
    where = tmp_path / 'disk'
    where.mkdir()
    if subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(where)],
                      capture_output=True).returncode:
        pytest.skip('cannot mount a tmpfs here')
    yield where
    subprocess.run(['umount', '-l', str(where)], check=False)


def test_full_disk_closes_the_bag_and_exits_4(small_disk, publisher):
    """The recorder on a 2-MiB disk: it stops recording with one line once less than
    min_free_mb is free, every message written is readable, exit status 4 at the end."""
    proc = start_recorder(small_disk, 'full', 'min_free_mb:=1.0', 'segment_s:=0.3')
    big = [f'j{i}' for i in range(500)]             # ≈ 16 kB per state
    k, closed = 0, []
    try:
        publisher.wait_for_recorder(proc)
        deadline = time.monotonic() + WAIT_S
        while True:                                  # until the recorder stops listening
            msg = JointState(name=big, position=[float(k)] * 500)
            msg.header.stamp.sec, msg.header.stamp.nanosec = k // 1000, (k % 1000) * 10**6
            publisher.pub.publish(msg)
            k += 1
            time.sleep(0.002)
            if publisher.pub.get_subscription_count() == 0:
                break
            assert time.monotonic() < deadline and proc.poll() is None, 'never full'
    finally:
        code, out = stop(proc, signal.SIGINT)
    assert code == 4, out
    failures = [ln for ln in out.splitlines() if 'bag writing failed' in ln]
    assert len(failures) == 1 and 'disk full' in failures[0], out
    assert 'Traceback' not in out
    got = [bagio.deserialize(r, ty).position[0] for _, ty, _, r in
           bag_reader.iter_raw(small_disk / 'full')]
    info = yaml.safe_load((small_disk / 'full' / 'metadata.yaml').read_text())
    assert 0 < len(got) == info['rosbag2_bagfile_information']['message_count'] < k
    np.testing.assert_array_equal(got, np.arange(len(got)))


def test_provenance_takes_only_parameter_files(tmp_path):
    """config_files of a run: ROS parameter files only (their text goes into the bag)."""
    from soft_arm_sim.config.params import ConfigError
    from soft_arm_sim.recording.record_plan import bag_path, run_config
    good = tmp_path / 'run.yaml'
    good.write_text('/**:\n  ros__parameters:\n    sim:\n      step_s: 0.001\n')
    assert run_config([str(good)], [''])['files'] == {str(good): good.read_text()}
    secret = tmp_path / 'id_rsa'
    secret.write_text('-----BEGIN KEY-----\n')
    for bad, words in ((secret, 'not a ROS parameter file'), ('/etc/passwd', 'not a ROS')):
        with pytest.raises(ConfigError, match=words):
            run_config([str(bad)], [''])
    assert bag_path(str(tmp_path), 'run_1') == tmp_path / 'run_1'
