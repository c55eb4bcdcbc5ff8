"""A target by hand, held in real time (the README's `ros2 topic pub --once -w 2 /target`):
the stack without a trajectory node, one PointStamped, the tip gets there and stays."""
from __future__ import annotations

import io
import threading

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped

from soft_arm_sim.io import topics
from soft_arm_sim.ros.qos import STATE_QOS


def test_a_hand_target_is_held_in_real_time(tmp_path, ros_domain):
    from soft_arm_control.analysis.analyze import analyze_bag
    from soft_arm_control.stack.bringup import launch
    out, result = io.StringIO(), {}
    run = threading.Thread(target=lambda: result.update(res=launch(
        'planar_circle', 14.0, bag_dir=str(tmp_path), run_name='hand', domain_id=ros_domain,
        analyze=False, out=out, trajectory=False)))
    run.start()
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = rclpy.create_node('hand', context=ctx)
    pub = node.create_publisher(PointStamped, topics.TARGET, STATE_QOS)
    try:                 # as ros2 topic pub --once -w 2: once controller and recorder listen
        while run.is_alive() and pub.get_subscription_count() < 2:
            run.join(0.05)
        msg = PointStamped()
        msg.header.frame_id = 'base'
        msg.point.x, msg.point.y = 0.5, 0.6
        pub.publish(msg)
        run.join(200.0)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    res = result['res']
    assert res.code == 0, out.getvalue()[-3000:]
    log, metrics = analyze_bag(res.bag)
    assert not metrics['diverged'] and metrics.get('failure') in (None, '')
    ctrl = metrics['loop']['diagnostics']['controller']
    assert ctrl['targets_manual'] > 0 and ctrl['supervisor.level'] == 0, ctrl
    err = np.linalg.norm(log.x - np.array([0.5, 0.6]), axis=1)
    assert err[-1] < 1e-3, err[-1]                     # held: ≤ 1 mm at the end
    assert np.max(err[log.t > 10.0]) < 5e-3
