"""The arm's sensors: what the controller reads instead of the true joint state (no rclpy).

Every figure of the paper assumes the law (22)/(28) reads q and q̇ exactly. A real arm
measures them: encoders with a calibration offset and a finite resolution, a velocity
estimate with noise, and a transport delay. ``sensing.*`` is plant-only, like
``actuation.*`` (:data:`~soft_arm_sim.arm.arm_model.PLANT_NAMESPACES`): the simulator and
the offline runner measure the true state with it; the controller never knows it.

The measurement of state k (stamp k·period) is, with d = ``sensing.delay`` and
j = max(k − d, 0) the state sampled,

    q̃_k = Q(q_j + b + ν_j),   ṽ_k = q̇_j + μ_j,   Q(x) = δ·round(x / δ)   (δ = 0: Q(x) = x)

with b = ``sensing.bias_q``, δ = ``sensing.quantum_q`` and ν_j ~ N(0, σ_q² I),
μ_j ~ N(0, σ_v² I) (``sensing.noise_q``, ``sensing.noise_v``) white over j. The noise of
state j is drawn from a counter-based generator (Philox) keyed by ``sensing.seed`` with
counter j, so it depends on (seed, j) only: a state published twice, the offline runner and
the lockstep stack all measure the same numbers, whatever asked how often. ν and μ come
from one draw of 2n normals (ν first), so switching one of them on or off leaves the other
unchanged. With every ``sensing.*`` at zero the measurement is the true state itself (the
same arrays, no arithmetic).

``sensing.velocity: none`` reads the angles only; ``sensing.suite: tip_imu`` no joint at
all, a tip tracker and IMUs instead (:mod:`.sparse_sensing`). :meth:`Sensors.readings`
gives every sample of a state as :class:`~.sparse_sensing.Reading` (what a state
estimator fuses); :attr:`Sensors.exact` is exact full state (the controller may read it).
"""
from __future__ import annotations

from collections import deque

import numpy as np

from soft_arm_sim.config.params import Param, per_item, resolve
from soft_arm_sim.plant.sparse_sensing import SPARSE_PARAMS, Reading, SparseSensors

SENSING_PARAMS = [
    Param('sensing.noise_q', 0.0, 'std of the white Gaussian noise on each measured joint '
          'angle, rad (plant only)', lo=0.0, hi=1.0),
    Param('sensing.noise_v', 0.0, 'std of the white Gaussian noise on each measured joint '
          'velocity, rad/s (plant only)', lo=0.0, hi=100.0),
    Param('sensing.bias_q', [0.0], 'constant offset of the measured joint angles, rad: 1 '
          'value (all joints) or n (plant only)', lo=-1.0, hi=1.0),
    Param('sensing.quantum_q', 0.0, 'encoder resolution: measured angles are multiples of '
          'it, rad; 0: none (plant only)', lo=0.0, hi=1.0),
    Param('sensing.delay', 0, 'the measurement lags the true state by this many control '
          'periods (plant only)', lo=0, hi=1000),
    Param('sensing.seed', 0, 'seed of the measurement noise (the noise of state k depends '
          'on (seed, k) only)', lo=0, hi=2 ** 63 - 1),
] + SPARSE_PARAMS


def sensing_bias(params: dict | None, n: int) -> np.ndarray:
    """b (n,) of ``sensing.bias_q``; ConfigError naming the key for a wrong length."""
    return per_item(resolve(SENSING_PARAMS, params)['sensing.bias_q'], n, 'sensing.bias_q', 'n')


class Sensors:
    """Measures the true states of an n-joint arm (see the module docstring).

    Call :meth:`measure` with every state k in order (a repeated k is measured again, the
    same); it keeps the last d + 1 true states for the delay.

    Attributes
    ----------
    exact : bool
        Exact full state: every ``sensing.*`` is zero, the joints suite with velocities;
        :meth:`measure` returns its arguments.
    joints : bool
        The suite reads the joint angles (``sensing.suite: joints``).

    ``arm`` and ``period`` (s) are needed for ``sensing.suite: tip_imu`` only.
    """

    def __init__(self, n: int, params: dict | None = None, arm=None, period: float = 1e-3):
        p = resolve(SENSING_PARAMS, params)
        self.n = n
        self.joints = p['sensing.suite'] == 'joints'
        self.velocity = p['sensing.velocity'] == 'measured'
        self.sparse = None if self.joints else SparseSensors(arm, p, period)
        self.period_ns = period * 1e9
        self.noise_q, self.noise_v = p['sensing.noise_q'], p['sensing.noise_v']
        self.bias = sensing_bias(params, n)
        self.quantum, self.delay, self.seed = p['sensing.quantum_q'], p['sensing.delay'], \
            p['sensing.seed']
        self.noisy = self.noise_q > 0 or self.noise_v > 0
        self.exact = self.joints and self.velocity and not (
            self.noisy or self.quantum > 0 or self.delay or np.any(self.bias))
        self.history: deque = deque(maxlen=self.delay + 1)   # (k, q, q̇) true, k ascending
        self._bits = np.random.Philox(key=self.seed)
        self._gen = np.random.Generator(self._bits)
        self._state = self._bits.state           # a template: counter set per state

    def noise(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """(ν_j rad, μ_j rad/s), each (n,): the noise of state j, a function of (seed, j)."""
        state = self._state                     # Philox at counter (0, 0, j, 0), buffer empty
        state['state']['counter'] = np.array([0, 0, j, 0], dtype=np.uint64)
        state['buffer_pos'], state['has_uint32'] = 4, 0
        self._bits.state = state
        z = self._gen.standard_normal(2 * self.n)
        return self.noise_q * z[:self.n], self.noise_v * z[self.n:]

    def _sampled(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
        """(j, q_j, q̇_j): the true state the measurement of state k sees (delay d)."""
        if self.history and self.history[-1][0] == k:
            self.history.pop()                  # the same state again (republished)
        elif self.history and self.history[-1][0] > k:
            raise ValueError(f'state {k} measured after state {self.history[-1][0]}: the '
                             'states must come in order')
        self.history.append((k, q.copy(), v.copy()))
        j = max(k - self.delay, 0)
        for kk, qq, vv in self.history:
            if kk >= j:                         # j itself, or the oldest kept (k < d)
                return kk, qq, vv
        raise AssertionError('unreachable: the history holds state k')

    def measure(self, k: int, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q̃_k rad, ṽ_k rad/s): the joints' measurement of state k whose true state is
        (q, q̇); ṽ_k is None with ``sensing.velocity: none``, both are None for the
        ``tip_imu`` suite."""
        if self.exact:
            return q, v
        if not self.joints:
            return None, None
        j, qj, vj = self._sampled(k, q, v)
        qm = qj + self.bias
        vm = vj
        if self.noisy:
            nu, mu = self.noise(j)
            qm, vm = qm + nu, vj + mu
        if self.quantum > 0:
            qm = self.quantum * np.round(qm / self.quantum)
        return qm, (vm if self.velocity else None)

    def readings(self, k: int, q: np.ndarray, v: np.ndarray) -> list[Reading]:
        """Every sample delivered at state k (true state (q, q̇)): the joints' (stamped k),
        or the tip tracker's and the IMUs' (:class:`~.sparse_sensing.SparseSensors`)."""
        if self.sparse is not None:
            return self.sparse.readings(k, q, v)
        qm, vm = self.measure(k, q, v)
        return [Reading('joints', k, int(round(k * self.period_ns)), qm, vm)]


__all__ = ['Reading', 'SENSING_PARAMS', 'Sensors', 'sensing_bias']
