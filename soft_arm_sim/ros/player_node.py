"""``player`` node: republishes a recorded bag with its original timing.

Every message of the selected topics is published as the raw CDR bytes stored in the bag
(no deserialisation), in log-time order, message i at wall time
``start + (log_i − log_0) / rate``. Topic names are the recorded ones (relative contract
names resolve in the player's namespace); ``robot_description`` is latched
(``LATCHED_QOS``), everything else uses ``STATE_QOS``.

With ``publish_clock`` the player drives ``/clock`` for nodes with ``use_sim_time``: from
the header stamp of every stamped message (``clock_source: stamp``; the simulation time
of the recorded run) or from the log times, relative to the first (``clock_source: log``).
The clock never steps back within one pass (a loop restarts it). A bag that contains
``/clock`` itself is replayed as is and no clock is generated.

Plays in a worker thread while the main thread spins; exits 0 at the end of the bag
(after every reliable message is acknowledged, at most 1 s) unless ``loop``.
Parameters: see :data:`PLAYER_PARAMS`.
"""
from __future__ import annotations

import struct
import sys
import threading
import time
from pathlib import Path

import rclpy.executors
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock

from soft_arm_sim.io.bagio import bag_info, iter_raw, typestore
from soft_arm_sim.core.params import ConfigError, Param
from soft_arm_sim.ros.recorder_node import LATCHED_TOPICS, message_class
from soft_arm_sim.ros.node import SoftArmNode, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.io.topics import CLOCK

PLAYER_PARAMS = [
    Param('bag', '', 'bag to play: run folder, or a single .mcap/.db3 file'),
    Param('rate', 1.0, 'playback speed factor (2: twice as fast)', lo=1e-3, hi=1e3),
    Param('loop', False, 'start again at the end of the bag'),
    Param('topics', [''], "topics to play (as recorded); [''] = every topic in the bag"),
    Param('publish_clock', True, 'publish /clock (rosgraph_msgs/Clock) while playing'),
    Param('clock_source', 'stamp', 'stamp: header stamps; log: log times from 0',
          choices=('stamp', 'log')),
    Param('wait_for_subscribers', 0, 'before playing, wait until every played topic (and '
          '/clock) has this many subscriptions (0: start at once)', lo=0, hi=1000),
    Param('wait_timeout_s', 10.0, 'longest wait for subscribers, s', lo=0.0, hi=3600.0),
    Param('start_delay_s', 0.0, 'pause before the first message (after the wait), s: lets '
          'late-discovered subscribers finish matching', lo=0.0, hi=3600.0),
]

_STAMP = struct.Struct('<iI')


def has_header(msgtype: str) -> bool:
    """True if the first field of ``msgtype`` is a std_msgs/Header (stamp at CDR byte 4)."""
    fields = typestore().fielddefs[msgtype][1]
    return bool(fields) and fields[0][0] == 'header'


class Player(SoftArmNode):
    """Bag → topics, original timing / ``rate`` (see the module docstring)."""

    NODE_NAME = 'player'

    def __init__(self):
        super().__init__(self.NODE_NAME)
        self.p = p = declare_params(self, PLAYER_PARAMS)
        if not p['bag']:
            raise ConfigError('bag: give the bag to play (-p bag:=bags/<run>)')
        self.bag = Path(p['bag']).expanduser()
        if not self.bag.exists():
            raise ConfigError(f'bag: {self.bag} does not exist')
        recorded = {t: ty for t, (ty, n) in bag_info(self.bag)['topics'].items() if n}
        wanted = [t for t in p['topics'] if t]
        if missing := [t for t in wanted if t not in recorded]:
            raise ConfigError(f'topics: {", ".join(missing)} not in the bag (it has '
                              + ', '.join(recorded) + ')')
        self.types = {t: recorded[t] for t in (wanted or recorded)}
        self.pubs = {t: self.create_publisher(message_class(ty), t,
                                              LATCHED_QOS if t in LATCHED_TOPICS else STATE_QOS)
                     for t, ty in self.types.items()}
        self.stamped = {t for t, ty in self.types.items() if has_header(ty)}
        self.clock_pub = None
        if p['publish_clock'] and CLOCK not in recorded:
            self.clock_pub = self.create_publisher(Clock, CLOCK, STATE_QOS)
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play_all, name='player', daemon=True)
        self._thread.start()

    # -- worker thread
    def _wait_for_subscribers(self) -> None:
        need, deadline = self.p['wait_for_subscribers'], time.monotonic() + self.p['wait_timeout_s']
        pubs = dict(self.pubs)
        if self.clock_pub is not None:
            pubs[CLOCK] = self.clock_pub
        while need and not self._stop.is_set():
            short = [t for t, pub in pubs.items() if pub.get_subscription_count() < need]
            if not short:
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(f'playing without {need} subscriber(s) on '
                                          + ', '.join(short))
                return
            time.sleep(0.01)

    def _play_all(self) -> None:
        try:
            self._wait_for_subscribers()
            self._stop.wait(self.p['start_delay_s'])
            self.get_logger().info(f'playing {self.bag} ({len(self.pubs)} topics, '
                                   f'rate {self.p["rate"]})')
            while not self._stop.is_set():
                self._play_once()
                if not self.p['loop']:
                    break
            for pub in self.pubs.values():
                pub.wait_for_all_acked(Duration(seconds=1.0))
            self.get_logger().info(f'done: {self.published} messages')
            self.finish(0)
        except Exception as exc:  # noqa: BLE001 - report, exit non-zero
            if not self._stop.is_set():
                self.get_logger().error(f'playback failed: {type(exc).__name__}: {exc}')
                self.finish(1)

    def _play_once(self) -> None:
        rate, pubs, stamped = self.p['rate'], self.pubs, self.stamped
        use_stamp = self.p['clock_source'] == 'stamp'
        clock_pub, clock_ns = self.clock_pub, -1
        t0 = log0 = None
        for topic, _, log_ns, raw in iter_raw(self.bag, list(pubs)):
            if self._stop.is_set():
                return
            if t0 is None:
                t0, log0 = time.monotonic(), log_ns
            delay = t0 + (log_ns - log0) * 1e-9 / rate - time.monotonic()
            if delay > 5e-5:
                time.sleep(delay)
            if clock_pub is not None:
                if not use_stamp:
                    now_ns = log_ns - log0
                elif topic in stamped:
                    sec, nsec = _STAMP.unpack_from(raw, 4)
                    now_ns = sec * 1_000_000_000 + nsec
                else:
                    now_ns = -1
                if now_ns > clock_ns:
                    clock_ns = now_ns
                    msg = Clock()
                    msg.clock.sec, msg.clock.nanosec = divmod(now_ns, 1_000_000_000)
                    clock_pub.publish(msg)
            pubs[topic].publish(raw)
            self.published += 1

    def destroy_node(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        super().destroy_node()


def main(args=None) -> int:
    """Console script ``player`` (``ros2 run soft_arm player --ros-args -p bag:=…``)."""
    return run_node(Player, args, rclpy.executors.SingleThreadedExecutor)


if __name__ == '__main__':
    sys.exit(main())
