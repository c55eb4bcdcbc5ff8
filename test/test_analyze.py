"""Bag analysis: an offline run written as a bag (exact topic contract) is rebuilt into
the same RunLog and measured by the same metrics; the bulk CDR decoder agrees with
rosbags; a truncated segment is skipped."""
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from soft_arm_control.analysis import analyze
from soft_arm_control.analysis.runlog_bag import runlog_to_bag
from soft_arm_control.analysis import report
from soft_arm_control.analysis.bag_read import read_bag

from soft_arm_control.studies import experiment
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.io.cdr import JointStateEncoder, decode_many, multiarray_rows
from soft_arm_sim.io.joint_state_decoder import JointStateDecoder
from soft_arm_sim.io import bag_reader, bagio
from soft_arm_sim.io import topics as T
from bag_helpers import same_metrics


def raw_topics(bag) -> dict:
    """Per topic: ``raw`` CDR list and ``type``, as recorded."""
    got: dict = {}
    for topic, msgtype, _, raw in bag_reader.iter_raw(bag):
        got.setdefault(topic, {'type': msgtype, 'raw': []})['raw'].append(raw)
    return got


def columns(bag, params):
    from soft_arm_sim.arm.arm_model import ArmModel
    arm = ArmModel(params)
    return read_bag(bag, list(arm.joint_names), arm.m)[0]


def test_bulk_decoder_matches_rosbags(bag):
    data = raw_topics(bag)
    for topic in (T.JOINT_STATES, T.TIP, T.TARGET, T.TARGET_VELOCITY, T.SIGMA):
        raws, msgtype = data[topic]['raw'], data[topic]['type']
        assert msgtype == T.TYPES[topic] and len(raws) == 2000
        got = decode_many(raws, msgtype)
        for i in (0, 1, 777, len(raws) - 1):
            msg = bagio.deserialize(raws[i], msgtype)
            if msgtype == T.TYPES[T.JOINT_STATES]:                # joint_states, sigma
                assert got['layout']['names'] == list(msg.name)
                for f in ('position', 'velocity', 'effort'):
                    np.testing.assert_array_equal(got[f][i], getattr(msg, f))
            elif msgtype.startswith('geometry_msgs'):
                vec = msg.point if topic in (T.TIP, T.TARGET) else msg.vector
                np.testing.assert_array_equal(got['xyz'][i], [vec.x, vec.y, vec.z])
            else:
                np.testing.assert_array_equal(got['data'][i], msg.data)
            if 'stamp_ns' in got:
                assert got['stamp_ns'][i] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_tick_batches_decode_to_one_row_per_sigma(bag, offline):
    """controller/tick comes in batches (rows × fields, the last batch shorter): the rows
    concatenate, in order, to one per σ; equal to rosbags' decoding."""
    raws = raw_topics(bag)[T.TICK]['raw']
    w = len(T.TICK_FIELDS) + 2 + 2                  # fields, target used, σ
    assert len(raws) == 200
    rows = multiarray_rows(raws, w)
    assert rows.shape == (2000, w)
    np.testing.assert_allclose(rows[:, 0], offline.t, atol=1e-15)        # stamp_s
    np.testing.assert_array_equal(rows[:, -2:], offline.sigma)
    np.testing.assert_array_equal(rows[-10:].ravel(),
                                  bagio.deserialize(raws[-1], T.TYPES[T.TICK]).data)
    with pytest.raises(ValueError, match='rows of'):
        multiarray_rows(raws, w + 1)           # the dims say 11 values per row


def test_a_lost_sigma_message_shifts_nothing(offline, bag):
    """σ is matched to its tick row by value: without the first sigma message only state 0
    counts as not answered in time; σ itself comes from the rows, equal to offline."""
    data = columns(bag, offline.params)
    data[T.SIGMA] = {k: v[1:] for k, v in data[T.SIGMA].items()}
    log, loop = analyze.bag_to_runlog(bag, offline.params, data)
    assert loop['missed_cycles'] == 1 and loop['states_answered'] == 2000
    np.testing.assert_array_equal(log.sigma, offline.sigma)


