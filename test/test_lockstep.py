"""Lockstep: simulator + controller + trajectory on real DDS reproduce the offline runner
(soft_arm_control.studies.experiment.run) to rounding, and two runs are identical."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from soft_arm_control.ros.controller_node import ControllerNode
from soft_arm_control.studies.experiment import load, run
from soft_arm_control.ros.trajectory_node import TrajectoryNode
from soft_arm_sim.io import topics
from soft_arm_control.stack.bringup import STACK_TARGETS
from soft_arm_sim.ros.simulator_node import SimulatorNode

from test_nodes import Harness

N_STATES = 300          # 0.3 s of simulation at 1 kHz


# as soft-arm-launch runs the trajectory: driven by /clock, a target sample every 10 ms
CLOCK = {'sync_topic': topics.CLOCK, **STACK_TARGETS}


def lockstep_run(n_states: int = N_STATES, trajectory: dict | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(σ k×2, q k×n, stamps s) of a lockstep run of planar_circle, one executor; the
    trajectory synced to joint_states unless ``trajectory`` (its parameters) says
    otherwise."""
    h = Harness()
    try:
        sigmas = h.collect(Float64MultiArray, topics.SIGMA)
        states = h.collect(JointState, topics.JOINT_STATES)
        h.add(ControllerNode, sync_target=True)
        h.add(TrajectoryNode, **{'sync_topic': topics.JOINT_STATES, **(trajectory or {})})
        on_clock = (trajectory or {}).get('sync_topic') == topics.CLOCK
        sim = h.add(SimulatorNode, lockstep=True, max_steps=n_states,
                    wait_for_subscribers=3 - on_clock,     # probe, controller (, trajectory)
                    wait_for_clock_subscribers=int(on_clock), marker_rate_hz=0.0,
                    command_timeout_s=0.0)
        assert h.spin_until(lambda: sim.exit_code is not None, 60.0)
        assert sim.exit_code == 0
        assert h.spin_until(lambda: len(sigmas) >= n_states and len(states) >= n_states, 5.0)
        sigma = np.array([m.data for _, m in sigmas])
        q = np.array([m.position for _, m in states])
        stamps = np.array([topics.stamp_to_s(m.header.stamp.sec, m.header.stamp.nanosec)
                           for _, m in states])
        return sigma, q, stamps
    finally:
        h.close()


@pytest.fixture(scope='module')
def offline():
    return run(load('planar_circle'), N_STATES * 1e-3)   # x_d at every state


def check_equal(lockstep, offline):
    sigma, q, stamps = lockstep
    assert sigma.shape == offline.sigma.shape == (N_STATES, 2)
    np.testing.assert_allclose(stamps, offline.t, rtol=0, atol=1e-12)
    scale = np.max(np.abs(offline.sigma))
    assert scale > 0.01                                  # the controller is really working
    np.testing.assert_allclose(sigma, offline.sigma, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(q, offline.q, rtol=0, atol=1e-9 * np.max(np.abs(offline.q)))
    assert np.max(np.abs(offline.q[-1])) > 1e-3          # and the arm has moved


def test_lockstep_equals_offline_runner(ros_domain, offline):
    """A target per state (the experiment's own trajectory.sample_period_s = 0)."""
    check_equal(lockstep_run(N_STATES), offline)


def test_lockstep_on_sampled_targets_equals_offline_runner(ros_domain, offline):
    """Targets sampled every 10 ms, the trajectory driven by /clock, as in
    soft-arm-launch: the offline runner interpolates the samples with the same arithmetic
    (equal to rounding), and the quintic Hermite target at each state equals the target
    evaluated there: the run equals the one with a target at every state."""
    sampled = run({**load('planar_circle'), **STACK_TARGETS}, N_STATES * 1e-3)
    got = lockstep_run(N_STATES, CLOCK)
    check_equal(got, sampled)
    check_equal(got, offline)
    assert np.max(np.abs(sampled.x - offline.x)) < 1e-9               # m


def test_lockstep_is_deterministic(ros_domain):
    first = lockstep_run(150, CLOCK)
    second = lockstep_run(150, CLOCK)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
