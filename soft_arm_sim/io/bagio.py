"""rosbag2 bags of the stack: the layout and the message type store (CDR ↔ messages).
Writing is :mod:`.bag_writer`, reading :mod:`.bag_reader`, provenance :mod:`.provenance`.

Bag layout (the standard rosbag2 split layout, readable by ``rosbags`` and ``ros2 bag info``)::

    bags/<run>/
        metadata.yaml      rosbag2 v9 metadata; rewritten (atomically) each time a segment
                           closes, so it always lists exactly the closed segments
        provenance.json    config, git commit, versions, command line, host, start time
        <run>_0.mcap       closed segments (or <run>_<i>.db3 with storage sqlite3)
        <run>_1.mcap
        <run>_2/<run>_2.mcap   the segment being written; moved up when it closes

Messages are stored as the raw CDR bytes received from DDS, with the receive time as the
log time (ns since the epoch). The provenance is also in ``metadata.yaml`` as
``custom_data['soft_arm.provenance']`` (a JSON string; rosbag2 custom data is str → str),
the recorder's counts and gaps as ``custom_data['soft_arm.recorder']``.
"""
from __future__ import annotations

from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, \
    QosTime
from rosbags.typesys import Stores, get_typestore

_typestore = None


def typestore():
    """The rosbags type store of ROS 2 Jazzy message types (built once)."""
    global _typestore
    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


def deserialize(raw: bytes | memoryview, msgtype: str) -> Any:
    """CDR bytes → rosbags message object (fields named as in the .msg, e.g. ``.position``)."""
    return typestore().deserialize_cdr(raw, msgtype)


def serialize(msg: Any, msgtype: str) -> bytes:
    """rosbags message object → CDR bytes (little endian), as DDS sends them."""
    return bytes(typestore().serialize_cdr(msg, msgtype))


def transient_local_qos(depth: int = 1) -> Qos:
    """The offered QoS of a latched topic (robot_description), for ``metadata.yaml``."""
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL, QosTime(0, 0), QosTime(0, 0),
               QosLiveliness.AUTOMATIC, QosTime(0, 0), False)
