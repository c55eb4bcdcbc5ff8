"""A PRB model of higher order: ``arm.bodies_per_link`` sub-bodies per link (issue 18, the
rods; docs/plants.md "A controller model of the rod's structure")."""
from __future__ import annotations

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.arm.synergies import Synergy

FINE = {'arm.bodies_per_link': 5}


def test_sub_bodies_keep_the_links_stiffness_mass_and_synergy():
    """Five sub-bodies per link: 100 joints of 5 K in series (K per link), the same total
    mass and second moment about the base (uniform sub-bodies tile the uniform link
    exactly), τ_j on every sub-joint of link j, and the synergy pose q̄ bends the fine chain
    into the N-link arm's shape (the same tip)."""
    arm, fine = ArmModel({}), ArmModel(FINE)
    assert (fine.n, fine.n_links, fine.length) == (100, 100, arm.length)
    assert np.allclose(np.diag(fine.K), 5 * np.diag(arm.K)[fine.coarse_joint])
    assert np.allclose(1.0 / np.bincount(fine.coarse_joint, 1.0 / np.diag(fine.K)),
                       np.diag(arm.K))
    B, Bf = arm.mass_matrix(np.zeros(arm.n)), fine.mass_matrix(np.zeros(fine.n))
    assert abs(Bf[0, 0] - B[0, 0]) < 1e-12 * B[0, 0]
    assert abs(sum(i.mass for i in fine.model.inertias) -
               sum(i.mass for i in arm.model.inertias)) < 1e-12
    S, Sf = Synergy(arm, {}), Synergy(fine, {})
    assert np.array_equal(Sf.S, S.S[fine.coarse_joint])
    assert np.allclose(fine.tip(Sf.q_bar), arm.tip(S.q_bar), atol=1e-12)
    assert not np.allclose(Sf.S, fine.jacobian(Sf.q_bar).T)   # not the fine chain's own J̄ᵀ


def test_link_inertia_scales_the_inertia_about_the_centre_only():
    """ι = 3 (half the mass at either end): the link's I_c is three times m l²/12, its mass
    and centre unchanged; ι = 1 is the URDF of before (the default model identical)."""
    m, l = 0.05, 0.05
    lumped = ArmModel({'arm.link_inertia': 3.0})
    inertia = lumped.model.inertias[lumped.link_joints[3]]
    assert abs(inertia.inertia[2, 2] - 3.0 * m * l * l / 12.0) < 1e-15
    assert abs(inertia.mass - m) < 1e-15 and abs(inertia.lever[0] - l / 2) < 1e-15
    assert ArmModel({'arm.link_inertia': 1.0}).urdf == ArmModel({}).urdf


def test_the_fine_models_held_gain_is_nearer_the_rods():
    """The 1-ms tip-velocity answer to a held σ (held_gain): the rod of five elements per
    link against the 20-joint PRB is beyond the one-period margin by > 14 in one σ
    direction (test_engines); against the model of five sub-bodies per link with the rod's
    inertia about each element's centre (ι = 3 (1 + r²/l²) = 6: nodes and section) it is
    below 6 — nearer, not within the margin of ≈ 2 (the rest is the rod's shear, below);
    the same rod with shear 100 times stiffer is within 2. After 20 ms both agree to 10 %."""
    from soft_arm_control.studies.held_gain import gain_ratio
    from soft_arm_sim.config.experiments import load_experiment
    model = {**FINE, 'arm.link_inertia': 6.0}
    rod = load_experiment('planar_circle', model, {'sim.engine': 'elastica'})
    coarse = load_experiment('planar_circle', None, {'sim.engine': 'elastica',
                                                     'sim.rod_elements_per_link': 5})
    stiff = load_experiment('planar_circle', model, {'sim.engine': 'elastica',
                                                     'sim.rod_shear_stretch': 1e4,
                                                     'sim.rod_step_s': 1e-5})
    fine1, fine20 = (gain_ratio(rod, T)[1] for T in (1e-3, 2e-2))
    assert 1.0 < fine1.max() < 6.0 < 14.0 < gain_ratio(coarse, 1e-3)[1].max()
    assert np.all(np.abs(fine20 - 1.0) < 0.1)
    assert gain_ratio(stiff, 1e-3)[1].max() < 2.0


# q of the own-plant planar circle at t = 19.75 s (the shipped controller; rad)
CIRCLE_Q = [0.1067, 0.0817, 0.0564, 0.0332, 0.014, -0.0001, -0.0084, -0.0109, -0.0085, -0.0028,
            0.0047, 0.0124, 0.0196, 0.0267, 0.0346, 0.0443, 0.0551, 0.0637, 0.0635, 0.0454]


