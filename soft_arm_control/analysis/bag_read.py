"""Streamed reading of a bag for the analysis: decoded numeric columns, odd messages
skipped and counted.

The bag is read in chunks of :data:`CHUNK` messages per topic; each chunk is decoded in
bulk (:func:`~soft_arm_sim.io.cdr.decode_groups`) straight into preallocated float64
columns (sized from the segments' message counts), so memory is the columns — n + 2
numbers per state, not a Python object per message — whatever the bag's length. A
message that does not fit the run is skipped and counted per topic and reason
(``skipped``): bytes that do not parse, a target / tip in another frame than ``base``
(or empty), a JointState with other joint names or lengths, a σ of another length than
k or (a JointState) other names than the synergies', non-finite numbers, a controller/tick
of another row width. The controller rejects the same targets and the simulator the same
σ, so the analysis sees the run the loop saw.

σ is read in both forms: sensor_msgs/JointState (σ in ``effort``, the stamp of the state
it answers in its header) and, in bags recorded before 2026-12-18,
:data:`~soft_arm_sim.io.topics.SIGMA_LEGACY_TYPE` (that stamp in its label ``sigma@<ns>``;
−1 for a σ of no state: another label, or none).

Of the joint velocities only the first state's are kept (``velocity0``): the metrics and
figures need ẋ(0) = J(q₀) q̇₀ only, and a 10-min bag of 20 joints holds 96 MB of them —
except in a bag with the state estimator's ``joint_states/estimated``: its q̂, q̂̇ and the
ground truth's q̇ are kept whole (``velocity``), for the estimation errors
(:mod:`.estimation_bag`).

``joint_states`` carries the state as the sensors measure it (``sensing.*``); when they are
not exact the simulator publishes the true state on ``joint_states/ground_truth``, read the
same way (no effort kept), and :func:`with_ground_truth` puts it in place of the measured one.
"""
from __future__ import annotations

import warnings
from collections import Counter

import numpy as np

from soft_arm_sim.io import bag_reader, bagio
from soft_arm_sim.io import topics as T
from soft_arm_sim.io.cdr import decode_groups

CHUNK = 8192        # messages per topic decoded at once
STATE_TOPICS = (T.JOINT_STATES, T.GROUND_TRUTH, T.ESTIMATED)   # measured, true, estimated
POINTS = (T.TIP, T.TIP_TRUTH, T.TARGET, T.TARGET_VELOCITY, T.TARGET_ACCELERATION)  # xyz
ANALYSED = (*STATE_TOPICS, *POINTS, T.SIGMA, T.TICK, T.DIAGNOSTICS)
FRAMES = ('', T.BASE_FRAME)
#: types a topic may also have in older bags
LEGACY_TYPES = {T.SIGMA: (T.SIGMA_LEGACY_TYPE,)}
TICK_KEPT = ('stamp_s', 'cond', 'clamped')       # tick columns the analysis keeps (then σ)


class Column:
    """Rows of fixed width appended in chunks into one growing float64 / int64 array."""

    def __init__(self, width: int, capacity: int, dtype=np.float64):
        self.a = np.empty((max(capacity, 16), width), dtype)
        self.n = 0

    def append(self, rows: np.ndarray) -> None:
        need = self.n + len(rows)
        if need > len(self.a):
            grown = np.empty((max(need, 2 * len(self.a)), self.a.shape[1]), self.a.dtype)
            grown[:self.n] = self.a[:self.n]
            self.a = grown
        self.a[self.n:need] = rows
        self.n = need

    def get(self) -> np.ndarray:
        return self.a[:self.n]


class Topic:
    """The decoded columns of one topic: ``log_ns``, ``stamp_ns`` and the fields."""

    def __init__(self, widths: dict[str, int], capacity: int):
        self.cols = {'log_ns': Column(1, capacity, np.int64),
                     'stamp_ns': Column(1, capacity, np.int64),
                     **{f: Column(w, capacity) for f, w in widths.items()}}

    def append(self, **parts) -> None:
        for name, rows in parts.items():
            self.cols[name].append(rows.reshape(len(rows), -1))

    def result(self) -> dict:
        out = {name: c.get() for name, c in self.cols.items()}
        out['log_ns'], out['stamp_ns'] = out['log_ns'][:, 0], out['stamp_ns'][:, 0]
        return out


