"""The controller and trajectory nodes on real DDS: input validation, targets, ticks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, Vector3Stamped
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from soft_arm_control.core.controller import SynergyController
from soft_arm_control.ros.controller_node import ControllerNode
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_control.core.targets import Trajectory
from soft_arm_control.ros.trajectory_node import TrajectoryNode
from soft_arm_sim.io import topics
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_control.core.target_sync import extrapolate, hermite5

from ros_harness import state_msg, target_msg


def test_controller_rejects_bad_input_and_maps_joint_names(harness):
    ctrl = harness.add(ControllerNode, tick_batch=1)
    sigmas = harness.collect(JointState, topics.SIGMA)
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
    assert harness.spin_until(lambda: ctrl.loop.targets.manual is not None)

    def send_state(msg, expect_sigma: bool):
        before, before_ticks = len(sigmas), len(ticks)
        pub_js.publish(msg)
        if expect_sigma:
            assert harness.spin_until(lambda: len(sigmas) > before and len(ticks) > before_ticks)
            return np.array(sigmas[-1][1].effort)
        harness.spin_for(0.2)
        assert len(sigmas) == before
        return None

    s1 = send_state(state_msg(names, q, v, 1_000_000), True)
    params = load_experiment('planar_circle')
    ref = SynergyController(ArmModel(params), params).command(q, v, xd)
    np.testing.assert_allclose(s1, ref.sigma, rtol=1e-12, atol=0)
    out = sigmas[-1][1]                            # the contract: stamped with its state
    stamp = out.header.stamp
    assert (stamp.sec, stamp.nanosec, out.header.frame_id) == (0, 1_000_000, '')
    assert list(out.name) == ['sigma_0', 'sigma_1'] and not out.position and not out.velocity
    assert ticks[-1][1].data[0] == pytest.approx(0.001, abs=1e-12)          # stamp_s
    F = len(topics.TICK_FIELDS)
    np.testing.assert_allclose(ticks[-1][1].data[F:F + 2], ref.x_target)
    np.testing.assert_array_equal(ticks[-1][1].data[F + 2:], s1)         # then σ itself

    perm = rng.permutation(arm.n)                  # shuffled order: mapped by name
    s2 = send_state(state_msg([names[i] for i in perm], q[perm], v[perm], 2_000_000), True)
    np.testing.assert_array_equal(s2, s1)
    # a repeated stamp is not answered twice (real time; lockstep: see below)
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
    assert ctrl.loop.law.history.maxlen == 0      # a node's memory does not grow with the run
    assert vals['states_rejected_names'] == 1
    assert vals['states_rejected_length'] == 2
    assert vals['states_rejected_nonfinite'] == 1
    assert vals['targets_rejected_nonfinite'] == 1
    assert vals['targets_rejected_frame'] == 1
    assert all(np.all(np.isfinite(m.effort)) for _, m in sigmas) and \
        all(np.all(np.isfinite(m.data)) for _, m in ticks)


def test_in_lockstep_a_republished_state_gets_its_sigma_again(harness):
    """A lockstep simulator republishes a state whose σ it did not get (a σ sent before the
    simulator's reader matched the controller's writer is lost: an intermittent start-up
    stall of the stack): the controller sends the same σ again, computed once."""
    ctrl = harness.add(ControllerNode, sync_target=True)
    sigmas = harness.collect(JointState, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    pub_x = harness.publisher(PointStamped, topics.TARGET)
    harness.wait_matched(pub_js)
    harness.wait_matched(pub_x)
    arm = ctrl.arm
    q, v = np.full(arm.n, 0.05), np.zeros(arm.n)
    pub_x.publish(target_msg([0.6, 0.5, 0.0], t_ns=2_000_000))    # settles state 1 ms
    pub_js.publish(state_msg(arm.joint_names, q, v, 1_000_000))
    assert harness.spin_until(lambda: len(sigmas) == 1)
    pub_js.publish(state_msg(arm.joint_names, q, v, 1_000_000))       # republished
    assert harness.spin_until(lambda: len(sigmas) == 2)
    first, again = (m for _, m in sigmas)
    assert again.header.stamp == first.header.stamp and list(again.effort) == list(first.effort)
    assert ctrl.loop.count['ticks'] == 1 and ctrl.dropped['states_duplicate'] == 1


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
    order; after a /diagnostics the rows not sent yet go with the next state's; the last
    ones at stop."""
    ctrl = harness.add(ControllerNode, tick_batch=3, diagnostics_rate_hz=2.0)
    ticks = harness.collect(Float64MultiArray, topics.TICK)
    sigmas = harness.collect(JointState, topics.SIGMA)
    diags = harness.collect(DiagnosticArray, topics.DIAGNOSTICS)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    q = np.full(ctrl.arm.n, 0.05)
    state = lambda k: state_msg(ctrl.arm.joint_names, q, np.zeros(ctrl.arm.n), k * 10**6)  # noqa: E731
    for k in range(4):                 # one at a time: behind, the node answers the newest only
        pub_js.publish(state(k))
        assert harness.spin_until(lambda: len(sigmas) == k + 1, 5.0)
    assert harness.spin_until(lambda: len(ticks) == 1, 5.0)
    w = len(topics.TICK_FIELDS) + 2 * ctrl.arm.m           # fields, target used, σ (k = m)
    first = ticks[0][1]
    assert [(d.label, d.size, d.stride) for d in first.layout.dim] == \
        [('tick', 3, 3 * w), ('field', w, w)]
    rows = np.array(first.data).reshape(3, w)
    np.testing.assert_allclose(rows[:, 0], [0.0, 0.001, 0.002], atol=1e-15)   # stamp_s
    n_diag = len(diags)
    assert harness.spin_until(lambda: len(diags) > n_diag, 5.0)
    pub_js.publish(state(4))
    assert harness.spin_until(lambda: len(sigmas) == 5 and len(ticks) == 2, 5.0)
    rest = ticks[1][1]
    assert rest.layout.dim[0].size == 2
    np.testing.assert_allclose(np.array(rest.data).reshape(2, w)[:, 0], [0.003, 0.004],
                               atol=1e-15)
    pub_js.publish(state(5))
    assert harness.spin_until(lambda: len(sigmas) == 6, 5.0)
    ctrl.on_stop()                                         # the last row at stop
    assert harness.spin_until(lambda: len(ticks) == 3, 5.0)
    assert ticks[2][1].data[0] == pytest.approx(0.005, abs=1e-15)


