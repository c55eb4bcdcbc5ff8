"""The topic contract between the nodes, the recorder and the bag analysis (no rclpy).

Every name is relative, so a node pushed into a namespace (``--ros-args -r __ns:=/arm1``)
keeps the contract. Frames: every position is in ``base`` (the arm's base frame, x along
the straight rest pose, z up); a target with an empty ``frame_id`` is taken as ``base``.
Units SI (m, s, rad, N·m). Stamps are simulation time: the state at step k carries
t_k = k × control period, exactly (from integer step counts).

| topic | type | rate | who |
|---|---|---|---|
| ``joint_states`` | sensor_msgs/JointState: name, position q (rad), velocity q̇ (rad/s) as the sensors measure them (``sensing.*``; exact by default), effort = τ (N·m) held since the previous state (zeros at k = 0) | control rate | simulator → controller, recorder (the trajectory if it syncs to joint_states) |
| ``joint_states/ground_truth`` | sensor_msgs/JointState: the true q, q̇ of the same state, same stamp and effort; published only when sensing is not exact | control rate | simulator → recorder (the analysis's tip error) |
| ``tip`` | geometry_msgs/PointStamped: true tip h(q) (z = 0 planar), stamp of the state | control rate | simulator → viewers (recorded on request) |
| ``tip/ground_truth`` | geometry_msgs/PointStamped: the plant's own tip where it is not h(q) of the published state (``sim.engine: elastica``: the rod's end), stamp of the state; published only then | control rate | simulator → recorder (the analysis's tip error) |
| ``target`` | geometry_msgs/PointStamped x_d (planar: z ignored but must be finite) | trajectory rate | trajectory or a user → controller |
| ``target/velocity``, ``target/acceleration`` | geometry_msgs/Vector3Stamped ẋ_d, ẍ_d, same stamp as ``target``; absent ⇒ 0 | trajectory rate | trajectory → controller |
| ``sigma`` | sensor_msgs/JointState: ``header.stamp`` = the stamp of the state it answers, ``frame_id`` '', ``name`` = :func:`sigma_names` (``sigma_0`` … ``sigma_{k-1}``), ``effort`` = σ (N·m or N, k values), position and velocity empty (ignored). Stamp 0 after state 0: a σ of no state (by hand), see :func:`~soft_arm_sim.plant.sigma_gate.SigmaGate`. Old bags: :data:`SIGMA_LEGACY_TYPE` | one per state | controller → simulator |
| ``controller/tick`` | std_msgs/Float64MultiArray, rows × fields (dims ``tick``, ``field``): one row per σ, :data:`TICK_FIELDS`, the target used (m values), then σ (k values) | a batch per ``tick_batch`` σ | controller → recorder |
| ``/diagnostics`` | diagnostic_msgs/DiagnosticArray, cumulative counters (see the nodes) | 1 Hz | simulator, controller |
| ``robot_description`` | std_msgs/String, URDF, transient local | once | simulator |
| ``arm_markers`` | visualization_msgs/MarkerArray, links coloured by abs(τ) | ``marker_rate_hz`` | simulator |
| ``/clock`` | rosgraph_msgs/Clock | ``clock_rate_hz`` of sim time (100 Hz), also in real time | simulator → trajectory, sim-time nodes |
| ``sensors/tip``, ``sensors/imu/link_<i>`` | geometry_msgs/PointStamped, sensor_msgs/Imu: the ``tip_imu`` suite's samples, stamped when taken (docs/sensing.md) | ``sensing.tip_rate_hz``, ``sensing.imu_rate_hz`` | simulator → estimator |
| ``joint_states/estimated`` | sensor_msgs/JointState q̂, q̂̇, the state's stamp and effort (docs/estimation.md) | control rate | estimator → controller (remapped to its ``joint_states``) |
"""
from __future__ import annotations

BASE_FRAME = 'base'

JOINT_STATES = 'joint_states'
GROUND_TRUTH = 'joint_states/ground_truth'
TIP = 'tip'
TIP_TRUTH = 'tip/ground_truth'
TARGET = 'target'
TARGET_VELOCITY = 'target/velocity'
TARGET_ACCELERATION = 'target/acceleration'
SIGMA = 'sigma'
TICK = 'controller/tick'
DIAGNOSTICS = '/diagnostics'
ROBOT_DESCRIPTION = 'robot_description'
MARKERS = 'arm_markers'
CLOCK = '/clock'
# The sparse sensors (``sensing.suite: tip_imu``) and the state estimator's output
# (docs/estimation.md): geometry_msgs/PointStamped of the tip tracker (stamped when taken),
# sensor_msgs/Imu of the IMU on link i (frame ``link_<i>``), sensor_msgs/JointState q̂, q̂̇
# (effort as the joint_states it answers). In TYPES (recorded by default): the estimate, the
# tip tracker and the IMUs of the default ``sensing.imu_links``; an IMU on another link is
# recorded with the recorder's ``topics`` parameter (name:sensor_msgs/msg/Imu).
TIP_MEASURED = 'sensors/tip'
IMU_PREFIX = 'sensors/imu/link_'
ESTIMATED = 'joint_states/estimated'
IMU_LINKS = (4, 9, 14, 19)          # the default sensing.imu_links


