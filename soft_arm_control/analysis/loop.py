"""Loop facts of a recorded run: state → σ latency at the recorder, missed cycles, what
was lost between the nodes and the bag, and the nodes' last ``/diagnostics``.

Losses are found in the stamps, which are counts: state k carries k × period, so a state
missing from the bag is a hole in the grid of state stamps; a target of the trajectory
sits on the grid of ``trajectory.sample_period_s``; a σ is missing when a state has no
controller/tick row answering it (or the row's σ message is not in the bag). The
recorder's own count of gaps (``soft_arm.recorder`` in the metadata) is reported beside.

A failed run (:func:`run_failure`): the simulator's /diagnostics say it diverged, or the
states end before the run's last state (the simulator's ``states_planned``: a crash, a
kill, a launch stopped early).
"""
from __future__ import annotations

import numpy as np


def grid_losses(stamps: np.ndarray, period_ns: int | None = None) -> dict:
    """Holes in a grid of stamps (ns, sorted, unique): ``lost`` stamps between the first
    and the last, ``gaps`` (holes of one or more), the ``longest_gap_s``; ``period_ns``
    None: the median spacing."""
    if len(stamps) < 2:
        return {'lost': 0, 'gaps': 0, 'longest_gap_s': 0.0}
    d = np.diff(stamps)
    period = int(period_ns or np.median(d))
    missing = np.maximum(np.round(d / period).astype(np.int64) - 1, 0)
    return {'lost': int(missing.sum()), 'gaps': int((missing > 0).sum()),
            'longest_gap_s': float(missing.max() * period * 1e-9)}


def answered_log_ns(answer: np.ndarray, sigma_log: np.ndarray) -> np.ndarray:
    """Per state: the log time of the σ answering it (ns), −1 if none is in the bag."""
    if not len(sigma_log):
        return -np.ones(len(answer), np.int64)
    return np.where(answer >= 0, sigma_log[np.maximum(answer, 0)], -1)


def loop_metrics(state_log: np.ndarray, answer: np.ndarray, sigma_log: np.ndarray,
                 diagnostics: dict | None) -> dict:
    """Loop facts at the recorder: state → σ latency (log time of the first σ answering a
    state − log time of the state, ms: median, p99), missed cycles (states but the last
    whose σ was not logged before the next state), and the nodes' last /diagnostics."""
    ok = answer >= 0
    answered_log = answered_log_ns(answer, sigma_log)
    logged = answered_log >= 0                   # the answering σ is in the bag
    lat_ms = (answered_log[logged] - state_log[logged]) * 1e-6
    in_time = logged[:-1] & (answered_log[:-1] < state_log[1:])
    out = {'states': int(len(answer)), 'states_answered': int(ok.sum()),
           'missed_cycles': int(len(in_time) - in_time.sum()),
           'latency_median_ms': float(np.median(lat_ms)) if lat_ms.size else None,
           'latency_p99_ms': float(np.percentile(lat_ms, 99)) if lat_ms.size else None}
    diag = last_diagnostics(diagnostics)
    sim, ctrl = diag.get('simulator', {}), diag.get('controller', {})
    dropped = {f'{name}.{k}': v for name, node in diag.items() for k, v in node.items()
               if k.startswith(('sigma_dropped_', 'targets_rejected_', 'states_rejected_'))}
    out.update({
        'watchdog_events': sim.get('watchdog_events'),
        'states_answered_in_time': sim.get('states_answered_in_time'),
        'sim_states_published': sim.get('states_published'),     # of the same snapshot
        'sim_in_time_fraction': (sim['states_answered_in_time'] / sim['states_published']
                                 if sim.get('states_published') else None),
        'sim_latency_median_ms': sim.get('latency_median_ms'),
        'sim_latency_p99_ms': sim.get('latency_p99_ms'),
        'controller_ticks': ctrl.get('ticks'),
        'dropped_inputs': dropped,
        'dropped_inputs_total': sum(v for v in dropped.values() if isinstance(v, (int, float))),
        'diagnostics': diag})
    return out


def last_diagnostics(diagnostics: dict | None) -> dict:
    """{status name: {key: value}} of the last DiagnosticArray per status (numbers parsed),
    from the reader's {name: {key: text}}."""
    return {name: {k: _number(v) for k, v in kv.items()}
            for name, kv in (diagnostics or {}).items()}


def _number(s: str):
    """A KeyValue string as int / float / bool (NaN → None); other text unchanged."""
    if s in ('True', 'False'):
        return s == 'True'
    try:
        return int(s)
    except ValueError:
        pass
    try:
        v = float(s)
    except ValueError:
        return s
    return v if np.isfinite(v) else None


def run_failure(sim: dict, stamps_ns: np.ndarray, period_ns: int | None) -> tuple[bool, str | None]:
    """(diverged, reason or None) of a recorded run, from the simulator's last
    /diagnostics ``sim`` (:func:`last_diagnostics`; empty: none recorded) and the state
    stamps in the bag (ns, sorted).

    Diverged: its ``diverged`` value (the reason: its ``stop_reason``). Stopped early: the
    simulator did not say it finished (no ``stop_reason``: killed, crashed, interrupted)
    and the last state in the bag is before the last of its ``states_planned`` (state k is
    stamped k × ``period_ns``). A run the simulator finished is complete (states missing at
    its end are losses, counted in ``loop``); one without a planned count (0: until Ctrl-C,
    or no diagnostics recorded) never stopped early."""
    if sim.get('diverged'):
        return True, sim.get('stop_reason') or 'the simulator says so (no reason recorded)'
    planned = sim.get('states_planned')
    if planned and period_ns and len(stamps_ns) and not sim.get('stop_reason'):
        last = int(round(stamps_ns[-1] / period_ns))
        if last < planned - 1:
            return False, (f'stopped early: the states end at t = {stamps_ns[-1] * 1e-9:.3f} s '
                           f'of {(planned - 1) * period_ns * 1e-9:.3f} s (state {last + 1} of '
                           f'{planned}; the simulator did not say it finished)')
    return False, None
