"""``recorder`` node: writes the stack's topics into a segmented rosbag2 bag.

Subscribes raw (the CDR bytes from DDS, never deserialised) to every topic of ``topics``
and every ``poll_period_s`` takes what is queued (:class:`~soft_arm_sim.ros.ros_util.
PollingExecutor`: no wake-up per message, ≈ 20× less CPU than a callback per message at
1 kHz) and appends it to :class:`~soft_arm_sim.io.bag_writer.SegmentedBagWriter` with its DDS
receive time (system wall clock, ns since the epoch) as the log time — also under
``use_sim_time``, so log times measure real latencies; the simulation time is in the
messages' stamps. Topic names are stored as given (the relative contract names of
:mod:`soft_arm_sim.io.topics`), so a bag plays back into the player's namespace.

State-rate topics are reliable, KEEP_LAST ``queue_depth``; ``robot_description`` the
latched ``LATCHED_QOS``. A segment closes every ``segment_s`` s of wall time; SIGINT and
SIGTERM first let the queued messages in (until none came for 50 ms, at most ``drain_s``),
then close the open segment and write the final ``metadata.yaml``; a second signal stops
at once. After SIGKILL at most the open segment is lost.

No silent loss: the stamps of the gridded topics are counts (:mod:`~soft_arm_sim.io.gaps`),
so every message missing between two received ones is counted per topic (lost on the way,
or never sent: a σ the controller did not compute); the counts go to
``/diagnostics`` (status ``recorder``, ``diagnostics_rate_hz``), into every
``metadata.yaml`` (``custom_data['soft_arm.recorder']``) and into the final log line.

Full disk: when less than ``min_free_mb`` is free (or a write fails), the recorder closes
what it has (every message written until then stays readable), says so in one line,
stops recording (its subscriptions are destroyed: nothing waits on it) and goes on until
it is stopped; then it exits with :data:`EXIT_WRITE_FAILED`. ``run_name`` is one folder
name inside ``bag_dir`` (no separator, no ``..``); ``config_files`` must be ROS parameter
files (``.yaml``), the only files whose text the provenance copies.

Parameters: see :data:`~soft_arm_sim.recording.record_plan.RECORDER_PARAMS`.
"""
from __future__ import annotations

import sys
import time

import rclpy.logging
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile

from soft_arm_sim.io.provenance import RECORDER_KEY, provenance
from soft_arm_sim.io.bag_writer import SegmentedBagWriter
from soft_arm_sim.io.bagio import transient_local_qos
from soft_arm_sim.io.gaps import GapCounter, stamp_of
from soft_arm_sim.config.params import ConfigError
from soft_arm_sim.recording.record_plan import DRAIN_IDLE_S, EXIT_WRITE_FAILED, LATCHED_TOPICS, \
    RECORDER_PARAMS, bag_path, message_class, run_config, topic_types
from soft_arm_sim.ros.executors import PollingExecutor, take_all
from soft_arm_sim.ros.node import SoftArmNode, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.io.topics import DIAGNOSTICS

