"""A target by hand, held in real time (the README's `ros2 topic pub --once -w 2 /target`):
the stack without a trajectory node, one PointStamped, the tip gets there and stays
(`soft-arm-scenarios --hand-target 120` runs it for 120 s beside two busy loops)."""
from __future__ import annotations

import io

import numpy as np

from soft_arm_control.studies.scenarios import hand_target
import pytest

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')


def test_a_hand_target_is_held_in_real_time(tmp_path, ros_domain):
    """One target by hand, 0.78 m from the start, reached and held; the task gains 4×
    the shipped ones (K_p = 4, K_d = 4: critically damped at 2 rad/s) so that it settles
    in 7 s instead of 14."""
    out = io.StringIO()
    res, log, metrics, err = hand_target(
        7.0, bag_dir=tmp_path, domain_id=ros_domain, out=out,
        overrides={'controller:gains.kp': [4.0], 'controller:gains.kd': [4.0]})
    assert res.code == 0, out.getvalue()[-3000:]
    assert not metrics['diverged'] and metrics.get('failure') in (None, '')
    ctrl = metrics['loop']['diagnostics']['controller']
    assert ctrl['targets_manual'] > 0 and ctrl['supervisor.level'] == 0, ctrl
    assert err[log.t < 1.0].max() > 0.5                # it did start far off
    assert err[-1] < 1e-3, err[-1]                     # held: ≤ 1 mm at the end
    assert np.max(err[log.t > 5.5]) < 5e-3
