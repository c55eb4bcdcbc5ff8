"""Physical properties of the arm model, eq. (1)-(2), with tolerances."""
import numpy as np
import pinocchio as pin
import pytest

from conftest import arm_params
from soft_arm_sim.arm.arm_model import ArmModel


def random_state(arm, rng, scale=0.3):
    return rng.uniform(-scale, scale, arm.n), rng.uniform(-1.0, 1.0, arm.n)


def test_rest_pose_is_straight_along_x(arm):
    q = np.zeros(arm.n)
    assert np.allclose(arm.tip(q), [1.0, 0.0, 0.0][:arm.m], atol=1e-12)
    pts = arm.points(q)
    assert pts.shape == (arm.n_links + 1, 3)
    assert np.allclose(np.diff(pts[:, 0]), 0.05) and np.allclose(pts[:, 1:], 0.0)


def test_total_mass_and_thin_rod_inertia(arm):
    masses = [arm.model.inertias[i].mass for i in range(1, arm.model.njoints)]
    assert sum(masses) == pytest.approx(1.0, rel=1e-12)       # N·m_link = 1 kg in all
    # rest pose, planar: B_00 = Σ_i (I_i + m r_i²) about the base, thin rods, COM at mid-link
    if arm.type == 'planar':
        m, l = 0.05, 0.05
        r = (np.arange(20) + 0.5) * l
        expected = np.sum(m * l * l / 12 + m * r * r)
        assert arm.mass_matrix(np.zeros(arm.n))[0, 0] == pytest.approx(expected, rel=1e-12)


def test_mass_matrix_symmetric_positive_definite(arm, rng):
    for _ in range(5):
        q, _ = random_state(arm, rng, 1.0)
        B = arm.mass_matrix(q)
        assert np.allclose(B, B.T, atol=1e-15)
        assert np.linalg.eigvalsh(B).min() > 0


def test_jacobian_matches_finite_differences(arm, rng):
    q, _ = random_state(arm, rng)
    eps = 1e-6
    fd = np.column_stack([(arm.tip(q + eps * e) - arm.tip(q - eps * e)) / (2 * eps)
                          for e in np.eye(arm.n)])
    assert np.allclose(arm.jacobian(q), fd, atol=1e-8)


def test_jdot_qdot_matches_finite_differences(arm, rng):
    q, v = random_state(arm, rng)
    eps = 1e-6
    Jdot = (arm.jacobian(q + eps * v) - arm.jacobian(q - eps * v)) / (2 * eps)
    assert np.allclose(arm.jdot_qdot(q, v), Jdot @ v, atol=1e-7)
    t = arm.task_terms(q, v)
    assert np.allclose(t.Jdot_qdot, Jdot @ v, atol=1e-7)
    assert np.allclose(t.xdot, arm.jacobian(q) @ v, atol=1e-12)
    assert np.allclose(t.x, arm.tip(q), atol=1e-14)


def test_bdot_minus_2c_is_skew_symmetric(arm, rng):
    q, v = random_state(arm, rng)
    eps = 1e-6
    Bdot = (arm.mass_matrix(q + eps * v) - arm.mass_matrix(q - eps * v)) / (2 * eps)
    N = Bdot - 2 * arm.coriolis_matrix(q, v)
    assert np.abs(N + N.T).max() < 1e-7 * max(1.0, np.abs(Bdot).max())
    # C(q, q̇) q̇ + G = nonLinearEffects
    assert np.allclose(arm.coriolis_matrix(q, v) @ v + arm.gravity(q), arm.nle(q, v), atol=1e-12)


def test_gravity_is_gradient_of_potential():
    arm = ArmModel(arm_params('spatial'))
    q = np.random.default_rng(1).uniform(-0.4, 0.4, arm.n)
    eps = 1e-6

    def U(q):
        return pin.computePotentialEnergy(arm.model, arm.data, q)
    grad = np.array([(U(q + eps * e) - U(q - eps * e)) / (2 * eps) for e in np.eye(arm.n)])
    assert np.allclose(arm.gravity(q), grad, atol=1e-7)
    # gravity pulls the horizontal straight arm down: every pitch joint feels a torque
    assert np.abs(arm.gravity(np.zeros(arm.n))).max() > 1.0


def test_solve_b_uses_the_factorisation_left_by_task_terms(arm, rng):
    q, v = random_state(arm, rng)
    t = arm.task_terms(q, v)
    Y = arm.solve_B(t.J.T)
    assert np.allclose(arm.mass_matrix(q) @ Y, t.J.T, atol=1e-10)


def test_power_balance(arm, rng):
    """dE/dt = q̇ᵀ(τ − D q̇) along the dynamics (energy identity of eq. (1))."""
    q, v = random_state(arm, rng)
    tau = rng.normal(size=arm.n) * 0.1
    a = arm.forward_dynamics(q, v, tau)
    eps = 1e-6
    E = lambda q, v: sum(arm.energy(q, v))                                 # noqa: E731
    dE = (E(q + eps * v, v + eps * a) - E(q - eps * v, v - eps * a)) / (2 * eps)
    assert dE == pytest.approx(v @ (tau - arm.D @ v), rel=1e-6, abs=1e-9)


def test_urdf_round_trip_gives_the_same_model(arm):
    rebuilt = pin.buildModelFromXML(arm.urdf)
    q = np.linspace(-0.3, 0.3, arm.n)
    d = rebuilt.createData()
    assert np.allclose(pin.crba(rebuilt, d, q), pin.crba(arm.model, arm.data, q))
    assert '<robot' in arm.urdf and arm.urdf.count('<joint') >= arm.n


def test_joint_order_is_configurable():
    pf = ArmModel(arm_params('spatial', **{'arm.joint_order': 'pitch_first'}))
    yf = ArmModel(arm_params('spatial', **{'arm.joint_order': 'yaw_first'}))
    assert pf.joint_names[:2] == ['joint_0_pitch', 'joint_0_yaw']
    assert yf.joint_names[:2] == ['joint_0_yaw', 'joint_0_pitch']
    q = np.zeros(40)
    q[0] = 0.3                                      # first joint: pitch (x-z) vs yaw (x-y)
    assert abs(pf.tip(q)[2]) > 0.2 and abs(pf.tip(q)[1]) < 1e-12
    assert abs(yf.tip(q)[1]) > 0.2 and abs(yf.tip(q)[2]) < 1e-12
