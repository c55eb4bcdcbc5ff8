"""The plant integrators against a tight-tolerance scipy reference, energy, stability."""
import numpy as np
import pytest

from conftest import arm_params
from soft_arm_control.benchmarks.benchmark import passive, radau_reference
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import Divergence, Plant

T = 0.4          # s of passive motion
Q0 = 0.05        # rad on every joint: a smooth bend released from rest


@pytest.fixture(scope='module')
def planar_reference():
    params = arm_params('planar')
    arm = ArmModel(params)
    q0 = np.full(arm.n, Q0)
    return params, q0, radau_reference(arm, q0, T)


@pytest.mark.parametrize('method,order_lo,order_hi', [('ros2', 1.4, 2.6), ('euler', 0.8, 1.3)])
def test_convergence_order_against_radau(planar_reference, method, order_lo, order_hi):
    params, q0, (q_ref, _) = planar_reference
    params = {**params, 'sim.integrator': method}
    errs = [np.abs(passive(params, h, q0, T)[0] - q_ref).max() for h in (2e-3, 1e-3, 5e-4)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > order_lo) and np.all(orders < order_hi), (errs, orders)
    if method == 'ros2':
        assert errs[1] < 1e-4          # rad, at the 1 ms step the nodes use


@pytest.mark.parametrize('kind', ['planar', 'spatial'])
def test_undamped_energy_never_grows_and_drift_shrinks_with_step(kind):
    params = arm_params(kind, **{'arm.damping': [0.0], 'arm.gravity': [0.0, 0.0, 0.0]})
    drifts = []
    for h in (1e-3, 5e-4):
        arm = ArmModel(params)
        p = Plant(arm, {**params, 'sim.step_s': h})
        p.reset(np.full(arm.n, Q0))
        E0 = sum(arm.energy(p.q, p.v))
        Es = []
        for _ in range(int(round(1.0 / h))):
            p.step(np.zeros(arm.n))
            Es.append(sum(arm.energy(p.q, p.v)))
        assert max(Es) <= E0 * (1 + 1e-6)              # L-stable: dissipates, never creates
        drifts.append((E0 - Es[-1]) / E0)
    assert drifts[1] < drifts[0]
    assert drifts[0] < (0.01 if kind == 'planar' else 0.08)


@pytest.mark.parametrize('kind', ['planar', 'spatial'])
def test_stable_at_1ms_under_gravity_and_damping(kind):
    """The stiff spatial arm (eig B⁻¹D ≈ 3.8e5 1/s) settles to its static sag at 1 ms (slowest mode decays at ≈ 0.5 1/s)."""
    params = arm_params(kind)
    arm = ArmModel(params)
    p = Plant(arm, params)
    p.advance(np.zeros(arm.n), 20.0)
    # towards the static equilibrium K q = -G(q) (|G| ≈ 3.3 N·m at the base, spatial)
    assert np.abs(arm.K @ p.q + arm.gravity(p.q)).max() < 0.05
    assert np.abs(p.v).max() < 0.05
    if kind == 'spatial':
        assert arm.tip(p.q)[2] < -0.8          # K = 5 N·m/rad cannot hold the arm up


def test_explicit_rate_would_need_tiny_steps():
    """The stiffness the README quotes: max eig(B⁻¹D) at rest ≈ 3.8e5 (spatial), 1.9e3 (planar)."""
    for kind, expected in (('spatial', 3.76e5), ('planar', 1.88e3)):
        arm = ArmModel(arm_params(kind))
        B = arm.mass_matrix(np.zeros(arm.n))
        lam = np.linalg.eigvals(np.linalg.solve(B, arm.D)).real.max()
        assert lam == pytest.approx(expected, rel=0.02)


def test_divergence_is_detected_not_propagated():
    params = arm_params('planar', **{'sim.max_abs_v': 5.0})
    arm = ArmModel(params)
    p = Plant(arm, params)
    with pytest.raises(Divergence, match='diverged'):
        p.advance(np.full(arm.n, 50.0), 1.0)
    with pytest.raises(Divergence):
        p.step(np.full(arm.n, np.nan))