def imu_topic(link: int) -> str:
    """The topic of the IMU on link ``link``."""
    return f'{IMU_PREFIX}{int(link)}'

# controller/tick row layout: these fields, then the (possibly clamped) target used, then σ.
# cond is s_max/s_min of J B⁻¹ S (-1 when singular); clamped/saturated are 0 or 1;
# damping is the DLS λ used; compute_s the wall time of the tick's arithmetic, s.
TICK_FIELDS = ('stamp_s', 'error_m', 'cond', 'clamped', 'saturated', 'damping', 'compute_s')

# Every topic of the contract with its message type (the name rosbag2 stores).
TYPES = {
    JOINT_STATES: 'sensor_msgs/msg/JointState',
    GROUND_TRUTH: 'sensor_msgs/msg/JointState',
    TIP: 'geometry_msgs/msg/PointStamped',
    TIP_TRUTH: 'geometry_msgs/msg/PointStamped',
    TARGET: 'geometry_msgs/msg/PointStamped',
    TARGET_VELOCITY: 'geometry_msgs/msg/Vector3Stamped',
    TARGET_ACCELERATION: 'geometry_msgs/msg/Vector3Stamped',
    SIGMA: 'sensor_msgs/msg/JointState',
    TICK: 'std_msgs/msg/Float64MultiArray',
    DIAGNOSTICS: 'diagnostic_msgs/msg/DiagnosticArray',
    ROBOT_DESCRIPTION: 'std_msgs/msg/String',
    ESTIMATED: 'sensor_msgs/msg/JointState',
    TIP_MEASURED: 'geometry_msgs/msg/PointStamped',
    **{imu_topic(link): 'sensor_msgs/msg/Imu' for link in IMU_LINKS},
}

# Topics the recorder writes by default: all but ``tip``, which is h(q) of the recorded
# true state (joint_states/ground_truth, or joint_states when sensing is exact; the
# analysis computes it by forward kinematics) and would cost every state one more DDS
# delivery in the simulator's loop. Record it with the recorder's
# ``topics`` parameter when a bag must carry it for other tools.
RECORDED = tuple(t for t in TYPES if t != TIP)


def contract_name(stored: str, namespace: str = '/') -> str:
    """The contract name of a topic as a bag stores it: rosbag2 stores absolute names
    (``/joint_states``, ``/arm1/joint_states`` under namespace ``/arm1``); a relative
    contract topic is given back relative, absolute ones (``/diagnostics``, ``/clock``)
    and foreign ones as they are."""
    prefix = namespace.rstrip('/') + '/'
    if stored.startswith(prefix) and stored[len(prefix):] in TYPES:
        return stored[len(prefix):]
    return stored


def stamp_to_s(sec: int, nanosec: int) -> float:
    """builtin_interfaces/Time → seconds."""
    return sec + 1e-9 * nanosec


def s_to_stamp(t: float) -> tuple[int, int]:
    """Seconds (≥ 0) → (sec, nanosec), rounded to the nanosecond."""
    ns = int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


SIGMA_NAME = 'sigma'


def sigma_names(k: int) -> list[str]:
    """The ``name`` of a ``sigma`` message: one per synergy, ``sigma_0`` … ``sigma_{k-1}``
    (σ_i is the i-th column of S, eq. (20))."""
    return [f'{SIGMA_NAME}_{i}' for i in range(k)]


# Bags recorded before σ was a JointState (2026-12-18) carry it as this type, its one dim
# labelled ``sigma@<stamp ns of the state it answers>`` (or another label, or no dim: a σ of
# no state). Only the analysis of such bags (and the tests that write one) uses these.
SIGMA_LEGACY_TYPE = 'std_msgs/msg/Float64MultiArray'
SIGMA_LABEL = SIGMA_NAME


def sigma_label(stamp_ns: int) -> str:
    """Old bags: the label of σ's dimension, ``sigma@<ns>`` (the state σ answers)."""
    return f'{SIGMA_LABEL}@{stamp_ns}'


def answered_stamp(label: str) -> int | None:
    """Old bags: the state stamp (ns) in a σ dimension label from :func:`sigma_label`, else
    None."""
    head, sep, tail = label.partition('@')
    if head != SIGMA_LABEL or not sep or not tail.isdigit():
        return None
    return int(tail)
