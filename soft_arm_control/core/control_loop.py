"""The controller's loop without ROS: one state in, σ out.

:class:`ControllerLoop` is the one route of a state through the controller, shared by the
controller node (real time and lockstep) and the offline runner:

1. validation (:mod:`.state_check`: joint names and lengths, finiteness, a repeated stamp,
   plausibility against the last state) and the model's joint order;
2. ordering: a state stamped before the last accepted one starts a new time line (a
   restarted simulator: the target stream starts again);
3. target sync (:class:`~.target_sync.TargetStream`): the target at the state's stamp; with
   ``sync`` (lockstep) a state waits until its target is settled, so σ does not depend on
   message timing;
4. the law (:class:`~.adaptation.Adaptation`'s controller) under the safety
   :class:`~.supervisor.Supervisor`, whose level may replace the target (hold) or degrade
   the identification;
5. ``emit(answer)`` — the caller publishes σ here — then the identification's work for the
   state (:meth:`~.adaptation.Adaptation.observe`), which never delays σ.

Inputs return None or ``(reason, detail)`` (:data:`~.state_check.REASONS`): the caller
counts and warns. Messages for the user go to ``log(severity, text)``. No rclpy.
"""
from __future__ import annotations

import dataclasses
import time
from collections import deque
from typing import Callable, NamedTuple

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.plant.integrator import SIM_PARAMS
from soft_arm_sim.config.params import Param, resolve

from soft_arm_control.core.adaptation import Adaptation
from soft_arm_control.core.controller import Command
from soft_arm_control.core.state_check import JointOrder, Plausibility, check_state, \
    check_vector, stamp_order
from soft_arm_control.core.supervisor import LEVELS, SUPERVISOR_PARAMS, Supervisor
from soft_arm_control.core.target_sync import HOW, TARGET_PARAMS, TargetStream, continuous

#: The loop's own parameters (besides the law's, the identification's and the model's).
LOOP_PARAMS = TARGET_PARAMS + Plausibility.PARAMS + SUPERVISOR_PARAMS + [
    Param('identify_late_s', 5e-4, 'real time: a state answered this much later than usual '
          '(wall, s) gets no identification work (it waits for a later state), so that the '
          'next σ are not late too; 0: never wait. Lockstep always identifies', lo=0.0, hi=1.0),
]


class Answer(NamedTuple):
    """What a state got: its ``stamp`` (ns), the law's ``command``, the target asked for
    at the stamp ``xd`` (m) and ``vd`` (m/s, None: no feed-forward), ``how`` it was formed
    (:data:`~.target_sync.HOW`), the law's wall time ``compute_s`` and the supervisor's
    ``level`` (:data:`~.supervisor.LEVELS`; at ``hold`` the law tracks the held tip,
    ``command.x_target``, not ``xd``: errors are measured against what was asked)."""
    stamp: int
    command: Command
    xd: np.ndarray
    vd: np.ndarray | None
    how: str
    compute_s: float
    level: int


def _quiet(severity: str, text: str) -> None:
    """The default ``log``: nothing."""


