"""The held-period prediction with fine sub-steps (``sampling.substeps``) follows the
continuous plant; the horizon (``sampling.horizon_s``) is checked."""
import numpy as np
import pytest

from conftest import arm_params
from soft_arm_control.core.controller import SynergyController
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.plant.integrator import Plant

Q_BAR = {'synergy.family': 'jacobian', 'synergy.q_bar': [np.pi / 40, -np.pi / 360]}


def predicted_and_true(arm, substeps, q, v, sigma, fine_s=2e-6):
    """(predicted, fine) end-of-hold task velocity J q̇⁺ for σ held over the 1-ms hold:
    the controller's prediction (frozen system and its correction at σ) and the plant
    integrated at ``fine_s`` (ROS2 at 2 µs: converged to ~1e-10 m/s here)."""
    ctrl = SynergyController(arm, {**Q_BAR, 'sampling.substeps': substeps})
    t = arm.task_terms(q, v, factorise=False)
    S = ctrl.synergy.matrix(t.J)
    held, M = ctrl.held, arm.data.M
    G = held.system(held.factor(M), M, t.J, q, v, t.xdot, t.nle, S)
    da = held.correction(M, t.J, S @ sigma, t.nle, sigma)
    pred = t.xdot + 1e-3 * (G[:, 0] + G[:, 1:] @ sigma + da)
    plant = Plant(ArmModel(arm.params), {'sim.step_s': fine_s})
    plant.reset(q, v)
    plant.advance(S @ sigma, 1e-3)
    return pred, t.J @ plant.v, t.xdot


def test_fine_prediction_follows_the_continuous_spatial_plant():
    """Spatial arm under gravity (eig B⁻¹D ≈ 3.8·10⁵ s⁻¹), sagging 0.3 s after rest (mean
    task acceleration over the hold ≈ 8.5 m/s²): the plant's own 1-ms ROS2 step map is
    1·10⁻³ of it off the continuous plant (on the spatial circle: 4·10⁻³ m/s², ≈ 2 mm of
    steady error at K_p = 1, docs/plants.md); 20 sub-steps with the midpoint correction
    are within 3·10⁻⁴ of it (measured 1.5·10⁻⁴; the correction's first order) and ≥ 5
    times closer."""
    arm = ArmModel(arm_params('spatial'))
    sigma = np.array([0.4, -0.3, 0.2])
    settle = Plant(ArmModel(arm.params), {})                # a state of slow motion: 0.3 s
    S = SynergyController(arm, Q_BAR).synergy.matrix(arm.jacobian(np.zeros(arm.n)))
    settle.advance(S @ sigma, 0.3)                          # after rest, sagging under gravity
    q, v = settle.q, settle.v
    p1, true, xdot = predicted_and_true(arm, 1, q, v, sigma)
    p20, _, _ = predicted_and_true(arm, 20, q, v, sigma)
    e1, e20 = (np.linalg.norm(p - true) / 1e-3 for p in (p1, p20))
    change = np.linalg.norm(true - xdot) / 1e-3
    assert change > 1.0                                   # the hold does move the tip
    assert e1 > 5e-4 * change                             # the 1-ms step map is not the plant
    assert e20 < 3e-4 * change and e20 < 0.2 * e1


def test_substeps_of_one_is_the_plant_step_map():
    """``sampling.substeps: 1`` (the default) keeps the plant's own step map: the same σ
    as without the key, bit for bit."""
    arm = ArmModel(arm_params('planar'))
    q, v = np.full(arm.n, 0.04), np.full(arm.n, 0.1)
    xd = arm.tip(q) + np.array([0.02, -0.01])
    a = SynergyController(arm, Q_BAR).command(q, v, xd).sigma
    b = SynergyController(arm, {**Q_BAR, 'sampling.substeps': 1}).command(q, v, xd).sigma
    assert np.array_equal(a, b)


def test_horizon_is_checked():
    arm = ArmModel(arm_params('planar'))
    assert SynergyController(arm, {'sampling.horizon_s': 0.01}).held.hold == 0.01
    assert SynergyController(arm, {}).held.hold == 1e-3
    for bad in (0.0005, 1.5):
        with pytest.raises(ConfigError, match='sampling.horizon_s'):
            SynergyController(arm, {'sampling.horizon_s': bad})
