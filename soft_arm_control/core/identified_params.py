"""The unknowns of the online identification and their physical values (no ROS).

x = (κ/k₀, d/d₀, ρ, ι, e): per-joint stiffness and damping relative to the nominal model
(damping absolute, N·m·s/rad, where the nominal D_i = 0), one density scale per link (or
one for the arm), optionally one scale of each link's inertia about its centre of mass
(:mod:`~soft_arm_control.core.link_inertia`) and the synergy gains g = 1 + N e, N an orthonormal basis of the vectors
with Σ = 0: one factor on every force leaves the motion under a given σ unchanged, so only
the gains' ratios are identifiable (Σ_j g_j = m, the synergy count). See
:mod:`~soft_arm_control.core.adaptation`.
"""
from __future__ import annotations

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel

from soft_arm_control.core.link_inertia import centroidal_params

GROUPS = ('stiffness', 'damping', 'links', 'inertia', 'gain')
#: identified by default: ``inertia`` (each link's I_c of its own, link_inertia.py) is opt-in
DEFAULT_GROUPS = ('stiffness', 'damping', 'links', 'gain')


def zero_sum_basis(m: int) -> np.ndarray:
    """m×(m−1) orthonormal basis of the vectors with Σ = 0 (the gain gauge of m synergies)."""
    Q, _ = np.linalg.qr(np.vstack([np.ones(m), np.eye(m)[:-1]]).T)
    return Q[:, 1:]


class ParameterLayout:
    """Where each group sits in x, its nominal value x₀ and bounds.

    Parameters
    ----------
    arm : ArmModel
        The nominal model (diagonal K and D).
    groups : tuple of str
        The identified groups, a subset of :data:`GROUPS` in that order.
    uniform : bool
        One density scale for the whole arm instead of one per link.
    bounds : (float, float)
        Every estimate stays within [low, high] × nominal.
    """

    def __init__(self, arm: ArmModel, groups: tuple, uniform: bool, bounds: tuple):
        n, L, self.m, self.n_links = arm.n, arm.n_links, arm.m, arm.n_links
        self.lo, self.hi = bounds
        self.k0 = np.diag(arm.K).copy()
        self.D_nom = np.diag(arm.D).copy()
        self.d0 = np.where(self.D_nom > 0, self.D_nom, 1.0)     # D_i = 0: absolute N·m·s/rad
        self.N = zero_sum_basis(self.m)
        self.uniform = uniform
        sizes = {'stiffness': n, 'damping': n, 'links': 1 if uniform else L,
                 'inertia': 1 if uniform else L, 'gain': self.m - 1}
        self.slices, i = {}, 0
        for g in groups:
            self.slices[g] = slice(i, i + sizes[g])
            i += sizes[g]
        self.n_x = i                          # the number of unknowns
        self.x0 = np.ones(i)
        if 'gain' in self.slices:
            self.x0[self.slices['gain']] = 0.0
        self._lo, self._hi = np.full(i, self.lo), np.full(i, self.hi)
        if 'damping' in self.slices:
            self.x0[self.slices['damping']] = self.D_nom / self.d0
            self._lo[self.slices['damping']][self.D_nom == 0] = 0.0

    def clip(self, x: np.ndarray) -> np.ndarray:
        """x with every group within its bounds (the gains as gains), in place."""
        for g, sl in self.slices.items():
            if g == 'gain':
                gain = np.clip(1.0 + self.N @ x[sl], self.lo, self.hi)
                x[sl] = self.N.T @ (gain - 1.0)
            else:
                x[sl] = np.clip(x[sl], self._lo[sl], self._hi[sl])
        return x

    def values(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """Physical values of x: stiffness (n, N·m/rad), damping (n, N·m·s/rad),
        link_scale (N_links), gain (m); the nominal value for a group not identified."""
        out = {'stiffness': self.k0.copy(), 'damping': self.D_nom.copy(),
               'link_scale': np.ones(self.n_links), 'inertia_scale': np.ones(self.n_links),
               'gain': np.ones(self.m)}
        sl = self.slices
        if 'stiffness' in sl:
            out['stiffness'] = self.k0 * x[sl['stiffness']]
        if 'damping' in sl:
            out['damping'] = self.d0 * x[sl['damping']]
        for g, key in (('links', 'link_scale'), ('inertia', 'inertia_scale')):
            if g in sl:
                out[key] = np.broadcast_to(x[sl[g]], (self.n_links,)).copy()
        if 'gain' in sl:
            out['gain'] = 1.0 + self.N @ x[sl['gain']]
        return out

    def regressor_columns(self, arm: ArmModel):
        """(10·n_joints, L) map from the joint-torque regressor to the link columns: block
        l holds the nominal π_l (one column of their sum for ``uniform``). With ``inertia``
        a pair: π_l − π_l^c and π_l^c (:mod:`~soft_arm_control.core.link_inertia`)."""
        cen = centroidal_params(arm) if 'inertia' in self.slices else None
        maps = []
        for part in ((arm.link_params,) if cen is None else (arm.link_params - cen, cen)):
            Pi = np.zeros((10 * (arm.model.njoints - 1), arm.n_links))
            for l, j in enumerate(arm.link_joints):
                Pi[10 * (j - 1):10 * j, l] = part[l]
            maps.append(Pi.sum(axis=1, keepdims=True) if self.uniform else Pi)
        return maps[0] if cen is None else tuple(maps)

    def summary(self, x: np.ndarray) -> dict[str, float]:
        """Mean / min / max of each group of x relative to nominal (damping absolute where
        D = 0) and the gains, flat."""
        val, out = self.values(x), {}
        for name, rel in (('stiffness', val['stiffness'] / self.k0),
                          ('damping', val['damping'] / self.d0),
                          ('link_scale', val['link_scale']),
                          ('inertia_scale', val['inertia_scale'])):
            out.update({f'{name}_rel_mean': float(np.mean(rel)),
                        f'{name}_rel_min': float(np.min(rel)),
                        f'{name}_rel_max': float(np.max(rel))})
        out.update({f'gain_{j}': float(g) for j, g in enumerate(val['gain'])})
        return out


class Columns:
    """The identified columns of a sample built for the full layout (every group); the
    nominal terms of the other groups moved to the right-hand side."""

    def __init__(self, full: ParameterLayout, groups: tuple):
        self.cols = np.concatenate([np.arange(full.n_x)[full.slices[g]] for g in groups])
        self.fixed = np.setdiff1d(np.arange(full.n_x), self.cols)
        self.fixed_x = full.x0[self.fixed]

    def __call__(self, sample: tuple) -> tuple:
        A, Z, b, T = sample
        if self.fixed.size:
            b = b - A[:, self.fixed] @ self.fixed_x
            A, Z = A[:, self.cols], Z[:, self.cols]
        return A, Z, b, T
