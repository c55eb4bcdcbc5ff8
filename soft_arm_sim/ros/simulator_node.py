"""simulator — integrates the soft arm, eq. (1), and publishes its state.

The core :class:`~soft_arm_sim.core.sim_loop.SimLoop` owns the plant and applies τ = S σ
(eq. (20)) with a zero-order hold; this node paces it and publishes every control period
(1/``sim.publish_rate_hz``): ``joint_states`` (effort = τ held since the previous state),
``tip`` (when subscribed) and, every ``clock_rate_hz`` of simulated time, ``/clock``.
Every stamp — states, /clock, /diagnostics, markers — is simulation time k·period.

Two modes:

* real time (``lockstep: false``): paced on the steady clock by a dedicated thread
  (:class:`~soft_arm_sim.ros.pacing.DeadlineLoop`) that takes σ itself and integrates the
  period as soon as the σ answering the latest state is in, so state k+1 goes out at its
  deadline (``pacing: timer``: an executor timer instead). Watchdog: no σ for
  ``command_timeout_s`` ⇒ σ = 0 (logged once per episode, counted).
* lockstep: publish state k, wait for the first σ after it, integrate one period, publish
  k + 1. No σ within ``command_timeout_s`` ⇒ the state is published again.

Only the loop's own thread touches the plant: ``~/reset`` posts a request the loop takes at
the next state; markers are drawn from a snapshot. A diverging plant stops the node with an
ERROR on ``/diagnostics`` and exit code 3; ``max_steps``/``duration_s`` end a run with exit
code 0 after that many states.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from soft_arm_sim.core.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.core.integrator import SIM_PARAMS, Divergence, Plant
from soft_arm_sim.core.loop_stats import LoopStats
from soft_arm_sim.core.params import Param
from soft_arm_sim.core.sim_loop import SimLoop, validate_sigma
from soft_arm_sim.core.synergies import SYNERGY_PARAMS, Synergy
from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.ros.diagnostics import ERROR, OK, WARN, diagnostic_array, stamp_of
from soft_arm_sim.ros.executors import OwnSubscription
from soft_arm_sim.ros.markers import MarkerArray, arm_markers
from soft_arm_sim.ros.node import Dropped, SoftArmNode, run_node
from soft_arm_sim.ros.pacing import DeadlineLoop
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS, steady_clock
from soft_arm_sim.ros.sim_ready import ReadyCheck

NODE_PARAMS = [
    Param('command_timeout_s', 0.1, 'watchdog: σ older than this (wall, s) ⇒ σ = 0; in '
          'lockstep: republish the state; 0 disables', lo=0.0, dynamic=True),
    Param('marker_rate_hz', 10.0, 'arm_markers rate (wall), Hz; 0 disables', lo=0.0, hi=1000.0),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
    Param('clock_rate_hz', 100.0, '/clock rate in simulated time, Hz (0: no /clock)', lo=0.0,
          hi=1e6),
    Param('lockstep', False, 'true: advance one period per σ instead of on the wall clock'),
    Param('pacing', 'thread', 'real-time pacing: a dedicated thread or an executor timer',
          choices=('thread', 'timer')),
    *ReadyCheck.PARAMS,
    Param('sigma_limit', 1e4, 'each |σ_i| is clipped to this (N or N·m; counted): the '
          'plant stays integrable whatever is published; 0: no limit', lo=0.0, dynamic=True),
    Param('max_steps', 0, 'stop (exit 0) after this many states; 0: run forever', lo=0),
    Param('duration_s', 0.0, 'stop after this much simulated time, s (max_steps wins); 0: '
          'forever', lo=0.0),
]


class SimulatorNode(SoftArmNode):
    NODE_NAME = 'simulator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.p = declare_params(self, ARM_PARAMS + SIM_PARAMS + SYNERGY_PARAMS + NODE_PARAMS,
                                    on_change=self.on_params)
        self.arm = ArmModel(p)
        self.synergy = Synergy(self.arm, p)
        self.loop = SimLoop(Plant(self.arm, p), self.synergy, 0)
        self.period = self.loop.period
        self.loop.max_steps = p['max_steps'] or int(round(p['duration_s'] / self.period))
        self.timeout, self.lockstep = p['command_timeout_s'], p['lockstep']
        self.started = self.diverged = self.watchdog_active = False
        self.diverge_message = ''
        self.last_sigma_wall: float | None = None
        self.last_labelled: float | None = None     # steady time of the last labelled σ
        self.sigma_limit = p['sigma_limit']
        self.stats = LoopStats()         # which σ answered which state, latencies
        self.count = {'states_published': 0, 'sigma_received': 0, 'watchdog_events': 0,
                      'states_republished': 0, 'resyncs': 0}
        self.dropped = Dropped(self)
        self.snapshot = (0, self.loop.plant.q.copy(), self.loop.tau_held.copy())

        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        self._js = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)
        self.pub_tip = self.create_publisher(PointStamped, topics.TIP, STATE_QOS)
        self.pub_clock = (self.create_publisher(Clock, topics.CLOCK, STATE_QOS)
                          if p['clock_rate_hz'] > 0 else None)
        self.clock_every = max(1, round(1.0 / (self.period * (p['clock_rate_hz'] or 1.0))))
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.pub_markers = self.create_publisher(MarkerArray, topics.MARKERS, 10)
        self.create_publisher(String, topics.ROBOT_DESCRIPTION, LATCHED_QOS).publish(
            String(data=self.arm.urdf))
        self.ready = ReadyCheck(self, p)
        self.create_service(Trigger, '~/reset', self.on_reset)
        clock = steady_clock()
        self.marker_arm: ArmModel | None = None      # own Pinocchio data, made when first drawn
        if p['marker_rate_hz'] > 0:
            self.create_timer(1.0 / p['marker_rate_hz'], self.publish_markers, clock=clock)
        self.diag_every = 1.0 / p['diagnostics_rate_hz']
        self.next_diag = time.monotonic() + self.diag_every
        self.own_sigma = self.deadline_loop = None
        if not self.lockstep and p['pacing'] == 'thread':
            # the loop thread takes σ itself and publishes /diagnostics: nothing else runs it
            self.own_sigma = OwnSubscription(self, Float64MultiArray, topics.SIGMA, STATE_QOS)
            sys.setswitchinterval(min(sys.getswitchinterval(), self.period / 5))
            self.deadline_loop = DeadlineLoop(self.period, self.realtime_tick, self.own_sigma,
                                              self.on_sigma, self.on_resync,
                                              name='simulator_loop', alive=self.context.ok)
            self.deadline_loop.start()
        else:
            self.create_subscription(Float64MultiArray, topics.SIGMA, self.on_sigma, STATE_QOS)
            self.create_timer(self.diag_every, self.publish_diagnostics, clock=clock)
            if self.lockstep:
                self.create_timer(0.005, self.lockstep_tick, clock=clock)
            else:
                self.create_timer(self.period, self.realtime_tick, clock=clock)
        self.get_logger().info(
            f'{self.arm.type} arm n = {self.arm.n}, synergy {self.synergy.describe()}, '
            f'{1 / self.period:g} Hz ({self.loop.substeps} × {self.loop.plant.h:g} s steps), '
            f'{"lockstep" if self.lockstep else "real time"}'
            + (f', {self.loop.max_steps} states' if self.loop.max_steps else ''))

    def on_params(self, values: dict, changed: set) -> None:
        self.timeout, self.sigma_limit = values['command_timeout_s'], values['sigma_limit']

    # -- state publication ---------------------------------------------------------------
    def publish_state(self, republish: bool = False) -> None:
        """Publish state k (q, q̇, τ held) stamped k·period: joint_states first, as bytes
        encoded in place (it is on the loop's critical path); ``tip`` only when someone
        listens; /clock every ``clock_every`` states."""
        loop, ns = self.loop, self.loop.stamp_ns()
        stamp = stamp_of(ns)
        raw = self._js.encode(stamp.sec, stamp.nanosec, loop.plant.q, loop.plant.v,
                              loop.tau_held)
        wall = time.monotonic()
        late = None
        if self.deadline_loop is not None and self.deadline_loop.deadline is not None:
            late = wall - self.deadline_loop.deadline
        self.stats.published(ns, wall, late)
        self.pub_state.publish(raw)
        if self.pub_tip.get_subscription_count():
            x = self.arm.tip(loop.plant.q)
            tip = PointStamped()
            tip.header.stamp, tip.header.frame_id = stamp, topics.BASE_FRAME
            tip.point.x, tip.point.y = float(x[0]), float(x[1])
            tip.point.z = float(x[2]) if x.size > 2 else 0.0
            self.pub_tip.publish(tip)
        if self.pub_clock is not None and loop.k % self.clock_every == 0:
            self.pub_clock.publish(Clock(clock=stamp))
        self.count['states_published'] += 1
        if not republish:
            loop.mark_published()
        self.snapshot = (loop.k, loop.plant.q.copy(), loop.tau_held.copy())

    def advance(self) -> None:
        """Close the period and publish the next state, or finish the run."""
        try:
            more = self.loop.next_state()
        except Divergence as exc:
            self.on_divergence(str(exc))
            return
        if more:
            self.publish_state()
            return
        self.publish_diagnostics()               # the final counts, for the bag
        self.get_logger().info(f'{self.loop.published} states published: done; ' + ', '.join(
            f'{k} = {v:.4g}' if isinstance(v, float) else f'{k} = {v}'
            for k, v in self.values().items()))
        self.stop_loop()
        self.finish(0)

    def on_divergence(self, message: str) -> None:
        self.diverged, self.diverge_message = True, message
        self.get_logger().error(f'stopping: {message}')
        self.publish_diagnostics()
        self.stop_loop()
        self.finish(3)

    def stop_loop(self) -> None:
        if self.deadline_loop is not None:
            self.deadline_loop.stop()

    # -- commands ------------------------------------------------------------------------
    def on_sigma(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        label = msg.layout.dim[0].label if msg.layout.dim else None
        labelled = topics.answered_stamp(label or '') is not None
        now = time.monotonic()
        active = self.last_labelled is not None and now - self.last_labelled < \
            max(self.timeout, 2 * self.period)
        bad = validate_sigma(data, self.arm.m, labelled, active)
        if bad is not None:
            self.dropped.drop(*bad)
            return
        if self.exit_code is not None:
            return
        self.count['sigma_received'] += 1
        if labelled:
            self.last_labelled = now
        if self.lockstep:
            first = self.stats.first_after_publication(now)
            if not first:
                return                           # a second σ for one state: ignored
        else:                                    # paired by the stamp in its label
            first = self.stats.pair(label, now)
        if self.loop.command(data, self.sigma_limit):
            self.dropped.drop('sigma_clipped', f'|σ| = {np.max(np.abs(data)):.3g} clipped to '
                              f'sigma_limit = {self.sigma_limit:g}')
        self.last_sigma_wall = now
        if self.watchdog_active:
            self.watchdog_active = False
            self.get_logger().info('σ received again: watchdog released')
        if self.lockstep:
            self.advance()
        elif first and self.started and self.own_sigma is not None:
            try:                                 # state k+1 ready before its deadline
                self.loop.integrate_period()
            except Divergence as exc:
                self.on_divergence(str(exc))

    def watchdog(self, now: float) -> None:
        """Real time: σ = 0 once the last σ is older than command_timeout_s."""
        if self.timeout <= 0 or self.last_sigma_wall is None or self.watchdog_active:
            return
        if now - self.last_sigma_wall > self.timeout:
            self.watchdog_active = True
            self.count['watchdog_events'] += 1
            self.loop.zero()
            self.get_logger().warning(f'no σ for {self.timeout} s: σ = 0 (watchdog)')

    def on_reset(self, request, response):
        if self.exit_code is not None:
            response.success, response.message = False, 'simulator has stopped'
            return response
        self.loop.request_reset()
        response.success = True
        response.message = f'reset to the initial pose at the next state (k = {self.loop.k})'
        self.get_logger().info(response.message)
        return response

    # -- pacing --------------------------------------------------------------------------
    def lockstep_tick(self) -> None:
        """Start once ready; republish an unanswered state after command_timeout_s."""
        if self.exit_code is not None:
            return
        if not self.started:
            if self.ready():
                self.started = True
                self.publish_state()
            return
        if self.timeout > 0 and not self.stats.answered and \
                time.monotonic() - self.stats.pub_wall > self.timeout:
            self.count['states_republished'] += 1
            self.get_logger().warning(f'no σ for state {self.loop.k} within {self.timeout} '
                                      's: publishing it again', throttle_duration_sec=1.0)
            self.publish_state(republish=True)

    def realtime_tick(self) -> bool:
        """At the deadline of state k: close its period and publish k + 1 (the first state
        once ready). True once started (the DeadlineLoop's tick)."""
        if self.exit_code is not None:
            return self.started
        now = time.monotonic()
        if not self.started:
            if self.ready():
                self.started = True
                self.publish_state()
            return self.started
        self.watchdog(now)
        self.advance()
        if self.deadline_loop is not None and now >= self.next_diag:
            self.next_diag = now + self.diag_every
            self.publish_diagnostics()
        return True

    def on_resync(self) -> None:
        self.count['resyncs'] += 1

    # -- visualisation and diagnostics ---------------------------------------------------
    def publish_markers(self) -> None:
        k, q, tau = self.snapshot
        self.marker_arm = self.marker_arm or ArmModel(self.p)
        if self.exit_code is None:
            self.pub_markers.publish(arm_markers(
                self.marker_arm, q, tau, stamp_of(self.loop.stamp_ns(k)), topics.BASE_FRAME,
                self.arm.params['arm.link_radius']))

    def values(self) -> dict:
        """Cumulative counters and latency figures (what /diagnostics reports)."""
        vals = {**self.count, **self.stats.figures(), **self.ready.dropped_counts(self.dropped)}
        vals['diverged'] = self.diverged
        vals['sim_time_s'] = self.loop.k * self.period
        return vals

    def publish_diagnostics(self) -> None:
        if self.diverged:
            level, message = ERROR, f'diverged: {self.diverge_message}'
        elif self.watchdog_active:
            level, message = WARN, 'watchdog: no σ, σ = 0'
        else:
            level, message = OK, 'running'
        self.pub_diag.publish(diagnostic_array(self.NODE_NAME, level, message, self.values(),
                                               self.loop.stamp_ns()))

    def destroy_node(self):
        self.stop_loop()
        if self.own_sigma is not None:
            self.own_sigma.destroy()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
