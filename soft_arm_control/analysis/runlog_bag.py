"""A RunLog written as the bag the ROS stack records (exact topic contract; no rclpy).

:func:`runlog_to_bag` turns an offline run into ``joint_states``, ``tip``, ``target``,
``target/velocity``, ``sigma``, ``controller/tick`` and ``/diagnostics`` messages with
the stamps and log times of a lockstep run, encoded in bulk from rosbags-serialised
templates (:func:`~.cdr.fill_template`). Used by the tests and benchmarks of the bag
analysis (:mod:`.analyze`): a bag of an offline run must give that run's metrics.
``legacy_sigma``: σ as bags recorded before 2026-12-18 carry it
(:data:`~soft_arm_sim.io.topics.SIGMA_LEGACY_TYPE`, labelled ``sigma@<ns>``), which the
analysis still reads.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from soft_arm_sim.io import bag_writer, bagio, provenance
from soft_arm_sim.io import topics as T
from soft_arm_sim.arm.arm_model import ArmModel

from soft_arm_sim.io.cdr import cdr_layout, fill_template, multiarray_layout
from soft_arm_control.core.runlog import RunLog

LOG_EPOCH_NS = 1_700_000_000 * 10**9     # log time of the first state, ns since the epoch
TICK_BATCH = 10                          # controller/tick rows per message
BLOCK = 10_000 * TICK_BATCH              # states encoded at once


def _tick_batches(rows: np.ndarray) -> list[bytes]:
    """``controller/tick`` messages of TICK_BATCH rows each (dims ``tick``, ``field``)."""
    ts = bagio.typestore().types
    dim, w = ts['std_msgs/msg/MultiArrayDimension'], rows.shape[1]
    out = []
    for i in range(0, len(rows), TICK_BATCH):
        r = rows[i:i + TICK_BATCH]
        layout = ts['std_msgs/msg/MultiArrayLayout'](
            dim=[dim(label='tick', size=len(r), stride=len(r) * w),
                 dim(label='field', size=w, stride=w)], data_offset=0)
        out.append(bagio.serialize(ts[T.TYPES[T.TICK]](layout=layout, data=r.ravel()),
                                   T.TYPES[T.TICK]))
    return out


def _templates(arm: ArmModel, k: int) -> dict:
    """One rosbags-serialised example per written type, and its layout (numbers zero)."""
    ts = bagio.typestore().types
    hdr = ts['std_msgs/msg/Header'](stamp=ts['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                    frame_id=T.BASE_FRAME)
    zero_n = np.zeros(arm.n)
    msgs = {
        T.JOINT_STATES: ts[T.TYPES[T.JOINT_STATES]](header=hdr, name=list(arm.joint_names),
                                                       position=zero_n, velocity=zero_n,
                                                       effort=zero_n),
        T.TIP: ts[T.TYPES[T.TIP]](header=hdr, point=ts['geometry_msgs/msg/Point'](0., 0., 0.)),
        T.TARGET_VELOCITY: ts[T.TYPES[T.TARGET_VELOCITY]](
            header=hdr, vector=ts['geometry_msgs/msg/Vector3'](0., 0., 0.)),
    }
    msgs[T.TARGET] = msgs[T.TIP]
    msgs[T.SIGMA] = ts[T.TYPES[T.SIGMA]](                         # the controller's σ
        header=ts['std_msgs/msg/Header'](stamp=hdr.stamp, frame_id=''),
        name=T.sigma_names(k), position=np.zeros(0), velocity=np.zeros(0), effort=np.zeros(k))

    out = {}
    for topic, msg in msgs.items():
        raw = bagio.serialize(msg, T.TYPES[topic])
        lay = cdr_layout(raw, T.TYPES[topic])
        out[topic] = (np.frombuffer(raw, np.uint8), lay)
    return out


def runlog_to_bag(log: RunLog, path, storage: str = 'mcap', segment_s: float = 1e9,
                  tip: bool = True, target_every: int = 1, legacy_sigma: bool = False) -> Path:
    """Write a RunLog as the bag the ROS stack records (exact topic contract; tests and
    benchmarks). Log times: state k at LOG_EPOCH + t_k, tip +5 µs, its target −50 µs,
    sigma +210 µs; controller/tick in batches of TICK_BATCH rows (the controller's
    default), +220 µs after the batch's last state; segments split every ``segment_s``;
    one final /diagnostics per node; ``tip`` False: no ``tip`` topic (as the stack records
    by default); ``target_every`` k: a target (and its velocity) with every k-th state
    only (the stack's trajectory samples every 10 ms); ``legacy_sigma``: σ of the old type
    (see the module). Provenance ``config.params`` = the run's params."""
    arm = ArmModel(log.params)
    N, m, k = len(log), arm.m, log.sigma.shape[1]
    tpl = _templates(arm, k)
    stamp = np.round(np.asarray(log.t) * 1e9).astype(np.int64)
    effort = np.vstack([np.zeros((1, arm.n)), log.tau[:-1]])
    tick = np.zeros((N, len(T.TICK_FIELDS) + m + k))
    tick[:, 0], tick[:, 1] = log.t, np.linalg.norm(log.xd - log.x, axis=1)
    tick[:, 2] = np.where(np.isfinite(log.cond), log.cond, -1.0)   # the controller's −1: ∞
    tick[:, 3], tick[:, len(T.TICK_FIELDS):-k], tick[:, -k:] = log.clamped, log.xd, log.sigma
    end = LOG_EPOCH_NS + int(stamp[-1]) + 500 * 1000
    meta = provenance.provenance({'params': log.params})
    meta['experiment'] = log.params.get('experiment.name', '')
    topics = (T.JOINT_STATES,) + ((T.TIP,) if tip else ()) + (T.TARGET, T.TARGET_VELOCITY,
                                                             T.SIGMA, T.TICK)
    now = [LOG_EPOCH_NS + int(stamp[0]) - 50_000]
    types = {t: T.TYPES[t] for t in topics + (T.DIAGNOSTICS,)}
    if legacy_sigma:
        types[T.SIGMA] = T.SIGMA_LEGACY_TYPE
    with bag_writer.SegmentedBagWriter(path, storage, segment_s, types, meta,
                                  clock=lambda: now[0] * 1e-9) as w:
        for i in range(0, N, BLOCK):                  # a block at a time: bounded memory
            rows = slice(i, min(i + BLOCK, N))
            for log_ns, _, topic, raw in _events(tpl, stamp[rows], log, rows, effort, tick,
                                                 target_every, legacy_sigma):
                if topic not in topics:
                    continue
                now[0] = log_ns
                w.write(topic, log_ns, raw)
        now[0] = end
        w.write(T.DIAGNOSTICS, end, _diagnostics(end, N, log))
    return Path(path)


def _events(tpl: dict, stamp: np.ndarray, log: RunLog, rows: slice, effort, tick,
            target_every: int = 1, legacy_sigma: bool = False) -> list:
    """The messages of the states ``rows`` (a whole number of tick batches but the last),
    (log time, stream, topic, raw) in log-time order; targets with every
    ``target_every``-th state."""
    us = 1000
    n = len(stamp)
    tr = np.arange(rows.start, rows.stop)
    tr = tr[tr % target_every == 0]                  # the states that get a target
    ts = stamp[tr - rows.start]
    last_row = np.minimum(np.arange(TICK_BATCH - 1, n + TICK_BATCH - 1, TICK_BATCH), n - 1)
    streams = [
        (T.JOINT_STATES, stamp, fill_template(tpl[T.JOINT_STATES], stamp, {
            'position': log.q[rows], 'velocity': log.v[rows], 'effort': effort[rows]})),
        (T.TIP, stamp + 5 * us, fill_template(tpl[T.TIP], stamp, {'xyz': log.x[rows]})),
        (T.TARGET, ts - 50 * us, fill_template(tpl[T.TARGET], ts, {'xyz': log.xd[tr]})),
        (T.TARGET_VELOCITY, ts - 49 * us,
         fill_template(tpl[T.TARGET_VELOCITY], ts, {'xyz': log.vd[tr]})),
        (T.SIGMA, stamp + 210 * us, _legacy_sigma(stamp, log.sigma[rows])
         if legacy_sigma else
         fill_template(tpl[T.SIGMA], stamp, {'effort': log.sigma[rows]})),
        (T.TICK, stamp[last_row] + 220 * us, _tick_batches(tick[rows])),
    ]
    return sorted((LOG_EPOCH_NS + int(t), i, topic, raw)
                  for i, (topic, times, raws) in enumerate(streams)
                  for t, raw in zip(times, raws))


def _legacy_sigma(stamp: np.ndarray, sigma: np.ndarray) -> list[bytes]:
    """Old bags' σ messages, labelled ``sigma@<stamp ns>`` as the controller sent them
    until 2026-12-18, in bulk: one rosbags-serialised template per label length, digits
    and data written in place."""
    ts = bagio.typestore().types
    out: list = [None] * len(stamp)
    digits = np.array([len(str(int(v))) for v in stamp])
    for d in np.unique(digits):
        sel = np.flatnonzero(digits == d)
        dim = ts['std_msgs/msg/MultiArrayDimension'](label=T.sigma_label(10 ** (d - 1)),
                                                      size=sigma.shape[1], stride=sigma.shape[1])
        raw = bagio.serialize(ts[T.SIGMA_LEGACY_TYPE](layout=ts['std_msgs/msg/MultiArrayLayout'](
            dim=[dim], data_offset=0), data=np.zeros(sigma.shape[1])), T.SIGMA_LEGACY_TYPE)
        lay = multiarray_layout(raw)
        rows = np.tile(np.frombuffer(raw, np.uint8), (len(sel), 1))
        off, n = lay['labels'][0]
        text = np.array([str(int(v)).encode() for v in stamp[sel]])
        rows[:, off + n - int(d):off + n] = np.frombuffer(text.tobytes(), np.uint8).reshape(len(sel), -1)
        doff, count = lay['data']
        rows[:, doff:doff + 8 * count] = np.ascontiguousarray(sigma[sel], '<f8').view(np.uint8)
        for i, r in zip(sel, rows):
            out[i] = r.tobytes()
    return out


def _diagnostics(log_ns: int, N: int, log: RunLog) -> bytes:
    ts = bagio.typestore().types
    sec, nsec = divmod(int(round(log.t[-1] * 1e9)), 10**9)
    vals = {'simulator': {'states_published': N, 'sigma_received': N, 'watchdog_events': 0,
                          'states_answered_in_time': N, 'sigma_dropped_wrong_length': 0,
                          'sigma_dropped_nonfinite': 0, 'latency_median_ms': 0.21,
                          'latency_p99_ms': 0.21, 'diverged': log.diverged,
                          'states_planned': N,       # the simulator's final words on its run
                          'stop_reason': log.message or f'{N} states published: done'},
            'controller': {'ticks': N, 'targets_rejected_nonfinite': 0,
                           'targets_rejected_frame': 0, 'states_rejected_names': 0,
                           'states_rejected_length': 0, 'states_rejected_nonfinite': 0}}
    status = [ts['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0, name=name, message='runlog_to_bag', hardware_id='soft_arm',
        values=[ts['diagnostic_msgs/msg/KeyValue'](key=key, value=str(v)) for key, v in kv.items()])
        for name, kv in vals.items()]
    hdr = ts['std_msgs/msg/Header'](stamp=ts['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec),
                                    frame_id='')
    return bagio.serialize(ts[T.TYPES[T.DIAGNOSTICS]](header=hdr, status=status),
                           T.TYPES[T.DIAGNOSTICS])
