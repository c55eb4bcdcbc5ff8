"""controller — σ for every state, eqs. (19), (20), (22), (28), via the core controller.

For each accepted ``joint_states`` message the node calls
:meth:`~soft_arm_control.core.controller.SynergyController.command` (q rad, q̇ rad/s,
x_d m, ẋ_d m/s, ẍ_d m/s²) and publishes ``sigma`` (length k) and a row of
``controller/tick`` (:data:`~soft_arm_sim.io.topics.TICK_FIELDS`, the target used (m), then
σ; stamp_s = the state's stamp), sent in batches of ``tick_batch`` rows. The joint order of a state is mapped by NAME to the model's order.

Rejected (counted, throttled warning, never propagated): states whose names are not the
model's joint set or whose position/velocity lengths are wrong or values non-finite;
targets in a frame other than '' or 'base', or non-finite. A repeated state stamp (the
simulator republishing an unanswered state in lockstep) is not answered twice.

Targets: ``target`` x_d; ``target/velocity`` and ``target/acceleration`` are used only
when their stamp equals the current target's, else zero. Before the first target the
tip is held where it is at the first state (x_d = h(q_0), zero feed-forward). A target
whose stamp t_s differs from the state's t by 0 < |Δt| ≤ ``target_extrapolation_s`` is
carried to t with its own feed-forward, x_d + ẋ_d Δt + ½ ẍ_d Δt², ẋ_d + ẍ_d Δt (a target
streamed at a lower rate than the states, on the same time axis; a hand-published target
with no feed-forward is used as it is).
``sync_target: true`` (lockstep): state k is answered only once its target is settled —
target, velocity and acceleration stamped exactly like it, or, once a later-stamped
target has arrived, the latest earlier one carried to t_k (targets on a coarser grid,
see the trajectory's ``sync_period_s``); buffers of ``sync_buffer``. So the σ stream does
not depend on message timing. A non-finite σ is replaced by zeros.
"""
from __future__ import annotations

import math
import struct
import time
from collections import OrderedDict, deque

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped, Vector3Stamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from soft_arm_sim.io import topics
from soft_arm_sim.core.arm_model import ARM_PARAMS, ArmModel
from soft_arm_sim.core.params import Param
from soft_arm_sim.ros.ros_util import STATE_QOS, Dropped, SoftArmNode, after_discovery, \
    as_array, declare_params, run_node, steady_clock

from soft_arm_sim.io.cdr import cdr_layout
from soft_arm_control.core.controller import CONTROL_PARAMS, SynergyController
from soft_arm_sim.core.synergies import SYNERGY_PARAMS
from soft_arm_control.core.targets import extrapolate

NODE_PARAMS = [
    Param('sync_target', False, 'answer a state only once its exactly-stamped target (and '
          'feed-forward) has arrived (lockstep determinism)'),
    Param('sync_buffer', 100, 'sync_target: states / targets kept while waiting', lo=1,
          hi=100000),
    Param('diagnostics_rate_hz', 1.0, '/diagnostics rate (wall), Hz', lo=0.01, hi=100.0),
    Param('wait_for_nodes', [''], "subscribe to joint_states only once the nodes of these "
          "names (e.g. the recorder) subscribe to sigma and controller/tick, so that no σ is "
          "published before they listen (at most 10 s); [''] = at once"),
    Param('tick_batch', 10, 'controller/tick rows per message (one row per σ; a batch is '
          'also sent with /diagnostics and at stop): fewer DDS deliveries per state', lo=1,
          hi=10000),
    Param('target_extrapolation_s', 0.05, 'a target stamped up to this far from the state '
          '(s) is carried to the state\'s stamp with its feed-forward; 0: never', lo=0.0,
          hi=10.0),
]

FRAMES = ('', topics.BASE_FRAME)


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def sigma_msg(sigma: np.ndarray, stamp_ns: int,
              msg: Float64MultiArray | None = None) -> Float64MultiArray:
    """``sigma`` answering the state stamped ``stamp_ns`` (one dim labelled
    :func:`~soft_arm_sim.io.topics.sigma_label`); ``msg`` (a previous one) is refilled."""
    if msg is None or len(msg.data) != sigma.size:
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(size=sigma.size, stride=sigma.size)]
    msg.layout.dim[0].label = topics.sigma_label(stamp_ns)
    msg.data = as_array(sigma)
    return msg


def tick_msg(rows: list[list[float]]) -> Float64MultiArray:
    """``controller/tick``: rows × fields, row major (dims ``tick``, ``field``)."""
    w = len(rows[0])
    msg = Float64MultiArray(data=[c for row in rows for c in row])
    msg.layout.dim = [MultiArrayDimension(label='tick', size=len(rows), stride=len(rows) * w),
                      MultiArrayDimension(label='field', size=w, stride=w)]
    return msg