def _zero_dynamics(arm: ArmModel, S: np.ndarray, q: np.ndarray,
                   J: np.ndarray | None = None) -> np.ndarray:
    """Eigenvalues (1/s) of the zero dynamics of the output of Jacobian J (the tip's if
    None) linearised at q (C, G, J̇ neglected): J q ≡ 0 under τ = S σ, q = N z in null(J),
    z̈ = −Nᵀ P B⁻¹ (K N z + D N ż), P = I − B⁻¹ S (J B⁻¹ S)⁻¹ J."""
    import scipy.linalg as sl
    B = arm.mass_matrix(q)
    J = arm.jacobian(q) if J is None else J
    Bi = np.linalg.inv(B)
    P = np.eye(arm.n) - Bi @ S @ np.linalg.solve(J @ Bi @ S, J)
    N = sl.null_space(J)
    k = N.shape[1]
    A = np.block([[np.zeros((k, k)), np.eye(k)],
                  [-N.T @ P @ Bi @ arm.K @ N, -N.T @ P @ Bi @ arm.D @ N]])
    return np.linalg.eigvals(A)


def test_the_fine_structures_one_period_map_changes_sign_on_the_circle():
    """Issue 18 (c): at a pose of the circle the PRB's 1-ms held map J P/Δ and its J B⁻¹ S
    are regular, the tip's zero dynamics stable; with five sub-bodies per link (the rod's
    structure: couples at the span ends, light end elements) det J B⁻¹ S and det J P/Δ
    are negative there — a zero has passed through infinity into the right half-plane
    (≈ 10³ s⁻¹): the tip output is non-minimum-phase and no one-period inversion is
    well posed. The 5-ms map of the same model is regular again."""
    from soft_arm_control.core.controller import SynergyController
    from soft_arm_sim.config.experiments import load_experiment
    qc = np.array(CIRCLE_Q)
    det, zeros = {}, {}
    for name, b, iota, H in (('prb', 1, 1.0, 1e-3), ('fine', 5, 6.0, 1e-3),
                             ('fine5ms', 5, 6.0, 5e-3)):
        p = load_experiment('planar_circle', {'arm.bodies_per_link': b,
                                              'arm.link_inertia': iota,
                                              'sampling.horizon_s': H})
        arm = ArmModel(p)
        ctrl = SynergyController(arm, p)
        q = qc if b == 1 else (qc / b)[arm.coarse_joint]      # each link an arc
        ctrl.command(q, np.zeros(arm.n), arm.tip(q))
        S = ctrl.synergy.S
        det[name] = (np.linalg.det(ctrl.last_A),
                     np.linalg.det(arm.jacobian(q) @ np.linalg.solve(arm.mass_matrix(q), S)))
        zeros[name] = _zero_dynamics(arm, S, q).real.max()
    assert det['prb'][0] > 0 and det['prb'][1] > 0 and zeros['prb'] < 0
    assert det['fine'][0] < 0 and det['fine'][1] < 0 and 100.0 < zeros['fine'] < 1e5
    assert det['fine5ms'][0] > 0


def test_the_chord_output_keeps_the_sign_and_stable_zero_dynamics():
    """``task.output: chords`` (the N-link tip along each link's mean sub-body direction)
    on the rod's structure, at the pose of t = 19.75 s where the tip's det J B⁻¹ S and
    det J P/Δ are negative (above): both are positive for the chord output, its zero
    dynamics are stable, and it is the tip to < 2 mm there; with one body per link it is
    the tip itself."""
    from soft_arm_control.core.controller import SynergyController
    from soft_arm_control.core.task_output import ChordOutput
    from soft_arm_sim.config.experiments import load_experiment
    p = load_experiment('planar_circle', {**FINE, 'arm.link_inertia': 6.0,
                                          'task.output': 'chords'})
    arm = ArmModel(p)
    ctrl = SynergyController(arm, p)
    q, v = (np.array(CIRCLE_Q) / 5)[arm.coarse_joint], np.zeros(arm.n)
    y = ctrl.output.terms(arm.task_terms(q, v), q, v)
    ctrl.command(q, v, y.x)
    S = ctrl.synergy.S
    assert np.linalg.det(ctrl.last_A) > 0
    assert np.linalg.det(y.J @ np.linalg.solve(arm.mass_matrix(q), S)) > 0
    assert _zero_dynamics(arm, S, q, y.J).real.max() < 0
    assert 1e-5 < np.linalg.norm(y.x - arm.tip(q)) < 2e-3
    coarse = ArmModel({})
    qc = np.array(CIRCLE_Q)
    yc = ChordOutput(coarse).terms(coarse.task_terms(qc, v[:20]), qc, v[:20])
    assert np.array_equal(yc.x, coarse.tip(qc)) and np.allclose(yc.J, coarse.jacobian(qc))


