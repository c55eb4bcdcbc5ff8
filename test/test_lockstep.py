"""Lockstep: simulator + controller + trajectory on real DDS reproduce the offline runner
(soft_arm_control.studies.experiment.run) to rounding, with exact and with noisy sensors,
and two runs are identical."""
from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import JointState

from soft_arm_control.ros.controller_node import ControllerNode
from soft_arm_control.studies.experiment import run
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_control.ros.trajectory_node import TrajectoryNode
from soft_arm_sim.arm.arm_model import ArmModel, plant_params
from soft_arm_sim.plant.sensing import Sensors
from soft_arm_sim.io import topics
from soft_arm_control.bringup.description import ESTIMATOR_REMAP, STACK_TARGETS
from soft_arm_control.ros.estimator_node import EstimatorNode
from soft_arm_sim.ros.simulator_node import SimulatorNode

from ros_harness import Harness

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')

N_STATES = 300          # 0.3 s of simulation at 1 kHz


# as soft-arm-launch runs the trajectory: driven by /clock, a target sample every 10 ms
CLOCK = {'sync_topic': topics.CLOCK, **STACK_TARGETS}


def lockstep_run(n_states: int = N_STATES, trajectory: dict | None = None,
                 simulator: dict | None = None, controller: dict | None = None,
                 estimator: dict | None = None, estimates: list | None = None,
                 tips: list | None = None) -> tuple[np.ndarray, ...]:
    """(σ k×2, q k×n of joint_states, stamps s, q k×n of the ground truth — 0×n when
    none came) of a lockstep run of planar_circle, one executor; the trajectory synced to
    joint_states unless ``trajectory`` (its parameters) says otherwise; ``simulator``:
    parameters of the simulator only (its sensors, its engine), ``controller`` of the
    controller; ``estimator``: the estimator node's parameters — it is in the loop
    (simulator → estimator → controller, remapped as soft-arm-launch does); ``estimates``,
    if given, receives joint_states/estimated (the node's, or the controller's when it
    hosts the filter); ``tips``, if given, receives the
    ``tip/ground_truth`` messages."""
    h = Harness()
    try:
        sigmas = h.collect(JointState, topics.SIGMA)
        states = h.collect(JointState, topics.JOINT_STATES)
        truth = h.collect(JointState, topics.GROUND_TRUTH)
        tip_truth = h.collect(PointStamped, topics.TIP_TRUTH)
        got = h.collect(JointState, topics.ESTIMATED) if estimates is not None else None
        if estimator is not None:
            h.add(ControllerNode, remap=dict(ESTIMATOR_REMAP), sync_target=True,
                  **(controller or {}))
            h.add(EstimatorNode, sync=True, wait_for_nodes=['controller'], **estimator)
        else:
            h.add(ControllerNode, sync_target=True, **(controller or {}))
        h.add(TrajectoryNode, **{'sync_topic': topics.JOINT_STATES, **(trajectory or {})})
        on_clock = (trajectory or {}).get('sync_topic') == topics.CLOCK
        sim = h.add(SimulatorNode, lockstep=True, max_steps=n_states,
                    wait_for_subscribers=3 - on_clock,     # probe, controller (, trajectory)
                    wait_for_clock_subscribers=int(on_clock), marker_rate_hz=0.0,
                    command_timeout_s=0.0, **(simulator or {}))
        assert h.spin_until(lambda: sim.exit_code is not None, 60.0 + 0.2 * n_states)
        assert sim.exit_code == 0
        exact = sim.loop.sensors.exact
        assert h.spin_until(lambda: len(sigmas) >= n_states and len(states) >= n_states and
                            (exact or len(truth) >= n_states), 5.0)
        if tips is not None:
            assert h.spin_until(lambda: len(tip_truth) >= n_states, 5.0)
            tips.extend(m for _, m in tip_truth)
        if estimates is not None:
            assert h.spin_until(lambda: len(got) >= n_states, 5.0)
            estimates.extend(m for _, m in got)
        sigma = np.array([m.effort for _, m in sigmas])
        q = np.array([m.position for _, m in states])
        stamps = np.array([topics.stamp_to_s(m.header.stamp.sec, m.header.stamp.nanosec)
                           for _, m in states])
        true_q = np.array([m.position for _, m in truth]) if truth else np.zeros((0, q.shape[1]))
        if not exact:
            np.testing.assert_array_equal([m.header.stamp for _, m in truth],
                                          [m.header.stamp for _, m in states])
        return sigma, q, stamps, true_q
    finally:
        h.close()


@pytest.fixture(scope='module')
def offline():
    return run(load_experiment('planar_circle'), N_STATES * 1e-3)   # x_d at every state


def check_equal(lockstep, offline):
    sigma, q, stamps, true_q = lockstep
    assert true_q.size == 0               # exact sensing: joint_states is the truth, no more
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
    sampled = run({**load_experiment('planar_circle'), **STACK_TARGETS}, N_STATES * 1e-3)
    got = lockstep_run(N_STATES, CLOCK)
    check_equal(got, sampled)
    check_equal(got, offline)
    assert np.max(np.abs(sampled.x - offline.x)) < 1e-9               # m


def test_lockstep_is_deterministic(ros_domain):
    first = lockstep_run(150, CLOCK)
    second = lockstep_run(150, CLOCK)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)


NOISY = {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2, 'sensing.seed': 11}
N_NOISY = 2000          # 2 s