class Recorder(SoftArmNode):
    """Raw subscriptions → :class:`SegmentedBagWriter` (see the module docstring)."""

    NODE_NAME = 'recorder'

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.p = p = declare_params(self, RECORDER_PARAMS)
        self.types = topic_types(p['topics'])
        self.POLL_PERIOD_S = p['poll_period_s']
        self.bag_path = bag_path(p['bag_dir'], p['run_name'])
        if self.bag_path.exists() and any(self.bag_path.iterdir()):
            raise ConfigError(f'run_name: bag {self.bag_path} exists already')
        try:
            config = run_config(p['config_files'], p['overrides'])
        except OSError as exc:
            raise ConfigError(f'config_files: {exc}') from None
        meta = provenance(config, [f for f in p['config_files'] if f])
        meta.update(experiment=p['experiment'], recorder_params=p,
                    namespace=self.get_namespace())
        classes = {t: message_class(ty) for t, ty in self.types.items()}
        self.stored = {t: self.resolve_topic_name(t) for t in self.types}   # absolute, as rosbag2
        self.writer = SegmentedBagWriter(
            self.bag_path, storage=p['storage'], segment_s=p['segment_s'],
            topics={self.stored[t]: ty for t, ty in self.types.items()},
            metadata=meta, qos={self.stored[t]: transient_local_qos() for t in self.types
                                if t in LATCHED_TOPICS},
            min_free_bytes=int(p['min_free_mb'] * 2**20))
        self.gaps = {t: GapCounter() for t, ty in self.types.items() if stamp_of(t, ty)}
        self.count = 0
        self._failure_logged = False
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._diag_period = 1.0 / p['diagnostics_rate_hz']
        self._next_diag = time.monotonic() + self._diag_period
        self._stop_at = None
        self._count_at_check = 0
        deep = QoSProfile(history=STATE_QOS.history, depth=p['queue_depth'],
                          reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
        self._subs = {
            t: self.create_subscription(classes[t], t, lambda _m: None,
                                        LATCHED_QOS if t in LATCHED_TOPICS else deep, raw=True)
            for t in self.types}
        self._next_log = time.monotonic() + 1.0
        self.get_logger().info(f'recording {len(self.types)} topics into {self.bag_path} '
                               f'({p["storage"]}, segments of {p["segment_s"]} s)')

    def poll(self) -> None:
        """Write every queued message (log time = DDS receive time), count the gaps in
        its stamps, close the segment if it is due, publish /diagnostics, drain or stop
        after a signal (called every POLL_PERIOD_S)."""
        write, got, gaps = self.writer.write, 0, self.gaps
        for topic, sub in self._subs.items():
            counter = gaps.get(topic)
            read, stored = stamp_of(topic, self.types[topic]), self.stored[topic]
            for raw, received_ns in take_all(sub):
                write(stored, received_ns, raw)
                if counter is not None:
                    counter.add(read(raw))
                got += 1
        self.count += got
        self.writer.poll()
        if self.writer.failed is not None and not self._failure_logged:
            self._on_write_failure()
        now = time.monotonic()
        if self._stop_at is not None:
            self._check_stop(now)
        if now >= self._next_diag:
            self._next_diag = now + self._diag_period
            self.writer.set_custom(RECORDER_KEY, self.status())
            self.publish_diagnostics()

    def status(self) -> dict:
        """The recorder's account: messages written / dropped, gaps per gridded topic,
        the write failure (None)."""
        w = self.writer
        return {'messages_received': self.count, 'messages_written': w.message_count,
                'messages_dropped_after_failure': w.dropped,
                'segments': len(w.closed), 'write_failed': w.failed,
                'lost': {t: g.lost for t, g in self.gaps.items()},
                'gaps': {t: g.figures() for t, g in self.gaps.items()}}

    def publish_diagnostics(self) -> None:
        """Status ``recorder`` on /diagnostics: counts, lost messages per topic, failure."""
        st = self.status()
        vals = {'messages_received': st['messages_received'],
                'messages_written': st['messages_written'],
                'messages_dropped_after_failure': st['messages_dropped_after_failure'],
                'segments': st['segments'],
                **{f'lost_{t}': g['lost'] for t, g in st['gaps'].items()},
                **{f'gaps_{t}': g['gaps'] for t, g in st['gaps'].items()},
                'lost_total': sum(st['lost'].values())}
        msg = DiagnosticStatus(name=self.NODE_NAME, hardware_id='soft_arm')
        if st['write_failed']:
            msg.level, msg.message = DiagnosticStatus.ERROR, f'not recording: {st["write_failed"]}'
        elif vals['lost_total']:
            msg.level, msg.message = DiagnosticStatus.WARN, f'{vals["lost_total"]} messages lost'
        else:
            msg.level, msg.message = DiagnosticStatus.OK, 'recording'
        msg.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[msg])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def _on_write_failure(self) -> None:
        """One line, no more subscriptions (nothing waits on the recorder), exit status
        EXIT_WRITE_FAILED at the end; the node stays up until it is stopped."""
        self._failure_logged = True      # the exit status is set in destroy_node: a signal
        for sub in self._subs.values():
            self.destroy_subscription(sub)
        self._subs = {}
        self.get_logger().error(
            f'bag writing failed ({self.writer.failed}): {self.bag_path} closed with '
            f'{self.writer.message_count} readable messages in {len(self.writer.closed)} '
            f'segments; not recording any more (exit status {EXIT_WRITE_FAILED} at the end)')
        self.publish_diagnostics()

    def on_signal(self, name: str) -> None:
        """First SIGINT/SIGTERM: drain the subscriptions' queues, then stop; second: stop."""
        if self._stop_at is not None:
            self.finish(0)
            return
        self.get_logger().info(f'{name}: closing the bag')
        self._stop_at = self._last_message = time.monotonic()
        self._count_at_check = self.count

    def _check_stop(self, now: float) -> None:
        """Stop once no message came for DRAIN_IDLE_S, or drain_s after the signal."""
        if self.count != self._count_at_check:
            self._count_at_check, self._last_message = self.count, now
        if now - self._last_message >= DRAIN_IDLE_S or now - self._stop_at >= self.p['drain_s']:
            self.finish(0)

    def destroy_node(self) -> None:
        """Close the bag (final segment and metadata) before the node goes away."""
        writer = getattr(self, 'writer', None)
        if writer is not None:
            writer.set_custom(RECORDER_KEY, self.status())
            writer.close()
            lost = ', '.join(f'{t} {g.lost}' for t, g in self.gaps.items()) or 'none counted'
            state = f'; FAILED: {writer.failed}' if writer.failed else ''
            # the context may be shut down already (SIGINT): log without /rosout
            rclpy.logging.get_logger('recorder_bag').info(
                f'bag closed: {self.bag_path} ({writer.message_count} messages, '
                f'{len(writer.closed)} segments; missing in the stamps: {lost}{state})')
            if writer.failed:
                self.exit_code = EXIT_WRITE_FAILED
            self.writer = None
        super().destroy_node()


def main(args=None) -> int:
    """Console script ``recorder`` (``ros2 run soft_arm recorder``)."""
    return run_node(Recorder, args, PollingExecutor)


if __name__ == '__main__':
    sys.exit(main())
