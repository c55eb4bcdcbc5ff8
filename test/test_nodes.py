"""The simulator, controller and trajectory nodes on real rclpy/DDS, in one process and one
executor: bad input is dropped and counted, the watchdog zeroes the effort, reset, the
divergence stop, configuration errors."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from soft_arm_sim.io import topics
from soft_arm_sim.plant.loop_stats import RECENT
from soft_arm_sim.ros.node import after_discovery
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.ros.simulator_node import SimulatorNode, main as simulator_main

from ros_harness import sigma_msg

def test_after_discovery_waits_for_the_named_subscriber_and_gives_up(harness):
    """The start gate of controller and trajectory: called once 'listener' subscribes to
    both topics (not before), and after the timeout when a node never does."""
    called = []
    after_discovery(harness.probe, ['gate/a', 'gate/b'], ['listener'],
                    lambda: called.append('listener'))
    after_discovery(harness.probe, ['gate/a'], ['ghost'], lambda: called.append('ghost'),
                    timeout_s=0.5)
    listener = rclpy.create_node('listener', context=harness.ctx)
    harness.nodes.append(listener)
    listener.create_subscription(String, 'gate/a', lambda m: None, 10)
    harness.spin_for(0.3)
    assert 'listener' not in called                  # gate/b is not subscribed yet
    listener.create_subscription(String, 'gate/b', lambda m: None, 10)
    assert harness.spin_until(lambda: 'listener' in called, 5.0)
    assert harness.spin_until(lambda: 'ghost' in called, 5.0)
    assert called.count('listener') == 1 and called.count('ghost') == 1


# -- simulator --------------------------------------------------------------------------
def lockstep_sim(harness, **params):
    sim = harness.add(SimulatorNode, lockstep=True, marker_rate_hz=0.0, **params)
    states = harness.collect(JointState, topics.JOINT_STATES)
    pub = harness.publisher(JointState, topics.SIGMA)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: states)
    return sim, states, pub


def test_simulator_drops_bad_sigma(harness):
    sim, states, pub = lockstep_sim(harness, command_timeout_s=0.0)
    pub.publish(sigma_msg([1.0, 2.0, 3.0]))               # k = 2 expected
    pub.publish(sigma_msg([math.nan, 0.0]))
    pub.publish(sigma_msg([0.0, math.inf]))
    pub.publish(sigma_msg([0.01, 0.02], names=['sigma_1', 'sigma_0']))    # not σ's order
    pub.publish(sigma_msg([0.01, 0.02], names=[]))
    pub.publish(b'\x00\x01\x00\x00' + b'\x00' * 12 + b'\xff\xff\xff\x7f')  # not a JointState
    harness.spin_until(lambda: sim.dropped['sigma_dropped_malformed'] >= 1, 2.0)
    assert len(states) == 1                                  # nothing applied: no new state
    pub.publish(sigma_msg([0.01, -0.02]))
    assert harness.spin_until(lambda: len(states) == 2)
    vals = sim.values()
    assert vals['sigma_dropped_wrong_length'] == 1 and vals['sigma_dropped_nonfinite'] == 2
    assert vals['sigma_dropped_names'] == 2 and vals['sigma_dropped_malformed'] == 1
    assert vals['sigma_received'] == 1
    effort = np.array(states[1][1].effort)
    np.testing.assert_allclose(effort, sim.synergy.S @ [0.01, -0.02], rtol=1e-15)
    assert np.all(np.asarray(states[0][1].effort) == 0.0)
    assert np.all(np.isfinite(np.asarray(states[1][1].position)))


def test_identity_synergy_applies_jacobian_transpose(harness):
    sim, states, pub = lockstep_sim(harness, **{'synergy.family': 'identity',
                                                 'sim.initial_q': [0.05]})
    f = np.array([0.03, -0.01])                               # σ = f, N
    pub.publish(sigma_msg(f))
    assert harness.spin_until(lambda: len(states) == 2)
    J0 = sim.arm.jacobian(np.full(sim.arm.n, 0.05))
    np.testing.assert_allclose(states[1][1].effort, J0.T @ f, rtol=1e-14, atol=1e-17)


def test_description_and_markers(harness):
    sim, states, pub = lockstep_sim(harness)
    urdf = harness.collect(String, topics.ROBOT_DESCRIPTION, LATCHED_QOS)  # a late joiner
    markers = harness.collect(MarkerArray, topics.MARKERS, 10)
    pub.publish(sigma_msg([0.02, 0.01]))
    assert harness.spin_until(lambda: len(states) == 2 and urdf)
    assert '<robot' in urdf[0][1].data and 'joint_0' in urdf[0][1].data
    sim.publish_markers()
    assert harness.spin_until(lambda: markers)
    mk = markers[-1][1].markers[0]
    assert mk.header.frame_id == 'base' and len(mk.points) == 2 * sim.arm.n_links
    tip = sim.arm.tip(np.asarray(states[1][1].position))
    assert (mk.points[-1].x, mk.points[-1].y) == pytest.approx(tuple(tip), abs=1e-12)
    red = np.array([c.r for c in mk.colors[::2]])
    mag = np.abs(np.asarray(states[1][1].effort))            # planar: one joint per link
    assert np.argmax(red) == np.argmax(mag) and red.max() == 1.0
    np.testing.assert_allclose(red, mag / mag.max(), rtol=1e-6)     # ColorRGBA is float32


def test_reset_service_returns_to_rest(harness):
    sim, states, pub = lockstep_sim(harness)
    for i in range(5):
        pub.publish(sigma_msg([0.5, 0.5]))
        assert harness.spin_until(lambda: len(states) == i + 2)
    assert np.max(np.abs(states[-1][1].velocity)) > 1e-3      # the arm is moving
    client = harness.probe.create_client(Trigger, '/simulator/reset')
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(Trigger.Request())
    assert harness.spin_until(fut.done)
    assert fut.result().success
    pub.publish(sigma_msg([0.5, 0.5]))
    assert harness.spin_until(lambda: len(states) == 7)
    rest = states[-1][1]
    assert np.all(np.asarray(rest.position) == sim.loop.plant.q0) and not np.any(rest.velocity)
    assert not np.any(rest.effort)
    stamps = [topics.stamp_to_s(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in states]
    np.testing.assert_allclose(stamps, np.arange(7) * 1e-3, atol=1e-12)   # stamps continue


def test_divergence_stops_with_error(harness):
    sim, states, pub = lockstep_sim(harness, **{'sim.max_abs_v': 1.0})
    diags = harness.collect(DiagnosticArray, topics.DIAGNOSTICS, 10)
    harness.spin_for(0.2)
    pub.publish(sigma_msg([1e4, 1e4]))
    assert harness.spin_until(lambda: sim.exit_code is not None)
    assert sim.exit_code == 3 and sim.done.done()
    assert harness.spin_until(lambda: any(s.level == s.ERROR for _, d in diags for s in d.status
                                          if s.name == 'simulator'), 3.0)
    seen = len(states)
    pub.publish(sigma_msg([0.0, 0.0]))
    harness.spin_for(0.3)                                    # longer than command_timeout_s
    assert len(states) == seen and sim.values()['diverged'] is True
    assert all(m.header.stamp.sec == 0 and m.header.stamp.nanosec == 0 for _, m in states)


@pytest.mark.timing
def test_watchdog_zeroes_effort(harness):
    timeout = 0.05
    sim = harness.add(SimulatorNode, command_timeout_s=timeout, marker_rate_hz=0.0,
                      wait_for_subscribers=1)
    states = harness.collect(JointState, topics.JOINT_STATES)
    pub = harness.publisher(JointState, topics.SIGMA)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: len(states) > RECENT)  # σ stamped 0: of no state now
    for _ in range(10):                                      # a few σ by hand, then stop
        pub.publish(sigma_msg([0.02, 0.02]))
        harness.spin_for(0.01)
    t_last = time.monotonic()
    harness.spin_for(timeout + 0.3)
    assert sim.count['watchdog_events'] == 1
    effort = np.array([np.max(np.abs(m.effort)) for _, m in states])
    arrival = np.array([t for t, _ in states])
    assert np.any(effort[arrival < t_last] > 0)              # σ was applied …
    zero = np.flatnonzero((effort == 0) & (arrival > t_last))
    assert zero.size and np.all(effort[zero[0]:] == 0)       # … then zero for good
    # the first zero-effort state follows the last σ by about the timeout (wall)
    assert arrival[zero[0]] - t_last < timeout + 0.2
    vals = sim.values()                      # σ stamped 0 (of no state): applied, unpaired
    assert vals['sigma_unpaired'] == 10 and vals['states_answered_in_time'] == 0


def test_real_time_sigma_pairs_by_stamp_and_integrates_its_own_period(harness):
    """A probe answers every state at once with a σ stamped with the state's stamp and
    encoding its k; the effort of state k+1 (τ held over period k) must come from σ_k
    whenever σ_k was in time, and never from a σ of a later state."""
    sim = harness.add(SimulatorNode, marker_rate_hz=0.0, wait_for_subscribers=1,
                      max_steps=300)
    pub = harness.publisher(JointState, topics.SIGMA)
    states = []

    def answer(msg):
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        k = round(ns / 1e6)
        pub.publish(sigma_msg([1e-6 * k, -1e-6 * k], ns))
        states.append((k, np.array(msg.effort)))
    harness.probe.create_subscription(JointState, topics.JOINT_STATES, answer, STATE_QOS)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: sim.exit_code is not None, 20.0)
    vals = sim.values()
    assert vals['sigma_unpaired'] == 0 and vals['sigma_extra'] == 0
    assert vals['states_answered_in_time'] + vals['sigma_late'] == vals['sigma_received']
    S = sim.synergy.S
    src = []                                  # k of the σ behind each state's effort
    for k, effort in states[1:]:
        sigma = np.linalg.lstsq(S, effort, rcond=None)[0]
        np.testing.assert_allclose(S @ sigma, effort, atol=1e-18)
        src.append((k, round(sigma[0] * 1e6)))
    assert all(j < k for k, j in src)         # τ of period k−1 comes from σ_j, j ≤ k−1
    own = sum(j == k - 1 for k, j in src)
    assert own >= vals['states_answered_in_time'] - 1 and own > 0


def test_configuration_error_exits_2(ros_domain):
    assert simulator_main(['simulator', '--ros-args', '-p', 'sim.step_s:=1.0']) == 2
    assert simulator_main(['simulator', '--ros-args', '-p', 'sim.stepp_s:=0.001']) == 2


def test_a_node_started_by_hand_uses_one_blas_thread():
    """ros2 run starts a node without the launchers' BLAS variables: run_node limits the
    process's BLAS to one thread itself (a multi-threaded BLAS spins against the loop),
    unless the user set a count."""
    import subprocess
    import sys
    code = ('import os\n'
            'for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):\n'
            '    os.environ.pop(k, None)\n'
            'import numpy, threadpoolctl\n'
            'from soft_arm_sim.blas import one_blas_thread\n'
            'assert one_blas_thread() is None\n'
            'print(max(i["num_threads"] for i in threadpoolctl.threadpool_info()'
            ' if i["user_api"] == "blas"))\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '1'
    from soft_arm_sim.blas import one_blas_thread
    assert one_blas_thread({'OPENBLAS_NUM_THREADS': '4'}) is None       # the user's choice
