"""The synergy projector (19)/(20), identity (25) and the closed loop (26)."""
import numpy as np
import pytest

from conftest import arm_params
from soft_arm_control.core.controller import SynergyController, saturate_radius
from soft_arm_control.core.metrics import ideal_error
from soft_arm_control.studies.experiment import run
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.config.params import ConfigError

FAMILIES = ['identity', 'jacobian', 'ramp', 'cosine']


def bent_state(arm, rng):
    return np.full(arm.n, 0.05) + rng.uniform(-0.02, 0.02, arm.n), rng.uniform(-0.3, 0.3, arm.n)


def explicit_terms(arm, q, v):
    """Λ, η, J_B^+ of eqs. (4), (5) the textbook way (explicit inverses: test only)."""
    B = arm.mass_matrix(q)
    J = arm.jacobian(q)
    Binv = np.linalg.inv(B)
    Lam = np.linalg.inv(J @ Binv @ J.T)
    JBp = Binv @ J.T @ Lam                                         # (5)
    C = arm.coriolis_matrix(q, v)
    eta = Lam @ (J @ Binv @ C @ v - arm.jdot_qdot(q, v))
    return B, Binv, J, Lam, JBp, eta


@pytest.fixture(params=FAMILIES)
def controller(request, arm):
    """The paper's continuous law (no hold)."""
    return SynergyController(arm, {'synergy.family': request.param,
                                   'synergy.q_bar': [np.pi / 40, -np.pi / 360],
                                   'singularity.ratio': 0.0, 'sampling.hold_s': 0.0})


def test_identity_25_and_dynamic_consistency(controller, rng):
    arm = controller.arm
    q, v = bent_state(arm, rng)
    B, Binv, J, Lam, JBp, _ = explicit_terms(arm, q, v)
    S = controller.synergy.matrix(J)
    P = controller.projector(q)                                    # (19)
    assert np.allclose(JBp.T @ S @ P @ J.T, np.eye(arm.m), atol=1e-10)         # (25)
    f = rng.normal(size=arm.m)
    tau_r = (S @ P - np.eye(arm.n)) @ J.T @ f                       # (10)
    assert np.abs(J @ Binv @ tau_r).max() < 1e-10 * np.abs(J.T @ f).max()     # (15)
    tau = J.T @ f + tau_r                                           # (9)
    sigma, *_ = np.linalg.lstsq(S, tau, rcond=None)
    assert np.abs(S @ sigma - tau).max() < 1e-10 * np.abs(tau).max()          # (11): τ ∈ span S


def test_cheap_algebra_equals_the_law_22_28(controller, rng):
    """σ of the controller = P_{S,B} Jᵀ f with f from (22)/(28) built from Λ, η, J_B^+."""
    arm = controller.arm
    q, v = bent_state(arm, rng)
    xd, vd, ad = arm.tip(q) - 0.05, rng.normal(size=arm.m) * 0.1, rng.normal(size=arm.m) * 0.1
    cmd = controller.command(q, v, xd, vd, ad)
    assert not cmd.clamped and cmd.finite
    B, Binv, J, Lam, JBp, eta = explicit_terms(arm, q, v)
    x, xdot = arm.tip(q), J @ v
    a_des = ad + controller.Kd @ (vd - xdot) + controller.Kp @ (xd - x)
    f = Lam @ a_des + eta + JBp.T @ (arm.K @ q + arm.D @ v + arm.gravity(q))   # (22), (28)
    sigma = controller.projector(q) @ J.T @ f                                 # (20)
    assert np.allclose(cmd.sigma, sigma, rtol=1e-9, atol=1e-12 * np.abs(sigma).max())
    assert np.allclose(cmd.tau, controller.synergy.matrix(J) @ sigma, rtol=1e-9,
                       atol=1e-12 * np.abs(cmd.tau).max())


