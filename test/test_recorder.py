"""recorder node: a real recorder process, a real publisher, real bags read back."""
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from soft_arm_sim.io import bagio
from soft_arm_sim.ros.qos import STATE_QOS
from soft_arm_sim.io.topics import JOINT_STATES, TYPES

N_MESSAGES = 300
WAIT_S = 20.0            # bound of every wait for discovery / the recorder (loaded machine)


def start_recorder(tmp_path, run, *params):
    cmd = [sys.executable, '-m', 'soft_arm_sim.ros.recorder_node', '--ros-args',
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
    got = [bagio.deserialize(raw, ty) for _, ty, _, raw in bagio.iter_raw(bag)]
    assert len(got) == N_MESSAGES, out
    np.testing.assert_array_equal([m.position[0] for m in got], np.arange(N_MESSAGES))
    assert [m.header.stamp.nanosec for m in got[:3]] == [0, 1_000_000, 2_000_000]
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == N_MESSAGES and len(info['files']) >= 2
    assert info['topics_with_message_count'][0]['topic_metadata']['type'] == \
        TYPES[JOINT_STATES]
    assert bagio.read_metadata(bag)['recorder_params']['storage'] == storage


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
        got = [bagio.deserialize(raw, ty).position[0] for _, ty, _, raw in bagio.iter_raw(bag)]
    assert len(got) == in_closed and in_closed < k
    np.testing.assert_array_equal(got, np.arange(in_closed))
