"""Bag analysis: ``soft-arm-analyze BAG [BAG ...] --out DIR``.

A recorded run (rosbag2, :mod:`soft_arm_sim.io.bagio` layout, topics of
:mod:`soft_arm_sim.io.topics`) is rebuilt into the same :class:`RunLog` the offline runner
logs, and measured by the same code (:meth:`RunLog.metrics`, :mod:`.figures`):

* t — ``joint_states`` header stamps (simulation time, s); q mapped by joint name; q̇ of
  the first state only (``RunLog.v`` is 1 × n: the metrics need ẋ(0) only);
* x — ``tip/ground_truth`` (a plant whose tip is not h(q): the rod), else ``tip``, with
  the state's stamp (forward kinematics of the state if absent); the
  state is the true one: ``joint_states/ground_truth`` when the bag has it (sensors not
  exact: ``joint_states`` is what the controller measured), the states without their
  ground truth left out (``loop.ground_truth_missing``);
* estimation — with the state estimator in the loop, q̂, q̂̇ of ``joint_states/estimated``
  against the ground truth and h(q̂) against the true tip (:mod:`.estimation_bag`, the
  offline runner's rule), metrics ``estimation``;
* x_d, ẋ_d — the ``target`` whose stamp equals the state's (lockstep), else the latest
  target logged before the state (before any target: the tip at the first state, as the
  controller holds it); ``target/velocity`` with the target's stamp, else 0;
* σ, cond, clamped — the ``sigma`` answering the state: row i of the (batched)
  ``controller/tick`` carries the state stamp of ``sigma`` i in ``stamp_s``; a state without an
  answer holds the previous values;
* τ — the effort of the NEXT ``joint_states`` (τ held since the previous state); for the
  last state, S σ (the simulator's own :class:`~.synergies.Synergy`).

Loop metrics from the recorder's log times: state → σ latency (median, p99, ms), missed
cycles (states whose σ was not logged before the next state), and the last
``/diagnostics`` of each node (watchdog events, dropped / rejected inputs). Log times are
receive times at the recorder: in lockstep a σ and the next state (two publishers) may
arrive in either order, so a few "missed" cycles there are recorder-side reordering; the
simulator's own ``states_answered_in_time`` (in ``loop``) is the authority.

The bag is read in chunks and decoded in bulk with numpy from the CDR bytes
(:mod:`.bag_read`): memory is a few float64 columns per state, whatever the bag's length.
Messages that do not fit the run (another frame, other joint names or lengths, a σ of
another length, bytes that do not parse) are skipped and counted in ``loop.skipped``;
states, σ and targets lost between the nodes and the bag are counted from the stamps in
``loop.lost`` (:mod:`.loop`), next to the recorder's own count (``loop.recorder``).
A failed run says so: ``diverged`` (the simulator's /diagnostics) and ``failure`` (why:
diverged, or stopped early — :func:`~.loop.run_failure`); summary.md then opens with
``FAILED``.
:func:`~.runlog_bag.runlog_to_bag` writes a RunLog as such a bag; ``soft-arm-analyze`` is
:func:`.report.main`.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from soft_arm_sim.arm.arm_model import PLANT_KEY, PLANT_NAMESPACES, ArmModel, plant_params
from soft_arm_sim.io import provenance
from soft_arm_sim.io import topics as T

from soft_arm_control.analysis.bag_read import read_bag, release_memory, with_ground_truth
from soft_arm_control.analysis.estimation_bag import bag_estimation
from soft_arm_control.analysis.loop import answered_log_ns, grid_losses, loop_metrics, \
    run_failure
from soft_arm_control.analysis.ticks import sigma_log_of_rows
from soft_arm_control.core.runlog import RunLog
from soft_arm_control.core.target_sync import HOW, JUMP_M, targets_at
from soft_arm_sim.config.experiments import load_experiment


def params_of(path) -> dict:
    """Merged run parameters from the bag's provenance: ``config.params`` (flat), or the
    node sections of ``config.nodes`` merged like :func:`~soft_arm_sim.config.experiments.load_experiment`, else the
    experiment named in the provenance loaded from config/ with its overrides."""
    prov = provenance.read_metadata(path)
    cfg = prov.get('config') or {}
    name = prov.get('experiment') or ''
    if cfg.get('params'):
        return dict(cfg['params'])
    nodes = cfg.get('nodes') or {}
    if any(n in nodes for n in ('simulator', 'controller')):
        merged: dict = {}
        for node in ('experiment', 'trajectory', 'simulator', 'controller'):
            merged.update(nodes.get(node, {}))
        merged.setdefault('experiment.name', name)
        plant = {k: v for k, v in nodes.get('simulator', {}).items()   # the plant's own model
                 if k.split('.')[0] in PLANT_NAMESPACES and merged.get(k) != v}
        if plant:
            merged[PLANT_KEY] = plant
        return merged
    if name:
        return load_experiment(name, cfg.get('overrides') or {})
    raise ValueError(f'{path}: the bag names no experiment and stores no configuration '
                     '(a recorder started by hand): give it, --experiment NAME')


def _match(keys: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Index into ``keys`` of each ``wanted`` value (its first occurrence), −1 where absent."""
    if len(keys) == 0:
        return -np.ones(len(wanted), dtype=np.int64)
    order = np.argsort(keys, kind='stable')
    pos = np.minimum(np.searchsorted(keys[order], wanted), len(keys) - 1)
    return np.where(keys[order][pos] == wanted, order[pos], -1)


