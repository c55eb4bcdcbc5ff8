"""Test support for bags: rewriting a bag with messages dropped or added, comparing two
metrics dicts, a JointState as CDR bytes."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_sim.io import bag_reader, bag_writer, bagio, provenance
from soft_arm_sim.io import topics as T

def rewrite_bag(bag, path, extra=(), drop=lambda topic, i: False):
    """A copy of ``bag`` without the messages ``drop`` names and with ``extra``
    ``(topic, log_ns, raw)`` added (log-time order), as one segment."""
    msgs = []
    seen: dict = {}
    for topic, _, log_ns, raw in bag_reader.iter_raw(bag):
        i = seen[topic] = seen.get(topic, -1) + 1
        if not drop(topic, i):
            msgs.append((log_ns, topic, bytes(raw)))
    msgs += [(t, topic, raw) for topic, t, raw in extra]
    msgs.sort(key=lambda m: m[0])
    meta = provenance.read_metadata(bag)
    with bag_writer.SegmentedBagWriter(path, topics={t: T.TYPES[t] for t in {m[1] for m in msgs}},
                                  metadata=meta, segment_s=1e9) as w:
        for log_ns, topic, raw in msgs:
            w.write(topic, log_ns, raw)
    return path


def same_metrics(a: dict, b: dict, rel=1e-6):
    for key, va in a.items():
        vb = b[key]
        if isinstance(va, float):
            assert vb == pytest.approx(va, rel=rel, abs=1e-12), key
        else:
            assert va == vb, key


def joint_state(k: int) -> bytes:
    ts = bagio.typestore()
    JointState, Header, Time = (ts.types[t] for t in (
        'sensor_msgs/msg/JointState', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'))
    q = np.sin(0.01 * k + np.arange(3))
    msg = JointState(header=Header(stamp=Time(sec=k // 1000, nanosec=(k % 1000) * 1_000_000),
                                   frame_id='base'),
                     name=['j0', 'j1', 'j2'], position=q, velocity=-q, effort=2 * q)
    return bagio.serialize(msg, T.TYPES[T.JOINT_STATES])
