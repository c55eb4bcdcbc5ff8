"""simulator — integrates the soft arm, eq. (1), and publishes its state.

The core :class:`~soft_arm_sim.core.integrator.Plant` integrates; this node only paces it,
applies τ = S σ (eq. (20), S from :class:`~soft_arm_sim.core.synergies.Synergy`; for the
``identity`` family S = J(q)ᵀ at the state when σ arrives) with a zero-order hold, and
publishes every control period (1/``sim.publish_rate_hz``, a whole number of
``sim.step_s`` plant steps): ``joint_states`` (effort = τ held since the previous state),
``tip`` and, every ``clock_rate_hz`` of simulated time, ``/clock``. Stamps are simulation time t_k = k·period
from the integer count k, never wall time; ``~/reset`` puts the arm back to its initial
pose at rest but k keeps counting (stamps never go backwards).

Two modes:

* real time (``lockstep: false``): the loop is paced on the steady clock (a dedicated
  thread, or an executor timer with ``pacing: timer``). The thread takes σ itself and
  integrates the period as soon as the σ answering the latest state is in, so state k+1
  goes out at its deadline; a σ that misses the deadline is held from the next period
  on (the period is integrated with the τ held before). Watchdog: no fresh σ for
  ``command_timeout_s`` ⇒ σ = 0 (logged once per episode, counted).
* lockstep: publish state k, wait for the first σ received after it, integrate one period,
  publish k + 1 — as fast as the loop allows. No σ within ``command_timeout_s`` ⇒ the
  state is published again (the controller ignores a repeated stamp it already answered).

A diverging plant (:class:`~soft_arm_sim.core.integrator.Divergence`) stops the node with an
ERROR on ``/diagnostics`` and exit code 3. ``max_steps``/``duration_s`` end a run with
exit code 0 after that many states (k = 0 … max_steps−1) have been published (and, in
lockstep, answered).
"""
from __future__ import annotations

import sys
import threading
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.core.synergies import SYNERGY_PARAMS, Synergy

from soft_arm_sim.io import topics
from soft_arm_sim.core.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.core.integrator import SIM_PARAMS, Divergence, Plant
from soft_arm_sim.core.loop_stats import LoopStats
from soft_arm_sim.ros.pacing import DeadlineLoop
from soft_arm_sim.ros.markers import MarkerArray, arm_markers
from soft_arm_sim.core.params import ConfigError, Param
from soft_arm_sim.ros.ros_util import (LATCHED_QOS, STATE_QOS, Dropped, OwnSubscription, SoftArmNode,
                       declare_params, run_node, steady_clock)

NODE_PARAMS = [
    Param('command_timeout_s', 0.1, 'watchdog: σ older than this (wall, s) ⇒ σ = 0; in '
          'lockstep: republish the state; 0 disables', lo=0.0),
    Param('marker_rate_hz', 10.0, 'arm_markers rate (wall), Hz; 0 disables', lo=0.0, hi=1000.0),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
    Param('clock_rate_hz', 100.0, '/clock rate in simulated time, Hz (every state if higher '
          'than the control rate; 0: no /clock): published also in real time (the '
          'trajectory syncs to it); the loop is driven by stamps', lo=0.0, hi=1e6),
    Param('lockstep', False, 'true: advance one period per σ instead of on the wall clock'),
    Param('pacing', 'thread', 'real-time pacing: a dedicated thread or an executor timer',
          choices=('thread', 'timer')),
    Param('wait_for_subscribers', 0, 'publish the first state once joint_states has this many '
          'subscriptions', lo=0, hi=1000),
    Param('wait_for_clock_subscribers', 0, '... and /clock this many (a trajectory synced '
          'to /clock)', lo=0, hi=1000),
    Param('wait_for_sigma_publishers', 0, '... and sigma this many publishers (so that the '
          'first σ is not lost to discovery)', lo=0, hi=1000),
    Param('max_steps', 0, 'stop (exit 0) after this many states; 0: run forever', lo=0),
    Param('duration_s', 0.0, 'stop after this much simulated time, s (max_steps wins); 0: '
          'forever', lo=0.0),
]