def _hold(values: np.ndarray, idx: np.ndarray, initial: np.ndarray) -> np.ndarray:
    """values[idx] with −1 entries holding the previous row (``initial`` before any)."""
    table = np.concatenate([np.asarray(initial, dtype=values.dtype)[None], values])
    pos = np.maximum.accumulate(np.where(idx >= 0, np.arange(len(idx)), -1))
    src = np.where(pos >= 0, idx[np.maximum(pos, 0)], -1)
    return table[src + 1]


def target_at_states(tgt, tvel, tacc, target_log, stamps, state_log, x0, m: int,
                     window_s: float, jump_m: float = JUMP_M):
    """(x_d, ẋ_d) at every state stamp by the controller's rule
    (:func:`~soft_arm_control.core.target_sync.targets_at`) from the samples whose target,
    velocity and acceleration all arrived (a feed-forward topic absent from the bag counts
    as zeros); a bag with targets but no feed-forward (published
    by hand) holds the latest target received before each state ('manual'); before any
    target, the initial tip ``x0`` (the controller holds it)."""
    N = len(stamps)
    ts = tgt['stamp_ns']
    ff = {}
    for name, d in (('v', tvel), ('a', tacc)):     # a topic absent from the bag: zeros
        i = _match(d['stamp_ns'], ts) if d else np.zeros(len(ts), dtype=np.int64)
        ff[name] = (i, d['xyz'][np.maximum(i, 0), :m] if d else np.zeros((len(ts), m)))
    full = (ff['v'][0] >= 0) & (ff['a'][0] >= 0)
    if (tvel or tacc) and full.any():
        order = np.argsort(ts[full], kind='stable')
        xd, vd, how = _blocked_targets_at(stamps, ts[full][order],
                                          tgt['xyz'][full][order, :m],
                                          ff['v'][1][full][order], ff['a'][1][full][order],
                                          int(window_s * 1e9), jump_m=jump_m)
    else:
        k = np.searchsorted(target_log, state_log, side='left') - 1
        xd, vd = _hold(tgt['xyz'][:, :m], k, x0), np.zeros((N, m))
        how = np.where(k >= 0, HOW.index('manual'), HOW.index('none'))
    none = how == HOW.index('none')
    xd[none], vd[none] = x0, 0.0
    return xd, vd


def _blocked_targets_at(stamps, *samples, jump_m: float = JUMP_M, block: int = 65536):
    """:func:`~soft_arm_control.core.target_sync.targets_at` a block of states at a time
    (it is per state): its temporaries stay a block long, not the bag's length."""
    parts = [targets_at(stamps[i:i + block], *samples, jump_m=jump_m)
             for i in range(0, len(stamps), block)]
    return tuple(np.concatenate([p[j] for p in parts]) for j in range(3))


