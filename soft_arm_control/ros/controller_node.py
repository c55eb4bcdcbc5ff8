"""controller — σ for every state, eqs. (19), (20), (22), (28), via the core controller.

Each accepted ``joint_states`` state gets the target at its stamp
(:class:`~soft_arm_control.core.target_sync.TargetStream`: exact, quintic Hermite between
the samples that bracket it, or extrapolated — the rule of the offline runner and the
analysis), then :meth:`~soft_arm_control.core.controller.SynergyController.command`;
``sigma`` (labelled with the state's stamp) and ``controller/tick`` rows go out. Refused
and counted (:mod:`~soft_arm_control.core.state_check`): other joints, wrong lengths,
non-finite values, stamps that repeat or go back, implausible jumps; targets in a foreign
frame or non-finite. ``sync_target: true`` (lockstep): a state waits until its target is
settled, so σ does not depend on message timing. Live parameters: gains, singularity,
reach, σ limit, ``target_extrapolation_s``; the model, synergy and rates are read-only.
"""
from __future__ import annotations

import dataclasses
import time
from collections import deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from soft_arm_sim.core.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.core.integrator import SIM_PARAMS
from soft_arm_sim.core.params import Param
from soft_arm_sim.core.synergies import SYNERGY_PARAMS
from soft_arm_sim.io import topics
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder
from soft_arm_sim.ros.diagnostics import OK, WARN, diagnostic_array
from soft_arm_sim.ros.node import Dropped, SoftArmNode, after_discovery, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS, steady_clock

from soft_arm_control.core.adaptation import ADAPTATION_PARAMS, Adaptation
from soft_arm_control.core.controller import CONTROL_PARAMS, SynergyController
from soft_arm_control.core.lateness import Lateness
from soft_arm_control.core.state_check import REASONS, JointOrder, Plausibility, check_state, \
    check_vector
from soft_arm_control.core.target_sync import HOW, TARGET_PARAMS, TargetStream
from soft_arm_control.ros.messages import sigma_msg, tick_msg, tick_row

NODE_PARAMS = [
    Param('sync_target', False, 'answer a state only once its target is settled (a '
          'complete sample at or after its stamp): lockstep determinism'),
    Param('sync_buffer', 100, 'states / target samples kept while waiting', lo=1, hi=100000),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
    Param('wait_for_nodes', [''], "subscribe to joint_states only once the nodes of these "
          "names (e.g. the recorder) subscribe to sigma and controller/tick, so that no σ is "
          "published before they listen (at most 10 s); [''] = at once"),
    Param('tick_batch', 10, 'controller/tick rows per message (also sent with /diagnostics '
          'and at stop)', lo=1, hi=10000),
    Param('identify_late_s', 5e-4, 'real time: a state answered this much later than usual '
          '(wall, s) gets no identification work (it waits for a later state), so that the '
          'next σ are not late too; 0: never wait. Lockstep always identifies', lo=0.0, hi=1.0),
    *TARGET_PARAMS,
]
#: What ros2 param set may change while running: the law's gains and limits.
LIVE = ('gains.', 'singularity.', 'reach.', 'limits.', 'target_')
#: Every parameter the node declares (the read-only flags follow LIVE).
SPECS = [dataclasses.replace(s, dynamic=s.key.startswith(LIVE))
         for s in ARM_PARAMS + SIM_PARAMS + CONTROL_PARAMS + SYNERGY_PARAMS + ADAPTATION_PARAMS
         + Plausibility.PARAMS + NODE_PARAMS]
STALE_S = 1.0      # no state for this long (wall, s): the stream is stale
TARGET_TOPICS = {'x': (PointStamped, topics.TARGET, 'point'),
                 'v': (Vector3Stamped, topics.TARGET_VELOCITY, 'vector'),
                 'a': (Vector3Stamped, topics.TARGET_ACCELERATION, 'vector')}


