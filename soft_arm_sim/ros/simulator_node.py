"""simulator — integrates the soft arm, eq. (1), and publishes its state.

The core :class:`~soft_arm_sim.plant.sim_loop.SimLoop` owns the plant and applies τ = S σ
(eq. (20)) with a zero-order hold; :class:`~soft_arm_sim.plant.sigma_gate.SigmaGate`
decides which σ is applied; :class:`~soft_arm_sim.ros.sim_outputs.SimOutputs` publishes
(stamps: simulation time k·period). Real time: a ``DeadlineLoop`` thread (:mod:`.pacing`)
on the steady clock takes σ itself and integrates each period once its σ is in. Lockstep:
state k+1 once state k's σ is in, else republished after ``command_timeout_s``. Only the
loop's thread touches the plant. Divergence: exit 3; ``max_steps`` done: exit 0.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from soft_arm_sim.plant.integrator import Divergence
from soft_arm_sim.plant.loop_stats import RECENT, LoopStats
from soft_arm_sim.config.params import Param
from soft_arm_sim.plant.engines import check_real_time
from soft_arm_sim.plant.sigma_gate import SIGMA_REASONS, SigmaGate
from soft_arm_sim.plant.sim_loop import PLANT_LOOP_PARAMS, plant_loop
from soft_arm_sim.io import topics
from soft_arm_sim.ros.diagnostics import ERROR, OK, WARN
from soft_arm_sim.ros.executors import OwnSubscription
from soft_arm_sim.ros.node import Dropped, SoftArmNode, run_node
from soft_arm_sim.ros.pacing import DeadlineLoop
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import STATE_QOS, steady_clock
from soft_arm_sim.ros.sim_outputs import SimOutputs

NODE_PARAMS = [
    Param('command_timeout_s', 0.1, 'watchdog: σ older than this (wall, s) ⇒ σ = 0; in '
          'lockstep: republish the state; 0 disables', lo=0.0, dynamic=True),
    Param('lockstep', False, 'true: advance one period per σ instead of on the wall clock'),
    Param('pacing', 'thread', 'real-time pacing: a dedicated thread or an executor timer',
          choices=('thread', 'timer')),
    *SimOutputs.PARAMS,
    Param('sigma_source', 'any', "any: a state's σ, or one stamped 0 (by hand) while no controller"
          " publishes; controller: a state's σ only (the stack's)", choices=('any', 'controller')),
    Param('sigma_limit', 1e4, '|σ_i| clipped to this, N or N·m (counted); 0: none', lo=0.0,
          dynamic=True),
]

SPECS = PLANT_LOOP_PARAMS + NODE_PARAMS   # every parameter it declares


class SimulatorNode(SoftArmNode):
    NODE_NAME = 'simulator'

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = self.p = declare_params(self, SPECS, on_change=self.on_params)
        check_real_time(p['sim.engine'], p['lockstep'])      # the rod: lockstep only
        self.loop = plant_loop(p)            # τ = S diag(g) σ; joint_states: measured
        self.arm, self.synergy = self.loop.arm, self.loop.synergy
        self.period = self.loop.period
        self.lockstep = p['lockstep']
        self.started, self.diverged, self.diverge_message = False, False, ''
        self.gate = SigmaGate(self.arm.m, self.period, p['command_timeout_s'], p['sigma_limit'],
                              p['sigma_source'] == 'controller')
        self.stats = LoopStats(1 if self.lockstep else RECENT)   # which σ answered which state
        self.count = {'states_published': 0, 'sigma_received': 0, 'watchdog_events': 0,
                      'states_republished': 0, 'resyncs': 0}
        self.dropped = Dropped(self)
        self.snapshot = (0, self.loop.plant.q.copy(), self.loop.tau_held.copy())

        self.out = SimOutputs(self, self.period)
        self.create_service(Trigger, '~/reset', self.on_reset)
        clock = steady_clock()
        if p['marker_rate_hz'] > 0:
            self.create_timer(1.0 / p['marker_rate_hz'], self.publish_markers, clock=clock)
        self.diag_every = 1.0 / p['diagnostics_rate_hz']
        self.next_diag = time.monotonic() + self.diag_every
        self.own_sigma = self.deadline_loop = None
        if not self.lockstep and p['pacing'] == 'thread':
            # the loop thread takes σ itself and publishes /diagnostics: nothing else runs it
            self.own_sigma = OwnSubscription(self, JointState, topics.SIGMA, STATE_QOS, raw=True)
            self.sigma_sub = self.own_sigma.sub
            sys.setswitchinterval(min(sys.getswitchinterval(), self.period / 5))
            self.deadline_loop = DeadlineLoop(self.period, self.realtime_tick, self.own_sigma,
                                              self.on_sigma, self.on_resync,
                                              name='simulator_loop', alive=self.context.ok)
            self.deadline_loop.start()
        else:
            self.sigma_sub = self.create_subscription(JointState, topics.SIGMA, self.on_sigma,
                                                      STATE_QOS, raw=True)
            self.create_timer(self.diag_every, self.publish_diagnostics, clock=clock)
            if self.lockstep:
                self.create_timer(0.005, self.lockstep_tick, clock=clock)
            else:
                self.create_timer(self.period, self.realtime_tick, clock=clock)
        self.get_logger().info(f'{self.arm.type} arm n = {self.arm.n}, {self.synergy.describe()}, '
                               f'{1 / self.period:g} Hz, {self.loop.substeps} × {self.loop.plant.h:g}'
                               f' s steps, {"lockstep" if self.lockstep else "real time"}')

    def on_params(self, values: dict, changed: set) -> None:
        self.gate.timeout, self.gate.limit = values['command_timeout_s'], values['sigma_limit']

    def publish_state(self, republish: bool = False) -> None:
        """Publish state k (q, q̇, τ held) stamped k·period; keep a snapshot for markers."""
        loop, ns = self.loop, self.loop.stamp_ns()
        wall = time.monotonic()
        late = None
        if self.deadline_loop is not None and self.deadline_loop.deadline is not None:
            late = wall - self.deadline_loop.deadline
        self.stats.published(ns, wall, late)
        self.out.publish_state(loop)
        self.count['states_published'] += 1
        if not republish:
            loop.mark_published()
        self.snapshot = (loop.k, loop.plant.q.copy(), loop.tau_held.copy())

    def advance(self) -> None:
        """Close the period and publish the next state, or end the run."""
        try:
            more = self.loop.next_state()
        except Divergence as exc:
            self.end(3, str(exc))
            return
        if more:
            self.publish_state()
        else:
            self.end(0, f'{self.loop.published} states published: done')

    def end(self, code: int, message: str) -> None:
        """End the run: 0 done, 3 diverged; the final counts go out on /diagnostics."""
        self.diverged, self.diverge_message = code == 3, message
        (self.get_logger().error if code else self.get_logger().info)(
            f'stopping: {message}' if code else message)
        self.publish_diagnostics(last=True)
        if self.deadline_loop is not None:
            self.deadline_loop.stop()
        self.finish(code)

    def on_sigma(self, raw: bytes) -> None:
        now = time.monotonic()                   # stamp None: a σ of no state (by hand)
        data, stamp, bad = self.gate.check(raw, now, self.stats.answers_state)
        if bad is not None or self.exit_code is not None:
            if bad is not None:
                self.dropped.drop(*bad)
            return
        self.count['sigma_received'] += 1
        if self.lockstep:
            if stamp is not None and stamp != self.loop.stamp_ns():
                self.dropped.drop('sigma_dropped_other_state', f'σ answers state {stamp} ns, '
                                  f'not the current {self.loop.stamp_ns()} ns')
                return
            first = self.stats.first_after_publication(now)
            if not first:
                return                           # a second σ for one state: ignored
        else:                                    # paired by its stamp
            first = self.stats.pair(stamp, now)
        sigma, clipped = self.gate.clip(data)
        if clipped:
            self.dropped.drop('sigma_clipped', f'|σ| = {np.max(np.abs(data)):.3g} clipped to '
                              f'sigma_limit = {self.gate.limit:g}')
        self.loop.command(sigma)
        if self.gate.accept(now):
            self.get_logger().info('σ received again: watchdog released')
        if self.lockstep:
            self.advance()
        elif first and self.started and self.own_sigma is not None:
            try:                                 # state k+1 ready before its deadline
                self.loop.integrate_period()
            except Divergence as exc:
                self.end(3, str(exc))

    def on_reset(self, request, response):
        response.success = self.exit_code is None
        if response.success:
            self.loop.request_reset()
        response.message = (f'reset to the initial pose at the next state (k = {self.loop.k})'
                            if response.success else 'simulator has stopped')
        self.get_logger().info(response.message)
        return response

    def start(self) -> bool:
        """True if running; publish the first state once the listeners are there."""
        if not self.started and self.out.ready():
            self.started = True
            self.publish_state()
            return False
        return self.started

    def lockstep_tick(self) -> None:
        """Start once ready; republish an unanswered state after command_timeout_s."""
        if self.exit_code is not None or not self.start():
            return
        if self.gate.timeout > 0 and not self.stats.answered and \
                time.monotonic() - self.stats.pub_wall > self.gate.timeout:
            self.count['states_republished'] += 1
            if self.count['sigma_received']:         # quiet at start-up (controller warm-up)
                self.get_logger().warning(f'no σ for state {self.loop.k} in time: published '
                                          'again', throttle_duration_sec=1.0)
            self.publish_state(republish=True)

    def realtime_tick(self) -> bool:
        """At the deadline of state k: close its period and publish k + 1 (the first state
        once ready). True once started (the DeadlineLoop's tick)."""
        now = time.monotonic()
        if self.exit_code is not None or not self.start():
            return self.started
        if self.gate.expired(now):                     # σ = 0, once per episode
            self.count['watchdog_events'] += 1
            self.loop.zero()
            self.get_logger().warning(f'no σ for {self.gate.timeout} s: σ = 0 (watchdog)')
        self.advance()
        if self.deadline_loop is not None and now >= self.next_diag:
            self.next_diag = now + self.diag_every
            self.publish_diagnostics()
        return True

    def on_resync(self) -> None:  # noqa: D102
        self.count['resyncs'] += 1

    def publish_markers(self) -> None:
        k, q, tau = self.snapshot
        if self.exit_code is None:
            self.out.publish_markers(self.loop.stamp_ns(k), q, tau)

    def values(self) -> dict:
        """/diagnostics: counters, latencies, ``states_planned`` (0: forever), ``stop_reason``."""
        return {**self.count, **self.stats.figures(), **{r: self.dropped[r] for r in SIGMA_REASONS},
                'diverged': self.diverged, 'sim_time_s': self.loop.k * self.period,
                'states_planned': self.loop.max_steps, 'stop_reason': self.diverge_message}

    def publish_diagnostics(self, last: bool = False) -> None:
        level, message = ((ERROR, f'diverged: {self.diverge_message}') if self.diverged else
                          (WARN, 'watchdog: no σ, σ = 0') if self.gate.watchdog_active else
                          (OK, 'running'))
        self.out.publish_diagnostics(level, message, self.values(), self.loop.stamp_ns(), last)

    def destroy_node(self):
        if self.deadline_loop is not None:
            self.deadline_loop.stop()
        if self.own_sigma is not None:
            self.own_sigma.destroy()
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(SimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
