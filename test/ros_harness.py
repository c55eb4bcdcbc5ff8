"""Test support for real rclpy/DDS tests: one context and executor with a probe node
(:class:`Harness`), and the contract's messages built by hand (σ, states, targets)."""
from __future__ import annotations

import time

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from soft_arm_sim.config.param_files import experiment_files
from soft_arm_sim.io import topics
from soft_arm_sim.ros.qos import STATE_QOS

PARAM_FILES = [str(f) for f in experiment_files('planar_circle')]   # base files first


class Harness:
    """One rclpy context (this test's domain) with the experiment's parameter files, one
    EventsExecutor, and a probe node for test publishers/subscribers."""

    def __init__(self, files=PARAM_FILES):
        self.ctx = rclpy.Context()
        args = ['--ros-args'] + [a for f in files for a in ('--params-file', f)]
        rclpy.init(context=self.ctx, args=args)
        self.exe = EventsExecutor(context=self.ctx)
        self.probe = rclpy.create_node('probe', context=self.ctx)
        self.exe.add_node(self.probe)
        self.nodes = [self.probe]

    def add(self, cls, remap: dict | None = None, **params):
        """A node of ``cls`` with ``params``; ``remap`` {from: to} its topics (``-r``)."""
        extra = {'cli_args': ['--ros-args'] + [a for k, v in remap.items()
                                               for a in ('-r', f'{k}:={v}')]} if remap else {}
        node = cls(context=self.ctx,
                   parameter_overrides=[Parameter(k, value=v) for k, v in params.items()],
                   **extra)
        self.exe.add_node(node)
        self.nodes.append(node)
        return node

    def collect(self, msg_type, topic, qos=None) -> list:
        """Every message received on ``topic``, with its arrival time (steady, s)."""
        got = []
        # deep enough that a probe starved on a busy machine loses nothing (reliable)
        qos = qos or QoSProfile(depth=100_000, reliability=ReliabilityPolicy.RELIABLE)
        self.probe.create_subscription(msg_type, topic,
                                       lambda m: got.append((time.monotonic(), m)), qos)
        return got

    def publisher(self, msg_type, topic):
        return self.probe.create_publisher(msg_type, topic, STATE_QOS)

    def spin_until(self, cond, timeout=10.0) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.exe.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def wait_matched(self, pub, n=1, timeout=5.0) -> None:
        assert self.spin_until(lambda: pub.get_subscription_count() >= n, timeout)

    def close(self) -> None:
        for node in self.nodes:
            node.destroy_node()
        self.exe.shutdown()
        rclpy.shutdown(context=self.ctx)


def sigma_msg(values, stamp_ns: int = 0, names=None) -> JointState:
    """σ as the contract has it (JointState, σ in effort); stamp 0: a σ of no state, by
    hand; ``names`` default: the synergy names for len(values)."""
    msg = JointState(name=topics.sigma_names(len(values)) if names is None else names,
                     effort=[float(v) for v in values])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return msg


def state_msg(names, q, v, t_ns: int) -> JointState:
    msg = JointState(name=list(names), position=[float(x) for x in q],
                     velocity=[float(x) for x in v])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.header.frame_id = 'base'
    return msg


def target_msg(x, frame='base', t_ns=0) -> PointStamped:
    msg = PointStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.point.x, msg.point.y, msg.point.z = (float(c) for c in x)
    return msg


# -- controller: bad input ----------------------------------------------------------------
