"""The only place that uses rclpy internals (Jazzy), isolated so that a change of rclpy
breaks one module and its test (test/test_rclpy_private.py), not the nodes.

rclpy has no public API for a subscription that no executor serves, nor for waiting on one
subscription from one's own thread; :class:`~soft_arm_sim.ros.executors.OwnSubscription`
needs both.
"""
from __future__ import annotations

from rclpy.node import Node


def detach_from_executors(node: Node, sub) -> None:
    """Take ``sub`` out of ``node``'s list of subscriptions, which every executor (the
    EventsExecutor included) iterates: no executor serves it afterwards. rclpy keeps no
    other record of it; ``sub.destroy()`` still releases it."""
    node._subscriptions.remove(sub)                 # noqa: SLF001


def wait_set(node: Node, subscriptions: int = 1):
    """A bare rcl wait set of ``subscriptions`` subscription slots in ``node``'s context
    (``clear_entities``, ``add_subscription(handle)``, ``wait(timeout_ns)``,
    ``is_ready('subscription', i)``, ``destroy_when_not_in_use``)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    return _rclpy.WaitSet(subscriptions, 0, 0, 0, 0, 0, node.context.handle)