def test_commanded_task_acceleration_is_exact(controller, rng):
    """τ = Sσ makes ẍ = J q̈ + J̇q̇ equal a_des: the instantaneous form of (26)."""
    arm = controller.arm
    q, v = bent_state(arm, rng)
    xd = arm.tip(q) + np.array([-0.05, 0.03, 0.02][:arm.m])
    cmd = controller.command(q, v, xd)
    qdd = arm.forward_dynamics(q, v, cmd.tau)
    xdd = arm.jacobian(q) @ qdd + arm.jdot_qdot(q, v)
    a_des = controller.Kd @ (-arm.jacobian(q) @ v) + controller.Kp @ (xd - arm.tip(q))
    assert np.allclose(xdd, a_des, atol=1e-9 * max(1.0, np.abs(a_des).max()))


@pytest.mark.parametrize('family', FAMILIES)
def test_closed_loop_follows_ideal_26_within_0_1mm(family):
    """Bent start, fixed target at 0.78 m, 1 kHz sampled loop with the held period predicted
    (the one-step implicit compensation it replaced: 0.14 mm)."""
    overrides = {'synergy.family': family, 'sim.initial_q': [0.05], 'trajectory.type': 'point',
                 'trajectory.point': [0.5, 0.6], 'singularity.ratio': 0.0}
    log = run(load_experiment('planar_circle', overrides), 4.0)
    m = log.metrics()
    assert not log.diverged
    assert np.linalg.norm(log.xd[0] - log.x[0]) > 0.3           # a real transient
    assert m['max_deviation_from_ideal_m'] < 1e-4
    plain = run(load_experiment('planar_circle', {**overrides, 'sampling.hold_s': 0.0}), 4.0).metrics()
    assert plain['max_deviation_from_ideal_m'] > 10 * m['max_deviation_from_ideal_m']


@pytest.mark.parametrize('step_s, integrator', [(0.001, 'ros2'), (0.001, 'euler'),
                                                (0.0005, 'ros2')])
def test_spatial_closed_loop_follows_ideal_26(step_s, integrator):
    """The stiff spatial arm (eig B⁻¹D ≈ 3.8·10⁵ 1/s) from a bent pose to a reachable target
    0.78 m away, 1 kHz, σ held over 1 or 2 plant steps: the tip follows (26) to 0.5 mm
    over 4 s (the one-step implicit compensation it replaced: 6 mm in 2 s; none: 0.26 m)."""
    arm = ArmModel(arm_params('spatial'))
    sim = {'sim.step_s': step_s, 'sim.integrator': integrator}
    ctrl = SynergyController(arm, {'synergy.family': 'jacobian', **sim,
                                   'synergy.q_bar': [np.pi / 40, -np.pi / 360],
                                   'singularity.ratio': 0.0, 'gains.kp': [4.0],
                                   'gains.kd': [4.0]})
    assert ctrl.hold_s == 0.001                                   # auto: 1/sim.publish_rate_hz
    plant = Plant(arm, {'sim.initial_q': [0.05], **sim})
    target = np.array([0.6, 0.2, 0.3])
    e = []
    for _ in range(4000):
        cmd = ctrl.command(plant.q, plant.v, target)
        e.append(target - cmd.x)
        plant.advance(cmd.tau, 0.001)
    ideal = ideal_error(np.arange(4000) * 1e-3, e[0], np.zeros(3), ctrl.Kp, ctrl.Kd)
    assert np.linalg.norm(e[0]) > 0.7
    assert np.max(np.linalg.norm(np.array(e) - ideal, axis=1)) < 5e-4
    assert np.linalg.norm(e[-1]) < 3e-3                          # ideal: 2.35 mm at 4 s


def test_hold_is_derived_from_the_control_period_and_checked(arm):
    assert SynergyController(arm, {'sim.publish_rate_hz': 500.0}).hold_s == 0.002
    assert SynergyController(arm, {'sampling.hold_s': 0.0}).held is None   # the paper's law
    for bad in ({'sampling.hold_s': -0.5}, {'sampling.hold_s': 0.0015},
                {'sampling.hold_s': -1.0, 'sim.publish_rate_hz': 300.0}):
        with pytest.raises(ConfigError, match='sampling.hold_s'):
            SynergyController(arm, bad)


