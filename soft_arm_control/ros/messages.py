"""The controller's outgoing messages: σ with the stamp of the state it answers, and
``controller/tick`` rows (rclpy message types only)."""
from __future__ import annotations

import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from soft_arm_sim.io import topics
from soft_arm_sim.ros.qos import as_array


def sigma_msg(sigma: np.ndarray, stamp_ns: int,
              msg: Float64MultiArray | None = None) -> Float64MultiArray:
    """``sigma`` answering the state stamped ``stamp_ns`` (one dim labelled
    :func:`~soft_arm_sim.io.topics.sigma_label`); ``msg`` (a previous one) is refilled."""
    if msg is None or len(msg.data) != sigma.size:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(size=sigma.size, stride=sigma.size)]
    msg.layout.dim[0].label = topics.sigma_label(stamp_ns)
    msg.data = as_array(sigma)
    return msg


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