def test_joint_state_encoder_bytes_deserialize_to_the_message():
    names = [f'joint_{i}' for i in range(7)]
    rng = np.random.default_rng(0)
    for frame in ('base', '', 'a_frame'):
        enc = JointStateEncoder(names, frame)
        q, v, tau = rng.normal(size=(3, 7))
        msg = bagio.deserialize(enc.encode(12, 345_000_000, q, v, tau), T.TYPES[T.JOINT_STATES])
        assert list(msg.name) == names and msg.header.frame_id == frame
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345_000_000)
        for got, want in ((msg.position, q), (msg.velocity, v), (msg.effort, tau)):
            np.testing.assert_array_equal(got, want)
        assert bagio.serialize(msg, T.TYPES[T.JOINT_STATES]) == enc.encode(12, 345_000_000,
                                                                          q, v, tau)
        got = JointStateDecoder().decode(enc.encode(12, 345_000_000, q, v, tau))  # controller's
        assert got[0] == tuple(names) and got[3] == 12_345_000_000
        for have, want in zip(got[1:3] + got[4:], (q, v, tau)):
            np.testing.assert_array_equal(have, want)
        msg.effort = np.zeros(0)                              # a state without τ
        no_effort = JointStateDecoder().decode(bagio.serialize(msg, T.TYPES[T.JOINT_STATES]))
        assert no_effort[4].size == 0 and np.array_equal(no_effort[1], q)


def test_old_bags_sigma_with_stamp_labels_decodes_in_bulk():
    ts, ty = bagio.typestore().types, T.SIGMA_LEGACY_TYPE
    Dim, Layout = ts['std_msgs/msg/MultiArrayDimension'], ts['std_msgs/msg/MultiArrayLayout']
    stamps = [0, 5, 995 * 10**6, 10**9, 10**10 + 7]          # labels of 7 … 17 characters
    raws = [bagio.serialize(ts[ty](layout=Layout(dim=[Dim(label=T.sigma_label(s), size=2,
                                                          stride=2)], data_offset=0),
                                   data=np.array([s * 1e-9, -1.0])), ty) for s in stamps]
    np.testing.assert_array_equal(decode_many(raws, ty)['data'][:, 0],
                                  np.array(stamps) * 1e-9)
    from soft_arm_sim.io.cdr import decode_groups
    groups = decode_groups(raws + [bagio.serialize(ts[ty](layout=Layout(dim=[Dim(
        label='sigma', size=2, stride=2)], data_offset=0), data=np.zeros(2)), ty)], ty)
    got = np.concatenate([g['label_stamp_ns'] for g in groups])[
        np.argsort(np.concatenate([g['idx'] for g in groups]))]
    np.testing.assert_array_equal(got, stamps + [-1])          # a plain label: no stamp


def test_decoder_rejects_mixed_structure(bag):
    raws = raw_topics(bag)[T.TIP]['raw'][:3]
    other = bytearray(raws[1])
    other[16] ^= 0x20          # a letter of frame_id 'base' changes case: same length
    with pytest.raises(ValueError, match='different structure'):
        decode_many([raws[0], bytes(other)], T.TYPES[T.TIP])


