"""``arm_markers``: the arm as one LINE_LIST marker, links coloured by |τ| (as Fig. 5).

Link i is drawn from joint i to joint i+1 (``ArmModel.points``) and coloured by the
magnitude of the torque on its joint(s) (the norm over a spatial segment's two joints),
on a linear blue (0) → red (the largest |τ| of the arm at that instant) map.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from soft_arm_sim.arm.arm_model import ArmModel

__all__ = ['MarkerArray', 'arm_markers', 'link_torques', 'torque_colors']


def link_torques(arm: ArmModel, tau: np.ndarray) -> np.ndarray:
    """|τ| per link (N·m): the joint torque, or the norm over a segment's joints."""
    per = arm.n // arm.n_links
    return np.linalg.norm(np.asarray(tau, dtype=float).reshape(arm.n_links, per), axis=1)


def torque_colors(mag: np.ndarray) -> np.ndarray:
    """RGB rows in [0, 1]: blue for 0, red for max(mag) (all blue when max is 0)."""
    top = float(np.max(mag)) if mag.size else 0.0
    s = mag / top if top > 0 else np.zeros_like(mag)
    return np.column_stack([s, np.zeros_like(s), 1.0 - s])


def arm_markers(arm: ArmModel, q: np.ndarray, tau: np.ndarray, stamp, frame: str,
                radius: float) -> MarkerArray:
    """MarkerArray with one LINE_LIST (width 2·radius, m) of the arm at q (rad)."""
    pts = arm.points(q)
    rgb = torque_colors(link_torques(arm, tau))
    mk = Marker(type=Marker.LINE_LIST, action=Marker.ADD, ns='arm', id=0)
    mk.header.stamp, mk.header.frame_id = stamp, frame
    mk.pose.orientation.w = 1.0
    mk.scale.x = max(2.0 * radius, 1e-3)
    mk.color = ColorRGBA(r=0.0, g=0.0, b=1.0, a=1.0)
    for i in range(arm.n_links):
        c = ColorRGBA(r=float(rgb[i, 0]), g=float(rgb[i, 1]), b=float(rgb[i, 2]), a=1.0)
        for p in (pts[i], pts[i + 1]):
            mk.points.append(Point(x=float(p[0]), y=float(p[1]), z=float(p[2])))
            mk.colors.append(c)
    return MarkerArray(markers=[mk])
