"""The plant engines (sim.engine): MuJoCo is the PRB arm to integration error, the rod of
one element per link is the chain that carries its mass at the nodes, both dissipate
what their damping says, and a bad engine is one line and exit 2."""
import numpy as np
import pytest

from conftest import arm_params
from soft_arm_control.benchmarks.benchmark import radau_reference
from soft_arm_control.studies.experiment import main as experiment_main
from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.plant.engines import make_plant
from soft_arm_sim.plant.integrator import Plant

Q0 = 0.05        # rad on every joint: a smooth bend released from rest


def released(params: dict, q0: np.ndarray, T: float, every: int = 1):
    """The plant of ``params`` released from rest at q0: (q, tip) every ``every`` steps."""
    plant = make_plant(ArmModel(params), params)
    plant.reset(q0)
    zero, out = np.zeros(plant.arm.n), []
    for k in range(int(round(T / plant.h))):
        plant.step(zero)
        if (k + 1) % every == 0:
            out.append((plant.q.copy(), plant.tip()))
    return plant, out


def test_mujoco_rk4_is_the_prb_arm_to_integration_error():
    """Planar arm, τ = 0 from a bend: MuJoCo (RK4, 0.1 ms) against scipy's Radau at
    rtol 1e-10 on eq. (1) from Pinocchio. RK4's global error at ω h ≈ 0.03 (the fastest
    joint mode, ≈ 300 rad/s) is ~1e-9 rad; a different model (inertia, stiffness, axes)
    would be off by 1e-3 rad or more. 1e-7 rad leaves room for Radau's own tolerance."""
    params = arm_params('planar', **{'sim.engine': 'mujoco', 'sim.mujoco_integrator': 'RK4'})
    arm = ArmModel(params)
    q0 = np.full(arm.n, Q0)
    q_ref, _ = radau_reference(arm, q0, 0.3)
    plant, out = released(params, q0, 0.3)
    assert np.abs(plant.q - q_ref).max() < 1e-7
    assert np.abs(plant.q - q0).max() > 1e-2                 # it has moved


