"""Which estimate the identification may put into the controller's model (no ROS).

An estimate is a *candidate* when it is solved; it is applied at the next refit only if

1. it is finite with positive synergy gains;
2. the data gained for it move it: the information of the samples added since the last
   solve, in the direction of the change δ = x_c − x_in force, weighs the change at
   least ``adaptation.min_excitation`` times as much as the prior does,
   δᵀ Φ_new δ ≥ min_excitation · γ |δ|² (a static hold gives no information about D or
   the inertia: the identification freezes instead of drifting towards the prior as the
   data are forgotten);
3. it predicts the samples that arrived *after* its fit better than the model in force
   and no worse than the nominal model — held-out validation scored by
   s(x) = Σ (Z x − b)ᵀ (A x − b), whose expectation is the noise-free squared residual
   (the noise of A and of its instrument Z are independent) —
   s(x_c) ≤ ``adaptation.validation_ratio`` · s(x_in force), and significantly so: over
   at least two held-out windows, the mean difference d_i = s_i(x_c) − s_i(x_f) is
   below zero by as many standard errors as Student's t with n − 1 degrees of freedom
   needs for the one-sided level of ``adaptation.validation_z`` normal ones (a paired
   test: an estimate fitted to noise does not predict new noise, so it is not applied);
4. the change of any parameter is at most ``adaptation.max_step`` (relative to nominal):
   a larger change is shortened along its direction before validation (a trust region);
5. the model in force leaves something to explain: its plain held-out residual is above
   the rows' own accuracy, Σ |A x_in force − b|² > ``adaptation.residual_floor``² · Σ |b|²
   (the quadrature of the windows and the plant's integrator leave a relative residual of
   ~5·10⁻⁶ on the exact spatial arm; a candidate that explains *that* moves weakly
   determined parameters — single link densities — for nothing). The plain residual, not
   s: s is not a square (Z ≠ A by the instrument's one-period shift) and near an exact
   model its sign is arbitrary.

Each refusal is counted by reason. :meth:`EstimateGate.health` is the supervisor's view.
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from soft_arm_sim.config.params import Param

GATE_PARAMS = [
    Param('adaptation.max_step', 0.1, 'largest change of any estimate per applied refit, '
          'relative to nominal (damping where nominal D = 0: N·m·s/rad)', lo=1e-6, hi=100.0),
    Param('adaptation.validation_ratio', 1.0, 'apply an estimate only if its residual on '
          'the samples after its fit is at most this times that of the model in force',
          lo=0.0, hi=1.0),
    Param('adaptation.validation_z', 4.0, 'significance of the held-out improvement, in '
          'normal standard errors (one-sided level; Student\'s t over the held-out windows)',
          lo=0.0, hi=10.0),
    Param('adaptation.validation_window_s', 0.01, 'length of each held-out window (disjoint; '
          'during the start-up each node\'s), s', lo=1e-4, hi=100.0),
    Param('adaptation.validation_s', 2.0, 'a candidate not significantly better than the '
          'model in force after this long on the data after its fit is refused, s',
          lo=0.0, hi=1e6),
    Param('adaptation.residual_floor', 3e-5, 'apply an estimate only if the model in force '
          'misses the held-out data by more than this relative residual '
          '(sqrt(s(x_in force) / sum |b|^2)): below it, it is exact to the rows\' accuracy',
          lo=0.0, hi=1.0),
    Param('adaptation.min_excitation', 100.0, 'apply an estimate only if the new data weigh '
          'its change at least this times as much as the prior (information / prior '
          'weight in the direction of the change)', lo=0.0, hi=1e12),
]
WAIT = object()           # decide(): more held-out evidence needed
MIN_SAMPLES = 3           # held-out windows before any decision
ALARM_RATIO = 2.0         # in force scoring this much worse than nominal: the supervisor's alarm
REASONS = ('rejected_invalid', 'rejected_unexcited', 'rejected_validation', 'rejected_frozen',
           'rejected_explained')


class EstimateGate:
    """Candidate, held-out scores, excitation and freeze state of one identification.

    Parameters
    ----------
    x0 : ndarray
        The nominal estimate.
    gamma : float
        Prior weight (N²·m²).
    max_step, ratio, z, min_excitation, patience, floor : float
        ``adaptation.max_step``, ``adaptation.validation_ratio``, ``adaptation.validation_z``,
        ``adaptation.min_excitation``, ``adaptation.validation_s`` (s),
        ``adaptation.residual_floor``.
    """

    def __init__(self, x0: np.ndarray, gamma: float, max_step: float, ratio: float, z: float,
                 min_excitation: float, patience: float, floor: float = 0.0):
        self.x0, self.gamma, self.step, self.ratio, self.z = x0, gamma, max_step, ratio, z
        self.floor2 = floor * floor
        self.patience, self._since = patience, 0.0
        self._crit: dict[int, float] = {}
        self.min_exc = min_excitation
        self.count = {k: 0 for k in REASONS}
        self.count['step_limited'] = 0
        self.frozen, self.reason = False, ''
        self.candidate = None
        self.excitation = float('nan')        # of the current candidate
        self.last_ratio = float('nan')        # s(x_c) / s(x in force) at the last decision
        self.alarm = False                    # see health()
        self.last_jump = 0.0                  # max |Δx| of the last change applied
        self._new = np.zeros((x0.size, x0.size))
        self._scores = np.zeros(7)    # s(cand.), s(in force), s(nominal), Σd, Σd², Σ|b|², Σ|A x_f − b|²
        self._n = 0

    def gained(self, ZA: np.ndarray) -> None:
        """The ZᵀA of a sample just added to the fit (the information gained)."""
        self._new += ZA

    def observe(self, A: np.ndarray, Z: np.ndarray, b: np.ndarray, x_force: np.ndarray) -> None:
        """A held-out sample (a window after the candidate's fit: A, Z, b)."""
        if self.candidate is not None:
            s = [float((Z @ x - b) @ (A @ x - b)) for x in (self.candidate, x_force, self.x0)]
            d = s[0] - s[1]
            r = A @ x_force - b
            self._scores += (*s, d, d * d, float(b @ b), float(r @ r))
            self._n += 1

    def decide(self, t: float):
        """At a refit: the candidate if it passes (module doc); None if it fails —
        significantly worse than the model in force, or not significantly better within
        ``validation_s``; else :data:`WAIT` (a candidate is not replaced before its
        decision)."""
        x = self.candidate
        if x is None:
            return None
        sc, sf, s0, sd, sd2, bb, rf = self._scores
        n = self._n
        mean = sd / n if n else 0.0
        sem = np.sqrt(max(sd2 / n - mean ** 2, 0.0) / (n - 1)) if n > 1 else np.inf
        self.last_ratio = sc / sf if sf > 0 else float('nan')
        # the supervisor's alarm: the model in force explains new data far worse than nominal
        self.alarm = bool(n >= MIN_SAMPLES and s0 > 0 and sf > ALARM_RATIO * s0)
        crit = self._critical(n)
        better = (n >= MIN_SAMPLES and mean < -crit * sem and sc <= s0
                  and (sc <= self.ratio * sf if sf > 0 else sc < sf))
        if self.frozen:
            why = 'rejected_frozen'
        elif self.excitation < self.min_exc:
            why = 'rejected_unexcited'
        elif n >= MIN_SAMPLES and rf <= self.floor2 * bb:
            why = 'rejected_explained'      # the model in force is exact to the rows' accuracy
        elif better:
            self.candidate = None
            return x
        elif n < MIN_SAMPLES or (mean <= crit * sem and t - self._since < self.patience):
            return WAIT                       # not decided either way: more held-out windows
        else:
            why = 'rejected_validation'
        self.candidate = None
        self.count[why] += 1
        return None

    def _critical(self, n: int) -> float:
        """Student's t quantile with n − 1 degrees of freedom at the one-sided level of
        ``validation_z`` normal standard errors (few windows: a wider margin)."""
        if n < 2:
            return np.inf
        if n not in self._crit:
            self._crit[n] = float(stats.t.ppf(stats.norm.cdf(self.z), n - 1))
        return self._crit[n]

    def propose(self, x_hat: np.ndarray, x_force: np.ndarray, valid: bool,
                t: float = 0.0) -> None:
        """A new estimate solved from the data so far: shortened to ``max_step`` around
        the model in force, its excitation measured, scored from the next sample on."""
        info, self._new = 0.5 * (self._new + self._new.T), np.zeros_like(self._new)
        self._scores[:] = 0.0
        self._n, self._since = 0, t
        if not valid:
            self.count['rejected_invalid'] += 1
            return
        d = x_hat - x_force
        big = float(np.max(np.abs(d)))
        if big > self.step:                   # along the same direction: a shorter step
            self.count['step_limited'] += 1
            d *= self.step / big
        dd = float(d @ d)
        if dd == 0.0:
            return
        self.excitation = float(d @ info @ d) / (self.gamma * dd) if self.gamma > 0 else np.inf
        self.candidate = x_force + d

    def applied(self, x_old: np.ndarray, x_new: np.ndarray) -> None:
        self.last_jump = float(np.max(np.abs(x_new - x_old)))

    def health(self) -> dict:
        """Last validation ratio, last jump, frozen flag and reason, excitation, and the
        alarm: at the last decision the model in force scored worse than
        :data:`ALARM_RATIO` × the nominal model on the held-out data."""
        return {'frozen': self.frozen, 'freeze_reason': self.reason, 'alarm': self.alarm,
                'validation_ratio': self.last_ratio, 'last_jump': self.last_jump,
                'excitation': self.excitation}


class HeldOut:
    """Joins the sub-windows after a fit into disjoint held-out windows of ``window_s``."""

    def __init__(self, window_s: float):
        self.window, self.acc = window_s, None

    def add(self, sample: tuple, close: bool = False):
        """A sub-window (A, Z, b window-averaged, T s); the joined (A, Z, b) once they
        span ``window_s`` (or ``close``), else None."""
        A, Z, b, T = sample
        if self.acc is None:
            self.acc = [T * A, T * Z, T * b, T]
        else:
            for i, y in enumerate((A, Z, b)):
                self.acc[i] += T * y
            self.acc[3] += T
        if not (close or self.acc[3] >= self.window - 1e-9):
            return None
        (A, Z, b, T), self.acc = self.acc, None
        return A / T, Z / T, b / T
