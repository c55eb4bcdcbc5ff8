"""The state estimator's step time (``python -m soft_arm_control.benchmarks.bench_estimator``).

One :meth:`~soft_arm_control.core.estimator.StateEstimator.step` per state (the samples of
the state added first, as the offline runner and the node do) along a driven bend of the
arm, timed with ``perf_counter``; prints median, p90 and max per suite and arm, and the
parts of a step (the plant's step map, the relinearisation, the update). A benchmark, not
a test: the figures depend on the machine and its load (docs/estimation.md). One BLAS
thread, as the nodes run (:func:`~soft_arm_sim.blas.one_blas_thread`; else, on a busy
machine, its spinning workers are what is timed).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from soft_arm_sim.arm.arm_model import ArmModel
from soft_arm_sim.blas import one_blas_thread_or_say
from soft_arm_sim.config.experiments import load_experiment
from soft_arm_sim.plant.integrator import Plant
from soft_arm_sim.plant.sensing import Sensors

from soft_arm_control.core.estimator import StateEstimator

CASES = {   # name → (experiment, sensing)
    'planar joints (noisy)': ('planar_circle', {'sensing.noise_q': 1e-4, 'sensing.noise_v': 1e-2}),
    'planar joints, angles only': ('planar_circle', {'sensing.noise_q': 1e-4,
                                                     'sensing.velocity': 'none'}),
    'planar tip_imu': ('planar_circle', {'sensing.suite': 'tip_imu'}),
    'spatial tip_imu': ('spatial_circle_fast', {'sensing.suite': 'tip_imu'}),
}


def bench(experiment: str, sensing: dict, states: int) -> dict:
    """Step times (µs) of the filter on ``experiment``'s arm with ``sensing``."""
    params = load_experiment(experiment)
    arm = ArmModel(params)
    plant, sensors = Plant(arm, params), Sensors(arm.n, sensing, arm, 1e-3)
    est = StateEstimator(ArmModel(params), params, sensing)
    tau = 0.1 * arm.K[0, 0] * np.cos(np.linspace(0.0, 3.0, arm.n))
    times = []
    for k in range(states):
        readings = sensors.readings(k, plant.q, plant.v)
        t0 = time.perf_counter()
        for r in readings:
            est.add(r)
        est.step(k * 1_000_000, tau)
        times.append(time.perf_counter() - t0)
        plant.step(tau)
    us = np.array(times[10:]) * 1e6
    parts = {}
    x, P = est.x.copy(), est.P.copy()
    for name, fn in (('step map', lambda: est._predict(x, tau, 1, est.F)),
                     ('relinearise', lambda: est._transition(x, tau)),
                     ('update', lambda: est._update(x, readings))):
        t = []
        for _ in range(200):
            est.cov.set(P)
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
        parts[name] = float(np.median(t) * 1e6)
    return {'n': arm.n, 'median_us': float(np.median(us)), 'p90_us': float(np.percentile(us, 90)),
            'max_us': float(us.max()), 'parts_median_us': parts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--states', type=int, default=2000, help='states per case')
    ap.add_argument('--case', action='append', choices=list(CASES), help='default: all')
    args = ap.parse_args(argv)
    one_blas_thread_or_say()
    out = {name: bench(*CASES[name], args.states) for name in args.case or CASES}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
