"""The estimator's innovation statistics (soft_arm_control.core.innovation): a consistent
model leaves the process noise alone and holds the identification's estimates; a model
error raises the NIS, the process noise and opens the gate; the estimator follows the
controller's model after it changes (model_changed)."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.config.params import resolve
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.plant.sensing import Sensors

from soft_arm_control.core.estimation import couple
from soft_arm_control.core.estimator import StateEstimator
from soft_arm_control.core.innovation import INNOVATION_PARAMS, InnovationMonitor

NOISY = {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2, 'sensing.seed': 3}


@pytest.fixture(scope='module')
def params():
    return load_experiment('planar_circle')


def monitor(**over):
    return InnovationMonitor(resolve(INNOVATION_PARAMS, over), 1e-3)


def test_chi_square_innovations_are_consistent_and_inflated_ones_not(rng):
    """χ²(40) samples (a right filter): ρ ≈ 1, Q's factor stays exactly 1, consistent.
    The same samples ×4: inconsistent within the window, the factor rises towards what
    makes them consistent and stops at estimator.adaptive_q."""
    m = monitor(**{'estimator.adaptive_q': 1e4})
    for _ in range(2000):
        m.add(float(np.sum(rng.standard_normal(40) ** 2)), 40)
    assert abs(m.ratio - 1.0) < 0.05 and m.scale == 1.0 and m.consistent()
    for _ in range(300):
        m.add(4.0 * float(np.sum(rng.standard_normal(40) ** 2)), 40)
    assert m.ratio > 3.0 and not m.consistent() and m.scale > 1.0
    capped = monitor(**{'estimator.adaptive_q': 2.0})
    for _ in range(5000):
        capped.add(400.0, 40)
    assert capped.scale == pytest.approx(2.0) and not capped.consistent()
    fixed = monitor()                                # the default: a fixed Q
    for _ in range(500):
        fixed.add(400.0, 40)
    assert fixed.scale == 1.0 and not fixed.consistent()
    m.reset()
    assert m.ratio == 1.0 and m.scale == 1.0 and m.consistent()


def run_filter(params, plant_params, states=1500):
    """The filter on the nominal model (Q adaptive up to 10⁴ ×) against a plant of
    ``plant_params`` bending from rest under a constant τ, noisy joints. Returns the
    filter and its q̂ errors (rad); no scale filter (it would remove the model error)."""
    plant_arm = ArmModel(plant_params)
    plant, sensors = Plant(plant_arm, plant_params), Sensors(plant_arm.n, NOISY, plant_arm, 1e-3)
    est = StateEstimator(ArmModel(params), {**params, 'estimator.adaptive_q': 1e4,
                                            'estimator.scale_identify': False}, NOISY)
    tau = 0.004 * np.cos(np.linspace(0.0, 3.0, plant_arm.n))
    err = []
    for k in range(states):
        for r in sensors.readings(k, plant.q, plant.v):
            est.add(r)
        q, _ = est.step(k * 1_000_000, np.zeros(est.n) if k == 0 else tau)
        err.append(np.max(np.abs(q - plant.q)))
        plant.step(tau)
    return est, np.array(err)


def test_a_model_error_shows_in_the_innovations_and_opens_the_gate(params):
    """The exact model: consistent (ρ within 10 % of 1), Q unscaled, the identification's
    evidence holds its estimates. The plant's K +20 %: inconsistent within 1.5 s, Q
    scaled up, and the evidence lets estimates through."""
    est, _ = run_filter(params, params)
    assert est.consistent() and est.monitor.scale == 1.0
    assert abs(est.monitor.ratio - 1.0) < 0.1

    class Law:
        enabled = True
        evidence = None
    law = Law()
    couple(est, law)
    assert law.evidence() is False                   # consistent: no evidence of an error
    wrong, _ = run_filter(params, {**params, 'arm.stiffness': [0.06]})
    assert not wrong.consistent() and wrong.monitor.scale > 2.0
    couple(wrong, law)
    assert law.evidence() is True
    couple(None, law)                                # no estimator: nothing changes
    assert law.evidence() is True


def test_the_estimator_follows_the_controllers_model(params):
    """The filter predicts with the arm it was given: after set_dynamics (K +20 %) and
    model_changed its prediction is the plant step of the changed model (to 1e-12)."""
    arm = ArmModel(params)
    est = StateEstimator(arm, params, NOISY)
    tau = 0.004 * np.ones(arm.n)
    est.step(0, None)
    arm.set_dynamics(stiffness=np.full(arm.n, 0.06), link_scale=1.2)
    est.model_changed()
    x = np.r_[np.full(arm.n, 0.01), np.full(arm.n, 0.02)]
    prior = est._predict(x, tau, 1, np.eye(2 * arm.n))
    ref = Plant(ArmModel({**params, 'arm.stiffness': [0.06], 'arm.link_mass': 0.06}), params)
    ref.reset(x[:arm.n], x[arm.n:])
    ref.step(tau)
    np.testing.assert_allclose(prior, np.r_[ref.q, ref.v], rtol=0, atol=1e-12)


def test_the_scale_filter_finds_the_plants_stiffness_and_inertia(params):
    """estimator.scale_identify on a nominal model against a plant with K and link mass
    +20 %, noisy joints, a bend under a slowly varying τ: within 2 s of its data (from
    1 s on) the shared model's K is the plant's to 0.5 % and its link scale 1.2 to 1 %, the
    innovations consistent again; the law's model_changed was called. On the exact plant
    nothing is applied."""
    def run(plant_params):
        plant_arm = ArmModel(plant_params)
        plant = Plant(plant_arm, plant_params)
        sensors = Sensors(plant_arm.n, NOISY, plant_arm, 1e-3)
        arm = ArmModel(params)
        est = StateEstimator(arm, {**params, 'estimator.scale_identify': True}, NOISY)
        calls = []
        est.scales.on_change = lambda: calls.append(1)
        shape = 0.004 * np.cos(np.linspace(0.0, 3.0, arm.n))
        held = np.zeros(arm.n)
        for k in range(3000):
            for r in sensors.readings(k, plant.q, plant.v):
                est.add(r)
            est.step(k * 1_000_000, held)
            held = shape * (1.0 + 0.5 * np.sin(2 * np.pi * k / 700))
            plant.step(held)
        return arm, est, calls

    arm, est, calls = run({**params, 'arm.stiffness': [0.06], 'arm.link_mass': 0.06})
    np.testing.assert_allclose(np.diag(arm.K), 0.06, rtol=5e-3)
    assert est.scales.mu == pytest.approx(1.2, rel=1e-2)
    assert calls and len(calls) == est.scales.applied and est.consistent()
    arm, est, calls = run(params)
    assert est.scales.applied == 0 and not calls and np.all(np.diag(arm.K) == 0.05)