class SimulatorNode(SoftArmNode):
    NODE_NAME = 'simulator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, ARM_PARAMS + SIM_PARAMS + SYNERGY_PARAMS + NODE_PARAMS)
        self.p = p
        self.arm = ArmModel(p)
        self.plant = Plant(self.arm, p)
        self.synergy = Synergy(self.arm, p)
        self.period = 1.0 / self.plant.publish_rate_hz
        self.substeps = int(round(self.period / self.plant.h))
        if self.substeps < 1 or abs(self.substeps * self.plant.h - self.period) > 1e-9:
            raise ConfigError(f'sim.publish_rate_hz: the control period {self.period} s must be '
                              f'a whole number of plant steps sim.step_s = {self.plant.h} s')
        self.max_steps = p['max_steps'] or int(round(p['duration_s'] / self.period))
        self.timeout = p['command_timeout_s']
        self.lockstep = p['lockstep']

        self.lock = threading.RLock()
        self.k = 0                       # index of the next state to publish (stamp k·period)
        self.published = 0               # states published since start (max_steps counts these)
        self.started = False
        self.diverged = False
        self.sigma = np.zeros(self.arm.m)
        self.tau = np.zeros(self.arm.n)  # τ applied from now on
        self.tau_held = np.zeros(self.arm.n)   # τ held over the period before the next state
        self.last_sigma_wall = None      # steady time of the last accepted σ
        self.watchdog_active = False
        self.awaiting = False            # lockstep: the published state is not answered yet
        self.stats = LoopStats()         # which σ answered which state, latencies
        self.skip_integration = False    # real time: the next tick publishes the reset pose
        self.integrated = False          # real time: the period is integrated already
        self.t_origin = None             # pacing: timer: steady time of the first state
        self.count = {'states_published': 0, 'sigma_received': 0, 'watchdog_events': 0,
                      'states_republished': 0, 'resyncs': 0}
        self.dropped = Dropped(self)

        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
        self._js = JointStateEncoder(self.arm.joint_names, topics.BASE_FRAME)
        self.pub_tip = self.create_publisher(PointStamped, topics.TIP, STATE_QOS)
        self.pub_clock = (self.create_publisher(Clock, topics.CLOCK, STATE_QOS)
                          if p['clock_rate_hz'] > 0 else None)
        self.clock_every = max(1, round(1.0 / (self.period * (p['clock_rate_hz'] or 1.0))))
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.pub_markers = self.create_publisher(MarkerArray, topics.MARKERS, 10)
        desc = self.create_publisher(String, topics.ROBOT_DESCRIPTION, LATCHED_QOS)
        desc.publish(String(data=self.arm.urdf))
        self.own_sigma = None            # real time, thread pacing: the loop thread takes σ
        if not self.lockstep and p['pacing'] == 'thread':
            self.own_sigma = OwnSubscription(self, Float64MultiArray, topics.SIGMA, STATE_QOS)
        else:
            self.create_subscription(Float64MultiArray, topics.SIGMA, self.on_sigma, STATE_QOS)
        self.create_service(Trigger, '~/reset', self.on_reset)

        clock = steady_clock()
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics, clock=clock)
        self.marker_arm = None           # own Pinocchio data: markers built outside the lock
        if p['marker_rate_hz'] > 0:
            self.create_timer(1.0 / p['marker_rate_hz'], self.publish_markers, clock=clock)
        self.loop: DeadlineLoop | None = None
        if self.lockstep:
            self._start_timer = self.create_timer(0.005, self.try_start_lockstep, clock=clock)
            if self.timeout > 0:
                self.create_timer(self.timeout / 2, self.lockstep_watchdog, clock=clock)
        elif p['pacing'] == 'timer':
            self.create_timer(self.period, self.timer_tick, clock=clock)
        else:
            # the loop thread must get the GIL within a fraction of a period (default 5 ms)
            sys.setswitchinterval(min(sys.getswitchinterval(), self.period / 5))
            self.loop = DeadlineLoop(self.period, self.loop_tick, self.own_sigma,
                                     self.on_sigma, self.on_resync, name='simulator_loop',
                                     alive=self.context.ok)
            self.context.on_shutdown(self.loop.stop)
            self.loop.start()
        self.get_logger().info(
            f'{self.arm.type} arm n = {self.arm.n}, synergy {self.synergy.describe()}, '
            f'{self.plant.publish_rate_hz:g} Hz ({self.substeps} × {self.plant.h:g} s steps), '
            f'{"lockstep" if self.lockstep else "real time"}'
            + (f', {self.max_steps} states' if self.max_steps else ''))

    # -- state publication ---------------------------------------------------------------
    def stamp(self, k: int) -> Time:
        """Stamp of state k: t_k = k·period, s (from the integer k, rounded to 1 ns)."""
        sec, nsec = topics.s_to_stamp(k * self.period)
        return Time(sec=sec, nanosec=nsec)

    def publish_state(self) -> None:
        """Publish state k (q, q̇, τ held) with stamp k·period; caller holds the lock.
        joint_states goes first, as bytes encoded in place (cdr.JointStateEncoder): it is
        on the loop's critical path. ``tip`` only when someone listens."""
        stamp = self.stamp(self.k)
        raw = self._js.encode(stamp.sec, stamp.nanosec, self.plant.q, self.plant.v,
                              self.tau_held)
        wall, late = time.monotonic(), None
        if not self.lockstep:
            if self.loop is not None and self.loop.deadline is not None:
                late = wall - self.loop.deadline     # the deadline of this state's tick
            else:                                    # pacing: timer (or the first state)
                self.t_origin = wall if self.t_origin is None else self.t_origin
                late = wall - self.t_origin - self.published * self.period
        self.stats.published(stamp.sec * 1_000_000_000 + stamp.nanosec, wall, late)
        self.pub_state.publish(raw)
        if self.pub_tip.get_subscription_count():
            x = self.arm.tip(self.plant.q)
            tip = PointStamped()
            tip.header.stamp, tip.header.frame_id = stamp, topics.BASE_FRAME
            tip.point.x, tip.point.y = float(x[0]), float(x[1])
            tip.point.z = float(x[2]) if x.size > 2 else 0.0
            self.pub_tip.publish(tip)
        if self.pub_clock is not None and self.k % self.clock_every == 0:
            self.pub_clock.publish(Clock(clock=stamp))
        self.count['states_published'] += 1

    def wait_ready(self) -> bool:
        return self.pub_state.get_subscription_count() >= self.p['wait_for_subscribers'] and (
            self.pub_clock is None or self.pub_clock.get_subscription_count()
            >= self.p['wait_for_clock_subscribers']) and \
            self.count_publishers(topics.SIGMA) >= self.p['wait_for_sigma_publishers']

    def integrate(self) -> bool:
        """One control period under the held τ; False (and the node stops) on divergence."""
        try:
            for _ in range(self.substeps):
                self.plant.step(self.tau)
        except Divergence as exc:
            self.on_divergence(str(exc))
            return False
        self.tau_held = self.tau.copy()
        return True

    def on_divergence(self, message: str) -> None:
        self.diverged = True
        self.diverge_message = message
        self.get_logger().error(f'stopping: {message}')
        self.publish_diagnostics()
        self.stop_loop()
        self.finish(3)

    def stop_loop(self) -> None:
        if self.loop is not None:
            self.loop.stop()

    def next_state(self) -> None:
        """k ← k + 1 and publish it, or finish when max_steps states are done."""
        self.k += 1
        self.published += 1
        if self.max_steps and self.published >= self.max_steps:
            self.publish_diagnostics()               # the final counts, for the bag
            vals = self.values()
            self.get_logger().info(f'{self.published} states published: done; ' + ', '.join(
                f'{k} = {v:.4g}' if isinstance(v, float) else f'{k} = {v}'
                for k, v in vals.items()))
            self.stop_loop()
            self.finish(0)
            return
        self.publish_state()

    # -- commands ------------------------------------------------------------------------
    def on_sigma(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        if data.size != self.arm.m:
            self.dropped.drop('sigma_dropped_wrong_length',
                              f'σ has {data.size} values, expected k = {self.arm.m}')
            return
        if not np.all(np.isfinite(data)):
            self.dropped.drop('sigma_dropped_nonfinite', f'σ = {data} is not finite')
            return
        with self.lock:
            if self.exit_code is not None:
                return
            now = time.monotonic()
            self.count['sigma_received'] += 1
            if self.lockstep:
                first = self.stats.first_after_publication(now)
                if not first:
                    return                           # a second σ for one state: ignored
            else:                                    # paired by the stamp in its label
                first = self.stats.pair(msg.layout.dim[0].label if msg.layout.dim else None,
                                        now)
            self.sigma = data
            self.tau = self.synergy.matrix(self.arm.jacobian(self.plant.q)) @ data \
                if self.synergy.state_dependent else self.synergy.S @ data
            self.last_sigma_wall = now
            if self.watchdog_active:
                self.watchdog_active = False
                self.get_logger().info('σ received again: watchdog released')
            if first and self.own_sigma is not None and self.started and \
                    not self.skip_integration and not self.integrated:
                self.integrated = self.integrate()     # state k+1 ready before its deadline
            if self.lockstep and self.awaiting:
                if self.skip_integration:            # reset: publish the rest pose instead
                    self.skip_integration = False
                    self.tau = np.zeros(self.arm.n)
                    self.next_state()
                elif self.integrate():
                    self.next_state()

    def watchdog(self, now: float) -> None:
        """Real time: σ = 0 once the last σ is older than command_timeout_s."""
        if self.timeout <= 0 or self.last_sigma_wall is None or self.watchdog_active:
            return
        if now - self.last_sigma_wall > self.timeout:
            self.watchdog_active = True
            self.count['watchdog_events'] += 1
            self.sigma = np.zeros(self.arm.m)
            self.tau = np.zeros(self.arm.n)
            self.get_logger().warning(f'no σ for {self.timeout} s: σ = 0 (watchdog)')

    def on_reset(self, request, response):
        with self.lock:
            if self.exit_code is not None:
                response.success, response.message = False, 'simulator has stopped'
                return response
            self.plant.reset()
            self.sigma, self.tau = np.zeros(self.arm.m), np.zeros(self.arm.n)
            self.tau_held = self.tau.copy()
            self.skip_integration = True     # the next state published is the reset pose
            self.integrated = False
        response.success = True
        response.message = f'reset to the initial pose; stamps continue at k = {self.k}'
        self.get_logger().info(response.message)
        return response

    # -- lockstep ------------------------------------------------------------------------
    def try_start_lockstep(self) -> None:
        with self.lock:
            if self.started or not self.wait_ready():
                return
            self.started = True
            self._start_timer.cancel()
            self.awaiting = True
            self.publish_state()

    def lockstep_watchdog(self) -> None:
        with self.lock:
            if self.awaiting and not self.stats.answered and self.exit_code is None and \
                    time.monotonic() - self.stats.pub_wall > self.timeout:
                self.count['states_republished'] += 1
                self.get_logger().warning(
                    f'no σ for state {self.k} within {self.timeout} s: publishing it again',
                    throttle_duration_sec=1.0)
                self.publish_state()

    # -- real time -----------------------------------------------------------------------
    def realtime_tick(self, now: float) -> None:
        """At the deadline of state k: integrate the past period (unless k = 0, a reset, or
        done already when its σ arrived), then publish state k. Caller holds the lock."""
        if self.exit_code is not None:
            return
        if not self.started:
            if not self.wait_ready():
                return
            self.started = True
            self.publish_state()
            return
        self.watchdog(now)
        if self.skip_integration:
            self.skip_integration = False
            self.tau_held = np.zeros(self.arm.n)
        elif not self.integrated and not self.integrate():
            return
        self.integrated = False
        self.next_state()

    def loop_tick(self) -> bool:
        """The :class:`DeadlineLoop`'s tick: True once started."""
        with self.lock:
            self.realtime_tick(time.monotonic())
            return self.started

    def on_resync(self) -> None:
        with self.lock:
            self.count['resyncs'] += 1

    def timer_tick(self) -> None:
        with self.lock:
            self.realtime_tick(time.monotonic())

    # -- visualisation and diagnostics ---------------------------------------------------
    def publish_markers(self) -> None:
        with self.lock:                  # copies only: the loop must not wait for this
            if self.exit_code is not None:
                return
            q, tau, stamp = self.plant.q.copy(), self.tau_held.copy(), self.stamp(self.k)
        self.marker_arm = self.marker_arm or ArmModel(self.p)
        self.pub_markers.publish(arm_markers(self.marker_arm, q, tau, stamp, topics.BASE_FRAME,
                                             self.arm.params['arm.link_radius']))

    def values(self) -> dict:
        """Cumulative counters and latency figures (what /diagnostics reports)."""
        vals = {**self.count, **self.stats.figures()}
        for reason in ('sigma_dropped_wrong_length', 'sigma_dropped_nonfinite'):
            vals[reason] = self.dropped[reason]
        vals['diverged'] = self.diverged
        vals['sim_time_s'] = self.k * self.period
        return vals

    def publish_diagnostics(self) -> None:
        with self.lock:
            vals = self.values()
            stamp = self.stamp(self.k)
        st = DiagnosticStatus(name=self.NODE_NAME, hardware_id='soft_arm')
        if self.diverged:
            st.level, st.message = DiagnosticStatus.ERROR, f'diverged: {self.diverge_message}'
        elif self.watchdog_active:
            st.level, st.message = DiagnosticStatus.WARN, 'watchdog: no σ, σ = 0'
        else:
            st.level, st.message = DiagnosticStatus.OK, 'running'
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = stamp
        self.pub_diag.publish(arr)

    def destroy_node(self):
        self.stop_loop()
        if self.own_sigma is not None:
            self.own_sigma.destroy()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