def test_lockstep_with_noisy_sensors_equals_offline_runner(ros_domain):
    """The simulator publishes the measured state on joint_states, the true one on
    joint_states/ground_truth; the noise of state k depends on (seed, k) only, so the
    stack's σ stream is the offline runner's to 1e-9 (2 s, sampled targets as in
    soft-arm-launch; the paper's law on the measured state, no estimator: the
    identification is not made for this noise)."""
    params = load_experiment('planar_circle', {'adaptation.enabled': False,
                                               'estimator.enabled': 'false', **STACK_TARGETS},
                             NOISY)
    offline = run(params, N_NOISY * 1e-3)
    sigma, q, stamps, true_q = lockstep_run(N_NOISY, CLOCK, NOISY, {'adaptation.enabled': False})
    np.testing.assert_allclose(stamps, offline.t, rtol=0, atol=1e-12)
    scale = np.max(np.abs(offline.sigma))
    np.testing.assert_allclose(sigma, offline.sigma, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(true_q, offline.q, rtol=0, atol=1e-9 * np.max(np.abs(offline.q)))
    sensors = Sensors(offline.q.shape[1], plant_params(params))
    measured = np.array([sensors.measure(k, offline.q[k], offline.v[k])[0]
                         for k in range(N_NOISY)])
    np.testing.assert_allclose(q, measured, rtol=0, atol=1e-9)
    assert 0.5e-4 < np.std(q - true_q) < 2e-4                  # joint_states is the noisy one
    exact = run({**params, 'plant': {}}, N_NOISY * 1e-3)
    assert np.max(np.abs(exact.sigma - offline.sigma)) > 1e-6 * scale   # noise reached σ


@pytest.mark.parametrize('engine', ['mujoco', 'elastica'])
def test_lockstep_on_another_engine_equals_offline_runner(ros_domain, offline, engine):
    """``--set simulator:sim.engine=…``: the stack's plant is MuJoCo or the rod, the
    controller's model the PRB's; σ and q equal the offline runner's with
    ``--plant-set sim.engine=…`` to rounding, the rod's own tip (``tip/ground_truth``)
    the offline log's to 1e-9 m; and the engine really changed the plant."""
    params = load_experiment('planar_circle', None, {'sim.engine': engine})
    other = run(params, N_STATES * 1e-3)
    tips: list = []
    got = lockstep_run(N_STATES, simulator={'sim.engine': engine},
                       tips=tips if engine == 'elastica' else None)
    check_equal(got, other)
    assert np.max(np.abs(other.q - offline.q)) > 1e-7        # rad: not the PRB integrator
    if engine == 'elastica':
        x = np.array([[m.point.x, m.point.y] for m in tips[:N_STATES]])
        np.testing.assert_allclose(x, other.x, rtol=0, atol=1e-9)
        assert np.max(np.abs(x - np.array([ArmModel(plant_params(params)).tip(q)
                                           for q in other.q]))) > 1e-9   # the rod's own


def test_elastica_refuses_real_time(ros_domain, capfd):
    from soft_arm_sim.ros.simulator_node import main as simulator_main
    assert simulator_main(['simulator', '--ros-args', '-p', 'sim.engine:=elastica']) == 2
    err = [line for line in capfd.readouterr().err.splitlines() if "sim.engine" in line]
    assert len(err) == 1 and 'lockstep' in err[0]


def check_estimator_in_the_loop(sensing: dict, n_states: int, hosted: bool = False):
    """Lockstep simulator → estimator → controller equals the offline runner (which puts
    the same filter before the law) to 1e-9: σ, the estimate, the truth. ``hosted``: the
    filter in the controller's process (``estimator.host: controller``, soft-arm-launch's
    default: the controller given the sensors' datasheet), not the estimator node."""
    params = load_experiment('planar_circle', {'adaptation.enabled': False, **STACK_TARGETS},
                             sensing)
    offline = run(params, n_states * 1e-3)
    assert offline.estimate is not None                         # the runner used the filter
    estimates: list = []
    controller = {'adaptation.enabled': False, **(sensing if hosted else {})}
    sigma, _, stamps, true_q = lockstep_run(n_states, CLOCK, sensing, controller,
                                            None if hosted else sensing, estimates)
    np.testing.assert_allclose(stamps, offline.t, rtol=0, atol=1e-12)
    scale = np.max(np.abs(offline.sigma))
    assert scale > 0.01
    np.testing.assert_allclose(sigma, offline.sigma, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(true_q, offline.q, rtol=0, atol=1e-9 * np.max(np.abs(offline.q)))
    q_hat = np.array([m.position for m in estimates[:n_states]])
    np.testing.assert_allclose(q_hat, offline.estimate['qe'], rtol=0, atol=1e-9)
    np.testing.assert_allclose([topics.stamp_to_s(m.header.stamp.sec, m.header.stamp.nanosec)
                                for m in estimates[:n_states]], offline.t, rtol=0, atol=1e-12)
    err = np.sqrt(np.mean((q_hat[-100:] - true_q[-100:]) ** 2))
    assert err < 1e-4                                           # rad: it estimates the arm
    return q_hat, true_q


def test_lockstep_with_the_estimator_node_equals_offline_runner(ros_domain):
    """Noisy joints (1e-4 rad, 1e-2 rad/s): the estimator node's joint_states/estimated
    and the σ they give equal the offline runner's."""
    check_estimator_in_the_loop(NOISY, 500)


def test_lockstep_with_the_estimator_in_the_controller_equals_offline_runner(ros_domain):
    """The same noisy joints, the filter hosted by the controller (what soft-arm-launch
    starts): its joint_states/estimated and σ equal the offline runner's."""
    check_estimator_in_the_loop(NOISY, 500, hosted=True)


def test_lockstep_with_sparse_sensors_equals_offline_runner(ros_domain):
    """Tip tracker (200 Hz, 5 ms latency: every tip sample comes after its state and is
    applied by its stamp) and four IMUs, no joint angles: the same."""
    check_estimator_in_the_loop({'sensing.suite': 'tip_imu', 'sensing.tip_latency': 5,
                                 'sensing.seed': 3}, 400)
