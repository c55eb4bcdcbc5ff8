"""The controlled output: the tip h(q) of eq. (2), or one without the tip's fast
right-half-plane zero on a model of the rod's structure (issue 18; docs/plants.md).

With ``arm.bodies_per_link`` = b > 1 every link is b sub-bodies and the synergies act as
couples at the span ends (τ_j on every sub-joint of link j). On that structure the tip
output is non-minimum-phase on parts of the circle: det J B⁻¹ S changes sign and a real
zero of ≈ +10³ s⁻¹ enters the right half-plane (the light end bodies of each span answer
a couple first, with the opposite sign), so the one-period inversion (22) of the tip
cannot be stable there.

``task.output: chords`` controls instead the tip of the N-link arm whose link j points
along the *mean* direction of link j's sub-bodies,

    ψ_j = Σ_{i<j} Q_i + Σ_{k=0}^{b−1} α_{j,k} (b − k)/b,   Q_i = Σ_k α_{i,k},

(α_{j,k} the sub-joint angles, base to tip), i.e. y = h_N(W q) with the N-link arm's
joint angles q_N = W q, W constant (ψ_j − ψ_{j−1}), so J_y = J_N(Wq) W and
J̇_y q̇ = J̇_N(Wq, Wq̇) W q̇. y equals the tip to second order in each link's own bending
(the chord's shortening and its angle against the mean: ≤ 1.4 mm at the arcs of the
planar circle). With b = 1, W = I and y is the tip. Planar arm only (the mean of spatial
rotations is not a sum of angles).

At the poses of the circle with each link an arc, det J_y B⁻¹ S and the 1-ms det J_y P/Δ
keep their sign and y's zero dynamics are stable where the tip's are not; off the arcs
(the fine chain's own postures near the reach boundary) y has a fast right-half-plane zero
too. ``task.tangent_share`` = ε blends in ε h_N(C q), the tip along the links' end tangents
(C q: each link's total bend, the coordinate collocated with its span couple, whose
zero dynamics are slow): ε = 0.01 leaves no fast zero at those poses either, but that
output's high-frequency gain is the light end bodies' (det J B⁻¹ S ≈ 10² times the
chords'), and in closed loop it is violent at the straight start (measured:
docs/plants.md, "An output without the right-half-plane zero").
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel, TaskTerms
from soft_arm_sim.config.params import ConfigError, Param

OUTPUT_PARAMS = [
    Param('task.output', 'tip', 'the controlled output: tip, h(q) of eq. (2); chords, the '
          'N-link arm\'s tip along the mean direction of each link\'s sub-bodies, blended '
          'with task.tangent_share of the tip along the tangent at each link\'s end '
          '(arm.bodies_per_link > 1, planar: without the tip\'s right-half-plane zero on '
          'the rod\'s structure; docs/plants.md)', choices=('tip', 'chords')),
    Param('task.tangent_share', 0.0, 'ε: the chords output is (1 − ε) h_N(W q) + ε h_N(C q), '
          'C q the links\' total bends (the links\' end tangents, collocated with the '
          'synergy couples)', lo=0.0, hi=1.0),
]


def tangent_weights(b: int, n_links: int) -> np.ndarray:
    """W (N × N b): q_N = W q, link j of the N-link arm along the tangent at the end of
    link j's sub-bodies (q_N,j = Q_j, the sum of link j's sub-joint angles), rad."""
    W = np.zeros((n_links, n_links * b))
    W[np.arange(n_links * b) // b, np.arange(n_links * b)] = 1.0
    return W


def chord_weights(b: int, n_links: int) -> np.ndarray:
    """W (N × N b): q_N = W q, the N-link arm's joint angles of the links' mean directions
    ψ_j (module doc) from the sub-joint angles q (rad), base to tip."""
    psi = np.zeros((n_links, n_links * b))
    for j in range(n_links):
        psi[j, :j * b] = 1.0
        psi[j, j * b:(j + 1) * b] = (b - np.arange(b)) / b
    W = psi.copy()
    W[1:] -= psi[:-1]
    return W


class ChordOutput:
    """y = (1 − ε) h_N(W q) + ε h_N(C q) of the module doc for the model ``arm`` (W the
    chords', C the links' end tangents, ε = ``share``, ``task.tangent_share``)."""

    def __init__(self, arm: ArmModel, share: float = 0.0):
        if arm.type != 'planar':
            raise ConfigError('task.output = chords: the planar arm only '
                              '(arm.type = planar)')
        b = arm.bodies_per_link
        self.coarse = ArmModel({**arm.params, 'arm.bodies_per_link': 1,
                                'arm.link_inertia': 1.0})
        N = arm.n_links // b
        self.W = chord_weights(b, N)
        self.share, self.C = share, tangent_weights(b, N)

    def _tip(self, W: np.ndarray, q: np.ndarray, v: np.ndarray):
        """(x, ẋ, J, J̇q̇) of h_N(W q), m, m/s, m/rad, m/s² (the N-link arm's task terms at
        (W q, W q̇); its B and C q̇ + G are not used)."""
        t = self.coarse.task_terms(W @ q, W @ v, factorise=False)
        return t.x, t.xdot, t.J @ W, t.Jdot_qdot

    def terms(self, t: TaskTerms, q: np.ndarray, v: np.ndarray) -> TaskTerms:
        """The tick's terms ``t`` of the tip (at q rad, q̇ rad/s) with x, ẋ, J, J̇q̇ those
        of y (C q̇ + G stays the model's)."""
        x, xdot, J, jdq = self._tip(self.W, q, v)
        if self.share > 0.0:
            e = self.share
            x, xdot, J, jdq = ((1.0 - e) * a + e * b
                               for a, b in zip((x, xdot, J, jdq), self._tip(self.C, q, v)))
        return TaskTerms(x, xdot, J, jdq, t.nle)


def task_output(arm: ArmModel, p: dict):
    """None for ``task.output: tip`` (the law's own terms), else the :class:`ChordOutput`
    of ``arm`` with ``task.tangent_share``."""
    return None if p['task.output'] == 'tip' else ChordOutput(arm, p['task.tangent_share'])
