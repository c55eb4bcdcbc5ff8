"""The simulator's control-period loop without ROS: state k, σ applied, period integrated.

One object owns the plant and is driven by one thread (the real-time loop thread, or the
executor in lockstep / timer pacing). The ROS shell publishes state k, hands over each σ
(:meth:`SimLoop.command`) and, at state k's deadline or once its σ is in (lockstep), asks
for the next state (:meth:`SimLoop.next_state`). Requests from other threads (a reset from
the service) go through a one-slot mailbox that only the loop's own thread empties.

Stamps are t_k = k·period from the integer k (never wall time); a reset puts the arm back
to its initial pose at rest but k keeps counting, so stamps never go back. State k goes out
as the sensors measure it (:meth:`SimLoop.measured`, :mod:`soft_arm_sim.plant.sensing`);
the plant keeps the true one.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from soft_arm_sim.arm.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.plant.engines import ENGINE_PARAMS, make_plant
from soft_arm_sim.plant.integrator import SIM_PARAMS, Divergence, Plant
from soft_arm_sim.config.params import ConfigError, Param
from soft_arm_sim.plant.late_sigma import LateSigma
from soft_arm_sim.plant.sensing import SENSING_PARAMS, Sensors
from soft_arm_sim.arm.synergies import ACTUATION_PARAMS, SYNERGY_PARAMS, Synergy, \
    actuation_gain

LOOP_PARAMS = [
    Param('max_steps', 0, 'stop (exit 0) after this many states; 0: run forever', lo=0),
    Param('duration_s', 0.0, 'stop after this much simulated time, s (max_steps wins); 0: '
          'forever', lo=0.0),
]
#: every parameter of :func:`plant_loop`: the simulated arm, its actuation and sensors, the run
PLANT_LOOP_PARAMS = ARM_PARAMS + SIM_PARAMS + ENGINE_PARAMS + SYNERGY_PARAMS + \
    ACTUATION_PARAMS + SENSING_PARAMS + LOOP_PARAMS


def substeps_of(period_s: float, step_s: float) -> int:
    """Plant steps per control period; ConfigError unless the period is a whole number of
    them (``sim.publish_rate_hz`` against ``sim.step_s``)."""
    n = int(round(period_s / step_s))
    if n < 1 or abs(n * step_s - period_s) > 1e-9:
        raise ConfigError(f'sim.publish_rate_hz: the control period {period_s} s must be a '
                          f'whole number of plant steps sim.step_s = {step_s} s')
    return n


class SimLoop:
    """The plant under a zero-order hold of τ = S σ, advanced one control period at a time.

    Attributes
    ----------
    k : int
        Index of the current state (stamp k·period).
    tau : ndarray
        τ applied from now on, N·m (eq. (20): τ = S diag(g) σ with the plant's actuation
        error g).
    tau_held : ndarray
        τ commanded over the period that ended at state k, S σ without the hidden g
        (published as ``effort``: it tells which σ was held, see
        :mod:`soft_arm_control.core.applied_sigma`).
    sensors : Sensors
        What measures state k (exact unless ``sensing.*`` says otherwise).
    """

    def __init__(self, plant: Plant, synergy: Synergy, max_steps: int = 0,
                 duration_s: float = 0.0, sensors: Sensors | None = None,
                 late: LateSigma | None = None):
        self.plant, self.synergy, self.arm = plant, synergy, plant.arm
        self.sensors = sensors or Sensors(self.arm.n)
        self.late = late or LateSigma()
        self._late_sigma: np.ndarray | None = None   # σ of a late period: from the next one
        self.period = 1.0 / plant.publish_rate_hz
        self.substeps = substeps_of(self.period, plant.h)
        self.max_steps = max_steps or int(round(duration_s / self.period))   # 0: forever
        self.k = 0
        self.published = 0           # states published (max_steps counts these)
        self.sigma = np.zeros(self.arm.m)
        self.tau = np.zeros(self.arm.n)
        self.tau_cmd = np.zeros(self.arm.n)
        self.tau_held = np.zeros(self.arm.n)
        self.period_done = False     # the period after state k is integrated already
        self.requests: deque = deque(maxlen=1)      # mailbox: 'reset' from another thread

    def tip(self) -> np.ndarray:
        """The true tip of state k, m: the plant's own (h(q) of a PRB chain, a rod's end)."""
        return self.plant.tip()

    def stamp_ns(self, k: int | None = None) -> int:
        """Stamp of state k (default: the current one), ns, rounded from k·period."""
        return int(round((self.k if k is None else k) * self.period * 1e9))

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """(q̃, ṽ) of state k as the sensors read it, rad, rad/s: the same however often
        asked (a republished state); the true state itself when sensing is exact."""
        return self.sensors.measure(self.k, self.plant.q, self.plant.v)

    def readings(self) -> list:
        """Every sensor sample delivered at state k (:meth:`Sensors.readings`)."""
        return self.sensors.readings(self.k, self.plant.q, self.plant.v)

    def command(self, sigma: np.ndarray) -> None:
        """Apply σ from now on: τ = S σ (S = J(q)ᵀ at the current state for ``identity``);
        in a period made late on purpose (:mod:`.late_sigma`) only from the next period on."""
        if self._late_sigma is None and not self.period_done and self.late.late(self.k):
            self._late_sigma = sigma
            self.late.count += 1
            return
        self._apply(sigma)

    def _apply(self, sigma: np.ndarray) -> None:
        self.sigma = sigma
        J = self.arm.jacobian(self.plant.q) if self.synergy.state_dependent else None
        self.tau = self.synergy.matrix(J) @ sigma
        self.tau_cmd = self.synergy.nominal(J) @ sigma

    def zero(self) -> None:
        """σ = 0 (the watchdog)."""
        self.sigma, self.tau = np.zeros(self.arm.m), np.zeros(self.arm.n)
        self.tau_cmd = np.zeros(self.arm.n)

    def integrate_period(self) -> None:
        """Integrate the period after state k under the held τ, once (a σ in early gets
        its period integrated at once, so the next state goes out at its deadline).
        Raises :class:`~soft_arm_sim.plant.integrator.Divergence`."""
        if self.period_done or self.requests:
            return
        for _ in range(self.substeps):
            self.plant.step(self.tau)
        self.tau_held = self.tau_cmd.copy()
        self.period_done = True

    def next_state(self) -> bool:
        """Close period k (integrate it unless done, or reset if asked), k ← k + 1; False
        once ``max_steps`` states have been published (the run is over)."""
        if self.requests and self.requests.popleft() == 'reset':
            self.plant.reset()
            self.zero()
            self._late_sigma = None
            self.tau_held = self.tau_cmd.copy()
        else:
            self.integrate_period()
        self.period_done = False
        self.k += 1
        if self._late_sigma is not None:              # the late σ arrives in this period
            self._apply(self._late_sigma)
            self._late_sigma = None
        return not (self.max_steps and self.published >= self.max_steps)

    def mark_published(self) -> None:
        self.published += 1

    def request_reset(self) -> None:
        """From any thread: the next state is the initial pose at rest."""
        self.requests.append('reset')


def plant_loop(params: dict) -> SimLoop:
    """The simulated arm of ``params`` (:data:`PLANT_LOOP_PARAMS`): its model integrated by
    ``sim.engine`` (:mod:`soft_arm_sim.plant.engines`), τ = S diag(g) σ with the actuation
    error g (eq. (20)), its sensors, the run length."""
    arm = ArmModel(params)
    synergy = Synergy(arm, params)
    synergy.set_gain(actuation_gain(params, arm.m))
    plant = make_plant(arm, params)
    return SimLoop(plant, synergy, params.get('max_steps', 0), params.get('duration_s', 0.0),
                   Sensors(arm.n, params, arm, 1.0 / plant.publish_rate_hz), LateSigma(params))


__all__ = ['Divergence', 'LOOP_PARAMS', 'PLANT_LOOP_PARAMS', 'SimLoop', 'plant_loop',
           'substeps_of']
