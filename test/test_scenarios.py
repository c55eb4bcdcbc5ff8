"""The scenario matrix, short (soft_arm_control.studies.scenarios; the 60-s matrix is
`soft-arm-scenarios --out DIR`): off the rehearsed path nothing diverges, offline and
through the lockstep stack."""
from __future__ import annotations

import numpy as np
import pytest

from soft_arm_control.studies import scenarios
from soft_arm_control.studies.experiment import closed_loop
from soft_arm_sim.config.experiments import load_experiment

# ROS stacks run one at a time (make test: --dist loadgroup): two real-time stacks at
# once on two cores answer ~10 % of their states in time (docs/realtime.md, Test time)
pytestmark = pytest.mark.xdist_group('stack')

MODEL_ERRORS = [c for c in scenarios.CONDITIONS if not c.startswith('noise')]


@pytest.mark.parametrize('name', scenarios.EXPERIMENTS)
def test_offline_matrix_never_diverges(name):
    for condition in MODEL_ERRORS:
        r = scenarios.run_offline(1.5, (name, condition))
        assert not r.diverged, (name, condition, r.message)
        assert r.final_error_m is not None and np.isfinite(r.final_error_m)


def test_steps_through_the_lockstep_stack_behave_as_offline(tmp_path, ros_domain):
    """planar_step with its steps every 0.5 s and the plant's K and mass +20 %, through the
    four nodes in lockstep (10-ms target samples): no divergence, σ within the configured
    limit, the same σ as the offline runner (was: divergence at the first step)."""
    steps = {'trajectory.times': [0.0, 0.5, 1.0, 1.5]}
    condition = 'K+20% m+20%'
    plant = scenarios.plant_of(load_experiment('planar_step'), condition)
    from soft_arm_control.bringup.bringup import launch
    from soft_arm_control.bringup.description import STACK_TARGETS
    from soft_arm_control.analysis.analyze import analyze_bag
    res = launch('planar_step', 2.0, lockstep=True, bag_dir=str(tmp_path), run_name='steps',
                 overrides={**steps, **{f'simulator:{k}': v for k, v in plant.items()}},
                 domain_id=ros_domain, analyze=False)
    assert res.code == 0, res.failed
    log, metrics = analyze_bag(res.bag)
    assert not metrics['diverged']
    offline, _ = closed_loop({**load_experiment('planar_step', steps, plant), **STACK_TARGETS}, 2.0)
    n = min(len(log.t), len(offline.t))
    np.testing.assert_allclose(log.sigma[:n], offline.sigma[:n], rtol=0, atol=1e-9)
    assert np.abs(log.sigma).max() <= load_experiment('planar_step')['limits.sigma_max']
