"""Honest parameters: ros2 param set changes a live parameter (validated) or is refused."""
from __future__ import annotations

import numpy as np
import pytest
from rclpy.parameter import Parameter

from soft_arm_control.ros.controller_node import ControllerNode
from soft_arm_sim.ros.simulator_node import SimulatorNode



def set_one(node, name, value):
    return node.set_parameters([Parameter(name, value=value)])[0]


def test_live_gains_change_the_law_and_bad_values_are_refused(harness):  # noqa: F811
    ctrl = harness.add(ControllerNode)
    q, v = np.full(ctrl.arm.n, 0.05), np.zeros(ctrl.arm.n)
    xd = np.array([0.6, 0.5])
    law = (lambda: ctrl.loop.law.controller)
    before = law().command(q, v, xd).sigma
    res = set_one(ctrl, 'gains.kp', [2.0])
    assert res.successful, res.reason
    ctrl.loop.on_state(ctrl.arm.joint_names, q, v, 1_000_000, None, ctrl.emit)   # per state
    np.testing.assert_allclose(law().Kp, 2.0 * np.eye(2))
    assert not np.allclose(law().command(q, v, xd).sigma, before)
    for name, value, words in (('gains.kp', [-1.0], 'positive definite'),
                               ('gains.kp', [1.0, 2.0, 3.0], 'gains.kp'),
                               ('gains.kp', ['hello'], 'gains.kp'),
                               ('limits.sigma_max', -1.0, 'limits.sigma_max')):
        res = set_one(ctrl, name, value)
        assert not res.successful and words in res.reason, (name, res.reason)
    np.testing.assert_allclose(ctrl.get_parameter('gains.kp').value, [2.0])   # kept
    res = set_one(ctrl, 'limits.sigma_max', 5.0)
    assert res.successful
    ctrl.loop.on_state(ctrl.arm.joint_names, q + 1e-9, v, 2_000_000, None, ctrl.emit)
    assert law().limits.sigma_max == 5.0


@pytest.mark.parametrize('name, value', [('arm.n_links', 5), ('arm.stiffness', [0.06]),
                                         ('synergy.family', 'identity'),
                                         ('sim.publish_rate_hz', 10.0)])
def test_model_constants_and_rates_are_read_only(harness, name, value):  # noqa: F811
    node = harness.add(SimulatorNode if name.startswith('sim.') else ControllerNode)
    before = node.get_parameter(name).value
    res = set_one(node, name, value)
    assert not res.successful and 'read-only' in res.reason.lower()
    assert node.get_parameter(name).value == before


def test_descriptors_carry_ranges_and_read_only(harness):  # noqa: F811
    ctrl = harness.add(ControllerNode)
    d = ctrl.describe_parameter('singularity.ratio')
    assert d.floating_point_range[0].from_value == 0.0 and d.floating_point_range[0].to_value == 1.0
    assert not d.read_only and 'ρ_0' in d.description
    assert ctrl.describe_parameter('arm.n_links').read_only
    assert ctrl.describe_parameter('tick_batch').integer_range[0].to_value == 10000
