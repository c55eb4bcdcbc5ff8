"""player node: a bag written by bagio, played by a real player process, received here."""
import subprocess
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from soft_arm_sim.io import bag_writer, bagio
from soft_arm_sim.ros.qos import LATCHED_QOS, STATE_QOS
from soft_arm_sim.io.topics import CLOCK, DIAGNOSTICS, JOINT_STATES, ROBOT_DESCRIPTION, TIP, TYPES

TICKS = 200
SPACING_NS = 5_000_000     # 5 ms of log time between ticks: a 1 s bag
RATE = 2.0
WAIT_S = 30.0
STAMPS = [k * 10**6 for k in range(TICKS)]     # the states' stamps, ns of sim time
# the listener keeps every message even when this process falls behind (a loaded machine):
# its queue holds the whole bag, so DDS acknowledges each one at once
DEEP_QOS = QoSProfile(history=STATE_QOS.history, depth=2000, reliability=STATE_QOS.reliability,
                      durability=STATE_QOS.durability)
PLAYED = {JOINT_STATES: JointState, TIP: PointStamped, ROBOT_DESCRIPTION: String,
          DIAGNOSTICS: DiagnosticArray}


WALL_S = 1_797_585_180     # the recorder stamps its /diagnostics in wall time (s since the epoch)
REPEATS = 3                # a lockstep simulator repeats state 0 while it waits for the loop


def make_bag(path, clock_every: int = 0):
    """JointState + tip per tick (stamp k ms of sim time; state 0 REPEATS times, as in
    lockstep), a /diagnostics stamped in wall time every 50 ticks (as the recorder's), the
    URDF once, a /clock every ``clock_every`` ticks (0: none); the messages written."""
    ts = bagio.typestore()
    T = ts.types
    types = {t: TYPES[t] for t in (JOINT_STATES, TIP, ROBOT_DESCRIPTION, DIAGNOSTICS)}
    if clock_every:
        types[CLOCK] = 'rosgraph_msgs/msg/Clock'
    written = []
    with bag_writer.SegmentedBagWriter(path, segment_s=1e9, topics=types) as w:
        def put(topic, t_ns, msg):
            raw = bagio.serialize(msg, types[topic])
            w.write(topic, t_ns, raw)
            written.append((topic, raw))
        put(ROBOT_DESCRIPTION, 10**18, T['std_msgs/msg/String'](data='<robot name="a"/>'))
        for i, k in enumerate([0] * (REPEATS - 1) + list(range(TICKS))):
            header = T['std_msgs/msg/Header'](
                stamp=T['builtin_interfaces/msg/Time'](sec=k // 1000, nanosec=k % 1000 * 10**6),
                frame_id='base')
            q = np.array([0.001 * k, -0.002 * k])
            t_ns = 10**18 + (i + 1) * SPACING_NS
            put(JOINT_STATES, t_ns, T['sensor_msgs/msg/JointState'](
                header=header, name=['j0', 'j1'], position=q, velocity=q, effort=q))
            put(TIP, t_ns + 1000, T['geometry_msgs/msg/PointStamped'](
                header=header, point=T['geometry_msgs/msg/Point'](x=1.0 - 1e-4 * k, y=0.0, z=0.0)))
            if clock_every and k % clock_every == 0 and i >= REPEATS - 1:
                put(CLOCK, t_ns - 1000, T[types[CLOCK]](clock=header.stamp))
            if k % 50 == 25:
                wall = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                    sec=WALL_S + k // 50, nanosec=0), frame_id='')
                put(DIAGNOSTICS, t_ns + 2000, T[TYPES[DIAGNOSTICS]](header=wall, status=[]))
    return written


def play(bag, expect: dict, *params, last_clock: int = STAMPS[-1]):
    """Run a player process on ``bag`` (its ``-p`` ``params`` added) until it exits and
    ``expect`` ({topic: count}) came; (messages received per topic, /clock values received
    (ns), arrival times)."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('test_listener', context=ctx)
    got, clocks, arrival = {t: [] for t in PLAYED}, [], []
    for topic, cls in PLAYED.items():
        node.create_subscription(
            cls, topic, lambda raw, t=topic: (got[t].append(raw), arrival.append(time.monotonic())),
            LATCHED_QOS if topic == ROBOT_DESCRIPTION else DEEP_QOS, raw=True)
    node.create_subscription(Clock, CLOCK, lambda m: clocks.append(
        m.clock.sec * 10**9 + m.clock.nanosec), DEEP_QOS)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()

    def spin():
        while spinning.is_set():
            executor.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin)
    spinner.start()
    try:
        cmd = [sys.executable, '-m', 'soft_arm_sim.recording.player_node', '--ros-args',
               '-p', f'bag:={bag}', '-p', 'wait_for_subscribers:=1', '-p', 'start_delay_s:=0.5']
        for p in params:
            cmd += ['-p', p]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=WAIT_S)
        deadline = time.monotonic() + 5.0       # DDS may still be delivering the last ones
        while time.monotonic() < deadline and not (clocks and clocks[-1] == last_clock and all(
                len(got[t]) >= n for t, n in expect.items())):
            time.sleep(0.02)
    finally:
        spinning.clear()
        spinner.join()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.returncode == 0, proc.stderr
    return got, clocks, arrival


def test_player_republishes_every_message_in_order(tmp_path, ros_domain):
    bag = tmp_path / 'played'
    written = make_bag(bag)
    got, clocks, arrival = play(bag, {t: sum(w == t for w, _ in written) for t in PLAYED},
                                f'rate:={RATE}')
    for topic in got:            # every message, in order, same content (DDS may pad the CDR)
        assert [bagio.serialize(bagio.deserialize(raw, TYPES[topic]), TYPES[topic])
                for raw in got[topic]] == [raw for t, raw in written if t == topic], topic
    # /clock is the simulation time of the played states, never the wall-clock stamps of
    # /diagnostics; the repeated state 0 gives one clock
    assert clocks == STAMPS
    # timing kept (a lower bound only: a loaded machine can be slower, never faster)
    span = arrival[-1] - arrival[1]
    assert span >= 0.9 * (TICKS - 1) * SPACING_NS * 1e-9 / RATE, span


def test_clock_follows_the_states_that_are_not_played(tmp_path, ros_domain):
    """Only tip and /diagnostics played: /clock is still the joint_states stamps."""
    bag = tmp_path / 'tip_only'
    make_bag(bag)
    got, clocks, _ = play(bag, {TIP: TICKS + REPEATS - 1}, f'rate:={RATE}',
                          f"topics:=['{TIP}', '{DIAGNOSTICS}']")
    assert not got[JOINT_STATES] and len(got[TIP]) == TICKS + REPEATS - 1
    assert clocks == STAMPS


def test_a_recorded_clock_is_replayed_as_it_is(tmp_path, ros_domain):
    """A bag with the simulator's /clock (every 10 states): /clock is that, not the states'."""
    bag = tmp_path / 'with_clock'
    make_bag(bag, clock_every=10)
    got, clocks, _ = play(bag, {JOINT_STATES: TICKS + REPEATS - 1}, f'rate:={RATE}',
                          last_clock=STAMPS[-10])
    assert len(got[JOINT_STATES]) == TICKS + REPEATS - 1
    assert clocks == STAMPS[::10]
