"""Sparse sensors of a soft arm: a tip tracker and IMUs along the body (no rclpy).

A soft body has no joints to put encoders on. ``sensing.suite: tip_imu`` gives the plant
what a real soft arm carries instead of the joint angles:

* a **tip tracker** (motion capture, an EM tracker): the tip position x = h(q), eq. (2),
  every 1/``sensing.tip_rate_hz`` s with white noise ``sensing.noise_tip`` (m) per axis,
  delivered ``sensing.tip_latency`` control periods after it was taken, stamped honestly
  with the time it was taken (the estimator applies it by that stamp);
* one **IMU** on each link of ``sensing.imu_links``: the link frame's orientation in the
  base frame, R̃ = Exp(ν) R (ν ~ N(0, ``sensing.noise_imu_angle``² I), rad, world frame),
  and its angular velocity in its own frame, ω̃ = ω + μ (``sensing.noise_imu_rate``, rad/s),
  every 1/``sensing.imu_rate_hz`` s.

Samples are taken at the control instants only (the plant has its state there), at the
states k with k·period a whole multiple of the sensor's period. Their noise is drawn like
the joints' (:mod:`.sensing`): Philox keyed by ``sensing.seed``, counter (0, 0, k, 1) for
the sparse sensors (the joints use (0, 0, k, 0)), one draw of m + 6·L normals (tip first,
then per IMU ν, μ), so it is a function of (seed, k) only.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from soft_arm_sim.config.params import ConfigError, Param
from soft_arm_sim.io.topics import IMU_LINKS

SPARSE_PARAMS = [
    Param('sensing.suite', 'joints', 'what the arm carries: joints (an encoder and a '
          'velocity estimate per joint) or tip_imu (a tip tracker and IMUs on '
          'sensing.imu_links, no joint angles) (plant only)', choices=('joints', 'tip_imu')),
    Param('sensing.velocity', 'measured', 'joints suite: measured (q and q̇ read) or none '
          '(angles only) (plant only)', choices=('measured', 'none')),
    Param('sensing.tip_rate_hz', 200.0, 'tip_imu: tip tracker rate, Hz (a whole number of '
          'control periods per sample)', lo=0.1, hi=1e5),
    Param('sensing.noise_tip', 1e-4, 'tip_imu: std of the tip tracker noise per axis, m',
          lo=0.0, hi=1.0),
    Param('sensing.tip_latency', 0, 'tip_imu: a tip sample arrives this many control '
          'periods after it was taken (stamped when taken)', lo=0, hi=1000),
    Param('sensing.imu_links', list(IMU_LINKS), 'tip_imu: links carrying an IMU (0: the '
          'first, at the base)', lo=0, hi=499),
    Param('sensing.imu_rate_hz', 1000.0, 'tip_imu: IMU rate, Hz (a whole number of control '
          'periods per sample)', lo=0.1, hi=1e5),
    Param('sensing.noise_imu_angle', 1e-3, 'tip_imu: std of the IMU orientation noise, rad',
          lo=0.0, hi=1.0),
    Param('sensing.noise_imu_rate', 1e-2, 'tip_imu: std of the IMU angular-rate noise, '
          'rad/s', lo=0.0, hi=100.0),
]


class Reading(NamedTuple):
    """One sensor sample taken at state ``k`` (stamp ``stamp`` ns, when it was taken).

    ``kind`` 'joints': ``a`` q̃ (n, rad), ``b`` ṽ (n, rad/s) or None (angles only);
    'tip': ``a`` x̃ (m, m); 'imu': ``a`` the orientation as a unit quaternion (x, y, z, w)
    of link ``link`` in the base frame, ``b`` ω̃ in the link's frame (3, rad/s)."""
    kind: str
    k: int
    stamp: int
    a: np.ndarray
    b: np.ndarray | None = None
    link: int = -1


def every(rate_hz: float, period_s: float, key: str) -> int:
    """Control periods per sample of a sensor at ``rate_hz``; ConfigError naming ``key``
    unless it is a whole number ≥ 1."""
    n = int(round(1.0 / (rate_hz * period_s)))
    if n < 1 or abs(n * rate_hz * period_s - 1.0) > 1e-6:
        raise ConfigError(f'{key} = {rate_hz} Hz: must be the control rate '
                          f'{1.0 / period_s:g} Hz divided by a whole number')
    return n


