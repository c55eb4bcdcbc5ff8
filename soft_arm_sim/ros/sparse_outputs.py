"""The sparse sensors' messages (``sensing.suite: tip_imu``, rclpy): tip tracker and IMUs.

Each :class:`~soft_arm_sim.plant.sparse_sensing.Reading` goes out stamped when it was taken:
the tip as geometry_msgs/PointStamped on ``sensors/tip`` (frame ``base``; z = 0 planar),
each IMU as sensor_msgs/Imu on ``sensors/imu/link_<i>`` (frame ``link_<i>``: orientation in
the base frame, angular velocity in the link's frame, covariances from the noise levels;
no linear acceleration: its covariance[0] = −1, REP 145).
"""
from __future__ import annotations

from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Imu

from soft_arm_sim.io import topics
from soft_arm_sim.ros.diagnostics import stamp_of
from soft_arm_sim.ros.qos import STATE_QOS


class SparseOutputs:
    """Publishers of the tip tracker and the IMUs of ``sparse``
    (:class:`~soft_arm_sim.plant.sparse_sensing.SparseSensors`) on ``node``."""

    def __init__(self, node, sparse):
        self.tip = node.create_publisher(PointStamped, topics.TIP_MEASURED, STATE_QOS)
        self.imu = {l: node.create_publisher(Imu, topics.imu_topic(l), STATE_QOS)
                    for l in sparse.links}
        self.cov_angle = [sparse.noise_angle ** 2, 0.0, 0.0, 0.0, sparse.noise_angle ** 2,
                          0.0, 0.0, 0.0, sparse.noise_angle ** 2]
        self.cov_rate = [sparse.noise_rate ** 2, 0.0, 0.0, 0.0, sparse.noise_rate ** 2,
                         0.0, 0.0, 0.0, sparse.noise_rate ** 2]

    def publish(self, readings) -> None:
        for r in readings:
            if r.kind == 'tip':
                msg = PointStamped()
                msg.header.stamp, msg.header.frame_id = stamp_of(r.stamp), topics.BASE_FRAME
                msg.point.x, msg.point.y = float(r.a[0]), float(r.a[1])
                msg.point.z = float(r.a[2]) if r.a.size > 2 else 0.0
                self.tip.publish(msg)
            elif r.kind == 'imu':
                msg = Imu()
                msg.header.stamp, msg.header.frame_id = stamp_of(r.stamp), f'link_{r.link}'
                o, w = msg.orientation, msg.angular_velocity
                o.x, o.y, o.z, o.w = (float(c) for c in r.a)
                w.x, w.y, w.z = (float(c) for c in r.b)
                msg.orientation_covariance = self.cov_angle
                msg.angular_velocity_covariance = self.cov_rate
                msg.linear_acceleration_covariance[0] = -1.0
                self.imu[r.link].publish(msg)