class ControllerNode(SoftArmNode):
    NODE_NAME = 'controller'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, SPECS, on_change=self.on_params)
        self.arm = ArmModel(p)
        self.law = Adaptation(self.arm, p)                  # the law, identifying the plant
        self.next_params: dict | None = None                # mailbox: ros2 param set
        self.sync, self.buffer, self.tick_batch = (p[k] for k in ('sync_target', 'sync_buffer',
                                                                 'tick_batch'))
        self.targets = TargetStream(int(p['target_extrapolation_s'] * 1e9), buffer=self.buffer,
                                    jump_m=p['target_jump_m'])
        self.lateness = None if self.sync or p['identify_late_s'] <= 0 else Lateness()
        self.late_s = p['identify_late_s']
        self.order = JointOrder(self.arm.joint_names)
        self.plausible = Plausibility.from_params(p)
        self.decoder = JointStateDecoder()
        self.dropped = Dropped(self)
        self.count = {'ticks': 0, 'nonfinite_sigma': 0, 'clamped': 0, 'states_overflow': 0,
                      **{f'targets_{h}': 0 for h in HOW}}
        self.compute_ms: deque = deque(maxlen=10000)
        self.max_compute_ms, self.last_cond = 0.0, float('nan')
        self.last_stamp = self.last_state_wall = None  # the latest state accepted: ns, steady s
        self.hold: np.ndarray | None = None           # x_d before the first target
        self.pending: deque = deque()                 # sync: (stamp, q, v) waiting
        self._sigma: Float64MultiArray | None = None  # refilled for every σ
        self.tick_rows: list[list[float]] = []

        self.pub_sigma = self.create_publisher(Float64MultiArray, topics.SIGMA, STATE_QOS)
        self.pub_tick = self.create_publisher(Float64MultiArray, topics.TICK, STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        after_discovery(self, (topics.SIGMA, topics.TICK), p['wait_for_nodes'], lambda:
                        self.create_subscription(JointState, topics.JOINT_STATES,
                                                 self.on_state_raw, STATE_QOS, raw=True))
        for kind, (msg_type, topic, field) in TARGET_TOPICS.items():
            self.create_subscription(msg_type, topic, self._target_cb(kind, topic, field),
                                     STATE_QOS)
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics,
                          clock=steady_clock())
        self.get_logger().info(f'{self.arm.type} arm n = {self.arm.n}, synergy {self.ctrl.synergy.describe()}, sync_target = {self.sync}')  # noqa: E501

    @property
    def ctrl(self) -> SynergyController:
        """The law in force (rebuilt on each identified model)."""
        return self.law.controller

    def on_params(self, values: dict, changed: set) -> None:
        """ros2 param set of a live parameter: checked by building a controller
        (ConfigError refuses it), applied at the next state on the current estimates."""
        SynergyController(self.arm, values)
        self.next_params = values
        self.targets.extrapolation_ns = int(values['target_extrapolation_s'] * 1e9)
        self.targets.jump_m = values['target_jump_m']
        self.get_logger().info(f'parameters changed: {", ".join(sorted(changed))}')

    def on_state_raw(self, raw: bytes) -> None:
        """A serialized JointState, decoded in place (:class:`JointStateDecoder`)."""
        try:
            names, q, v, stamp, effort = self.decoder.decode(raw)
        except ValueError as exc:
            self.dropped.drop('states_rejected_malformed', str(exc))
            return
        self.on_values(names, q, v, stamp, effort)

    def on_values(self, names: tuple, q: np.ndarray, v: np.ndarray, stamp: int,
                  effort: np.ndarray | None = None) -> None:
        """Validate one state, map it to the model's joint order and answer it (or queue
        it for its target in sync mode)."""
        bad = check_state(self.order, names, q, v, stamp, self.last_stamp)
        if bad is not None:
            self.dropped.drop(*bad)
            return
        perm = self.order.permutation(names)
        if perm is not None:
            q, v = q[perm], v[perm]
            effort = effort[perm] if effort is not None and effort.size == q.size else None
        bad = self.plausible.check(stamp, q, v)
        if bad is not None:
            self.dropped.drop(*bad)
            return
        if self.last_stamp is not None and stamp < self.last_stamp:
            self.get_logger().warning('state stamps started again: following the new time line')
            self.targets = TargetStream(self.targets.extrapolation_ns, buffer=self.buffer,
                                        jump_m=self.targets.jump_m)
        self.last_stamp, self.last_state_wall = stamp, time.monotonic()
        if effort is not None and effort.size != q.size:
            effort = None                          # no τ: the previous σ is taken as held
        if not self.sync:
            self.answer(stamp, q, v, effort)
            return
        self.pending.append((stamp, q, v, effort))
        if len(self.pending) > self.buffer:
            self.pending.popleft()
            self.count['states_overflow'] += 1
        self.answer_pending()

    def _target_cb(self, kind: str, topic: str, field: str):
        def callback(msg) -> None:
            p = getattr(msg, field)
            vec = np.array([p.x, p.y, p.z])
            bad = check_vector(msg.header.frame_id, vec, topic)
            if bad is not None:
                self.dropped.drop(*bad)
                return
            self.targets.add(kind, msg.header.stamp.sec * 1_000_000_000 +
                             msg.header.stamp.nanosec, vec[:self.arm.m])
            if self.sync:
                self.answer_pending()
        return callback

    def answer_pending(self) -> None:
        """Answer the queued states, in order, whose target is settled."""
        while self.pending and self.targets.settled(self.pending[0][0]):
            self.answer(*self.pending.popleft())

    def answer(self, stamp: int, q: np.ndarray, v: np.ndarray,
               effort: np.ndarray | None = None) -> None:
        if self.next_params is not None:
            self.law.params.update(self.next_params)
            self.law.apply(self.law.x, rebuild=True)
            self.next_params = None
        xd, vd, ad, how = self.targets.at(stamp)
        self.count[f'targets_{how}'] += 1
        if how == 'stale':
            self.get_logger().warning('target stream stale: holding its last position',
                                      throttle_duration_sec=2.0)
        if xd is None:
            if self.hold is None:
                self.hold = self.arm.tip(q)
                self.get_logger().info(f'no target yet: holding the tip at {self.hold} m')
            xd = self.hold
        t0 = time.perf_counter()
        cmd = self.law.controller.command(q, v, xd, vd, ad)
        compute = time.perf_counter() - t0
        if not cmd.finite:
            self.count['nonfinite_sigma'] += 1
            self.get_logger().error('non-finite σ: publishing zeros', throttle_duration_sec=1.0)
        self._sigma = sigma_msg(cmd.sigma, stamp, self._sigma)
        self.pub_sigma.publish(self._sigma)
        busy = (self.lateness is not None and
                self.lateness.late(stamp, time.monotonic_ns()) > self.late_s)
        self.law.observe(stamp * 1e-9, q, v, cmd.sigma, effort, busy)   # after σ is out
        self.tick_rows.append(tick_row(stamp, cmd, xd, compute))
        if len(self.tick_rows) >= self.tick_batch:
            self.flush_ticks()
        self.count['ticks'] += 1
        self.count['clamped'] += bool(cmd.clamped)
        self.last_cond = cmd.cond
        self.compute_ms.append(compute * 1e3)
        self.max_compute_ms = max(self.max_compute_ms, compute * 1e3)

    def flush_ticks(self) -> None:
        """Publish the tick rows not sent yet (one controller/tick message)."""
        if self.tick_rows:
            self.pub_tick.publish(tick_msg(self.tick_rows))
            self.tick_rows = []

    def on_stop(self) -> None:
        self.flush_ticks()

    def values(self) -> dict:
        """Cumulative counters and timing figures (what /diagnostics reports)."""
        vals = {k: v for k, v in self.count.items() if k != 'clamped'}
        vals.update({r: self.dropped[r] for r in REASONS})
        ms = np.asarray(self.compute_ms)
        vals['max_compute_ms'] = self.max_compute_ms
        vals['median_compute_ms'] = float(np.median(ms)) if ms.size else float('nan')
        vals['cond'] = self.last_cond if np.isfinite(self.last_cond) else -1.0
        vals.update({f'adaptation.{k}': v for k, v in self.law.estimates().items()})
        vals['clamped_fraction'] = self.count['clamped'] / max(self.count['ticks'], 1)
        return vals

    def publish_diagnostics(self) -> None:
        """Counters at 1 Hz; WARN when σ was non-finite, or the state stream stopped."""
        self.flush_ticks()
        vals, level, message = self.values(), OK, 'running'
        quiet = time.monotonic() - self.last_state_wall if self.last_state_wall else 0.0
        if quiet > STALE_S:
            level, message = WARN, f'no state for {quiet:.1f} s (simulator stopped?)'
            self.get_logger().warning(message, throttle_duration_sec=5.0)
        elif vals['nonfinite_sigma'] > 0:
            level, message = WARN, 'non-finite σ replaced by zeros'
        self.pub_diag.publish(diagnostic_array(self.NODE_NAME, level, message, vals,
                                               self.last_stamp or 0))


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
