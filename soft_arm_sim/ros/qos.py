"""QoS profiles of the topic contract, the steady clock, fast message fields (rclpy)."""
from __future__ import annotations

import array

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# State-rate topics (joint_states, tip, sigma, target, tick): reliable and deep enough that
# a recorder never loses a message at 1 kHz.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Published once, kept for late joiners (robot_description).
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def steady_clock() -> Clock:
    """A steady (monotonic wall) clock, for timers that must not follow sim time."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def as_array(x) -> array.array:
    """float64 vector → array.array('d'), the fast path of sequence<double> fields."""
    out = array.array('d')
    out.frombytes(np.ascontiguousarray(x, dtype=float).tobytes())
    return out
