"""Bag analysis: ``soft-arm-analyze BAG [BAG ...] --out DIR``.

A recorded run (rosbag2, :mod:`soft_arm_sim.io.bagio` layout, topics of
:mod:`soft_arm_sim.io.topics`) is rebuilt into the same :class:`RunLog` the offline runner
logs, and measured by the same code (:meth:`RunLog.metrics`, :mod:`.figures`):

* t — ``joint_states`` header stamps (simulation time, s); q, q̇ mapped by joint name;
* x — ``tip`` with the state's stamp (forward kinematics of the state if absent);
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

Messages are decoded in bulk with numpy from their CDR bytes (:mod:`.cdr`); the few
/diagnostics messages by rosbags. :func:`runlog_to_bag` writes a RunLog as such a bag.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from soft_arm_sim.io import bagio
from soft_arm_sim.io import topics as T
from soft_arm_sim.core.arm_model import ArmModel

from soft_arm_control.studies import experiment
from soft_arm_sim.io.cdr import decode_many, multiarray_rows
from soft_arm_control.analysis.ticks import sigma_of_rows, tick_width
from soft_arm_control.core.runlog import RunLog
from soft_arm_control.core.target_sync import HOW, targets_at
from soft_arm_control.analysis.runlog_bag import runlog_to_bag  # noqa: F401  (re-exported: tests, benchmarks)

ANALYSED = (T.JOINT_STATES, T.TIP, T.TARGET, T.TARGET_VELOCITY, T.TARGET_ACCELERATION, T.SIGMA,
            T.TICK, T.DIAGNOSTICS)


# ----------------------------------------------------------------------------- reading

def read_bag(path) -> dict:
    """Per analysed topic: ``raw`` list, ``log_ns`` array and ``type`` (log-time order)."""
    got: dict = {}
    for topic, msgtype, log_ns, raw in bagio.iter_raw(path, ANALYSED):
        d = got.setdefault(topic, {'type': msgtype, 'raw': [], 'log': []})
        d['raw'].append(raw)
        d['log'].append(log_ns)
    for d in got.values():
        d['log_ns'] = np.asarray(d.pop('log'), dtype=np.int64)
    return got


def params_of(path) -> dict:
    """Merged run parameters from the bag's provenance: ``config.params`` (flat), or the
    node sections of ``config.nodes`` merged like :func:`experiment.load`, else the
    experiment named in the provenance loaded from config/ with its overrides."""
    prov = bagio.read_metadata(path)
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
        return merged
    if name:
        return experiment.load(name, cfg.get('overrides') or {})
    raise ValueError(f'{path}: the bag names no experiment and stores no configuration')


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
                     window_s: float):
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
        xd, vd, how = targets_at(stamps, ts[full][order], tgt['xyz'][full][order, :m],
                                 ff['v'][1][full][order], ff['a'][1][full][order],
                                 int(window_s * 1e9))
    else:
        k = np.searchsorted(target_log, state_log, side='left') - 1
        xd, vd = _hold(tgt['xyz'][:, :m], k, x0), np.zeros((N, m))
        how = np.where(k >= 0, HOW.index('manual'), HOW.index('none'))
    none = how == HOW.index('none')
    xd[none], vd[none] = x0, 0.0
    return xd, vd


def bag_to_runlog(path, params: dict | None = None,
                  data: dict | None = None) -> tuple[RunLog, dict]:
    """(RunLog, loop metrics) of a bag; see the module docstring for every mapping."""
    from soft_arm_sim.core.synergies import Synergy
    params = params_of(path) if params is None else params
    data = read_bag(path) if data is None else data
    if T.JOINT_STATES not in data:
        raise ValueError(f'{path}: no {T.JOINT_STATES} messages')
    arm = ArmModel(params)
    js = decode_many(data[T.JOINT_STATES]['raw'], T.TYPES[T.JOINT_STATES])
    stamps, first = np.unique(js['stamp_ns'], return_index=True)   # a republished state once
    state_log = data[T.JOINT_STATES]['log_ns'][first]
    names = js['layout']['names']
    if sorted(names) != sorted(arm.joint_names):
        raise ValueError(f'{path}: joint names {names[:3]}… do not match the arm model')
    perm = [names.index(j) for j in arm.joint_names]
    q, v, eff = (js[f][first][:, perm] for f in ('position', 'velocity', 'effort'))
    N, m = len(stamps), arm.m

    def stamped(topic):
        d = data.get(topic)
        return decode_many(d['raw'], d['type']) if d else None

    tip = stamped(T.TIP)
    ti = _match(tip['stamp_ns'], stamps) if tip else -np.ones(N, int)
    x = tip['xyz'][np.maximum(ti, 0), :m] if tip else np.zeros((N, m))
    for i in np.flatnonzero(ti < 0):
        x[i] = arm.tip(q[i])
    tgt, tvel, tacc = (stamped(t) for t in (T.TARGET, T.TARGET_VELOCITY, T.TARGET_ACCELERATION))
    if tgt:
        xd, vd = target_at_states(tgt, tvel, tacc, data[T.TARGET]['log_ns'], stamps, state_log,
                                  x[0], m, params.get('target_extrapolation_s', 0.05))
    else:
        xd, vd = np.repeat(x[:1], N, axis=0), np.zeros((N, m))
    answer = -np.ones(N, int)
    sigma_log = np.zeros(0, np.int64)
    width = tick_width(data[T.TICK]['raw'], m) if T.TICK in data else 0
    if width and (T.SIGMA in data or width > len(T.TICK_FIELDS) + m):
        tick = multiarray_rows(data[T.TICK]['raw'], width)
        sig, sigma_log = sigma_of_rows(tick, len(T.TICK_FIELDS) + m, data.get(T.SIGMA), path)
        tick = tick[:len(sig)]
        answer = _match(np.round(tick[:, 0] * 1e9).astype(np.int64), stamps)
        first_answer = -np.ones(N, int)
        for j in range(len(tick) - 1, -1, -1):   # first σ answering each state
            if answer[j] >= 0:
                first_answer[answer[j]] = j
        answer = first_answer
        f = {name: i for i, name in enumerate(T.TICK_FIELDS)}
        sigma = _hold(sig, answer, np.zeros(m))
        cond_raw = tick[:, f['cond']]                # −1 on the wire: singular (cond = ∞)
        cond = _hold(np.where(cond_raw < 0, np.inf, cond_raw), answer, np.array(np.nan))
        clamped = _hold(tick[:, f['clamped']] > 0.5, answer, np.array(False))
    else:
        sigma, cond, clamped = np.zeros((N, m)), np.full(N, np.nan), np.zeros(N, bool)
    tau = np.empty_like(q)
    tau[:-1] = eff[1:]
    tau[-1] = Synergy(arm, params).matrix(arm.jacobian(q[-1])) @ sigma[-1]
    log = RunLog(t=stamps * 1e-9, q=q, v=v, x=x, xd=xd, vd=vd, sigma=sigma, tau=tau,
                 cond=cond, clamped=clamped, params=params)
    done = answered_log_ns(answer, sigma_log)    # for the loop figure: latency per state
    log.loop_latency_ms = np.where(done >= 0, (done - state_log) * 1e-6, np.nan)
    return log, loop_metrics(state_log, answer, sigma_log, data.get(T.DIAGNOSTICS))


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
    """{status name: {key: value}} of the last DiagnosticArray per status (numbers parsed)."""
    out: dict = {}
    for raw in (diagnostics or {}).get('raw', []):
        msg = bagio.deserialize(raw, T.TYPES[T.DIAGNOSTICS])
        for st in msg.status:
            out[st.name] = {kv.key: _number(kv.value) for kv in st.values}
    return out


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


# ----------------------------------------------------------------------------- reports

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
    metrics = log.metrics()
    metrics.update({'experiment': log.params.get('experiment.name', ''), 'bag': str(path),
                    'loop': loop, 'analysis_wall_s': time.perf_counter() - w0,
                    'analysis_cpu_s': time.process_time() - c0})
    return log, metrics


def write_series(log: RunLog, path) -> Path:
    """CSV time series: t (s), x_*, xd_* (m), error (m), sigma_* (N or N·m), cond."""
    m, k = log.x.shape[1], log.sigma.shape[1]
    axes = 'xyz'[:m]
    cols = (['t'] + [f'x_{a}' for a in axes] + [f'xd_{a}' for a in axes] + ['error']
            + [f'sigma_{j + 1}' for j in range(k)] + ['cond'])
    data = np.column_stack([log.t, log.x, log.xd, np.linalg.norm(log.xd - log.x, axis=1),
                            log.sigma, log.cond])
    np.savetxt(path, data, delimiter=',', header=','.join(cols), comments='', fmt='%.9g')
    return Path(path)


SUMMARY_COLUMNS = (('rms_error_m', 'RMS (m)', '.4f'), ('ideal_rms_error_m', 'ideal RMS (m)', '.4f'),
                   ('rms_deviation_from_ideal_m', 'RMS dev. from ideal (m)', '.4f'),
                   ('convergence_time_s', 't < 1 cm (s)', '.2f'),
                   ('steady_error_median_m', 'steady median (m)', '.2e'),
                   ('steady_error_p95_m', 'steady p95 (m)', '.2e'),
                   ('out_of_reach_fraction', 'out of reach', '.3f'),
                   ('duration_s', 'duration (s)', '.1f'), ('synergy', 'synergy', 's'))
LOOP_COLUMNS = (('latency_median_ms', 'σ latency median (ms)', '.3f'),
                ('latency_p99_ms', 'p99 (ms)', '.3f'), ('missed_cycles', 'missed cycles', 'd'),
                ('watchdog_events', 'watchdog', 'd'), ('dropped_inputs_total', 'dropped', 'd'))


def summary_table(results: dict[str, dict]) -> str:
    """Markdown table, one row per bag (name → metrics of :func:`analyze_bag`)."""
    def cell(v, fmt):
        if v is None:
            return '–'
        return format(v, fmt) if fmt != 'd' or isinstance(v, int) else str(v)
    head = ['bag'] + [c[1] for c in SUMMARY_COLUMNS + LOOP_COLUMNS]
    rows = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for name, met in results.items():
        vals = [cell(met.get(k), f) for k, _, f in SUMMARY_COLUMNS]
        vals += [cell(met['loop'].get(k), f) for k, _, f in LOOP_COLUMNS]
        rows.append(f'| {name} | ' + ' | '.join(vals) + ' |')
    return '\n'.join(rows) + '\n'


def report(bags: list, out: Path, figures: bool = True,
           params: dict | None = None) -> dict[str, dict]:
    """Analyse ``bags`` into ``out`` (one bag: directly; several: ``out/<bag name>/`` each,
    plus a comparison table and overlay figure in ``out``)."""
    out = Path(out)
    results, logs = {}, {}
    for bag in bags:
        bag = Path(bag)
        label = (bag.parent.name if bag.name == 'run.npz' else
                 bag.stem if bag.is_file() else bag.name)
        name = _unique(label, results)
        where = out if len(bags) == 1 else out / name
        where.mkdir(parents=True, exist_ok=True)
        log, met = analyze_bag(bag, params)
        (where / 'metrics.json').write_text(json.dumps(met, indent=2, default=str) + '\n')
        write_series(log, where / 'series.csv')
        if figures:
            from soft_arm_control.analysis.figures import all_figures, loop_figure
            all_figures(log, where)
            if np.isfinite(getattr(log, 'loop_latency_ms', np.array([np.nan]))).any():
                loop_figure(log, where / 'loop.png', f'{name}: state → σ at the recorder')
        results[name], logs[name] = met, log
    (out / 'summary.md').write_text(summary_table(results))
    if figures and len(bags) > 1:
        from soft_arm_control.analysis.figures import comparison_figure
        comparison_figure(logs, out / 'comparison_error.png', 'tracking error of the bags')
    return results


def _unique(name: str, taken: dict) -> str:
    base, i = name, 1
    while name in taken:
        i += 1
        name = f'{base}_{i}'
    return name


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='soft-arm-analyze', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bags', nargs='+', type=Path,
                    help='bag directories, .mcap/.db3 files, or offline run.npz files')
    ap.add_argument('--out', type=Path, required=True, help='output folder')
    ap.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    ap.add_argument('--experiment', help='take the parameters from this experiment config '
                    'instead of the bag provenance (bags recorded without it)')
    ap.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                    help='with --experiment: override a parameter (repeatable)')
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    try:
        params = (experiment.load(args.experiment, experiment.parse_overrides(args.set))
                  if args.experiment else None)
        results = report(args.bags, args.out, not args.no_figures, params)
    except (OSError, ValueError) as exc:
        print(f'soft-arm-analyze: {exc}', file=sys.stderr)
        return 2 if isinstance(exc, experiment.ConfigError) else 1
    print(summary_table(results))
    for name, met in results.items():
        print(f'{name}: analysis {met["analysis_wall_s"]:.2f} s wall '
              f'({met["analysis_cpu_s"]:.2f} s CPU)')
    print(f'total with outputs {time.perf_counter() - t0:.2f} s wall; written to {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
