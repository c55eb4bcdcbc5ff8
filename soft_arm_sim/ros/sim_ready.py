"""When the simulator may publish its first state: its listeners have matched (rclpy)."""
from __future__ import annotations

from soft_arm_sim.core.params import Param
from soft_arm_sim.core.sim_loop import SIGMA_REASONS
from soft_arm_sim.io import topics


class ReadyCheck:
    """``ready()`` once ``joint_states`` has ``wait_for_subscribers`` subscriptions,
    ``/clock`` ``wait_for_clock_subscribers`` and ``sigma`` ``wait_for_sigma_publishers``
    publishers, so that no state, clock tick or first σ is lost to DDS discovery."""

    PARAMS = [
        Param('wait_for_subscribers', 0, 'publish the first state once joint_states has this '
              'many subscriptions', lo=0, hi=1000),
        Param('wait_for_clock_subscribers', 0, '... and /clock this many (a trajectory '
              'synced to /clock)', lo=0, hi=1000),
        Param('wait_for_sigma_publishers', 0, '... and sigma this many publishers (so that '
              'the first σ is not lost to discovery)', lo=0, hi=1000),
    ]

    def __init__(self, node, p: dict):
        self.node, self.p = node, p

    def __call__(self) -> bool:
        node, p = self.node, self.p
        return node.pub_state.get_subscription_count() >= p['wait_for_subscribers'] and (
            node.pub_clock is None or node.pub_clock.get_subscription_count()
            >= p['wait_for_clock_subscribers']) and \
            node.count_publishers(topics.SIGMA) >= p['wait_for_sigma_publishers']

    @staticmethod
    def dropped_counts(dropped) -> dict:
        """The σ rejection counters, every reason listed (0 when none)."""
        return {r: dropped[r] for r in SIGMA_REASONS}
