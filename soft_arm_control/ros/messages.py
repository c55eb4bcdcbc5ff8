"""The controller's outgoing messages: σ stamped with the state it answers, and
``controller/tick`` rows (rclpy message types only).

σ goes out as the CDR bytes of its sensor_msgs/JointState (:class:`SigmaEncoder`, written
in place: no message object per state, as the simulator's ``joint_states``);
:func:`sigma_msg` builds the same message as an object (by hand, tools, tests).
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import JointStateEncoder
from soft_arm_sim.ros.qos import as_array


def sigma_msg(sigma: np.ndarray, stamp_ns: int, msg: JointState | None = None) -> JointState:
    """``sigma`` answering the state stamped ``stamp_ns``: sensor_msgs/JointState with
    ``header.stamp`` = that stamp, ``frame_id`` '', ``name`` =
    :func:`~soft_arm_sim.io.topics.sigma_names`, ``effort`` = σ (N·m or N), no position or
    velocity; ``msg`` (a previous one of the same k) is refilled in place (stamp, effort)."""
    if msg is None or len(msg.name) != sigma.size:
        msg = JointState(name=topics.sigma_names(sigma.size))
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.effort = as_array(sigma)
    return msg


class SigmaEncoder:
    """The bytes of :func:`sigma_msg` (what rclpy serialises, padding zeroed), k σ values;
    one buffer refilled in place per σ (``Publisher.publish`` takes bytes)."""

    def __init__(self, k: int):
        self.k = k
        self._enc = JointStateEncoder(topics.sigma_names(k), '', (0, 0, k))

    def encode(self, sigma: np.ndarray, stamp_ns: int) -> bytes:
        """The bytes of ``sigma`` (k values, N·m or N; τ = S σ, eq. (20)) answering the
        state stamped ``stamp_ns`` (ns); ValueError for another k."""
        if len(sigma) != self.k:
            raise ValueError(f'σ has {len(sigma)} values, this encoder k = {self.k}')
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return self._enc.encode(sec, nsec, (), (), sigma)


def tick_msg(rows: list[list[float]]) -> Float64MultiArray:
    """``controller/tick``: rows × fields, row major (dims ``tick``, ``field``)."""
    w = len(rows[0])
    msg = Float64MultiArray(data=[c for row in rows for c in row])
    msg.layout.dim = [MultiArrayDimension(label='tick', size=len(rows), stride=len(rows) * w),
                      MultiArrayDimension(label='field', size=w, stride=w)]
    return msg


def tick_row(stamp_ns: int, cmd, xd, compute_s: float) -> list[float]:
    """One row: :data:`~soft_arm_sim.io.topics.TICK_FIELDS`, the target used (m), σ (k)."""
    cond = cmd.cond if np.isfinite(cmd.cond) else -1.0
    return [stamp_ns * 1e-9, float(np.linalg.norm(np.asarray(xd) - cmd.x)), cond,
            float(cmd.clamped), float(cmd.saturated), cmd.damping, compute_s] + \
        cmd.x_target.tolist() + cmd.sigma.tolist()
