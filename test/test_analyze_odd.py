"""Bags with odd traffic, lost messages and damaged segments stay analysable."""
import warnings

import numpy as np
import pytest

from soft_arm_control.analysis import analyze
from soft_arm_control.analysis.runlog_bag import runlog_to_bag

from soft_arm_sim.io import bagio
from soft_arm_sim.io import topics as T


from soft_arm_sim.config.experiments import load_experiment
from bag_helpers import rewrite_bag, same_metrics


def _odd_messages(log_ns: int) -> list:
    """Hostile but honest traffic: a target in frame 'world', a σ of 3 values, one of
    other names, joint
    states of another arm (other names; the right names but 3 joints), bytes that do not
    parse, a /diagnostics that is not one."""
    ts = bagio.typestore().types
    hdr = lambda frame: ts['std_msgs/msg/Header'](   # noqa: E731
        stamp=ts['builtin_interfaces/msg/Time'](sec=0, nanosec=5_000_000), frame_id=frame)
    point = ts['geometry_msgs/msg/Point'](0.1, 0.2, 0.0)
    sigma = lambda names, v: ts[T.TYPES[T.SIGMA]](   # noqa: E731
        header=hdr(''), name=names, position=np.zeros(0), velocity=np.zeros(0),
        effort=np.array(v))
    js = lambda names: ts[T.TYPES[T.JOINT_STATES]](   # noqa: E731
        header=hdr('base'), name=names, position=np.full(len(names), 1e6),
        velocity=np.zeros(len(names)), effort=np.zeros(len(names)))
    msgs = [(T.TARGET, ts[T.TYPES[T.TARGET]](header=hdr('world'), point=point)),
            (T.SIGMA, sigma(T.sigma_names(3), [1e12, 1.0, 2.0])),
            (T.SIGMA, sigma(['sigma_1', 'sigma_0'], [1e12, 1.0])),    # not the synergies
            (T.JOINT_STATES, js([f'other_{i}' for i in range(20)])),
            (T.JOINT_STATES, js(['joint_0', 'joint_1', 'joint_2']))]
    out = [(topic, log_ns + i, bagio.serialize(msg, T.TYPES[topic]))
           for i, (topic, msg) in enumerate(msgs)]
    out += [(T.TIP, log_ns + 10, b'\x00\x01\x00\x00\x07'),             # cut short
            (T.DIAGNOSTICS, log_ns + 11, b'\x00\x01\x00\x00' + bytes(3))]
    return out


def test_odd_traffic_is_skipped_and_counted(offline, bag, tmp_path):
    from soft_arm_control.analysis.runlog_bag import LOG_EPOCH_NS
    path = rewrite_bag(bag, tmp_path / 'odd', _odd_messages(LOG_EPOCH_NS + 5_000_000))
    log, met = analyze.analyze_bag(path)
    assert len(log) == 2000
    np.testing.assert_allclose(log.x, offline.x, atol=1e-12)
    same_metrics(offline.metrics(), {k: met[k] for k in offline.metrics()})
    skipped = met['loop']['skipped']
    assert skipped[T.TARGET] == {'frame': 1} and skipped[T.SIGMA] == {'length': 1, 'names': 1}
    assert skipped[T.JOINT_STATES] == {'joint_names': 2}       # other names; 3 of 20
    assert skipped[T.TIP] == {'unparseable': 1}
    assert skipped[T.DIAGNOSTICS] == {'unparseable': 1}
    assert met['loop']['skipped_total'] == 7


def test_lost_states_and_targets_are_counted(offline, bag, tmp_path):
    """States 100…149 and the 20 targets from 500 on missing from the bag: counted from
    the stamps (one gap each), the rest analysed."""
    path = rewrite_bag(bag, tmp_path / 'lossy', drop=lambda topic, i:
                    (topic == T.JOINT_STATES and 100 <= i < 150) or
                    (topic == T.TARGET and 500 <= i < 520))
    log, met = analyze.analyze_bag(path)
    lost = met['loop']['lost']
    assert len(log) == 1950 and lost['states'] == 50 and lost['state_gaps'] == 1
    assert lost['longest_state_gap_s'] == pytest.approx(0.05)
    assert lost['targets'] == 20
    assert lost['sigma_unanswered_states'] == 0      # the tick rows of lost states match none