def _states(js: dict) -> tuple:
    """(stamps, log times, q, effort) of the unique states in stamp order (a state
    republished or recorded twice once); views of the columns when already so."""
    st = js['stamp_ns']
    if len(st) and np.all(st[1:] > st[:-1]):
        return st, js['log_ns'], js['position'], js['effort']
    stamps, first = np.unique(st, return_index=True)
    return stamps, js['log_ns'][first], js['position'][first], js['effort'][first]


def _tips(arm: ArmModel, tip: dict | None, stamps: np.ndarray, q: np.ndarray) -> np.ndarray:
    """x per state: the recorded ``tip`` with the state's stamp, else h(q) (eq. 2)."""
    m = arm.m
    ti = _match(tip['stamp_ns'], stamps) if tip else -np.ones(len(stamps), int)
    x = tip['xyz'][np.maximum(ti, 0), :m] if tip else np.zeros((len(stamps), m))
    for i in np.flatnonzero(ti < 0):
        x[i] = arm.tip(q[i])
    return x


def _shift_effort(eff: np.ndarray, last: np.ndarray) -> np.ndarray:
    """τ per state from the efforts in place: the effort of the NEXT state (τ held since
    the previous one), ``last`` for the last state; copied in blocks (no second array)."""
    step = 65536
    for i in range(0, len(eff) - 1, step):
        j = min(i + step, len(eff) - 1)
        eff[i:j] = eff[i + 1:j + 1].copy()
    eff[-1] = last
    return eff


def bag_to_runlog(path, params: dict | None = None,
                  data: dict | None = None) -> tuple[RunLog, dict]:
    """(RunLog, loop metrics) of a bag; see the module docstring for every mapping.
    ``data``: columns of :func:`~.bag_read.read_bag` (else read here)."""
    from soft_arm_sim.arm.synergies import Synergy
    params = params_of(path) if params is None else params
    arm = ArmModel(plant_params(params))                 # the tip of the arm that moved
    reader = None
    if data is None:
        data, reader = read_bag(path, list(arm.joint_names), arm.m)
    if T.JOINT_STATES not in data:
        skipped = reader.skipped_counts().get(T.JOINT_STATES) if reader else None
        raise ValueError(f'{path}: no {T.JOINT_STATES} of this arm'
                         + (f' (skipped: {skipped})' if skipped else ''))
    stamps, state_log, q, eff = _states(data[T.JOINT_STATES])
    v = data[T.JOINT_STATES]['velocity0'][None, :]       # q̇ of the first state only
    missing = None
    if T.GROUND_TRUTH in data:                           # measured ≠ true: the true state
        stamps, q, v, state_log, eff, missing = with_ground_truth(
            data[T.GROUND_TRUTH], stamps, state_log, eff)
    if reader is None:
        eff = eff.copy()                                 # the caller's columns stay
    N, m = len(stamps), arm.m
    x = _tips(arm, data.get(T.TIP_TRUTH) or data.get(T.TIP), stamps, q)   # the plant's own
    estimation = bag_estimation(data, stamps, x, arm, reader.diagnostics if reader else None)
    tgt, tvel, tacc = (data.get(t) for t in (T.TARGET, T.TARGET_VELOCITY, T.TARGET_ACCELERATION))
    if tgt:
        xd, vd = target_at_states(tgt, tvel, tacc, tgt['log_ns'], stamps, state_log,
                                  x[0], m, params.get('target_extrapolation_s', 0.05),
                                  params.get('target_jump_m', JUMP_M))
    else:
        xd, vd = np.repeat(x[:1], N, axis=0), np.zeros((N, m))
    target_stamps = np.unique(tgt['stamp_ns']) if tgt else None
    own = reader is not None                     # columns read here: free them when used
    if own:
        for t in (T.GROUND_TRUTH, T.ESTIMATED, T.TIP, T.TIP_TRUTH, T.TARGET,
                  T.TARGET_VELOCITY, T.TARGET_ACCELERATION):
            data.pop(t, None)
        tgt = tvel = tacc = None
    tick = data.get(T.TICK)
    answer, sigma_log = -np.ones(N, np.int64), np.zeros(0, np.int64)
    if tick:
        rows = tick['row']                               # stamp_s, cond, clamped, σ
        hit = _match(stamps, tick['stamp_ns'])           # the state of each row
        ok = np.flatnonzero(hit >= 0)
        states_hit, first = np.unique(hit[ok], return_index=True)
        answer[states_hit] = ok[first]                   # the first σ answering each state
        sigma_log = sigma_log_of_rows(rows[:, 3:], data.get(T.SIGMA), tick['stamp_ns'])
        sigma = _hold(rows[:, 3:], answer, np.zeros(m))
        cond_raw = rows[:, 1]                            # −1 on the wire: singular (cond = ∞)
        cond = _hold(np.where(cond_raw < 0, np.inf, cond_raw), answer, np.array(np.nan))
        clamped = _hold(rows[:, 2] > 0.5, answer, np.array(False))
    else:
        sigma, cond, clamped = np.zeros((N, m)), np.full(N, np.nan), np.zeros(N, bool)
    if own:
        data.pop(T.TICK, None)
        data.pop(T.SIGMA, None)
        tick = rows = None
        release_memory()
    tau = _shift_effort(eff, Synergy(arm, params).matrix(arm.jacobian(q[-1])) @ sigma[-1])
    log = RunLog(t=stamps * 1e-9, q=q, v=v, x=x, xd=xd, vd=vd, sigma=sigma, tau=tau,
                 cond=cond, clamped=clamped, params=params)
    done = answered_log_ns(answer, sigma_log)    # for the loop figure: latency per state
    log.loop_latency_ms = np.where(done >= 0, (done - state_log) * 1e-6, np.nan)
    loop = loop_metrics(state_log, answer, sigma_log, reader.diagnostics if reader else None)
    rate = params.get('sim.publish_rate_hz')
    period = int(round(1e9 / rate)) if rate else None          # of the state stamps, ns
    loop['lost'] = _losses(params, period, stamps, answer, sigma_log, target_stamps)
    loop['states_lost'] = loop['lost']['states']
    loop['skipped'] = reader.skipped_counts() if reader else {}
    loop['skipped_total'] = sum(sum(c.values()) for c in loop['skipped'].values())
    loop['ground_truth_missing'] = missing           # None: no ground truth (exact sensing)
    loop['recorder'] = provenance.read_recorder_status(path) if Path(path).exists() else {}
    log.identification = reader.identification if reader else []
    log.estimation = estimation                      # None: no estimator in the bag
    log.diverged, reason = run_failure(loop['diagnostics'].get('simulator', {}), stamps, period)
    log.message, log.failure = (reason, '') if log.diverged else ('', reason or '')
    return log, loop


