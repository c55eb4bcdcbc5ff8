"""Hostile but honest traffic from another process during a real stack run: spoofed states
with the right joint names, foreign-frame and base targets, σ of the wrong length, huge σ
stamped 0 (by hand: refused beside the stack's controller) and σ of other names. The run
does not diverge, the launch exits 0, the bag is analysable and every refusal is
counted."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState
from rclpy.executors import SingleThreadedExecutor

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.param_files import experiment_params
from soft_arm_sim.io import topics
from soft_arm_sim.ros.qos import STATE_QOS
from soft_arm_control.analysis import analyze
import pytest

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')


def hostile_messages(names):
    n = len(names)
    for q, stamp_ns in ((1e6, 10**18), (0.3, 0), (0.3, 5_000_000)):    # huge, past, repeated
        js = JointState(name=list(names), position=[q] * n, velocity=[0.0] * n)
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        js.header.frame_id = 'base'
        yield topics.JOINT_STATES, js
    for frame, xy in (('world', (0.3, 0.2)), ('base', (0.0, 0.0))):      # foreign, at base
        t = PointStamped()
        t.header.frame_id, (t.point.x, t.point.y) = frame, xy
        yield topics.TARGET, t
    sigma = lambda v, names=topics.sigma_names(2): JointState(name=names, effort=v)  # noqa: E731
    yield topics.SIGMA, sigma([1.0, 2.0, 3.0])                              # wrong length
    yield topics.SIGMA, sigma([1e12, -1e12])                                # huge, stamped 0
    yield topics.SIGMA, sigma([1e12, -1e12], ['elbow', 'wrist'])            # other names


def test_hostile_traffic_changes_nothing_that_matters(tmp_path, ros_domain):
    run = tmp_path / 'hostile'
    proc = subprocess.Popen([sys.executable, '-m', 'soft_arm_control.bringup.bringup',
                             'planar_circle', '--duration', '4', '--lockstep', '--bag-dir',
                             str(tmp_path), '--run-name', 'hostile'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    names = ArmModel(experiment_params('planar_circle', 'simulator')).joint_names
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('intruder', context=ctx)
    pubs = {t: node.create_publisher(type(m), t, STATE_QOS) for t, m in hostile_messages(names)}
    newest = [-1]

    def on_state(msg):
        newest[0] = max(newest[0], msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    node.create_subscription(JointState, topics.JOINT_STATES, on_state, STATE_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 60.0
        while newest[0] < 10_000_000 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)       # the run is up: 10 states answered
        assert newest[0] >= 10_000_000, "the stack did not start"
        end = time.monotonic() + 3.0
        while proc.poll() is None and time.monotonic() < end:
            for topic, msg in hostile_messages(names):
                pubs[topic].publish(msg)
            time.sleep(0.02)
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, out[-4000:]
    log, metrics = analyze.analyze_bag(run)
    assert not metrics['diverged']
    err = np.linalg.norm(log.x - log.xd, axis=1)
    assert np.all(np.isfinite(err)) and err[-1] < err[0]            # still converging
    assert metrics['loop']['skipped_total'] > 0       # the hostile traffic was there (the bag)