@pytest.mark.parametrize('fraction', [0.1, 0.5, 0.9])
def test_truncated_first_segment_is_skipped(bag, tmp_path, fraction):
    import shutil
    cut = tmp_path / 'cut0'
    shutil.copytree(bag, cut)
    first = cut / 'planar2_0.mcap'
    first.write_bytes(first.read_bytes()[:int(first.stat().st_size * fraction)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        log, met = analyze.analyze_bag(cut)
    assert any(first.name in str(w.message) for w in caught)
    assert 1400 <= len(log) <= 1600 and log.t[0] >= 0.45
    assert np.isfinite(met['rms_error_m'])


def _sim_diagnostics(log_ns: int, stamp_ns: int, **values) -> tuple:
    """A /diagnostics of the simulator alone with ``values``, as (topic, log_ns, raw)."""
    ts = bagio.typestore().types
    sec, nsec = divmod(stamp_ns, 10**9)
    status = ts['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0, name='simulator', message='running', hardware_id='soft_arm',
        values=[ts['diagnostic_msgs/msg/KeyValue'](key=k, value=str(v)) for k, v in values.items()])
    msg = ts[T.TYPES[T.DIAGNOSTICS]](header=ts['std_msgs/msg/Header'](
        stamp=ts['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id=''),
        status=[status])
    return T.DIAGNOSTICS, log_ns, bagio.serialize(msg, T.TYPES[T.DIAGNOSTICS])


def test_run_failure_reads_the_simulators_last_words():
    from soft_arm_control.analysis.loop import run_failure
    ms = 1_000_000
    stamps = np.arange(1500) * ms
    assert run_failure({'diverged': True, 'stop_reason': 'plant diverged at t = 1 s'},
                       stamps, ms) == (True, 'plant diverged at t = 1 s')
    diverged, why = run_failure({'states_planned': 2000, 'stop_reason': ''}, stamps, ms)
    assert not diverged and why.startswith('stopped early: the states end at t = 1.499 s '
                                           'of 1.999 s (state 1500 of 2000')
    assert run_failure({'states_planned': 1500, 'stop_reason': ''}, stamps, ms) == (False, None)
    done = {'states_planned': 2000, 'stop_reason': '2000 states published: done'}
    assert run_failure(done, stamps, ms) == (False, None)          # its tail lost, not cut
    assert run_failure({'states_planned': 0}, stamps, ms) == (False, None)     # until Ctrl-C
    assert run_failure({}, stamps, ms) == (False, None)            # no diagnostics: unknown


def test_a_diverged_run_is_reported_failed(tmp_path):
    """The bag of a run whose plant diverged (the simulator's final /diagnostics say so):
    metrics.json has diverged true and the reason, summary.md says FAILED first."""
    import json
    from soft_arm_control.analysis import report
    from soft_arm_control.studies import experiment
    log = experiment.run(load_experiment('planar_circle', {'sim.max_abs_q': 0.1}), 3.0)
    assert log.diverged and len(log) < 3000
    bag = runlog_to_bag(log, tmp_path / 'div')
    report.report([bag], tmp_path / 'out', figures=False)
    met = json.loads((tmp_path / 'out' / 'metrics.json').read_text())
    assert met['diverged'] is True
    assert met['failure'] == f'diverged: {log.message}'
    assert log.message.startswith('plant diverged at t = 2.')
    first = (tmp_path / 'out' / 'summary.md').read_text().splitlines()[0]
    assert first.startswith('**FAILED** (1 of 1) div: diverged: plant diverged'), first


def test_a_killed_run_stopped_early_and_a_finished_one_did_not(bag, tmp_path):
    """The last 500 of 2000 states missing: with the simulator's final /diagnostics (it
    finished) they are lost states, not a failure; with only a running one (killed), the
    run stopped early; the 2-s bag as recorded is no failure."""
    from soft_arm_control.analysis import report
    from soft_arm_control.analysis.runlog_bag import LOG_EPOCH_NS
    tail = lambda topic, i: topic == T.JOINT_STATES and i >= 1500   # noqa: E731
    _, met = analyze.analyze_bag(rewrite_bag(bag, tmp_path / 'lost', drop=tail))
    assert len(met['loop']['diagnostics']['simulator']) > 3 and met['failure'] is None
    running = _sim_diagnostics(LOG_EPOCH_NS + 10**9, 10**9, states_published=1000,
                               states_answered_in_time=1000,
                               states_planned=2000, diverged=False, stop_reason='')
    killed = rewrite_bag(bag, tmp_path / 'killed', extra=[running],
                      drop=lambda topic, i: tail(topic, i) or topic == T.DIAGNOSTICS)
    results = report.report([bag, killed], tmp_path / 'out', figures=False)
    assert results['planar2']['failure'] is None and not results['planar2']['diverged']
    assert not results['killed']['diverged']
    assert results['killed']['failure'].startswith('stopped early: the states end at t = '
                                                   '1.499 s of 1.999 s (state 1500 of 2000')
    first = (tmp_path / 'out' / 'summary.md').read_text().splitlines()[0]
    assert first.startswith('**FAILED** (1 of 2) killed: stopped early'), first
