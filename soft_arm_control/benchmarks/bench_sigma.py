"""Micro-benchmark of σ on the hot path, as the nodes do it: the controller's σ message
(built and published) and the simulator's intake of it (decoded and checked by the
:class:`~soft_arm_sim.plant.sigma_gate.SigmaGate`); rclpy, no subscriber, so ``publish`` is
the serialisation and the RMW write.

It follows the contract of the tree it runs in, so the same command measures an older
checkout too (run it from that tree, with ``PYTHONPATH`` = that tree)::

    python -m soft_arm_control.benchmarks.bench_sigma [--calls 10000] [--k 2] [--repeats 9]

Prints, per operation, the least over ``repeats`` of the mean cost per call, µs (the
least: on a shared machine the other repeats measure the other processes too).
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def _per_call_us(fn, calls: int, repeats: int) -> float:
    """The least over ``repeats`` of the mean wall time of ``fn(i)`` over ``calls`` calls, µs."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for i in range(calls):
            fn(i)
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return float(np.min(out))


def _paths(k: int, pub, cls):
    """(publish σ_i answering state i ms, take the bytes of one σ) as the nodes of this
    tree do them."""
    from rclpy.serialization import deserialize_message, serialize_message

    from soft_arm_control.ros import messages
    from soft_arm_sim.plant.sigma_gate import SigmaGate
    gate = SigmaGate(k, 1e-3, 0.1, 1e4)
    if hasattr(messages, 'SigmaEncoder'):              # bytes of a JointState, raw intake
        enc = messages.SigmaEncoder(k)
        raw = enc.encode(np.zeros(k), 5_000_000)
        return (lambda s, ns: pub.publish(enc.encode(s, ns)),
                lambda: gate.check(raw, 1.0, lambda ns: True), raw)
    box = [messages.sigma_msg(np.zeros(k), 5_000_000)]  # before: a message object refilled

    def publish(s, ns):
        box[0] = messages.sigma_msg(s, ns, box[0])
        pub.publish(box[0])

    raw = serialize_message(box[0])

    def take():
        msg = deserialize_message(raw, cls)
        return gate.check(np.asarray(msg.data, dtype=float), msg.layout.dim[0].label, 1.0)
    return publish, take, raw


def bench(calls: int = 10000, k: int = 2, repeats: int = 9) -> dict:
    """{'type', 'bytes', 'publish_us', 'take_us'}: µs per call."""
    import rclpy

    from soft_arm_sim.io import topics
    from soft_arm_sim.ros.qos import STATE_QOS
    from soft_arm_sim.recording.record_plan import message_class

    cls = message_class(topics.TYPES[topics.SIGMA])
    rclpy.init()
    try:
        node = rclpy.create_node('bench_sigma')
        pub = node.create_publisher(cls, 'bench_sigma/sigma', STATE_QOS)
        sigmas = np.random.default_rng(0).normal(size=(calls, k))
        publish, take, raw = _paths(k, pub, cls)
        out = {'type': topics.TYPES[topics.SIGMA], 'bytes': len(raw),
               'publish_us': _per_call_us(lambda i: publish(sigmas[i], i * 1_000_000),
                                          calls, repeats),
               'take_us': _per_call_us(lambda i: take(), calls, repeats)}
        node.destroy_node()
        return out
    finally:
        rclpy.shutdown()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--calls', type=int, default=10000)
    ap.add_argument('--k', type=int, default=2, help='synergies (σ values)')
    ap.add_argument('--repeats', type=int, default=9)
    a = ap.parse_args(argv)
    res = bench(a.calls, a.k, a.repeats)
    print(f"{res['type']} ({res['bytes']} B, k = {a.k}): controller build + publish "
          f"{res['publish_us']:.2f} µs, simulator decode + check {res['take_us']:.2f} µs per "
          f"call ({a.calls} calls, least of {a.repeats})")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