def imu_frames(arm, links) -> list[int]:
    """Pinocchio frame ids of the links ``links``; ConfigError naming
    ``sensing.imu_links`` for a link the arm does not have."""
    bad = [l for l in links if not 0 <= int(l) < arm.n_links]
    if bad:
        raise ConfigError(f'sensing.imu_links: link {bad[0]:g} is not on the arm: must be in '
                          f'[0, {arm.n_links - 1}]')
    return [arm.model.getFrameId(f'link_{int(l)}') for l in links]


class SparseSensors:
    """The tip tracker and the IMUs of the plant's ``arm`` (``p``: resolved ``sensing.*``,
    ``period`` s: the control period); :meth:`readings` gives those due at state k."""

    def __init__(self, arm, p: dict, period: float):
        self.arm, self.m = arm, arm.m
        self.links = [int(l) for l in p['sensing.imu_links']]
        self.frames = imu_frames(arm, self.links)
        self.tip_every = every(p['sensing.tip_rate_hz'], period, 'sensing.tip_rate_hz')
        self.imu_every = every(p['sensing.imu_rate_hz'], period, 'sensing.imu_rate_hz')
        self.latency = p['sensing.tip_latency']
        self.noise_tip = p['sensing.noise_tip']
        self.noise_angle, self.noise_rate = p['sensing.noise_imu_angle'], \
            p['sensing.noise_imu_rate']
        self.period_ns = period * 1e9
        self._bits = np.random.Philox(key=p['sensing.seed'])
        self._gen = np.random.Generator(self._bits)
        self._state = self._bits.state
        self._tips: dict[int, Reading] = {}      # tip samples taken, not yet delivered

    def noise(self, k: int) -> np.ndarray:
        """The m + 6 L standard normals of state k (a function of (seed, k) only)."""
        state = self._state
        state['state']['counter'] = np.array([0, 0, k, 1], dtype=np.uint64)
        state['buffer_pos'], state['has_uint32'] = 4, 0
        self._bits.state = state
        return self._gen.standard_normal(self.m + 6 * len(self.links))

    def schedule(self, k: int) -> tuple[int | None, bool]:
        """(the state whose tip sample is delivered at state k, or None; whether the IMUs
        are sampled at k): what state k's samples are (a lockstep estimator waits for them)."""
        j = k - self.latency
        return (j if j >= 0 and j % self.tip_every == 0 else None), k % self.imu_every == 0

    def readings(self, k: int, q: np.ndarray, v: np.ndarray) -> list[Reading]:
        """The samples delivered at state k whose true state is (q, q̇): IMUs taken now,
        the tip taken ``sensing.tip_latency`` states ago (the same however often asked)."""
        stamp = int(round(k * self.period_ns))
        tip_due, imu_due = k % self.tip_every == 0, k % self.imu_every == 0
        out: list[Reading] = []
        if not (tip_due or imu_due or self._tips):
            return out
        z = self.noise(k)
        model, data = self.arm.model, self.arm.data
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        if tip_due:
            x = data.oMf[self.arm.tip_frame].translation[:self.m] + self.noise_tip * z[:self.m]
            self._tips[k] = Reading('tip', k, stamp, x.copy())
        if imu_due:
            for i, (link, fid) in enumerate(zip(self.links, self.frames)):
                nu = z[self.m + 6 * i:self.m + 6 * i + 3] * self.noise_angle
                mu = z[self.m + 6 * i + 3:self.m + 6 * i + 6] * self.noise_rate
                R = pin.exp3(nu) @ data.oMf[fid].rotation
                w = pin.getFrameVelocity(model, data, fid, pin.LOCAL).angular + mu
                out.append(Reading('imu', k, stamp, pin.Quaternion(R).coeffs().copy(),
                                   w.copy(), link))
        due = self.schedule(k)[0]
        if due is not None:
            out.append(self._tips[due])
        for j in [j for j in self._tips if j < k - self.latency]:   # delivered (a state
            del self._tips[j]                             # republished gets it again)
        return out


__all__ = ['Reading', 'SPARSE_PARAMS', 'SparseSensors', 'every', 'imu_frames']
