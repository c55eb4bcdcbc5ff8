"""Everything the simulator publishes, stamped in simulation time (rclpy).

``joint_states`` goes out as bytes encoded in place (it is on the loop's critical path):
the state as the sensors measure it; when they are not exact, the true state goes out on
``joint_states/ground_truth`` too (same stamp and effort); the tip tracker and IMUs of the
``tip_imu`` suite go out before it (:mod:`.sparse_outputs`). ``tip`` (the true tip) only when
someone listens; ``tip/ground_truth`` every state when the plant's tip is not h(q) (a rod);
``/clock`` every ``clock_every`` states; markers are drawn from a snapshot with their own
Pinocchio data, so the loop never waits for them.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import Param
from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.ros.diagnostics import diagnostic_array, stamp_of
from soft_arm_sim.ros.markers import MarkerArray, arm_markers
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.ros.sparse_outputs import SparseOutputs


class SimOutputs:
    """The simulator's publishers; ``node`` provides ``arm`` and ``p`` (its parameters)."""

    PARAMS = [
        Param('marker_rate_hz', 10.0, 'arm_markers rate (wall), Hz; 0 disables', lo=0.0,
              hi=1000.0),
        Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
        Param('clock_rate_hz', 100.0, '/clock rate in simulated time, Hz (0: no /clock)',
              lo=0.0, hi=1e6),
        Param('wait_for_subscribers', 0, 'publish the first state once joint_states has this '
              'many subscriptions', lo=0, hi=1000),
        Param('wait_for_clock_subscribers', 0, '... and /clock this many (a trajectory synced '
              'to /clock)', lo=0, hi=1000),
        Param('wait_for_sigma_publishers', 0, '... and sigma this many publishers (so that '
              'the first σ is not lost to discovery)', lo=0, hi=1000),
    ]

    def __init__(self, node, period: float):
        p, self.node, self.arm = node.p, node, node.arm
        self.state = node.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        sensors, n = node.loop.sensors, self.arm.n
        self._js = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME, (
            n * sensors.joints, n * (sensors.joints and sensors.velocity), n))
        self._full = None if self._js.blocks[0][1] and self._js.blocks[1][1] else \
            JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)   # the ground truth
        self.sparse = None if sensors.sparse is None else SparseOutputs(node, sensors.sparse)
        self.truth = (None if node.loop.sensors.exact else
                      node.create_publisher(JointState, topics.GROUND_TRUTH, STATE_QOS))
        self.tip = node.create_publisher(PointStamped, topics.TIP, STATE_QOS)
        self.tip_truth = (node.create_publisher(PointStamped, topics.TIP_TRUTH, STATE_QOS)
                          if node.loop.plant.own_tip else None)
        self.clock = (node.create_publisher(Clock, topics.CLOCK, STATE_QOS)
                      if p['clock_rate_hz'] > 0 else None)
        self.clock_every = max(1, round(1.0 / (period * (p['clock_rate_hz'] or 1.0))))
        self.diag = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.markers = node.create_publisher(MarkerArray, topics.MARKERS, 10)
        node.create_publisher(String, topics.ROBOT_DESCRIPTION, LATCHED_QOS).publish(
            String(data=self.arm.urdf))
        self.marker_arm: ArmModel | None = None      # own Pinocchio data, made when first drawn

    def publish_state(self, loop) -> None:
        """State k of ``loop`` (a :class:`~soft_arm_sim.plant.sim_loop.SimLoop`) stamped
        k·period: joint_states measured (effort = τ held), the ground truth unless sensing is
        exact, the true tip, /clock."""
        k, stamp, q, tau_held = loop.k, stamp_of(loop.stamp_ns()), loop.plant.q, loop.tau_held
        qm, vm = loop.measured()
        if self.sparse is not None:                    # the samples before the state
            self.sparse.publish(loop.readings())
        self.state.publish(self._js.encode(stamp.sec, stamp.nanosec, qm, vm, tau_held))
        if self.truth is not None:
            self.truth.publish((self._full or self._js).encode(stamp.sec, stamp.nanosec, q,
                                                               loop.plant.v, tau_held))
        for pub in (self.tip, self.tip_truth):
            if pub is not None and (pub is self.tip_truth or pub.get_subscription_count()):
                x = loop.tip()
                tip = PointStamped()
                tip.header.stamp, tip.header.frame_id = stamp, topics.BASE_FRAME
                tip.point.x, tip.point.y = float(x[0]), float(x[1])
                tip.point.z = float(x[2]) if x.size > 2 else 0.0
                pub.publish(tip)
        if self.clock is not None and k % self.clock_every == 0:
            self.clock.publish(Clock(clock=stamp))

    def publish_markers(self, ns: int, q, tau) -> None:
        self.marker_arm = self.marker_arm or ArmModel(self.node.p)
        self.markers.publish(arm_markers(self.marker_arm, q, tau, stamp_of(ns),
                                         topics.BASE_FRAME, self.arm.params['arm.link_radius']))

    def publish_diagnostics(self, level: int, message: str, values: dict, ns: int,
                            last: bool = False) -> None:
        """One /diagnostics; ``last`` (the run's end): wait up to 1 s until every reliable
        subscriber (the recorder) has acknowledged it, so the bag knows how the run ended
        even though the process exits right after."""
        self.diag.publish(diagnostic_array(self.node.NODE_NAME, level, message, values, ns))
        if last:
            self.diag.wait_for_all_acked(Duration(seconds=1.0))

    def ready(self) -> bool:
        """The first state may go out: joint_states, /clock and sigma have matched the
        listeners and publishers asked for (``wait_for_*``), so nothing is lost to DDS
        discovery. σ: the publishers matched by the σ subscription itself (the ROS graph
        may know a publisher before DDS has matched it: a state estimator between the
        simulator and the controller left the first σ to that gap, and lockstep waited
        for it forever)."""
        node, p = self.node, self.node.p
        return self.state.get_subscription_count() >= p['wait_for_subscribers'] and (
            self.clock is None or self.clock.get_subscription_count()
            >= p['wait_for_clock_subscribers']) and \
            node.sigma_sub.get_publisher_count() >= p['wait_for_sigma_publishers']