def _losses(params: dict, period: int | None, stamps, answer, sigma_log, target_stamps) -> dict:
    """What the bag misses, from the stamps (see :mod:`.loop`); ``period``: of the states, ns."""
    states = grid_losses(stamps, period)
    out = {'states': states['lost'], 'state_gaps': states['gaps'],
           'longest_state_gap_s': states['longest_gap_s'],
           'sigma_unanswered_states': int((answer < 0).sum()),
           'sigma_not_recorded': int(((answer >= 0) & (answered_log_ns(answer, sigma_log) < 0)).sum())
           if len(sigma_log) else None}
    if target_stamps is not None:
        ts = target_stamps
        sample = params.get('trajectory.sample_period_s')
        out['targets'] = grid_losses(ts, int(round(sample * 1e9)) if sample else None)['lost']
    return out


def analyze_bag(path, params: dict | None = None) -> tuple[RunLog, dict]:
    """(RunLog, metrics): :meth:`RunLog.metrics` plus ``loop`` (:func:`loop_metrics`), the
    bag path and the analysis wall / CPU time (s). ``params``: None = the bag's own.
    A ``run.npz`` of the offline runner is accepted too (no loop metrics), so offline runs
    and bags can be compared in one table."""
    w0, c0 = time.perf_counter(), time.process_time()
    if Path(path).suffix == '.npz':
        log, loop = RunLog.load(path), {}
        if params is not None:
            log.params = params
    else:
        log, loop = bag_to_runlog(path, params)
        release_memory()
    metrics = log.metrics()
    metrics.update({'experiment': log.params.get('experiment.name', ''), 'bag': str(path),
                    'loop': loop, 'estimation': getattr(log, 'estimation', None), 'analysis_wall_s': time.perf_counter() - w0,
                    'analysis_cpu_s': time.process_time() - c0})
    return log, metrics