def test_controller_interpolates_and_extrapolates_target_samples(harness):
    """A state between two target samples gets the quintic Hermite target of both
    (target_sync.hermite5); a state 7 ms past the latest sample gets it carried along its
    own feed-forward (target_extrapolation_s): the rule of the offline runner."""
    ctrl = harness.add(ControllerNode)
    sigmas = harness.collect(JointState, topics.SIGMA)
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
        ctrl.loop.targets.complete(ctrl.loop.targets.samples.get(s, {})) for s in samples))
    q, v = np.full(ctrl.arm.n, 0.05), np.zeros(ctrl.arm.n)
    params = load_experiment('planar_circle')
    law = SynergyController(ArmModel(params), params)
    (t0, s0), (t1, s1) = samples.items()
    for t_state, expected in (
            (1_004_000_000, hermite5(1.004, t0 * 1e-9, *s0, t1 * 1e-9, *s1)),
            (1_017_000_000, extrapolate(*s1, 0.007))):
        before = len(sigmas)
        pub_js.publish(state_msg(ctrl.arm.joint_names, q, v, t_state))
        assert harness.spin_until(lambda: len(sigmas) > before)
        ref = law.command(q, v, *expected)
        np.testing.assert_allclose(sigmas[-1][1].effort, ref.sigma, rtol=1e-12, atol=1e-15)
    assert ctrl.loop.count['targets_interpolated'] == 1 and ctrl.loop.count['targets_extrapolated'] == 1


