"""The planar arm as a PyElastica Cosserat rod, seen through the PRB joints.

``sim.engine: elastica``. The rod: a clamped stub of one element along −x ending at the
base (node 1, the PRB's joint 0), then ``e = sim.rod_elements_per_link`` elements of
length l/e per PRB link (N e + 1 elements, nodes 0 … N e + 1; node 1 + j e is the PRB
joint j, the last node the tip). Material from the arm's parameters:

* bending stiffness EI_j = K_jj l at the e Voronoi points of link j (nodes 1 + j e … j e + e;
  each is EI/(l/e) = e K_jj, e in series: K_jj per link, eq. (1)'s K);
* the link mass m as density m / (A l) of a circular section of radius ``sim.rod_radius``
  (PyElastica lumps it on the nodes: half an element's mass at either end);
* shear and stretch ``sim.rod_shear_stretch`` times PyElastica's E A, G A of that section
  (near-inextensible, as the PRB chain);
* damping D q̇ joint-relative: a couple −e D_jj (ω_b − ω_a) between the elements a, b of
  every Voronoi point of link j, integrated implicitly (one linear solve per rod step,
  split after PyElastica's position-Verlet step);
* τ = S σ as internal couples: ``sim.rod_couples: joint`` at the PRB joint locations, +τ_j
  on the element after node 1 + j e, −τ_j on the element before it (one Voronoi point
  bends: e times too stiff for e > 1); ``span`` (default) the same pair at every Voronoi
  point of link j, which nets to −τ_j on the last element before the span and +τ_j on its
  last element: a moment τ_j along the span, whose static bend is τ_j / K_jj as the PRB's
  (both are the same for e = 1); gravity ``arm.gravity`` on the nodes.

The PRB-equivalent state (what a shape-sensing estimator would report): φ_j the angle of
the chord of link j's span (joint node j to joint node j + 1), q_j = φ_j − φ_{j−1}
(φ_{−1} = 0, the stub); rates from the node velocities, φ̇_j = (c × ċ)_z / |c|² of the chord
c and its rate ċ. With one element per link the chord is the element's tangent. An arm of
``arm.bodies_per_link`` b > 1 is a chain of N b bodies: its rod is the same rod as
e b elements per link of the N-link arm (EI, density, damping and the span couples agree),
and its state is the N b element tangents (the exact shape of a shape-sensing fibre). The tip is
the rod's last node (not h(q): a bent span is shorter than its arc).
PyElastica 1.0's ``do_step`` path fails (ModuleNotFoundError); ``PositionVerlet().step``
is used.
"""
from __future__ import annotations

import math

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.params import ConfigError, Param, resolve
from soft_arm_sim.plant.integrator import SIM_PARAMS, Plant

ELASTICA_PARAMS = [
    Param('sim.rod_elements_per_link', 1, 'elastica: rod elements per PRB link', lo=1, hi=100),
    Param('sim.rod_step_s', 0.0, 'elastica: position-Verlet step, s (sim.step_s must be a whole '
          'number of them); 0: the largest sim.step_s / n below min(1e-4, 2.5e-4 / e) s (stable '
          'for e = 1 … 10, docs/plants.md)', lo=0.0, hi=0.01),
    Param('sim.rod_radius', 0.01, 'elastica: radius of the rod\'s circular section, m (its '
          'rotary inertia m r²/4 per link; E = EI / (π r⁴/4))', lo=1e-5, hi=1.0),
    Param('sim.rod_couples', 'span', 'elastica: τ_j as a moment along link j\'s span or a '
          'couple pair at joint j', choices=('span', 'joint')),
    Param('sim.rod_shear_stretch', 100.0, 'elastica: shear and stretch stiffness relative to '
          'the section\'s E A, G A', lo=1.0, hi=1e8),
]
STATE = ('position_collection', 'velocity_collection', 'director_collection', 'omega_collection')


def auto_step(h: float, e: int) -> float:
    """The largest h / n (n whole) at or below min(1e-4, 2.5e-4 / e) s: the rod's step for
    ``e`` elements per link when ``sim.rod_step_s`` is 0 (stability measured, docs/plants.md)."""
    return h / math.ceil(h / min(1e-4, 2.5e-4 / e) - 1e-9)


