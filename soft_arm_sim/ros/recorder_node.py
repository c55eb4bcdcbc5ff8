"""``recorder`` node: writes the stack's topics into a segmented rosbag2 bag.

Subscribes raw (the CDR bytes from DDS, never deserialised) to every topic of ``topics``
and every ``poll_period_s`` takes what is queued (:class:`~soft_arm_sim.ros.executors.
PollingExecutor`: no wake-up per message, ≈ 20× less CPU than a callback per message at
1 kHz) and appends it to :class:`~soft_arm_sim.io.bagio.SegmentedBagWriter` with its DDS
receive time (system wall clock, ns since the epoch) as the log time — also under
``use_sim_time``, so log times measure real latencies; the simulation time is in the
messages' stamps. Topic names are stored as given (the relative contract names of
:mod:`soft_arm_sim.io.topics`), so a bag plays back into the player's namespace.

State-rate topics are reliable, KEEP_LAST ``queue_depth``; ``robot_description`` the
latched ``LATCHED_QOS``. A segment closes every ``segment_s`` s of wall time; SIGINT and
SIGTERM first let the queued messages in (until none came for 50 ms, at most ``drain_s``),
then close the open segment and write the final ``metadata.yaml``; a second signal stops
at once. After SIGKILL at most the open segment is lost. Publishes nothing (a count log at debug level, 1 Hz).

Parameters: see :data:`RECORDER_PARAMS`.
"""
from __future__ import annotations

import importlib
import sys
import time
from datetime import datetime
from pathlib import Path

import rclpy.logging
from rclpy.qos import QoSProfile

from soft_arm_sim.io.bagio import STORAGES, SegmentedBagWriter, provenance, transient_local_qos
from soft_arm_sim.core.params import ConfigError, Param, addressed_nodes, load_param_files, \
    node_overrides, parse_overrides
from soft_arm_sim.ros.executors import PollingExecutor, take_all
from soft_arm_sim.ros.node import SoftArmNode, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.io.topics import RECORDED, ROBOT_DESCRIPTION, TYPES

RECORDER_PARAMS = [
    Param('topics', list(RECORDED), 'topics to record (contract names); a topic outside '
          'the contract as name:pkg/msg/Type'),
    Param('bag_dir', 'bags', 'folder the run folder is created in'),
    Param('run_name', '', "bag folder name; '' = run_YYYYmmdd_HHMMSS (local time)"),
    Param('storage', 'mcap', 'rosbag2 storage plugin', choices=tuple(STORAGES)),
    Param('segment_s', 10.0, 'wall time per bag segment (file), s', lo=0.01, hi=86400.0),
    Param('config_files', [''], 'parameter files of the run (stored in the provenance)'),
    Param('overrides', [''], 'key=value overrides of the run (stored in the provenance)'),
    Param('experiment', '', 'experiment name (stored in the provenance)'),
    Param('poll_period_s', 0.01, 'period of taking the queued messages, s (the queues hold '
          'queue_depth messages per topic)', lo=1e-4, hi=1.0),
    Param('queue_depth', 2000, 'per-topic subscription queue (KEEP_LAST), messages: absorbs '
          'stalls of the recorder (2 s at 1 kHz)', lo=1, hi=1_000_000),
    Param('drain_s', 3.0, 'on SIGINT/SIGTERM keep taking queued messages until none came '
          'for 50 ms, at most this long, s', lo=0.0, hi=60.0),
]

LATCHED_TOPICS = {ROBOT_DESCRIPTION}
DRAIN_IDLE_S = 0.05      # after a signal: stop once no message came for this long, s


def topic_types(entries: list[str]) -> dict[str, str]:
    """``{topic: 'pkg/msg/Type'}`` for the ``topics`` parameter (ConfigError naming it)."""
    out = {}
    for entry in entries:
        name, sep, msgtype = entry.partition(':')
        if not sep:
            if name not in TYPES:
                raise ConfigError(f'topics: {name!r} is not a contract topic ('
                                  + ', '.join(TYPES) + '); give it as name:pkg/msg/Type')
            msgtype = TYPES[name]
        if msgtype.count('/') != 2:
            raise ConfigError(f'topics: {entry!r}: type must read pkg/msg/Type')
        out[name] = msgtype
    if not out:
        raise ConfigError('topics: nothing to record')
    return out


def message_class(msgtype: str):
    """The rclpy message class of ``'pkg/msg/Type'`` (ConfigError if not installed)."""
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f'topics: message type {msgtype} is not available: {exc}') from None


def run_config(files: list[str], overrides: list[str]) -> dict:
    """The run's merged configuration per node section of ``files`` (as ``--params-file``
    layers them), the overrides, and each file's text."""
    files = [f for f in files if f]
    over = parse_overrides([o for o in overrides if o])
    return {'nodes': {n: {**load_param_files(files, n), **node_overrides(over, n)}
                      for n in addressed_nodes(files)},
            'overrides': over,
            'files': {f: Path(f).read_text(encoding='utf-8') for f in files}}


class Recorder(SoftArmNode):
    """Raw subscriptions → :class:`SegmentedBagWriter` (see the module docstring)."""

    NODE_NAME = 'recorder'

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.p = p = declare_params(self, RECORDER_PARAMS)
        self.types = topic_types(p['topics'])
        self.POLL_PERIOD_S = p['poll_period_s']
        run = p['run_name'] or datetime.now().strftime('run_%Y%m%d_%H%M%S')
        self.bag_path = Path(p['bag_dir']).expanduser() / run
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
        self.writer = SegmentedBagWriter(
            self.bag_path, storage=p['storage'], segment_s=p['segment_s'], topics=self.types,
            metadata=meta, qos={t: transient_local_qos() for t in self.types
                                if t in LATCHED_TOPICS})
        self.count = 0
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
        """Write every queued message (log time = DDS receive time), close the segment if
        it is due, drain or stop after a signal (called every POLL_PERIOD_S)."""
        write, got = self.writer.write, 0
        for topic, sub in self._subs.items():
            for raw, received_ns in take_all(sub):
                write(topic, received_ns, raw)
                got += 1
        self.count += got
        self.writer.poll()
        now = time.monotonic()
        if self._stop_at is not None:
            self._check_stop(now)
        if now >= self._next_log:
            self._next_log = now + 1.0
            self.get_logger().debug(f'{self.count} messages, {len(self.writer.closed)} '
                                    'closed segments')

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
            writer.close()
            # the context may be shut down already (SIGINT): log without /rosout
            rclpy.logging.get_logger('recorder_bag').info(f'bag closed: {self.bag_path} ({writer.message_count} '
                                   f'messages, {len(writer.closed)} segments)')
            self.writer = None
        super().destroy_node()


def main(args=None) -> int:
    """Console script ``recorder`` (``ros2 run soft_arm recorder``)."""
    return run_node(Recorder, args, PollingExecutor)


if __name__ == '__main__':
    sys.exit(main())