class BagReader:
    """Decodes the analysed topics of a bag for an arm of ``joint_names`` (the model's
    order), m task coordinates and k = m synergies; see the module docstring."""

    def __init__(self, joint_names: list[str], m: int, counts: dict[str, int] | None = None):
        self.names, self.m, self.n = list(joint_names), m, len(joint_names)
        self.tick_width = len(T.TICK_FIELDS) + 2 * m       # fields, target used, σ
        counts = counts or {}
        cap = {t: counts.get(t, CHUNK) for t in ANALYSED}
        n, m = self.n, self.m
        self.whole_v = (T.GROUND_TRUTH, T.ESTIMATED) if counts.get(T.ESTIMATED) else ()
        self.topics = {
            T.JOINT_STATES: Topic({'position': n, 'effort': n}, cap[T.JOINT_STATES]),
            T.GROUND_TRUTH: Topic({'position': n, **({'velocity': n} if self.whole_v else {})},
                                  cap[T.GROUND_TRUTH]),
            T.ESTIMATED: Topic({'position': n, 'velocity': n}, cap[T.ESTIMATED]),
            **{t: Topic({'xyz': 3}, cap[t]) for t in POINTS},
            T.SIGMA: Topic({'data': m}, cap[T.SIGMA]),
            # one row per σ: stamp_s, cond, clamped, σ (a batch carries several)
            T.TICK: Topic({'row': len(TICK_KEPT) + m}, cap[T.TICK] * 10),
        }
        self.skipped: dict[str, Counter] = {t: Counter() for t in ANALYSED}
        self.diagnostics: dict = {}
        self.identification: list = []     # (stamp ns, {adaptation.* key: text}) per report
        self.seen: Counter = Counter()
        self.v0: dict[str, tuple[int, np.ndarray]] = {}   # topic: (stamp, q̇) of the first state

    # -- acceptance per structure (one decoded group)
    def _reason(self, topic: str, lay: dict | None) -> str | None:
        """Why messages of layout ``lay`` do not fit the run (None: they fit)."""
        if lay is None:
            return 'unparseable'
        if topic == T.SIGMA and 'names' in lay:          # the JointState σ
            if lay['effort'][1] != self.m:
                return 'length'
            return 'names' if lay['names'] != T.sigma_names(self.m) else None
        if topic in STATE_TOPICS:
            if sorted(lay['names']) != sorted(self.names):
                return 'joint_names'
            sparse = (0, self.n) if topic == T.JOINT_STATES else (self.n,)  # angles only,
            if lay['position'][1] not in sparse or lay['velocity'][1] not in sparse or \
                    lay['effort'][1] not in (0, self.n):                 # or no joints
                return 'length'
        elif topic == T.SIGMA:
            if lay['data'][1] != self.m:
                return 'length'
        elif topic == T.TICK:
            dims = lay['dims']
            if len(dims) != 2 or dims[1][1] != self.tick_width or \
                    lay['data'][1] != dims[0][1] * dims[1][1]:
                return 'layout'
        elif lay['frame_id'] not in FRAMES:
            return 'frame'
        return None

    def _rows(self, topic: str, g: dict) -> dict:
        """The columns of one accepted group (JointState in the model's joint order)."""
        if topic in STATE_TOPICS:
            perm = [g['layout']['names'].index(j) for j in self.names]
            full = {k: g[k] if g[k].shape[1] else np.zeros((len(g['stamp_ns']), self.n))
                    for k in ('position', 'velocity', 'effort')}   # unmeasured: 0, never read
            return {'stamp_ns': g['stamp_ns'], 'position': full['position'][:, perm],
                    'velocity': full['velocity'][:, perm], 'effort': full['effort'][:, perm]}
        if topic == T.SIGMA:                  # stamp: of the state it answers, or −1 (old bags)
            if 'effort' in g:
                return {'data': g['effort'], 'stamp_ns': g['stamp_ns']}
            return {'data': g['data'], 'stamp_ns': g['label_stamp_ns']}
        if topic == T.TICK:
            w = self.tick_width
            rows = g['data'].reshape(-1, w)
            keep = [T.TICK_FIELDS.index(f) for f in TICK_KEPT] + list(range(w - self.m, w))
            per = g['data'].shape[1] // w
            return {'row': rows[:, keep], '_order': np.repeat(g['idx'], per),
                    'stamp_ns': np.round(rows[:, 0] * 1e9).astype(np.int64)}
        return {'stamp_ns': g['stamp_ns'], 'xyz': g['xyz']}

    def _decode(self, topic: str, msgtype: str, raws: list, logs: list) -> None:
        logs = np.asarray(logs, np.int64)
        parts: list[tuple[np.ndarray, dict]] = []
        for g in decode_groups(raws, msgtype):
            reason = self._reason(topic, g['layout'])
            if reason:
                self.skipped[topic][reason] += len(g['idx'])
                continue
            rows = self._rows(topic, g)
            ok = np.ones(len(g['idx']), bool)
            for name, v in rows.items():
                if v.dtype == np.float64 and topic != T.TICK:
                    ok &= np.isfinite(v).all(axis=1)
            if not ok.all():
                self.skipped[topic]['nonfinite'] += int((~ok).sum())
            order = rows.pop('_order', g['idx'])
            if topic != T.TICK:
                rows = {k: v[ok] for k, v in rows.items()}
                order = g['idx'][ok]
            if topic in STATE_TOPICS:                         # q̇ of the earliest state only
                v = rows['velocity'] if topic in self.whole_v else rows.pop('velocity')
                if topic in (T.GROUND_TRUTH, T.ESTIMATED):    # (rows: the finite ones)
                    rows.pop('effort')
                if len(v):
                    i = int(np.argmin(rows['stamp_ns']))
                    if topic not in self.v0 or rows['stamp_ns'][i] < self.v0[topic][0]:
                        self.v0[topic] = (int(rows['stamp_ns'][i]), v[i].copy())
            parts.append((order, rows))
        if not parts:
            return
        order = np.concatenate([o for o, _ in parts])
        sort = np.argsort(order, kind='stable')         # back to the log-time order
        out = {name: np.concatenate([r[name] for _, r in parts])[sort] for name in parts[0][1]}
        out['log_ns'] = logs[order[sort]]
        self.topics[topic].append(**out)

    def _diagnostic(self, raw) -> None:
        try:
            msg = bagio.deserialize(raw, T.TYPES[T.DIAGNOSTICS])
            for st in msg.status:
                values = self.diagnostics[st.name] = {kv.key: kv.value for kv in st.values}
                if values.get('adaptation.enabled') == '1.0':
                    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                    self.identification.append((stamp, values))
        except Exception:  # noqa: BLE001 - a foreign or broken message is skipped
            self.skipped[T.DIAGNOSTICS]['unparseable'] += 1

    def read(self, path) -> dict:
        """{topic: columns} of the topics present (see :class:`Topic`)."""
        pending: dict[tuple[str, str], tuple[list, list]] = {}
        for topic, msgtype, log_ns, raw in bag_reader.iter_raw(path, ANALYSED):
            self.seen[topic] += 1
            if msgtype != T.TYPES[topic] and msgtype not in LEGACY_TYPES.get(topic, ()):
                self.skipped[topic]['type'] += 1
                continue
            if topic == T.DIAGNOSTICS:
                self._diagnostic(raw)
                continue
            raws, logs = pending.setdefault((topic, msgtype), ([], []))
            raws.append(raw)
            logs.append(log_ns)
            if len(raws) >= CHUNK:
                self._decode(topic, msgtype, raws, logs)
                raws.clear()
                logs.clear()
        for (topic, msgtype), (raws, logs) in pending.items():
            if raws:
                self._decode(topic, msgtype, raws, logs)
        out = {t: d.result() for t, d in self.topics.items() if self.topics[t].cols['log_ns'].n}
        for t in STATE_TOPICS:
            if t in out:
                out[t]['velocity0'] = self.v0[t][1]
        return out

    def skipped_counts(self) -> dict:
        """{topic: {reason: count}} of the messages skipped (topics with none left out)."""
        return {t: dict(c) for t, c in self.skipped.items() if c}


