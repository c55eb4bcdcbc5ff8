"""The bare-rclpy floor of the real-time loop runs on real DDS and pairs every answer."""
from soft_arm_control.benchmarks.bench_floor import paced_floor


def test_paced_floor_answers_every_state(ros_domain):
    f = paced_floor(count=300, compute_s=50e-6, prio=0)
    assert f['sent'] == 300 and f['answered'] == 300
    assert 0.0 < f['in_time'] <= 1.0
    assert 0.05 < f['latency_median_ms'] <= f['latency_p99_ms']   # ≥ the 50-µs busy work
