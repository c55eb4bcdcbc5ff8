"""trajectory — streams x_d(t), ẋ_d(t), ẍ_d(t) of the core
:class:`~soft_arm_control.targets.Trajectory` (e.g. the circle (27) or (29)).

``target``, ``target/velocity`` and ``target/acceleration`` carry identical stamps, frame
``base``; velocity and acceleration are published before the target.

* timer mode (default): every 1/``rate_hz`` s of the node clock (sim time with
  ``use_sim_time``), stamp = now, evaluated at t = now − t_0.
* ``sync_to_state: true`` (lockstep): one target per new ``joint_states`` stamp t_k,
  stamped t_k and evaluated at t = t_k − t_0 — the offline runner's x_d(t_k). With
  ``sync_lookahead`` the target of the next state (t_k + the last stamp spacing) is sent
  as soon as state k arrives, so the controller never waits for it. ``sync_every: N``
  publishes only for every N-th state (and, with the lookahead, for the state N ahead): in
  real time the controller extrapolates x_d over the gap from ẋ_d and ẍ_d (error
  ≈ x⃛_d Δt³/6, 3·10⁻⁸ m for (27) at N = 10, 1 kHz) and the loop carries a tenth of the
  target traffic. A republished state (lockstep, after a lost message) gets its target
  again.

t_0 (``time_zero``): ``start`` — timer mode: the node clock when the node starts; sync
mode: 0, the simulation's time origin. ``first_state`` — the stamp of the first
``joint_states`` received (timer mode waits for it). A state stamp going backwards (a
restarted simulator) restarts the trajectory. The task dimension m follows ``arm.type``.
"""
from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from soft_arm_sim import topics
from soft_arm_sim.arm_model import ARM_PARAMS
from soft_arm_sim.params import Param
from soft_arm_sim.ros_util import STATE_QOS, SoftArmNode, after_discovery, declare_params, \
    run_node

from .targets import TRAJECTORY_PARAMS, Trajectory

NODE_PARAMS = [
    Param('rate_hz', 100.0, 'timer mode: publication rate (node clock), Hz', lo=0.01, hi=1e5),
    Param('time_zero', 'start', 'origin t_0 of the trajectory time', choices=('start',
                                                                             'first_state')),
    Param('sync_to_state', False, 'publish one target per joint_states stamp (lockstep)'),
    Param('sync_lookahead', True, 'sync_to_state: also send the next state\'s target at once'),
    Param('wait_for_node', '', "publish (and subscribe to joint_states) only once the node "
          "of this name (e.g. 'recorder') subscribes to the target topics; '' = at once"),
    Param('sync_every', 1, 'sync_to_state: publish for every N-th state only (the controller '
          'extrapolates in between with the feed-forward); 1 in lockstep', lo=1, hi=100000),
]


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class TrajectoryNode(SoftArmNode):
    NODE_NAME = 'trajectory'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, ARM_PARAMS + TRAJECTORY_PARAMS + NODE_PARAMS)
        self.m = 2 if p['arm.type'] == 'planar' else 3
        self.traj = Trajectory(self.m, p)
        self.sync = p['sync_to_state']
        self.lookahead = p['sync_lookahead']
        self.every = p['sync_every']
        self.states_seen = 0
        self.from_first_state = p['time_zero'] == 'first_state'
        self.t0_ns: int | None = None if self.from_first_state or self.sync else \
            self.get_clock().now().nanoseconds
        if self.sync and not self.from_first_state:
            self.t0_ns = 0
        self.last_state_ns: int | None = None
        self.published_ns = -1          # newest stamp published (sync mode)
        self.count = {'targets_published': 0, 'restarts': 0}
        self.pub_x = self.create_publisher(PointStamped, topics.TARGET, STATE_QOS)
        self.pub_v = self.create_publisher(Vector3Stamped, topics.TARGET_VELOCITY, STATE_QOS)
        self.pub_a = self.create_publisher(Vector3Stamped, topics.TARGET_ACCELERATION, STATE_QOS)
        self.ready = False
        after_discovery(self, (topics.TARGET, topics.TARGET_VELOCITY,
                               topics.TARGET_ACCELERATION), p['wait_for_node'], self.start)
        if not self.sync:
            self.create_timer(1.0 / p['rate_hz'], self.on_timer)
        self.get_logger().info(f'trajectory {self.traj.kind} (m = {self.m}), '
                               + ('one target per state' if self.sync else
                                  f'{p["rate_hz"]:g} Hz') + f', t_0 = {p["time_zero"]}')

    def start(self) -> None:
        """Begin: subscribe to the states (sync or first_state) and let the timer publish."""
        self.ready = True
        if self.sync or self.from_first_state:
            # raw: only the stamp is needed, not the 3n floats and n names of a state
            self.create_subscription(JointState, topics.JOINT_STATES, self.on_state_raw,
                                     STATE_QOS, raw=True)

    def publish(self, stamp_ns: int) -> None:
        """Publish ẋ_d, ẍ_d, then x_d at t = stamp − t_0, stamped ``stamp_ns``."""
        xd, vd, ad = self.traj.sample((stamp_ns - self.t0_ns) * 1e-9)
        stamp = _stamp(stamp_ns)
        pad = [0.0] * (3 - self.m)
        for pub, vec in ((self.pub_v, vd), (self.pub_a, ad)):
            msg = Vector3Stamped()
            msg.header.stamp, msg.header.frame_id = stamp, topics.BASE_FRAME
            msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in list(vec) + pad)
            pub.publish(msg)
        msg = PointStamped()
        msg.header.stamp, msg.header.frame_id = stamp, topics.BASE_FRAME
        msg.point.x, msg.point.y, msg.point.z = (float(c) for c in list(xd) + pad)
        self.pub_x.publish(msg)
        self.count['targets_published'] += 1

    def on_state_raw(self, raw: bytes) -> None:
        """A serialized JointState: CDR header (4 bytes), then header.stamp (int32, uint32)."""
        if len(raw) < 12 or raw[1] != 1:               # not little-endian CDR: decode fully
            self.on_state(deserialize_message(raw, JointState))
            return
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        self.on_stamp(sec * 1_000_000_000 + nanosec)

    def on_state(self, msg: JointState) -> None:
        self.on_stamp(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def on_stamp(self, ns: int) -> None:
        last = self.last_state_ns
        if last is not None and ns < last:
            self.get_logger().warning('joint_states stamp went backwards: restarting')
            self.count['restarts'] += 1
            last = None
            self.published_ns = -1
            if self.from_first_state:
                self.t0_ns = None
        if self.t0_ns is None:
            self.t0_ns = ns
        self.last_state_ns = ns
        if not self.sync:
            return
        if last is not None and ns == last:          # republished (lockstep): answer again
            self.publish(ns)
            return
        self.states_seen += 1
        if (self.states_seen - 1) % self.every:
            return
        if ns > self.published_ns:
            self.publish(ns)
            self.published_ns = ns
        if self.lookahead and last is not None and ns > last:
            ahead = ns + self.every * (ns - last)
            if ahead > self.published_ns:
                self.publish(ahead)
                self.published_ns = ahead

    def on_timer(self) -> None:
        if not self.ready or self.t0_ns is None:
            return                      # time_zero = first_state: no state yet
        now = self.get_clock().now().nanoseconds
        if now >= self.t0_ns:
            self.publish(now)


def main(args=None) -> int:
    return run_node(TrajectoryNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