def test_held_period_prediction_is_the_plant_step(rng):
    """With Euler (one step, exactly linear in τ) the predicted end-of-hold task velocity
    for σ is the plant's own to rounding; ROS2 after the correction to ~1e-9 of the change."""
    arm = ArmModel(arm_params('spatial'))
    for integrator, rtol in (('euler', 1e-9), ('ros2', 1e-6)):
        ctrl = SynergyController(arm, {'synergy.family': 'jacobian', 'sim.integrator': integrator,
                                       'synergy.q_bar': [np.pi / 40, -np.pi / 360]})
        q, v = bent_state(arm, rng)
        cmd = ctrl.command(q, v, arm.tip(q) + np.array([-0.05, 0.03, 0.02]))
        plant = Plant(arm, {'sim.integrator': integrator})
        plant.reset(q, v)
        plant.step(cmd.tau)
        t = arm.task_terms(q, v, factorise=False)
        c = ctrl.held.factor(arm.data.M)
        S = ctrl.synergy.matrix(t.J)
        G = ctrl.held.system(c, arm.data.M, t.J, q, v, t.xdot, t.nle, S)
        da = ctrl.held.correction(arm.data.M, t.J, cmd.tau, t.nle, cmd.sigma)
        pred = t.xdot + ctrl.hold_s * (G[:, 0] + G[:, 1:] @ cmd.sigma + (0 if da is None else da))
        true = t.J @ plant.v
        assert np.abs(pred - true).max() < rtol * np.abs(true - t.xdot).max()


def test_straight_singular_pose_gives_bounded_sigma(arm):
    ctrl = SynergyController(arm, {'synergy.family': 'jacobian'})
    q = np.zeros(arm.n)
    cmd = ctrl.command(q, np.zeros(arm.n), np.array([0.75, 0.4, 0.1][:arm.m]))
    assert cmd.finite and cmd.damping > 0 and np.all(np.isfinite(cmd.sigma))
    assert np.abs(cmd.sigma).max() < 1e3
    undamped = SynergyController(arm, {'synergy.family': 'jacobian', 'singularity.damping': 0.0})
    assert undamped.command(q, np.zeros(arm.n), np.array([0.75, 0.4, 0.1][:arm.m])).cond > 1e6


def test_sigma_limit_and_nonfinite_state(arm):
    ctrl = SynergyController(arm, {'limits.sigma_max': 1e-3})
    q = np.full(arm.n, 0.05)
    cmd = ctrl.command(q, np.zeros(arm.n), arm.tip(q) + 0.2)
    assert cmd.saturated and np.abs(cmd.sigma).max() <= 1e-3
    bad = ctrl.command(np.full(arm.n, np.nan), np.zeros(arm.n), arm.tip(q))
    assert not bad.finite and np.all(bad.sigma == 0)


def test_reach_saturation_is_c2_and_flags(rng):
    R, w = 0.995, 0.02
    for _ in range(5):
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        x, v, a = 1.01 * u, rng.normal(size=2), rng.normal(size=2)
        xc, vc, ac, flagged = saturate_radius(x, v, a, R, w)
        assert flagged and np.linalg.norm(xc) < R
        eps = 1e-6                                  # chain rule vs finite differences
        xp = saturate_radius(x + eps * v + 0.5 * eps ** 2 * a, v + eps * a, a, R, w)
        xm = saturate_radius(x - eps * v + 0.5 * eps ** 2 * a, v - eps * a, a, R, w)
        assert np.allclose((xp[0] - xm[0]) / (2 * eps), vc, atol=1e-6)
        assert np.allclose((xp[1] - xm[1]) / (2 * eps), ac, atol=1e-5)
    x = np.array([0.5, 0.3])
    assert saturate_radius(x, x, x, R, w)[3] is False


def test_targets_near_the_base_are_pushed_out_and_flagged():
    from soft_arm_sim.config.experiments import load_experiment
    from soft_arm_sim.arm.arm_model import ArmModel
    params = load_experiment('planar_circle')
    ctrl = SynergyController(ArmModel(params), params)
    for xd in (np.zeros(2), np.array([0.01, -0.02])):
        xc, vc, ac, flagged = ctrl.clamp(xd, np.ones(2), np.ones(2))
        assert flagged and np.isclose(np.linalg.norm(xc), 0.1) and not vc.any() and not ac.any()
    xd = np.array([0.3, 0.4])
    assert ctrl.clamp(xd, np.ones(2), np.ones(2))[3] is False
