"""The estimation errors of a bag (soft_arm_control.analysis.estimation_bag): the
estimate against the ground truth, paired by stamp, the true tip never from a measured or
estimated state; the recorder records the estimate and the sparse sensors by default."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.io import topics as T
from soft_arm_sim.recording.record_plan import RECORDER_PARAMS

from soft_arm_control.analysis.estimation_bag import bag_estimation


def columns(q, v, stamps):
    return {'stamp_ns': stamps.copy(), 'position': q.copy(), 'velocity': v.copy()}


def test_estimation_errors_from_the_estimate_and_the_ground_truth(rng):
    """q̂ = q + 1e-4, q̂̇ = q̇ − 2e-3 on every joint over 8 s of states (one estimate
    missing, one recorded twice): the RMS errors are those offsets, the estimated tip's
    error is |h(q̂) − x| of the true tip x; the measured joint_states change nothing."""
    arm = ArmModel(load_experiment('planar_circle'))
    N, n = 800, arm.n
    stamps = np.arange(N, dtype=np.int64) * 10_000_000              # 100 Hz, 8 s
    q = 0.05 * np.sin(np.linspace(0, 3, N))[:, None] * np.ones(n)
    v = rng.standard_normal((N, n)) * 0.1
    x = np.array([arm.tip(qi) for qi in q])
    keep = np.r_[np.arange(0, 400), np.arange(401, N), [500]]         # state 400 missing, 500 twice
    data = {T.GROUND_TRUTH: columns(q, v, stamps),
            T.ESTIMATED: columns(q[keep] + 1e-4, v[keep] - 2e-3, stamps[keep]),
            T.JOINT_STATES: columns(q + 0.3, v + 5.0, stamps)}          # measured: never used
    out = bag_estimation(data, stamps, x, arm, {'estimator': {'nis_joints': '39.9',
                                                               'note': 'text'}})
    assert out['q_rms'] == pytest.approx(1e-4, rel=1e-9)
    assert out['v_rms'] == pytest.approx(2e-3, rel=1e-9)
    assert out['states_unestimated'] == 1 and out['nis_joints'] == 39.9 and 'note' not in out
    late = np.flatnonzero(stamps[keep[:-1]] * 1e-9 >= 5.0)[::10]
    tips = np.array([arm.tip(qi) for qi in (q[keep[:-1]] + 1e-4)[late]])
    ref = np.sqrt(np.mean(np.sum((tips - x[keep[:-1]][late]) ** 2, axis=1)))
    assert out['tip_rms_after_5s_m'] == pytest.approx(ref, rel=1e-9) and ref > 1e-5
    data[T.JOINT_STATES] = columns(q, v, stamps)
    assert bag_estimation(data, stamps, x, arm) == {k: v for k, v in out.items()
                                                     if k != 'nis_joints'}
    assert bag_estimation({T.GROUND_TRUTH: data[T.GROUND_TRUTH]}, stamps, x, arm) is None
    del data[T.GROUND_TRUTH]['velocity']                            # no q̇ of the truth kept
    assert bag_estimation(data, stamps, x, arm) is None


def test_the_recorder_records_the_estimate_and_the_sensors_by_default():
    default = next(p.default for p in RECORDER_PARAMS if p.key == 'topics')
    for topic in (T.ESTIMATED, T.TIP_MEASURED, T.GROUND_TRUTH,
                  *(T.imu_topic(link) for link in T.IMU_LINKS)):
        assert topic in default, topic
