"""The state estimator's model of one control period (no rclpy).

* :class:`SharedModel` — the controller's arm as the plant integrator
  (:class:`~soft_arm_sim.plant.integrator.Plant`) sees it, with Pinocchio data of its own;
* :func:`transition` — F = ∂x⁺/∂x of the plant's step map over one period, the stability
  function R(hA) of the integrator (ROS2, L-stable; or implicit Euler) at
  A = ∂(q̇, q̈)/∂(q, q̇) of eq. (1), to the power of the steps per period;
* :func:`periods_apart` — the control periods between two state stamps.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from soft_arm_sim.plant.integrator import ROS2_GAMMA

from soft_arm_control.core.scale_filter import zoh


class SharedModel:
    """The controller's arm as the :class:`Plant` integrator sees it, with Pinocchio data
    of its own (the controller's data keeps its factorisation): K, D and the inertias are
    the arm's, read live."""

    def __init__(self, arm):
        self.arm, self.model, self.n = arm, arm.model, arm.n
        self.data = arm.model.createData()
        self.elastic = arm.elastic                 # K q + D q̇ of the arm (its K, D live)

    K = property(lambda self: self.arm.K)
    D = property(lambda self: self.arm.D)


def periods_apart(stamp: int, before: int | None, period_ns: float) -> int:
    """Control periods (≥ 1) from the state ``before`` to ``stamp`` (ns)."""
    return 1 if before is None else max(1, int(round((stamp - before) / period_ns)))


def transition(view: SharedModel, method: str, h: float, substeps: int, x: np.ndarray,
               tau: np.ndarray, scales=None) -> np.ndarray:
    """F (2n × 2n) over one control period of ``substeps`` integrator steps of ``h`` s
    (``method`` 'ros2' or 'euler') from x = (q rad, q̇ rad/s) under τ held (N·m): A from
    Pinocchio's ABA derivatives minus B⁻¹K, B⁻¹D. ``scales``: the
    :class:`~.scale_filter.ScaleFilter` is given the same linearisation."""
    arm, model, data = view.arm, view.model, view.data
    n = arm.n
    q, v = x[:n], x[n:]
    pin.computeABADerivatives(model, data, q, v, tau - arm.elastic(q, v))
    Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = data.ddq_dq - Minv @ arm.K
    A[n:, n:] = data.ddq_dv - Minv @ arm.D
    z, eye = h * A, np.eye(2 * n)
    if method == 'euler':
        R = M = k1 = np.linalg.inv(eye - z)
    else:
        M = np.linalg.inv(eye - ROS2_GAMMA * z)
        k1 = M @ z
        k2 = M @ (z + (z - 2 * eye) @ k1)
        R = eye + 1.5 * k1 + 0.5 * k2
    R1, R = R, np.linalg.matrix_power(R, substeps) if substeps > 1 else R
    if scales is not None:
        scales.relinearised(Minv, x, tau, zoh(A, R, R1, M, k1, h, method, substeps))
    return R