class ControllerNode(SoftArmNode):
    NODE_NAME = 'controller'
    STOP_ON_SIGNAL = True            # the last tick batch goes out before the node ends

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **kwargs)
        p = declare_params(self, ARM_PARAMS + CONTROL_PARAMS + SYNERGY_PARAMS + NODE_PARAMS)
        self.arm = ArmModel(p)
        self.ctrl = SynergyController(self.arm, p)
        self.sync = p['sync_target']
        self.buffer = p['sync_buffer']
        self.extrapolate_ns = int(p['target_extrapolation_s'] * 1e9)
        self.tick_batch = p['tick_batch']
        self._sigma: Float64MultiArray | None = None      # refilled for every σ
        self.tick_rows: list[list[float]] = []
        self.m, self.n = self.arm.m, self.arm.n
        self.names = tuple(self.arm.joint_names)
        self._perm: dict[tuple, np.ndarray | None] = {self.names: None}
        self.dropped = Dropped(self)
        self.count = {'ticks': 0, 'nonfinite_sigma': 0, 'clamped': 0, 'states_duplicate': 0,
                      'states_overflow': 0}
        self.compute_ms: deque = deque(maxlen=10000)
        self.max_compute_ms = 0.0
        self.last_cond = float('nan')
        self.last_answered: int | None = None
        self.hold: np.ndarray | None = None          # x_d before the first target
        self.target = None                           # (stamp_ns, x_d) latest target
        self.ff = {'v': (None, None), 'a': (None, None)}   # latest (stamp_ns, vector)
        self.sync_targets: OrderedDict[int, dict] = OrderedDict()
        self.pending: deque = deque()                # sync: (stamp, header, q, v) waiting
        self._layouts: dict[int, dict] = {}          # joint_states byte layouts by length

        self.pub_sigma = self.create_publisher(Float64MultiArray, topics.SIGMA, STATE_QOS)
        self.pub_tick = self.create_publisher(Float64MultiArray, topics.TICK, STATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, 10)
        after_discovery(self, (topics.SIGMA, topics.TICK), p['wait_for_nodes'], lambda:
                        self.create_subscription(JointState, topics.JOINT_STATES,
                                                 self.on_state_raw, STATE_QOS, raw=True))
        self.create_subscription(PointStamped, topics.TARGET, self.on_target, STATE_QOS)
        self.create_subscription(Vector3Stamped, topics.TARGET_VELOCITY,
                                 lambda msg: self.on_feedforward('v', msg), STATE_QOS)
        self.create_subscription(Vector3Stamped, topics.TARGET_ACCELERATION,
                                 lambda msg: self.on_feedforward('a', msg), STATE_QOS)
        self.create_timer(1.0 / p['diagnostics_rate_hz'], self.publish_diagnostics,
                          clock=steady_clock())
        self.get_logger().info(f'{self.arm.type} arm n = {self.n}, synergy '
                               f'{self.ctrl.synergy.describe()}, sync_target = {self.sync}')

    # -- input validation ----------------------------------------------------------------
    def permutation(self, names) -> np.ndarray | None | bool:
        """Index array mapping a message's joint order to the model's (None: identical);
        False when the names are not the model's joint set."""
        key = tuple(names)
        if key not in self._perm:
            if len(key) != self.n or set(key) != set(self.names):
                return False
            pos = {name: i for i, name in enumerate(key)}
            self._perm[key] = np.array([pos[name] for name in self.names])
        return self._perm[key]

    def vector(self, kind: str, msg, what: str) -> np.ndarray | None:
        """The message's vector (m values) if its frame and values are valid, else None."""
        if msg.header.frame_id not in FRAMES:
            self.dropped.drop('targets_rejected_frame', f'{what} in frame '
                              f'{msg.header.frame_id!r}: must be "" or "{topics.BASE_FRAME}"')
            return None
        v = getattr(msg, kind)
        vec = np.array([v.x, v.y, v.z])
        if not np.all(np.isfinite(vec)):
            self.dropped.drop('targets_rejected_nonfinite', f'{what} {vec} is not finite')
            return None
        return vec[:self.m]

    # -- callbacks -----------------------------------------------------------------------
    def on_state_raw(self, raw: bytes) -> None:
        """A serialized JointState, decoded without building a message: the byte layout
        (frame, names, counts) is parsed once per distinct layout and checked byte for byte
        on every message, the float64 blocks are read in place (soft_arm_sim.io.cdr)."""
        lay = self._layouts.get(len(raw))
        if lay is None or any(raw[a:b] != ref for a, b, ref in lay['fixed']):
            try:
                lay = self._parse_layout(raw)
            except (ValueError, IndexError, struct.error, UnicodeDecodeError):
                self.dropped.drop('states_rejected_malformed', 'undecodable joint_states')
                return
        (po, pn), (vo, vn) = lay['position'], lay['velocity']
        sec, nsec = struct.unpack_from('<iI', raw, 4)
        self.on_values(lay['names'], np.frombuffer(raw, '<f8', pn, po).copy(),
                       np.frombuffer(raw, '<f8', vn, vo).copy(), sec * 1_000_000_000 + nsec)

    def _parse_layout(self, raw: bytes) -> dict:
        lay = cdr_layout(raw, topics.TYPES[topics.JOINT_STATES])
        (po, pn), (vo, vn), (eo, _) = lay['position'], lay['velocity'], lay['effort']
        spans = [(12, po), (po + 8 * pn, vo), (vo + 8 * vn, eo)]     # all but stamp, floats
        lay = {'names': tuple(lay['names']), 'position': (po, pn), 'velocity': (vo, vn),
               'fixed': [(a, b, bytes(raw[a:b])) for a, b in spans]}
        if len(self._layouts) < 16:
            self._layouts[len(raw)] = lay
        return lay

    def on_state(self, msg: JointState) -> None:
        self.on_values(tuple(msg.name), msg.position, msg.velocity, stamp_ns(msg.header))

    def on_values(self, names: tuple, position, velocity, stamp: int) -> None:
        """Validate one state (joint names, lengths, finiteness), map it to the model's
        joint order and answer it (or queue it for its target in sync mode)."""
        perm = self.permutation(names)
        if perm is False:
            self.dropped.drop('states_rejected_names', f'joint names {list(names)[:3]}… are '
                              f'not the model\'s {self.n} joints')
            return
        if len(position) != self.n or len(velocity) != self.n:
            self.dropped.drop('states_rejected_length', f'{len(position)} positions, '
                              f'{len(velocity)} velocities: expected {self.n}')
            return
        q, v = np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
        if perm is not None:
            q, v = q[perm], v[perm]
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            self.dropped.drop('states_rejected_nonfinite', 'non-finite position or velocity')
            return
        if stamp == self.last_answered or any(s == stamp for s, *_ in self.pending):
            self.count['states_duplicate'] += 1
            return
        if self.sync:
            self.pending.append((stamp, None, q, v))
            if len(self.pending) > self.buffer:
                self.pending.popleft()
                self.count['states_overflow'] += 1
            self.answer_pending()
            return
        if self.target is None:
            self.answer(stamp, None, q, v, *self.held(q))
            return
        t_stamp, xd = self.target
        vd = self.ff['v'][1] if self.ff['v'][0] == t_stamp else None
        ad = self.ff['a'][1] if self.ff['a'][0] == t_stamp else None
        self.answer(stamp, None, q, v, *self.carried(stamp, t_stamp, xd, vd, ad))

    def on_target(self, msg: PointStamped) -> None:
        x = self.vector('point', msg, 'target')
        if x is None:
            return
        stamp = stamp_ns(msg.header)
        if self.sync:
            self.sync_entry(stamp)['x'] = x
            self.answer_pending()
        else:
            self.target = (stamp, x)

    def on_feedforward(self, kind: str, msg: Vector3Stamped) -> None:
        vec = self.vector('vector', msg, 'target/velocity' if kind == 'v' else
                          'target/acceleration')
        if vec is None:
            return
        stamp = stamp_ns(msg.header)
        if self.sync:
            self.sync_entry(stamp)[kind] = vec
            self.answer_pending()
        else:
            self.ff[kind] = (stamp, vec)

    # -- lockstep synchronisation --------------------------------------------------------
    def sync_entry(self, stamp: int) -> dict:
        entry = self.sync_targets.get(stamp)
        if entry is None:
            entry = self.sync_targets[stamp] = {}
            while len(self.sync_targets) > self.buffer:
                self.sync_targets.popitem(last=False)
        return entry

    def answer_pending(self) -> None:
        """Answer buffered states, in order, whose target is settled (:meth:`sync_choice`)."""
        while self.pending:
            stamp, header, q, v = self.pending[0]
            choice = self.sync_choice(stamp)
            if choice is None:
                return
            self.pending.popleft()
            if choice is self.HOLD:
                self.answer(stamp, header, q, v, *self.held(q))
                continue
            used, entry = choice
            for s in [s for s in self.sync_targets if s < used]:
                del self.sync_targets[s]
            self.answer(stamp, header, q, v, *self.carried(stamp, used, entry['x'],
                                                          entry['v'], entry['a']))

    HOLD = object()

    def sync_choice(self, stamp: int):
        """The target for the state at ``stamp`` once it cannot change any more — the
        complete target stamped ``stamp``; else, once any target stamped later has arrived,
        the latest complete earlier one (or HOLD if there is none); None: wait.

        Deterministic: each target topic is delivered in order, so a later stamp on a
        topic means every earlier target has arrived on that topic."""
        entry = self.sync_targets.get(stamp)
        if entry is not None:
            return (stamp, entry) if len(entry) == 3 else None
        if not self.sync_targets or max(self.sync_targets) < stamp:
            return None
        earlier = [s for s in self.sync_targets if s < stamp]
        if not earlier:
            return self.HOLD
        used = max(earlier)
        return (used, self.sync_targets[used]) if len(self.sync_targets[used]) == 3 else None

    def held(self, q) -> tuple:
        """(x_d, ẋ_d, ẍ_d) before the first target: the tip at the first state, at rest."""
        if self.hold is None:
            self.hold = self.arm.tip(q)
            self.get_logger().info(f'no target yet: holding the tip at {self.hold} m')
        return self.hold, None, None

    def carried(self, stamp: int, t_stamp: int, xd, vd, ad) -> tuple:
        """The target stamped ``t_stamp`` carried to ``stamp`` with its feed-forward, if
        within ``target_extrapolation_s`` (else as it is)."""
        if stamp != t_stamp and abs(stamp - t_stamp) <= self.extrapolate_ns:
            return extrapolate(xd, vd, ad, (stamp - t_stamp) * 1e-9)
        return xd, vd, ad

    # -- the tick ------------------------------------------------------------------------
    def answer(self, stamp: int, header, q, v, xd, vd, ad) -> None:
        t0 = time.perf_counter()
        cmd = self.ctrl.command(q, v, xd, vd, ad)
        compute = time.perf_counter() - t0
        sigma = cmd.sigma
        if not cmd.finite or not np.all(np.isfinite(sigma)):
            sigma = np.zeros(self.m)
            self.count['nonfinite_sigma'] += 1
            self.get_logger().error('non-finite σ: publishing zeros', throttle_duration_sec=1.0)
        self.last_answered = stamp
        self._sigma = sigma_msg(sigma, stamp, self._sigma)
        self.pub_sigma.publish(self._sigma)
        cond = cmd.cond if math.isfinite(cmd.cond) else -1.0
        tick = [stamp * 1e-9, float(np.linalg.norm(np.asarray(xd) - cmd.x)), cond,
                float(cmd.clamped), float(cmd.saturated), cmd.damping, compute]
        self.tick_rows.append(tick + cmd.x_target.tolist() + sigma.tolist())
        if len(self.tick_rows) >= self.tick_batch:
            self.flush_ticks()
        self.count['ticks'] += 1
        self.count['clamped'] += bool(cmd.clamped)
        self.last_cond = cond
        self.compute_ms.append(compute * 1e3)
        self.max_compute_ms = max(self.max_compute_ms, compute * 1e3)

    def flush_ticks(self) -> None:
        """Publish the tick rows not sent yet (one controller/tick message)."""
        if self.tick_rows:
            self.pub_tick.publish(tick_msg(self.tick_rows))
            self.tick_rows = []

    def on_stop(self) -> None:
        self.flush_ticks()

    # -- diagnostics ---------------------------------------------------------------------
    def values(self) -> dict:
        """Cumulative counters and timing figures (what /diagnostics reports)."""
        vals = {k: v for k, v in self.count.items() if k != 'clamped'}
        for reason in ('targets_rejected_nonfinite', 'targets_rejected_frame',
                       'states_rejected_names', 'states_rejected_length',
                       'states_rejected_malformed',
                       'states_rejected_nonfinite'):
            vals[reason] = self.dropped[reason]
        ms = np.asarray(self.compute_ms)
        vals['max_compute_ms'] = self.max_compute_ms
        vals['median_compute_ms'] = float(np.median(ms)) if ms.size else float('nan')
        vals['cond'] = self.last_cond
        vals['clamped_fraction'] = self.count['clamped'] / max(self.count['ticks'], 1)
        return vals

    def publish_diagnostics(self) -> None:
        self.flush_ticks()
        vals = self.values()
        st = DiagnosticStatus(name=self.NODE_NAME, hardware_id='soft_arm')
        bad = vals['nonfinite_sigma'] > 0
        st.level = DiagnosticStatus.WARN if bad else DiagnosticStatus.OK
        st.message = 'non-finite σ replaced by zeros' if bad else 'running'
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
