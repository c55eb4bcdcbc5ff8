"""The sparse suite's sensor topics, decoded for an :class:`EstimateFeed` (rclpy types).

One place for what the ``estimator`` node and the controller (hosting the filter) subscribe
to besides ``joint_states``: ``sensors/tip`` (``geometry_msgs/PointStamped``) and
``sensors/imu/link_<i>`` (``sensor_msgs/Imu``) for the feed's ``tip_imu`` suite, nothing for
the joints suite (its samples come with the state).
"""
from __future__ import annotations

from typing import Callable, Iterator

import numpy as np
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Imu

from soft_arm_sim.io import topics


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def sensor_subscriptions(feed, after: Callable[[], None]) -> Iterator[tuple]:
    """(message type, topic, callback) for each sensor topic of ``feed``'s suite; each
    callback hands its sample to the feed, then calls ``after()`` (estimate what is due)."""
    if feed.sparse is None:
        return

    def on_tip(msg: PointStamped) -> None:
        feed.on_tip(_ns(msg.header.stamp), np.array([msg.point.x, msg.point.y, msg.point.z]))
        after()
    yield PointStamped, topics.TIP_MEASURED, on_tip

    def imu_callback(link: int):
        def on_imu(msg: Imu) -> None:
            o, w = msg.orientation, msg.angular_velocity
            feed.on_imu(link, _ns(msg.header.stamp), np.array([o.x, o.y, o.z, o.w]),
                        np.array([w.x, w.y, w.z]))
            after()
        return on_imu
    for link in feed.links:
        yield Imu, topics.imu_topic(link), imu_callback(link)
