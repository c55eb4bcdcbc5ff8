"""Shared fixtures. DDS stays on loopback; every test that touches ROS gets its own
domain id so parallel runs never cross-talk."""
import itertools
import os

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('MPLBACKEND', 'Agg')

_ids = itertools.count()


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS_DOMAIN_ID (1…100) for this test, exported to subprocesses too.

    Spread by process id so that concurrent pytest runs on one host pick different ids.
    """
    base = int(os.environ.get('SOFT_ARM_TEST_DOMAIN_BASE', str(os.getpid() * 7)))
    domain = 1 + (base + next(_ids)) % 100
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


def arm_params(kind: str, **extra) -> dict:
    """The arm parameters of config/arm_<kind>.yaml, with ``extra`` on top."""
    from soft_arm_sim.core.params import find_config
    from soft_arm_sim.core.param_files import load_param_files
    params = load_param_files([find_config(f'arm_{kind}.yaml')], 'simulator')
    params.update(extra)
    return params


@pytest.fixture(scope='session', params=['planar', 'spatial'])
def arm(request):
    """The planar (n = 20) and the spatial (n = 40) arm of the paper (Sec. IV, V)."""
    from soft_arm_sim.core.arm_model import ArmModel
    return ArmModel(arm_params(request.param))


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(20261213)
