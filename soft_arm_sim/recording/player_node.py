"""``player`` node: republishes a recorded bag with its original timing.

Every message of the selected topics is published as the raw CDR bytes stored in the bag
(no deserialisation), in log-time order, message i at wall time
``start + (log_i − log_0) / rate``. Topic names are the recorded ones (relative contract
names resolve in the player's namespace); ``robot_description`` is latched
(``LATCHED_QOS``), everything else uses ``STATE_QOS``.

With ``publish_clock`` the player drives ``/clock`` for nodes with ``use_sim_time``
(``clock_source: stamp``, the default) with the recorded simulation time: the bag's own
``/clock`` replayed as recorded if it has one, else one Clock per message of the first
of :data:`CLOCK_TOPICS` in the bag (``joint_states``), equal to its header stamp and
published just before it, so a consumer sees ``/clock`` = the stamp of the last played
state. No other stamp drives it: ``/diagnostics`` (the recorder stamps its own in wall
time) and foreign topics may carry any clock. The source topic is read even when
``topics`` does not play it. The clock never steps back within one pass (a repeated
stamp, e.g. the state a lockstep simulator repeats while it waits, is not republished;
a loop restarts it). ``clock_source: log``: the log times of the played messages,
relative to the first (a bag without simulation stamps).

Plays in a worker thread while the main thread spins; exits 0 at the end of the bag
(after every reliable message is acknowledged, at most 1 s) unless ``loop``.
Parameters: see :data:`PLAYER_PARAMS`.
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import rclpy.executors
from rclpy.duration import Duration
from rosgraph_msgs.msg import Clock

from soft_arm_sim.io.bag_reader import bag_info, iter_raw
from soft_arm_sim.io.gaps import header_stamp_ns
from soft_arm_sim.config.params import ConfigError, Param
from soft_arm_sim.recording.record_plan import LATCHED_TOPICS, message_class
from soft_arm_sim.ros.node import SoftArmNode, run_node
from soft_arm_sim.ros.parameters import declare_params
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.io.topics import CLOCK, GROUND_TRUTH, JOINT_STATES, TARGET, TIP

PLAYER_PARAMS = [
    Param('bag', '', 'bag to play: run folder, or a single .mcap/.db3 file'),
    Param('rate', 1.0, 'playback speed factor (2: twice as fast)', lo=1e-3, hi=1e3),
    Param('loop', False, 'start again at the end of the bag'),
    Param('topics', [''], "topics to play (as recorded); [''] = every topic in the bag"),
    Param('publish_clock', True, 'publish /clock (rosgraph_msgs/Clock) while playing'),
    Param('clock_source', 'stamp', 'stamp: the recorded simulation time (the bag\'s /clock, '
          'else the joint_states stamps); log: log times from 0',
          choices=('stamp', 'log')),
    Param('wait_for_subscribers', 0, 'before playing, wait until every played topic (and '
          '/clock) has this many subscriptions (0: start at once)', lo=0, hi=1000),
    Param('wait_timeout_s', 10.0, 'longest wait for subscribers, s', lo=0.0, hi=3600.0),
    Param('start_delay_s', 0.0, 'pause before the first message (after the wait), s: lets '
          'late-discovered subscribers finish matching', lo=0.0, hi=3600.0),
]

#: topics whose header stamps are the simulation time, the first in the bag drives /clock
CLOCK_TOPICS = (JOINT_STATES, GROUND_TRUTH, TIP, TARGET)


def _clock_msg(ns: int) -> Clock:
    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
    return msg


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
        use_stamp = p['clock_source'] == 'stamp'
        self.types = {t: recorded[t] for t in (wanted or recorded)
                      if not (p['publish_clock'] and t == CLOCK)}   # /clock: see below
        self.pubs = {t: self.create_publisher(message_class(ty), t,
                                              LATCHED_QOS if t in LATCHED_TOPICS else STATE_QOS)
                     for t, ty in self.types.items()}
        self.clock_pub = self.clock_topic = None
        if p['publish_clock']:
            self.clock_pub = self.create_publisher(Clock, CLOCK, STATE_QOS)
            self.clock_topic = next((t for t in (CLOCK, *CLOCK_TOPICS) if t in recorded),
                                    None) if use_stamp else None
            if use_stamp and self.clock_topic is None:
                self.get_logger().warning('no simulation time in the bag (no /clock, '
                                          + ', '.join(CLOCK_TOPICS) + '): no /clock')
                self.clock_pub = None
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
        rate, pubs, clock_topic = self.p['rate'], self.pubs, self.clock_topic
        clock_pub, clock_ns = self.clock_pub, -1
        from_log = clock_pub is not None and clock_topic is None
        t0 = log0 = None
        for topic, _, log_ns, raw in iter_raw(self.bag, {*pubs, clock_topic} - {None}):
            if self._stop.is_set():
                return
            if t0 is None:
                t0, log0 = time.monotonic(), log_ns
            delay = t0 + (log_ns - log0) * 1e-9 / rate - time.monotonic()
            if delay > 5e-5:
                time.sleep(delay)
            if topic == clock_topic:
                clock_ns = self._tick_clock(raw, clock_ns)
            elif from_log and topic in pubs and log_ns - log0 > clock_ns:
                clock_ns = log_ns - log0
                clock_pub.publish(_clock_msg(clock_ns))
            if topic in pubs:
                pubs[topic].publish(raw)
                self.published += 1

    def _tick_clock(self, raw, clock_ns: int) -> int:
        """Publish /clock for a message of the clock source (the recorded /clock as it is,
        else a Clock at the header stamp) if it is later than ``clock_ns``; the clock."""
        now_ns = header_stamp_ns(raw)       # a Clock's time sits where a Header's stamp does
        if now_ns is None or now_ns <= clock_ns:
            return clock_ns
        self.clock_pub.publish(raw if self.clock_topic == CLOCK else _clock_msg(now_ns))
        return now_ns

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
