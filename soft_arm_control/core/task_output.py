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
(the chord's shortening and its angle against the mean: ≤ 1.4 mm on the planar circle);
on the rod's structure det J_y B⁻¹ S keeps its sign and its zero dynamics stay stable
(`test/test_rod_output.py`). With b = 1, W = I and y is the tip. Planar arm only (the
mean of spatial rotations is not a sum of angles).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from soft_arm_sim.arm.arm_model import ArmModel, TaskTerms
from soft_arm_sim.config.params import ConfigError, Param

OUTPUT_PARAMS = [
    Param('task.output', 'tip', 'the controlled output: tip, h(q) of eq. (2); chords, the '
          'N-link arm\'s tip along the mean direction of each link\'s sub-bodies '
          '(arm.bodies_per_link > 1, planar: no right-half-plane zero of the rod\'s '
          'structure; docs/plants.md)', choices=('tip', 'chords')),
]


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
    """y = h_N(W q) of the module doc for the fine model ``arm``; :meth:`terms` replaces
    the tip's x, ẋ, J, J̇q̇ of one tick's :class:`TaskTerms` (C q̇ + G stays the model's)."""

    def __init__(self, arm: ArmModel):
        if arm.type != 'planar':
            raise ConfigError('task.output = chords: the planar arm only (arm.type = planar)')
        b = arm.bodies_per_link
        self.coarse = ArmModel({**arm.params, 'arm.bodies_per_link': 1,
                                'arm.link_inertia': 1.0})
        self.W = chord_weights(b, arm.n_links // b)
        self._zero = np.zeros(self.coarse.n)

    def terms(self, t: TaskTerms, q: np.ndarray, v: np.ndarray) -> TaskTerms:
        c = self.coarse
        model, data, f, rows = c.model, c.data, c.tip_frame, c._rows
        qn, vn = self.W @ q, self.W @ v
        pin.forwardKinematics(model, data, qn, vn, self._zero)
        pin.updateFramePlacement(model, data, f)
        x = data.oMf[f].translation[rows].copy()
        xdot = pin.getFrameVelocity(model, data, f, pin.LOCAL_WORLD_ALIGNED).linear[rows]
        jdq = pin.getFrameClassicalAcceleration(model, data, f, pin.LOCAL_WORLD_ALIGNED)
        Jn = pin.computeFrameJacobian(model, data, qn, f, pin.LOCAL_WORLD_ALIGNED)[rows]
        return TaskTerms(x, xdot.copy(), Jn @ self.W, jdq.linear[rows].copy(), t.nle)


def task_output(arm: ArmModel, choice: str):
    """None for ``tip`` (the law's own terms), else the :class:`ChordOutput` of ``arm``."""
    return None if choice == 'tip' else ChordOutput(arm)
