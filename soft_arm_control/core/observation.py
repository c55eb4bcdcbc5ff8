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
        self.rows = np.arange(3) if arm.m == 3 else np.array([2])     # turning axes
        r = len(self.rows)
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

    def block(self, reading, x: np.ndarray):
        """(ν, H, r) of one reading at the prior x (2n): innovation (d,), Jacobian (d×2n,
        or the d indices of x it selects), noise variances (d,)."""
        n = self.n
        if reading.kind == 'joints':                  # H selects: given as the indices
            if reading.b is None:
                return reading.a - x[:n], self._angles, self._r_angles
            return (np.concatenate([reading.a - x[:n], reading.b - x[n:]]), self._all,
                    self._r_all)
        self._kinematics(x)
        model, data = self.model, self.data
        if reading.kind == 'tip':
            J = pin.getFrameJacobian(model, data, self.tip_frame, pin.LOCAL_WORLD_ALIGNED)
            H = np.zeros((self.m, 2 * n))
            H[:, :n] = J[:self.m]
            return (reading.a - data.oMf[self.tip_frame].translation[:self.m], H,
                    self.var['tip'])
        fid = self.links[reading.link]
        R = data.oMf[fid].rotation
        Jw = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)[3:]
        Rm = pin.Quaternion(np.asarray(reading.a, dtype=float)).normalized().matrix()
        rows, r = self.rows, len(self.rows)
        Jl = R.T @ Jw
        H = np.zeros((2 * r, 2 * n))
        H[:r, :n] = Jw[rows]
        H[r:, n:] = Jl[rows]
        nu = np.concatenate([pin.log3(Rm @ R.T)[rows],
                             np.asarray(reading.b)[rows] - Jl[rows] @ x[n:]])
        return nu, H, self.var['imu']

    def stack(self, readings, x: np.ndarray):
        """(ν, H, r, kinds): every reading of one update at the prior x, stacked; H is an
        index array when every reading selects components of x (the joints), else
        d×2n."""
        self._at = None
        blocks = [self.block(r, x) for r in readings]
        kinds = [(r.kind, len(b[0])) for r, b in zip(readings, blocks)]
        if len(blocks) == 1:
            return (*blocks[0], kinds)
        if all(b[1].ndim == 1 for b in blocks):
            H = np.concatenate([b[1] for b in blocks])
        else:
            eye = np.eye(2 * self.n)
            H = np.vstack([eye[b[1]] if b[1].ndim == 1 else b[1] for b in blocks])
        return (np.concatenate([b[0] for b in blocks]), H,
                np.concatenate([b[2] for b in blocks]), kinds)
