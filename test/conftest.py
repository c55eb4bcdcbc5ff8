"""Shared fixtures. DDS stays on loopback; every test that touches ROS gets its own
domain id so parallel runs never cross-talk."""
import itertools
import os

import pytest

from soft_arm_sim.blas import BLAS_VARIABLES, one_blas_thread

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('MPLBACKEND', 'Agg')
if not any(k in os.environ for k in BLAS_VARIABLES):     # as the nodes and the tools run:
    os.environ.update({k: '1' for k in BLAS_VARIABLES})  # a spinning multi-threaded BLAS
    one_blas_thread({})                                  # made a filter test 57 s, not 3

_ids = itertools.count()


@pytest.fixture
def ros_domain(monkeypatch):
    """A ROS_DOMAIN_ID (1…100) for this test, exported to subprocesses too.

    Spread by process id so that concurrent pytest runs on one host pick different ids
    (or from ``SOFT_ARM_TEST_DOMAIN_BASE``); the workers of one pytest-xdist run take
    disjoint slices of the ids, each cycling through its own.
    """
    run = os.environ.get('PYTEST_XDIST_TESTRUNUID')           # one per run, all workers
    base = int(os.environ.get('SOFT_ARM_TEST_DOMAIN_BASE',
                              str(int(run, 16) % 9973 if run else os.getpid() * 7)))
    workers = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1'))
    worker = int(os.environ.get('PYTEST_XDIST_WORKER', 'gw0')[2:])
    span = 100 // max(workers, 1)
    domain = 1 + (base + worker * span + next(_ids) % span) % 100
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return domain


def arm_params(kind: str, **extra) -> dict:
    """The arm parameters of config/arm_<kind>.yaml, with ``extra`` on top."""
    from soft_arm_sim.config.params import find_config
    from soft_arm_sim.config.param_files import load_param_files
    params = load_param_files([find_config(f'arm_{kind}.yaml')], 'simulator')
    params.update(extra)
    return params


@pytest.fixture(scope='session', params=['planar', 'spatial'])
def arm(request):
    """The planar (n = 20) and the spatial (n = 40) arm of the paper (Sec. IV, V)."""
    from soft_arm_sim.arm.arm_model import ArmModel
    return ArmModel(arm_params(request.param))


@pytest.fixture
def rng():
    import numpy as np
    return np.random.default_rng(20261213)


@pytest.fixture
def harness(ros_domain):
    """A :class:`ros_harness.Harness` in this test's domain, closed afterwards."""
    from ros_harness import Harness
    h = Harness()
    yield h
    h.close()


@pytest.fixture(scope='module')
def offline():
    from soft_arm_control.studies import experiment
    from soft_arm_sim.config.experiments import load_experiment
    return experiment.run(load_experiment('planar_circle'), 2.0)


@pytest.fixture(scope='module')
def bag(offline, tmp_path_factory):
    from soft_arm_control.analysis.runlog_bag import runlog_to_bag
    return runlog_to_bag(offline, tmp_path_factory.mktemp('bags') / 'planar2',
                         segment_s=0.5)


def pytest_collection_modifyitems(items):
    """Every test on DDS or the stack's processes (it takes a ROS domain) is an integration
    test: ``pytest -m "not integration"`` runs the pure ones alone."""
    for item in items:
        if 'ros_domain' in getattr(item, 'fixturenames', ()):
            item.add_marker(pytest.mark.integration)
