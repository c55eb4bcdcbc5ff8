"""Pseudo-rigid-body soft arm, eq. (1): B(q)q̈ + C(q,q̇)q̇ + G(q) + Kq + Dq̇ = τ.

The arm is built from its ``arm.*`` parameters into a URDF (:mod:`soft_arm_sim.arm.urdf`)
and from that URDF into a Pinocchio model: one model for the simulator, the
controller and ``robot_description``. The task is the tip position, eq. (2):
x = h(q) ∈ R^m (m = 2 planar: x, y; m = 3 spatial: x, y, z), in the base frame, m.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from soft_arm_sim.config.params import ConfigError, Param, check_spd, matrix_param, resolve
from soft_arm_sim.arm.urdf import arm_urdf, joint_names

#: The keys that set the chain's joints (their number and names): the plant and the
#: controller's model must agree on them (a plant-only value is a configuration error).
JOINT_KEYS = ('arm.type', 'arm.n_links', 'arm.bodies_per_link')

ARM_PARAMS = [
    Param('arm.type', 'planar', 'planar (Sec. IV) or spatial (Sec. V)', choices=('planar', 'spatial')),
    Param('arm.n_links', 20, 'number of rigid links N', lo=1, hi=500),
    Param('arm.link_length', 0.05, 'length of each link, m', lo=1e-4, hi=10.0),
    Param('arm.link_mass', 0.05, 'mass of each link (uniform thin rod), kg', lo=1e-6, hi=100.0),
    Param('arm.stiffness', [0.05], 'K, N·m/rad: 1 value (·I), n (diagonal) or n·n (full)'),
    Param('arm.damping', [0.005], 'D, N·m·s/rad: 1 value (·I), n (diagonal) or n·n (full)'),
    Param('arm.gravity', [0.0, 0.0, 0.0], 'gravity acceleration in the base frame, m/s²', length=3,
          lo=-100.0, hi=100.0),
    Param('arm.joint_order', 'pitch_first', 'spatial arm: which joint of a segment comes first',
          choices=('pitch_first', 'yaw_first')),
    Param('arm.link_radius', 0.01, 'link radius for visualisation only, m', lo=0.0, hi=1.0),
    Param('arm.bodies_per_link', 1, 'b: every link modelled as b rigid sub-bodies of l/b and '
          'm/b joined by b − 1 sub-joints (a PRB model of higher order: N b joints, each of '
          'stiffness b K_jj and damping b D_jj, in series K, D per link; τ_j of the synergies '
          'acts at every sub-joint of link j, a moment along the link)', lo=1, hi=50),
    Param('arm.link_inertia', 1.0, 'ι: each (sub-)body\'s rotational inertia about its centre '
          'in units of m l²/12 (1: a uniform thin rod; 3: half the mass at either end, a rod '
          'element lumped on its nodes; 3 (1 + r²/l²) with a circular section of radius r)',
          lo=1e-3, hi=1e3),
]

#: ``params[PLANT_KEY]``: ``{key: value}`` the simulated arm (plant) gets on top of the shared
#: parameters while the controller keeps its model — a model error made explicit.
PLANT_KEY = 'plant'
PLANT_NAMESPACES = ('arm', 'actuation', 'sensing', 'sim', 'synergy')


def plant_params(params: dict) -> dict:
    """The parameters the plant is built from: ``params`` with ``params['plant']`` on top."""
    extra = params.get(PLANT_KEY) or {}
    bad = sorted(k for k in extra if k.split('.')[0] not in PLANT_NAMESPACES)
    if bad:
        raise ConfigError(f'plant override(s) {", ".join(bad)}: only '
                          f'{", ".join(n + ".*" for n in PLANT_NAMESPACES)} keys describe the plant')
    return {**params, **extra}


def _diagonal(values, n: int, name: str, above: float) -> np.ndarray:
    """diag(values) (n values, each > ``above``), else ValueError naming ``name``."""
    v = np.asarray(values, dtype=float)
    if v.shape != (n,) or not np.all(v > above):
        raise ValueError(f'{name} must be {n} values > {above:g}, got {values}')
    return np.diag(v)


def _sub_joints(X: np.ndarray, coarse: np.ndarray, b: int, key: str) -> np.ndarray:
    """b X_jj on every sub-joint of joint j (b in series give X_jj): diagonal X only."""
    if np.count_nonzero(X - np.diag(np.diag(X))):
        raise ConfigError(f'{key}: arm.bodies_per_link > 1 needs a diagonal (1 or n values)')
    return np.diag(b * np.diag(X)[coarse])


@dataclass
class TaskTerms:
    """Everything one control tick needs at (q, q̇); B is factorised in ``arm.data``."""

    x: np.ndarray          # tip position h(q), m
    xdot: np.ndarray       # tip velocity J q̇, m/s
    J: np.ndarray          # task Jacobian ∂h/∂q, m×n, m/rad
    Jdot_qdot: np.ndarray  # J̇ q̇, m/s²
    nle: np.ndarray        # C(q,q̇)q̇ + G(q), N·m


class ArmModel:
    """The arm's dynamics through Pinocchio. Units: rad, rad/s, N·m, m."""

    def __init__(self, params: dict | None = None):
        p = resolve(ARM_PARAMS, params)
        self.params = p
        self.type = p['arm.type']
        b = self.bodies_per_link = p['arm.bodies_per_link']
        self.n_links = p['arm.n_links'] * b          # rigid bodies of the chain (N b)
        self.link_length = p['arm.link_length'] / b  # of each body, m
        self.length = p['arm.n_links'] * p['arm.link_length']
        self.joint_order = p['arm.joint_order']
        self.urdf = arm_urdf(self.type, self.n_links, self.link_length, p['arm.link_mass'] / b,
                             self.joint_order, p['arm.link_radius'], p['arm.link_inertia'])
        self.model = pin.buildModelFromXML(self.urdf)
        self.data = self.model.createData()
        self.n = self.model.nv
        self.m = 2 if self.type == 'planar' else 3
        self.joint_names = joint_names(self.type, self.n_links, self.joint_order)
        assert list(self.model.names)[1:] == self.joint_names, 'URDF joint order changed'
        per = 1 if self.type == 'planar' else 2                  # joints per body
        #: the PRB joint (of the N-link arm) each joint belongs to: its sub-joints share it
        self.coarse_joint = (np.arange(self.n) // (per * b)) * per + np.arange(self.n) % per
        nc = self.n // b
        K = check_spd(matrix_param(p['arm.stiffness'], nc, 'arm.stiffness'), 'arm.stiffness')
        D = check_spd(matrix_param(p['arm.damping'], nc, 'arm.damping'), 'arm.damping',
                      allow_zero=True)
        if b > 1:
            K, D = (_sub_joints(X, self.coarse_joint, b, key)
                    for X, key in ((K, 'arm.stiffness'), (D, 'arm.damping')))
        self._set_kd(K, D)
        g = np.asarray(p['arm.gravity'])
        if self.type == 'planar' and abs(g[2]) > 0:
            raise ConfigError('arm.gravity: the planar arm moves in the x-y plane; a z '
                              'component would act on no joint (use 0)')
        self.model.gravity = pin.Motion(g, np.zeros(3))
        self.tip_frame = self.model.getFrameId('tip')
        self._rows = slice(0, self.m)
        self._zero = np.zeros(self.n)
        self._link_frames = [self.model.getFrameId(f'link_{i}') for i in range(self.n_links)]
        #: joint index (in ``model``) carrying each link's inertia, base to tip
        self.link_joints = [j for j in range(1, self.model.njoints)
                            if self.model.inertias[j].mass > 0]
        assert len(self.link_joints) == self.n_links, 'one massive body per link expected'
        #: nominal dynamic parameters π_l (10 per link: m, m·c, I about the joint) as built
        self.link_params = np.array([self.model.inertias[j].toDynamicParameters()
                                     for j in self.link_joints])

    def _set_kd(self, K: np.ndarray, D: np.ndarray) -> None:
        self.K, self.D = K, D
        diagonal = not (np.count_nonzero(K - np.diag(np.diag(K))) or
                        np.count_nonzero(D - np.diag(np.diag(D))))
        self._kd = (np.diag(K).copy(), np.diag(D).copy()) if diagonal else None

    def set_dynamics(self, stiffness: np.ndarray | None = None, damping: np.ndarray | None = None,
                     link_scale: np.ndarray | None = None) -> None:
        """Change the dynamic constants of eq. (1) in place (the kinematics stay).

        ``stiffness`` K (positive) and ``damping`` D (non-negative): n values (diagonal,
        N·m/rad and N·m·s/rad); ``link_scale``: one factor per link (or one for all)
        multiplying the link's nominal mass, first and second moments
        (:attr:`link_params`) — a denser or lighter link of the same shape. Used by online
        identification to update a controller's model."""
        K = self.K if stiffness is None else _diagonal(stiffness, self.n, 'stiffness', 0.0)
        D = self.D if damping is None else _diagonal(damping, self.n, 'damping', -1e-300)
        self._set_kd(K, D)
        if link_scale is not None:
            scale = np.broadcast_to(np.asarray(link_scale, dtype=float), (self.n_links,))
            if not np.all(scale > 0):
                raise ValueError(f'link_scale must be positive, got {scale}')
            for j, pi, s in zip(self.link_joints, self.link_params, scale):
                self.model.inertias[j] = pin.Inertia.FromDynamicParameters(s * pi)

    # -- kinematics -----------------------------------------------------------------
    def tip(self, q: np.ndarray) -> np.ndarray:
        """x = h(q), eq. (2), m."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tip_frame].translation[self._rows].copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """J(q) = ∂h/∂q (m×n), eq. (2)."""
        Jf = pin.computeFrameJacobian(self.model, self.data, q, self.tip_frame,
                                      pin.LOCAL_WORLD_ALIGNED)
        return Jf[self._rows].copy()

    def jdot_qdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """J̇(q,q̇) q̇ (m,), the tip's classical acceleration at q̈ = 0, m/s²."""
        pin.forwardKinematics(self.model, self.data, q, v, self._zero)
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.tip_frame,
                                                pin.LOCAL_WORLD_ALIGNED)
        return acc.linear[self._rows].copy()

    def points(self, q: np.ndarray) -> np.ndarray:
        """Base, every joint and the tip in the base frame ((N+1)×3), m."""
        pin.framesForwardKinematics(self.model, self.data, q)
        pts = [np.zeros(3)] + [self.data.oMf[f].translation.copy() for f in self._link_frames[1:]]
        pts.append(self.data.oMf[self.tip_frame].translation.copy())
        return np.array(pts)

    # -- dynamics -------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """B(q) (n×n), symmetric positive definite, kg·m²."""
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def nle(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q,q̇)q̇ + G(q), N·m."""
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """G(q), N·m."""
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """C(q,q̇) with Ḃ − 2C skew-symmetric (Pinocchio's factorisation)."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def elastic(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """K q + D q̇ (N·m); elementwise when K and D are diagonal (the usual case)."""
        if self._kd is not None:
            return self._kd[0] * q + self._kd[1] * v
        return self.K @ q + self.D @ v

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ from eq. (1), rad/s²."""
        return pin.aba(self.model, self.data, q, v, tau - self.K @ q - self.D @ v).copy()

    def energy(self, q: np.ndarray, v: np.ndarray) -> tuple[float, float]:
        """(kinetic, potential) energy, J; potential = gravity + elastic ½qᵀKq."""
        kin = 0.5 * v @ self.mass_matrix(q) @ v
        grav = pin.computePotentialEnergy(self.model, self.data, q)
        return float(kin), float(grav + 0.5 * q @ self.K @ q)

    def task_terms(self, q: np.ndarray, v: np.ndarray, factorise: bool = True) -> TaskTerms:
        """x, ẋ, J, J̇q̇ and C q̇ + G at (q, q̇); B = crba(q) is computed (upper triangle in
        ``self.data.M``) and, with ``factorise``, left Cholesky-factorised in ``self.data``
        for :meth:`solve_B` (the fewest Pinocchio calls for one tick)."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q, v, self._zero)
        pin.updateFramePlacement(model, data, self.tip_frame)
        x = data.oMf[self.tip_frame].translation[self._rows].copy()
        xdot = pin.getFrameVelocity(model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED).linear
        jdq = pin.getFrameClassicalAcceleration(model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED)
        J = pin.computeFrameJacobian(model, data, q, self.tip_frame, pin.LOCAL_WORLD_ALIGNED)
        nle = pin.nonLinearEffects(model, data, q, v).copy()
        pin.crba(model, data, q)
        if factorise:
            pin.cholesky.decompose(model, data)
        return TaskTerms(x, xdot[self._rows].copy(), J[self._rows].copy(),
                         jdq.linear[self._rows].copy(), nle)

    def solve_B(self, rhs: np.ndarray) -> np.ndarray:
        """B⁻¹ rhs (vector or n×k) with the factorisation left by :meth:`task_terms`."""
        if rhs.ndim == 1:
            return pin.cholesky.solve(self.model, self.data, rhs)
        return np.column_stack([pin.cholesky.solve(self.model, self.data, np.ascontiguousarray(c))
                                for c in rhs.T])

    def rest_reach(self) -> float:
        """Distance from the base the tip can reach at most (arm length), m."""
        return self.length