def test_sigma_bytes_are_the_contract_message():
    """The controller's σ bytes (SigmaEncoder) are sigma_msg serialised: rosbags' bytes
    exactly, and rclpy reads them back as the same message."""
    from rclpy.serialization import deserialize_message
    from soft_arm_control.ros.messages import SigmaEncoder, sigma_msg
    from soft_arm_sim.io import bagio
    enc, sigma = SigmaEncoder(3), np.array([0.5, -1.25, 3e-9])
    for stamp in (0, 1_000_000, 40_622_000_000, 987_654_321):
        raw = enc.encode(sigma, stamp)
        back = deserialize_message(raw, JointState)
        ref = sigma_msg(sigma, stamp)
        assert back == ref and list(back.effort) == sigma.tolist()
        assert back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == stamp
        ts = bagio.typestore().types
        msg = ts[topics.TYPES[topics.SIGMA]](
            header=ts['std_msgs/msg/Header'](stamp=ts['builtin_interfaces/msg/Time'](
                sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id=''),
            name=['sigma_0', 'sigma_1', 'sigma_2'], position=np.zeros(0),
            velocity=np.zeros(0), effort=sigma)
        assert raw == bagio.serialize(msg, topics.TYPES[topics.SIGMA])
    with pytest.raises(ValueError, match='k = 3'):
        enc.encode(np.zeros(2), 0)


def test_controller_drops_undecodable_state_bytes(harness):
    ctrl = harness.add(ControllerNode)
    sigmas = harness.collect(JointState, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    pub_js.publish(b'\x00\x01\x00\x00' + b'\x00\x00\x00\x00' * 3 + b'\xff\xff\xff\x7f')
    assert harness.spin_until(lambda: ctrl.dropped['states_rejected_malformed'] == 1)
    q = np.full(ctrl.arm.n, 0.05)
    pub_js.publish(state_msg(ctrl.arm.joint_names, q, 0 * q, 1_000_000))   # still answers
    assert harness.spin_until(lambda: len(sigmas) == 1)


def test_trajectory_timer_stamps_and_values(harness):
    traj = harness.add(TrajectoryNode, rate_hz=50.0, sync_to_state=False)
    xs = harness.collect(PointStamped, topics.TARGET)
    vs = harness.collect(Vector3Stamped, topics.TARGET_VELOCITY)
    assert harness.spin_until(lambda: len(xs) >= 5 and len(vs) >= 5)
    ref = Trajectory(2, load_experiment('planar_circle'))
    v_by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m.vector for _, m in vs}
    for _, m in xs[:5]:
        ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        xd, vd, _ = ref.sample((ns - traj.t0_ns) * 1e-9)
        assert (m.point.x, m.point.y) == pytest.approx(tuple(xd), abs=1e-12)
        vel = v_by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)]
        assert (vel.x, vel.y) == pytest.approx(tuple(vd), abs=1e-12)
        assert m.header.frame_id == 'base'


def test_controller_logs_the_loops_messages_at_every_severity(harness):
    """The loop reports at info, warning and error through one method (rclpy refuses a
    call site that changes severity: a crash found in a real-time run)."""
    ctrl = harness.add(ControllerNode)
    for severity in ('info', 'warning', 'error', 'info', 'warning'):
        ctrl.say(severity, f'a {severity} message')


def test_a_controller_behind_answers_the_newest_state_and_counts_the_skipped(harness):
    """Real time: states queued faster than the node answers them are not answered as a
    backlog; the newest is, the older ones are counted as states_skipped_behind."""
    ctrl = harness.add(ControllerNode)
    sigmas = harness.collect(JointState, topics.SIGMA)
    pub_js = harness.publisher(JointState, topics.JOINT_STATES)
    harness.wait_matched(pub_js)
    q = np.full(ctrl.arm.n, 0.05)
    ctrl.inputs.stop()                                   # the node busy: states queue up
    for k in range(5):
        pub_js.publish(state_msg(ctrl.arm.joint_names, q, np.zeros(ctrl.arm.n), k * 10**6))
    assert harness.spin_until(lambda: ctrl.inputs.subs and
                              ctrl.inputs.subs[-1].handle is not None, 1.0)
    ctrl.inputs._stop.clear()                            # … and free again
    import threading
    ctrl.inputs.thread = threading.Thread(target=ctrl.inputs._run, daemon=True)
    ctrl.inputs.start()
    assert harness.spin_until(lambda: len(sigmas) >= 1 and
                              len(sigmas) + ctrl.dropped['states_skipped_behind'] == 5, 5.0)
    assert ctrl.dropped['states_skipped_behind'] >= 1
    assert sigmas[-1][1].header.stamp.nanosec == 4_000_000    # the newest was answered
