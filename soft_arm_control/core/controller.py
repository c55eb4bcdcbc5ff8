"""Operational-space control through the dynamically consistent synergy projector.

The task-space law (22) with gravity (28),
    f = Λ(a_des) + η + J_B^{+T}(Kq + Dq̇ + G),  a_des = ẍ_d + K_d(ẋ_d − ẋ) + K_p(x_d − x),
mapped through the projector (19)/(20), σ = P_{S,B} Jᵀ f, τ = S σ, is computed without
Λ, η or any explicit inverse, using J_B^{+T} Jᵀ = I and (25):

    (J B⁻¹ S) σ = a_des − J̇q̇ + J B⁻¹ (C q̇ + G + K q + D q̇).

With B = crba(q) Cholesky-factorised (Pinocchio's sparse factorisation) and
Y = B⁻¹ Jᵀ (m solves), J B⁻¹ S = Yᵀ S and J B⁻¹ h = Yᵀ h. The closed loop is then the
linear task dynamics (26), ë + K_d ė + K_p e = 0, exactly — as long as condition (12),
rank(J B⁻¹ S) = m, holds.

Singularities. At the straight pose (q = 0, where the paper starts) J loses rank and so
does J B⁻¹ S. The m×m system is solved by damped least squares on its SVD,
σ = Σ v_i s_i/(s_i² + λ²) u_iᵀ b, with a damping that is zero when the matrix is well
conditioned and grows smoothly as it becomes singular (Nakamura & Hanafusa, Maciejewski):
λ² = (λ_max s_max)² (1 − (ρ/ρ_0)²) for ρ = s_min/s_max < ρ_0, else 0. σ stays bounded
through q = 0; away from singularities the law is exact.

Sampled data. The law is continuous; the loop is not: σ is computed at t_k and held
(zero-order hold) for the control period Δ while the arm's fast internal modes
(eig B⁻¹D ≈ 1.9·10³ s⁻¹ planar, ≈ 3.8·10⁵ s⁻¹ spatial) relax within that period, so the
instantaneous law moves the spatial tip centimetres off (26). With a hold Δ > 0
(``sampling.hold_s``; −1, the default: the control period 1/``sim.publish_rate_hz``) the
controller predicts the held period with the plant's own step map and solves for the σ
whose mean task acceleration over the hold equals that of the ideal loop (26) over the
same hold (:mod:`soft_arm_control.core.hold`); ``sampling.correct`` adds the Newton step
on the plant's own map there (gravity and inertia moving over the hold). With x⃛_d passed
(``jd``) the target over the hold is exact to O(Δ²). ``sampling.hold_s = 0`` gives the
paper's continuous law unchanged.

Reach. (27) leaves the 1 m arm's reach for ≈ 15 % of every period, where exact tracking
is impossible. The target's distance r from the base is saturated smoothly, r ↦ φ(r)
(identity up to R − w, then R − w + w·tanh((r − R + w)/w) < R, C² at the junction),
R = ``reach.clamp_ratio`` × arm length, w = ``reach.blend_m``; its velocity and
acceleration are mapped exactly (chain rule), so the controller tracks a C² reference
that stays in reach and eq. (26) holds for it. Targets beyond R − w are flagged. A target
closer to the base than ``reach.min_radius_m`` is pushed out radially to it (at rest) and
flagged too: it would fold the arm onto itself.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.config.params import Param, check_spd, matrix_param, resolve

from soft_arm_sim.arm.synergies import SYNERGY_PARAMS, Synergy

from soft_arm_control.core.hold import HeldPeriod, check_hold, check_horizon
from soft_arm_control.core.limits import LIMIT_PARAMS, Limits
from soft_arm_control.core.task_output import OUTPUT_PARAMS, task_output

CONTROL_PARAMS = [
    Param('gains.kp', [1.0], 'K_p, N/m per unit task mass (1/s²): 1, m or m·m values; must be '
          'symmetric positive definite (else refused)', lo=-1e6, hi=1e6),
    Param('gains.kd', [math.sqrt(2.0)], 'K_d, 1/s: 1, m or m·m values; must be symmetric '
          'positive definite (else refused)', lo=-1e6, hi=1e6),
    Param('singularity.ratio', 0.002, 'ρ_0: damping starts below s_min/s_max = ρ_0 of J B⁻¹ S',
          lo=0.0, hi=1.0),
    Param('singularity.damping', 0.01, 'λ_max / s_max: damping at the exact singularity',
          lo=0.0, hi=10.0),
    Param('reach.clamp_ratio', 0.995, 'R / arm length: targets are kept within radius R',
          lo=0.1, hi=1.0),
    Param('reach.blend_m', 0.02, 'width of the smooth (C²) saturation below R, m', lo=1e-4,
          hi=1.0),
    Param('reach.min_radius_m', 0.1, 'targets closer to the base than this are pushed out '
          'radially to it, at rest (flagged): a folded arm is no pose to track, m', lo=0.0,
          hi=10.0),
    Param('sampling.hold_s', -1.0, 'zero-order-hold period Δ of σ, s, predicted as in the '
          'module doc; -1: the control period 1/sim.publish_rate_hz; 0: the continuous law',
          lo=-1.0, hi=1.0),
    Param('sampling.correct', True, 'correct the frozen held-period prediction by the plant\'s '
          'own map at the first σ (one more aba and DLS solve per tick)'),
    Param('sampling.substeps', 1, 'prediction steps per plant step sim.step_s: 1, the plant\'s '
          'own step map; more: the continuous plant (sub-stepped frozen system, the correction '
          'at the middle of the hold), for plants of another engine', lo=1, hi=1000),
    Param('sampling.horizon_s', -1.0, 'bandwidth shaping: σ is solved for the predicted '
          'task velocity at this horizon H (σ held over it, recomputed every period), s; '
          '-1: the hold Δ (the one-period inversion); a whole number of plant steps ≥ Δ',
          lo=-1.0, hi=1.0),
    *LIMIT_PARAMS,
    *OUTPUT_PARAMS,
]

# The plant timing the held-period prediction needs (the simulator's own specs).
SIM_TIMING_PARAMS = [s for s in SIM_PARAMS
                     if s.key in ('sim.integrator', 'sim.step_s', 'sim.publish_rate_hz')]


@dataclass
class Command:
    """One tick's output. ``sigma`` is never NaN: a non-finite result gives zeros and
    ``finite = False``."""

    sigma: np.ndarray
    tau: np.ndarray
    x: np.ndarray            # the controlled output at the state (task.output: the tip h(q)), m
    x_target: np.ndarray     # the (possibly clamped) target used, m
    clamped: bool
    saturated: bool
    cond: float              # s_max/s_min of J B⁻¹ S (inf when singular)
    damping: float           # λ used, units of J B⁻¹ S
    finite: bool
    limited: bool = False    # the tip speed / acceleration limit shaped the command
    xdot: np.ndarray | None = None   # tip velocity J q̇ at the state, m/s
    v_target: np.ndarray | None = None   # the (possibly clamped) target velocity used, m/s


def gain_matrix(value, m: int, key: str) -> np.ndarray:
    return check_spd(matrix_param(value, m, key), key)


def reach_limits(p: dict, length_m: float) -> tuple[float, float]:
    """(R, w), m: the reach radius ``reach.clamp_ratio`` × arm length and the blend width
    ``reach.blend_m`` (at most R/2); targets up to R − w are tracked unmodified."""
    R = p['reach.clamp_ratio'] * length_m
    return R, min(p['reach.blend_m'], 0.5 * R)


class DampedSolve:
    """σ = V diag(w) Uᵀ rhs: the damped least-squares solve of one factorised A."""

    __slots__ = ('V', 'w', 'Ut')

    def __init__(self, V: np.ndarray, w: np.ndarray, Ut: np.ndarray):
        self.V, self.w, self.Ut = V, w, Ut

    def __call__(self, rhs: np.ndarray) -> np.ndarray:
        return self.V @ (self.w * (self.Ut @ rhs))


class SynergyController:
    """σ from (q, q̇) and (x_d, ẋ_d, ẍ_d), eqs. (19), (20), (22), (28)."""

    def __init__(self, arm: ArmModel, params: dict | None = None):
        p = resolve(CONTROL_PARAMS, params)
        self.arm = arm
        self.synergy = Synergy(arm, params)
        m = arm.m
        self.Kp = gain_matrix(p['gains.kp'], m, 'gains.kp')
        self.Kd = gain_matrix(p['gains.kd'], m, 'gains.kd')
        self.rho0 = p['singularity.ratio']
        self.lam_rel = p['singularity.damping']
        self.reach, self.blend = reach_limits(p, arm.length)
        self.limits = Limits(p)
        sim = resolve(SIM_PARAMS, params)
        self.hold_s = check_hold(p['sampling.hold_s'], sim['sim.publish_rate_hz'])
        horizon = check_horizon(p['sampling.horizon_s'], self.hold_s)
        self.held = (HeldPeriod(arm, horizon, sim['sim.step_s'], sim['sim.integrator'],
                                self.Kp, self.Kd, p['sampling.correct'],
                                p['sampling.substeps'])
                     if self.hold_s > 0 else None)
        self._c = None                                                 # W·B factor of the tick
        self.last_A: np.ndarray | None = None                          # the law's matrix, last tick
        self.min_radius = p['reach.min_radius_m']
        self.output = task_output(arm, p)                            # None: the tip
        self._zero = np.zeros(m)
        self.params = {**p, **resolve(SYNERGY_PARAMS, params),
                       **{s.key: sim[s.key] for s in SIM_TIMING_PARAMS}}

    def model_changed(self) -> None:
        """The model's K, D or link inertias were changed in place
        (:meth:`ArmModel.set_dynamics`): refresh what the law keeps of them."""
        if self.held is not None:
            self.held.model_changed()
        self._c = None

    # -- target --------------------------------------------------------------------
    def clamp(self, xd, vd, ad):
        """The target mapped into the reach sphere by :func:`saturate_radius`, and out of
        the ball of radius ``reach.min_radius_m`` around the base (at rest on its surface)."""
        r = math.sqrt(float(xd @ xd))
        if r < self.min_radius:
            u = xd / r if r > 0 else np.eye(len(xd))[0]
            return self.min_radius * u, self._zero, self._zero, True
        return saturate_radius(xd, vd, ad, self.reach, self.blend)

    # -- the law -------------------------------------------------------------------
    def solve(self, A: np.ndarray, b: np.ndarray):
        """Damped least-squares solution of A σ = b; returns (σ, cond, λ, dls), ``dls`` the
        same solve for another right-hand side (the factors of A reused), or None."""
        if not math.isfinite(A.sum() + b.sum()):               # NaN/inf anywhere
            return np.full(len(b), np.nan), math.inf, 0.0, None
        U, s, Vt, info = lapack.dgesvd(A)                     # m×m: LAPACK, no wrapper cost
        sl = s.tolist()
        smax, smin = sl[0], sl[-1]
        rho = smin / smax if smax > 0 else 0.0
        lam2 = 0.0
        if rho < self.rho0:
            lam2 = (self.lam_rel * smax) ** 2 * (1.0 - (rho / self.rho0) ** 2)
        if info != 0 or (lam2 == 0.0 and smin == 0.0):        # exactly singular, undamped
            return np.full(len(b), np.nan), math.inf, 0.0, None
        dls = DampedSolve(Vt.T, s / (s * s + lam2) if lam2 else 1.0 / s, U.T)
        cond = smax / smin if smin > 0 else math.inf
        return dls(b), cond, math.sqrt(lam2), dls

    def command(self, q: np.ndarray, v: np.ndarray, xd: np.ndarray,
                vd: np.ndarray | None = None, ad: np.ndarray | None = None,
                jd: np.ndarray | None = None) -> Command:
        """σ for the state (q rad, q̇ rad/s) and target (x_d m, ẋ_d m/s, ẍ_d m/s², and the
        jerk x⃛_d m/s³ if known: it only refines the held-period target, see the module doc)."""
        arm = self.arm
        vd = self._zero if vd is None else vd            # read only
        ad = self._zero if ad is None else ad
        xd, vd, ad, clamped = self.clamp(xd, vd, ad)
        t = arm.task_terms(q, v, factorise=self.held is None)
        if self.output is not None:                      # another output than the tip
            t = self.output.terms(t, q, v)
        S = self.synergy.matrix(t.J)
        if self.held is None:                            # the continuous law (20)/(25)
            h = t.nle + arm.elastic(q, v)                # C q̇ + G + K q + D q̇
            Y = arm.solve_B(t.J.T)                       # B⁻¹ Jᵀ, n×m
            A = Y.T @ S                                  # J B⁻¹ S, eq. (12)
            a_des, limited = self.limits.acceleration(self.Kp, self.Kd, xd - t.x, vd, t.xdot, ad)
            b = a_des - t.Jdot_qdot + Y.T @ h
        else:                                            # the held period, see hold.py
            A, b, limited = self._held_system(q, v, t, S, xd, vd, ad, None if clamped else jd)
        self.last_A = A                                  # for a late σ's make-up (control_loop)
        sigma, cond, lam, dls = self.solve(A, b)
        if self.held is not None and self.held.corrects and self._c is not None and \
                dls is not None:                                # else no factors to reuse
            da = self.held.correction(arm.data.M, t.J, S @ sigma, t.nle, sigma)
            if da is not None:                           # same A: reuse its factors
                sigma = dls(b - da)
        finite = math.isfinite(sigma.sum())
        if not finite:
            sigma = np.zeros(arm.m)
        sigma, saturated = self.limits.sigma(sigma, S)
        return Command(sigma, S @ sigma, t.x, xd, clamped, saturated, cond, lam, finite,
                       limited, t.xdot, vd)

    def _held_system(self, q, v, t, S, xd, vd, ad, jd):
        """(J P/Δ, rhs, limited) of :mod:`soft_arm_control.core.hold` at the tick's state,
        the commanded acceleration under :class:`~soft_arm_control.core.limits.Limits`."""
        held, M = self.held, self.arm.data.M
        c = self._c = held.factor(M)
        if c is None:
            m = self.arm.m
            return np.full((m, m), np.nan), np.full(m, np.nan), False
        G = held.system(c, M, t.J, q, v, t.xdot, t.nle, S)
        a, limited = self.limits.acceleration(held.Kp_hold, held.Kd_hold, xd - t.x, vd,
                                              t.xdot, ad)
        return G[:, 1:], held.rhs(a, jd, t.Jdot_qdot, G[:, 0]), limited

    def projector(self, q: np.ndarray) -> np.ndarray:
        """P_{S,B}(q) = (J B⁻¹ S)⁻¹ J B⁻¹, eq. (19) (for tests and analysis; k×n)."""
        J = self.arm.jacobian(q)
        B = self.arm.mass_matrix(q)
        S = self.synergy.matrix(J)
        JBinv = np.linalg.solve(B, J.T).T
        return np.linalg.solve(JBinv @ S, JBinv)


def saturate_radius(xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, R: float, w: float):
    """(x_c, ẋ_c, ẍ_c, flagged): x_c = φ(|x_d|) x_d/|x_d| with φ as in the module doc."""
    r = math.sqrt(float(xd @ xd))
    r0 = R - w
    if r <= r0:
        return xd, vd, ad, False
    th = math.tanh((r - r0) / w)
    phi, d1, d2 = r0 + w * th, 1.0 - th * th, -2.0 * th * (1.0 - th * th) / w
    u = xd / r
    rd = u @ vd                                   # ṙ
    ud = (vd - u * rd) / r                        # u̇
    rdd = ud @ vd + u @ ad                        # r̈
    udd = (ad - ud * rd - u * rdd) / r - (vd - u * rd) * rd / (r * r)
    xc = phi * u
    vc = d1 * rd * u + phi * ud
    ac = (d2 * rd * rd + d1 * rdd) * u + 2.0 * d1 * rd * ud + phi * udd
    return xc, vc, ac, True
