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
from sensor_msgs.msg import JointState

import numpy as np

from soft_arm_sim.arm.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.config.params import Param
from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.plant.sensing import SENSING_PARAMS
from soft_arm_sim.ros.diagnostics import OK, WARN, diagnostic_array, stamp_of
from soft_arm_sim.ros.node import Dropped, SoftArmNode, after_discovery, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS, steady_clock

from soft_arm_control.core.estimate_feed import EstimateFeed
from soft_arm_control.core.estimator_params import ESTIMATOR_PARAMS
from soft_arm_control.ros.sensor_inputs import sensor_subscriptions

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


class EstimatorNode(SoftArmNode):
    NODE_NAME = 'estimator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, SPECS)
        self.arm = ArmModel(p)
        # its model is its own, not the controller's: no scale identification (the law
        # would stay on the nominal model); hosted by the controller it runs (couple)
        self.feed = EstimateFeed(self.arm, {**p, 'estimator.scale_identify': False}, p,
                                 sync=p['sync'], buffer=p['sync_buffer'])
        self.decoder = JointStateDecoder()
        self.encoder = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)
        self.dropped = Dropped(self, expected=('states_duplicate',) if p['sync'] else ())
        self.last: tuple | None = None            # (stamp, bytes) of the last estimate
        self.pub = self.create_publisher(JointState, topics.ESTIMATED, STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        after_discovery(self, (topics.ESTIMATED,), p['wait_for_nodes'], self._subscribe,
                        publishers=(self.pub,))
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics,
                          clock=steady_clock())
        self.get_logger().info(f'{self.arm.type} arm n = {self.arm.n}, sensing '
                               f'{p["sensing.suite"]}, sync = {p["sync"]}')

    def _subscribe(self) -> None:
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state_raw,
                                 STATE_QOS, raw=True)
        for msg_type, topic, callback in sensor_subscriptions(self.feed, self._drain):
            self.create_subscription(msg_type, topic, callback, STATE_QOS)

    def on_state_raw(self, raw: bytes) -> None:
        try:
            names, q, v, stamp, effort = self.decoder.decode(raw)
        except ValueError as exc:
            self.dropped.drop('states_rejected_malformed', str(exc))
            return
        bad = self.feed.on_state(names, q, v, stamp, effort)
        if bad is not None:
            self.dropped.drop(*bad)
            if bad[0] == 'states_duplicate' and self.last is not None and \
                    self.last[0] == stamp:
                self.pub.publish(self.last[1])    # its estimate again (lockstep protocol)
        self._drain()

    def _drain(self) -> None:
        for stamp, q, v, effort in self.feed.ready():
            s = stamp_of(stamp)
            raw = self.encoder.encode(s.sec, s.nanosec, q, v,
                                      np.zeros(self.arm.n) if effort is None else effort)
            self.pub.publish(raw)
            self.last = (stamp, raw)

    # -- outputs ---------------------------------------------------------------------
    def values(self) -> dict:
        vals = self.feed.values()
        vals.update({f'dropped.{r}': c for r, c in self.dropped.counts.items()})
        return vals

    def publish_diagnostics(self) -> None:
        vals = self.values()
        level, message = OK, 'running'
        if vals.get('dropped_old', 0):
            level, message = WARN, 'samples older than the history dropped'
        self.pub_diag.publish(diagnostic_array(self.NODE_NAME, level, message, vals,
                                               self.feed.est.stamp or 0))


def main(args=None) -> int:
    return run_node(EstimatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
