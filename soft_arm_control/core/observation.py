"""What each sensor sample says about the state x = (q, q̇): innovation, Jacobian, noise.

The measurement models of the state estimator (:mod:`.estimator`), one per
:class:`~soft_arm_sim.plant.sparse_sensing.Reading` kind, on the controller's model
(eq. (2) and the link frames of the same Pinocchio model), linearised at the prior:

* ``joints``: q̃ = q + ν, ṽ = q̇ + μ (H selects q, and q̇ unless angles only);
* ``tip``: x̃ = h(q) + ν, H = [J(q) 0];
* ``imu``: orientation R̃ = Exp(ν) R_l(q): innovation log(R̃ R̂ᵀ) (world frame),
  H = [J_ω(q) 0] with J_ω the link's angular Jacobian in the base frame; rate
  ω̃ = R_lᵀ J_ω q̇ + μ (the link's frame), H = [0 R_lᵀ J_ω] (the ∂/∂q of the rate, O(q̇),
  is left out of H, not of the innovation). The planar arm turns about z only: its IMU rows are z alone.

The noise variances are the sensors' datasheet (``sensing.*`` — the noise levels, the
encoder quantum as δ²/12; never a bias or delay, which a datasheet does not give).
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from soft_arm_sim.plant.sparse_sensing import imu_frames

FLOOR = 1e-14          # variance floor (a noise-free sensor): keeps S positive definite


class Observations:
    """The measurement models on ``model`` (Pinocchio, shared with the controller) with
    their own ``data``; ``arm`` gives the frames, ``p``: resolved ``sensing.*``."""

    def __init__(self, arm, model, data, p: dict):
        self.model, self.data, self.n, self.m = model, data, arm.n, arm.m
        self.tip_frame = arm.tip_frame
        self.links = {int(l): f for l, f in zip(p['sensing.imu_links'],
                                                imu_frames(arm, p['sensing.imu_links']))}
        r = self._r = 3 if arm.m == 3 else 1                          # turning axes
        self.rows = slice(0, 3) if arm.m == 3 else slice(2, 3)
        self.var = {
            'q': max(p['sensing.noise_q'] ** 2 + p['sensing.quantum_q'] ** 2 / 12.0, FLOOR),
            'v': max(p['sensing.noise_v'] ** 2, FLOOR),
            'tip': np.full(arm.m, max(p['sensing.noise_tip'] ** 2, FLOOR)),
            'imu': np.concatenate([np.full(r, max(p['sensing.noise_imu_angle'] ** 2, FLOOR)),
                                   np.full(r, max(p['sensing.noise_imu_rate'] ** 2, FLOOR))]),
        }
        self._at = None                        # the state the kinematics were computed at
        self._angles, self._all = np.arange(self.n), np.arange(2 * self.n)
        self._r_angles = np.full(self.n, self.var['q'])
        self._r_all = np.concatenate([self._r_angles, np.full(self.n, self.var['v'])])

    def _kinematics(self, x: np.ndarray) -> None:
        if self._at is not None and self._at is x:
            return
        q, v = x[:self.n], x[self.n:]
        pin.forwardKinematics(self.model, self.data, q, v)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        self._at = x

    def dim(self, reading) -> int:
        """The dimension of a reading's innovation."""
        if reading.kind == 'joints':
            return self.n if reading.b is None else 2 * self.n
        return self.m if reading.kind == 'tip' else 2 * self._r

    def block(self, reading, x: np.ndarray, out: np.ndarray | None = None):
        """(ν, H, r) of one reading at the prior x (2n): innovation (d,), Jacobian (d×2n,
        or the d indices of x it selects), noise variances (d,). ``out``: the d × 2n rows
        of H to fill (zero on entry; a tip / IMU reading), else they are allocated."""
        n = self.n
        if reading.kind == 'joints':                  # H selects: given as the indices
            if reading.b is None:
                return reading.a - x[:n], self._angles, self._r_angles
            return (np.concatenate([reading.a - x[:n], reading.b - x[n:]]), self._all,
                    self._r_all)
        self._kinematics(x)
        model, data = self.model, self.data
        H = np.zeros((self.dim(reading), 2 * n)) if out is None else out
        if reading.kind == 'tip':
            J = pin.getFrameJacobian(model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED)
            H[:, :n] = J[:self.m]
            return (reading.a - data.oMf[self.tip_frame].translation[:self.m], H,
                    self.var['tip'])
        fid = self.links[reading.link]
        R = data.oMf[fid].rotation
        Jw = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[3:]
        Rm = pin.Quaternion(np.asarray(reading.a, dtype=float)).normalized().matrix()
        rows, r = self.rows, self._r                  # (a slice: views, no copies)
        H[:r, :n] = Jw[rows]
        Jl = R.T[rows] @ Jw                           # the turning rows of Rᵀ J_ω
        H[r:, n:] = Jl
        nu = np.empty(2 * r)
        nu[:r] = pin.log3(Rm @ R.T)[rows]
        nu[r:] = np.asarray(reading.b)[rows] - Jl @ x[n:]
        return nu, H, self.var['imu']

    def stack(self, readings, x: np.ndarray):
        """(ν, H, r, kinds): every reading of one update at the prior x, stacked; H is an
        index array when every reading selects components of x (the joints), else
        d×2n (one array, each reading's rows filled in place)."""
        self._at = None
        dims = [self.dim(r) for r in readings]
        kinds = [(r.kind, d) for r, d in zip(readings, dims)]
        if len(readings) == 1:
            return (*self.block(readings[0], x), kinds)
        if all(r.kind == 'joints' for r in readings):
            blocks = [self.block(r, x) for r in readings]
            return (np.concatenate([b[0] for b in blocks]),
                    np.concatenate([b[1] for b in blocks]),
                    np.concatenate([b[2] for b in blocks]), kinds)
        H = np.zeros((sum(dims), 2 * self.n))
        nu, r = np.empty(H.shape[0]), np.empty(H.shape[0])
        at = 0
        for reading, d in zip(readings, dims):
            b = self.block(reading, x, H[at:at + d])
            nu[at:at + d], r[at:at + d] = b[0], b[2]
            if b[1].ndim == 1:                        # a joints reading among others
                H[np.arange(at, at + d), b[1]] = 1.0
            at += d
        return nu, H, r, kinds
