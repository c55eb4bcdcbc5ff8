"""sensor_msgs/JointState from its CDR bytes without building a message (no rclpy).

The byte layout (frame, names, counts) is parsed once per distinct layout
(:func:`~soft_arm_sim.io.cdr.cdr_layout`) and checked byte for byte on every message; the
float64 blocks are read in place. At 1 kHz this is several times cheaper than
deserialising a message object.
"""
from __future__ import annotations

import struct

import numpy as np

from soft_arm_sim.io import topics
from soft_arm_sim.io.cdr import cdr_layout

_TYPE = topics.TYPES[topics.JOINT_STATES]


class JointStateDecoder:
    """``decode(raw) -> (names, position, velocity, stamp_ns, effort)``; ValueError if
    undecodable (any block may be empty); ``topic`` names the stream in the error."""

    MAX_LAYOUTS = 16

    def __init__(self, topic: str = topics.JOINT_STATES):
        self._layouts: dict[int, dict] = {}
        self.topic = topic

    def decode(self, raw: bytes):
        lay = self._layouts.get(len(raw))
        if lay is None or any(raw[a:b] != ref for a, b, ref in lay['fixed']):
            try:
                lay = self._parse(raw)
            except (ValueError, IndexError, struct.error, UnicodeDecodeError) as exc:
                raise ValueError(f'undecodable {self.topic} ({exc})') from None
        (po, pn), (vo, vn), (eo, en) = lay['position'], lay['velocity'], lay['effort']
        sec, nsec = struct.unpack_from('<iI', raw, 4)
        return (lay['names'], np.frombuffer(raw, '<f8', pn, po).copy(),
                np.frombuffer(raw, '<f8', vn, vo).copy(), sec * 1_000_000_000 + nsec,
                np.frombuffer(raw, '<f8', en, eo).copy() if en else np.empty(0))

    def _parse(self, raw: bytes) -> dict:
        lay = cdr_layout(raw, _TYPE)
        (po, pn), (vo, vn), (eo, en) = lay['position'], lay['velocity'], lay['effort']
        spans = [(12, po), (po + 8 * pn, vo), (vo + 8 * vn, eo)]     # all but stamp, floats
        lay = {'names': tuple(lay['names']), 'position': (po, pn), 'velocity': (vo, vn),
               'effort': (eo, en),
               'fixed': [(a, b, bytes(raw[a:b])) for a, b in spans]}
        if len(self._layouts) < self.MAX_LAYOUTS:
            self._layouts[len(raw)] = lay
        return lay