def test_the_five_element_rod_survives_the_start_with_the_chord_output():
    """Issue 18's 5-element rod under the fine model (b = 5, ι = 6, paper's law, the 5-ms
    horizon where the fine model's map is regular): tracking the tip, the controller's
    state check refuses the run at ≈ 0.72 s; tracking the chord output the same start
    runs 1.2 s with every joint rate below 0.5 rad/s (measured 0.13)."""
    from soft_arm_control.studies.experiment import run
    from soft_arm_sim.config.experiments import load_experiment
    over = {**FINE, 'arm.link_inertia': 6.0, 'adaptation.enabled': False,
            'sampling.horizon_s': 0.005}
    logs = {out: run(load_experiment('planar_circle', {**over, 'task.output': out},
                                     {'sim.engine': 'elastica'}), 1.2)
            for out in ('tip', 'chords')}
    assert logs['tip'].diverged and 'refused' in logs['tip'].message
    assert not logs['chords'].diverged
    assert np.abs(logs['chords'].v).max() < 0.5


# q of the fine model's own plant at t = 6.0 s of its planar circle under task.output =
# chords (sampling.horizon_s = 5 ms; rad, five sub-joints per row): not arcs, each link's
# bend varies along it
FINE_Q = [
    0.0806, 0.0769, 0.0730, 0.0690, 0.0647,
    0.0700, 0.0655, 0.0609, 0.0562, 0.0515,
    0.0570, 0.0522, 0.0473, 0.0425, 0.0377,
    0.0437, 0.0389, 0.0342, 0.0294, 0.0247,
    0.0314, 0.0268, 0.0222, 0.0176, 0.0131,
    0.0205, 0.0160, 0.0116, 0.0072, 0.0028,
    0.0106, 0.0063, 0.0019, -0.0024, -0.0067,
    0.0016, -0.0028, -0.0071, -0.0114, -0.0157,
    -0.0072, -0.0115, -0.0158, -0.0202, -0.0245,
    -0.0158, -0.0202, -0.0245, -0.0288, -0.0331,
    -0.0242, -0.0285, -0.0327, -0.0368, -0.0410,
    -0.0319, -0.0359, -0.0399, -0.0437, -0.0475,
    -0.0381, -0.0417, -0.0451, -0.0484, -0.0516,
    -0.0418, -0.0448, -0.0476, -0.0502, -0.0528,
    -0.0425, -0.0447, -0.0468, -0.0488, -0.0506,
    -0.0399, -0.0415, -0.0429, -0.0442, -0.0454,
    -0.0346, -0.0355, -0.0364, -0.0372, -0.0380,
    -0.0271, -0.0277, -0.0282, -0.0287, -0.0291,
    -0.0185, -0.0188, -0.0191, -0.0193, -0.0195,
    -0.0093, -0.0094, -0.0095, -0.0096, -0.0096]


def test_a_share_of_the_links_end_tangents_removes_the_fast_zero_at_a_pose_off_the_arcs():
    """Off the arcs (FINE_Q, a pose the chords output's own closed loop reaches near the
    reach boundary) the tip's and the chords output's zero dynamics both have a zero far
    in the right half-plane (> 10³ s⁻¹); blending 1 % of the tip along the links' end
    tangents (``task.tangent_share`` = 0.01, the output collocated with the span couples)
    leaves none: the rightmost is slow and stable."""
    from soft_arm_control.core.task_output import ChordOutput
    arm = ArmModel({**FINE, 'arm.link_inertia': 6.0})
    S, q, v = Synergy(arm, {}).S, np.array(FINE_Q), np.zeros(arm.n)

    def zero(share):
        y = ChordOutput(arm, share).terms(arm.task_terms(q, v), q, v)
        return _zero_dynamics(arm, S, q, y.J).real.max()
    assert _zero_dynamics(arm, S, q).real.max() > 1e3 and zero(0.0) > 1e3
    assert -1.0 < zero(0.01) < 0.0