def test_bag_metrics_equal_offline_metrics(offline, bag):
    log, met = analyze.analyze_bag(bag)
    assert len(log) == len(offline) == 2000
    np.testing.assert_allclose(log.t, offline.t, atol=1e-9)
    for name in ('q', 'x', 'xd', 'vd', 'sigma', 'tau', 'cond'):
        np.testing.assert_allclose(getattr(log, name), getattr(offline, name), rtol=0,
                                   atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(log.v, offline.v[:1])     # q̇ of the first state only
    same_metrics(offline.metrics(), met)
    loop = met['loop']
    # runlog_to_bag logs σ 210 µs after its state: the latency the recorder sees
    assert loop['latency_median_ms'] == pytest.approx(0.21, abs=1e-6)
    assert loop['missed_cycles'] == 0 and loop['states_answered'] == 2000
    assert loop['watchdog_events'] == 0 and loop['dropped_inputs_total'] == 0
    assert met['experiment'] == 'planar_circle'


def test_old_bags_float64multiarray_sigma_give_the_same_run(offline, bag, tmp_path):
    """A bag recorded before σ was a JointState (Float64MultiArray labelled sigma@<ns>)
    gives the run, the loop figures and the bag summary of the new bag; unlabelled σ (no
    stamp: matched to the tick rows by value) the same σ log times."""
    from soft_arm_control.analysis import bag_info
    old = runlog_to_bag(offline, tmp_path / 'old', segment_s=0.5, legacy_sigma=True)
    assert raw_topics(old)[T.SIGMA]['type'] == T.SIGMA_LEGACY_TYPE
    assert raw_topics(bag)[T.SIGMA]['type'] == T.TYPES[T.SIGMA] != T.SIGMA_LEGACY_TYPE
    (log, met), (new_log, new_met) = analyze.analyze_bag(old), analyze.analyze_bag(bag)
    np.testing.assert_array_equal(log.sigma, new_log.sigma)
    assert met['loop'] == new_met['loop'] and met['loop']['skipped_total'] == 0
    assert met['loop']['missed_cycles'] == 0 and met['loop']['lost']['sigma_not_recorded'] == 0
    assert bag_info.summary(old)['topics'][T.SIGMA]['last_stamp_s'] == \
        pytest.approx(1.999, abs=1e-12)                                   # from the label
    data = columns(old, offline.params)
    np.testing.assert_array_equal(data[T.SIGMA]['stamp_ns'], np.round(offline.t * 1e9))
    data[T.SIGMA]['stamp_ns'][:] = -1                                     # unlabelled
    log2, loop2 = analyze.bag_to_runlog(old, offline.params, data)
    np.testing.assert_array_equal(log2.sigma, offline.sigma)
    assert loop2['latency_median_ms'] == pytest.approx(0.21, abs=1e-6)
    assert loop2['missed_cycles'] == 0


def test_truncated_last_segment_is_skipped(offline, bag, tmp_path):
    import shutil
    cut = tmp_path / 'cut'
    shutil.copytree(bag, cut)
    segments = sorted(cut.glob('*.mcap'), key=lambda p: int(p.stem.rsplit('_', 1)[1]))
    assert len(segments) == 4
    last = segments[-1]
    last.write_bytes(last.read_bytes()[:last.stat().st_size // 2])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        closed = bag_reader.bag_info(cut)['topics'][T.JOINT_STATES][1]
        log, met = analyze.analyze_bag(cut)
    assert any(last.name in str(w.message) for w in caught)
    # the three closed segments (0.5 s of log time each) hold the first ≈ 1.5 s of states
    n = len(log)
    assert n == closed and 1400 <= n <= 1600
    np.testing.assert_allclose(log.x, offline.x[:n], atol=1e-12)
    exp = math.sqrt(np.mean(np.sum((offline.xd[:n] - offline.x[:n]) ** 2, axis=1)))
    assert met['rms_error_m'] == pytest.approx(exp, rel=1e-9)


def test_hold_and_match():
    keys = np.array([30, 10, 20, 10])
    np.testing.assert_array_equal(analyze._match(keys, np.array([10, 20, 25, 30])),
                                  [1, 2, -1, 0])
    vals = np.array([[1.0], [2.0], [3.0]])
    held = analyze._hold(vals, np.array([-1, 0, -1, 2, -1]), np.array([9.0]))
    np.testing.assert_array_equal(held[:, 0], [9, 1, 1, 3, 3])


def test_cli_two_bags(offline, bag, tmp_path):
    other = runlog_to_bag(offline, tmp_path / 'copy', storage='sqlite3')
    out = tmp_path / 'out'
    assert report.main([str(bag), str(other), '--out', str(out)]) == 0
    table = (out / 'summary.md').read_text().splitlines()
    assert len(table) == 4 and table[2].startswith('| planar2 |') and '| copy |' in table[3]
    for name in ('planar2', 'copy'):
        met = json.loads((out / name / 'metrics.json').read_text())
        assert met['rms_error_m'] == pytest.approx(offline.metrics()['rms_error_m'], rel=1e-9)
        for png in ('snapshots.png', 'time_series.png', 'error.png', 'loop.png'):
            assert (out / name / png).stat().st_size > 10_000
        series = np.genfromtxt(out / name / 'series.csv', delimiter=',', names=True)
        assert len(series) == 2000 and 'error' in series.dtype.names
    assert (out / 'comparison_error.png').exists()
    assert report.main([str(tmp_path / 'nope'), '--out', str(out)]) == 1


def test_tip_fallback_and_no_target(offline, tmp_path):
    """Without tip and target topics: x from forward kinematics, target = the first tip."""
    full = columns(runlog_to_bag(offline, tmp_path / 'b'), offline.params)
    data = {t: d for t, d in full.items() if t not in (T.TIP, T.TARGET, T.TARGET_VELOCITY)}
    log, _ = analyze.bag_to_runlog(tmp_path / 'b', offline.params, data)
    np.testing.assert_allclose(log.x[::200], offline.x[::200], atol=1e-12)
    assert np.all(log.xd == log.x[0]) and np.all(log.vd == 0)
    assert Path(tmp_path / 'b' / 'provenance.json').exists()


def test_spatial_bag_metrics_equal_offline(tmp_path):
    """40 joints, m = k = 3, gravity: the same round trip as the planar arm."""
    log = experiment.run(load_experiment('spatial_circle'), 0.5)
    rebuilt, met = analyze.analyze_bag(runlog_to_bag(log, tmp_path / 'spatial'))
    assert rebuilt.q.shape == (500, 40) and rebuilt.x.shape == (500, 3)
    np.testing.assert_allclose(rebuilt.tau, log.tau, rtol=0, atol=1e-12)
    same_metrics(log.metrics(), met)


def test_cli_parameters_from_an_experiment(offline, bag, tmp_path):
    """--experiment/--set replace the bag's provenance: other gains ⇒ another ideal curve."""
    out = tmp_path / 'o'
    assert report.main([str(bag), '--out', str(out), '--no-figures', '--experiment',
                         'planar_circle', '--set', 'gains.kp=[4.0]']) == 0
    met = json.loads((out / 'metrics.json').read_text())
    own = offline.metrics()
    assert met['rms_error_m'] == pytest.approx(own['rms_error_m'], rel=1e-9)
    assert met['ideal_rms_error_m'] < 0.9 * own['ideal_rms_error_m']   # stiffer ideal loop
    assert not (out / 'error.png').exists()


def test_offline_runs_and_bags_in_one_table(offline, bag, tmp_path):
    (tmp_path / 'offline').mkdir()
    offline.save(tmp_path / 'offline' / 'run.npz')
    out = tmp_path / 'cmp'
    assert report.main([str(tmp_path / 'offline' / 'run.npz'), str(bag), '--out', str(out),
                         '--no-figures']) == 0
    rows = (out / 'summary.md').read_text().splitlines()[2:]
    assert rows[0].startswith('| offline |') and rows[1].startswith('| planar2 |')
    # the same run measured from its offline log and from its bag: identical cells
    assert rows[0].split('|')[2:9] == rows[1].split('|')[2:9]


def test_targets_at_a_lower_rate_are_carried_to_each_state():
    """Real time: one target per 10 states; the analysis evaluates x_d(t_k) as the
    controller does (feed-forward extrapolation), not a staircase."""
    from soft_arm_control.analysis.analyze import target_at_states
    from soft_arm_control.core.targets import Trajectory
    traj = Trajectory(2, load_experiment('planar_circle'))
    stamps = np.arange(200) * 1_000_000                     # states at 1 kHz, ns
    ts = stamps[::10]
    samples = [traj.sample(t * 1e-9) for t in ts]
    pad = np.zeros((len(ts), 1))

    def msgs(i):
        return {'stamp_ns': ts, 'xyz': np.hstack([np.array([s[i] for s in samples]), pad])}
    xd, vd = target_at_states(msgs(0), msgs(1), msgs(2), ts + 5, stamps, stamps + 7,
                              np.array([1.0, 0.0]), 2, 0.05)
    exact = np.array([traj.sample(t * 1e-9)[0] for t in stamps])
    assert np.abs(xd - exact).max() < 1e-7
    v_exact = np.array([traj.sample(t * 1e-9)[1] for t in stamps])
    assert np.abs(vd - v_exact).max() < 1.1e-5                 # jerk · (9 ms)² / 2
    held, _ = target_at_states(msgs(0), None, None, ts + 5, stamps, stamps + 7,
                               np.array([1.0, 0.0]), 2, 0.05)
    assert np.abs(held - exact).max() > 1e-3                  # without feed-forward: held


def test_the_tip_is_the_plants_when_the_models_differ(tmp_path, monkeypatch):
    """A plant with longer links than the controller's model: the bag's analysis computes
    the tip with the plant's kinematics (as the offline run does), from the provenance."""
    from soft_arm_sim.arm.arm_model import PLANT_KEY, ArmModel
    params = load_experiment('planar_circle', None, {'arm.link_length': 0.055})
    log = experiment.run(params, 0.3)
    rebuilt, _ = analyze.analyze_bag(runlog_to_bag(log, tmp_path / 'b'))
    np.testing.assert_allclose(rebuilt.x, log.x, atol=1e-12)
    model_tip = np.array([ArmModel(params).tip(q) for q in log.q[::50]])
    assert np.min(np.linalg.norm(model_tip - log.x[::50], axis=1)) > 0.05   # 1.1 m vs 1 m
    # a stack bag stores each node's parameters: the simulator's own are the plant's
    nodes = {'simulator': {'arm.link_length': 0.055, 'arm.stiffness': [0.06],
                           'sim.step_s': 0.001},
             'controller': {'arm.link_length': 0.05, 'arm.stiffness': [0.05],
                            'sim.step_s': 0.001, 'gains.kp': [1.0]}}
    monkeypatch.setattr(analyze.provenance, 'read_metadata',
                        lambda path: {'experiment': 'planar_circle', 'config': {'nodes': nodes}})
    got = analyze.params_of('a_stack_bag')
    assert got['arm.link_length'] == 0.05 and got['gains.kp'] == [1.0]
    assert got[PLANT_KEY] == {'arm.link_length': 0.055, 'arm.stiffness': [0.06]}
