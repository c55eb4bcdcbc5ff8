"""The controller's core loop without DDS: one route for every state, the tip limits, and
the safety supervisor (soft_arm_control.core.control_loop, limits, supervisor)."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.plant.sim_loop import SimLoop
from soft_arm_sim.arm.synergies import Synergy

from soft_arm_control.core.control_loop import ControllerLoop
from soft_arm_control.studies import experiment
from soft_arm_sim.config.experiments import load_experiment


def planar(**extra):
    return load_experiment('planar_circle', extra)


def answer_one(loop, names, q, v, stamp, effort=None):
    got = []
    bad = loop.on_state(names, q, v, stamp, effort, got.append)
    return bad, got


def test_the_loop_refuses_bad_states_with_a_reason_and_answers_good_ones():
    p = planar()
    arm = ArmModel(p)
    loop = ControllerLoop(arm, p)
    names, q, v = arm.joint_names, np.full(arm.n, 0.05), np.zeros(arm.n)
    assert answer_one(loop, names[::-1][:5], q[:5], v[:5], 0)[0][0] == 'states_rejected_names'
    assert answer_one(loop, names, np.full(arm.n, np.nan), v, 0)[0][0] == \
        'states_rejected_nonfinite'
    bad, got = answer_one(loop, names, q, v, 0)
    assert bad is None and len(got) == 1 and got[0].how == 'none'
    assert np.allclose(got[0].xd, arm.tip(q))                     # holds the tip it found
    assert answer_one(loop, names, q, v, 0)[0][0] == 'states_duplicate'
    bad, got = answer_one(loop, names[::-1], q[::-1], v, 1_000_000)   # another joint order
    assert bad is None and len(got) == 1
    assert loop.on_target('x', 0, 'map', np.zeros(3), 'target', None)[0] == \
        'targets_rejected_frame'


def test_sync_mode_waits_for_the_target_of_a_state():
    p = planar()
    arm = ArmModel(p)
    loop = ControllerLoop(arm, p, sync=True)
    got = []
    q, v = np.full(arm.n, 0.05), np.zeros(arm.n)
    assert loop.on_state(arm.joint_names, q, v, 5_000_000, None, got.append) is None
    assert not got                                               # no target settled yet
    for kind in 'vax':
        loop.on_target(kind, 10_000_000, 'base', np.array([0.6, 0.5, 0.0]) if kind == 'x'
                       else np.zeros(3), 'target', got.append)
    assert len(got) == 1 and got[0].stamp == 5_000_000


def test_tip_speed_limit_holds_on_a_far_step_with_stiff_gains():
    """K_p = 100 I towards a target 0.6 m away would ask 6 m/s of the tip; with
    limits.tip_speed_max = 0.5 m/s the tip never exceeds it by more than 5 %, and arrives."""
    p = load_experiment('planar_step', {'gains.kp': [100.0], 'gains.kd': [20.0],
                                        'limits.tip_speed_max': 0.5,
                                        'trajectory.points': [0.2, 0.7], 'trajectory.times': [0.0]})
    log, _ = experiment.closed_loop(p, 4.0)
    speed = np.linalg.norm(np.diff(log.x, axis=0), axis=1) / np.diff(log.t)
    assert not log.diverged
    assert speed[100:].max() <= 0.5 * 1.05, speed.max()
    assert np.linalg.norm(log.x[-1] - log.xd[-1]) < 3e-3


def test_paper_law_unstable_under_model_error_is_held_not_diverged():
    """The paper's law with the plant 10 % softer than its model diverges (README: Robust
    exactness); the supervisor sees the error leave (26), and its passive hold keeps
    every joint far inside the divergence bounds. Without it, the plant runs away."""
    p = load_experiment('planar_circle', {'adaptation.enabled': False},
                        {'arm.stiffness': [0.045]})
    log, _ = experiment.closed_loop(p, 14.0)
    assert not log.diverged and log.supervisor['supervisor.entered_hold'] >= 1
    assert log.supervisor['supervisor.reason'] in ('tracking', 'bounds', 'recovered')
    bound = 0.8 * 2 * np.pi                                      # sim.max_abs_q: 2π rad
    assert np.abs(log.q).max() < bound
    bare, _ = experiment.closed_loop({**p, 'supervisor.enabled': False}, 14.0)
    assert bare.diverged or np.abs(bare.q).max() > bound                  # can fail


def test_a_model_error_being_identified_is_no_runaway():
    """The plant 20 % stiffer than the model, identification on: from rest the error
    settles on the wrong model's offset (the deviation from (26) grows only as the ideal
    decays) until the estimate is applied: the supervisor stays normal (it froze the
    identification before |e| had to grow as well, and a slower identification then
    ended in the hold: the CI failure of session 9)."""
    p = load_experiment('planar_circle', {}, {'arm.stiffness': [0.06]})
    log, _ = experiment.closed_loop(p, 6.0)
    s = log.supervisor
    assert s['supervisor.max_deviation_m'] > p['supervisor.error_margin_m']   # the case arises
    assert s['supervisor.state'] == 'normal' and s['supervisor.tracking_conditions'] == 0, s


def test_passive_hold_never_adds_energy():
    """At the hold level σ = σ_s − c d̄ S⁺ q̇: on the plant, the storage
    ½q̇ᵀBq̇ + ½qᵀKq − qᵀSσ_s never grows over a period (passivity), even with the plant's K
    three times the model's."""
    p = planar()
    plant_p = {**p, 'arm.stiffness': [0.15]}
    arm, model = ArmModel(plant_p), ArmModel(p)
    syn = Synergy(arm, plant_p)
    sim = SimLoop(Plant(arm, plant_p), syn)
    sim.plant.q[:] = 0.3 * np.sin(np.arange(arm.n))
    sim.plant.v[:] = 0.5 * np.cos(np.arange(arm.n))
    loop = ControllerLoop(model, p)
    sup = loop.supervisor
    sup.level, sup.hold_x, sup.safe_q = 3, arm.tip(sim.plant.q), sim.plant.q.copy()
    sup.hold(model, loop.law.controller.synergy, sim.plant.q.copy())
    S = syn.matrix(None)
    sigma_s = sup._hold[0]

    def storage():
        kin, pot = arm.energy(sim.plant.q, sim.plant.v)
        return kin + pot - sim.plant.q @ (S @ sigma_s)

    e = [storage()]
    for _ in range(300):
        sim.command(sup.hold_sigma(sim.plant.v.copy()))
        sim.next_state()
        e.append(storage())
    assert np.max(np.diff(e)) <= 1e-9 * abs(e[0]), np.max(np.diff(e))
    assert e[-1] < 0.5 * e[0] + 0.5 * min(e)