def test_mujoco_spatial_arm_with_gravity_matches_prb():
    """Spatial arm under gravity (K = 5, D = 1): MuJoCo's implicitfast (first order,
    damping implicit) at 10 µs against the PRB integrator (ROS2, second order) at 0.1 ms:
    the tip agrees to the first-order error, ≈ 1.5 mm·s⁻¹ × h/0.1 ms × 0.1 s ≈ 15 µm, while
    it sags by centimetres under gravity."""
    base = arm_params('spatial')
    arm = ArmModel(base)
    q0 = np.tile([Q0, -Q0], arm.n // 2)
    _, mj = released({**base, 'sim.engine': 'mujoco', 'sim.mujoco_step_s': 1e-5}, q0, 0.1, 10)
    _, prb = released({**base, 'sim.step_s': 1e-4}, q0, 0.1, 100)
    assert len(mj) == len(prb) == 10                     # every 10 ms
    gap = max(np.linalg.norm(a[1] - b[1]) for a, b in zip(mj, prb))
    assert gap < 2e-5
    assert np.linalg.norm(prb[-1][1] - arm.tip(q0)) > 0.01


def test_rod_of_one_element_per_link_is_the_lumped_chain():
    """τ = 0 from a bend, 0.6 s. The rod (one element per link) carries half a link's
    mass on each node: the MuJoCo chain with m l²/4 about each link's centre is its PRB
    twin; the rod adds its section's rotary inertia (m r²/4 = 4 % of m l²/4: a 2 % shift
    of each mode's frequency, a phase drift of ~1 % of the motion in 0.6 s) and a small
    shear and stretch compliance. Against the uniform-link PRB the rod is a different arm,
    by the mass distribution: several times further off."""
    base = arm_params('planar')
    q0 = np.full(20, Q0)
    rod, r = released({**base, 'sim.engine': 'elastica'}, q0, 0.6, 10)
    _, lumped = released({**base, 'sim.engine': 'mujoco', 'sim.mujoco_integrator': 'RK4',
                          'sim.mujoco_link_inertia': 'lumped'}, q0, 0.6, 10)
    _, prb = released(base, q0, 0.6, 10)
    travel = max(np.linalg.norm(t - ArmModel(base).tip(q0)) for _, t in r)
    to_lumped = max(np.linalg.norm(a[1] - b[1]) for a, b in zip(r, lumped))
    to_prb = max(np.linalg.norm(a[1] - b[1]) for a, b in zip(r, prb))
    assert travel > 0.02                                   # m: the arm has swung
    assert to_lumped < 0.01 * travel
    assert to_lumped < 0.5 * to_prb                        # the mass model is what differs
    assert to_prb < 0.02 * travel                          # and it is still the arm
    q, tip = r[-1]
    np.testing.assert_allclose(tip, rod.arm.tip(q), atol=1e-4)   # chords ≈ links (stiff)


@pytest.mark.parametrize('engine', ['mujoco', 'elastica'])
def test_free_response_dissipates(engine):
    """No input: the energy (kinetic + elastic; gravity off) never grows between 10-ms
    samples by more than the integrator's ripple and has lost a good part after 1 s."""
    params = arm_params('planar', **{'sim.engine': engine})
    plant = make_plant(ArmModel(params), params)
    plant.reset(np.full(20, Q0))
    if engine == 'elastica':
        energy = plant.energy
    else:
        energy = lambda: sum(plant.arm.energy(plant.q, plant.v))   # noqa: E731
    E = [energy()]
    for _ in range(100):
        plant.advance(np.zeros(20), 0.01)
        E.append(energy())
    E = np.array(E)
    assert np.all(np.diff(E) < 1e-4 * E[0])
    assert E[-1] < 0.97 * E[0]


def test_bad_engine_values_fail_with_one_line_and_exit_2(capsys):
    assert experiment_main(['planar_circle', '--out', '/nonexistent/x', '--plant-set',
                            'sim.engine=ode']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'sim.engine' in err[0] and 'prb, mujoco, elastica' in err[0]
    for bad, key in (({'sim.engine': 'elastica', 'arm.type': 'spatial'}, 'sim.engine'),
                     ({'sim.engine': 'mujoco', 'sim.mujoco_step_s': 3e-4}, 'sim.mujoco_step_s'),
                     ({'sim.engine': 'elastica', 'sim.rod_elements_per_link': 0},
                      'sim.rod_elements_per_link')):
        with pytest.raises(ConfigError, match=key.replace('.', r'\.')):
            params = {**arm_params('planar'), **bad}
            make_plant(ArmModel(params), params)


def test_prb_engine_is_the_plant_of_before():
    params = arm_params('planar')
    assert type(make_plant(ArmModel(params), {**params, 'sim.engine': 'prb'})) is Plant


def test_held_sigma_gain_of_the_finer_rod_is_beyond_the_one_period_margin():
    """The spill-over measure (docs/plants.md): the 1-ms tip-velocity answer to a held σ
    is the PRB's for MuJoCo (within 10 %: one 1-ms step of the PRB integrator against
    MuJoCo's 0.1-ms ones), inside a factor 2 for the one-element rod and far beyond it in
    one σ direction for five elements per link (the span's end elements bend first);
    after 100 ms all three are within 30 % of the PRB."""
    from soft_arm_control.studies.held_gain import gain_ratio
    from soft_arm_sim.config.experiments import load_experiment
    ratios = {}
    for name, plant in (('mujoco', {'sim.engine': 'mujoco'}),
                        ('rod1', {'sim.engine': 'elastica'}),
                        ('rod5', {'sim.engine': 'elastica', 'sim.rod_elements_per_link': 5})):
        params = load_experiment('planar_circle', None, plant)
        ratios[name] = [gain_ratio(params, T)[1] for T in (1e-3, 0.1)]
    assert np.all(np.abs(ratios['mujoco'][0] - 1.0) < 0.1)
    assert np.all((ratios['rod1'][0] > 0.5) & (ratios['rod1'][0] < 2.0))
    assert ratios['rod5'][0].max() > 5.0
    assert all(np.all(np.abs(r[1] - 1.0) < 0.3) for r in ratios.values())


@pytest.mark.parametrize('engine', ['mujoco', 'elastica'])
def test_model_changed_rebuilds_the_engine_and_keeps_the_state(engine):
    """``arm.set_dynamics`` then ``model_changed()``: the state carries over, and with K
    doubled the same held τ leaves the bent arm less bent 20 ms later than without the
    change (the engine re-read K; the extra restoring torque K q ≈ 2e-3 N·m per joint)."""
    params = arm_params('planar', **{'sim.engine': engine})
    tau = np.full(20, 2e-3)
    plants = [make_plant(ArmModel(params), params) for _ in range(2)]
    for plant in plants:
        plant.advance(tau, 0.3)
    changed = plants[1]
    q, v = changed.q.copy(), changed.v.copy()
    changed.arm.set_dynamics(stiffness=np.full(20, 0.1))
    changed.model_changed()
    np.testing.assert_allclose(changed.q, q, atol=1e-12)
    np.testing.assert_allclose(changed.v, v, atol=1e-12)
    for plant in plants:
        plant.advance(tau, 0.02)
    bend = [float(np.sum(p.q)) for p in plants]
    assert bend[1] < bend[0] - 1e-4 * abs(bend[0])
