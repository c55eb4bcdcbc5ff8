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
from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from soft_arm_control.core.controller import SynergyController
from soft_arm_control.ros.controller_node import ControllerNode
from soft_arm_control.studies.experiment import load
from soft_arm_control.core.targets import Trajectory
from soft_arm_control.ros.trajectory_node import TrajectoryNode
from soft_arm_sim.io import topics
from soft_arm_sim.core.arm_model import ArmModel
from soft_arm_sim.core.params import experiment_files
from soft_arm_sim.ros.node import after_discovery
from soft_arm_control.core.target_sync import extrapolate, hermite5
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.ros.simulator_node import SimulatorNode, main as simulator_main

PARAM_FILES = [str(f) for f in experiment_files('planar_circle')]   # base files first


class Harness:
    """One rclpy context (this test's domain) with the experiment's parameter files, one
    EventsExecutor, and a probe node for test publishers/subscribers."""

    def __init__(self, files=PARAM_FILES):
        self.ctx = rclpy.Context()
        args = ['--ros-args'] + [a for f in files for a in ('--params-file', f)]
        rclpy.init(context=self.ctx, args=args)
        self.exe = EventsExecutor(context=self.ctx)
        self.probe = rclpy.create_node('probe', context=self.ctx)
        self.exe.add_node(self.probe)
        self.nodes = [self.probe]

    def add(self, cls, **params):
        node = cls(context=self.ctx,
                   parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.exe.add_node(node)
        self.nodes.append(node)
        return node

    def collect(self, msg_type, topic, qos=STATE_QOS) -> list:
        """Every message received on ``topic``, with its arrival time (steady, s)."""
        got = []
        self.probe.create_subscription(msg_type, topic,
                                       lambda m: got.append((time.monotonic(), m)), qos)
        return got

    def publisher(self, msg_type, topic):
        return self.probe.create_publisher(msg_type, topic, STATE_QOS)

    def spin_until(self, cond, timeout=10.0) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.exe.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def wait_matched(self, pub, n=1, timeout=5.0) -> None:
        assert self.spin_until(lambda: pub.get_subscription_count() >= n, timeout)

    def close(self) -> None:
        for node in self.nodes:
            node.destroy_node()
        self.exe.shutdown()
        rclpy.shutdown(context=self.ctx)


@pytest.fixture
def harness(ros_domain):
    h = Harness()
    yield h
    h.close()


def sigma_msg(values) -> Float64MultiArray:
    return Float64MultiArray(data=[float(v) for v in values])


def state_msg(names, q, v, t_ns: int) -> JointState:
    msg = JointState(name=list(names), position=[float(x) for x in q],
                     velocity=[float(x) for x in v])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.header.frame_id = 'base'
    return msg


def target_msg(x, frame='base', t_ns=0) -> PointStamped:
    msg = PointStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
    msg.point.x, msg.point.y, msg.point.z = (float(c) for c in x)
    return msg


# -- controller: bad input ----------------------------------------------------------------
def test_controller_rejects_bad_input_and_maps_joint_names(harness):
    ctrl = harness.add(ControllerNode, tick_batch=1)
    sigmas = harness.collect(Float64MultiArray, topics.SIGMA)
    ticks = harness.collect(Float64MultiArray, topics.TICK)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    pub_x = harness.publisher(PointStamped, topics.TARGET)
    harness.wait_matched(pub_js)
    harness.wait_matched(pub_x)
    arm = ctrl.arm
    rng = np.random.default_rng(3)
    q, v = rng.uniform(0.02, 0.1, arm.n), rng.uniform(-0.1, 0.1, arm.n)
    xd = np.array([0.6, 0.5])
    names = arm.joint_names
    pub_x.publish(target_msg([*xd, 0.0]))
    assert harness.spin_until(lambda: ctrl.targets.manual is not None)

    def send_state(msg, expect_sigma: bool):
        before, before_ticks = len(sigmas), len(ticks)
        pub_js.publish(msg)
        if expect_sigma:
            assert harness.spin_until(lambda: len(sigmas) > before and len(ticks) > before_ticks)
            return np.array(sigmas[-1][1].data)
        harness.spin_for(0.2)
        assert len(sigmas) == before
        return None

    s1 = send_state(state_msg(names, q, v, 1_000_000), True)
    params = load('planar_circle')
    ref = SynergyController(ArmModel(params), params).command(q, v, xd)
    np.testing.assert_allclose(s1, ref.sigma, rtol=1e-12, atol=0)
    assert ticks[-1][1].data[0] == pytest.approx(0.001, abs=1e-12)          # stamp_s
    F = len(topics.TICK_FIELDS)
    np.testing.assert_allclose(ticks[-1][1].data[F:F + 2], ref.x_target)
    np.testing.assert_array_equal(ticks[-1][1].data[F + 2:], s1)         # then σ itself

    perm = rng.permutation(arm.n)                  # shuffled order: mapped by name
    s2 = send_state(state_msg([names[i] for i in perm], q[perm], v[perm], 2_000_000), True)
    np.testing.assert_array_equal(s2, s1)
    # a repeated stamp is not answered twice
    send_state(state_msg(names, q, v, 2_000_000), False)
    bad_names = list(names)
    bad_names[3] = 'elbow'
    send_state(state_msg(bad_names, q, v, 3_000_000), False)
    send_state(state_msg(names, q[:-1], v, 4_000_000), False)
    send_state(state_msg(names, q, v[:-1], 5_000_000), False)
    q_nan = q.copy()
    q_nan[5] = math.nan
    send_state(state_msg(names, q_nan, v, 6_000_000), False)
    # bad targets leave the previous target in force
    pub_x.publish(target_msg([math.nan, 0.2, 0.0]))
    pub_x.publish(target_msg([0.3, 0.2, 0.0], frame='world'))
    harness.spin_until(lambda: ctrl.dropped['targets_rejected_frame'] > 0, 2.0)
    s3 = send_state(state_msg(names, q, v, 7_000_000), True)
    np.testing.assert_array_equal(s3, s1)

    vals = ctrl.values()
    assert vals['ticks'] == 3 and vals['states_duplicate'] == 1
    assert vals['states_rejected_names'] == 1
    assert vals['states_rejected_length'] == 2
    assert vals['states_rejected_nonfinite'] == 1
    assert vals['targets_rejected_nonfinite'] == 1
    assert vals['targets_rejected_frame'] == 1
    assert all(np.all(np.isfinite(m.data)) for _, m in sigmas + ticks)


def test_controller_holds_tip_before_first_target(harness):
    ctrl = harness.add(ControllerNode, tick_batch=1)
    ticks = harness.collect(Float64MultiArray, topics.TICK)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    q = np.full(ctrl.arm.n, 0.05)
    pub_js.publish(state_msg(ctrl.arm.joint_names, q, np.zeros(ctrl.arm.n), 0))
    assert harness.spin_until(lambda: ticks)
    used = np.array(ticks[0][1].data[len(topics.TICK_FIELDS):][:ctrl.arm.m])
    np.testing.assert_allclose(used, ctrl.arm.tip(q), atol=1e-12)   # target = x(q_0)
    assert ticks[0][1].data[1] == pytest.approx(0.0, abs=1e-12)       # error_m


def test_controller_batches_tick_rows(harness):
    """tick_batch = 3: states 0..3 give one message of 3 rows (dims tick × field) in state
    order, and the fourth row goes out with the next /diagnostics."""
    ctrl = harness.add(ControllerNode, tick_batch=3, diagnostics_rate_hz=2.0)
    ticks = harness.collect(Float64MultiArray, topics.TICK)
    sigmas = harness.collect(Float64MultiArray, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    q = np.full(ctrl.arm.n, 0.05)
    for k in range(4):
        pub_js.publish(state_msg(ctrl.arm.joint_names, q, np.zeros(ctrl.arm.n), k * 10**6))
    assert harness.spin_until(lambda: len(sigmas) == 4 and len(ticks) == 2, 5.0)
    w = len(topics.TICK_FIELDS) + 2 * ctrl.arm.m           # fields, target used, σ (k = m)
    first, rest = ticks[0][1], ticks[1][1]
    assert [(d.label, d.size, d.stride) for d in first.layout.dim] == \
        [('tick', 3, 3 * w), ('field', w, w)]
    rows = np.array(first.data).reshape(3, w)
    np.testing.assert_allclose(rows[:, 0], [0.0, 0.001, 0.002], atol=1e-15)   # stamp_s
    assert rest.layout.dim[0].size == 1 and rest.data[0] == pytest.approx(0.003, abs=1e-15)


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
    pub = harness.publisher(Float64MultiArray, topics.SIGMA)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: states)
    return sim, states, pub


def test_simulator_drops_bad_sigma(harness):
    sim, states, pub = lockstep_sim(harness, command_timeout_s=0.0)
    pub.publish(sigma_msg([1.0, 2.0, 3.0]))               # k = 2 expected
    pub.publish(sigma_msg([math.nan, 0.0]))
    pub.publish(sigma_msg([0.0, math.inf]))
    harness.spin_until(lambda: sim.dropped['sigma_dropped_nonfinite'] >= 2, 2.0)
    assert len(states) == 1                                  # nothing applied: no new state
    pub.publish(sigma_msg([0.01, -0.02]))
    assert harness.spin_until(lambda: len(states) == 2)
    vals = sim.values()
    assert vals['sigma_dropped_wrong_length'] == 1 and vals['sigma_dropped_nonfinite'] == 2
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
    pub = harness.publisher(Float64MultiArray, topics.SIGMA)
    harness.wait_matched(pub)
    assert harness.spin_until(lambda: states)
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
    vals = sim.values()                      # σ without a stamp label: applied, unpaired
    assert vals['sigma_unpaired'] == 10 and vals['states_answered_in_time'] == 0


def test_real_time_sigma_pairs_by_stamp_and_integrates_its_own_period(harness):
    """A probe answers every state at once with a σ labelled with the state's stamp and
    encoding its k; the effort of state k+1 (τ held over period k) must come from σ_k
    whenever σ_k was in time, and never from a σ of a later state."""
    sim = harness.add(SimulatorNode, marker_rate_hz=0.0, wait_for_subscribers=1,
                      max_steps=300)
    pub = harness.publisher(Float64MultiArray, topics.SIGMA)
    states = []

    def answer(msg):
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        k = round(ns / 1e6)
        out = sigma_msg([1e-6 * k, -1e-6 * k])
        out.layout.dim = [MultiArrayDimension(label=topics.sigma_label(ns), size=2, stride=2)]
        pub.publish(out)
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


def test_trajectory_timer_stamps_and_values(harness):
    traj = harness.add(TrajectoryNode, rate_hz=50.0, sync_to_state=False)
    xs = harness.collect(PointStamped, topics.TARGET)
    vs = harness.collect(Vector3Stamped, topics.TARGET_VELOCITY)
    assert harness.spin_until(lambda: len(xs) >= 5 and len(vs) >= 5)
    ref = Trajectory(2, load('planar_circle'))
    v_by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m.vector for _, m in vs}
    for _, m in xs[:5]:
        ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        xd, vd, _ = ref.sample((ns - traj.t0_ns) * 1e-9)
        assert (m.point.x, m.point.y) == pytest.approx(tuple(xd), abs=1e-12)
        vel = v_by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)]
        assert (vel.x, vel.y) == pytest.approx(tuple(vd), abs=1e-12)
        assert m.header.frame_id == 'base'


