"""controller — σ for every state, eqs. (19), (20), (22), (28), via the core loop.

A shell around :class:`~soft_arm_control.core.control_loop.ControllerLoop` (validation,
ordering, target sync, the law under the safety supervisor, the identification — the route
the offline runner takes too): each ``joint_states`` message and each target vector is
handed to it once, by one input thread of the node
(:class:`~soft_arm_sim.ros.input_thread.InputThread`: states and targets, no executor
dispatch); what it answers goes out as ``sigma`` (stamped with the state's stamp) and
``controller/tick`` rows; what it refuses is counted and warned about (throttled). The
executor keeps the diagnostics timer and the parameters.
``sync_target: true`` (lockstep): a state waits until its target is settled. Live
parameters: gains, singularity, reach, limits and the target rule; the model, synergy,
identification and rates are read-only.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from soft_arm_sim.arm.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.config.params import Param
from soft_arm_sim.arm.synergies import SYNERGY_PARAMS
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.plant.sensing import SENSING_PARAMS
from soft_arm_sim.io import topics
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder
from soft_arm_sim.ros.diagnostics import ERROR, OK, WARN, diagnostic_array, stamp_of
from soft_arm_sim.ros.input_thread import InputThread
from soft_arm_sim.ros.node import Dropped, SoftArmNode, after_discovery, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS, steady_clock

from soft_arm_control.core.adaptation import ADAPTATION_PARAMS
from soft_arm_control.core.control_loop import LOOP_PARAMS, ControllerLoop
from soft_arm_control.core.controller import CONTROL_PARAMS, SynergyController
from soft_arm_control.core.estimate_feed import EstimateFeed
from soft_arm_control.core.estimation import controller_params, couple, wants_estimator
from soft_arm_control.core.estimator_params import ESTIMATOR_PARAMS
from soft_arm_control.core.lateness import Lateness
from soft_arm_control.core.state_check import REASONS
from soft_arm_control.ros.messages import SigmaEncoder, tick_msg, tick_row
from soft_arm_control.ros.sensor_inputs import sensor_subscriptions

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
]
#: What ros2 param set may change while running: the law's gains and limits, the target rule.
LIVE = ('gains.', 'singularity.', 'reach.', 'limits.', 'target_')
#: Every parameter the node declares (the read-only flags follow LIVE).
SPECS = [dataclasses.replace(s, dynamic=s.key.startswith(LIVE))
         for s in ARM_PARAMS + SIM_PARAMS + CONTROL_PARAMS + SYNERGY_PARAMS + ADAPTATION_PARAMS
         + LOOP_PARAMS + NODE_PARAMS + ESTIMATOR_PARAMS + SENSING_PARAMS]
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
        sheet = {k: v for k, v in p.items() if k.startswith('sensing.')}
        self.feed = EstimateFeed(self.arm, p, sheet, sync=p['sync_target'],
                                 buffer=p['sync_buffer']) if wants_estimator(p, sheet) else None
        p = controller_params(p, p)                         # the identification on estimates
        self.loop = ControllerLoop(self.arm, p, sync=p['sync_target'],
                                   buffer=p['sync_buffer'], log=self.say, history=0)
        if self.feed is not None:           # its innovations gate the refits, one model
            couple(self.feed.est, self.loop.law)
        self.tick_batch = p['tick_batch']
        self.lateness = None if p['sync_target'] else Lateness()
        self.decoder = JointStateDecoder()
        # lockstep: the simulator republishes a state it had no σ for (protocol, not fault);
        # real time: a state skipped to answer a newer one is counted, not warned about (the
        # supervisor acts on a loop that stays behind, and says so)
        self.dropped = Dropped(self, expected=('states_duplicate',) if p['sync_target'] else
                               ('states_skipped_behind',))
        self.compute_ms = np.zeros(10000)                   # ring of the latest law times
        self.max_compute_ms, self.last_cond, self.last_state_wall = 0.0, float('nan'), None
        self._sigma = SigmaEncoder(self.arm.m)              # refilled for every σ
        self.answered: tuple | None = None                  # (stamp, σ) of the last answer
        self.tick_rows: list[list[float]] = []

        self.pub_sigma = self.create_publisher(JointState, topics.SIGMA, STATE_QOS)
        self.pub_tick = self.create_publisher(Float64MultiArray, topics.TICK, STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.inputs = InputThread(self, name='controller_inputs')
        if self.feed is not None:              # the sensors before the state they come with
            self.pub_est = self.create_publisher(JointState, topics.ESTIMATED, STATE_QOS)
            self.encoder = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)
            for msg_type, topic, callback in sensor_subscriptions(self.feed, self.estimated):
                self.inputs.add(msg_type, topic, STATE_QOS, callback)
        for kind in ('v', 'a', 'x'):           # as the trajectory publishes: x completes a sample
            msg_type, topic, field = TARGET_TOPICS[kind]
            self.inputs.add(msg_type, topic, STATE_QOS, self._target_cb(kind, topic, field))
        after_discovery(self, (topics.SIGMA, topics.TICK), p['wait_for_nodes'], lambda:
                        self.inputs.add(JointState, topics.JOINT_STATES, STATE_QOS,
                                        self.on_state_raw, raw=True,
                                        newest_only=not p['sync_target']),
                        publishers=(self.pub_sigma, self.pub_tick))
        self.flush_asked = False                            # mailbox: diagnostics → inputs
        self.inputs.start()
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics,
                          clock=steady_clock())
        self.get_logger().info(f'{self.arm.type} arm n = {self.arm.n}, synergy '
                               f'{self.loop.law.controller.synergy.describe()}, '
                               f'sync_target = {p["sync_target"]}, state estimator '
                               f'{"in this process" if self.feed else "off"}')

    def on_params(self, values: dict, changed: set) -> None:
        """ros2 param set of a live parameter: checked by building a controller
        (ConfigError refuses it), applied at the next state on the current estimates."""
        SynergyController(self.arm, values)
        self.loop.set_params(values)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{k} = {values[k]}' for k in sorted(changed)))

    def on_state_raw(self, raw: bytes, skipped: int = 0) -> None:
        """A serialized JointState, decoded in place (:class:`JointStateDecoder`), handed
        to the loop once; real time: the newest of the states queued, ``skipped`` older ones
        left unanswered (counted; the supervisor holds a loop that stays behind)."""
        if skipped:
            self.dropped.drop('states_skipped_behind', f'controller behind: answered the '
                              f'newest state, {skipped} older ones skipped')
            self.dropped.counts['states_skipped_behind'] += skipped - 1
        try:
            names, q, v, stamp, effort = self.decoder.decode(raw)
        except ValueError as exc:
            self.dropped.drop('states_rejected_malformed', str(exc))
            return
        if self.feed is None:
            self.answer(names, q, v, stamp, effort, skipped)
            return
        bad = self.feed.on_state(names, q, v, stamp, effort)
        if bad is not None:
            self.refused(bad, stamp)
        self.estimated(skipped)

    def estimated(self, skipped: int = 0) -> None:
        """Answer the states the hosted estimator has estimates for; each estimate goes
        out on joint_states/estimated after its σ (recorded; the law's input)."""
        for stamp, q, v, effort in self.feed.ready():
            self.answer(self.arm.joint_names, q, v, stamp, effort, skipped)
            s = stamp_of(stamp)
            self.pub_est.publish(self.encoder.encode(
                s.sec, s.nanosec, q, v, np.zeros(self.arm.n) if effort is None else effort))

    def answer(self, names, q, v, stamp: int, effort, skipped: int) -> None:
        bad = self.loop.on_state(names, q, v, stamp, effort, self.emit, self.lag, skipped)
        if bad is not None:
            self.refused(bad, stamp)
        else:
            self.last_state_wall = time.monotonic()

    def refused(self, bad: tuple, stamp: int) -> None:
        """Count a refused state. Lockstep: the state answered last, again (the simulator
        republishes a state whose σ it did not get, e.g. one sent before its reader matched
        the controller's writer): its σ again."""
        self.dropped.drop(*bad)
        if bad[0] == 'states_duplicate' and self.loop.sync and self.answered and \
                self.answered[0] == stamp:
            self.pub_sigma.publish(self._sigma.encode(self.answered[1], stamp))

    def _target_cb(self, kind: str, topic: str, field: str):
        def callback(msg) -> None:
            p = getattr(msg, field)
            bad = self.loop.on_target(kind, msg.header.stamp.sec * 1_000_000_000 +
                                      msg.header.stamp.nanosec, msg.header.frame_id,
                                      np.array([p.x, p.y, p.z]), topic, self.emit, self.lag)
            if bad is not None:
                self.dropped.drop(*bad)
        return callback

    def lag(self, stamp: int) -> float:
        """Real time: how much later than usual this state is answered, s (0 in lockstep)."""
        return 0.0 if self.lateness is None else self.lateness.late(stamp, time.monotonic_ns())

    def emit(self, answer) -> None:
        """Publish the σ of one answered state; its tick row and statistics after it."""
        cmd = answer.command
        self.pub_sigma.publish(self._sigma.encode(cmd.sigma, answer.stamp))
        self.answered = (answer.stamp, cmd.sigma)
        self.tick_rows.append(tick_row(answer.stamp, cmd, answer.xd, answer.compute_s))
        if len(self.tick_rows) >= self.tick_batch or self.flush_asked:
            self.flush_asked = False
            self.flush_ticks()
        ms = answer.compute_s * 1e3
        self.compute_ms[self.loop.count['ticks'] % self.compute_ms.size] = ms
        self.max_compute_ms, self.last_cond = max(self.max_compute_ms, ms), cmd.cond

    def flush_ticks(self) -> None:
        """Publish the tick rows not sent yet (one controller/tick message)."""
        if self.tick_rows:
            self.pub_tick.publish(tick_msg(self.tick_rows))
            self.tick_rows = []

    def on_stop(self) -> None:
        """The input thread ended, then the last tick rows and the final counters."""
        self.inputs.stop()
        self.flush_ticks()
        self.publish_diagnostics(final=True)

    def destroy_node(self):
        self.inputs.destroy()
        super().destroy_node()

    def values(self) -> dict:
        """Cumulative counters and timing figures (what /diagnostics reports)."""
        vals = self.loop.values()
        vals.update({r: self.dropped[r] for r in REASONS})
        n = min(self.loop.count['ticks'], self.compute_ms.size)
        vals['max_compute_ms'] = self.max_compute_ms
        vals['median_compute_ms'] = float(np.median(self.compute_ms[:n])) if n else float('nan')
        vals['cond'] = self.last_cond if np.isfinite(self.last_cond) else -1.0
        if self.feed is not None:
            vals.update({f'estimator.{k}': v for k, v in self.feed.values().items()})
        return vals

    def publish_diagnostics(self, final: bool = False) -> None:
        """Counters at 1 Hz and at stop (``final``); ERROR while the supervisor degrades the
        law, WARN when σ was non-finite or the state stream stopped. The tick rows not sent
        yet go with the next state's (the input thread owns them; the last ones at stop)."""
        self.flush_asked = True
        vals, level, message = self.values(), OK, 'stopped' if final else 'running'
        quiet = time.monotonic() - self.last_state_wall if self.last_state_wall and \
            not final else 0.0
        if vals['supervisor.level'] > 0:
            level, message = ERROR, (f'supervisor: {vals["supervisor.state"]} '
                                     f'({vals["supervisor.reason"]})')
        elif quiet > STALE_S:
            level, message = WARN, f'no state for {quiet:.1f} s (simulator stopped?)'
            self.get_logger().warning(message, throttle_duration_sec=5.0)
        elif vals['nonfinite_sigma'] > 0:
            level, message = WARN, 'non-finite σ replaced by zeros'
        self.pub_diag.publish(diagnostic_array(self.NODE_NAME, level, message, vals,
                                               self.loop.last_stamp or 0))


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
