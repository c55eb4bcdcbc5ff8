"""The nodes' /diagnostics message, built once (rclpy message types only)."""
from __future__ import annotations

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def stamp_of(ns: int) -> Time:
    """builtin_interfaces/Time of ``ns`` nanoseconds (simulation time)."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def diagnostic_array(name: str, level: int, message: str, values: dict,
                     stamp_ns: int) -> DiagnosticArray:
    """One status ``name`` (hardware ``soft_arm``) with ``values`` as key/value strings,
    stamped in simulation time (``stamp_ns``), like every stamp of a run."""
    st = DiagnosticStatus(name=name, hardware_id='soft_arm', level=level, message=message)
    st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    arr = DiagnosticArray(status=[st])
    arr.header.stamp = stamp_of(stamp_ns)
    return arr
