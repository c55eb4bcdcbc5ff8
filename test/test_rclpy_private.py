"""The rclpy internals that soft_arm_sim.ros.rclpy_private relies on still behave as it
assumes: a detached subscription is served by no executor, yet its own wait set wakes on it
and takes it. Fails when rclpy changes underneath the adapter."""
import time

import rclpy
from rclpy.experimental import EventsExecutor
from std_msgs.msg import String

from soft_arm_sim.ros import rclpy_private
from soft_arm_sim.ros.executors import OwnSubscription
from soft_arm_sim.ros.qos import STATE_QOS


def test_a_detached_subscription_is_waited_on_and_taken_by_its_owner_only(ros_domain):
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('adapter_probe', context=ctx)
        served = []
        own = OwnSubscription(node, String, 'adapter/own', STATE_QOS)
        assert own.sub not in list(node.subscriptions)          # detached
        node.create_subscription(String, 'adapter/own', served.append, STATE_QOS)
        pub = node.create_publisher(String, 'adapter/own', STATE_QOS)
        exe = EventsExecutor(context=ctx)
        exe.add_node(node)
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() < 2 and time.monotonic() < end:
            exe.spin_once(timeout_sec=0.01)
        pub.publish(String(data='x'))
        assert own.wait(10.0)                                    # woken by its own wait set
        taken = [m.data for m, stamp in own.take()]
        assert taken == ['x']
        end = time.monotonic() + 10.0
        while not served and time.monotonic() < end:
            exe.spin_once(timeout_sec=0.01)
        assert [m.data for m in served] == ['x']                 # the attached one: executor
        assert own.wait(0.0) is False                            # nothing left for the owner
        own.destroy()
        ws = rclpy_private.wait_set(node, 2)
        ws.destroy_when_not_in_use()
        exe.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