class ElasticaPlant(Plant):
    """:class:`~soft_arm_sim.plant.integrator.Plant`'s interface on a Cosserat rod:
    ``step(tau)`` holds the joint couples τ (N·m) over ``h`` = ``sim.step_s``; q, q̇ are
    the chord angles and their rates (rad, rad/s), :meth:`tip` the rod's end (m).

    Parameters
    ----------
    arm : ArmModel
        The plant's arm (planar; diagonal K, D; uniform links).
    params : dict
        ``sim.*`` of :data:`~soft_arm_sim.plant.integrator.SIM_PARAMS` (validated).
    engine : dict
        The resolved :data:`ELASTICA_PARAMS`.
    """

    own_tip = True

    def __init__(self, arm: ArmModel, params: dict, engine: dict):
        if arm.type != 'planar':
            raise ConfigError('sim.engine: elastica models the planar arm only (arm.type)')
        if arm._kd is None:
            raise ConfigError('sim.engine: elastica needs diagonal arm.stiffness and arm.damping')
        self.e = engine['sim.rod_elements_per_link']
        self.dt = engine['sim.rod_step_s'] or auto_step(      # elements per N-arm link
            resolve(SIM_PARAMS, params)['sim.step_s'], self.e * arm.bodies_per_link)
        self.radius = engine['sim.rod_radius']
        self.shear_stretch = engine['sim.rod_shear_stretch']
        self.spread = engine['sim.rod_couples'] == 'span'
        self.rod = None
        super().__init__(arm, params)
        n = int(round(self.h / self.dt))
        if n < 1 or abs(n * self.dt - self.h) > 1e-9 * self.h:
            raise ConfigError(f'sim.rod_step_s = {self.dt} s: sim.step_s = {self.h} s must be a '
                              'whole number of them')
        self.nsub = n

    # -- the rod ----------------------------------------------------------------------
    def _build(self) -> None:
        import elastica as ea
        from elastica.timestepper.symplectic_steppers import PositionVerlet
        arm, e, N, l = self.arm, self.e, self.arm.n_links, self.arm.link_length
        masses = np.array([arm.model.inertias[j].mass for j in arm.link_joints])
        if np.ptp(masses) > 1e-12 * masses.max():
            raise ConfigError('sim.engine: elastica needs links of one mass')
        dl, ne, r = l / e, N * e + 1, self.radius
        area, second = math.pi * r * r, math.pi * r ** 4 / 4.0
        K, D = arm._kd
        link = np.arange(ne - 1) // e                     # link of each Voronoi point
        E = float(K[0]) * l / second

        class Rod(ea.BaseSystemCollection, ea.Constraints, ea.Forcing):
            pass

        class Couples(ea.NoForces):
            """Adds the plant's z-couples (world z = every element's d1), N·m."""

            def __init__(self, couple: np.ndarray):
                super().__init__()
                self.couple = couple

            def apply_torques(self, system, time=0.0) -> None:
                system.external_torques[0] += self.couple

        self.sim = Rod()
        rod = ea.CosseratRod.straight_rod(ne, np.array([-dl, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                                          np.array([0.0, 0.0, 1.0]), ne * dl, r,
                                          masses[0] / (area * l), youngs_modulus=E,
                                          shear_modulus=E / 3.0)
        rod.bend_matrix[0, 0, :] = K[link] * l            # about d1 = z: EI_j = K_jj l
        rod.bend_matrix[1, 1, :] = K[link] * l
        rod.shear_matrix[...] *= self.shear_stretch
        self.sim.append(rod)
        self.sim.constrain(rod).using(ea.FixedConstraint, constrained_position_idx=(0, 1),
                                      constrained_director_idx=(0,))
        self.couple = np.zeros(ne)                        # z-couples on the elements, N·m
        self.sim.add_forcing_to(rod).using(Couples, couple=self.couple)
        g = arm.model.gravity.linear
        if np.any(g):
            self.sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array(g))
        self.sim.finalize()
        self.rod, self.stepper, self.time = rod, PositionVerlet(), 0.0
        self.joint_nodes = 1 + e * np.arange(N + 1)       # joints 0 … N−1, then the tip
        # implicit joint-relative damping on ω_z of elements 1 … ne−1 (the stub is clamped)
        J = rod.mass_second_moment_of_inertia[0, 0, 1:].copy()
        L = np.zeros((ne - 1, ne - 1))
        for v, c in enumerate(e * D[link]):               # Voronoi v between elements v, v + 1
            b = v
            L[b, b] += c
            if v > 0:
                L[b - 1, b - 1] += c
                L[b - 1, b] -= c
                L[b, b - 1] -= c
        self.damp = np.linalg.solve(np.diag(J) + self.dt * L, np.diag(J))

    def _set_h(self, h: float) -> None:          # (re)build from the arm's K, D, mass; keep the shape
        kept = None if self.rod is None else [getattr(self.rod, a).copy() for a in STATE]
        self._build()
        if kept is not None:
            for a, x in zip(STATE, kept):
                getattr(self.rod, a)[...] = x

    def reset(self, q: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Back to the PRB pose (q, q̇) (default: the initial pose at rest), t = 0: every
        span straight along its link, nodes moving with the link."""
        super().reset(q, v)
        rod, e, N = self.rod, self.e, self.arm.n_links
        frac = np.arange(e) / e

        def nodes(qq):
            P = self.arm.points(qq)
            inner = (P[:-1, None, :] + frac[None, :, None] * (P[1:] - P[:-1])[:, None, :])
            return np.vstack([[-self.arm.link_length / e, 0.0, 0.0], inner.reshape(-1, 3), P[-1:]])

        eps = 1e-7
        rod.position_collection[...] = nodes(self.q).T
        rod.velocity_collection[...] = ((nodes(self.q + eps * self.v) -
                                         nodes(self.q - eps * self.v)) / (2 * eps)).T
        phi = np.concatenate([[0.0], np.repeat(np.cumsum(self.q), e)])
        c, s = np.cos(phi), np.sin(phi)
        Q = rod.director_collection
        Q[...] = 0.0
        Q[0, 2], Q[1, 0], Q[1, 1], Q[2, 0], Q[2, 1] = 1.0, s, -c, c, s   # d1 = z, d2 = d3 × d1
        rod.omega_collection[...] = 0.0
        rod.omega_collection[0] = np.concatenate([[0.0], np.repeat(np.cumsum(self.v), e)])
        self.time = 0.0

    # -- stepping -----------------------------------------------------------------------
    def step(self, tau: np.ndarray) -> None:
        """Advance the rod by ``h`` under the joint couples ``tau`` (N·m), then read the
        PRB-equivalent (q, q̇)."""
        e, N = self.e, self.arm.n_links
        self.couple[:] = 0.0
        self.couple[e * np.arange(N) + (e if self.spread else 1)] += tau
        self.couple[e * np.arange(N)] -= tau
        w = self.rod.omega_collection[0, 1:]
        for _ in range(self.nsub):
            self.time = self.stepper.step(self.sim, self.time, self.dt)
            w[:] = self.damp @ w
        self.q, self.v = self.prb_state()
        self.t += self.h
        self.steps += 1
        self.check()

    def prb_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) of the chords of the PRB spans, rad, rad/s (the module's mapping)."""
        x = self.rod.position_collection[:2, self.joint_nodes]
        xd = self.rod.velocity_collection[:2, self.joint_nodes]
        c, cd = np.diff(x, axis=1), np.diff(xd, axis=1)
        phi = np.arctan2(c[1], c[0])
        rate = (c[0] * cd[1] - c[1] * cd[0]) / np.einsum('ij,ij->j', c, c)
        dq = np.diff(np.concatenate([[0.0], phi]))
        return (dq + math.pi) % (2 * math.pi) - math.pi, np.diff(np.concatenate([[0.0], rate]))

    def tip(self) -> np.ndarray:
        """The rod's end in the base frame (x, y), m."""
        return self.rod.position_collection[:2, -1].copy()

    def energy(self) -> float:
        """Kinetic + elastic (bending, shear, stretch) energy of the rod, J."""
        r = self.rod
        r.compute_internal_forces_and_torques(self.time)       # the strains of this state
        return float(r.compute_translational_energy() + r.compute_rotational_energy() +
                     r.compute_bending_energy() + r.compute_shear_energy())


__all__ = ['ELASTICA_PARAMS', 'ElasticaPlant', 'auto_step']