def test_configuration_error_exits_2(ros_domain):
    assert simulator_main(['simulator', '--ros-args', '-p', 'sim.step_s:=1.0']) == 2
    assert simulator_main(['simulator', '--ros-args', '-p', 'sim.stepp_s:=0.001']) == 2


def test_controller_interpolates_and_extrapolates_target_samples(harness):
    """A state between two target samples gets the quintic Hermite target of both
    (target_sync.hermite5); a state 7 ms past the latest sample gets it carried along its
    own feed-forward (target_extrapolation_s): the rule of the offline runner."""
    ctrl = harness.add(ControllerNode)
    sigmas = harness.collect(Float64MultiArray, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    pubs = {k: harness.publisher(t, k) for k, t in ((topics.TARGET, PointStamped),
                                                      (topics.TARGET_VELOCITY, Vector3Stamped),
                                                      (topics.TARGET_ACCELERATION, Vector3Stamped))}
    for p in (pub_js, *pubs.values()):
        harness.wait_matched(p)
    samples = {1_000_000_000: (np.array([0.6, 0.5]), np.array([0.2, -0.1]), np.array([-0.3, 0.4])),
               1_010_000_000: (np.array([0.602, 0.499]), np.array([0.197, -0.096]),
                               np.array([-0.31, 0.41]))}
    for t_ns, (xd, vd, ad) in samples.items():
        for key, vec in ((topics.TARGET_VELOCITY, vd), (topics.TARGET_ACCELERATION, ad)):
            msg = Vector3Stamped()
            msg.header.frame_id = 'base'
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t_ns, 1_000_000_000)
            msg.vector.x, msg.vector.y = (float(c) for c in vec)
            pubs[key].publish(msg)
        pubs[topics.TARGET].publish(target_msg([*xd, 0.0], t_ns=t_ns))
    assert harness.spin_until(lambda: all(
        ctrl.targets.complete(ctrl.targets.samples.get(s, {})) for s in samples))
    q, v = np.full(ctrl.arm.n, 0.05), np.zeros(ctrl.arm.n)
    params = load('planar_circle')
    law = SynergyController(ArmModel(params), params)
    (t0, s0), (t1, s1) = samples.items()
    for t_state, expected in (
            (1_004_000_000, hermite5(1.004, t0 * 1e-9, *s0, t1 * 1e-9, *s1)),
            (1_017_000_000, extrapolate(*s1, 0.007))):
        before = len(sigmas)
        pub_js.publish(state_msg(ctrl.arm.joint_names, q, v, t_state))
        assert harness.spin_until(lambda: len(sigmas) > before)
        ref = law.command(q, v, *expected)
        np.testing.assert_allclose(sigmas[-1][1].data, ref.sigma, rtol=1e-12, atol=1e-15)
    assert ctrl.count['targets_interpolated'] == 1 and ctrl.count['targets_extrapolated'] == 1


def test_controller_drops_undecodable_state_bytes(harness):
    ctrl = harness.add(ControllerNode)
    sigmas = harness.collect(Float64MultiArray, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    pub_js.publish(b'\x00\x01\x00\x00' + b'\x00\x00\x00\x00' * 3 + b'\xff\xff\xff\x7f')
    assert harness.spin_until(lambda: ctrl.dropped['states_rejected_malformed'] == 1)
    q = np.full(ctrl.arm.n, 0.05)
    pub_js.publish(state_msg(ctrl.arm.joint_names, q, 0 * q, 1_000_000))   # still answers
    assert harness.spin_until(lambda: len(sigmas) == 1)