def test_a_step_stream_through_the_loop_equals_the_dense_targets():
    """planar_step with 10-ms samples (the stack's) gives the dense run's σ: a step is never
    interpolated (was σ ≈ 8852 N·m at the first step), and the first hold ends within
    3 mm with σ bounded (the exact model offline: 0.6–1.75 mm per hold)."""
    dense = load_experiment('planar_step')
    sampled = {**dense, 'trajectory.sample_period_s': 0.01}
    a, _ = experiment.closed_loop(dense, 10.2)
    b, _ = experiment.closed_loop(sampled, 10.2)
    np.testing.assert_allclose(b.sigma, a.sigma, rtol=0, atol=1e-9)
    i = int(np.searchsorted(a.t, 10.0)) - 1
    assert np.linalg.norm(a.x[i] - a.xd[i]) < 3e-3
    assert np.abs(b.sigma).max() < 10.0 and b.supervisor['supervisor.level'] == 0


@pytest.mark.parametrize('name', ['planar_circle', 'spatial_circle_fast'])
def test_the_supervisor_stays_quiet_on_the_rehearsed_runs(name):
    log, _ = experiment.closed_loop(load_experiment(name), 3.0)
    sv = log.supervisor
    assert sv['supervisor.level'] == 0 and not any(
        v for k, v in sv.items() if k.endswith('_conditions')), sv
    assert sv['supervisor.max_deviation_m'] < 0.5 * load_experiment(name).get(
        'supervisor.error_margin_m', 0.05)


def test_a_loop_that_is_behind_holds_statically_and_says_so():
    """Real time, the controller behind at every state (older states skipped to answer the
    newest): within ~0.35 s (the mean of the flags over supervisor.late_time_s passes
    supervisor.late_fraction) the supervisor holds with σ = σ_s, constant — no damping fed
    stale velocities. Keeping up: never."""
    p = planar()
    for behind in (False, True):
        arm = ArmModel(p)
        sim = SimLoop(Plant(ArmModel(p), p), Synergy(ArmModel(p), p))
        loop = ControllerLoop(arm, p)
        names, sigmas = tuple(arm.joint_names), []
        for k in range(600):
            got = []
            assert loop.on_state(names, sim.plant.q.copy(), sim.plant.v.copy(), sim.stamp_ns(),
                                 sim.tau_held, got.append, None, int(behind)) is None
            sigmas.append(got[0].command.sigma)
            sim.command(sigmas[-1])
            sim.next_state()
        sv = loop.supervisor.values()
        if not behind:
            assert sv['supervisor.level'] == 0 and sv['supervisor.late_conditions'] == 0
            continue
        assert sv['supervisor.state'] == 'hold' and sv['supervisor.reason'] == 'late'
        assert sv['supervisor.late_conditions'] == 1
        held = np.array(sigmas[450:])
        assert np.ptp(held, axis=0).max() == 0.0               # static: σ = σ_s throughout
