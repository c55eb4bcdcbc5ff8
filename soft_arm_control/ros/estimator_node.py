"""estimator — the state estimate the controller reads, via the core filter (rclpy).

A shell around :class:`~soft_arm_control.core.estimator.StateEstimator` (the route the
offline runner takes too): every sensor sample — ``joint_states`` (the joints suite; its
``effort``, τ held over the period, for every suite), ``sensors/tip`` and
``sensors/imu/link_<i>`` (the ``tip_imu`` suite) — is handed to it once (a republished
one is recognised by its kind, stamp and link, and not fused twice); each state goes out
as ``joint_states/estimated`` (q̂, q̂̇, the state's stamp and effort), which the
controller reads through a remap (``joint_states:=joint_states/estimated``), so its
contract is unchanged. ``sync: true`` (lockstep): a state is estimated only once every
sample it expects is in (the sensors' schedule), so the estimate does not depend on
message timing; in real time at once, and a sample that comes after its state is applied
by its stamp. /diagnostics: the filter's statistics (:meth:`StateEstimator.values`).
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Imu, JointState

import numpy as np

from soft_arm_sim.arm.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.config.params import Param
from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.plant.sensing import SENSING_PARAMS
from soft_arm_sim.plant.sparse_sensing import Reading, SparseSensors
from soft_arm_sim.ros.diagnostics import OK, WARN, diagnostic_array, stamp_of
from soft_arm_sim.ros.node import Dropped, SoftArmNode, after_discovery, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS, steady_clock

from soft_arm_control.core.estimator import ESTIMATOR_PARAMS, StateEstimator

NODE_PARAMS = [
    Param('sync', False, 'estimate a state only once every sample it expects is in '
          '(lockstep determinism)'),
    Param('sync_buffer', 100, 'states kept while waiting for their samples', lo=1, hi=100000),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
    Param('wait_for_nodes', [''], "subscribe to the sensors only once the nodes of these "
          "names (the controller) subscribe to joint_states/estimated (at most 10 s); "
          "[''] = at once"),
]
#: Every parameter the node declares: the model, the rates, the filter, the sensors'
#: datasheet (``sensing.*``: the suite, rates, links and noise levels it fuses).
SPECS = ARM_PARAMS + SIM_PARAMS + ESTIMATOR_PARAMS + SENSING_PARAMS + NODE_PARAMS


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class EstimatorNode(SoftArmNode):
    NODE_NAME = 'estimator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, SPECS)
        self.arm = ArmModel(p)
        # its model is its own, not the controller's: no scale identification (the law
        # would stay on the nominal model); hosted by the controller it runs (couple)
        self.est = StateEstimator(self.arm, {**p, 'estimator.scale_identify': False}, p)
        self.period_ns = 1e9 / p['sim.publish_rate_hz']
        self.sync, self.buffer = p['sync'], p['sync_buffer']
        self.joints = p['sensing.suite'] == 'joints'
        self.velocity = p['sensing.velocity'] == 'measured'
        self.sparse = None if self.joints else SparseSensors(self.arm, p, self.period_ns * 1e-9)
        self.decoder = JointStateDecoder()
        self.encoder = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)
        self.dropped = Dropped(self, expected=('duplicate_state',) if self.sync else ())
        self.seen: set = set()                    # (kind, stamp, link) of the samples fused
        self.states: list = []                    # (stamp, names, effort) waiting, in order
        self.last: tuple | None = None            # (stamp, bytes) of the last estimate
        self.pub = self.create_publisher(JointState, topics.ESTIMATED, STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        after_discovery(self, (topics.ESTIMATED,), p['wait_for_nodes'], self._subscribe,
                        publishers=(self.pub,))
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics,
                          clock=steady_clock())
        self.get_logger().info(f'{self.arm.type} arm n = {self.arm.n}, sensing '
                               f'{p["sensing.suite"]}, sync = {self.sync}')

    def _subscribe(self) -> None:
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state_raw,
                                 STATE_QOS, raw=True)
        if self.sparse is not None:
            self.create_subscription(PointStamped, topics.TIP_MEASURED, self.on_tip, STATE_QOS)
            for link in self.sparse.links:
                self.create_subscription(Imu, topics.imu_topic(link), self._imu_cb(link),
                                         STATE_QOS)

    # -- inputs ----------------------------------------------------------------------
    def _add(self, reading: Reading) -> None:
        key = (reading.kind, reading.stamp, reading.link)
        if key in self.seen:
            return                                # a republished state's sample
        self.seen.add(key)
        self.est.add(reading)

    def _k(self, stamp: int) -> int:
        return int(round(stamp / self.period_ns))

    def on_state_raw(self, raw: bytes) -> None:
        try:
            names, q, v, stamp, effort = self.decoder.decode(raw)
        except ValueError as exc:
            self.dropped.drop('states_rejected_malformed', str(exc))
            return
        if any(st[0] == stamp for st in self.states):
            return                                # republished while it waits: once
        if self.last is not None and stamp == self.last[0]:
            self.dropped.drop('duplicate_state', f'state {stamp} ns again: its estimate again')
            self.pub.publish(self.last[1])
            return
        if tuple(names) != tuple(self.arm.joint_names) or effort.size not in (0, self.arm.n):
            self.dropped.drop('states_rejected_names', 'joint names or effort do not match '
                              'the model')
            return
        if self.joints:
            if q.size != self.arm.n or (self.velocity and v.size != self.arm.n):
                self.dropped.drop('states_rejected_length', f'{q.size} angles, {v.size} '
                                  'velocities: the sensing datasheet says otherwise')
                return
            self._add(Reading('joints', self._k(stamp), stamp, q, v if self.velocity else None))
        self.states.append((stamp, names, effort if effort.size else None))
        if len(self.states) > self.buffer:
            self.states.pop(0)
            self.dropped.drop('states_overflow', 'waited too long for its samples')
        self._drain()

    def on_tip(self, msg: PointStamped) -> None:
        x = np.array([msg.point.x, msg.point.y, msg.point.z])[:self.arm.m]
        stamp = _ns(msg.header.stamp)
        self._add(Reading('tip', self._k(stamp), stamp, x))
        self._drain()

    def _imu_cb(self, link: int):
        def callback(msg: Imu) -> None:
            o, w = msg.orientation, msg.angular_velocity
            stamp = _ns(msg.header.stamp)
            self._add(Reading('imu', self._k(stamp), stamp, np.array([o.x, o.y, o.z, o.w]),
                              np.array([w.x, w.y, w.z]), link))
            self._drain()
        return callback

    # -- the step --------------------------------------------------------------------
    def complete(self, stamp: int) -> bool:
        """Every sample state ``stamp`` expects is in (the sensors' schedule)."""
        if self.sparse is None:
            return True                          # the joints came with the state
        tip, imu = self.sparse.schedule(self._k(stamp))
        if tip is not None and ('tip', int(round(tip * self.period_ns)), -1) not in self.seen:
            return False
        return not imu or all(('imu', stamp, l) in self.seen for l in self.sparse.links)

    def _drain(self) -> None:
        while self.states and (not self.sync or self.complete(self.states[0][0])):
            stamp, names, effort = self.states.pop(0)
            q, v = self.est.step(stamp, effort)
            s = stamp_of(stamp)
            raw = self.encoder.encode(s.sec, s.nanosec, q, v,
                                      np.zeros(self.arm.n) if effort is None else effort)
            self.pub.publish(raw)
            self.last = (stamp, raw)
            if len(self.seen) > 20 * self.est.history.maxlen:      # forget the old keys
                old = stamp - self.est.history.maxlen * self.period_ns
                self.seen = {key for key in self.seen if key[1] >= old}

    # -- outputs ---------------------------------------------------------------------
    def values(self) -> dict:
        vals = self.est.values()
        vals.update({f'dropped.{r}': c for r, c in self.dropped.counts.items()})
        return vals

    def publish_diagnostics(self) -> None:
        vals = self.values()
        level, message = OK, 'running'
        if vals.get('dropped_old', 0):
            level, message = WARN, 'samples older than the history dropped'
        self.pub_diag.publish(diagnostic_array(self.NODE_NAME, level, message, vals,
                                               self.est.stamp or 0))


def main(args=None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