def release_memory() -> None:
    """Give freed heap memory back to the system (glibc ``malloc_trim``; elsewhere a
    no-op): the chunks' temporaries would otherwise stay in the process's RSS."""
    try:
        import ctypes
        ctypes.CDLL('libc.so.6').malloc_trim(0)
    except (OSError, AttributeError):
        pass


def with_ground_truth(truth: dict, stamps: np.ndarray, *per_state: np.ndarray) -> tuple:
    """The true state in place of the measured one: (stamps, q, q̇₀, per_state…, missing)
    for the states of ``stamps`` (unique, ascending) whose ``joint_states/ground_truth`` is
    in the bag — q (len × n, rad) of the ground truth, q̇₀ (1 × n, rad/s) of its first state,
    each array of ``per_state`` (rows per state) kept for those states — and the number of
    states dropped for want of their ground truth (never measured in its place)."""
    gt_stamps, first = np.unique(truth['stamp_ns'], return_index=True)
    at = np.searchsorted(gt_stamps, stamps)
    hit = (at < len(gt_stamps)) & (gt_stamps[np.minimum(at, len(gt_stamps) - 1)] == stamps)
    q = truth['position'][first[at[hit]]]
    kept = tuple(a[hit] if not hit.all() else a for a in per_state)
    return (stamps[hit], q, truth['velocity0'][None, :], *kept, int((~hit).sum()))


def read_bag(path, joint_names: list[str], m: int) -> tuple[dict, BagReader]:
    """(columns per topic, the reader with ``skipped`` counts and ``diagnostics``)."""
    with warnings.catch_warnings():        # iter_raw warns about a bad segment, once
        warnings.simplefilter('ignore')
        counts = {t: c for t, (_, c) in bag_reader.bag_info(path)['topics'].items()}
    reader = BagReader(joint_names, m, counts)
    data = reader.read(path)
    release_memory()
    return data, reader
