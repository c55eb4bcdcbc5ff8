"""trajectory — streams x_d(t), ẋ_d(t), ẍ_d(t) of the core
:class:`~soft_arm_control.core.targets.Trajectory` (e.g. the circle (27) or (29)).

``target``, ``target/velocity`` and ``target/acceleration`` carry identical stamps, frame
``base``; velocity and acceleration are published before the target.

* timer mode (``sync_to_state: false``): every 1/``rate_hz`` s of the node clock (sim time with
  ``use_sim_time``), stamp = now, evaluated at t = now − t_0.
* ``sync_to_state: true`` (default, driven by the simulator's ``/clock``): targets on the
  simulation time axis, driven by the stamps of
  ``sync_topic`` (``joint_states``, or the simulator's ``/clock``, a tenth of the
  messages), evaluated at t = stamp − t_0 — the offline runner's x_d(t_k):

  - ``trajectory.sample_period_s: 0`` — one target per source stamp, and the next stamps
    (t + i × the last stamp spacing) up to t + ``sync_lookahead_s`` at once, so that a
    lockstep controller never waits.
  - ``trajectory.sample_period_s: Δ`` — samples on the grid t_0 + jΔ: at source stamp t,
    every grid stamp ≤ t + ``sync_lookahead_s`` (≥ Δ) not sent yet. The controller
    interpolates between the two samples that bracket each state (quintic Hermite,
    :mod:`~soft_arm_control.core.target_sync`, as the offline runner does): a tenth of
    the target traffic at Δ = 10 ms, 1 kHz, at no cost in exactness.

  A repeated source stamp (a republished state in lockstep) sends its targets again.

t_0 (``time_zero``): ``start`` — timer mode: the node clock when the node starts; sync
mode: 0, the simulation's time origin. ``first_state`` — the stamp of the first
``joint_states`` received (timer mode waits for it). A state stamp going backwards (a
restarted simulator) restarts the trajectory. The task dimension m follows ``arm.type``.
"""
from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from soft_arm_sim.io import topics
from soft_arm_sim.arm.arm_model import ARM_PARAMS
from soft_arm_sim.config.params import ConfigError, Param
from soft_arm_sim.ros.node import SoftArmNode, after_discovery, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS

from soft_arm_control.core.targets import TRAJECTORY_PARAMS, Trajectory

NODE_PARAMS = [
    Param('rate_hz', 100.0, 'timer mode: publication rate (node clock), Hz', lo=0.01, hi=1e5),
    Param('time_zero', 'start', 'origin t_0 of the trajectory time', choices=('start',
                                                                             'first_state')),
    Param('sync_to_state', True, 'targets on the simulation time axis, driven by the stamps '
          'of sync_topic (false: a timer on the node clock — wall time unless use_sim_time)'),
    Param('sync_topic', topics.CLOCK, 'sync_to_state: the stamps to follow',
          choices=(topics.JOINT_STATES, topics.CLOCK)),
    Param('sync_lookahead_s', 0.02, 'sync_to_state: also send the targets up to this far '
          'ahead of the source stamp at once, s (≥ trajectory.sample_period_s)', lo=0.0,
          hi=60.0),
    Param('wait_for_nodes', [''], "publish (and subscribe to the sync topic) only once the "
          "nodes of these names (e.g. controller, recorder) subscribe to the target topics "
          "(at most 10 s); [''] = at once"),
]

SPECS = ARM_PARAMS + TRAJECTORY_PARAMS + NODE_PARAMS   # every parameter it declares

def _stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class TrajectoryNode(SoftArmNode):
    NODE_NAME = 'trajectory'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, SPECS)
        self.m = 2 if p['arm.type'] == 'planar' else 3
        self.traj = Trajectory(self.m, p)
        self.sync = p['sync_to_state']
        self.lookahead_ns = int(round(p['sync_lookahead_s'] * 1e9))
        self.period_ns = self.traj.period_ns
        if self.sync and self.period_ns and self.lookahead_ns < self.period_ns:
            raise ConfigError(f'sync_lookahead_s = {p["sync_lookahead_s"]} s must be at least '
                              f'trajectory.sample_period_s = {p["trajectory.sample_period_s"]} '
                              's: a lockstep controller waits for the next sample')
        self.sync_topic = p['sync_topic']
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
                               topics.TARGET_ACCELERATION), p['wait_for_nodes'], self.start,
                        publishers=(self.pub_x, self.pub_v, self.pub_a))
        if not self.sync:
            self.create_timer(1.0 / p['rate_hz'], self.on_timer)
        self.get_logger().info(f'trajectory {self.traj.kind} (m = {self.m}), '
                               + ((f'a sample every {self.period_ns * 1e-6:g} ms of '
                                   if self.period_ns else 'a target per stamp of ')
                                  + p['sync_topic'] if self.sync else f'{p["rate_hz"]:g} Hz')
                               + f', t_0 = {p["time_zero"]}')

    def start(self) -> None:
        """Begin: subscribe to the states (sync or first_state) and let the timer publish."""
        self.ready = True
        if self.sync or self.from_first_state:
            # raw: only the stamp is needed, not the 3n floats and n names of a state
            topic = self.sync_topic if self.sync else topics.JOINT_STATES
            self.create_subscription(Clock if topic == topics.CLOCK else JointState, topic,
                                     self.on_state_raw, STATE_QOS, raw=True)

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
        """A serialized JointState or Clock: CDR header (4 bytes), then the stamp (int32
        sec, uint32 nanosec) — header.stamp, or clock."""
        if len(raw) < 12 or raw[1] != 1:               # not little-endian CDR: decode fully
            if self.sync and self.sync_topic == topics.CLOCK:
                stamp = deserialize_message(raw, Clock).clock
            else:
                stamp = deserialize_message(raw, JointState).header.stamp
            self.on_stamp(stamp.sec * 1_000_000_000 + stamp.nanosec)
            return
        sec, nanosec = struct.unpack_from('<iI', raw, 4)
        self.on_stamp(sec * 1_000_000_000 + nanosec)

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
        if last is not None and ns == last:          # republished (lockstep): send again
            for stamp in self.due(ns, ns - max(self.period_ns, 1)):
                self.publish(stamp)
            return
        for stamp in self.due(ns, self.published_ns, last):
            self.publish(stamp)
            self.published_ns = stamp

    def due(self, ns: int, after: int, last: int | None = None) -> list[int]:
        """Target stamps > ``after`` for source stamp ``ns``: ``ns`` itself or the grid
        points ≤ ``ns``, and those up to ``ns`` + lookahead (see the module docstring)."""
        end = ns + self.lookahead_ns
        if self.period_ns:
            j0 = (after - self.t0_ns) // self.period_ns + 1 if after >= self.t0_ns else 0
            j1 = (end - self.t0_ns) // self.period_ns
            return [self.t0_ns + j * self.period_ns for j in range(j0, j1 + 1)]
        out = [ns] if ns > after else []
        step = ns - last if last is not None and ns > last else 0
        if step and self.lookahead_ns:
            out += [t for t in range(ns + step, end + 1, step) if t > after]
        return out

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