class ControllerLoop:
    """See the module docstring. ``params``: the controller's parameters (model, law,
    identification, :data:`LOOP_PARAMS`); ``sync``: lockstep (wait for settled targets);
    ``buffer``: states and target samples kept while waiting; ``history``: the
    identification's decisions kept (None: all, as the offline runner's figures need; a
    node keeps none: its memory must not grow with the run)."""

    def __init__(self, arm: ArmModel, params: dict, sync: bool = False, buffer: int = 100,
                 log: Callable[[str, str], None] = _quiet, history: int | None = None):
        p = {**params, **resolve(LOOP_PARAMS + SIM_PARAMS, params)}
        self.arm, self.sync, self.buffer, self.log = arm, sync, buffer, log
        self.identify_late_s = p['identify_late_s'] if p['identify_late_s'] > 0 else float('inf')
        self.law = Adaptation(arm, p, history)
        ctrl = self.law.controller
        self.supervisor = Supervisor(p, ctrl.Kp, ctrl.Kd, self.law.enabled)
        self.targets = TargetStream(int(p['target_extrapolation_s'] * 1e9), buffer=buffer,
                                    jump_m=p['target_jump_m'])
        self.order = JointOrder(arm.joint_names)
        self.plausible = Plausibility.from_params(p)
        self.count = {'ticks': 0, 'nonfinite_sigma': 0, 'clamped': 0, 'limited': 0,
                      'saturated': 0, 'states_overflow': 0, 'late_periods_made_up': 0,
                      **{f'targets_{h}': 0 for h in HOW}}
        self.last_stamp: int | None = None
        self.initial_tip: np.ndarray | None = None   # x_d before the first target
        self.pending: deque = deque()                # sync: states waiting for their target
        self.new_params: dict | None = None          # mailbox: applied at the next state
        self._last_how = 'none'
        self._zero = np.zeros(arm.m)
        self._last_target = None                     # (t s, x_d, ẋ_d, ẍ_d) of the last state
        self._sent: deque = deque(maxlen=8)          # (S σ bytes, σ) of the latest answered
        self.behind = False                          # the caller skipped states before this one

    # -- inputs ----------------------------------------------------------------------
    def on_target(self, kind: str, stamp: int, frame: str, vec: np.ndarray, what: str,
                  emit, lag=None):
        """One target vector (``kind`` 'x', 'v' or 'a'; ``stamp`` ns; 3 values, m, m/s,
        m/s²); None or why it is refused. In sync mode, states it settles are answered."""
        bad = check_vector(frame, vec, what)
        if bad is not None:
            return bad
        self.targets.add(kind, stamp, vec[:self.arm.m])
        if self.sync:
            self._drain(emit, lag)
        return None

    def on_state(self, names, q: np.ndarray, v: np.ndarray, stamp: int,
                 effort: np.ndarray | None, emit, lag=None, skipped: int = 0):
        """One state (joint ``names``, q rad, q̇ rad/s, ``stamp`` ns, ``effort`` = S σ held
        over the period that ended at it, N·m, or None); None or why it is refused.
        Answered at once (or, in sync mode, once its target is settled): ``emit(Answer)``,
        then the identification's work; ``lag(stamp) -> s`` (real time: how much later than
        usual the state is answered) puts that work off beyond ``identify_late_s``;
        ``skipped``: older states the caller left unanswered to answer this newest one (a
        loop behind in real time: the supervisor holds one that stays behind)."""
        bad = check_state(self.order, names, q, v, stamp, self.last_stamp)
        if bad is not None:
            return bad
        perm = self.order.permutation(names)
        if perm is not None:
            q, v = q[perm], v[perm]
            effort = effort[perm] if effort is not None and effort.size == q.size else None
        bad = self.plausible.check(stamp, q, v)
        if bad is not None:
            return bad
        if stamp_order(stamp, self.last_stamp) == 'back':
            self.log('warning', 'state stamps started again: following the new time line')
            self.targets = TargetStream(self.targets.extrapolation_ns, buffer=self.buffer,
                                        jump_m=self.targets.jump_m)
            self.pending.clear()
        self.last_stamp = stamp
        if effort is not None and effort.size != q.size:
            effort = None                            # no τ: the previous σ is taken as held
        self.behind = skipped > 0
        self.pending.append((stamp, q, v, effort))
        if len(self.pending) > self.buffer:
            self.pending.popleft()
            self.count['states_overflow'] += 1
        self._drain(emit, lag)
        return None

    def set_params(self, values: dict) -> None:
        """New live parameters (gains, limits, target rule): from the next state on."""
        self.new_params = dict(values)
        self.targets.extrapolation_ns = int(values['target_extrapolation_s'] * 1e9)
        self.targets.jump_m = values['target_jump_m']

    # -- the step --------------------------------------------------------------------
    def _drain(self, emit, lag) -> None:
        while self.pending and (not self.sync or self.targets.settled(self.pending[0][0])):
            self._answer(*self.pending.popleft(), emit, lag)

    def _answer(self, stamp: int, q, v, effort, emit, lag) -> None:
        law, sup = self.law, self.supervisor
        if self.new_params is not None:
            law.params.update(self.new_params)
            law.apply(law.x, rebuild=True)
            sup.set_gains(law.controller.Kp, law.controller.Kd)
            self.new_params = None
        xd, vd, ad, how = self.targets.at(stamp)
        self.count[f'targets_{how}'] += 1
        if how == 'stale' and self._last_how != 'stale':
            self.log('warning', 'target stream stale: holding its last position')
        self._last_how = how
        if xd is None:
            if self.initial_tip is None:
                self.initial_tip = self.arm.tip(q)
                self.log('info', f'no target yet: holding the tip at {self.initial_tip} m')
            xd = self.initial_tip
        self._new_transient(stamp * 1e-9, xd, vd, ad, self.targets.source)
        t0 = time.perf_counter()
        missed = self._missed(q, effort)
        if missed is not None:                        # the last period held an older σ
            ad = missed if ad is None else ad + missed
        cmd = law.controller.command(q, v, xd, vd, ad)
        if sup.level == 3:                            # the passive hold replaces the law
            sigma = sup.hold_sigma(v)
            sigma, sat = law.controller.limits.sigma(sigma, law.controller.synergy.matrix(
                self.arm.jacobian(q) if law.controller.synergy.state_dependent else None))
            cmd = dataclasses.replace(cmd, sigma=sigma, saturated=sat, x_target=sup.hold_x,
                                      finite=bool(np.all(np.isfinite(sigma))))
            if not cmd.finite:
                cmd = dataclasses.replace(cmd, sigma=np.zeros_like(sigma))
        compute = time.perf_counter() - t0
        syn = law.controller.synergy
        if not syn.state_dependent:                   # S σ as the simulator reports it
            self._sent.append(((syn.nominal(None) @ cmd.sigma).tobytes(), cmd.sigma))
        self._count(cmd)
        emit(Answer(stamp, cmd, xd, vd, how, compute, sup.level))
        behind = float(lag(stamp)) if lag is not None else 0.0
        refits, late = law.refits, self.behind
        law.observe(stamp * 1e-9, q, v, cmd.sigma, effort, behind > self.identify_late_s)
        entered = sup.check(stamp * 1e-9, q, v, cmd, law.enabled and law.health()['alarm'],
                            law.refits > refits, late)
        if entered is not None:
            self._degrade(entered, stamp)

    def _missed(self, q: np.ndarray, effort: np.ndarray | None) -> np.ndarray | None:
        """The mean tip acceleration the last period missed, m/s², when it held an older σ
        than the one answered (a σ that came late: the plant keeps the previous one, and the
        state's ``effort`` says which): A (σ_answered − σ_held), A the law's matrix at the
        state σ_answered was computed for (J P/Δ of the held period, :mod:`.hold`; J B⁻¹ S
        for the continuous law), added to the next period's commanded acceleration so that
        the tip's velocity is made up in one period instead of decaying along (26). None
        when the period held the σ answered, or a τ that none of the recent σ gave (a
        watchdog zero, a reset, a σ by hand: nothing to make up; a state-dependent S is not
        followed)."""
        sent = self._sent
        A = self.law.controller.last_A
        if effort is None or not sent or A is None:
            return None
        raw = effort.tobytes()
        if raw == sent[-1][0]:
            return None
        held = next((sigma for b, sigma in list(sent)[:-1] if b == raw), None)
        if held is None:
            return None
        missed = A @ (sent[-1][1] - held)
        if not np.all(np.isfinite(missed)):
            return None
        self.count['late_periods_made_up'] += 1
        return missed

    def _new_transient(self, t: float, xd, vd, ad, source) -> None:
        """Restart the supervisor's ideal (26) where the target jumps from the last state's
        (:func:`~.target_sync.continuous`: a step, a new manual target, a stale stream).
        Two states whose targets come from one piece (``source``: one interpolated span,
        one sample carried) are continuous by construction: not checked again."""
        z = self._zero if vd is None else vd, self._zero if ad is None else ad
        last, self._last_target = self._last_target, (t, xd, *z, source)
        if last is not None and (source != last[4] or source[0] == 'exact') and \
                not continuous(t - last[0], *last[1:4], xd, *z, self.targets.jump_m):
            self.supervisor.reset()

    def _count(self, cmd: Command) -> None:
        c = self.count
        c['ticks'] += 1
        c['clamped'] += bool(cmd.clamped)
        c['limited'] += bool(cmd.limited)
        c['saturated'] += bool(cmd.saturated)
        if not cmd.finite:
            c['nonfinite_sigma'] += 1
            self.log('error', 'non-finite σ: publishing zeros')

    def _degrade(self, level: int, stamp: int) -> None:
        """Apply the supervisor's new level to the identification (see :mod:`.supervisor`)."""
        law, sup = self.law, self.supervisor
        if law.enabled and level in (1, 3):
            law.freeze(f'supervisor: {sup.reason}')
        if law.enabled and level >= 2:
            law.revert()                             # the nominal model, the data dropped
        if level == 3:
            sup.hold(law.arm, law.controller.synergy, sup.hold_q)
        text = (f'supervisor: {LEVELS[level]} at t = {stamp * 1e-9:.3f} s ({sup.reason})'
                + (f', holding the tip at {np.round(sup.hold_x, 4)} m' if level == 3 else ''))
        self.log('info' if sup.reason == 'recovered' else 'error', text)

    def values(self) -> dict:
        """Counters of the loop, the supervisor and the identification (/diagnostics)."""
        vals = {k: v for k, v in self.count.items() if k != 'clamped'}
        vals['clamped_fraction'] = self.count['clamped'] / max(self.count['ticks'], 1)
        vals.update(self.supervisor.values())
        vals.update({f'adaptation.{k}': v for k, v in self.law.estimates().items()})
        return vals
